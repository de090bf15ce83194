//! The patch cache: form-factor rows from an engine, kept under a byte
//! budget in up to three tiers, so that a matrix of any size is solved
//! with work proportional to its rows. A row is kept in memory while it
//! fits; past the budget the largest rows go first (a large row costs much
//! memory and is, per byte, the cheapest to recompute or read back) to the
//! disk tier, a spill file, when one is enabled and has room; a row kept
//! nowhere is recomputed by the engine when asked for again. Misses can be
//! batched through [`RowSource::prefetch`].
//!
//! Memory, while every row fits as plain `u32` senders and `f32` factors
//! (8 bytes a factor): one arena, two growing arrays, each row a span of
//! it. When every row was computed in order and kept, the arena *is* the
//! CSR matrix: [`PatchCache::into_csr`] hands its arrays over without
//! copying, so the rows are never held twice and a matrix that fits is
//! solved as fast as ever. The first row that does not fit ends that mode
//! for good: the arena's rows are re-encoded, last first, into one compact
//! block each ([`super::encoding`]: delta-coded senders, 16-bit factors by
//! default, about 2 to 3 bytes a factor), the arena shrinking as it goes,
//! and from then on each row is one block of its own. Inserting a block
//! copies that block; evicting one frees it (and writes it once to the
//! spill file): no operation ever moves the other rows, so the work is
//! linear in the rows the engine produced ([`CacheStats::bytes_moved`]
//! counts it).
//!
//! Accounting: the budget counts the bytes of the rows in memory (arena
//! entries at 8 bytes, blocks at their length); those bytes never exceed
//! it. While the arena is re-encoded its freed tail goes back to the
//! allocator every 1/64 of it (at least 4096 entries), so the memory held
//! then exceeds the count by at most that much. A row
//! that cannot be kept (larger than the budget, or the largest of all when
//! room must be made, with no disk tier) is still served: the rows of the
//! latest engine batch that were not kept stay in a staging area until the
//! next batch (at most `batch_size` rows, its peak reported apart as
//! [`CacheStats::transient_bytes`]), so a prefetched batch is never
//! computed twice. Fixed per-patch bookkeeping (a few words per patch),
//! one decoded row of scratch space and the rows a solver reads ahead
//! (a [`RowBlock`], 128 rows in the solvers, decoded as `f32`) are not
//! counted.
//!
//! Sweeps read rows a block at a time ([`RowSource::read_block`]): the
//! misses of a block are computed in one engine batch, its rows on disk
//! read back (and checked) and every row decoded side by side on the
//! rayon pool, then handed to the solver in order. The rows are the
//! values [`RowSource::row`] serves, so a sweep computes the same numbers
//! either way (`tests/library/cache_tiers.rs` compares them bit for bit).
//!
//! A threshold drops factors below it when a row arrives; the dropped mass
//! is reported per row (largest) and in total (plain and area-weighted).

use super::encoding::{decode_row, decode_row_into, encode_row, factor_count, RowEncoding};
use super::spill::{SpillFile, SpillSlot};
use super::{CompactCsr, InvalidMatrix, MatrixError, RowBlock, RowSource, RowView};
use crate::formfactor::{FormFactorEngine, FormFactorRow};
use crate::mesh::PatchId;
use rayon::prelude::*;
use std::collections::BTreeSet;
use std::ops::ControlFlow;
use std::path::Path;
use std::time::{Duration, Instant};

/// How a [`PatchCache`] behaves.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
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
    /// How rows are stored once the matrix no longer fits as `f32`.
    pub encoding: RowEncoding,
}

impl Default for CacheConfig {
    fn default() -> Self {
        CacheConfig {
            budget_bytes: 1024 << 20,
            threshold: 0.0,
            batch_size: 64,
            close_rows: None,
            encoding: RowEncoding::Compact,
        }
    }
}

with_setters!(CacheConfig {
    with_budget_bytes => budget_bytes: usize,
    with_threshold => threshold: f32,
    with_batch_size => batch_size: usize,
    with_close_rows => close_rows: Option<f64>,
    with_encoding => encoding: RowEncoding,
});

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
#[non_exhaustive]
pub struct CacheStats {
    /// Row requests served from memory.
    pub hits: u64,
    /// Rows the engine had to compute (on demand or in a prefetch batch).
    pub misses: u64,
    /// Of those, rows that had been computed before and were evicted.
    pub recomputed_rows: u64,
    /// Calls to the engine.
    pub engine_calls: u64,
    /// Compact bytes of all rows the engine produced (after threshold,
    /// 8 bytes a factor).
    pub bytes_computed: u64,
    /// Bytes the cache copied to store rows: rows appended to the arena,
    /// blocks encoded, blocks written to the spill file. Linear in
    /// `bytes_computed` whatever the budget.
    pub bytes_moved: u64,
    /// Rows evicted from memory to make room (to disk or dropped).
    pub evictions: u64,
    /// Bytes of those rows.
    pub bytes_evicted: u64,
    /// Bytes of rows in memory now (never above the budget).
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
    /// Whether the rows left the `f32` arena for the compact encoding.
    pub encoded: bool,
    /// Rows written to the spill file.
    pub spilled_rows: u64,
    /// Bytes of the spill file.
    pub disk_bytes: u64,
    /// Rows read back from the spill file.
    pub disk_reads: u64,
    /// Bytes read back from it.
    pub disk_read_bytes: u64,
    /// Blocks that came back short or corrupt (then recomputed).
    pub disk_faults: u64,
    /// Row requests since the cache was made (hits, disk reads, misses).
    pub requests: u64,
    /// Passes over the rows: a request for a lower row than the last one
    /// starts a new pass (a new sweep of an iterative solver).
    pub passes: u64,
}

