//! `rrv divide`: cut a scene into patches and write them in the computed
//! format, numbered as every later command numbers them.

use super::{divide_scene, load, refuse_inputs_as_outputs, written, Failure, OverwriteArgs};
use clap::Args;
use std::path::PathBuf;

/// Arguments of `rrv divide`.
#[derive(Debug, Args)]
pub struct DivideArgs {
    /// The scene file: RRV XML, OBJ, glTF or PLY (by extension, or --format).
    scene: PathBuf,
    #[command(flatten)]
    cut: super::CutArgs,
    /// Where to write the patches (RRV XML, the computed format).
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    overwrite: OverwriteArgs,
    #[command(flatten)]
    quiet: super::QuietArgs,
}

/// Runs `rrv divide`.
pub fn run(args: &DivideArgs) -> Result<(), Failure> {
    super::check_xml_output(&args.output)?;
    refuse_inputs_as_outputs(&[&args.output], &[&args.scene], args.overwrite)?;
    let scene = load(&args.scene)?;
    let cut = args.cut.cut(&scene, &args.scene)?;
    let mesh = divide_scene(&args.scene, &scene, cut.divide().unwrap_or(f64::INFINITY))?;
    let mut patches = mesh.to_scene(None);
    patches.camera = scene.camera;
    let note = format!("rrv divide: {}", cut.describe());
    rrv::scene::writer::write_computed_noted(&args.output, &patches, Some(&note))?;
    args.quiet.say(format_args!(
        "wrote {} patches of {} entities to {} (cut: {})",
        mesh.patch_count(),
        mesh.entity_names().len(),
        written(&args.output),
        cut.describe()
    ));
    Ok(())
}
