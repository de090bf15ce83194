//! Every solver against the dense direct solve on the Cornell box (issue
//! 4's table): real GPU hemicube rows of the box at a small divide, made
//! reciprocal by averaging A_i F_ij with A_j F_ji (the box is open, so rows
//! are not balanced, and CG and progressive shooting assume reciprocity),
//! then each method to a relative residual of 1e-11.
//! Every solution must agree with `direct` within 1e-6 relative to the
//! largest radiosity.

use crate::common;

use rrv::formfactor::gpu::{GpuHemicubeEngine, HemicubeParams};
use rrv::formfactor::FormFactorEngine;
use rrv::matrix::CompactCsr;
use rrv::mesh::{divide, PatchId};
use rrv::scene::load_scene;
use rrv::solve::compare::reciprocal_average;
use rrv::solve::{
    ConjugateGradient, Direct, GaussSeidel, Jacobi, Progressive, RadiositySystem, SolveParams,
    Solver, Sor,
};
use std::path::Path;
use std::sync::Arc;

#[test]
fn every_solver_agrees_with_direct_on_the_cornell_box() {
    let Some(context) = common::gpu_context("Cornell-box solver test") else {
        return;
    };
    let path = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenes/cornell-box.xml"
    ));
    let mesh = Arc::new(divide(&load_scene(path).unwrap(), 20000.0).unwrap());
    let mut engine =
        GpuHemicubeEngine::new(context, mesh.clone(), HemicubeParams::default()).unwrap();
    let ids: Vec<PatchId> = (0..mesh.patch_count() as u32).map(PatchId).collect();
    let rows = engine.compute_rows(&ids).unwrap();
    let system = RadiositySystem::from_mesh(&mesh);
    let raw = CompactCsr::from_rows(&rows).unwrap();
    // Every row was computed (some come out empty: a floor patch whose
    // centroid lies under a block sees nothing, though others see its
    // uncovered part), so every pair is averaged: CG and shooting then solve
    // exactly the system the gathering methods and `direct` solve.
    let matrix = reciprocal_average(&raw, &system.area, &vec![true; mesh.patch_count()]).unwrap();

    let params = SolveParams::default()
        .with_tolerance(1e-11)
        .with_max_iterations(100_000);
    let reference = Direct::default()
        .solve_silent(&system, &mut matrix.clone(), &params)
        .unwrap()
        .radiosity;
    let scale = reference.iter().flat_map(|b| b.0).fold(0.0f64, f64::max);
    let solvers: Vec<Box<dyn Solver>> = vec![
        Box::new(Jacobi { steps: None }),
        Box::new(GaussSeidel),
        Box::new(Sor::default()),
        Box::new(ConjugateGradient),
        Box::new(Progressive::default()),
    ];
    println!(
        "{} patches; error against direct, relative to max B = {scale:.4}",
        mesh.patch_count()
    );
    for solver in solvers {
        let solution = solver
            .solve_silent(&system, &mut matrix.clone(), &params)
            .unwrap();
        assert!(
            solution.info.converged,
            "{} did not converge",
            solver.name()
        );
        let error = solution
            .radiosity
            .iter()
            .zip(&reference)
            .flat_map(|(b, r)| (0..3).map(move |c| (b[c] - r[c]).abs()))
            .fold(0.0f64, f64::max)
            / scale;
        println!(
            "  {:<13} {:>6} iterations, error {error:.2e}",
            solver.name(),
            solution.info.iterations
        );
        assert!(
            error <= 1e-6,
            "{}: error {error:e} against direct",
            solver.name()
        );
    }
}
