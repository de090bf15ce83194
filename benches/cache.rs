//! The patch cache under pressure, on generated rows (no GPU): fill and
//! three row-by-row passes (three Gauss-Seidel-like sweeps) over 40k rows
//! of up to 600 factors, with the whole matrix in memory, a quarter of it
//! (compact and exact encodings: dropped rows recomputed by the engine),
//! and a quarter with the disk tier. The engine is cheap here, so the
//! numbers are the cache's own cost per row; a real hemicube costs about a
//! millisecond. Also prints bytes moved, rows recomputed and disk traffic
//! of one run of each.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rrv::matrix::synthetic::GeneratedEngine;
use rrv::matrix::{CacheConfig, CacheStats, PatchCache, RowEncoding, RowSource};
use rrv::scene::Rgb;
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

criterion_group!(benches, bench);
criterion_main!(benches);
