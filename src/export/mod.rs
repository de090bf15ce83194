//! Export of a lit mesh to the formats other tools read: PLY, OBJ and
//! glTF 2.0 (`.gltf` with an embedded buffer, or `.glb`), with radiosity as
//! vertex colours.
//!
//! The path is the same for every format: per-patch radiosity becomes a
//! [`ColoredMesh`](crate::mesh::vertex_colors::ColoredMesh) (interpolated
//! by default, flat or two-level on request), the shared tone mapping
//! (exposure, then clamping or scaling to the brightest patch) brings it
//! into linear [0, 1], positions are scaled to the receiving tool's units,
//! and a format module encodes the result in memory. Colour encodings
//! follow each format's convention: glTF's `COLOR_0` is linear; 8-bit PLY
//! colours and OBJ's `v x y z r g b` colours are sRGB-encoded display
//! values (what MeshLab and Blender show); PLY float colours are linear.
//! rrv scenes are y up and right-handed like glTF, so axes are kept; the
//! scale factor converts scene units to metres (or whatever the receiver
//! expects). The bytes then go to a temporary file in the destination's
//! folder that is renamed over the destination, so a failure never leaves
//! half a file behind.
//!
//! [`materials`] writes a scene's materials instead of its radiosity (OBJ
//! with MTL, glTF): the scene as input for rrv or another tool.

pub mod gltf;
pub mod materials;
pub mod obj;
pub mod ply;

use crate::mesh::vertex_colors::{
    colored_mesh, ColorMode, VertexColorError, VertexColorOptions, DEFAULT_CREASE_ANGLE_DEGREES,
};
use crate::mesh::Mesh;
use crate::render::tone::{ToneMap, ToneScale};
use crate::scene::Rgb;
use std::ops::Range;
use std::path::{Path, PathBuf};

/// The file formats `rrv export` writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ExportFormat {
    /// Stanford PLY (ASCII or binary little-endian, see [`PlyEncoding`]).
    Ply,
    /// Wavefront OBJ with `v x y z r g b` vertex colours, no material file.
    Obj,
    /// glTF 2.0 JSON with the buffer embedded as a base64 data URI.
    Gltf,
    /// Binary glTF 2.0 (one `.glb` container).
    Glb,
}

impl ExportFormat {
    /// The format named by a path's extension (`ply`, `obj`, `gltf`, `glb`,
    /// any case).
    pub fn from_path(path: &Path) -> Result<ExportFormat, ExportError> {
        let extension = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match extension.as_deref() {
            Some("ply") => Ok(ExportFormat::Ply),
            Some("obj") => Ok(ExportFormat::Obj),
            Some("gltf") => Ok(ExportFormat::Gltf),
            Some("glb") => Ok(ExportFormat::Glb),
            _ => Err(ExportError::UnknownFormat {
                path: path.to_owned(),
            }),
        }
    }
}

/// How a PLY file stores its data.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum PlyEncoding {
    /// Text, one element per line.
    Ascii,
    /// Little-endian binary (compact; the default).
    #[default]
    BinaryLittleEndian,
}

/// How a PLY file stores vertex colours.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum PlyColorType {
    /// `uchar red green blue`, sRGB-encoded 0..255 (what most tools expect).
    #[default]
    UChar,
    /// `float red green blue`, linear in [0, 1].
    Float,
}

/// Everything that decides how a mesh is exported, besides the path.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct ExportOptions {
    /// Flat, interpolated or two-level colours.
    pub colors: ColorMode,
    /// Crease angle for interpolation, degrees.
    pub crease_angle_degrees: f64,
    /// Exposure applied before clamping.
    pub exposure: f64,
    /// Clamp, or scale to the brightest patch first.
    pub tone_scale: ToneScale,
    /// Factor from scene units to output units (positions are multiplied).
    pub scale: f64,
    /// PLY only: text or binary.
    pub ply_encoding: PlyEncoding,
    /// PLY only: 8-bit sRGB or linear float colours.
    pub ply_color_type: PlyColorType,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            colors: ColorMode::Interpolated,
            crease_angle_degrees: DEFAULT_CREASE_ANGLE_DEGREES,
            exposure: 1.0,
            tone_scale: ToneScale::Clamp,
            scale: 1.0,
            ply_encoding: PlyEncoding::BinaryLittleEndian,
            ply_color_type: PlyColorType::UChar,
        }
    }
}

with_setters!(ExportOptions {
    with_colors => colors: ColorMode,
    with_crease_angle_degrees => crease_angle_degrees: f64,
    with_exposure => exposure: f64,
    with_tone_scale => tone_scale: ToneScale,
    with_scale => scale: f64,
    with_ply_encoding => ply_encoding: PlyEncoding,
    with_ply_color_type => ply_color_type: PlyColorType,
});

