//! The interactive viewer: a winit window with a wgpu surface that draws
//! the same pictures as the offscreen renderer (same pipelines, geometry
//! and camera), with the 2007 viewer's keys ([`KEY_HELP`]).
//!
//! The device is opened on an adapter that can present to the window
//! ([`GpuContext::with_surface`]); that includes Mesa's software Vulkan
//! adapter under Xvfb, which is how the viewer is tested. A screenshot is
//! the window's own frame copied out of the surface texture before it is
//! presented when the surface allows copies, else the same frame drawn
//! offscreen at the window's size. `screenshot_after` draws that many
//! frames, saves one and closes the window (batch mode, for tests).

use super::camera::CameraMoves;
use super::geometry::DrawGeometry;
use super::pipeline::{GpuGeometry, Pipelines, RenderTargets};
use super::{frame_params, ColorSource, DrawMode, Picture, RenderError, RenderOptions, Renderer};
use crate::gpu::{GpuContext, GpuError};
use crate::mesh::Mesh;
use crate::scene::{Camera, Rgb};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use winit::application::ApplicationHandler;
use winit::dpi::{PhysicalPosition, PhysicalSize};
use winit::event::{ElementState, MouseButton, MouseScrollDelta, WindowEvent};
use winit::event_loop::{ActiveEventLoop, EventLoop};
use winit::keyboard::{Key, NamedKey};
use winit::window::{Window, WindowId};

/// The viewer's keys and mouse actions, as `rrv view --help` lists them.
pub const KEY_HELP: &str = "\
Mouse and keys in the window:
  left drag         orbit about the target
  right drag        zoom (the wheel zooms too)
  arrow keys        pan
  1 2 3             points, edges, filled
  7 8               smaller, larger points and lines
  Z X C             reflectivity, emission, both
  V B N M           radiosity flat, interpolated, interpolated with patch
                    colours (outlines), two-level
  S                 save a screenshot (rrv-screenshot-N.png in the current folder)
  Esc               quit";

/// Radians of orbit per pixel dragged.
const ORBIT_PER_PIXEL: f64 = 0.008;
/// Zoom exponent per pixel dragged.
const ZOOM_PER_PIXEL: f64 = 0.006;
/// Pan step of an arrow key, as a fraction of the distance to the target.
const PAN_STEP: f64 = 0.05;
/// Largest point size and line width the keys reach, pixels.
const MAX_STROKE: f32 = 64.0;

/// How the viewer starts.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct ViewerOptions {
    /// Window title.
    pub title: String,
    /// What is drawn and how (width and height are the window's inner size).
    pub render: RenderOptions,
    /// The starting camera.
    pub camera: Camera,
    /// Draw this many frames, save a screenshot to the path, and close.
    pub screenshot_after: Option<(u32, PathBuf)>,
}

impl ViewerOptions {
    /// A window titled `title` drawing as `render` says from `camera`,
    /// open until the user closes it.
    pub fn new(title: impl Into<String>, render: RenderOptions, camera: Camera) -> Self {
        ViewerOptions {
            title: title.into(),
            render,
            camera,
            screenshot_after: None,
        }
    }
}

with_setters!(ViewerOptions {
    with_title => title: String,
    with_render => render: RenderOptions,
    with_camera => camera: Camera,
    with_screenshot_after => screenshot_after: Option<(u32, PathBuf)>,
});

/// What a viewer session did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ViewerOutcome {
    /// Frames presented.
    pub frames: u64,
    /// Screenshots saved, in order.
    pub screenshots: Vec<PathBuf>,
    /// The adapter the window was drawn with.
    pub adapter: String,
    /// Whether screenshots are copied from the window's own frames (else
    /// the same frame is drawn offscreen at the window's size).
    pub screenshots_from_window: bool,
}

