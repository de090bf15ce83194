//! Bad scene files: each must give an error that names the file, the line
//! (and column) and the problem, and never a panic. A property test mutates
//! valid scenes at random and checks that loading never panics.

use crate::common;

use common::NASTY_VALUES;
use proptest::prelude::*;
use rrv::scene::{load_scene, parse_scene, SceneError};
use std::path::{Path, PathBuf};

/// Writes `text` as `name` in a fresh folder and loads it.
fn load_text(name: &str, text: &str) -> (tempfile::TempDir, Result<rrv::scene::Scene, SceneError>) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, text).unwrap();
    let result = load_scene(&path);
    (dir, result)
}

/// Loads `text` as room.xml and returns the error message.
fn error_of(text: &str) -> String {
    let (_dir, result) = load_text("room.xml", text);
    match result {
        Ok(scene) => panic!("loaded a bad scene: {} triangles", scene.triangle_count()),
        Err(e) => e.to_string(),
    }
}

fn assert_mentions(message: &str, place: &str, problem: &str) {
    assert!(
        message.contains(place),
        "message should name {place}: {message}"
    );
    assert!(
        message.contains(problem),
        "message should say {problem}: {message}"
    );
}

/// A one-triangle scene. Line 4 is `<triangleset{set_attributes}>` (its
/// first attribute at column 14); line 7 is `  {second_vertex}` (the
/// `<` at column 3, a first attribute at column 11, a second at 17).
fn triangle_scene(set_attributes: &str, second_vertex: &str) -> String {
    format!(
        "<scene>\n<head>\n<objectdef name=\"o\">\n<triangleset{set_attributes}>\n<triangle>\n\
         <vertex x=\"0\" y=\"0\" z=\"0\"/>\n  {second_vertex}\n<vertex x=\"0\" y=\"1\" z=\"0\"/>\n\
         </triangle>\n</triangleset>\n</objectdef>\n</head>\n<body>\n<object name=\"o\"/>\n</body>\n</scene>\n"
    )
}

const GOOD_VERTEX: &str = "<vertex x=\"1\" y=\"0\" z=\"0\"/>";

#[test]
fn the_template_itself_loads() {
    let (_dir, result) = load_text("room.xml", &triangle_scene("", GOOD_VERTEX));
    assert_eq!(result.unwrap().triangle_count(), 1);
}

#[test]
fn not_xml() {
    let message = error_of("this is a shopping list\nnot a scene\n");
    assert_mentions(&message, "room.xml:1:1", "not an XML scene");
}

#[test]
fn a_mismatched_closing_tag_is_not_xml() {
    let message = error_of("<scene>\n<head>\n</body>\n</scene>\n");
    assert_mentions(&message, "room.xml:3:", "not an XML scene");
}

#[test]
fn truncated_file() {
    let full = triangle_scene("", GOOD_VERTEX);
    let cut = &full[..full.find("</triangle>").unwrap()];
    let message = error_of(cut);
    assert_mentions(&message, "room.xml:", "truncated");
    assert!(message.contains("<triangle>"), "{message}");
    // Cut inside a tag.
    let message = error_of(&full[..full.find("z=\"0\"").unwrap()]);
    assert_mentions(&message, "room.xml:6:1", "truncated");
}

#[test]
fn unknown_element() {
    let text = triangle_scene("", "<sphere radius=\"1\"/>");
    let message = error_of(&text);
    assert_mentions(
        &message,
        "room.xml:7:3",
        "unknown element <sphere> in <triangle>",
    );
}

#[test]
fn vertex_without_z() {
    let message = error_of(&triangle_scene("", "<vertex x=\"1\" y=\"0\"/>"));
    assert_mentions(&message, "room.xml:7:3", "vertex has no attribute z");
}

#[test]
fn non_numeric_coordinate() {
    let message = error_of(&triangle_scene("", "<vertex x=\"1\" y=\"one\" z=\"0\"/>"));
    assert_mentions(
        &message,
        "room.xml:7:17",
        "y of vertex is not a number: \"one\"",
    );
}

#[test]
fn nan_and_infinity() {
    let message = error_of(&triangle_scene("", "<vertex x=\"NaN\" y=\"0\" z=\"0\"/>"));
    assert_mentions(
        &message,
        "room.xml:7:11",
        "x of vertex is not finite: \"NaN\"",
    );
    let message = error_of(&triangle_scene("", "<vertex x=\"1\" y=\"inf\" z=\"0\"/>"));
    assert_mentions(&message, "room.xml:7:17", "y of vertex is not finite");
    // Overflows to infinity too.
    let message = error_of(&triangle_scene("", "<vertex x=\"1\" y=\"1e999\" z=\"0\"/>"));
    assert_mentions(&message, "room.xml:7:17", "not finite");
}

#[test]
fn colour_with_two_components() {
    let message = error_of(&triangle_scene(" emission=\"1, 1\"", GOOD_VERTEX));
    assert_mentions(
        &message,
        "room.xml:4:14",
        "emission=\"1, 1\" of triangleset has 2 components",
    );
}

