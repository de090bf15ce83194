//! The patch cache past its budget: the work stays linear in the rows at
//! 100k rows and a quarter of the matrix in memory (bytes moved counted,
//! never timed), the disk tier serves every row without recomputing one,
//! the compact encoding's effect on a solution, and every solver running
//! on the tiers.

use rrv::matrix::encoding::encoded_len;
use rrv::matrix::synthetic::{
    random_reciprocal, GeneratedEngine, MatrixEngine, RandomSystemShape, SplitMix64,
};
use rrv::matrix::{CacheConfig, CompactCsr, PatchCache, RowEncoding, RowSource};
use rrv::scene::Rgb;
use rrv::solve::{RadiositySystem, SolveParams};
use std::sync::Arc;

/// Three passes over every row, as three sweeps; returns (bytes moved,
/// bytes computed, rows served wrong).
fn three_passes(
    n: usize,
    encoding: RowEncoding,
    spill: Option<&std::path::Path>,
) -> (u64, u64, usize) {
    let engine = GeneratedEngine::new(n, 64);
    let reference = GeneratedEngine::new(n, 64);
    let matrix_bytes: usize = (0..n).map(|i| engine.row(i).byte_size()).sum();
    let mut cache = PatchCache::new(
        Box::new(engine),
        vec![true; n],
        CacheConfig::default()
            .with_budget_bytes(matrix_bytes / 4)
            .with_encoding(encoding),
    )
    .unwrap();
    if let Some(dir) = spill {
        cache.enable_spill(dir, 1 << 40).unwrap();
    }
    assert!(!cache.fill().unwrap());
    let mut wrong = 0;
    for _ in 0..3 {
        for i in 0..n {
            let expected = reference.row(i);
            let row = cache.row(i).unwrap();
            let same = row.senders == expected.senders()
                && row
                    .factors
                    .iter()
                    .zip(expected.factors())
                    .all(|(a, b)| (a - b).abs() <= b * 1e-3);
            wrong += usize::from(!same);
        }
    }
    let s = cache.stats();
    assert!(s.peak_resident_bytes <= matrix_bytes / 4, "{s:?}");
    assert!(s.encoded, "the rows left the f32 arena");
    (s.bytes_moved, s.bytes_computed, wrong)
}

#[test]
fn the_work_is_linear_in_the_rows_at_100k_rows_and_a_quarter_budget() {
    for encoding in [RowEncoding::Compact, RowEncoding::Exact] {
        let (moved, computed, wrong) = three_passes(100_000, encoding, None);
        assert_eq!(wrong, 0);
        // Every computed row is appended or encoded once, maybe evicted
        // once: a small constant times the bytes the engine produced,
        // where squeezing the arena moved it again and again.
        let ratio = moved as f64 / computed as f64;
        assert!(
            ratio <= 2.0,
            "{encoding:?}: moved {moved} for {computed} computed"
        );
        // The same ratio at a tenth of the rows: no term grows faster.
        let (moved_small, computed_small, _) = three_passes(10_000, encoding, None);
        let ratio_small = moved_small as f64 / computed_small as f64;
        assert!(
            ratio <= 1.25 * ratio_small && ratio_small <= 1.25 * ratio,
            "{encoding:?}: {ratio} at 100k rows, {ratio_small} at 10k"
        );
        println!("{encoding:?}: {ratio:.3} bytes moved per byte computed at 100k rows, {ratio_small:.3} at 10k");
    }
    let dir = tempfile::tempdir().unwrap();
    let (moved, computed, wrong) = three_passes(100_000, RowEncoding::Compact, Some(dir.path()));
    assert_eq!(wrong, 0);
    assert!(
        moved as f64 <= 2.0 * computed as f64,
        "{moved} for {computed}"
    );
}

