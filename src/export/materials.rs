//! Export of a scene as *input* for rrv or another tool: its triangles
//! with their materials (reflectivity and emission), not its radiosity.
//! OBJ with an MTL library (`Kd` the reflectivity, `Ke` the emission,
//! vertices written with every digit of their f64 coordinates), and glTF
//! 2.0 with the buffer embedded (`baseColorFactor` the reflectivity,
//! `emissiveFactor` with `KHR_materials_emissive_strength` the emission,
//! positions in 32-bit floats as glTF stores them). Reading either back
//! with [`crate::scene::load`] gives the same entities, triangles and
//! materials (glTF: the positions rounded to f32), which is how a scene
//! built in code, or an RRV XML scene, goes to other tools and back.
//! Triangles with one material become one `usemtl` run or one glTF
//! primitive; materials are numbered in order of first use.

use super::ExportError;
use crate::scene::{Material, Rgb, Scene};
use base64::Engine as _;
use std::fmt::Write as _;

/// The distinct materials of `scene` (reflectivity and emission) in order
/// of first use, and each triangle's index into them, entity by entity.
fn materials_of(scene: &Scene) -> (Vec<Material>, Vec<Vec<usize>>) {
    let mut materials: Vec<Material> = Vec::new();
    let per_entity = scene
        .entities
        .iter()
        .map(|e| {
            e.triangles
                .iter()
                .map(|t| {
                    let m = Material {
                        radiosity: Rgb::BLACK,
                        ..t.material
                    };
                    materials.iter().position(|x| *x == m).unwrap_or_else(|| {
                        materials.push(m);
                        materials.len() - 1
                    })
                })
                .collect()
        })
        .collect();
    (materials, per_entity)
}

/// The OBJ text (naming `mtl_file` in its `mtllib`) and the MTL text of
/// `scene`'s triangles and materials. Entity names are kept, with spaces
/// turned into `_`.
pub fn obj_with_materials(scene: &Scene, mtl_file: &str) -> (String, String) {
    let (materials, per_entity) = materials_of(scene);
    let mut mtl = String::from("# rrv export: Kd = reflectivity, Ke = emission\n");
    for (k, m) in materials.iter().enumerate() {
        let c = |c: Rgb| format!("{} {} {}", c[0], c[1], c[2]);
        let _ = write!(
            mtl,
            "newmtl material{k}\nKd {}\nKe {}\n",
            c(m.reflectivity),
            c(m.emission)
        );
    }
    let mut obj = format!("# rrv export: the scene's triangles and materials\nmtllib {mtl_file}\n");
    let mut next_vertex = 1usize;
    for (entity, slots) in scene.entities.iter().zip(&per_entity) {
        let _ = writeln!(obj, "o {}", super::obj::object_name(&entity.name));
        let mut current = None;
        for (t, &slot) in entity.triangles.iter().zip(slots) {
            if current != Some(slot) {
                let _ = writeln!(obj, "usemtl material{slot}");
                current = Some(slot);
            }
            for v in t.vertices {
                let _ = writeln!(obj, "v {} {} {}", v.x, v.y, v.z);
            }
            let _ = writeln!(
                obj,
                "f {} {} {}",
                next_vertex,
                next_vertex + 1,
                next_vertex + 2
            );
            next_vertex += 3;
        }
    }
    (obj, mtl)
}

