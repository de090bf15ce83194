//! The furnace rows of the accuracy table of the solve issue, on real engine
//! rows: closed scenes (`furnace-cube.xml`, `furnace-sphere.xml`, a closed
//! room with occluders) with uniform E = 1 and rho in {0.5, 0.9, 0.99,
//! 0.999}, where every solver must give B = E / (1 - rho) on every patch,
//! and the inside of a sphere with emission on some patches, where
//! B_i = E_i + rho / (1 - rho) mean_area(E) up to the faceting error, which
//! must shrink as the globe is subdivided.
//!
//! The matrices are made as `rrv compute` makes them for a closed scene:
//! GPU hemicube rows at the default resolution through the patch cache
//! with rows closed, then made reciprocal and balanced
//! (`rrv::matrix::reciprocity`). Each scene's matrix is computed once and
//! shared by every rho and solver. For rho = 0.999 the iterations each
//! solver needs to reach a residual of 1e-6 are printed as a table: the
//! stress test of numerical stability.
//!
//! The rows come from whatever adapter wgpu finds (Mesa's software Vulkan
//! adapter in CI). Without one the tests use the CPU reference engine, but
//! only when the environment variable `CI` is unset; in CI a missing
//! adapter fails.

use crate::common;

use glam::DVec3;
use rayon::prelude::*;
use rrv::formfactor::cpu::{CpuParams, CpuReferenceEngine};
use rrv::formfactor::gpu::{GpuHemicubeEngine, HemicubeParams};
use rrv::formfactor::FormFactorEngine;
use rrv::gpu::GpuContext;
use rrv::matrix::reciprocity::{make_reciprocal, ReciprocityOptions, ReciprocityReport};
use rrv::matrix::{CacheConfig, CompactCsr, PatchCache};
use rrv::mesh::{divide, enclosure_report, split_triangle, Mesh};
use rrv::scene::builder::Primitive;
use rrv::scene::shapes::unit_cube_inward;
use rrv::scene::transform::Transform;
use rrv::scene::{load_scene, Entity, Material, Rgb, Scene, SceneBuilder, Triangle};
use rrv::solve::{ConjugateGradient, GaussSeidel, RadiositySystem, SolveParams, Solver};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// The closure tolerance `rrv compute` uses for closed scenes.
const CLOSE_TOLERANCE: f64 = 1e-2;
/// The reflectivities of the table.
const RHOS: [f64; 4] = [0.5, 0.9, 0.99, 0.999];
/// Residual every solver is run to.
const TOLERANCE: f64 = 1e-6;
/// Iteration cap of the sweeping methods (Jacobi needs about
/// ln(1e-6) / ln(0.999) = 13 800 sweeps at rho = 0.999 in a furnace).
const MAX_ITERATIONS: usize = 20_000;
/// Iteration cap of progressive shooting (one iteration is N shots).
const PROGRESSIVE_CAP: usize = 15_000;

fn scene_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenes")
        .join(name)
}

fn context() -> Option<Arc<GpuContext>> {
    common::gpu_context("furnace tests on GPU rows")
}

/// The GPU hemicube engine at the default resolution, or (no adapter, CI
/// unset) the CPU reference engine.
fn engine(mesh: &Arc<Mesh>) -> Box<dyn FormFactorEngine> {
    match context() {
        Some(context) => Box::new(
            GpuHemicubeEngine::new(context, mesh.clone(), HemicubeParams::default())
                .expect("GPU engine builds"),
        ),
        None => Box::new(CpuReferenceEngine::new(mesh.clone(), CpuParams::default())),
    }
}

/// A scene's matrix as `rrv compute` makes it for a closed scene.
struct ClosedMatrix {
    name: String,
    areas: Vec<f64>,
    matrix: CompactCsr,
    report: ReciprocityReport,
}

