//! Pictures of a lit scene: offscreen rendering to PNG and the interactive
//! window viewer, both through the shared wgpu set-up of [`crate::gpu`].
//!
//! A picture is a mesh's patches drawn as points, edges or filled
//! triangles ([`DrawMode`]), coloured by their reflectivity, emission or
//! radiosity ([`ColorSource`]: flat per patch, interpolated at vertices,
//! two-level) through the vertex colours and the tone mapping of
//! [`crate::mesh::vertex_colors`] (exposure, clamping or scaling to the
//! brightest patch), and encoded to sRGB by the colour target. Back faces
//! are culled unless asked otherwise; edges are 4x multisampled.
//!
//! The renderer never changes radiosity; it only looks at it. Bad requests
//! (zero size, a camera that looks nowhere or sees nothing, an unwritable
//! output) are [`RenderError`]s, never panics, and a PNG is written to a
//! temporary file and renamed, so a failed render leaves no file behind.

pub mod camera;
pub mod geometry;
pub(crate) mod pipeline;
pub mod tone;
pub mod viewer;

use crate::gpu::{GpuContext, GpuError};
use crate::mesh::vertex_colors::{VertexColorError, DEFAULT_CREASE_ANGLE_DEGREES};
use crate::mesh::Mesh;
use crate::scene::{Camera, Rgb};
use camera::view_projection;
use geometry::{ColorSettings, DrawGeometry};
use pipeline::{FrameParams, GpuGeometry, Pipelines, RenderTargets};
use std::path::{Path, PathBuf};
use tone::ToneScale;

/// The colour format of offscreen pictures: 8-bit sRGB, so the linear
/// colours of the shader are encoded on write.
pub const PICTURE_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;

/// The largest picture side accepted, in pixels.
pub const MAX_PICTURE_SIDE: u32 = 8192;

/// Everything that can go wrong while making a picture.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RenderError {
    /// Width or height is zero or too large.
    #[error("picture size {width}x{height} is not allowed: each side must be 1 to {max} pixels")]
    Size {
        /// Requested width.
        width: u32,
        /// Requested height.
        height: u32,
        /// The limit.
        max: u32,
    },
    /// The camera is not a view (same eye and target, up along the view,
    /// bad field of view, non-finite values).
    #[error("bad camera: {0}")]
    Camera(String),
    /// The camera sees none of the scene.
    #[error("the camera sees no geometry: {0}")]
    NothingVisible(String),
    /// The scene has no patches.
    #[error("the scene has no triangles to draw")]
    NothingToDraw,
    /// A drawing parameter out of range.
    #[error("{0}")]
    Parameter(String),
    /// Colours could not be computed (bad radiosity, exposure, crease angle).
    #[error(transparent)]
    Colors(VertexColorError),
    /// The GPU failed or is missing.
    #[error(transparent)]
    Gpu(#[from] GpuError),
    /// The window could not be opened or its event loop failed.
    #[error("{0}")]
    Window(String),
    /// The PNG could not be encoded.
    #[error("could not encode the PNG: {0}")]
    Encode(String),
    /// The picture could not be written.
    #[error("cannot write {path}")]
    Write {
        /// The output path.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// How patches are drawn (the 2007 viewer's keys 1, 2, 3).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum DrawMode {
    /// A square at every patch corner.
    Points,
    /// The three edges of every patch.
    Edges,
    /// Filled triangles.
    #[default]
    Filled,
}

/// What the colours show.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum ColorSource {
    /// The patch's reflectivity, as it is (no tone mapping).
    Reflectivity,
    /// The patch's emission, tone mapped.
    Emission,
    /// Reflectivity plus tone-mapped emission (lights stand out on the
    /// material colours), clamped.
    Both,
    /// Radiosity, one colour per patch.
    Flat,
    /// Radiosity interpolated at vertices (no seams at T-junctions).
    #[default]
    Interpolated,
    /// Interpolated radiosity with each patch's outline drawn in its own
    /// flat colour (the viewer's key N).
    InterpolatedWithPatches,
    /// The two-level interpolation: patch value at the centroid, vertex
    /// values at the corners.
    TwoLevel,
}

