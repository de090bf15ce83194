//! The patch cache: form-factor rows from an engine, kept under a byte
//! budget. When a new row would push the resident bytes over the budget,
//! the largest rows go first (a large row costs much memory and is, per
//! byte, the cheapest to recompute); a later request for a dropped row asks
//! the engine again. Misses can be batched through [`RowSource::prefetch`].
//!
//! Accounting: the budget counts the compact factor bytes of resident rows
//! (`nnz * 8`, see [`FormFactorRow::byte_size`]); the resident bytes never
//! exceed it. A row that cannot be kept (larger than the budget, or the
//! largest of all when room must be made) is still served: the rows of the
//! latest engine batch that were not kept stay in a staging area until the
//! next batch (at most `batch_size` rows, its peak reported apart as
//! [`CacheStats::transient_bytes`]), so a prefetched batch is never
//! computed twice. Fixed per-patch bookkeeping (a few words per patch) is
//! not counted.
//!
//! A threshold drops factors below it when a row arrives; the dropped mass
//! is reported per row (largest) and in total (plain and area-weighted).

use super::{CompactCsr, MatrixError, RowSource, RowView};
use crate::formfactor::{FormFactorEngine, FormFactorRow};
use crate::mesh::PatchId;
use std::collections::BTreeSet;

/// How a [`PatchCache`] behaves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CacheConfig {
    /// Most bytes of resident rows (`--cache MiB` times 2^20).
    pub budget_bytes: usize,
    /// Factors below this are dropped when a row arrives (0 keeps all).
    pub threshold: f32,
    /// Most rows asked of the engine in one prefetch batch.
    pub batch_size: usize,
    /// When set, rows whose sum is within this of 1 are closed (scale
    /// 1/sum applied in f64; see [`CompactCsr::close_rows`]).
    pub close_rows: Option<f64>,
}

impl Default for CacheConfig {
    fn default() -> Self {
        CacheConfig {
            budget_bytes: 1024 << 20,
            threshold: 0.0,
            batch_size: 64,
            close_rows: None,
        }
    }
}

/// Form-factor mass dropped by the threshold, each row counted once (the
/// first time it was computed).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LostMass {
    /// The largest sum of dropped factors of one row.
    pub max_row: f64,
    /// Sum over rows of the dropped factors.
    pub total: f64,
    /// sum_i A_i lost_i / sum_i A_i over computed rows: the fraction of the
    /// power leaving those patches that the dropped factors carried.
    pub area_weighted: f64,
}

/// What a [`PatchCache`] has done.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CacheStats {
    /// Row requests served from memory.
    pub hits: u64,
    /// Rows the engine had to compute (on demand or in a prefetch batch).
    pub misses: u64,
    /// Of those, rows that had been computed before and were evicted.
    pub recomputed_rows: u64,
    /// Calls to the engine.
    pub engine_calls: u64,
    /// Compact bytes of all rows the engine produced (after threshold).
    pub bytes_computed: u64,
    /// Rows evicted to make room.
    pub evictions: u64,
    /// Bytes of those rows.
    pub bytes_evicted: u64,
    /// Bytes of resident rows now (never above the budget).
    pub resident_bytes: usize,
    /// The most resident bytes seen.
    pub peak_resident_bytes: usize,
    /// Peak bytes of the staging area (rows of the latest batch served but
    /// not kept), 0 if unused.
    pub transient_bytes: usize,
    /// Patches whose row is never needed (zero reflectivity in every
    /// channel for gathering; see [`super::needed_rows`]).
    pub skipped_rows: usize,
    /// Distinct rows computed at least once.
    pub distinct_rows: usize,
    /// Stored non-zeros of the distinct rows (after threshold).
    pub distinct_nnz: u64,
    /// Factors dropped by the threshold.
    pub lost_mass: LostMass,
}

