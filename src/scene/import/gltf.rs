//! The glTF 2.0 reader, `.gltf` (JSON, buffers in data URIs or files
//! beside it) and `.glb` (binary container), through the `gltf` crate's
//! document model and validation. The `.glb` container and the accessors
//! are read here, with every length checked against the bytes there are,
//! because the crate's own readers index and subtract without checks (a
//! header declaring fewer than 12 bytes made it panic).
//!
//! What it makes of a document:
//! - The default scene (else the first; with no scene, every node that is
//!   no node's child) is walked from its root nodes, each node's matrix
//!   (or translation, rotation, scale) applied inside its parent's; a node
//!   with a mesh adds one entity, named after the node (else its mesh,
//!   else `nodes[i]`), holding the triangles of every primitive of the
//!   mesh. A mesh used by several nodes is instanced: read once, added
//!   under each node's transform. A transform with a negative determinant
//!   mirrors, and the winding is reversed so that front faces stay front.
//! - Primitives of mode triangles, triangle strip and triangle fan are
//!   read; points and lines are an error naming the primitive.
//! - Material: `baseColorFactor` (rgb) is the reflectivity, `emissiveFactor`
//!   times `KHR_materials_emissive_strength` the emission, each times the
//!   mean colour of its texture when it has one (PNG or JPEG, decoded from
//!   sRGB to linear light, averaged over the image's texels: a patch has
//!   one colour, and the UV mapping is not followed; a notice says so).
//!   A primitive without a material gets
//!   [`DEFAULT_MATERIAL`](super::DEFAULT_MATERIAL) with a notice (glTF's
//!   own default, white with reflectivity 1, would make a closed scene
//!   reflect all its light forever).
//! - Buffers: the `.glb` BIN chunk, base64 data URIs, or files relative to
//!   the document (read through [`crate::scene::files`]: under the
//!   scene's folder, regular, bounded; a URI with a scheme other than
//!   `data:` is refused by name, as for images); a buffer declaring more bytes than its source holds is
//!   refused before anything is allocated, and so is an accessor reaching
//!   past its view or a view past its buffer.

use super::error::{ImportError, Place};
use super::{check_material, read_file, Imported, DEFAULT_MATERIAL, MAX_TRIANGLES};
use crate::scene::error::{cut_to, path_shown, shown, SHOWN_DETAIL_CHARS};
use crate::scene::files::{FileAccess, FileError, Resolved, Scope};
use crate::scene::{Entity, Material, Rgb, SceneBuilder, SceneError, Triangle};
use base64::Engine as _;
use glam::{DMat4, DVec3};
use gltf::accessor::{DataType, Dimensions};
use gltf::mesh::Mode;
use std::borrow::Cow;
use std::path::Path;

/// The most nodes a scene walk visits (a node graph that is not a tree
/// could otherwise be walked exponentially often).
const MAX_NODE_VISITS: usize = 1_000_000;
/// The deepest node hierarchy read (deeper is taken for a cycle).
const MAX_NODE_DEPTH: usize = 1000;

/// Reads the glTF or GLB file at `path` (its buffer and image files from
/// its folder only, [`crate::scene::files`]).
pub fn load_gltf(path: &Path) -> Result<Imported, SceneError> {
    load_gltf_with(path, &FileAccess::default())
}

/// [`load_gltf`] with buffer and image files also admitted from the
/// folders of `access`.
pub fn load_gltf_with(path: &Path, access: &FileAccess) -> Result<Imported, SceneError> {
    let bytes = read_file(path)?;
    parse_gltf_in(&bytes, path, &access.scope(path))
}

/// Parses a glTF document (JSON or GLB bytes); `origin` names the file in
/// errors and resolves buffer files (read only from its folder).
pub fn parse_gltf(bytes: &[u8], origin: &Path) -> Result<Imported, SceneError> {
    parse_gltf_in(bytes, origin, &FileAccess::default().scope(origin))
}

/// Resolves the URI `uri` that `at` names under the rules of `scope`
/// (`what` says what it is in errors): `Ok(Err(_))` when the file cannot
/// be found, an error when the rules refuse it.
fn resolve_uri(
    scope: &Scope,
    origin: &Path,
    uri: &str,
    at: &Place,
    what: &'static str,
) -> Result<Result<Resolved, std::io::Error>, SceneError> {
    let folder = crate::scene::files::parent_of(origin);
    match scope.resolve_uri(folder, uri) {
        Ok(resolved) => Ok(Ok(resolved)),
        Err(FileError::Io { source, .. }) => Ok(Err(source)),
        Err(other) => Err(refused(at, what, uri, other)),
    }
}

fn refused(at: &Place, what: &'static str, uri: &str, source: FileError) -> SceneError {
    ImportError::Refused {
        at: at.clone(),
        what,
        reference: uri.to_owned(),
        source: Box::new(source),
    }
    .into()
}

/// [`parse_gltf`] reading the files it names under the rules of `scope`.
fn parse_gltf_in(bytes: &[u8], origin: &Path, scope: &Scope) -> Result<Imported, SceneError> {
    let file = Place::File {
        path: origin.to_owned(),
    };
    let (json, blob) = if bytes.starts_with(b"glTF") {
        split_glb(bytes, &file)?
    } else {
        (bytes, None)
    };
    let root: gltf::json::Root =
        gltf::json::deserialize::from_slice(json).map_err(|e| ImportError::Malformed {
            at: file.clone(),
            detail: format!(
                "not glTF JSON: {}",
                cut_to(&e.to_string(), SHOWN_DETAIL_CHARS)
            ),
        })?;
    check_position_indices(&root, origin)?;
    check_image_sources(&root, origin)?;
    let document = gltf::Document::from_json(root).map_err(|e| validation_error(e, origin))?;
    let buffers = load_buffers(&document, blob, origin, scope)?;
    Reader {
        origin,
        scope,
        buffers: &buffers,
        notices: Vec::new(),
        image_averages: std::collections::HashMap::new(),
    }
    .scene(&document)
}

