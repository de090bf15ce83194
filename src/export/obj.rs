//! OBJ writer: one `o` object per entity, `v x y z r g b` vertices (the
//! vertex-colour extension MeshLab, Blender and tinyobjloader read; colours
//! sRGB-encoded in [0, 1], as those tools display them) and `f` faces with
//! 1-based indices. No material library: the colour is on the vertices, and
//! the per-patch look is the flat colour mode, whose vertices are not
//! shared.

use super::DisplayMesh;
use crate::render::tone::srgb_encode;
use std::fmt::Write as _;

/// The OBJ file for `display`.
pub fn encode(display: &DisplayMesh) -> Vec<u8> {
    let mut out = String::from("# rrv export: radiosity as vertex colours (v x y z r g b, sRGB)\n");
    for group in &display.groups {
        if group.triangles.is_empty() {
            continue;
        }
        let _ = writeln!(out, "o {}", object_name(&group.name));
        for v in group.vertices.clone() {
            let p = display.positions[v as usize];
            let c = display.colors[v as usize].map(|x| srgb_encode(x as f64));
            let _ = writeln!(
                out,
                "v {} {} {} {:.6} {:.6} {:.6}",
                p[0], p[1], p[2], c[0], c[1], c[2]
            );
        }
        for t in group.triangles.clone() {
            let [a, b, c] = display.triangles[t as usize];
            let _ = writeln!(out, "f {} {} {}", a + 1, b + 1, c + 1);
        }
    }
    out.into_bytes()
}

/// An entity name usable as an OBJ object name (one token, printable).
pub(super) fn object_name(name: &str) -> String {
    let cleaned: String = name
        .chars()
        .map(|c| {
            if c.is_whitespace() || c.is_control() {
                '_'
            } else {
                c
            }
        })
        .collect();
    if cleaned.is_empty() {
        "entity".to_owned()
    } else {
        cleaned
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::DisplayGroup;

    #[test]
    fn obj_has_colour_vertices_and_one_based_faces() {
        let display = DisplayMesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            colors: vec![[1.0, 0.0, 0.5]; 3],
            triangles: vec![[0, 1, 2]],
            groups: vec![
                DisplayGroup {
                    name: "left wall".into(),
                    vertices: 0..3,
                    triangles: 0..1,
                },
                DisplayGroup {
                    name: "empty".into(),
                    vertices: 3..3,
                    triangles: 1..1,
                },
            ],
        };
        let text = String::from_utf8(encode(&display)).unwrap();
        let lines: Vec<&str> = text.lines().skip(1).collect();
        assert_eq!(
            lines,
            [
                "o left_wall",
                "v 0 0 0 1.000000 0.000000 0.735357",
                "v 1 0 0 1.000000 0.000000 0.735357",
                "v 0 1 0 1.000000 0.000000 0.735357",
                "f 1 2 3"
            ]
        );
    }
}
