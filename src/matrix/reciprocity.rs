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
//! How ([`into_reciprocal`], in the matrix's own storage): the
//! area-weighted coupling is averaged, S = (A F + (A F)^T) / 2, on the
//! union of the two sparsity patterns. Nothing the size of the matrix is
//! allocated beside it: the entries missing on one side are inserted in
//! place (the arrays grow by their count), products with S are taken from
//! the engine's factors as they stand, and the final factors are written
//! over them pair by pair. Every pass over the factors is in row order and
//! finds a transposed entry (j, i) with a cursor per row that only moves
//! forward ([`BlockCursor`]), a block of rows at a time so that the cursors
//! stay in cache: O(non-zeros), never a search per factor. S is symmetric,
//! but its row sums are no longer exactly A_i. For a closed scene it is then balanced symmetrically: a
//! positive diagonal D is found such that every row of D S D sums to A_i,
//! by Newton's method on x_i (S x)_i = A_i (the symmetric form of Knight and
//! Ruiz, 2013: with the step written as x dz the Newton system
//! (diag(x S x) + X S X) dz = A - x S x is symmetric positive semi-definite
//! and is solved by diagonally preconditioned conjugate gradients), in f64,
//! to a relative row-sum error of 1e-12. The result is
//! F'_ij = d_i S_ij d_j / A_i (S in f64, from the f32 factors), stored in
//! f32 with an f64 row scale that puts each closed row sum back to exactly
//! 1 (so f32 rounding, about 6e-8 per factor, is the only reciprocity error
//! left).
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
/// 0 for a matrix without such pairs. One pass over the factors in row
/// order ([`BlockCursor`]), on every core.
pub fn reciprocity_error(f: &CompactCsr, areas: &[f64]) -> Result<f64, ReciprocityError> {
    check_areas(f, areas)?;
    let (offsets, columns, values) = f.parts();
    let parts = Parts {
        offsets,
        columns,
        values,
        scales: f.row_scales(),
        areas,
    };
    Ok(parts.walk_pairs().error())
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

/// Finds the transposed entries (j, i) of a CSR pattern's entries (i, j)
/// without a transpose, for the rows j of one block: a pass visits rows i
/// in increasing order and, in each, the entries whose column falls in
/// the block ([`Segments`]), so every query into row j asks for
/// column i and one position per row that only moves forward finds them
/// all: each row of the block is read once, front to back (a merge of
/// sorted columns). A block is [`BLOCK_ROWS`] rows, so that the lines its
/// positions point at stay in a core's cache while the pass streams every
/// other row past them; one position per matrix row instead made each
/// look-up a cache miss (150 ns a factor on room2's 76 million).
struct BlockCursor<'a> {
    offsets: &'a [usize],
    columns: &'a [u32],
    first: usize,
    next: Vec<usize>,
}

/// Rows per block of [`BlockCursor`].
const BLOCK_ROWS: usize = 1024;

impl<'a> BlockCursor<'a> {
    /// Cursors at the start of rows `block.0..block.1`.
    fn new(offsets: &'a [usize], columns: &'a [u32], block: (usize, usize)) -> Self {
        BlockCursor {
            offsets,
            columns,
            first: block.0,
            next: offsets[block.0..block.1].to_vec(),
        }
    }

    /// The position of entry (j, i) in row j (in the block), if stored.
    /// Queries into one row must come with non-decreasing `i`.
    #[inline]
    fn find(&mut self, j: usize, i: usize) -> Option<usize> {
        let end = self.offsets[j + 1];
        let slot = &mut self.next[j - self.first];
        let mut k = *slot;
        while k < end && (self.columns[k] as usize) < i {
            k += 1;
        }
        *slot = k;
        (k < end && self.columns[k] as usize == i).then_some(k)
    }
}

/// The blocks of [`BLOCK_ROWS`] rows of an `n`-row matrix, numbered.
fn blocks(n: usize) -> Vec<(usize, (usize, usize))> {
    (0..n)
        .step_by(BLOCK_ROWS)
        .map(|lo| (lo, (lo + BLOCK_ROWS).min(n)))
        .enumerate()
        .collect()
}

