//! How well `rrv compute --estimate-error N` predicts the error it
//! estimates: the scene is computed as `rrv compute` does (GPU engine, the
//! default near field and reciprocity), and again with the CPU reference
//! engine; the per-patch difference of the two answers is the error the
//! estimate stands for. The estimate is then taken from N sampled rows
//! twice: against the CPU engine's rows as computed (what `rrv compute`
//! does, since it has no reference matrix) and against the reference run's
//! rows as solved (made reciprocal like the answer's), which tells how
//! much of the estimate is the CPU engine's own non-reciprocity.
//!
//!     cargo run --release --example error_estimate -- SCENE [N] [--divide A] [--near-field R]
//!
//! docs/accuracy-engines.md quotes its output.

use rrv::formfactor::cpu::CpuParams;
use rrv::pipeline::error_estimate::{
    estimate_from_rows, reciprocal_reference_rows, reference_rows, sample_patches,
};
use rrv::pipeline::{compute, EngineChoice, Options, Silent};
use rrv::scene::Rgb;
use std::path::PathBuf;
use std::time::Instant;

fn luminance(b: Rgb) -> f64 {
    (b[0] + b[1] + b[2]) / 3.0
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: error_estimate SCENE [N] [--divide A] [--near-field R]";
    let Some(scene) = args.first().map(PathBuf::from) else {
        return Err(usage.into());
    };
    let mut count = 500usize;
    let mut options = Options::default();
    let mut rest = args[1..].iter();
    while let Some(arg) = rest.next() {
        match arg.as_str() {
            "--divide" => options.divide = Some(rest.next().ok_or(usage)?.parse()?),
            "--near-field" => options.engine.near_field = rest.next().ok_or(usage)?.parse()?,
            n => count = n.parse()?,
        }
    }
    let start = Instant::now();
    let mut answer = compute(&scene, &options, &mut Silent)?;
    let answer_time = start.elapsed().as_secs_f64();
    let mut reference_options = options.clone();
    reference_options.engine.choice = EngineChoice::Cpu;
    let start = Instant::now();
    let mut reference = compute(&scene, &reference_options, &mut Silent)?;
    let reference_time = start.elapsed().as_secs_f64();
    let mesh = answer.prepared.mesh.clone();
    println!(
        "{}: {} patches; answer {answer_time:.1} s ({}), CPU reference {reference_time:.1} s",
        scene.display(),
        mesh.patch_count(),
        match &answer.form_factors.origin {
            rrv::pipeline::Origin::Computed { engine, .. } => engine.clone(),
            rrv::pipeline::Origin::Loaded(path) => path.display().to_string(),
        }
    );

    // The whole difference, over every drawn patch with light.
    let b = &answer.solution.radiosity;
    let b_ref = &reference.solution.radiosity;
    let (mut w, mut s2) = (0.0, 0.0);
    let mut true_error = vec![None; mesh.patch_count()];
    for i in 0..mesh.patch_count() {
        let (x, y) = (luminance(b[i]), luminance(b_ref[i]));
        let id = rrv::mesh::PatchId(i as u32);
        if y <= 0.0 || x <= 0.0 || mesh.is_hidden(id) {
            continue;
        }
        let d = x / y - 1.0;
        true_error[i] = Some(d);
        let a = mesh.exposed_area(id);
        w += a;
        s2 += a * d * d;
    }
    println!(
        "whole difference against the CPU reference's answer: {:.2}% rms per patch",
        100.0 * (s2 / w).sqrt()
    );

    let patches = sample_patches(
        &mesh,
        &answer.form_factors.needed,
        &answer.prepared.system,
        b,
        count,
    );
    let start = Instant::now();
    let raw = reference_rows(&mesh, &patches, CpuParams::default())?;
    let rows_time = start.elapsed().as_secs_f64();
    let system = &answer.prepared.system;
    let against_raw =
        estimate_from_rows(&mesh, system, answer.form_factors.rows(), b, &patches, &raw)?;
    // The reference run's rows as it solved them, for the same patches.
    let solved: Vec<rrv::formfactor::FormFactorRow> = patches
        .iter()
        .map(|p| {
            let row = reference.form_factors.rows().row(p.index())?;
            let factors = row
                .factors
                .iter()
                .map(|&f| (f64::from(f) * row.scale) as f32)
                .collect();
            Ok(rrv::formfactor::FormFactorRow::new(
                row.senders.to_vec(),
                factors,
            )?)
        })
        .collect::<Result<_, Box<dyn std::error::Error>>>()?;
    let against_solved = estimate_from_rows(
        &mesh,
        system,
        answer.form_factors.rows(),
        b,
        &patches,
        &solved,
    )?;
    let start = Instant::now();
    let averaged = reciprocal_reference_rows(
        &mesh,
        system,
        &answer.form_factors.needed,
        &patches,
        CpuParams::default(),
    )?;
    let averaged_time = start.elapsed().as_secs_f64();
    let against_averaged = estimate_from_rows(
        &mesh,
        system,
        answer.form_factors.rows(),
        b,
        &patches,
        &averaged,
    )?;
    let (mut ws, mut sampled_s2) = (0.0, 0.0);
    for p in &patches {
        if let Some(d) = true_error[p.index()] {
            let a = mesh.exposed_area(*p);
            ws += a;
            sampled_s2 += a * d * d;
        }
    }
    println!(
        "the same difference over the {} sampled patches: {:.2}% rms",
        patches.len(),
        100.0 * (sampled_s2 / ws).sqrt()
    );
    println!(
        "estimate against CPU rows as computed ({rows_time:.1} s): {}",
        against_raw.describe()
    );
    println!(
        "estimate against the reference run's reciprocal rows: {}",
        against_solved.describe()
    );
    println!(
        "estimate against CPU rows made reciprocal with their columns, what `rrv compute \
         --estimate-error` does ({averaged_time:.1} s): {}",
        against_averaged.describe()
    );
    if let Some((patch, _)) = against_raw.worst {
        println!(
            "  its worst patch {} ({}): whole difference {:+.1}%",
            patch.0,
            mesh.entity_names()[mesh.patches()[patch.index()].entity.0 as usize],
            100.0 * true_error[patch.index()].unwrap_or(f64::NAN)
        );
    }
    Ok(())
}
