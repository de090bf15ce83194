//! Accuracy of the GPU hemicube engine against analytic form factors (the
//! GPU half of the table in issue #3), closure of enclosures, reciprocity,
//! and the engine's handling of bad input.
//!
//! The tests run on whatever adapter wgpu finds; in CI that is Mesa's
//! software Vulkan adapter. A test skips only when no adapter exists and
//! the environment variable `CI` is unset; in CI a missing adapter fails.

use crate::common;

use glam::DVec3;
use rrv::formfactor::gpu::{GpuHemicubeEngine, HemicubeParams, DEFAULT_RESOLUTION};
use rrv::formfactor::{entity_to_entity, FormFactorEngine, FormFactorError, FormFactorRow};
use rrv::gpu::GpuContext;
use rrv::mesh::{divide, EntityId, Mesh, PatchId};
use rrv::scene::shapes::{parallel_squares, perpendicular_rectangles, quad, unit_cube_inward};
use rrv::scene::{Entity, Material, Scene};
use std::sync::Arc;

fn context() -> Option<Arc<GpuContext>> {
    common::gpu_context("GPU form-factor tests")
}

fn engine(mesh: &Arc<Mesh>, resolution: u32) -> Option<GpuHemicubeEngine> {
    let context = context()?;
    let params = HemicubeParams::default().with_resolution(resolution);
    Some(GpuHemicubeEngine::new(context, mesh.clone(), params).expect("engine builds"))
}

fn all_rows(engine: &mut GpuHemicubeEngine) -> Vec<FormFactorRow> {
    let ids: Vec<PatchId> = (0..engine.mesh().patch_count() as u32)
        .map(PatchId)
        .collect();
    let rows = engine.compute_rows(&ids).expect("rows");
    for row in &rows {
        assert!(row.senders().windows(2).all(|w| w[0] < w[1]));
        assert!(row.factors().iter().all(|f| f.is_finite() && *f > 0.0));
    }
    rows
}

fn entity(mesh: &Mesh, name: &str) -> EntityId {
    EntityId(
        mesh.entity_names()
            .iter()
            .position(|n| n == name)
            .unwrap_or_else(|| panic!("no entity {name}")) as u32,
    )
}

fn assert_relative(what: &str, got: f64, expected: f64, tolerance: f64) {
    let error = (got - expected).abs() / expected;
    eprintln!(
        "{what}: {got:.6} (analytic {expected:.6}, error {:.3}%)",
        100.0 * error
    );
    assert!(
        error <= tolerance,
        "{what}: {got} differs from {expected} by {:.3}% (allowed {:.3}%)",
        100.0 * error,
        100.0 * tolerance
    );
}

/// Area-weighted relative reciprocity error: sum over pairs of
/// |A_i F_ij - A_j F_ji| over sum of (A_i F_ij + A_j F_ji) / 2.
fn reciprocity_error(mesh: &Mesh, rows: &[FormFactorRow]) -> f64 {
    let factor = |i: usize, j: u32| -> f64 {
        let row = &rows[i];
        row.senders()
            .binary_search(&j)
            .map(|k| row.factors()[k] as f64)
            .unwrap_or(0.0)
    };
    let (mut diff, mut total) = (0.0, 0.0);
    for (i, row) in rows.iter().enumerate() {
        for (&j, &f) in row.senders().iter().zip(row.factors()) {
            let forward = mesh.patches()[i].area * f as f64;
            let back = mesh.patches()[j as usize].area * factor(j as usize, i as u32);
            diff += (forward - back).abs() / 2.0;
            total += (forward + back) / 2.0;
        }
    }
    diff / total
}

/// Patch limit that cuts each unit face (two triangles) into 2 * 4^k patches.
fn divide_for(patches_per_unit_face: u32) -> f64 {
    // Off the exact tie, which the 2007 single-precision area test may split.
    1.0001 / patches_per_unit_face as f64
}

