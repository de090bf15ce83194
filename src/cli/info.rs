//! `rrv info`: what a scene holds and what computing it would cost.

use super::{divide_scene, load, Failure};
use clap::Args;
use rrv::mesh::{enclosure_report, facing_pairs};
use rrv::pipeline::human_bytes;
use std::fmt::Write as _;
use std::path::PathBuf;

/// `writeln!` into a String (which cannot fail).
macro_rules! outln {
    ($out:expr, $($arg:tt)*) => {{
        let _ = writeln!($out, $($arg)*);
    }};
}

/// Arguments of `rrv info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// The scene file: RRV XML, OBJ, glTF or PLY (by extension, or --format).
    scene: PathBuf,
    #[command(flatten)]
    cut: super::CutArgs,
}

/// Runs `rrv info`.
pub fn run(args: &InfoArgs) -> Result<(), Failure> {
    let scene = load(&args.scene)?;
    let cut = args.cut.cut(&scene, &args.scene)?;
    let max_area = cut.divide().unwrap_or(f64::INFINITY);
    let mesh = divide_scene(&args.scene, &scene, max_area)?;
    let closure = enclosure_report(&scene);
    let (lo, hi) = mesh.bounding_box();
    let emitters = mesh
        .patches()
        .iter()
        .filter(|p| !p.material.emission.is_black())
        .count();
    let non_reflecting = mesh
        .patches()
        .iter()
        .filter(|p| p.material.reflectivity.is_black())
        .count();
    let n = mesh.patch_count() as f64;

    let mut out = String::new();
    outln!(out, "scene      {}", args.scene.display());
    match cut {
        rrv::pipeline::Cut::Given(a) => outln!(out, "divide     {a}"),
        other => outln!(out, "cut        {}", other.describe()),
    }
    outln!(out, "entities   {}", scene.entities.len());
    for (name, range) in mesh.entity_names().iter().zip(mesh.entity_patch_ranges()) {
        outln!(out, "  {:<20} {:>8} patches", name, range.len());
    }
    outln!(out, "triangles  {}", scene.triangle_count());
    outln!(out, "patches    {}", mesh.patch_count());
    outln!(out, "area       {:.6}", mesh.total_area());
    outln!(out, "emitters   {emitters} patches");
    outln!(
        out,
        "no reflect {non_reflecting} patches (no form-factor row needed)"
    );
    outln!(out, "hidden     {}", super::hidden_summary(&mesh));
    outln!(
        out,
        "bounds     ({:.4}, {:.4}, {:.4}) .. ({:.4}, {:.4}, {:.4})",
        lo.x,
        lo.y,
        lo.z,
        hi.x,
        hi.y,
        hi.z
    );
    if closure.is_closed() {
        outln!(
            out,
            "closed     yes: every edge is shared by two opposite triangles"
        );
    } else {
        outln!(
            out,
            "closed     no: {} open edges of {}",
            closure.open_edge_count,
            closure.edge_count
        );
    }
    outln!(
        out,
        "degenerate {} triangles dropped",
        scene.degenerate_dropped
    );
    outln!(
        out,
        "duplicate  {} triangles dropped",
        scene.duplicate_dropped
    );
    let dense = n * n * 4.0;
    let facing = facing_pairs(&mesh);
    let sparse = facing.pairs * 8.0 + (n + 1.0) * 8.0;
    outln!(out, "matrix     dense f32: {}", human_bytes(dense));
    outln!(
        out,
        "           sparse (u32 index + f32 value), at most: {} ({:.0} facing pairs, before occlusion{})",
        human_bytes(sparse),
        facing.pairs,
        match facing.sample {
            Some(k) => format!("; estimated from {k} x {k} sampled pairs"),
            None => String::new(),
        }
    );
    // Past the cache budget rows are kept in the compact encoding.
    let per_factor = rrv::matrix::RowEncoding::Compact.bytes_per_factor_bound();
    outln!(
        out,
        "           compact (cache past its budget, 16-bit factors), about: {} ({per_factor} bytes a factor)",
        human_bytes(facing.pairs * per_factor + (n + 1.0) * 8.0)
    );
    super::print_stdout(&out)
}
