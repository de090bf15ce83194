//! Making a form-factor matrix reciprocal (A_i F_ij = A_j F_ji) and, for a
//! closed scene, closed (every row summing to 1) at the same time.
//!
//! Why: hemicube rows are not reciprocal (at the default 64 pixels the
//! area-weighted relative error of A_i F_ij against A_j F_ji is about 6 to
//! 7 % per pair) and their row sums miss 1 by up to a few 1e-4. Row closure
//! alone ([`CompactCsr::close_rows`]) makes the gathering methods exact in a
//! furnace, but conjugate gradients average A_i F_ij with A_j F_ji and
//! progressive shooting takes its columns from rows by reciprocity, so for
//! them a furnace is exact only when the matrix is reciprocal AND closed; near
//! rho = 1 any column-sum error is amplified by 1/(1 - rho).
//!
//! How ([`make_reciprocal`]): first the area-weighted coupling is averaged,
//! S = (A F + (A F)^T) / 2, on the union of the two sparsity patterns (rows
//! merged in sorted order). S is symmetric, but its row sums are no longer
//! exactly A_i. For a closed scene it is then balanced symmetrically: a
//! positive diagonal D is found such that every row of D S D sums to A_i,
//! by Newton's method on x_i (S x)_i = A_i (the symmetric form of Knight and
//! Ruiz, 2013: with the step written as x dz the Newton system
//! (diag(x S x) + X S X) dz = A - x S x is symmetric positive semi-definite
//! and is solved by diagonally preconditioned conjugate gradients), in f64,
//! to a relative row-sum error of 1e-12. The result is
//! F'_ij = d_i S_ij d_j / A_i, stored in f32 with an f64 row scale that puts
//! each closed row sum back to exactly 1 (so f32 rounding, about 6e-8 per
//! factor, is the only reciprocity error left).
//!
//! Rows that do not exist (patches without reflectivity get no row) stay
//! empty: nothing can be averaged with them. A factor F_ij towards such a
//! patch j keeps its engine value (A_i F_ij enters S unaveraged) and is
//! scaled by d_i only (d_j is fixed at 1), so it still counts towards the
//! closure of row i. The same holds for rows that are not closed (their sum
//! is not within the closure tolerance of 1, or no closure was asked for):
//! their d is fixed at 1, they are averaged but not balanced.

use super::{CompactCsr, MatrixError};
use rayon::prelude::*;

/// What [`make_reciprocal`] is asked to do.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct ReciprocityOptions {
    /// `None`: only average (S / A_i, rows not balanced). `Some(t)`: rows
    /// whose sum is within `t` of 1 are balanced to sum exactly 1 (the
    /// closure test of [`CompactCsr::close_rows`]).
    pub close_tolerance: Option<f64>,
    /// The balancing stops when every balanced row sums to 1 within this
    /// (relative, f64, before f32 storage).
    pub balance_tolerance: f64,
    /// Newton steps at most.
    pub max_newton_steps: usize,
    /// Conjugate-gradient steps per Newton step at most.
    pub max_inner_steps: usize,
}

impl Default for ReciprocityOptions {
    fn default() -> Self {
        ReciprocityOptions {
            close_tolerance: None,
            balance_tolerance: 1e-12,
            max_newton_steps: 50,
            max_inner_steps: 1000,
        }
    }
}

with_setters!(ReciprocityOptions {
    with_close_tolerance => close_tolerance: Option<f64>,
    with_balance_tolerance => balance_tolerance: f64,
    with_max_newton_steps => max_newton_steps: usize,
    with_max_inner_steps => max_inner_steps: usize,
});

impl ReciprocityOptions {
    /// The options for a closed scene: rows within `tolerance` of 1 are
    /// balanced.
    pub fn closed(tolerance: f64) -> ReciprocityOptions {
        ReciprocityOptions {
            close_tolerance: Some(tolerance),
            ..ReciprocityOptions::default()
        }
    }
}

