//! The Wavefront OBJ reader, with the MTL material libraries an OBJ names.
//! It is written here rather than taken from `tobj` because every error
//! must name its line, and `tobj`'s errors carry none (the tests read the
//! same files with `tobj` and compare).
//!
//! What it reads, and what it makes of it:
//! - `v x y z [w]` vertices (any further numbers, such as the colours of
//!   the vertex-colour extension, are ignored); a coordinate that is not a
//!   number, or is NaN or infinite, is an error naming the line.
//! - `f a b c ...` faces, each corner `v`, `v/vt`, `v//vn` or `v/vt/vn`,
//!   indices from 1 or negative (from the last vertex read); a polygon is
//!   cut into a fan from its first corner. An index of 0 or beyond the
//!   vertices read so far is an error naming the line.
//! - `o name` starts an object and `g names...` a group: the faces go to
//!   one entity per name (the group's, else the object's, else the file's
//!   stem), in the order the names first have faces.
//! - `mtllib a.mtl ...` reads material libraries beside the OBJ (a missing
//!   one is an error naming the line); `usemtl name` gives the following
//!   faces that material. MTL `Kd` is the reflectivity, `Ke` the emission
//!   (one number stands for all three channels), times the mean colour
//!   of a `map_Kd` texture ([`super::texture`]; one that cannot be read
//!   leaves Kd alone, with a notice); every other statement is ignored.
//! - `vt`, `vn`, `s`, `l`, `p` and the free-form statements are ignored.

use super::error::{ImportError, Place};
use super::{check_material, read_file, Imported, DEFAULT_MATERIAL};
use crate::scene::error::{path_shown, shown};
use crate::scene::files::{FileAccess, FileError, Scope};
use crate::scene::{Entity, Material, Rgb, SceneBuilder, SceneError, Triangle};
use glam::DVec3;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Reads the OBJ file at `path` and the material libraries it names
/// (from its folder only, [`crate::scene::files`]).
pub fn load_obj(path: &Path) -> Result<Imported, SceneError> {
    load_obj_with(path, &FileAccess::default())
}

/// [`load_obj`] with material libraries and textures also admitted from
/// the folders of `access`.
pub fn load_obj_with(path: &Path, access: &FileAccess) -> Result<Imported, SceneError> {
    let bytes = read_file(path)?;
    parse_obj_in(&String::from_utf8_lossy(&bytes), path, &access.scope(path))
}

/// Reads the file `name` that line `at` names, relative to `folder`,
/// under the rules of `scope`; `what` says what it is in errors.
fn read_named(
    scope: &Scope,
    folder: &Path,
    name: &str,
    at: &Place,
    what: &'static str,
) -> Result<(PathBuf, Vec<u8>), SceneError> {
    let error = |e: FileError, file: PathBuf| -> SceneError {
        match e {
            FileError::Io { source, .. } => ImportError::MissingFile {
                at: at.clone(),
                what,
                file,
                source,
            },
            other => ImportError::Refused {
                at: at.clone(),
                what,
                reference: name.to_owned(),
                source: Box::new(other),
            },
        }
        .into()
    };
    let resolved = scope
        .resolve(folder, name)
        .map_err(|e| error(e, folder.join(name)))?;
    let bytes = scope
        .read(&resolved)
        .map_err(|e| error(e, resolved.path.clone()))?;
    Ok((resolved.path, bytes))
}

/// A material defined in a library, and where.
struct Defined {
    material: Material,
}

/// The faces of one entity: triangles with their material slot.
struct Group {
    name: String,
    triangles: Vec<([DVec3; 3], usize)>,
}

/// A `usemtl` name (or none) and the first line that used it.
struct Slot {
    name: Option<String>,
    line: usize,
}

/// Parses OBJ text; `origin` names the file in errors, and material
/// libraries are looked for in its folder (and read only from there).
pub fn parse_obj(text: &str, origin: &Path) -> Result<Imported, SceneError> {
    parse_obj_in(text, origin, &FileAccess::default().scope(origin))
}

