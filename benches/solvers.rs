//! Solver speed on synthetic 10k- and 50k-patch systems with realistic
//! sparsity (300 non-zeros per row, reciprocal, row sums 0.9 to 1,
//! reflectivity 0.4 to 0.9, 2% emitters): time to reach 1e-3 and 1e-6 per
//! method (criterion), and a printed table of iterations and time per
//! iteration from one solve's history. `direct` refuses these sizes (its
//! limit is 4000 patches) and is left out.

use criterion::{criterion_group, criterion_main, Criterion};
use rrv::matrix::synthetic::{random_reciprocal, RandomSystemShape, SplitMix64};
use rrv::matrix::CompactCsr;
use rrv::scene::Rgb;
use rrv::solve::{RadiositySystem, SolveParams, Solver};
use std::time::Duration;

fn system(n: usize) -> (RadiositySystem, CompactCsr) {
    let (areas, f) = random_reciprocal(RandomSystemShape {
        patches: n,
        nonzeros_per_row: 300,
        row_sum_range: (0.9, 1.0),
        local_fraction: 0.7,
        seed: n as u64,
    });
    let mut rng = SplitMix64(99);
    let reflectivity = (0..n)
        .map(|_| Rgb([0, 1, 2].map(|_| rng.uniform(0.4, 0.9))))
        .collect();
    let emission = (0..n)
        .map(|i| {
            if i % 50 == 0 {
                Rgb::new(10.0, 8.0, 6.0)
            } else {
                Rgb::BLACK
            }
        })
        .collect();
    (RadiositySystem::new(areas, emission, reflectivity), f)
}

fn solvers() -> Vec<Box<dyn Solver>> {
    // Every method but the dense reference, which does not scale to 10k.
    rrv::solve::every_solver()
        .into_iter()
        .filter(|s| s.name() != "direct")
        .collect()
}

fn bench(c: &mut Criterion) {
    for n in [10_000usize, 50_000] {
        let (sys, f) = system(n);
        println!(
            "\n{n} patches, {} non-zeros ({:.0} MB compact)",
            f.nnz(),
            f.byte_size() as f64 / 1e6
        );
        for solver in solvers() {
            for tol in [1e-3, 1e-6] {
                let mut m = f.clone();
                let p = SolveParams::default()
                    .with_tolerance(tol)
                    .with_max_iterations(10_000);
                let sol = solver.solve_silent(&sys, &mut m, &p).unwrap();
                let per_iter = sol
                    .info
                    .history
                    .last()
                    .map_or(0.0, |r| r.elapsed.as_secs_f64())
                    / sol.info.iterations.max(1) as f64;
                println!(
                    "  {:>13} to {tol:.0e}: {:4} iterations, {:8.1} ms per iteration, {:8.1} ms total (converged {}, final residual {:.1e})",
                    solver.name(),
                    sol.info.iterations,
                    per_iter * 1e3,
                    sol.info.elapsed.as_secs_f64() * 1e3,
                    sol.info.converged,
                    sol.info.final_residual
                );
            }
        }
        let mut group = c.benchmark_group(format!("solve_{n}"));
        group.sample_size(10);
        group.warm_up_time(Duration::from_millis(100));
        group.measurement_time(Duration::from_secs(if n > 20_000 { 20 } else { 5 }));
        for solver in solvers() {
            for tol in [1e-3, 1e-6] {
                // Solvers only read the matrix; one copy serves every sample.
                let mut m = f.clone();
                group.bench_function(format!("{}_to_{tol:.0e}", solver.name()), |b| {
                    b.iter(|| {
                        let p = SolveParams::default()
                            .with_tolerance(tol)
                            .with_max_iterations(10_000);
                        solver.solve_silent(&sys, &mut m, &p).unwrap()
                    })
                });
            }
        }
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