#[test]
fn cube_from_inside_matches_analytic_factors_and_rows_sum_to_one() {
    // 2 triangles x 4^4 = 512 patches per face.
    let mesh = Arc::new(divide(&unit_cube_inward(Material::default()), divide_for(512)).unwrap());
    assert_eq!(mesh.entity_patch_ranges()[0].len(), 512);
    let Some(mut engine) = engine(&mesh, 128) else {
        return;
    };
    let rows = all_rows(&mut engine);
    let (x0, x1, y0) = (
        entity(&mesh, "x0"),
        entity(&mesh, "x1"),
        entity(&mesh, "y0"),
    );
    assert_relative(
        "cube opposite faces",
        entity_to_entity(&mesh, &rows, x0, x1),
        0.199825,
        0.01,
    );
    assert_relative(
        "cube adjacent faces",
        entity_to_entity(&mesh, &rows, x0, y0),
        0.200044,
        0.01,
    );
    for face in 0..6 {
        for other in 0..6 {
            if face == other {
                continue;
            }
            let expected = if face / 2 == other / 2 {
                0.199825
            } else {
                0.200044
            };
            let got = entity_to_entity(&mesh, &rows, EntityId(face), EntityId(other));
            assert!(
                (got - expected).abs() / expected < 0.01,
                "{face}->{other}: {got}"
            );
        }
    }
    let worst = rows
        .iter()
        .map(|r| (r.sum() - 1.0).abs())
        .fold(0.0, f64::max);
    eprintln!("cube: worst row-sum error {worst:.2e}");
    assert!(worst <= 1e-3, "a cube row misses 1 by {worst}");
    // Per patch pair a hemicube is a point sample of a few pixels, so
    // A_i F_ij and A_j F_ji agree only on average; the face totals above
    // are reciprocal to about 0.02%.
    let reciprocity = reciprocity_error(&mesh, &rows);
    eprintln!(
        "cube (3072 patches, 128 px): area-weighted reciprocity error {:.2}%",
        100.0 * reciprocity
    );
    assert!(reciprocity < 0.10, "reciprocity error {reciprocity}");
}

fn two_faces(
    scene: &Scene,
    max_area: f64,
    resolution: u32,
) -> Option<(Arc<Mesh>, Vec<FormFactorRow>)> {
    let mesh = Arc::new(divide(scene, max_area).unwrap());
    let mut engine = engine(&mesh, resolution)?;
    let rows = all_rows(&mut engine);
    Some((mesh, rows))
}

#[test]
fn parallel_unit_squares_match_analytic_factors() {
    for (distance, expected) in [(0.5, 0.415253), (1.0, 0.199825), (2.0, 0.068590)] {
        // 128 patches per square.
        let scene = parallel_squares(1.0, distance, Material::default());
        let Some((mesh, rows)) = two_faces(&scene, divide_for(128), 128) else {
            return;
        };
        assert_eq!(mesh.patch_count(), 256);
        let (bottom, top) = (entity(&mesh, "bottom"), entity(&mesh, "top"));
        assert_relative(
            &format!("squares at {distance}, bottom to top"),
            entity_to_entity(&mesh, &rows, bottom, top),
            expected,
            0.01,
        );
        assert_relative(
            &format!("squares at {distance}, top to bottom"),
            entity_to_entity(&mesh, &rows, top, bottom),
            expected,
            0.01,
        );
        if distance == 1.0 {
            let reciprocity = reciprocity_error(&mesh, &rows);
            eprintln!(
                "squares at 1 (128 patches each, 128 px): area-weighted reciprocity error {:.2}%",
                100.0 * reciprocity
            );
            assert!(reciprocity < 0.05, "reciprocity error {reciprocity}");
        }
    }
}

#[test]
fn perpendicular_rectangles_match_analytic_factors() {
    let scene = perpendicular_rectangles(1.0, 2.0, 1.0, Material::default());
    let Some((mesh, rows)) = two_faces(&scene, divide_for(128), 128) else {
        return;
    };
    let (w, h) = (entity(&mesh, "w"), entity(&mesh, "h"));
    assert_relative(
        "rectangles w -> h",
        entity_to_entity(&mesh, &rows, w, h),
        0.232853,
        0.01,
    );
    assert_relative(
        "rectangles h -> w",
        entity_to_entity(&mesh, &rows, h, w),
        0.116426,
        0.01,
    );
}