fn closed_matrix(name: &str, scene: &Scene, mesh: Mesh) -> ClosedMatrix {
    assert!(
        enclosure_report(scene).is_closed(),
        "{name}: the scene must be a closed enclosure"
    );
    let start = Instant::now();
    let mesh = Arc::new(mesh);
    let engine = engine(&mesh);
    let described = engine.describe();
    let n = mesh.patch_count();
    let config = CacheConfig::default().with_close_rows(Some(CLOSE_TOLERANCE));
    let mut cache = PatchCache::new(engine, vec![true; n], config).expect("cache");
    assert!(cache.fill().expect("rows"), "{name}: every row fits");
    let Ok((csr, _)) = cache.into_csr() else {
        panic!("{name}: rows do not assemble");
    };
    let areas: Vec<f64> = mesh.patches().iter().map(|p| p.area).collect();
    let out = make_reciprocal(&csr, &areas, &ReciprocityOptions::closed(CLOSE_TOLERANCE))
        .expect("reciprocity");
    let r = out.report;
    eprintln!(
        "{name}: {n} patches, {} factors, {described}, {:.2} s\n  reciprocity error {:.3}% -> {:.2e}, \
         row sums off by {:.2e} -> {:.2e}, factors changed {:.2}% rms ({:.1}% at most, {:.3}% of the power moved), \
         {} Newton steps ({} CG steps), balance residual {:.1e}",
        out.matrix.nnz(),
        start.elapsed().as_secs_f64(),
        100.0 * r.reciprocity_error_before,
        r.reciprocity_error_after,
        r.max_row_sum_error_before,
        r.max_row_sum_error_after,
        100.0 * r.rms_relative_change,
        100.0 * r.max_relative_change,
        100.0 * r.moved_mass,
        r.newton_steps,
        r.inner_steps,
        r.balance_residual,
    );
    assert!(r.converged, "{name}: balancing did not converge: {r:?}");
    assert_eq!(
        r.closed_rows, n,
        "{name}: every row of a closed scene closes"
    );
    ClosedMatrix {
        name: name.to_owned(),
        areas,
        matrix: out.matrix,
        report: r,
    }
}

fn solvers() -> Vec<Box<dyn Solver>> {
    rrv::solve::every_solver()
}

/// The furnace-cube scene cut into 192 patches (32 per face).
fn cube() -> ClosedMatrix {
    let scene = load_scene(&scene_path("furnace-cube.xml")).expect("furnace-cube.xml");
    // Each face is two triangles of area 1/2; 1/32 cuts each into 16.
    let mesh = divide(&scene, 0.5 / 16.0 * 1.01).expect("divide");
    assert_eq!(mesh.patch_count(), 192);
    closed_matrix("furnace-cube", &scene, mesh)
}

/// The furnace-sphere scene as it is: 360 patches.
fn sphere() -> ClosedMatrix {
    let scene = load_scene(&scene_path("furnace-sphere.xml")).expect("furnace-sphere.xml");
    let mesh = divide(&scene, f64::INFINITY).expect("divide");
    assert_eq!(mesh.patch_count(), 360);
    closed_matrix("furnace-sphere", &scene, mesh)
}

/// The unit cube seen from inside with two outward boxes floating just
/// above its floor (a face lying on the floor would see nothing), one of
/// them turned, so rows have occlusion and shadows.
fn room() -> ClosedMatrix {
    let material = Material {
        emission: Rgb::splat(1.0),
        reflectivity: Rgb::splat(0.5),
        ..Material::default()
    };
    let mut builder = SceneBuilder::new();
    builder
        .define_primitive("box", Primitive::Cuboid, material)
        .expect("box");
    builder.push(Transform::Translate(DVec3::new(0.3, 0.3, 0.35)));
    builder.push(Transform::Scale(DVec3::new(0.3, 0.5, 0.3)));
    builder.instance("box").expect("box instance");
    builder.pop().expect("pop");
    builder.pop().expect("pop");
    builder.push(Transform::Translate(DVec3::new(0.7, 0.2, 0.65)));
    builder.push(Transform::Rotate {
        angle_degrees: 30.0,
        direction: DVec3::Y,
    });
    builder.push(Transform::Scale(DVec3::new(0.3, 0.3, 0.3)));
    builder.instance("box").expect("box instance");
    let mut scene = builder.build().expect("room");
    scene.entities.extend(unit_cube_inward(material).entities);
    // Walls cut into 32 patches a face, boxes into 48 (their faces are
    // 0.045 to 0.15 in area).
    let mesh = divide(&scene, 0.5 / 16.0 * 1.01).expect("divide");
    closed_matrix("room with two boxes", &scene, mesh)
}

fn uniform_system(areas: &[f64], rho: f64) -> RadiositySystem {
    let n = areas.len();
    RadiositySystem::new(
        areas.to_vec(),
        vec![Rgb::splat(1.0); n],
        vec![Rgb::splat(rho); n],
    )
}

/// One solve of the table.
struct Outcome {
    scene: String,
    solver: &'static str,
    rho: f64,
    converged: bool,
    iterations: usize,
    error: f64,
    seconds: f64,
}

