//! `rrv compute --estimate-error` on GPU rows: the first-order estimate
//! from sampled CPU rows against the whole difference between the GPU
//! answer and the CPU reference engine's answer, over the same patches,
//! on the Cornell box at divide 5000 (824 patches), for hemicube rows as
//! they are and with the default near field; and the default's answer
//! closer to the reference than the raw rows' (the exact emitters' own
//! rows keep reciprocity from bringing the aliasing back).

use crate::common;
use rrv::formfactor::cpu::CpuParams;
use rrv::mesh::PatchId;
use rrv::pipeline::error_estimate::{estimate_error_observed, sample_patches};
use rrv::pipeline::{compute, EngineChoice, Options, Report, Silent};
use std::sync::Mutex;

const SAMPLE: usize = 200;

fn luminance(b: rrv::scene::Rgb) -> f64 {
    (b[0] + b[1] + b[2]) / 3.0
}

fn run(choice: EngineChoice, near_field: f64) -> Report {
    let mut options = Options::default();
    options.divide = Some(5000.0);
    options.engine.choice = choice;
    options.engine.near_field = near_field;
    let path = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenes/cornell-box.xml"
    ));
    compute(path, &options, &mut Silent).expect("the Cornell box computes")
}

/// Area-weighted rms of B / B_ref - 1 over `patches`.
fn rms(report: &Report, reference: &Report, patches: &[PatchId]) -> f64 {
    let mesh = &report.prepared.mesh;
    let (mut w, mut s2) = (0.0, 0.0);
    for &p in patches {
        let b = luminance(report.solution.radiosity[p.index()]);
        let r = luminance(reference.solution.radiosity[p.index()]);
        if r > 0.0 && b > 0.0 {
            let d = b / r - 1.0;
            w += mesh.exposed_area(p);
            s2 += mesh.exposed_area(p) * d * d;
        }
    }
    (s2 / w).sqrt()
}

#[test]
fn the_estimate_follows_the_difference_to_the_reference_answer() {
    if common::gpu_context("error estimate test").is_none() {
        return;
    }
    let reference = run(EngineChoice::Cpu, 0.0);
    let all: Vec<PatchId> = (0..reference.prepared.mesh.patch_count() as u32)
        .map(PatchId)
        .filter(|&p| !reference.prepared.mesh.is_hidden(p))
        .collect();
    let mut measured = Vec::new();
    for near_field in [0.0, rrv::formfactor::near_field::DEFAULT_REACH] {
        let mut answer = run(EngineChoice::Gpu, near_field);
        let sampled = sample_patches(
            &answer.prepared.mesh,
            &answer.form_factors.needed,
            &answer.prepared.system,
            &answer.solution.radiosity,
            SAMPLE,
        );
        let truth = rms(&answer, &reference, &sampled);
        // Progress: one call per reference row and per column (the rows
        // are averaged), each saying the total.
        let calls = Mutex::new(Vec::new());
        let estimate =
            estimate_error_observed(&mut answer, SAMPLE, CpuParams::default(), &|done, total| {
                calls.lock().unwrap().push((done, total))
            })
            .unwrap();
        assert_eq!(estimate.sampled, sampled.len());
        let mut calls = calls.into_inner().unwrap();
        calls.sort_unstable();
        let total = 2 * sampled.len();
        assert_eq!(
            calls,
            (1..=total).map(|k| (k, total)).collect::<Vec<_>>(),
            "every row and column reported once"
        );
        eprintln!(
            "near field {near_field}: difference {:.3}% over the sample, {:.3}% over all; estimate {}",
            100.0 * truth,
            100.0 * rms(&answer, &reference, &all),
            estimate.describe()
        );
        assert!(
            (0.7 * truth..1.4 * truth).contains(&estimate.rms),
            "near field {near_field}: estimate {} against a difference of {truth}",
            estimate.rms
        );
        measured.push(rms(&answer, &reference, &all));
    }
    // Raw hemicube rows are some percent off at this divide; the default
    // correction removes most of it.
    assert!(measured[0] > 0.02, "{measured:?}");
    assert!(measured[1] < 0.6 * measured[0], "{measured:?}");
}