/// A `.gltf` document of `scene`: one node and mesh per entity (named
/// after it), one primitive per material run, non-indexed triangles.
pub fn gltf_with_materials(scene: &Scene) -> Result<Vec<u8>, ExportError> {
    let (materials, per_entity) = materials_of(scene);
    let mut buffer: Vec<u8> = Vec::new();
    let mut accessors = Vec::new();
    let mut meshes = Vec::new();
    for (entity, slots) in scene.entities.iter().zip(&per_entity) {
        let mut primitives = Vec::new();
        let mut start = 0;
        while start < slots.len() {
            let slot = slots[start];
            let end = (start..slots.len())
                .find(|&i| slots[i] != slot)
                .unwrap_or(slots.len());
            let offset = buffer.len();
            let mut lo = [f32::INFINITY; 3];
            let mut hi = [f32::NEG_INFINITY; 3];
            for t in &entity.triangles[start..end] {
                for v in t.vertices {
                    let p = v.as_vec3().to_array();
                    for k in 0..3 {
                        if !p[k].is_finite() {
                            return Err(ExportError::ScaledOutOfRange {
                                scale: 1.0,
                                coordinate: v[k],
                            });
                        }
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                        buffer.extend_from_slice(&p[k].to_le_bytes());
                    }
                }
            }
            let count = 3 * (end - start);
            let accessor = accessors.len();
            accessors.push(format!(
                "{{\"bufferView\":0,\"byteOffset\":{offset},\"componentType\":5126,\"count\":{count},\
                 \"type\":\"VEC3\",\"min\":[{},{},{}],\"max\":[{},{},{}]}}",
                lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
            ));
            primitives.push(format!(
                "{{\"attributes\":{{\"POSITION\":{accessor}}},\"material\":{slot},\"mode\":4}}"
            ));
            start = end;
        }
        meshes.push(format!(
            "{{\"name\":{},\"primitives\":[{}]}}",
            json_string(&entity.name),
            primitives.join(",")
        ));
    }
    if buffer.is_empty() {
        return Err(ExportError::TooLarge {
            format: "gltf",
            detail: "the scene has no triangles".to_owned(),
        });
    }
    let nodes: Vec<String> = scene
        .entities
        .iter()
        .enumerate()
        .map(|(i, e)| format!("{{\"name\":{},\"mesh\":{i}}}", json_string(&e.name)))
        .collect();
    let material_json: Vec<String> = materials
        .iter()
        .enumerate()
        .map(|(k, m)| {
            let r = m.reflectivity;
            let e = m.emission;
            let strength = e.max_channel().max(1.0);
            let factor = e * (1.0 / strength);
            format!(
                "{{\"name\":\"material{k}\",\"pbrMetallicRoughness\":{{\"baseColorFactor\":[{},{},{},1],\
                 \"metallicFactor\":0,\"roughnessFactor\":1}},\"emissiveFactor\":[{},{},{}],\
                 \"extensions\":{{\"KHR_materials_emissive_strength\":{{\"emissiveStrength\":{strength}}}}}}}",
                r[0] as f32, r[1] as f32, r[2] as f32, factor[0] as f32, factor[1] as f32, factor[2] as f32
            )
        })
        .collect();
    let scene_nodes: Vec<String> = (0..scene.entities.len()).map(|i| i.to_string()).collect();
    let json = format!(
        "{{\"asset\":{{\"version\":\"2.0\",\"generator\":\"rrv {}\"}},\
         \"extensionsUsed\":[\"KHR_materials_emissive_strength\"],\
         \"scene\":0,\"scenes\":[{{\"nodes\":[{}]}}],\"nodes\":[{}],\"meshes\":[{}],\
         \"materials\":[{}],\"accessors\":[{}],\
         \"bufferViews\":[{{\"buffer\":0,\"byteLength\":{len},\"target\":34962}}],\
         \"buffers\":[{{\"byteLength\":{len},\"uri\":\"data:application/octet-stream;base64,{}\"}}]}}\n",
        env!("CARGO_PKG_VERSION"),
        scene_nodes.join(","),
        nodes.join(","),
        meshes.join(","),
        material_json.join(","),
        accessors.join(","),
        base64::engine::general_purpose::STANDARD.encode(&buffer),
        len = buffer.len(),
    );
    Ok(json.into_bytes())
}

/// `text` as a JSON string literal.
fn json_string(text: &str) -> String {
    let mut out = String::from("\"");
    for c in text.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => {
                let _ = write!(out, "\\u{:04x}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}
