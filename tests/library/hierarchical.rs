//! Hierarchical radiosity against what is known exactly: furnaces (closed,
//! uniform E and rho: B = E / (1 - rho)), the inside of a sphere with
//! uneven emission (F_ij = A_j / A_total, so B_i = E_i + rho/(1-rho) *
//! mean_area(E)), the energy balance of a closed room with occluders, the
//! link budget stopping refinement with a coarser, finite answer, the
//! patches partly under a block against the matrix method, and a closed
//! room lit by a floating globe, whose walls are large planar clusters (the
//! cluster kernel's projected areas).

use glam::DVec3;
use rrv::hierarchical::{HierarchicalError, HierarchicalParams};
use rrv::pipeline::{
    compute_hierarchical, compute_hierarchical_scene, compute_scene, EngineChoice, Options, Silent,
};
use rrv::scene::builder::Primitive;
use rrv::scene::transform::Transform;
use rrv::scene::{load_scene, shapes, Entity, Material, Rgb, Scene, SceneBuilder};
use std::path::{Path, PathBuf};

fn scene_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenes")
        .join(name)
}

/// Without a divide, one patch per triangle (not the default patch count).
fn options(divide: Option<f64>, tolerance: f64) -> Options {
    let mut options = Options::default();
    options.divide = divide;
    options.patches = rrv::pipeline::PatchTarget::Triangles;
    options.tolerance = tolerance;
    options
}

fn max_relative_error(radiosity: &[Rgb], exact: impl Fn(usize) -> f64) -> f64 {
    radiosity
        .iter()
        .enumerate()
        .flat_map(|(i, b)| b.0.map(|v| (v - exact(i)).abs() / exact(i)))
        .fold(0.0, f64::max)
}

#[test]
fn furnace_cube_gives_e_over_one_minus_rho() {
    for clustering in [true, false] {
        let mut params = HierarchicalParams::default();
        params.clustering = clustering;
        // The power oracle alone leaves single leaves' totals 10% off here
        // (each link within its bound, hundreds of coarse links above a
        // leaf misallocating the same way); the default factor tolerance
        // (4%) refines those, so every total is within the closing
        // tolerance without closing doing the work.
        params.refine_epsilon = 1e-5;
        let solve = |params: &HierarchicalParams| {
            compute_hierarchical(
                &scene_path("furnace-cube.xml"),
                &options(Some(1.0 / 64.0), 1e-9),
                params,
                &mut Silent,
            )
            .unwrap()
        };
        let report = solve(&params);
        let solution = &report.solution;
        let info = &solution.info;
        assert!(report.prepared.closed);
        assert!(info.converged, "{info:?}");
        // 6 faces, 2 triangles of area 1/2 each, cut to area 1/64: 4^3
        // pieces each.
        assert_eq!(solution.radiosity.len(), 12 * 64);
        let error = max_relative_error(&solution.radiosity, |_| 2.0);
        eprintln!(
            "cube clustering={clustering}: {} links, {} refinements, closure {:.2e}, error {error:.2e}",
            info.links, info.refinements, info.closure_error
        );
        assert!(error < 1e-4, "max relative error {error}");
        assert_eq!(info.closed_leaves, solution.radiosity.len());
        assert!(info.closure_error < 0.05, "{}", info.closure_error);
        // Without closing, the same links give the leaves' own totals: the
        // answer is within the totals' error of E / (1 - rho).
        let mut open = params.clone();
        open.close_tolerance = None;
        let unclosed = solve(&open);
        let unclosed_error = max_relative_error(&unclosed.solution.radiosity, |_| 2.0);
        let t = unclosed.solution.info.closure_error;
        eprintln!(
            "cube clustering={clustering} unclosed: closure {t:.2e}, error {unclosed_error:.2e}"
        );
        assert_eq!(unclosed.solution.info.closed_leaves, 0);
        assert!(t < 0.05, "{t}");
        // B_i - 2 = rho (2 (T_i - 1) + sum_j F_ij (B_j - 2)) at rho 1/2, so
        // max |B - 2| <= t / (1 - rho (1 + t)) with t = max |T - 1|, and
        // the error is relative to 2.
        assert!(
            unclosed_error <= 0.5 * t / (1.0 - 0.5 * (1.0 + t)) + 1e-6,
            "unclosed error {unclosed_error}, closure {t}"
        );
        assert!(info.links > 0 && info.links < 768 * 768 / 2);
        assert!(report.balance.relative_error(0) < 1e-6);
        assert_eq!(info.clusters > 0, clustering);
    }
}