/// What a progress reporter is told.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CacheProgress {
    /// What the cache is doing.
    pub phase: CachePhase,
    /// The counters so far.
    pub stats: CacheStats,
    /// Rows a solve needs (the needed-row mask's count).
    pub needed_rows: usize,
    /// Of the current pass: the row asked for last (patch index); of the
    /// re-encoding: rows re-encoded so far.
    pub position: usize,
    /// Time since the cache was made.
    pub elapsed: Duration,
}

/// The phases a [`CacheProgress`] names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CachePhase {
    /// Serving rows to a solver (or filling).
    Rows,
    /// Re-encoding the arena into compact blocks.
    Encoding,
}

/// How often a reporter is called at most.
const REPORT_EVERY: Duration = Duration::from_millis(250);

/// The bytes a cache keeps per patch besides the rows themselves: the
/// needed and computed-before flags, the areas and row scales, where each
/// row lies (arena span, block, spill slot), and a kept row's entry in the
/// by-size order (16 bytes in a B-tree, counted at three times that for
/// its nodes). The memory guard counts it for every patch
/// ([`crate::pipeline::MemoryEstimate`]).
pub const CACHE_BYTES_PER_PATCH: usize = 2 * std::mem::size_of::<bool>()
    + 2 * std::mem::size_of::<f64>()
    + std::mem::size_of::<Option<Span>>()
    + std::mem::size_of::<Option<Box<[u8]>>>()
    + std::mem::size_of::<Option<SpillSlot>>()
    + 3 * std::mem::size_of::<(usize, u32)>();

/// Where a row in memory lies in the arena.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Span {
    start: usize,
    len: usize,
}

/// Where row i can be read from now.
enum Location {
    Arena,
    Block,
    Disk(SpillSlot),
    Staged,
    Nowhere,
}

/// Where a row of a block being read comes from (see
/// [`PatchCache::read_chunk`]).
#[derive(Clone, Copy)]
enum Source {
    Arena(Span),
    Block,
    /// The k-th block read back from disk for the chunk.
    Disk(usize),
    /// The k-th staged row.
    Staged(usize),
}

/// What became of a stored row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kept {
    Memory,
    Disk,
    Dropped,
}

/// Everything of the cache but the engine, so that rows streaming out of
/// the engine can be stored while it is borrowed.
struct RowStore {
    config: CacheConfig,
    needed: Vec<bool>,
    needed_count: usize,
    areas: Vec<f64>,
    /// Whether rows still go to the `f32` arena.
    assembling: bool,
    /// The budget that replaces the configured one when the arena ends.
    budget_past_arena: Option<usize>,
    /// The arena: senders and factors of resident rows, back to back.
    senders: Vec<u32>,
    factors: Vec<f32>,
    spans: Vec<Option<Span>>,
    /// Compact blocks of rows in memory, once not assembling.
    blocks: Vec<Option<Box<[u8]>>>,
    block_bytes: usize,
    /// Blocks in the spill file.
    on_disk: Vec<Option<SpillSlot>>,
    spill: Option<SpillFile>,
    scales: Vec<f64>,
    computed_before: Vec<bool>,
    /// Rows in memory by accounted size, for largest-first eviction.
    by_size: BTreeSet<(usize, u32)>,
    /// Rows of the latest batch kept nowhere, decoded, with their ratio.
    staged: Vec<(usize, FormFactorRow, f64)>,
    /// The last decoded row (`decoded_row`), served from here.
    decoded_row: Option<usize>,
    decoded_senders: Vec<u32>,
    decoded_factors: Vec<f32>,
    decoded_scale: f64,
    block_scratch: Vec<u8>,
    last_request: Option<usize>,
    lost_area_sum: f64,
    computed_area_sum: f64,
    stats: CacheStats,
    started: Instant,
    last_report: Instant,
}

/// Bytes of `entries` arena entries.
fn entry_bytes(entries: usize) -> usize {
    entries * (std::mem::size_of::<u32>() + std::mem::size_of::<f32>())
}

/// The progress callback a cache may carry.
/// A progress reporter of the cache (see [`PatchCache::set_reporter`]).
pub type CacheReporter = Box<dyn FnMut(&CacheProgress) + Send>;
type Reporter = CacheReporter;

impl RowStore {
    fn n(&self) -> usize {
        self.areas.len()
    }

