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
//! spill directory). Asked for row j, it reads j's bucket back (once per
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
    /// Column j (j in `bucket`): (i, A_i F_ij) for every row i, i rising.
    columns: Vec<Vec<(u32, f32)>>,
    stats: Arc<Mutex<AveragingStats>>,
}

/// Bytes of one scattered entry: column, row, A_i F_ij.
const RECORD_BYTES: usize = 12;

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
        let mut record = [0u8; RECORD_BYTES];
        for (i, &has) in has_row.iter().enumerate() {
            if !has {
                continue;
            }
            let row = cache.row(i).map_err(rows_error)?;
            for (&j, &f) in row.senders.iter().zip(row.factors) {
                let g = (areas[i] * row.scale * f64::from(f)) as f32;
                record[..4].copy_from_slice(&j.to_le_bytes());
                record[4..8].copy_from_slice(&(i as u32).to_le_bytes());
                record[8..].copy_from_slice(&g.to_le_bytes());
                writers[bucket_of[j as usize] as usize]
                    .write_all(&record)
                    .map_err(scratch_error)?;
            }
        }
        let bucket_files = writers
            .into_iter()
            .map(|w| w.into_inner().map_err(|e| e.into_error()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(scratch_error)?;
        drop(guard);
        Ok(ReciprocalRowsEngine {
            mesh,
            raw,
            areas,
            has_row,
            bucket_starts,
            bucket_files,
            scratch_dir: scratch_dir.to_path_buf(),
            bucket: 0..0,
            columns: Vec::new(),
            stats: Arc::new(Mutex::new(AveragingStats {
                passes: 2,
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
        let file = &mut self.bucket_files[b];
        let mut bytes = Vec::new();
        file.seek(SeekFrom::Start(0)).map_err(scratch_error)?;
        file.read_to_end(&mut bytes).map_err(scratch_error)?;
        self.columns = vec![Vec::new(); end - first];
        for record in bytes.chunks_exact(RECORD_BYTES) {
            let word = |k: usize| [record[k], record[k + 1], record[k + 2], record[k + 3]];
            let column = u32::from_le_bytes(word(0)) as usize;
            let row = u32::from_le_bytes(word(4));
            let g = f32::from_le_bytes(word(8));
            self.columns[column - first].push((row, g));
        }
        let entries = bytes.len() / RECORD_BYTES;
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
        let column = &self.columns[j - self.bucket.start];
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
