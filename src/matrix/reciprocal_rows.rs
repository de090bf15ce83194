//! Reciprocal rows for a matrix that does not fit in memory: the same
//! averaging of A_i F_ij with A_j F_ji that [`super::reciprocity`] does on
//! a matrix in memory, done on rows that live in a [`PatchCache`] (memory
//! and disk tier), so that `rrv compute` solves the same system whatever
//! its `--cache` budget.
//!
//! Why: hemicube rows are not reciprocal (about 10 % per pair on the
//! Cornell box at divide 2000), and the averaged system is the one every
//! solver solves when the matrix fits. Without this step a run past its
//! budget solved the rows as computed: measured on the Cornell box at
//! divide 2000, 2.8 % rms and up to 38 % per patch away from the same run
//! in memory.
//!
//! How: [`ReciprocalRowsEngine`] is a [`FormFactorEngine`] over a filled
//! cache of the rows as computed. It reads every row twice in patch order
//! (sequential reads of the disk tier): once to count the entries of each
//! column of F, which cuts the patches into buckets of consecutive columns
//! of at most `bucket_bytes` of entries each, and once to scatter every
//! entry (j, i, A_i F_ij) into its bucket's scratch file (unlinked, in the
//! spill directory; about 6 bytes an entry, [`RecordCursor`]). Asked for row j, it reads j's bucket back (once per
//! bucket when rows come in order) and merges row j with column j: F'_jk = (A_j F_jk + A_k F_kj) / (2 A_j) where
//! patch k has a row, F_jk where it has none (as in memory). The averaged
//! rows go into a second cache; a closed scene's rows are then closed by a
//! row scale (the in-memory path balances them symmetrically instead; the
//! two differ by the closure error, about 1e-4).
//!
//! The rows as computed must stay readable while the averaged cache is
//! filled; afterwards [`RawRows::release`] frees them when every averaged
//! row is kept (in memory or on disk). An averaged row that must be
//! recomputed after that is an error ([`FormFactorError::RowsReleased`]),
//! never a row made from something else.

use super::{MatrixError, PatchCache, RowSource};
use crate::formfactor::{FormFactorEngine, FormFactorError, FormFactorRow};
use crate::mesh::{Mesh, PatchId};
use std::io::{Read, Seek, SeekFrom, Write};
use std::ops::{ControlFlow, Range};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// The rows as computed, shared between the pipeline (which releases them
/// once the averaged rows are all kept) and the engine that averages them.
#[derive(Clone)]
pub struct RawRows(Arc<Mutex<Option<Box<PatchCache>>>>);

impl RawRows {
    /// Shares `cache`, filled with the rows as computed.
    pub fn new(cache: Box<PatchCache>) -> RawRows {
        RawRows(Arc::new(Mutex::new(Some(cache))))
    }

    /// Frees the rows as computed (memory and spill file).
    pub fn release(&self) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) = None;
    }

    /// Whether the rows as computed are still held.
    #[cfg(test)]
    fn is_held(&self) -> bool {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).is_some()
    }
}

/// What a [`ReciprocalRowsEngine`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct AveragingStats {
    /// Passes over all rows as computed (two: counting, scattering).
    pub passes: usize,
    /// Buckets of columns read back from the scratch files (each once
    /// when the rows are asked for in order).
    pub buckets_read: usize,
    /// Most column entries held at once.
    pub peak_column_entries: usize,
    /// Bytes written to the scratch files of columns (about 6 an entry).
    pub scratch_bytes: u64,
}

/// Serves the averaged rows of the rows as computed in a [`RawRows`].
pub struct ReciprocalRowsEngine {
    mesh: Arc<Mesh>,
    raw: RawRows,
    areas: Vec<f64>,
    has_row: Vec<bool>,
    /// First column of each bucket, and the number of patches at the end.
    bucket_starts: Vec<usize>,
    /// Each bucket's entries (j, i, A_i F_ij), i rising within each j.
    bucket_files: Vec<std::fs::File>,
    scratch_dir: PathBuf,
    bucket: Range<usize>,
    /// Entries of each column of F (rows with a row only).
    column_counts: Vec<usize>,
    /// The columns of `bucket`, back to back: column j (j in `bucket`) is
    /// `entries[column_starts[j - bucket.start]..column_starts[j - bucket.start + 1]]`,
    /// (i, A_i F_ij) for every row i, i rising. Sized exactly from the
    /// counts, so a bucket takes its `bucket_bytes` and no more.
    entries: Vec<(u32, f32)>,
    column_starts: Vec<usize>,
    /// The last patch with a row, after which the columns are freed.
    last_row: Option<usize>,
    stats: Arc<Mutex<AveragingStats>>,
}

