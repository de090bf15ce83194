//! Accuracy of the CPU reference engine against the closed forms of
//! `../shared/reference/form-factors.md` (computed here from
//! `rrv::formfactor::analytic`, with the table values checked too), row
//! sums of closed enclosures with and without occlusion, and reciprocity.
//! Sizes are chosen so that the whole file runs in a few seconds on two
//! cores with the test profile.

use glam::DVec3;
use rrv::formfactor::analytic;
use rrv::formfactor::cpu::{CpuParams, CpuReferenceEngine, Visibility};
use rrv::formfactor::{entity_to_entity, FormFactorEngine, FormFactorError, FormFactorRow};
use rrv::mesh::{divide, EntityId, Mesh, PatchId};
use rrv::scene::{shapes, Entity, Material, Scene, Triangle};
use std::sync::Arc;

fn material() -> Material {
    Material::default()
}

fn engine(scene: &Scene, max_area: f64, params: CpuParams) -> (Arc<Mesh>, CpuReferenceEngine) {
    let mesh = Arc::new(divide(scene, max_area).expect("divide"));
    let engine = CpuReferenceEngine::new(mesh.clone(), params);
    (mesh, engine)
}

fn all_rows(engine: &mut CpuReferenceEngine) -> Vec<FormFactorRow> {
    let ids: Vec<PatchId> = (0..engine.mesh().patch_count() as u32)
        .map(PatchId)
        .collect();
    engine.compute_rows(&ids).expect("rows")
}

fn entity(mesh: &Mesh, name: &str) -> EntityId {
    EntityId(
        mesh.entity_names()
            .iter()
            .position(|n| n == name)
            .unwrap_or_else(|| panic!("no entity {name}")) as u32,
    )
}

fn relative_error(actual: f64, expected: f64) -> f64 {
    ((actual - expected) / expected).abs()
}

fn assert_relative(label: &str, actual: f64, expected: f64, tolerance: f64) {
    let error = relative_error(actual, expected);
    println!("{label}: {actual:.6} vs {expected:.6}, relative error {error:.2e}");
    assert!(
        error <= tolerance,
        "{label}: {actual} vs {expected}, relative error {error:.2e} > {tolerance:.0e}"
    );
}

/// Rows are strictly increasing in sender, positive and finite, and never
/// contain the receiver.
fn assert_row_invariants(rows: &[FormFactorRow]) {
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(row.senders().len(), row.factors().len());
        assert!(
            row.senders().windows(2).all(|w| w[0] < w[1]),
            "row {i} order"
        );
        assert!(!row.senders().contains(&(i as u32)), "row {i} sees itself");
        assert!(row.factors().iter().all(|f| f.is_finite() && *f > 0.0));
    }
}

/// The largest |row sum - 1| over all rows.
fn worst_row_sum_error(rows: &[FormFactorRow]) -> f64 {
    rows.iter()
        .map(|r| (r.sum() - 1.0).abs())
        .fold(0.0, f64::max)
}

/// sum |A_i F_ij - A_j F_ji| / sum A_i F_ij over all stored pairs: the
/// area-weighted relative reciprocity error.
fn reciprocity_error(mesh: &Mesh, rows: &[FormFactorRow]) -> f64 {
    let mut difference = 0.0;
    let mut total = 0.0;
    for (i, row) in rows.iter().enumerate() {
        let area_i = mesh.patches()[i].area;
        for (&j, &f_ij) in row.senders().iter().zip(row.factors()) {
            let back = &rows[j as usize];
            let f_ji = back
                .senders()
                .binary_search(&(i as u32))
                .map(|k| back.factors()[k] as f64)
                .unwrap_or(0.0);
            let forward = area_i * f_ij as f64;
            difference += (forward - mesh.patches()[j as usize].area * f_ji).abs();
            total += forward;
        }
    }
    difference / total
}

