//! Scenes from other tools: one scene built in code, written as RRV XML,
//! OBJ with MTL and glTF, computes to the same radiosity from each; what
//! `rrv export` writes reads back as the same patches; the shipped OBJ
//! example reads as `tobj` (a reader sharing no code with rrv's) reads it;
//! and mutated OBJ, MTL, glTF and GLB files give a typed error or a scene,
//! never a panic.

use glam::DVec3;
use proptest::prelude::*;
use rrv::export::materials::{gltf_with_materials, obj_with_materials};
use rrv::export::{export, ExportOptions};
use rrv::mesh::divide;
use rrv::pipeline::{compute_scene, EngineChoice, Options, PatchTarget, Silent};
use rrv::scene::import::gltf::parse_gltf;
use rrv::scene::import::obj::parse_obj;
use rrv::scene::import::ply::parse_ply;
use rrv::scene::shapes::axis_box;
use rrv::scene::{load, write_computed, Material, Rgb, Scene, SceneError, SceneFormat};
use std::path::{Path, PathBuf};

/// A closed room (inward box) with a lamp panel and a box on the floor:
/// coordinates and colours exact in 32-bit floats, so that glTF's f32
/// storage loses nothing.
fn room_in_code() -> Scene {
    let wall = Material {
        reflectivity: Rgb::new(0.75, 0.5, 0.25),
        ..Material::default()
    };
    let lamp = Material {
        emission: Rgb::new(8.0, 6.0, 4.0),
        reflectivity: Rgb::splat(0.5),
        ..Material::default()
    };
    let crate_material = Material {
        reflectivity: Rgb::splat(0.625),
        ..Material::default()
    };
    let mut room = axis_box("room", DVec3::ZERO, DVec3::new(4.0, 3.0, 4.0), true, wall);
    // The ceiling's first triangle becomes the lamp's colour by triangle,
    // so that one entity holds two materials.
    room.triangles[0].material = lamp;
    let block = axis_box(
        "block",
        DVec3::new(1.0, 0.5, 1.0),
        DVec3::new(2.0, 1.5, 2.0),
        false,
        crate_material,
    );
    let mut builder = rrv::scene::SceneBuilder::new();
    builder.add_entity(room);
    builder.add_entity(block);
    builder.build().unwrap()
}

fn cpu_options() -> Options {
    let mut options = Options::default();
    options.engine.choice = EngineChoice::Cpu;
    options.patches = PatchTarget::Count(200);
    options.tolerance = 1e-9;
    options
}

#[test]
fn a_scene_computes_to_the_same_radiosity_from_xml_obj_and_gltf() {
    let dir = tempfile::tempdir().unwrap();
    let scene = room_in_code();
    let xml = dir.path().join("room.xml");
    write_computed(&xml, &scene).unwrap();
    let (obj_text, mtl_text) = obj_with_materials(&scene, "room.mtl");
    let obj = dir.path().join("room.obj");
    std::fs::write(&obj, obj_text).unwrap();
    std::fs::write(dir.path().join("room.mtl"), mtl_text).unwrap();
    let gltf = dir.path().join("room.gltf");
    std::fs::write(&gltf, gltf_with_materials(&scene).unwrap()).unwrap();

    let options = cpu_options();
    let mut results = Vec::new();
    for path in [&xml, &obj, &gltf] {
        let imported = load(path, None).unwrap_or_else(|e| panic!("{e}"));
        assert!(imported.notices.is_empty(), "{:?}", imported.notices);
        assert_eq!(
            imported.scene.entities,
            scene.entities,
            "{}",
            path.display()
        );
        let report = compute_scene(path, imported.scene, &options, &mut Silent).unwrap();
        assert!(report.solution.info.converged);
        results.push(report);
    }
    let reference = &results[0];
    let patches = reference.prepared.mesh.patch_count();
    assert!((100..=200).contains(&patches), "{patches}");
    // Light reaches every wall: the comparison is of non-trivial values.
    let lit = reference
        .solution
        .radiosity
        .iter()
        .filter(|b| b[0] > 0.05)
        .count();
    assert_eq!(lit, patches);
    for other in &results[1..] {
        assert_eq!(
            other.prepared.mesh.patches(),
            reference.prepared.mesh.patches()
        );
        for (a, b) in other
            .solution
            .radiosity
            .iter()
            .zip(&reference.solution.radiosity)
        {
            for c in 0..3 {
                assert!(
                    (a[c] - b[c]).abs() <= 1e-9 * b[c].abs().max(1.0),
                    "{a:?} vs {b:?}"
                );
            }
        }
    }
}