/// Opens the window and runs until it is closed (or the batch screenshot
/// is saved).
pub fn run_viewer(
    mesh: &Mesh,
    radiosity: &[Rgb],
    options: ViewerOptions,
) -> Result<ViewerOutcome, RenderError> {
    options.render.validate()?;
    if let Some((frames, _)) = &options.screenshot_after {
        if *frames == 0 {
            return Err(RenderError::Parameter(
                "the screenshot needs at least 1 frame".to_owned(),
            ));
        }
    }
    // Colours are checked before a window opens.
    let geometry = DrawGeometry::build(mesh, radiosity, &settings_of(&options.render))?;
    super::camera::validate_camera(&options.camera)?;
    let event_loop = EventLoop::new().map_err(|e| {
        RenderError::Window(format!(
            "cannot open a window ({e}); is DISPLAY set? (xvfb-run runs the viewer without a screen)"
        ))
    })?;
    let mut app = ViewerApp {
        mesh,
        radiosity,
        options,
        geometry,
        state: None,
        error: None,
        outcome: ViewerOutcome::default(),
        cursor: None,
        dragging: None,
    };
    event_loop
        .run_app(&mut app)
        .map_err(|e| RenderError::Window(e.to_string()))?;
    match app.error {
        Some(e) => Err(e),
        None => Ok(app.outcome),
    }
}

fn settings_of(o: &RenderOptions) -> super::geometry::ColorSettings {
    o.color_settings()
}

/// The window and everything drawn into it.
struct WindowState {
    window: Arc<Window>,
    context: GpuContext,
    surface: wgpu::Surface<'static>,
    config: wgpu::SurfaceConfiguration,
    view_format: wgpu::TextureFormat,
    pipelines: Pipelines,
    targets: RenderTargets,
    gpu_geometry: GpuGeometry,
    can_copy: bool,
}

struct ViewerApp<'a> {
    mesh: &'a Mesh,
    radiosity: &'a [Rgb],
    options: ViewerOptions,
    geometry: DrawGeometry,
    state: Option<WindowState>,
    error: Option<RenderError>,
    outcome: ViewerOutcome,
    cursor: Option<PhysicalPosition<f64>>,
    dragging: Option<MouseButton>,
}

