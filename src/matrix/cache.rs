//! The patch cache: form-factor rows from an engine, kept under a byte
//! budget. When a new row would push the resident bytes over the budget,
//! the largest rows go first (a large row costs much memory and is, per
//! byte, the cheapest to recompute); a later request for a dropped row asks
//! the engine again. Misses can be batched through [`RowSource::prefetch`].
//!
//! Storage: resident rows live in one arena, two growing arrays of `u32`
//! senders and `f32` factors, each row a span of it. An evicted row leaves
//! a hole that is squeezed out (live rows slid down in place) before the
//! arena would outgrow the budget. When every row was computed in order
//! and kept, the arena *is* the CSR matrix: [`PatchCache::into_csr`] hands
//! its arrays over without copying, so the rows are never held twice.
//!
//! Accounting: the budget counts the compact factor bytes of the arena,
//! resident rows and holes alike (`nnz * 8`, see
//! [`FormFactorRow::byte_size`]); those bytes never exceed it. A row that cannot be kept (larger than the budget, or the
//! largest of all when room must be made) is still served: the rows of the
//! latest engine batch that were not kept stay in a staging area until the
//! next batch (at most `batch_size` rows, its peak reported apart as
//! [`CacheStats::transient_bytes`]), so a prefetched batch is never
//! computed twice. Fixed per-patch bookkeeping (a few words per patch) is
//! not counted.
//!
//! A threshold drops factors below it when a row arrives; the dropped mass
//! is reported per row (largest) and in total (plain and area-weighted).

use super::{CompactCsr, InvalidMatrix, MatrixError, RowSource, RowView};
use crate::formfactor::{FormFactorEngine, FormFactorRow};
use crate::mesh::PatchId;
use std::collections::BTreeSet;
use std::ops::ControlFlow;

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
    /// Bytes of resident rows now (with the holes evictions left, never
    /// above the budget).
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

/// Where a resident row lies in the arena.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Span {
    start: usize,
    len: usize,
}

/// Everything of the cache but the engine, so that rows streaming out of
/// the engine can be stored while it is borrowed.
struct RowStore {
    config: CacheConfig,
    needed: Vec<bool>,
    areas: Vec<f64>,
    /// The arena: senders and factors of resident rows, back to back.
    senders: Vec<u32>,
    factors: Vec<f32>,
    /// Entries of the arena that belong to no resident row.
    hole_entries: usize,
    spans: Vec<Option<Span>>,
    scales: Vec<f64>,
    computed_before: Vec<bool>,
    by_size: BTreeSet<(usize, u32)>,
    staged: Vec<(usize, FormFactorRow)>,
    lost_area_sum: f64,
    computed_area_sum: f64,
    stats: CacheStats,
}

/// Bytes of `entries` arena entries.
fn entry_bytes(entries: usize) -> usize {
    entries * (std::mem::size_of::<u32>() + std::mem::size_of::<f32>())
}

impl RowStore {
    fn n(&self) -> usize {
        self.areas.len()
    }

    fn arena_bytes(&self) -> usize {
        entry_bytes(self.senders.len())
    }

