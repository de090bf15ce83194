//! Every solver against analytic furnaces, the dense reference, the fixed
//! step formula of the 2007 program, scaling, bad input and singular
//! systems. Matrices are synthetic (rrv::matrix::synthetic), so the tests
//! need no engine.

use nalgebra::{DMatrix, DVector};
use rrv::matrix::synthetic::{
    random_areas, random_reciprocal, sphere_matrix, MatrixEngine, RandomSystemShape, SplitMix64,
};
use rrv::matrix::{needed_rows, CacheConfig, CompactCsr, PatchCache, RowSource};
use rrv::scene::Rgb;
use rrv::solve::{
    ConjugateGradient, Direct, GaussSeidel, Jacobi, Progressive, RadiositySystem, SolveError,
    SolveParams, Solver, Sor,
};
use std::ops::ControlFlow;
use std::sync::Arc;

fn all_solvers() -> Vec<Box<dyn Solver>> {
    rrv::solve::every_solver()
}

fn params(tolerance: f64, max_iterations: usize) -> SolveParams<'static> {
    SolveParams::default()
        .with_tolerance(tolerance)
        .with_max_iterations(max_iterations)
}

fn max_rel_diff(a: &[Rgb], b: &[Rgb]) -> f64 {
    let scale = b
        .iter()
        .flat_map(|x| x.0)
        .fold(0.0f64, |m, v| m.max(v.abs()));
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| (0..3).map(move |c| (x[c] - y[c]).abs()))
        .fold(0.0f64, f64::max)
        / scale
}

/// A closed sphere of `n` random-area patches, rows closed in f64.
fn sphere(n: usize, seed: u64) -> (Vec<f64>, CompactCsr) {
    let areas = random_areas(n, 0.2, 2.0, &mut SplitMix64(seed));
    let mut f = sphere_matrix(&areas);
    let closed = f.close_rows(1e-5);
    assert_eq!(closed, n);
    (areas, f)
}

/// A closed random room: reciprocal, every row summing to 1.
fn closed_room(n: usize, nnz: usize, seed: u64) -> (Vec<f64>, CompactCsr) {
    let (areas, mut f) = random_reciprocal(RandomSystemShape {
        patches: n,
        nonzeros_per_row: nnz,
        row_sum_range: (1.0, 1.0),
        local_fraction: 0.7,
        seed,
    });
    assert_eq!(f.close_rows(1e-4), n);
    (areas, f)
}

#[test]
fn f32_rows_keep_exact_sums_once_closed() {
    let areas = random_areas(300, 0.2, 2.0, &mut SplitMix64(7));
    let mut f = sphere_matrix(&areas);
    let raw = f.row_sums();
    let worst_raw = raw.iter().map(|s| (s - 1.0).abs()).fold(0.0, f64::max);
    // f32 factors summed in f64 miss 1 by the rounding of the factors...
    assert!(
        worst_raw > 0.0 && worst_raw < 1e-6,
        "raw row-sum error {worst_raw}"
    );
    f.close_rows(1e-5);
    let worst = f
        .row_sums()
        .iter()
        .map(|s| (s - 1.0).abs())
        .fold(0.0, f64::max);
    // ...and the f64 row scale puts them back to 1 at f64 precision.
    assert!(worst < 1e-14, "closed row-sum error {worst}");
    println!("sphere rows: f32 sum error {worst_raw:.2e}, closed {worst:.2e}");
}

