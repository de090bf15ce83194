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
    mesh.entity_names
        .iter()
        .zip(&mesh.entity_patch_ranges)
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
            .patches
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
        &mesh.entity_names,
        mesh.entity_patch_ranges
            .iter()
            .map(|r| {
                mesh.patches[r.start as usize..r.end as usize]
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
