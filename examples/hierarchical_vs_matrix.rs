//! The hierarchical method against the matrix method on one scene: time,
//! memory, links against non-zeros, and error against the matrix method's
//! answer at the same divide (the reference: every pair of patches with
//! its own factor, reciprocal and closed, solved to 1e-6).
//!
//! Run: `cargo run --release --example hierarchical_vs_matrix -- cornell [DIVIDE]`
//!      `cargo run --release --example hierarchical_vs_matrix -- room3 [DIVIDE]`
//!      `cargo run --release --example hierarchical_vs_matrix -- large [N]`
//!
//! `large` builds a closed room holding an N x N grid of globes (360
//! triangles each; N = 24 gives 207,360 globe triangles) and solves it
//! hierarchically only (its matrix would hold ~4e10 factors): links,
//! memory and time, and each epsilon's answer against the last (give the
//! finest last). Every run ends with the process's peak resident
//! memory (VmHWM). Environment: `EPSILONS=1e-4,1e-3` (the epsilons),
//! `MATRIX_REFERENCE=FILE` (the matrix answer read from FILE, or written
//! there), `FACTOR_TOLERANCE=T` or `none` (the factor check's tolerance).

use glam::DVec3;
use rrv::hierarchical::HierarchicalParams;
use rrv::pipeline::{compute_hierarchical_scene, compute_scene, Options, Silent};
use rrv::scene::builder::Primitive;
use rrv::scene::transform::Transform;
use rrv::scene::{load_scene, shapes, Material, Rgb, Scene, SceneBuilder};
use std::path::Path;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let which = args.first().map(String::as_str).unwrap_or("cornell");
    let number = |default: f64| -> Result<f64, Box<dyn std::error::Error>> {
        Ok(args
            .get(1)
            .map(|s| s.parse())
            .transpose()?
            .unwrap_or(default))
    };
    let epsilons: Vec<f64> = match std::env::var("EPSILONS") {
        Ok(list) => list
            .split(',')
            .map(|s| s.parse())
            .collect::<Result<_, _>>()?,
        Err(_) => vec![1e-3, 3e-4, 1e-4, 3e-5],
    };
    match which {
        "cornell" => {
            let scene = load_scene(Path::new("scenes/cornell-box.xml"))?;
            compare(scene, number(500.0)?, &epsilons)?;
        }
        "room3" => {
            let scene = load_scene(Path::new("../shared/scenes/rrv/room3.xml"))?;
            compare(scene, number(1.0)?, &epsilons)?;
        }
        "large" => large(number(24.0)? as usize, &epsilons)?,
        other => return Err(format!("unknown scene {other}: cornell, room3 or large").into()),
    }
    println!("peak resident memory {}", peak_memory());
    Ok(())
}

