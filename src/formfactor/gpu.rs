//! The GPU hemicube engine: form-factor rows by rasterizing, for every
//! receiving patch, the scene onto the five faces of a hemicube standing on
//! the patch's centroid, then summing the exact delta form factors
//! ([`super::hemicube`]) of the pixels per visible patch id.
//!
//! How it is made fast on a rasterizer whose cost is per triangle (Mesa's
//! llvmpipe, the adapter CI has):
//! - It draws the mesh's *source* triangles, not the patches: each source
//!   is cut uniformly into `4^depth` patches, the regular triangular grid
//!   of `2^depth` cells per edge, so the fragment shader writes the grid
//!   cell under the pixel, found from its barycentric coordinates with two
//!   floors and a compare (no memory read per pixel), and the reduction maps
//!   cells to patch ids (the 2007 breadth-first numbering, through
//!   [`Mesh::patch_of_local`]) once per run of equal pixels. A 10k-patch
//!   room of 60 input triangles costs at most 60 triangles per face.
//! - Per hemicube and face, three kinds of triangle are culled on the CPU
//!   before they reach the GPU, none of which changes a pixel: those
//!   entirely outside the face's frustum (behind the receiver's plane
//!   included); those that cover no pixel centre of the face (a finely
//!   tessellated object seen from afar: most of the teapot's 3520
//!   triangles); and the back faces of closed convex bodies (globes,
//!   cuboids, capped barrels) seen from outside, which their front faces
//!   hide. Shared corners are transformed once per hemicube. The rest go in
//!   one index buffer per batch. On room3 this leaves 1343 of 4888 source
//!   triangles per hemicube (summed over its faces).
//! - Many hemicubes share one submission: each hemicube is drawn in its
//!   own pass into its own layer (`N x 3N`) of an array texture, each face
//!   a scissor in it, under one viewport that every layer shares, and its
//!   world-to-clip matrix as a uniform block chosen by a dynamic offset
//!   (a storage array indexed per vertex cost llvmpipe a gather per lane).
//!   The read-back of one batch (padded rows, `map_async`) is reduced to
//!   rows on the CPU with rayon, and the next batch culled, while the
//!   current one renders; rows stream out through
//!   [`FormFactorEngine::stream_rows`]. There is no per-patch round trip.
//!   Because every hemicube meets the same arithmetic wherever it falls in
//!   a batch, a row is a function of its receiver and the scene alone, bit
//!   for bit (`tests/gpu_form_factors.rs`).
//!   A batch holds at most [`HemicubeParams::max_triangles_per_batch`]
//!   triangles, because llvmpipe bins a whole submission before it
//!   rasterizes and its memory grows with what it binned.
//!
//! Correctness choices: an `R32Uint` id target and a `Depth32Float` target
//! with reversed Z and the far plane at infinity (depth = near / distance,
//! precise over any scene extent, so nothing is ever clipped far away); a
//! near plane of a thousandth of the receiver's size; a back face writes a
//! sentinel id, so it occludes but delivers nothing; the receiver's own id
//! is dropped, and the eye sits a hair above the receiver's plane, so its
//! own plane is below the horizon and clipped.

use super::hemicube::{HemicubeError, HemicubeFace, HemicubeWeights};
use super::{FormFactorEngine, FormFactorError, FormFactorRow};
use crate::gpu::{GpuContext, GpuError, PaddedLayout, ReadbackBuffer};
#[cfg(test)]
use crate::mesh::divide;
use crate::mesh::{Mesh, PatchId};
use glam::{DMat4, DVec3, DVec4};
use rayon::prelude::*;
use std::ops::ControlFlow;
use std::sync::Arc;
use wgpu::util::DeviceExt;

/// The default pixels across the top face: the smallest power of two that
/// keeps the accuracy table of issue #3 (face-to-face factors within 0.3%;
/// at 32 the per-patch rms error is 1.23%, at 64 0.47%, `docs/accuracy.md`).
/// Closed-room rows sum to 1
/// within 2e-7 at 64 since the back faces of convex bodies are culled
/// (2.4e-4 before: they won silhouette pixels in depth ties). Per patch pair the factors are coarser than at 128 (area-weighted
/// reciprocity error 14% on a 3072-patch cube against 7%); ask for 128 or
/// 256 where single rows matter. See `tests/gpu_form_factors.rs`.
pub const DEFAULT_RESOLUTION: u32 = 64;

/// The default number of hemicubes rendered per submission.
pub const DEFAULT_BATCH_SIZE: usize = 16;

/// The default most triangles per submission (see
/// [`HemicubeParams::max_triangles_per_batch`]).
pub const DEFAULT_MAX_TRIANGLES_PER_BATCH: usize = 65_536;

/// Id written for a back face (occludes, delivers nothing); see the shader.
const BACK_FACE_ID: u32 = 0xffff_fffe;
/// The angle (radians) by which every hemicube is turned about its normal
/// away from the axis-derived tangent. A silhouette edge that passes
/// exactly through pixel centres is drawn by the back face and dropped by
/// the front face (the fill rule flips with the winding), losing a line of
/// pixels; axis-aligned scenes seen along the axes do that systematically
/// (row-sum errors of 8e-4 at 128 pixels in a room with a box, 3e-4 turned).
pub const FRAME_ROTATION: f64 = 0.123;

/// Id the atlas is cleared to: nothing seen.
const EMPTY_ID: u32 = 0xffff_ffff;

const SHADER: &str = include_str!("hemicube.wgsl");

/// Bytes of one face's world-to-clip matrix (a uniform block).
const FACE_MATRIX_BYTES: u64 = 64;

/// How hemicubes are rendered.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HemicubeParams {
    /// Pixels across the top face (even; the side faces are half as tall).
    pub resolution: u32,
    /// Scale the delta form factors to sum to exactly 1 (default); `false`
    /// keeps the raw Cohen–Greenberg table (sum 1 + 0.54/N^2).
    pub normalize: bool,
    /// Hemicubes per submission; clamped to what the atlas texture can hold.
    pub batch_size: usize,
    /// Most triangles per submission (a batch holds at least one
    /// hemicube): Mesa's llvmpipe bins every triangle of a submission
    /// before it rasterizes any, and its memory grows with them.
    pub max_triangles_per_batch: usize,
    /// Cull triangles outside each face's frustum, and those that cover no
    /// pixel centre, on the CPU (default true; off only to measure what
    /// culling saves). Changes no pixel.
    pub cull: bool,
    /// Also leave out the back faces of closed convex bodies seen from
    /// outside (default true; needs `cull`). Besides the time, this gives
    /// back the pixels along a body's silhouette where its back faces tie
    /// in depth with the front faces they meet and win (about one pixel
    /// per silhouette: rows of a closed room then sum to 1 within 1e-8
    /// rather than 1e-4).
    pub cull_back_faces: bool,
}

impl Default for HemicubeParams {
    fn default() -> Self {
        HemicubeParams {
            resolution: DEFAULT_RESOLUTION,
            normalize: true,
            batch_size: DEFAULT_BATCH_SIZE,
            max_triangles_per_batch: DEFAULT_MAX_TRIANGLES_PER_BATCH,
            cull: true,
            cull_back_faces: true,
        }
    }
}

/// Counters of the work done so far, for reports and benchmarks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HemicubeStats {
    /// Hemicubes rendered.
    pub hemicubes: u64,
    /// Submissions (batches).
    pub batches: u64,
    /// Triangles sent to the GPU, summed over faces.
    pub triangles_drawn: u64,
}