impl ViewerApp<'_> {
    fn open(&self, event_loop: &ActiveEventLoop) -> Result<WindowState, RenderError> {
        let size = PhysicalSize::new(self.options.render.width, self.options.render.height);
        let attributes = Window::default_attributes()
            .with_title(self.title())
            .with_inner_size(size);
        let window = Arc::new(
            event_loop
                .create_window(attributes)
                .map_err(|e| RenderError::Window(format!("cannot create the window: {e}")))?,
        );
        let (context, surface) = GpuContext::with_surface(window.clone())?;
        let inner = window.inner_size();
        let (width, height) = (inner.width.max(1), inner.height.max(1));
        let caps = surface.get_capabilities(&context.adapter);
        let mut config = surface
            .get_default_config(&context.adapter, width, height)
            .ok_or_else(|| GpuError::CannotPresent(context.adapter_summary().to_string()))?;
        config.format = caps
            .formats
            .iter()
            .copied()
            .find(|f| f.is_srgb())
            .unwrap_or(config.format);
        let view_format = config.format.add_srgb_suffix();
        if view_format != config.format {
            config.view_formats = vec![view_format];
        }
        let can_copy = caps.usages.contains(wgpu::TextureUsages::COPY_SRC)
            && config.format.block_copy_size(None) == Some(4);
        if can_copy {
            config.usage |= wgpu::TextureUsages::COPY_SRC;
        }
        config.present_mode = wgpu::PresentMode::AutoVsync;
        let scope = context
            .device
            .push_error_scope(wgpu::ErrorFilter::Validation);
        surface.configure(&context.device, &config);
        let pipelines = Pipelines::new(&context.device, view_format);
        let targets = RenderTargets::new(&context.device, &pipelines, width, height);
        let gpu_geometry = GpuGeometry::new(&context.device, &self.geometry);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::from_scope("configuring the window surface", e).into());
        }
        Ok(WindowState {
            window,
            context,
            surface,
            config,
            view_format,
            pipelines,
            targets,
            gpu_geometry,
            can_copy,
        })
    }

    fn title(&self) -> String {
        let r = &self.options.render;
        format!(
            "{} - {:?}, {:?} - rrv view",
            self.options.title, r.mode, r.colors
        )
    }

    fn resize(&mut self, size: PhysicalSize<u32>) {
        let Some(state) = self.state.as_mut() else {
            return;
        };
        if size.width == 0 || size.height == 0 {
            return;
        }
        state.config.width = size.width;
        state.config.height = size.height;
        state
            .surface
            .configure(&state.context.device, &state.config);
        state.targets = RenderTargets::new(
            &state.context.device,
            &state.pipelines,
            size.width,
            size.height,
        );
        state.window.request_redraw();
    }

    /// Draws and presents one frame; `screenshot` copies it out first.
    fn draw(&mut self, screenshot: Option<&Path>) -> Result<bool, RenderError> {
        let Some(state) = self.state.as_mut() else {
            return Ok(false);
        };
        let frame = match state.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(t)
            | wgpu::CurrentSurfaceTexture::Suboptimal(t) => t,
            wgpu::CurrentSurfaceTexture::Timeout | wgpu::CurrentSurfaceTexture::Occluded => {
                return Ok(false)
            }
            wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
                state
                    .surface
                    .configure(&state.context.device, &state.config);
                return Ok(false);
            }
            other => {
                return Err(GpuError::Frame(format!("{other:?}")).into());
            }
        };
        let (width, height) = (frame.texture.width(), frame.texture.height());
        if (width, height) != (state.targets.width, state.targets.height) {
            state.targets =
                RenderTargets::new(&state.context.device, &state.pipelines, width, height);
        }
        let mut options = self.options.render;
        options.width = width;
        options.height = height;
        let params = frame_params(&self.geometry, &self.options.camera, &options)?;
        let view = frame.texture.create_view(&wgpu::TextureViewDescriptor {
            format: Some(state.view_format),
            ..Default::default()
        });
        let mut encoder =
            state
                .context
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("viewer frame"),
                });
        state.targets.draw(
            &state.context.queue,
            &mut encoder,
            &state.pipelines,
            &state.gpu_geometry,
            &params,
            Some(&view),
        );
        state.context.queue.submit([encoder.finish()]);
        if let Some(path) = screenshot {
            let picture = if state.can_copy {
                let mut rgba = state.context.read_texture(&frame.texture)?;
                if matches!(
                    state.config.format.remove_srgb_suffix(),
                    wgpu::TextureFormat::Bgra8Unorm
                ) {
                    for p in rgba.chunks_exact_mut(4) {
                        p.swap(0, 2);
                    }
                }
                Picture {
                    width,
                    height,
                    rgba,
                }
            } else {
                Renderer::new(&state.context).render_geometry(
                    &self.geometry,
                    &self.options.camera,
                    &options,
                )?
            };
            picture.save_png(path)?;
            self.outcome.screenshots.push(path.to_owned());
        }
        state.window.pre_present_notify();
        state.context.queue.present(frame);
        self.outcome.frames += 1;
        Ok(true)
    }

    fn rebuild(&mut self) -> Result<(), RenderError> {
        self.geometry = DrawGeometry::build(
            self.mesh,
            self.radiosity,
            &settings_of(&self.options.render),
        )?;
        let title = self.title();
        if let Some(state) = self.state.as_mut() {
            state.gpu_geometry = GpuGeometry::new(&state.context.device, &self.geometry);
            state.window.set_title(&title);
        }
        Ok(())
    }

    fn next_screenshot_path() -> PathBuf {
        (1..)
            .map(|n| PathBuf::from(format!("rrv-screenshot-{n}.png")))
            .find(|p| !p.exists())
            .unwrap_or_else(|| PathBuf::from("rrv-screenshot.png"))
    }

    /// Handles a key; returns whether the picture changed.
    fn key(&mut self, key: &Key, event_loop: &ActiveEventLoop) -> Result<bool, RenderError> {
        match apply_key(&mut self.options.render, &mut self.options.camera, key) {
            KeyAction::Nothing => Ok(false),
            KeyAction::Redraw => Ok(true),
            KeyAction::Quit => {
                event_loop.exit();
                Ok(false)
            }
            KeyAction::Screenshot => {
                let path = Self::next_screenshot_path();
                if self.draw(Some(&path))? {
                    eprintln!("rrv: saved {}", path.display());
                }
                Ok(false)
            }
        }
    }
}

/// What a key asks the viewer to do after [`apply_key`] changed the state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeyAction {
    /// Nothing changed.
    Nothing,
    /// The picture changed: draw again (rebuild the geometry when the
    /// colour source changed).
    Redraw,
    /// Save a screenshot.
    Screenshot,
    /// Close the window.
    Quit,
}