/// The matrix method, then the hierarchical one at each epsilon, on
/// `scene` cut at `divide`.
fn compare(scene: Scene, divide: f64, epsilons: &[f64]) -> Result<(), Box<dyn std::error::Error>> {
    let mut options = Options::default();
    options.divide = Some(divide);
    options.tolerance = 1e-6;
    // MATRIX_REFERENCE=FILE: the matrix method's radiosity and patch areas
    // are read from FILE if it exists (else computed and written there), so
    // that the hierarchical half can be rerun alone.
    let cached = std::env::var("MATRIX_REFERENCE").ok();
    let loaded = match &cached {
        Some(path) if Path::new(path).exists() => Some(read_reference(Path::new(path))?),
        _ => None,
    };
    println!(
        "| method | epsilon | links or non-zeros | memory | time | rms error vs matrix | balance |"
    );
    let (reference, area) = if let Some(loaded) = loaded {
        println!("|---|---|---|---|---|---|---|");
        println!(
            "| matrix | — | (loaded from {}) | | | (reference) | |",
            cached.unwrap_or_default()
        );
        loaded
    } else {
        let t = Instant::now();
        let matrix = compute_scene(Path::new("scene"), scene.clone(), &options, &mut Silent)?;
        let matrix_time = t.elapsed().as_secs_f64();
        let reference = matrix.solution.radiosity.clone();
        let area: Vec<f64> = matrix
            .prepared
            .mesh
            .patches()
            .iter()
            .map(|p| p.area)
            .collect();
        let nnz = matrix
            .form_factors
            .matrix()
            .map(|m| m.nnz())
            .unwrap_or_default();
        println!(
            "{} patches at divide {divide}; matrix engine {}",
            area.len(),
            match &matrix.form_factors.origin {
                rrv::pipeline::Origin::Computed { engine, .. } => engine.clone(),
                rrv::pipeline::Origin::Loaded(p) => p.display().to_string(),
            }
        );
        println!("|---|---|---|---|---|---|---|");
        println!(
            "| matrix | — | {nnz} non-zeros | {} | {matrix_time:.2} s | (reference) | {:.2}% |",
            rrv::pipeline::human_bytes(nnz as f64 * 8.0),
            100.0
                * matrix
                    .balance
                    .relative_error(matrix.balance.brightest_channel())
        );
        if let Some(path) = &cached {
            write_reference(Path::new(path), &reference, &area)?;
        }
        (reference, area)
    };
    for &epsilon in epsilons {
        let mut params = HierarchicalParams::default();
        params.refine_epsilon = epsilon;
        params.factor_tolerance = factor_tolerance()?;
        let t = Instant::now();
        let h = compute_hierarchical_scene(
            Path::new("scene"),
            scene.clone(),
            &options,
            &params,
            &mut Silent,
        )?;
        let time = t.elapsed().as_secs_f64();
        let info = &h.solution.info;
        let error = rms_error(&h.solution.radiosity, &reference, &area);
        println!(
            "| hierarchical | {epsilon:.0e} | {} links | {} | {time:.2} s ({:.2} refine, {:.2} solve) | {:.2}% | {:.2}% |",
            info.links,
            rrv::pipeline::human_bytes(info.memory_bytes as f64),
            info.refine_time.as_secs_f64(),
            info.solve_time.as_secs_f64(),
            100.0 * error,
            100.0 * h.balance.relative_error(h.balance.brightest_channel())
        );
    }
    Ok(())
}

/// FACTOR_TOLERANCE=T (or `none`): the hierarchical method's factor
/// tolerance, else its default.
fn factor_tolerance() -> Result<Option<f64>, Box<dyn std::error::Error>> {
    Ok(match std::env::var("FACTOR_TOLERANCE") {
        Ok(v) if v == "none" => None,
        Ok(v) => Some(v.parse()?),
        Err(_) => HierarchicalParams::default().factor_tolerance,
    })
}

/// One line per patch: area and the three channels of B.
fn write_reference(path: &Path, b: &[Rgb], area: &[f64]) -> std::io::Result<()> {
    let text: String = b
        .iter()
        .zip(area)
        .map(|(b, a)| format!("{a:e} {:e} {:e} {:e}\n", b[0], b[1], b[2]))
        .collect();
    std::fs::write(path, text)
}

/// What [`write_reference`] wrote.
fn read_reference(path: &Path) -> Result<(Vec<Rgb>, Vec<f64>), Box<dyn std::error::Error>> {
    let (mut b, mut area) = (Vec::new(), Vec::new());
    for line in std::fs::read_to_string(path)?.lines() {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()?;
        if v.len() != 4 {
            return Err(format!("{}: expected 4 numbers a line", path.display()).into());
        }
        area.push(v[0]);
        b.push(Rgb::new(v[1], v[2], v[3]));
    }
    Ok((b, area))
}

/// Area-weighted rms of B - reference over every patch and channel,
/// relative to the area-weighted rms of the reference.
fn rms_error(b: &[Rgb], reference: &[Rgb], area: &[f64]) -> f64 {
    let (mut diff, mut norm) = (0.0, 0.0);
    for i in 0..b.len() {
        for c in 0..3 {
            diff += area[i] * (b[i][c] - reference[i][c]).powi(2);
            norm += area[i] * reference[i][c].powi(2);
        }
    }
    (diff / norm).sqrt()
}

