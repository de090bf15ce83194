//! The error a user sees: the per-patch radiosity of the GPU hemicube
//! engine against the CPU reference engine's, on one scene and mesh, both
//! solved by Gauss-Seidel to a relative residual of 1e-8.
//!
//!     cargo run --release --example engines_radiosity -- SCENE DIVIDE [RESOLUTION]
//!
//! Prints the area-weighted rms and the median of the relative difference
//! per patch (patches with light only; hidden patches are not drawn and
//! left out), per entity and over the scene, the row sums of both engines
//! and the time each took. docs/accuracy.md quotes its output.

use rrv::formfactor::cpu::{CpuParams, CpuReferenceEngine};
use rrv::formfactor::gpu::{GpuHemicubeEngine, HemicubeParams};
use rrv::formfactor::{FormFactorEngine, FormFactorRow};
use rrv::matrix::CompactCsr;
use rrv::mesh::{divide, Mesh, PatchId};
use rrv::scene::Rgb;
use rrv::solve::{GaussSeidel, RadiositySystem, SolveParams, Solver};
use std::sync::Arc;
use std::time::Instant;

fn solve(mesh: &Mesh, rows: &[FormFactorRow]) -> Vec<Rgb> {
    let system = RadiositySystem::from_mesh(mesh);
    let mut matrix = CompactCsr::from_rows(rows).expect("rows form a matrix");
    let params = SolveParams {
        tolerance: 1e-8,
        max_iterations: 100_000,
        reference: None,
    };
    GaussSeidel
        .solve_silent(&system, &mut matrix, &params)
        .expect("the solve converges")
        .radiosity
}

fn luminance(b: Rgb) -> f64 {
    b.0.iter().sum::<f64>() / 3.0
}

/// Area-weighted rms and median of |a/b - 1| over `patches`.
fn differences(mesh: &Mesh, a: &[Rgb], b: &[Rgb], patches: &[u32]) -> (f64, f64, f64) {
    let mut weighted = 0.0;
    let mut area = 0.0;
    let mut signed = 0.0;
    let mut all = Vec::new();
    for &i in patches {
        let reference = luminance(b[i as usize]);
        if reference <= 0.0 {
            continue;
        }
        let d = luminance(a[i as usize]) / reference - 1.0;
        let w = mesh.exposed_area(PatchId(i));
        weighted += w * d * d;
        signed += w * d;
        area += w;
        all.push(d);
    }
    all.sort_by(f64::total_cmp);
    let median = all.get(all.len() / 2).copied().unwrap_or(0.0);
    if area > 0.0 {
        ((weighted / area).sqrt(), median, signed / area)
    } else {
        (0.0, 0.0, 0.0)
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (Some(path), Some(max_area)) = (args.get(1), args.get(2)) else {
        eprintln!("usage: engines_radiosity SCENE DIVIDE [RESOLUTION]");
        std::process::exit(2);
    };
    let max_area: f64 = max_area.parse().expect("DIVIDE is a number");
    let resolution: u32 = args.get(3).map_or(64, |r| r.parse().expect("a resolution"));
    rrv::gpu::rasterize_software_passes_inline();
    let scene = rrv::scene::load_scene(std::path::Path::new(path)).expect("the scene loads");
    let mesh = Arc::new(divide(&scene, max_area).expect("the scene divides"));
    let (hidden, partial) = mesh.hidden_and_partial_counts();
    println!(
        "{path} at divide {max_area}: {} patches ({hidden} hidden, {partial} partly), {resolution}-pixel hemicubes",
        mesh.patch_count()
    );
    let ids: Vec<PatchId> = (0..mesh.patch_count() as u32)
        .map(PatchId)
        .filter(|&p| !mesh.is_hidden(p))
        .collect();
    let fill = |rows: Vec<FormFactorRow>| {
        let mut all = vec![FormFactorRow::default(); mesh.patch_count()];
        for (id, row) in ids.iter().zip(rows) {
            all[id.index()] = row;
        }
        all
    };
    let context = Arc::new(rrv::gpu::GpuContext::new().expect("a GPU adapter"));
    let params = HemicubeParams {
        resolution,
        ..HemicubeParams::default()
    };
    let start = Instant::now();
    let mut gpu = GpuHemicubeEngine::new(context, mesh.clone(), params).expect("the GPU engine");
    let gpu_rows = fill(gpu.compute_rows(&ids).expect("GPU rows"));
    let gpu_time = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let mut cpu = CpuReferenceEngine::new(mesh.clone(), CpuParams::default());
    let cpu_rows = fill(cpu.compute_rows(&ids).expect("CPU rows"));
    let cpu_time = start.elapsed().as_secs_f64();
    let sums = |rows: &[FormFactorRow]| {
        let mut s: Vec<f64> = ids.iter().map(|i| rows[i.index()].sum()).collect();
        s.sort_by(f64::total_cmp);
        (
            s[s.len() / 20],
            s[s.len() / 2],
            s[s.len() - 1 - s.len() / 20],
        )
    };
    let (g5, g50, g95) = sums(&gpu_rows);
    let (c5, c50, c95) = sums(&cpu_rows);
    println!("rows: GPU {gpu_time:.2} s, row sums p5 {g5:.5} median {g50:.5} p95 {g95:.5}");
    println!("      CPU {cpu_time:.2} s, row sums p5 {c5:.5} median {c50:.5} p95 {c95:.5}");
    let b_gpu = solve(&mesh, &gpu_rows);
    let b_cpu = solve(&mesh, &cpu_rows);
    let drawn: Vec<u32> = ids.iter().map(|p| p.0).collect();
    let (rms, median, bias) = differences(&mesh, &b_gpu, &b_cpu, &drawn);
    println!(
        "radiosity, GPU against CPU: rms {:.2}%, median {:+.2}%, area-weighted mean {:+.2}%",
        100.0 * rms,
        100.0 * median,
        100.0 * bias
    );
    for (e, range) in mesh.entity_patch_ranges.iter().enumerate() {
        let patches: Vec<u32> = range
            .clone()
            .filter(|&p| !mesh.is_hidden(PatchId(p)))
            .collect();
        let (rms, median, bias) = differences(&mesh, &b_gpu, &b_cpu, &patches);
        println!(
            "  {:<16} {:>6} patches: rms {:6.2}%, median {:+6.2}%, mean {:+6.2}%",
            mesh.entity_names[e],
            patches.len(),
            100.0 * rms,
            100.0 * median,
            100.0 * bias
        );
    }
}