/// `rrv export` writes patches in 32-bit floats with radiosity colours;
/// read back, they are the same patches to f32 precision, entity by
/// entity, with the default material (the colours are radiosity, not
/// materials).
#[test]
fn exported_obj_and_gltf_read_back_as_the_same_patches() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = divide(&room_in_code(), 0.5).unwrap();
    let radiosity = vec![Rgb::splat(0.5); mesh.patch_count()];
    for name in ["lit.obj", "lit.gltf", "lit.glb", "lit.ply"] {
        let path = dir.path().join(name);
        export(&mesh, &radiosity, &path, &ExportOptions::default()).unwrap();
        let imported = load(&path, None).unwrap_or_else(|e| panic!("{name}: {e}"));
        let names: Vec<&str> = imported
            .scene
            .entities
            .iter()
            .map(|e| e.name.as_str())
            .collect();
        if name.ends_with(".ply") {
            // PLY has no groups: one entity named after the file.
            assert_eq!(names, ["lit"]);
        } else {
            assert_eq!(names, mesh.entity_names(), "{name}");
        }
        let triangles: Vec<_> = imported.scene.triangles().collect();
        assert_eq!(triangles.len(), mesh.patch_count(), "{name}");
        for (t, p) in triangles.iter().zip(mesh.patches()) {
            for (a, b) in t.vertices.iter().zip(&p.vertices) {
                assert!((*a - *b).length() < 1e-6, "{name}: {a} vs {b}");
            }
        }
    }
}

fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenes")
        .join(name)
}

#[test]
fn the_shipped_obj_reads_as_tobj_reads_it() {
    let path = example("blender-room.obj");
    let imported = load(&path, None).unwrap();
    let scene = &imported.scene;
    assert!(imported.notices.is_empty(), "{:?}", imported.notices);
    let names: Vec<&str> = scene.entities.iter().map(|e| e.name.as_str()).collect();
    assert_eq!(names, ["Room", "Lamp", "Box"]);
    let (models, materials) = tobj::load_obj(
        &path,
        &tobj::LoadOptions {
            triangulate: true,
            single_index: true,
            ..tobj::LoadOptions::default()
        },
    )
    .unwrap();
    let materials = materials.unwrap();
    let ours: Vec<_> = scene.triangles().collect();
    let mut theirs = Vec::new();
    for model in &models {
        let m = &model.mesh;
        let kd = m.material_id.and_then(|i| materials[i].diffuse).unwrap();
        for t in m.indices.chunks(3) {
            let p = |i: u32| {
                let i = i as usize * 3;
                DVec3::new(
                    m.positions[i].into(),
                    m.positions[i + 1].into(),
                    m.positions[i + 2].into(),
                )
            };
            theirs.push(([p(t[0]), p(t[1]), p(t[2])], kd));
        }
    }
    assert_eq!(ours.len(), theirs.len());
    assert_eq!(ours.len(), 2 * (6 + 1 + 5));
    for (a, (vertices, kd)) in ours.iter().zip(&theirs) {
        for (x, y) in a.vertices.iter().zip(vertices) {
            assert!((*x - *y).length() < 1e-6, "{x} vs {y}");
        }
        for (ours, theirs) in a.material.reflectivity.0.iter().zip(kd) {
            assert!((ours - f64::from(*theirs)).abs() < 1e-6);
        }
    }
    let lamp = &scene.entities[1].triangles[0].material;
    assert_eq!(lamp.emission, Rgb::new(17.0, 12.0, 4.0));
    // The area tobj and rrv agree on: a closed room 4 x 3 x 4, a 1 m lamp
    // and five 1 m faces of the box.
    let area: f64 = scene.triangles().map(|t| t.area()).sum();
    assert!(
        (area - (2.0 * 16.0 + 4.0 * 12.0 + 1.0 + 5.0)).abs() < 1e-9,
        "{area}"
    );
}

#[test]
fn format_is_forced_or_comes_from_the_extension() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read(example("blender-room.obj")).unwrap();
    std::fs::copy(
        example("blender-room.mtl"),
        dir.path().join("blender-room.mtl"),
    )
    .unwrap();
    let disguised = dir.path().join("room.txt");
    std::fs::write(&disguised, &text).unwrap();
    let as_xml = load(&disguised, None).unwrap_err();
    assert!(as_xml.to_string().contains("not an XML scene"), "{as_xml}");
    let forced = load(&disguised, Some(SceneFormat::Obj)).unwrap();
    assert_eq!(forced.scene.triangle_count(), 24);
}

/// Replaces `bytes[at..at + len]` with `with`.
fn splice(bytes: &[u8], at: usize, len: usize, with: &[u8]) -> Vec<u8> {
    let at = at.min(bytes.len());
    let end = (at + len).min(bytes.len());
    let mut out = bytes[..at].to_vec();
    out.extend_from_slice(with);
    out.extend_from_slice(&bytes[end..]);
    out
}

