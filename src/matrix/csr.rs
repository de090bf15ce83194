//! A square compressed-sparse-row matrix with `u32` column indices and `f32`
//! values (8 bytes per factor), plus one f64 scale per row. Its constructor
//! checks the invariants nalgebra-sparse checks (offsets start at 0, never
//! decrease, end at the value count; columns in range and strictly
//! increasing within a row) and, in addition, that every value is finite
//! and non-negative, as form factors are.

use super::{InvalidMatrix, MatrixError, RowSource, RowView};
use crate::formfactor::FormFactorRow;
use rayon::prelude::*;

/// The form-factor matrix F, row i holding F_i*.
#[derive(Clone, Debug, PartialEq)]
pub struct CompactCsr {
    patch_count: usize,
    offsets: Vec<usize>,
    columns: Vec<u32>,
    values: Vec<f32>,
    row_scale: Vec<f64>,
}

impl CompactCsr {
    /// A matrix from its CSR parts, checked. Every row scale is 1.
    pub fn try_from_parts(
        patch_count: usize,
        offsets: Vec<usize>,
        columns: Vec<u32>,
        values: Vec<f32>,
    ) -> Result<CompactCsr, MatrixError> {
        if patch_count > u32::MAX as usize {
            return Err(InvalidMatrix::TooManyPatches {
                patches: patch_count,
            }
            .into());
        }
        if offsets.len() != patch_count + 1 {
            return Err(InvalidMatrix::OffsetCount {
                got: offsets.len(),
                rows: patch_count,
            }
            .into());
        }
        if columns.len() != values.len() {
            return Err(InvalidMatrix::Lengths {
                row: None,
                columns: columns.len(),
                values: values.len(),
            }
            .into());
        }
        if offsets[0] != 0 || offsets[patch_count] != values.len() {
            return Err(InvalidMatrix::OffsetEnds {
                first: offsets[0],
                last: offsets[patch_count],
                nnz: values.len(),
            }
            .into());
        }
        // Every offset in order before any row is sliced: a decrease
        // followed by a larger offset would otherwise slice past the end.
        if let Some(row) = (0..patch_count).find(|&i| offsets[i + 1] < offsets[i]) {
            return Err(InvalidMatrix::DecreasingOffsets { row }.into());
        }
        // Rows checked on every core; the first broken row is reported,
        // whatever the thread count.
        let broken = (0..patch_count).into_par_iter().find_map_first(|i| {
            let (start, end) = (offsets[i], offsets[i + 1]);
            let cols = &columns[start..end];
            for k in 0..cols.len() {
                if cols[k] as usize >= patch_count {
                    return Some(InvalidMatrix::ColumnOutOfRange {
                        row: i,
                        column: cols[k],
                        patches: patch_count,
                    });
                }
                if k > 0 && cols[k] <= cols[k - 1] {
                    return Some(InvalidMatrix::ColumnOrder {
                        row: i,
                        column: cols[k],
                        previous: cols[k - 1],
                    });
                }
            }
            values[start..end]
                .iter()
                .find(|v| !v.is_finite() || **v < 0.0)
                .map(|v| InvalidMatrix::Factor { row: i, value: *v })
        });
        if let Some(e) = broken {
            return Err(e.into());
        }
        Ok(CompactCsr {
            patch_count,
            offsets,
            columns,
            values,
            row_scale: vec![1.0; patch_count],
        })
    }

    /// A matrix from one row per patch (`rows.len()` patches), checked.
    pub fn from_rows(rows: &[FormFactorRow]) -> Result<CompactCsr, MatrixError> {
        let nnz: usize = rows.iter().map(|r| r.nnz()).sum();
        let mut offsets = Vec::with_capacity(rows.len() + 1);
        let mut columns = Vec::with_capacity(nnz);
        let mut values = Vec::with_capacity(nnz);
        offsets.push(0);
        for (i, r) in rows.iter().enumerate() {
            if r.senders().len() != r.factors().len() {
                return Err(InvalidMatrix::Lengths {
                    row: Some(i),
                    columns: r.senders().len(),
                    values: r.factors().len(),
                }
                .into());
            }
            columns.extend_from_slice(r.senders());
            values.extend_from_slice(r.factors());
            offsets.push(columns.len());
        }
        CompactCsr::try_from_parts(rows.len(), offsets, columns, values)
    }

    /// Number of patches (rows = columns).
    pub fn patch_count(&self) -> usize {
        self.patch_count
    }

    /// Number of stored factors.
    pub fn nnz(&self) -> usize {
        self.values.len()
    }

    /// Bytes of the stored factors and indices (8 per factor) plus offsets
    /// and row scales.
    pub fn byte_size(&self) -> usize {
        self.values.len() * 8 + self.offsets.len() * 8 + self.row_scale.len() * 8
    }