/// Applies one key of [`KEY_HELP`] to the drawing options and the camera.
pub fn apply_key(render: &mut RenderOptions, camera: &mut Camera, key: &Key) -> KeyAction {
    let redraw_if = |changed: bool| {
        if changed {
            KeyAction::Redraw
        } else {
            KeyAction::Nothing
        }
    };
    match key {
        Key::Named(NamedKey::Escape) => KeyAction::Quit,
        Key::Named(NamedKey::ArrowLeft) => redraw_if(pan(camera, -PAN_STEP, 0.0)),
        Key::Named(NamedKey::ArrowRight) => redraw_if(pan(camera, PAN_STEP, 0.0)),
        Key::Named(NamedKey::ArrowUp) => redraw_if(pan(camera, 0.0, PAN_STEP)),
        Key::Named(NamedKey::ArrowDown) => redraw_if(pan(camera, 0.0, -PAN_STEP)),
        Key::Character(c) => match c.to_lowercase().as_str() {
            "1" => redraw_if(set_mode(render, DrawMode::Points)),
            "2" => redraw_if(set_mode(render, DrawMode::Edges)),
            "3" => redraw_if(set_mode(render, DrawMode::Filled)),
            "7" => redraw_if(stroke(render, -1.0)),
            "8" => redraw_if(stroke(render, 1.0)),
            "z" => redraw_if(recolor(render, ColorSource::Reflectivity)),
            "x" => redraw_if(recolor(render, ColorSource::Emission)),
            "c" => redraw_if(recolor(render, ColorSource::Both)),
            "v" => redraw_if(recolor(render, ColorSource::Flat)),
            "b" => redraw_if(recolor(render, ColorSource::Interpolated)),
            "n" => redraw_if(recolor(render, ColorSource::InterpolatedWithPatches)),
            "m" => redraw_if(recolor(render, ColorSource::TwoLevel)),
            "s" => KeyAction::Screenshot,
            _ => KeyAction::Nothing,
        },
        _ => KeyAction::Nothing,
    }
}

fn pan(camera: &mut Camera, right: f64, up: f64) -> bool {
    camera.pan(right, up);
    true
}

fn recolor(render: &mut RenderOptions, source: ColorSource) -> bool {
    let changed = render.colors != source;
    render.colors = source;
    changed
}

fn set_mode(render: &mut RenderOptions, mode: DrawMode) -> bool {
    let changed = render.mode != mode;
    render.mode = mode;
    changed
}

fn stroke(render: &mut RenderOptions, step: f32) -> bool {
    let before = (render.point_size, render.line_width);
    render.point_size = (render.point_size + step).clamp(1.0, MAX_STROKE);
    render.line_width = (render.line_width + step).clamp(1.0, MAX_STROKE);
    before != (render.point_size, render.line_width)
}

impl ApplicationHandler for ViewerApp<'_> {
    fn resumed(&mut self, event_loop: &ActiveEventLoop) {
        if self.state.is_some() {
            return;
        }
        match self.open(event_loop) {
            Ok(state) => {
                self.outcome.adapter = state.context.adapter_summary().to_string();
                self.outcome.screenshots_from_window = state.can_copy;
                state.window.request_redraw();
                self.state = Some(state);
            }
            Err(e) => {
                self.error = Some(e);
                event_loop.exit();
            }
        }
    }

    fn window_event(&mut self, event_loop: &ActiveEventLoop, _id: WindowId, event: WindowEvent) {
        let result = self.handle(event_loop, event);
        if let Err(e) = result {
            self.error = Some(e);
            event_loop.exit();
        }
    }
}