#[test]
fn unit_cube_faces_and_rows() {
    // 512 patches per face (each face's two triangles cut 4 times).
    let (mesh, mut engine) = engine(
        &shapes::unit_cube_inward(material()),
        1.0001 / 512.0,
        CpuParams::default(),
    );
    assert_eq!(mesh.patch_count(), 6 * 512);
    assert!(engine.is_convex_enclosure());
    assert!(!engine.casts_rays());
    assert!(engine.describe().contains("convex enclosure"));
    let rows = all_rows(&mut engine);
    assert_row_invariants(&rows);
    let opposite = analytic::parallel_rectangles(1.0, 1.0, 1.0);
    let adjacent = analytic::perpendicular_rectangles(1.0, 1.0, 1.0);
    assert!((opposite - 0.199825).abs() < 5e-7 && (adjacent - 0.200044).abs() < 5e-7);
    let (x0, x1, y0, z1) = (
        entity(&mesh, "x0"),
        entity(&mesh, "x1"),
        entity(&mesh, "y0"),
        entity(&mesh, "z1"),
    );
    assert_relative(
        "cube opposite x0->x1",
        entity_to_entity(&mesh, &rows, x0, x1),
        opposite,
        2e-3,
    );
    assert_relative(
        "cube adjacent x0->y0",
        entity_to_entity(&mesh, &rows, x0, y0),
        adjacent,
        2e-3,
    );
    assert_relative(
        "cube adjacent x1->z1",
        entity_to_entity(&mesh, &rows, x1, z1),
        adjacent,
        2e-3,
    );
    let worst = worst_row_sum_error(&rows);
    println!("cube worst |row sum - 1| = {worst:.2e}");
    assert!(worst < 1e-3, "cube row sums off by {worst}");
    let reciprocity = reciprocity_error(&mesh, &rows);
    println!("cube reciprocity error (area weighted) {reciprocity:.2e}");
    assert!(reciprocity < 1e-3, "cube reciprocity {reciprocity}");
}

#[test]
fn parallel_squares_at_three_distances() {
    for (distance, table) in [(0.5, 0.415253), (1.0, 0.199825), (2.0, 0.068590)] {
        let (mesh, mut engine) = engine(
            &shapes::parallel_squares(1.0, distance, material()),
            1.0001 / 128.0,
            CpuParams::default(),
        );
        assert_eq!(mesh.patch_count(), 256);
        assert!(engine.is_convex_enclosure());
        let rows = all_rows(&mut engine);
        assert_row_invariants(&rows);
        let expected = analytic::parallel_rectangles(1.0, 1.0, distance);
        assert!((expected - table).abs() < 5e-7);
        let (bottom, top) = (entity(&mesh, "bottom"), entity(&mesh, "top"));
        assert_relative(
            &format!("squares at {distance}: bottom->top"),
            entity_to_entity(&mesh, &rows, bottom, top),
            expected,
            2e-3,
        );
        assert_relative(
            &format!("squares at {distance}: top->bottom"),
            entity_to_entity(&mesh, &rows, top, bottom),
            expected,
            2e-3,
        );
    }
}

#[test]
fn perpendicular_rectangles_both_ways_and_reciprocity() {
    let (mesh, mut engine) = engine(
        &shapes::perpendicular_rectangles(1.0, 2.0, 1.0, material()),
        1.0001 / 128.0,
        CpuParams::default(),
    );
    let rows = all_rows(&mut engine);
    assert_row_invariants(&rows);
    let (w, h) = (entity(&mesh, "w"), entity(&mesh, "h"));
    let forward = analytic::perpendicular_rectangles(1.0, 2.0, 1.0);
    let back = analytic::perpendicular_rectangles(2.0, 1.0, 1.0);
    assert!((forward - 0.232853).abs() < 5e-7 && (back - 0.116426).abs() < 5e-7);
    assert_relative(
        "perpendicular w->h",
        entity_to_entity(&mesh, &rows, w, h),
        forward,
        2e-3,
    );
    assert_relative(
        "perpendicular h->w",
        entity_to_entity(&mesh, &rows, h, w),
        back,
        2e-3,
    );
    let reciprocity = reciprocity_error(&mesh, &rows);
    println!("perpendicular reciprocity error (area weighted) {reciprocity:.2e}");
    assert!(
        reciprocity < 1e-3,
        "perpendicular reciprocity {reciprocity}"
    );
}

