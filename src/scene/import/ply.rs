//! The Stanford PLY reader (ASCII, binary little- and big-endian), written
//! here rather than taken from a crate so that every error names its line
//! (ASCII and the header) or byte (binary data), and so that no declared
//! count is trusted before the bytes for it are there.
//!
//! What it reads: an element `vertex` with float or integer properties
//! `x`, `y`, `z`, and an element `face` with a list property
//! `vertex_indices` (or `vertex_index`); other elements and properties are
//! read past. The whole file is one entity named after the file's stem.
//! Polygons are cut into fans from their first vertex.
//!
//! Colours, documented because PLY has no material standard:
//! - Reflectivity: a face's `red`, `green`, `blue` properties if the face
//!   element has them, else the mean of its vertices' `red`, `green`,
//!   `blue` (or `diffuse_red`, `diffuse_green`, `diffuse_blue`). Integer
//!   colours are 8-bit sRGB display values (what `rrv export` and most
//!   tools write) and are decoded to linear `/255`; float colours are
//!   linear as they are.
//! - Emission: float properties `emission_red`, `emission_green`,
//!   `emission_blue` on the face, else the mean of the vertices' (an rrv
//!   convention; other tools write none, and then nothing emits).
//! - Without any colour, faces get the default material with a notice.

use super::error::{ImportError, Place};
use super::{check_material, read_file, Imported, DEFAULT_MATERIAL};
use crate::scene::{Entity, Material, Rgb, SceneBuilder, SceneError, Triangle};
use glam::DVec3;
use std::path::Path;

/// Reads the PLY file at `path`.
pub fn load_ply(path: &Path) -> Result<Imported, SceneError> {
    let bytes = read_file(path)?;
    parse_ply(&bytes, path)
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// The values the type holds, and its name in the header.
    fn range(self) -> (f64, f64, &'static str) {
        match self {
            Scalar::I8 => (i8::MIN.into(), i8::MAX.into(), "char"),
            Scalar::U8 => (0.0, u8::MAX.into(), "uchar"),
            Scalar::I16 => (i16::MIN.into(), i16::MAX.into(), "short"),
            Scalar::U16 => (0.0, u16::MAX.into(), "ushort"),
            Scalar::I32 => (i32::MIN.into(), i32::MAX.into(), "int"),
            Scalar::U32 => (0.0, u32::MAX.into(), "uint"),
            Scalar::F32 => (f32::MIN.into(), f32::MAX.into(), "float"),
            Scalar::F64 => (f64::MIN, f64::MAX, "double"),
        }
    }
}

#[derive(Clone, Debug)]
struct Property {
    name: String,
    /// `Some(count type)` for a list.
    list: Option<Scalar>,
    scalar: Scalar,
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

#[derive(Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    Little,
    Big,
}

/// Where the data is read from: ASCII tokens with their line, or bytes.
struct Data<'b> {
    bytes: &'b [u8],
    at: usize,
    line: usize,
    encoding: Encoding,
    origin: &'b Path,
    /// Tokens of the current ASCII line.
    tokens: std::vec::IntoIter<&'b str>,
}

impl<'b> Data<'b> {
    fn place(&self) -> Place {
        match self.encoding {
            Encoding::Ascii => Place::Line {
                path: self.origin.to_owned(),
                line: self.line,
            },
            _ => Place::File {
                path: self.origin.to_owned(),
            },
        }
    }

    fn malformed(&self, detail: String) -> SceneError {
        let detail = match self.encoding {
            Encoding::Ascii => detail,
            _ => format!("at byte {}: {detail}", self.at),
        };
        ImportError::Malformed {
            at: self.place(),
            detail,
        }
        .into()
    }

    /// Starts the next ASCII line (one element per line).
    fn next_line(&mut self) -> Result<(), SceneError> {
        loop {
            if self.at >= self.bytes.len() {
                return Err(
                    self.malformed("the file ends before the data the header declares".to_owned())
                );
            }
            let rest = &self.bytes[self.at..];
            let end = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
            let text = std::str::from_utf8(&rest[..end]).unwrap_or("\u{fffd}");
            self.at += end + 1;
            self.line += 1;
            let tokens: Vec<&'b str> = text.split_whitespace().collect();
            if !tokens.is_empty() {
                self.tokens = tokens.into_iter();
                return Ok(());
            }
        }
    }

