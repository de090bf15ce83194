//! `rrv render`: draw a scene or a computed file offscreen and write a PNG.
//! The camera, drawing mode, colours and tone mapping options are shared
//! with `rrv view` ([`PictureArgs`]).

use super::{
    check_output_path, divide_scene, load, parse_divide, refuse_inputs_as_outputs, written,
    Failure, OverwriteArgs,
};
use clap::{Args, ValueEnum};
use glam::DVec3;
use rrv::gpu::GpuContext;
use rrv::mesh::vertex_colors::DEFAULT_CREASE_ANGLE_DEGREES;
use rrv::mesh::Mesh;
use rrv::render::tone::ToneScale;
use rrv::render::{ColorSource, DrawMode, RenderOptions, Renderer};
use rrv::scene::{Camera, Rgb, Scene};
use std::path::{Path, PathBuf};

/// How patches are drawn.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ModeArg {
    /// A square at every patch corner.
    Points,
    /// The edges of every patch.
    Edges,
    /// Filled triangles.
    Filled,
}

/// What the colours show.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ColorArg {
    /// Material reflectivity.
    Reflectivity,
    /// Emission (tone mapped).
    Emission,
    /// Reflectivity plus tone-mapped emission.
    Both,
    /// Radiosity, one colour per patch.
    Flat,
    /// Radiosity interpolated at the vertices.
    Interpolated,
    /// Interpolated radiosity with patch outlines in their own colour.
    InterpolatedPatches,
    /// Patch radiosity at the centre, interpolated values at the corners.
    TwoLevel,
}

/// How radiosity is brought into [0, 1].
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ToneArg {
    /// Multiply by the exposure, clamp.
    Clamp,
    /// Scale the brightest patch to the exposure, clamp.
    Brightest,
}

/// The options `rrv render` and `rrv view` share: input, camera, drawing.
#[derive(Debug, Args)]
pub struct PictureArgs {
    /// The scene or computed file (RRV XML). A computed file carries the
    /// radiosity; a plain scene, never computed, is shown as its
    /// reflectivity with simple shading (and said so).
    pub scene: PathBuf,
    /// Cut triangles larger than this area first (a computed file is
    /// already cut: one patch per triangle).
    #[arg(long, value_parser = parse_divide)]
    pub divide: Option<f64>,
    #[command(flatten)]
    pub overwrite: OverwriteArgs,
    /// Eye position "x,y,z" (default: the scene's camera, else framed from
    /// the bounding box).
    #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
    pub eye: Option<DVec3>,
    /// Point looked at, "x,y,z".
    #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
    pub target: Option<DVec3>,
    /// Up direction, "x,y,z".
    #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
    pub up: Option<DVec3>,
    /// Vertical field of view in degrees.
    #[arg(long, allow_hyphen_values = true)]
    pub fov: Option<f64>,
    /// Points, edges or filled triangles.
    #[arg(long, value_enum, default_value = "filled")]
    pub mode: ModeArg,
    /// What the colours show.
    #[arg(long = "color", value_enum, default_value = "interpolated")]
    pub color: ColorArg,
    /// Radiosity and emission are multiplied by this before clamping
    /// [default: automatic: the 95th percentile, by area, of the
    /// non-emitting patches' brightest channel shows at full brightness; 1
    /// with --tone brightest or for a scene never computed].
    #[arg(long, allow_hyphen_values = true)]
    pub exposure: Option<f64>,
    /// Tone mapping: clamp, or scale to the brightest patch first.
    #[arg(long, value_enum, default_value = "clamp")]
    pub tone: ToneArg,
    /// Draw back faces too (they are culled by default).
    #[arg(long)]
    pub no_cull: bool,
    /// Point size in pixels (points mode).
    #[arg(long, default_value_t = 3.0)]
    pub point_size: f32,
    /// Line width in pixels (edges mode and outlines).
    #[arg(long, default_value_t = 1.0)]
    pub line_width: f32,
    /// Patches whose normals differ by more than this many degrees keep
    /// separate vertex colours.
    #[arg(long, default_value_t = DEFAULT_CREASE_ANGLE_DEGREES)]
    pub crease_angle: f64,
}

/// Arguments of `rrv render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    #[command(flatten)]
    pub picture: PictureArgs,
    /// The PNG to write (written to a temporary file, then renamed).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Picture width in pixels.
    #[arg(long, default_value_t = 512, value_parser = clap::value_parser!(u32).range(1..=8192))]
    pub width: u32,
    /// Picture height in pixels.
    #[arg(long, default_value_t = 512, value_parser = clap::value_parser!(u32).range(1..=8192))]
    pub height: u32,
    #[command(flatten)]
    pub quiet: super::QuietArgs,
}

/// Parses "x,y,z" into a point.
pub fn parse_point(s: &str) -> Result<DVec3, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!("'{s}' is not three numbers x,y,z"));
    }
    let mut v = [0.0; 3];
    for (slot, part) in v.iter_mut().zip(&parts) {
        *slot = part
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("'{part}' in '{s}' is not a finite number"))?;
    }
    Ok(DVec3::from_array(v))
}