/// Solves the furnace of `closed` at `rho` with solver number `which` of
/// [`solvers`] from B = E, to [`TOLERANCE`].
fn furnace_outcome(closed: &ClosedMatrix, rho: f64, which: usize) -> Outcome {
    let solver = &solvers()[which];
    let system = uniform_system(&closed.areas, rho);
    let exact = 1.0 / (1.0 - rho);
    let max_iterations = if solver.name() == "progressive" {
        PROGRESSIVE_CAP
    } else {
        MAX_ITERATIONS
    };
    let params = SolveParams::default()
        .with_tolerance(TOLERANCE)
        .with_max_iterations(max_iterations);
    let mut rows = closed.matrix.clone();
    let solution = solver
        .solve_silent(&system, &mut rows, &params)
        .unwrap_or_else(|e| panic!("{} {} rho {rho}: {e}", closed.name, solver.name()));
    let error = solution
        .radiosity
        .iter()
        .flat_map(|b| b.0)
        .map(|b| (b - exact).abs() / exact)
        .fold(0.0f64, f64::max);
    Outcome {
        scene: closed.name.clone(),
        solver: solver.name(),
        rho,
        converged: solution.info.converged,
        iterations: solution.info.iterations,
        error,
        seconds: solution.info.elapsed.as_secs_f64(),
    }
}

#[test]
fn closed_furnaces_give_e_over_one_minus_rho_with_every_solver() {
    let scenes = [cube(), sphere(), room()];
    for s in &scenes {
        // What the reciprocity step had to repair in the engine's rows.
        assert!(s.report.reciprocity_error_after < 1e-6, "{}", s.name);
        assert!(s.report.max_row_sum_error_after < 1e-13, "{}", s.name);
    }
    // Every (scene, rho, solver) solve is independent: spread them over the
    // cores, slowest first (rho = 0.999, progressive shooting).
    let mut jobs: Vec<(usize, f64, usize)> = Vec::new();
    for rho in RHOS.iter().rev() {
        for which in [4, 0, 1, 2, 3, 5] {
            for scene in 0..scenes.len() {
                jobs.push((scene, *rho, which));
            }
        }
    }
    let outcomes: Vec<Outcome> = jobs
        .par_iter()
        .with_max_len(1)
        .map(|&(scene, rho, which)| furnace_outcome(&scenes[scene], rho, which))
        .collect();

    let mut table = String::new();
    let _ = writeln!(
        table,
        "\nmax relative error of B against E / (1 - rho), iterations in brackets:"
    );
    let names: Vec<&str> = solvers().iter().map(|s| s.name()).collect();
    let _ = write!(table, "{:<22} {:>6}", "scene", "rho");
    for n in &names {
        let _ = write!(table, " {n:>20}");
    }
    let _ = writeln!(table);
    for s in &scenes {
        for rho in RHOS {
            let _ = write!(table, "{:<22} {:>6}", s.name, rho);
            for n in &names {
                let o = outcomes
                    .iter()
                    .find(|o| o.scene == s.name && o.rho == rho && o.solver == *n)
                    .expect("outcome");
                let _ = write!(table, " {:>11.2e} [{:>6}]", o.error, o.iterations);
            }
            let _ = writeln!(table);
        }
    }
    let _ = writeln!(
        table,
        "\nrho = 0.999: iterations to a residual of {TOLERANCE:.0e} (seconds, with solves running \
         side by side)"
    );
    let _ = write!(table, "{:<22}", "scene");
    for n in &names {
        let _ = write!(table, " {n:>17}");
    }
    let _ = writeln!(table);
    for s in &scenes {
        let _ = write!(table, "{:<22}", s.name);
        for n in &names {
            let o = outcomes
                .iter()
                .find(|o| o.scene == s.name && o.rho == 0.999 && o.solver == *n)
                .expect("outcome");
            let _ = write!(table, " {:>7} ({:>6.2} s)", o.iterations, o.seconds);
        }
        let _ = writeln!(table);
    }
    eprintln!("{table}");

    for o in &outcomes {
        let allowed = if o.rho <= 0.99 { 1e-5 } else { 1e-3 };
        assert!(
            o.converged,
            "{} {} rho {}: not converged in {} iterations",
            o.scene, o.solver, o.rho, o.iterations
        );
        assert!(
            o.error <= allowed,
            "{} {} rho {}: B off E / (1 - rho) by {:.3e} relative (allowed {allowed:.0e})",
            o.scene,
            o.solver,
            o.rho,
            o.error
        );
    }
}