#[test]
fn small_receiver_below_a_square() {
    // Receiver: a square of side 0.01 centred at the origin facing +z;
    // sender: the unit square centred at (0, 0, 1) facing -z, cut into 32.
    let p = DVec3::new;
    let h = 0.005;
    let receiver = shapes::quad(
        p(-h, -h, 0.),
        p(h, -h, 0.),
        p(h, h, 0.),
        p(-h, h, 0.),
        material(),
    );
    let sender = shapes::quad(
        p(-0.5, -0.5, 1.),
        p(-0.5, 0.5, 1.),
        p(0.5, 0.5, 1.),
        p(0.5, -0.5, 1.),
        material(),
    );
    let scene = Scene {
        entities: vec![
            Entity {
                name: "receiver".into(),
                triangles: receiver.to_vec(),
            },
            Entity {
                name: "square".into(),
                triangles: sender.to_vec(),
            },
        ],
        ..Scene::default()
    };
    let (mesh, mut engine) = engine(&scene, 1.0001 / 32.0, CpuParams::default());
    let rows = all_rows(&mut engine);
    let point = analytic::point_to_polygon(
        DVec3::ZERO,
        DVec3::Z,
        &[
            p(-0.5, -0.5, 1.),
            p(0.5, -0.5, 1.),
            p(0.5, 0.5, 1.),
            p(-0.5, 0.5, 1.),
        ],
    );
    assert!((point - 0.239456).abs() < 5e-7);
    let f = entity_to_entity(
        &mesh,
        &rows,
        entity(&mesh, "receiver"),
        entity(&mesh, "square"),
    );
    println!(
        "small receiver: {f:.7} vs {point:.7}, absolute error {:.1e}",
        (f - point).abs()
    );
    assert!((f - point).abs() < 1e-4, "small receiver {f} vs {point}");
    // A receiver of side 0.01 differs from the point value by O(side^2).
    assert!(relative_error(f, point) < 1e-4);
}

/// An octahedron with each face cut `levels` times at edge midpoints, the
/// corners pushed onto the unit sphere, wound to face the centre.
fn inward_faceted_sphere(levels: u32) -> Scene {
    let axes = [DVec3::X, DVec3::Y, DVec3::Z];
    let mut triangles = Vec::new();
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                let mut face = [axes[0] * sx, axes[1] * sy, axes[2] * sz];
                // Inward: the normal (b - a) x (c - a) points to the centre.
                if (face[1] - face[0]).cross(face[2] - face[0]).dot(face[0]) > 0.0 {
                    face.swap(1, 2);
                }
                let mut pieces = vec![face];
                for _ in 0..levels {
                    pieces = pieces
                        .iter()
                        .flat_map(|t| rrv::mesh::split_triangle(*t))
                        .collect();
                }
                triangles.extend(pieces.into_iter().map(|t| Triangle {
                    vertices: t.map(|v| v.normalize()),
                    material: material(),
                }));
            }
        }
    }
    Scene {
        entities: vec![Entity {
            name: "sphere".into(),
            triangles,
        }],
        ..Scene::default()
    }
}

#[test]
fn faceted_sphere_rows_sum_to_one() {
    let scene = inward_faceted_sphere(3);
    assert!(rrv::mesh::enclosure_report(&scene).is_closed());
    let (mesh, mut engine) = engine(&scene, f64::INFINITY, CpuParams::default());
    assert_eq!(mesh.patch_count(), 512);
    println!("sphere: {}", engine.describe());
    assert!(engine.is_convex_enclosure());
    let rows = all_rows(&mut engine);
    assert_row_invariants(&rows);
    let worst = worst_row_sum_error(&rows);
    println!("sphere worst |row sum - 1| = {worst:.2e}");
    assert!(worst < 1e-3, "sphere row sums off by {worst}");
    // On a sphere F_ij = A_j / A_total; facets approximate that.
    let total = mesh.total_area();
    let mut worst_sphere_law: f64 = 0.0;
    for row in &rows {
        let predicted: f64 = row
            .senders()
            .iter()
            .map(|&j| mesh.patches()[j as usize].area / total)
            .sum();
        worst_sphere_law = worst_sphere_law.max((row.sum() - predicted).abs());
    }
    println!("sphere worst |sum F - sum A_j / A| = {worst_sphere_law:.2e}");
    let reciprocity = reciprocity_error(&mesh, &rows);
    println!("sphere reciprocity error (area weighted) {reciprocity:.2e}");
    assert!(reciprocity < 1e-3);
}

/// The unit cube seen from inside with a box [lo, hi]^3 floating in it,
/// the box's faces facing outwards.
fn cube_with_box(lo: f64, hi: f64) -> Scene {
    let mut scene = shapes::unit_cube_inward(material());
    let inner = shapes::unit_cube_inward(material());
    for (k, e) in inner.entities.into_iter().enumerate() {
        let triangles = e
            .triangles
            .into_iter()
            .map(|t| {
                let [a, b, c] = t.vertices.map(|v| DVec3::splat(lo) + v * (hi - lo));
                Triangle {
                    vertices: [a, c, b],
                    material: t.material,
                }
            })
            .collect();
        scene.entities.push(Entity {
            name: format!("box{k}"),
            triangles,
        });
    }
    scene
}

