//! Jacobi iteration B^(k+1) = E + rho F B^(k), the gathering method of the
//! 2007 program. Each sweep reads B^(k) only, so on an assembled matrix the
//! rows are spread over threads with rayon; on a cache it sweeps in order,
//! prefetching rows in batches.
//!
//! The residual comes free: B^(k+1) - B^(k) is the residual of B^(k), and
//! the residual of B^(k+1) is rho F times it, so
//! max_i rho_i sum_j F_ij times that bounds the new residual. The history
//! records this rigorous bound. With `steps: Some(S)` exactly S sweeps are
//! done from the starting vector (from B^(0) = E that is
//! sum_{k=0..S} (rho F)^k E), tolerance or not, as the 2007 program did.

use super::{
    checked_solution, max_or_nan, Observer, Prefetcher, Prepared, Recorder, Solution, SolveError,
    SolveParams, Solver,
};
use crate::matrix::RowSource;
use crate::scene::Rgb;
use rayon::prelude::*;

/// The Jacobi method.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Jacobi {
    /// Do exactly this many sweeps (the 2007 `--steps`), ignoring the
    /// tolerance for stopping (the result still says whether it was met).
    pub steps: Option<usize>,
}

/// One sweep's outcome: residual of the old iterate and max rho * row sum.
#[derive(Clone, Copy)]
struct Sweep {
    change: f64,
    contraction: f64,
}

impl Sweep {
    fn merge(a: Sweep, b: Sweep) -> Sweep {
        Sweep {
            change: max_or_nan(a.change, b.change),
            contraction: max_or_nan(a.contraction, b.contraction),
        }
    }
}

#[inline]
fn update(
    prep: &Prepared,
    e: Rgb,
    rho: Rgb,
    g: Rgb,
    row_sum: f64,
    old: Rgb,
    new: &mut Rgb,
) -> Sweep {
    let mut d = [0.0; 3];
    let mut contraction = 0.0f64;
    for c in 0..3 {
        if prep.active[c] {
            let v = e[c] + rho[c] * g[c];
            d[c] = v - old[c];
            new[c] = v;
            contraction = max_or_nan(contraction, rho[c] * row_sum);
        }
    }
    Sweep {
        change: prep.norm(d),
        contraction,
    }
}

impl Solver for Jacobi {
    fn name(&self) -> &'static str {
        "jacobi"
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
        let mut rec = Recorder::new(params, observer);
        let mut b = prep.start(system);
        let mut next = b.clone();
        let max_iter = self.steps.unwrap_or(params.max_iterations);
        let mut converged = false;
        let mut prefetch = Prefetcher::new(&prep.reflects);
        let any_active = prep.active.iter().any(|&a| a);
        let mut iteration = 0;
        if !any_active {
            converged = true;
        }
        while iteration < max_iter && any_active {
            iteration += 1;
            let sweep = if let Some(csr) = rows.as_csr() {
                let (old, prep_ref) = (&b, &prep);
                next.par_chunks_mut(512)
                    .enumerate()
                    .map(|(chunk, out)| {
                        let mut s = Sweep {
                            change: 0.0,
                            contraction: 0.0,
                        };
                        for (k, new) in out.iter_mut().enumerate() {
                            let i = chunk * 512 + k;
                            if !prep_ref.reflects[i] {
                                continue;
                            }
                            let (g, sum) = csr.row_view(i).gather_sum(old);
                            let u = update(
                                prep_ref,
                                system.emission[i],
                                system.reflectivity[i],
                                g,
                                sum,
                                old[i],
                                new,
                            );
                            s = Sweep::merge(s, u);
                        }
                        s
                    })
                    .reduce(
                        || Sweep {
                            change: 0.0,
                            contraction: 0.0,
                        },
                        Sweep::merge,
                    )
            } else {
                prefetch.reset();
                let mut s = Sweep {
                    change: 0.0,
                    contraction: 0.0,
                };
                for i in 0..n {
                    if !prep.reflects[i] {
                        continue;
                    }
                    let (g, sum) = prefetch.row(rows, i)?.gather_sum(&b);
                    let u = update(
                        &prep,
                        system.emission[i],
                        system.reflectivity[i],
                        g,
                        sum,
                        b[i],
                        &mut next[i],
                    );
                    s = Sweep::merge(s, u);
                }
                s
            };
            std::mem::swap(&mut b, &mut next);
            let bound = sweep.change * sweep.contraction;
            let stop = rec.record(iteration, bound, &b, None);
            if bound <= params.tolerance {
                converged = true;
                if self.steps.is_none() {
                    break;
                }
            } else {
                converged = false;
            }
            if stop {
                break;
            }
        }
        let final_residual = prep.residual(system, rows, &b)?;
        let info = rec.finish(
            "jacobi",
            &prep,
            system,
            converged || final_residual <= params.tolerance,
            final_residual,
            None,
        );
        checked_solution(&prep, params, b, info)
    }
}