/// One vertex of a source triangle as the shader reads it.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct SourceVertex {
    position: [f32; 3],
    /// First entry of the source in the cell table (2 * local_table_offset).
    cell_offset: u32,
    /// Subdivision depth (bits 0..8) and corner number (bits 8..10).
    depth_and_corner: u32,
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
fn local_centroid(local_index: u32, depth: u8) -> (f64, f64) {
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
fn cell_to_patch_table(mesh: &Mesh) -> Vec<u32> {
    let mut table = vec![u32::MAX; 2 * mesh.patch_of_local.len()];
    for patch_index in (0..mesh.patch_count()).filter(|&p| !mesh.is_hidden(PatchId(p as u32))) {
        let patch = &mesh.patches[patch_index];
        let source = &mesh.sources[patch.source.0 as usize];
        let (b1, b2) = local_centroid(patch.local_index, source.depth);
        let cell = 2 * source.local_table_offset + grid_cell(b1, b2, source.depth);
        table[cell as usize] = patch_index as u32;
    }
    table
}

/// The distinct points of `corners` (three per triangle, compared bit for
/// bit) and each triangle's corners as indices into them.
fn distinct_vertices(corners: &[DVec3]) -> (Vec<DVec3>, Vec<[u32; 3]>) {
    let mut index: std::collections::HashMap<[u64; 3], u32> = Default::default();
    let mut vertices = Vec::new();
    let triangles = corners
        .chunks_exact(3)
        .map(|tri| {
            [0, 1, 2].map(|k| {
                let p = tri[k];
                *index
                    .entry([p.x.to_bits(), p.y.to_bits(), p.z.to_bits()])
                    .or_insert_with(|| {
                        vertices.push(p);
                        (vertices.len() - 1) as u32
                    })
            })
        })
        .collect();
    (vertices, triangles)
}

/// The entities that are closed convex bodies with their faces turned
/// outwards (globes, cuboids, capped barrels): seen from a point outside
/// one, every back face lies behind a front face of the same body, so it
/// can be left undrawn. An entity qualifies when every edge of its source
/// triangles is shared, in opposite directions, by exactly two of them, and
/// no vertex lies in front of any triangle's plane by more than a
/// billionth of the body's size.
#[derive(Debug, Default)]
struct ConvexBodies {
    /// For every source triangle: the body it bounds, or `u32::MAX`.
    body_of: Vec<u32>,
    /// Outward unit normal n and offset n . p of every source triangle of
    /// a body (unused for the others).
    planes: Vec<(DVec3, f64)>,
    /// Per body: its triangles and the distance within which a point
    /// counts as on a plane.
    bodies: Vec<(Vec<u32>, f64)>,
}

/// The most source triangles an entity may have to be tested as a convex
/// body (the test compares every vertex with every plane): globes, barrels
/// and cuboids have hundreds at most; a larger body is drawn whole.
const MAX_BODY_TRIANGLES: usize = 2048;

impl ConvexBodies {
    /// No bodies: every back face is drawn.
    fn none(triangle_count: usize) -> ConvexBodies {
        ConvexBodies {
            body_of: vec![u32::MAX; triangle_count],
            planes: Vec::new(),
            bodies: Vec::new(),
        }
    }

    fn find(mesh: &Mesh, vertices: &[DVec3], triangles: &[[u32; 3]]) -> ConvexBodies {
        let mut by_entity: Vec<Vec<u32>> = vec![Vec::new(); mesh.entity_names.len()];
        for (t, source) in mesh.sources.iter().enumerate() {
            if let Some(list) = by_entity.get_mut(source.entity.0 as usize) {
                list.push(t as u32);
            }
        }
        let plane = |t: u32| {
            let [a, b, c] = triangles[t as usize].map(|i| vertices[i as usize]);
            let n = (b - a).cross(c - a).normalize_or_zero();
            (n, n.dot(a))
        };
        let mut found = ConvexBodies {
            body_of: vec![u32::MAX; triangles.len()],
            planes: triangles.iter().map(|_| (DVec3::ZERO, 0.0)).collect(),
            bodies: Vec::new(),
        };
        for list in by_entity {
            if list.len() < 4
                || list.len() > MAX_BODY_TRIANGLES
                || !Self::is_closed(&list, triangles)
            {
                continue;
            }
            let mut corners: Vec<u32> = list.iter().flat_map(|&t| triangles[t as usize]).collect();
            corners.sort_unstable();
            corners.dedup();
            let (lo, hi) = corners.iter().fold(
                (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
                |(lo, hi), &i| (lo.min(vertices[i as usize]), hi.max(vertices[i as usize])),
            );
            let tolerance = 1e-9 * (hi - lo).length();
            let convex = list.iter().all(|&t| {
                let (n, d) = plane(t);
                n != DVec3::ZERO
                    && corners
                        .iter()
                        .all(|&i| n.dot(vertices[i as usize]) - d <= tolerance)
            });
            if !convex {
                continue;
            }
            let body = found.bodies.len() as u32;
            for &t in &list {
                found.body_of[t as usize] = body;
                found.planes[t as usize] = plane(t);
            }
            found.bodies.push((list, tolerance));
        }
        found
    }

    /// Whether every directed edge of the triangles `list` is matched by
    /// exactly one edge running the other way.
    fn is_closed(list: &[u32], triangles: &[[u32; 3]]) -> bool {
        let mut edges: Vec<(u32, u32)> = list
            .iter()
            .flat_map(|&t| {
                let [a, b, c] = triangles[t as usize];
                [(a, b), (b, c), (c, a)]
            })
            .collect();
        edges.sort_unstable();
        let unique = edges.windows(2).all(|w| w[0] != w[1]);
        unique
            && edges
                .iter()
                .all(|&(a, b)| a != b && edges.binary_search(&(b, a)).is_ok())
    }

    /// For every body: whether `eye` lies outside it (strictly in front of
    /// one of its planes).
    fn bodies_seen_from_outside(&self, eye: DVec3) -> Vec<bool> {
        self.bodies
            .iter()
            .map(|(list, tolerance)| {
                list.iter().any(|&t| {
                    let (n, d) = self.planes[t as usize];
                    n.dot(eye) - d > *tolerance
                })
            })
            .collect()
    }

    /// Whether source triangle `t` is a back face of a body that `eye` sees
    /// from outside (`outside` from [`ConvexBodies::bodies_seen_from_outside`]).
    #[inline]
    fn is_hidden_back_face(&self, t: usize, eye: DVec3, outside: &[bool]) -> bool {
        let body = self.body_of[t];
        if body == u32::MAX || !outside[body as usize] {
            return false;
        }
        let (n, d) = self.planes[t];
        n.dot(eye) - d < 0.0
    }
}

/// The frame of one hemicube: eye, tangent frame, near distance.
#[derive(Clone, Copy, Debug)]
struct HemicubeFrame {
    eye: DVec3,
    u: DVec3,
    v: DVec3,
    n: DVec3,
    near: f64,
}

impl HemicubeFrame {
    /// (right, up, forward, is_side) of a face.
    fn face_axes(&self, face: HemicubeFace) -> (DVec3, DVec3, DVec3, bool) {
        let (u, v, n) = (self.u, self.v, self.n);
        match face {
            HemicubeFace::Top => (-u, v, n, false),
            HemicubeFace::PlusU => (-v, n, u, true),
            HemicubeFace::MinusU => (v, n, -u, true),
            HemicubeFace::PlusV => (u, n, v, true),
            HemicubeFace::MinusV => (-u, n, -v, true),
        }
    }

    /// World-to-clip matrix of a face: clip = (x, y, near, distance), where
    /// a side face maps heights 0..1 above the receiver's plane to face
    /// coordinates -1..1, so only the upper half of its frustum is drawn.
    /// The face's square of coordinates -1..1 is then placed on the pixel
    /// rectangle `rect` (x, y, width, height) of its layer, under the
    /// `viewport` (x, y, width, height) that every layer shares; the
    /// scissor keeps the face (see [`AtlasLayout`]).
    fn clip_from_world(&self, face: HemicubeFace, rect: [u32; 4], viewport: [f64; 4]) -> DMat4 {
        let (right, up, forward, side) = self.face_axes(face);
        let vertical = if side { 2.0 * up - forward } else { up };
        let row = |axis: DVec3| DVec4::new(axis.x, axis.y, axis.z, -axis.dot(self.eye));
        let [x, y, w, h] = rect.map(|v| v as f64);
        let [vx, vy, width, height] = viewport;
        let (x, y) = (x - vx, y - vy);
        // NDC of the face's left, right, top and bottom edges (NDC y is up,
        // pixel rows go down).
        let (left, right_edge) = (2.0 * x / width - 1.0, 2.0 * (x + w) / width - 1.0);
        let (top, bottom) = (1.0 - 2.0 * y / height, 1.0 - 2.0 * (y + h) / height);
        let distance = row(forward);
        let rows = DMat4::from_cols(
            row(right) * (0.5 * (right_edge - left)) + distance * (0.5 * (right_edge + left)),
            row(vertical) * (0.5 * (top - bottom)) + distance * (0.5 * (top + bottom)),
            DVec4::new(0.0, 0.0, 0.0, self.near),
            row(forward),
        );
        rows.transpose()
    }
}

/// Outcode bits of a clip-space point: outside x>w, x<-w, y>w, y<-w, w<near.
fn outcode(x: f64, y: f64, w: f64, near: f64) -> u8 {
    (x > w) as u8
        | ((x < -w) as u8) << 1
        | ((y > w) as u8) << 2
        | ((y < -w) as u8) << 3
        | ((w < near) as u8) << 4
}

/// Clip coordinates (x, y, w) of a point with frame coordinates
/// (a, b, c) = (u, v, n) . (p - eye) in face `face` (the order of
/// [`HemicubeFace::ALL`]), as [`HemicubeFrame::clip_from_world`] maps them
/// before placing the face in the atlas: a side face maps heights 0..1
/// above the receiver's plane to y = -1..1.
fn face_clip(face: usize, p: DVec3) -> DVec3 {
    let (a, b, c) = (p.x, p.y, p.z);
    match face {
        0 => DVec3::new(-a, b, c),
        1 => DVec3::new(-b, 2.0 * c - a, a),
        2 => DVec3::new(b, 2.0 * c + a, -a),
        3 => DVec3::new(a, 2.0 * c - b, b),
        _ => DVec3::new(-a, 2.0 * c + b, -b),
    }
}

/// How far, in pixels, a pixel centre may lie outside a triangle and still
/// count as covered by [`covers_a_pixel_centre`]: far more than the
/// rasterizer's snapping of vertices (1/256 pixel on llvmpipe, finer on
/// GPUs) and the f32 rounding of the GPU's transform.
const PIXEL_CENTRE_MARGIN: f64 = 1.0 / 16.0;

/// Pixel centres a triangle's box may hold for the exact test of
/// [`covers_a_pixel_centre`]; larger triangles are kept untested.
const CENTRES_TESTED: i64 = 6;

/// The largest integer at most `v` (saturating), without a call into libm
/// on targets without a rounding instruction.
fn floor_i64(v: f64) -> i64 {
    let t = v as i64;
    if (t as f64) > v {
        t - 1
    } else {
        t
    }
}

/// Whether the triangle with clip coordinates `clip` (x, y, w; every w
/// positive) may cover a pixel centre of a face `size` = (width, height)
/// pixels across, where x/w and y/w run over -1..1. False only when no
/// centre lies within [`PIXEL_CENTRE_MARGIN`] of the triangle: then the
/// rasterizer writes nothing for it. Seen from afar, a finely tessellated
/// object (the teapot's 3520 triangles) is mostly such triangles.
fn covers_a_pixel_centre(clip: &[DVec3; 3], size: (f64, f64)) -> bool {
    let m = PIXEL_CENTRE_MARGIN;
    let p = clip.map(|c| {
        glam::DVec2::new(
            (c.x / c.z + 1.0) * 0.5 * size.0,
            (c.y / c.z + 1.0) * 0.5 * size.1,
        )
    });
    let lo = p[0].min(p[1]).min(p[2]);
    let hi = p[0].max(p[1]).max(p[2]);
    // Centres k + 1/2 within the margin of the box, inside the face.
    let first = |v: f64| (-floor_i64(0.5 + m - v)).max(0);
    let last = |v: f64, extent: f64| floor_i64(v - 0.5 + m).min(extent as i64 - 1);
    let (x0, x1) = (first(lo.x), last(hi.x, size.0));
    let (y0, y1) = (first(lo.y), last(hi.y, size.1));
    if x0 > x1 || y0 > y1 {
        return false;
    }
    if (x1 - x0 + 1) * (y1 - y0 + 1) > CENTRES_TESTED {
        return true;
    }
    let area2 = (p[1] - p[0]).perp_dot(p[2] - p[0]);
    if area2 == 0.0 || !area2.is_finite() {
        return true;
    }
    let sign = area2.signum();
    let edges = [(p[0], p[1]), (p[1], p[2]), (p[2], p[0])];
    let reach = edges.map(|(s, e)| m * (e - s).length());
    for y in y0..=y1 {
        for x in x0..=x1 {
            let c = glam::DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
            let inside = edges
                .iter()
                .zip(&reach)
                .all(|((s, e), r)| sign * (*e - *s).perp_dot(c - *s) >= -r);
            if inside {
                return true;
            }
        }
    }
    false
}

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
struct AtlasLayout {
    resolution: u32,
    layers: u32,
    /// Pixels the viewport reaches past the layer on each side: the clip
    /// volume is larger than the layer, because llvmpipe has no guard band
    /// and clips (in C, at about three times the cost of drawing) every
    /// triangle that crosses the clip volume's sides; many triangles cross
    /// a face's edges, few cross a viewport several faces wide.
    margin: u32,
}

impl AtlasLayout {
    /// The layout for `layers` hemicubes of `resolution` pixels, with a
    /// viewport margin that fits `max_dimension` (the adapter's largest
    /// viewport side).
    fn new(resolution: u32, layers: u32, max_dimension: u32) -> AtlasLayout {
        let wanted = 4 * resolution;
        let fits = max_dimension.saturating_sub(3 * resolution) / 2;
        AtlasLayout {
            resolution,
            layers,
            margin: wanted.min(fits),
        }
    }
    fn capacity(&self) -> usize {
        self.layers as usize
    }
    /// Width of a layer (what is read back).
    fn width(&self) -> u32 {
        self.resolution
    }
    /// Height of one layer.
    fn layer_height(&self) -> u32 {
        3 * self.resolution
    }
    /// Height of the read-back image: every layer, stacked.
    fn height(&self) -> u32 {
        self.layers * self.layer_height()
    }
    /// Pixel rectangle (x, y, width, height) of a face in its layer.
    fn face_rect(&self, face: HemicubeFace) -> [u32; 4] {
        let (fx, fy, w, h) = face.rect_in_cell(self.resolution);
        [fx, fy, w, h]
    }
    /// The viewport of every layer (x, y, width, height): the layer with
    /// `margin` pixels around it.
    fn viewport(&self) -> [f64; 4] {
        let m = self.margin as f64;
        [
            -m,
            -m,
            self.width() as f64 + 2.0 * m,
            self.layer_height() as f64 + 2.0 * m,
        ]
    }
    /// Top-left pixel of cell `index` in the read-back image.
    fn cell_origin(&self, index: usize) -> (u32, u32) {
        (0, index as u32 * self.layer_height())
    }
}

/// The CPU-side description of the scene and the hemicube, read by the
/// culling and the reduction (shared by both halves of a pipelined step).
struct Geometry {
    mesh: Arc<Mesh>,
    /// Patch of every cell number (see [`grid_cell`]).
    cell_to_patch: Vec<u32>,
    params: HemicubeParams,
    weights: HemicubeWeights,
    layout: AtlasLayout,
    /// Source-triangle corners relative to `origin`, three per source (the
    /// GPU's vertices).
    corners: Vec<DVec3>,
    /// The distinct corners, and each source's three as indices into them
    /// (so that culling transforms a shared vertex once).
    vertices: Vec<DVec3>,
    triangles: Vec<[u32; 3]>,
    /// The closed convex bodies among the entities (see [`ConvexBodies`]).
    convex: ConvexBodies,
    origin: DVec3,
    scene_radius: f64,
}

impl Geometry {
    /// The hemicube frame of a patch, or `None` for a degenerate patch
    /// (zero area: it has no hemisphere) and for a patch hidden inside
    /// another closed body ([`Mesh::is_hidden`]): both get an empty row. The
    /// hemicube stands on the patch's exposed point ([`Mesh::exposure`]):
    /// its centroid, unless the centroid lies inside another body.
    fn frame(&self, id: PatchId) -> Option<HemicubeFrame> {
        let patch = self.mesh.patch(id);
        let n = patch.normal;
        let exposure = self.mesh.exposure(id);
        if patch.area <= 0.0 || n == DVec3::ZERO || !n.is_finite() || exposure.is_hidden() {
            return None;
        }
        // A tangent from the axis least aligned with n, turned by a generic
        // angle so that the edges of axis-aligned scenes do not fall along
        // pixel rows, columns or diagonals of the faces.
        let a = n.abs();
        let axis = if a.x <= a.y && a.x <= a.z {
            DVec3::X
        } else if a.y <= a.z {
            DVec3::Y
        } else {
            DVec3::Z
        };
        let u0 = axis.cross(n).normalize();
        let v0 = n.cross(u0);
        let u = u0 * FRAME_ROTATION.cos() + v0 * FRAME_ROTATION.sin();
        let v = n.cross(u);
        // Lift the eye above the receiver's plane by more than f32 rounding
        // of scene coordinates, so coplanar geometry stays below the horizon.
        let lift = 4.0 * f32::EPSILON as f64 * self.scene_radius;
        let near = (1e-3 * patch.area.sqrt()).max(4.0 * lift);
        Some(HemicubeFrame {
            eye: exposure.point - self.origin + n * lift,
            u,
            v,
            n,
            near,
        })
    }

    /// Vertex indices of the source triangles that may show in each face:
    /// those not entirely outside the face's frustum (behind the receiver
    /// included) and, when wholly in front of the near plane, covering at
    /// least one pixel centre of the face (see [`covers_a_pixel_centre`]);
    /// back faces of closed convex bodies seen from outside are left out
    /// too. Dropping the others changes no pixel: a triangle that covers no
    /// pixel centre writes no fragment, and such a back face lies behind a
    /// front face of its body wherever it projects.
    fn visible_triangles(&self, frame: &HemicubeFrame) -> [Vec<u32>; 5] {
        let mut lists: [Vec<u32>; 5] = Default::default();
        if !self.params.cull {
            let all: Vec<u32> = (0..self.corners.len() as u32).collect();
            return [0, 1, 2, 3, 4].map(|_| all.clone());
        }
        let near = frame.near;
        // Every distinct vertex in the hemicube's frame, (a, b, c) =
        // (u, v, n) . (p - eye), and its outcodes in the five faces (five
        // bits a face).
        let (local, codes): (Vec<DVec3>, Vec<u32>) = self
            .vertices
            .iter()
            .map(|p| {
                let q = *p - frame.eye;
                let abc = DVec3::new(frame.u.dot(q), frame.v.dot(q), frame.n.dot(q));
                let codes = (0..5).fold(0u32, |codes, face| {
                    let c = face_clip(face, abc);
                    codes | (outcode(c.x, c.y, c.z, near) as u32) << (5 * face)
                });
                (abc, codes)
            })
            .unzip();
        let n = self.layout.resolution as f64;
        let outside = self.convex.bodies_seen_from_outside(frame.eye);
        for (t, tri) in self.triangles.iter().enumerate() {
            if self.convex.is_hidden_back_face(t, frame.eye, &outside) {
                continue;
            }
            let [i0, i1, i2] = tri.map(|i| i as usize);
            // A face draws the triangle unless its three corners share an
            // outside bit there.
            let shared = codes[i0] & codes[i1] & codes[i2];
            let base = 3 * t as u32;
            for (face, list) in lists.iter_mut().enumerate() {
                if (shared >> (5 * face)) & 0x1f != 0 {
                    continue;
                }
                let clip = [i0, i1, i2].map(|i| face_clip(face, local[i]));
                let size = if face == 0 { (n, n) } else { (n, 0.5 * n) };
                if clip.iter().all(|c| c.z >= near) && !covers_a_pixel_centre(&clip, size) {
                    continue;
                }
                list.extend_from_slice(&[base, base + 1, base + 2]);
            }
        }
        lists
    }

    /// Frames and per-face triangle lists of `receivers`, culled in parallel.
    fn cull(&self, receivers: &[PatchId]) -> Vec<CulledHemicube> {
        receivers
            .par_iter()
            .map(|&id| match self.frame(id) {
                Some(frame) => {
                    let lists = self.visible_triangles(&frame);
                    let triangles = lists.iter().map(|l| l.len() / 3).sum();
                    CulledHemicube {
                        frame: Some(frame),
                        lists,
                        triangles,
                    }
                }
                None => CulledHemicube {
                    frame: None,
                    lists: Default::default(),
                    triangles: 0,
                },
            })
            .collect()
    }

    /// Face matrices, index lists and draw ranges of one batch: hemicube k
    /// of `hemicubes` in atlas cell k.
    fn assemble<'h>(
        &self,
        hemicubes: impl ExactSizeIterator<Item = &'h CulledHemicube>,
    ) -> PreparedBatch {
        let mut batch = PreparedBatch {
            cells: hemicubes.len(),
            ..PreparedBatch::default()
        };
        for (cell, hemicube) in hemicubes.enumerate() {
            for (f, face) in HemicubeFace::ALL.iter().enumerate() {
                let face_slot = batch.matrices.len() as u32;
                batch.matrices.push(
                    hemicube
                        .frame
                        .map(|fr| {
                            let rect = self.layout.face_rect(*face);
                            fr.clip_from_world(*face, rect, self.layout.viewport())
                                .as_mat4()
                                .to_cols_array()
                        })
                        .unwrap_or([0.0; 16]),
                );
                let list = &hemicube.lists[f];
                if hemicube.frame.is_some() && !list.is_empty() {
                    let start = batch.indices.len() as u32;
                    batch.indices.extend_from_slice(list);
                    batch.draws.push(FaceDraw {
                        cell,
                        face: *face,
                        face_slot,
                        indices: start..batch.indices.len() as u32,
                    });
                }
            }
        }
        batch
    }

    /// Sums the delta form factors of each hemicube of a mapped batch into rows.
    fn reduce_batch(
        &self,
        readback: &ReadbackBuffer,
        receivers: &[PatchId],
    ) -> Result<Vec<FormFactorRow>, FormFactorError> {
        let view = readback.mapped_view().map_err(gpu_error)?;
        let words: std::borrow::Cow<'_, [u32]> = match bytemuck::try_cast_slice(&view) {
            Ok(words) => std::borrow::Cow::Borrowed(words),
            Err(_) => std::borrow::Cow::Owned(bytemuck::pod_collect_to_vec(&view)),
        };
        let words_per_row = (readback.layout.padded_bytes_per_row / 4) as usize;
        let n = self.layout.resolution as usize;
        let cell_weights = self.weights.cell_weights();
        let rows = receivers
            .par_iter()
            .enumerate()
            .map_init(
                || RowAccumulator::new(&self.cell_to_patch, self.mesh.patch_count()),
                |acc, (cell, &receiver)| {
                    if self.frame(receiver).is_none() {
                        return FormFactorRow::default();
                    }
                    let (x0, y0) = self.layout.cell_origin(cell);
                    for r in 0..3 * n {
                        let start = (y0 as usize + r) * words_per_row + x0 as usize;
                        let ids = &words[start..start + n];
                        let weights = &cell_weights[r * n..(r + 1) * n];
                        acc.add_run_lengths(ids, weights);
                    }
                    acc.take_row(receiver.0)
                },
            )
            .collect();
        drop(view);
        Ok(rows)
    }
}