    fn value(&mut self, scalar: Scalar) -> Result<f64, SceneError> {
        if self.encoding == Encoding::Ascii {
            let Some(token) = self.tokens.next() else {
                return Err(self.malformed(
                    "the line has fewer values than the element's properties".to_owned(),
                ));
            };
            let value: f64 = token.parse().map_err(|_| {
                self.malformed(format!(
                    "\"{}\" is not a number",
                    crate::scene::error::shown(token)
                ))
            })?;
            if scalar.is_integer() && value.fract() != 0.0 {
                return Err(self.malformed(format!(
                    "\"{}\" is not an integer",
                    crate::scene::error::shown(token)
                )));
            }
            // What a binary file of the same header could not hold is an
            // error, not a value clamped or wrapped (a uchar colour of 300
            // was taken as 255).
            let (lo, hi, name) = scalar.range();
            if value.is_finite() && !(lo..=hi).contains(&value) {
                return Err(self.malformed(format!(
                    "\"{}\" is out of range for {name} ({lo} to {hi})",
                    crate::scene::error::shown(token)
                )));
            }
            return Ok(value);
        }
        let size = scalar.size();
        if self.bytes.len() - self.at < size {
            return Err(
                self.malformed("the file ends before the data the header declares".to_owned())
            );
        }
        let mut raw = [0u8; 8];
        raw[..size].copy_from_slice(&self.bytes[self.at..self.at + size]);
        if self.encoding == Encoding::Big {
            raw[..size].reverse();
        }
        self.at += size;
        Ok(match scalar {
            Scalar::I8 => (raw[0] as i8).into(),
            Scalar::U8 => raw[0].into(),
            Scalar::I16 => i16::from_le_bytes([raw[0], raw[1]]).into(),
            Scalar::U16 => u16::from_le_bytes([raw[0], raw[1]]).into(),
            Scalar::I32 => i32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]).into(),
            Scalar::U32 => u32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]).into(),
            Scalar::F32 => f32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]).into(),
            Scalar::F64 => f64::from_le_bytes(raw),
        })
    }
}

