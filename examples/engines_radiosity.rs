//! The error a user sees: the per-patch radiosity of the GPU hemicube
//! engine against the CPU reference engine's, on one scene and mesh, both
//! solved by Gauss-Seidel to a relative residual of 1e-8, for hemicube
//! rows as they are and with the near field corrected at several reaches.
//!
//!     cargo run --release --example engines_radiosity -- SCENE DIVIDE [RESOLUTION]
//!         [--near R1,R2,...] [--cpu-rows FILE.mtx]
//!
//! `--near` lists the reaches of the near-field correction to try (0: the
//! hemicube rows as they are), each with `e` appended for exact emitters
//! too (default `0,3e`, the raw rows and rrv's default correction). `--cpu-rows` keeps the CPU
//! engine's rows in a Matrix Market file: read when it exists (the CPU
//! rows of room3 take many minutes), written otherwise.
//!
//! Prints, per reach, the time of the rows, the near pairs computed, and
//! the area-weighted rms and the median of the relative difference per
//! patch (patches with light only; hidden patches are not drawn and left
//! out) over the scene and per entity, and the row sums of both engines.
//! docs/accuracy-engines.md quotes its output.

use rrv::formfactor::cpu::{CpuParams, CpuReferenceEngine};
use rrv::formfactor::gpu::{GpuHemicubeEngine, HemicubeParams};
use rrv::formfactor::near_field::{NearFieldEngine, NearFieldParams};
use rrv::formfactor::{FormFactorEngine, FormFactorRow};
use rrv::matrix::{load_matrix_market, save_matrix_market, CompactCsr};
use rrv::mesh::{divide, Mesh, PatchId};
use rrv::scene::Rgb;
use rrv::solve::{GaussSeidel, RadiositySystem, SolveParams, Solver};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