#[test]
fn colour_component_not_a_number() {
    let message = error_of(&triangle_scene(" radiosity=\"1,x,1\"", GOOD_VERTEX));
    assert_mentions(
        &message,
        "room.xml:4:14",
        "radiosity of triangleset is not a number",
    );
}

#[test]
fn negative_reflectivity() {
    let message = error_of(&triangle_scene(" reflectivity=\".5,-.1,.5\"", GOOD_VERTEX));
    assert_mentions(
        &message,
        "room.xml:4:14",
        "reflectivity of triangleset must not be negative",
    );
}

#[test]
fn reflectivity_above_one() {
    let message = error_of(&triangle_scene(" reflectivity=\"1,1.01,1\"", GOOD_VERTEX));
    assert_mentions(
        &message,
        "room.xml:4:14",
        "reflectivity of triangleset is above 1",
    );
    // Exactly 1 is legal.
    let (_dir, result) = load_text(
        "room.xml",
        &triangle_scene(" reflectivity=\"1,1,1\"", GOOD_VERTEX),
    );
    assert!(result.is_ok());
}

#[test]
fn object_naming_no_objectdef() {
    let text =
        triangle_scene("", GOOD_VERTEX).replace("<object name=\"o\"/>", "<object name=\"lamp\"/>");
    let message = error_of(&text);
    assert_mentions(
        &message,
        "room.xml:14:1",
        "object \"lamp\" names no objectdef",
    );
}

#[test]
fn object_without_name() {
    let text = triangle_scene("", GOOD_VERTEX).replace("<object name=\"o\"/>", "<object/>");
    let message = error_of(&text);
    assert_mentions(&message, "room.xml:14:1", "object has no attribute name");
}

#[test]
fn trianglenext_without_triangle() {
    let text = "<scene><head><objectdef name=\"o\"><triangleset>\n<trianglenext><vertex x=\"0\" y=\"0\" z=\"0\"/></trianglenext>\n</triangleset></objectdef></head></scene>";
    let message = error_of(text);
    assert_mentions(
        &message,
        "room.xml:2:1",
        "trianglenext has no triangle before it",
    );
}

#[test]
fn triangle_with_two_vertices() {
    let text = triangle_scene("", GOOD_VERTEX).replace("<vertex x=\"0\" y=\"1\" z=\"0\"/>\n", "");
    let message = error_of(&text);
    assert_mentions(
        &message,
        "room.xml:5:1",
        "triangle needs 3 vertex elements, has 2",
    );
}

fn definition_scene(file: &str) -> String {
    format!(
        "<scene>\n<head>\n  <objectdef name=\"o\" file=\"{file}\"/>\n</head>\n<body><object name=\"o\"/></body>\n</scene>\n"
    )
}

#[test]
fn file_cycle() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("a.xml"), definition_scene("b.xml")).unwrap();
    std::fs::write(dir.path().join("b.xml"), definition_scene("a.xml")).unwrap();
    let message = load_scene(&dir.path().join("a.xml"))
        .unwrap_err()
        .to_string();
    // The reference closing the cycle is in b.xml, line 3, attribute file.
    assert_mentions(&message, "b.xml:3:23", "file= cycle");
    assert!(message.contains("a.xml -> "), "{message}");
}

#[test]
fn a_file_naming_itself_is_a_cycle() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("self.xml"), definition_scene("self.xml")).unwrap();
    let message = load_scene(&dir.path().join("self.xml"))
        .unwrap_err()
        .to_string();
    assert_mentions(&message, "self.xml:3:23", "file= cycle");
}

#[test]
fn missing_file_target() {
    let message = error_of(&definition_scene("lamps/lamp.xml"));
    assert_mentions(&message, "room.xml:3:23", "file= target");
    assert!(message.contains("lamp.xml cannot be read"), "{message}");
}

#[test]
fn errors_inside_a_file_target_name_that_file() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("room.xml"), definition_scene("lamp.xml")).unwrap();
    std::fs::write(
        dir.path().join("lamp.xml"),
        "<objectdef>\n  <globe emission=\"1,1\"/>\n</objectdef>\n",
    )
    .unwrap();
    let message = load_scene(&dir.path().join("room.xml"))
        .unwrap_err()
        .to_string();
    assert_mentions(&message, "lamp.xml:2:10", "has 2 components");
}

#[test]
fn empty_scene() {
    let message = error_of("<scene>\n<head/>\n<body/>\n</scene>\n");
    assert_mentions(&message, "room.xml", "the scene has no triangles");
    // Only degenerate triangles: empty too, and the message counts them.
    let message = error_of(&triangle_scene("", "<vertex x=\"0\" y=\"0\" z=\"0\"/>"));
    assert_mentions(
        &message,
        "room.xml",
        "no triangles (1 degenerate triangles dropped)",
    );
}

#[test]
fn absurd_nesting_is_refused_without_overflowing_the_stack() {
    let depth = 100_000;
    let text = format!(
        "<scene><body>\n{}{}</body></scene>",
        "<translate dx=\"1\">".repeat(depth),
        "</translate>".repeat(depth)
    );
    let message = error_of(&text);
    assert_mentions(&message, "room.xml:2:", "nested more than 256 deep");
}

