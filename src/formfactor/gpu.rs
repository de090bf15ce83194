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
//! - Per hemicube and face, triangles entirely outside the face's frustum
//!   (behind the receiver's plane included) are culled on the CPU before
//!   they reach the GPU; the rest go in one index buffer per batch.
//! - Many hemicubes share one submission: each hemicube gets an `N x 3N`
//!   cell of an atlas texture, each face a viewport and scissor in it, and
//!   its world-to-clip matrix as a uniform block chosen by a dynamic offset
//!   (a storage array indexed per vertex cost llvmpipe a gather per lane). The read-back of
//!   one batch (padded rows, `map_async`) is reduced to rows on the CPU with
//!   rayon while the next batch renders. There is no per-patch round trip.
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
use std::sync::Arc;
use wgpu::util::DeviceExt;

/// The default pixels across the top face: the smallest power of two that
/// keeps the accuracy table of issue #3 (face-to-face factors within 0.3%,
/// closed-room rows within 2.4e-4 of 1 at 64; at 32 a room's rows miss 1 by
/// 1.3e-3). Per patch pair the factors are coarser than at 128 (area-weighted
/// reciprocity error 14% on a 3072-patch cube against 7%); ask for 128 or
/// 256 where single rows matter. See `tests/gpu_form_factors.rs`.
pub const DEFAULT_RESOLUTION: u32 = 64;

/// The default number of hemicubes rendered per submission.
pub const DEFAULT_BATCH_SIZE: usize = 32;

/// Id written for a back face (occludes, delivers nothing); see the shader.
const BACK_FACE_ID: u32 = 0xffff_fffe;
/// The angle (radians) by which every hemicube is turned about its normal
/// away from the axis-derived tangent. A silhouette edge that passes
/// exactly through pixel centres is drawn by the back face and dropped by
/// the front face (the fill rule flips with the winding), losing a line of
/// pixels; axis-aligned scenes seen along the axes do that systematically
/// (row-sum errors of 8e-4 at 128 pixels in a room with a box, 3e-4 turned).
const FRAME_ROTATION: f64 = 0.123;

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
    /// Cull triangles outside each face's frustum on the CPU (default true;
    /// off only to measure what culling saves).
    pub cull: bool,
}