/// What [`make_reciprocal`] changed.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[non_exhaustive]
pub struct ReciprocityReport {
    /// Rows with at least one factor.
    pub rows: usize,
    /// Rows without factors (left empty).
    pub empty_rows: usize,
    /// Rows balanced to sum exactly 1.
    pub closed_rows: usize,
    /// Non-empty rows averaged but not balanced (not closable, or no
    /// closure asked for).
    pub open_rows: usize,
    /// Stored factors before.
    pub nnz_before: usize,
    /// Stored factors after (union pattern).
    pub nnz_after: usize,
    /// Factors that were absent (F_ij = 0) and now exist because F_ji did.
    pub added_entries: usize,
    /// Area-weighted reciprocity error before ([`reciprocity_error`]).
    pub reciprocity_error_before: f64,
    /// The same after (f32 rounding only).
    pub reciprocity_error_after: f64,
    /// Largest |row sum - 1| of the balanced rows before.
    pub max_row_sum_error_before: f64,
    /// The same after, effective (row scale applied) in f64.
    pub max_row_sum_error_after: f64,
    /// Largest |F'_ij - F_ij| / F_ij over the factors that existed.
    pub max_relative_change: f64,
    /// Root mean square of the same.
    pub rms_relative_change: f64,
    /// sum_ij A_i |F'_ij - F_ij| / sum_ij A_i F_ij: the share of the power
    /// exchanged that moved.
    pub moved_mass: f64,
    /// Newton steps of the balancing.
    pub newton_steps: usize,
    /// Conjugate-gradient steps inside them, in all.
    pub inner_steps: usize,
    /// max_i |d_i (S d)_i - A_i| / A_i reached (0 when nothing is balanced).
    pub balance_residual: f64,
    /// Whether the balancing reached `balance_tolerance` (true when nothing
    /// is balanced). When false the rows are still closed exactly by their
    /// scale, but reciprocity holds only to about `balance_residual`.
    pub converged: bool,
}

/// The reciprocal (and possibly closed) matrix and what changed.
#[derive(Clone, Debug, PartialEq)]
pub struct ReciprocalMatrix {
    /// F', the same size as F.
    pub matrix: CompactCsr,
    /// What changed.
    pub report: ReciprocityReport,
}