#[test]
fn furnace_sphere_gives_e_over_one_minus_rho() {
    let mut params = HierarchicalParams::default();
    params.refine_epsilon = 1e-5;
    let report = compute_hierarchical(
        &scene_path("furnace-sphere.xml"),
        &options(None, 1e-9),
        &params,
        &mut Silent,
    )
    .unwrap();
    let solution = &report.solution;
    assert_eq!(solution.radiosity.len(), 360);
    let error = max_relative_error(&solution.radiosity, |_| 2.0);
    eprintln!(
        "sphere: {} links, {} clusters, closure {:.2e}, error {error:.2e}",
        solution.info.links, solution.info.clusters, solution.info.closure_error
    );
    assert!(error < 1e-4, "max relative error {error}");
    assert!(solution.info.clusters > 0);
    assert!(report.balance.relative_error(0) < 1e-6);
}

/// The inward sphere of `furnace-sphere.xml` with emission 1 on the
/// triangles above the equator's plane y > 0.3 and none elsewhere.
fn uneven_sphere(rho: f64) -> Scene {
    let mut scene = load_scene(&scene_path("furnace-sphere.xml")).unwrap();
    for entity in &mut scene.entities {
        for t in &mut entity.triangles {
            let y = (t.vertices[0].y + t.vertices[1].y + t.vertices[2].y) / 3.0;
            t.material.emission = Rgb::splat(if y > 0.3 { 1.0 } else { 0.0 });
            t.material.reflectivity = Rgb::splat(rho);
        }
    }
    scene
}

#[test]
fn inside_a_sphere_with_uneven_emission_it_matches_the_exact_matrix() {
    // Inside a true sphere B_i = E_i + rho/(1-rho) mean_area(E); the
    // 360-facet globe misses that by up to 12% (docs/accuracy.md), so the
    // oracle here is the matrix method on the same facets with the exact
    // CPU engine, and the analytic value bounds both as the matrix
    // method's own furnace test bounds it (a third of the facet size).
    let rho = 0.6;
    let mut options = options(None, 1e-9);
    let mut params = HierarchicalParams::default();
    params.refine_epsilon = 1e-5;
    let report = compute_hierarchical_scene(
        Path::new("uneven sphere"),
        uneven_sphere(rho),
        &options,
        &params,
        &mut Silent,
    )
    .unwrap();
    options.engine.choice = EngineChoice::Cpu;
    let matrix = compute_scene(
        Path::new("uneven sphere"),
        uneven_sphere(rho),
        &options,
        &mut Silent,
    )
    .unwrap();
    let mesh = &report.prepared.mesh;
    let (b, m) = (&report.solution.radiosity, &matrix.solution.radiosity);
    let total: f64 = mesh.patches().iter().map(|p| p.area).sum();
    let mean_e: f64 = mesh
        .patches()
        .iter()
        .map(|p| p.area * p.material.emission[0])
        .sum::<f64>()
        / total;
    let ambient = rho / (1.0 - rho) * mean_e;
    let (mut diff, mut norm) = (0.0, 0.0);
    let (mut worst, mut matrix_worst) = (0.0f64, 0.0f64);
    for (i, p) in mesh.patches().iter().enumerate() {
        let analytic = p.material.emission[0] + ambient;
        diff += p.area * (b[i][0] - m[i][0]).powi(2);
        norm += p.area * m[i][0].powi(2);
        worst = worst.max((b[i][0] - analytic).abs() / ambient);
        matrix_worst = matrix_worst.max((m[i][0] - analytic).abs() / ambient);
    }
    let rms = (diff / norm).sqrt();
    eprintln!(
        "uneven sphere: {} links, rms {:.3e} against the exact matrix; worst error of the \
         ambient {ambient:.4}: {:.3e} (the matrix's {:.3e})",
        report.solution.info.links, rms, worst, matrix_worst
    );
    assert!(rms < 0.01, "rms difference {rms} against the exact matrix");
    assert!(
        worst <= matrix_worst + 0.02,
        "worst error {worst} of the ambient term, the matrix's {matrix_worst}"
    );
    assert!(report.balance.relative_error(0) < 0.01);
}

