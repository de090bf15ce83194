//! `rrv form-factors`: compute the form-factor matrix of a scene, report
//! its row sums, sparsity, reciprocity and cost, and write it in Matrix
//! Market format with rows and columns numbered as `rrv divide` numbers the
//! patches.

use super::engine::{make_engine, EngineArgs};
use super::info::human_bytes;
use super::rows::{compute_rows, row_sum_stats};
use super::{
    divide_scene, failure, load, parse_divide, print_stdout, refuse_inputs_as_outputs, written,
    Failure, OverwriteArgs,
};
use clap::Args;
use rrv::matrix::reciprocity::reciprocity_error;
use rrv::matrix::{needed_rows, save_matrix_market, CompactCsr, RowUse};
use rrv::mesh::enclosure_report;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;

/// Arguments of `rrv form-factors`.
#[derive(Debug, Args)]
pub struct FormFactorArgs {
    /// The scene file (RRV XML).
    scene: PathBuf,
    /// Largest patch area; without it every triangle is one patch.
    #[arg(long, value_parser = parse_divide)]
    divide: Option<f64>,
    #[command(flatten)]
    engine: EngineArgs,
    /// Drop factors below this value (the lost mass is reported).
    #[arg(long, default_value_t = 0.0, value_parser = parse_threshold)]
    threshold: f32,
    /// Write the matrix here (Matrix Market coordinate format).
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// No progress bar or engine message.
    #[arg(short, long)]
    quiet: bool,
    #[command(flatten)]
    overwrite: OverwriteArgs,
}

/// Parses a `--threshold`: a finite value in [0, 1).
pub fn parse_threshold(s: &str) -> Result<f32, String> {
    match super::parse_finite(s).ok().map(|v| v as f32) {
        Some(v) if (0.0..1.0).contains(&v) => Ok(v),
        _ => Err(format!("threshold must be in [0, 1), got {s}")),
    }
}

/// Runs `rrv form-factors`.
pub fn run(args: &FormFactorArgs) -> Result<(), Failure> {
    if let Some(path) = &args.output {
        super::check_output_path(path)?;
        refuse_inputs_as_outputs(&[path], &[&args.scene], args.overwrite)?;
    }
    let scene = load(&args.scene)?;
    let closed = enclosure_report(&scene).is_closed();
    let mesh = Arc::new(divide_scene(
        &args.scene,
        &scene,
        args.divide.unwrap_or(f64::INFINITY),
    )?);
    // The system's view of the patches: hidden ones neither emit nor reflect.
    let system = rrv::solve::RadiositySystem::from_mesh(&mesh);
    let needed = needed_rows(&system.emission, &system.reflectivity, RowUse::Gathering);
    let mut engine = make_engine(mesh.clone(), &args.engine, args.quiet)?;
    let description = engine.describe();
    let rows = compute_rows(engine.as_mut(), &needed, args.threshold, args.quiet)?;
    let stats = row_sum_stats(&rows.rows, &needed);
    let matrix = CompactCsr::from_rows(&rows.rows).map_err(failure)?;
    let reciprocity = reciprocity_error(&matrix, &system.area).map_err(failure)?;

    let seconds = rows.elapsed.as_secs_f64();
    let mut out = String::new();
    let _ = writeln!(out, "engine      {description}");
    let _ = writeln!(out, "patches     {}", mesh.patch_count());
    let _ = writeln!(
        out,
        "rows        {} computed, {} skipped (no reflectivity: B = E; or hidden)",
        rows.computed, rows.skipped
    );
    let _ = writeln!(out, "hidden      {}", super::hidden_summary(&mesh));
    let _ = writeln!(
        out,
        "row sums    min {:.6}  mean {:.6}  max {:.6}",
        stats.min, stats.mean, stats.max
    );
    if closed {
        let _ = writeln!(
            out,
            "closed      yes: {} rows miss 1 by more than 1e-3",
            stats.off_by_more_than_1e3
        );
    } else {
        let _ = writeln!(out, "closed      no (open scene: rows sum to less than 1)");
    }
    let _ = writeln!(
        out,
        "reciprocity {:.3}% area-weighted relative error of A_i F_ij against A_j F_ji",
        reciprocity * 100.0
    );
    let _ = writeln!(
        out,
        "non-zeros   {} ({:.1} per row), {}",
        matrix.nnz(),
        matrix.nnz() as f64 / rows.computed.max(1) as f64,
        human_bytes(matrix.byte_size() as f64)
    );
    if args.threshold > 0.0 {
        let _ = writeln!(
            out,
            "threshold   {}: lost mass total {:.3e}, largest row {:.3e}",
            args.threshold, rows.lost_total, rows.lost_max_row
        );
    }
    let _ = writeln!(
        out,
        "time        {:.3} s, {:.0} rows per second ({:.3} ms per row)",
        seconds,
        rows.computed as f64 / seconds.max(1e-9),
        1e3 * seconds / rows.computed.max(1) as f64
    );
    if let Some(path) = &args.output {
        save_matrix_market(path, &matrix).map_err(failure)?;
        let _ = writeln!(out, "written     {}", written(path));
    }
    print_stdout(&out)
}
