//! `rrv divide`: cut a scene into patches and write them in the computed
//! format, numbered as every later command numbers them.

use super::{
    divide_scene, load, parse_divide, refuse_inputs_as_outputs, written, Failure, OverwriteArgs,
};
use clap::Args;
use std::path::PathBuf;

/// Arguments of `rrv divide`.
#[derive(Debug, Args)]
pub struct DivideArgs {
    /// The scene file (RRV XML).
    scene: PathBuf,
    /// Largest patch area: larger triangles are split at their midpoints.
    #[arg(long, value_parser = parse_divide)]
    divide: f64,
    /// Where to write the patches (RRV XML, the computed format).
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    overwrite: OverwriteArgs,
}

/// Runs `rrv divide`.
pub fn run(args: &DivideArgs) -> Result<(), Failure> {
    super::check_output_path(&args.output)?;
    refuse_inputs_as_outputs(&[&args.output], &[&args.scene], args.overwrite)?;
    let scene = load(&args.scene)?;
    let mesh = divide_scene(&args.scene, &scene, args.divide)?;
    let mut patches = mesh.to_scene(None);
    patches.camera = scene.camera;
    rrv::scene::write_computed(&args.output, &patches)?;
    eprintln!(
        "rrv: wrote {} patches of {} entities to {}",
        mesh.patch_count(),
        mesh.entity_names().len(),
        written(&args.output)
    );
    Ok(())
}
