//! Computing every needed form-factor row once, streamed out of the engine, with a
//! progress bar (rows, hemicubes per second, time left): the form-factor
//! phase shared by `form-factors`, `compute` and `compare`.

use super::progress::Progress;
use super::{failure, Failure};
use rrv::formfactor::{FormFactorEngine, FormFactorRow};
use rrv::mesh::PatchId;
use std::ops::ControlFlow;
use std::time::{Duration, Instant};

/// The rows of a mesh and what computing them cost.
pub struct ComputedRows {
    /// One row per patch; patches that need none have an empty row.
    pub rows: Vec<FormFactorRow>,
    /// Rows computed by the engine.
    pub computed: usize,
    /// Rows skipped (zero reflectivity in every channel: B = E there).
    pub skipped: usize,
    /// Factors dropped by the threshold: largest row loss and total.
    pub lost_max_row: f64,
    /// Sum of the dropped factors over all rows.
    pub lost_total: f64,
    /// Wall time of the phase.
    pub elapsed: Duration,
}

/// Computes the rows of the patches marked in `needed`, dropping factors
/// below `threshold`.
pub fn compute_rows(
    engine: &mut dyn FormFactorEngine,
    needed: &[bool],
    threshold: f32,
    quiet: bool,
) -> Result<ComputedRows, Failure> {
    let start = Instant::now();
    let receivers: Vec<PatchId> = (0..needed.len())
        .filter(|&i| needed[i])
        .map(|i| PatchId(i as u32))
        .collect();
    let mut rows = vec![FormFactorRow::default(); needed.len()];
    let mut progress = Progress::new(
        "form factors",
        receivers.len() as u64,
        quiet,
        "{prefix} [{bar:30}] {pos}/{len} rows {msg} ({eta} left)",
    );
    let (mut lost_max_row, mut lost_total) = (0.0f64, 0.0f64);
    let mut done = 0usize;
    engine
        .stream_rows(&receivers, &mut |k, mut row| {
            if threshold > 0.0 {
                let lost = row.drop_below(threshold);
                lost_max_row = lost_max_row.max(lost);
                lost_total += lost;
            }
            rows[receivers[k].index()] = row;
            done += 1;
            let rate = done as f64 / start.elapsed().as_secs_f64().max(1e-9);
            progress.update(done as u64, &format!("{rate:.0} rows/s"));
            ControlFlow::Continue(())
        })
        .map_err(failure)?;
    if done != receivers.len() {
        return Err(failure(anyhow::anyhow!(
            "the engine returned {done} rows for {} receivers",
            receivers.len()
        )));
    }
    progress.finish();
    Ok(ComputedRows {
        rows,
        computed: receivers.len(),
        skipped: needed.len() - receivers.len(),
        lost_max_row,
        lost_total,
        elapsed: start.elapsed(),
    })
}

/// Row-sum statistics of the computed rows.
pub struct RowSumStats {
    /// Smallest row sum.
    pub min: f64,
    /// Mean row sum.
    pub mean: f64,
    /// Largest row sum.
    pub max: f64,
    /// Rows whose sum misses 1 by more than 1e-3.
    pub off_by_more_than_1e3: usize,
}

/// Row sums over the rows marked in `needed`.
pub fn row_sum_stats(rows: &[FormFactorRow], needed: &[bool]) -> RowSumStats {
    let sums: Vec<f64> = rows
        .iter()
        .zip(needed)
        .filter(|(_, &n)| n)
        .map(|(r, _)| r.sum())
        .collect();
    if sums.is_empty() {
        return RowSumStats {
            min: 0.0,
            mean: 0.0,
            max: 0.0,
            off_by_more_than_1e3: 0,
        };
    }
    RowSumStats {
        min: sums.iter().cloned().fold(f64::INFINITY, f64::min),
        mean: sums.iter().sum::<f64>() / sums.len() as f64,
        max: sums.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
        off_by_more_than_1e3: sums.iter().filter(|s| (*s - 1.0).abs() > 1e-3).count(),
    }
}