/// Everything about a picture except the mesh, its radiosity and the camera.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct RenderOptions {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Points, edges or filled.
    pub mode: DrawMode,
    /// What the colours show.
    pub colors: ColorSource,
    /// Radiosity and emission are multiplied by this before clamping.
    pub exposure: f64,
    /// Clamp, or scale the brightest patch to the exposure first.
    pub tone: ToneScale,
    /// Drop triangles seen from behind (default).
    pub cull_back_faces: bool,
    /// Point size in pixels (points mode).
    pub point_size: f32,
    /// Line width in pixels (edges mode, overlays).
    pub line_width: f32,
    /// Crease angle of the interpolation, degrees.
    pub crease_angle_degrees: f64,
    /// Background colour (linear).
    pub background: [f64; 3],
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            width: 512,
            height: 512,
            mode: DrawMode::Filled,
            colors: ColorSource::Interpolated,
            exposure: 1.0,
            tone: ToneScale::Clamp,
            cull_back_faces: true,
            point_size: 3.0,
            line_width: 1.0,
            crease_angle_degrees: DEFAULT_CREASE_ANGLE_DEGREES,
            background: [0.0; 3],
        }
    }
}

with_setters!(RenderOptions {
    with_width => width: u32,
    with_height => height: u32,
    with_mode => mode: DrawMode,
    with_colors => colors: ColorSource,
    with_exposure => exposure: f64,
    with_tone => tone: ToneScale,
    with_cull_back_faces => cull_back_faces: bool,
    with_point_size => point_size: f32,
    with_line_width => line_width: f32,
    with_crease_angle_degrees => crease_angle_degrees: f64,
    with_background => background: [f64; 3],
});

impl RenderOptions {
    /// Checks the size and the point and line sizes.
    pub fn validate(&self) -> Result<(), RenderError> {
        check_size(self.width, self.height)?;
        for (what, v) in [
            ("point size", self.point_size),
            ("line width", self.line_width),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 256.0) {
                return Err(RenderError::Parameter(format!(
                    "{what} must be between 0 and 256 pixels, got {v}"
                )));
            }
        }
        Ok(())
    }

    fn color_settings(&self) -> ColorSettings {
        ColorSettings {
            source: self.colors,
            exposure: self.exposure,
            tone: self.tone,
            crease_angle_degrees: self.crease_angle_degrees,
        }
    }
}

fn check_size(width: u32, height: u32) -> Result<(), RenderError> {
    if width == 0 || height == 0 || width > MAX_PICTURE_SIDE || height > MAX_PICTURE_SIDE {
        return Err(RenderError::Size {
            width,
            height,
            max: MAX_PICTURE_SIDE,
        });
    }
    Ok(())
}

/// An 8-bit sRGB picture, rows top to bottom, RGBA with alpha 255 where
/// geometry was drawn and 0 on the background.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Picture {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height * 4` bytes.
    pub rgba: Vec<u8>,
}

impl Picture {
    /// The RGB value at (x, y).
    pub fn rgb(&self, x: u32, y: u32) -> [u8; 3] {
        let i = 4 * (y as usize * self.width as usize + x as usize);
        [self.rgba[i], self.rgba[i + 1], self.rgba[i + 2]]
    }

    /// How many pixels show geometry (any coverage).
    pub fn covered_pixels(&self) -> usize {
        self.rgba.chunks_exact(4).filter(|p| p[3] > 0).count()
    }

    /// The picture as PNG bytes (RGB, no alpha: the background is its colour).
    pub fn encode_png(&self) -> Result<Vec<u8>, RenderError> {
        let rgb: Vec<u8> = self
            .rgba
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect();
        let mut out = Vec::new();
        image::ImageEncoder::write_image(
            image::codecs::png::PngEncoder::new(&mut out),
            &rgb,
            self.width,
            self.height,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| RenderError::Encode(e.to_string()))?;
        Ok(out)
    }

    /// Writes the picture as a PNG through a temporary file in the same
    /// folder and a rename: either the whole file appears or nothing does.
    pub fn save_png(&self, path: &Path) -> Result<(), RenderError> {
        let bytes = self.encode_png()?;
        let io = |source| RenderError::Write {
            path: path.to_owned(),
            source,
        };
        crate::atomic_file::write_atomically(path, |out| out.write_all(&bytes)).map_err(io)
    }
}

