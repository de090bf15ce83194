//! The power balance of a solution: at convergence the power emitted
//! equals the power absorbed plus, in an open scene, the power escaping.
//! Each patch's arriving light is gathered from its own row, so the
//! balance holds for the system as solved; it is exact up to the solve's
//! residual when the rows are reciprocal, and shows the engine's
//! reciprocity error when they are not.

use crate::matrix::{MatrixError, RowSource};
use crate::scene::Rgb;
use crate::solve::RadiositySystem;

/// Emitted, absorbed and escaped power per channel.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct EnergyBalance {
    /// sum_i A_i E_i.
    pub emitted: Rgb,
    /// sum_i A_i (1 - rho_i) H_i with H_i = sum_j F_ij B_j the light
    /// arriving at i.
    pub absorbed: Rgb,
    /// sum_i A_i B_i (1 - sum_j F_ij): the light leaving an open scene.
    pub escaped: Rgb,
    /// Patches with light whose row was never computed (no reflectivity,
    /// and the solve did not need it): where their light goes is not known,
    /// so the balance is not checked.
    pub unaccounted: usize,
}

impl EnergyBalance {
    /// The channel that emits most (the one a summary shows).
    pub fn brightest_channel(&self) -> usize {
        (0..3)
            .max_by(|&a, &b| self.emitted[a].total_cmp(&self.emitted[b]))
            .unwrap_or(0)
    }

    /// Emitted minus (absorbed + escaped) in channel `c`.
    pub fn difference(&self, c: usize) -> f64 {
        self.emitted[c] - (self.absorbed[c] + self.escaped[c])
    }

    /// |difference| / emitted in channel `c` (0 when nothing is emitted).
    pub fn relative_error(&self, c: usize) -> f64 {
        if self.emitted[c] == 0.0 {
            0.0
        } else {
            self.difference(c).abs() / self.emitted[c]
        }
    }
}

/// The balance of radiosity `b`, with the rows marked in `needed`. A row
/// that cannot be read is an error, not an unaccounted patch.
pub fn energy_balance(
    system: &RadiositySystem,
    rows: &mut dyn RowSource,
    b: &[Rgb],
    needed: &[bool],
) -> Result<EnergyBalance, MatrixError> {
    let mut balance = EnergyBalance {
        emitted: system.emitted_power(),
        absorbed: Rgb::BLACK,
        escaped: Rgb::BLACK,
        unaccounted: 0,
    };
    for i in 0..system.patch_count() {
        if !needed[i] {
            if !b[i].is_black() || !system.emission[i].is_black() {
                balance.unaccounted += 1;
            }
            continue;
        }
        let (arriving, sum) = rows.row(i)?.gather_sum(b);
        let area = system.area[i];
        let rho = system.reflectivity[i];
        for c in 0..3 {
            balance.absorbed[c] += area * (1.0 - rho[c]) * arriving[c];
            balance.escaped[c] += area * b[i][c] * (1.0 - sum).max(0.0);
        }
    }
    Ok(balance)
}