/// The CPU engine refined against a tolerance relative to each pair's
/// factor on shadow edges and near pairs: the reference for the Monte
/// Carlo check, whose pairs are compared one by one (closure, a sum over
/// pairs, is checked with `CpuParams::reference`, whose tolerance is
/// absolute).
fn refined() -> CpuParams {
    CpuParams::default()
        .with_max_refinement_occluded(4)
        .with_refine_shadows(true)
        .with_refine_visible(true)
}

#[test]
fn cube_with_a_box_inside_rows_sum_to_one() {
    let scene = cube_with_box(0.3, 0.6);
    assert!(rrv::mesh::enclosure_report(&scene).is_closed());
    // 32 patches per wall, 8 per box face. Every patch sees only front
    // faces of a closed scene: every row must sum to 1.
    let (mesh, engine) = engine(&scene, 1.0001 / 32.0, CpuParams::reference());
    println!(
        "occluded cube: {} patches, {}",
        mesh.patch_count(),
        engine.describe()
    );
    assert!(!engine.is_convex_enclosure());
    assert!(engine.casts_rays());
    let ids: Vec<PatchId> = (0..mesh.patch_count() as u32).map(PatchId).collect();
    let estimated = engine.estimated_rows(&ids).expect("rows");
    let rows: Vec<FormFactorRow> = estimated.iter().map(|r| r.row.clone()).collect();
    assert_row_invariants(&rows);
    let worst = worst_row_sum_error(&rows);
    let mean = rows.iter().map(|r| (r.sum() - 1.0).abs()).sum::<f64>() / rows.len() as f64;
    println!("occluded cube |row sum - 1|: worst {worst:.2e}, mean {mean:.2e}");
    // Exact shadows from every point, and every partly hidden or near
    // pair refined until its pieces agree with their children within 1e-7
    // (measured: mean 2.8e-7, worst 2.7e-6; with the default engine,
    // refined by distance alone, 6.6e-5 and 5.6e-4; with a tolerance of
    // 1e-3 of each pair's factor 3.4e-6 and 1.8e-5; with sixteen rays per
    // point 1e-3 and 5e-3).
    assert!(mean < 1e-6, "occluded cube mean row-sum error {mean}");
    assert!(worst < 1e-5, "occluded cube row sums off by {worst}");
    // Each row's stated error covers its closure error, but for the far
    // visible pairs it leaves out (within 1e-6 on the empty cube) and the
    // rows' f32 factors.
    let mut largest_estimate = 0.0f64;
    for (i, r) in estimated.iter().enumerate() {
        let error = r.error.expect("the reference engine estimates its errors");
        largest_estimate = largest_estimate.max(error);
        assert!(
            (r.row.sum() - 1.0).abs() <= error + 1e-6,
            "row {i}: sums to {} with a stated error of {error:.2e}",
            r.row.sum()
        );
    }
    println!("largest stated row error {largest_estimate:.2e}");
    assert!(largest_estimate > 0.0 && largest_estimate < 1e-5);
    // The rows are the engine's rows, with or without the estimate.
    let mut plain = CpuReferenceEngine::new(mesh.clone(), CpuParams::reference());
    assert_eq!(plain.compute_rows(&ids[..8]).unwrap(), rows[..8]);
    // The default engine, as rrv compute --engine cpu runs it, states no
    // error: it does not refine the pairs whose quadrature is uncertain.
    let mut default_engine = CpuReferenceEngine::new(mesh.clone(), CpuParams::default());
    assert!(default_engine.estimated_rows(&ids[..1]).unwrap()[0]
        .error
        .is_none());
    let default_rows = all_rows(&mut default_engine);
    let default_worst = worst_row_sum_error(&default_rows);
    let default_mean = default_rows
        .iter()
        .map(|r| (r.sum() - 1.0).abs())
        .sum::<f64>()
        / rows.len() as f64;
    println!("default engine |row sum - 1|: worst {default_worst:.2e}, mean {default_mean:.2e}");
    assert!(default_mean < 2e-4 && default_worst < 1e-3);
    // The box hides part of the opposite wall from every wall patch: the
    // wall-to-wall factor drops below the empty cube's.
    let (x0, x1) = (entity(&mesh, "x0"), entity(&mesh, "x1"));
    let hidden = entity_to_entity(&mesh, &rows, x0, x1);
    assert!(
        hidden < analytic::parallel_rectangles(1.0, 1.0, 1.0) - 0.01,
        "x0->x1 {hidden}"
    );
    let reciprocity = reciprocity_error(&mesh, &rows);
    println!("occluded cube reciprocity error (area weighted) {reciprocity:.2e}");
    // (Measured 4.6e-6; 1.8e-5 with a tolerance relative to each pair.)
    assert!(reciprocity < 2e-5, "occluded reciprocity {reciprocity}");
}

