//! Scenes from other tools: Wavefront OBJ with its MTL material libraries
//! ([`obj`]), glTF 2.0, `.gltf` or `.glb` ([`gltf`]), and Stanford PLY
//! ([`ply`], colours as documented there), read into the same
//! [`Scene`] the RRV XML reader makes, so that every later stage sees one
//! model whatever the file was. [`load`] is the one entry point every
//! command and the pipeline use: it picks the reader from the file's
//! extension (or the format it is told) and returns the scene with the
//! notices a user should see (a material that is missing, a texture that is
//! ignored).
//!
//! The rules every reader keeps:
//! - Reflectivity is the diffuse colour (OBJ `Kd`, glTF `baseColorFactor`,
//!   PLY `red green blue`),
//!   emission the emissive colour (OBJ `Ke`, glTF `emissiveFactor` times
//!   `KHR_materials_emissive_strength`), in the scene's own units; a
//!   reflectivity above 1 or a negative colour is an error naming the
//!   material. A textured material's factor is multiplied by the mean
//!   colour of its texture ([`texture`]: over the image, in linear light),
//!   and a notice says so; a texture that cannot be read leaves the factor
//!   alone, with a notice.
//! - A face or primitive whose material is missing gets
//!   [`DEFAULT_MATERIAL`] (grey, reflectivity 0.5, no emission), and a
//!   notice names the missing material.
//! - Polygons are cut into triangle fans from their first vertex (convex
//!   polygons, as exporters write them, are cut exactly); zero-area
//!   triangles are dropped and counted in [`Scene::degenerate_dropped`],
//!   a triangle repeating an earlier one (the same corners, turning the
//!   same way) in [`Scene::duplicate_dropped`] ([`super::builder`]).
//! - Coordinates are kept as written (no axis change, no unit scale): glTF
//!   is y up like rrv scenes, and so is an OBJ from Blender's exporter with
//!   its default axes.
//! - Errors name the file and the line (OBJ, MTL) or the JSON path (glTF),
//!   and what is wrong, quoting at most a short cut of any value; no input
//!   makes a reader panic or allocate more than the file could hold.
//! - The files a scene names (material libraries, textures, buffers,
//!   images) are read through [`crate::scene::files`]: regular files of
//!   bounded size under the scene's folder (or one the caller admits), a
//!   URI only when it is `data:` or a relative name.

pub mod error;
pub mod gltf;
pub mod obj;
pub mod ply;
pub mod texture;

pub use error::{ImportError, Place};

use super::{FileAccess, Material, Rgb, Scene, SceneError};
use std::path::Path;

/// The scene file formats rrv reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SceneFormat {
    /// RRV XML (the 2007 format, and rrv's computed output).
    Xml,
    /// Wavefront OBJ with MTL material libraries.
    Obj,
    /// glTF 2.0, JSON (`.gltf`) or binary (`.glb`).
    Gltf,
    /// Stanford PLY, ASCII or binary.
    Ply,
}

impl SceneFormat {
    /// Every format, in the order `--format` lists them.
    pub const ALL: [SceneFormat; 4] = [
        SceneFormat::Xml,
        SceneFormat::Obj,
        SceneFormat::Gltf,
        SceneFormat::Ply,
    ];

    /// The format of a path's extension (any case): `.obj` is OBJ, `.gltf`
    /// and `.glb` are glTF, `.ply` is PLY, anything else is RRV XML (the 2007 program's
    /// scenes have no fixed extension).
    pub fn from_path(path: &Path) -> SceneFormat {
        let extension = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match extension.as_deref() {
            Some("obj") => SceneFormat::Obj,
            Some("gltf" | "glb") => SceneFormat::Gltf,
            Some("ply") => SceneFormat::Ply,
            _ => SceneFormat::Xml,
        }
    }

    /// The name `--format` takes.
    pub fn name(self) -> &'static str {
        match self {
            SceneFormat::Xml => "xml",
            SceneFormat::Obj => "obj",
            SceneFormat::Gltf => "gltf",
            SceneFormat::Ply => "ply",
        }
    }
}

impl std::str::FromStr for SceneFormat {
    type Err = String;

    fn from_str(s: &str) -> Result<SceneFormat, String> {
        SceneFormat::ALL
            .into_iter()
            .find(|f| f.name().eq_ignore_ascii_case(s) || (s == "glb" && *f == SceneFormat::Gltf))
            .ok_or_else(|| format!("unknown scene format '{s}' (use xml, obj, gltf or ply)"))
    }
}

/// The material of a face whose file names no material, or one that is
/// not defined: grey, reflectivity 0.5, no emission.
pub const DEFAULT_MATERIAL: Material = Material {
    emission: Rgb::BLACK,
    reflectivity: Rgb([0.5; 3]),
    radiosity: Rgb::BLACK,
};

