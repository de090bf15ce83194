//! Compatibility with the 2007 RRV program: patch counts of its sample rooms
//! at several `divide` values, and patch-for-patch geometry against its own
//! output for `room3.xml` at divide 1. Teapots are left out everywhere: the
//! 2007 program used a fixed teapot mesh, rrv tessellates its own.
//!
//! The samples live in `../shared/scenes/rrv/` (never copied into the
//! repository). Without them the tests print why they did nothing, and fail
//! when the environment variable `CI` is set.

use glam::DVec3;
use rrv::mesh::{divide, Mesh};
use rrv::scene::{load_scene, Scene};
use std::path::{Path, PathBuf};

fn samples() -> Option<PathBuf> {
    let folder = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes/rrv");
    if folder.join("room3.xml").is_file() {
        return Some(folder);
    }
    let message = format!(
        "2007 sample scenes not found in {}: compatibility test skipped",
        folder.display()
    );
    if std::env::var_os("CI").is_some() {
        panic!("{message} (CI is set, so this is a failure)");
    }
    eprintln!("{message}");
    None
}

fn load(name: &str) -> Option<Scene> {
    let folder = samples()?;
    Some(load_scene(&folder.join(name)).unwrap_or_else(|e| panic!("{e}")))
}

/// Patches of every entity not named "teapot".
fn non_teapot_patches(mesh: &Mesh) -> usize {
    mesh.entity_names()
        .iter()
        .zip(mesh.entity_patch_ranges())
        .filter(|(name, _)| name.as_str() != "teapot")
        .map(|(_, range)| range.len())
        .sum()
}

fn check_counts(scene_name: &str, expected: &[(f64, usize)]) {
    let Some(scene) = load(scene_name) else {
        return;
    };
    for &(max_area, patches) in expected {
        let mesh = divide(&scene, max_area).unwrap();
        assert_eq!(
            non_teapot_patches(&mesh),
            patches,
            "{scene_name} at divide {max_area}"
        );
        assert!(mesh
            .patches()
            .iter()
            .all(|p| p.area <= max_area * (1.0 + 1e-6)));
    }
}

#[test]
fn room3_patch_counts_match_the_2007_program() {
    check_counts(
        "room3.xml",
        &[(100.0, 1404), (2.0, 5064), (1.0, 5928), (0.5, 16536)],
    );
}

#[test]
fn room2_patch_counts_match_the_2007_program() {
    check_counts("room2.xml", &[(1000.0, 356), (4.0, 3584)]);
}

/// Entity names and triangles of a scene, teapots left out.
fn non_teapot_entities(
    names: &[String],
    triangles: Vec<Vec<[DVec3; 3]>>,
) -> Vec<(String, Vec<[DVec3; 3]>)> {
    names
        .iter()
        .cloned()
        .zip(triangles)
        .filter(|(name, _)| name != "teapot")
        .collect()
}

#[test]
fn room3_at_divide_1_matches_the_2007_output_patch_for_patch() {
    let Some(folder) = samples() else {
        return;
    };
    let scene = load_scene(&folder.join("room3.xml")).unwrap();
    let mesh = divide(&scene, 1.0).unwrap();
    let ours = non_teapot_entities(
        mesh.entity_names(),
        mesh.entity_patch_ranges()
            .iter()
            .map(|r| {
                mesh.patches()[r.start as usize..r.end as usize]
                    .iter()
                    .map(|p| p.vertices)
                    .collect()
            })
            .collect(),
    );
    let computed = load_scene(&folder.join("room3-2007-divide1-steps32.xml")).unwrap();
    let theirs = non_teapot_entities(
        &computed
            .entities
            .iter()
            .map(|e| e.name.clone())
            .collect::<Vec<_>>(),
        computed
            .entities
            .iter()
            .map(|e| e.triangles.iter().map(|t| t.vertices).collect())
            .collect(),
    );

    let names = |list: &[(String, Vec<[DVec3; 3]>)]| -> Vec<String> {
        list.iter().map(|(n, _)| n.clone()).collect()
    };
    assert_eq!(names(&ours), names(&theirs), "entity names and order");

    let (lo, hi) = mesh.bounding_box();
    let tolerance = 1e-4 * (hi - lo).max_element();
    let mut compared = 0;
    for ((name, a), (_, b)) in ours.iter().zip(&theirs) {
        assert_eq!(a.len(), b.len(), "patch count of {name}");
        for (i, (pa, pb)) in a.iter().zip(b).enumerate() {
            for k in 0..3 {
                let d = (pa[k] - pb[k]).abs().max_element();
                assert!(
                    d <= tolerance,
                    "{name} patch {i} vertex {k}: {} vs 2007 {} (off by {d})",
                    pa[k],
                    pb[k]
                );
            }
            compared += 1;
        }
    }
    assert_eq!(compared, 5928);
}