/// Refuses a POSITION attribute naming an accessor that does not exist:
/// the `gltf` crate's validation indexes the accessors with it unchecked
/// (the mutation tests found the panic).
fn check_position_indices(root: &gltf::json::Root, origin: &Path) -> Result<(), SceneError> {
    let positions = gltf::json::validation::Checked::Valid(gltf::json::mesh::Semantic::Positions);
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            if let Some(index) = primitive.attributes.get(&positions) {
                if index.value() >= root.accessors.len() {
                    return Err(ImportError::Malformed {
                        at: at_json(
                            origin,
                            format!("meshes[{m}].primitives[{p}].attributes[\"POSITION\"]"),
                        ),
                        detail: format!(
                            "accessor {} does not exist (the file has {})",
                            index.value(),
                            root.accessors.len()
                        ),
                    }
                    .into());
                }
            }
        }
    }
    Ok(())
}

/// Refuses an image with neither a `uri` nor a `bufferView`, or with a
/// `bufferView` but no `mimeType` (glTF requires both rules): the `gltf`
/// crate's `Image::source` unwraps them unchecked (the reader fuzz found
/// the panic).
fn check_image_sources(root: &gltf::json::Root, origin: &Path) -> Result<(), SceneError> {
    for (i, image) in root.images.iter().enumerate() {
        let detail = match (&image.uri, &image.buffer_view, &image.mime_type) {
            (None, None, _) => "has neither a uri nor a bufferView",
            (_, Some(_), None) => "has a bufferView but no mimeType (glTF requires one)",
            _ => continue,
        };
        return Err(ImportError::Malformed {
            at: at_json(origin, format!("images[{i}]")),
            detail: detail.to_owned(),
        }
        .into());
    }
    Ok(())
}

fn at_json(origin: &Path, pointer: String) -> Place {
    Place::Json {
        path: origin.to_owned(),
        pointer,
    }
}

/// The first validation problem, at its JSON path.
fn validation_error(error: gltf::Error, origin: &Path) -> SceneError {
    match error {
        gltf::Error::Validation(problems) => {
            let (pointer, problem) = problems
                .into_iter()
                .next()
                .map(|(path, e)| (path.to_string(), e.to_string()))
                .unwrap_or_else(|| ("(document)".to_owned(), "invalid".to_owned()));
            ImportError::Malformed {
                at: at_json(origin, pointer),
                detail: format!("{} (glTF validation)", problem.to_lowercase()),
            }
            .into()
        }
        other => ImportError::Malformed {
            at: Place::File {
                path: origin.to_owned(),
            },
            detail: other.to_string(),
        }
        .into(),
    }
}

const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;

fn word(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

/// The JSON chunk and the BIN chunk (if any) of a `.glb` file, every
/// length checked.
fn split_glb<'b>(bytes: &'b [u8], at: &Place) -> Result<(&'b [u8], Option<&'b [u8]>), SceneError> {
    let bad = |detail: String| -> SceneError {
        ImportError::BadGlb {
            at: at.clone(),
            detail,
        }
        .into()
    };
    if bytes.len() < 12 {
        return Err(bad(format!(
            "the file is {} bytes, shorter than the 12-byte header",
            bytes.len()
        )));
    }
    let version = word(bytes, 4);
    if version != 2 {
        return Err(bad(format!(
            "container version {version}; rrv reads version 2"
        )));
    }
    let declared = word(bytes, 8) as usize;
    if declared > bytes.len() {
        return Err(bad(format!(
            "the header declares {declared} bytes, the file has {}",
            bytes.len()
        )));
    }
    if declared < 20 {
        return Err(bad(format!(
            "the header declares {declared} bytes, too few for the header and a JSON chunk"
        )));
    }
    let data = &bytes[..declared];
    let mut chunks: Vec<(u32, &[u8])> = Vec::new();
    let mut offset = 12;
    while offset < data.len() {
        let index = chunks.len();
        if data.len() - offset < 8 {
            return Err(bad(format!(
                "chunk {index} at byte {offset}: {} bytes left, too few for a chunk header",
                data.len() - offset
            )));
        }
        let length = word(data, offset) as usize;
        let kind = word(data, offset + 4);
        let start = offset + 8;
        if length > data.len() - start {
            return Err(bad(format!(
                "chunk {index} at byte {offset} declares {length} bytes, only {} remain",
                data.len() - start
            )));
        }
        chunks.push((kind, &data[start..start + length]));
        // Chunks are padded to 4 bytes.
        offset = start + length.div_ceil(4) * 4;
    }
    match chunks.first() {
        Some(&(CHUNK_JSON, json)) => {
            let bin = chunks
                .get(1)
                .filter(|(kind, _)| *kind == CHUNK_BIN)
                .map(|(_, b)| *b);
            Ok((json, bin))
        }
        Some(&(kind, _)) => Err(bad(format!(
            "chunk 0 is of type 0x{kind:08x}, not JSON (0x{CHUNK_JSON:08x})"
        ))),
        None => Err(bad("the file has no JSON chunk".to_owned())),
    }
}