fn furnace_case(name: &str, areas: &[f64], f: &CompactCsr, rho: f64) -> Vec<(String, usize)> {
    let n = areas.len();
    let system = RadiositySystem::new(
        areas.to_vec(),
        vec![Rgb::splat(1.0); n],
        vec![Rgb::splat(rho); n],
    );
    let expected = 1.0 / (1.0 - rho);
    let allowed = if rho <= 0.99 { 1e-5 } else { 1e-3 };
    let mut counts = Vec::new();
    for solver in all_solvers() {
        let mut m = f.clone();
        // Progressive needs about log(1e-6) / log(rho) rounds like Jacobi:
        // 14 000 at rho = 0.999; the cap is 40 000 for every method.
        let sol = solver
            .solve_silent(&system, &mut m, &params(1e-6, 40_000))
            .unwrap_or_else(|e| panic!("{} on {name} rho {rho}: {e}", solver.name()));
        assert!(
            sol.info.converged,
            "{} on {name} rho {rho} did not converge: residual {}",
            solver.name(),
            sol.info.residual
        );
        let worst = sol
            .radiosity
            .iter()
            .flat_map(|b| b.0)
            .map(|b| (b - expected).abs() / expected)
            .fold(0.0, f64::max);
        assert!(
            worst <= allowed,
            "{} on {name} rho {rho}: B off by {worst:.2e} relative (allowed {allowed:.0e})",
            solver.name()
        );
        // The residual on the given rows: Jacobi, Gauss-Seidel, SOR and
        // direct solve exactly those rows; CG (averaged A_i F_ij) and
        // progressive (columns from rows by reciprocity) solve the
        // reciprocal version, which differs by the f32 rounding of the
        // factors (~1e-8) times B / E = 1 / (1 - rho).
        let reciprocal_version = matches!(solver.name(), "cg" | "progressive");
        let allowed_residual = if reciprocal_version {
            1e-6 + 1e-7 / (1.0 - rho)
        } else {
            1e-6
        };
        assert!(
            sol.info.final_residual <= allowed_residual,
            "{} rho {rho}: final residual {} (recorded {})",
            solver.name(),
            sol.info.final_residual,
            sol.info.residual
        );
        counts.push((solver.name().to_string(), sol.info.iterations));
    }
    counts
}

#[test]
fn furnace_sphere_every_solver_reaches_e_over_one_minus_rho() {
    let (areas, f) = sphere(48, 1);
    for rho in [0.5, 0.9, 0.99, 0.999] {
        let counts = furnace_case("sphere", &areas, &f, rho);
        if rho == 0.999 {
            println!("stress test, sphere furnace (48 patches), rho = 0.999, iterations to 1e-6:");
            for (name, it) in counts {
                println!("  {name:>13}: {it}");
            }
        }
    }
}

#[test]
fn furnace_closed_room_every_solver_reaches_e_over_one_minus_rho() {
    let (areas, f) = closed_room(400, 40, 2);
    for rho in [0.5, 0.9, 0.99, 0.999] {
        let counts = furnace_case("closed room", &areas, &f, rho);
        if rho == 0.999 {
            println!(
                "stress test, closed random room (400 patches, {} non-zeros), rho = 0.999, iterations to 1e-6:",
                f.nnz()
            );
            for (name, it) in counts {
                println!("  {name:>13}: {it}");
            }
        }
    }
}

#[test]
fn stress_closed_room_with_few_emitters_at_rho_0999() {
    let (areas, f) = closed_room(400, 40, 8);
    let n = areas.len();
    let emission: Vec<Rgb> = (0..n)
        .map(|i| {
            if i % 20 == 0 {
                Rgb::new(1.0, 0.5, 0.25)
            } else {
                Rgb::BLACK
            }
        })
        .collect();
    let system = RadiositySystem::new(areas, emission, vec![Rgb::splat(0.999); n]);
    let reference = Direct::default()
        .solve_silent(&system, &mut f.clone(), &params(1e-10, 1))
        .unwrap();
    println!("stress test, closed random room (400 patches), 5% emitters, rho = 0.999, iterations to 1e-6:");
    for solver in all_solvers() {
        let sol = solver
            .solve_silent(&system, &mut f.clone(), &params(1e-6, 40_000))
            .unwrap();
        assert!(sol.info.converged, "{}", solver.name());
        let d = max_rel_diff(&sol.radiosity, &reference.radiosity);
        // Residual 1e-6 of E allows an error of 1e-6 / (1 - rho) of E.
        assert!(d < 1e-3, "{}: {d:e}", solver.name());
        println!(
            "  {:>13}: {:6} iterations, {:8.1} ms, error vs direct {d:.1e}",
            solver.name(),
            sol.info.iterations,
            sol.info.elapsed.as_secs_f64() * 1e3
        );
    }
}