/// [`parse_obj`] reading the files it names under the rules of `scope`.
fn parse_obj_in(text: &str, origin: &Path, scope: &Scope) -> Result<Imported, SceneError> {
    let at = |line: usize| Place::Line {
        path: origin.to_owned(),
        line,
    };
    let folder = origin.parent().unwrap_or(Path::new(""));
    let stem = origin
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "obj".to_owned());
    let mut vertices: Vec<DVec3> = Vec::new();
    let mut groups: Vec<Group> = Vec::new();
    let mut group_of_name: HashMap<String, usize> = HashMap::new();
    let mut object: Option<String> = None;
    let mut group: Option<String> = None;
    let mut slots = vec![Slot {
        name: None,
        line: 0,
    }];
    let mut slot_of_name: HashMap<String, usize> = HashMap::new();
    let mut current_slot = 0;
    let mut current_group: Option<usize> = None;
    let mut materials: HashMap<String, Defined> = HashMap::new();
    let mut notices = Vec::new();
    let mut corners: Vec<usize> = Vec::new();

    for (index, raw) in text.lines().enumerate() {
        let line = index + 1;
        let content = raw.split('#').next().unwrap_or("").trim();
        let mut tokens = content.split_whitespace();
        let Some(keyword) = tokens.next() else {
            continue;
        };
        let rest = content[keyword.len()..].trim();
        match keyword {
            "v" => {
                let mut xyz = [0.0; 3];
                for (k, c) in xyz.iter_mut().enumerate() {
                    let Some(token) = tokens.next() else {
                        return Err(malformed(
                            at(line),
                            format!(
                                "v needs three coordinates x y z, found {k}: \"{}\"",
                                shown(rest)
                            ),
                        ));
                    };
                    *c = number(token, at(line), "vertex coordinate")?;
                }
                vertices.push(DVec3::from_array(xyz));
            }
            "f" => {
                corners.clear();
                for token in tokens {
                    corners.push(corner_index(token, vertices.len(), at(line))?);
                }
                if corners.len() < 3 {
                    return Err(malformed(
                        at(line),
                        format!(
                            "f needs at least three vertices, found {}: \"{}\"",
                            corners.len(),
                            shown(rest)
                        ),
                    ));
                }
                let target = match current_group {
                    Some(g) => g,
                    None => {
                        let name = group
                            .clone()
                            .or_else(|| object.clone())
                            .unwrap_or_else(|| stem.clone());
                        let g = *group_of_name.entry(name.clone()).or_insert_with(|| {
                            groups.push(Group {
                                name,
                                triangles: Vec::new(),
                            });
                            groups.len() - 1
                        });
                        current_group = Some(g);
                        g
                    }
                };
                let first = vertices[corners[0]];
                for pair in corners[1..].windows(2) {
                    groups[target]
                        .triangles
                        .push(([first, vertices[pair[0]], vertices[pair[1]]], current_slot));
                }
            }
            "o" => {
                object = Some(name_or(rest, &stem));
                group = None;
                current_group = None;
            }
            "g" => {
                group = (!rest.is_empty())
                    .then(|| rest.split_whitespace().collect::<Vec<_>>().join(" "));
                current_group = None;
            }
            "usemtl" => {
                let name = rest.to_owned();
                current_slot = *slot_of_name.entry(name.clone()).or_insert_with(|| {
                    slots.push(Slot {
                        name: Some(name),
                        line,
                    });
                    slots.len() - 1
                });
            }
            "mtllib" => {
                if rest.is_empty() {
                    return Err(malformed(at(line), "mtllib names no file".to_owned()));
                }
                // A name with spaces is taken whole when such a file exists,
                // else the names are split at the spaces.
                let names: Vec<&str> =
                    if !rest.contains(char::is_whitespace) || scope.is_file(folder, rest) {
                        vec![rest]
                    } else {
                        rest.split_whitespace().collect()
                    };
                for name in names {
                    let (file, bytes) =
                        read_named(scope, folder, name, &at(line), "material library")?;
                    parse_mtl(
                        &String::from_utf8_lossy(&bytes),
                        &file,
                        &mut materials,
                        &mut notices,
                        scope,
                    )?;
                }
            }
            _ => {}
        }
    }

    let mut resolved = Vec::with_capacity(slots.len());
    for slot in &slots {
        let material = match &slot.name {
            Some(name) => match materials.get(name) {
                Some(defined) => defined.material,
                None => {
                    notices.push(format!(
                        "{}: material \"{}\" is not defined in any material library; \
                         its faces get the default (grey, reflectivity 0.5)",
                        at(slot.line),
                        shown(name)
                    ));
                    DEFAULT_MATERIAL
                }
            },
            None => DEFAULT_MATERIAL,
        };
        resolved.push(material);
    }
    let unassigned = groups
        .iter()
        .flat_map(|g| &g.triangles)
        .filter(|(_, slot)| *slot == 0)
        .count();
    if unassigned > 0 {
        notices.push(format!(
            "{}: {unassigned} triangles have no material (no usemtl before their faces); \
             they get the default (grey, reflectivity 0.5)",
            origin.display()
        ));
    }
    let mut builder = SceneBuilder::for_origin(origin);
    for g in groups {
        builder.add_entity(Entity {
            name: g.name,
            triangles: g
                .triangles
                .into_iter()
                .map(|(vertices, slot)| Triangle {
                    vertices,
                    material: resolved[slot],
                })
                .collect(),
        });
    }
    Ok(Imported {
        scene: builder.build()?,
        notices,
    })
}