/// Dense scratch for summing one hemicube, keyed by patch (one memory
/// access per run of equal pixels), with a bit per patch touched, so that
/// the row comes out in sender order by scanning the bits (no sort) and
/// clearing costs only what was used.
struct RowAccumulator<'a> {
    sums: Vec<f32>,
    touched: Vec<u64>,
    cell_to_patch: &'a [u32],
}

impl<'a> RowAccumulator<'a> {
    fn new(cell_to_patch: &'a [u32], patch_count: usize) -> RowAccumulator<'a> {
        RowAccumulator {
            sums: vec![0.0; patch_count],
            touched: vec![0; patch_count.div_ceil(64)],
            cell_to_patch,
        }
    }

    /// Adds one image row of cell numbers, summing runs of equal numbers
    /// before touching the dense array. Sentinels (numbers past the table)
    /// are dropped.
    fn add_run_lengths(&mut self, cells: &[u32], weights: &[f32]) {
        let mut current = EMPTY_ID;
        let mut run = 0.0f32;
        for (&cell, &w) in cells.iter().zip(weights) {
            if cell != current {
                self.flush(current, run);
                current = cell;
                run = 0.0;
            }
            run += w;
        }
        self.flush(current, run);
    }

    #[inline]
    fn flush(&mut self, cell: u32, run: f32) {
        let Some(&patch) = self.cell_to_patch.get(cell as usize) else {
            return;
        };
        if let Some(slot) = self.sums.get_mut(patch as usize) {
            *slot += run;
            self.touched[patch as usize / 64] |= 1 << (patch % 64);
        }
    }

    /// The accumulated row without the receiver (senders increasing); the
    /// scratch is left clear.
    fn take_row(&mut self, receiver: u32) -> FormFactorRow {
        let count: u32 = self.touched.iter().map(|w| w.count_ones()).sum();
        let mut row = FormFactorRow {
            senders: Vec::with_capacity(count as usize),
            factors: Vec::with_capacity(count as usize),
        };
        for (w, word) in self.touched.iter_mut().enumerate() {
            let mut bits = std::mem::take(word);
            while bits != 0 {
                let patch = (64 * w) as u32 + bits.trailing_zeros();
                bits &= bits - 1;
                let slot = &mut self.sums[patch as usize];
                if patch != receiver && *slot > 0.0 {
                    row.senders.push(patch);
                    row.factors.push(*slot);
                }
                *slot = 0.0;
            }
        }
        row
    }
}

/// One face of one hemicube to draw.
#[derive(Clone, Debug)]
struct FaceDraw {
    cell: usize,
    face: HemicubeFace,
    /// Index of the face's matrix in the batch's uniform blocks.
    face_slot: u32,
    indices: std::ops::Range<u32>,
}

/// One receiver's hemicube after culling.
struct CulledHemicube {
    /// `None` for a degenerate receiver (an empty row).
    frame: Option<HemicubeFrame>,
    /// Vertex indices of the triangles to draw in each face.
    lists: [Vec<u32>; 5],
    /// Triangles over the five lists.
    triangles: usize,
}

/// A batch ready for the GPU.
#[derive(Default)]
struct PreparedBatch {
    cells: usize,
    matrices: Vec<[f32; 16]>,
    indices: Vec<u32>,
    draws: Vec<FaceDraw>,
}

/// The GPU side of the engine: pipeline, mesh buffers, atlas.
struct BatchRenderer {
    context: Arc<GpuContext>,
    pipeline: wgpu::RenderPipeline,
    bind_group: wgpu::BindGroup,
    face_buffer: wgpu::Buffer,
    /// Bytes between consecutive face matrices in `face_buffer` (the
    /// adapter's uniform offset alignment, at least one matrix).
    face_stride: u64,
    vertex_buffer: wgpu::Buffer,
    index_buffer: wgpu::Buffer,
    /// The id layers, one hemicube each, and a view of every layer.
    atlas: wgpu::Texture,
    layer_views: Vec<wgpu::TextureView>,
    depth_view: wgpu::TextureView,
}

impl BatchRenderer {
    fn new(context: Arc<GpuContext>, geometry: &Geometry) -> BatchRenderer {
        let device = &context.device;
        let mesh = &geometry.mesh;
        let layout = geometry.layout;

        let vertices: Vec<SourceVertex> = geometry
            .corners
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let source = &mesh.sources[i / 3];
                SourceVertex {
                    position: p.as_vec3().to_array(),
                    cell_offset: 2 * source.local_table_offset,
                    depth_and_corner: source.depth as u32 | ((i % 3) as u32) << 8,
                }
            })
            .collect();
        let vertex_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("hemicube source vertices"),
            contents: if vertices.is_empty() {
                &[0u8; std::mem::size_of::<SourceVertex>()]
            } else {
                bytemuck::cast_slice(&vertices)
            },
            usage: wgpu::BufferUsages::VERTEX,
        });
        let face_stride =
            (FACE_MATRIX_BYTES).max(device.limits().min_uniform_buffer_offset_alignment as u64);
        let face_buffer = Self::face_buffer(device, 5 * layout.capacity() as u64 * face_stride);
        let index_buffer = Self::index_buffer(
            device,
            3 * geometry.mesh.sources.len().max(1) * 5 * layout.capacity().min(4),
        );

        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("hemicube shader"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let bind_group_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("hemicube bindings"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: true,
                    min_binding_size: std::num::NonZeroU64::new(FACE_MATRIX_BYTES),
                },
                count: None,
            }],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("hemicube pipeline layout"),
            bind_group_layouts: &[Some(&bind_group_layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("hemicube pipeline"),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: std::mem::size_of::<SourceVertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Uint32, 2 => Uint32],
                })],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleList,
                strip_index_format: None,
                front_face: wgpu::FrontFace::Ccw,
                cull_mode: None,
                unclipped_depth: false,
                polygon_mode: wgpu::PolygonMode::Fill,
                conservative: false,
            },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: wgpu::TextureFormat::Depth32Float,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Greater),
                stencil: wgpu::StencilState::default(),
                bias: wgpu::DepthBiasState::default(),
            }),
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: wgpu::TextureFormat::R32Uint,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let layer_size = wgpu::Extent3d {
            width: layout.width(),
            height: layout.layer_height(),
            depth_or_array_layers: 1,
        };
        let atlas = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("hemicube id layers"),
            size: wgpu::Extent3d {
                depth_or_array_layers: layout.layers,
                ..layer_size
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::R32Uint,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        // One depth layer serves every pass: each clears it.
        let depth = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("hemicube depth"),
            size: layer_size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Depth32Float,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        });
        let layer_views = (0..layout.layers)
            .map(|layer| {
                atlas.create_view(&wgpu::TextureViewDescriptor {
                    label: Some("hemicube id layer"),
                    dimension: Some(wgpu::TextureViewDimension::D2),
                    base_array_layer: layer,
                    array_layer_count: Some(1),
                    ..Default::default()
                })
            })
            .collect();
        let depth_view = depth.create_view(&Default::default());
        let bind_group = Self::bind_group(device, &bind_group_layout, &face_buffer);
        BatchRenderer {
            context,
            pipeline,
            bind_group,
            face_buffer,
            face_stride,
            vertex_buffer,
            index_buffer,
            atlas,
            layer_views,
            depth_view,
        }
    }

    fn face_buffer(device: &wgpu::Device, bytes: u64) -> wgpu::Buffer {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("hemicube face matrices"),
            size: bytes.max(FACE_MATRIX_BYTES),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    fn index_buffer(device: &wgpu::Device, indices: usize) -> wgpu::Buffer {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("hemicube face indices"),
            size: (indices.max(4) * 4) as u64,
            usage: wgpu::BufferUsages::INDEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    fn bind_group(
        device: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        faces: &wgpu::Buffer,
    ) -> wgpu::BindGroup {
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("hemicube bind group"),
            layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: faces,
                    offset: 0,
                    size: std::num::NonZeroU64::new(FACE_MATRIX_BYTES),
                }),
            }],
        })
    }

    /// Uploads the batch's matrices and indices, records the faces into the
    /// atlas and the copy into `readback`, submits, and asks for the map.
    fn submit(
        &mut self,
        batch: &PreparedBatch,
        layout: AtlasLayout,
        readback: &ReadbackBuffer,
    ) -> (wgpu::SubmissionIndex, crate::gpu::PendingMap) {
        let device = &self.context.device;
        let queue = &self.context.queue;
        let index_bytes = (batch.indices.len() * 4) as u64;
        if index_bytes > self.index_buffer.size() {
            // Grow geometrically so that a scene settles after a few batches.
            let grown = (batch.indices.len()).max(2 * self.index_buffer.size() as usize / 4);
            self.index_buffer = Self::index_buffer(device, grown);
        }
        if !batch.indices.is_empty() {
            queue.write_buffer(&self.index_buffer, 0, bytemuck::cast_slice(&batch.indices));
        }
        let stride = self.face_stride as usize;
        let mut face_bytes = vec![0u8; batch.matrices.len() * stride];
        for (slot, matrix) in face_bytes.chunks_exact_mut(stride).zip(&batch.matrices) {
            slot[..FACE_MATRIX_BYTES as usize].copy_from_slice(bytemuck::bytes_of(matrix));
        }
        queue.write_buffer(&self.face_buffer, 0, &face_bytes);

        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("hemicube batch"),
        });
        // One pass per hemicube, each into its own layer under the same
        // viewport (see `AtlasLayout`); a cell with nothing to draw is still
        // cleared, so that it reads back as nothing seen.
        let [vx, vy, vw, vh] = layout.viewport().map(|v| v as f32);
        let mut draws = batch.draws.iter().peekable();
        for cell in 0..batch.cells {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("hemicube faces"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &self.layer_views[cell],
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color {
                            r: EMPTY_ID as f64,
                            g: 0.0,
                            b: 0.0,
                            a: 0.0,
                        }),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &self.depth_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(0.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_vertex_buffer(0, self.vertex_buffer.slice(..));
            if !batch.indices.is_empty() {
                pass.set_index_buffer(self.index_buffer.slice(..), wgpu::IndexFormat::Uint32);
            }
            pass.set_pipeline(&self.pipeline);
            pass.set_viewport(vx, vy, vw, vh, 0.0, 1.0);
            while let Some(draw) = draws.next_if(|d| d.cell == cell) {
                let [x, y, w, h] = layout.face_rect(draw.face);
                pass.set_scissor_rect(x, y, w, h);
                let offset = draw.face_slot as u64 * self.face_stride;
                pass.set_bind_group(0, &self.bind_group, &[offset as u32]);
                pass.draw_indexed(draw.indices.clone(), 0, 0..1);
            }
        }
        readback.copy_layers_from(&mut encoder, &self.atlas, batch.cells as u32);
        let submission = queue.submit([encoder.finish()]);
        (submission, readback.map())
    }
}