/// The bytes of every buffer, each exactly its declared length.
fn load_buffers<'b>(
    document: &gltf::Document,
    blob: Option<&'b [u8]>,
    origin: &Path,
    scope: &Scope,
) -> Result<Vec<Cow<'b, [u8]>>, SceneError> {
    let folder = crate::scene::files::parent_of(origin);
    let mut buffers = Vec::new();
    for buffer in document.buffers() {
        let at = at_json(origin, format!("buffers[{}]", buffer.index()));
        let declared = buffer.length();
        let too_short = |available: usize, source_name: String| -> SceneError {
            ImportError::BufferTooShort {
                at: at.clone(),
                declared: declared as u64,
                available: available as u64,
                source_name,
            }
            .into()
        };
        let data: Cow<'b, [u8]> = match buffer.source() {
            gltf::buffer::Source::Bin => {
                let Some(blob) = blob else {
                    return Err(ImportError::Malformed {
                        at: at.clone(),
                        detail:
                            "has no uri, so it is the BIN chunk of a .glb, and the file has none"
                                .to_owned(),
                    }
                    .into());
                };
                if blob.len() < declared {
                    return Err(too_short(blob.len(), "BIN chunk".to_owned()));
                }
                Cow::Borrowed(&blob[..declared])
            }
            gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
                // Refused before decoding when it cannot hold the length.
                let payload = uri.split_once(";base64,").map_or("", |(_, p)| p);
                let at_most = payload.len() / 4 * 3 + 3;
                if at_most < declared {
                    return Err(too_short(at_most, "data URI".to_owned()));
                }
                let decoded = decode_data_uri(uri, &at)?;
                if decoded.len() < declared {
                    return Err(too_short(decoded.len(), "data URI".to_owned()));
                }
                let mut decoded = decoded;
                decoded.truncate(declared);
                Cow::Owned(decoded)
            }
            gltf::buffer::Source::Uri(uri) => {
                let missing = |file: std::path::PathBuf, source| -> SceneError {
                    ImportError::MissingFile {
                        at: at.clone(),
                        what: "buffer file",
                        file,
                        source,
                    }
                    .into()
                };
                let resolved = resolve_uri(scope, origin, uri, &at, "buffer")?
                    .map_err(|source| missing(folder.join(shown(uri)), source))?;
                let file = resolved.path.clone();
                let length = match scope.file_len(&resolved) {
                    Ok(length) => length,
                    Err(FileError::Io { source, .. }) => return Err(missing(file, source)),
                    Err(other) => return Err(refused(&at, "buffer", uri, other)),
                };
                if length < declared as u64 {
                    return Err(too_short(
                        length as usize,
                        format!("file {}", path_shown(&file)),
                    ));
                }
                let mut data = match scope.read(&resolved) {
                    Ok(data) => data,
                    Err(FileError::Io { source, .. }) => return Err(missing(file, source)),
                    Err(other) => return Err(refused(&at, "buffer", uri, other)),
                };
                if data.len() < declared {
                    return Err(too_short(data.len(), format!("file {}", path_shown(&file))));
                }
                data.truncate(declared);
                Cow::Owned(data)
            }
        };
        buffers.push(data);
    }
    Ok(buffers)
}

/// The bytes of a base64 `data:` URI (a buffer's or an image's), or an
/// error at `at` saying why there are none.
fn decode_data_uri(uri: &str, at: &Place) -> Result<Vec<u8>, SceneError> {
    let Some((_, payload)) = uri.split_once(";base64,") else {
        return Err(ImportError::Unsupported {
            at: at.clone(),
            detail: "a data URI that is not base64".to_owned(),
        }
        .into());
    };
    Ok(base64::engine::general_purpose::STANDARD
        .decode(payload.trim_end())
        .map_err(|e| ImportError::Malformed {
            at: at.clone(),
            detail: format!("its data URI is not valid base64: {e}"),
        })?)
}

/// The triangles of one mesh in its own space, with their materials.
type LocalTriangles = Vec<([DVec3; 3], Material)>;

struct Reader<'r, 'b> {
    origin: &'r Path,
    scope: &'r Scope,
    buffers: &'r [Cow<'b, [u8]>],
    notices: Vec<String>,
    /// The average colour of each image read so far, by image index.
    image_averages: std::collections::HashMap<usize, Option<Rgb>>,
}

impl Reader<'_, '_> {
    fn at(&self, pointer: String) -> Place {
        at_json(self.origin, pointer)
    }