/// Where each row's entries of each block of columns start: one streaming
/// pass over the columns, so that a pass by blocks finds a row's segment
/// without a search (a binary search per row and block cost 15% of the
/// averaging in cache misses). The table has an entry per row and block,
/// n^2 / 1024 of them (4 GiB at a million patches, whatever the
/// non-zeros), so it is made only when it is no larger than the columns
/// themselves or [`SEGMENT_TABLE_BYTES`]; past both a row's segment is
/// found by a binary search, and rows without entries cost nothing.
enum Segments {
    Table { stride: usize, starts: Vec<u32> },
    Search,
}

/// The most bytes a [`Segments`] table takes where the matrix's columns
/// take fewer.
const SEGMENT_TABLE_BYTES: u64 = 64 << 20;

impl Segments {
    fn new(offsets: &[usize], columns: &[u32]) -> Segments {
        let n = offsets.len() - 1;
        let stride = n.div_ceil(BLOCK_ROWS) + 1;
        if Segments::table_bytes(n, columns.len()).is_none() {
            return Segments::Search;
        }
        let mut starts = vec![0u32; n * stride];
        starts
            .par_chunks_mut(stride.max(1))
            .enumerate()
            .for_each(|(i, out)| {
                let row = &columns[offsets[i]..offsets[i + 1]];
                let mut k = 0;
                for (b, start) in out.iter_mut().enumerate() {
                    let first_column = b * BLOCK_ROWS;
                    while k < row.len() && (row[k] as usize) < first_column {
                        k += 1;
                    }
                    *start = k as u32;
                }
            });
        Segments::Table { stride, starts }
    }

    /// The bytes of the table for `n` rows and `nnz` entries, when it is
    /// made (see [`Segments`]).
    fn table_bytes(n: usize, nnz: usize) -> Option<u64> {
        let stride = n.div_ceil(BLOCK_ROWS) as u64 + 1;
        let bytes = (n as u64).saturating_mul(stride).saturating_mul(4);
        (bytes <= SEGMENT_TABLE_BYTES.max(4 * nnz as u64)).then_some(bytes)
    }

    /// The positions of row i's entries whose column lies in block `b`.
    #[inline]
    fn of(&self, offsets: &[usize], columns: &[u32], i: usize, b: usize) -> std::ops::Range<usize> {
        match self {
            Segments::Table { stride, starts } => {
                let at = i * stride + b;
                offsets[i] + starts[at] as usize..offsets[i] + starts[at + 1] as usize
            }
            Segments::Search => {
                let (start, end) = (offsets[i], offsets[i + 1]);
                if start == end {
                    return start..start;
                }
                let row = &columns[start..end];
                let lo = row.partition_point(|&c| (c as usize) < b * BLOCK_ROWS);
                let hi = lo + row[lo..].partition_point(|&c| (c as usize) < (b + 1) * BLOCK_ROWS);
                start + lo..start + hi
            }
        }
    }
}

/// Splits rows `0..n` into about `pieces` ranges of similar factor counts.
fn row_chunks(offsets: &[usize], pieces: usize) -> Vec<(usize, usize)> {
    let n = offsets.len() - 1;
    let nnz = offsets[n];
    let pieces = pieces.max(1);
    let mut bounds = vec![0usize];
    for p in 1..pieces {
        let target = nnz / pieces * p;
        let row = offsets.partition_point(|&o| o < target).min(n);
        if row > *bounds.last().unwrap_or(&0) {
            bounds.push(row);
        }
    }
    if *bounds.last().unwrap_or(&0) < n || n == 0 {
        bounds.push(n);
    }
    bounds.windows(2).map(|w| (w[0], w[1])).collect()
}

/// A matrix's parts and the patch areas, borrowed for one pass.
struct Parts<'a> {
    offsets: &'a [usize],
    columns: &'a [u32],
    values: &'a [f32],
    scales: &'a [f64],
    areas: &'a [f64],
}

/// What one pass over every pair found: the reciprocity error's sums and,
/// per row j, how many entries (j, i) are missing where (i, j) is stored
/// and row j exists.
#[derive(Default)]
struct PairWalk {
    diff: f64,
    total: f64,
    missing: Vec<usize>,
}

impl PairWalk {
    fn error(&self) -> f64 {
        if self.total > 0.0 {
            self.diff / self.total
        } else {
            0.0
        }
    }
}