/// Form-factor rows by batched GPU hemicubes. See the module documentation.
pub struct GpuHemicubeEngine {
    geometry: Geometry,
    renderer: BatchRenderer,
    readbacks: [ReadbackBuffer; READBACK_SLOTS],
    stats: HemicubeStats,
}

/// A batch submitted to the GPU and not yet reduced.
struct InFlight {
    slot: usize,
    submission: wgpu::SubmissionIndex,
    pending: crate::gpu::PendingMap,
    range: std::ops::Range<usize>,
}

/// A batch whose read-back buffer is mapped, ready to reduce.
struct MappedBatch {
    slot: usize,
    range: std::ops::Range<usize>,
}

fn gpu_error(e: GpuError) -> FormFactorError {
    FormFactorError::Gpu(e)
}

impl GpuHemicubeEngine {
    /// Uploads `mesh` once and builds the pipeline and atlas for `params`.
    pub fn new(
        context: Arc<GpuContext>,
        mesh: Arc<Mesh>,
        params: HemicubeParams,
    ) -> Result<GpuHemicubeEngine, FormFactorError> {
        if params.batch_size == 0 {
            return Err(FormFactorError::InvalidParameter(
                "batch size must be at least 1 hemicube".to_owned(),
            ));
        }
        if 2 * mesh.patch_of_local.len() as u64 >= BACK_FACE_ID as u64 {
            return Err(FormFactorError::InvalidParameter(format!(
                "{} patches exceed the id range of the hemicube (at most {})",
                mesh.patch_count(),
                BACK_FACE_ID / 2
            )));
        }
        let limits = context.limits();
        let n = params.resolution;
        let max_dim = limits.max_texture_dimension_2d;
        if n % 2 == 1 || n == 0 {
            return Err(FormFactorError::InvalidParameter(
                HemicubeError::BadResolution(n).to_string(),
            ));
        }
        if 3 * n as u64 > max_dim as u64 {
            return Err(FormFactorError::InvalidParameter(format!(
                "resolution {n} needs a {}-pixel tall atlas, the adapter allows {max_dim}",
                3 * n as u64
            )));
        }
        // Batches are also bounded by memory: at most 32 Mi pixels per atlas.
        let by_memory = ((32usize << 20) / (3 * n as usize * n as usize)).max(1);
        let wanted = params.batch_size.min(by_memory) as u32;
        let layers = wanted.min(limits.max_texture_array_layers).max(1);
        let layout = AtlasLayout::new(n, layers, max_dim);
        let weights = HemicubeWeights::new(params.resolution, params.normalize)
            .map_err(|e| FormFactorError::InvalidParameter(e.to_string()))?;

        let (origin, scene_radius) = if mesh.patch_count() == 0 {
            (DVec3::ZERO, 1.0)
        } else {
            let (lo, hi) = mesh.bounding_box();
            ((lo + hi) * 0.5, (0.5 * (hi - lo).length()).max(1e-30))
        };
        let corners: Vec<DVec3> = mesh
            .sources
            .iter()
            .flat_map(|s| s.vertices.map(|v| v - origin))
            .collect();
        let (vertices, triangles) = distinct_vertices(&corners);
        let convex = if params.cull_back_faces {
            ConvexBodies::find(&mesh, &vertices, &triangles)
        } else {
            ConvexBodies::none(triangles.len())
        };
        let geometry = Geometry {
            cell_to_patch: cell_to_patch_table(&mesh),
            convex,
            vertices,
            triangles,
            mesh,
            params,
            weights,
            layout,
            corners,
            origin,
            scene_radius,
        };

        let device = context.device.clone();
        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out_of_memory = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let renderer = BatchRenderer::new(context, &geometry);
        let readbacks = std::array::from_fn(|i| {
            ReadbackBuffer::new(
                &device,
                PaddedLayout::new(layout.width(), layout.height(), 4),
                &format!("hemicube read-back {i}"),
            )
        });
        if let Some(e) = pollster::block_on(out_of_memory.pop()) {
            return Err(gpu_error(GpuError::from_scope(
                format!(
                    "for a {}x{} hemicube atlas",
                    layout.width(),
                    layout.height()
                ),
                e,
            )));
        }
        if let Some(e) = pollster::block_on(validation.pop()) {
            return Err(gpu_error(GpuError::from_scope(
                "setting up the hemicube engine",
                e,
            )));
        }
        Ok(GpuHemicubeEngine {
            geometry,
            renderer,
            readbacks,
            stats: HemicubeStats::default(),
        })
    }