#[test]
fn sphere_with_some_emitters_matches_mean_area_formula() {
    let (areas, f) = sphere(64, 3);
    let n = areas.len();
    let rho = 0.8;
    let mut rng = SplitMix64(11);
    let emission: Vec<Rgb> = (0..n)
        .map(|i| {
            if i % 4 == 0 {
                Rgb::new(rng.uniform(0.5, 2.0), 1.0, 0.25)
            } else {
                Rgb::BLACK
            }
        })
        .collect();
    let total: f64 = areas.iter().sum();
    let mut mean = [0.0; 3];
    for (a, e) in areas.iter().zip(&emission) {
        for c in 0..3 {
            mean[c] += a * e[c] / total;
        }
    }
    let expected: Vec<Rgb> = emission
        .iter()
        .map(|e| Rgb([0, 1, 2].map(|c| e[c] + rho / (1.0 - rho) * mean[c])))
        .collect();
    let system = RadiositySystem::new(areas.clone(), emission, vec![Rgb::splat(rho); n]);
    for solver in all_solvers() {
        let mut m = f.clone();
        let sol = solver
            .solve_silent(&system, &mut m, &params(1e-9, 20_000))
            .unwrap();
        assert!(sol.info.converged, "{}", solver.name());
        let d = max_rel_diff(&sol.radiosity, &expected);
        assert!(d < 1e-6, "{}: {d:.2e}", solver.name());
    }
}

/// A random open system: reciprocal factors, row sums in [0.3, 0.95],
/// per-channel reflectivity with some zeros, a few emitters.
fn random_open_system(n: usize, seed: u64) -> (RadiositySystem, CompactCsr) {
    let (areas, f) = random_reciprocal(RandomSystemShape {
        patches: n,
        nonzeros_per_row: 30,
        row_sum_range: (0.3, 0.95),
        local_fraction: 0.7,
        seed,
    });
    let mut rng = SplitMix64(seed ^ 0xABCD);
    let reflectivity: Vec<Rgb> = (0..n)
        .map(|i| {
            if i % 10 == 3 {
                Rgb::BLACK
            } else {
                Rgb([0, 1, 2].map(|c| {
                    if (i + c) % 13 == 0 {
                        0.0
                    } else {
                        rng.uniform(0.1, 0.95)
                    }
                }))
            }
        })
        .collect();
    let emission: Vec<Rgb> = (0..n)
        .map(|i| {
            if i % 17 == 0 {
                Rgb([0, 1, 2].map(|_| rng.uniform(1.0, 10.0)))
            } else {
                Rgb::BLACK
            }
        })
        .collect();
    (RadiositySystem::new(areas, emission, reflectivity), f)
}

#[test]
fn every_solver_agrees_with_direct_on_a_random_open_system() {
    let (system, f) = random_open_system(300, 5);
    let mut m = f.clone();
    let reference = Direct::default()
        .solve_silent(&system, &mut m, &params(1e-12, 1))
        .unwrap();
    assert!(reference.info.final_residual < 1e-12);
    for solver in all_solvers() {
        let mut m = f.clone();
        let p = SolveParams::default()
            .with_tolerance(1e-9)
            .with_max_iterations(10_000)
            .with_reference(Some(&reference.radiosity));
        let sol = solver.solve_silent(&system, &mut m, &p).unwrap();
        assert!(sol.info.converged, "{}", solver.name());
        let d = max_rel_diff(&sol.radiosity, &reference.radiosity);
        assert!(d < 1e-6, "{} differs from direct by {d:.2e}", solver.name());
        let last_error = sol.info.history.last().unwrap().error.unwrap();
        assert!((last_error - d).abs() < 1e-12 || last_error < 1e-6);
        // Energy balance: emitted = absorbed + escaped; escaped >= 0 here
        // (open rows), so absorbed <= emitted.
        let emitted = system.emitted_power();
        let absorbed = system.absorbed_power(&sol.radiosity);
        for c in 0..3 {
            assert!(absorbed[c] <= emitted[c] * (1.0 + 1e-9));
        }
    }
}

#[test]
fn jacobi_fixed_steps_is_the_truncated_neumann_series() {
    let (system, f) = random_open_system(120, 9);
    let n = system.patch_count();
    for steps in [0usize, 1, 5, 16] {
        let mut m = f.clone();
        let sol = Jacobi { steps: Some(steps) }
            .solve_silent(&system, &mut m, &params(1e-6, 1000))
            .unwrap();
        assert_eq!(sol.info.iterations, steps);
        for c in 0..3 {
            let mut rf = DMatrix::<f64>::zeros(n, n);
            for i in 0..n {
                let row = f.row_view(i);
                for (&j, &v) in row.senders.iter().zip(row.factors) {
                    rf[(i, j as usize)] = system.reflectivity[i][c] * v as f64;
                }
            }
            let e = DVector::from_iterator(n, system.emission.iter().map(|e| e[c]));
            let mut term = e.clone();
            let mut sum = e.clone();
            for _ in 0..steps {
                term = &rf * term;
                sum += &term;
            }
            let scale = sum.amax();
            for i in 0..n {
                let d = (sol.radiosity[i][c] - sum[i]).abs() / scale;
                assert!(d < 1e-13, "steps {steps} patch {i} channel {c}: {d:e}");
            }
        }
    }
}