#[test]
fn small_receiver_under_a_unit_square_matches_the_point_factor() {
    // A 0.01-wide receiver centred 1 below the centre of a unit square.
    let material = Material::default();
    let p = DVec3::new;
    let (c, r) = (0.5, 0.005);
    let receiver = Entity {
        name: "receiver".into(),
        triangles: quad(
            p(c - r, c - r, 0.0),
            p(c + r, c - r, 0.0),
            p(c + r, c + r, 0.0),
            p(c - r, c + r, 0.0),
            material,
        )
        .to_vec(),
    };
    let square = Entity {
        name: "square".into(),
        triangles: quad(
            p(0.0, 0.0, 1.0),
            p(0.0, 1.0, 1.0),
            p(1.0, 1.0, 1.0),
            p(1.0, 0.0, 1.0),
            material,
        )
        .to_vec(),
    };
    let scene = Scene {
        entities: vec![receiver, square],
        ..Scene::default()
    };
    let Some((mesh, rows)) = two_faces(&scene, divide_for(32), 256) else {
        return;
    };
    let got = entity_to_entity(
        &mesh,
        &rows,
        entity(&mesh, "receiver"),
        entity(&mesh, "square"),
    );
    assert_relative("small receiver to unit square at 1", got, 0.239456, 0.005);
}

/// The unit cube with a floating box inside, its faces facing outwards:
/// a closed room with an occluder, so every row still sums to 1.
fn cube_with_box() -> Scene {
    let material = Material::default();
    let mut scene = unit_cube_inward(material);
    let (lo, hi) = (DVec3::new(0.3, 0.2, 0.35), DVec3::new(0.6, 0.5, 0.7));
    scene
        .entities
        .push(rrv::scene::shapes::axis_box("box", lo, hi, false, material));
    scene
}

#[test]
fn every_row_of_a_closed_room_with_an_occluder_sums_to_one() {
    let scene = cube_with_box();
    let centre = DVec3::new(0.45, 0.35, 0.525);
    for t in &scene.entities[6].triangles {
        let n = (t.vertices[1] - t.vertices[0]).cross(t.vertices[2] - t.vertices[0]);
        assert!(
            n.dot(t.vertices[0] - centre) > 0.0,
            "box faces face outwards"
        );
    }
    let Some((mesh, rows)) = two_faces(&scene, divide_for(128), 128) else {
        return;
    };
    let worst = rows
        .iter()
        .map(|r| (r.sum() - 1.0).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "cube with a box ({} patches): worst row-sum error {worst:.2e}",
        mesh.patch_count()
    );
    assert!(worst <= 1e-3, "a row misses 1 by {worst}");
    // The box hides part of the room: the floor's view of the ceiling drops
    // below the empty cube's 0.199825.
    let (y0, y1) = (entity(&mesh, "y0"), entity(&mesh, "y1"));
    let floor_to_ceiling = entity_to_entity(&mesh, &rows, y0, y1);
    assert!(
        floor_to_ceiling < 0.19,
        "floor to ceiling {floor_to_ceiling}"
    );
    let reciprocity = reciprocity_error(&mesh, &rows);
    eprintln!(
        "cube with a box: area-weighted reciprocity error {:.2}%",
        100.0 * reciprocity
    );
    assert!(reciprocity < 0.10, "reciprocity error {reciprocity}");
}

#[test]
fn back_faces_occlude_but_deliver_nothing() {
    // `bottom` (facing up) under a large plate that also faces up, so the
    // bottom sees only the plate's back; `top` (facing down) sees the
    // plate's front.
    let material = Material::default();
    let p = DVec3::new;
    let mut scene = parallel_squares(1.0, 1.0, material);
    scene.entities.push(Entity {
        name: "plate".into(),
        triangles: quad(
            p(-2.0, -2.0, 0.5),
            p(3.0, -2.0, 0.5),
            p(3.0, 3.0, 0.5),
            p(-2.0, 3.0, 0.5),
            material,
        )
        .to_vec(),
    });
    let Some((mesh, rows)) = two_faces(&scene, divide_for(32), 64) else {
        return;
    };
    for i in mesh.entity_patch_ranges()[entity(&mesh, "bottom").0 as usize].clone() {
        let row = &rows[i as usize];
        assert!(row.senders().is_empty(), "patch {i} sees {row:?}");
    }
    // A square of side 5 at distance 0.5 fills most of the hemisphere.
    let top_to_plate = entity_to_entity(&mesh, &rows, entity(&mesh, "top"), entity(&mesh, "plate"));
    assert!(top_to_plate > 0.9, "top to plate {top_to_plate}");
}

#[test]
fn raw_weights_keep_the_discretization_bias() {
    let mesh = Arc::new(divide(&unit_cube_inward(Material::default()), 0.1).unwrap());
    let Some(context) = context() else {
        return;
    };
    let params = HemicubeParams::default()
        .with_resolution(32)
        .with_normalize(false);
    let mut engine = GpuHemicubeEngine::new(context, mesh.clone(), params).unwrap();
    let raw_sum = engine.weights().raw_sum();
    assert!((raw_sum - 1.00053).abs() < 5e-5);
    for row in all_rows(&mut engine) {
        assert!(
            (row.sum() - raw_sum).abs() < 1e-5,
            "row sum {} vs raw table {raw_sum}",
            row.sum()
        );
    }
}