    /// Checks, thresholds and accounts one fresh row and stores it. Returns
    /// whether it is resident without any eviction.
    fn insert(&mut self, i: usize, mut row: FormFactorRow) -> Result<bool, MatrixError> {
        let n = self.n();
        if row.senders.len() != row.factors.len() {
            return Err(InvalidMatrix::Lengths {
                row: Some(i),
                columns: row.senders.len(),
                values: row.factors.len(),
            }
            .into());
        }
        for k in 0..row.senders.len() {
            let (s, f) = (row.senders[k], row.factors[k]);
            if s as usize >= n || (k > 0 && s <= row.senders[k - 1]) || !f.is_finite() || f < 0.0 {
                return Err(match () {
                    _ if s as usize >= n => InvalidMatrix::ColumnOutOfRange {
                        row: i,
                        column: s,
                        patches: n,
                    },
                    _ if k > 0 && s <= row.senders[k - 1] => InvalidMatrix::ColumnOrder {
                        row: i,
                        column: s,
                        previous: row.senders[k - 1],
                    },
                    _ => InvalidMatrix::Factor { row: i, value: f },
                }
                .into());
            }
        }
        let lost = if self.config.threshold > 0.0 {
            row.drop_below(self.config.threshold)
        } else {
            0.0
        };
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
        if self.spans[i].is_some() {
            // Already resident (asked twice in one batch): keep the old copy.
            return Ok(true);
        }
        // Make room, largest rows first; the new row competes too.
        let budget = self.config.budget_bytes;
        let mut evicted_any = false;
        while self.stats.resident_bytes - entry_bytes(self.hole_entries) + bytes > budget {
            match self.by_size.last().copied() {
                Some((size, j)) if size > bytes => {
                    self.by_size.remove(&(size, j));
                    let span = self.spans[j as usize]
                        .take()
                        .expect("a sized row is resident");
                    self.hole_entries += span.len;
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
        if self.arena_bytes() + bytes > budget {
            self.squeeze();
        }
        self.append(i, &row);
        self.by_size.insert((bytes, i as u32));
        Ok(!evicted_any)
    }

    /// Stores `row` at the end of the arena as row `i`, growing the arena
    /// geometrically but never past the budget.
    fn append(&mut self, i: usize, row: &FormFactorRow) {
        let len = row.nnz();
        let needed = self.senders.len() + len;
        if needed > self.senders.capacity() {
            let budget_entries = self.config.budget_bytes / entry_bytes(1);
            let grown = (2 * self.senders.capacity())
                .max(needed)
                .min(budget_entries.max(needed));
            self.senders.reserve_exact(grown - self.senders.len());
            self.factors.reserve_exact(grown - self.factors.len());
        }
        let start = self.senders.len();
        self.senders.extend_from_slice(&row.senders);
        self.factors.extend_from_slice(&row.factors);
        self.spans[i] = Some(Span { start, len });
        self.stats.resident_bytes = self.arena_bytes();
        self.stats.peak_resident_bytes = self
            .stats
            .peak_resident_bytes
            .max(self.stats.resident_bytes);
    }

    /// Slides the resident rows down over the holes, in arena order.
    fn squeeze(&mut self) {
        if self.hole_entries == 0 {
            return;
        }
        let mut order: Vec<(usize, usize)> = self
            .spans
            .iter()
            .enumerate()
            .filter_map(|(i, s)| s.map(|s| (s.start, i)))
            .collect();
        order.sort_unstable();
        let mut cursor = 0;
        for (start, i) in order {
            let span = self.spans[i].as_mut().expect("listed as resident");
            self.senders.copy_within(start..start + span.len, cursor);
            self.factors.copy_within(start..start + span.len, cursor);
            span.start = cursor;
            cursor += span.len;
        }
        self.senders.truncate(cursor);
        self.factors.truncate(cursor);
        self.hole_entries = 0;
        self.stats.resident_bytes = self.arena_bytes();
    }

    /// Row i as a solver sees it, from the arena or the staging area.
    fn view(&self, i: usize) -> Option<RowView<'_>> {
        let scale = self.scales[i];
        if let Some(span) = self.spans[i] {
            let range = span.start..span.start + span.len;
            return Some(RowView {
                senders: &self.senders[range.clone()],
                factors: &self.factors[range],
                scale,
            });
        }
        self.staged
            .iter()
            .find(|(k, _)| *k == i)
            .map(|(_, r)| RowView {
                senders: &r.senders,
                factors: &r.factors,
                scale,
            })
    }
}

/// Rows of one mesh's form-factor matrix, computed by an engine on demand
/// and kept under a byte budget.
pub struct PatchCache {
    engine: Box<dyn FormFactorEngine>,
    store: RowStore,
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
            return Err(InvalidMatrix::PerPatch {
                what: "needed-row flags",
                got: needed.len(),
                patches: n,
            }
            .into());
        }
        if !config.threshold.is_finite() || config.threshold < 0.0 {
            return Err(InvalidMatrix::Threshold(config.threshold).into());
        }
        let skipped = needed.iter().filter(|&&x| !x).count();
        Ok(PatchCache {
            engine,
            store: RowStore {
                config: CacheConfig {
                    batch_size: config.batch_size.max(1),
                    ..config
                },
                needed,
                areas,
                senders: Vec::new(),
                factors: Vec::new(),
                hole_entries: 0,
                spans: vec![None; n],
                scales: vec![1.0; n],
                computed_before: vec![false; n],
                by_size: BTreeSet::new(),
                staged: Vec::new(),
                lost_area_sum: 0.0,
                computed_area_sum: 0.0,
                stats: CacheStats {
                    skipped_rows: skipped,
                    ..CacheStats::default()
                },
            },
        })
    }