/// One scattered entry (j, i, A_i F_ij) in a bucket file, compactly:
/// rows are scattered in increasing order and a row's senders are
/// increasing, so the row is a varint step from the bucket's previous
/// entry's (0: the same row; k >= 1: k rows on, or row k - 1 for the
/// bucket's first entry), the column a varint (after a step of 0 the gap
/// from the previous entry's column, minus one; else its offset in the
/// bucket), then the value as f32. About 6 bytes an entry where three words took 12: room2 at divide
/// 0.1 (2 G factors) would have needed 24 GB of scratch.
#[derive(Clone, Copy, Default)]
struct RecordCursor {
    /// The row and column of the previous entry, or `None` before the
    /// first.
    previous: Option<(u32, u32)>,
}

/// The most bytes one record takes: two 5-byte varints (of u32) and the
/// value.
const RECORD_MAX_BYTES: usize = 14;

impl RecordCursor {
    /// Appends the record of (`offset` = j - first, `row` = i, `value`) to
    /// `out`, returning its length.
    fn encode(
        &mut self,
        offset: u32,
        row: u32,
        value: f32,
        out: &mut [u8; RECORD_MAX_BYTES],
    ) -> usize {
        // Callers scatter rows in increasing order and a row's senders
        // increasing (the row invariant); anything else would wrap below.
        debug_assert!(self
            .previous
            .is_none_or(|(i, j)| row > i || (row == i && offset > j)));
        let (step, column) = match self.previous {
            Some((i, j)) if i == row => (0, offset - j - 1),
            Some((i, _)) => (row - i, offset),
            None => (row + 1, offset),
        };
        let mut len = 0;
        for mut v in [step, column] {
            while v >= 0x80 {
                out[len] = (v as u8) | 0x80;
                v >>= 7;
                len += 1;
            }
            out[len] = v as u8;
            len += 1;
        }
        out[len..len + 4].copy_from_slice(&value.to_le_bytes());
        self.previous = Some((row, offset));
        len + 4
    }

    /// Reads the next record from `input`: (offset in the bucket, row,
    /// value). A malformed record is `InvalidData`.
    fn decode(&mut self, input: &mut impl Read) -> std::io::Result<(u32, u32, f32)> {
        let bad =
            |what: &str| std::io::Error::new(std::io::ErrorKind::InvalidData, what.to_owned());
        let step = read_varint(input)?;
        let gap_or_offset = read_varint(input)?;
        let (row, offset) = match (self.previous, step) {
            (Some((i, j)), 0) => (u64::from(i), u64::from(j) + 1 + gap_or_offset),
            (None, 0) => return Err(bad("a bucket's first entry continues no row")),
            (previous, step) => (
                previous.map_or(step - 1, |(i, _)| u64::from(i) + step),
                gap_or_offset,
            ),
        };
        let (row, offset) = match (u32::try_from(row), u32::try_from(offset)) {
            (Ok(r), Ok(o)) => (r, o),
            _ => return Err(bad("a bucket entry's row or column out of range")),
        };
        let mut value = [0u8; 4];
        input.read_exact(&mut value)?;
        self.previous = Some((row, offset));
        Ok((offset, row, f32::from_le_bytes(value)))
    }
}

/// A LEB128 varint from a reader.
fn read_varint(input: &mut impl Read) -> std::io::Result<u64> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let mut byte = [0u8; 1];
        input.read_exact(&mut byte)?;
        v |= u64::from(byte[0] & 0x7f) << shift;
        if byte[0] < 0x80 {
            return Ok(v);
        }
    }
    Err(std::io::Error::new(
        std::io::ErrorKind::InvalidData,
        "a bucket entry's varint is too long",
    ))
}

/// Bytes of one gathered column entry.
const COLUMN_ENTRY_BYTES: usize = std::mem::size_of::<(u32, f32)>();