    fn scene(mut self, document: &gltf::Document) -> Result<Imported, SceneError> {
        let roots: Vec<gltf::Node> = match document
            .default_scene()
            .or_else(|| document.scenes().next())
        {
            Some(scene) => scene.nodes().collect(),
            None => {
                let mut is_child = vec![false; document.nodes().len()];
                for node in document.nodes() {
                    for child in node.children() {
                        is_child[child.index()] = true;
                    }
                }
                document.nodes().filter(|n| !is_child[n.index()]).collect()
            }
        };
        let mut meshes: Vec<Option<LocalTriangles>> = vec![None; document.meshes().len()];
        let mut builder = SceneBuilder::for_origin(self.origin);
        let mut triangles_so_far = 0usize;
        let mut visits = 0usize;
        let mut untextured_notice = vec![false; document.materials().len()];
        let mut stack: Vec<(gltf::Node, DMat4, usize)> = roots
            .into_iter()
            .rev()
            .map(|n| (n, DMat4::IDENTITY, 0))
            .collect();
        while let Some((node, parent, depth)) = stack.pop() {
            visits += 1;
            if depth > MAX_NODE_DEPTH || visits > MAX_NODE_VISITS {
                return Err(ImportError::Malformed {
                    at: self.at(format!("nodes[{}]", node.index())),
                    detail: format!(
                        "the node hierarchy is deeper than {MAX_NODE_DEPTH} levels, has more than \
                         {MAX_NODE_VISITS} node instances, or loops back on itself"
                    ),
                }
                .into());
            }
            let local = node.transform().matrix();
            if local.iter().flatten().any(|v| !v.is_finite()) {
                return Err(ImportError::NotFinite {
                    at: self.at(format!("nodes[{}]", node.index())),
                    what: "its transform".to_owned(),
                    value: format!("{local:?}"),
                }
                .into());
            }
            let world = parent * DMat4::from_cols_array_2d(&local.map(|c| c.map(f64::from)));
            if let Some(mesh) = node.mesh() {
                if meshes[mesh.index()].is_none() {
                    meshes[mesh.index()] = Some(self.mesh(&mesh, &mut untextured_notice)?);
                }
                let local_triangles = meshes[mesh.index()].as_deref().unwrap_or_default();
                triangles_so_far = triangles_so_far.saturating_add(local_triangles.len());
                if triangles_so_far > MAX_TRIANGLES {
                    return Err(ImportError::TooManyTriangles {
                        at: Place::File {
                            path: self.origin.to_owned(),
                        },
                        limit: MAX_TRIANGLES,
                    }
                    .into());
                }
                let mirrored = world.determinant() < 0.0;
                let name = node
                    .name()
                    .or(mesh.name())
                    .map(str::to_owned)
                    .unwrap_or_else(|| format!("nodes[{}]", node.index()));
                builder.add_entity(Entity {
                    name,
                    triangles: local_triangles
                        .iter()
                        .map(|(v, material)| {
                            let [a, b, c] = v.map(|p| world.transform_point3(p));
                            Triangle {
                                vertices: if mirrored { [a, c, b] } else { [a, b, c] },
                                material: *material,
                            }
                        })
                        .collect(),
                });
            }
            let children: Vec<gltf::Node> = node.children().collect();
            for child in children.into_iter().rev() {
                stack.push((child, world, depth + 1));
            }
        }
        Ok(Imported {
            scene: builder.build()?,
            notices: self.notices,
        })
    }

    /// The material of a primitive, checked, with its notices.
    fn material(
        &mut self,
        primitive: &gltf::Primitive,
        pointer: &str,
        noticed: &mut [bool],
    ) -> Result<Material, SceneError> {
        let material = primitive.material();
        let Some(index) = material.index() else {
            self.notices.push(format!(
                "{}: has no material; it gets the default (grey, reflectivity 0.5)",
                self.at(pointer.to_owned())
            ));
            return Ok(DEFAULT_MATERIAL);
        };
        let name = material
            .name()
            .map(str::to_owned)
            .unwrap_or_else(|| format!("materials[{index}]"));
        let pbr = material.pbr_metallic_roughness();
        let base = pbr.base_color_factor();
        let strength = f64::from(material.emissive_strength().unwrap_or(1.0));
        let emissive = material.emissive_factor();
        let mut reflectivity = Rgb::new(base[0].into(), base[1].into(), base[2].into());
        let mut emission =
            Rgb::new(emissive[0].into(), emissive[1].into(), emissive[2].into()) * strength;
        let textures = [
            pbr.base_color_texture().map(|info| info.texture()),
            material.emissive_texture().map(|info| info.texture()),
        ];
        let mut averaged = false;
        if let Some(texture) = &textures[0] {
            if let Some(mean) = self.texture_average(texture)? {
                reflectivity = reflectivity.scale_by(mean);
                averaged = true;
            }
        }
        if let Some(texture) = &textures[1] {
            if let Some(mean) = self.texture_average(texture)? {
                emission = emission.scale_by(mean);
                averaged = true;
            }
        }
        let result = Material {
            reflectivity,
            emission,
            radiosity: Rgb::BLACK,
        };
        check_material(&result, &name, &self.at(format!("materials[{index}]")))?;
        if !noticed[index] && averaged {
            noticed[index] = true;
            self.notices.push(format!(
                "{}: material \"{}\" is textured; each factor is multiplied by the mean \
                 colour of its texture (over the image, not over the surface's UV mapping): \
                 reflectivity {:.4},{:.4},{:.4}, emission {:.4},{:.4},{:.4}",
                self.at(format!("materials[{index}]")),
                shown(&name),
                reflectivity[0],
                reflectivity[1],
                reflectivity[2],
                emission[0],
                emission[1],
                emission[2]
            ));
        }
        Ok(result)
    }