/// sRGB display value in [0, 255] to linear [0, 1].
fn srgb_to_linear(value: f64) -> f64 {
    let c = (value / 255.0).clamp(0.0, 1.0);
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Which properties of an element carry position and colours.
#[derive(Default)]
struct Roles {
    xyz: [Option<usize>; 3],
    colour: [Option<usize>; 3],
    colour_is_integer: bool,
    emission: [Option<usize>; 3],
    indices: Option<usize>,
}

impl Roles {
    fn of(element: &Element) -> Roles {
        let find = |names: &[&str]| {
            element
                .properties
                .iter()
                .position(|p| p.list.is_none() && names.contains(&p.name.as_str()))
        };
        let colour = [
            find(&["red", "diffuse_red"]),
            find(&["green", "diffuse_green"]),
            find(&["blue", "diffuse_blue"]),
        ];
        Roles {
            xyz: [find(&["x"]), find(&["y"]), find(&["z"])],
            colour_is_integer: colour[0].is_some_and(|i| element.properties[i].scalar.is_integer()),
            colour,
            emission: [
                find(&["emission_red"]),
                find(&["emission_green"]),
                find(&["emission_blue"]),
            ],
            indices: element.properties.iter().position(|p| {
                p.list.is_some() && (p.name == "vertex_indices" || p.name == "vertex_index")
            }),
        }
    }

    fn colour(&self, values: &[f64]) -> Option<Rgb> {
        let c = [self.colour[0]?, self.colour[1]?, self.colour[2]?];
        let v = c.map(|i| values[i]);
        Some(if self.colour_is_integer {
            Rgb(v.map(srgb_to_linear))
        } else {
            Rgb(v)
        })
    }

    fn emission(&self, values: &[f64]) -> Option<Rgb> {
        let c = [self.emission[0]?, self.emission[1]?, self.emission[2]?];
        Some(Rgb(c.map(|i| values[i])))
    }
}

/// Parses PLY bytes; `origin` names the file in errors.
pub fn parse_ply(bytes: &[u8], origin: &Path) -> Result<Imported, SceneError> {
    let at_line = |line: usize| Place::Line {
        path: origin.to_owned(),
        line,
    };
    let bad_header = |line: usize, detail: String| -> SceneError {
        ImportError::Malformed {
            at: at_line(line),
            detail,
        }
        .into()
    };
    // The header: text lines up to `end_header`.
    let mut offset = 0;
    let mut line = 0;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        if offset >= bytes.len() {
            return Err(bad_header(
                line.max(1),
                "the header has no end_header".to_owned(),
            ));
        }
        let rest = &bytes[offset..];
        let end = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
        let text = String::from_utf8_lossy(&rest[..end]).trim().to_owned();
        offset += end + 1;
        line += 1;
        let tokens: Vec<&str> = text.split_whitespace().collect();
        if line == 1 {
            if text != "ply" {
                return Err(bad_header(
                    1,
                    "not a PLY file: the first line is not \"ply\"".to_owned(),
                ));
            }
            continue;
        }
        match tokens.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", kind, _version] => {
                encoding = Some(match *kind {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::Little,
                    "binary_big_endian" => Encoding::Big,
                    other => {
                        return Err(bad_header(
                            line,
                            format!("unknown format \"{}\"", crate::scene::error::shown(other)),
                        ))
                    }
                });
            }
            ["element", name, count] => {
                let count: usize = count.parse().map_err(|_| {
                    bad_header(
                        line,
                        format!(
                            "element {} has no count: \"{}\"",
                            crate::scene::error::shown(name),
                            crate::scene::error::shown(count)
                        ),
                    )
                })?;
                // Every element takes at least one byte: a count the rest
                // of the file cannot hold is refused before anything is
                // allocated for it.
                if count > bytes.len() {
                    return Err(bad_header(
                        line,
                        format!(
                            "element {} declares {count} items, more than the file's {} bytes can hold",
                            crate::scene::error::shown(name),
                            bytes.len()
                        ),
                    ));
                }
                elements.push(Element {
                    name: (*name).to_owned(),
                    count,
                    properties: Vec::new(),
                });
            }
            ["property", "list", count_type, item_type, name] => {
                let (Some(count_type), Some(item_type)) =
                    (Scalar::parse(count_type), Scalar::parse(item_type))
                else {
                    return Err(bad_header(
                        line,
                        format!("unknown type in \"{}\"", crate::scene::error::shown(&text)),
                    ));
                };
                let Some(element) = elements.last_mut() else {
                    return Err(bad_header(line, "property before any element".to_owned()));
                };
                element.properties.push(Property {
                    name: (*name).to_owned(),
                    list: Some(count_type),
                    scalar: item_type,
                });
            }
            ["property", scalar, name] => {
                let Some(scalar) = Scalar::parse(scalar) else {
                    return Err(bad_header(
                        line,
                        format!("unknown type in \"{}\"", crate::scene::error::shown(&text)),
                    ));
                };
                let Some(element) = elements.last_mut() else {
                    return Err(bad_header(line, "property before any element".to_owned()));
                };
                element.properties.push(Property {
                    name: (*name).to_owned(),
                    list: None,
                    scalar,
                });
            }
            ["end_header"] => break,
            _ => {
                return Err(bad_header(
                    line,
                    format!(
                        "\"{}\" is not a PLY header line",
                        crate::scene::error::shown(&text)
                    ),
                ))
            }
        }
    }
    let Some(encoding) = encoding else {
        return Err(bad_header(line, "the header has no format line".to_owned()));
    };
    let mut data = Data {
        bytes,
        at: offset.min(bytes.len()),
        line,
        encoding,
        origin,
        tokens: Vec::new().into_iter(),
    };
    let mut positions: Vec<DVec3> = Vec::new();
    let mut vertex_colour: Vec<Option<Rgb>> = Vec::new();
    let mut vertex_emission: Vec<Option<Rgb>> = Vec::new();
    let mut triangles: Vec<Triangle> = Vec::new();
    let mut uncoloured = 0usize;
    let mut seen_vertices = false;
    for element in &elements {
        let roles = Roles::of(element);
        let is_vertex = element.name == "vertex";
        let is_face = element.name == "face";
        if is_vertex {
            if roles.xyz.iter().any(Option::is_none) {
                return Err(ImportError::Malformed {
                    at: Place::File {
                        path: origin.to_owned(),
                    },
                    detail: "element vertex has no x, y and z properties".to_owned(),
                }
                .into());
            }
            seen_vertices = true;
        }
        if is_face && roles.indices.is_none() {
            return Err(ImportError::Malformed {
                at: Place::File {
                    path: origin.to_owned(),
                },
                detail: "element face has no vertex_indices list".to_owned(),
            }
            .into());
        }
        if is_face && !seen_vertices {
            return Err(ImportError::Malformed {
                at: Place::File {
                    path: origin.to_owned(),
                },
                detail: "element face comes before element vertex".to_owned(),
            }
            .into());
        }
        let mut values = vec![0.0; element.properties.len()];
        let mut list: Vec<f64> = Vec::new();
        for _ in 0..element.count {
            if encoding == Encoding::Ascii {
                data.next_line()?;
            }
            for (k, property) in element.properties.iter().enumerate() {
                match property.list {
                    None => values[k] = data.value(property.scalar)?,
                    Some(count_type) => {
                        let n = data.value(count_type)?;
                        if !(0.0..=1e9).contains(&n) {
                            return Err(data.malformed(format!(
                                "list {} has a count of {n}",
                                crate::scene::error::shown(&property.name)
                            )));
                        }
                        let keep = Some(k) == roles.indices;
                        if keep {
                            list.clear();
                        }
                        for _ in 0..n as usize {
                            let v = data.value(property.scalar)?;
                            if keep {
                                list.push(v);
                            }
                        }
                    }
                }
            }
            if is_vertex {
                let p = roles.xyz.map(|i| values[i.unwrap_or(0)]);
                if p.iter().any(|c| !c.is_finite()) {
                    return Err(ImportError::NotFinite {
                        at: data.place(),
                        what: format!("vertex {} coordinate", positions.len()),
                        value: format!("{},{},{}", p[0], p[1], p[2]),
                    }
                    .into());
                }
                positions.push(DVec3::from_array(p));
                vertex_colour.push(roles.colour(&values));
                vertex_emission.push(roles.emission(&values));
            } else if is_face {
                if list.len() < 3 {
                    return Err(data.malformed(format!(
                        "a face needs at least three vertices, this one has {}",
                        list.len()
                    )));
                }
                let mut corners = Vec::with_capacity(list.len());
                for &v in &list {
                    if !(0.0..positions.len() as f64).contains(&v) {
                        return Err(ImportError::IndexOutOfRange {
                            at: data.place(),
                            index: v as i64,
                            count: positions.len(),
                            scope: "in element vertex; PLY indices start at 0",
                        }
                        .into());
                    }
                    corners.push(v as usize);
                }
                let mean = |of: &[Option<Rgb>]| -> Option<Rgb> {
                    let mut sum = Rgb::BLACK;
                    for &c in &corners {
                        sum = sum + of[c]?;
                    }
                    Some(sum * (1.0 / corners.len() as f64))
                };
                let reflectivity = roles.colour(&values).or_else(|| mean(&vertex_colour));
                let emission = roles.emission(&values).or_else(|| mean(&vertex_emission));
                let material = match (reflectivity, emission) {
                    (None, None) => {
                        uncoloured += 1;
                        DEFAULT_MATERIAL
                    }
                    (r, e) => Material {
                        reflectivity: r.unwrap_or(DEFAULT_MATERIAL.reflectivity),
                        emission: e.unwrap_or(Rgb::BLACK),
                        radiosity: Rgb::BLACK,
                    },
                };
                let face_name = format!("face {}", triangles.len());
                check_material(&material, &face_name, &data.place())?;
                for pair in corners[1..].windows(2) {
                    triangles.push(Triangle {
                        vertices: [
                            positions[corners[0]],
                            positions[pair[0]],
                            positions[pair[1]],
                        ],
                        material,
                    });
                }
            }
        }
    }
    let mut notices = Vec::new();
    if uncoloured > 0 {
        notices.push(format!(
            "{}: {uncoloured} faces have no colour properties; they get the default (grey, \
             reflectivity 0.5)",
            origin.display()
        ));
    }
    let mut builder = SceneBuilder::for_origin(origin);
    builder.add_entity(Entity {
        name: origin
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "ply".to_owned()),
        triangles,
    });
    Ok(Imported {
        scene: builder.build()?,
        notices,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Imported, SceneError> {
        parse_ply(text.as_bytes(), Path::new("t.ply"))
    }

    const HEADER: &str = "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 4\n\
        property float x\nproperty float y\nproperty float z\n\
        property uchar red\nproperty uchar green\nproperty uchar blue\n\
        element face 1\nproperty list uchar int vertex_indices\n\
        property float emission_red\nproperty float emission_green\nproperty float emission_blue\nend_header\n";

    #[test]
    fn ascii_quads_with_vertex_colours_and_face_emission() {
        let text = format!(
            "{HEADER}0 0 0 255 255 255\n1 0 0 255 255 255\n1 1 0 0 0 0\n0 1 0 0 0 0\n4 0 1 2 3 2 1 0.5\n"
        );
        let scene = parse(&text).unwrap().scene;
        assert_eq!(scene.entities[0].name, "t");
        assert_eq!(scene.triangle_count(), 2);
        let m = scene.entities[0].triangles[0].material;
        assert!((m.reflectivity[0] - 0.5).abs() < 1e-12, "{m:?}");
        assert_eq!(m.emission, Rgb::new(2.0, 1.0, 0.5));
    }

    #[test]
    fn binary_files_read_as_ascii_ones() {
        let mut bytes = b"ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty double x\n\
            property double y\nproperty double z\nelement face 1\nproperty list uchar uint vertex_index\nend_header\n"
            .to_vec();
        for p in [[0.0f64, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
            for c in p {
                bytes.extend(c.to_be_bytes());
            }
        }
        bytes.push(3);
        for i in [0u32, 1, 2] {
            bytes.extend(i.to_be_bytes());
        }
        let imported = parse_ply(&bytes, Path::new("b.ply")).unwrap();
        assert_eq!(
            imported.scene.entities[0].triangles[0].vertices[2],
            DVec3::Y
        );
        assert_eq!(
            imported.scene.entities[0].triangles[0].material,
            DEFAULT_MATERIAL
        );
        assert!(
            imported.notices[0].contains("1 faces have no colour"),
            "{:?}",
            imported.notices
        );
        let cut = parse_ply(&bytes[..bytes.len() - 2], Path::new("b.ply"))
            .unwrap_err()
            .to_string();
        assert!(cut.starts_with("b.ply: at byte"), "{cut}");
        assert!(
            cut.contains("the file ends before the data the header declares"),
            "{cut}"
        );
    }

    #[test]
    fn errors_name_the_line_and_the_problem() {
        let body = "0 0 0 255 255 255\n1 0 0 255 255 255\n1 1 0 0 0 0\n0 1 0 0 0 0\n";
        let cases = [
            (
                format!("{HEADER}{body}3 0 1 9 0 0 0\n"),
                "t.ply:21: vertex index 9 is out of range",
            ),
            (
                format!("{HEADER}{}", body.replace("1 1 0 0", "1 nan 0 0")),
                "t.ply:19: vertex 2 coordinate is not finite",
            ),
            (
                format!("{HEADER}{}", body.replace("1 1 0 0", "1 one 0 0")),
                "t.ply:19: \"one\" is not a number",
            ),
            (
                format!("{HEADER}{body}"),
                "t.ply:20: the file ends before the data",
            ),
            (
                HEADER.replace("vertex 4", "vertex 4000000000"),
                "t.ply:4: element vertex declares 4000000000 items",
            ),
            (
                HEADER.replace("ascii", "utf16"),
                "t.ply:2: unknown format \"utf16\"",
            ),
            ("PLY\n".to_owned(), "t.ply:1: not a PLY file"),
            (
                format!("{HEADER}{}", body.replace("0 0 0 255", "0 0 0 25.5")),
                "t.ply:17: \"25.5\" is not an integer",
            ),
            (
                format!("{HEADER}{}", body.replace("0 0 0 255", "0 0 0 300")),
                "t.ply:17: \"300\" is out of range for uchar (0 to 255)",
            ),
            (
                format!("{HEADER}{}", body.replace("1 0 0 255", "1 0 0 -5")),
                "t.ply:18: \"-5\" is out of range for uchar (0 to 255)",
            ),
            (
                format!("{HEADER}{}", body.replace("1 0 0 255", "1 0 0 1e308")),
                "t.ply:18: \"1e308\" is out of range for uchar (0 to 255)",
            ),
            (
                format!("{HEADER}{body}3 0 1 4294967296 0 0 0\n"),
                "t.ply:21: \"4294967296\" is out of range for int",
            ),
        ];
        for (text, expected) in cases {
            let e = parse(&text).unwrap_err().to_string();
            assert!(e.starts_with(expected), "{expected}: {e}");
        }
    }
}