/// Rows of one mesh's form-factor matrix, computed by an engine on demand
/// and kept under a byte budget.
pub struct PatchCache {
    engine: Box<dyn FormFactorEngine>,
    config: CacheConfig,
    needed: Vec<bool>,
    areas: Vec<f64>,
    rows: Vec<Option<FormFactorRow>>,
    scales: Vec<f64>,
    computed_before: Vec<bool>,
    by_size: BTreeSet<(usize, u32)>,
    staged: Vec<(usize, FormFactorRow)>,
    batch: Vec<PatchId>,
    lost_area_sum: f64,
    computed_area_sum: f64,
    stats: CacheStats,
}

impl PatchCache {
    /// A cache over `engine`'s mesh. `needed[i]` says whether row i will be
    /// used (from [`super::needed_rows`]); rows not needed are counted as
    /// skipped, left out of [`PatchCache::fill`] and empty in the assembled
    /// matrix (they are still computed if asked for directly).
    pub fn new(
        engine: Box<dyn FormFactorEngine>,
        needed: Vec<bool>,
        config: CacheConfig,
    ) -> Result<PatchCache, MatrixError> {
        let areas: Vec<f64> = engine.mesh().patches.iter().map(|p| p.area).collect();
        let n = areas.len();
        if needed.len() != n {
            return Err(MatrixError::Invalid(format!(
                "needed-row mask of {} entries for {n} patches",
                needed.len()
            )));
        }
        if !config.threshold.is_finite() || config.threshold < 0.0 {
            return Err(MatrixError::Invalid(format!(
                "threshold must be a finite value >= 0, got {}",
                config.threshold
            )));
        }
        let skipped = needed.iter().filter(|&&x| !x).count();
        Ok(PatchCache {
            engine,
            config: CacheConfig {
                batch_size: config.batch_size.max(1),
                ..config
            },
            needed,
            areas,
            rows: vec![None; n],
            scales: vec![1.0; n],
            computed_before: vec![false; n],
            by_size: BTreeSet::new(),
            staged: Vec::new(),
            batch: Vec::new(),
            lost_area_sum: 0.0,
            computed_area_sum: 0.0,
            stats: CacheStats {
                skipped_rows: skipped,
                ..CacheStats::default()
            },
        })
    }

    /// The counters so far.
    pub fn stats(&self) -> CacheStats {
        self.stats
    }

    /// The configuration.
    pub fn config(&self) -> CacheConfig {
        self.config
    }

    /// The engine's description.
    pub fn describe_engine(&self) -> String {
        self.engine.describe()
    }

    /// Whether row i is held in memory now.
    pub fn is_resident(&self, i: usize) -> bool {
        self.rows.get(i).is_some_and(|r| r.is_some())
    }

    /// The needed-row mask given at construction.
    pub fn needed(&self) -> &[bool] {
        &self.needed
    }

    fn n(&self) -> usize {
        self.areas.len()
    }

    /// Asks the engine for the rows in `self.batch` and stores them.
    /// Returns false when some row could not be kept (evictions or the
    /// staging area were needed).
    fn compute_batch(&mut self) -> Result<bool, MatrixError> {
        if self.batch.is_empty() {
            return Ok(true);
        }
        self.staged.clear();
        let rows = self.engine.compute_rows(&self.batch)?;
        self.stats.engine_calls += 1;
        if rows.len() != self.batch.len() {
            return Err(MatrixError::EngineRowCount {
                asked: self.batch.len(),
                got: rows.len(),
            });
        }
        let ids = std::mem::take(&mut self.batch);
        let mut all_kept = true;
        for (id, row) in ids.iter().zip(rows) {
            all_kept &= self.insert(id.index(), row)?;
        }
        self.batch = ids;
        self.batch.clear();
        let staged_bytes: usize = self.staged.iter().map(|(_, r)| r.byte_size()).sum();
        self.stats.transient_bytes = self.stats.transient_bytes.max(staged_bytes);
        Ok(all_kept)
    }