/// The furnace-sphere geometry refined `levels` times: every triangle split
/// at its edge midpoints and the new corners pushed out onto the sphere
/// (radius 1 about the origin), so the polyhedron approaches the sphere.
fn refined_sphere(levels: u32, material: impl Fn(DVec3) -> Material) -> Scene {
    let scene = load_scene(&scene_path("furnace-sphere.xml")).expect("furnace-sphere.xml");
    let mut triangles: Vec<[DVec3; 3]> = scene.triangles().map(|t| t.vertices).collect();
    for _ in 0..levels {
        triangles = triangles
            .iter()
            .flat_map(|t| split_triangle(*t))
            .map(|t| t.map(|v| v.normalize()))
            .collect();
    }
    let triangles = triangles
        .into_iter()
        .map(|vertices| Triangle {
            vertices,
            material: material((vertices[0] + vertices[1] + vertices[2]) / 3.0),
        })
        .collect();
    Scene {
        entities: vec![Entity {
            name: "sphere".to_owned(),
            triangles,
        }],
        ..Scene::default()
    }
}

#[test]
fn sphere_with_emitters_matches_the_analytic_solution_closer_as_it_is_refined() {
    let rho = 0.5;
    // A polar cap and one spot on the equator emit (E = 1 and 3).
    let material = |c: DVec3| Material {
        emission: Rgb::splat(if c.y > 0.7 {
            1.0
        } else if c.x > 0.9 {
            3.0
        } else {
            0.0
        }),
        reflectivity: Rgb::splat(rho),
        ..Material::default()
    };
    let mut errors = Vec::new();
    for levels in [0, 1] {
        let scene = refined_sphere(levels, material);
        let mesh = divide(&scene, f64::INFINITY).expect("divide");
        let n = mesh.patch_count();
        // The facet size: the longest edge relative to the radius (1). The
        // faceting error is first order in it (the exact form factors of
        // the polyhedron, from the CPU reference engine, give the same
        // errors as the hemicubes here: 12% and 4.8% at the worst patch).
        let faceting = mesh
            .patches()
            .iter()
            .flat_map(|p| {
                let v = p.vertices;
                [
                    (v[1] - v[0]).length(),
                    (v[2] - v[1]).length(),
                    (v[0] - v[2]).length(),
                ]
            })
            .fold(0.0f64, f64::max);
        let system = RadiositySystem::from_mesh(&mesh);
        let closed = closed_matrix(&format!("sphere x{n}"), &scene, mesh);
        let total: f64 = system.area.iter().sum();
        let mean_e: f64 = system
            .area
            .iter()
            .zip(&system.emission)
            .map(|(a, e)| a * e[0])
            .sum::<f64>()
            / total;
        let indirect = rho / (1.0 - rho) * mean_e;
        for solver in [
            Box::new(GaussSeidel) as Box<dyn Solver>,
            Box::new(ConjugateGradient),
        ] {
            let mut rows = closed.matrix.clone();
            let solution = solver
                .solve_silent(&system, &mut rows, &SolveParams::default())
                .expect("solve");
            assert!(solution.info.converged);
            // Error of the indirect light, relative to it.
            let relative: Vec<f64> = solution
                .radiosity
                .iter()
                .zip(&system.emission)
                .map(|(b, e)| (b[0] - e[0] - indirect).abs() / indirect)
                .collect();
            let max = relative.iter().copied().fold(0.0f64, f64::max);
            let rms = (relative.iter().map(|e| e * e).sum::<f64>() / n as f64).sqrt();
            eprintln!(
                "sphere, {n} patches ({} emitting), facets up to {faceting:.3} across: {} error of the \
                 indirect light {:.3}% at most, {:.3}% rms",
                system.emission.iter().filter(|e| e[0] > 0.0).count(),
                solver.name(),
                100.0 * max,
                100.0 * rms
            );
            assert!(
                max <= faceting / 3.0,
                "{n} patches, {}: error {max:.3e} above a third of the facet size {faceting:.3e}",
                solver.name()
            );
            if solver.name() == "gauss-seidel" {
                errors.push((n, max, rms));
            }
        }
    }
    let (coarse, fine) = (errors[0], errors[1]);
    for (what, c, f) in [("largest", coarse.1, fine.1), ("rms", coarse.2, fine.2)] {
        assert!(
            f < 0.75 * c,
            "refining the sphere from {} to {} patches should shrink the {what} error by a \
             quarter at least: {c:.3e} -> {f:.3e}",
            coarse.0,
            fine.0,
        );
    }
}
