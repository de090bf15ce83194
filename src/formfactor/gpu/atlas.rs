//! Where the cells of a batch lie: one layer of an array texture per
//! hemicube under one shared viewport.

use super::*;

/// Where the cells of a batch lie: hemicube k of a batch is drawn into
/// layer k of an array texture, every layer `N x 3N` pixels (the five faces
/// of [`HemicubeFace::rect_in_cell`]), under one viewport that is the same
/// for every layer. A hemicube's pixels are thus a function of its own
/// frame and triangles alone: the same arithmetic, vertex for vertex and
/// pixel for pixel, wherever it falls in a batch. (An atlas of cells side by
/// side in one texture gave each cell its own clip transform, whose f32
/// rounding moved edges and broke depth ties by position: rows differed by
/// up to 0.36 in L1 with the batch position.) The read-back image is the
/// layers stacked top to bottom.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct AtlasLayout {
    pub(super) resolution: u32,
    pub(super) layers: u32,
    /// Pixels the viewport reaches past the layer on each side: the clip
    /// volume is larger than the layer, because llvmpipe has no guard band
    /// and clips (in C, at about three times the cost of drawing) every
    /// triangle that crosses the clip volume's sides; many triangles cross
    /// a face's edges, few cross a viewport several faces wide.
    pub(super) margin: u32,
}

impl AtlasLayout {
    /// The layout for `layers` hemicubes of `resolution` pixels, with a
    /// viewport margin that fits `max_dimension` (the adapter's largest
    /// viewport side).
    pub(super) fn new(resolution: u32, layers: u32, max_dimension: u32) -> AtlasLayout {
        let wanted = 4 * resolution;
        let fits = max_dimension.saturating_sub(3 * resolution) / 2;
        AtlasLayout {
            resolution,
            layers,
            margin: wanted.min(fits),
        }
    }
    pub(super) fn capacity(&self) -> usize {
        self.layers as usize
    }
    /// Width of a layer (what is read back).
    pub(super) fn width(&self) -> u32 {
        self.resolution
    }
    /// Height of one layer.
    pub(super) fn layer_height(&self) -> u32 {
        3 * self.resolution
    }
    /// Height of the read-back image: every layer, stacked.
    pub(super) fn height(&self) -> u32 {
        self.layers * self.layer_height()
    }
    /// Pixel rectangle (x, y, width, height) of a face in its layer.
    pub(super) fn face_rect(&self, face: HemicubeFace) -> [u32; 4] {
        let (fx, fy, w, h) = face.rect_in_cell(self.resolution);
        [fx, fy, w, h]
    }
    /// The viewport of every layer (x, y, width, height): the layer with
    /// `margin` pixels around it.
    pub(super) fn viewport(&self) -> [f64; 4] {
        let m = self.margin as f64;
        [
            -m,
            -m,
            self.width() as f64 + 2.0 * m,
            self.layer_height() as f64 + 2.0 * m,
        ]
    }
    /// Top-left pixel of cell `index` in the read-back image.
    pub(super) fn cell_origin(&self, index: usize) -> (u32, u32) {
        (0, index as u32 * self.layer_height())
    }
}