#[test]
fn with_a_disk_tier_every_row_is_computed_once() {
    let n = 20_000;
    let dir = tempfile::tempdir().unwrap();
    let engine = GeneratedEngine::new(n, 64);
    let reference = GeneratedEngine::new(n, 64);
    let matrix_bytes: usize = (0..n).map(|i| engine.row(i).byte_size()).sum();
    let mut cache = PatchCache::new(
        Box::new(engine),
        vec![true; n],
        CacheConfig::default().with_budget_bytes(matrix_bytes / 10),
    )
    .unwrap();
    cache.enable_spill(dir.path(), 1 << 40).unwrap();
    cache.fill().unwrap();
    for _ in 0..4 {
        for i in (0..n).step_by(3) {
            assert_eq!(cache.row(i).unwrap().senders, reference.row(i).senders());
        }
    }
    let s = cache.stats();
    assert_eq!(s.misses, n as u64, "{s:?}");
    assert_eq!(s.recomputed_rows, 0);
    assert!(s.disk_reads > 0 && s.disk_bytes > 0);
    assert_eq!(s.passes, 4);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

fn system_and_matrix(n: usize, seed: u64, closed: bool) -> (RadiositySystem, CompactCsr) {
    let (areas, mut f) = random_reciprocal(RandomSystemShape {
        patches: n,
        nonzeros_per_row: 60,
        row_sum_range: if closed { (1.0, 1.0) } else { (0.5, 0.95) },
        local_fraction: 0.6,
        seed,
    });
    if closed {
        f.close_rows(1e-3);
    }
    let mut rng = SplitMix64(seed + 1);
    let reflectivity = (0..n)
        .map(|_| Rgb([0, 1, 2].map(|_| rng.uniform(0.3, 0.9))))
        .collect();
    let emission = (0..n)
        .map(|i| {
            if i % 11 == 0 {
                Rgb::new(5.0, 3.0, 1.0)
            } else {
                Rgb::BLACK
            }
        })
        .collect();
    (RadiositySystem::new(areas, emission, reflectivity), f)
}

fn max_relative_difference(a: &[Rgb], b: &[Rgb]) -> f64 {
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| (0..3).map(move |c| (x[c] - y[c]).abs() / y[c].abs().max(1e-300)))
        .fold(0.0, f64::max)
}

#[test]
fn every_solver_runs_on_compact_rows_in_memory_and_on_disk() {
    let (system, f) = system_and_matrix(400, 7, false);
    let p = SolveParams::default()
        .with_tolerance(1e-10)
        .with_max_iterations(5000);
    let compact_bytes: usize = (0..400)
        .map(|i| {
            let r = f.row_view(i);
            encoded_len(r.senders, r.factors, RowEncoding::Compact)
        })
        .sum();
    for solver in rrv::solve::every_solver() {
        let exact = solver.solve_silent(&system, &mut f.clone(), &p).unwrap();
        for spill in [false, true] {
            let dir = tempfile::tempdir().unwrap();
            let engine = MatrixEngine::new(&system.area, Arc::new(f.clone())).unwrap();
            let counters = engine.counters();
            let mut cache = PatchCache::new(
                Box::new(engine),
                vec![true; 400],
                CacheConfig::default().with_budget_bytes(compact_bytes / 3),
            )
            .unwrap();
            if spill {
                cache.enable_spill(dir.path(), 1 << 30).unwrap();
            }
            let compact = solver.solve_silent(&system, &mut cache, &p).unwrap();
            let diff = max_relative_difference(&compact.radiosity, &exact.radiosity);
            // 11 significant bits a factor: a few 1e-4 at most per patch.
            assert!(diff < 2e-3, "{} spill {spill}: {diff:e}", solver.name());
            if solver.name() == "direct" {
                // One pass over the rows, some read while still f32 in the
                // arena, its residual measured after they were quantized:
                // it sees the quantization (at most 2^-11 a factor).
                assert!(compact.info.final_residual < 1e-3, "{:?}", compact.info);
            } else {
                assert!(compact.info.converged, "{}", solver.name());
            }
            let s = cache.stats();
            if spill {
                assert_eq!(counters.rows(), 400, "{}: {s:?}", solver.name());
            }
            println!(
                "{:>13} spill {spill}: max relative radiosity change {diff:.2e}, {} rows computed, {} read from disk",
                solver.name(),
                counters.rows(),
                s.disk_reads
            );
        }
    }
}

#[test]
fn closed_rows_stay_closed_in_the_compact_encoding() {
    let (system, f) = system_and_matrix(300, 9, true);
    let engine = MatrixEngine::new(&system.area, Arc::new(f.clone())).unwrap();
    let mut cache = PatchCache::new(
        Box::new(engine),
        vec![true; 300],
        CacheConfig::default()
            .with_budget_bytes(f.nnz() * 2)
            .with_close_rows(Some(1e-3)),
    )
    .unwrap();
    assert!(!cache.fill().unwrap());
    assert!(cache.stats().encoded);
    for i in 0..300 {
        let s = cache.row(i).unwrap().sum();
        assert!((s - 1.0).abs() < 1e-12, "row {i}: {s}");
    }
}

