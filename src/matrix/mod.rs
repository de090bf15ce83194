//! The form-factor matrix between the engines and the solvers: compact
//! sparse rows (`u32` sender index, `f32` factor), a byte-budgeted
//! [`PatchCache`] that keeps rows from a [`FormFactorEngine`](crate::formfactor::FormFactorEngine)
//! in memory, in a compact encoding past the budget ([`encoding`]) and in a
//! spill file ([`spill`]), and recomputes the ones it had to drop, a
//! compact CSR matrix ([`CompactCsr`]) assembled once every row fits, and
//! Matrix Market files.
//!
//! Solvers read rows through the small [`RowSource`] trait, so the same
//! Gauss-Seidel or shooting code runs on a fully assembled matrix and on a
//! cache that recomputes rows behind their back; they never learn where a
//! row came from.
//!
//! Why a CSR of our own instead of `nalgebra_sparse::CsrMatrix<f32>`: that
//! type stores every column index as `usize` (8 bytes), so a factor costs 12
//! bytes instead of 8. A 10k-patch room with 3000 non-zeros per row is 30M
//! factors: 360 MB against 240 MB, the difference between fitting the
//! default cache budget or not. [`CompactCsr`] checks the same invariants as
//! nalgebra-sparse on construction and converts to and from it for Matrix
//! Market I/O ([`market`]).

// Row loops read offsets, columns and values by the same index.
#![allow(clippy::needless_range_loop)]

pub mod cache;
pub mod csr;
pub mod encoding;
pub mod market;
pub mod reciprocal_rows;
pub mod reciprocity;
pub mod spill;
pub mod synthetic;

pub use cache::{
    CacheConfig, CachePhase, CacheProgress, CacheReporter, CacheStats, IntoCsrError, LostMass,
    PatchCache, CACHE_BYTES_PER_PATCH,
};
pub use csr::CompactCsr;
pub use encoding::RowEncoding;

pub use market::{load_matrix_market, save_matrix_market};

use crate::formfactor::FormFactorError;
use crate::scene::Rgb;
use std::path::PathBuf;

/// A borrowed row F_i* as a solver sees it.
#[derive(Clone, Copy, Debug)]
pub struct RowView<'a> {
    /// Sending patch indices, strictly increasing.
    pub senders: &'a [u32],
    /// The factor of each sender.
    pub factors: &'a [f32],
    /// A factor, applied in f64, that every stored factor of the row is
    /// multiplied by: 1 unless rows were closed (see
    /// [`CompactCsr::close_rows`]), when it puts the f64 row sum back to
    /// exactly 1 despite the f32 storage.
    pub scale: f64,
}

impl RowView<'_> {
    /// `scale * sum_j F_ij x_j` for the three channels of `x`, in f64.
    #[inline]
    pub fn gather(&self, x: &[Rgb]) -> Rgb {
        let mut acc = [0.0f64; 3];
        for (&j, &f) in self.senders.iter().zip(self.factors) {
            let xj = &x[j as usize].0;
            let f = f as f64;
            acc[0] += f * xj[0];
            acc[1] += f * xj[1];
            acc[2] += f * xj[2];
        }
        Rgb([
            acc[0] * self.scale,
            acc[1] * self.scale,
            acc[2] * self.scale,
        ])
    }

    /// [`RowView::gather`] and the effective row sum together, in one pass.
    #[inline]
    pub fn gather_sum(&self, x: &[Rgb]) -> (Rgb, f64) {
        let mut acc = [0.0f64; 3];
        let mut sum = 0.0f64;
        for (&j, &f) in self.senders.iter().zip(self.factors) {
            let xj = &x[j as usize].0;
            let f = f as f64;
            acc[0] += f * xj[0];
            acc[1] += f * xj[1];
            acc[2] += f * xj[2];
            sum += f;
        }
        let s = self.scale;
        (Rgb([acc[0] * s, acc[1] * s, acc[2] * s]), sum * s)
    }

    /// The effective row sum `scale * sum_j F_ij`, in f64.
    pub fn sum(&self) -> f64 {
        self.factors.iter().map(|&f| f as f64).sum::<f64>() * self.scale
    }
}

/// Rows read ahead of a sweep by [`RowSource::read_block`]: each row's
/// senders and factors back to back in one buffer, with its scale, in the
/// order asked for. The values are those [`RowSource::row`] gives, bit for
/// bit, so a solver that applies them in order computes what it would row
/// by row.
#[derive(Clone, Debug, Default)]
pub struct RowBlock {
    rows: Vec<u32>,
    offsets: Vec<usize>,
    senders: Vec<u32>,
    factors: Vec<f32>,
    scales: Vec<f64>,
}

impl RowBlock {
    /// Empties the block, keeping its buffers.
    pub fn clear(&mut self) {
        self.rows.clear();
        self.offsets.clear();
        self.senders.clear();
        self.factors.clear();
        self.scales.clear();
    }