impl Parts<'_> {
    fn has_row(&self, i: usize) -> bool {
        self.offsets[i + 1] > self.offsets[i]
    }

    /// A_i F_ij of entry k of row i, row scale applied.
    #[inline]
    fn coupling(&self, i: usize, k: usize) -> f64 {
        self.areas[i] * self.scales[i] * self.values[k] as f64
    }

    /// Visits every stored entry k = (i, j) with j != i whose row j exists,
    /// with the position of (j, i) when it is stored: a block of rows j at
    /// a time ([`BlockCursor`]), the blocks on every core, each with its
    /// own state (one per block of [`blocks`], in order).
    fn for_each_pair<S: Send>(
        &self,
        states: Vec<S>,
        visit: impl Fn(&mut S, usize, usize, usize, Option<usize>) + Sync,
    ) -> Vec<S> {
        let n = self.offsets.len() - 1;
        let has_row: Vec<bool> = (0..n).map(|i| self.has_row(i)).collect();
        let segments = Segments::new(self.offsets, self.columns);
        blocks(n)
            .into_par_iter()
            .zip(states)
            .map(|((b, block), mut state)| {
                let mut cursor = BlockCursor::new(self.offsets, self.columns, block);
                for i in 0..n {
                    for k in segments.of(self.offsets, self.columns, i, b) {
                        let j = self.columns[k] as usize;
                        if j != i && has_row[j] {
                            visit(&mut state, i, k, j, cursor.find(j, i));
                        }
                    }
                }
                state
            })
            .collect()
    }

    /// Every pair once: the reciprocity error's sums over the pairs whose
    /// two rows exist (a pair seen from one side only counts its one
    /// coupling) and the entries missing on one side, counted per row.
    fn walk_pairs(&self) -> PairWalk {
        let n = self.offsets.len() - 1;
        let states = blocks(n).iter().map(|_| PairWalk::default()).collect();
        let walks = self.for_each_pair(states, |walk: &mut PairWalk, i, k, j, partner| {
            let gij = self.coupling(i, k);
            match partner {
                Some(q) if j > i => {
                    let gji = self.coupling(j, q);
                    walk.diff += (gij - gji).abs();
                    walk.total += gij + gji;
                }
                // Counted from row j's side.
                Some(_) => {}
                None => {
                    walk.diff += gij;
                    walk.total += gij;
                    let first = j - j % BLOCK_ROWS;
                    if walk.missing.is_empty() {
                        walk.missing = vec![0; BLOCK_ROWS.min(n - first)];
                    }
                    walk.missing[j - first] += 1;
                }
            }
        });
        let mut out = PairWalk {
            missing: vec![0; n],
            ..PairWalk::default()
        };
        for ((_, block), w) in blocks(n).into_iter().zip(walks) {
            out.diff += w.diff;
            out.total += w.total;
            if !w.missing.is_empty() {
                out.missing[block.0..block.1].copy_from_slice(&w.missing);
            }
        }
        out
    }
}