    /// Bytes the memory tier holds: the arena's entries and the blocks.
    fn memory_bytes(&self) -> usize {
        entry_bytes(self.senders.len()) + self.block_bytes
    }

    fn note_resident(&mut self) {
        self.stats.resident_bytes = self.memory_bytes();
        self.stats.peak_resident_bytes = self
            .stats
            .peak_resident_bytes
            .max(self.stats.resident_bytes);
        if let Some(spill) = &self.spill {
            self.stats.disk_bytes = spill.bytes();
        }
    }

    fn in_memory(&self, i: usize) -> bool {
        self.spans[i].is_some() || self.blocks[i].is_some()
    }

    /// Whether row i can be served without the engine.
    fn is_kept(&self, i: usize) -> bool {
        self.in_memory(i) || self.on_disk[i].is_some()
    }

    fn location(&self, i: usize) -> Location {
        if self.spans[i].is_some() {
            Location::Arena
        } else if self.blocks[i].is_some() {
            Location::Block
        } else if let Some(slot) = self.on_disk[i] {
            Location::Disk(slot)
        } else if self.staged.iter().any(|(k, _, _)| *k == i) {
            Location::Staged
        } else {
            Location::Nowhere
        }
    }

    fn report(&mut self, reporter: &mut Option<Reporter>, phase: CachePhase, position: usize) {
        if let Some(report) = reporter {
            let now = Instant::now();
            if now.duration_since(self.last_report) >= REPORT_EVERY {
                self.last_report = now;
                report(&CacheProgress {
                    phase,
                    stats: self.stats,
                    needed_rows: self.needed_count,
                    position,
                    elapsed: now.duration_since(self.started),
                });
            }
        }
    }