/// A closed room with a light on the ceiling and two boxes standing in it
/// (occluders, and surfaces that face each other at short range).
fn room_with_boxes() -> Scene {
    let wall = Material {
        reflectivity: Rgb::new(0.7, 0.5, 0.3),
        ..Material::default()
    };
    let light = Material {
        emission: Rgb::splat(10.0),
        reflectivity: Rgb::splat(0.2),
        ..Material::default()
    };
    let block = Material {
        reflectivity: Rgb::splat(0.8),
        ..Material::default()
    };
    let mut room = shapes::axis_box("room", DVec3::ZERO, DVec3::new(4.0, 3.0, 4.0), true, wall);
    // The ceiling's two triangles become the light.
    for t in &mut room.triangles {
        if t.vertices.iter().all(|v| v.y == 3.0) {
            t.material = light;
        }
    }
    Scene {
        entities: vec![
            room,
            shapes::axis_box(
                "box1",
                DVec3::new(0.5, 0.0, 0.5),
                DVec3::new(1.5, 1.0, 1.5),
                false,
                block,
            ),
            shapes::axis_box(
                "box2",
                DVec3::new(2.2, 0.0, 2.0),
                DVec3::new(3.4, 2.0, 3.2),
                false,
                block,
            ),
        ],
        ..Scene::default()
    }
}

fn entity(scene: &Scene, name: &str) -> Entity {
    scene
        .entities
        .iter()
        .find(|e| e.name == name)
        .unwrap()
        .clone()
}

#[test]
fn a_closed_room_with_occluders_balances_its_energy() {
    let scene = room_with_boxes();
    assert_eq!(entity(&scene, "box1").triangles.len(), 12);
    let mut params = HierarchicalParams::default();
    params.refine_epsilon = 1e-5;
    let report = compute_hierarchical_scene(
        Path::new("room"),
        scene,
        &options(Some(0.05), 1e-8),
        &params,
        &mut Silent,
    )
    .unwrap();
    let info = &report.solution.info;
    assert!(report.prepared.closed);
    assert!(info.converged, "{info:?}");
    eprintln!(
        "room: settled {} after {} rounds",
        info.settled, info.rounds
    );
    for c in 0..3 {
        let e = report.balance.relative_error(c);
        eprintln!(
            "room channel {c}: balance error {e:.3e}, {} links, closure {:.2e}",
            info.links, info.closure_error
        );
        assert!(e < 0.01, "channel {c}: balance misses by {e}");
    }
    assert!(report
        .solution
        .radiosity
        .iter()
        .all(|b| b.0.iter().all(|v| v.is_finite())));
}

/// A closed room (6 x 4 x 6, rho 0.9) lit by an emitting globe of
/// diameter 1 floating in it, touching nothing: every surface sees the
/// globe and the walls whole, so the leaves' totals measure the clusters'
/// couplings (the empty room3's problem without its interpenetrations).
fn room_with_a_globe() -> Scene {
    let wall = Material {
        reflectivity: Rgb::splat(0.9),
        ..Material::default()
    };
    let globe = Material {
        emission: Rgb::splat(10.0),
        reflectivity: Rgb::splat(0.5),
        ..Material::default()
    };
    globe_in_a_box(
        DVec3::new(6.0, 4.0, 6.0),
        DVec3::new(2.2, 2.3, 3.1),
        wall,
        globe,
        None,
    )
}

