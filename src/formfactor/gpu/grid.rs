//! The grid-cell to patch table: the number the fragment shader writes for
//! a pixel (the cell of a source triangle's uniform subdivision grid, from
//! its barycentric coordinates) and the table from those numbers to patch
//! ids, in the 2007 breadth-first numbering.

use super::*;

/// One vertex of a source triangle as the shader reads it.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct SourceVertex {
    /// The corner in world coordinates, rounded to f32 ...
    pub(super) position: [f32; 3],
    /// First entry of the source in the cell table (2 * local_table_offset).
    pub(super) cell_offset: u32,
    /// Subdivision depth (bits 0..8) and corner number (bits 8..10).
    pub(super) depth_and_corner: u32,
    /// ... and what that rounding left (world minus `position`), so that
    /// the shader subtracts the eye at nearly f64 precision (see
    /// [`FaceUniform`]).
    pub(super) position_low: [f32; 3],
}

/// One face's uniform block: the eye-to-clip matrix (no translation) and
/// the eye split as the corners are (`high + low`). The shader takes
/// `(position - eye_high) + (position_low - eye_low)`: the difference of
/// nearby f32 values is exact, so a corner's position relative to the eye
/// is rounded relative to its distance from the eye, not to the scene's
/// size, and no row depends on where the scene's other geometry lies.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct FaceUniform {
    pub(super) clip_from_eye: [f32; 16],
    pub(super) eye_high: [f32; 4],
    pub(super) eye_low: [f32; 4],
}

impl FaceUniform {
    /// The block of a face whose eye-to-clip matrix is `clip_from_eye`,
    /// seen from `eye` (world coordinates).
    pub(super) fn new(clip_from_eye: DMat4, eye: DVec3) -> FaceUniform {
        let (high, low) = split(eye);
        FaceUniform {
            clip_from_eye: clip_from_eye.as_mat4().to_cols_array(),
            eye_high: [high[0], high[1], high[2], 0.0],
            eye_low: [low[0], low[1], low[2], 0.0],
        }
    }
}

/// `p` as an f32 triple and the f32 triple of what it rounded off.
pub(super) fn split(p: DVec3) -> ([f32; 3], [f32; 3]) {
    let high = p.as_vec3();
    (
        (high).to_array(),
        (p - high.as_dvec3()).as_vec3().to_array(),
    )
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
