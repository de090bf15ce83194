//! The writer of computed scenes, in the 2007 program's output format: one
//! `objectdef name="scene"` in the head holding one `triangleset` per entity
//! (under the entity's name) with one `triangle` per triangle carrying its
//! `emission`, `reflectivity` and `radiosity` and its world-space vertices,
//! and a body that instantiates it once.
//!
//! Unlike the 2007 program (6 significant digits), numbers are written with
//! Rust's shortest round-trip formatting, so that reading the file back
//! gives the same triangles bit for bit: a computed scene can be resumed
//! without drift. [`write_computed`] writes to a temporary file in the
//! target's folder and renames it into place, so a failure never leaves a
//! half-written file under the target name.

use super::{Rgb, Scene, SceneError};
use std::fmt::Write as _;
use std::io::{self, Write};
use std::path::Path;

/// Writes `scene` in the 2007 computed format to `path`, atomically
/// (see [`crate::atomic_file`]).
pub fn write_computed(path: &Path, scene: &Scene) -> Result<(), SceneError> {
    write_computed_noted(path, scene, None)
}

/// [`write_computed`] with `note` in an XML comment after the declaration
/// (how the scene was computed, such as the cut chosen); the reader skips
/// comments, so the file loads as without it.
pub fn write_computed_noted(
    path: &Path,
    scene: &Scene,
    note: Option<&str>,
) -> Result<(), SceneError> {
    crate::atomic_file::write_atomically(path, |out| write_computed_noted_to(out, scene, note))
        .map_err(|source| SceneError::Write {
            path: path.to_owned(),
            source,
        })
}

/// A number in the shortest form that reads back to the same bits.
pub fn format_number(value: f64) -> String {
    let magnitude = value.abs();
    if magnitude != 0.0 && !(1e-5..1e16).contains(&magnitude) {
        format!("{value:e}")
    } else {
        format!("{value}")
    }
}

fn colour(rgb: Rgb) -> String {
    format!(
        "{},{},{}",
        format_number(rgb[0]),
        format_number(rgb[1]),
        format_number(rgb[2])
    )
}

/// Escapes text for a double-quoted attribute value.
fn escape_attribute(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\n' => out.push_str("&#10;"),
            '\r' => out.push_str("&#13;"),
            '\t' => out.push_str("&#9;"),
            c => out.push(c),
        }
    }
    out
}

/// Writes `scene` in the 2007 computed format to `out`.
pub fn write_computed_to(out: &mut dyn Write, scene: &Scene) -> io::Result<()> {
    write_computed_noted_to(out, scene, None)
}

/// [`write_computed_to`] with `note` in a comment after the declaration.
fn write_computed_noted_to(
    out: &mut dyn Write,
    scene: &Scene,
    note: Option<&str>,
) -> io::Result<()> {
    out.write_all(b"<?xml version=\"1.0\" encoding=\"utf-8\"?>\n")?;
    if let Some(note) = note {
        // "--" may not appear inside a comment.
        let mut text = note.replace('\n', " ");
        while text.contains("--") {
            text = text.replace("--", "- -");
        }
        writeln!(out, "<!-- {} -->", text.trim_end_matches('-'))?;
    }
    out.write_all(b"<scene>\n\t<head>\n")?;
    if let Some(camera) = &scene.camera {
        let v = |p: glam::DVec3| {
            format!(
                "{},{},{}",
                format_number(p.x),
                format_number(p.y),
                format_number(p.z)
            )
        };
        writeln!(
            out,
            "\t\t<camera eye=\"{}\" target=\"{}\" up=\"{}\" fov=\"{}\"/>",
            v(camera.eye),
            v(camera.target),
            v(camera.up),
            format_number(camera.fov_y_degrees)
        )?;
    }
    out.write_all(b"\t\t<objectdef name=\"scene\">\n")?;
    let mut buffer = String::new();
    for entity in &scene.entities {
        writeln!(
            out,
            "\t\t\t<triangleset name=\"{}\">",
            escape_attribute(&entity.name)
        )?;
        for triangle in &entity.triangles {
            buffer.clear();
            let m = triangle.material;
            let _ = writeln!(
                buffer,
                "\t\t\t\t<triangle emission=\"{}\" reflectivity=\"{}\" radiosity=\"{}\">",
                colour(m.emission),
                colour(m.reflectivity),
                colour(m.radiosity)
            );
            for v in triangle.vertices {
                let _ = writeln!(
                    buffer,
                    "\t\t\t\t\t<vertex x=\"{}\" y=\"{}\" z=\"{}\"/>",
                    format_number(v.x),
                    format_number(v.y),
                    format_number(v.z)
                );
            }
            buffer.push_str("\t\t\t\t</triangle>\n");
            out.write_all(buffer.as_bytes())?;
        }
        out.write_all(b"\t\t\t</triangleset>\n")?;
    }
    out.write_all(b"\t\t</objectdef>\n\t</head>\n\t<body>\n\t\t<object name=\"scene\"/>\n\t</body>\n</scene>\n")?;
    out.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_read_back_to_the_same_bits() {
        for value in [
            0.0,
            -0.0,
            0.1,
            1.0 / 3.0,
            -2.5e-300,
            1.7976931348623157e308,
            5e-324,
            123456789.123,
            -1e-5,
            9.999999e15,
        ] {
            let text = format_number(value);
            let back: f64 = text.parse().unwrap();
            assert_eq!(back.to_bits(), value.to_bits(), "{value} -> {text}");
        }
        assert_eq!(format_number(0.9), "0.9");
        assert_eq!(format_number(-10.0), "-10");
    }

    #[test]
    fn attribute_values_are_escaped() {
        assert_eq!(escape_attribute("a\"<&>b"), "a&quot;&lt;&amp;&gt;b");
    }
}