/// A closed axis box of `size` (walls `wall`, its ceiling `ceiling` where
/// given) with a unit globe of `globe` centred at `at`.
fn globe_in_a_box(
    size: DVec3,
    at: DVec3,
    wall: Material,
    globe: Material,
    ceiling: Option<Material>,
) -> Scene {
    let mut builder = SceneBuilder::new();
    builder
        .define_primitive("globe", Primitive::Globe, globe)
        .unwrap();
    builder.push(Transform::Translate(at));
    builder.instance("globe").unwrap();
    builder.pop().unwrap();
    let mut room = shapes::axis_box("room", DVec3::ZERO, size, true, wall);
    if let Some(ceiling) = ceiling {
        for t in &mut room.triangles {
            if t.vertices.iter().all(|v| v.y == size.y) {
                t.material = ceiling;
            }
        }
    }
    builder.add_entity(room);
    builder.build().unwrap()
}

/// The hierarchical method on a closed `scene` cut at `divide`: the report
/// (its scene asserted closed), the balance's relative error and the share
/// of the emitted light that escaped, brightest channel.
fn solve_closed_room(
    name: &str,
    scene: Scene,
    divide: f64,
    tolerance: f64,
    epsilon: f64,
) -> (rrv::pipeline::HierarchicalReport, f64, f64) {
    let mut params = HierarchicalParams::default();
    params.refine_epsilon = epsilon;
    let report = compute_hierarchical_scene(
        Path::new(name),
        scene,
        &options(Some(divide), tolerance),
        &params,
        &mut Silent,
    )
    .unwrap();
    assert!(report.prepared.closed, "{name} is not closed");
    let c = report.balance.brightest_channel();
    let escaped = report.balance.escaped[c] / report.balance.emitted[c];
    let balance = report.balance.relative_error(c);
    (report, balance, escaped)
}

#[test]
fn a_globe_lit_room_keeps_its_light_with_clustering() {
    // Measured (3432 patches): with a cluster counting a quarter of its
    // area whatever its orientation, the largest leaf |1 - total| was
    // 0.174, 0.18% of the light escaped and the balance missed by 0.47%
    // (175,341 links); with the oriented couplings 0.054, 0.02% and 0.11%
    // (263,413 links).
    let (report, balance, escaped) =
        solve_closed_room("globe room", room_with_a_globe(), 0.1, 1e-6, 1e-2);
    let info = &report.solution.info;
    eprintln!(
        "globe room: {} patches, {} links, closure {:.3} ({} closed), escaped {:.2}%, \
         balance {:.2}%",
        report.prepared.mesh.patch_count(),
        info.links,
        info.closure_error,
        info.closed_leaves,
        100.0 * escaped,
        100.0 * balance
    );
    assert!(info.closure_error < 0.1, "closure {}", info.closure_error);
    assert!(balance < 2.5e-3, "balance misses by {balance}");
    assert!(escaped < 1e-3, "{escaped} of the light escaped");
    assert!(info.links < 400_000, "{} links", info.links);
}

/// A closed room (6 x 3 x 6, its ceiling the light) with a globe resting
/// on the floor: the floor patch under it touches the globe's lowest
/// triangles, so it is partly hidden, and its four points stand right under
/// small triangles a few hundredths above it.
fn room_with_a_resting_globe() -> Scene {
    let wall = Material {
        reflectivity: Rgb::new(0.7, 0.7, 0.6),
        ..Material::default()
    };
    let light = Material {
        emission: Rgb::splat(5.0),
        reflectivity: Rgb::splat(0.3),
        ..Material::default()
    };
    let globe = Material {
        reflectivity: Rgb::new(0.8, 0.4, 0.3),
        ..Material::default()
    };
    globe_in_a_box(
        DVec3::new(6.0, 3.0, 6.0),
        DVec3::new(3.0, 0.5, 3.0),
        wall,
        globe,
        Some(light),
    )
}