/// What a mutation puts in: text that breaks numbers, indices and
/// statements, or raw bytes.
fn insertion() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        prop::sample::select(vec![
            "nan",
            "-inf",
            "1e309",
            "0",
            "-1",
            "-99999999999",
            "4294967296",
            "/",
            "//",
            "f",
            "v",
            "\n",
            "usemtl ",
            "mtllib ",
            "newmtl ",
            "Kd 2",
            "Ke -1",
            "o",
            "g",
            "#",
            "\u{0}",
            "\u{ff}",
            "\"",
            "{",
            "}",
            "[",
            "]",
            ",",
            ":",
            "null",
            "2147483648",
            "-5",
            "1.5",
            "\"mode\":1",
            "\"POSITION\"",
            "\"children\":[0]",
        ])
        .prop_map(|s| s.as_bytes().to_vec()),
        prop::collection::vec(any::<u8>(), 0..8),
    ]
}

/// A scene read, or a typed scene error: anything but a panic. The error
/// must name the file.
fn no_panic(
    result: Result<rrv::scene::Imported, SceneError>,
    file: &str,
) -> Result<(), TestCaseError> {
    if let Err(e) = result {
        let message = e.to_string();
        prop_assert!(message.contains(file), "{message}");
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn mutated_obj_and_mtl_files_never_panic(
        at in 0usize..2000, len in 0usize..6, with in insertion(), in_mtl in any::<bool>()
    ) {
        let dir = tempfile::tempdir().unwrap();
        let obj = std::fs::read(example("blender-room.obj")).unwrap();
        let mtl = std::fs::read(example("blender-room.mtl")).unwrap();
        let (obj, mtl) = if in_mtl {
            let at = at % mtl.len();
            (obj, splice(&mtl, at, len, &with))
        } else {
            let at = at % obj.len();
            (splice(&obj, at, len, &with), mtl)
        };
        std::fs::write(dir.path().join("blender-room.mtl"), &mtl).unwrap();
        let path = dir.path().join("room.obj");
        no_panic(parse_obj(&String::from_utf8_lossy(&obj), &path), if in_mtl { "blender-room.mtl" } else { "room.obj" })?;
    }

    #[test]
    fn mutated_gltf_and_glb_files_never_panic(
        at in 0usize..100_000, len in 0usize..6, with in insertion(), binary in any::<bool>()
    ) {
        let scene = room_in_code();
        let gltf = gltf_with_materials(&scene).unwrap();
        let (bytes, name) = if binary {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("t.glb");
            let mesh = divide(&scene, f64::INFINITY).unwrap();
            export(&mesh, &vec![Rgb::splat(0.5); mesh.patch_count()], &path, &ExportOptions::default()).unwrap();
            (std::fs::read(&path).unwrap(), "t.glb")
        } else {
            (gltf, "t.gltf")
        };
        let at = at % bytes.len();
        let mutated = splice(&bytes, at, len, &with);
        no_panic(parse_gltf(&mutated, Path::new(name)), name)?;
    }

    #[test]
    fn mutated_ply_files_never_panic(
        at in 0usize..100_000, len in 0usize..6, with in insertion(), ascii in any::<bool>()
    ) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.ply");
        let mesh = divide(&room_in_code(), f64::INFINITY).unwrap();
        let options = ExportOptions::default().with_ply_encoding(if ascii { rrv::export::PlyEncoding::Ascii } else { rrv::export::PlyEncoding::BinaryLittleEndian });
        export(&mesh, &vec![Rgb::splat(0.5); mesh.patch_count()], &path, &options).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let at = at % bytes.len();
        no_panic(parse_ply(&splice(&bytes, at, len, &with), Path::new("t.ply")), "t.ply")?;
    }
}

/// OBJ text of a fan: a hub at the origin and `n` slivers over a half
/// circle of radius 100 in the plane z = 0 (`f 1 k k+1`).
fn fan_obj(n: usize) -> String {
    let mut text = String::from("v 0 0 0\n");
    for k in 0..=n {
        let a = std::f64::consts::PI * k as f64 / n as f64;
        text += &format!("v {} {} 0\n", 100.0 * a.cos(), 100.0 * a.sin());
    }
    for k in 0..n {
        text += &format!("f 1 {} {}\n", k + 2, k + 3);
    }
    text
}

