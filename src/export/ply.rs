//! PLY writer: one `vertex` element (x, y, z as float, then red, green,
//! blue as sRGB `uchar` or linear `float`) and one `face` element
//! (`list uchar uint vertex_indices`), ASCII or binary little-endian. This
//! is the layout MeshLab, CloudCompare and Blender read vertex colours
//! from.

use super::{DisplayMesh, PlyColorType, PlyEncoding};
use crate::render::tone::srgb8;
use std::fmt::Write as _;

/// The PLY file for `display`.
pub fn encode(display: &DisplayMesh, encoding: PlyEncoding, colors: PlyColorType) -> Vec<u8> {
    let mut header = String::from("ply\n");
    header.push_str(match encoding {
        PlyEncoding::Ascii => "format ascii 1.0\n",
        PlyEncoding::BinaryLittleEndian => "format binary_little_endian 1.0\n",
    });
    header.push_str(match colors {
        PlyColorType::UChar => "comment rrv radiosity as vertex colours, sRGB 8-bit\n",
        PlyColorType::Float => "comment rrv radiosity as vertex colours, linear float\n",
    });
    let _ = writeln!(header, "element vertex {}", display.positions.len());
    let channel = match colors {
        PlyColorType::UChar => "uchar",
        PlyColorType::Float => "float",
    };
    for axis in ["x", "y", "z"] {
        let _ = writeln!(header, "property float {axis}");
    }
    for name in ["red", "green", "blue"] {
        let _ = writeln!(header, "property {channel} {name}");
    }
    let _ = writeln!(header, "element face {}", display.triangles.len());
    header.push_str("property list uchar uint vertex_indices\nend_header\n");

    let mut out = header.into_bytes();
    match encoding {
        PlyEncoding::Ascii => {
            let mut body = String::new();
            for (p, c) in display.positions.iter().zip(&display.colors) {
                let _ = write!(body, "{} {} {}", p[0], p[1], p[2]);
                match colors {
                    PlyColorType::UChar => {
                        let [r, g, b] = c.map(|v| srgb8(v as f64));
                        let _ = writeln!(body, " {r} {g} {b}");
                    }
                    PlyColorType::Float => {
                        let _ = writeln!(body, " {} {} {}", c[0], c[1], c[2]);
                    }
                }
            }
            for t in &display.triangles {
                let _ = writeln!(body, "3 {} {} {}", t[0], t[1], t[2]);
            }
            out.extend_from_slice(body.as_bytes());
        }
        PlyEncoding::BinaryLittleEndian => {
            for (p, c) in display.positions.iter().zip(&display.colors) {
                for v in p {
                    out.extend_from_slice(&v.to_le_bytes());
                }
                match colors {
                    PlyColorType::UChar => out.extend(c.map(|v| srgb8(v as f64))),
                    PlyColorType::Float => {
                        for v in c {
                            out.extend_from_slice(&v.to_le_bytes());
                        }
                    }
                }
            }
            for t in &display.triangles {
                out.push(3);
                for v in t {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::DisplayGroup;

    fn one_triangle() -> DisplayMesh {
        DisplayMesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.5, 0.0]],
            colors: vec![[0.0, 0.5, 1.0]; 3],
            triangles: vec![[0, 1, 2]],
            groups: vec![DisplayGroup {
                name: "t".into(),
                vertices: 0..3,
                triangles: 0..1,
            }],
        }
    }

    #[test]
    fn ascii_ply_lists_vertices_and_faces() {
        let text = String::from_utf8(encode(
            &one_triangle(),
            PlyEncoding::Ascii,
            PlyColorType::UChar,
        ))
        .unwrap();
        let body: Vec<&str> = text.split("end_header\n").nth(1).unwrap().lines().collect();
        assert_eq!(
            body,
            [
                "0 0 0 0 188 255",
                "1 0 0 0 188 255",
                "0 1.5 0 0 188 255",
                "3 0 1 2"
            ]
        );
        assert!(text.contains("element vertex 3\n") && text.contains("element face 1\n"));
    }

    #[test]
    fn binary_ply_has_the_stated_size() {
        let bytes = encode(
            &one_triangle(),
            PlyEncoding::BinaryLittleEndian,
            PlyColorType::Float,
        );
        let text = String::from_utf8_lossy(&bytes);
        let header_len = text.find("end_header\n").unwrap() + "end_header\n".len();
        // 3 vertices of 6 floats, one face of a count byte and 3 uints.
        assert_eq!(bytes.len() - header_len, 3 * 24 + 13);
    }
}