#[test]
fn the_2007_output_loads_with_its_entity_names() {
    let Some(scene) = load("room3-2007-divide1-steps32.xml") else {
        return;
    };
    let names: Vec<&str> = scene.entities.iter().map(|e| e.name.as_str()).collect();
    let mut expected = vec!["first"; 6];
    expected.extend(["cuboid", "cuboid", "cuboid", "teapot"]);
    expected.extend(["globe", "barrel", "globe", "barrel", "globe", "barrel"]);
    assert_eq!(names, expected);
    // The teapot's 3752 triangles plus the 5928 others.
    assert_eq!(scene.triangle_count(), 3752 + 5928);
    // Its own patches stay as they are at divide 1.
    let mesh = divide(&scene, 1.0).unwrap();
    assert_eq!(mesh.patch_count(), scene.triangle_count());
}

fn one_triangle_scene(vertices: [DVec3; 3]) -> Scene {
    Scene {
        entities: vec![rrv::scene::Entity {
            name: "t".into(),
            triangles: vec![rrv::scene::Triangle {
                vertices,
                material: Default::default(),
            }],
        }],
        ..Scene::default()
    }
}

#[test]
fn a_split_makes_the_2007_children_in_the_2007_order() {
    let v = [
        DVec3::new(0.0, 0.0, 0.0),
        DVec3::new(4.0, 0.0, 0.0),
        DVec3::new(0.0, 2.0, 0.0),
    ];
    // Area 4: one split at divide 1 (children of area exactly 1 are kept).
    let mesh = divide(&one_triangle_scene(v), 1.0).unwrap();
    let m01 = (v[0] + v[1]) / 2.0;
    let m12 = (v[1] + v[2]) / 2.0;
    let m20 = (v[2] + v[0]) / 2.0;
    let got: Vec<[DVec3; 3]> = mesh.patches().iter().map(|p| p.vertices).collect();
    assert_eq!(
        got,
        [
            [v[0], m01, m20],
            [v[1], m12, m01],
            [v[2], m20, m12],
            [m12, m20, m01]
        ]
    );
    assert!(mesh
        .patches()
        .iter()
        .all(|p| p.area == 1.0 && p.normal == DVec3::Z));
}

#[test]
fn pieces_leave_the_queue_breadth_first_across_an_entity() {
    // A pillar as in room3: its 3x3 ends (triangles of 4.5, two splits)
    // finish before its 3x20 sides (triangles of 30, three splits) although
    // the sides come first in the cuboid (faces -x, +x, -y, +y, -z, +z).
    let mut b = rrv::scene::SceneBuilder::new();
    b.define_primitive(
        "pillar",
        rrv::scene::builder::Primitive::Cuboid,
        Default::default(),
    )
    .unwrap();
    b.push(rrv::scene::transform::Transform::Scale(DVec3::new(
        3.0, 20.0, 3.0,
    )));
    b.instance("pillar").unwrap();
    let mesh = divide(&b.build().unwrap(), 1.0).unwrap();
    assert_eq!(mesh.patch_count(), 4 * 16 + 8 * 64);
    let normals: Vec<DVec3> = mesh.patches().iter().map(|p| p.normal.round()).collect();
    assert!(normals[..32].iter().all(|n| *n == -DVec3::Y));
    assert!(normals[32..64].iter().all(|n| *n == DVec3::Y));
    assert!(normals[64..192].iter().all(|n| *n == -DVec3::X));
    assert!(normals[192..320].iter().all(|n| *n == DVec3::X));
    let total: f64 = mesh.patches().iter().map(|p| p.area).sum();
    assert!((total - (4.0 * 3.0 * 20.0 + 2.0 * 9.0)).abs() < 1e-9);
}

#[test]
fn area_ties_are_decided_as_the_2007_program_decided_them() {
    // room3's table: top triangles with legs 8 and 8 (area 32), side
    // triangles with legs 8 and 4 (area 16). Single-precision Heron puts
    // the top pieces of exact area 2 and 0.5 just above the limit (split)
    // and the side pieces of exact area 1 just below it (kept).
    let top = [
        DVec3::new(-7.0, -5.0, -7.0),
        DVec3::new(-7.0, -5.0, 1.0),
        DVec3::new(1.0, -5.0, 1.0),
    ];
    let side = [
        DVec3::new(-7.0, -9.0, -7.0),
        DVec3::new(-7.0, -9.0, 1.0),
        DVec3::new(-7.0, -5.0, 1.0),
    ];
    assert_eq!(rrv::mesh::depth_for_triangle(&top, 2.0), 3);
    assert_eq!(rrv::mesh::depth_for_triangle(&top, 0.5), 4);
    assert_eq!(rrv::mesh::depth_for_triangle(&side, 1.0), 2);
    assert_eq!(
        divide(&one_triangle_scene(top), 2.0).unwrap().patch_count(),
        64
    );
    assert_eq!(
        divide(&one_triangle_scene(side), 1.0)
            .unwrap()
            .patch_count(),
        16
    );
    // Away from ties the test is the exact area.
    assert_eq!(rrv::mesh::depth_for_triangle(&top, 2.1), 2);
    assert_eq!(rrv::mesh::depth_for_triangle(&side, 0.99), 3);
}

#[test]
fn a_divide_that_is_not_a_positive_area_is_refused() {
    let scene = one_triangle_scene([DVec3::ZERO, DVec3::X, DVec3::Y]);
    for bad in [0.0, -1.0, f64::NAN] {
        assert!(divide(&scene, bad).is_err(), "divide {bad}");
    }
}