    fn mesh(
        &mut self,
        mesh: &gltf::Mesh,
        noticed: &mut [bool],
    ) -> Result<LocalTriangles, SceneError> {
        let mut out = Vec::new();
        for primitive in mesh.primitives() {
            let pointer = format!("meshes[{}].primitives[{}]", mesh.index(), primitive.index());
            let mode = primitive.mode();
            if !matches!(
                mode,
                Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
            ) {
                return Err(ImportError::Unsupported {
                    at: self.at(pointer),
                    detail: format!(
                        "primitive mode {mode:?} (rrv reads triangles, triangle strips and fans)"
                    ),
                }
                .into());
            }
            let material = self.material(&primitive, &pointer, noticed)?;
            let Some(positions) = primitive.get(&gltf::Semantic::Positions) else {
                return Err(ImportError::Malformed {
                    at: self.at(pointer),
                    detail: "has no POSITION attribute".to_owned(),
                }
                .into());
            };
            let positions = self.positions(&positions)?;
            let indices: Vec<u32> = match primitive.indices() {
                Some(accessor) => self.indices(&accessor)?,
                None => (0..positions.len() as u32).collect(),
            };
            if let Some(&bad) = indices.iter().find(|&&i| i as usize >= positions.len()) {
                return Err(ImportError::IndexOutOfRange {
                    at: self.at(format!("{pointer}.indices")),
                    index: bad.into(),
                    count: positions.len(),
                    scope: "in this primitive's POSITION accessor",
                }
                .into());
            }
            let corner = |i: usize| positions[indices[i] as usize];
            let n = indices.len();
            match mode {
                Mode::Triangles => {
                    for t in 0..n / 3 {
                        out.push((
                            [corner(3 * t), corner(3 * t + 1), corner(3 * t + 2)],
                            material,
                        ));
                    }
                }
                Mode::TriangleStrip => {
                    for i in 0..n.saturating_sub(2) {
                        let (b, c) = if i % 2 == 0 {
                            (i + 1, i + 2)
                        } else {
                            (i + 2, i + 1)
                        };
                        out.push(([corner(i), corner(b), corner(c)], material));
                    }
                }
                _ => {
                    for i in 1..n.saturating_sub(1) {
                        out.push(([corner(0), corner(i), corner(i + 1)], material));
                    }
                }
            }
            if out.len() > MAX_TRIANGLES {
                return Err(ImportError::TooManyTriangles {
                    at: self.at(pointer),
                    limit: MAX_TRIANGLES,
                }
                .into());
            }
        }
        Ok(out)
    }

    /// The bytes of buffer view `view`, checked to lie inside its buffer.
    fn view_bytes(&self, view: &gltf::buffer::View) -> Result<&[u8], SceneError> {
        let data: &[u8] = &self.buffers[view.buffer().index()];
        let view_end = view.offset().checked_add(view.length());
        view_end
            .and_then(|end| data.get(view.offset()..end))
            .ok_or_else(|| {
                ImportError::Malformed {
                    at: self.at(format!("bufferViews[{}]", view.index())),
                    detail: format!(
                        "bytes {}..+{} lie outside buffers[{}] ({} bytes)",
                        view.offset(),
                        view.length(),
                        view.buffer().index(),
                        data.len()
                    ),
                }
                .into()
            })
    }

    /// The mean colour of the image of `texture` ([`super::texture`]),
    /// computed once per image; `None`, with a notice, when the image
    /// cannot be read or decoded (the factor alone then counts).
    fn texture_average(&mut self, texture: &gltf::Texture) -> Result<Option<Rgb>, SceneError> {
        let image = texture.source();
        if let Some(average) = self.image_averages.get(&image.index()) {
            return Ok(*average);
        }
        let at = self.at(format!("images[{}]", image.index()));
        let read: Result<(Cow<[u8]>, Option<&str>), String> = match image.source() {
            gltf::image::Source::View { view, mime_type } => {
                Ok((Cow::Borrowed(self.view_bytes(&view)?), Some(mime_type)))
            }
            gltf::image::Source::Uri { uri, mime_type } if uri.starts_with("data:") => {
                Ok((Cow::Owned(decode_data_uri(uri, &at)?), mime_type))
            }
            gltf::image::Source::Uri { uri, mime_type } => {
                // Not found or unreadable: a notice; refused by the file
                // rules: an error.
                let folder = crate::scene::files::parent_of(self.origin);
                match resolve_uri(self.scope, self.origin, uri, &at, "image")? {
                    Err(e) => Err(format!(
                        "image file {} cannot be read: {e}",
                        path_shown(&folder.join(shown(uri)))
                    )),
                    Ok(resolved) => match self.scope.read(&resolved) {
                        Ok(bytes) => Ok((Cow::Owned(bytes), mime_type)),
                        Err(FileError::Io { source, .. }) => Err(format!(
                            "image file {} cannot be read: {source}",
                            path_shown(&resolved.path)
                        )),
                        Err(other) => return Err(refused(&at, "image", uri, other)),
                    },
                }
            }
        };
        let average = read.and_then(|(bytes, mime_type)| {
            super::texture::mean_colour(&bytes, mime_type).map_err(|e| e.to_string())
        });
        let average = match average {
            Ok(average) => Some(average),
            Err(why) => {
                self.notices.push(format!(
                    "{at}: {why}; the materials using it get their factors alone"
                ));
                None
            }
        };
        self.image_averages.insert(image.index(), average);
        Ok(average)
    }

    /// The bytes of each element of `accessor` (a slice per element),
    /// every offset checked against its view and buffer.
    fn elements(&self, accessor: &gltf::Accessor) -> Result<Vec<&[u8]>, SceneError> {
        let pointer = format!("accessors[{}]", accessor.index());
        if accessor.sparse().is_some() {
            return Err(ImportError::Unsupported {
                at: self.at(pointer),
                detail: "a sparse accessor".to_owned(),
            }
            .into());
        }
        let Some(view) = accessor.view() else {
            return Err(ImportError::Unsupported {
                at: self.at(pointer),
                detail: "an accessor without a buffer view".to_owned(),
            }
            .into());
        };
        let view_bytes = self.view_bytes(&view)?;
        let size = accessor.size();
        let stride = view.stride().unwrap_or(size);
        let count = accessor.count();
        if count == 0 {
            return Ok(Vec::new());
        }
        let end = stride
            .checked_mul(count - 1)
            .and_then(|s| s.checked_add(size))
            .and_then(|s| s.checked_add(accessor.offset()));
        if stride < size || end.is_none_or(|end| end > view_bytes.len()) {
            return Err(ImportError::Malformed {
                at: self.at(pointer),
                detail: format!(
                    "{count} elements of {size} bytes every {stride} bytes from byte {} do not \
                     fit bufferViews[{}] ({} bytes)",
                    accessor.offset(),
                    view.index(),
                    view_bytes.len()
                ),
            }
            .into());
        }
        let first = accessor.offset();
        Ok((0..count)
            .map(|i| &view_bytes[first + i * stride..first + i * stride + size])
            .collect())
    }

