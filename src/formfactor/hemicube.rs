//! Hemicube geometry and delta form factors.
//!
//! A hemicube of half-size 1 stands on the receiving patch: a top face of
//! `N x N` pixels at height 1 and four half side faces of `N x N/2` pixels at
//! distance 1. A pixel's delta form factor is the fraction of the
//! receiver's cosine-weighted hemisphere it covers; this module evaluates
//! the exact Cohen–Greenberg expressions at every pixel centre,
//! top dF = dA / (pi (x^2 + y^2 + 1)^2) and side dF = z dA / (pi (y^2 + z^2 + 1)^2)
//! (the 2007 program's table missed one power of r^2, about 13% rms error).
//! The raw table sums to about 1 + 0.54/N^2; normalizing it to sum to 1
//! removes that bias and is the default.
//!
//! All five faces of one hemicube are laid out in one `N x 3N` image, the
//! cell a hemicube gets in the engine's atlas: rows `0..N` the top face,
//! then the four side faces (`+u`, `-u`, `+v`, `-v` of the receiver's
//! tangent frame) of `N/2` rows each. Image row 0 is the top of the face
//! as the rasterizer writes it (for side faces, the row farthest from the
//! receiver's plane). [`HemicubeWeights::cell_weights`] is in that layout,
//! so the reduction walks weights and pixels in step.

use std::f64::consts::PI;

/// The five faces of a hemicube, in the order they sit in a cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HemicubeFace {
    /// Looking along the receiver's normal.
    Top,
    /// Looking along the tangent `u`, up the normal.
    PlusU,
    /// Looking along `-u`.
    MinusU,
    /// Looking along the tangent `v = n x u`.
    PlusV,
    /// Looking along `-v`.
    MinusV,
}

impl HemicubeFace {
    /// Every face, in cell order.
    pub const ALL: [HemicubeFace; 5] = [
        HemicubeFace::Top,
        HemicubeFace::PlusU,
        HemicubeFace::MinusU,
        HemicubeFace::PlusV,
        HemicubeFace::MinusV,
    ];

    /// The face's pixel rectangle inside an `N x 3N` cell: (x, y, width, height).
    pub fn rect_in_cell(self, resolution: u32) -> (u32, u32, u32, u32) {
        let n = resolution;
        let half = n / 2;
        match self {
            HemicubeFace::Top => (0, 0, n, n),
            HemicubeFace::PlusU => (0, n, n, half),
            HemicubeFace::MinusU => (0, n + half, n, half),
            HemicubeFace::PlusV => (0, 2 * n, n, half),
            HemicubeFace::MinusV => (0, 2 * n + half, n, half),
        }
    }
}

/// Why a weight table cannot be built.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum HemicubeError {
    /// The resolution is zero or odd (side faces need `N/2` rows).
    #[error("hemicube resolution must be a positive even number of pixels, got {0}")]
    BadResolution(u32),
    /// The resolution is past [`MAX_RESOLUTION`].
    #[error("hemicube resolution {0} is larger than the most supported, {MAX_RESOLUTION}")]
    TooLarge(u32),
}

/// The largest resolution a table is built for (its cell holds 3 N^2 weights).
pub const MAX_RESOLUTION: u32 = 4096;

/// Delta form factors of every pixel of one hemicube cell.
#[derive(Clone, Debug, PartialEq)]
pub struct HemicubeWeights {
    resolution: u32,
    normalized: bool,
    raw_sum: f64,
    cell: Vec<f32>,
}

/// Raw top-face delta form factor at pixel centre (x, y), pixel area `da`.
fn top_delta(x: f64, y: f64, da: f64) -> f64 {
    let r2 = x * x + y * y + 1.0;
    da / (PI * r2 * r2)
}

/// Raw side-face delta form factor at pixel centre (y across, z up), pixel area `da`.
fn side_delta(y: f64, z: f64, da: f64) -> f64 {
    let r2 = y * y + z * z + 1.0;
    z * da / (PI * r2 * r2)
}

impl HemicubeWeights {
    /// The table for `resolution` pixels across the top face; with
    /// `normalize` every weight is divided by the raw sum so the table sums
    /// to 1.
    pub fn new(resolution: u32, normalize: bool) -> Result<HemicubeWeights, HemicubeError> {
        if resolution == 0 || resolution % 2 == 1 {
            return Err(HemicubeError::BadResolution(resolution));
        }
        if resolution > MAX_RESOLUTION {
            return Err(HemicubeError::TooLarge(resolution));
        }
        let n = resolution as usize;
        let half = n / 2;
        let pixel = 2.0 / n as f64;
        let da = pixel * pixel;
        let centre = |i: usize| -1.0 + (i as f64 + 0.5) * pixel;
        let mut raw = vec![0.0f64; 3 * n * n];
        for py in 0..n {
            for px in 0..n {
                raw[py * n + px] = top_delta(centre(px), centre(py), da);
            }
        }
        let side_face: Vec<f64> = (0..half)
            .flat_map(|py| {
                // Row 0 is the top of the face, farthest from the receiver's plane.
                let z = 1.0 - (py as f64 + 0.5) * pixel;
                (0..n).map(move |px| side_delta(centre(px), z, da))
            })
            .collect();
        for face in 0..4 {
            let start = n * n + face * half * n;
            raw[start..start + half * n].copy_from_slice(&side_face);
        }
        let raw_sum: f64 = raw.iter().sum();
        let scale = if normalize { 1.0 / raw_sum } else { 1.0 };
        Ok(HemicubeWeights {
            resolution,
            normalized: normalize,
            raw_sum,
            cell: raw.iter().map(|&w| (w * scale) as f32).collect(),
        })
    }