/// A loaded scene cut into patches, with the radiosity to show.
pub struct Loaded {
    /// The scene as read (its camera).
    pub scene: Scene,
    /// Its patches.
    pub mesh: Mesh,
    /// One value per patch.
    pub radiosity: Vec<Rgb>,
    /// True when the file carries no radiosity and `radiosity` is the
    /// simple shading of its reflectivity.
    pub shaded: bool,
}

impl PictureArgs {
    /// Loads and cuts the scene.
    pub fn load(&self) -> Result<Loaded, Failure> {
        let scene = load(&self.scene)?;
        let mesh = divide_scene(&self.scene, &scene, self.divide.unwrap_or(f64::INFINITY))?;
        let shaded = rrv::render::tone::is_uncomputed(&mesh);
        let radiosity = if shaded {
            eprintln!(
                "rrv: {} carries no computed radiosity: showing its reflectivity with simple \
                 shading (half ambient, half a light from above) and its lights' emission, \
                 not radiosity; `rrv compute` it to see the light",
                self.scene.display()
            );
            rrv::render::tone::simple_shading(&mesh)
        } else {
            rrv::export::patch_radiosity(&mesh)
        };
        Ok(Loaded {
            scene,
            mesh,
            radiosity,
            shaded,
        })
    }

    /// The exposure: the one given, else automatic (see `--exposure`).
    fn exposure(&self, loaded: &Loaded) -> f64 {
        match (self.exposure, self.tone) {
            (Some(x), _) => x,
            (None, ToneArg::Brightest) => 1.0,
            (None, ToneArg::Clamp) if loaded.shaded => 1.0,
            (None, ToneArg::Clamp) => {
                rrv::render::tone::automatic_exposure(&loaded.mesh, &loaded.radiosity)
                    .unwrap_or(1.0)
            }
        }
    }

    /// The drawing options for a `width x height` picture of `loaded`.
    pub fn options(&self, width: u32, height: u32, loaded: &Loaded) -> RenderOptions {
        RenderOptions::default()
            .with_width(width)
            .with_height(height)
            .with_mode(match self.mode {
                ModeArg::Points => DrawMode::Points,
                ModeArg::Edges => DrawMode::Edges,
                ModeArg::Filled => DrawMode::Filled,
            })
            .with_colors(match self.color {
                ColorArg::Reflectivity => ColorSource::Reflectivity,
                ColorArg::Emission => ColorSource::Emission,
                ColorArg::Both => ColorSource::Both,
                ColorArg::Flat => ColorSource::Flat,
                ColorArg::Interpolated => ColorSource::Interpolated,
                ColorArg::InterpolatedPatches => ColorSource::InterpolatedWithPatches,
                ColorArg::TwoLevel => ColorSource::TwoLevel,
            })
            .with_exposure(self.exposure(loaded))
            .with_tone(match self.tone {
                ToneArg::Clamp => ToneScale::Clamp,
                ToneArg::Brightest => ToneScale::Brightest,
            })
            .with_cull_back_faces(!self.no_cull)
            .with_point_size(self.point_size)
            .with_line_width(self.line_width)
            .with_crease_angle_degrees(self.crease_angle)
    }

    /// The camera: the scene's (or one framing the bounding box), with
    /// whatever `--eye`, `--target`, `--up`, `--fov` give replacing its parts.
    pub fn camera(&self, loaded: &Loaded, width: u32, height: u32) -> Result<Camera, Failure> {
        let base = match loaded.scene.camera {
            Some(c) => c,
            None => rrv::render::choose_camera(None, None, &loaded.mesh, width, height)?,
        };
        let camera = Camera {
            eye: self.eye.unwrap_or(base.eye),
            target: self.target.unwrap_or(base.target),
            up: self.up.unwrap_or(base.up),
            fov_y_degrees: self.fov.unwrap_or(base.fov_y_degrees),
        };
        rrv::render::camera::validate_camera(&camera)?;
        Ok(camera)
    }
}

/// Refuses a picture output that is not a .png, whose folder does not
/// exist, or that is the scene itself, before any work.
pub fn check_png_output(path: &Path, picture: &PictureArgs) -> Result<(), Failure> {
    let is_png = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !is_png {
        super::refuse!("output {} must be a .png file", path.display());
    }
    check_output_path(path)?;
    refuse_inputs_as_outputs(&[path], &[&picture.scene], picture.overwrite)
}

/// Runs `rrv render`.
pub fn run(args: &RenderArgs) -> Result<(), Failure> {
    check_png_output(&args.output, &args.picture)?;
    let loaded = args.picture.load()?;
    let camera = args.picture.camera(&loaded, args.width, args.height)?;
    let options = args.picture.options(args.width, args.height, &loaded);
    options.validate()?;
    let context = GpuContext::new()?;
    let renderer = Renderer::new(&context);
    let picture = renderer.render(&loaded.mesh, &loaded.radiosity, &camera, &options)?;
    picture.save_png(&args.output)?;
    args.quiet.say(format_args!(
        "wrote {}x{} picture of {} patches to {}",
        args.width,
        args.height,
        loaded.mesh.patch_count(),
        written(&args.output)
    ));
    Ok(())
}