    fn positions(&self, accessor: &gltf::Accessor) -> Result<Vec<DVec3>, SceneError> {
        let pointer = format!("accessors[{}]", accessor.index());
        if accessor.data_type() != DataType::F32 || accessor.dimensions() != Dimensions::Vec3 {
            return Err(ImportError::Unsupported {
                at: self.at(pointer),
                detail: format!(
                    "POSITION as {:?} {:?} (glTF positions are float VEC3)",
                    accessor.data_type(),
                    accessor.dimensions()
                ),
            }
            .into());
        }
        let f = |b: &[u8], k: usize| {
            f32::from_le_bytes([b[4 * k], b[4 * k + 1], b[4 * k + 2], b[4 * k + 3]])
        };
        // Sized from the checked elements, never from the declared count.
        let elements = self.elements(accessor)?;
        let mut out = Vec::with_capacity(elements.len());
        for (i, bytes) in elements.into_iter().enumerate() {
            let p = [f(bytes, 0), f(bytes, 1), f(bytes, 2)];
            if p.iter().any(|c| !c.is_finite()) {
                return Err(ImportError::NotFinite {
                    at: self.at(pointer),
                    what: format!("POSITION of vertex {i}"),
                    value: format!("{},{},{}", p[0], p[1], p[2]),
                }
                .into());
            }
            out.push(DVec3::new(p[0].into(), p[1].into(), p[2].into()));
        }
        Ok(out)
    }

    fn indices(&self, accessor: &gltf::Accessor) -> Result<Vec<u32>, SceneError> {
        let read: fn(&[u8]) -> u32 = match (accessor.data_type(), accessor.dimensions()) {
            (DataType::U8, Dimensions::Scalar) => |b| b[0].into(),
            (DataType::U16, Dimensions::Scalar) => |b| u16::from_le_bytes([b[0], b[1]]).into(),
            (DataType::U32, Dimensions::Scalar) => |b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            (data_type, dimensions) => {
                return Err(ImportError::Unsupported {
                    at: self.at(format!("accessors[{}]", accessor.index())),
                    detail: format!(
                    "indices as {data_type:?} {dimensions:?} (glTF indices are unsigned scalars)"
                ),
                }
                .into())
            }
        };
        Ok(self.elements(accessor)?.into_iter().map(read).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Little-endian bytes of f32 positions then u16 indices (padded to 4).
    fn buffer(positions: &[[f32; 3]], indices: &[u16]) -> Vec<u8> {
        let mut out: Vec<u8> = positions
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        out.extend(indices.iter().flat_map(|i| i.to_le_bytes()));
        while !out.len().is_multiple_of(4) {
            out.push(0);
        }
        out
    }

    const TRIANGLE: [[f32; 3]; 3] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];

    /// A document with one mesh of one indexed primitive over `positions`,
    /// the nodes and materials given as JSON, the buffer as a data URI.
    fn document(positions: &[[f32; 3]], indices: &[u16], nodes: &str, extra: &str) -> String {
        let data = buffer(positions, indices);
        let p = positions.len() * 12;
        format!(
            r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],
            "nodes":{nodes},
            "meshes":[{{"name":"tri","primitives":[{{"attributes":{{"POSITION":0}},"indices":1,"material":0{extra}}}]}}],
            "materials":[{{"name":"white","pbrMetallicRoughness":{{"baseColorFactor":[0.5,0.25,0.75,1]}},
              "emissiveFactor":[1,0.5,0],"extensions":{{"KHR_materials_emissive_strength":{{"emissiveStrength":4}}}}}}],
            "accessors":[{{"bufferView":0,"componentType":5126,"count":{},"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
                         {{"bufferView":1,"componentType":5123,"count":{},"type":"SCALAR"}}],
            "bufferViews":[{{"buffer":0,"byteLength":{p}}},{{"buffer":0,"byteOffset":{p},"byteLength":{}}}],
            "buffers":[{{"byteLength":{},"uri":"data:application/octet-stream;base64,{}"}}]}}"#,
            positions.len(),
            indices.len(),
            indices.len() * 2,
            data.len(),
            base64::engine::general_purpose::STANDARD.encode(&data)
        )
    }

    fn parse(text: &str) -> Result<Imported, SceneError> {
        parse_gltf(text.as_bytes(), Path::new("t.gltf"))
    }

    fn error(text: &str) -> String {
        parse(text).unwrap_err().to_string()
    }