/// What can be wrong with the input of [`make_reciprocal`].
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReciprocityError {
    /// One area per patch is needed.
    #[error("{areas} patch areas for a {patches}-patch form-factor matrix")]
    AreaCount {
        /// Areas given.
        areas: usize,
        /// Patches of the matrix.
        patches: usize,
    },
    /// Areas must be finite and positive.
    #[error("patch {patch} has area {area} (must be finite and > 0)")]
    InvalidArea {
        /// The patch.
        patch: usize,
        /// Its area.
        area: f64,
    },
    /// An option out of range.
    #[error("invalid reciprocity option: {0}")]
    InvalidOption(String),
    /// The result broke a matrix invariant (should not happen).
    #[error(transparent)]
    Matrix(#[from] MatrixError),
}

/// The area-weighted relative reciprocity error of `f` (row scales
/// applied): sum |A_i F_ij - A_j F_ji| / sum (A_i F_ij + A_j F_ji) over the
/// pairs whose two rows both exist (an empty row is one never computed).
/// 0 for a matrix without such pairs.
pub fn reciprocity_error(f: &CompactCsr, areas: &[f64]) -> Result<f64, ReciprocityError> {
    check_areas(f, areas)?;
    Ok(reciprocity_error_unchecked(f, areas))
}

fn reciprocity_error_unchecked(f: &CompactCsr, areas: &[f64]) -> f64 {
    let n = f.patch_count();
    let has_row: Vec<bool> = (0..n).map(|i| !f.row_view(i).senders.is_empty()).collect();
    let factor = |i: usize, j: usize| -> f64 {
        let v = f.row_view(i);
        v.senders
            .binary_search(&(j as u32))
            .map(|k| v.factors[k] as f64 * v.scale)
            .unwrap_or(0.0)
    };
    let (diff, total) = (0..n)
        .into_par_iter()
        .with_min_len(64)
        .map(|i| {
            let v = f.row_view(i);
            let (mut diff, mut total) = (0.0, 0.0);
            for (&j, &fij) in v.senders.iter().zip(v.factors) {
                let j = j as usize;
                if !has_row[j] {
                    continue;
                }
                let gij = areas[i] * fij as f64 * v.scale;
                if j > i {
                    let gji = areas[j] * factor(j, i);
                    diff += (gij - gji).abs();
                    total += gij + gji;
                } else if j < i && factor(j, i) == 0.0 {
                    // Seen only from i's side: counted here, once.
                    diff += gij;
                    total += gij;
                }
            }
            (diff, total)
        })
        .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    if total > 0.0 {
        diff / total
    } else {
        0.0
    }
}

fn check_areas(f: &CompactCsr, areas: &[f64]) -> Result<(), ReciprocityError> {
    if areas.len() != f.patch_count() {
        return Err(ReciprocityError::AreaCount {
            areas: areas.len(),
            patches: f.patch_count(),
        });
    }
    if let Some((patch, &area)) = areas
        .iter()
        .enumerate()
        .find(|(_, a)| !a.is_finite() || **a <= 0.0)
    {
        return Err(ReciprocityError::InvalidArea { patch, area });
    }
    Ok(())
}

/// The symmetric coupling S in CSR form, f32 values (exactly symmetric:
/// both halves are rounded from the same f64 average).
struct Coupling {
    offsets: Vec<usize>,
    columns: Vec<u32>,
    values: Vec<f32>,
}

impl Coupling {
    /// out_i = sum_j S_ij v_j for every row (rayon).
    fn multiply(&self, v: &[f64], out: &mut [f64]) {
        out.par_iter_mut()
            .enumerate()
            .with_min_len(64)
            .for_each(|(i, o)| {
                let mut acc = 0.0;
                for k in self.offsets[i]..self.offsets[i + 1] {
                    acc += self.values[k] as f64 * v[self.columns[k] as usize];
                }
                *o = acc;
            });
    }

    fn diagonal(&self, i: usize) -> f64 {
        let cols = &self.columns[self.offsets[i]..self.offsets[i + 1]];
        cols.binary_search(&(i as u32))
            .map(|k| self.values[self.offsets[i] + k] as f64)
            .unwrap_or(0.0)
    }
}

/// S = (A F + (A F)^T) / 2 on the union pattern, averaged only where both
/// rows exist; rows without factors stay empty.
fn average(f: &CompactCsr, areas: &[f64], has_row: &[bool]) -> Coupling {
    let n = f.patch_count();
    let (f_off, f_col, f_val) = f.parts();
    let scales = f.row_scales();
    // The transpose of F's pattern, pointing back at F's entries.
    let mut t_off = vec![0usize; n + 1];
    for &j in f_col {
        t_off[j as usize + 1] += 1;
    }
    for i in 0..n {
        t_off[i + 1] += t_off[i];
    }
    let mut fill = t_off.clone();
    let mut t_row = vec![0u32; f_col.len()];
    let mut t_entry = vec![0usize; f_col.len()];
    for i in 0..n {
        for k in f_off[i]..f_off[i + 1] {
            let j = f_col[k] as usize;
            t_row[fill[j]] = i as u32;
            t_entry[fill[j]] = k;
            fill[j] += 1;
        }
    }
    drop(fill);
    let g = |i: usize, k: usize| areas[i] * scales[i] * f_val[k] as f64;
    let mut offsets = Vec::with_capacity(n + 1);
    let mut columns = Vec::with_capacity(f_col.len());
    let mut values = Vec::with_capacity(f_col.len());
    offsets.push(0);
    for i in 0..n {
        if has_row[i] {
            let (mut a, a_end) = (f_off[i], f_off[i + 1]);
            let (mut b, b_end) = (t_off[i], t_off[i + 1]);
            while a < a_end || b < b_end {
                let ca = if a < a_end { f_col[a] } else { u32::MAX };
                let cb = if b < b_end { t_row[b] } else { u32::MAX };
                let j = ca.min(cb);
                let gij = if ca == j { g(i, a) } else { 0.0 };
                let gji = if cb == j {
                    g(j as usize, t_entry[b])
                } else {
                    0.0
                };
                if ca == j {
                    a += 1;
                }
                if cb == j {
                    b += 1;
                }
                // Row j exists whenever gji came from it; an empty row j
                // leaves A_i F_ij unaveraged.
                let s = if has_row[j as usize] {
                    0.5 * (gij + gji)
                } else {
                    gij
                };
                let s = s as f32;
                if s > 0.0 {
                    columns.push(j);
                    values.push(s);
                }
            }
        }
        offsets.push(columns.len());
    }
    Coupling {
        offsets,
        columns,
        values,
    }
}

/// How the balancing went.
struct Balance {
    d: Vec<f64>,
    newton_steps: usize,
    inner_steps: usize,
    residual: f64,
    converged: bool,
}

/// Finds d (d_j = 1 where `free[j]` is false) with d_i (S d)_i = A_i for
/// every free i, by Newton's method with the step d dz, dz solved by
/// preconditioned CG on (diag(d S d) + D S_ff D) dz = A - d S d.
fn balance(s: &Coupling, areas: &[f64], free: &[bool], options: &ReciprocityOptions) -> Balance {
    let n = areas.len();
    let mut d = vec![1.0f64; n];
    let mut sd = vec![0.0f64; n];
    let residual_of = |d: &[f64], sd: &[f64]| -> f64 {
        (0..n)
            .into_par_iter()
            .with_min_len(256)
            .filter(|&i| free[i])
            .map(|i| (d[i] * sd[i] - areas[i]).abs() / areas[i])
            .reduce(|| 0.0, f64::max)
    };
    s.multiply(&d, &mut sd);
    let mut residual = residual_of(&d, &sd);
    let mut result = Balance {
        d: Vec::new(),
        newton_steps: 0,
        inner_steps: 0,
        residual,
        converged: residual <= options.balance_tolerance,
    };
    if result.converged {
        result.d = d;
        return result;
    }
    let diag_s: Vec<f64> = (0..n)
        .map(|i| if free[i] { s.diagonal(i) } else { 0.0 })
        .collect();
    // CG work vectors, allocated once.
    let mut rhs = vec![0.0f64; n];
    let mut z = vec![0.0f64; n];
    let mut r = vec![0.0f64; n];
    let mut w = vec![0.0f64; n];
    let mut p = vec![0.0f64; n];
    let mut q = vec![0.0f64; n];
    let mut v = vec![0.0f64; n];
    let mut inv_m = vec![0.0f64; n];
    let mut trial = vec![0.0f64; n];
    let mut trial_sd = vec![0.0f64; n];
    while result.newton_steps < options.max_newton_steps {
        result.newton_steps += 1;
        for i in 0..n {
            if free[i] {
                rhs[i] = areas[i] - d[i] * sd[i];
                let m = d[i] * sd[i] + d[i] * d[i] * diag_s[i];
                inv_m[i] = if m > 0.0 { 1.0 / m } else { 0.0 };
            } else {
                rhs[i] = 0.0;
                inv_m[i] = 0.0;
            }
        }
        // Inexact Newton: the inner tolerance follows the outer residual,
        // so convergence stays quadratic near the solution.
        let eta = residual.clamp(1e-12, 0.1);
        let rhs_norm = rhs.iter().map(|x| x * x).sum::<f64>().sqrt();
        z.iter_mut().for_each(|x| *x = 0.0);
        r.copy_from_slice(&rhs);
        for i in 0..n {
            w[i] = r[i] * inv_m[i];
        }
        p.copy_from_slice(&w);
        let mut rw: f64 = r.iter().zip(&w).map(|(a, b)| a * b).sum();
        for _ in 0..options.max_inner_steps {
            let r_norm = r.iter().map(|x| x * x).sum::<f64>().sqrt();
            if r_norm <= eta * rhs_norm {
                break;
            }
            result.inner_steps += 1;
            // q = M p = d sd p + d S (d p) on the free entries.
            for j in 0..n {
                v[j] = if free[j] { d[j] * p[j] } else { 0.0 };
            }
            s.multiply(&v, &mut q);
            for i in 0..n {
                q[i] = if free[i] {
                    d[i] * sd[i] * p[i] + d[i] * q[i]
                } else {
                    0.0
                };
            }
            let pq: f64 = p.iter().zip(&q).map(|(a, b)| a * b).sum();
            if pq.is_nan() || pq <= 0.0 {
                break;
            }
            let alpha = rw / pq;
            for i in 0..n {
                z[i] += alpha * p[i];
                r[i] -= alpha * q[i];
                w[i] = r[i] * inv_m[i];
            }
            let rw_new: f64 = r.iter().zip(&w).map(|(a, b)| a * b).sum();
            let beta = rw_new / rw;
            rw = rw_new;
            for i in 0..n {
                p[i] = w[i] + beta * p[i];
            }
        }
        // d <- d (1 + theta z), keeping d positive, halving theta until the
        // residual falls.
        let most_negative = z.iter().copied().fold(0.0f64, f64::min);
        let mut theta = if most_negative < -0.5 {
            0.5 / -most_negative
        } else {
            1.0
        };
        let mut accepted = false;
        for _ in 0..30 {
            for i in 0..n {
                trial[i] = d[i] * (1.0 + theta * z[i]);
            }
            s.multiply(&trial, &mut trial_sd);
            let trial_residual = residual_of(&trial, &trial_sd);
            if trial_residual < residual {
                std::mem::swap(&mut d, &mut trial);
                std::mem::swap(&mut sd, &mut trial_sd);
                residual = trial_residual;
                accepted = true;
                break;
            }
            theta *= 0.5;
        }
        if !accepted || residual <= options.balance_tolerance {
            break;
        }
    }
    result.residual = residual;
    result.converged = residual <= options.balance_tolerance;
    result.d = d;
    result
}

/// Turns `f` (row scales applied) and the patch areas into a reciprocal
/// matrix F' = D S D / A with S = (A F + (A F)^T) / 2 on the union
/// pattern; with `options.close_tolerance` set, D balances every row whose
/// sum is within that tolerance of 1 to sum exactly 1 (f64, kept through
/// the row scale), otherwise D = I. Empty rows stay empty, and factors
/// towards their patches keep the engine's value up to d_i (see the module
/// notes). Memory: the transpose pattern (8 bytes per factor) and the union
/// pattern (8 bytes per factor of the result, up to twice the input's).
pub fn make_reciprocal(
    f: &CompactCsr,
    areas: &[f64],
    options: &ReciprocityOptions,
) -> Result<ReciprocalMatrix, ReciprocityError> {
    check_areas(f, areas)?;
    if let Some(t) = options.close_tolerance {
        if !t.is_finite() || t < 0.0 {
            return Err(ReciprocityError::InvalidOption(format!(
                "closure tolerance must be finite and >= 0, got {t}"
            )));
        }
    }
    if !options.balance_tolerance.is_finite() || options.balance_tolerance <= 0.0 {
        return Err(ReciprocityError::InvalidOption(format!(
            "balance tolerance must be finite and > 0, got {}",
            options.balance_tolerance
        )));
    }
    let n = f.patch_count();
    let has_row: Vec<bool> = (0..n).map(|i| !f.row_view(i).senders.is_empty()).collect();
    let row_sums = f.row_sums();
    let free: Vec<bool> = (0..n)
        .map(|i| {
            has_row[i]
                && options
                    .close_tolerance
                    .is_some_and(|t| row_sums[i] > 0.0 && (row_sums[i] - 1.0).abs() <= t)
        })
        .collect();
    let mut report = ReciprocityReport {
        rows: has_row.iter().filter(|&&h| h).count(),
        closed_rows: free.iter().filter(|&&c| c).count(),
        nnz_before: f.nnz(),
        reciprocity_error_before: reciprocity_error_unchecked(f, areas),
        max_row_sum_error_before: (0..n)
            .filter(|&i| free[i])
            .map(|i| (row_sums[i] - 1.0).abs())
            .fold(0.0, f64::max),
        ..ReciprocityReport::default()
    };
    report.empty_rows = n - report.rows;
    report.open_rows = report.rows - report.closed_rows;

    let s = average(f, areas, &has_row);
    let balanced = if report.closed_rows > 0 {
        balance(&s, areas, &free, options)
    } else {
        Balance {
            d: vec![1.0; n],
            newton_steps: 0,
            inner_steps: 0,
            residual: 0.0,
            converged: true,
        }
    };
    report.newton_steps = balanced.newton_steps;
    report.inner_steps = balanced.inner_steps;
    report.balance_residual = balanced.residual;
    report.converged = balanced.converged;
    let d = balanced.d;

    // F'_ij = d_i S_ij d_j / A_i, in place over S's values; the row scale
    // puts the f32 row sum back to its f64 value (exactly 1 when closed).
    let Coupling {
        offsets,
        columns,
        mut values,
    } = s;
    let mut scales = vec![1.0f64; n];
    let mut row_values: Vec<&mut [f32]> = Vec::with_capacity(n);
    let mut rest = &mut values[..];
    for i in 0..n {
        let (row, tail) = rest.split_at_mut(offsets[i + 1] - offsets[i]);
        row_values.push(row);
        rest = tail;
    }
    row_values
        .into_par_iter()
        .zip(scales.par_iter_mut())
        .enumerate()
        .with_min_len(64)
        .for_each(|(i, (row, scale))| {
            if row.is_empty() {
                return;
            }
            let start = offsets[i];
            let mut exact = 0.0f64;
            let mut stored = 0.0f64;
            for (k, value) in row.iter_mut().enumerate() {
                let j = columns[start + k] as usize;
                let fij = d[i] * *value as f64 * d[j] / areas[i];
                *value = fij as f32;
                exact += fij;
                stored += *value as f64;
            }
            let target = if free[i] { 1.0 } else { exact };
            if stored > 0.0 && target > 0.0 {
                *scale = target / stored;
            }
        });
    // Drop factors that rounded to zero.
    let mut out_offsets = Vec::with_capacity(n + 1);
    let mut out_columns = Vec::with_capacity(columns.len());
    out_offsets.push(0);
    let mut kept = 0usize;
    for i in 0..n {
        for k in offsets[i]..offsets[i + 1] {
            if values[k] > 0.0 {
                values[kept] = values[k];
                out_columns.push(columns[k]);
                kept += 1;
            }
        }
        out_offsets.push(kept);
    }
    values.truncate(kept);
    drop(columns);
    let mut matrix = CompactCsr::try_from_parts(n, out_offsets, out_columns, values)?;
    matrix.set_row_scales(scales)?;

    // What changed.
    let (mut max_change, mut sum_sq, mut changed) = (0.0f64, 0.0f64, 0usize);
    let (mut moved, mut total) = (0.0f64, 0.0f64);
    for i in 0..n {
        let old = f.row_view(i);
        let new = matrix.row_view(i);
        let (mut a, mut b) = (0, 0);
        while a < old.senders.len() || b < new.senders.len() {
            let ca = old.senders.get(a).copied().unwrap_or(u32::MAX);
            let cb = new.senders.get(b).copied().unwrap_or(u32::MAX);
            let j = ca.min(cb);
            let fo = if ca == j {
                old.factors[a] as f64 * old.scale
            } else {
                0.0
            };
            let fnew = if cb == j {
                new.factors[b] as f64 * new.scale
            } else {
                0.0
            };
            if ca == j {
                a += 1;
            }
            if cb == j {
                b += 1;
            }
            if fo > 0.0 {
                let rel = (fnew - fo).abs() / fo;
                max_change = max_change.max(rel);
                sum_sq += rel * rel;
                changed += 1;
            } else if fnew > 0.0 {
                report.added_entries += 1;
            }
            moved += areas[i] * (fnew - fo).abs();
            total += areas[i] * fo;
        }
    }
    report.nnz_after = matrix.nnz();
    report.max_relative_change = max_change;
    report.rms_relative_change = if changed > 0 {
        (sum_sq / changed as f64).sqrt()
    } else {
        0.0
    };
    report.moved_mass = if total > 0.0 { moved / total } else { 0.0 };
    report.reciprocity_error_after = reciprocity_error_unchecked(&matrix, areas);
    let sums_after = matrix.row_sums();
    report.max_row_sum_error_after = (0..n)
        .filter(|&i| free[i])
        .map(|i| (sums_after[i] - 1.0).abs())
        .fold(0.0, f64::max);
    Ok(ReciprocalMatrix { matrix, report })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matrix::synthetic::{random_reciprocal, RandomSystemShape, SplitMix64};

    fn dense(rows: &[&[f32]]) -> CompactCsr {
        let n = rows.len();
        let mut offsets = vec![0];
        let mut columns = Vec::new();
        let mut values = Vec::new();
        for row in rows {
            for (j, &v) in row.iter().enumerate() {
                if v != 0.0 {
                    columns.push(j as u32);
                    values.push(v);
                }
            }
            offsets.push(columns.len());
        }
        CompactCsr::try_from_parts(n, offsets, columns, values).unwrap()
    }

    fn effective(f: &CompactCsr, i: usize, j: usize) -> f64 {
        let v = f.row_view(i);
        v.senders
            .binary_search(&(j as u32))
            .map(|k| v.factors[k] as f64 * v.scale)
            .unwrap_or(0.0)
    }

    /// Largest |A_i F_ij - A_j F_ji| / max(A_i F_ij, A_j F_ji) over pairs
    /// whose rows both exist.
    fn worst_pair_error(f: &CompactCsr, areas: &[f64]) -> f64 {
        let n = f.patch_count();
        let mut worst = 0.0f64;
        for i in 0..n {
            for j in 0..n {
                if f.row_view(i).senders.is_empty() || f.row_view(j).senders.is_empty() {
                    continue;
                }
                let a = areas[i] * effective(f, i, j);
                let b = areas[j] * effective(f, j, i);
                if a.max(b) > 0.0 {
                    worst = worst.max((a - b).abs() / a.max(b));
                }
            }
        }
        worst
    }

    /// A closed, exactly reciprocal system perturbed by up to +-`noise`
    /// relative per factor (independently in F_ij and F_ji, like hemicube
    /// rows), some factors dropped on one side only, then closed again
    /// by the row scale as the engine's rows would be.
    fn perturbed_closed(n: usize, noise: f64, seed: u64) -> (Vec<f64>, CompactCsr) {
        let (areas, f) = random_reciprocal(RandomSystemShape {
            patches: n,
            nonzeros_per_row: 12,
            row_sum_range: (1.0, 1.0),
            local_fraction: 0.7,
            seed,
        });
        let mut rng = SplitMix64(seed ^ 0x5eed);
        let (offsets, columns, values) = f.parts();
        let mut new_columns = Vec::new();
        let mut new_values = Vec::new();
        let mut new_offsets = vec![0];
        for i in 0..n {
            for k in offsets[i]..offsets[i + 1] {
                // About 3% of the factors are missed from one side.
                if rng.next_f64() < 0.03 && offsets[i + 1] - offsets[i] > 2 {
                    continue;
                }
                new_columns.push(columns[k]);
                new_values.push((values[k] as f64 * (1.0 + rng.uniform(-noise, noise))) as f32);
            }
            new_offsets.push(new_columns.len());
        }
        let mut g = CompactCsr::try_from_parts(n, new_offsets, new_columns, new_values).unwrap();
        // Normalized like hemicube rows: every row within 1e-3 of 1 but
        // not closed exactly.
        let sums = g.row_sums();
        let (o, c, v) = g.parts();
        let v: Vec<f32> = (0..n)
            .flat_map(|i| {
                let target = 1.0 + rng.uniform(-3e-4, 3e-4);
                let s = sums[i];
                v[o[i]..o[i + 1]]
                    .iter()
                    .map(move |&x| (x as f64 * target / s) as f32)
            })
            .collect();
        g = CompactCsr::try_from_parts(n, o.to_vec(), c.to_vec(), v).unwrap();
        (areas, g)
    }

    #[test]
    fn hand_example_average_only() {
        // A = (2, 2): A F = [[0.25, 0.6], [0.4, 1.0]], so
        // S = [[0.25, 0.5], [0.5, 1.0]] and F' = S / A.
        let f = dense(&[&[0.125, 0.3], &[0.2, 0.5]]);
        let areas = [2.0, 2.0];
        let out = make_reciprocal(&f, &areas, &ReciprocityOptions::default()).unwrap();
        let m = &out.matrix;
        let expected = [[0.125, 0.25], [0.25, 0.5]];
        for i in 0..2 {
            for j in 0..2 {
                assert!(
                    (effective(m, i, j) - expected[i][j]).abs() < 1e-7,
                    "F'_{i}{j} = {}, expected {}",
                    effective(m, i, j),
                    expected[i][j]
                );
            }
        }
        assert_eq!(out.report.closed_rows, 0);
        assert_eq!(out.report.open_rows, 2);
        assert_eq!(out.report.newton_steps, 0);
        // 0.3 -> 0.25 and 0.2 -> 0.25: the largest change is 25%.
        assert!((out.report.max_relative_change - 0.25).abs() < 1e-6);
        // |0.6 - 0.4| / (0.6 + 0.4) before, 0 after.
        assert!((out.report.reciprocity_error_before - 0.2).abs() < 1e-7);
        assert!(out.report.reciprocity_error_after < 1e-7);
    }

    #[test]
    fn hand_example_balanced() {
        // Same S; D = diag(2, 1) gives D S D = [[1, 1], [1, 1]], rows
        // summing to A = (2, 2), so F' = [[0.5, 0.5], [0.5, 0.5]] (rows
        // sums 0.425 and 0.7 before: a wide closure tolerance).
        let f = dense(&[&[0.125, 0.3], &[0.2, 0.5]]);
        let areas = [2.0, 2.0];
        let out = make_reciprocal(&f, &areas, &ReciprocityOptions::closed(0.6)).unwrap();
        assert!(out.report.converged, "{:?}", out.report);
        assert_eq!(out.report.closed_rows, 2);
        for i in 0..2 {
            for j in 0..2 {
                let v = effective(&out.matrix, i, j);
                assert!((v - 0.5).abs() < 1e-12, "F'_{i}{j} = {v}");
            }
        }
        assert!(out.report.balance_residual <= 1e-12);
        assert!(out.report.max_row_sum_error_after < 1e-15);
        assert!((out.report.max_row_sum_error_before - 0.575).abs() < 1e-7);
    }

    #[test]
    fn perturbed_closed_matrix_becomes_reciprocal_and_closed() {
        let n = 300;
        let (areas, f) = perturbed_closed(n, 0.07, 11);
        let before = worst_pair_error(&f, &areas);
        assert!(
            before > 0.05,
            "the input should be non-reciprocal ({before})"
        );
        let out = make_reciprocal(&f, &areas, &ReciprocityOptions::closed(1e-2)).unwrap();
        let r = out.report;
        eprintln!("{r:?}");
        assert!(r.converged);
        assert_eq!(r.closed_rows, n);
        assert!(r.newton_steps <= 8, "{} Newton steps", r.newton_steps);
        // Reciprocal to f32 rounding, pair by pair.
        let after = worst_pair_error(&out.matrix, &areas);
        assert!(after < 3e-7, "worst pair error after {after}");
        assert!(r.reciprocity_error_after < 1e-7);
        assert!(r.reciprocity_error_before > 0.01);
        // Every row sums to 1 in f64.
        for (i, s) in out.matrix.row_sums().iter().enumerate() {
            assert!((s - 1.0).abs() < 1e-14, "row {i} sums to {s}");
        }
        // The union pattern: factors missing on one side came back.
        assert!(r.added_entries > 0 && r.nnz_after == r.nnz_before + r.added_entries);
        assert!(r.max_relative_change > 0.01 && r.rms_relative_change < r.max_relative_change);
    }

    #[test]
    fn idempotent_on_a_reciprocal_closed_matrix() {
        let (areas, f) = perturbed_closed(200, 0.05, 3);
        let once = make_reciprocal(&f, &areas, &ReciprocityOptions::closed(1e-2)).unwrap();
        let twice =
            make_reciprocal(&once.matrix, &areas, &ReciprocityOptions::closed(1e-2)).unwrap();
        let r = twice.report;
        assert!(r.converged);
        assert_eq!(r.added_entries, 0);
        assert_eq!(r.nnz_after, once.matrix.nnz());
        // Only f32 rounding can move: a few units in the last place.
        assert!(r.max_relative_change < 3e-7, "{r:?}");
        assert!(r.newton_steps <= 2, "{r:?}");
        assert!(r.max_row_sum_error_before < 1e-14);
    }

    #[test]
    fn empty_rows_stay_empty_and_their_columns_count_towards_closure() {
        // Patch 2 has no row (no reflectivity); rows 0 and 1 see it.
        let f = dense(&[&[0.0, 0.55, 0.45], &[0.3, 0.1, 0.6], &[0.0, 0.0, 0.0]]);
        let areas = [1.0, 2.0, 1.5];
        let out = make_reciprocal(&f, &areas, &ReciprocityOptions::closed(0.1)).unwrap();
        let m = &out.matrix;
        assert_eq!(out.report.empty_rows, 1);
        assert_eq!(out.report.closed_rows, 2);
        assert!(m.row_view(2).senders.is_empty());
        for i in 0..2 {
            assert!((m.row_sums()[i] - 1.0).abs() < 1e-14);
        }
        let (a01, a10) = (areas[0] * effective(m, 0, 1), areas[1] * effective(m, 1, 0));
        assert!((a01 - a10).abs() / a01 < 3e-7, "{a01} vs {a10}");
        // F'_i2 = d_i F_i2: the ratio of a row's factor towards the empty
        // patch to its engine value is that row's d_i, and F'_01 = d_0 d_1
        // S_01 / A_0 with S_01 = (0.55 + 0.6) / 2.
        let d0 = effective(m, 0, 2) / 0.45;
        let d1 = effective(m, 1, 2) / 0.6;
        let expected01 = d0 * d1 * 0.5 * (0.55 * 1.0 + 0.3 * 2.0) / 1.0;
        assert!((effective(m, 0, 1) - expected01).abs() < 1e-7);
        let expected11 = d1 * d1 * 0.1;
        assert!((effective(m, 1, 1) - expected11).abs() < 1e-7);
    }

    #[test]
    fn open_rows_are_averaged_not_balanced() {
        // Row 1 sums to 0.5: not closable at tolerance 0.01, so d_1 = 1.
        let f = dense(&[&[0.0, 1.0], &[0.5, 0.0]]);
        let areas = [1.0, 1.0];
        let out = make_reciprocal(&f, &areas, &ReciprocityOptions::closed(0.01)).unwrap();
        assert_eq!(out.report.closed_rows, 1);
        assert_eq!(out.report.open_rows, 1);
        // S_01 = 0.75; row 0 balanced: d_0 * 0.75 * 1 = 1.
        assert!((effective(&out.matrix, 0, 1) - 1.0).abs() < 1e-12);
        assert!((effective(&out.matrix, 1, 0) - 1.0).abs() < 1e-7);
    }

    #[test]
    fn bad_input_is_refused() {
        let f = dense(&[&[0.0, 1.0], &[1.0, 0.0]]);
        let e = make_reciprocal(&f, &[1.0], &ReciprocityOptions::default()).unwrap_err();
        assert!(e.to_string().contains("1 patch areas for a 2-patch"), "{e}");
        let e = make_reciprocal(&f, &[1.0, 0.0], &ReciprocityOptions::default()).unwrap_err();
        assert!(e.to_string().contains("patch 1 has area 0"), "{e}");
        let e = make_reciprocal(&f, &[1.0, f64::NAN], &ReciprocityOptions::default()).unwrap_err();
        assert!(e.to_string().contains("patch 1 has area NaN"), "{e}");
        let bad = ReciprocityOptions {
            balance_tolerance: 0.0,
            ..ReciprocityOptions::default()
        };
        let e = make_reciprocal(&f, &[1.0, 1.0], &bad).unwrap_err();
        assert!(e.to_string().contains("balance tolerance"), "{e}");
    }
}
