//! An estimate of the error a run's answer carries, from a sample of rows
//! computed again by the CPU reference engine. The hemicube rows a run
//! solves with are fast but sample each receiver at one point; what a user
//! needs to know is how far the radiosity they get is from the radiosity
//! of the area-integrated factors, and computing every reference row costs
//! far more than the run (room3 at divide 1: over an hour of CPU rows
//! against a minute of hemicubes). So a sample is enough.
//!
//! For a sampled receiver i, with the rows F as solved and the reference
//! rows R, the solution B of B = E + rho F B and the reference solution
//! B* of B* = E + rho R B* differ by e = B* - B, which satisfies
//! e = rho (R - F) B + rho R e. The first term, d_i = rho_i (R_i - F_i) B,
//! needs only row i of each engine and the solution at hand: it is the
//! error row i's own factors put into patch i, before the errors of the
//! other patches reach it through the second term. Hemicube rows are
//! closed (each sums to what the hemisphere holds), so their errors move
//! light between senders rather than add or remove it, and the second
//! term, a weighted mean of the other patches' errors, mostly cancels; it
//! is left out, and `docs/accuracy-engines.md` measures how close the
//! estimate comes to the whole difference where both are known. Patches
//! are sampled evenly through the patch numbering (so every entity in
//! proportion to its patches) among those that have a row, are not
//! hidden, and have light; the statistics weight them by exposed area, as
//! the accuracy pages do.

use super::{PipelineError, Report};
use crate::formfactor::cpu::{CpuParams, CpuReferenceEngine};
use crate::formfactor::{FormFactorEngine, FormFactorRow};
use crate::matrix::RowSource;
use crate::mesh::{Mesh, PatchId};
use crate::scene::Rgb;
use crate::solve::RadiositySystem;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The patches whose rows an estimate recomputes: `count` of them, evenly
/// spaced through the patch numbering among those with a row (`needed`),
/// not hidden, reflecting and lit in `radiosity`.
pub fn sample_patches(
    mesh: &Mesh,
    needed: &[bool],
    system: &RadiositySystem,
    radiosity: &[Rgb],
    count: usize,
) -> Vec<PatchId> {
    let candidates: Vec<PatchId> = (0..mesh.patch_count() as u32)
        .map(PatchId)
        .filter(|&p| {
            let i = p.index();
            needed.get(i).copied().unwrap_or(false)
                && !mesh.is_hidden(p)
                && !system.reflectivity[i].is_black()
                && luminance(radiosity[i]) > 0.0
        })
        .collect();
    let count = count.min(candidates.len());
    (0..count)
        .map(|k| candidates[k * candidates.len() / count])
        .collect()
}

/// The reference rows of `patches`, by the CPU engine with `params`.
pub fn reference_rows(
    mesh: &Arc<Mesh>,
    patches: &[PatchId],
    params: CpuParams,
) -> Result<Vec<FormFactorRow>, PipelineError> {
    reference_rows_observed(mesh, patches, params, &|_| {})
}

/// [`reference_rows`], calling `done` with the count of rows finished as
/// each one is.
fn reference_rows_observed(
    mesh: &Arc<Mesh>,
    patches: &[PatchId],
    params: CpuParams,
    done: &(dyn Fn(usize) + Sync),
) -> Result<Vec<FormFactorRow>, PipelineError> {
    let mut engine = CpuReferenceEngine::new(mesh.clone(), params);
    let mut rows = Vec::with_capacity(patches.len());
    engine
        .stream_rows(patches, &mut |_, row| {
            rows.push(row);
            done(rows.len());
            std::ops::ControlFlow::Continue(())
        })
        .map_err(PipelineError::Engine)?;
    Ok(rows)
}