impl ReciprocalRowsEngine {
    /// Averages the rows in `raw` with the patch areas `areas` (the
    /// system's: exposed areas where patches are partly hidden);
    /// `has_row[i]` says whether row i exists (the rows the cache was
    /// filled with); a bucket holds at most `bucket_bytes` of column
    /// entries (at least one column); the scratch files go in
    /// `scratch_dir`. Reads every row twice.
    pub fn new(
        mesh: Arc<Mesh>,
        raw: RawRows,
        areas: Vec<f64>,
        has_row: Vec<bool>,
        bucket_bytes: usize,
        scratch_dir: &Path,
    ) -> Result<ReciprocalRowsEngine, FormFactorError> {
        let n = mesh.patch_count();
        for (what, len) in [("areas", areas.len()), ("row flags", has_row.len())] {
            if len != n {
                return Err(FormFactorError::PatchCountMismatch {
                    what,
                    len,
                    patches: n,
                });
            }
        }
        let rows_error = |e| FormFactorError::Rows(Box::new(e));
        let scratch_error = |source| {
            FormFactorError::Rows(Box::new(MatrixError::Scratch {
                dir: scratch_dir.to_path_buf(),
                source,
            }))
        };
        let mut guard = raw.0.lock().unwrap_or_else(|e| e.into_inner());
        let cache = guard.as_mut().ok_or(FormFactorError::RowsReleased)?;
        let mut column_counts = vec![0usize; n];
        for (i, &has) in has_row.iter().enumerate() {
            if has {
                for &j in cache.row(i).map_err(rows_error)?.senders {
                    column_counts[j as usize] += 1;
                }
            }
        }
        let bucket_entries = (bucket_bytes / COLUMN_ENTRY_BYTES).max(1);
        let mut bucket_starts = vec![0];
        let mut bucket_of = vec![0u32; n];
        let mut entries = 0;
        for j in 0..n {
            if entries > 0 && entries + column_counts[j] > bucket_entries {
                bucket_starts.push(j);
                entries = 0;
            }
            entries += column_counts[j];
            bucket_of[j] = (bucket_starts.len() - 1) as u32;
        }
        bucket_starts.push(n);
        let buckets = bucket_starts.len() - 1;
        let buffer = (bucket_bytes / buckets.max(1)).clamp(1 << 12, 1 << 16);
        let mut writers = (0..buckets)
            .map(|_| {
                tempfile::tempfile_in(scratch_dir)
                    .map(|f| std::io::BufWriter::with_capacity(buffer, f))
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(scratch_error)?;
        let mut record = [0u8; RECORD_MAX_BYTES];
        let mut cursors = vec![RecordCursor::default(); buckets];
        let mut scratch_bytes = 0u64;
        for (i, &has) in has_row.iter().enumerate() {
            if !has {
                continue;
            }
            let row = cache.row(i).map_err(rows_error)?;
            for (&j, &f) in row.senders.iter().zip(row.factors) {
                let g = (areas[i] * row.scale * f64::from(f)) as f32;
                let b = bucket_of[j as usize] as usize;
                let offset = j - bucket_starts[b] as u32;
                let len = cursors[b].encode(offset, i as u32, g, &mut record);
                writers[b]
                    .write_all(&record[..len])
                    .map_err(scratch_error)?;
                scratch_bytes += len as u64;
            }
        }
        let bucket_files = writers
            .into_iter()
            .map(|w| w.into_inner().map_err(|e| e.into_error()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(scratch_error)?;
        drop(guard);
        let last_row = has_row.iter().rposition(|&h| h);
        Ok(ReciprocalRowsEngine {
            mesh,
            raw,
            areas,
            has_row,
            bucket_starts,
            bucket_files,
            scratch_dir: scratch_dir.to_path_buf(),
            bucket: 0..0,
            column_counts,
            last_row,
            entries: Vec::new(),
            column_starts: Vec::new(),
            stats: Arc::new(Mutex::new(AveragingStats {
                passes: 2,
                scratch_bytes,
                ..AveragingStats::default()
            })),
        })
    }

    /// A handle on what the engine did, readable after the engine has gone
    /// into a cache.
    pub fn stats_handle(&self) -> Arc<Mutex<AveragingStats>> {
        self.stats.clone()
    }

    /// Reads back the columns of the bucket that holds column `j`.
    fn gather(&mut self, j: usize) -> Result<(), FormFactorError> {
        let b = self.bucket_starts.partition_point(|&s| s <= j) - 1;
        let (first, end) = (self.bucket_starts[b], self.bucket_starts[b + 1]);
        let scratch_error = |source| {
            FormFactorError::Rows(Box::new(MatrixError::Scratch {
                dir: self.scratch_dir.clone(),
                source,
            }))
        };
        let mut column_starts = Vec::with_capacity(end - first + 1);
        let mut total = 0;
        for &count in &self.column_counts[first..end] {
            column_starts.push(total);
            total += count;
        }
        column_starts.push(total);
        let mut cursor = column_starts[..end - first].to_vec();
        self.entries.clear();
        self.entries.resize(total, (0, 0.0));
        // Streamed through a small buffer: the file is never held whole.
        let file = &mut self.bucket_files[b];
        file.seek(SeekFrom::Start(0)).map_err(scratch_error)?;
        let mut reader = std::io::BufReader::with_capacity(1 << 20, &mut *file);
        let mut cursor_in_file = RecordCursor::default();
        for _ in 0..total {
            let (offset, row, g) = cursor_in_file.decode(&mut reader).map_err(scratch_error)?;
            let column = offset as usize;
            let slot = cursor
                .get_mut(column)
                .filter(|c| **c < column_starts[column + 1])
                .ok_or_else(|| {
                    scratch_error(std::io::Error::new(
                        std::io::ErrorKind::InvalidData,
                        "a column entry outside its bucket",
                    ))
                })?;
            self.entries[*slot] = (row, g);
            *slot += 1;
        }
        self.column_starts = column_starts;
        let entries = total;
        self.bucket = first..end;
        let mut stats = self.stats.lock().unwrap_or_else(|e| e.into_inner());
        stats.buckets_read += 1;
        stats.peak_column_entries = stats.peak_column_entries.max(entries);
        Ok(())
    }

    /// The averaged row j.
    fn averaged_row(&mut self, j: usize) -> Result<FormFactorRow, FormFactorError> {
        if !self.has_row[j] {
            return Ok(FormFactorRow::default());
        }
        if !self.bucket.contains(&j) {
            self.gather(j)?;
        }
        let k = j - self.bucket.start;
        let column = &self.entries[self.column_starts[k]..self.column_starts[k + 1]];
        let mut guard = self.raw.0.lock().unwrap_or_else(|e| e.into_inner());
        let cache = guard.as_mut().ok_or(FormFactorError::RowsReleased)?;
        let (mut senders, mut factors) = (Vec::new(), Vec::new());
        let row = cache
            .row(j)
            .map_err(|e| FormFactorError::Rows(Box::new(e)))?;
        let a_j = self.areas[j];
        let (mut a, mut b) = (0, 0);
        while a < row.senders.len() || b < column.len() {
            let ca = row.senders.get(a).copied().unwrap_or(u32::MAX);
            let cb = column.get(b).map_or(u32::MAX, |c| c.0);
            let k = ca.min(cb);
            let g_jk = if ca == k {
                a_j * row.scale * f64::from(row.factors[a])
            } else {
                0.0
            };
            let g_kj = if cb == k { f64::from(column[b].1) } else { 0.0 };
            if ca == k {
                a += 1;
            }
            if cb == k {
                b += 1;
            }
            // A patch without a row leaves A_j F_jk unaveraged.
            let s = if self.has_row[k as usize] {
                0.5 * (g_jk + g_kj)
            } else {
                g_jk
            };
            let f = (s / a_j) as f32;
            if f > 0.0 {
                senders.push(k);
                factors.push(f);
            }
        }
        drop(guard);
        if Some(j) == self.last_row {
            // The last row with a row: an in-order fill is done, and the
            // columns (half the budget) go now rather than with the
            // engine, which the averaged cache keeps through the solve.
            // A row asked again gathers its bucket again.
            self.entries = Vec::new();
            self.column_starts = Vec::new();
            self.bucket = 0..0;
        }
        Ok(FormFactorRow::from_sorted(senders, factors))
    }
}

impl FormFactorEngine for ReciprocalRowsEngine {
    fn describe(&self) -> String {
        "rows as computed, made reciprocal out of core".to_owned()
    }

    fn mesh(&self) -> &Mesh {
        &self.mesh
    }

    fn compute_rows(
        &mut self,
        receivers: &[PatchId],
    ) -> Result<Vec<FormFactorRow>, FormFactorError> {
        receivers
            .iter()
            .map(|r| self.averaged_row(r.index()))
            .collect()
    }

    fn stream_rows(
        &mut self,
        receivers: &[PatchId],
        sink: &mut dyn FnMut(usize, FormFactorRow) -> ControlFlow<()>,
    ) -> Result<(), FormFactorError> {
        for (k, r) in receivers.iter().enumerate() {
            let row = self.averaged_row(r.index())?;
            if sink(k, row).is_break() {
                break;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matrix::reciprocity::{make_reciprocal, ReciprocityOptions};
    use crate::matrix::synthetic::{
        mesh_with_areas, random_reciprocal, MatrixEngine, RandomSystemShape,
    };
    use crate::matrix::{CacheConfig, CompactCsr};

    /// A random non-reciprocal matrix (every row perturbed) over a mesh.
    fn skewed(n: usize) -> (Arc<Mesh>, CompactCsr) {
        let (areas, f) = random_reciprocal(RandomSystemShape {
            patches: n,
            nonzeros_per_row: 12,
            row_sum_range: (0.5, 0.95),
            local_fraction: 0.8,
            seed: 7,
        });
        let mesh = mesh_with_areas(&areas);
        let rows: Vec<FormFactorRow> = (0..n)
            .map(|i| {
                let mut row = f.row_owned(i);
                row.scale_factors(|k, _| 1.0 + 0.2 * (((i * 7 + k * 13) % 11) as f32 / 10.0 - 0.5));
                row
            })
            .collect();
        (Arc::new(mesh), CompactCsr::from_rows(&rows).unwrap())
    }

    fn averaged_out_of_core(
        mesh: &Arc<Mesh>,
        f: &CompactCsr,
        has_row: &[bool],
        budget: usize,
        bucket_bytes: usize,
    ) -> (Vec<FormFactorRow>, AveragingStats) {
        let areas: Vec<f64> = mesh.patches().iter().map(|p| p.area).collect();
        let engine = MatrixEngine::new(&areas, Arc::new(f.clone())).unwrap();
        // Exact rows past the budget: the comparison is then to f32 rounding.
        let config = CacheConfig {
            budget_bytes: budget,
            encoding: crate::matrix::RowEncoding::Exact,
            ..CacheConfig::default()
        };
        let spill = tempfile::tempdir().unwrap();
        let mut raw = PatchCache::new(Box::new(engine), has_row.to_vec(), config).unwrap();
        raw.enable_spill(spill.path(), 1 << 30).unwrap();
        raw.fill().unwrap();
        let raw = RawRows::new(Box::new(raw));
        let mut averaging = ReciprocalRowsEngine::new(
            mesh.clone(),
            raw.clone(),
            areas.clone(),
            has_row.to_vec(),
            bucket_bytes,
            spill.path(),
        )
        .unwrap();
        let stats = averaging.stats_handle();
        let ids: Vec<PatchId> = (0..f.patch_count()).map(|i| PatchId(i as u32)).collect();
        let rows = averaging.compute_rows(&ids).unwrap();
        let stats = *stats.lock().unwrap();
        (rows, stats)
    }

    #[test]
    fn averaged_rows_equal_the_in_memory_averaging_whatever_the_bucket() {
        let n = 300;
        let (mesh, f) = skewed(n);
        let mut has_row = vec![true; n];
        has_row[17] = false; // a patch without reflectivity: no row
        let mut with_gap = f.clone();
        with_gap = {
            let rows: Vec<FormFactorRow> = (0..n)
                .map(|i| {
                    if has_row[i] {
                        with_gap.row_owned(i)
                    } else {
                        FormFactorRow::default()
                    }
                })
                .collect();
            CompactCsr::from_rows(&rows).unwrap()
        };
        let areas: Vec<f64> = mesh.patches().iter().map(|p| p.area).collect();
        let expected = make_reciprocal(&with_gap, &areas, &ReciprocityOptions::default())
            .unwrap()
            .matrix;
        for (bucket_bytes, least_buckets) in [(usize::MAX / 2, 1), (4096, 3), (1, n / 2)] {
            let (rows, stats) =
                averaged_out_of_core(&mesh, &with_gap, &has_row, 8192, bucket_bytes);
            assert_eq!(stats.passes, 2, "{stats:?}");
            assert!(stats.buckets_read >= least_buckets, "{stats:?}");
            for (i, row) in rows.iter().enumerate() {
                let want = expected.row_view(i);
                assert_eq!(row.senders(), want.senders, "row {i}");
                for (a, b) in row.factors().iter().zip(want.factors) {
                    let b = *b as f64 * want.scale;
                    assert!(
                        (*a as f64 - b).abs() <= 1e-6 * b.abs().max(1e-6),
                        "row {i}: {a} against {b}"
                    );
                }
            }
            // Reciprocal: A_i F'_ij = A_j F'_ji.
            for (i, row) in rows.iter().enumerate() {
                for (&j, &v) in row.senders().iter().zip(row.factors()) {
                    let back = &rows[j as usize];
                    if let Ok(k) = back.senders().binary_search(&(i as u32)) {
                        let lhs = areas[i] * v as f64;
                        let rhs = areas[j as usize] * back.factors()[k] as f64;
                        assert!((lhs - rhs).abs() <= 1e-6 * lhs.max(rhs), "{i}, {j}");
                    }
                }
            }
        }
    }

    /// A closed non-reciprocal matrix: reciprocal rows summing to 1, each
    /// factor perturbed by up to +-0.5 %, so rows stay within 1e-2 of 1.
    fn closed_skewed(n: usize) -> (Arc<Mesh>, CompactCsr) {
        let (areas, mut f) = random_reciprocal(RandomSystemShape {
            patches: n,
            nonzeros_per_row: 16,
            row_sum_range: (1.0, 1.0),
            local_fraction: 0.7,
            seed: 23,
        });
        f.close_rows(1e-3);
        let rows: Vec<FormFactorRow> = (0..n)
            .map(|i| {
                let view = f.row_view(i);
                let mut row = f.row_owned(i);
                row.scale_factors(|k, _| {
                    let wobble = 1.0 + 0.01 * (((i * 5 + k * 11) % 9) as f64 / 8.0 - 0.5);
                    (view.scale * wobble) as f32
                });
                row
            })
            .collect();
        (
            Arc::new(mesh_with_areas(&areas)),
            CompactCsr::from_rows(&rows).unwrap(),
        )
    }

    /// The rows as computed in a spilling cache of `budget` bytes, and an
    /// averaging engine over them with buckets of `bucket_bytes`.
    fn averaging_engine(
        mesh: &Arc<Mesh>,
        f: &CompactCsr,
        budget: usize,
        bucket_bytes: usize,
        dir: &Path,
    ) -> (RawRows, ReciprocalRowsEngine) {
        let n = f.patch_count();
        let areas: Vec<f64> = mesh.patches().iter().map(|p| p.area).collect();
        let engine = MatrixEngine::new(&areas, Arc::new(f.clone())).unwrap();
        let config = CacheConfig {
            budget_bytes: budget,
            ..CacheConfig::default()
        };
        let mut raw = PatchCache::new(Box::new(engine), vec![true; n], config).unwrap();
        raw.enable_spill(dir, 1 << 30).unwrap();
        assert!(!raw.fill().unwrap(), "past the budget");
        assert!(raw.keeps_every_needed_row());
        let raw = RawRows::new(Box::new(raw));
        let averaging = ReciprocalRowsEngine::new(
            mesh.clone(),
            raw.clone(),
            areas,
            vec![true; n],
            bucket_bytes,
            dir,
        )
        .unwrap();
        (raw, averaging)
    }

    #[test]
    fn a_closed_scene_averaged_out_of_core_is_closed_and_solves_as_in_memory() {
        use crate::scene::Rgb;
        use crate::solve::{GaussSeidel, RadiositySystem, SolveParams, Solver};
        let n = 600;
        let (mesh, f) = closed_skewed(n);
        let areas: Vec<f64> = mesh.patches().iter().map(|p| p.area).collect();
        let dir = tempfile::tempdir().unwrap();
        // A tenth of the matrix in memory, buckets of about 2 KiB.
        let (raw, averaging) = averaging_engine(&mesh, &f, f.nnz() * 8 / 10, 2048, dir.path());
        let config = CacheConfig {
            budget_bytes: f.nnz() * 8 / 10,
            close_rows: Some(1e-2),
            ..CacheConfig::default()
        };
        let mut averaged = PatchCache::new(Box::new(averaging), vec![true; n], config).unwrap();
        averaged.enable_spill(dir.path(), 1 << 30).unwrap();
        assert!(!averaged.fill().unwrap());
        assert!(averaged.keeps_every_needed_row());
        raw.release();
        assert!(averaged.stats().spilled_rows > 0, "{:?}", averaged.stats());
        // Every averaged row is closed by its scale, compact or not.
        for i in 0..n {
            let sum = averaged.row(i).unwrap().sum();
            assert!((sum - 1.0).abs() <= 1e-9, "row {i} sums to {sum}");
        }
        // The in-memory path: averaged and balanced symmetrically.
        let close = ReciprocityOptions {
            close_tolerance: Some(1e-2),
            ..ReciprocityOptions::default()
        };
        let mut in_memory = make_reciprocal(&f, &areas, &close).unwrap().matrix;
        let emission = (0..n)
            .map(|i| {
                if i % 37 == 0 {
                    Rgb::new(1.0, 2.0, 3.0)
                } else {
                    Rgb::BLACK
                }
            })
            .collect();
        let system = RadiositySystem::new(areas, emission, vec![Rgb::new(0.8, 0.6, 0.4); n]);
        let params = SolveParams {
            tolerance: 1e-10,
            max_iterations: 2000,
            reference: None,
        };
        let a = GaussSeidel
            .solve_silent(&system, &mut in_memory, &params)
            .unwrap();
        let b = GaussSeidel
            .solve_silent(&system, &mut averaged, &params)
            .unwrap();
        assert!(a.info.converged && b.info.converged);
        assert_eq!(averaged.stats().recomputed_rows, 0);
        // Compact factors (1.7e-4) and closure by a scale instead of the
        // symmetric balance (about 1e-4 per row) move a closed scene's
        // radiosity by a few 1e-4, not more.
        let worst = a
            .radiosity
            .iter()
            .zip(&b.radiosity)
            .flat_map(|(x, y)| (0..3).map(move |c| ((x[c] - y[c]) / x[c]).abs()))
            .fold(0.0f64, f64::max);
        assert!(worst <= 2e-3, "{worst:e}");
    }

    #[test]
    fn averaged_rows_asked_out_of_order_across_buckets_are_the_same_rows() {
        let n = 300;
        let (mesh, f) = skewed(n);
        let dir = tempfile::tempdir().unwrap();
        let (_raw, mut in_order) = averaging_engine(&mesh, &f, 8192, 1024, dir.path());
        let ids: Vec<PatchId> = (0..n).map(|i| PatchId(i as u32)).collect();
        let expected = in_order.compute_rows(&ids).unwrap();
        let buckets = in_order.bucket_starts.len() - 1;
        assert!(buckets >= 10, "{buckets} buckets");
        assert_eq!(
            in_order.stats_handle().lock().unwrap().buckets_read,
            buckets
        );
        let (_raw, mut shuffled) = averaging_engine(&mesh, &f, 8192, 1024, dir.path());
        // Back and forth between the first and the last buckets, then
        // backwards, each row asked twice in a row once.
        let mut order: Vec<usize> = (0..n / 2).flat_map(|k| [k, n - 1 - k]).collect();
        order.extend((0..n).rev());
        order.insert(7, order[7]);
        for &i in &order {
            let row = shuffled.compute_rows(&[PatchId(i as u32)]).unwrap();
            assert_eq!(row[0].senders(), expected[i].senders(), "row {i}");
            assert_eq!(row[0].factors(), expected[i].factors(), "row {i}");
        }
        let read = shuffled.stats_handle().lock().unwrap().buckets_read;
        assert!(
            read > 2 * buckets,
            "{read} bucket reads for {buckets} buckets"
        );
    }

    #[test]
    fn a_spill_file_full_during_the_averaged_fill_recomputes_from_the_rows_as_computed() {
        let n = 300;
        let (mesh, f) = skewed(n);
        let dir = tempfile::tempdir().unwrap();
        let (_raw, mut reference) = averaging_engine(&mesh, &f, 8192, 4096, dir.path());
        let ids: Vec<PatchId> = (0..n).map(|i| PatchId(i as u32)).collect();
        let expected = reference.compute_rows(&ids).unwrap();
        let (raw, averaging) = averaging_engine(&mesh, &f, 8192, 4096, dir.path());
        let config = CacheConfig {
            budget_bytes: 4096,
            encoding: crate::matrix::RowEncoding::Exact,
            ..CacheConfig::default()
        };
        let mut averaged = PatchCache::new(Box::new(averaging), vec![true; n], config).unwrap();
        // Room for a handful of rows only.
        averaged.enable_spill(dir.path(), 2000).unwrap();
        assert!(!averaged.fill().unwrap());
        assert!(averaged.spill_failure().unwrap().contains("limit"));
        // The pipeline keeps the rows as computed in this case (it
        // releases them only when every averaged row is kept).
        assert!(!averaged.keeps_every_needed_row());
        assert!(raw.is_held());
        for pass in 0..2 {
            for (i, want) in expected.iter().enumerate() {
                let row = averaged.row(i).unwrap();
                assert_eq!(row.senders, want.senders(), "pass {pass}, row {i}");
                assert_eq!(row.factors, want.factors(), "pass {pass}, row {i}");
            }
        }
        assert!(averaged.stats().recomputed_rows > 0);
        // Once they are released, a row that must be recomputed is an
        // error, never a row made from something else.
        raw.release();
        let missing = (0..n)
            .find(|&i| !averaged.is_resident(i) && !averaged.is_on_disk(i))
            .expect("rows kept nowhere");
        let e = averaged.row(missing).expect_err("an error");
        assert!(
            matches!(&e, MatrixError::Engine(FormFactorError::RowsReleased)),
            "{e:?}"
        );
    }

    #[test]
    fn bucket_records_round_trip_and_malformed_ones_are_errors() {
        // Rows in increasing order, columns increasing within a row, gaps
        // and steps of every varint length.
        let mut entries = Vec::new();
        for (row, columns) in [
            (0u32, vec![0u32, 1, 2, 200, 70_000]),
            (1, vec![5]),
            (300, vec![0, 127, 128, 16_384]),
            (3_000_000, vec![4_000_000_000]),
        ] {
            for c in columns {
                entries.push((c, row, row as f32 * 0.5 + c as f32));
            }
        }
        let mut file = Vec::new();
        let mut cursor = RecordCursor::default();
        let mut record = [0u8; RECORD_MAX_BYTES];
        for &(offset, row, value) in &entries {
            let len = cursor.encode(offset, row, value, &mut record);
            file.extend_from_slice(&record[..len]);
        }
        assert!(file.len() < entries.len() * 12, "{} bytes", file.len());
        let mut input = &file[..];
        let mut cursor = RecordCursor::default();
        for &expected in &entries {
            assert_eq!(cursor.decode(&mut input).unwrap(), expected);
        }
        assert!(input.is_empty());
        // Truncated, and a first entry that claims to continue a row.
        let mut cut = &file[..file.len() - 2];
        let mut cursor = RecordCursor::default();
        let errors = (0..entries.len())
            .filter_map(|_| cursor.decode(&mut cut).err())
            .count();
        assert!(errors > 0);
        let mut continuing = &[0u8, 0, 0, 0, 0, 0][..];
        let error = RecordCursor::default().decode(&mut continuing).unwrap_err();
        assert_eq!(error.kind(), std::io::ErrorKind::InvalidData);
        let mut endless = &[0xffu8; 16][..];
        assert!(read_varint(&mut endless).is_err());
    }

    #[test]
    fn released_rows_are_an_error_not_a_row() {
        let n = 40;
        let (mesh, f) = skewed(n);
        let areas: Vec<f64> = mesh.patches().iter().map(|p| p.area).collect();
        let engine = MatrixEngine::new(&areas, Arc::new(f.clone())).unwrap();
        let mut raw =
            PatchCache::new(Box::new(engine), vec![true; n], CacheConfig::default()).unwrap();
        raw.fill().unwrap();
        let raw = RawRows::new(Box::new(raw));
        let mut averaging = ReciprocalRowsEngine::new(
            mesh.clone(),
            raw.clone(),
            areas,
            vec![true; n],
            1 << 20,
            &std::env::temp_dir(),
        )
        .unwrap();
        assert!(averaging.compute_rows(&[PatchId(3)]).is_ok());
        raw.release();
        assert!(!raw.is_held());
        // Row 3's bucket is gathered, but the row itself is gone.
        assert!(matches!(
            averaging.compute_rows(&[PatchId(3)]),
            Err(FormFactorError::RowsReleased)
        ));
    }
}