/// A row source that serves a cache row by row, as the solvers read it
/// before rows were read in blocks: `read_block` is the trait's default
/// (prefetch, then one `row` at a time).
struct RowByRow<'a>(&'a mut PatchCache);

impl RowSource for RowByRow<'_> {
    fn patch_count(&self) -> usize {
        self.0.patch_count()
    }

    fn row(&mut self, i: usize) -> Result<rrv::matrix::RowView<'_>, rrv::matrix::MatrixError> {
        self.0.row(i)
    }

    fn prefetch(&mut self, rows: &[u32]) -> Result<(), rrv::matrix::MatrixError> {
        self.0.prefetch(rows)
    }
}

#[test]
fn blocks_decoded_side_by_side_solve_bit_for_bit_as_row_by_row() {
    let (system, f) = system_and_matrix(3000, 11, false);
    let p = SolveParams::default()
        .with_tolerance(1e-12)
        .with_max_iterations(40);
    let solvers: Vec<(&str, Box<dyn rrv::solve::Solver>)> = vec![
        ("gauss-seidel", Box::new(rrv::solve::GaussSeidel)),
        ("sor", Box::new(rrv::solve::Sor::default())),
        ("jacobi", Box::new(rrv::solve::Jacobi::default())),
        ("cg", Box::new(rrv::solve::ConjugateGradient)),
    ];
    let dir = tempfile::tempdir().unwrap();
    // Compact rows in memory and on disk; exact rows on disk; compact rows
    // without a disk tier (some recomputed, some served from the staging
    // area of their batch).
    let tiers = [
        (RowEncoding::Compact, f.nnz(), true),
        (RowEncoding::Exact, f.nnz() * 2, true),
        (RowEncoding::Compact, f.nnz(), false),
    ];
    for (encoding, budget, spill) in tiers {
        let make = || {
            let engine = MatrixEngine::new(&system.area, Arc::new(f.clone())).unwrap();
            let counters = engine.counters();
            let mut cache = PatchCache::new(
                Box::new(engine),
                vec![true; system.patch_count()],
                CacheConfig::default()
                    .with_budget_bytes(budget)
                    .with_encoding(encoding),
            )
            .unwrap();
            if spill {
                cache.enable_spill(dir.path(), 1 << 30).unwrap();
            }
            assert!(!cache.fill().unwrap());
            (cache, counters)
        };
        for (name, solver) in &solvers {
            let (mut plain, plain_rows) = make();
            let (mut fast, fast_rows) = make();
            let a = solver
                .solve_silent(&system, &mut RowByRow(&mut plain), &p)
                .unwrap();
            let b = solver.solve_silent(&system, &mut fast, &p).unwrap();
            let case = format!("{name}, {encoding:?}, spill {spill}");
            if *name == "cg" {
                // CG's dot products are rayon reductions, whose splitting
                // varies from run to run: equal to rounding.
                let d = max_relative_difference(&b.radiosity, &a.radiosity);
                assert!(d <= 1e-12, "{case}: {d:e}");
            } else {
                assert_eq!(a.radiosity, b.radiosity, "{case}");
                assert_eq!(a.info.iterations, b.info.iterations, "{case}");
                assert_eq!(
                    a.info.final_residual.to_bits(),
                    b.info.final_residual.to_bits(),
                    "{case}"
                );
            }
            let (s, t) = (plain.stats(), fast.stats());
            if spill {
                assert!(s.disk_reads > 0, "{case}: {s:?}");
                assert_eq!(t.recomputed_rows, 0, "{case}: {t:?}");
            } else {
                assert!(s.recomputed_rows > 0, "{case}: {s:?}");
            }
            assert_eq!(s.requests, t.requests, "{case}");
            // Without a disk tier the blocks recompute no more rows than
            // the row-by-row reads (fewer: a batch's rows are served from
            // its staging area together).
            assert!(fast_rows.rows() <= plain_rows.rows(), "{case}");
            if spill {
                assert_eq!(plain_rows.rows(), fast_rows.rows(), "{case}");
            }
        }
    }
}
