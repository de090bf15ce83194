//! Conjugate gradient on the area-symmetrized system. Multiplying row i of
//! B - rho F B = E by A_i / rho_i gives
//! (diag(A_i / rho_i) - [A_i F_ij]) B = [A_i E_i / rho_i], and by
//! reciprocity A_i F_ij = A_j F_ji the matrix is symmetric; it is positive
//! definite when rho < 1 and rows sum to at most 1 (strict diagonal
//! dominance). Hemicube rows are not exactly reciprocal, so the coupling is
//! averaged first, W_ij = (A_i F_ij + A_j F_ji) / 2: CG solves that
//! averaged system (identical to the given one when the rows are
//! reciprocal; `final_residual` shows any difference).
//!
//! Per channel, a patch with rho = 0 is eliminated (B = E there; its
//! coupling moves to the right-hand side). Reflectivity 1 is refused: the
//! diagonal A_i / rho_i - sum W_ij loses its margin and a closed system is
//! singular. The three channels run as three CG recurrences sharing one
//! pass over W per iteration (rayon-parallel), with the diagonal as
//! preconditioner. The residual recorded is the recurrence residual mapped
//! back to the B form, rho_i r_i / A_i; at the end the true residual is
//! recomputed and CG restarted from it if rounding drifted.
//!
//! Memory: W is assembled once from the rows (u32 columns, f64 values, both
//! triangles), about 1.5 to 2 times the f32 matrix.

use super::{
    checked_solution, max_or_nan, Observer, Prefetcher, Prepared, Recorder, Solution, SolveError,
    SolveParams, Solver,
};
use crate::matrix::RowSource;
use crate::scene::Rgb;
use rayon::prelude::*;

/// Conjugate gradient (diagonally preconditioned) on the symmetrized system.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ConjugateGradient;

/// The symmetric coupling W (full storage) and its diagonal.
struct Symmetric {
    offsets: Vec<usize>,
    columns: Vec<u32>,
    values: Vec<f64>,
}

/// Reads the rows of reflecting patches and builds W.
fn build_symmetric(
    system: &super::RadiositySystem,
    rows: &mut dyn RowSource,
    prep: &Prepared,
) -> Result<Symmetric, SolveError> {
    let n = system.patch_count();
    // P_ij = A_i F_ij for reflecting rows.
    let mut p_off = vec![0usize; n + 1];
    let mut p_col: Vec<u32> = Vec::new();
    let mut p_val: Vec<f64> = Vec::new();
    let mut prefetch = Prefetcher::new(&prep.reflects);
    let assembled = rows.as_csr().is_some();
    for i in 0..n {
        if prep.reflects[i] {
            let row = if assembled {
                rows.row(i)?
            } else {
                prefetch.row(rows, i)?
            };
            let a = system.area[i] * row.scale;
            p_col.extend_from_slice(row.senders);
            p_val.extend(row.factors.iter().map(|&f| a * f as f64));
        }
        p_off[i + 1] = p_col.len();
    }
    // Transpose by counting.
    let mut t_off = vec![0usize; n + 1];
    for &j in &p_col {
        t_off[j as usize + 1] += 1;
    }
    for i in 0..n {
        t_off[i + 1] += t_off[i];
    }
    let mut fill = t_off.clone();
    let mut t_col = vec![0u32; p_col.len()];
    let mut t_val = vec![0.0f64; p_col.len()];
    for i in 0..n {
        for k in p_off[i]..p_off[i + 1] {
            let j = p_col[k] as usize;
            t_col[fill[j]] = i as u32;
            t_val[fill[j]] = p_val[k];
            fill[j] += 1;
        }
    }
    drop(fill);
    // Merge P and P^T row by row (both sorted by column).
    let mut offsets = Vec::with_capacity(n + 1);
    let mut columns = Vec::with_capacity(p_col.len());
    let mut values = Vec::with_capacity(p_col.len());
    offsets.push(0);
    for i in 0..n {
        if prep.reflects[i] {
            let (mut a, a_end) = (p_off[i], p_off[i + 1]);
            let (mut b, b_end) = (t_off[i], t_off[i + 1]);
            while a < a_end || b < b_end {
                let ca = if a < a_end { p_col[a] } else { u32::MAX };
                let cb = if b < b_end { t_col[b] } else { u32::MAX };
                let j = ca.min(cb);
                let pv = if ca == j { p_val[a] } else { 0.0 };
                let tv = if cb == j { t_val[b] } else { 0.0 };
                if ca == j {
                    a += 1;
                }
                if cb == j {
                    b += 1;
                }
                // Average where both rows exist; a non-reflecting j has no
                // row, and its coupling only feeds the right-hand side.
                let w = if prep.reflects[j as usize] {
                    0.5 * (pv + tv)
                } else {
                    pv
                };
                if w != 0.0 {
                    columns.push(j);
                    values.push(w);
                }
            }
        }
        offsets.push(columns.len());
    }
    Ok(Symmetric {
        offsets,
        columns,
        values,
    })
}