#[test]
fn solution_scales_with_emission_without_overflow() {
    let (system, f) = random_open_system(150, 13);
    for solver in all_solvers() {
        let mut m = f.clone();
        let base = solver
            .solve_silent(&system, &mut m, &params(1e-8, 10_000))
            .unwrap();
        for scale in [1e-20, 1e20] {
            let mut scaled = system.clone();
            for e in scaled.emission.iter_mut().chain(scaled.initial.iter_mut()) {
                *e = *e * scale;
            }
            let mut m = f.clone();
            let sol = solver
                .solve_silent(&scaled, &mut m, &params(1e-8, 10_000))
                .unwrap();
            assert_eq!(
                sol.info.iterations,
                base.info.iterations,
                "{}",
                solver.name()
            );
            let back: Vec<Rgb> = sol.radiosity.iter().map(|b| *b * (1.0 / scale)).collect();
            assert!(sol
                .radiosity
                .iter()
                .all(|b| b.0.iter().all(|v| v.is_finite())));
            let d = max_rel_diff(&back, &base.radiosity);
            assert!(d < 1e-12, "{} at scale {scale:e}: {d:e}", solver.name());
        }
    }
}

/// A cache over a stored matrix, to see whether a solver touched the engine.
fn counted_cache(
    areas: &[f64],
    f: &CompactCsr,
) -> (PatchCache, rrv::matrix::synthetic::EngineCounters) {
    let engine = MatrixEngine::new(areas, Arc::new(f.clone())).unwrap();
    let counters = engine.counters();
    let cache = PatchCache::new(
        Box::new(engine),
        vec![true; areas.len()],
        CacheConfig::default(),
    )
    .unwrap();
    (cache, counters)
}

#[test]
fn bad_reflectivity_or_nan_is_refused_before_any_work() {
    let (system, f) = random_open_system(50, 21);
    type Spoil = Box<dyn Fn(&mut RadiositySystem)>;
    let cases: Vec<(&str, Spoil)> = vec![
        ("reflectivity", Box::new(|s| s.reflectivity[7][1] = 1.2)),
        (
            "reflectivity",
            Box::new(|s| s.reflectivity[3][0] = f64::NAN),
        ),
        ("reflectivity", Box::new(|s| s.reflectivity[3][2] = -0.1)),
        ("emission", Box::new(|s| s.emission[9][2] = f64::NAN)),
        ("emission", Box::new(|s| s.emission[9][0] = f64::INFINITY)),
        ("area", Box::new(|s| s.area[4] = f64::NAN)),
        (
            "initial radiosity",
            Box::new(|s| s.initial[2][1] = f64::NAN),
        ),
    ];
    for (what, spoil) in &cases {
        let mut bad = system.clone();
        spoil(&mut bad);
        for solver in all_solvers() {
            let (mut cache, counters) = counted_cache(&bad.area.clone(), &f);
            let err = solver
                .solve_silent(&bad, &mut cache, &params(1e-6, 100))
                .expect_err("bad input must fail");
            let msg = err.to_string();
            assert!(
                matches!(err, SolveError::InvalidValue { .. }) && msg.contains(what),
                "{}: {msg}",
                solver.name()
            );
            assert!(msg.contains("patch"), "{msg}");
            assert_eq!(
                counters.rows(),
                0,
                "{} did work before refusing",
                solver.name()
            );
        }
    }
}