    /// Rows held.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether no row is held.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The patch index of the k-th row held.
    pub fn row_index(&self, k: usize) -> usize {
        self.rows[k] as usize
    }

    /// The k-th row held.
    pub fn view(&self, k: usize) -> RowView<'_> {
        let start = if k == 0 { 0 } else { self.offsets[k - 1] };
        let range = start..self.offsets[k];
        RowView {
            senders: &self.senders[range.clone()],
            factors: &self.factors[range],
            scale: self.scales[k],
        }
    }

    /// Appends a copy of row `i`.
    pub fn push(&mut self, i: usize, row: RowView<'_>) {
        self.rows.push(i as u32);
        self.senders.extend_from_slice(row.senders);
        self.factors.extend_from_slice(row.factors);
        self.offsets.push(self.senders.len());
        self.scales.push(row.scale);
    }

    /// Appends rows `rows` with `lengths` factors each, their senders,
    /// factors and scales zero for the caller to write: returns one
    /// (senders, factors, scale) per row, disjoint, so that the rows can
    /// be written side by side.
    pub(crate) fn reserve_rows(
        &mut self,
        rows: &[u32],
        lengths: &[usize],
    ) -> Vec<(&mut [u32], &mut [f32], &mut f64)> {
        let first = self.senders.len();
        let first_row = self.scales.len();
        let total: usize = lengths.iter().sum();
        self.rows.extend_from_slice(rows);
        self.scales.resize(first_row + rows.len(), 0.0);
        let mut end = first;
        for &len in lengths {
            end += len;
            self.offsets.push(end);
        }
        self.senders.resize(first + total, 0);
        self.factors.resize(first + total, 0.0);
        let mut senders = &mut self.senders[first..];
        let mut factors = &mut self.factors[first..];
        let mut out = Vec::with_capacity(lengths.len());
        for (&len, scale) in lengths.iter().zip(&mut self.scales[first_row..]) {
            let (s, s_rest) = std::mem::take(&mut senders).split_at_mut(len);
            let (f, f_rest) = std::mem::take(&mut factors).split_at_mut(len);
            out.push((s, f, scale));
            senders = s_rest;
            factors = f_rest;
        }
        out
    }
}

/// Where a solver gets rows from: an assembled [`CompactCsr`] or a
/// [`PatchCache`] that may recompute them.
pub trait RowSource {
    /// Number of patches (rows and columns).
    fn patch_count(&self) -> usize;

    /// Row `i`. May call an engine (and fail) when the row is not resident.
    fn row(&mut self, i: usize) -> Result<RowView<'_>, MatrixError>;

    /// A hint that rows `rows` will be asked for next, so that a cache can
    /// compute its misses in one engine batch. Does nothing by default.
    fn prefetch(&mut self, rows: &[u32]) -> Result<(), MatrixError> {
        let _ = rows;
        Ok(())
    }

    /// Rows `rows` (a sweep's next rows, in order) copied into `out`
    /// (cleared first), as [`RowSource::row`] gives them. The default
    /// prefetches them and copies them one by one; the patch cache decodes
    /// and reads them back from disk side by side on the rayon pool, which
    /// is what makes a sweep past the budget fast.
    fn read_block(&mut self, rows: &[u32], out: &mut RowBlock) -> Result<(), MatrixError> {
        out.clear();
        self.prefetch(rows)?;
        for &i in rows {
            let row = self.row(i as usize)?;
            out.push(i as usize, row);
        }
        Ok(())
    }

    /// The whole matrix, when it is assembled in memory; solvers use it for
    /// parallel sweeps.
    fn as_csr(&self) -> Option<&CompactCsr> {
        None
    }
}

/// Which rows a solve needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RowUse {
    /// Gathering methods (Jacobi, Gauss-Seidel, SOR, CG, direct) read row i
    /// to update B_i: only patches that reflect in some channel need one
    /// (a patch with zero reflectivity everywhere has B_i = E_i).
    Gathering,
    /// Shooting reads row j to distribute patch j's unshot radiosity: every
    /// patch that reflects or emits needs one.
    Shooting,
}

/// For each patch, whether a solve of kind `row_use` will ask for its row.
/// Patches for which this is false are the "skipped" rows.
pub fn needed_rows(emission: &[Rgb], reflectivity: &[Rgb], row_use: RowUse) -> Vec<bool> {
    reflectivity
        .iter()
        .zip(emission)
        .map(|(rho, e)| match row_use {
            RowUse::Gathering => !rho.is_black(),
            RowUse::Shooting => !rho.is_black() || !e.is_black(),
        })
        .collect()
}