#[test]
fn a_globe_resting_on_the_floor_keeps_its_leaves_totals_near_one() {
    // Measured: when a partly hidden side's own four-point estimate was the
    // coupling, the floor's points under the globe's lowest triangles gave
    // them totals up to 6.5 (largest |1 - total| 5.51, balance 0.38%); the
    // smaller of the two sides' estimates (the other side's is never too
    // small) gives 0.83 and 0.36%. In the 8 x 8 globe room the same rule
    // took the largest |1 - total| from 33.7 to 0.98 and the balance from
    // 1.75% to 0.47%.
    let (report, balance, _) = solve_closed_room(
        "resting globe",
        room_with_a_resting_globe(),
        4.0,
        1e-4,
        1e-3,
    );
    let info = &report.solution.info;
    let (hidden, partial) = report.prepared.mesh.hidden_and_partial_counts();
    assert!(partial > 0, "{hidden} hidden, {partial} partly hidden");
    eprintln!(
        "resting globe: {} patches ({hidden} hidden, {partial} partly), {} links, closure {:.3}, \
         balance {:.3}%",
        report.prepared.mesh.patch_count(),
        info.links,
        info.closure_error,
        100.0 * balance
    );
    assert!(info.closure_error < 1.5, "closure {}", info.closure_error);
    assert!(balance < 1e-2, "balance misses by {balance}");
}

#[test]
fn a_link_budget_stops_refinement_with_a_coarser_answer() {
    let scene = room_with_boxes();
    let full = compute_hierarchical_scene(
        Path::new("room"),
        scene.clone(),
        &options(Some(0.05), 1e-7),
        &HierarchicalParams::default(),
        &mut Silent,
    )
    .unwrap();
    let budget = full.solution.info.links / 10;
    let mut params = HierarchicalParams::default();
    params.link_budget = Some(budget);
    let coarse = compute_hierarchical_scene(
        Path::new("room"),
        scene,
        &options(Some(0.05), 1e-7),
        &params,
        &mut Silent,
    )
    .unwrap();
    let info = &coarse.solution.info;
    assert!(full.solution.info.budget_hit.is_none());
    let hit = info
        .budget_hit
        .as_deref()
        .expect("the budget stops refinement");
    assert!(hit.contains("link budget"), "{hit}");
    // Expanding a cluster's self-link is never refused (at most three
    // links per cluster), so the count may pass the budget by that much.
    assert!(
        info.links <= budget + 3 * info.clusters,
        "{} links, budget {budget}",
        info.links
    );
    assert!(info.converged);
    // Coarser, but the same light: the mean radiosity is close.
    let mean = |r: &[Rgb]| r.iter().map(|b| b[0]).sum::<f64>() / r.len() as f64;
    let (a, b) = (
        mean(&full.solution.radiosity),
        mean(&coarse.solution.radiosity),
    );
    eprintln!("budget {budget}: mean B {b:.4} against {a:.4}");
    assert!((a - b).abs() < 0.1 * a, "{b} against {a}");
}

#[test]
fn a_memory_budget_turns_into_a_link_limit() {
    let mut params = HierarchicalParams::default();
    // Enough for the hierarchy, not for many links.
    params.memory_budget_bytes = Some(200_000);
    let report = compute_hierarchical_scene(
        Path::new("room"),
        room_with_boxes(),
        &options(Some(0.05), 1e-7),
        &params,
        &mut Silent,
    )
    .unwrap();
    let info = &report.solution.info;
    let hit = info
        .budget_hit
        .as_deref()
        .expect("the memory budget stops refinement");
    assert!(hit.contains("memory budget"), "{hit}");
    assert!(report
        .solution
        .radiosity
        .iter()
        .all(|b| b.0.iter().all(|v| v.is_finite())));
}

#[test]
fn bad_parameters_are_refused_by_name() {
    let refused = |params: HierarchicalParams| match params.validate() {
        Err(e @ HierarchicalError::InvalidParameter { name, .. }) => (name, e.to_string()),
        other => panic!("{params:?}: expected a parameter error, got {other:?}"),
    };
    let defaults = HierarchicalParams::default();
    let (name, message) = refused(defaults.clone().with_refine_epsilon(0.0));
    assert_eq!(name, "refine epsilon");
    assert_eq!(
        message,
        "hierarchical radiosity: refine epsilon must be positive and finite, got 0"
    );
    assert_eq!(
        refused(defaults.clone().with_refine_epsilon(f64::NAN)).0,
        "refine epsilon"
    );
    assert_eq!(
        refused(defaults.clone().with_max_rounds(0)).1,
        "hierarchical radiosity: max rounds must be at least 1, got 0"
    );
    assert_eq!(
        refused(defaults.clone().with_close_tolerance(Some(-1.0))).0,
        "close tolerance"
    );
    assert!(defaults.validate().is_ok());
}