impl Default for HemicubeParams {
    fn default() -> Self {
        HemicubeParams {
            resolution: DEFAULT_RESOLUTION,
            normalize: true,
            batch_size: DEFAULT_BATCH_SIZE,
            cull: true,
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
/// (`u32::MAX` for the numbers of the unused half of each rhombus grid).
fn cell_to_patch_table(mesh: &Mesh) -> Vec<u32> {
    let mut table = vec![u32::MAX; 2 * mesh.patch_of_local.len()];
    for patch_index in 0..mesh.patch_count() {
        let patch = &mesh.patches[patch_index];
        let source = &mesh.sources[patch.source.0 as usize];
        let (b1, b2) = local_centroid(patch.local_index, source.depth);
        let cell = 2 * source.local_table_offset + grid_cell(b1, b2, source.depth);
        table[cell as usize] = patch_index as u32;
    }
    table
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
    /// rectangle `rect` (x, y, width, height) of an atlas `size` pixels
    /// across, whose whole extent is the viewport: the clip volume is the
    /// atlas, the scissor keeps the face. llvmpipe has no guard band and
    /// clips (in C, at about three times the cost of drawing) every triangle
    /// that crosses the clip volume's sides; many triangles cross a face's
    /// edges, few cross the atlas's.
    fn clip_from_world(&self, face: HemicubeFace, rect: [u32; 4], size: (u32, u32)) -> DMat4 {
        let (right, up, forward, side) = self.face_axes(face);
        let vertical = if side { 2.0 * up - forward } else { up };
        let row = |axis: DVec3| DVec4::new(axis.x, axis.y, axis.z, -axis.dot(self.eye));
        let [x, y, w, h] = rect.map(|v| v as f64);
        let (width, height) = (size.0 as f64, size.1 as f64);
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

/// Where the cells of a batch lie in the atlas.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct AtlasLayout {
    resolution: u32,
    columns: u32,
    rows: u32,
}

impl AtlasLayout {
    fn capacity(&self) -> usize {
        (self.columns * self.rows) as usize
    }
    /// Width of the cells (what is read back).
    fn width(&self) -> u32 {
        self.columns * self.resolution
    }
    /// Height of the cells (what is read back).
    fn height(&self) -> u32 {
        self.rows * 3 * self.resolution
    }
    /// Pixel rectangle (x, y, width, height) of a face of cell `index`.
    fn face_rect(&self, index: usize, face: HemicubeFace) -> [u32; 4] {
        let (cx, cy) = self.cell_origin(index);
        let (fx, fy, w, h) = face.rect_in_cell(self.resolution);
        [cx + fx, cy + fy, w, h]
    }
    /// Top-left pixel of cell `index`.
    fn cell_origin(&self, index: usize) -> (u32, u32) {
        let index = index as u32;
        (
            (index % self.columns) * self.resolution,
            (index / self.columns) * 3 * self.resolution,
        )
    }
    /// Atlas rows that hold the first `cells` cells.
    fn rows_used(&self, cells: usize) -> u32 {
        (cells as u32).div_ceil(self.columns) * 3 * self.resolution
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
    /// Source-triangle corners relative to `origin`, three per source.
    corners: Vec<DVec3>,
    origin: DVec3,
    scene_radius: f64,
}

impl Geometry {
    /// The hemicube frame of a patch, or `None` for a degenerate patch
    /// (zero area: it has no hemisphere and gets an empty row).
    fn frame(&self, id: PatchId) -> Option<HemicubeFrame> {
        let patch = self.mesh.patch(id);
        let n = patch.normal;
        if patch.area <= 0.0 || n == DVec3::ZERO || !n.is_finite() {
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
            eye: patch.centroid - self.origin + n * lift,
            u,
            v,
            n,
            near,
        })
    }

    /// Vertex indices of the source triangles that may show in each face.
    fn visible_triangles(&self, frame: &HemicubeFrame) -> [Vec<u32>; 5] {
        let mut lists: [Vec<u32>; 5] = Default::default();
        let near = frame.near;
        for (t, tri) in self.corners.chunks_exact(3).enumerate() {
            let mut codes = [0x1fu8; 5];
            if self.params.cull {
                for p in tri {
                    let q = *p - frame.eye;
                    let a = frame.u.dot(q);
                    let b = frame.v.dot(q);
                    let c = frame.n.dot(q);
                    // (x, y, w) of each face, as clip_from_world computes them.
                    codes[0] &= outcode(-a, b, c, near);
                    codes[1] &= outcode(-b, 2.0 * c - a, a, near);
                    codes[2] &= outcode(b, 2.0 * c + a, -a, near);
                    codes[3] &= outcode(a, 2.0 * c - b, b, near);
                    codes[4] &= outcode(-a, 2.0 * c + b, -b, near);
                }
            } else {
                codes = [0; 5];
            }
            let base = 3 * t as u32;
            for (face, code) in codes.iter().enumerate() {
                if *code == 0 {
                    lists[face].extend_from_slice(&[base, base + 1, base + 2]);
                }
            }
        }
        lists
    }

    /// Frames, face matrices, index lists and draw ranges of one batch.
    fn prepare_batch(&self, receivers: &[PatchId]) -> PreparedBatch {
        let per_cell: Vec<(Option<HemicubeFrame>, [Vec<u32>; 5])> = receivers
            .par_iter()
            .map(|&id| match self.frame(id) {
                Some(frame) => (Some(frame), self.visible_triangles(&frame)),
                None => (None, Default::default()),
            })
            .collect();
        let mut batch = PreparedBatch::default();
        for (cell, (frame, lists)) in per_cell.iter().enumerate() {
            for (f, face) in HemicubeFace::ALL.iter().enumerate() {
                let face_slot = batch.matrices.len() as u32;
                batch.matrices.push(
                    frame
                        .map(|fr| {
                            let rect = self.layout.face_rect(cell, *face);
                            let size = (self.layout.width(), self.layout.height());
                            fr.clip_from_world(*face, rect, size)
                                .as_mat4()
                                .to_cols_array()
                        })
                        .unwrap_or([0.0; 16]),
                );
                if frame.is_some() && !lists[f].is_empty() {
                    let start = batch.indices.len() as u32;
                    batch.indices.extend_from_slice(&lists[f]);
                    batch.draws.push(FaceDraw {
                        cell,
                        face: *face,
                        face_slot,
                        indices: start..batch.indices.len() as u32,
                    });
                }
            }
        }
        batch.cells = receivers.len();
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
                || RowAccumulator::new(&self.cell_to_patch),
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

/// Dense scratch for summing one hemicube, keyed by cell number (one
/// memory access per run of equal pixels), with the list of cells touched
/// so that clearing costs only what was used.
struct RowAccumulator<'a> {
    sums: Vec<f32>,
    touched: Vec<u32>,
    cell_to_patch: &'a [u32],
}

impl<'a> RowAccumulator<'a> {
    fn new(cell_to_patch: &'a [u32]) -> RowAccumulator<'a> {
        RowAccumulator {
            sums: vec![0.0; cell_to_patch.len()],
            touched: Vec::new(),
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
        if let Some(slot) = self.sums.get_mut(cell as usize) {
            if *slot == 0.0 {
                self.touched.push(cell);
            }
            *slot += run;
        }
    }

    /// The accumulated row without the receiver (senders increasing); the
    /// scratch is left clear.
    fn take_row(&mut self, receiver: u32) -> FormFactorRow {
        let mut pairs: Vec<(u32, f32)> = Vec::with_capacity(self.touched.len());
        for &cell in &self.touched {
            let slot = &mut self.sums[cell as usize];
            let patch = self.cell_to_patch[cell as usize];
            if patch != receiver && patch != u32::MAX && *slot > 0.0 {
                pairs.push((patch, *slot));
            }
            *slot = 0.0;
        }
        self.touched.clear();
        pairs.sort_unstable_by_key(|p| p.0);
        FormFactorRow {
            senders: pairs.iter().map(|p| p.0).collect(),
            factors: pairs.iter().map(|p| p.1).collect(),
        }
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
    atlas: wgpu::Texture,
    atlas_view: wgpu::TextureView,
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
        let size = wgpu::Extent3d {
            width: layout.width(),
            height: layout.height(),
            depth_or_array_layers: 1,
        };
        let atlas = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("hemicube id atlas"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::R32Uint,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let depth = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("hemicube depth atlas"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Depth32Float,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        });
        let atlas_view = atlas.create_view(&Default::default());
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
            atlas_view,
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
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("hemicube faces"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &self.atlas_view,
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
            // One viewport for every face: the whole atlas (see
            // `HemicubeFrame::clip_from_world`).
            pass.set_viewport(
                0.0,
                0.0,
                layout.width() as f32,
                layout.height() as f32,
                0.0,
                1.0,
            );
            for draw in &batch.draws {
                let [x, y, w, h] = layout.face_rect(draw.cell, draw.face);
                pass.set_scissor_rect(x, y, w, h);
                let offset = draw.face_slot as u64 * self.face_stride;
                pass.set_bind_group(0, &self.bind_group, &[offset as u32]);
                pass.draw_indexed(draw.indices.clone(), 0, 0..1);
            }
        }
        readback.copy_rows_from(&mut encoder, &self.atlas, layout.rows_used(batch.cells));
        let submission = queue.submit([encoder.finish()]);
        (submission, readback.map())
    }
}

/// Form-factor rows by batched GPU hemicubes. See the module documentation.
pub struct GpuHemicubeEngine {
    geometry: Geometry,
    renderer: BatchRenderer,
    readbacks: [ReadbackBuffer; 2],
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
    match e {
        GpuError::NoAdapter(s) => FormFactorError::NoAdapter(s),
        other => FormFactorError::Gpu(other.to_string()),
    }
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
        let columns = wanted.min(max_dim / n).max(1);
        let rows = wanted.div_ceil(columns).min(max_dim / (3 * n)).max(1);
        let layout = AtlasLayout {
            resolution: n,
            columns,
            rows,
        };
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
        let geometry = Geometry {
            cell_to_patch: cell_to_patch_table(&mesh),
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
        let readbacks = [0, 1].map(|i| {
            ReadbackBuffer::new(
                &device,
                PaddedLayout::new(layout.width(), layout.height(), 4),
                &format!("hemicube read-back {i}"),
            )
        });
        if let Some(e) = pollster::block_on(out_of_memory.pop()) {
            return Err(FormFactorError::Gpu(format!(
                "out of GPU memory for a {}x{} hemicube atlas: {e}",
                layout.width(),
                layout.height()
            )));
        }
        if let Some(e) = pollster::block_on(validation.pop()) {
            return Err(FormFactorError::Gpu(e.to_string()));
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
        let patch_count = self.geometry.mesh.patch_count();
        if let Some(bad) = receivers.iter().find(|r| r.index() >= patch_count) {
            return Err(FormFactorError::InvalidParameter(format!(
                "receiver patch {} does not exist (the mesh has {patch_count} patches)",
                bad.0
            )));
        }
        let capacity = self.batch_capacity();
        let context = self.renderer.context.clone();
        let validation = context
            .device
            .push_error_scope(wgpu::ErrorFilter::Validation);
        let mut rows = Vec::with_capacity(receivers.len());
        let mut in_flight: Option<InFlight> = None;
        let mut failure = None;
        for (k, start) in (0..receivers.len()).step_by(capacity.max(1)).enumerate() {
            let range = start..(start + capacity).min(receivers.len());
            let slot = k % 2;
            let prepared = self.geometry.prepare_batch(&receivers[range.clone()]);
            self.stats.hemicubes += range.len() as u64;
            self.stats.batches += 1;
            self.stats.triangles_drawn += prepared.indices.len() as u64 / 3;
            // Reduce the previous batch on another thread while this one is
            // submitted and renders; the submission stays on this thread,
            // where the error scope is.
            let geometry = &self.geometry;
            let readbacks = &self.readbacks;
            let renderer = &mut self.renderer;
            // On a driver that renders inside submit (llvmpipe) the previous
            // batch is done by now; on a GPU this waits for it to finish.
            let previous = match in_flight.take().map(|b| Self::wait_mapped(&context, b)) {
                Some(Ok(batch)) => Some(batch),
                Some(Err(e)) => {
                    failure = Some(e);
                    break;
                }
                None => None,
            };
            let previous_slot = previous.as_ref().map(|b| b.slot);
            let (reduced, (submission, pending)) = std::thread::scope(|scope| {
                let reduction = previous.map(|batch| {
                    scope.spawn(move || {
                        geometry.reduce_batch(&readbacks[batch.slot], &receivers[batch.range])
                    })
                });
                let submitted = renderer.submit(&prepared, geometry.layout, &readbacks[slot]);
                let reduced = reduction.map(|handle| {
                    handle.join().unwrap_or_else(|_| {
                        Err(FormFactorError::Gpu(
                            "the hemicube reduction panicked".to_owned(),
                        ))
                    })
                });
                (reduced, submitted)
            });
            if let Some(slot) = previous_slot {
                self.readbacks[slot].buffer.unmap();
            }
            in_flight = Some(InFlight {
                slot,
                submission,
                pending,
                range,
            });
            match reduced {
                Some(Ok(batch_rows)) => rows.extend(batch_rows),
                Some(Err(e)) => {
                    failure = Some(e);
                    break;
                }
                None => {}
            }
        }
        if let Some(batch) = in_flight.take() {
            match Self::wait_mapped(&context, batch) {
                Ok(batch) => {
                    let readback = &self.readbacks[batch.slot];
                    match self
                        .geometry
                        .reduce_batch(readback, &receivers[batch.range])
                    {
                        Ok(batch_rows) => rows.extend(batch_rows),
                        Err(e) => failure = failure.or(Some(e)),
                    }
                    readback.buffer.unmap();
                }
                Err(e) => failure = failure.or(Some(e)),
            }
        }
        if let Some(e) = pollster::block_on(validation.pop()) {
            return Err(FormFactorError::Gpu(e.to_string()));
        }
        match failure {
            Some(e) => Err(e),
            None => Ok(rows),
        }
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