    #[test]
    fn nodes_instance_meshes_under_their_transforms_and_mirrors_keep_the_front() {
        let nodes = r#"[{"name":"parent","scale":[2,2,2],"children":[1,2]},
            {"name":"moved","translation":[10,0,0],"mesh":0},
            {"mesh":0,"scale":[-1,1,1]}]"#;
        let imported = parse(&document(&TRIANGLE, &[0, 1, 2], nodes, "")).unwrap();
        let scene = &imported.scene;
        let names: Vec<&str> = scene.entities.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["moved", "tri"]);
        let moved = scene.entities[0].triangles[0].vertices;
        assert_eq!(
            moved,
            [
                DVec3::new(20.0, 0.0, 0.0),
                DVec3::new(22.0, 0.0, 0.0),
                DVec3::new(20.0, 2.0, 0.0)
            ]
        );
        let mirrored = scene.entities[1].triangles[0].vertices;
        let normal = (mirrored[1] - mirrored[0]).cross(mirrored[2] - mirrored[0]);
        assert!(normal.z > 0.0, "{mirrored:?}");
        assert_eq!(mirrored[2], DVec3::new(-2.0, 0.0, 0.0));
        let m = scene.entities[0].triangles[0].material;
        assert_eq!(m.reflectivity, Rgb::new(0.5, 0.25, 0.75));
        assert_eq!(m.emission, Rgb::new(4.0, 2.0, 0.0));
        assert!(imported.notices.is_empty(), "{:?}", imported.notices);
    }

    #[test]
    fn strips_and_fans_are_cut_as_the_specification_says() {
        let square = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.0],
        ];
        let strip = parse(&document(
            &square,
            &[0, 1, 2, 3],
            r#"[{"mesh":0}]"#,
            r#","mode":5"#,
        ))
        .unwrap();
        let t = &strip.scene.entities[0].triangles;
        assert_eq!(t.len(), 2);
        for tri in t {
            let v = tri.vertices;
            assert!((v[1] - v[0]).cross(v[2] - v[0]).z > 0.0, "{v:?}");
        }
        let fan = parse(&document(
            &square,
            &[0, 1, 3, 2],
            r#"[{"mesh":0}]"#,
            r#","mode":6"#,
        ))
        .unwrap();
        assert_eq!(fan.scene.triangle_count(), 2);
        assert!(
            (fan.scene.entities[0]
                .triangles
                .iter()
                .map(|t| t.area())
                .sum::<f64>()
                - 1.0)
                .abs()
                < 1e-12
        );
    }

    #[test]
    fn errors_name_the_json_path_and_the_problem() {
        let one = r#"[{"mesh":0}]"#;
        let lines = error(&document(&TRIANGLE, &[0, 1, 2], one, r#","mode":1"#));
        assert!(
            lines.starts_with("t.gltf: meshes[0].primitives[0]: primitive mode Lines"),
            "{lines}"
        );
        assert!(lines.ends_with("is not supported"), "{lines}");
        let out_of_range = error(&document(&TRIANGLE, &[0, 1, 7], one, ""));
        assert!(
            out_of_range.starts_with("t.gltf: meshes[0].primitives[0].indices: vertex index 7 is out of range (the file has 3 vertices"),
            "{out_of_range}"
        );
        let nan = error(&document(
            &[[0.0; 3], [f32::NAN, 0.0, 0.0], [0.0, 1.0, 0.0]],
            &[0, 1, 2],
            one,
            "",
        ));
        assert!(
            nan.starts_with("t.gltf: accessors[0]: POSITION of vertex 1 is not finite: NaN,0,0"),
            "{nan}"
        );
        let huge = document(&TRIANGLE, &[0, 1, 2], one, "")
            .replace("\"byteLength\":44,", "\"byteLength\":2147483648,");
        let huge = error(&huge);
        assert!(
            huge.starts_with(
                "t.gltf: buffers[0]: declares 2147483648 bytes, but its data URI holds only"
            ),
            "{huge}"
        );
        let bright = error(
            &document(&TRIANGLE, &[0, 1, 2], one, "")
                .replace("[0.5,0.25,0.75,1]", "[1.5,0.25,0.75,1]"),
        );
        assert!(
            bright
                .starts_with("t.gltf: materials[0]: reflectivity of material \"white\" is above 1"),
            "{bright}"
        );
        let dangling = error(&document(&TRIANGLE, &[0, 1, 2], r#"[{"mesh":3}]"#, ""));
        assert!(
            dangling.starts_with("t.gltf: nodes[0].mesh: "),
            "{dangling}"
        );
        let cycle = error(&document(
            &TRIANGLE,
            &[0, 1, 2],
            r#"[{"mesh":0,"children":[1]},{"children":[0]}]"#,
            "",
        ));
        assert!(
            cycle.contains("nodes[") && cycle.contains("loops back on itself"),
            "{cycle}"
        );
        let no_accessor = error(
            &document(&TRIANGLE, &[0, 1, 2], one, "").replace("\"POSITION\":0", "\"POSITION\":9"),
        );
        assert!(
            no_accessor.starts_with(
                "t.gltf: meshes[0].primitives[0].attributes[\"POSITION\"]: accessor 9 does not exist"
            ),
            "{no_accessor}"
        );
        let not_json = error("{\"asset\": ");
        assert!(not_json.starts_with("t.gltf: not glTF JSON"), "{not_json}");
    }

    /// `document` with a base colour texture whose image has `uri`.
    fn textured(uri: &str) -> String {
        document(&TRIANGLE, &[0, 1, 2], r#"[{"mesh":0}]"#, "")
            .replace(
                r#""baseColorFactor":[0.5,0.25,0.75,1]"#,
                r#""baseColorFactor":[0.5,0.25,0.75,1],"baseColorTexture":{"index":0}"#,
            )
            .replace(
                r#""accessors":"#,
                &format!(
                    r#""textures":[{{"source":0}}],"images":[{{"uri":"{uri}"}}],"accessors":"#
                ),
            )
    }

    /// A PNG of 2 x 2 sRGB texels: red, green, blue and mid grey.
    fn four_texel_png() -> Vec<u8> {
        let texels = vec![255, 0, 0, 0, 255, 0, 0, 0, 255, 128, 128, 128];
        crate::scene::import::texture::tests::encoded(2, 2, texels, image::ImageFormat::Png)
    }

    #[test]
    fn a_base_colour_texture_multiplies_the_factor_by_its_mean_in_linear_light() {
        let png = base64::engine::general_purpose::STANDARD.encode(four_texel_png());
        let imported = parse(&textured(&format!("data:image/png;base64,{png}"))).unwrap();
        // sRGB 128 is 0.2158605 in linear light; each channel has one
        // full texel, one grey and two black.
        let grey = ((128.0 / 255.0 + 0.055) / 1.055f64).powf(2.4);
        let mean = (1.0 + grey) / 4.0;
        let material = imported.scene.entities[0].triangles[0].material;
        for (channel, factor) in [0.5, 0.25, 0.75].into_iter().enumerate() {
            approx::assert_relative_eq!(
                material.reflectivity[channel],
                factor * mean,
                max_relative = 1e-5
            );
        }
        // The emission has no texture: its factor alone.
        assert_eq!(material.emission, Rgb::new(4.0, 2.0, 0.0));
        assert_eq!(imported.notices.len(), 1, "{:?}", imported.notices);
        assert!(
            imported.notices[0].starts_with("t.gltf: materials[0]: material \"white\" is textured"),
            "{:?}",
            imported.notices
        );
    }

    #[test]
    fn texture_images_that_cannot_be_read_leave_the_factor_with_a_notice_naming_the_image() {
        let garbage = base64::engine::general_purpose::STANDARD.encode(b"not an image at all");
        for (uri, why) in [
            (
                "missing.png".to_owned(),
                "image file missing.png cannot be read",
            ),
            (
                format!("data:image/png;base64,{garbage}"),
                "not a PNG or JPEG image",
            ),
        ] {
            let imported = parse(&textured(&uri)).unwrap();
            let material = imported.scene.entities[0].triangles[0].material;
            assert_eq!(material.reflectivity, Rgb::new(0.5, 0.25, 0.75));
            assert_eq!(imported.notices.len(), 1, "{:?}", imported.notices);
            let notice = &imported.notices[0];
            assert!(
                notice.starts_with(&format!("t.gltf: images[0]: {why}")),
                "{notice}"
            );
            assert!(
                notice.ends_with("the materials using it get their factors alone"),
                "{notice}"
            );
        }
    }

    #[test]
    fn a_missing_material_gets_the_default_with_a_notice() {
        let text =
            document(&TRIANGLE, &[0, 1, 2], r#"[{"mesh":0}]"#, "").replace(",\"material\":0", "");
        let imported = parse(&text).unwrap();
        assert_eq!(
            imported.scene.entities[0].triangles[0].material,
            DEFAULT_MATERIAL
        );
        assert_eq!(
            imported.notices,
            ["t.gltf: meshes[0].primitives[0]: has no material; it gets the default (grey, reflectivity 0.5)"]
        );
    }

    /// The `.glb` container of `json` and `bin`, lengths as given.
    fn glb(json: &[u8], bin: &[u8]) -> Vec<u8> {
        let mut json = json.to_vec();
        while !json.len().is_multiple_of(4) {
            json.push(b' ');
        }
        let mut out = b"glTF".to_vec();
        out.extend(2u32.to_le_bytes());
        out.extend(((12 + 8 + json.len() + 8 + bin.len()) as u32).to_le_bytes());
        out.extend((json.len() as u32).to_le_bytes());
        out.extend(CHUNK_JSON.to_le_bytes());
        out.extend(&json);
        out.extend((bin.len() as u32).to_le_bytes());
        out.extend(CHUNK_BIN.to_le_bytes());
        out.extend(bin);
        out
    }

    #[test]
    fn glb_files_are_read_and_bad_chunks_named() {
        let bin = buffer(&TRIANGLE, &[0, 1, 2]);
        let json = format!(
            r#"{{"asset":{{"version":"2.0"}},"nodes":[{{"mesh":0}}],
            "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1}}]}}],
            "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
                         {{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}}],
            "bufferViews":[{{"buffer":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":6}}],
            "buffers":[{{"byteLength":{}}}]}}"#,
            bin.len()
        );
        let file = glb(json.as_bytes(), &bin);
        let scene = parse_gltf(&file, Path::new("t.glb")).unwrap().scene;
        assert_eq!(scene.entities[0].name, "nodes[0]");
        assert_eq!(scene.entities[0].triangles[0].vertices[2], DVec3::Y);
        let glb_error = |bytes: &[u8]| {
            parse_gltf(bytes, Path::new("t.glb"))
                .unwrap_err()
                .to_string()
        };
        let mut short_length = file.clone();
        short_length[8..12].copy_from_slice(&4u32.to_le_bytes());
        assert!(
            glb_error(&short_length).contains("header declares 4 bytes, too few"),
            "{}",
            glb_error(&short_length)
        );
        let mut long_chunk = file.clone();
        long_chunk[12..16].copy_from_slice(&100_000u32.to_le_bytes());
        let e = glb_error(&long_chunk);
        assert!(e.starts_with("t.glb: not a valid binary glTF (.glb): chunk 0 at byte 12 declares 100000 bytes, only"), "{e}");
        let mut not_json = file.clone();
        not_json[16..20].copy_from_slice(&CHUNK_BIN.to_le_bytes());
        assert!(glb_error(&not_json).contains("chunk 0 is of type 0x004e4942, not JSON"));
        let big_bin = glb(
            json.replace(
                &format!("\"byteLength\":{}}}", bin.len()),
                "\"byteLength\":2147483648}",
            )
            .as_bytes(),
            &bin,
        );
        let e = glb_error(&big_bin);
        assert!(
            e.starts_with(
                "t.glb: buffers[0]: declares 2147483648 bytes, but its BIN chunk holds only 44"
            ),
            "{e}"
        );
        assert!(glb_error(&file[..10]).contains("shorter than the 12-byte header"));
    }
}