impl ViewerApp<'_> {
    fn handle(
        &mut self,
        event_loop: &ActiveEventLoop,
        event: WindowEvent,
    ) -> Result<(), RenderError> {
        let mut redraw = false;
        match event {
            WindowEvent::CloseRequested => event_loop.exit(),
            WindowEvent::Resized(size) => self.resize(size),
            WindowEvent::RedrawRequested => {
                let batch = self.options.screenshot_after.clone();
                match batch {
                    Some((frames, path)) => {
                        let last = self.outcome.frames + 1 >= frames as u64;
                        let drawn = self.draw(if last { Some(&path) } else { None })?;
                        if drawn && last {
                            event_loop.exit();
                        } else {
                            redraw = true;
                        }
                    }
                    None => {
                        if !self.draw(None)? {
                            redraw = true;
                        }
                    }
                }
            }
            WindowEvent::KeyboardInput { event, .. } if event.state == ElementState::Pressed => {
                let before_colors = self.options.render.colors;
                redraw = self.key(&event.logical_key, event_loop)?;
                if self.options.render.colors != before_colors {
                    self.rebuild()?;
                }
            }
            WindowEvent::MouseInput { state, button, .. } => {
                self.dragging = match state {
                    ElementState::Pressed => Some(button),
                    ElementState::Released => None,
                };
            }
            WindowEvent::CursorMoved { position, .. } => {
                if let (Some(last), Some(button)) = (self.cursor, self.dragging) {
                    let (dx, dy) = (position.x - last.x, position.y - last.y);
                    match button {
                        MouseButton::Left => {
                            self.options
                                .camera
                                .orbit(-dx * ORBIT_PER_PIXEL, dy * ORBIT_PER_PIXEL);
                            redraw = true;
                        }
                        MouseButton::Right => {
                            self.options.camera.zoom((dy * ZOOM_PER_PIXEL).exp());
                            redraw = true;
                        }
                        _ => {}
                    }
                }
                self.cursor = Some(position);
            }
            WindowEvent::MouseWheel { delta, .. } => {
                let lines = match delta {
                    MouseScrollDelta::LineDelta(_, y) => y as f64,
                    MouseScrollDelta::PixelDelta(p) => p.y / 40.0,
                };
                self.options.camera.zoom((-lines * 0.1).exp());
                redraw = true;
            }
            _ => {}
        }
        if redraw {
            if let Some(state) = &self.state {
                state.window.request_redraw();
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn character(c: &str) -> Key {
        Key::Character(c.into())
    }

    #[test]
    fn keys_do_what_the_help_says() {
        let mut render = RenderOptions::default();
        let mut camera = Camera {
            eye: DVec3::new(0.0, 0.0, 5.0),
            target: DVec3::ZERO,
            up: DVec3::Y,
            fov_y_degrees: 40.0,
        };
        for (key, mode) in [
            ("1", DrawMode::Points),
            ("2", DrawMode::Edges),
            ("3", DrawMode::Filled),
        ] {
            apply_key(&mut render, &mut camera, &character(key));
            assert_eq!(render.mode, mode);
        }
        for (key, colors) in [
            ("Z", ColorSource::Reflectivity),
            ("x", ColorSource::Emission),
            ("c", ColorSource::Both),
            ("v", ColorSource::Flat),
            ("b", ColorSource::Interpolated),
            ("n", ColorSource::InterpolatedWithPatches),
            ("m", ColorSource::TwoLevel),
        ] {
            assert_eq!(
                apply_key(&mut render, &mut camera, &character(key)),
                KeyAction::Redraw
            );
            assert_eq!(render.colors, colors);
        }
        // The same colour again changes nothing.
        assert_eq!(
            apply_key(&mut render, &mut camera, &character("m")),
            KeyAction::Nothing
        );
        let (point, line) = (render.point_size, render.line_width);
        apply_key(&mut render, &mut camera, &character("8"));
        assert_eq!(
            (render.point_size, render.line_width),
            (point + 1.0, line + 1.0)
        );
        for _ in 0..100 {
            apply_key(&mut render, &mut camera, &character("7"));
        }
        assert_eq!((render.point_size, render.line_width), (1.0, 1.0));
        assert_eq!(
            apply_key(&mut render, &mut camera, &character("7")),
            KeyAction::Nothing
        );
        let before = camera;
        apply_key(&mut render, &mut camera, &Key::Named(NamedKey::ArrowRight));
        assert!(camera.eye.x > before.eye.x && camera.target.x > before.target.x);
        assert_eq!(camera.eye - camera.target, before.eye - before.target);
        apply_key(&mut render, &mut camera, &Key::Named(NamedKey::ArrowUp));
        assert!(camera.target.y > before.target.y);
        assert_eq!(
            apply_key(&mut render, &mut camera, &character("s")),
            KeyAction::Screenshot
        );
        assert_eq!(
            apply_key(&mut render, &mut camera, &Key::Named(NamedKey::Escape)),
            KeyAction::Quit
        );
    }
}