/// `scenes/contacts.xml`: a lamp whose globe interpenetrates its shade, a
/// panel 1 mm under the ceiling, a box resting on the floor and a ball half
/// sunk into it, in a closed room.
fn contacts_scene() -> Scene {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/contacts.xml");
    rrv::scene::load_scene(&path).expect("contacts scene loads")
}

/// The rows of `ids` (in that order) with `params`, filed by patch.
fn rows_by_patch(
    context: &Arc<GpuContext>,
    mesh: &Arc<Mesh>,
    params: HemicubeParams,
    ids: &[PatchId],
) -> Vec<FormFactorRow> {
    let mut engine = GpuHemicubeEngine::new(context.clone(), mesh.clone(), params).unwrap();
    let rows = engine.compute_rows(ids).unwrap();
    let mut filed = vec![FormFactorRow::default(); mesh.patch_count()];
    for (id, row) in ids.iter().zip(rows) {
        filed[id.index()] = row;
    }
    filed
}

/// A row is a function of its receiver and the scene alone: computed one
/// hemicube per batch, in the default batches, in reversed and shuffled
/// order, or with padding entities in front of every other, it comes out
/// bit for bit the same. Checked on the closed room with a box and on the
/// hard contacts (interpenetrating bodies, a body resting on the floor, a
/// receiver inside a closed body, an emitter close under the ceiling),
/// where batch positions once moved rows by up to 0.36 in L1.
#[test]
fn rows_do_not_depend_on_batch_position_order_or_padding() {
    let Some(context) = context() else {
        return;
    };
    let defaults = HemicubeParams::default();
    let one_per_batch = defaults.with_batch_size(1);
    for (name, scene, max_area) in [
        ("cube with a box", cube_with_box(), divide_for(32)),
        ("contacts", contacts_scene(), 0.2),
    ] {
        let mesh = Arc::new(divide(&scene, max_area).unwrap());
        let n = mesh.patch_count();
        let ids: Vec<PatchId> = (0..n as u32).map(PatchId).collect();
        let reference = rows_by_patch(&context, &mesh, one_per_batch, &ids);
        let reversed: Vec<PatchId> = ids.iter().rev().copied().collect();
        // A fixed permutation (multiplication by a unit modulo n).
        let step = (1..n)
            .rev()
            .find(|k| gcd(*k, n) == 1 && *k < n / 2)
            .unwrap_or(1);
        let shuffled: Vec<PatchId> = (0..n).map(|k| PatchId(((k * step) % n) as u32)).collect();
        let odd_batches = defaults.with_batch_size(7);
        for (how, params, order) in [
            ("default batches", defaults, &ids),
            ("reversed", defaults, &reversed),
            ("shuffled in batches of 7", odd_batches, &shuffled),
        ] {
            let rows = rows_by_patch(&context, &mesh, params, order);
            let differing = (0..n).filter(|&i| rows[i] != reference[i]).count();
            assert_eq!(
                differing, 0,
                "{name}, {how}: {differing} of {n} rows differ"
            );
        }

        // Five tiny triangles first in the scene, inside the scene's box and
        // out of every hemicube's sight (inside the panel, or the box):
        // every patch moves five places in every batch.
        let (lo, hi) = mesh.bounding_box();
        let hidden_spot = if name == "contacts" {
            DVec3::new(0.0, 2.489, 0.0)
        } else {
            // Inside the box floating in the cube.
            DVec3::new(0.45, 0.35, 0.525)
        };
        let mut padded = scene.clone();
        let padding: Vec<_> = (0..5)
            .map(|k| {
                let p = hidden_spot + DVec3::new(1e-3 * k as f64, 0.0, 0.0);
                rrv::scene::Triangle {
                    vertices: [
                        p,
                        p + DVec3::new(1e-3, 0.0, 0.0),
                        p + DVec3::new(0.0, 0.0, 1e-3),
                    ],
                    material: Material::default(),
                }
            })
            .collect();
        padded.entities.insert(
            0,
            Entity {
                name: "padding".into(),
                triangles: padding,
            },
        );
        let padded_mesh = Arc::new(divide(&padded, max_area).unwrap());
        assert_eq!(padded_mesh.patch_count(), n + 5);
        assert_eq!(padded_mesh.bounding_box(), (lo, hi));
        let padded_ids: Vec<PatchId> = (5..n as u32 + 5).map(PatchId).collect();
        let padded_rows = rows_by_patch(&context, &padded_mesh, defaults, &padded_ids);
        let mut differing = 0;
        for i in 0..n {
            let row = &padded_rows[i + 5];
            let shifted: Vec<u32> = row.senders().iter().map(|&s| s.wrapping_sub(5)).collect();
            if shifted != reference[i].senders() || row.factors() != reference[i].factors() {
                differing += 1;
            }
        }
        assert_eq!(
            differing, 0,
            "{name}, padded: {differing} of {n} rows differ"
        );
        eprintln!("{name}: {n} rows bit for bit the same in every batch position and order");
    }
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// The lounge (a teapot of 3520 triangles, globes, barrels and boxes in a
/// room) divided finely, and every 1/150 of its patches as receivers.
fn lounge_and_receivers() -> (Arc<Mesh>, Vec<PatchId>) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/lounge.xml");
    let scene = rrv::scene::load_scene(&path).expect("lounge loads");
    let mesh = Arc::new(divide(&scene, 0.05).unwrap());
    let receivers = (0..mesh.patch_count() as u32)
        .step_by(mesh.patch_count() / 150)
        .map(PatchId)
        .collect();
    (mesh, receivers)
}

