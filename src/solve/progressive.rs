//! Progressive refinement (Southwell shooting): keep, besides B, the unshot
//! radiosity U, and repeatedly shoot the patch with the largest unshot
//! power A_j |U_j|: every patch k receives dB_k = rho_k F_kj s (s = U_j, or
//! `overshoot` times it), added to B_k and to U_k, and U_j loses s. The
//! column F_kj it needs comes from row j by reciprocity,
//! F_kj = A_j F_jk / A_k, so the patches read are the shooters (emitters
//! and reflectors), never those that neither emit nor reflect.
//!
//! Invariant: B = E + rho F (B - U), so the residual of B is rho F U and
//! max(rho) max|U| bounds it (rows summing to at most 1); that bound is the
//! history's residual. One iteration is N shots (N patches), so histories
//! compare with the sweeping methods; the stop test runs every N/16 shots.
//! The ambient term (Cohen et al. 1988), area-mean unshot radiosity times
//! 1 / (1 - area-mean rho), is reported for display: B_i + rho_i ambient.
//!
//! The largest unshot power is found through blocks of about sqrt(N)
//! patches, each holding an upper bound of its members' power: a shot
//! raises the bounds it touches, and a stale bound is tightened only when
//! its block is chosen, so a shot costs O(row + sqrt(N)), not O(N).

use super::{
    checked_solution, max_or_nan, Observer, Prepared, Recorder, Solution, SolveError, SolveParams,
    Solver,
};
use crate::matrix::{RowSource, RowUse};
use crate::scene::Rgb;

/// Southwell shooting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Progressive {
    /// Shoot this multiple of the unshot radiosity (1 = plain shooting;
    /// above 1 is overshooting, which leaves a negative unshot remainder to
    /// be shot back later). In [1, 2).
    pub overshoot: f64,
}

impl Default for Progressive {
    fn default() -> Self {
        Progressive { overshoot: 1.0 }
    }
}

struct Blocks {
    size: usize,
    bound: Vec<f64>,
}

impl Blocks {
    fn new(power: &[f64]) -> Blocks {
        let n = power.len();
        let size = ((n as f64).sqrt() as usize).max(16);
        let bound = power
            .chunks(size)
            .map(|c| c.iter().copied().fold(0.0, f64::max))
            .collect();
        Blocks { size, bound }
    }

    #[inline]
    fn raise(&mut self, i: usize, p: f64) {
        let b = &mut self.bound[i / self.size];
        if p > *b {
            *b = p;
        }
    }

    /// The patch with the largest power and that power.
    fn argmax(&mut self, power: &[f64]) -> (usize, f64) {
        loop {
            let (mut best, mut best_bound, mut second) = (0, -1.0, -1.0);
            for (k, &b) in self.bound.iter().enumerate() {
                if b > best_bound {
                    second = best_bound;
                    best = k;
                    best_bound = b;
                } else if b > second {
                    second = b;
                }
            }
            let start = best * self.size;
            let end = (start + self.size).min(power.len());
            let (mut arg, mut max) = (start, -1.0);
            for (i, &p) in power.iter().enumerate().take(end).skip(start) {
                if p > max {
                    arg = i;
                    max = p;
                }
            }
            self.bound[best] = max;
            // The block is the best if its exact maximum still beats every
            // other block's bound.
            if max >= second {
                return (arg, max);
            }
        }
    }
}