#[test]
fn missing_file() {
    let message = load_scene(Path::new("/nonexistent/room.xml"))
        .unwrap_err()
        .to_string();
    assert!(message.contains("/nonexistent/room.xml"), "{message}");
}

/// Valid scenes to mutate: every element kind, transforms, a strip.
const VALID_SCENES: [&str; 2] = [
    r#"<?xml version="1.0" encoding="utf-8"?>
<!DOCTYPE scene SYSTEM "http://dudka.cz/dtd/scene.dtd">
<scene>
  <head>
    <objectdef name="wall">
      <triangleset name="first" reflectivity=".9, .9, .9">
        <triangle emission="0,0,0">
          <vertex x="10.0" y="-10.0" z="0.0"/>
          <vertex x="10.0" y="10.0" z="0.0"/>
          <vertex x="-10.0" y="-10.0" z="0.0"/>
        </triangle>
        <trianglenext><vertex x="-10.0" y="10.0" z="0.0"/></trianglenext>
        <trianglenext radiosity="1,1,1"><vertex x="-12.0" y="10.0" z="0.0"/></trianglenext>
      </triangleset>
    </objectdef>
    <objectdef name="lamp"><globe emission="1,1,.9"/><barrel reflectivity="1,1,.8"/></objectdef>
    <objectdef name="box"><cuboid reflectivity=".3,.3,.9"/></objectdef>
    <camera eye="0,0,30" target="0,0,0" fov="45"/>
  </head>
  <body>
    <translate dx="10"><rotate angle="90" dy="1"><object name="wall"/></rotate></translate>
    <scale dx="3" dy="2"><shear dx="1"><object name="box"/></shear></scale>
    <translate dy="-.5"><rotate angle="30" dx="1" dy="1" dz="0"><object name="lamp"/></rotate></translate>
  </body>
</scene>
"#,
    "\u{feff}<scene><head><objectdef name=\"s\"><triangleset><triangle>\
     <vertex x=\"0\" y=\"0\" z=\"0\"/><vertex x=\"1\" y=\"0\" z=\"0\"/><vertex x=\"0\" y=\"1\" z=\"0\"/>\
     </triangle></triangleset></objectdef></head><body><object name=\"s\"/></body></scene>",
];

fn attribute_value_spans(text: &str) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    let bytes = text.as_bytes();
    let mut i = 0;
    while i + 1 < bytes.len() {
        if bytes[i] == b'=' && bytes[i + 1] == b'"' {
            if let Some(len) = text[i + 2..].find('"') {
                spans.push((i + 2, i + 2 + len));
                i += 2 + len;
            }
        }
        i += 1;
    }
    spans
}

fn try_parse(text: &str) {
    let origin = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("mutated.xml");
    // Any result is fine; a panic fails the property.
    let _ = parse_scene(text, &origin);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn byte_mutations_never_panic(
        which in 0..VALID_SCENES.len(),
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>(), 0u8..3), 1..8),
    ) {
        let mut bytes = VALID_SCENES[which].as_bytes().to_vec();
        for (index, byte, kind) in edits {
            if bytes.is_empty() { break; }
            let at = index.index(bytes.len());
            match kind {
                0 => bytes[at] = byte,
                1 => bytes.insert(at, byte),
                _ => bytes.truncate(at),
            }
        }
        try_parse(&String::from_utf8_lossy(&bytes));
    }

    #[test]
    fn attribute_mutations_never_panic(
        which in 0..VALID_SCENES.len(),
        edits in proptest::collection::vec((any::<prop::sample::Index>(), 0..NASTY_VALUES.len()), 1..4),
    ) {
        let mut text = VALID_SCENES[which].to_owned();
        for (index, value) in edits {
            let spans = attribute_value_spans(&text);
            let (start, end) = spans[index.index(spans.len())];
            text.replace_range(start..end, NASTY_VALUES[value]);
        }
        try_parse(&text);
    }
}

/// A 50 MB attribute value once went whole into the message (52 MB of
/// stderr); names and values from the file, and parser messages quoting
/// them, are cut wherever they appear.
#[test]
fn huge_names_and_values_are_cut_in_every_message() {
    let big = "a".repeat(200_000);
    let cases = [
        format!("<scene><head><objectdef name=\"o\"><cuboid reflectivity=\"{big},0,0\"/></objectdef></head></scene>"),
        format!("<scene><head><objectdef name=\"o\"><cuboid reflectivity=\"&{big};\"/></objectdef></head></scene>"),
        format!("<scene><head><{big}/></head></scene>"),
        format!("<scene><head></{big}></head></scene>"),
        format!("<scene><body><object name=\"{big}\"/></body></scene>"),
        format!("<scene><{big}>"),
    ];
    for text in cases {
        let message = error_of(&text);
        assert!(
            message.contains("room.xml:1:"),
            "{}",
            &message[..200.min(message.len())]
        );
        assert!(
            message.len() < 1000,
            "{} bytes: {}",
            message.len(),
            &message[..300]
        );
    }
}