/// Rows of `receivers` at 32 pixels with the given culling, and the
/// triangles drawn.
fn rows_culled(
    context: &Arc<GpuContext>,
    mesh: &Arc<Mesh>,
    receivers: &[PatchId],
    cull: bool,
    cull_back_faces: bool,
) -> (Vec<FormFactorRow>, u64) {
    // Batches of a fixed size whatever the triangle count, so that every
    // hemicube lands in the same atlas cell with and without culling.
    let params = HemicubeParams::default()
        .with_resolution(32)
        .with_cull(cull)
        .with_cull_back_faces(cull_back_faces)
        .with_max_triangles_per_batch(usize::MAX);
    let mut engine = GpuHemicubeEngine::new(context.clone(), mesh.clone(), params).unwrap();
    let rows = engine.compute_rows(receivers).unwrap();
    (rows, engine.stats().triangles_drawn)
}

#[test]
fn frustum_and_pixel_centre_culling_changes_no_pixel() {
    // At 32 pixels most of the teapot's triangles fall between pixel
    // centres and are dropped before the GPU sees them, as are triangles
    // outside a face; every row must come out bit for bit as when every
    // triangle is drawn in every face.
    let (mesh, receivers) = lounge_and_receivers();
    let Some(context) = context() else {
        return;
    };
    let (culled, drawn_culled) = rows_culled(&context, &mesh, &receivers, true, false);
    let (everything, drawn_all) = rows_culled(&context, &mesh, &receivers, false, false);
    eprintln!(
        "{} hemicubes: {drawn_culled} triangles drawn with culling, {drawn_all} without",
        receivers.len()
    );
    assert!(drawn_culled * 4 < drawn_all, "culling dropped too little");
    for (k, (a, b)) in culled.iter().zip(&everything).enumerate() {
        assert_eq!(a, b, "row of patch {} differs", receivers[k].0);
    }
}

#[test]
fn convex_back_faces_left_out_only_give_back_silhouette_pixels() {
    // Without its back faces a convex body looks the same, except along
    // its silhouette, where a back face meets a front face at equal depth
    // and could win the pixel (delivering nothing). So no factor may
    // shrink, and what rows gain is a few pixels (the delta form factor
    // of one pixel at 32 pixels is about 3e-4).
    let (mesh, receivers) = lounge_and_receivers();
    let Some(context) = context() else {
        return;
    };
    let (culled, drawn_culled) = rows_culled(&context, &mesh, &receivers, true, true);
    let (drawn, drawn_all) = rows_culled(&context, &mesh, &receivers, true, false);
    eprintln!("{drawn_culled} triangles drawn without convex back faces, {drawn_all} with");
    assert!(drawn_culled < drawn_all);
    let (mut changed, mut worst_gain) = (0, 0.0f64);
    for (k, (a, b)) in culled.iter().zip(&drawn).enumerate() {
        for (s, f) in b.senders().iter().zip(b.factors()) {
            let got = a
                .senders()
                .iter()
                .position(|x| x == s)
                .map_or(0.0, |i| a.factors()[i] as f64);
            assert!(
                got >= *f as f64 * (1.0 - 1e-5),
                "row {}: factor to {s} shrank from {f} to {got}",
                receivers[k].0
            );
        }
        let gain = a.sum() - b.sum();
        assert!(gain > -1e-6, "row {} lost {gain}", receivers[k].0);
        worst_gain = worst_gain.max(gain);
        changed += (a != b) as usize;
    }
    eprintln!(
        "{changed} of {} rows changed, by at most {worst_gain:.2e}",
        receivers.len()
    );
    assert!(worst_gain < 5e-3);
}