/// What can go wrong when exporting.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// The output's extension names no format rrv writes.
    #[error("{path}: unknown export format (use .ply, .obj, .gltf or .glb)")]
    UnknownFormat {
        /// The output path.
        path: PathBuf,
    },
    /// The colours could not be computed.
    #[error(transparent)]
    Colors(#[from] VertexColorError),
    /// The unit scale is not a positive finite number.
    #[error("scale must be a positive finite number, got {0}")]
    Scale(f64),
    /// The scale puts vertices where a 32-bit float (every format's
    /// coordinate type) is infinite.
    #[error("scale {scale} puts a vertex at {coordinate:e} (a scene coordinate times the scale), beyond the largest 32-bit float coordinate (3.4e38) the exported files hold")]
    ScaledOutOfRange {
        /// The scale asked for.
        scale: f64,
        /// The first scaled coordinate out of range.
        coordinate: f64,
    },
    /// The output could not be written.
    #[error("cannot write {path}")]
    Io {
        /// The output path.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The mesh is too large for the format (glTF binary is limited to 4 GiB).
    #[error("the mesh is too large for {format}: {detail}")]
    TooLarge {
        /// The format.
        format: &'static str,
        /// What overflowed.
        detail: String,
    },
    /// The glTF JSON could not be serialized.
    #[error("glTF serialization failed")]
    Json(#[from] gltf_json::Error),
}

/// A named part of a [`DisplayMesh`] (one entity of the scene).
#[derive(Clone, Debug, PartialEq)]
pub struct DisplayGroup {
    /// The entity's name.
    pub name: String,
    /// Its vertices; its triangles use no others.
    pub vertices: Range<u32>,
    /// Its triangles.
    pub triangles: Range<u32>,
}

/// The mesh as written: output-unit positions, tone-mapped linear colours
/// in [0, 1], triangles indexing the whole vertex list, and the entity
/// groups.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DisplayMesh {
    /// Positions in output units.
    pub positions: Vec<[f32; 3]>,
    /// Linear display colours in [0, 1].
    pub colors: Vec<[f32; 3]>,
    /// Triangles as indices into `positions`.
    pub triangles: Vec<[u32; 3]>,
    /// One group per entity (entities with no patches included, empty).
    pub groups: Vec<DisplayGroup>,
}

/// Per-patch radiosity for export when no solution is given separately:
/// each patch's `radiosity` attribute, or its emission where that is larger
/// (the 2007 program's starting value, so an unsolved scene still shows its
/// lights).
pub fn patch_radiosity(mesh: &Mesh) -> Vec<Rgb> {
    mesh.patches()
        .iter()
        .map(|p| p.material.radiosity.max(p.material.emission))
        .collect()
}

/// The mesh with tone-mapped colours and scaled positions.
pub fn display_mesh(
    mesh: &Mesh,
    radiosity: &[Rgb],
    options: &ExportOptions,
) -> Result<DisplayMesh, ExportError> {
    if !options.scale.is_finite() || options.scale <= 0.0 {
        return Err(ExportError::Scale(options.scale));
    }
    let colored = colored_mesh(
        mesh,
        radiosity,
        options.colors,
        &VertexColorOptions {
            crease_angle_degrees: options.crease_angle_degrees,
        },
    )?;
    let tone = ToneMap::new(options.exposure, options.tone_scale, radiosity)?;
    let positions: Vec<[f32; 3]> = colored
        .positions
        .iter()
        .map(|p| (*p * options.scale).as_vec3().to_array())
        .collect();
    if let Some(p) = positions
        .iter()
        .position(|p| p.iter().any(|c| !c.is_finite()))
    {
        let scaled = colored.positions[p] * options.scale;
        let coordinate =
            scaled.to_array().into_iter().fold(
                0.0,
                |m: f64, c| {
                    if m.abs() >= c.abs() {
                        m
                    } else {
                        c
                    }
                },
            );
        return Err(ExportError::ScaledOutOfRange {
            scale: options.scale,
            coordinate,
        });
    }
    let groups = mesh
        .entity_names()
        .iter()
        .zip(
            colored
                .entity_vertex_ranges
                .iter()
                .zip(&colored.entity_triangle_ranges),
        )
        .map(|(name, (v, t))| DisplayGroup {
            name: name.clone(),
            vertices: v.clone(),
            triangles: t.clone(),
        })
        .collect();
    Ok(DisplayMesh {
        positions,
        colors: colored
            .colors
            .iter()
            .map(|&c| tone.apply(c).map(|v| v as f32))
            .collect(),
        triangles: colored.triangles,
        groups,
    })
}

/// The file's bytes for `format`.
pub fn encode(
    display: &DisplayMesh,
    format: ExportFormat,
    options: &ExportOptions,
) -> Result<Vec<u8>, ExportError> {
    match format {
        ExportFormat::Ply => Ok(ply::encode(
            display,
            options.ply_encoding,
            options.ply_color_type,
        )),
        ExportFormat::Obj => Ok(obj::encode(display)),
        ExportFormat::Gltf => gltf::encode_gltf(display),
        ExportFormat::Glb => gltf::encode_glb(display),
    }
}

/// Writes `bytes` to `path` through a temporary file in the same folder
/// and a rename: either the whole file appears or nothing changes.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    crate::atomic_file::write_atomically(path, |out| out.write_all(bytes)).map_err(|source| {
        ExportError::Io {
            path: path.to_owned(),
            source,
        }
    })
}