#[test]
fn rays_on_a_convex_scene_change_nothing() {
    // Forcing visibility on the empty cube exercises the ray code where
    // the answer is known: nothing is hidden, so rows match the ray-free
    // engine exactly.
    let scene = shapes::unit_cube_inward(material());
    let (_, mut plain) = engine(&scene, 1.0001 / 32.0, CpuParams::default());
    let (_, mut traced) = engine(
        &scene,
        1.0001 / 32.0,
        CpuParams::default().with_visibility(Visibility::Always),
    );
    assert!(traced.casts_rays());
    assert_eq!(all_rows(&mut plain), all_rows(&mut traced));
}

#[test]
fn bad_parameters_and_receivers_are_errors() {
    let scene = shapes::parallel_squares(1.0, 1.0, material());
    let (_, mut bad) = engine(
        &scene,
        f64::INFINITY,
        CpuParams::default().with_accuracy(-1.0),
    );
    match bad.compute_rows(&[PatchId(0)]) {
        Err(
            e @ FormFactorError::InvalidParameter {
                name: "cpu accuracy",
                value: -1.0,
                ..
            },
        ) => assert!(e.to_string().contains("accuracy"), "{e}"),
        other => panic!("expected an accuracy error, got {other:?}"),
    }
    let (_, mut bad) = engine(
        &scene,
        f64::INFINITY,
        CpuParams::default()
            .with_max_refinement(2)
            .with_max_refinement_occluded(4),
    );
    match bad.compute_rows(&[PatchId(0)]) {
        Err(
            e @ FormFactorError::RefinementLimits {
                occluded: 4,
                max: 2,
            },
        ) => assert_eq!(
            e.to_string(),
            "invalid form-factor parameter: cpu max_refinement_occluded (4) \
             must not exceed max_refinement (2)"
        ),
        other => panic!("expected a refinement-limit error, got {other:?}"),
    }
    let (_, mut good) = engine(&scene, f64::INFINITY, CpuParams::default());
    match good.compute_rows(&[PatchId(4)]) {
        Err(e @ FormFactorError::NoSuchPatch { patch: 4, .. }) => {
            assert!(e.to_string().contains("patch 4"), "{e}")
        }
        other => panic!("expected a patch error, got {other:?}"),
    }
    assert_eq!(good.compute_rows(&[]).expect("empty batch"), Vec::new());
}

/// Moller-Trumbore on the open segment from `a` to `b` (both faces),
/// away from its ends: the Monte Carlo check's own visibility, written
/// apart from the engine's.
fn segment_crosses(a: DVec3, b: DVec3, t: &[DVec3; 3]) -> bool {
    let d = b - a;
    let (e1, e2) = (t[1] - t[0], t[2] - t[0]);
    let p = d.cross(e2);
    let det = e1.dot(p);
    if det.abs() < 1e-15 {
        return false;
    }
    let s = a - t[0];
    let u = s.dot(p) / det;
    let q = s.cross(e1);
    let v = d.dot(q) / det;
    let along = e2.dot(q) / det;
    u >= 0.0 && v >= 0.0 && u + v <= 1.0 && along > 1e-9 && along < 1.0 - 1e-9
}

/// The k-th point of the two-dimensional R2 sequence, shifted by `shift`
/// (mod 1): a low-discrepancy sequence, so that a few thousand samples
/// per pair give a tight estimate.
fn r2(k: usize, shift: [f64; 2]) -> [f64; 2] {
    const G: f64 = 1.324_717_957_244_746;
    let x = shift[0] + k as f64 / G;
    let y = shift[1] + k as f64 / (G * G);
    [x.fract(), y.fract()]
}

/// A point of triangle `v` from a point of the unit square (uniform in area).
fn on_triangle(v: &[DVec3; 3], [a, b]: [f64; 2]) -> DVec3 {
    let s = a.sqrt();
    v[0] * (1.0 - s) + v[1] * (s * (1.0 - b)) + v[2] * (s * b)
}