type V3 = [f64; 3];

impl Solver for ConjugateGradient {
    fn name(&self) -> &'static str {
        "cg"
    }

    fn solve(
        &self,
        system: &super::RadiositySystem,
        rows: &mut dyn RowSource,
        params: &SolveParams,
        observer: &mut Observer,
    ) -> Result<Solution, SolveError> {
        let prep = Prepared::new(system, rows, params)?;
        for (i, rho) in system.reflectivity.iter().enumerate() {
            for c in 0..3 {
                if prep.active[c] && rho[c] >= 1.0 {
                    return Err(SolveError::ReflectivityOne {
                        method: "cg",
                        patch: i,
                        channel: c,
                        value: rho[c],
                    });
                }
            }
        }
        let n = system.patch_count();
        let mut rec = Recorder::new(params, observer);
        let mut b_out = prep.start(system);
        if !prep.active.iter().any(|&a| a) {
            let fr = prep.residual(system, rows, &b_out)?;
            let info = rec.finish("cg", &prep, system, true, fr, None);
            return Ok(Solution {
                radiosity: b_out,
                info,
            });
        }
        let w = build_symmetric(system, rows, &prep)?;
        // act[i][c]: B_ic is an unknown.
        let act: Vec<[bool; 3]> = system
            .reflectivity
            .iter()
            .map(|r| [0, 1, 2].map(|c| prep.active[c] && r[c] > 0.0))
            .collect();
        // A_i / rho_ic, the preconditioner (diagonal of S) and the
        // right-hand side.
        let mut a_over_rho = vec![[0.0f64; 3]; n];
        let mut inv_diag = vec![[0.0f64; 3]; n];
        let mut rhs = vec![[0.0f64; 3]; n];
        for i in 0..n {
            let mut wii = 0.0;
            let mut fixed = [0.0f64; 3];
            for k in w.offsets[i]..w.offsets[i + 1] {
                let j = w.columns[k] as usize;
                if j == i {
                    wii = w.values[k];
                }
                for c in 0..3 {
                    if !act[j][c] {
                        fixed[c] += w.values[k] * system.emission[j][c];
                    }
                }
            }
            for c in 0..3 {
                if act[i][c] {
                    let rho = system.reflectivity[i][c];
                    a_over_rho[i][c] = system.area[i] / rho;
                    let d = a_over_rho[i][c] - wii;
                    if d.is_nan() || d <= 0.0 {
                        return Err(SolveError::Breakdown {
                            method: "cg",
                            reason: format!(
                                "diagonal of patch {i} is {d} (self form factor too large)"
                            ),
                        });
                    }
                    inv_diag[i][c] = 1.0 / d;
                    rhs[i][c] = system.area[i] * system.emission[i][c] / rho + fixed[c];
                }
            }
        }
        // Scale of the B-form residual rho_i r_i / A_i.
        let res_scale: Vec<V3> = (0..n)
            .map(|i| {
                [0, 1, 2].map(|c| {
                    if act[i][c] {
                        prep.inv_max_e[c] / a_over_rho[i][c]
                    } else {
                        0.0
                    }
                })
            })
            .collect();
        let mut x: Vec<V3> = (0..n)
            .map(|i| [0, 1, 2].map(|c| if act[i][c] { b_out[i][c] } else { 0.0 }))
            .collect();
        let mut r = vec![[0.0f64; 3]; n];
        let mut z = vec![[0.0f64; 3]; n];
        let mut p = vec![[0.0f64; 3]; n];
        let mut q = vec![[0.0f64; 3]; n];
        let ctx = Context {
            w: &w,
            act: &act,
            a_over_rho: &a_over_rho,
        };
        let true_residual = |x: &[V3], r: &mut [V3]| {
            ctx.matvec(x, r);
            r.par_iter_mut().zip(&rhs).for_each(|(ri, bi)| {
                for c in 0..3 {
                    ri[c] = bi[c] - ri[c];
                }
            });
        };
        let channel_residual = |r: &[V3]| -> V3 {
            r.par_iter()
                .zip(&res_scale)
                .map(|(ri, si)| [0, 1, 2].map(|c| (ri[c] * si[c]).abs()))
                .reduce(
                    || [0.0; 3],
                    |a, b| [0, 1, 2].map(|c| max_or_nan(a[c], b[c])),
                )
        };
        // z = M^-1 r, p = z (+ beta p); returns <r, z> per channel.
        let precondition = |r: &[V3], z: &mut [V3]| -> V3 {
            z.par_iter_mut()
                .zip(r)
                .zip(&inv_diag)
                .map(|((zi, ri), di)| {
                    let mut rz = [0.0; 3];
                    for c in 0..3 {
                        zi[c] = ri[c] * di[c];
                        rz[c] = ri[c] * zi[c];
                    }
                    rz
                })
                .reduce(|| [0.0; 3], add3)
        };
        let tol = params.tolerance;
        true_residual(&x, &mut r);
        let mut res_c = channel_residual(&r);
        // Written so that a NaN residual stays live (not converged).
        let mut live = [0, 1, 2].map(|c| prep.active[c] && (res_c[c] > tol || res_c[c].is_nan()));
        let mut rz = precondition(&r, &mut z);
        p.copy_from_slice(&z);
        let mut iteration = 0;
        let mut restarts = 0;
        let mut converged = !live.iter().any(|&l| l);
        while !converged && iteration < params.max_iterations {
            iteration += 1;
            ctx.matvec(&p, &mut q);
            let pq = p
                .par_iter()
                .zip(&q)
                .map(|(pi, qi)| [0, 1, 2].map(|c| pi[c] * qi[c]))
                .reduce(|| [0.0; 3], add3);
            let mut alpha = [0.0; 3];
            for c in 0..3 {
                if live[c] {
                    if pq[c].is_nan() || pq[c] <= 0.0 || !rz[c].is_finite() {
                        return Err(SolveError::Breakdown {
                            method: "cg",
                            reason: format!(
                                "p.Sp = {} in the {} channel: the symmetrized system is not positive definite (rows summing above 1?)",
                                pq[c],
                                ["red", "green", "blue"][c]
                            ),
                        });
                    }
                    alpha[c] = rz[c] / pq[c];
                }
            }
            x.par_iter_mut()
                .zip(r.par_iter_mut())
                .zip(p.par_iter().zip(&q))
                .for_each(|((xi, ri), (pi, qi))| {
                    for c in 0..3 {
                        xi[c] += alpha[c] * pi[c];
                        ri[c] -= alpha[c] * qi[c];
                    }
                });
            res_c = channel_residual(&r);
            for c in 0..3 {
                if live[c] && res_c[c] <= tol {
                    live[c] = false;
                }
            }
            if !live.iter().any(|&l| l) {
                // Confirm with the true residual; restart where rounding drifted.
                true_residual(&x, &mut r);
                res_c = channel_residual(&r);
                live = [0, 1, 2].map(|c| prep.active[c] && (res_c[c] > tol || res_c[c].is_nan()));
                if !live.iter().any(|&l| l) || restarts >= 8 {
                    converged = !live.iter().any(|&l| l);
                } else {
                    restarts += 1;
                    rz = precondition(&r, &mut z);
                    p.copy_from_slice(&z);
                }
            } else {
                let rz_new = precondition(&r, &mut z);
                let mut beta = [0.0; 3];
                for c in 0..3 {
                    if live[c] {
                        beta[c] = rz_new[c] / rz[c];
                    }
                }
                rz = rz_new;
                p.par_iter_mut().zip(&z).for_each(|(pi, zi)| {
                    for c in 0..3 {
                        pi[c] = if live[c] {
                            zi[c] + beta[c] * pi[c]
                        } else {
                            0.0
                        };
                    }
                });
            }
            write_back(&x, &act, &mut b_out);
            let residual = res_c.iter().copied().fold(0.0, max_or_nan);
            if rec.record(iteration, residual, &b_out, None) {
                break;
            }
        }
        write_back(&x, &act, &mut b_out);
        let final_residual = prep.residual(system, rows, &b_out)?;
        let info = rec.finish("cg", &prep, system, converged, final_residual, None);
        checked_solution(&prep, params, b_out, info)
    }
}

