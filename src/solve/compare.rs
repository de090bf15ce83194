//! Comparing solvers on one system: every method runs from the same start
//! on the same matrix, and every iteration is recorded with the solver's
//! own time (the time spent measuring errors is taken out), its residual
//! and its error against a reference solution, both as a relative rms
//! (`||B - B_ref||_2 / ||B_ref||_2` over patches and emitting channels) and
//! as a relative maximum (`max |B - B_ref| / max |B_ref|` per channel, the
//! largest over channels). This is what `rrv compare` and the accuracy
//! study print, write and plot; it is pure computation, no I/O.
//!
//! Conjugate gradient and progressive shooting use the reciprocity
//! A_i F_ij = A_j F_ji (CG averages the two, shooting reads columns from
//! rows), so on hemicube rows, which are not exactly reciprocal, they
//! converge to a slightly different system than the gathering methods.
//! [`reciprocal_average`] makes the rows reciprocal first, so that every
//! method solves the same system and the errors compare.

use super::{
    Direct, GaussSeidel, Prepared, RadiositySystem, SolveError, SolveInfo, SolveParams, Solver,
};
use crate::matrix::{CompactCsr, InvalidMatrix, MatrixError, RowSource};
use crate::scene::Rgb;
use std::ops::ControlFlow;
use std::time::{Duration, Instant};

/// The tolerance of the `tight` reference (Gauss-Seidel run to this residual).
pub const TIGHT_TOLERANCE: f64 = 1e-12;

/// How the reference solution is found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReferenceKind {
    /// The dense LU solve ([`Direct`]); at most [`super::direct::DEFAULT_MAX_PATCHES`] patches.
    Direct,
    /// Gauss-Seidel to a relative residual of [`TIGHT_TOLERANCE`].
    Tight,
}

impl ReferenceKind {
    /// `direct` when the dense solve accepts a system of `patches`, else `tight`.
    pub fn automatic(patches: usize) -> ReferenceKind {
        if patches <= super::direct::DEFAULT_MAX_PATCHES {
            ReferenceKind::Direct
        } else {
            ReferenceKind::Tight
        }
    }

    /// The name the CLI uses.
    pub fn name(self) -> &'static str {
        match self {
            ReferenceKind::Direct => "direct",
            ReferenceKind::Tight => "tight",
        }
    }
}

/// The reference solution of `system` on `rows`, with the report of its solve.
pub fn reference_solution(
    system: &RadiositySystem,
    rows: &mut dyn RowSource,
    kind: ReferenceKind,
) -> Result<(Vec<Rgb>, SolveInfo), SolveError> {
    let solution = match kind {
        ReferenceKind::Direct => {
            Direct::default().solve_silent(system, rows, &SolveParams::default())?
        }
        ReferenceKind::Tight => {
            let params = SolveParams {
                tolerance: TIGHT_TOLERANCE,
                max_iterations: 100_000,
                reference: None,
            };
            GaussSeidel.solve_silent(system, rows, &params)?
        }
    };
    Ok((solution.radiosity, solution.info))
}

/// The relative rms and maximum errors of `b` against `reference`, over the
/// channels in which `reference` is not zero everywhere: (rms, max).
pub fn relative_errors(b: &[Rgb], reference: &[Rgb]) -> (f64, f64) {
    weighted_errors(b, reference, |_| 1.0)
}

/// The area-weighted relative rms and maximum errors of `b` against
/// `reference`, over the channels in which `reference` is not zero
/// everywhere: sqrt(sum_i A_i |B_i - R_i|^2 / sum_i A_i |R_i|^2) and
/// max |B_i - R_i| / max R over patches of positive area (a hidden patch,
/// area 0, counts in neither). For meshes whose patches differ in size, where
/// the unweighted [`relative_errors`] would let the many small patches
/// outvote the large ones.
pub fn area_weighted_errors(b: &[Rgb], reference: &[Rgb], area: &[f64]) -> (f64, f64) {
    weighted_errors(&b[..b.len().min(area.len())], reference, |i| area[i])
}