/// F_ij by Monte Carlo over both areas with visibility by ray casting:
/// the mean of A_j cos cos / (pi r^2) V over `batches` batches of `n`
/// pairs of points, each batch with its own shift of the sequences.
/// Returns the estimate, its standard error and the visible fraction.
fn monte_carlo_factor(
    mesh: &Mesh,
    blockers: &[[DVec3; 3]],
    i: usize,
    j: usize,
    n: usize,
    batches: usize,
) -> (f64, f64, f64) {
    let (pi, pj) = (&mesh.patches()[i], &mesh.patches()[j]);
    let mut means = Vec::new();
    let (mut seen, mut tried) = (0usize, 0usize);
    let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ ((i as u64) << 20) ^ j as u64;
    let mut uniform = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..batches {
        let (sx, sy) = ([uniform(), uniform()], [uniform(), uniform()]);
        let mut sum = 0.0;
        for k in 0..n {
            let x = on_triangle(&pi.vertices, r2(k, sx));
            let y = on_triangle(&pj.vertices, r2(k * 7 + 3, sy));
            let d = y - x;
            let distance2 = d.length_squared();
            let (ci, cj) = (pi.normal.dot(d), -pj.normal.dot(d));
            if ci <= 0.0 || cj <= 0.0 {
                continue;
            }
            tried += 1;
            if blockers.iter().any(|t| segment_crosses(x, y, t)) {
                continue;
            }
            seen += 1;
            sum += ci * cj / (std::f64::consts::PI * distance2 * distance2);
        }
        means.push(pj.area * sum / n as f64);
    }
    let mean = means.iter().sum::<f64>() / batches as f64;
    let variance = means.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / (batches - 1) as f64;
    (
        mean,
        (variance / batches as f64).sqrt(),
        seen as f64 / tried.max(1) as f64,
    )
}

#[test]
fn occluded_factors_agree_with_an_independent_monte_carlo_integral() {
    // (With the default, distance-driven rule the worst pair was 5.7% off
    // at 20% visible, 6.8 standard errors: refine_shadows is what this
    // checks.)
    // The cube with a box inside: floor-to-ceiling pairs that the box
    // partly hides, and some it leaves alone, against a Monte Carlo
    // integral over both areas with its own ray casting against the 24
    // source triangles. The engine's shadows are exact from each point of
    // the receiver, so what is left is its quadrature over the receiver.
    let scene = cube_with_box(0.3, 0.6);
    let blockers: Vec<[DVec3; 3]> = scene
        .entities
        .iter()
        .flat_map(|e| e.triangles.iter().map(|t| t.vertices))
        .collect();
    let (mesh, engine) = engine(&scene, 1.0001 / 32.0, refined());
    let floor = mesh.entity_patch_ranges()[entity(&mesh, "z0").0 as usize].clone();
    let ceiling = mesh.entity_patch_ranges()[entity(&mesh, "z1").0 as usize].clone();
    let mut partial = Vec::new();
    let mut clear = Vec::new();
    for i in floor.clone().step_by(5) {
        for j in ceiling.clone().step_by(3) {
            let (_, _, visible) =
                monte_carlo_factor(&mesh, &blockers, i as usize, j as usize, 256, 2);
            if visible > 0.1 && visible < 0.9 && partial.len() < 8 {
                partial.push((i, j));
            } else if visible == 1.0 && clear.len() < 3 {
                clear.push((i, j));
            }
        }
    }
    assert!(
        partial.len() == 8 && clear.len() == 3,
        "the sample needs partly hidden and clear pairs: {} and {}",
        partial.len(),
        clear.len()
    );
    let mut worst_sigmas: f64 = 0.0;
    for (i, j) in partial.iter().chain(&clear) {
        let exact = engine.factors(PatchId(*i), &[*j])[0];
        let (estimate, error, visible) =
            monte_carlo_factor(&mesh, &blockers, *i as usize, *j as usize, 4096, 8);
        let sigmas = (exact - estimate).abs() / error.max(1e-12);
        println!(
            "F[{i}][{j}]: engine {exact:.6e}, Monte Carlo {estimate:.6e} +- {error:.1e} ({sigmas:.1} sigma), {:.0}% visible",
            100.0 * visible
        );
        worst_sigmas = worst_sigmas.max(sigmas);
        // Within 4 standard errors, or 0.2% of the factor where the
        // sampling error is smaller than the engine's tolerance (1e-3 of
        // the unoccluded factor per piece). Measured: at most 1.9 standard
        // errors; 6.8 (and 5.7% off at 20% visible) before pieces crossed
        // by a shadow edge were refined against their children.
        assert!(
            (exact - estimate).abs() <= 4.0 * error + 2e-3 * estimate,
            "F[{i}][{j}]: engine {exact} against Monte Carlo {estimate} +- {error}"
        );
    }
    println!("worst: {worst_sigmas:.1} standard errors");
}

