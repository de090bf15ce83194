//! The GPU side of a picture: the render pipelines (filled triangles with
//! and without back-face culling, thick lines, points) for one colour
//! format, the uploaded [`DrawGeometry`], the per-picture uniforms, and the
//! render pass that draws a [`DrawMode`] into a multisampled target with
//! its resolve. The offscreen renderer and the window viewer share it.

use super::geometry::{DrawGeometry, EdgeInstance, FillVertex, PointInstance};
use super::DrawMode;
use wgpu::util::DeviceExt;

/// Samples per pixel of every picture (4x MSAA is guaranteed by WebGPU
/// for the 8-bit colour and 32-bit float depth formats used).
pub const SAMPLE_COUNT: u32 = 4;

/// The depth format (32-bit float, as the hemicubes use).
pub const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// How far (as a fraction of the distance to the eye) an outline overlay
/// is pulled towards the eye so that it wins the depth test against its
/// own surface.
const OVERLAY_PULL: f32 = 2e-3;

/// Where the overlay's uniform block starts (WebGPU's largest uniform
/// offset alignment, so every adapter accepts it).
const OVERLAY_UNIFORM_OFFSET: u64 = 256;

const SHADER: &str = include_str!("scene.wgsl");

/// The uniform block of the shader.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Uniforms {
    /// Column-major view-projection (relative to the geometry's origin).
    pub view_proj: [[f32; 4]; 4],
    /// Eye relative to the origin; w = 1 culls back faces.
    pub eye: [f32; 4],
    /// Target width, height (pixels), point size, line width (pixels).
    pub viewport: [f32; 4],
    /// x: pull towards the eye (overlays only).
    pub overlay: [f32; 4],
}

/// What a draw needs besides the geometry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameParams {
    /// View-projection relative to the geometry's origin.
    pub view_proj: glam::Mat4,
    /// Eye relative to the origin.
    pub eye: glam::Vec3,
    /// Target size in pixels.
    pub width: u32,
    /// Target height in pixels.
    pub height: u32,
    /// Points, edges or filled.
    pub mode: DrawMode,
    /// Drop triangles (and their edges and corners) seen from behind.
    pub cull_back_faces: bool,
    /// Point size in pixels.
    pub point_size: f32,
    /// Line width in pixels.
    pub line_width: f32,
    /// The background colour (linear).
    pub background: [f64; 3],
}

/// The pipelines for one colour format.
pub struct Pipelines {
    /// The colour format they write.
    pub format: wgpu::TextureFormat,
    bind_group_layout: wgpu::BindGroupLayout,
    fill_culled: wgpu::RenderPipeline,
    fill_all: wgpu::RenderPipeline,
    edges: wgpu::RenderPipeline,
    points: wgpu::RenderPipeline,
}

impl Pipelines {
    /// Builds every pipeline for colour targets of `format` (an sRGB
    /// format, so that linear colours are encoded on write).
    pub fn new(device: &wgpu::Device, format: wgpu::TextureFormat) -> Pipelines {
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render shader"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let bind_group_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("render uniforms"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("render pipeline layout"),
            bind_group_layouts: &[Some(&bind_group_layout)],
            immediate_size: 0,
        });
        let fill_buffers = [Some(wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<FillVertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3],
        })];
        let edge_buffers = [Some(wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<EdgeInstance>() as u64,
            step_mode: wgpu::VertexStepMode::Instance,
            attributes: &wgpu::vertex_attr_array![
                0 => Float32x3, 1 => Float32x3, 2 => Float32x3, 3 => Float32x3, 4 => Float32x3
            ],
        })];
        let point_buffers = [Some(wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<PointInstance>() as u64,
            step_mode: wgpu::VertexStepMode::Instance,
            attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x3],
        })];
        let make = |label: &str,
                    entry: &str,
                    buffers: &[Option<wgpu::VertexBufferLayout>],
                    cull: Option<wgpu::Face>| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(&layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some(entry),
                    compilation_options: Default::default(),
                    buffers,
                },
                primitive: wgpu::PrimitiveState {
                    topology: wgpu::PrimitiveTopology::TriangleList,
                    strip_index_format: None,
                    front_face: wgpu::FrontFace::Ccw,
                    cull_mode: cull,
                    unclipped_depth: false,
                    polygon_mode: wgpu::PolygonMode::Fill,
                    conservative: false,
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH_FORMAT,
                    depth_write_enabled: Some(true),
                    depth_compare: Some(wgpu::CompareFunction::LessEqual),
                    stencil: wgpu::StencilState::default(),
                    bias: wgpu::DepthBiasState::default(),
                }),
                multisample: wgpu::MultisampleState {
                    count: SAMPLE_COUNT,
                    mask: !0,
                    alpha_to_coverage_enabled: false,
                },
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some("fs_main"),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        Pipelines {
            format,
            fill_culled: make(
                "fill (culled)",
                "vs_fill",
                &fill_buffers,
                Some(wgpu::Face::Back),
            ),
            fill_all: make("fill (all faces)", "vs_fill", &fill_buffers, None),
            edges: make("edges", "vs_edge", &edge_buffers, None),
            points: make("points", "vs_point", &point_buffers, None),
            bind_group_layout,
        }
    }
}