    /// The counters so far.
    pub fn stats(&self) -> CacheStats {
        self.store.stats
    }

    /// The configuration.
    pub fn config(&self) -> CacheConfig {
        self.store.config
    }

    /// The engine's description.
    pub fn describe_engine(&self) -> String {
        self.engine.describe()
    }

    /// Whether row i is held in memory now.
    pub fn is_resident(&self, i: usize) -> bool {
        self.store.spans.get(i).is_some_and(|r| r.is_some())
    }

    /// The needed-row mask given at construction.
    pub fn needed(&self) -> &[bool] {
        &self.store.needed
    }

    /// Streams the rows of `ids` out of the engine into the store, calling
    /// `progress(rows stored)` after each. With `stop_when_dropped` the
    /// engine is stopped at the first row that cannot be kept without an
    /// eviction. Returns whether every row was kept without one.
    fn compute(
        &mut self,
        ids: &[PatchId],
        stop_when_dropped: bool,
        progress: &mut dyn FnMut(usize),
    ) -> Result<bool, MatrixError> {
        if ids.is_empty() {
            return Ok(true);
        }
        let store = &mut self.store;
        store.staged.clear();
        store.stats.engine_calls += 1;
        let mut all_kept = true;
        let mut stored = 0usize;
        let mut failure = None;
        self.engine.stream_rows(ids, &mut |k, row| {
            let Some(id) = ids.get(k) else {
                failure = Some(MatrixError::EngineRowCount {
                    asked: ids.len(),
                    got: k + 1,
                });
                return ControlFlow::Break(());
            };
            match store.insert(id.index(), row) {
                Ok(kept) => {
                    all_kept &= kept;
                    stored += 1;
                    progress(stored);
                    if !kept && stop_when_dropped {
                        return ControlFlow::Break(());
                    }
                    ControlFlow::Continue(())
                }
                Err(e) => {
                    failure = Some(e);
                    ControlFlow::Break(())
                }
            }
        })?;
        if let Some(e) = failure {
            return Err(e);
        }
        if stored < ids.len() && (all_kept || !stop_when_dropped) {
            return Err(MatrixError::EngineRowCount {
                asked: ids.len(),
                got: stored,
            });
        }
        let staged_bytes: usize = store.staged.iter().map(|(_, r)| r.byte_size()).sum();
        store.stats.transient_bytes = store.stats.transient_bytes.max(staged_bytes);
        Ok(all_kept)
    }

    /// Computes every needed row not yet resident and returns whether they
    /// all fit in the budget (then [`PatchCache::into_csr`] succeeds without
    /// calling the engine). Stops at the first row that does not fit.
    pub fn fill(&mut self) -> Result<bool, MatrixError> {
        self.fill_with_progress(&mut |_, _| {})
    }

