//! The dense direct solve, the reference the iterative methods are checked
//! against: (I - diag(rho) F) B = E by LU with partial pivoting (nalgebra),
//! in f64. One factorization serves every channel whose reflectivities are
//! the same. It holds two n x n f64 matrices (F and the system), so it
//! refuses systems above [`DEFAULT_MAX_PATCHES`] patches (4000: 256 MB)
//! unless told otherwise,
//! and it reports a singular system (reflectivity 1 in a closed scene)
//! instead of returning a meaningless solution.

use super::{
    checked_solution, Observer, Prepared, Recorder, Solution, SolveError, SolveParams, Solver,
};
use crate::matrix::RowSource;
use nalgebra::{DMatrix, DVector};

/// The largest system [`Direct`] solves by default.
pub const DEFAULT_MAX_PATCHES: usize = 4000;

/// Dense LU.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Direct {
    /// Systems with more patches are refused.
    pub max_patches: usize,
}

impl Default for Direct {
    fn default() -> Self {
        Direct {
            max_patches: DEFAULT_MAX_PATCHES,
        }
    }
}

impl Solver for Direct {
    fn name(&self) -> &'static str {
        "direct"
    }

    fn solve(
        &self,
        system: &super::RadiositySystem,
        rows: &mut dyn RowSource,
        params: &SolveParams,
        observer: &mut Observer,
    ) -> Result<Solution, SolveError> {
        let prep = Prepared::new(system, rows, params)?;
        let n = system.patch_count();
        if n > self.max_patches {
            return Err(SolveError::TooLarge {
                method: "direct",
                patches: n,
                limit: self.max_patches,
            });
        }
        let mut rec = Recorder::new(params, observer);
        let mut b = prep.start(system);
        // F densely, rows of reflecting patches only.
        let mut f = DMatrix::<f64>::zeros(n, n);
        for i in 0..n {
            if prep.reflects[i] {
                let row = rows.row(i)?;
                for (&j, &v) in row.senders.iter().zip(row.factors) {
                    f[(i, j as usize)] += v as f64 * row.scale;
                }
            }
        }
        let mut done = [false; 3];
        for c in 0..3 {
            if !prep.active[c] || done[c] {
                continue;
            }
            let same: Vec<usize> = (c..3)
                .filter(|&d| {
                    prep.active[d] && !done[d] && system.reflectivity.iter().all(|r| r[d] == r[c])
                })
                .collect();
            let mut m = DMatrix::<f64>::identity(n, n);
            for i in 0..n {
                let rho = system.reflectivity[i][c];
                if rho != 0.0 {
                    for j in 0..n {
                        m[(i, j)] -= rho * f[(i, j)];
                    }
                }
            }
            let lu = m.lu();
            let u = lu.u();
            let diag = u.diagonal();
            let max_pivot = diag.iter().fold(0.0f64, |a, &v| a.max(v.abs()));
            let min_pivot = diag.iter().fold(f64::INFINITY, |a, &v| a.min(v.abs()));
            if min_pivot.is_nan() || min_pivot <= 1e-13 * max_pivot {
                return Err(SolveError::Singular {
                    channel: c,
                    reason: format!(
                        "LU pivot ratio {:.1e}{}",
                        min_pivot / max_pivot,
                        prep.non_convergence_note(system)
                            .map(|s| format!("; {s}"))
                            .unwrap_or_default()
                    ),
                });
            }
            let mut rhs = DMatrix::<f64>::zeros(n, same.len());
            for (k, &d) in same.iter().enumerate() {
                for i in 0..n {
                    rhs[(i, k)] = system.emission[i][d];
                }
            }
            let x = lu.solve(&rhs).ok_or_else(|| SolveError::Singular {
                channel: c,
                reason: "LU found a zero pivot".into(),
            })?;
            for (k, &d) in same.iter().enumerate() {
                let col: DVector<f64> = x.column(k).into_owned();
                if let Some(v) = col.iter().find(|v| !v.is_finite()) {
                    return Err(SolveError::Singular {
                        channel: d,
                        reason: format!("solution has {v}"),
                    });
                }
                for i in 0..n {
                    b[i][d] = col[i];
                }
                done[d] = true;
            }
        }
        let final_residual = prep.residual(system, rows, &b)?;
        rec.record(1, final_residual, &b, None);
        let converged = final_residual <= params.tolerance;
        let info = rec.finish("direct", &prep, system, converged, final_residual, None);
        checked_solution(&prep, params, b, info)
    }
}
