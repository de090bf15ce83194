//! The patch cache: budget accounting (a property test), largest-first
//! eviction, recomputation, assembly into CSR without further engine calls,
//! thresholds and lost mass, skipped rows, and Matrix Market files.

use proptest::prelude::*;
use rrv::formfactor::FormFactorRow;
use rrv::matrix::synthetic::{random_reciprocal, MatrixEngine, RandomSystemShape, SplitMix64};
use rrv::matrix::{
    load_matrix_market, save_matrix_market, CacheConfig, CompactCsr, IntoCsrError, MatrixError,
    PatchCache, RowEncoding, RowSource,
};
use rrv::scene::Rgb;
use rrv::solve::{GaussSeidel, RadiositySystem, SolveParams, Solver};
use std::sync::Arc;

fn system_and_matrix(n: usize, seed: u64) -> (RadiositySystem, CompactCsr) {
    let (areas, f) = random_reciprocal(RandomSystemShape {
        patches: n,
        nonzeros_per_row: 40,
        row_sum_range: (0.5, 0.95),
        local_fraction: 0.6,
        seed,
    });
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

fn cache_over(
    areas: &[f64],
    f: &CompactCsr,
    config: CacheConfig,
) -> (PatchCache, rrv::matrix::synthetic::EngineCounters) {
    let engine = MatrixEngine::new(areas, Arc::new(f.clone())).unwrap();
    let counters = engine.counters();
    (
        PatchCache::new(Box::new(engine), vec![true; areas.len()], config).unwrap(),
        counters,
    )
}

fn total_bytes(f: &CompactCsr) -> usize {
    f.nnz() * 8
}

#[test]
fn tiny_budget_recomputes_and_matches_unlimited() {
    let (system, f) = system_and_matrix(300, 3);
    let budget = total_bytes(&f) / 10;
    let solvers = rrv::solve::every_solver();
    let p = SolveParams::default()
        .with_tolerance(1e-9)
        .with_max_iterations(5000);
    for solver in solvers {
        let unlimited = solver.solve_silent(&system, &mut f.clone(), &p).unwrap();
        let (mut cache, counters) = cache_over(
            &system.area,
            &f,
            // Exact rows: the answer must not move at all.
            CacheConfig::default()
                .with_budget_bytes(budget)
                .with_encoding(RowEncoding::Exact),
        );
        let small = solver.solve_silent(&system, &mut cache, &p).unwrap();
        let stats = cache.stats();
        let scale = unlimited
            .radiosity
            .iter()
            .flat_map(|b| b.0)
            .fold(0.0f64, f64::max);
        let diff = small
            .radiosity
            .iter()
            .zip(&unlimited.radiosity)
            .flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]).abs()))
            .fold(0.0f64, f64::max)
            / scale;
        assert!(diff < 1e-6, "{}: {diff:e}", solver.name());
        assert!(stats.peak_resident_bytes <= budget, "{}", solver.name());
        assert!(stats.resident_bytes <= budget);
        assert_eq!(stats.misses, counters.rows(), "{}", solver.name());
        if solver.name() != "direct" && solver.name() != "cg" {
            // Sweeping methods read every row every iteration.
            assert!(
                stats.recomputed_rows > stats.distinct_rows as u64,
                "{}: {} recomputed of {}",
                solver.name(),
                stats.recomputed_rows,
                stats.distinct_rows
            );
        }
        println!(
            "{:>13}: budget {budget} B, {} hits, {} misses ({} recomputed), {} evictions, peak {} B, {} engine calls",
            solver.name(),
            stats.hits,
            stats.misses,
            stats.recomputed_rows,
            stats.evictions,
            stats.peak_resident_bytes,
            stats.engine_calls
        );
    }
}

