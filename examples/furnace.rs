//! A closed furnace built in code, and every solver compared on it through
//! the library API: the unit cube seen from inside with uniform emission
//! E = 1 and reflectivity rho, whose exact answer is B = E / (1 - rho) on
//! every patch, whatever the form factors' individual errors (their rows
//! sum to one in a closed scene; rrv closes them exactly in f64).
//!
//! Run: `cargo run --release --example furnace -- [RHO]`

use rrv::formfactor::cpu::{CpuParams, CpuReferenceEngine};
use rrv::matrix::{needed_rows, CacheConfig, PatchCache, RowUse};
use rrv::mesh::divide;
use rrv::scene::{shapes, Material, Rgb};
use rrv::solve::{solver_by_name, RadiositySystem, SolveParams, SOLVER_NAMES};
use std::sync::Arc;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let rho: f64 = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(0.9);
    let material = Material {
        emission: Rgb::splat(1.0),
        reflectivity: Rgb::splat(rho),
        ..Material::default()
    };
    let scene = shapes::unit_cube_inward(material);
    let mesh = Arc::new(divide(&scene, 1.0 / 32.0)?);
    // The cube is a convex enclosure: the exact CPU engine skips visibility.
    let engine = CpuReferenceEngine::new(mesh.clone(), CpuParams::default());
    let system = RadiositySystem::from_mesh(&mesh);
    let needed = needed_rows(&system.emission, &system.reflectivity, RowUse::Gathering);
    let config = CacheConfig::default().with_close_rows(Some(1e-2));
    let cache = PatchCache::new(Box::new(engine), needed, config)?;
    let (matrix, _) = cache.into_csr().map_err(|e| format!("{e:?}"))?;
    let exact = 1.0 / (1.0 - rho);
    println!(
        "{} patches, rho = {rho}, exact B = {exact}",
        mesh.patch_count()
    );
    println!(
        "{:<14} {:>10} {:>12} {:>12} {:>10}",
        "solver", "iterations", "residual", "max error", "ms"
    );
    for name in SOLVER_NAMES {
        let solver = solver_by_name(name)?;
        let mut rows = matrix.clone();
        let solution = solver.solve_silent(&system, &mut rows, &SolveParams::default())?;
        let error = solution
            .radiosity
            .iter()
            .flat_map(|b| b.0)
            .map(|b| (b - exact).abs() / exact)
            .fold(0.0, f64::max);
        println!(
            "{:<14} {:>10} {:>12.3e} {:>12.3e} {:>10.2}",
            name,
            solution.info.iterations,
            solution.info.residual,
            error,
            solution.info.elapsed.as_secs_f64() * 1e3
        );
    }
    Ok(())
}