/// Offscreen pictures on one GPU context; the pipelines are built once and
/// reused for every picture.
pub struct Renderer<'a> {
    context: &'a GpuContext,
    pipelines: Pipelines,
}

impl<'a> Renderer<'a> {
    /// A renderer on `context`.
    pub fn new(context: &'a GpuContext) -> Renderer<'a> {
        Renderer {
            pipelines: Pipelines::new(&context.device, PICTURE_FORMAT),
            context,
        }
    }

    /// The picture of `mesh` lit by `radiosity` (one value per patch) seen
    /// by `camera`. A camera that sees none of the scene is
    /// [`RenderError::NothingVisible`].
    pub fn render(
        &self,
        mesh: &Mesh,
        radiosity: &[Rgb],
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<Picture, RenderError> {
        options.validate()?;
        let geometry = DrawGeometry::build(mesh, radiosity, &options.color_settings())?;
        self.render_geometry(&geometry, camera, options)
    }

    /// The picture of geometry built already (the viewer's screenshots).
    pub fn render_geometry(
        &self,
        geometry: &DrawGeometry,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<Picture, RenderError> {
        options.validate()?;
        let (width, height) = (options.width, options.height);
        let limit = self.context.limits().max_texture_dimension_2d;
        if width > limit || height > limit {
            return Err(RenderError::Size {
                width,
                height,
                max: limit.min(MAX_PICTURE_SIDE),
            });
        }
        let params = frame_params(geometry, camera, options)?;
        let device = &self.context.device;
        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let memory = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let gpu_geometry = GpuGeometry::new(device, geometry);
        let targets = RenderTargets::new(device, &self.pipelines, width, height);
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("picture"),
        });
        targets.draw(
            &self.context.queue,
            &mut encoder,
            &self.pipelines,
            &gpu_geometry,
            &params,
            None,
        );
        self.context.queue.submit([encoder.finish()]);
        if let Some(e) = pollster::block_on(memory.pop()) {
            return Err(GpuError::from_scope("drawing the picture", e).into());
        }
        if let Some(e) = pollster::block_on(validation.pop()) {
            return Err(GpuError::from_scope("drawing the picture", e).into());
        }
        let rgba = self.context.read_texture(&targets.resolve)?;
        let picture = Picture {
            width,
            height,
            rgba,
        };
        if picture.covered_pixels() == 0 {
            return Err(RenderError::NothingVisible(format!(
                "nothing of the scene falls in the picture from eye {} towards {}{}",
                fmt_point(camera.eye),
                fmt_point(camera.target),
                if options.cull_back_faces {
                    " (back faces culled; --no-cull draws them)"
                } else {
                    ""
                }
            )));
        }
        Ok(picture)
    }
}

fn fmt_point(p: glam::DVec3) -> String {
    format!("{},{},{}", p.x, p.y, p.z)
}

/// The shader parameters of one picture of `geometry`.
pub fn frame_params(
    geometry: &DrawGeometry,
    camera: &Camera,
    options: &RenderOptions,
) -> Result<FrameParams, RenderError> {
    let aspect = options.width as f64 / options.height as f64;
    let vp = view_projection(camera, aspect, geometry.min, geometry.max, geometry.origin)?;
    Ok(FrameParams {
        view_proj: vp.matrix.as_mat4(),
        eye: vp.eye.as_vec3(),
        width: options.width,
        height: options.height,
        mode: options.mode,
        cull_back_faces: options.cull_back_faces,
        point_size: options.point_size,
        line_width: options.line_width,
        background: options.background,
    })
}

/// The camera of a picture: the one given, else the scene's, else one
/// framing the mesh for the picture's aspect ([`camera::frame_mesh`]).
pub fn choose_camera(
    given: Option<Camera>,
    scene_camera: Option<Camera>,
    mesh: &Mesh,
    width: u32,
    height: u32,
) -> Result<Camera, RenderError> {
    if let Some(c) = given.or(scene_camera) {
        camera::validate_camera(&c)?;
        return Ok(c);
    }
    camera::frame_mesh(mesh, width.max(1) as f64 / height.max(1) as f64)
}
