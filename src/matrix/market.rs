//! Matrix Market files of the form-factor matrix (coordinate, real,
//! general; written and read through nalgebra-sparse's io), so that a
//! repeated or resumed run need not recompute its form factors. Writing goes
//! through a temporary file renamed into place, so a killed run never
//! leaves half a matrix; reading checks the size against the mesh.

use super::{CompactCsr, MatrixError};
use nalgebra_sparse::io::{load_coo_from_matrix_market_file, save_to_matrix_market};
use nalgebra_sparse::{CooMatrix, CsrMatrix};
use std::path::Path;

/// Writes `matrix` (its stored f32 factors; row scales are not saved) to
/// `path` atomically.
pub fn save_matrix_market(path: &Path, matrix: &CompactCsr) -> Result<(), MatrixError> {
    let io_err = |source| MatrixError::Io {
        path: path.to_path_buf(),
        source,
    };
    crate::atomic_file::write_atomically(path, |out| {
        save_to_matrix_market(out, &matrix.to_nalgebra())
            .map_err(|e| std::io::Error::other(e.to_string()))
    })
    .map_err(io_err)
}

/// Reads a form-factor matrix from `path` and checks that it is
/// `expected_patches` square. Duplicate entries are summed (as Matrix Market
/// readers do); negative or non-finite factors are refused.
pub fn load_matrix_market(path: &Path, expected_patches: usize) -> Result<CompactCsr, MatrixError> {
    if !path.exists() {
        return Err(MatrixError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        });
    }
    let coo: CooMatrix<f32> =
        load_coo_from_matrix_market_file(path).map_err(|e| MatrixError::MatrixMarket {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    if coo.nrows() != expected_patches || coo.ncols() != expected_patches {
        return Err(MatrixError::PatchCountMismatch {
            path: path.to_path_buf(),
            expected: expected_patches,
            rows: coo.nrows(),
            cols: coo.ncols(),
        });
    }
    let csr = CsrMatrix::from(&coo);
    CompactCsr::from_nalgebra(&csr).map_err(|e| MatrixError::MatrixMarket {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}