/// Inserts the entries (j, i) missing where (i, j) is stored and row j
/// exists (`counts[j]` of them in row j, [`PairWalk`]) as zeros, in place:
/// the arrays grow by exactly their count and every row is moved back
/// once, merged from its end. The rows are taken a group of blocks at a
/// time from the last: the group's missing columns are found by a pass
/// over every row (the rows after the group already moved), then its rows
/// are merged, so only one group's missing columns are held at once (all
/// of room2's, 30 million, took the peak past 1 GiB).
fn insert_missing(
    offsets: &mut Vec<usize>,
    columns: &mut Vec<u32>,
    values: &mut Vec<f32>,
    counts: &[usize],
) {
    let n = counts.len();
    let mut extra_offsets = vec![0usize; n + 1];
    for i in 0..n {
        extra_offsets[i + 1] = extra_offsets[i] + counts[i];
    }
    let added = extra_offsets[n];
    if added == 0 {
        return;
    }
    let has_row: Vec<bool> = (0..n).map(|i| offsets[i + 1] > offsets[i]).collect();
    let old_len = columns.len();
    columns.reserve_exact(added);
    values.reserve_exact(added);
    columns.resize(old_len + added, 0);
    values.resize(old_len + added, 0.0);
    let new_offsets: Vec<usize> = (0..=n).map(|i| offsets[i] + extra_offsets[i]).collect();
    let all = blocks(n);
    let group = rayon::current_num_threads().max(1);
    let mut moved_from = n;
    for chunk in all.rchunks(group) {
        // The group's missing columns, per block, grouped by row.
        let found: Vec<Vec<u32>> = {
            let (old, new, cols) = (&*offsets, &new_offsets, &*columns);
            let (extra, has_row) = (&extra_offsets, &has_row);
            chunk
                .par_iter()
                .map(|&(_, block)| {
                    let mut out = vec![0u32; extra[block.1] - extra[block.0]];
                    let mut fill: Vec<usize> = (block.0..block.1)
                        .map(|j| extra[j] - extra[block.0])
                        .collect();
                    let mut cursor = BlockCursor::new(old, cols, block);
                    for i in 0..n {
                        let row = if i >= moved_from {
                            &cols[new[i]..new[i + 1]]
                        } else {
                            &cols[old[i]..old[i + 1]]
                        };
                        let start = row.partition_point(|&c| (c as usize) < block.0);
                        for &c in &row[start..] {
                            let j = c as usize;
                            if j >= block.1 {
                                break;
                            }
                            if j != i && has_row[j] && cursor.find(j, i).is_none() {
                                out[fill[j - block.0]] = i as u32;
                                fill[j - block.0] += 1;
                            }
                        }
                    }
                    out
                })
                .collect()
        };
        // Row r moves from offsets[r] to new_offsets[r]; from the last row
        // down, each written from its end, no unread entry is overwritten
        // (a write position is never below the read position).
        for (&(_, block), extras) in chunk.iter().zip(&found).rev() {
            let base = extra_offsets[block.0];
            for r in (block.0..block.1).rev() {
                let (start, end) = (offsets[r], offsets[r + 1]);
                let extras = &extras[extra_offsets[r] - base..extra_offsets[r + 1] - base];
                let mut write = new_offsets[r + 1];
                let mut read = end;
                let mut e = extras.len();
                while read > start || e > 0 {
                    write -= 1;
                    let take_old = e == 0 || (read > start && columns[read - 1] > extras[e - 1]);
                    if take_old {
                        read -= 1;
                        columns[write] = columns[read];
                        values[write] = values[read];
                    } else {
                        e -= 1;
                        columns[write] = extras[e];
                        values[write] = 0.0;
                    }
                }
            }
        }
        moved_from = chunk[0].1 .0;
    }
    *offsets = new_offsets;
}

/// The symmetric coupling S = (A F + (A F)^T) / 2, applied without being
/// stored: the engine's factors stay in place (their union pattern) until
/// the balancing is done, so that what changed can still be measured.
/// Entry (a, b) gives half its coupling to S_ab and half to S_ba; one
/// towards a patch without a row (b) stays whole in S_ab.
struct Coupling<'a> {
    parts: Parts<'a>,
    chunks: Vec<(usize, usize)>,
    /// Whether each patch has a row (read once per factor and product).
    has_row: Vec<bool>,
    /// One scatter vector per row range, allocated once for every
    /// product of the balancing (a Newton step takes tens).
    scratch: std::sync::Mutex<Vec<Vec<f64>>>,
}