    /// The parameters the engine was built with.
    pub fn params(&self) -> HemicubeParams {
        self.geometry.params
    }

    /// Hemicubes per submission actually used (the asked batch size, clamped
    /// to what the atlas holds).
    pub fn batch_capacity(&self) -> usize {
        self.geometry
            .layout
            .capacity()
            .min(self.geometry.params.batch_size)
    }

    /// The delta form-factor table in use.
    pub fn weights(&self) -> &HemicubeWeights {
        &self.geometry.weights
    }

    /// The GPU context the engine renders with.
    pub fn context(&self) -> &Arc<GpuContext> {
        &self.renderer.context
    }

    /// Work done so far.
    pub fn stats(&self) -> HemicubeStats {
        self.stats
    }

    /// Blocks until a batch has rendered and its read-back is mapped.
    fn wait_mapped(context: &GpuContext, batch: InFlight) -> Result<MappedBatch, FormFactorError> {
        context.wait(Some(batch.submission)).map_err(gpu_error)?;
        batch.pending.wait().map_err(gpu_error)?;
        Ok(MappedBatch {
            slot: batch.slot,
            range: batch.range,
        })
    }
}

impl FormFactorEngine for GpuHemicubeEngine {
    fn describe(&self) -> String {
        let p = self.geometry.params;
        format!(
            "GPU hemicubes on {}: {} px across the top face, {} weights, {} hemicubes per batch",
            self.renderer.context.adapter_summary(),
            p.resolution,
            if p.normalize { "normalized" } else { "raw" },
            self.batch_capacity()
        )
    }