fn malformed(at: Place, detail: String) -> SceneError {
    ImportError::Malformed { at, detail }.into()
}

fn name_or(text: &str, fallback: &str) -> String {
    if text.is_empty() {
        fallback.to_owned()
    } else {
        text.to_owned()
    }
}

/// A finite number, or an error naming `what` at `at`.
fn number(token: &str, at: Place, what: &str) -> Result<f64, SceneError> {
    let value: f64 = token.parse().map_err(|_| {
        malformed(
            at.clone(),
            format!(
                "{what} is not a number: \"{}\"",
                crate::scene::error::shown(token)
            ),
        )
    })?;
    if !value.is_finite() {
        return Err(ImportError::NotFinite {
            at,
            what: what.to_owned(),
            value: token.to_owned(),
        }
        .into());
    }
    Ok(value)
}

/// The 0-based vertex of a face corner `v`, `v/vt`, `v//vn` or `v/vt/vn`
/// when `count` vertices have been read.
fn corner_index(token: &str, count: usize, at: Place) -> Result<usize, SceneError> {
    let first = token.split('/').next().unwrap_or("");
    let index: i64 = first.parse().map_err(|_| {
        malformed(
            at.clone(),
            format!(
                "face corner \"{}\" does not start with a vertex index",
                crate::scene::error::shown(token)
            ),
        )
    })?;
    let resolved = if index > 0 {
        Some(index - 1)
    } else if index < 0 {
        (count as i64).checked_add(index)
    } else {
        None
    };
    match resolved {
        Some(i) if i >= 0 && (i as u64) < count as u64 => Ok(i as usize),
        _ => Err(ImportError::IndexOutOfRange {
            at,
            index,
            count,
            scope:
                "before this line; OBJ indices start at 1, negative ones count back from the last",
        }
        .into()),
    }
}