/// [`relative_errors`] with patch i weighted by `weight(i)`; patches of
/// weight 0 count in neither sum nor maximum.
fn weighted_errors(b: &[Rgb], reference: &[Rgb], weight: impl Fn(usize) -> f64) -> (f64, f64) {
    let n = b.len().min(reference.len());
    let mut max_ref = [0.0f64; 3];
    for (i, r) in reference[..n].iter().enumerate() {
        if weight(i) > 0.0 {
            for c in 0..3 {
                max_ref[c] = max_ref[c].max(r[c].abs());
            }
        }
    }
    let (mut sum_sq, mut sum_sq_ref, mut worst) = (0.0, 0.0, 0.0f64);
    for (i, (x, r)) in b[..n].iter().zip(reference).enumerate() {
        let w = weight(i);
        if w <= 0.0 {
            continue;
        }
        for c in 0..3 {
            if max_ref[c] > 0.0 {
                let d = x[c] - r[c];
                sum_sq += w * d * d;
                sum_sq_ref += w * r[c] * r[c];
                worst = worst.max(d.abs() / max_ref[c]);
            }
        }
    }
    let rms = if sum_sq_ref > 0.0 {
        (sum_sq / sum_sq_ref).sqrt()
    } else {
        0.0
    };
    (rms, worst)
}

/// One iteration of a compared solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CompareRecord {
    /// Iterations done (progressive: sweeps of N shots).
    pub iteration: usize,
    /// Solver time since the start, without the time spent measuring errors.
    pub elapsed: Duration,
    /// The relative residual the method reports (see [`super::IterationRecord`]).
    pub residual: f64,
    /// Relative rms error against the reference.
    pub error_rms: f64,
    /// Relative maximum error against the reference.
    pub error_max: f64,
}

/// The history and outcome of one solver in a comparison.
#[derive(Clone, Debug, PartialEq)]
pub struct SolverRun {
    /// The solver's name.
    pub solver: &'static str,
    /// One record per iteration.
    pub records: Vec<CompareRecord>,
    /// Whether the tolerance was met.
    pub converged: bool,
    /// The exact relative residual of the final solution.
    pub final_residual: f64,
    /// Solver time of the whole solve, without the error measurements.
    pub elapsed: Duration,
    /// The solver's note when it did not converge.
    pub note: Option<String>,
}

impl SolverRun {
    /// The first record whose residual is at most `threshold`.
    pub fn first_residual_below(&self, threshold: f64) -> Option<&CompareRecord> {
        self.records.iter().find(|r| r.residual <= threshold)
    }

    /// The last record (the final state), if any iteration ran.
    pub fn last(&self) -> Option<&CompareRecord> {
        self.records.last()
    }
}

/// Runs `solver` on `system` and `rows` with `params` (its `reference` is
/// ignored), measuring after every iteration the errors against
/// `reference`.
pub fn run_compared(
    solver: &dyn Solver,
    system: &RadiositySystem,
    rows: &mut dyn RowSource,
    params: &SolveParams,
    reference: &[Rgb],
) -> Result<SolverRun, SolveError> {
    if reference.len() != system.patch_count() {
        return Err(SolveError::LengthMismatch {
            what: "reference solution",
            expected: system.patch_count(),
            got: reference.len(),
        });
    }
    let mut records = Vec::new();
    let mut measuring = Duration::ZERO;
    let mut observer = |rec: &super::IterationRecord, b: &[Rgb]| {
        let started = Instant::now();
        let (error_rms, error_max) = relative_errors(b, reference);
        records.push(CompareRecord {
            iteration: rec.iteration,
            elapsed: rec.elapsed.saturating_sub(measuring),
            residual: rec.residual,
            error_rms,
            error_max,
        });
        measuring += started.elapsed();
        ControlFlow::Continue(())
    };
    let params = SolveParams {
        reference: None,
        ..*params
    };
    let solution = solver.solve(system, rows, &params, &mut observer)?;
    let info = solution.info;
    Ok(SolverRun {
        solver: info.method,
        records,
        converged: info.converged,
        final_residual: info.final_residual,
        elapsed: info.elapsed.saturating_sub(measuring),
        note: info.note,
    })
}