/// A matrix whose row i has `sizes[i]` factors.
fn matrix_with_row_sizes(sizes: &[usize]) -> CompactCsr {
    let n = sizes.len();
    let rows: Vec<FormFactorRow> = sizes
        .iter()
        .enumerate()
        .map(|(i, &k)| {
            FormFactorRow::new(
                (0..k.min(n) as u32).collect(),
                (0..k.min(n))
                    .map(|j| 0.5 / (k as f32) + (i + j) as f32 * 1e-6)
                    .collect(),
            )
            .unwrap()
        })
        .collect();
    CompactCsr::from_rows(&rows).unwrap()
}

#[test]
fn largest_rows_are_evicted_first() {
    // Rows of 1..=20 factors; budget for the 10 smallest, encoded (they
    // leave the f32 arena as soon as they do not fit as f32).
    let sizes: Vec<usize> = (1..=20).collect();
    let f = matrix_with_row_sizes(&sizes);
    let areas = vec![1.0; 20];
    let budget: usize = (0..10)
        .map(|i| {
            let r = f.row_view(i);
            rrv::matrix::encoding::encoded_len(r.senders, r.factors, RowEncoding::Compact)
        })
        .sum();
    let (mut cache, counters) =
        cache_over(&areas, &f, CacheConfig::default().with_budget_bytes(budget));
    // Ask from the largest down: every new row is smaller than the
    // residents, so they are evicted, largest first.
    for i in (0..20).rev() {
        cache.row(i).unwrap();
        assert!(cache.stats().resident_bytes <= budget);
    }
    for i in 0..20 {
        assert_eq!(cache.is_resident(i), i < 10, "row {i}");
    }
    // Asking small to large never evicts a small row for a large one.
    let (mut cache, _) = cache_over(&areas, &f, CacheConfig::default().with_budget_bytes(budget));
    for i in 0..20 {
        let row = cache.row(i).unwrap();
        assert_eq!(row.senders.len(), i + 1, "the served row is row {i}");
    }
    for i in 0..20 {
        assert_eq!(cache.is_resident(i), i < 10, "row {i}");
    }
    let before = counters.rows();
    // A hit does not call the engine; an evicted row is recomputed.
    cache.row(3).unwrap();
    cache.row(15).unwrap();
    let stats = cache.stats();
    assert_eq!(stats.hits, 1);
    assert_eq!(stats.recomputed_rows, 1);
    assert!(before > 0);
}

#[test]
fn everything_fits_assembles_once_and_never_calls_the_engine_again() {
    let (system, f) = system_and_matrix(200, 5);
    let (cache, counters) = cache_over(&system.area, &f, CacheConfig::default());
    let (mut csr, stats) = cache.into_csr().unwrap();
    assert_eq!(csr, f);
    assert_eq!(stats.misses, 200);
    assert_eq!(stats.recomputed_rows, 0);
    assert!(
        stats.engine_calls < 200,
        "misses were batched: {}",
        stats.engine_calls
    );
    let rows_before = counters.rows();
    let calls_before = counters.calls();
    let sol = GaussSeidel
        .solve_silent(&system, &mut csr, &SolveParams::default())
        .unwrap();
    assert!(sol.info.converged);
    assert_eq!(counters.rows(), rows_before);
    assert_eq!(counters.calls(), calls_before);
}

#[test]
fn too_small_a_budget_hands_the_cache_back() {
    let (system, f) = system_and_matrix(100, 6);
    let (cache, _) = cache_over(
        &system.area,
        &f,
        CacheConfig::default().with_budget_bytes(total_bytes(&f) / 2),
    );
    match cache.into_csr() {
        Err(e @ IntoCsrError::DoesNotFit(_)) => {
            // An error like any other: said, and with no cause beneath it.
            assert!(e.to_string().contains("do not all fit"), "{e}");
            assert!(std::error::Error::source(&e).is_none());
            let IntoCsrError::DoesNotFit(mut cache) = e else {
                unreachable!()
            };
            assert!(cache.stats().resident_bytes <= total_bytes(&f) / 2);
            let row = cache.row(99).unwrap();
            assert_eq!(row.senders, f.row_view(99).senders);
        }
        other => panic!("expected DoesNotFit, got {other:?}"),
    }
}