/// Reads one MTL library into `materials`.
fn parse_mtl(
    text: &str,
    origin: &Path,
    materials: &mut HashMap<String, Defined>,
    notices: &mut Vec<String>,
    scope: &Scope,
) -> Result<(), SceneError> {
    let at = |line: usize| Place::Line {
        path: origin.to_owned(),
        line,
    };
    let folder = origin.parent().unwrap_or(Path::new(""));
    let mut current: Option<(String, Material)> = None;
    // The mean colour of the current material's `map_Kd`, applied when
    // the material ends (its Kd may come after the map).
    let mut texture_mean: Option<Rgb> = None;
    fn finish(
        current: &mut Option<(String, Material)>,
        texture_mean: &mut Option<Rgb>,
        materials: &mut HashMap<String, Defined>,
    ) {
        if let Some((name, mut material)) = current.take() {
            if let Some(mean) = texture_mean.take() {
                material.reflectivity = material.reflectivity.scale_by(mean);
            }
            materials.insert(name, Defined { material });
        }
        *texture_mean = None;
    }
    for (index, raw) in text.lines().enumerate() {
        let line = index + 1;
        let content = raw.split('#').next().unwrap_or("").trim();
        let mut tokens = content.split_whitespace();
        let Some(keyword) = tokens.next() else {
            continue;
        };
        let rest = content[keyword.len()..].trim();
        match keyword {
            "newmtl" => {
                finish(&mut current, &mut texture_mean, materials);
                current = Some((rest.to_owned(), DEFAULT_MATERIAL));
            }
            "Kd" | "Ke" => {
                let Some((name, material)) = current.as_mut() else {
                    return Err(malformed(
                        at(line),
                        format!("{keyword} comes before any newmtl"),
                    ));
                };
                let values: Vec<&str> = tokens.collect();
                if values
                    .first()
                    .is_some_and(|v| *v == "spectral" || *v == "xyz")
                {
                    return Err(ImportError::Unsupported {
                        at: at(line),
                        detail: format!(
                            "{keyword} {} (only r g b colours are read)",
                            shown(values[0])
                        ),
                    }
                    .into());
                }
                let colour = match values.as_slice() {
                    [v] => Rgb::splat(number(v, at(line), keyword)?),
                    [r, g, b] => Rgb::new(
                        number(r, at(line), keyword)?,
                        number(g, at(line), keyword)?,
                        number(b, at(line), keyword)?,
                    ),
                    _ => {
                        return Err(malformed(
                            at(line),
                            format!(
                                "{keyword} needs r g b (or one value), found \"{}\"",
                                shown(rest)
                            ),
                        ))
                    }
                };
                let mut single = Material::default();
                if keyword == "Kd" {
                    single.reflectivity = colour;
                    material.reflectivity = colour;
                } else {
                    single.emission = colour;
                    material.emission = colour;
                }
                check_material(&single, name, &at(line))?;
            }
            "map_Kd" => {
                let Some((name, _)) = &current else {
                    continue;
                };
                // Options (-s 1 1 1, -bm 0.5, ...) come before the file
                // name; a name with spaces is taken whole when it exists.
                let texture = if scope.is_file(folder, rest) {
                    rest
                } else {
                    rest.split_whitespace().last().unwrap_or(rest)
                };
                let file = folder.join(texture);
                // A texture that cannot be read is a notice; one the file
                // rules refuse (outside the folder, a FIFO, too large) is
                // an error.
                let bytes = match scope.resolve(folder, texture).and_then(|r| scope.read(&r)) {
                    Ok(bytes) => Ok(bytes),
                    Err(FileError::Io { source, .. }) => Err(format!("cannot be read: {source}")),
                    Err(other) => {
                        return Err(ImportError::Refused {
                            at: at(line),
                            what: "texture",
                            reference: texture.to_owned(),
                            source: Box::new(other),
                        }
                        .into())
                    }
                };
                let mean = bytes.and_then(|bytes| {
                    super::texture::mean_colour(&bytes, None).map_err(|e| e.to_string())
                });
                match mean {
                    Ok(mean) => {
                        texture_mean = Some(mean);
                        notices.push(format!(
                            "{}: material \"{}\" is textured; its Kd is multiplied by the \
                             mean colour of {} (over the image, not over the surface's UV \
                             mapping): {:.4},{:.4},{:.4}",
                            at(line),
                            shown(name),
                            path_shown(&file),
                            mean[0],
                            mean[1],
                            mean[2]
                        ));
                    }
                    Err(why) => notices.push(format!(
                        "{}: texture {} of material \"{}\" {why}; its Kd alone is the \
                         reflectivity",
                        at(line),
                        path_shown(&file),
                        shown(name)
                    )),
                }
            }
            _ => {}
        }
    }
    finish(&mut current, &mut texture_mean, materials);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Imported, SceneError> {
        parse_obj(text, Path::new("/nonexistent/t.obj"))
    }

    #[test]
    fn quads_become_fans_and_groups_become_entities() {
        let text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n\
                    o floor\nf 1 2 3 4\ng left\nf -3/1 -2/2/2 -1//3\no floor\nf 1 4 3\n";
        let scene = parse(text).unwrap().scene;
        let names: Vec<&str> = scene.entities.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["floor", "left"]);
        assert_eq!(scene.entities[0].triangles.len(), 3);
        assert_eq!(
            scene.entities[0].triangles[1].vertices,
            [
                DVec3::ZERO,
                DVec3::new(1.0, 1.0, 0.0),
                DVec3::new(0.0, 1.0, 0.0)
            ]
        );
        assert_eq!(
            scene.entities[1].triangles[0].vertices[1],
            DVec3::new(1.0, 1.0, 0.0)
        );
    }

    #[test]
    fn faces_without_a_name_take_the_file_stem_and_degenerates_are_counted() {
        let imported = parse("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\n").unwrap();
        assert_eq!(imported.scene.entities[0].name, "t");
        assert_eq!(imported.scene.triangle_count(), 1);
        assert_eq!(imported.scene.degenerate_dropped, 1);
        assert_eq!(
            imported.scene.entities[0].triangles[0].material,
            DEFAULT_MATERIAL
        );
        assert!(
            imported.notices[0].contains("2 triangles have no material"),
            "{:?}",
            imported.notices
        );
    }

    #[test]
    fn errors_name_the_line_and_the_problem() {
        let cases = [
            (
                "v 0 0 0\nv 1 0 0\nf 1 2 3\n",
                "t.obj:3: vertex index 3 is out of range (the file has 2 vertices",
            ),
            (
                "v 0 0 0\nf 0 1 1\n",
                "t.obj:2: vertex index 0 is out of range",
            ),
            (
                "v 0 0 0\nf -2 1 1\n",
                "t.obj:2: vertex index -2 is out of range",
            ),
            (
                "v 0 0 0\nv 0 nan 0\n",
                "t.obj:2: vertex coordinate is not finite: nan",
            ),
            (
                "v 0 0 inf\n",
                "t.obj:1: vertex coordinate is not finite: inf",
            ),
            (
                "v 0 zero 0\n",
                "t.obj:1: vertex coordinate is not a number: \"zero\"",
            ),
            (
                "\n\nv 0 0\n",
                "t.obj:3: v needs three coordinates x y z, found 2",
            ),
            (
                "v 0 0 0\nf 1 1\n",
                "t.obj:2: f needs at least three vertices, found 2",
            ),
            (
                "v 0 0 0\nf a b c\n",
                "t.obj:2: face corner \"a\" does not start with a vertex index",
            ),
            (
                "mtllib missing.mtl\n",
                "t.obj:1: material library /nonexistent/missing.mtl cannot be read",
            ),
        ];
        for (text, expected) in cases {
            let e = parse(text).unwrap_err().to_string();
            assert!(
                e.starts_with(&format!("/nonexistent/{expected}")),
                "{text:?}: {e}"
            );
        }
        let empty = parse("v 0 0 0\n").unwrap_err().to_string();
        assert!(empty.contains("no triangles"), "{empty}");
    }

    #[test]
    fn materials_come_from_the_library_with_their_errors_named() {
        let dir = tempfile::tempdir().unwrap();
        let mtl = "# library\nnewmtl white\nKd 0.8 0.8 0.8\nKa 1 1 1\n\
                   newmtl lamp\nKd 0\nKe 10 9 8\nmap_Kd lamp.png\n";
        std::fs::write(dir.path().join("s.mtl"), mtl).unwrap();
        let obj = "mtllib s.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\n\
                   usemtl white\nf 1 2 3\nusemtl lamp\nf 1 3 2\nusemtl ghost\nv 1 1 0\nf 2 4 3\n";
        let path = dir.path().join("s.obj");
        std::fs::write(&path, obj).unwrap();
        let imported = load_obj(&path).unwrap();
        let t = &imported.scene.entities[0].triangles;
        assert_eq!(t[0].material.reflectivity, Rgb::splat(0.8));
        assert_eq!(t[0].material.emission, Rgb::BLACK);
        assert_eq!(t[1].material.reflectivity, Rgb::BLACK);
        assert_eq!(t[1].material.emission, Rgb::new(10.0, 9.0, 8.0));
        assert_eq!(t[2].material, DEFAULT_MATERIAL);
        assert_eq!(imported.notices.len(), 2, "{:?}", imported.notices);
        assert!(
            imported.notices[0].contains("s.mtl:8: texture ")
                && imported.notices[0].contains("lamp.png of material \"lamp\" cannot be read"),
            "{:?}",
            imported.notices
        );
        assert!(imported.notices[1].contains("s.obj:9: material \"ghost\" is not defined"));

        // A texture that is there multiplies Kd by its mean, whatever
        // the order of the statements and the options before its name.
        let png = crate::scene::import::texture::tests::encoded(
            1,
            2,
            vec![255, 255, 255, 0, 0, 0],
            image::ImageFormat::Png,
        );
        std::fs::write(dir.path().join("lamp.png"), png).unwrap();
        std::fs::write(
            dir.path().join("s.mtl"),
            "newmtl lamp\nmap_Kd -s 1 1 1 lamp.png\nKd 0.8 0.4 0.2\n",
        )
        .unwrap();
        let imported = load_obj(&path).unwrap();
        assert_eq!(
            imported.scene.entities[0].triangles[1]
                .material
                .reflectivity,
            Rgb::new(0.4, 0.2, 0.1)
        );
        assert!(
            imported.notices[0].contains("s.mtl:2: material \"lamp\" is textured"),
            "{:?}",
            imported.notices
        );

        std::fs::write(dir.path().join("s.mtl"), "newmtl hot\nKd 0.5 1.5 0.5\n").unwrap();
        let e = load_obj(&path).unwrap_err().to_string();
        assert!(
            e.contains("s.mtl:2: reflectivity of material \"hot\" is above 1: 0.5,1.5,0.5"),
            "{e}"
        );
        std::fs::write(dir.path().join("s.mtl"), "Kd 0.5 0.5 0.5\n").unwrap();
        let e = load_obj(&path).unwrap_err().to_string();
        assert!(e.contains("s.mtl:1: Kd comes before any newmtl"), "{e}");
    }
}