/// The exact relative residual of `b` (the solvers' measure) on `rows`.
pub fn residual_of(
    system: &RadiositySystem,
    rows: &mut dyn RowSource,
    b: &[Rgb],
) -> Result<f64, SolveError> {
    let prep = Prepared::new(system, rows, &SolveParams::default())?;
    prep.residual(system, rows, b)
}

/// The matrix with every pair made reciprocal:
/// F'_ij = (A_i F_ij + A_j F_ji) / (2 A_i) where both rows were computed
/// (`computed[i]` and `computed[j]`), the one known factor otherwise (a
/// patch without a row keeps the factors others have to it, and its own
/// row stays empty). Row scales are applied and then reset to 1.
pub fn reciprocal_average(
    matrix: &CompactCsr,
    areas: &[f64],
    computed: &[bool],
) -> Result<CompactCsr, MatrixError> {
    let n = matrix.patch_count();
    for (what, got) in [("areas", areas.len()), ("row flags", computed.len())] {
        if got != n {
            return Err(InvalidMatrix::PerPatch {
                what,
                got,
                patches: n,
            }
            .into());
        }
    }
    // Coupling A_i F_ij as (i, j, value) of computed rows, both ways.
    let mut entries: Vec<Vec<(u32, f64)>> = vec![Vec::new(); n];
    for i in 0..n {
        if !computed[i] {
            continue;
        }
        let row = matrix.row_view(i);
        for (&j, &f) in row.senders.iter().zip(row.factors) {
            let coupling = areas[i] * f as f64 * row.scale;
            let ju = j as usize;
            if computed[ju] {
                entries[i].push((j, 0.5 * coupling));
                entries[ju].push((i as u32, 0.5 * coupling));
            } else {
                entries[i].push((j, coupling));
            }
        }
    }
    let mut offsets = Vec::with_capacity(n + 1);
    offsets.push(0usize);
    let mut columns = Vec::new();
    let mut values = Vec::new();
    for (i, mut row) in entries.into_iter().enumerate() {
        if computed[i] {
            row.sort_unstable_by_key(|e| e.0);
            let mut k = 0;
            while k < row.len() {
                let j = row[k].0;
                let mut sum = 0.0;
                while k < row.len() && row[k].0 == j {
                    sum += row[k].1;
                    k += 1;
                }
                let f = (sum / areas[i]) as f32;
                if f > 0.0 && j as usize != i {
                    columns.push(j);
                    values.push(f);
                }
            }
        }
        offsets.push(columns.len());
    }
    CompactCsr::try_from_parts(n, offsets, columns, values)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matrix::synthetic::{random_reciprocal, RandomSystemShape};
    use crate::solve::{Jacobi, Progressive};

    #[test]
    fn relative_errors_of_a_known_offset() {
        let reference = vec![Rgb([2.0, 1.0, 0.0]), Rgb([2.0, 1.0, 0.0])];
        let b = vec![Rgb([2.2, 1.0, 5.0]), Rgb([2.0, 1.0, 5.0])];
        let (rms, max) = relative_errors(&b, &reference);
        // The blue channel is zero in the reference and not counted.
        assert!((max - 0.1).abs() < 1e-12);
        assert!((rms - (0.04f64 / 10.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn area_weighted_errors_weigh_by_area_and_skip_hidden_patches() {
        let reference = vec![Rgb([2.0, 1.0, 0.0]), Rgb([1.0, 1.0, 0.0]), Rgb([9.0; 3])];
        let b = vec![Rgb([2.2, 1.0, 5.0]), Rgb([1.0, 1.5, 5.0]), Rgb([0.0; 3])];
        // Patch 2 is hidden (area 0): neither its error nor its 9 counts.
        let area = [3.0, 1.0, 0.0];
        let (rms, max) = area_weighted_errors(&b, &reference, &area);
        let expected = ((3.0 * 0.04 + 1.0 * 0.25) / (3.0f64 * 5.0 + 1.0 * 2.0)).sqrt();
        assert!((rms - expected).abs() < 1e-12, "{rms} {expected}");
        // max |d| / max R per channel: green 0.5 / 1.
        assert!((max - 0.5).abs() < 1e-12, "{max}");
        // Equal areas give the unweighted measure.
        let lit = &[Rgb([2.0, 1.0, 0.0]), Rgb([1.0, 1.0, 0.0])];
        let guess = &[Rgb([2.2, 1.0, 5.0]), Rgb([1.0, 1.5, 5.0])];
        let weighted = area_weighted_errors(guess, lit, &[2.0, 2.0]);
        assert!((weighted.0 - relative_errors(guess, lit).0).abs() < 1e-12);
    }

    #[test]
    fn averaging_makes_rows_reciprocal_and_keeps_reciprocal_ones() {
        let (areas, f) = random_reciprocal(RandomSystemShape {
            patches: 60,
            nonzeros_per_row: 12,
            row_sum_range: (0.5, 0.9),
            local_fraction: 0.5,
            seed: 3,
        });
        let all = vec![true; 60];
        let g = reciprocal_average(&f, &areas, &all).unwrap();
        for i in 0..60 {
            let (a, b) = (f.row_owned(i), g.row_owned(i));
            assert_eq!(a.senders(), b.senders());
            for (x, y) in a.factors().iter().zip(b.factors()) {
                assert!((x - y).abs() <= 1e-6 * x.abs());
            }
        }
        // Break reciprocity: scale one row, then check A_i F_ij = A_j F_ji.
        let mut rows: Vec<_> = (0..60).map(|i| f.row_owned(i)).collect();
        rows[5].scale_factors(|_, _| 1.5);
        let broken = CompactCsr::from_rows(&rows).unwrap();
        let fixed = reciprocal_average(&broken, &areas, &all).unwrap();
        for i in 0..60 {
            let row = fixed.row_owned(i);
            for (&j, &fij) in row.senders().iter().zip(row.factors()) {
                let back = fixed.row_owned(j as usize);
                let k = back.senders().binary_search(&(i as u32)).unwrap();
                let (x, y) = (
                    areas[i] * fij as f64,
                    areas[j as usize] * back.factors()[k] as f64,
                );
                assert!((x - y).abs() <= 1e-6 * x, "pair {i} {j}: {x} vs {y}");
            }
        }
    }

    #[test]
    fn every_compared_solver_reaches_the_direct_reference() {
        let (areas, f) = random_reciprocal(RandomSystemShape {
            patches: 80,
            nonzeros_per_row: 16,
            row_sum_range: (0.6, 1.0),
            local_fraction: 0.5,
            seed: 11,
        });
        let n = areas.len();
        let mut emission = vec![Rgb::BLACK; n];
        emission[0] = Rgb([1.0, 2.0, 0.5]);
        emission[1] = Rgb([1.0, 1.0, 1.0]);
        let system = RadiositySystem::new(areas, emission, vec![Rgb([0.6, 0.7, 0.5]); n]);
        let mut rows = f.clone();
        let (reference, _) = reference_solution(&system, &mut rows, ReferenceKind::Direct).unwrap();
        let params = SolveParams {
            tolerance: 1e-8,
            ..SolveParams::default()
        };
        let jacobi =
            run_compared(&Jacobi::default(), &system, &mut rows, &params, &reference).unwrap();
        let gs = run_compared(&GaussSeidel, &system, &mut rows, &params, &reference).unwrap();
        let shooting = run_compared(
            &Progressive::default(),
            &system,
            &mut rows,
            &params,
            &reference,
        )
        .unwrap();
        for run in [&jacobi, &gs, &shooting] {
            assert!(run.converged, "{}", run.solver);
            let last = run.last().unwrap();
            // Error <= residual / (1 - max rho * max row sum) = residual / 0.3.
            assert!(
                last.error_max <= 1e-8 / 0.3,
                "{}: {}",
                run.solver,
                last.error_max
            );
            assert!(last.error_rms <= last.error_max * (n as f64).sqrt());
            // Errors are recorded for every iteration, and shrink overall.
            assert!(run.records.first().unwrap().error_max > last.error_max);
        }
        let at = |run: &SolverRun| run.first_residual_below(1e-6).unwrap().iteration;
        assert!(at(&gs) < at(&jacobi));
        // A wrong reference length is refused.
        assert!(run_compared(&GaussSeidel, &system, &mut rows, &params, &reference[1..]).is_err());
    }
}