#[test]
fn no_row_of_room3_sums_to_more_light_than_leaves_it() {
    // room3 at divide 1, floor patches 2639-2642 beside a cuboid: with the
    // default (unrefined) shadows, patch 2640's few receiver points missed
    // the shape of the cuboid's shadow on a wall and the row summed to
    // 1.0101, which no loader takes. Such a row is now computed again with
    // its partly hidden pairs refined.
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes/rrv/room3.xml");
    if !path.is_file() {
        assert!(
            std::env::var_os("CI").is_none(),
            "{} missing in CI",
            path.display()
        );
        eprintln!("{} not found: test skipped", path.display());
        return;
    }
    let scene = rrv::scene::load_scene(&path).unwrap();
    let (mesh, mut cpu) = engine(&scene, 1.0, CpuParams::default());
    assert_eq!(mesh.patch_count(), 9448);
    let receivers: Vec<PatchId> = (2639..2643).map(PatchId).collect();
    for (id, row) in receivers.iter().zip(cpu.compute_rows(&receivers).unwrap()) {
        let sum = row.sum();
        assert!(
            sum <= 1.0 + rrv::formfactor::cpu::IMPOSSIBLE_ROW_SUM && sum > 0.99,
            "row {}: {sum}",
            id.0
        );
    }
    // The refined row, not the unrefined one: 2640 comes out at 1.00038
    // (shadows refined), within 1e-3 of its sum with every pair refined
    // (0.99986) and nowhere near 1.0101.
    let row = &cpu.compute_rows(&[PatchId(2640)]).unwrap()[0];
    assert!((row.sum() - 0.99986).abs() < 1e-3, "{}", row.sum());
}

/// `scenes/contacts.xml` (a globe through its shade, a panel 1 mm under the
/// ceiling, a ball half sunk into a box, all in a closed room): no row of
/// the default engine sums above 1 by more than the retry threshold. Its
/// ball patches see the walls past more than 96 candidate triangles, where
/// sixteen probe segments that all pass used to call a partly hidden pair
/// visible; the retry of an impossible row now clips every shadow exactly
/// (measured here, 1208 patches: worst row 1.0049 before, 1.0020 after;
/// at 836 patches 1.076 before, 1.0014 after).
#[test]
fn no_row_of_the_hard_contacts_sums_above_one() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/contacts.xml");
    let scene = rrv::scene::load_scene(&path).expect("contacts scene loads");
    let (mesh, mut engine) = engine(&scene, 0.5, CpuParams::default());
    let rows = all_rows(&mut engine);
    assert_row_invariants(&rows);
    let worst = rows.iter().map(|r| r.sum()).fold(0.0, f64::max);
    println!(
        "contacts: {} patches, largest row sum {worst:.6}",
        mesh.patch_count()
    );
    assert!(
        worst <= 1.0 + rrv::formfactor::cpu::IMPOSSIBLE_ROW_SUM,
        "a row sums to {worst}"
    );
}

/// A room [0,4]^3 facing in with a panel 0.56 x 0.02 x 0.56 whose top lies
/// 1 mm under the centre of the ceiling, as the contacts scene's panel.
fn room_with_a_panel_under_the_ceiling() -> Scene {
    let room = shapes::axis_box("room", DVec3::ZERO, DVec3::splat(4.0), true, material());
    let panel = shapes::axis_box(
        "panel",
        DVec3::new(1.72, 3.979, 1.72),
        DVec3::new(2.28, 3.999, 2.28),
        false,
        material(),
    );
    Scene {
        entities: vec![room, panel],
        ..Scene::default()
    }
}

