//! glTF 2.0 writer, through the `gltf-json` crate's document types: one
//! node and mesh per entity (named after it), each one triangle primitive
//! with `POSITION` (float vec3, metres after the export scale), `COLOR_0`
//! (float vec3, linear, as the specification requires) and `u32` indices.
//! The single material is unlit (`KHR_materials_unlit`, listed as used but
//! not required): radiosity is already the light leaving the surface, so a
//! viewer that knows the extension shows the colours as they are and one
//! that does not falls back to a white rough dielectric tinted by them.
//! glTF is y up and right-handed, as rrv scenes are. The buffer is either
//! embedded as a base64 data URI (`.gltf`) or carried in the binary chunk
//! of a `.glb` container.

use super::{DisplayMesh, ExportError};
use base64::Engine as _;
use gltf_json as json;
use json::validation::Checked::Valid;
use json::validation::USize64;
use std::collections::BTreeMap;

const GLB_MAGIC: &[u8; 4] = b"glTF";
const GLB_VERSION: u32 = 2;
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;

/// A `.gltf` file: the JSON document with the buffer as a data URI.
pub fn encode_gltf(display: &DisplayMesh) -> Result<Vec<u8>, ExportError> {
    let (mut root, buffer) = document(display);
    if let Some(b) = root.buffers.first_mut() {
        b.uri = Some(format!(
            "data:application/octet-stream;base64,{}",
            base64::engine::general_purpose::STANDARD.encode(&buffer)
        ));
    }
    Ok(json::serialize::to_vec_pretty(&root)?)
}