#[test]
fn bad_parameters_and_receivers_are_refused_with_the_reason() {
    // 0.5001 keeps each face's two triangles whole (0.5 is an exact tie).
    let mesh = Arc::new(divide(&unit_cube_inward(Material::default()), 0.5001).unwrap());
    let Some(context) = context() else {
        return;
    };
    let with =
        |params: HemicubeParams| GpuHemicubeEngine::new(context.clone(), mesh.clone(), params);
    for (params, expected) in [
        (HemicubeParams::default().with_resolution(33), "33"),
        (HemicubeParams::default().with_resolution(0), "got 0"),
        (HemicubeParams::default().with_batch_size(0), "batch size"),
        (
            HemicubeParams::default().with_resolution(1 << 20),
            "1048576",
        ),
    ] {
        match with(params) {
            Err(
                e @ (FormFactorError::InvalidParameter { .. }
                | FormFactorError::Hemicube(_)
                | FormFactorError::AtlasTooTall { .. }),
            ) => {
                let message = rrv::error::chain(&e);
                assert!(message.contains(expected), "{params:?}: {message}");
                assert_eq!(rrv::error::kind_of(&e), Some(rrv::error::Kind::Input));
            }
            Err(other) => panic!("{params:?}: wrong error {other}"),
            Ok(_) => panic!("{params:?} accepted"),
        }
    }
    let mut engine = with(HemicubeParams::default()).unwrap();
    assert!(engine
        .describe()
        .contains(&format!("{DEFAULT_RESOLUTION} px")));
    match engine.compute_rows(&[PatchId(0), PatchId(12)]) {
        Err(FormFactorError::NoSuchPatch { patch: 12, patches }) => {
            assert_eq!(patches, mesh.patch_count())
        }
        other => panic!("unexpected {other:?}"),
    }
    assert!(engine.compute_rows(&[]).unwrap().is_empty());
}

#[test]
fn the_default_resolution_keeps_the_accuracy_table() {
    let Some(context) = context() else {
        return;
    };
    let rows_of = |scene: &Scene, max_area: f64| {
        let mesh = Arc::new(divide(scene, max_area).unwrap());
        let mut engine =
            GpuHemicubeEngine::new(context.clone(), mesh.clone(), HemicubeParams::default())
                .unwrap();
        assert_eq!(engine.params().resolution, DEFAULT_RESOLUTION);
        let rows = all_rows(&mut engine);
        (mesh, rows)
    };
    let (mesh, rows) = rows_of(&unit_cube_inward(Material::default()), divide_for(512));
    let (x0, x1, y0) = (
        entity(&mesh, "x0"),
        entity(&mesh, "x1"),
        entity(&mesh, "y0"),
    );
    let opposite = entity_to_entity(&mesh, &rows, x0, x1);
    assert_relative(
        "default resolution, cube opposite",
        opposite,
        0.199825,
        0.01,
    );
    let adjacent = entity_to_entity(&mesh, &rows, x0, y0);
    assert_relative(
        "default resolution, cube adjacent",
        adjacent,
        0.200044,
        0.01,
    );
    let (_, rows) = rows_of(&cube_with_box(), divide_for(128));
    let worst = rows
        .iter()
        .map(|r| (r.sum() - 1.0).abs())
        .fold(0.0, f64::max);
    eprintln!("default resolution, cube with a box: worst row-sum error {worst:.2e}");
    // Rows of a closed room sum to 1 up to f32 summation, now that the
    // box's back faces no longer win silhouette pixels (they missed by
    // 2.4e-4 when they did).
    assert!(worst <= 1e-5, "a row misses 1 by {worst}");
    let (mesh, rows) = rows_of(
        &parallel_squares(1.0, 0.5, Material::default()),
        divide_for(128),
    );
    let (bottom, top) = (entity(&mesh, "bottom"), entity(&mesh, "top"));
    let near = entity_to_entity(&mesh, &rows, bottom, top);
    assert_relative("default resolution, squares at 0.5", near, 0.415253, 0.01);
}