/// The reference rows of `patches` made reciprocal as the rows a run
/// solves with are ([`crate::matrix::reciprocity::make_reciprocal`]):
/// R'_ij = (A_i R_ij + A_j R_ji) / (2 A_i), with R_ji, the factor from
/// patch i to each sender j, computed by the CPU engine too (a column per
/// sampled patch, as many pairs as its row). Senders without a row of
/// their own (`needed` false) keep R_ij, as the solved rows do. Without
/// this, the estimate would count the CPU engine's own departure from
/// reciprocity as the run's error: on the Cornell box it doubled the
/// estimate (docs/accuracy-engines.md).
pub fn reciprocal_reference_rows(
    mesh: &Arc<Mesh>,
    system: &RadiositySystem,
    needed: &[bool],
    patches: &[PatchId],
    params: CpuParams,
) -> Result<Vec<FormFactorRow>, PipelineError> {
    reciprocal_reference_rows_observed(mesh, system, needed, patches, params, &|_| {})
}

/// [`reciprocal_reference_rows`], calling `done` with the count of rows
/// and columns finished (of twice the patches) as each one is.
fn reciprocal_reference_rows_observed(
    mesh: &Arc<Mesh>,
    system: &RadiositySystem,
    needed: &[bool],
    patches: &[PatchId],
    params: CpuParams,
    done: &(dyn Fn(usize) + Sync),
) -> Result<Vec<FormFactorRow>, PipelineError> {
    use rayon::prelude::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    let raw = reference_rows_observed(mesh, patches, params, done)?;
    let columns = AtomicUsize::new(0);
    let engine = CpuReferenceEngine::new(mesh.clone(), params);
    // One engine call per pair: grouping the calls by sender (one
    // receiver set-up each) measured the same, 9.7 s against 9.9 s for
    // 500 patches of the Cornell box.
    Ok(patches
        .par_iter()
        .zip(raw)
        .map(|(&patch, row)| {
            let i = patch.index();
            let pairs = row
                .iter()
                .map(|(j, f)| {
                    let ju = j as usize;
                    if !needed.get(ju).copied().unwrap_or(false) {
                        // No row of its own: F_ij is kept.
                        return (j, f);
                    }
                    let back = engine.factors(PatchId(j), &[patch.0])[0];
                    let averaged = 0.5 * (system.area[i] * f64::from(f) + system.area[ju] * back)
                        / system.area[i];
                    (j, averaged as f32)
                })
                .collect();
            done(patches.len() + columns.fetch_add(1, Ordering::Relaxed) + 1);
            FormFactorRow::from_pairs(pairs)
        })
        .collect())
}

/// What [`estimate_error`] found.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct ErrorEstimate {
    /// Patches sampled.
    pub sampled: usize,
    /// Area-weighted rms, over the sample, of each patch's relative error
    /// (B_i / B*_i - 1 on the mean of the channels; 0.02 is 2%).
    pub rms: f64,
    /// Area-weighted mean of the signed relative error (negative: the
    /// answer is darker than the reference).
    pub mean: f64,
    /// The largest relative error in the sample, and its patch.
    pub worst: Option<(PatchId, f64)>,
    /// Time to compute the reference rows (zero when they were given).
    pub reference_time: Duration,
}

impl ErrorEstimate {
    /// One line for a summary: "1.9% rms per patch, worst 12% (patch 42),
    /// mean -0.3%; first-order, from 300 reference rows (12.1 s)".
    pub fn describe(&self) -> String {
        if self.sampled == 0 {
            return "none: no patch has a row and light to sample".to_owned();
        }
        let worst = match self.worst {
            Some((patch, error)) => format!(", worst {:+.1}% (patch {})", 100.0 * error, patch.0),
            None => String::new(),
        };
        format!(
            "{:.2}% rms per patch{worst}, mean {:+.2}%; first order, from {} CPU reference rows \
             ({:.1} s)",
            100.0 * self.rms,
            100.0 * self.mean,
            self.sampled,
            self.reference_time.as_secs_f64()
        )
    }
}