/// A `.glb` file: header, JSON chunk, binary chunk.
pub fn encode_glb(display: &DisplayMesh) -> Result<Vec<u8>, ExportError> {
    let (root, mut buffer) = document(display);
    let mut text = json::serialize::to_vec(&root)?;
    while text.len() % 4 != 0 {
        text.push(b' ');
    }
    while buffer.len() % 4 != 0 {
        buffer.push(0);
    }
    let bin_chunk = if buffer.is_empty() {
        0
    } else {
        8 + buffer.len()
    };
    let total = 12 + 8 + text.len() + bin_chunk;
    let too_large = |what: &str| ExportError::TooLarge {
        format: "glb",
        detail: format!("{what} exceeds 4 GiB"),
    };
    let total32 = u32::try_from(total).map_err(|_| too_large("the file"))?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(GLB_MAGIC);
    out.extend_from_slice(&GLB_VERSION.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    out.extend_from_slice(&text);
    if !buffer.is_empty() {
        out.extend_from_slice(&(buffer.len() as u32).to_le_bytes());
        out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
        out.extend_from_slice(&buffer);
    }
    Ok(out)
}

fn push_bytes<T: Copy>(buffer: &mut Vec<u8>, values: &[T], each: impl Fn(&T) -> Vec<u8>) {
    for v in values {
        buffer.extend(each(v));
    }
}

/// The document (buffer without a URI) and the binary buffer it describes:
/// all positions, then all colours, then all indices (rebased per entity).
fn document(display: &DisplayMesh) -> (json::Root, Vec<u8>) {
    let mut root = json::Root {
        asset: json::Asset {
            generator: Some(format!("rrv {}", env!("CARGO_PKG_VERSION"))),
            ..json::Asset::default()
        },
        ..json::Root::default()
    };
    let vertex_count = display.positions.len();
    let mut buffer = Vec::with_capacity(vertex_count * 24 + display.triangles.len() * 12);
    push_bytes(&mut buffer, &display.positions, |p| {
        p.iter().flat_map(|v| v.to_le_bytes()).collect()
    });
    push_bytes(&mut buffer, &display.colors, |c| {
        c.iter().flat_map(|v| v.to_le_bytes()).collect()
    });
    let index_offset = buffer.len();
    for group in &display.groups {
        for t in group.triangles.clone() {
            for v in display.triangles[t as usize] {
                buffer.extend_from_slice(&(v - group.vertices.start).to_le_bytes());
            }
        }
    }
    let nodes: Vec<_> = if buffer.is_empty() {
        Vec::new()
    } else {
        let buffer_index = root.push(json::Buffer {
            byte_length: USize64::from(buffer.len()),
            extensions: None,
            extras: Default::default(),
            name: None,
            uri: None,
        });
        let view = |root: &mut json::Root, offset: usize, length: usize, target| {
            root.push(json::buffer::View {
                buffer: buffer_index,
                byte_length: USize64::from(length),
                byte_offset: Some(USize64::from(offset)),
                byte_stride: None,
                extensions: None,
                extras: Default::default(),
                name: None,
                target: Some(Valid(target)),
            })
        };
        let positions_view = view(
            &mut root,
            0,
            vertex_count * 12,
            json::buffer::Target::ArrayBuffer,
        );
        let colors_view = view(
            &mut root,
            vertex_count * 12,
            vertex_count * 12,
            json::buffer::Target::ArrayBuffer,
        );
        let indices_view = view(
            &mut root,
            index_offset,
            buffer.len() - index_offset,
            json::buffer::Target::ElementArrayBuffer,
        );
        let material = root.push(unlit_material());
        let mut nodes = Vec::new();
        let mut index_cursor = 0usize;
        for group in &display.groups {
            let triangles = group.triangles.len();
            if triangles == 0 {
                continue;
            }
            let first = group.vertices.start as usize;
            let count = group.vertices.len();
            let (min, max) = bounds(&display.positions[first..first + count]);
            let accessor = |root: &mut json::Root,
                            view,
                            offset: usize,
                            count: usize,
                            component,
                            type_,
                            bounds: Option<([f32; 3], [f32; 3])>| {
                root.push(json::Accessor {
                    buffer_view: Some(view),
                    byte_offset: Some(USize64::from(offset)),
                    count: USize64::from(count),
                    component_type: Valid(json::accessor::GenericComponentType(component)),
                    extensions: None,
                    extras: Default::default(),
                    type_: Valid(type_),
                    min: bounds.map(|(lo, _)| json::Value::from(lo.to_vec())),
                    max: bounds.map(|(_, hi)| json::Value::from(hi.to_vec())),
                    name: None,
                    normalized: false,
                    sparse: None,
                })
            };
            let positions = accessor(
                &mut root,
                positions_view,
                first * 12,
                count,
                json::accessor::ComponentType::F32,
                json::accessor::Type::Vec3,
                Some((min, max)),
            );
            let colors = accessor(
                &mut root,
                colors_view,
                first * 12,
                count,
                json::accessor::ComponentType::F32,
                json::accessor::Type::Vec3,
                None,
            );
            let indices = accessor(
                &mut root,
                indices_view,
                index_cursor * 4,
                triangles * 3,
                json::accessor::ComponentType::U32,
                json::accessor::Type::Scalar,
                None,
            );
            index_cursor += triangles * 3;
            let mut attributes = BTreeMap::new();
            attributes.insert(Valid(json::mesh::Semantic::Positions), positions);
            attributes.insert(Valid(json::mesh::Semantic::Colors(0)), colors);
            let mesh = root.push(json::Mesh {
                extensions: None,
                extras: Default::default(),
                name: Some(group.name.clone()),
                primitives: vec![json::mesh::Primitive {
                    attributes,
                    extensions: None,
                    extras: Default::default(),
                    indices: Some(indices),
                    material: Some(material),
                    mode: Valid(json::mesh::Mode::Triangles),
                    targets: None,
                }],
                weights: None,
            });
            nodes.push(root.push(json::Node {
                mesh: Some(mesh),
                name: Some(group.name.clone()),
                ..json::Node::default()
            }));
        }
        root.extensions_used.push("KHR_materials_unlit".to_owned());
        nodes
    };
    let scene = root.push(json::Scene {
        extensions: None,
        extras: Default::default(),
        name: Some("rrv".to_owned()),
        nodes,
    });
    root.scene = Some(scene);
    (root, buffer)
}

fn unlit_material() -> json::Material {
    // Which other material extensions exist depends on gltf-json's
    // features, so the extension block is filled field by field.
    let mut extensions = json::extensions::material::Material::default();
    extensions.unlit = Some(json::extensions::material::Unlit {});
    json::Material {
        name: Some("radiosity".to_owned()),
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            base_color_factor: json::material::PbrBaseColorFactor([1.0; 4]),
            metallic_factor: json::material::StrengthFactor(0.0),
            roughness_factor: json::material::StrengthFactor(1.0),
            ..Default::default()
        },
        extensions: Some(extensions),
        ..Default::default()
    }
}

fn bounds(points: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::DisplayGroup;

    #[test]
    fn glb_chunks_are_aligned_and_sized() {
        let display = DisplayMesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            colors: vec![[0.25; 3]; 3],
            triangles: vec![[0, 1, 2]],
            groups: vec![DisplayGroup {
                name: "t".into(),
                vertices: 0..3,
                triangles: 0..1,
            }],
        };
        let glb = encode_glb(&display).unwrap();
        assert_eq!(&glb[0..4], b"glTF");
        let word = |at: usize| u32::from_le_bytes(glb[at..at + 4].try_into().unwrap()) as usize;
        assert_eq!(word(8), glb.len());
        let json_len = word(12);
        assert_eq!(json_len % 4, 0);
        let bin_at = 20 + json_len;
        assert_eq!(word(bin_at), 3 * 24 + 12);
        assert_eq!(word(bin_at + 4) as u32, CHUNK_BIN);
        assert_eq!(bin_at + 8 + word(bin_at), glb.len());
    }

    #[test]
    fn an_empty_mesh_is_a_valid_empty_scene() {
        let text = String::from_utf8(encode_gltf(&DisplayMesh::default()).unwrap()).unwrap();
        assert!(text.contains("\"version\": \"2.0\""), "{text}");
        assert!(!text.contains("buffers"), "{text}");
    }
}