fn add3(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn write_back(x: &[V3], act: &[[bool; 3]], b: &mut [Rgb]) {
    for i in 0..x.len() {
        for c in 0..3 {
            if act[i][c] {
                b[i][c] = x[i][c];
            }
        }
    }
}

struct Context<'a> {
    w: &'a Symmetric,
    act: &'a [[bool; 3]],
    a_over_rho: &'a [V3],
}

impl Context<'_> {
    /// out = S v on the unknowns (v must be 0 elsewhere).
    fn matvec(&self, v: &[V3], out: &mut [V3]) {
        let w = self.w;
        out.par_chunks_mut(512).enumerate().for_each(|(chunk, o)| {
            for (k, oi) in o.iter_mut().enumerate() {
                let i = chunk * 512 + k;
                let mut acc = [0.0f64; 3];
                for t in w.offsets[i]..w.offsets[i + 1] {
                    let vj = &v[w.columns[t] as usize];
                    let wv = w.values[t];
                    acc[0] += wv * vj[0];
                    acc[1] += wv * vj[1];
                    acc[2] += wv * vj[2];
                }
                for c in 0..3 {
                    oi[c] = if self.act[i][c] {
                        self.a_over_rho[i][c] * v[i][c] - acc[c]
                    } else {
                        0.0
                    };
                }
            }
        });
    }
}