#[test]
fn a_fan_of_slivers_loads_every_triangle_in_the_open() {
    let n = 5000;
    let imported = parse_obj(&fan_obj(n), Path::new("/nonexistent/fan.obj")).unwrap();
    let scene = &imported.scene;
    assert_eq!(scene.triangle_count(), n);
    assert_eq!((scene.degenerate_dropped, scene.duplicate_dropped), (0, 0));
    // One hub: n + 1 spokes and n rim edges, the rim and the two outer
    // spokes open.
    let report = rrv::mesh::enclosure_report(scene);
    assert_eq!(
        (report.edge_count, report.open_edge_count),
        (2 * n + 1, n + 2)
    );
    let mesh = divide(scene, f64::INFINITY).unwrap();
    assert_eq!(mesh.patch_count(), n);
    // Slivers side by side in one plane press against nothing.
    assert_eq!(mesh.hidden_and_partial_counts(), (0, 0));
}

#[test]
fn a_long_convex_face_is_cut_into_n_minus_2_triangles_of_its_area() {
    // One face of 2,000 corners on a circle in a tilted plane.
    let n = 2_000;
    let corner = |k: usize| {
        let a = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
        let (x, y) = (a.cos(), a.sin());
        DVec3::new(x, y, 0.25 * x + 0.5 * y + 1.0)
    };
    let mut text = String::new();
    for k in 0..n {
        let p = corner(k);
        text += &format!("v {} {} {}\n", p.x, p.y, p.z);
    }
    text += "f";
    for k in 1..=n {
        text += &format!(" {k}");
    }
    text += "\n";
    let imported = parse_obj(&text, Path::new("/nonexistent/disc.obj")).unwrap();
    let scene = &imported.scene;
    assert_eq!(scene.triangle_count(), n - 2);
    assert_eq!(scene.degenerate_dropped, 0);
    // The polygon's area (Newell) is the triangles' sum, all facing one way.
    let newell: DVec3 = (0..n).map(|k| corner(k).cross(corner((k + 1) % n))).sum();
    let area: f64 = scene.triangles().map(|t| t.area()).sum();
    assert!(
        (area - 0.5 * newell.length()).abs() <= 1e-9 * area,
        "{area} against {}",
        0.5 * newell.length()
    );
    let normal = newell.normalize();
    assert!(scene.triangles().all(|t| {
        let [a, b, c] = t.vertices;
        (b - a).cross(c - a).dot(normal) > 0.0
    }));
    // n rim edges and n - 3 diagonals inside; the rim is open.
    let report = rrv::mesh::enclosure_report(scene);
    assert_eq!((report.edge_count, report.open_edge_count), (2 * n - 3, n));
    let mesh = divide(scene, f64::INFINITY).unwrap();
    assert_eq!(mesh.hidden_and_partial_counts(), (0, 0));
}

#[test]
fn repeated_faces_are_dropped_with_a_warning_and_compute_as_without_them() {
    let dir = tempfile::tempdir().unwrap();
    let scene = room_in_code();
    let (obj_text, mtl_text) = obj_with_materials(&scene, "room.mtl");
    std::fs::write(dir.path().join("room.mtl"), mtl_text).unwrap();
    let single = dir.path().join("room.obj");
    std::fs::write(&single, &obj_text).unwrap();
    // Every face twice, the second time from another corner (the same
    // triangle turning the same way).
    let mut doubled = String::new();
    let mut faces = 0;
    for line in obj_text.lines() {
        doubled += line;
        doubled += "\n";
        if let Some(corners) = line.strip_prefix("f ") {
            let mut corners: Vec<&str> = corners.split_whitespace().collect();
            assert_eq!(corners.len(), 3, "{line}");
            corners.rotate_left(1);
            doubled += &format!("f {}\n", corners.join(" "));
            faces += 1;
        }
    }
    let twice = dir.path().join("twice.obj");
    std::fs::write(&twice, doubled).unwrap();
    let once = load(&single, None).unwrap().scene;
    let imported = load(&twice, None).unwrap();
    assert!(imported.notices.is_empty(), "{:?}", imported.notices);
    assert_eq!(faces, scene.triangle_count());
    assert_eq!(imported.scene.duplicate_dropped, faces);
    assert_eq!(imported.scene.entities, once.entities);
    assert_eq!(
        rrv::pipeline::duplicate_warning(&twice, &imported.scene),
        Some(format!(
            "warning: {}: dropped {faces} duplicate triangles (the same corners as an earlier one)",
            twice.display()
        ))
    );
    assert_eq!(rrv::pipeline::duplicate_warning(&single, &once), None);
    let options = cpu_options();
    let a = compute_scene(&single, once, &options, &mut Silent).unwrap();
    let b = compute_scene(&twice, imported.scene, &options, &mut Silent).unwrap();
    assert_eq!(a.prepared.mesh.patches(), b.prepared.mesh.patches());
    for (x, y) in a.solution.radiosity.iter().zip(&b.solution.radiosity) {
        for c in 0..3 {
            assert!(
                (x[c] - y[c]).abs() <= 1e-9 * y[c].abs().max(1.0),
                "{x:?} vs {y:?}"
            );
        }
    }
}