    /// Thresholds, accounts and stores one fresh row. Returns whether it is
    /// resident without any eviction.
    fn insert(&mut self, i: usize, mut row: FormFactorRow) -> Result<bool, MatrixError> {
        let n = self.n();
        if row.senders.len() != row.factors.len() {
            return Err(MatrixError::Invalid(format!(
                "engine row {i}: {} senders, {} factors",
                row.senders.len(),
                row.factors.len()
            )));
        }
        for k in 0..row.senders.len() {
            let (s, f) = (row.senders[k], row.factors[k]);
            if s as usize >= n || (k > 0 && s <= row.senders[k - 1]) || !f.is_finite() || f < 0.0 {
                return Err(MatrixError::Invalid(format!(
                    "engine row {i}: entry {k} (sender {s}, factor {f}) breaks the row invariants"
                )));
            }
        }
        // Threshold.
        let mut lost = 0.0f64;
        if self.config.threshold > 0.0 {
            let t = self.config.threshold;
            let mut w = 0;
            for k in 0..row.factors.len() {
                let f = row.factors[k];
                if f < t {
                    lost += f as f64;
                } else {
                    row.factors[w] = f;
                    row.senders[w] = row.senders[k];
                    w += 1;
                }
            }
            row.factors.truncate(w);
            row.senders.truncate(w);
        }
        row.factors.shrink_to_fit();
        row.senders.shrink_to_fit();
        let bytes = row.byte_size();
        self.stats.misses += 1;
        self.stats.bytes_computed += bytes as u64;
        if self.computed_before[i] {
            self.stats.recomputed_rows += 1;
        } else {
            self.computed_before[i] = true;
            self.stats.distinct_rows += 1;
            self.stats.distinct_nnz += row.nnz() as u64;
            let lm = &mut self.stats.lost_mass;
            lm.max_row = lm.max_row.max(lost);
            lm.total += lost;
            self.lost_area_sum += self.areas[i] * lost;
            self.computed_area_sum += self.areas[i];
            lm.area_weighted = if self.computed_area_sum > 0.0 {
                self.lost_area_sum / self.computed_area_sum
            } else {
                0.0
            };
            if let Some(tol) = self.config.close_rows {
                let sum = row.sum();
                if sum > 0.0 && (sum - 1.0).abs() <= tol {
                    self.scales[i] = 1.0 / sum;
                }
            }
        }
        if self.rows[i].is_some() {
            // Already resident (asked twice in one batch): keep the old copy.
            return Ok(true);
        }
        // Make room, largest rows first; the new row competes too.
        let budget = self.config.budget_bytes;
        let mut evicted_any = false;
        while self.stats.resident_bytes + bytes > budget {
            match self.by_size.last().copied() {
                Some((size, j)) if size > bytes => {
                    self.by_size.remove(&(size, j));
                    self.rows[j as usize] = None;
                    self.stats.resident_bytes -= size;
                    self.stats.evictions += 1;
                    self.stats.bytes_evicted += size as u64;
                    evicted_any = true;
                }
                _ => {
                    // The new row is the largest (or nothing is left): it is
                    // the one to drop. Serve it from the staging area.
                    self.staged.push((i, row));
                    return Ok(false);
                }
            }
        }
        self.stats.resident_bytes += bytes;
        self.stats.peak_resident_bytes = self
            .stats
            .peak_resident_bytes
            .max(self.stats.resident_bytes);
        self.by_size.insert((bytes, i as u32));
        self.rows[i] = Some(row);
        Ok(!evicted_any)
    }

    /// Computes every needed row not yet resident, in batches, and returns
    /// whether they all fit in the budget (then [`PatchCache::into_csr`]
    /// succeeds without calling the engine). Stops at the first row that
    /// does not fit.
    pub fn fill(&mut self) -> Result<bool, MatrixError> {
        self.fill_with_progress(&mut |_, _| {})
    }