#[test]
fn threshold_drops_small_factors_and_reports_lost_mass() {
    let rows = vec![
        FormFactorRow::new(vec![1, 2, 3], vec![0.5, 0.001, 0.002]).unwrap(),
        FormFactorRow::new(vec![0, 2], vec![0.004, 0.3]).unwrap(),
        FormFactorRow::new(vec![0], vec![0.9]).unwrap(),
        FormFactorRow::default(),
    ];
    let f = CompactCsr::from_rows(&rows).unwrap();
    let areas = [1.0, 3.0, 2.0, 1.0];
    let (cache, _) = cache_over(&areas, &f, CacheConfig::default().with_threshold(0.01));
    let (csr, stats) = cache.into_csr().unwrap();
    assert_eq!(csr.row_view(0).senders, &[1]);
    assert_eq!(csr.row_view(1).senders, &[2]);
    assert_eq!(csr.nnz(), 3);
    let lost = stats.lost_mass;
    let l0 = 0.001f32 as f64 + 0.002f32 as f64;
    let l1 = 0.004f32 as f64;
    assert!((lost.max_row - l0.max(l1)).abs() < 1e-12);
    assert!((lost.total - (l0 + l1)).abs() < 1e-12);
    assert!((lost.area_weighted - (1.0 * l0 + 3.0 * l1) / 7.0).abs() < 1e-12);
}

#[test]
fn rows_not_needed_are_skipped_and_empty() {
    let (system, f) = system_and_matrix(50, 7);
    let engine = MatrixEngine::new(&system.area, Arc::new(f.clone())).unwrap();
    let counters = engine.counters();
    let needed: Vec<bool> = (0..50).map(|i| i % 5 != 0).collect();
    let cache = PatchCache::new(Box::new(engine), needed, CacheConfig::default()).unwrap();
    assert_eq!(cache.stats().skipped_rows, 10);
    let (csr, stats) = cache.into_csr().unwrap();
    assert_eq!(counters.rows(), 40);
    assert_eq!(stats.skipped_rows, 10);
    for i in 0..50 {
        if i % 5 == 0 {
            assert!(csr.row_view(i).senders.is_empty());
        } else {
            assert_eq!(csr.row_view(i).senders, f.row_view(i).senders);
        }
    }
}

#[test]
fn closed_rows_get_exact_sums_in_the_cache() {
    let areas: Vec<f64> = (0..30).map(|i| 0.5 + i as f64 * 0.05).collect();
    let f = rrv::matrix::synthetic::sphere_matrix(&areas);
    let (mut cache, _) = cache_over(
        &areas,
        &f,
        CacheConfig::default().with_close_rows(Some(1e-5)),
    );
    for i in 0..30 {
        let s = cache.row(i).unwrap().sum();
        assert!((s - 1.0).abs() < 1e-14, "row {i}: {s}");
    }
}

#[test]
fn matrix_market_round_trip_and_patch_count_check() {
    let (_, f) = system_and_matrix(120, 8);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ff.mtx");
    save_matrix_market(&path, &f).unwrap();
    let back = load_matrix_market(&path, 120).unwrap();
    assert_eq!(back, f, "f32 factors survive the text round trip exactly");
    let err = load_matrix_market(&path, 121).unwrap_err();
    assert!(matches!(
        err,
        MatrixError::PatchCountMismatch {
            expected: 121,
            rows: 120,
            ..
        }
    ));
    let msg = err.to_string();
    assert!(msg.contains("ff.mtx") && msg.contains("121"), "{msg}");
    let missing = dir.path().join("missing.mtx");
    let err = load_matrix_market(&missing, 120).unwrap_err();
    assert!(err.to_string().contains("missing.mtx"), "{err}");
    std::fs::write(dir.path().join("bad.mtx"), "not a matrix\n").unwrap();
    let err = load_matrix_market(&dir.path().join("bad.mtx"), 120).unwrap_err();
    assert!(err.to_string().contains("bad.mtx"), "{err}");
}

