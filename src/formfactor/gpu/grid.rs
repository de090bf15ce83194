//! The grid-cell to patch table: the number the fragment shader writes for
//! a pixel (the cell of a source triangle's uniform subdivision grid, from
//! its barycentric coordinates) and the table from those numbers to patch
//! ids, in the 2007 breadth-first numbering.

use super::*;

/// One vertex of a source triangle as the shader reads it.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct SourceVertex {
    pub(super) position: [f32; 3],
    /// First entry of the source in the cell table (2 * local_table_offset).
    pub(super) cell_offset: u32,
    /// Subdivision depth (bits 0..8) and corner number (bits 8..10).
    pub(super) depth_and_corner: u32,
}

/// The number the shader writes for the point with barycentric weights
/// (b1, b2) of corners 1 and 2 in a source cut `depth` times, relative to
/// the source's first cell: the grid of `K = 2^depth` cells per edge,
/// rhombus (i, j) = (floor(K b1), floor(K b2)), lower (0) or upper (1)
/// triangle, numbered `2 (i K + j) + upper`. Mirrors `fs_main`.
pub fn grid_cell(b1: f64, b2: f64, depth: u8) -> u32 {
    let k = 1u32 << depth;
    let scale = k as f64;
    let x = (b1 * scale).clamp(0.0, scale);
    let y = (b2 * scale).clamp(0.0, scale);
    let i = (x as u32).min(k - 1);
    let j = (y as u32).min(k - 1 - i);
    let upper = (x - i as f64) + (y - j as f64) > 1.0 && i + j + 1 < k;
    2 * (i * k + j) + upper as u32
}

/// Barycentric weights of corners 1 and 2 of the centroid of the patch
/// with `local_index` in a source cut `depth` times (the 2007 split order).
pub(super) fn local_centroid(local_index: u32, depth: u8) -> (f64, f64) {
    let mut corners = [
        glam::DVec2::new(0.0, 0.0),
        glam::DVec2::new(1.0, 0.0),
        glam::DVec2::new(0.0, 1.0),
    ];
    for level in (0..depth).rev() {
        let child = (local_index >> (2 * level as u32)) & 3;
        let [v0, v1, v2] = corners;
        let (m01, m12, m20) = ((v0 + v1) * 0.5, (v1 + v2) * 0.5, (v2 + v0) * 0.5);
        corners = match child {
            0 => [v0, m01, m20],
            1 => [v1, m12, m01],
            2 => [v2, m20, m12],
            _ => [m12, m20, m01],
        };
    }
    let c = (corners[0] + corners[1] + corners[2]) / 3.0;
    (c.x, c.y)
}

/// For every cell number the shader can write, the patch it lies in
/// (`u32::MAX` for the numbers of the unused half of each rhombus grid, and
/// for hidden patches: a pixel that reaches one through a rim, between
/// surfaces in contact, delivers nothing, as the hidden patch sends
/// nothing).
pub(super) fn cell_to_patch_table(mesh: &Mesh) -> Vec<u32> {
    let mut table = vec![u32::MAX; 2 * mesh.patch_of_local().len()];
    for patch_index in (0..mesh.patch_count()).filter(|&p| !mesh.is_hidden(PatchId(p as u32))) {
        let patch = &mesh.patches()[patch_index];
        let source = &mesh.sources()[patch.source.0 as usize];
        let (b1, b2) = local_centroid(patch.local_index, source.depth);
        let cell = 2 * source.local_table_offset + grid_cell(b1, b2, source.depth);
        table[cell as usize] = patch_index as u32;
    }
    table
}