    /// [`PatchCache::fill`], calling `progress(rows done, rows needed)`
    /// after every engine batch (for progress bars).
    pub fn fill_with_progress(
        &mut self,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<bool, MatrixError> {
        let n = self.n();
        let total = self.needed.iter().filter(|&&x| x).count();
        let mut done = (0..n)
            .filter(|&k| self.needed[k] && self.rows[k].is_some())
            .count();
        let mut i = 0;
        while i < n {
            self.batch.clear();
            while i < n && self.batch.len() < self.config.batch_size {
                if self.needed[i] && self.rows[i].is_none() {
                    self.batch.push(PatchId(i as u32));
                }
                i += 1;
            }
            let batch_len = self.batch.len();
            if !self.compute_batch()? {
                return Ok(false);
            }
            done += batch_len;
            progress(done, total);
        }
        Ok(true)
    }

    /// Computes every needed row and, when they all fit in the budget,
    /// assembles them into one CSR matrix (rows not needed are empty) and
    /// drops the engine: nothing calls it again. When they do not fit, the
    /// cache comes back unchanged in purpose, to be used as a [`RowSource`].
    pub fn into_csr(mut self) -> Result<(CompactCsr, CacheStats), IntoCsrError> {
        match self.fill() {
            Ok(true) => {}
            Ok(false) => return Err(IntoCsrError::DoesNotFit(Box::new(self))),
            Err(e) => return Err(IntoCsrError::Matrix(e)),
        }
        let n = self.n();
        let nnz: usize = self.rows.iter().flatten().map(|r| r.nnz()).sum();
        let mut offsets = Vec::with_capacity(n + 1);
        let mut columns = Vec::with_capacity(nnz);
        let mut values = Vec::with_capacity(nnz);
        offsets.push(0);
        for i in 0..n {
            if self.needed[i] {
                if let Some(r) = self.rows[i].take() {
                    columns.extend_from_slice(&r.senders);
                    values.extend_from_slice(&r.factors);
                }
            } else {
                self.rows[i] = None;
            }
            offsets.push(columns.len());
        }
        let mut csr = CompactCsr::try_from_parts(n, offsets, columns, values)
            .map_err(IntoCsrError::Matrix)?;
        let mut scales = std::mem::take(&mut self.scales);
        for (s, &needed) in scales.iter_mut().zip(&self.needed) {
            if !needed {
                *s = 1.0;
            }
        }
        csr.set_row_scales(scales).map_err(IntoCsrError::Matrix)?;
        Ok((csr, self.stats))
    }
}

/// Why [`PatchCache::into_csr`] gave no matrix.
pub enum IntoCsrError {
    /// The rows do not all fit in the budget; the cache is handed back.
    DoesNotFit(Box<PatchCache>),
    /// The engine or a row failed.
    Matrix(MatrixError),
}

impl std::fmt::Debug for IntoCsrError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IntoCsrError::DoesNotFit(c) => write!(
                f,
                "DoesNotFit(budget {} bytes, {} resident)",
                c.config.budget_bytes, c.stats.resident_bytes
            ),
            IntoCsrError::Matrix(e) => write!(f, "Matrix({e:?})"),
        }
    }
}

impl RowSource for PatchCache {
    fn patch_count(&self) -> usize {
        self.n()
    }

    fn row(&mut self, i: usize) -> Result<RowView<'_>, MatrixError> {
        let n = self.n();
        if i >= n {
            return Err(MatrixError::RowOutOfRange { row: i, patches: n });
        }
        if self.rows[i].is_some() || self.staged.iter().any(|(k, _)| *k == i) {
            self.stats.hits += 1;
        } else {
            self.batch.clear();
            self.batch.push(PatchId(i as u32));
            self.compute_batch()?;
        }
        let scale = self.scales[i];
        let row = match &self.rows[i] {
            Some(r) => r,
            None => match self.staged.iter().find(|(k, _)| *k == i) {
                Some((_, r)) => r,
                None => {
                    return Err(MatrixError::Invalid(format!(
                        "row {i} was computed but is neither resident nor staged"
                    )))
                }
            },
        };
        Ok(RowView {
            senders: &row.senders,
            factors: &row.factors,
            scale,
        })
    }

    fn prefetch(&mut self, rows: &[u32]) -> Result<(), MatrixError> {
        let n = self.n();
        let mut k = 0;
        while k < rows.len() {
            self.batch.clear();
            while k < rows.len() && self.batch.len() < self.config.batch_size {
                let i = rows[k] as usize;
                k += 1;
                if i >= n {
                    return Err(MatrixError::RowOutOfRange { row: i, patches: n });
                }
                if self.rows[i].is_none() && !self.batch.contains(&PatchId(i as u32)) {
                    self.batch.push(PatchId(i as u32));
                }
            }
            self.compute_batch()?;
        }
        Ok(())
    }
}