/// Patches inside another body (a bulb's globe inside its shade, the floor
/// under a block, the ceiling over the back of a light) get no row and are
/// not drawn; a patch that straddles such a body is sampled on its exposed
/// part. So no patch that is drawn comes out black: in the Cornell box at
/// the README's divide and in the hard contacts, every drawn patch of every
/// entity that reflects gets at least a hundredth of its entity's median
/// radiosity (the darkest, a floor patch in the short block's shadow with
/// half its view on the block's dark front and the box's open front, gets
/// 5.6%). (With hemicubes on the centroids, floor patches whose
/// centroid lay under a block, ceiling patches over the light and the
/// shade's slivers inside the globe came out black.)
#[test]
fn no_drawn_patch_comes_out_black_at_contacts() {
    use rrv::matrix::CompactCsr;
    use rrv::solve::{GaussSeidel, RadiositySystem, SolveParams, Solver};
    let Some(context) = context() else {
        return;
    };
    let cornell = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/cornell-box.xml");
    for (name, scene, max_area) in [
        (
            "Cornell box",
            rrv::scene::load_scene(&cornell).unwrap(),
            2000.0,
        ),
        ("contacts", contacts_scene(), 0.2),
    ] {
        let mesh = Arc::new(divide(&scene, max_area).unwrap());
        let (hidden, partial) = mesh.hidden_and_partial_counts();
        assert!(
            hidden > 0 && partial > 0,
            "{name}: {hidden} hidden, {partial} partial"
        );
        let ids: Vec<PatchId> = (0..mesh.patch_count() as u32).map(PatchId).collect();
        let mut engine =
            GpuHemicubeEngine::new(context.clone(), mesh.clone(), HemicubeParams::default())
                .unwrap();
        let rows = engine.compute_rows(&ids).unwrap();
        for (id, row) in ids.iter().zip(&rows) {
            if mesh.is_hidden(*id) {
                assert!(
                    row.senders().is_empty(),
                    "{name}: hidden patch {} has a row",
                    id.0
                );
            }
            assert!(
                row.senders().iter().all(|&s| !mesh.is_hidden(PatchId(s))),
                "{name}: patch {} sees a hidden patch",
                id.0
            );
        }
        let system = RadiositySystem::from_mesh(&mesh);
        let mut matrix = CompactCsr::from_rows(&rows).unwrap();
        let params = SolveParams::default()
            .with_tolerance(1e-8)
            .with_max_iterations(10_000);
        let b = GaussSeidel
            .solve_silent(&system, &mut matrix, &params)
            .unwrap()
            .radiosity;
        let colored = rrv::mesh::vertex_colors::flat_mesh(&mesh, &b).unwrap();
        let drawn: std::collections::HashSet<u32> =
            colored.triangle_patches.iter().map(|p| p.0).collect();
        assert_eq!(
            drawn.len(),
            mesh.patch_count() - hidden,
            "{name}: hidden patches are drawn"
        );
        for (e, range) in mesh.entity_patch_ranges().iter().enumerate() {
            let luminance = |i: u32| b[i as usize].0.iter().sum::<f64>();
            let mut values: Vec<f64> = range
                .clone()
                .filter(|i| drawn.contains(i))
                .filter(|&i| !mesh.patches()[i as usize].material.reflectivity.is_black())
                .map(luminance)
                .collect();
            if values.is_empty() {
                continue;
            }
            values.sort_by(f64::total_cmp);
            let median = values[values.len() / 2];
            let darkest = values[0];
            let which = range
                .clone()
                .filter(|i| drawn.contains(i))
                .find(|&i| luminance(i) == darkest)
                .unwrap();
            let exposure = mesh.exposure(PatchId(which));
            assert!(
                darkest >= 0.01 * median,
                "{name}: drawn patch {which} of {} ({:.1}% exposed, sampled at {:?}, centroid {:?}) \
                 has radiosity {darkest:.4}, its median {median:.4}",
                mesh.entity_names()[e],
                100.0 * exposure.fraction,
                exposure.point,
                mesh.patches()[which as usize].centroid
            );
        }
        eprintln!("{name}: {hidden} hidden patches undrawn, {partial} sampled on their exposed part, none drawn black");
    }
}

