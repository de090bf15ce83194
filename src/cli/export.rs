//! `rrv export`: write a scene's patches with their radiosity as vertex
//! colours to PLY, OBJ or glTF (format from the output's extension).

use super::{
    check_output_path, divide_scene, load, parse_divide, refuse_inputs_as_outputs, written,
    Failure, OverwriteArgs,
};
use clap::{Args, ValueEnum};
use rrv::export::{ExportOptions, PlyColorType, PlyEncoding};
use rrv::mesh::vertex_colors::{ColorMode, DEFAULT_CREASE_ANGLE_DEGREES};
use rrv::render::tone::ToneScale;
use std::path::PathBuf;

/// How colours are laid on the exported triangles.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ExportColors {
    /// Radiosity interpolated at shared vertices (no seams at T-junctions).
    Interpolated,
    /// One colour per patch; vertices are not shared.
    Flat,
    /// Patch colour at each centroid, interpolated colours at the corners.
    TwoLevel,
}

/// How radiosity is brought into [0, 1].
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ExportTone {
    /// Multiply by the exposure, clamp.
    Clamp,
    /// Scale the brightest patch to the exposure, clamp.
    Brightest,
}

/// Arguments of `rrv export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The scene file (RRV XML; a computed file carries the radiosity).
    scene: PathBuf,
    /// Output file: .ply, .obj, .gltf (buffer embedded) or .glb.
    #[arg(short, long)]
    output: PathBuf,
    /// Cut triangles larger than this area first (a computed file is
    /// already cut, one patch per triangle).
    #[arg(long, value_parser = parse_divide)]
    divide: Option<f64>,
    /// Vertex colours: interpolated, flat (per patch) or two-level.
    #[arg(long, value_enum, default_value = "interpolated")]
    colors: ExportColors,
    /// Patches whose normals differ by more than this many degrees keep
    /// separate vertex colours.
    #[arg(long, default_value_t = DEFAULT_CREASE_ANGLE_DEGREES)]
    crease_angle: f64,
    /// Exposure: radiosity is multiplied by it before clamping.
    #[arg(long, default_value_t = 1.0)]
    exposure: f64,
    /// Tone mapping: clamp, or scale to the brightest patch first.
    #[arg(long, value_enum, default_value = "clamp")]
    tone: ExportTone,
    /// Positions are multiplied by this (scene units to metres, say).
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
    /// PLY only: write text instead of binary little-endian.
    #[arg(long)]
    ply_ascii: bool,
    /// PLY only: linear float colours instead of sRGB 8-bit.
    #[arg(long)]
    ply_float_colors: bool,
    #[command(flatten)]
    overwrite: OverwriteArgs,
}

/// Runs `rrv export`.
pub fn run(args: &ExportArgs) -> Result<(), Failure> {
    // Refuse a wrong extension before loading anything.
    rrv::export::ExportFormat::from_path(&args.output)?;
    check_output_path(&args.output)?;
    refuse_inputs_as_outputs(&[&args.output], &[&args.scene], args.overwrite)?;
    let scene = load(&args.scene)?;
    let mesh = divide_scene(&args.scene, &scene, args.divide.unwrap_or(f64::INFINITY))?;
    let radiosity = rrv::export::patch_radiosity(&mesh);
    let options = ExportOptions {
        colors: match args.colors {
            ExportColors::Interpolated => ColorMode::Interpolated,
            ExportColors::Flat => ColorMode::Flat,
            ExportColors::TwoLevel => ColorMode::TwoLevel,
        },
        crease_angle_degrees: args.crease_angle,
        exposure: args.exposure,
        tone_scale: match args.tone {
            ExportTone::Clamp => ToneScale::Clamp,
            ExportTone::Brightest => ToneScale::Brightest,
        },
        scale: args.scale,
        ply_encoding: if args.ply_ascii {
            PlyEncoding::Ascii
        } else {
            PlyEncoding::BinaryLittleEndian
        },
        ply_color_type: if args.ply_float_colors {
            PlyColorType::Float
        } else {
            PlyColorType::UChar
        },
    };
    let summary = rrv::export::export(&mesh, &radiosity, &args.output, &options)?;
    eprintln!(
        "rrv: wrote {} vertices and {} triangles ({} patches) to {}",
        summary.vertices,
        summary.triangles,
        mesh.patch_count(),
        written(&args.output)
    );
    Ok(())
}