/// A closed 2 x 2 x 2 room lit from its ceiling with a block standing on
/// its floor, the block's edges off the floor's patch grid, so that the
/// floor patches along its foot are partly under it.
fn room_with_a_block() -> Scene {
    let wall = Material {
        reflectivity: Rgb::new(0.7, 0.5, 0.3),
        ..Material::default()
    };
    let light = Material {
        emission: Rgb::splat(10.0),
        reflectivity: Rgb::splat(0.2),
        ..Material::default()
    };
    let block = Material {
        reflectivity: Rgb::splat(0.8),
        ..Material::default()
    };
    let mut room = shapes::axis_box("room", DVec3::ZERO, DVec3::splat(2.0), true, wall);
    for t in &mut room.triangles {
        if t.vertices.iter().all(|v| v.y == 2.0) {
            t.material = light;
        }
    }
    Scene {
        entities: vec![
            room,
            shapes::axis_box(
                "block",
                DVec3::new(0.3, 0.0, 0.35),
                DVec3::new(0.9, 0.6, 0.95),
                false,
                block,
            ),
        ],
        ..Scene::default()
    }
}

#[test]
fn partly_hidden_patches_match_the_matrix_method() {
    // The matrix method counts a patch partly under the block with its
    // exposed area and samples it on its exposed part; the hierarchical
    // method must do the same (before, its samples on the hidden part saw
    // nothing: those patches came out up to 98.5% dark).
    let mut options = options(Some(0.04), 1e-8);
    let report = compute_hierarchical_scene(
        Path::new("room with a block"),
        room_with_a_block(),
        &options,
        &HierarchicalParams::default(),
        &mut Silent,
    )
    .unwrap();
    options.engine.choice = EngineChoice::Cpu;
    let matrix = compute_scene(
        Path::new("room with a block"),
        room_with_a_block(),
        &options,
        &mut Silent,
    )
    .unwrap();
    let mesh = &report.prepared.mesh;
    let (b, m) = (&report.solution.radiosity, &matrix.solution.radiosity);
    assert_eq!(b.len(), m.len());
    let (mut partial, mut hidden) = (0, 0);
    let (mut w, mut s2, mut worst) = (0.0, 0.0, 0.0f64);
    for i in 0..mesh.patch_count() {
        let id = rrv::mesh::PatchId(i as u32);
        let e = mesh.exposure(id);
        if e.is_hidden() {
            hidden += 1;
            assert_eq!(b[i], Rgb::BLACK, "hidden patch {i}");
            continue;
        }
        if !e.is_partial() {
            continue;
        }
        partial += 1;
        let area = mesh.exposed_area(id);
        for c in 0..3 {
            let d = b[i][c] / m[i][c] - 1.0;
            w += area;
            s2 += area * d * d;
            worst = worst.max(d.abs());
        }
        eprintln!(
            "partly hidden patch {i}: exposed {:.4}, B {:.4} against the matrix's {:.4}",
            e.fraction, b[i][0], m[i][0]
        );
    }
    let rms = (s2 / w).sqrt();
    eprintln!(
        "room with a block: {partial} patches partly hidden, {hidden} hidden; rms {rms:.4}, \
         worst {worst:.4} against the matrix; balance {:.2e}",
        report.balance.relative_error(0)
    );
    // Measured: rms 0.079, worst 0.39 (a floor patch 7% exposed, 35% dark
    // in red); before exposure was honoured, rms 0.52 and worst 0.985.
    assert!(
        partial >= 8 && hidden > 0,
        "{partial} partly, {hidden} hidden"
    );
    assert!(
        rms < 0.15,
        "rms relative difference {rms} on the partly hidden patches"
    );
    assert!(worst < 0.6, "worst relative difference {worst}");
    assert!(report.balance.relative_error(0) < 0.01);
}