/// A scene read from a file, with what the user should be told about it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Imported {
    /// The scene.
    pub scene: Scene,
    /// Lines for the user: a missing material and the default used for
    /// it, a texture ignored. Each starts with the file.
    pub notices: Vec<String>,
}

/// Reads the scene at `path` in `format`, or in the format its extension
/// names ([`SceneFormat::from_path`]) when `format` is `None`. The files
/// it names are read only from its folder ([`crate::scene::files`]).
pub fn load(path: &Path, format: Option<SceneFormat>) -> Result<Imported, SceneError> {
    load_with(path, format, &FileAccess::default())
}

/// [`load`] with the files the scene names also admitted from the
/// folders of `access` (the `--allow-path` option).
pub fn load_with(
    path: &Path,
    format: Option<SceneFormat>,
    access: &FileAccess,
) -> Result<Imported, SceneError> {
    match format.unwrap_or_else(|| SceneFormat::from_path(path)) {
        SceneFormat::Xml => Ok(Imported {
            scene: super::reader::load_scene_with(path, access)?,
            notices: Vec::new(),
        }),
        SceneFormat::Obj => obj::load_obj_with(path, access),
        SceneFormat::Gltf => gltf::load_gltf_with(path, access),
        SceneFormat::Ply => ply::load_ply(path),
    }
}

/// Reads the whole scene file at `path` (a regular file of bounded size).
fn read_file(path: &Path) -> Result<Vec<u8>, SceneError> {
    super::reader::read_scene_file(path)
}

/// "r,g,b" of a colour for messages.
fn colour_text(c: Rgb) -> String {
    format!("{},{},{}", c[0], c[1], c[2])
}

/// Checks a material's colours: finite, not negative, reflectivity at
/// most 1.
fn check_material(material: &Material, name: &str, at: &Place) -> Result<(), ImportError> {
    for (what, colour) in [
        ("reflectivity", material.reflectivity),
        ("emission", material.emission),
    ] {
        if colour.0.iter().any(|c| !c.is_finite()) {
            return Err(ImportError::NotFinite {
                at: at.clone(),
                what: format!("{what} of material \"{}\"", super::error::shown(name)),
                value: colour_text(colour),
            });
        }
        if colour.0.iter().any(|&c| c < 0.0) {
            return Err(ImportError::NegativeColour {
                at: at.clone(),
                what,
                material: name.to_owned(),
                value: colour_text(colour),
            });
        }
    }
    if material.reflectivity.max_channel() > 1.0 {
        return Err(ImportError::ReflectivityAboveOne {
            at: at.clone(),
            material: name.to_owned(),
            value: colour_text(material.reflectivity),
        });
    }
    Ok(())
}

/// The most triangles an imported scene may have (instancing in glTF can
/// multiply a small file into more than any machine solves): the one
/// limit of every reader.
pub use crate::scene::MAX_TRIANGLES;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_come_from_extensions_and_names() {
        assert_eq!(
            SceneFormat::from_path(Path::new("a/b.OBJ")),
            SceneFormat::Obj
        );
        assert_eq!(
            SceneFormat::from_path(Path::new("b.glb")),
            SceneFormat::Gltf
        );
        assert_eq!(
            SceneFormat::from_path(Path::new("b.gltf")),
            SceneFormat::Gltf
        );
        assert_eq!(
            SceneFormat::from_path(Path::new("room3.xml")),
            SceneFormat::Xml
        );
        assert_eq!(
            SceneFormat::from_path(Path::new("bunny.Ply")),
            SceneFormat::Ply
        );
        assert_eq!(SceneFormat::from_path(Path::new("room")), SceneFormat::Xml);
        assert_eq!("GLTF".parse::<SceneFormat>(), Ok(SceneFormat::Gltf));
        assert_eq!("glb".parse::<SceneFormat>(), Ok(SceneFormat::Gltf));
        assert!("stl".parse::<SceneFormat>().unwrap_err().contains("stl"));
    }

    #[test]
    fn materials_are_checked_and_named() {
        let at = Place::File {
            path: "m.mtl".into(),
        };
        let bright = Material {
            reflectivity: Rgb::new(0.5, 1.2, 0.5),
            ..Material::default()
        };
        let e = check_material(&bright, "white", &at).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("m.mtl: reflectivity of material \"white\" is above 1: 0.5,1.2,0.5"),
            "{e}"
        );
        let negative = Material {
            emission: Rgb::new(-1.0, 0.0, 0.0),
            ..Material::default()
        };
        let e = check_material(&negative, "lamp", &at).unwrap_err();
        assert!(
            e.to_string().contains("emission of material \"lamp\""),
            "{e}"
        );
        assert!(check_material(&DEFAULT_MATERIAL, "default", &at).is_ok());
    }
}
