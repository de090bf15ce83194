//! The wgpu batches: the scene's CPU-side geometry read by culling and
//! reduction, the dense row accumulator, and the renderer that culls a
//! batch of hemicubes, draws each into its layer and copies them to a
//! read-back buffer.

use super::*;

/// The CPU-side description of the scene and the hemicube, read by the
/// culling and the reduction (shared by both halves of a pipelined step).
pub(super) struct Geometry {
    pub(super) mesh: Arc<Mesh>,
    /// Patch of every cell number (see [`grid_cell`]).
    pub(super) cell_to_patch: Vec<u32>,
    pub(super) params: HemicubeParams,
    pub(super) weights: HemicubeWeights,
    pub(super) layout: AtlasLayout,
    /// Source-triangle corners in world coordinates, three per source (the
    /// GPU's vertices).
    pub(super) corners: Vec<DVec3>,
    /// The distinct corners, and each source's three as indices into them
    /// (so that culling transforms a shared vertex once).
    pub(super) vertices: Vec<DVec3>,
    pub(super) triangles: Vec<[u32; 3]>,
    /// The closed convex bodies among the entities (see [`ConvexBodies`]).
    pub(super) convex: ConvexBodies,
}

impl Geometry {
    /// The hemicube frame of a patch, or `None` for a degenerate patch
    /// (zero area: it has no hemisphere) and for a patch hidden inside
    /// another closed body ([`Mesh::is_hidden`]): both get an empty row. The
    /// hemicube stands on the patch's exposed point ([`Mesh::exposure`]):
    /// its centroid, unless the centroid lies inside another body.
    pub(super) fn frame(&self, id: PatchId) -> Option<HemicubeFrame> {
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
        // Lift the eye above the receiver's plane by more than the f32
        // rounding of its corners relative to the eye (their distance and
        // what splitting world coordinates leaves), so that the receiver's
        // plane stays below the horizon. Of the receiver alone: a row may
        // not depend on the scene's extent.
        let eps = f32::EPSILON as f64;
        let lift = 4.0 * eps * (patch.area.sqrt() + eps * exposure.point.abs().max_element());
        let near = (1e-3 * patch.area.sqrt()).max(4.0 * lift);
        Some(HemicubeFrame {
            eye: exposure.point + n * lift,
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
    pub(super) fn visible_triangles(&self, frame: &HemicubeFrame) -> [Vec<u32>; 5] {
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
    pub(super) fn cull(&self, receivers: &[PatchId]) -> Vec<CulledHemicube> {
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
    pub(super) fn assemble<'h>(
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
                            let at_eye = HemicubeFrame {
                                eye: DVec3::ZERO,
                                ..fr
                            };
                            let clip_from_eye =
                                at_eye.clip_from_world(*face, rect, self.layout.viewport());
                            FaceUniform::new(clip_from_eye, fr.eye)
                        })
                        .unwrap_or_default(),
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
    pub(super) fn reduce_batch(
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
pub(super) struct RowAccumulator<'a> {
    pub(super) sums: Vec<f32>,
    pub(super) touched: Vec<u64>,
    pub(super) cell_to_patch: &'a [u32],
}

impl<'a> RowAccumulator<'a> {
    pub(super) fn new(cell_to_patch: &'a [u32], patch_count: usize) -> RowAccumulator<'a> {
        RowAccumulator {
            sums: vec![0.0; patch_count],
            touched: vec![0; patch_count.div_ceil(64)],
            cell_to_patch,
        }
    }

    /// Adds one image row of cell numbers, summing runs of equal numbers
    /// before touching the dense array. Sentinels (numbers past the table)
    /// are dropped.
    pub(super) fn add_run_lengths(&mut self, cells: &[u32], weights: &[f32]) {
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
    pub(super) fn flush(&mut self, cell: u32, run: f32) {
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
    pub(super) fn take_row(&mut self, receiver: u32) -> FormFactorRow {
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
pub(super) struct FaceDraw {
    pub(super) cell: usize,
    pub(super) face: HemicubeFace,
    /// Index of the face's matrix in the batch's uniform blocks.
    pub(super) face_slot: u32,
    pub(super) indices: std::ops::Range<u32>,
}

/// One receiver's hemicube after culling.
pub(super) struct CulledHemicube {
    /// `None` for a degenerate receiver (an empty row).
    pub(super) frame: Option<HemicubeFrame>,
    /// Vertex indices of the triangles to draw in each face.
    pub(super) lists: [Vec<u32>; 5],
    /// Triangles over the five lists.
    pub(super) triangles: usize,
}

/// A batch ready for the GPU.
#[derive(Default)]
pub(super) struct PreparedBatch {
    pub(super) cells: usize,
    pub(super) matrices: Vec<FaceUniform>,
    pub(super) indices: Vec<u32>,
    pub(super) draws: Vec<FaceDraw>,
}

/// The GPU side of the engine: pipeline, mesh buffers, atlas.
pub(super) struct BatchRenderer {
    pub(super) context: Arc<GpuContext>,
    pub(super) pipeline: wgpu::RenderPipeline,
    pub(super) bind_group: wgpu::BindGroup,
    pub(super) face_buffer: wgpu::Buffer,
    /// Bytes between consecutive face matrices in `face_buffer` (the
    /// adapter's uniform offset alignment, at least one matrix).
    pub(super) face_stride: u64,
    pub(super) vertex_buffer: wgpu::Buffer,
    pub(super) index_buffer: wgpu::Buffer,
    /// The id layers, one hemicube each, and a view of every layer.
    pub(super) atlas: wgpu::Texture,
    pub(super) layer_views: Vec<wgpu::TextureView>,
    pub(super) depth_view: wgpu::TextureView,
}

impl BatchRenderer {
    pub(super) fn new(context: Arc<GpuContext>, geometry: &Geometry) -> BatchRenderer {
        let device = &context.device;
        let mesh = &geometry.mesh;
        let layout = geometry.layout;

        let vertices: Vec<SourceVertex> = geometry
            .corners
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let source = &mesh.sources()[i / 3];
                let (position, position_low) = split(*p);
                SourceVertex {
                    position,
                    cell_offset: 2 * source.local_table_offset,
                    depth_and_corner: source.depth as u32 | ((i % 3) as u32) << 8,
                    position_low,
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
            3 * geometry.mesh.sources().len().max(1) * 5 * layout.capacity().min(4),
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
                    attributes: &wgpu::vertex_attr_array![
                        0 => Float32x3, 1 => Uint32, 2 => Uint32, 3 => Float32x3
                    ],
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

    pub(super) fn face_buffer(device: &wgpu::Device, bytes: u64) -> wgpu::Buffer {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("hemicube face matrices"),
            size: bytes.max(FACE_MATRIX_BYTES),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    pub(super) fn index_buffer(device: &wgpu::Device, indices: usize) -> wgpu::Buffer {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("hemicube face indices"),
            size: (indices.max(4) * 4) as u64,
            usage: wgpu::BufferUsages::INDEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    pub(super) fn bind_group(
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
    pub(super) fn submit(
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