#[test]
fn reflectivity_one_in_a_closed_scene() {
    let (areas, f) = sphere(32, 4);
    let n = areas.len();
    let system = RadiositySystem::new(areas, vec![Rgb::splat(1.0); n], vec![Rgb::splat(1.0); n]);
    assert!(system.validate().is_ok(), "reflectivity 1 is legal input");
    // CG refuses it with a message naming the problem.
    let err = ConjugateGradient
        .solve_silent(&system, &mut f.clone(), &params(1e-6, 100))
        .unwrap_err();
    assert!(matches!(err, SolveError::ReflectivityOne { .. }));
    assert!(err.to_string().contains("reflectivity below 1"), "{err}");
    // Direct finds the system singular.
    let err = Direct::default()
        .solve_silent(&system, &mut f.clone(), &params(1e-6, 100))
        .unwrap_err();
    assert!(matches!(err, SolveError::Singular { .. }), "{err}");
    // The iterative methods run, do not converge, and say why.
    let iterative: Vec<Box<dyn Solver>> = vec![
        Box::new(Jacobi::default()),
        Box::new(GaussSeidel),
        Box::new(Sor::default()),
        Box::new(Progressive::default()),
    ];
    for solver in iterative {
        let sol = solver
            .solve_silent(&system, &mut f.clone(), &params(1e-6, 50))
            .unwrap();
        assert!(!sol.info.converged, "{}", solver.name());
        let note = sol.info.note.unwrap_or_default();
        assert!(note.contains("singular"), "{}: {note}", solver.name());
    }
}

#[test]
fn channels_without_emission_are_skipped_and_zero() {
    let (mut system, f) = random_open_system(80, 31);
    for e in system.emission.iter_mut().chain(system.initial.iter_mut()) {
        e[1] = 0.0;
        e[2] = 0.0;
    }
    for solver in all_solvers() {
        let sol = solver
            .solve_silent(&system, &mut f.clone(), &params(1e-8, 5000))
            .unwrap();
        assert_eq!(sol.info.skipped_channels, [false, true, true]);
        assert!(sol.radiosity.iter().all(|b| b[1] == 0.0 && b[2] == 0.0));
        assert!(sol.radiosity.iter().any(|b| b[0] > 0.0));
    }
}

#[test]
fn zero_reflectivity_rows_are_never_requested() {
    let (system, f) = random_open_system(200, 41);
    let non_reflecting: Vec<usize> = (0..200)
        .filter(|&i| system.reflectivity[i].is_black())
        .collect();
    assert!(non_reflecting.len() >= 20);
    for solver in all_solvers() {
        let engine = MatrixEngine::new(&system.area, Arc::new(f.clone())).unwrap();
        let counters = engine.counters();
        let needed = needed_rows(&system.emission, &system.reflectivity, solver.row_use());
        let mut cache = PatchCache::new(Box::new(engine), needed, CacheConfig::default()).unwrap();
        let sol = solver
            .solve_silent(&system, &mut cache, &params(1e-8, 5000))
            .unwrap();
        for &i in &non_reflecting {
            assert_eq!(sol.radiosity[i], system.emission[i]);
            let emits = !system.emission[i].is_black();
            // Gathering never reads these rows; shooting reads emitters only.
            assert_eq!(
                cache.is_resident(i),
                emits && solver.name() == "progressive",
                "{} patch {i}",
                solver.name()
            );
        }
        let expected_skipped = non_reflecting
            .iter()
            .filter(|&&i| solver.name() != "progressive" || system.emission[i].is_black())
            .count();
        assert_eq!(sol.info.skipped_rows, expected_skipped, "{}", solver.name());
        assert_eq!(cache.stats().skipped_rows, expected_skipped);
        assert!(counters.rows() as usize <= 200 - expected_skipped);
    }
}

#[test]
fn observer_sees_every_iteration_and_can_stop() {
    let (system, f) = random_open_system(100, 51);
    for solver in all_solvers() {
        if solver.name() == "direct" {
            continue;
        }
        let mut seen = Vec::new();
        let sol = solver
            .solve(
                &system,
                &mut f.clone(),
                &params(1e-14, 1000),
                &mut |rec, b| {
                    assert_eq!(b.len(), 100);
                    seen.push(rec.iteration);
                    if rec.iteration == 3 {
                        ControlFlow::Break(())
                    } else {
                        ControlFlow::Continue(())
                    }
                },
            )
            .unwrap();
        assert_eq!(seen, vec![1, 2, 3], "{}", solver.name());
        assert!(sol.info.stopped_by_observer);
        assert_eq!(sol.info.history.len(), 3);
        assert!(!sol.info.converged);
    }
}