/// A buffer with the number of items it holds (at least 4 bytes are
/// allocated, so empty lists need no special case).
struct Counted {
    buffer: wgpu::Buffer,
    count: u32,
}

fn upload<T: bytemuck::Pod>(
    device: &wgpu::Device,
    label: &str,
    items: &[T],
    usage: wgpu::BufferUsages,
) -> Counted {
    let bytes: &[u8] = bytemuck::cast_slice(items);
    let padding = [0u8; 4];
    let contents = if bytes.is_empty() {
        &padding[..]
    } else {
        bytes
    };
    Counted {
        buffer: device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents,
            usage,
        }),
        count: items.len() as u32,
    }
}

/// A [`DrawGeometry`] on the GPU.
pub struct GpuGeometry {
    fill_vertices: Counted,
    fill_indices: Counted,
    edges: Counted,
    points: Counted,
    overlay_edges: Counted,
}

impl GpuGeometry {
    /// Uploads `geometry`.
    pub fn new(device: &wgpu::Device, geometry: &DrawGeometry) -> GpuGeometry {
        let vertex = wgpu::BufferUsages::VERTEX;
        GpuGeometry {
            fill_vertices: upload(device, "fill vertices", &geometry.fill_vertices, vertex),
            fill_indices: upload(
                device,
                "fill indices",
                &geometry.fill_indices,
                wgpu::BufferUsages::INDEX,
            ),
            edges: upload(device, "edges", &geometry.edges, vertex),
            points: upload(device, "points", &geometry.points, vertex),
            overlay_edges: upload(device, "overlay edges", &geometry.overlay_edges, vertex),
        }
    }
}

/// The colour (multisampled), resolve and depth textures of one target
/// size. The resolve texture may be supplied by the caller (a surface
/// texture); [`RenderTargets::resolve`] is the one made here otherwise.
pub struct RenderTargets {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    color: wgpu::TextureView,
    depth: wgpu::TextureView,
    /// A single-sampled texture of the colour format that can be copied
    /// out (`COPY_SRC`), for pictures read back to the CPU.
    pub resolve: wgpu::Texture,
    uniforms: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    overlay_bind_group: wgpu::BindGroup,
}