/// A closed room (a box of side 2n + 4, light on the ceiling) with an
/// n x n grid of globes of diameter 1 on the floor, two apart.
fn large_scene(n: usize) -> Result<Scene, Box<dyn std::error::Error>> {
    let side = 2.0 * n as f64 + 4.0;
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
    let mut builder = SceneBuilder::new();
    builder.define_primitive("globe", Primitive::Globe, globe)?;
    for i in 0..n {
        for j in 0..n {
            let at = DVec3::new(3.0 + 2.0 * i as f64, 0.5, 3.0 + 2.0 * j as f64);
            builder.push(Transform::Translate(at));
            builder.instance("globe")?;
            builder.pop()?;
        }
    }
    let mut room = shapes::axis_box(
        "room",
        DVec3::ZERO,
        DVec3::new(side, 0.5 * side, side),
        true,
        wall,
    );
    for t in &mut room.triangles {
        if t.vertices.iter().all(|v| v.y == 0.5 * side) {
            t.material = light;
        }
    }
    builder.add_entity(room);
    Ok(builder.build()?)
}

fn large(n: usize, epsilons: &[f64]) -> Result<(), Box<dyn std::error::Error>> {
    let scene = large_scene(n)?;
    println!(
        "closed room with {n} x {n} globes: {} triangles",
        scene.triangle_count()
    );
    // The walls cut to area 4 (the globes stay as they are: 360 triangles
    // of area ~0.0085 each).
    let mut options = Options::default();
    options.divide = Some(4.0);
    options.tolerance = 1e-4;
    // Each answer is kept, to be measured against the last (the finest
    // epsilon comes last): the large room has no matrix reference.
    let mut answers: Vec<(f64, Vec<Rgb>, f64)> = Vec::new();
    let mut area = Vec::new();
    for &epsilon in epsilons {
        let mut params = HierarchicalParams::default();
        params.refine_epsilon = epsilon;
        params.factor_tolerance = factor_tolerance()?;
        let t = Instant::now();
        let h = compute_hierarchical_scene(
            Path::new("large"),
            scene.clone(),
            &options,
            &params,
            &mut Silent,
        )?;
        let info = &h.solution.info;
        println!(
            "epsilon {epsilon:.0e}: {} patches, {} elements, {} clusters, {} links, {} refinements, \
             {} rounds (settled {}), {} sweeps, memory {}, closure {:.2e}, balance {:.3}%, \
             {:.1} s ({:.1} refine, {:.1} solve){}",
            h.prepared.mesh.patch_count(),
            info.elements,
            info.clusters,
            info.links,
            info.refinements,
            info.rounds,
            info.settled,
            info.iterations,
            rrv::pipeline::human_bytes(info.memory_bytes as f64),
            info.closure_error,
            100.0 * h.balance.relative_error(h.balance.brightest_channel()),
            t.elapsed().as_secs_f64(),
            info.refine_time.as_secs_f64(),
            info.solve_time.as_secs_f64(),
            info.budget_hit
                .as_deref()
                .map(|s| format!("; {s}"))
                .unwrap_or_default()
        );
        area.clone_from(&h.prepared.system.area);
        answers.push((
            epsilon,
            h.solution.radiosity.clone(),
            t.elapsed().as_secs_f64(),
        ));
    }
    if let Some((finest, reference, _)) = answers.last() {
        println!("| epsilon | time | area-weighted rms vs epsilon {finest:.0e} |");
        println!("|---|---|---|");
        for (epsilon, b, time) in &answers {
            println!(
                "| {epsilon:.0e} | {time:.1} s | {:.3}% |",
                100.0 * rms_error(b, reference, &area)
            );
        }
    }
    Ok(())
}

/// VmHWM from /proc/self/status.
fn peak_memory() -> String {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .map(|l| l["VmHWM:".len()..].trim().to_owned())
        })
        .unwrap_or_else(|| "unknown".into())
}