#[test]
fn max_iterations_reports_non_convergence() {
    let (system, f) = random_open_system(100, 61);
    for solver in all_solvers() {
        if solver.name() == "direct" {
            continue;
        }
        let sol = solver
            .solve_silent(&system, &mut f.clone(), &params(1e-14, 2))
            .unwrap();
        assert!(!sol.info.converged, "{}", solver.name());
        assert_eq!(sol.info.iterations, 2);
        assert!(sol.info.residual > 1e-14);
    }
}

#[test]
fn residual_history_bounds_the_true_residual() {
    let (system, f) = random_open_system(150, 71);
    for solver in all_solvers() {
        let mut m = f.clone();
        let sol = solver
            .solve_silent(&system, &mut m, &params(1e-7, 5000))
            .unwrap();
        // The recorded residual is exact or an upper bound of the true one.
        assert!(
            sol.info.final_residual <= sol.info.residual * (1.0 + 1e-6) + 1e-15,
            "{}: final {} recorded {}",
            solver.name(),
            sol.info.final_residual,
            sol.info.residual
        );
        assert!(sol.info.final_residual <= 1e-7);
    }
}

#[test]
fn direct_refuses_large_systems_and_names_the_limit() {
    let (system, f) = random_open_system(60, 81);
    let err = Direct { max_patches: 50 }
        .solve_silent(&system, &mut f.clone(), &params(1e-6, 1))
        .unwrap_err();
    assert!(err.to_string().contains("at most 50 patches"), "{err}");
}

#[test]
fn resume_from_a_partial_solution_reaches_the_same_result() {
    let (system, f) = random_open_system(150, 91);
    for solver in all_solvers() {
        let full = solver
            .solve_silent(&system, &mut f.clone(), &params(1e-9, 10_000))
            .unwrap();
        let partial = Jacobi { steps: Some(3) }
            .solve_silent(&system, &mut f.clone(), &params(1e-9, 10_000))
            .unwrap();
        let mut resumed = system.clone();
        resumed.initial = partial.radiosity;
        let again = solver
            .solve_silent(&resumed, &mut f.clone(), &params(1e-9, 10_000))
            .unwrap();
        assert!(again.info.converged);
        let d = max_rel_diff(&again.radiosity, &full.radiosity);
        assert!(d < 1e-7, "{}: {d:e}", solver.name());
    }
}

#[test]
fn row_source_mismatch_is_an_error() {
    let (system, _) = random_open_system(40, 3);
    let (_, other) = random_open_system(41, 3);
    let err = Jacobi::default()
        .solve_silent(&system, &mut other.clone(), &params(1e-6, 10))
        .unwrap_err();
    assert!(err.to_string().contains("41"), "{err}");
    assert_eq!(other.patch_count(), 41);
    let _ = other.clone().row(0).unwrap();
}

/// Rows summing to 3 (every factor of a closed sphere tripled) have no
/// physical solution: the iterates grow without bound and become inf, then
/// NaN. A NaN residual once compared as 0 (`f64::max` drops a NaN) and
/// Gauss-Seidel called the NaN result converged; now no method returns
/// such a result, converged or not.
#[test]
fn rows_summing_above_one_never_give_a_converged_or_non_finite_result() {
    let (areas, f) = sphere(40, 83);
    let (offsets, columns, values) = f.parts();
    let tripled = CompactCsr::try_from_parts(
        40,
        offsets.to_vec(),
        columns.to_vec(),
        values.iter().map(|v| 3.0 * v).collect(),
    )
    .unwrap();
    let system = RadiositySystem::new(
        areas,
        vec![Rgb([1.0, 1.0, 1.0]); 40],
        vec![Rgb([0.8, 0.8, 0.8]); 40],
    );
    for solver in all_solvers() {
        let result = solver.solve_silent(&system, &mut tripled.clone(), &params(1e-6, 100_000));
        match result {
            Err(SolveError::NotPhysical { value, .. }) => {
                assert!(
                    !value.is_finite() || value < 0.0,
                    "{}: {value}",
                    solver.name()
                )
            }
            Err(SolveError::Breakdown { .. } | SolveError::Singular { .. }) => {}
            Err(other) => panic!("{}: unexpected error {other}", solver.name()),
            Ok(solution) => panic!(
                "{}: a result ({}converged, B_0 = {:?}) for a system without one",
                solver.name(),
                if solution.info.converged { "" } else { "not " },
                solution.radiosity[0]
            ),
        }
    }
}
