//! Gauss-Seidel and successive over-relaxation: sweep the patches in order,
//! updating B_i in place from the newest values,
//! B_i += omega (E_i + rho_i sum_j F_ij B_j - B_i). Gauss-Seidel is
//! omega = 1. The sweep is sequential by nature, so it runs on one thread,
//! on an assembled matrix or on a cache (rows prefetched in batches).
//!
//! Residual without an extra pass: with d_i the update direction of row i
//! and dB_j the changes of the sweep, the residual after the sweep is
//! r_i = (1 - omega) d_i + rho_i sum_{j >= i} F_ij dB_j, so
//! |1 - omega| max|d| + max(rho_i sum_j F_ij) max|dB| bounds it. The history
//! records this rigorous bound.

use super::{
    checked_solution, max_or_nan, Observer, Prefetcher, Prepared, Recorder, Solution, SolveError,
    SolveParams, Solver,
};
use crate::matrix::RowSource;

/// The default relaxation factor of [`Sor`]. Measured on 400-patch random
/// rooms (sweeps to 1e-6): open, rho 0.3 to 0.95: best 1.1 (7 against 9
/// for Gauss-Seidel), 10 at 1.2, worse above; closed, rho 0.9: 39 at 1.2,
/// best 1.5 (21), against 57; closed, rho 0.999: 4028 at 1.2 against 5764,
/// falling to 345 at 1.9. 1.2 never loses much and always helps at high
/// reflectivity; raise it for nearly closed scenes.
pub const DEFAULT_OMEGA: f64 = 1.2;

/// Gauss-Seidel (SOR with omega = 1).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GaussSeidel;

/// Successive over-relaxation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sor {
    /// Relaxation factor omega, in (0, 2).
    pub omega: f64,
}

impl Default for Sor {
    fn default() -> Self {
        Sor {
            omega: DEFAULT_OMEGA,
        }
    }
}

impl Solver for GaussSeidel {
    fn name(&self) -> &'static str {
        "gauss-seidel"
    }

    fn solve(
        &self,
        system: &super::RadiositySystem,
        rows: &mut dyn RowSource,
        params: &SolveParams,
        observer: &mut Observer,
    ) -> Result<Solution, SolveError> {
        relaxed_sweeps("gauss-seidel", 1.0, system, rows, params, observer)
    }
}

impl Solver for Sor {
    fn name(&self) -> &'static str {
        "sor"
    }

    fn solve(
        &self,
        system: &super::RadiositySystem,
        rows: &mut dyn RowSource,
        params: &SolveParams,
        observer: &mut Observer,
    ) -> Result<Solution, SolveError> {
        if !(self.omega > 0.0 && self.omega < 2.0) {
            return Err(SolveError::InvalidParameter(format!(
                "SOR relaxation factor must be in (0, 2), got {}",
                self.omega
            )));
        }
        relaxed_sweeps("sor", self.omega, system, rows, params, observer)
    }
}

fn relaxed_sweeps(
    method: &'static str,
    omega: f64,
    system: &super::RadiositySystem,
    rows: &mut dyn RowSource,
    params: &SolveParams,
    observer: &mut Observer,
) -> Result<Solution, SolveError> {
    let prep = Prepared::new(system, rows, params)?;
    let n = system.patch_count();
    let mut rec = Recorder::new(params, observer);
    let mut b = prep.start(system);
    let mut prefetch = Prefetcher::new(&prep.reflects);
    let assembled = rows.as_csr().is_some();
    let any_active = prep.active.iter().any(|&a| a);
    let mut converged = !any_active;
    let mut iteration = 0;
    while iteration < params.max_iterations && any_active {
        iteration += 1;
        prefetch.reset();
        let mut max_d = 0.0f64;
        let mut max_delta = 0.0f64;
        let mut contraction = 0.0f64;
        for i in 0..n {
            if !prep.reflects[i] {
                continue;
            }
            let (g, sum) = if assembled {
                rows.row(i)?.gather_sum(&b)
            } else {
                prefetch.row(rows, i)?.gather_sum(&b)
            };
            let e = system.emission[i];
            let rho = system.reflectivity[i];
            let mut d = [0.0; 3];
            let bi = &mut b[i];
            for c in 0..3 {
                if prep.active[c] && rho[c] > 0.0 {
                    d[c] = e[c] + rho[c] * g[c] - bi[c];
                    bi[c] += omega * d[c];
                    contraction = max_or_nan(contraction, rho[c] * sum);
                }
            }
            let nd = prep.norm(d);
            max_d = max_or_nan(max_d, nd);
            max_delta = max_or_nan(max_delta, omega * nd);
        }
        let bound = (1.0 - omega).abs() * max_d + contraction * max_delta;
        let stop = rec.record(iteration, bound, &b, None);
        if bound <= params.tolerance {
            converged = true;
            break;
        }
        if stop {
            break;
        }
    }
    let final_residual = prep.residual(system, rows, &b)?;
    let info = rec.finish(
        method,
        &prep,
        system,
        converged || final_residual <= params.tolerance,
        final_residual,
        None,
    );
    checked_solution(&prep, params, b, info)
}