    /// Checks, thresholds and accounts one fresh row and stores it.
    fn insert(
        &mut self,
        i: usize,
        mut row: FormFactorRow,
        reporter: &mut Option<Reporter>,
    ) -> Result<Kept, MatrixError> {
        let n = self.n();
        if row.senders().len() != row.factors().len() {
            return Err(InvalidMatrix::Lengths {
                row: Some(i),
                columns: row.senders().len(),
                values: row.factors().len(),
            }
            .into());
        }
        for k in 0..row.senders().len() {
            let (s, f) = (row.senders()[k], row.factors()[k]);
            if s as usize >= n || (k > 0 && s <= row.senders()[k - 1]) || !f.is_finite() || f < 0.0
            {
                return Err(match () {
                    _ if s as usize >= n => InvalidMatrix::ColumnOutOfRange {
                        row: i,
                        column: s,
                        patches: n,
                    },
                    _ if k > 0 && s <= row.senders()[k - 1] => InvalidMatrix::ColumnOrder {
                        row: i,
                        column: s,
                        previous: row.senders()[k - 1],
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
        if self.in_memory(i) {
            // Already resident (asked twice in one batch): keep the old copy.
            return Ok(Kept::Memory);
        }
        if self.on_disk[i].is_some() {
            return Ok(Kept::Disk);
        }
        if self.assembling {
            if self.memory_bytes() + bytes <= self.config.budget_bytes {
                self.append(i, &row);
                self.by_size.insert((bytes, i as u32));
                self.note_resident();
                return Ok(Kept::Memory);
            }
            self.leave_assembly(reporter);
        }
        let mut block = Vec::new();
        encode_row(
            row.senders(),
            row.factors(),
            self.config.encoding,
            &mut block,
        );
        self.stats.bytes_moved += block.len() as u64;
        let kept = match self.place_block(i, block.into_boxed_slice()) {
            Ok(kept) => kept,
            Err(block) => {
                // Served from the staging area until the next batch, as it
                // would be from memory or disk: decoded (a row is the same
                // whichever tier serves it).
                let (mut senders, mut factors) = (Vec::new(), Vec::new());
                let ratio = decode_row(&block, &mut senders, &mut factors)
                    .expect("the encoder's own block");
                let staged = FormFactorRow::from_sorted(senders, factors);
                self.staged.push((i, staged, ratio));
                Kept::Dropped
            }
        };
        self.note_resident();
        Ok(kept)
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
        self.senders.extend_from_slice(row.senders());
        self.factors.extend_from_slice(row.factors());
        self.stats.bytes_moved += entry_bytes(len) as u64;
        self.spans[i] = Some(Span { start, len });
    }

    /// Ends the `f32` arena: every row in it becomes a compact block (or
    /// goes to disk, or is dropped, as room allows), last row first, the
    /// arena shrinking behind so that memory never holds a row twice for
    /// long. Costs the arena once, the rows that were appended to it.
    fn leave_assembly(&mut self, reporter: &mut Option<Reporter>) {
        self.assembling = false;
        if let Some(budget) = self.budget_past_arena.take() {
            self.config.budget_bytes = budget;
        }
        self.stats.encoded = true;
        self.by_size.clear();
        // Last span first; at one start an empty row before none: the
        // non-empty one (longer) goes first, before the truncation.
        let mut order: Vec<(usize, usize, usize)> = self
            .spans
            .iter()
            .enumerate()
            .filter_map(|(i, s)| s.map(|s| (s.start, s.len, i)))
            .collect();
        order.sort_unstable_by(|a, b| b.cmp(a));
        let step = (self.senders.capacity() / 64).max(1 << 12);
        let mut block = Vec::new();
        for (done, (start, _, i)) in order.into_iter().enumerate() {
            let span = self.spans[i].take().expect("listed as resident");
            block.clear();
            encode_row(
                &self.senders[start..start + span.len],
                &self.factors[start..start + span.len],
                self.config.encoding,
                &mut block,
            );
            self.stats.bytes_moved += block.len() as u64;
            self.senders.truncate(start);
            self.factors.truncate(start);
            if self.senders.capacity() - self.senders.len() >= step {
                // Frees the tail (mremap for a large arena: no copy).
                self.senders.shrink_to_fit();
                self.factors.shrink_to_fit();
            }
            // A row re-encoded here that is kept nowhere is recomputed
            // when asked for.
            let _ = self.place_block(i, block.as_slice().into());
            self.note_resident();
            self.report(reporter, CachePhase::Encoding, done + 1);
        }
        self.senders = Vec::new();
        self.factors = Vec::new();
        self.note_resident();
    }

    /// Keeps a block in memory when it fits, evicting larger rows first
    /// (to disk when the tier has room); the largest row goes to disk
    /// itself, or is dropped (and handed back).
    fn place_block(&mut self, i: usize, block: Box<[u8]>) -> Result<Kept, Box<[u8]>> {
        let size = block.len();
        let budget = self.config.budget_bytes;
        while self.memory_bytes() + size > budget {
            match self.by_size.last().copied() {
                Some((larger, j)) if larger > size => self.evict(j as usize),
                _ => {
                    return match self.spill_block(i, &block) {
                        Kept::Dropped => Err(block),
                        kept => Ok(kept),
                    }
                }
            }
        }
        self.block_bytes += size;
        self.blocks[i] = Some(block);
        self.by_size.insert((size, i as u32));
        Ok(Kept::Memory)
    }

    /// Takes row j's block out of memory, to disk if it can.
    fn evict(&mut self, j: usize) {
        let block = self.blocks[j].take().expect("a sized row is a block");
        self.by_size.remove(&(block.len(), j as u32));
        self.block_bytes -= block.len();
        self.stats.evictions += 1;
        self.stats.bytes_evicted += block.len() as u64;
        if self.decoded_row == Some(j) {
            self.decoded_row = None;
        }
        // A row read back from disk is still there.
        if self.on_disk[j].is_none() {
            self.spill_block(j, &block);
        }
    }

    fn spill_block(&mut self, i: usize, block: &[u8]) -> Kept {
        let Some(spill) = self.spill.as_mut() else {
            return Kept::Dropped;
        };
        match spill.append(i as u32, block) {
            Some(slot) => {
                self.on_disk[i] = Some(slot);
                self.stats.spilled_rows += 1;
                self.stats.bytes_moved += block.len() as u64;
                self.stats.disk_bytes = spill.bytes();
                Kept::Disk
            }
            None => Kept::Dropped,
        }
    }

    /// Makes row i readable by [`RowStore::view`]: decodes a block, reads
    /// one back from disk (a block that fails its check is forgotten).
    /// Returns false when the row must be computed.
    fn load(&mut self, i: usize) -> bool {
        match self.location(i) {
            Location::Arena | Location::Staged => true,
            Location::Block => {
                if self.decoded_row != Some(i) {
                    let block = self.blocks[i].as_ref().expect("located");
                    match decode_row(block, &mut self.decoded_senders, &mut self.decoded_factors) {
                        Ok(ratio) => {
                            self.decoded_scale = ratio;
                            self.decoded_row = Some(i);
                        }
                        Err(_) => {
                            unreachable!("blocks in memory are the encoder's own")
                        }
                    }
                }
                true
            }
            Location::Disk(slot) => {
                if self.decoded_row == Some(i) {
                    return true;
                }
                self.decoded_row = None;
                let spill = self.spill.as_ref().expect("a disk slot has a file");
                let read = spill
                    .read(i as u32, slot, &mut self.block_scratch)
                    .ok()
                    .and_then(|_| {
                        decode_row(
                            &self.block_scratch,
                            &mut self.decoded_senders,
                            &mut self.decoded_factors,
                        )
                        .ok()
                    });
                match read {
                    Some(ratio) => {
                        self.stats.disk_reads += 1;
                        self.stats.disk_read_bytes += slot.len() as u64;
                        self.decoded_scale = ratio;
                        self.decoded_row = Some(i);
                        // Room in memory (a budget raised, rows gone):
                        // the row stays there too, its disk copy kept.
                        let size = self.block_scratch.len();
                        if !self.assembling
                            && self.memory_bytes() + size <= self.config.budget_bytes
                        {
                            self.blocks[i] = Some(self.block_scratch.as_slice().into());
                            self.block_bytes += size;
                            self.by_size.insert((size, i as u32));
                            self.note_resident();
                        }
                        true
                    }
                    None => {
                        self.stats.disk_faults += 1;
                        self.on_disk[i] = None;
                        false
                    }
                }
            }
            Location::Nowhere => false,
        }
    }

    /// Row i as a solver sees it, once [`RowStore::load`] said it can be.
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
        if self.decoded_row == Some(i) {
            return Some(RowView {
                senders: &self.decoded_senders,
                factors: &self.decoded_factors,
                scale: scale * self.decoded_scale,
            });
        }
        self.staged
            .iter()
            .find(|(k, _, _)| *k == i)
            .map(|(_, r, ratio)| RowView {
                senders: r.senders(),
                factors: r.factors(),
                scale: scale * ratio,
            })
    }
}

/// Rows of one mesh's form-factor matrix, computed by an engine on demand
/// and kept under a byte budget.
pub struct PatchCache {
    engine: Box<dyn FormFactorEngine>,
    store: RowStore,
    reporter: Option<Reporter>,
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
        let areas: Vec<f64> = engine.mesh().patches().iter().map(|p| p.area).collect();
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
        let now = Instant::now();
        Ok(PatchCache {
            engine,
            reporter: None,
            store: RowStore {
                config: CacheConfig {
                    batch_size: config.batch_size.max(1),
                    ..config
                },
                needed_count: n - skipped,
                needed,
                areas,
                assembling: true,
                budget_past_arena: None,
                senders: Vec::new(),
                factors: Vec::new(),
                spans: vec![None; n],
                blocks: (0..n).map(|_| None).collect(),
                block_bytes: 0,
                on_disk: vec![None; n],
                spill: None,
                scales: vec![1.0; n],
                computed_before: vec![false; n],
                by_size: BTreeSet::new(),
                staged: Vec::new(),
                decoded_row: None,
                decoded_senders: Vec::new(),
                decoded_factors: Vec::new(),
                decoded_scale: 1.0,
                block_scratch: Vec::new(),
                last_request: None,
                lost_area_sum: 0.0,
                computed_area_sum: 0.0,
                stats: CacheStats {
                    skipped_rows: skipped,
                    ..CacheStats::default()
                },
                started: now,
                // The first report comes with the first row.
                last_report: now.checked_sub(REPORT_EVERY).unwrap_or(now),
            },
        })
    }

    /// Adds the disk tier: a spill file in `dir` (unlinked as soon as it
    /// is open) of at most `limit_bytes`, for the rows memory cannot keep.
    /// Fails when no file can be made there.
    pub fn enable_spill(&mut self, dir: &Path, limit_bytes: u64) -> Result<(), MatrixError> {
        self.store.spill = Some(SpillFile::create(dir, limit_bytes)?);
        Ok(())
    }

    /// Lowers (or raises) the memory budget; rows past a lower one go to
    /// the disk tier, largest first (or are dropped, to be recomputed,
    /// when it has no room).
    pub fn set_budget(&mut self, budget_bytes: usize) {
        let store = &mut self.store;
        store.config.budget_bytes = budget_bytes;
        if store.assembling && store.memory_bytes() > budget_bytes {
            store.leave_assembly(&mut self.reporter);
        }
        while store.memory_bytes() > budget_bytes {
            match store.by_size.last().copied() {
                Some((_, j)) => store.evict(j as usize),
                None => break,
            }
        }
        store.note_resident();
    }

    /// Gives the rows `budget_bytes` instead of the configured budget from
    /// the moment they leave the `f32` arena (the first row that does not
    /// fit as `f32`; at once if that has happened). While the arena lasts
    /// the whole budget is used, so a matrix that fits is assembled as
    /// before. The pipeline gives rows that will be averaged out of core
    /// a quarter here, so that they, a bucket of columns and the averaged
    /// rows stay within the budget together.
    pub fn set_budget_past_arena(&mut self, budget_bytes: usize) {
        if self.store.assembling {
            self.store.budget_past_arena = Some(budget_bytes);
        } else {
            self.set_budget(budget_bytes);
        }
    }

    /// Whether every needed row can be served without the engine (from
    /// memory or from the disk tier).
    pub fn keeps_every_needed_row(&self) -> bool {
        let store = &self.store;
        (0..store.n()).all(|k| !store.needed[k] || store.is_kept(k))
    }

    /// Why the disk tier stopped taking rows (its limit, a full disk, a
    /// failed write), once it has; rows it could not take are recomputed.
    pub fn spill_failure(&self) -> Option<&str> {
        self.store.spill.as_ref().and_then(|s| s.failure())
    }

    /// Calls `reporter` with the cache's progress at most every 250 ms
    /// while it computes, re-encodes and serves rows.
    pub fn set_reporter(&mut self, reporter: CacheReporter) {
        self.reporter = Some(reporter);
    }

    /// The counters so far.
    pub fn stats(&self) -> CacheStats {
        self.store.stats
    }

    /// The configuration.
    pub fn config(&self) -> CacheConfig {
        self.store.config
    }

    /// Whether row i is held in memory now.
    pub fn is_resident(&self, i: usize) -> bool {
        i < self.store.n() && self.store.in_memory(i)
    }

    /// Whether row i is in the spill file.
    #[cfg(test)]
    pub(crate) fn is_on_disk(&self, i: usize) -> bool {
        self.store.on_disk.get(i).is_some_and(|s| s.is_some())
    }

    /// Bytes row i takes in memory now (0 when it is not resident).
    pub fn resident_bytes_of(&self, i: usize) -> usize {
        if let Some(span) = self.store.spans.get(i).copied().flatten() {
            entry_bytes(span.len)
        } else {
            self.store
                .blocks
                .get(i)
                .and_then(|b| b.as_ref())
                .map_or(0, |b| b.len())
        }
    }

    /// The needed-row mask given at construction.
    pub fn needed(&self) -> &[bool] {
        &self.store.needed
    }

    /// Streams the rows of `ids` out of the engine into the store, calling
    /// `progress(rows stored)` after each. With `stop_when_dropped` the
    /// engine is stopped at the first row that can be kept neither in
    /// memory nor on disk. Returns whether every row was kept.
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
        let reporter = &mut self.reporter;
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
            match store.insert(id.index(), row, reporter) {
                Ok(kept) => {
                    let kept = kept != Kept::Dropped;
                    all_kept &= kept;
                    stored += 1;
                    progress(stored);
                    store.report(reporter, CachePhase::Rows, id.index());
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
        let staged_bytes: usize = store.staged.iter().map(|(_, r, _)| r.byte_size()).sum();
        store.stats.transient_bytes = store.stats.transient_bytes.max(staged_bytes);
        Ok(all_kept)
    }

    /// Appends rows `chunk` (at most a batch) to `out` as
    /// [`RowSource::row`] would serve them one by one, counters included:
    /// misses computed in one engine batch, then the blocks on disk read
    /// back and every row decoded side by side on the rayon pool. A block
    /// that fails its check on the way back is forgotten and the chunk
    /// served row by row instead (which recomputes it).
    fn read_chunk(&mut self, chunk: &[u32], out: &mut RowBlock) -> Result<(), MatrixError> {
        let mut missing: Vec<PatchId> = Vec::new();
        for &i in chunk {
            if !self.store.is_kept(i as usize) && !missing.contains(&PatchId(i)) {
                missing.push(PatchId(i));
            }
        }
        self.compute(&missing, false, &mut |_| {})?;
        let store = &self.store;
        let mut sources = Vec::with_capacity(chunk.len());
        let mut disk: Vec<(u32, SpillSlot)> = Vec::new();
        for &i in chunk {
            let i_u = i as usize;
            sources.push(match store.location(i_u) {
                Location::Arena => Source::Arena(store.spans[i_u].expect("located")),
                Location::Block => Source::Block,
                Location::Disk(slot) => {
                    disk.push((i, slot));
                    Source::Disk(disk.len() - 1)
                }
                Location::Staged => Source::Staged(
                    store
                        .staged
                        .iter()
                        .position(|(k, _, _)| *k == i_u)
                        .expect("located"),
                ),
                Location::Nowhere => {
                    // Evicted again by a larger row of the same batch, with
                    // no disk tier to take it: served row by row, which
                    // recomputes it.
                    return self.read_row_by_row(chunk, out);
                }
            });
        }
        let read: Vec<Option<Vec<u8>>> = match store.spill.as_ref() {
            Some(spill) if !disk.is_empty() => disk
                .par_iter()
                .with_min_len(1)
                .map(|&(i, slot)| {
                    let mut bytes = Vec::new();
                    spill
                        .read(i, slot, &mut bytes)
                        .ok()
                        .filter(|_| factor_count(&bytes).is_ok())
                        .map(|_| bytes)
                })
                .collect(),
            _ => Vec::new(),
        };
        if read.iter().any(Option::is_none) {
            for (&(i, _), bytes) in disk.iter().zip(&read) {
                if bytes.is_none() {
                    self.store.stats.disk_faults += 1;
                    self.store.on_disk[i as usize] = None;
                    if self.store.decoded_row == Some(i as usize) {
                        self.store.decoded_row = None;
                    }
                }
            }
            return self.read_row_by_row(chunk, out);
        }
        let read: Vec<Vec<u8>> = read.into_iter().flatten().collect();
        let store = &mut self.store;
        for (&i, source) in chunk.iter().zip(&sources) {
            let i_u = i as usize;
            store.stats.requests += 1;
            if store.last_request.is_none_or(|last| i_u < last) {
                store.stats.passes += 1;
            }
            store.last_request = Some(i_u);
            if let Source::Disk(k) = *source {
                let bytes = &read[k];
                store.stats.disk_reads += 1;
                store.stats.disk_read_bytes += bytes.len() as u64;
                // Room in memory: the row stays there too, as in `load`.
                let size = bytes.len();
                if !store.assembling
                    && !store.in_memory(i_u)
                    && store.memory_bytes() + size <= store.config.budget_bytes
                {
                    store.blocks[i_u] = Some(bytes.as_slice().into());
                    store.block_bytes += size;
                    store.by_size.insert((size, i));
                    store.note_resident();
                }
            }
            if store.in_memory(i_u) {
                store.stats.hits += 1;
            }
        }
        let store = &self.store;
        let block_of = |i: usize| store.blocks[i].as_deref().expect("located");
        let lengths: Vec<usize> = chunk
            .iter()
            .zip(&sources)
            .map(|(&i, source)| match *source {
                Source::Arena(span) => span.len,
                Source::Block => factor_count(block_of(i as usize)).expect("the encoder's own"),
                Source::Disk(k) => factor_count(&read[k]).expect("checked when read"),
                Source::Staged(k) => store.staged[k].1.nnz(),
            })
            .collect();
        let slots = out.reserve_rows(chunk, &lengths);
        let failed = slots
            .into_par_iter()
            .zip(chunk.par_iter().zip(&sources))
            .with_min_len(1)
            .find_map_any(|((senders, factors, scale), (&i, source))| {
                let i = i as usize;
                let base = store.scales[i];
                let decoded = match *source {
                    Source::Arena(span) => {
                        let range = span.start..span.start + span.len;
                        senders.copy_from_slice(&store.senders[range.clone()]);
                        factors.copy_from_slice(&store.factors[range]);
                        Ok(base)
                    }
                    Source::Block => {
                        decode_row_into(block_of(i), senders, factors).map(|ratio| base * ratio)
                    }
                    Source::Disk(k) => {
                        decode_row_into(&read[k], senders, factors).map(|ratio| base * ratio)
                    }
                    Source::Staged(k) => {
                        let (_, row, ratio) = &store.staged[k];
                        senders.copy_from_slice(row.senders());
                        factors.copy_from_slice(row.factors());
                        Ok(base * ratio)
                    }
                };
                match decoded {
                    Ok(s) => {
                        *scale = s;
                        None
                    }
                    Err(_) => Some(i),
                }
            });
        if let Some(i) = failed {
            return Err(MatrixError::Invalid(InvalidMatrix::RowLost(i)));
        }
        if let Some(&last) = chunk.last() {
            self.store
                .report(&mut self.reporter, CachePhase::Rows, last as usize);
        }
        Ok(())
    }

    /// Appends rows `chunk` to `out` one [`RowSource::row`] at a time.
    fn read_row_by_row(&mut self, chunk: &[u32], out: &mut RowBlock) -> Result<(), MatrixError> {
        for &i in chunk {
            let row = self.row(i as usize)?;
            out.push(i as usize, row);
        }
        Ok(())
    }

    /// Computes every needed row not yet kept and returns whether they all
    /// fit in the budget as `f32` rows (then [`PatchCache::into_csr`]
    /// succeeds without calling the engine). Past the budget it goes on
    /// while rows can be kept (compact in memory, or on disk) and stops at
    /// the first row that would be dropped.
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
        let total = store.needed_count;
        let missing: Vec<PatchId> = (0..store.n())
            .filter(|&k| store.needed[k] && !store.is_kept(k))
            .map(|k| PatchId(k as u32))
            .collect();
        let done = total - missing.len();
        self.compute(&missing, true, &mut |stored| progress(done + stored, total))?;
        Ok(self.store.assembling
            && (0..self.store.n()).all(|k| !self.store.needed[k] || self.store.in_memory(k)))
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
#[non_exhaustive]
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
        let store = &mut self.store;
        store.stats.requests += 1;
        if store.last_request.is_none_or(|last| i < last) {
            store.stats.passes += 1;
        }
        store.last_request = Some(i);
        if store.load(i) {
            if store.in_memory(i) {
                store.stats.hits += 1;
            }
        } else {
            self.compute(&[PatchId(i as u32)], false, &mut |_| {})?;
            if !self.store.load(i) {
                return Err(MatrixError::Invalid(InvalidMatrix::RowLost(i)));
            }
        }
        self.store.report(&mut self.reporter, CachePhase::Rows, i);
        self.store
            .view(i)
            .ok_or_else(|| MatrixError::Invalid(InvalidMatrix::RowLost(i)))
    }

    fn read_block(&mut self, rows: &[u32], out: &mut RowBlock) -> Result<(), MatrixError> {
        out.clear();
        let n = self.store.n();
        if let Some(&i) = rows.iter().find(|&&i| i as usize >= n) {
            return Err(MatrixError::RowOutOfRange {
                row: i as usize,
                patches: n,
            });
        }
        let batch = self.store.config.batch_size;
        for chunk in rows.chunks(batch) {
            self.read_chunk(chunk, out)?;
        }
        Ok(())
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
                if !self.store.is_kept(i) && !batch.contains(&PatchId(i as u32)) {
                    batch.push(PatchId(i as u32));
                }
            }
            self.compute(&batch, false, &mut |_| {})?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matrix::synthetic::MatrixEngine;
    use std::sync::Arc;

    /// 300 rows of 20 to 80 factors in runs.
    fn matrix() -> CompactCsr {
        let n = 300;
        let rows: Vec<FormFactorRow> = (0..n)
            .map(|i| {
                let k = 20 + (i * 7) % 61;
                let senders: Vec<u32> = (0..k as u32)
                    .map(|j| (i as u32 + 3 * (j / 4) * 5 + j % 4) % n as u32)
                    .collect::<BTreeSet<u32>>()
                    .into_iter()
                    .filter(|&s| s as usize != i)
                    .collect();
                let factors = senders
                    .iter()
                    .map(|&s| 0.5 / k as f32 * (1.0 + (s % 13) as f32 / 13.0))
                    .collect();
                FormFactorRow::from_sorted(senders, factors)
            })
            .collect();
        CompactCsr::from_rows(&rows).unwrap()
    }

    fn spilling_cache(
        f: &CompactCsr,
        dir: &Path,
    ) -> (PatchCache, super::super::synthetic::EngineCounters) {
        let areas = vec![1.0; f.patch_count()];
        let engine = MatrixEngine::new(&areas, Arc::new(f.clone())).unwrap();
        let counters = engine.counters();
        let mut cache = PatchCache::new(
            Box::new(engine),
            vec![true; areas.len()],
            CacheConfig {
                budget_bytes: f.nnz() * 8 / 8,
                encoding: RowEncoding::Exact,
                ..CacheConfig::default()
            },
        )
        .unwrap();
        cache.enable_spill(dir, 1 << 30).unwrap();
        (cache, counters)
    }

    fn assert_rows_exact(cache: &mut PatchCache, f: &CompactCsr) {
        for i in 0..f.patch_count() {
            let row = cache.row(i).unwrap();
            assert_eq!(row.senders, f.row_view(i).senders, "row {i}");
            assert_eq!(row.factors, f.row_view(i).factors, "row {i}");
        }
    }

    #[test]
    fn rows_past_the_budget_go_to_disk_and_are_never_recomputed() {
        let f = matrix();
        let dir = tempfile::tempdir().unwrap();
        let (mut cache, counters) = spilling_cache(&f, dir.path());
        assert!(!cache.fill().unwrap(), "the matrix does not fit as f32");
        let s = cache.stats();
        assert_eq!(counters.rows(), f.patch_count() as u64);
        assert!(s.spilled_rows > 100, "{s:?}");
        assert!(s.resident_bytes <= cache.config().budget_bytes);
        for _ in 0..3 {
            assert_rows_exact(&mut cache, &f);
        }
        assert_eq!(
            counters.rows(),
            f.patch_count() as u64,
            "nothing recomputed"
        );
        assert_eq!(cache.stats().recomputed_rows, 0);
        assert!(cache.stats().disk_reads >= 3 * s.spilled_rows);
        // The rows on disk are the larger ones.
        let mean = |on_disk: bool| {
            let sizes: Vec<usize> = (0..f.patch_count())
                .filter(|&i| cache.is_on_disk(i) == on_disk && cache.is_resident(i) != on_disk)
                .map(|i| f.row_view(i).senders.len())
                .collect();
            sizes.iter().sum::<usize>() as f64 / sizes.len() as f64
        };
        assert!(
            mean(true) > 1.3 * mean(false),
            "{} vs {}",
            mean(true),
            mean(false)
        );
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn a_truncated_or_corrupted_spill_file_is_noticed_and_rows_recomputed() {
        let f = matrix();
        let dir = tempfile::tempdir().unwrap();
        let (mut cache, counters) = spilling_cache(&f, dir.path());
        cache.fill().unwrap();
        let spill = cache.store.spill.as_ref().unwrap();
        let len = spill.bytes();
        spill.corrupt_for_test(len / 4);
        spill.truncate_for_test(len / 2);
        let computed = counters.rows();
        assert_rows_exact(&mut cache, &f);
        let s = cache.stats();
        assert!(s.disk_faults >= 2, "{s:?}");
        assert_eq!(counters.rows() - computed, s.disk_faults);
        // A second pass reads the recomputed rows from their new places.
        assert_rows_exact(&mut cache, &f);
        assert_eq!(cache.stats().disk_faults, s.disk_faults);
    }

    #[test]
    fn a_full_disk_tier_falls_back_to_recomputing() {
        let f = matrix();
        let dir = tempfile::tempdir().unwrap();
        let areas = vec![1.0; f.patch_count()];
        let engine = MatrixEngine::new(&areas, Arc::new(f.clone())).unwrap();
        let counters = engine.counters();
        let mut cache = PatchCache::new(
            Box::new(engine),
            vec![true; areas.len()],
            CacheConfig {
                budget_bytes: f.nnz() * 8 / 8,
                encoding: RowEncoding::Exact,
                ..CacheConfig::default()
            },
        )
        .unwrap();
        cache.enable_spill(dir.path(), 4096).unwrap();
        cache.fill().unwrap();
        assert!(cache.spill_failure().unwrap().contains("limit"));
        assert!(cache.stats().disk_bytes <= 4096);
        for _ in 0..2 {
            assert_rows_exact(&mut cache, &f);
        }
        assert!(cache.stats().recomputed_rows > 0);
        assert!(counters.rows() > f.patch_count() as u64);
    }
}
