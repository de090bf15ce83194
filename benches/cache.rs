//! The patch cache under pressure, on generated rows (no GPU): fill and
//! three row-by-row passes (three Gauss-Seidel-like sweeps) over 40k rows
//! of up to 600 factors, with the whole matrix in memory, a quarter of it
//! (compact and exact encodings: dropped rows recomputed by the engine),
//! and a quarter with the disk tier. The engine is cheap here, so the
//! numbers are the cache's own cost per row; a real hemicube costs about a
//! millisecond. Also prints bytes moved, rows recomputed and disk traffic
//! of one run of each.
//!
//! A second group times the solve past the budget: Gauss-Seidel sweeps
//! over a filled cache (rows compact in memory and on disk, nothing
//! recomputed) against the same sweeps over the assembled `f32` CSR, in
//! factors swept per second.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rrv::matrix::synthetic::GeneratedEngine;
use rrv::matrix::{CacheConfig, CacheStats, PatchCache, RowEncoding, RowSource};
use rrv::scene::Rgb;
use rrv::solve::{GaussSeidel, RadiositySystem, SolveParams, Solver};
use std::ops::ControlFlow;
use std::time::Duration;

const PATCHES: usize = 40_000;
const MAX_FACTORS: usize = 600;

fn run(fraction: f64, encoding: RowEncoding, spill: bool) -> CacheStats {
    let engine = GeneratedEngine::new(PATCHES, MAX_FACTORS);
    let matrix_bytes: usize = (0..PATCHES).map(|i| engine.row(i).byte_size()).sum();
    let mut cache = PatchCache::new(
        Box::new(engine),
        vec![true; PATCHES],
        CacheConfig::default()
            .with_budget_bytes((matrix_bytes as f64 * fraction) as usize)
            .with_encoding(encoding),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    if spill {
        cache.enable_spill(dir.path(), 1 << 40).unwrap();
    }
    cache.fill().unwrap();
    let x = vec![Rgb::new(1.0, 0.5, 0.25); PATCHES];
    let mut acc = 0.0;
    for _ in 0..3 {
        for i in 0..PATCHES {
            acc += cache.row(i).unwrap().gather(&x)[0];
        }
    }
    std::hint::black_box(acc);
    cache.stats()
}

const CASES: [(&str, f64, RowEncoding, bool); 4] = [
    ("in memory", 2.0, RowEncoding::Compact, false),
    ("quarter compact", 0.25, RowEncoding::Compact, false),
    ("quarter exact", 0.25, RowEncoding::Exact, false),
    ("quarter compact + disk", 0.25, RowEncoding::Compact, true),
];

fn bench(c: &mut Criterion) {
    for (name, fraction, encoding, spill) in CASES {
        let s = run(fraction, encoding, spill);
        println!(
            "{name:>24}: {} rows computed ({} recomputed), {:.2} bytes moved per byte computed, \
             peak {:.1} MB in memory, {:.1} MB on disk, {} disk reads",
            s.misses,
            s.recomputed_rows,
            s.bytes_moved as f64 / s.bytes_computed as f64,
            s.peak_resident_bytes as f64 / 1e6,
            s.disk_bytes as f64 / 1e6,
            s.disk_reads
        );
    }
    let mut group = c.benchmark_group("cache under pressure (40k rows, fill + 3 passes)");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(8))
        .throughput(Throughput::Elements(4 * PATCHES as u64));
    for (name, fraction, encoding, spill) in CASES {
        group.bench_function(name, |b| b.iter(|| run(fraction, encoding, spill)));
    }
    group.finish();
}

/// Patches of the sweep bench: 60k rows of up to 1200 factors (about
/// 39 M factors, 310 MB as f32).
const SWEEP_PATCHES: usize = 60_000;
const SWEEP_MAX_FACTORS: usize = 1200;
/// Gauss-Seidel sweeps per solve (plus the final residual pass).
const SWEEPS: usize = 2;

/// A filled cache over the generated rows with `budget_bytes` of memory
/// and a disk tier in `dir`, and the bytes the rows take as f32.
fn filled(budget_bytes: usize, dir: &std::path::Path) -> (PatchCache, usize) {
    let engine = GeneratedEngine::new(SWEEP_PATCHES, SWEEP_MAX_FACTORS);
    let mut cache = PatchCache::new(
        Box::new(engine),
        vec![true; SWEEP_PATCHES],
        CacheConfig::default().with_budget_bytes(budget_bytes),
    )
    .unwrap();
    cache.enable_spill(dir, 1 << 40).unwrap();
    cache.fill().unwrap();
    let nnz = cache.stats().distinct_nnz as usize;
    (cache, nnz)
}

fn sweep_system() -> RadiositySystem {
    let emission = (0..SWEEP_PATCHES)
        .map(|i| {
            if i % 97 == 0 {
                Rgb::new(1.0, 0.8, 0.6)
            } else {
                Rgb::BLACK
            }
        })
        .collect();
    let reflectivity = vec![Rgb::new(0.7, 0.6, 0.5); SWEEP_PATCHES];
    RadiositySystem::new(vec![1.0; SWEEP_PATCHES], emission, reflectivity)
}

fn gauss_seidel(system: &RadiositySystem, rows: &mut dyn RowSource) -> f64 {
    let params = SolveParams::default()
        .with_tolerance(1e-300)
        .with_max_iterations(SWEEPS);
    let solution = GaussSeidel
        .solve(system, rows, &params, &mut |_, _| ControlFlow::Continue(()))
        .unwrap();
    solution.radiosity[1][0]
}

fn sweep_bench(c: &mut Criterion) {
    let system = sweep_system();
    let dir = tempfile::tempdir().unwrap();
    let (fits, nnz) = filled(usize::MAX / 2, dir.path());
    let (mut csr, _) = fits.into_csr().unwrap();
    // Compact rows take about 2.3 bytes a factor: a budget of one byte a
    // factor keeps about 40 % of them in memory, the rest on disk.
    let (mut pressed, _) = filled(nnz, dir.path());
    let s = pressed.stats();
    println!(
        "sweep bench: {nnz} factors, {:.1} MB in memory, {:.1} MB on disk ({} rows)",
        s.resident_bytes as f64 / 1e6,
        s.disk_bytes as f64 / 1e6,
        s.spilled_rows
    );
    let mut group = c.benchmark_group("gauss-seidel past the budget (60k rows)");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(10))
        .throughput(Throughput::Elements(((SWEEPS + 1) * nnz) as u64));
    group.bench_function("f32 csr", |b| b.iter(|| gauss_seidel(&system, &mut csr)));
    group.bench_function("compact + disk", |b| {
        b.iter(|| gauss_seidel(&system, &mut pressed))
    });
    group.finish();
    assert_eq!(pressed.stats().recomputed_rows, 0);
}

criterion_group!(benches, bench, sweep_bench);
criterion_main!(benches);