    fn mesh(&self) -> &Mesh {
        &self.geometry.mesh
    }

    fn compute_rows(
        &mut self,
        receivers: &[PatchId],
    ) -> Result<Vec<FormFactorRow>, FormFactorError> {
        let mut rows = Vec::with_capacity(receivers.len());
        self.stream_rows(receivers, &mut |_, row| {
            rows.push(row);
            ControlFlow::Continue(())
        })?;
        Ok(rows)
    }

    fn stream_rows(
        &mut self,
        receivers: &[PatchId],
        sink: &mut dyn FnMut(usize, FormFactorRow) -> ControlFlow<()>,
    ) -> Result<(), FormFactorError> {
        let patch_count = self.geometry.mesh.patch_count();
        if let Some(bad) = receivers.iter().find(|r| r.index() >= patch_count) {
            return Err(FormFactorError::InvalidParameter(format!(
                "receiver patch {} does not exist (the mesh has {patch_count} patches)",
                bad.0
            )));
        }
        let capacity = self.batch_capacity().max(1);
        let context = self.renderer.context.clone();
        let validation = context
            .device
            .push_error_scope(wgpu::ErrorFilter::Validation);
        // Batches submitted and not yet reduced, oldest first. Up to
        // IN_FLIGHT of them keep the GPU (llvmpipe's queue thread) fed
        // while this thread culls the next batch and reduces the oldest.
        let mut in_flight: std::collections::VecDeque<InFlight> = Default::default();
        let mut failure = None;
        let mut stopped = false;
        // Culled hemicubes not yet submitted, with their receiver's position.
        let mut culled: std::collections::VecDeque<(usize, CulledHemicube)> = Default::default();
        let mut next_to_cull = 0;
        let budget = self.geometry.params.max_triangles_per_batch.max(1);
        for k in 0.. {
            while culled.len() < capacity && next_to_cull < receivers.len() {
                let end = (next_to_cull + capacity).min(receivers.len());
                let fresh = self.geometry.cull(&receivers[next_to_cull..end]);
                culled.extend((next_to_cull..end).zip(fresh));
                next_to_cull = end;
            }
            // A batch: up to `capacity` hemicubes and `budget` triangles
            // (the driver's memory grows with the triangles in flight), at
            // least one hemicube.
            let mut count = 0;
            let mut triangles = 0;
            for (_, hemicube) in culled.iter().take(capacity) {
                if count > 0 && triangles + hemicube.triangles > budget {
                    break;
                }
                count += 1;
                triangles += hemicube.triangles;
            }
            if count == 0 {
                break;
            }
            let batch: Vec<(usize, CulledHemicube)> = culled.drain(..count).collect();
            let range = batch[0].0..batch[count - 1].0 + 1;
            let prepared = self.geometry.assemble(batch.iter().map(|(_, h)| h));
            drop(batch);
            self.stats.hemicubes += range.len() as u64;
            self.stats.batches += 1;
            self.stats.triangles_drawn += prepared.indices.len() as u64 / 3;
            let slot = k % READBACK_SLOTS;
            let (submission, pending) =
                self.renderer
                    .submit(&prepared, self.geometry.layout, &self.readbacks[slot]);
            in_flight.push_back(InFlight {
                slot,
                submission,
                pending,
                range,
            });
            if in_flight.len() > IN_FLIGHT {
                let oldest = in_flight.pop_front().expect("more than one in flight");
                match self.finish_batch(&context, oldest, receivers, sink) {
                    Ok(true) => {}
                    Ok(false) => {
                        stopped = true;
                        break;
                    }
                    Err(e) => {
                        failure = Some(e);
                        break;
                    }
                }
            }
        }
        // The batches still in flight: delivered in order, or, after a stop
        // or a failure, waited for so that their read-backs are unmapped.
        while let Some(batch) = in_flight.pop_front() {
            if failure.is_some() || stopped {
                let slot = batch.slot;
                if let Err(e) = Self::wait_mapped(&context, batch) {
                    failure = failure.or(Some(e));
                }
                self.readbacks[slot].buffer.unmap();
                continue;
            }
            match self.finish_batch(&context, batch, receivers, sink) {
                Ok(true) => {}
                Ok(false) => stopped = true,
                Err(e) => failure = Some(e),
            }
        }
        if let Some(e) = pollster::block_on(validation.pop()) {
            return Err(gpu_error(GpuError::from_scope("rendering hemicubes", e)));
        }
        match failure {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

/// Batches submitted ahead of the one being reduced. One: lavapipe's
/// submit blocks until the previous submission has finished (wgpu orders
/// submissions with a relay semaphore), and two in flight measured slower
/// on room3 (8.45 s against 8.25 s) for more driver memory.
const IN_FLIGHT: usize = 1;
/// Read-back buffers: one per batch in flight and one being reduced.
const READBACK_SLOTS: usize = IN_FLIGHT + 1;

impl GpuHemicubeEngine {
    /// Waits for a submitted batch, reduces it to rows and hands them to
    /// the sink in order. Returns false when the sink stopped.
    fn finish_batch(
        &self,
        context: &GpuContext,
        batch: InFlight,
        receivers: &[PatchId],
        sink: &mut dyn FnMut(usize, FormFactorRow) -> ControlFlow<()>,
    ) -> Result<bool, FormFactorError> {
        let mapped = Self::wait_mapped(context, batch)?;
        let readback = &self.readbacks[mapped.slot];
        let rows = self
            .geometry
            .reduce_batch(readback, &receivers[mapped.range.clone()]);
        readback.buffer.unmap();
        for (k, row) in mapped.range.zip(rows?) {
            if sink(k, row).is_break() {
                return Ok(false);
            }
        }
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::shapes::unit_cube_inward;
    use crate::scene::Material;

    #[test]
    fn every_grid_cell_belongs_to_exactly_one_patch() {
        // Depths 0 to 4 on the cube's faces (area 0.5 per source triangle).
        for (max_area, depth) in [(1.0, 0u8), (0.2, 1), (0.04, 2), (0.008, 3), (0.002, 4)] {
            let mesh = divide(&unit_cube_inward(Material::default()), max_area).unwrap();
            assert!(mesh.sources.iter().all(|s| s.depth == depth));
            let table = cell_to_patch_table(&mesh);
            let used: Vec<u32> = table.iter().copied().filter(|&p| p != u32::MAX).collect();
            assert_eq!(used.len(), mesh.patch_count(), "depth {depth}");
            let mut sorted = used.clone();
            sorted.sort_unstable();
            sorted.dedup();
            assert_eq!(
                sorted.len(),
                mesh.patch_count(),
                "depth {depth}: a cell is shared"
            );
        }
    }

    #[test]
    fn points_inside_a_patch_map_to_that_patch() {
        let mesh = divide(&unit_cube_inward(Material::default()), 0.002).unwrap();
        let table = cell_to_patch_table(&mesh);
        for (index, patch) in mesh.patches.iter().enumerate() {
            let source = &mesh.sources[patch.source.0 as usize];
            let [a, b, c] = source.vertices;
            // Points near each corner of the patch, pulled towards its centroid.
            for corner in patch.vertices {
                let p = corner + (patch.centroid - corner) * 0.05;
                // Barycentric weights of corners 1 and 2 of the source.
                let (e1, e2, d) = (b - a, c - a, p - a);
                let (d11, d12, d22) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
                let (d1, d2) = (d.dot(e1), d.dot(e2));
                let det = d11 * d22 - d12 * d12;
                let b1 = (d22 * d1 - d12 * d2) / det;
                let b2 = (d11 * d2 - d12 * d1) / det;
                let cell = 2 * source.local_table_offset + grid_cell(b1, b2, source.depth);
                assert_eq!(table[cell as usize], index as u32);
            }
        }
    }

    /// Clip coordinates (w = 1) of a triangle given in pixels of a face
    /// `size` pixels across.
    fn from_pixels(points: [(f64, f64); 3], size: (f64, f64)) -> [DVec3; 3] {
        points.map(|(x, y)| DVec3::new(2.0 * x / size.0 - 1.0, 2.0 * y / size.1 - 1.0, 1.0))
    }

    #[test]
    fn only_triangles_that_miss_every_pixel_centre_are_dropped() {
        let size = (8.0, 4.0);
        let covers = |points| covers_a_pixel_centre(&from_pixels(points, size), size);
        // Between the centres (2.5, 1.5), (3.5, 1.5), (2.5, 2.5), (3.5, 2.5).
        assert!(!covers([(2.7, 1.7), (3.3, 1.7), (3.0, 2.3)]));
        // A sliver whose box holds a centre that the triangle misses.
        assert!(!covers([(2.0, 1.2), (3.0, 2.2), (2.95, 2.2)]));
        // Around a centre, either winding.
        assert!(covers([(2.3, 1.3), (2.8, 1.4), (2.5, 1.8)]));
        assert!(covers([(2.3, 1.3), (2.5, 1.8), (2.8, 1.4)]));
        // An edge through a centre, and a corner on one: kept.
        assert!(covers([(2.5, 1.0), (2.5, 2.0), (2.0, 1.5)]));
        assert!(covers([(3.5, 2.5), (3.9, 2.6), (3.7, 2.9)]));
        // Large triangles are kept without the exact test.
        assert!(covers([(0.0, 0.0), (8.0, 0.0), (0.0, 4.0)]));
        // A centre of the face is needed: one past the edge does not count.
        assert!(!covers([(8.2, 1.2), (8.8, 1.2), (8.5, 1.8)]));
        assert!(!covers([(-0.8, 1.2), (-0.2, 1.2), (-0.5, 1.8)]));
        assert!(covers([(7.3, 1.2), (7.8, 1.2), (7.5, 1.8)]));
    }

    /// The convex bodies found in a scene of entities.
    fn bodies_of(entities: Vec<crate::scene::Entity>) -> (Mesh, ConvexBodies) {
        let scene = crate::scene::Scene {
            entities,
            ..Default::default()
        };
        let mesh = divide(&scene, 0.3).unwrap();
        let corners: Vec<DVec3> = mesh.sources.iter().flat_map(|s| s.vertices).collect();
        let (vertices, triangles) = distinct_vertices(&corners);
        let bodies = ConvexBodies::find(&mesh, &vertices, &triangles);
        (mesh, bodies)
    }

    #[test]
    fn only_closed_convex_outward_bodies_drop_their_back_faces() {
        use crate::scene::shapes::axis_box;
        let m = Material::default();
        let room = axis_box("room", DVec3::splat(-5.0), DVec3::splat(5.0), true, m);
        let block = axis_box("block", DVec3::ZERO, DVec3::ONE, false, m);
        let mut open = axis_box("open", DVec3::splat(2.0), DVec3::splat(3.0), false, m);
        open.triangles.truncate(10);
        let (mesh, bodies) = bodies_of(vec![room, block, open]);
        assert_eq!(
            bodies.bodies.len(),
            1,
            "only the block is a closed convex body"
        );
        let block_sources = mesh.sources.iter().filter(|s| s.entity.0 == 1).count();
        assert_eq!(bodies.bodies[0].0.len(), block_sources);
        // Seen from outside, the three faces turned away are back faces.
        let eye = DVec3::new(2.0, 0.5, 0.5);
        let outside = bodies.bodies_seen_from_outside(eye);
        assert_eq!(outside, vec![true]);
        let hidden = (0..mesh.sources.len())
            .filter(|&t| bodies.is_hidden_back_face(t, eye, &outside))
            .count();
        assert_eq!(
            hidden,
            block_sources - block_sources / 6,
            "all but the +x face"
        );
        // From inside nothing is dropped.
        let inside = bodies.bodies_seen_from_outside(DVec3::splat(0.5));
        assert_eq!(inside, vec![false]);
        assert!((0..mesh.sources.len()).all(|t| !bodies.is_hidden_back_face(
            t,
            DVec3::splat(0.5),
            &inside
        )));
    }

    #[test]
    fn shared_corners_are_transformed_once() {
        let mesh = divide(&unit_cube_inward(Material::default()), 0.5001).unwrap();
        let corners: Vec<DVec3> = mesh.sources.iter().flat_map(|s| s.vertices).collect();
        let (vertices, triangles) = distinct_vertices(&corners);
        assert_eq!(vertices.len(), 8, "a cube has eight corners");
        assert_eq!(triangles.len(), 12);
        for (t, tri) in triangles.iter().enumerate() {
            for k in 0..3 {
                assert_eq!(vertices[tri[k] as usize], corners[3 * t + k]);
            }
        }
    }

    #[test]
    fn grid_cells_stay_in_range_for_points_on_and_past_the_edges() {
        for depth in 0..6u8 {
            let cells = 2 * (1u32 << (2 * depth as u32));
            for (b1, b2) in [
                (0.0, 0.0),
                (1.0, 0.0),
                (0.0, 1.0),
                (0.5, 0.5),
                (1.2, -0.1),
                (0.7, 0.7),
            ] {
                assert!(grid_cell(b1, b2, depth) < cells);
            }
        }
    }
}