#[test]
fn a_panel_under_a_coarse_ceiling_is_found_and_its_rows_close() {
    let scene = room_with_a_panel_under_the_ceiling();
    // Every source triangle its own patch: a ceiling patch of area 8, of
    // whose sixteen sample centroids none lies under the panel.
    let (mesh, mut engine) = engine(&scene, f64::INFINITY, CpuParams::default());
    let panel_lo = DVec3::new(1.72, 0.0, 1.72);
    let panel_hi = DVec3::new(2.28, 0.0, 2.28);
    let under =
        |p: DVec3| p.x > panel_lo.x && p.x < panel_hi.x && p.z > panel_lo.z && p.z < panel_hi.z;
    let ceiling: Vec<usize> = (0..mesh.patch_count())
        .filter(|&i| {
            let p = &mesh.patches()[i];
            p.centroid.y > 3.9999 && p.entity == entity(&mesh, "room")
        })
        .collect();
    assert_eq!(ceiling.len(), 2);
    let mut hidden_area = 0.0;
    for &i in &ceiling {
        let patch = &mesh.patches()[i];
        let sixteen =
            rrv::mesh::exposure::pieces(patch.vertices).map(|g| (g[0] + g[1] + g[2]) / 3.0);
        assert!(
            !sixteen.iter().any(|&c| under(c)),
            "a sample centroid lies under the panel"
        );
        hidden_area += patch.area - mesh.exposed_area(PatchId(i as u32));
    }
    println!("ceiling area hidden under the panel: {hidden_area:.4} (exact 0.3136)");
    // Resolved to 1/256 of a patch (0.031) along the panel's edges.
    assert!((hidden_area - 0.3136).abs() < 0.08, "hidden {hidden_area}");
    // The exposed part of the ceiling sees only front faces of closed
    // bodies (the panel's top, pressed against the ceiling, is hidden, and
    // its 1 mm gap is all the ceiling loses): rows close. When the
    // ceiling's points under the panel (2% of each patch) were counted
    // exposed, they were averaged in, seeing nothing.
    let rows = all_rows(&mut engine);
    assert_row_invariants(&rows);
    for &i in &ceiling {
        let sum = rows[i].sum();
        println!("ceiling patch {i}: row sum {sum:.6}");
        assert!((sum - 1.0).abs() < 2e-3, "ceiling patch {i} sums to {sum}");
    }
    // The reference settings integrate the exposed part piece by piece
    // (all sixteen samples where the boundary runs, where the default
    // takes four): the rows close as well, and state an error.
    let reference = CpuReferenceEngine::new(mesh.clone(), CpuParams::reference());
    let ids: Vec<PatchId> = ceiling.iter().map(|&i| PatchId(i as u32)).collect();
    for (id, r) in ids.iter().zip(reference.estimated_rows(&ids).unwrap()) {
        let sum = r.row.sum();
        let error = r.error.expect("the reference states its error");
        println!(
            "ceiling patch {}: reference row sum {sum:.6}, stated error {error:.1e}",
            id.0
        );
        assert!(
            (sum - 1.0).abs() < 2e-3,
            "ceiling patch {} sums to {sum}",
            id.0
        );
        assert!(error > 0.0);
    }
}

#[test]
fn reference_rows_beside_interpenetrating_bodies_close_within_their_error() {
    // The contacts scene with every source triangle its own patch: the
    // bulb's globe pokes out of its barrel shade in a band around its
    // equator, and the ball stands half sunk in the box. Their patches in
    // the open see only front faces of closed bodies: rows sum to 1.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/contacts.xml");
    let scene = rrv::scene::load_scene(&path).expect("contacts scene loads");
    let (mesh, engine) = engine(&scene, f64::INFINITY, CpuParams::reference());
    let names = mesh.entity_names();
    let bulb = DVec3::new(1.2, 1.2, -1.2);
    let ball = DVec3::new(-0.8, 0.8, -0.6);
    let mut receivers = Vec::new();
    for (i, p) in mesh.patches().iter().enumerate() {
        let id = PatchId(i as u32);
        if names[p.entity.0 as usize] != "globe" || mesh.exposure(id).fraction < 1.0 {
            continue;
        }
        let in_band = (p.centroid - bulb).length() < 0.3 && (p.centroid.y - bulb.y).abs() < 0.15;
        let above_box = (p.centroid - ball).length() < 0.35 && p.centroid.y > ball.y + 0.05;
        if in_band || above_box {
            receivers.push(id);
        }
    }
    // Every tenth of the 320, for time: 32 rows at about half a second each.
    let receivers: Vec<PatchId> = receivers.into_iter().step_by(10).collect();
    assert!(receivers.len() >= 12, "{} receivers", receivers.len());
    let rows = engine.estimated_rows(&receivers).expect("rows");
    let mut worst = 0.0f64;
    for (id, r) in receivers.iter().zip(&rows) {
        let sum = r.row.sum();
        let error = r.error.expect("the reference engine estimates its errors");
        worst = worst.max((sum - 1.0).abs());
        // Within its stated error (plus the f32 factors), and within the
        // closure target. Before far pairs were refined, the band's rows
        // summed to up to 1.000024 with a stated error of 1e-7, the ball's
        // to 0.999962.
        assert!(
            (sum - 1.0).abs() <= error + 1e-6,
            "patch {}: sums to {sum:.8} with a stated error of {error:.2e}",
            id.0
        );
        assert!((sum - 1.0).abs() < 1e-5, "patch {}: sums to {sum:.8}", id.0);
    }
    println!(
        "{} rows beside interpenetrating bodies: worst |sum - 1| {worst:.2e}",
        rows.len()
    );
}
