//! `rrv form-factors`: compute the form-factor matrix of a scene, report
//! its row sums, sparsity, reciprocity and cost, and write it (rows as
//! computed) in Matrix Market format with its patch table beside it, rows
//! and columns numbered as `rrv divide` numbers the patches: the format
//! `compute --matrix` and `compare --matrix` read.

use super::engine::EngineArgs;
use super::{
    check_output_path, print_stdout, refuse_inputs_as_outputs, written, Failure, OverwriteArgs,
};
use clap::Args;
use rrv::matrix::reciprocity::reciprocity_error;
use rrv::matrix::{CompactCsr, RowUse};
use rrv::pipeline::{human_bytes, patch_table_path, Observer, Options, Origin, Rows};
use std::fmt::Write as _;
use std::path::PathBuf;

/// Arguments of `rrv form-factors`.
#[derive(Debug, Args)]
pub struct FormFactorArgs {
    /// The scene file: RRV XML, OBJ, glTF or PLY (by extension, or --format).
    scene: PathBuf,
    #[command(flatten)]
    cut: super::CutArgs,
    #[command(flatten)]
    engine: EngineArgs,
    /// Drop factors below this value (the lost mass is reported).
    #[arg(long, default_value_t = 0.0, value_parser = parse_threshold)]
    threshold: f32,
    /// Write the matrix here (Matrix Market coordinate format) and its
    /// patch table beside it (F.patches.xml).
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

/// Notices (warnings even when quiet) and a progress bar for the
/// form-factor phase, shared by `form-factors`, `compute` and `compare`.
pub struct RowsWatch {
    quiet: bool,
    /// Plain progress lines without a terminal; off where the patch
    /// cache's reporter writes the rows' lines (`compute`), so that one
    /// format is printed, not two interleaved.
    plain_lines: bool,
    bar: Option<super::progress::Progress>,
    started: std::time::Instant,
    /// Names the running phase when nothing else has said anything.
    ticker: super::progress::PhaseTicker,
}

impl RowsWatch {
    /// A watch that says nothing with `quiet` (warnings aside).
    pub fn new(quiet: bool) -> RowsWatch {
        RowsWatch {
            quiet,
            plain_lines: true,
            bar: None,
            started: std::time::Instant::now(),
            ticker: super::progress::PhaseTicker::new(quiet),
        }
    }

    /// The same, with a bar on a terminal only: the cache's reporter
    /// writes the plain lines.
    pub fn bar_only(quiet: bool) -> RowsWatch {
        RowsWatch {
            plain_lines: false,
            ..RowsWatch::new(quiet)
        }
    }

    /// Rates count from now (the form-factor phase starts).
    pub fn restart(&mut self) {
        self.started = std::time::Instant::now();
    }
}

impl Observer for RowsWatch {
    fn phase(&mut self, phase: rrv::pipeline::Phase) {
        self.ticker.begin(phase);
    }

    fn notice(&mut self, line: &str) {
        if !self.quiet || line.starts_with("warning:") {
            eprintln!("rrv: {line}");
        }
    }

    fn rows(&mut self, done: usize, total: usize) {
        let (quiet, plain_lines) = (self.quiet, self.plain_lines);
        let bar = self.bar.get_or_insert_with(|| {
            let mut bar = super::progress::Progress::new(
                "form factors",
                total as u64,
                quiet,
                "{prefix} [{bar:30}] {pos}/{len} rows {msg} ({eta} left)",
            );
            if !plain_lines {
                bar.without_plain_lines();
            }
            bar
        });
        let rate = done as f64 / self.started.elapsed().as_secs_f64().max(1e-9);
        // Rows, not hemicubes: the CPU engine reports here too.
        bar.update(
            done as u64,
            &format!("{} rows/s", super::progress::rate(rate)),
        );
        if done == total {
            bar.finish();
        }
    }
}

/// Row-sum statistics of the rows marked in `needed`: min, mean, max, and
/// how many miss 1 by more than 1e-3.
fn row_sums(matrix: &CompactCsr, needed: &[bool]) -> (f64, f64, f64, usize) {
    let sums: Vec<f64> = (0..matrix.patch_count())
        .filter(|&i| needed[i])
        .map(|i| matrix.row_view(i).sum())
        .collect();
    if sums.is_empty() {
        return (0.0, 0.0, 0.0, 0);
    }
    (
        sums.iter().cloned().fold(f64::INFINITY, f64::min),
        sums.iter().sum::<f64>() / sums.len() as f64,
        sums.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
        sums.iter().filter(|s| (*s - 1.0).abs() > 1e-3).count(),
    )
}

/// Runs `rrv form-factors`.
pub fn run(args: &FormFactorArgs) -> Result<(), Failure> {
    if let Some(path) = &args.output {
        check_output_path(path)?;
        let table = patch_table_path(path);
        refuse_inputs_as_outputs(&[path, &table], &[&args.scene], args.overwrite)?;
    }
    let mut options = Options::default();
    args.cut.apply(&mut options);
    options.scene_format = super::scene_format();
    options.file_access = super::file_access();
    options.engine = args.engine.options();
    options.threshold = args.threshold;
    options.rows = Rows::AsComputed;
    // Every row is kept: the report and the file need the whole matrix.
    options.cache_bytes = usize::MAX;
    options.save_matrix = args.output.clone();
    let mut watch = RowsWatch::new(args.quiet);
    let prepared = rrv::pipeline::prepare(&args.scene, &options, &mut watch)?;
    let ff = rrv::pipeline::form_factors(&prepared, &options, RowUse::Gathering, &mut watch)?;
    let Origin::Computed { engine, stats, .. } = &ff.origin else {
        unreachable!("form-factors computes its rows")
    };
    let matrix = ff
        .matrix()
        .expect("an unlimited cache assembles the matrix");
    let mesh = &prepared.mesh;
    let (min, mean, max, off) = row_sums(matrix, &ff.needed);
    let reciprocity = reciprocity_error(matrix, &prepared.system.area)?;
    let computed = stats.distinct_rows;

    let seconds = ff.elapsed.as_secs_f64();
    let mut out = String::new();
    let _ = writeln!(out, "engine      {engine}");
    let _ = writeln!(out, "patches     {}", mesh.patch_count());
    let _ = writeln!(
        out,
        "rows        {} computed, {} skipped (no reflectivity: B = E; or hidden)",
        computed, stats.skipped_rows
    );
    let _ = writeln!(out, "hidden      {}", super::hidden_summary(mesh));
    let _ = writeln!(
        out,
        "row sums    min {min:.6}  mean {mean:.6}  max {max:.6}"
    );
    if prepared.closed {
        let _ = writeln!(out, "closed      yes: {off} rows miss 1 by more than 1e-3");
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
        matrix.nnz() as f64 / computed.max(1) as f64,
        human_bytes(matrix.byte_size() as f64)
    );
    if args.threshold > 0.0 {
        let _ = writeln!(
            out,
            "threshold   {}: lost mass total {:.3e}, largest row {:.3e}",
            args.threshold, stats.lost_mass.total, stats.lost_mass.max_row
        );
    }
    let _ = writeln!(
        out,
        "time        {:.3} s, {} rows per second ({:.3} ms per row)",
        seconds,
        super::progress::rate(computed as f64 / seconds.max(1e-9)),
        1e3 * seconds / computed.max(1) as f64
    );
    if let Some(path) = &ff.saved {
        let _ = writeln!(
            out,
            "written     {} and its patch table {}",
            written(path),
            patch_table_path(path).display()
        );
    }
    print_stdout(&out)
}
