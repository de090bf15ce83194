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
//!   for bit (`tests/gpu/gpu_form_factors.rs`).
//!   A batch holds at most [`HemicubeParams::max_triangles_per_batch`]
//!   triangles, because llvmpipe bins a whole submission before it
//!   rasterizes and its memory grows with what it binned.
//!
//! The parts, one file per job: `grid.rs` the grid-cell to patch table,
//! `bodies.rs` the convex bodies, `culling.rs` the CPU culling,
//! `atlas.rs` the layered atlas, `batch.rs` the geometry, reduction and
//! wgpu batches; this file the parameters and the streaming engine.
//!
//! Correctness choices: an `R32Uint` id target and a `Depth32Float` target
//! with reversed Z and the far plane at infinity (depth = near / distance,
//! precise over any scene extent, so nothing is ever clipped far away); a
//! near plane of a thousandth of the receiver's size; corners relative to
//! the eye at nearly f64 precision (each corner and the eye as an f32 and
//! its rounding, [`FaceUniform`]), so that a row is a function of what its
//! receiver sees and not of the scene's extent or of geometry it cannot
//! see; a back face writes a sentinel id, so it occludes but delivers
//! nothing; the receiver's own id is dropped, and the eye sits a hair
//! above the receiver's plane, so its own plane is below the horizon and
//! clipped.

mod atlas;
mod batch;
mod bodies;
mod culling;
mod grid;

use atlas::*;
use batch::*;
use bodies::*;
use culling::*;
pub use grid::grid_cell;
use grid::*;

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
/// 256 where single rows matter. See `tests/gpu/gpu_form_factors.rs`.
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

const SHADER: &str = include_str!("../hemicube.wgsl");

/// Bytes of one face's uniform block ([`FaceUniform`]).
const FACE_MATRIX_BYTES: u64 = std::mem::size_of::<FaceUniform>() as u64;

/// How hemicubes are rendered.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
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

with_setters!(HemicubeParams {
    with_resolution => resolution: u32,
    with_normalize => normalize: bool,
    with_batch_size => batch_size: usize,
    with_max_triangles_per_batch => max_triangles_per_batch: usize,
    with_cull => cull: bool,
    with_cull_back_faces => cull_back_faces: bool,
});

/// Counters of the work done so far, for reports and benchmarks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct HemicubeStats {
    /// Hemicubes rendered.
    pub hemicubes: u64,
    /// Submissions (batches).
    pub batches: u64,
    /// Triangles sent to the GPU, summed over faces.
    pub triangles_drawn: u64,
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
            return Err(FormFactorError::InvalidParameter {
                name: "hemicube batch size",
                value: params.batch_size as f64,
                expected: "at least 1",
            });
        }
        if 2 * mesh.patch_of_local().len() as u64 >= BACK_FACE_ID as u64 {
            return Err(FormFactorError::TooManyPatches {
                patches: mesh.patch_count(),
                max: BACK_FACE_ID / 2,
            });
        }
        let limits = context.limits();
        let n = params.resolution;
        let max_dim = limits.max_texture_dimension_2d;
        if n % 2 == 1 || n == 0 {
            return Err(HemicubeError::BadResolution(n).into());
        }
        if 3 * n as u64 > max_dim as u64 {
            return Err(FormFactorError::AtlasTooTall {
                resolution: n,
                height: 3 * n as u64,
                max: max_dim,
            });
        }
        // Batches are also bounded by memory: at most 32 Mi pixels per atlas.
        let by_memory = ((32usize << 20) / (3 * n as usize * n as usize)).max(1);
        let wanted = params.batch_size.min(by_memory) as u32;
        let layers = wanted.min(limits.max_texture_array_layers).max(1);
        let layout = AtlasLayout::new(n, layers, max_dim);
        let weights = HemicubeWeights::new(params.resolution, params.normalize)?;

        // World coordinates, not relative to the scene's centre: nothing
        // of a row may depend on geometry its receiver cannot see.
        let corners: Vec<DVec3> = mesh.sources().iter().flat_map(|s| s.vertices).collect();
        let crate::mesh::weld::WeldedTriangles {
            vertices,
            triangles,
        } = crate::mesh::weld::WeldedTriangles::from_corners(&corners);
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
            return Err(FormFactorError::NoSuchPatch {
                patch: bad.0,
                patches: patch_count,
            });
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
            assert!(mesh.sources().iter().all(|s| s.depth == depth));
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
        for (index, patch) in mesh.patches().iter().enumerate() {
            let source = &mesh.sources()[patch.source.0 as usize];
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
        let corners: Vec<DVec3> = mesh.sources().iter().flat_map(|s| s.vertices).collect();
        let crate::mesh::weld::WeldedTriangles {
            vertices,
            triangles,
        } = crate::mesh::weld::WeldedTriangles::from_corners(&corners);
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
        let block_sources = mesh.sources().iter().filter(|s| s.entity.0 == 1).count();
        assert_eq!(bodies.bodies[0].0.len(), block_sources);
        // Seen from outside, the three faces turned away are back faces.
        let eye = DVec3::new(2.0, 0.5, 0.5);
        let outside = bodies.bodies_seen_from_outside(eye);
        assert_eq!(outside, vec![true]);
        let hidden = (0..mesh.sources().len())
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
        assert!(
            (0..mesh.sources().len()).all(|t| !bodies.is_hidden_back_face(
                t,
                DVec3::splat(0.5),
                &inside
            ))
        );
    }

    #[test]
    fn shared_corners_are_transformed_once() {
        let mesh = divide(&unit_cube_inward(Material::default()), 0.5001).unwrap();
        let corners: Vec<DVec3> = mesh.sources().iter().flat_map(|s| s.vertices).collect();
        let crate::mesh::weld::WeldedTriangles {
            vertices,
            triangles,
        } = crate::mesh::weld::WeldedTriangles::from_corners(&corners);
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