    /// Pixels across the top face.
    pub fn resolution(&self) -> u32 {
        self.resolution
    }

    /// Whether the table was scaled to sum to 1.
    pub fn is_normalized(&self) -> bool {
        self.normalized
    }

    /// The sum of the unscaled table (about 1 + 0.54/N^2).
    pub fn raw_sum(&self) -> f64 {
        self.raw_sum
    }

    /// The sum of the table as stored (1 when normalized, up to rounding).
    pub fn sum(&self) -> f64 {
        self.cell.iter().map(|&w| w as f64).sum()
    }

    /// Weights of the `N x 3N` cell, row-major, `N` per row, in the layout
    /// of [`HemicubeFace::rect_in_cell`].
    pub fn cell_weights(&self) -> &[f32] {
        &self.cell
    }

    /// The weight of pixel (x, y) of `face` (y = 0 the face's top row).
    pub fn weight(&self, face: HemicubeFace, x: u32, y: u32) -> f32 {
        let (fx, fy, _, _) = face.rect_in_cell(self.resolution);
        self.cell[((fy + y) * self.resolution + fx + x) as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_sum_exceeds_one_by_the_discretization_bias() {
        for (n, expected) in [(32, 1.00053), (256, 1.0000083)] {
            let w = HemicubeWeights::new(n, false).unwrap();
            let excess = w.raw_sum() - 1.0;
            let expected_excess = expected - 1.0;
            assert!(
                (excess - expected_excess).abs() < 0.05 * expected_excess,
                "N={n}: raw sum {} expected about {expected}",
                w.raw_sum()
            );
            // About 0.54 / N^2 in general.
            assert!((excess * (n * n) as f64 - 0.54).abs() < 0.02);
            assert!((w.sum() - w.raw_sum()).abs() < 1e-5);
        }
    }

    #[test]
    fn normalized_table_sums_to_one() {
        for n in [2, 64, 128, 256] {
            let w = HemicubeWeights::new(n, true).unwrap();
            assert!(w.is_normalized());
            assert!((w.sum() - 1.0).abs() < 1e-5, "N={n}: sum {}", w.sum());
        }
    }

    #[test]
    fn weights_are_symmetric() {
        let n = 64;
        let w = HemicubeWeights::new(n, false).unwrap();
        for y in 0..n {
            for x in 0..n {
                let t = w.weight(HemicubeFace::Top, x, y);
                assert_eq!(t, w.weight(HemicubeFace::Top, n - 1 - x, y));
                assert_eq!(t, w.weight(HemicubeFace::Top, x, n - 1 - y));
                assert_eq!(t, w.weight(HemicubeFace::Top, y, x));
            }
        }
        for face in &HemicubeFace::ALL[1..] {
            for y in 0..n / 2 {
                for x in 0..n {
                    let s = w.weight(*face, x, y);
                    assert_eq!(s, w.weight(*face, n - 1 - x, y));
                    assert_eq!(s, w.weight(HemicubeFace::PlusU, x, y));
                }
            }
        }
    }

    #[test]
    fn top_centre_is_largest_and_side_grows_towards_the_top_edge() {
        let n = 32;
        let w = HemicubeWeights::new(n, false).unwrap();
        let centre = w.weight(HemicubeFace::Top, n / 2, n / 2);
        let corner = w.weight(HemicubeFace::Top, 0, 0);
        // Centre pixel: dA / pi with r^2 close to 1; corner r^2 close to 3.
        let da = (2.0 / n as f64).powi(2);
        assert!((centre as f64 - da / PI).abs() < 0.01 * da / PI);
        assert!(((corner as f64) * 9.0 * PI / da - 1.0).abs() < 0.1);
        // Side faces: nearest the plane (bottom row) z is small, so dF is small.
        let top_row = w.weight(HemicubeFace::MinusV, n / 2, 0);
        let bottom_row = w.weight(HemicubeFace::MinusV, n / 2, n / 2 - 1);
        assert!(bottom_row < top_row);
        // The side face's top row meets the top face's edge row: same direction.
        let edge = w.weight(HemicubeFace::Top, n / 2, 0);
        assert!((top_row as f64 / edge as f64 - 1.0).abs() < 0.1);
    }

    #[test]
    fn the_faces_share_the_hemisphere_as_the_analytic_split_says() {
        // The top face of a half-size-1 hemicube subtends the polygon
        // factor of a 2x2 square at height 1: 0.554126 (reference table).
        let w = HemicubeWeights::new(256, false).unwrap();
        let n = 256;
        let top: f64 = w.cell_weights()[..(n * n) as usize]
            .iter()
            .map(|&x| x as f64)
            .sum();
        assert!((top - 0.554126).abs() < 1e-4, "top face sum {top}");
    }

    #[test]
    fn odd_and_zero_resolutions_are_refused() {
        assert_eq!(
            HemicubeWeights::new(0, true).unwrap_err(),
            HemicubeError::BadResolution(0)
        );
        assert_eq!(
            HemicubeWeights::new(1 << 20, true).unwrap_err(),
            HemicubeError::TooLarge(1 << 20)
        );
        assert!(HemicubeWeights::new(33, true)
            .unwrap_err()
            .to_string()
            .contains("33"));
    }
}