impl RenderTargets {
    /// Targets of `width x height` for `pipelines`.
    pub fn new(device: &wgpu::Device, pipelines: &Pipelines, width: u32, height: u32) -> Self {
        let size = wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        };
        let texture = |label: &str, format, samples, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: samples,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let attachment = wgpu::TextureUsages::RENDER_ATTACHMENT;
        let color = texture("msaa colour", pipelines.format, SAMPLE_COUNT, attachment)
            .create_view(&Default::default());
        let depth = texture("depth", DEPTH_FORMAT, SAMPLE_COUNT, attachment)
            .create_view(&Default::default());
        let resolve = texture(
            "resolved colour",
            pipelines.format,
            1,
            attachment | wgpu::TextureUsages::COPY_SRC,
        );
        let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("render uniforms"),
            size: OVERLAY_UNIFORM_OFFSET + std::mem::size_of::<Uniforms>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind = |offset: u64| {
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("render uniforms"),
                layout: &pipelines.bind_group_layout,
                entries: &[wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: &uniforms,
                        offset,
                        size: wgpu::BufferSize::new(std::mem::size_of::<Uniforms>() as u64),
                    }),
                }],
            })
        };
        let bind_group = bind(0);
        let overlay_bind_group = bind(OVERLAY_UNIFORM_OFFSET);
        RenderTargets {
            width,
            height,
            color,
            depth,
            resolve,
            uniforms,
            bind_group,
            overlay_bind_group,
        }
    }

    /// Records the picture of `geometry` with `params` into `encoder`,
    /// resolved into `resolve_view` (the own resolve texture's view when
    /// `None`). The outline overlay is drawn after the triangles with its
    /// own uniform block (the same view, pulled towards the eye).
    pub fn draw(
        &self,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        pipelines: &Pipelines,
        geometry: &GpuGeometry,
        params: &FrameParams,
        resolve_view: Option<&wgpu::TextureView>,
    ) {
        let own_view;
        let resolve_view = match resolve_view {
            Some(v) => v,
            None => {
                own_view = self.resolve.create_view(&Default::default());
                &own_view
            }
        };
        let uniforms = Uniforms {
            view_proj: params.view_proj.to_cols_array_2d(),
            eye: [
                params.eye.x,
                params.eye.y,
                params.eye.z,
                if params.cull_back_faces { 1.0 } else { 0.0 },
            ],
            viewport: [
                params.width as f32,
                params.height as f32,
                params.point_size,
                params.line_width,
            ],
            overlay: [0.0; 4],
        };
        queue.write_buffer(&self.uniforms, 0, bytemuck::bytes_of(&uniforms));
        let overlay = Uniforms {
            overlay: [OVERLAY_PULL, 0.0, 0.0, 0.0],
            ..uniforms
        };
        queue.write_buffer(
            &self.uniforms,
            OVERLAY_UNIFORM_OFFSET,
            bytemuck::bytes_of(&overlay),
        );
        let [r, g, b] = params.background;
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("picture"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &self.color,
                depth_slice: None,
                resolve_target: Some(resolve_view),
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color { r, g, b, a: 0.0 }),
                    store: wgpu::StoreOp::Discard,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &self.depth,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Discard,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_bind_group(0, &self.bind_group, &[]);
        match params.mode {
            DrawMode::Filled => {
                let g = geometry;
                if g.fill_indices.count > 0 {
                    pass.set_pipeline(if params.cull_back_faces {
                        &pipelines.fill_culled
                    } else {
                        &pipelines.fill_all
                    });
                    pass.set_vertex_buffer(0, g.fill_vertices.buffer.slice(..));
                    pass.set_index_buffer(
                        g.fill_indices.buffer.slice(..),
                        wgpu::IndexFormat::Uint32,
                    );
                    pass.draw_indexed(0..g.fill_indices.count, 0, 0..1);
                }
            }
            DrawMode::Edges => {
                if geometry.edges.count > 0 {
                    pass.set_pipeline(&pipelines.edges);
                    pass.set_vertex_buffer(0, geometry.edges.buffer.slice(..));
                    pass.draw(0..6, 0..geometry.edges.count);
                }
            }
            DrawMode::Points => {
                if geometry.points.count > 0 {
                    pass.set_pipeline(&pipelines.points);
                    pass.set_vertex_buffer(0, geometry.points.buffer.slice(..));
                    pass.draw(0..6, 0..geometry.points.count);
                }
            }
        }
        if params.mode == DrawMode::Filled && geometry.overlay_edges.count > 0 {
            pass.set_bind_group(0, &self.overlay_bind_group, &[]);
            pass.set_pipeline(&pipelines.edges);
            pass.set_vertex_buffer(0, geometry.overlay_edges.buffer.slice(..));
            pass.draw(0..6, 0..geometry.overlay_edges.count);
        }
    }
}