/// Which invariant of a form-factor matrix (or of what goes with it) is
/// broken: the reason of [`MatrixError::Invalid`].
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum InvalidMatrix {
    /// More patches than 32-bit indices number.
    #[error("{patches} patches do not fit u32 indices")]
    TooManyPatches {
        /// The patch count.
        patches: usize,
    },
    /// The row offsets are not one more than the rows.
    #[error("{got} row offsets for {rows} rows (expected {})", rows + 1)]
    OffsetCount {
        /// Offsets given.
        got: usize,
        /// Rows.
        rows: usize,
    },
    /// Column indices and values differ in number (in a row, or in all).
    #[error("{}{columns} column indices but {values} factors", row.map(|r| format!("row {r}: ")).unwrap_or_default())]
    Lengths {
        /// The row, when one row is meant.
        row: Option<usize>,
        /// Column indices.
        columns: usize,
        /// Factors.
        values: usize,
    },
    /// The offsets do not run from 0 to the number of factors.
    #[error("row offsets must run from 0 to {nnz}, got {first} to {last}")]
    OffsetEnds {
        /// The first offset.
        first: usize,
        /// The last offset.
        last: usize,
        /// Stored factors.
        nnz: usize,
    },
    /// An offset is smaller than the one before it.
    #[error("row offsets decrease at row {row}")]
    DecreasingOffsets {
        /// The row whose end comes before its start.
        row: usize,
    },
    /// A column index names no patch.
    #[error("row {row} has column {column} outside {patches} patches")]
    ColumnOutOfRange {
        /// The row.
        row: usize,
        /// The column.
        column: u32,
        /// The patches.
        patches: usize,
    },
    /// The columns of a row are not strictly increasing.
    #[error("row {row}: columns not strictly increasing ({column} after {previous})")]
    ColumnOrder {
        /// The row.
        row: usize,
        /// The column out of order.
        column: u32,
        /// The column before it.
        previous: u32,
    },
    /// A factor is negative or not finite.
    #[error("row {row} has form factor {value} (must be finite and >= 0)")]
    Factor {
        /// The row.
        row: usize,
        /// The factor.
        value: f32,
    },
    /// A row scale is not finite and positive.
    #[error("row scale {0} (must be finite and > 0)")]
    Scale(f64),
    /// The matrix is not square.
    #[error("form-factor matrix must be square, got {rows}x{cols}")]
    NotSquare {
        /// Rows.
        rows: usize,
        /// Columns.
        cols: usize,
    },
    /// Something given per patch has the wrong length.
    #[error("{got} {what} for {patches} patches")]
    PerPatch {
        /// What ("areas", "row scales", "needed-row flags").
        what: &'static str,
        /// Entries given.
        got: usize,
        /// Patches.
        patches: usize,
    },
    /// The form-factor threshold is negative or not finite.
    #[error("threshold must be a finite value >= 0, got {0}")]
    Threshold(f32),
    /// A row the cache computed is not there (a bug of the cache).
    #[error("row {0} was computed but is neither resident nor staged")]
    RowLost(usize),
}

/// What can go wrong in the matrix layer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MatrixError {
    /// The engine failed to compute rows.
    #[error("form-factor engine failed")]
    Engine(#[from] FormFactorError),
    /// The engine returned a different number of rows than asked for.
    #[error("form-factor engine returned {got} rows for {asked} receivers")]
    EngineRowCount {
        /// Rows asked for.
        asked: usize,
        /// Rows returned.
        got: usize,
    },
    /// A row, a CSR part or a file entry breaks the matrix invariants.
    #[error("invalid form-factor matrix: {0}")]
    Invalid(#[from] InvalidMatrix),
    /// A row index outside the matrix.
    #[error("row {row} requested from a matrix of {patches} patches")]
    RowOutOfRange {
        /// The row asked for.
        row: usize,
        /// The matrix size.
        patches: usize,
    },
    /// A Matrix Market file is for a different number of patches.
    #[error("{}: matrix is {rows}x{cols}, but the mesh has {expected} patches", path.display())]
    PatchCountMismatch {
        /// The file.
        path: PathBuf,
        /// Patches the mesh has.
        expected: usize,
        /// Rows in the file.
        rows: usize,
        /// Columns in the file.
        cols: usize,
    },
    /// A Matrix Market file could not be parsed.
    #[error("{}: {message}", path.display())]
    MatrixMarket {
        /// The file.
        path: PathBuf,
        /// What the parser said.
        message: String,
    },
    /// Writing a matrix file failed (the environment's failure).
    #[error("cannot write {}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The disk tier of the cache could not be made (the environment's
    /// failure).
    #[error(transparent)]
    Spill(#[from] spill::SpillCreateError),
    /// A scratch file of the cache (the columns gathered to average rows
    /// that do not fit in memory) could not be made, written or read
    /// back: the environment's failure.
    #[error("the cache's scratch file in {} failed", dir.display())]
    Scratch {
        /// The directory of the file.
        dir: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Reading a matrix file failed.
    #[error("{}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}