#[test]
fn matrix_market_files_interchange_with_nalgebra_sparse() {
    let (_, f) = system_and_matrix(90, 7);
    let dir = tempfile::tempdir().unwrap();
    // Written by nalgebra-sparse, read by rrv.
    let theirs = dir.path().join("theirs.mtx");
    nalgebra_sparse::io::save_to_matrix_market_file(&f.to_nalgebra(), &theirs).unwrap();
    assert_eq!(load_matrix_market(&theirs, 90).unwrap(), f);
    // Written by rrv, read by nalgebra-sparse.
    let ours = dir.path().join("ours.mtx");
    save_matrix_market(&ours, &f).unwrap();
    let coo: nalgebra_sparse::CooMatrix<f32> =
        nalgebra_sparse::io::load_coo_from_matrix_market_file(&ours).unwrap();
    let back = CompactCsr::from_nalgebra(&nalgebra_sparse::CsrMatrix::from(&coo)).unwrap();
    assert_eq!(back, f);
}

#[test]
fn compact_csr_checks_its_invariants() {
    let bad = [
        (
            vec![0, 2, 3],
            vec![1u32, 0, 1],
            vec![0.1f32, 0.2, 0.3],
            "strictly increasing",
        ),
        (vec![0, 1, 2], vec![0, 2], vec![0.1, 0.2], "outside"),
        (vec![0, 1, 2], vec![0, 1], vec![0.1, -0.2], ">= 0"),
        (vec![0, 1, 2], vec![0, 1], vec![0.1, f32::NAN], "finite"),
        (vec![0, 2, 1], vec![0, 1], vec![0.1, 0.2], "offsets"),
        (vec![0, 1], vec![0], vec![0.1], "row offsets"),
    ];
    for (offsets, cols, vals, what) in bad {
        let err = CompactCsr::try_from_parts(2, offsets, cols, vals).unwrap_err();
        assert!(
            err.to_string().contains(what),
            "{err} should mention {what}"
        );
    }
}

#[derive(Clone, Debug)]
enum Op {
    Row(usize),
    Prefetch(Vec<usize>),
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn accounted_bytes_never_exceed_the_budget(
        sizes in prop::collection::vec(0usize..40, 1..40),
        budget in 0usize..1200,
        ops in prop::collection::vec(
            prop_oneof![
                (0usize..40).prop_map(Op::Row),
                prop::collection::vec(0usize..40, 0..8).prop_map(Op::Prefetch),
            ],
            1..80,
        ),
        batch in 1usize..8,
    ) {
        let n = sizes.len();
        let f = matrix_with_row_sizes(&sizes);
        let areas = vec![1.0; n];
        let (mut cache, counters) = cache_over(&areas, &f, CacheConfig::default().with_budget_bytes(budget).with_batch_size(batch).with_encoding(RowEncoding::Exact));
        for op in ops {
            match op {
                Op::Row(i) => {
                    let i = i % n;
                    let row = cache.row(i).unwrap();
                    prop_assert_eq!(row.senders, f.row_view(i).senders);
                    prop_assert_eq!(row.factors, f.row_view(i).factors);
                }
                Op::Prefetch(list) => {
                    let list: Vec<u32> = list.iter().map(|&i| (i % n) as u32).collect();
                    cache.prefetch(&list).unwrap();
                }
            }
            let stats = cache.stats();
            prop_assert!(stats.resident_bytes <= budget);
            prop_assert!(stats.peak_resident_bytes <= budget);
            prop_assert_eq!(stats.misses, counters.rows());
            let resident: usize = (0..n).map(|i| cache.resident_bytes_of(i)).sum();
            prop_assert_eq!(resident, stats.resident_bytes);
        }
    }
}