/// The first-order error of `radiosity`, solved with the rows of `rows`,
/// against the reference rows `reference` of the patches `patches` (in
/// the same order).
pub fn estimate_from_rows(
    mesh: &Mesh,
    system: &RadiositySystem,
    rows: &mut dyn RowSource,
    radiosity: &[Rgb],
    patches: &[PatchId],
    reference: &[FormFactorRow],
) -> Result<ErrorEstimate, PipelineError> {
    let mut weighted_square = 0.0;
    let mut weighted = 0.0;
    let mut weight = 0.0;
    let mut worst: Option<(PatchId, f64)> = None;
    for (&patch, reference_row) in patches.iter().zip(reference) {
        let i = patch.index();
        let solved = rows.row(i)?.gather(radiosity);
        let mut exact = [0.0f64; 3];
        for (j, f) in reference_row.iter() {
            for (c, total) in exact.iter_mut().enumerate() {
                *total += f64::from(f) * radiosity[j as usize][c];
            }
        }
        let rho = system.reflectivity[i];
        let d = Rgb::new(
            rho[0] * (exact[0] - solved[0]),
            rho[1] * (exact[1] - solved[1]),
            rho[2] * (exact[2] - solved[2]),
        );
        let b = luminance(radiosity[i]);
        let reference_b = b + luminance(d);
        if reference_b <= 0.0 {
            continue;
        }
        let error = b / reference_b - 1.0;
        let w = mesh.exposed_area(patch);
        weighted_square += w * error * error;
        weighted += w * error;
        weight += w;
        if worst.is_none_or(|(_, e)| error.abs() > e.abs()) {
            worst = Some((patch, error));
        }
    }
    let (rms, mean) = if weight > 0.0 {
        ((weighted_square / weight).sqrt(), weighted / weight)
    } else {
        (0.0, 0.0)
    };
    Ok(ErrorEstimate {
        sampled: patches.len(),
        rms,
        mean,
        worst,
        reference_time: Duration::ZERO,
    })
}

/// Estimates the error of a finished run from `count` sampled patches
/// whose rows the CPU reference engine (with `params`) computes again,
/// made reciprocal as the run's rows were ([`reciprocal_reference_rows`])
/// when they were.
pub fn estimate_error(
    report: &mut Report,
    count: usize,
    params: CpuParams,
) -> Result<ErrorEstimate, PipelineError> {
    estimate_error_observed(report, count, params, &|_, _| {})
}

