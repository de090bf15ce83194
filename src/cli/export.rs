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
    /// Write the scene's materials (reflectivity, emission) instead of
    /// radiosity colours: .obj with an .mtl beside it (Kd, Ke), or .gltf
    /// (baseColorFactor, emissiveFactor); rrv reads either back as the
    /// same scene.
    #[arg(long)]
    materials: bool,
    #[command(flatten)]
    overwrite: OverwriteArgs,
    #[command(flatten)]
    quiet: super::QuietArgs,
}

/// Runs `rrv export`.
pub fn run(args: &ExportArgs) -> Result<(), Failure> {
    // Refuse a wrong extension before loading anything.
    rrv::export::ExportFormat::from_path(&args.output)?;
    check_output_path(&args.output)?;
    refuse_inputs_as_outputs(&[&args.output], &[&args.scene], args.overwrite)?;
    let scene = load(&args.scene)?;
    let mesh = divide_scene(&args.scene, &scene, args.divide.unwrap_or(f64::INFINITY))?;
    if args.materials {
        return export_materials(args, &mesh);
    }
    let radiosity = rrv::export::patch_radiosity(&mesh);
    let options = ExportOptions::default()
        .with_colors(match args.colors {
            ExportColors::Interpolated => ColorMode::Interpolated,
            ExportColors::Flat => ColorMode::Flat,
            ExportColors::TwoLevel => ColorMode::TwoLevel,
        })
        .with_crease_angle_degrees(args.crease_angle)
        .with_exposure(args.exposure)
        .with_tone_scale(match args.tone {
            ExportTone::Clamp => ToneScale::Clamp,
            ExportTone::Brightest => ToneScale::Brightest,
        })
        .with_scale(args.scale)
        .with_ply_encoding(if args.ply_ascii {
            PlyEncoding::Ascii
        } else {
            PlyEncoding::BinaryLittleEndian
        })
        .with_ply_color_type(if args.ply_float_colors {
            PlyColorType::Float
        } else {
            PlyColorType::UChar
        });
    let summary = rrv::export::export(&mesh, &radiosity, &args.output, &options)?;
    args.quiet.say(format_args!(
        "wrote {} vertices and {} triangles ({} patches) to {}",
        summary.vertices,
        summary.triangles,
        mesh.patch_count(),
        written(&args.output)
    ));
    Ok(())
}

/// `rrv export --materials`: the patches with their materials.
fn export_materials(args: &ExportArgs, mesh: &rrv::mesh::Mesh) -> Result<(), Failure> {
    use rrv::export::{materials, write_atomically, ExportFormat};
    let scene = mesh.to_scene(None);
    match ExportFormat::from_path(&args.output)? {
        ExportFormat::Obj => {
            let mtl_path = args.output.with_extension("mtl");
            let mtl_name = mtl_path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            refuse_inputs_as_outputs(&[&mtl_path], &[&args.scene], args.overwrite)?;
            let (obj, mtl) = materials::obj_with_materials(&scene, &mtl_name);
            write_atomically(&mtl_path, mtl.as_bytes())?;
            write_atomically(&args.output, obj.as_bytes())?;
            args.quiet.say(format_args!(
                "wrote {} triangles with their materials to {} and {}",
                mesh.patch_count(),
                written(&args.output),
                written(&mtl_path)
            ));
        }
        ExportFormat::Gltf => {
            write_atomically(&args.output, &materials::gltf_with_materials(&scene)?)?;
            args.quiet.say(format_args!(
                "wrote {} triangles with their materials to {}",
                mesh.patch_count(),
                written(&args.output)
            ));
        }
        _ => super::refuse!(
            "{}: --materials writes .obj (with .mtl) or .gltf",
            args.output.display()
        ),
    }
    Ok(())
}