    /// [`PatchCache::fill`], calling `progress(rows done, rows needed)`
    /// after every row (for progress bars). The missing rows are asked of
    /// the engine in one stream, in patch order, so that a pipelined
    /// engine never drains and the arena ends up in CSR order.
    pub fn fill_with_progress(
        &mut self,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<bool, MatrixError> {
        let store = &self.store;
        let total = store.needed.iter().filter(|&&x| x).count();
        let missing: Vec<PatchId> = (0..store.n())
            .filter(|&k| store.needed[k] && store.spans[k].is_none())
            .map(|k| PatchId(k as u32))
            .collect();
        let done = total - missing.len();
        self.compute(&missing, true, &mut |stored| progress(done + stored, total))
    }

    /// Computes every needed row and, when they all fit in the budget,
    /// assembles them into one CSR matrix (rows not needed are empty) and
    /// drops the engine: nothing calls it again. When they do not fit, the
    /// cache comes back unchanged in purpose, to be used as a [`RowSource`].
    /// Rows that were computed in patch order and never evicted are handed
    /// over without a copy.
    pub fn into_csr(mut self) -> Result<(CompactCsr, CacheStats), IntoCsrError> {
        match self.fill() {
            Ok(true) => {}
            Ok(false) => return Err(IntoCsrError::DoesNotFit(Box::new(self))),
            Err(e) => return Err(IntoCsrError::Matrix(e)),
        }
        let mut store = self.store;
        let n = store.n();
        let kept = |i: usize| {
            if store.needed[i] {
                store.spans[i]
            } else {
                None
            }
        };
        // Is the arena already the CSR layout (needed rows in order, no
        // holes, nothing else resident)?
        let mut cursor = 0;
        let mut in_order = true;
        for i in 0..n {
            match (kept(i), store.spans[i]) {
                (Some(span), _) if span.start == cursor => cursor += span.len,
                (None, None) => {}
                _ => {
                    in_order = false;
                    break;
                }
            }
        }
        in_order &= cursor == store.senders.len();
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0);
        let (columns, values) = if in_order {
            for i in 0..n {
                offsets.push(offsets[i] + kept(i).map_or(0, |s| s.len));
            }
            store.senders.shrink_to_fit();
            store.factors.shrink_to_fit();
            (
                std::mem::take(&mut store.senders),
                std::mem::take(&mut store.factors),
            )
        } else {
            let nnz: usize = (0..n).filter_map(kept).map(|s| s.len).sum();
            let mut columns = Vec::with_capacity(nnz);
            let mut values = Vec::with_capacity(nnz);
            for i in 0..n {
                if let Some(span) = kept(i) {
                    columns.extend_from_slice(&store.senders[span.start..span.start + span.len]);
                    values.extend_from_slice(&store.factors[span.start..span.start + span.len]);
                }
                offsets.push(columns.len());
            }
            (columns, values)
        };
        let mut csr = CompactCsr::try_from_parts(n, offsets, columns, values)
            .map_err(IntoCsrError::Matrix)?;
        let mut scales = std::mem::take(&mut store.scales);
        for (s, &needed) in scales.iter_mut().zip(&store.needed) {
            if !needed {
                *s = 1.0;
            }
        }
        csr.set_row_scales(scales).map_err(IntoCsrError::Matrix)?;
        Ok((csr, store.stats))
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
                c.store.config.budget_bytes, c.store.stats.resident_bytes
            ),
            IntoCsrError::Matrix(e) => write!(f, "Matrix({e:?})"),
        }
    }
}

impl std::fmt::Display for IntoCsrError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IntoCsrError::DoesNotFit(c) => write!(
                f,
                "the rows do not all fit the cache budget of {} bytes",
                c.store.config.budget_bytes
            ),
            IntoCsrError::Matrix(_) => f.write_str("assembling the matrix failed"),
        }
    }
}

impl std::error::Error for IntoCsrError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            IntoCsrError::DoesNotFit(_) => None,
            IntoCsrError::Matrix(e) => Some(e),
        }
    }
}

impl RowSource for PatchCache {
    fn patch_count(&self) -> usize {
        self.store.n()
    }

    fn row(&mut self, i: usize) -> Result<RowView<'_>, MatrixError> {
        let n = self.store.n();
        if i >= n {
            return Err(MatrixError::RowOutOfRange { row: i, patches: n });
        }
        if self.store.view(i).is_some() {
            self.store.stats.hits += 1;
        } else {
            self.compute(&[PatchId(i as u32)], false, &mut |_| {})?;
        }
        self.store
            .view(i)
            .ok_or_else(|| MatrixError::Invalid(InvalidMatrix::RowLost(i)))
    }

    fn prefetch(&mut self, rows: &[u32]) -> Result<(), MatrixError> {
        let n = self.store.n();
        let mut k = 0;
        let mut batch: Vec<PatchId> = Vec::new();
        while k < rows.len() {
            batch.clear();
            while k < rows.len() && batch.len() < self.store.config.batch_size {
                let i = rows[k] as usize;
                k += 1;
                if i >= n {
                    return Err(MatrixError::RowOutOfRange { row: i, patches: n });
                }
                if self.store.spans[i].is_none() && !batch.contains(&PatchId(i as u32)) {
                    batch.push(PatchId(i as u32));
                }
            }
            self.compute(&batch, false, &mut |_| {})?;
        }
        Ok(())
    }
}