/// [`estimate_error`], calling `progress(done, total)` from worker threads
/// as each reference row, and then each column, is finished: the CPU rows
/// can take minutes (room3 at the reference settings: 419 s for 150).
pub fn estimate_error_observed(
    report: &mut Report,
    count: usize,
    params: CpuParams,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<ErrorEstimate, PipelineError> {
    let prepared = &report.prepared;
    let patches = sample_patches(
        &prepared.mesh,
        &report.form_factors.needed,
        &prepared.system,
        &report.solution.radiosity,
        count,
    );
    let start = Instant::now();
    // Rows averaged in memory or out of core are solved reciprocal.
    let averaged =
        report.form_factors.reciprocity.is_some() || report.form_factors.out_of_core.is_some();
    let reference = if averaged {
        let total = 2 * patches.len();
        reciprocal_reference_rows_observed(
            &prepared.mesh,
            &prepared.system,
            &report.form_factors.needed,
            &patches,
            params,
            &|done| progress(done, total),
        )?
    } else {
        let total = patches.len();
        reference_rows_observed(&prepared.mesh, &patches, params, &|done| {
            progress(done, total)
        })?
    };
    let reference_time = start.elapsed();
    let mut estimate = estimate_from_rows(
        &prepared.mesh,
        &prepared.system,
        report.form_factors.rows(),
        &report.solution.radiosity,
        &patches,
        &reference,
    )?;
    estimate.reference_time = reference_time;
    Ok(estimate)
}

fn luminance(b: Rgb) -> f64 {
    (b[0] + b[1] + b[2]) / 3.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matrix::CompactCsr;

    /// Two facing unit squares 1 apart, cut into 32 patches, reflecting
    /// half the light: an open scene whose rows the test perturbs.
    fn plates() -> (Arc<Mesh>, RadiositySystem) {
        let material = crate::scene::Material {
            emission: Rgb::splat(1.0),
            reflectivity: Rgb::splat(0.5),
            radiosity: Rgb::BLACK,
        };
        let scene = crate::scene::shapes::parallel_squares(1.0, 1.0, material);
        let mesh = Arc::new(crate::mesh::divide(&scene, 0.1).unwrap());
        let system = RadiositySystem::from_mesh(&mesh);
        (mesh, system)
    }

    #[test]
    fn rows_equal_to_the_reference_estimate_no_error_and_a_scaled_row_its_own() {
        let (mesh, system) = plates();
        let n = mesh.patch_count();
        let ids: Vec<PatchId> = (0..n as u32).map(PatchId).collect();
        let reference = reference_rows(&mesh, &ids, CpuParams::default()).unwrap();
        let radiosity: Vec<Rgb> = (0..n).map(|i| Rgb::splat(1.0 + i as f64)).collect();
        let mut same = CompactCsr::from_rows(&reference).unwrap();
        let estimate =
            estimate_from_rows(&mesh, &system, &mut same, &radiosity, &ids, &reference).unwrap();
        assert_eq!(estimate.sampled, n);
        assert!(estimate.rms < 1e-12, "{estimate:?}");

        // Row 0 with every factor 10% high: d_0 = rho_0 * 0.1 * F_0 B
        // too much light, so the answer is brighter than the reference.
        let mut perturbed = reference.clone();
        perturbed[0].scale_factors(|_, _| 1.1);
        let mut matrix = CompactCsr::from_rows(&perturbed).unwrap();
        let estimate =
            estimate_from_rows(&mesh, &system, &mut matrix, &radiosity, &ids, &reference).unwrap();
        let gathered: f64 = reference[0]
            .iter()
            .map(|(j, f)| f64::from(f) * radiosity[j as usize][0])
            .sum();
        let rho = system.reflectivity[0][0];
        let b = radiosity[0][0];
        // The solved row gathers 1.1x, the reference 1x (in f32).
        let d = -rho * 0.1 * gathered;
        let expected = b / (b + d) - 1.0;
        let (worst, error) = estimate.worst.unwrap();
        assert_eq!(worst, PatchId(0));
        approx::assert_relative_eq!(error, expected, max_relative = 1e-5);
        assert!(error > 0.0);
    }

    #[test]
    fn the_reference_made_reciprocal_is_reciprocal_and_an_empty_sample_says_so() {
        let (mesh, system) = plates();
        let n = mesh.patch_count();
        let ids: Vec<PatchId> = (0..n as u32).rev().map(PatchId).collect();
        let needed = vec![true; n];
        let rows =
            reciprocal_reference_rows(&mesh, &system, &needed, &ids, CpuParams::default()).unwrap();
        let factor = |i: usize, j: u32| {
            let row = &rows[n - 1 - i];
            row.iter()
                .find(|&(s, _)| s == j)
                .map_or(0.0, |(_, f)| f64::from(f))
        };
        let mut pairs = 0;
        for i in 0..n {
            for (j, f) in rows[n - 1 - i].iter() {
                let (a_i, a_j) = (system.area[i], system.area[j as usize]);
                let back = factor(j as usize, i as u32);
                approx::assert_relative_eq!(a_i * f64::from(f), a_j * back, max_relative = 1e-6);
                pairs += 1;
            }
        }
        assert!(pairs > n, "the plates see each other: {pairs} pairs");
        let dark = vec![Rgb::BLACK; n];
        assert!(sample_patches(&mesh, &needed, &system, &dark, 10).is_empty());
        let mut empty = CompactCsr::from_rows(&rows).unwrap();
        let estimate = estimate_from_rows(&mesh, &system, &mut empty, &dark, &[], &[]).unwrap();
        assert_eq!(estimate.sampled, 0);
        assert!(
            estimate.describe().starts_with("none"),
            "{}",
            estimate.describe()
        );
    }

    #[test]
    fn the_sample_spreads_over_the_lit_patches_with_rows() {
        let (mesh, system) = plates();
        let n = mesh.patch_count();
        let radiosity = vec![Rgb::splat(1.0); n];
        let mut needed = vec![true; n];
        needed[1] = false;
        let sample = sample_patches(&mesh, &needed, &system, &radiosity, 100);
        let reflecting = (0..n)
            .filter(|&i| i != 1 && !system.reflectivity[i].is_black())
            .count();
        assert_eq!(sample.len(), reflecting);
        assert!(!sample.contains(&PatchId(1)));
        let two = sample_patches(&mesh, &needed, &system, &radiosity, 2);
        assert_eq!(two.len(), 2.min(reflecting));
    }
}