impl Solver for Progressive {
    fn name(&self) -> &'static str {
        "progressive"
    }

    fn row_use(&self) -> RowUse {
        RowUse::Shooting
    }

    fn solve(
        &self,
        system: &super::RadiositySystem,
        rows: &mut dyn RowSource,
        params: &SolveParams,
        observer: &mut Observer,
    ) -> Result<Solution, SolveError> {
        if !(1.0..2.0).contains(&self.overshoot) {
            return Err(SolveError::InvalidParameter(format!(
                "overshoot must be in [1, 2), got {}",
                self.overshoot
            )));
        }
        let prep = Prepared::new(system, rows, params)?;
        let n = system.patch_count();
        let mut rec = Recorder::new(params, observer);
        let start = prep.start(system);
        // (B, U) with B = E + rho F (B - U).
        let from_emission = (0..n).all(|i| start[i] == masked(&prep, system.emission[i]));
        let mut b;
        let mut u: Vec<Rgb>;
        if from_emission {
            // Nothing shot yet: B = E, U = E.
            b = start.clone();
            u = start;
        } else {
            // Resume: treat the start as shot, B = E + rho F start, U = B - start.
            b = start.clone();
            for i in 0..n {
                if prep.reflects[i] {
                    let g = rows.row(i)?.gather(&start);
                    for c in 0..3 {
                        if prep.active[c] {
                            b[i][c] = system.emission[i][c] + system.reflectivity[i][c] * g[c];
                        }
                    }
                }
            }
            u = (0..n)
                .map(|i| Rgb([0, 1, 2].map(|c| b[i][c] - start[i][c])))
                .collect();
        }
        let total_area: f64 = system.area.iter().sum();
        let mut mean_rho = [0.0f64; 3];
        let mut max_rho = 0.0f64;
        for (a, r) in system.area.iter().zip(&system.reflectivity) {
            for c in 0..3 {
                mean_rho[c] += a * r[c] / total_area;
                if prep.active[c] {
                    max_rho = max_rho.max(r[c]);
                }
            }
        }
        let power_of = |i: usize, ui: &Rgb| -> f64 {
            let mut p = 0.0;
            for c in 0..3 {
                p += ui[c].abs() * prep.inv_max_e[c];
            }
            p * system.area[i]
        };
        let mut power: Vec<f64> = (0..n).map(|i| power_of(i, &u[i])).collect();
        let inv_area: Vec<f64> = system.area.iter().map(|a| 1.0 / a).collect();
        let mut blocks = Blocks::new(&power);
        let unshot_norm =
            |u: &[Rgb]| -> f64 { u.iter().map(|ui| prep.norm(ui.0)).fold(0.0, max_or_nan) };
        let ambient_of = |u: &[Rgb]| -> Option<Rgb> {
            let mut amb = Rgb::BLACK;
            for c in 0..3 {
                if mean_rho[c] >= 1.0 {
                    return None;
                }
                let mean_u: f64 = u
                    .iter()
                    .zip(&system.area)
                    .map(|(ui, a)| ui[c] * a)
                    .sum::<f64>()
                    / total_area;
                amb[c] = mean_u / (1.0 - mean_rho[c]);
            }
            Some(amb)
        };
        let check_every = (n / 16).max(1);
        let mut shots: u64 = 0;
        let mut converged = !prep.active.iter().any(|&a| a);
        let mut iteration = 0;
        // Bound of the residual of B from U: rho F U <= max rho * max |U|
        // when rows sum to at most 1 (max rho 0 means B = E already).
        let mut residual = max_rho * unshot_norm(&u);
        if residual <= params.tolerance {
            converged = true;
        }
        'outer: while !converged && iteration < params.max_iterations {
            iteration += 1;
            for shot in 0..n {
                let (j, p) = blocks.argmax(&power);
                if p.is_nan() || p < 0.0 {
                    // Only NaN powers are found below 0: the iterate has
                    // diverged, which is never convergence.
                    residual = f64::NAN;
                    break;
                }
                if p == 0.0 {
                    residual = 0.0;
                    converged = true;
                    break;
                }
                let s = Rgb([0, 1, 2].map(|c| self.overshoot * u[j][c]));
                for c in 0..3 {
                    u[j][c] -= s[c];
                }
                power[j] = power_of(j, &u[j]);
                let row = rows.row(j)?;
                let aj = system.area[j] * row.scale;
                for (&k, &f) in row.senders.iter().zip(row.factors) {
                    let k = k as usize;
                    let rho = system.reflectivity[k];
                    let fkj = aj * f as f64 * inv_area[k];
                    let mut changed = false;
                    for c in 0..3 {
                        if rho[c] > 0.0 && prep.active[c] {
                            let d = rho[c] * fkj * s[c];
                            b[k][c] += d;
                            u[k][c] += d;
                            changed = true;
                        }
                    }
                    if changed {
                        let pk = power_of(k, &u[k]);
                        power[k] = pk;
                        blocks.raise(k, pk);
                    }
                }
                shots += 1;
                if (shot + 1) % check_every == 0 {
                    residual = max_rho * unshot_norm(&u);
                    if residual <= params.tolerance {
                        converged = true;
                        break;
                    }
                }
            }
            if !converged {
                residual = max_rho * unshot_norm(&u);
                converged = residual <= params.tolerance;
            }
            let ambient = ambient_of(&u);
            if rec.record(iteration, residual, &b, ambient) {
                break 'outer;
            }
        }
        let _ = shots;
        let ambient = ambient_of(&u);
        let final_residual = prep.residual(system, rows, &b)?;
        let info = rec.finish(
            "progressive",
            &prep,
            system,
            converged,
            final_residual,
            ambient,
        );
        let mut info = info;
        // Shooting reads rows of emitters too: only patches that neither
        // emit nor reflect are skipped.
        info.skipped_rows = (0..n)
            .filter(|&i| !prep.reflects[i] && prep.norm(system.emission[i].0) == 0.0)
            .count();
        checked_solution(&prep, params, b, info)
    }
}

fn masked(prep: &Prepared, e: Rgb) -> Rgb {
    Rgb([0, 1, 2].map(|c| if prep.active[c] { e[c] } else { 0.0 }))
}