    /// Row i (panics when out of range; use [`RowSource::row`] for a checked
    /// access).
    #[inline]
    pub fn row_view(&self, i: usize) -> RowView<'_> {
        let (start, end) = (self.offsets[i], self.offsets[i + 1]);
        RowView {
            senders: &self.columns[start..end],
            factors: &self.values[start..end],
            scale: self.row_scale[i],
        }
    }

    /// Row i as an owned [`FormFactorRow`] (without its scale).
    pub fn row_owned(&self, i: usize) -> FormFactorRow {
        let v = self.row_view(i);
        FormFactorRow::from_sorted(v.senders.to_vec(), v.factors.to_vec())
    }

    /// The stored parts: offsets, columns, values.
    pub fn parts(&self) -> (&[usize], &[u32], &[f32]) {
        (&self.offsets, &self.columns, &self.values)
    }

    /// The parts taken out, without a copy: offsets, columns, values and
    /// row scales (see [`CompactCsr::parts`]); the way to rework a matrix
    /// in place and check it again with [`CompactCsr::try_from_parts`].
    pub fn into_parts(self) -> (Vec<usize>, Vec<u32>, Vec<f32>, Vec<f64>) {
        (self.offsets, self.columns, self.values, self.row_scale)
    }

    /// The per-row scale factors.
    pub fn row_scales(&self) -> &[f64] {
        &self.row_scale
    }

    /// Sets the per-row scales (checked: one per row, finite, positive).
    pub fn set_row_scales(&mut self, scales: Vec<f64>) -> Result<(), MatrixError> {
        if scales.len() != self.patch_count {
            return Err(InvalidMatrix::PerPatch {
                what: "row scales",
                got: scales.len(),
                patches: self.patch_count,
            }
            .into());
        }
        if let Some(s) = scales.iter().find(|s| !s.is_finite() || **s <= 0.0) {
            return Err(InvalidMatrix::Scale(*s).into());
        }
        self.row_scale = scales;
        Ok(())
    }

    /// The f64 sum of every stored row, scale applied.
    pub fn row_sums(&self) -> Vec<f64> {
        use rayon::prelude::*;
        (0..self.patch_count)
            .into_par_iter()
            .with_min_len(64)
            .map(|i| self.row_view(i).sum())
            .collect()
    }

    /// Closes the rows of a closed enclosure: every row whose f64 sum is
    /// within `tolerance` of 1 gets the scale 1/sum, so its effective sum is
    /// 1 to f64 precision although its factors are f32. Near rho = 1 the
    /// solution amplifies a row-sum error by 1/(1 - rho), so the f32
    /// rounding of the factors (about 1e-8 of a row sum) would otherwise be
    /// visible. Returns how many rows were closed; other rows (open rows,
    /// empty rows) keep scale 1.
    pub fn close_rows(&mut self, tolerance: f64) -> usize {
        let mut closed = 0;
        for i in 0..self.patch_count {
            let (start, end) = (self.offsets[i], self.offsets[i + 1]);
            let sum: f64 = self.values[start..end].iter().map(|&f| f as f64).sum();
            if sum > 0.0 && (sum - 1.0).abs() <= tolerance {
                self.row_scale[i] = 1.0 / sum;
                closed += 1;
            }
        }
        closed
    }

    /// The same matrix in nalgebra-sparse's CSR type (usize indices).
    pub fn to_nalgebra(&self) -> nalgebra_sparse::CsrMatrix<f32> {
        nalgebra_sparse::CsrMatrix::try_from_csr_data(
            self.patch_count,
            self.patch_count,
            self.offsets.clone(),
            self.columns.iter().map(|&c| c as usize).collect(),
            self.values.clone(),
        )
        .expect("a checked CompactCsr is a valid nalgebra-sparse CSR")
    }

    /// A matrix from nalgebra-sparse's CSR type; it must be square.
    pub fn from_nalgebra(m: &nalgebra_sparse::CsrMatrix<f32>) -> Result<CompactCsr, MatrixError> {
        if m.nrows() != m.ncols() {
            return Err(InvalidMatrix::NotSquare {
                rows: m.nrows(),
                cols: m.ncols(),
            }
            .into());
        }
        let (offsets, cols, values) = m.csr_data();
        CompactCsr::try_from_parts(
            m.nrows(),
            offsets.to_vec(),
            cols.iter().map(|&c| c as u32).collect(),
            values.to_vec(),
        )
    }
}

impl RowSource for CompactCsr {
    fn patch_count(&self) -> usize {
        self.patch_count
    }

    fn row(&mut self, i: usize) -> Result<RowView<'_>, MatrixError> {
        if i >= self.patch_count {
            return Err(MatrixError::RowOutOfRange {
                row: i,
                patches: self.patch_count,
            });
        }
        Ok(self.row_view(i))
    }

    fn as_csr(&self) -> Option<&CompactCsr> {
        Some(self)
    }
}