/// Five tiny triangles far below the room, outside it: no receiver in the
/// room can see them.
fn with_unseen_triangles(scene: &Scene) -> Scene {
    let mut far = scene.clone();
    let triangles = (0..5)
        .map(|k| {
            let o = DVec3::new(0.1 * k as f64, -50.0, 0.3);
            rrv::scene::Triangle {
                vertices: [
                    o,
                    o + DVec3::new(0.01, 0.0, 0.0),
                    o + DVec3::new(0.0, 0.0, 0.01),
                ],
                material: Material::default(),
            }
        })
        .collect();
    far.entities.push(Entity {
        name: "unseen".into(),
        triangles,
    });
    far
}

/// The largest L1 difference between rows of the same receivers.
fn worst_l1(a: &[FormFactorRow], b: &[FormFactorRow]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let mut l1 = 0.0;
            let (mut i, mut j) = (0, 0);
            let (xs, ys) = (x.senders(), y.senders());
            while i < xs.len() || j < ys.len() {
                match (xs.get(i), ys.get(j)) {
                    (Some(s), Some(t)) if s == t => {
                        l1 += (x.factors()[i] as f64 - y.factors()[j] as f64).abs();
                        i += 1;
                        j += 1;
                    }
                    (Some(s), t) if t.is_none_or(|t| s < t) => {
                        l1 += x.factors()[i] as f64;
                        i += 1;
                    }
                    _ => {
                        l1 += y.factors()[j] as f64;
                        j += 1;
                    }
                }
            }
            l1
        })
        .fold(0.0, f64::max)
}

/// `scene` cut at `max_area`, the same with [`with_unseen_triangles`],
/// and the ids of the patches they share (the five come last).
fn without_and_with_unseen(scene: &Scene, max_area: f64) -> (Arc<Mesh>, Arc<Mesh>, Vec<PatchId>) {
    let near_mesh = Arc::new(divide(scene, max_area).unwrap());
    let far_mesh = Arc::new(divide(&with_unseen_triangles(scene), max_area).unwrap());
    let n = near_mesh.patch_count();
    assert_eq!(
        far_mesh.patch_count(),
        n + 5,
        "the five triangles come last"
    );
    let ids = (0..n as u32).map(PatchId).collect();
    (near_mesh, far_mesh, ids)
}

#[test]
fn a_row_does_not_change_when_unseen_geometry_is_added() {
    let (near_mesh, far_mesh, ids) = without_and_with_unseen(&cube_with_box(), divide_for(32));
    let n = ids.len();
    let (Some(mut a), Some(mut b)) = (
        engine(&near_mesh, DEFAULT_RESOLUTION),
        engine(&far_mesh, DEFAULT_RESOLUTION),
    ) else {
        return;
    };
    let rows_a = a.compute_rows(&ids).unwrap();
    let rows_b = b.compute_rows(&ids).unwrap();
    let worst = worst_l1(&rows_a, &rows_b);
    eprintln!("{n} rows: worst L1 change {worst:.2e} with unseen triangles added");
    assert!(worst <= 1e-6, "a row changed by {worst:.2e} in L1");
}

#[test]
fn a_default_row_does_not_change_when_unseen_geometry_is_added() {
    // The default engine: hemicubes with the CPU near field, on a room
    // with a floating box and on one with contacts (a panel under the
    // ceiling, a box on the floor, a ball sunk into it).
    if context().is_none() {
        return;
    }
    for (name, scene, max_area) in [
        ("cube with a box", cube_with_box(), divide_for(32)),
        ("contacts", contacts_scene(), 0.5),
    ] {
        let (near_mesh, far_mesh, ids) = without_and_with_unseen(&scene, max_area);
        let n = ids.len();
        let options = rrv::pipeline::EngineOptions::default();
        let mut silent = rrv::pipeline::Silent;
        let mut a = rrv::pipeline::make_engine(near_mesh, &options, &mut silent).unwrap();
        let mut b = rrv::pipeline::make_engine(far_mesh, &options, &mut silent).unwrap();
        assert!(a.near_field_correction().is_some(), "{}", a.describe());
        let rows_a = a.compute_rows(&ids).unwrap();
        let rows_b = b.compute_rows(&ids).unwrap();
        let worst = worst_l1(&rows_a, &rows_b);
        eprintln!("{name}, {n} default rows: worst L1 change {worst:.2e} with unseen triangles");
        assert!(worst <= 1e-6, "{name}: a row changed by {worst:.2e} in L1");
    }
}