impl<'a> Coupling<'a> {
    fn new(parts: Parts<'a>) -> Coupling<'a> {
        let n = parts.offsets.len() - 1;
        let chunks = row_chunks(parts.offsets, 4 * rayon::current_num_threads());
        let has_row = (0..n).map(|i| parts.has_row(i)).collect();
        let scratch = std::sync::Mutex::new(vec![vec![0.0; n]; chunks.len()]);
        Coupling {
            parts,
            chunks,
            has_row,
            scratch,
        }
    }

    /// out = S v, on every core (each row range scatters into its own
    /// vector; the vectors are then summed).
    fn multiply(&self, v: &[f64], out: &mut [f64]) {
        let p = &self.parts;
        let has_row = &self.has_row;
        let mut scratch = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        scratch
            .par_iter_mut()
            .zip(&self.chunks)
            .for_each(|(acc, &(lo, hi))| {
                acc.iter_mut().for_each(|x| *x = 0.0);
                for a in lo..hi {
                    let mut own = 0.0;
                    for k in p.offsets[a]..p.offsets[a + 1] {
                        let b = p.columns[k] as usize;
                        let g = p.coupling(a, k);
                        if has_row[b] {
                            own += 0.5 * g * v[b];
                            acc[b] += 0.5 * g * v[a];
                        } else {
                            own += g * v[b];
                        }
                    }
                    acc[a] += own;
                }
            });
        let scratch = &*scratch;
        out.par_iter_mut()
            .enumerate()
            .with_min_len(1024)
            .for_each(|(i, o)| *o = scratch.iter().map(|acc| acc[i]).sum());
    }

    /// S_ii.
    fn diagonal(&self, i: usize) -> f64 {
        let p = &self.parts;
        let cols = &p.columns[p.offsets[i]..p.offsets[i + 1]];
        cols.binary_search(&(i as u32))
            .map(|k| p.coupling(i, p.offsets[i] + k))
            .unwrap_or(0.0)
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
/// notes). `f` is copied first; [`into_reciprocal`] works in its place.
pub fn make_reciprocal(
    f: &CompactCsr,
    areas: &[f64],
    options: &ReciprocityOptions,
) -> Result<ReciprocalMatrix, ReciprocityError> {
    check_areas(f, areas)?;
    into_reciprocal(f.clone(), areas, options)
}

/// [`make_reciprocal`] in the matrix's own storage: the arrays grow by the
/// entries missing on one side (the union pattern) and nothing else of the
/// matrix's size is allocated, so a matrix that fits a memory budget stays
/// within it. Time: a few passes over the factors in row order, and one
/// product with S per balancing step.
pub fn into_reciprocal(
    f: CompactCsr,
    areas: &[f64],
    options: &ReciprocityOptions,
) -> Result<ReciprocalMatrix, ReciprocityError> {
    check_areas(&f, areas)?;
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
    let row_sums = f.row_sums();
    let nnz_before = f.nnz();
    let (mut offsets, mut columns, mut values, scales) = f.into_parts();
    let has_row: Vec<bool> = (0..n).map(|i| offsets[i + 1] > offsets[i]).collect();
    let free: Vec<bool> = (0..n)
        .map(|i| {
            has_row[i]
                && options
                    .close_tolerance
                    .is_some_and(|t| row_sums[i] > 0.0 && (row_sums[i] - 1.0).abs() <= t)
        })
        .collect();
    let walk = Parts {
        offsets: &offsets,
        columns: &columns,
        values: &values,
        scales: &scales,
        areas,
    }
    .walk_pairs();
    let mut report = ReciprocityReport {
        rows: has_row.iter().filter(|&&h| h).count(),
        closed_rows: free.iter().filter(|&&c| c).count(),
        nnz_before,
        reciprocity_error_before: walk.error(),
        max_row_sum_error_before: (0..n)
            .filter(|&i| free[i])
            .map(|i| (row_sums[i] - 1.0).abs())
            .fold(0.0, f64::max),
        ..ReciprocityReport::default()
    };
    report.empty_rows = n - report.rows;
    report.open_rows = report.rows - report.closed_rows;
    insert_missing(&mut offsets, &mut columns, &mut values, &walk.missing);
    drop(walk);

    let coupling = Coupling::new(Parts {
        offsets: &offsets,
        columns: &columns,
        values: &values,
        scales: &scales,
        areas,
    });
    let balanced = if report.closed_rows > 0 {
        balance(&coupling, areas, &free, options)
    } else {
        Balance {
            d: vec![1.0; n],
            newton_steps: 0,
            inner_steps: 0,
            residual: 0.0,
            converged: true,
        }
    };
    drop(coupling);
    report.newton_steps = balanced.newton_steps;
    report.inner_steps = balanced.inner_steps;
    report.balance_residual = balanced.residual;
    report.converged = balanced.converged;
    let d = balanced.d;

    // F'_ij = d_i S_ij d_j / A_i, written over the engine's factors pair by
    // pair (both halves of a pair at once), with what changed measured on
    // the way; the row scale then puts each f32 row sum back to its f64
    // value (exactly 1 when closed).
    let Written {
        exact,
        stored,
        change,
    } = write_reciprocal(
        (&offsets, &columns),
        &mut values,
        &scales,
        areas,
        &d,
        &has_row,
    );
    let mut out_scales = vec![1.0f64; n];
    for i in 0..n {
        let target = if free[i] { 1.0 } else { exact[i] };
        if stored[i] > 0.0 && target > 0.0 {
            out_scales[i] = target / stored[i];
        }
    }
    // Drop factors that rounded to zero (a pass only when there are any).
    if values.par_iter().any(|&v| v <= 0.0) {
        let (mut kept, mut start) = (0usize, 0usize);
        for i in 0..n {
            let end = offsets[i + 1];
            for k in start..end {
                if values[k] > 0.0 {
                    values[kept] = values[k];
                    columns[kept] = columns[k];
                    kept += 1;
                }
            }
            start = end;
            offsets[i + 1] = kept;
        }
        values.truncate(kept);
        columns.truncate(kept);
    }
    let mut matrix = CompactCsr::try_from_parts(n, offsets, columns, values)?;
    matrix.set_row_scales(out_scales)?;

    report.added_entries = change.added;
    report.nnz_after = matrix.nnz();
    report.max_relative_change = change.max;
    report.rms_relative_change = if change.changed > 0 {
        (change.sum_sq / change.changed as f64).sqrt()
    } else {
        0.0
    };
    report.moved_mass = if change.total > 0.0 {
        change.moved / change.total
    } else {
        0.0
    };
    let (o, c, v) = matrix.parts();
    report.reciprocity_error_after = Parts {
        offsets: o,
        columns: c,
        values: v,
        scales: matrix.row_scales(),
        areas,
    }
    .walk_pairs()
    .error();
    let sums_after = matrix.row_sums();
    report.max_row_sum_error_after = (0..n)
        .filter(|&i| free[i])
        .map(|i| (sums_after[i] - 1.0).abs())
        .fold(0.0, f64::max);
    Ok(ReciprocalMatrix { matrix, report })
}

/// The row sums and the change of [`write_reciprocal`].
struct Written {
    /// Each row's sum of the new factors in f64.
    exact: Vec<f64>,
    /// The same of the factors as stored (rounded to f32).
    stored: Vec<f64>,
    change: Change,
}

/// The entries one block of [`blocks`] writes in [`write_reciprocal`]:
/// every pair (i, j) with i < j and j in the block is written by it, both
/// halves, so the blocks own disjoint entries: row i's entries above the
/// diagonal whose column lies in the block, and the block's rows' entries
/// on and below the diagonal.
#[derive(Default)]
struct BlockEntries<'v> {
    /// (row i, the position of its first entry here, the entries): row
    /// i's entries above the diagonal with a column in the block, rows in
    /// increasing order.
    upper: Vec<(usize, usize, &'v mut [f32])>,
    /// (the position of the first entry, the entries) of each row of the
    /// block, on and below the diagonal, in order.
    lower: Vec<(usize, &'v mut [f32])>,
}

/// Groups of blocks [`write_reciprocal`] runs apart, each summing its rows
/// on its own: a fixed number, so that the sums (added in group order) do
/// not depend on the number of threads.
const WRITE_GROUPS: usize = 16;

/// F'_ij = d_i S_ij d_j / A_i over the union pattern, S_ij the mean of
/// the pair's two couplings (a factor towards a patch without a row keeps
/// its coupling), written into `values` in place on every core: each
/// block of rows j writes its pairs (i < j) through the entries it owns
/// ([`BlockEntries`]), finding (j, i) with one forward position per row
/// of the block as [`BlockCursor`] does. `pattern` is (offsets, columns).
fn write_reciprocal(
    pattern: (&[usize], &[u32]),
    values: &mut [f32],
    scales: &[f64],
    areas: &[f64],
    d: &[f64],
    has_row: &[bool],
) -> Written {
    let (offsets, columns) = pattern;
    let n = offsets.len() - 1;
    let all = blocks(n);
    let mut owned: Vec<BlockEntries<'_>> = all.iter().map(|_| BlockEntries::default()).collect();
    let mut rest: &mut [f32] = values;
    for i in 0..n {
        let (row, tail) = std::mem::take(&mut rest).split_at_mut(offsets[i + 1] - offsets[i]);
        rest = tail;
        let cols = &columns[offsets[i]..offsets[i + 1]];
        let diagonal_end = cols.partition_point(|&c| c as usize <= i);
        let (lower, mut upper) = row.split_at_mut(diagonal_end);
        owned[i / BLOCK_ROWS].lower.push((offsets[i], lower));
        let (mut at, mut upper_cols) = (offsets[i] + diagonal_end, &cols[diagonal_end..]);
        while let Some(&first) = upper_cols.first() {
            let b = first as usize / BLOCK_ROWS;
            let len = upper_cols.partition_point(|&c| (c as usize) < (b + 1) * BLOCK_ROWS);
            let (segment, tail) = std::mem::take(&mut upper).split_at_mut(len);
            owned[b].upper.push((i, at, segment));
            upper = tail;
            upper_cols = &upper_cols[len..];
            at += len;
        }
    }
    let groups = WRITE_GROUPS.min(all.len()).max(1);
    let mut grouped: Vec<Vec<(usize, BlockEntries<'_>)>> =
        (0..groups).map(|_| Vec::new()).collect();
    for ((b, block), entries) in all.into_iter().zip(owned) {
        grouped[b % groups].push((block.0, entries));
    }
    let sums: Vec<Written> = grouped
        .into_par_iter()
        .map(|group| {
            let mut out = Written {
                exact: vec![0.0; n],
                stored: vec![0.0; n],
                change: Change::default(),
            };
            for (first_row, entries) in group {
                let BlockEntries { upper, mut lower } = entries;
                let mut cursor = vec![0usize; lower.len()];
                for (i, at, segment) in upper {
                    let cols = &columns[at..at + segment.len()];
                    for (slot, &j) in segment.iter_mut().zip(cols) {
                        let j = j as usize;
                        let old_ij = *slot as f64 * scales[i];
                        let gij = areas[i] * old_ij;
                        if !has_row[j] {
                            // A factor towards a patch without a row (d_j
                            // = 1): it keeps the engine's value up to d_i.
                            let new_ij = d[i] * gij * d[j] / areas[i];
                            out.change.add(areas[i], old_ij, new_ij);
                            *slot = new_ij as f32;
                            out.exact[i] += new_ij;
                            out.stored[i] += *slot as f64;
                            continue;
                        }
                        let (start, row_j) = &mut lower[j - first_row];
                        let cols_j = &columns[*start..*start + row_j.len()];
                        let q = &mut cursor[j - first_row];
                        while *q < cols_j.len() && (cols_j[*q] as usize) < i {
                            *q += 1;
                        }
                        assert!(
                            *q < cols_j.len() && cols_j[*q] as usize == i,
                            "the union pattern holds (j, i) wherever it holds (i, j)"
                        );
                        let old_ji = row_j[*q] as f64 * scales[j];
                        let s = 0.5 * (gij + areas[j] * old_ji);
                        let (new_ij, new_ji) =
                            (d[i] * s * d[j] / areas[i], d[i] * s * d[j] / areas[j]);
                        out.change.add(areas[i], old_ij, new_ij);
                        out.change.add(areas[j], old_ji, new_ji);
                        *slot = new_ij as f32;
                        row_j[*q] = new_ji as f32;
                        out.exact[i] += new_ij;
                        out.exact[j] += new_ji;
                        out.stored[i] += *slot as f64;
                        out.stored[j] += row_j[*q] as f64;
                    }
                }
                // The diagonal, and factors towards patches without a row;
                // the rest below the diagonal were written as pairs above.
                for (offset, (start, row_j)) in lower.iter_mut().enumerate() {
                    let j = first_row + offset;
                    let cols_j = &columns[*start..*start + row_j.len()];
                    for (slot, &i) in row_j.iter_mut().zip(cols_j) {
                        let i = i as usize;
                        if i != j && has_row[i] {
                            continue;
                        }
                        let old_ji = *slot as f64 * scales[j];
                        let new_ji = d[j] * areas[j] * old_ji * d[i] / areas[j];
                        out.change.add(areas[j], old_ji, new_ji);
                        *slot = new_ji as f32;
                        out.exact[j] += new_ji;
                        out.stored[j] += *slot as f64;
                    }
                }
            }
            out
        })
        .collect();
    let mut total = Written {
        exact: vec![0.0; n],
        stored: vec![0.0; n],
        change: Change::default(),
    };
    for group in sums {
        for i in 0..n {
            total.exact[i] += group.exact[i];
            total.stored[i] += group.stored[i];
        }
        total.change.merge(&group.change);
    }
    total
}

/// What moved between the factors as computed and the reciprocal ones.
#[derive(Default)]
struct Change {
    max: f64,
    sum_sq: f64,
    changed: usize,
    added: usize,
    moved: f64,
    total: f64,
}

impl Change {
    fn add(&mut self, area: f64, old: f64, new: f64) {
        if old > 0.0 {
            let rel = (new - old).abs() / old;
            self.max = self.max.max(rel);
            self.sum_sq += rel * rel;
            self.changed += 1;
        } else if new as f32 > 0.0 {
            self.added += 1;
        }
        self.moved += area * (new - old).abs();
        self.total += area * old;
    }

    fn merge(&mut self, other: &Change) {
        self.max = self.max.max(other.max);
        self.sum_sq += other.sum_sq;
        self.changed += other.changed;
        self.added += other.added;
        self.moved += other.moved;
        self.total += other.total;
    }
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

    /// The segment table and the binary search find the same entries, and
    /// the table is not made where it would pass the columns and the
    /// fixed bound (a million patches of which one has a row: 4 GiB).
    #[test]
    fn segments_by_search_are_those_of_the_table_and_the_table_is_bounded() {
        let n: usize = 3000;
        let mut rng = SplitMix64(7);
        let mut offsets = vec![0usize];
        let mut columns = Vec::new();
        for i in 0..n {
            if i % 3 != 0 {
                let mut row: Vec<u32> = (0..40)
                    .map(|_| (rng.next_u64() % n as u64) as u32)
                    .collect();
                row.sort_unstable();
                row.dedup();
                columns.extend(row);
            }
            offsets.push(columns.len());
        }
        let table = Segments::new(&offsets, &columns);
        assert!(matches!(table, Segments::Table { .. }));
        for i in 0..n {
            for b in 0..n.div_ceil(BLOCK_ROWS) {
                let by_table = table.of(&offsets, &columns, i, b);
                assert_eq!(
                    by_table,
                    Segments::Search.of(&offsets, &columns, i, b),
                    "{i} {b}"
                );
                for k in by_table {
                    assert_eq!(columns[k] as usize / BLOCK_ROWS, b);
                }
            }
        }
        assert_eq!(Segments::table_bytes(1_000_000, 12_000), None);
        assert_eq!(
            Segments::table_bytes(1_000_000, 1_000_000_000),
            Some(1_000_000 * 978 * 4)
        );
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

    /// A non-reciprocal matrix with factors missing on either side, an
    /// empty row and diagonal entries, against S = (A F + (A F)^T) / 2 and
    /// the reciprocity error summed pair by pair over a dense copy; more
    /// than two blocks of rows ([`BLOCK_ROWS`]), so that pairs across
    /// blocks are found too.
    #[test]
    fn the_passes_in_row_order_match_a_dense_computation() {
        let n = 2 * BLOCK_ROWS + 52;
        let mut rng = SplitMix64(42);
        let mut dense_f = vec![vec![0.0f32; n]; n];
        for (i, row) in dense_f.iter_mut().enumerate() {
            if i == 17 {
                continue; // no row
            }
            for (j, v) in row.iter_mut().enumerate() {
                if rng.next_f64() < 0.01 && (j != i || i % 7 == 0) {
                    *v = rng.uniform(0.001, 0.05) as f32;
                }
            }
        }
        let rows: Vec<&[f32]> = dense_f.iter().map(|r| &r[..]).collect();
        let f = dense(&rows);
        let areas: Vec<f64> = (0..n).map(|_| rng.uniform(0.5, 2.0)).collect();
        let has_row = |i: usize| i != 17;
        let g = |i: usize, j: usize| areas[i] * dense_f[i][j] as f64;
        let (mut diff, mut total) = (0.0, 0.0);
        for i in 0..n {
            for j in i + 1..n {
                if has_row(i) && has_row(j) {
                    diff += (g(i, j) - g(j, i)).abs();
                    total += g(i, j) + g(j, i);
                }
            }
        }
        let error = reciprocity_error(&f, &areas).unwrap();
        assert!(
            (error - diff / total).abs() < 1e-12,
            "{error} vs {}",
            diff / total
        );
        let out = make_reciprocal(&f, &areas, &ReciprocityOptions::default()).unwrap();
        let mut added = 0;
        for i in 0..n {
            for j in 0..n {
                let s = if !has_row(i) {
                    0.0
                } else if has_row(j) {
                    0.5 * (g(i, j) + g(j, i))
                } else {
                    g(i, j)
                };
                let got = effective(&out.matrix, i, j);
                assert!(
                    (got - s / areas[i]).abs() < 1e-7,
                    "F'_{i}{j} = {got}, expected {}",
                    s / areas[i]
                );
                if s > 0.0 && dense_f[i][j] == 0.0 {
                    added += 1;
                }
            }
        }
        assert!(added > 0);
        assert_eq!(out.report.added_entries, added);
        assert_eq!(out.report.nnz_after, f.nnz() + added);
        assert!((out.report.reciprocity_error_before - diff / total).abs() < 1e-12);
        assert!(out.report.reciprocity_error_after < 1e-7);
    }
}