/// What an export wrote.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ExportSummary {
    /// The format chosen from the path.
    pub format: ExportFormat,
    /// Vertices written.
    pub vertices: usize,
    /// Triangles written.
    pub triangles: usize,
    /// Size of the file in bytes.
    pub bytes: usize,
}

/// Exports `mesh` lit by `radiosity` (one value per patch) to `path`, in
/// the format its extension names.
pub fn export(
    mesh: &Mesh,
    radiosity: &[Rgb],
    path: &Path,
    options: &ExportOptions,
) -> Result<ExportSummary, ExportError> {
    let format = ExportFormat::from_path(path)?;
    let display = display_mesh(mesh, radiosity, options)?;
    let bytes = encode(&display, format, options)?;
    write_atomically(path, &bytes)?;
    Ok(ExportSummary {
        format,
        vertices: display.positions.len(),
        triangles: display.triangles.len(),
        bytes: bytes.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::divide;
    use crate::scene::{shapes, Material};

    #[test]
    fn formats_come_from_extensions() {
        assert_eq!(
            ExportFormat::from_path(Path::new("a/b.PLY")).unwrap(),
            ExportFormat::Ply
        );
        assert_eq!(
            ExportFormat::from_path(Path::new("x.glb")).unwrap(),
            ExportFormat::Glb
        );
        let e = ExportFormat::from_path(Path::new("x.stl")).unwrap_err();
        assert!(e.to_string().contains("x.stl"), "{e}");
    }

    #[test]
    fn display_mesh_scales_and_tone_maps() {
        let scene = shapes::parallel_squares(1.0, 2.0, Material::default());
        let mesh = divide(&scene, f64::INFINITY).unwrap();
        let b: Vec<Rgb> = (0..mesh.patch_count())
            .map(|i| Rgb::splat(i as f64))
            .collect();
        let options = ExportOptions {
            colors: ColorMode::Flat,
            scale: 0.5,
            tone_scale: ToneScale::Brightest,
            ..ExportOptions::default()
        };
        let d = display_mesh(&mesh, &b, &options).unwrap();
        let brightest = (mesh.patch_count() - 1) as f32;
        for (t, tri) in d.triangles.iter().enumerate() {
            let patch = &mesh.patches()[t];
            for (k, &v) in tri.iter().enumerate() {
                let expected = (patch.vertices[k] * 0.5).as_vec3().to_array();
                assert_eq!(d.positions[v as usize], expected);
                assert_eq!(d.colors[v as usize], [t as f32 / brightest; 3]);
            }
        }
        assert_eq!(d.groups.len(), mesh.entity_names().len());
        let bad = ExportOptions {
            scale: 0.0,
            ..ExportOptions::default()
        };
        assert!(matches!(
            display_mesh(&mesh, &b, &bad),
            Err(ExportError::Scale(_))
        ));
    }

    /// `--scale 1e308` once wrote inf coordinates into OBJ, PLY and glTF
    /// (the glTF accessor got null bounds).
    #[test]
    fn a_scale_beyond_32_bit_floats_is_refused() {
        let scene = shapes::parallel_squares(1.0, 2.0, Material::default());
        let mesh = divide(&scene, f64::INFINITY).unwrap();
        let b = vec![Rgb::splat(1.0); mesh.patch_count()];
        for scale in [1e308, 1e39] {
            let huge = ExportOptions {
                scale,
                ..ExportOptions::default()
            };
            let e = display_mesh(&mesh, &b, &huge).unwrap_err();
            assert!(
                matches!(e, ExportError::ScaledOutOfRange { .. }),
                "{scale}: {e}"
            );
            assert!(e.to_string().contains("32-bit"), "{e}");
        }
        let large = ExportOptions {
            scale: 1e30,
            ..ExportOptions::default()
        };
        assert!(display_mesh(&mesh, &b, &large).is_ok());
    }

    #[test]
    fn patch_radiosity_falls_back_to_emission() {
        let lit = Material {
            emission: Rgb::new(2.0, 0.0, 0.0),
            radiosity: Rgb::new(1.0, 0.5, 0.0),
            ..Material::default()
        };
        let scene = shapes::parallel_squares(1.0, 1.0, lit);
        let mesh = divide(&scene, f64::INFINITY).unwrap();
        assert!(patch_radiosity(&mesh)
            .iter()
            .all(|&b| b == Rgb::new(2.0, 0.5, 0.0)));
    }

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.ply");
        write_atomically(&path, b"first").unwrap();
        write_atomically(&path, b"second").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        // A destination that is a folder cannot be replaced by a file.
        let folder = dir.path().join("taken.obj");
        std::fs::create_dir(&folder).unwrap();
        let e = write_atomically(&folder, b"x").unwrap_err();
        assert!(e.to_string().contains("taken.obj"), "{e}");
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(left.len(), 2, "{left:?}");
    }
}