fn solve(mesh: &Mesh, rows: &[FormFactorRow]) -> Vec<Rgb> {
    let system = RadiositySystem::from_mesh(mesh);
    let mut matrix = CompactCsr::from_rows(rows).expect("rows form a matrix");
    let params = SolveParams::default()
        .with_tolerance(1e-8)
        .with_max_iterations(100_000);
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
    let mut positional = Vec::new();
    let mut reaches = vec!["0".to_owned(), "3e".to_owned()];
    let mut cpu_rows_file: Option<PathBuf> = None;
    let mut worst = 0usize;
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--near" => {
                let list = args.next().expect("--near takes a list of reaches");
                reaches = list.split(',').map(str::to_owned).collect();
            }
            "--cpu-rows" => cpu_rows_file = args.next().map(PathBuf::from),
            "--worst" => worst = args.next().and_then(|n| n.parse().ok()).expect("--worst N"),
            _ => positional.push(arg),
        }
    }
    let (Some(path), Some(max_area)) = (positional.first(), positional.get(1)) else {
        eprintln!(
            "usage: engines_radiosity SCENE DIVIDE [RESOLUTION] [--near R,..] [--cpu-rows F]"
        );
        std::process::exit(2);
    };
    let max_area: f64 = max_area.parse().expect("DIVIDE is a number");
    let resolution: u32 = positional
        .get(2)
        .map_or(64, |r| r.parse().expect("a resolution"));
    rrv::gpu::rasterize_software_passes_inline();
    let scene = rrv::scene::load_scene(std::path::Path::new(path)).expect("the scene loads");
    let mesh = Arc::new(divide(&scene, max_area).expect("the scene divides"));
    let (hidden, partial) = mesh.hidden_and_partial_counts();
    println!(
        "{path} at divide {max_area}: {} patches ({hidden} hidden, {partial} partly), {resolution}-pixel hemicubes, {} threads",
        mesh.patch_count(),
        rayon::current_num_threads()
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
    let cpu_rows = match &cpu_rows_file {
        Some(file) if file.exists() => {
            let matrix = load_matrix_market(file, mesh.patch_count()).expect("the CPU rows load");
            println!("CPU rows read from {}", file.display());
            (0..mesh.patch_count())
                .map(|i| matrix.row_owned(i))
                .collect()
        }
        _ => {
            let start = Instant::now();
            let mut cpu = CpuReferenceEngine::new(mesh.clone(), CpuParams::default());
            let rows = fill(cpu.compute_rows(&ids).expect("CPU rows"));
            println!("CPU rows: {:.2} s", start.elapsed().as_secs_f64());
            if let Some(file) = &cpu_rows_file {
                let matrix = CompactCsr::from_rows(&rows).expect("rows form a matrix");
                save_matrix_market(file, &matrix).expect("the CPU rows are saved");
            }
            rows
        }
    };
    let sums = |rows: &[FormFactorRow]| {
        let mut s: Vec<f64> = ids.iter().map(|i| rows[i.index()].sum()).collect();
        s.sort_by(f64::total_cmp);
        (
            s[s.len() / 20],
            s[s.len() / 2],
            s[s.len() - 1 - s.len() / 20],
        )
    };
    let (c5, c50, c95) = sums(&cpu_rows);
    println!("CPU row sums p5 {c5:.5} median {c50:.5} p95 {c95:.5}");
    let b_cpu = solve(&mesh, &cpu_rows);
    let drawn: Vec<u32> = ids.iter().map(|p| p.0).collect();
    let context = Arc::new(rrv::gpu::GpuContext::new().expect("a GPU adapter"));
    let params = HemicubeParams::default().with_resolution(resolution);
    for setting in reaches {
        let emitters = setting.ends_with('e');
        let reach: f64 = setting
            .trim_end_matches('e')
            .parse()
            .expect("a reach is a number, with e for exact emitters");
        let start = Instant::now();
        let gpu =
            GpuHemicubeEngine::new(context.clone(), mesh.clone(), params).expect("the GPU engine");
        let mut near = NearFieldParams::default().with_reach(reach);
        near.emitters = emitters;
        let mut engine =
            NearFieldEngine::new(Box::new(gpu), mesh.clone(), near).expect("the near-field engine");
        let mut rows = Vec::with_capacity(ids.len());
        engine
            .stream_rows(&ids, &mut |_, row| {
                rows.push(row);
                std::ops::ControlFlow::Continue(())
            })
            .expect("GPU rows");
        let gpu_rows = fill(rows);
        let time = start.elapsed().as_secs_f64();
        let info = engine.near_field().info();
        let (g5, g50, g95) = sums(&gpu_rows);
        let b_gpu = solve(&mesh, &gpu_rows);
        let (rms, median, bias) = differences(&mesh, &b_gpu, &b_cpu, &drawn);
        println!(
            "reach {reach}{}: rows {time:.2} s, {} near pairs ({:.1} a row), row sums p5 {g5:.5} median {g50:.5} p95 {g95:.5}",
            if emitters {
                format!(" and {} emitters", engine.near_field().exact_emitter_count())
            } else {
                String::new()
            },
            info.pairs,
            info.pairs as f64 / ids.len() as f64
        );
        println!(
            "  radiosity against CPU: rms {:.2}%, median {:+.2}%, area-weighted mean {:+.2}%",
            100.0 * rms,
            100.0 * median,
            100.0 * bias
        );
        let mut ranked: Vec<(f64, u32)> = drawn
            .iter()
            .filter(|&&i| luminance(b_cpu[i as usize]) > 0.0)
            .map(|&i| {
                let d = luminance(b_gpu[i as usize]) / luminance(b_cpu[i as usize]) - 1.0;
                (d * d * mesh.exposed_area(PatchId(i)), i)
            })
            .collect();
        ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
        let total: f64 = ranked.iter().map(|r| r.0).sum();
        for &(share, i) in ranked.iter().take(worst) {
            let p = &mesh.patches()[i as usize];
            let c = (p.vertices[0] + p.vertices[1] + p.vertices[2]) / 3.0;
            println!(
                "    patch {i} ({}) at {:.1} {:.1} {:.1}: {:+.1}%, exposed {:.2}, {:.1}% of the squared error",
                mesh.entity_names()[p.entity.0 as usize],
                c.x,
                c.y,
                c.z,
                100.0 * (luminance(b_gpu[i as usize]) / luminance(b_cpu[i as usize]) - 1.0),
                mesh.exposure(PatchId(i)).fraction,
                100.0 * share / total
            );
        }
        for (e, range) in mesh.entity_patch_ranges().iter().enumerate() {
            let patches: Vec<u32> = range
                .clone()
                .filter(|&p| !mesh.is_hidden(PatchId(p)))
                .collect();
            let (rms, median, bias) = differences(&mesh, &b_gpu, &b_cpu, &patches);
            println!(
                "    {:<16} {:>6} patches: rms {:6.2}%, median {:+6.2}%, mean {:+6.2}%",
                mesh.entity_names()[e],
                patches.len(),
                100.0 * rms,
                100.0 * median,
                100.0 * bias
            );
        }
    }
}
