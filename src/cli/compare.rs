//! `rrv compare`: compute (or load) a scene's form factors once, run each
//! chosen solver on the same system from the same start, and report for
//! every iteration the solver's time, its residual and its error against a
//! reference solution: a table of iterations and time to reach residuals
//! 1e-3 and 1e-6, a CSV with one row per solver and iteration, and a plot
//! of error against time and against iterations, one line per solver.

use super::engine::EngineArgs;
use super::form_factors::RowsWatch;
use super::{
    check_output_path, parse_tolerance, print_stdout, refuse, refuse_inputs_as_outputs, written,
    Failure, OverwriteArgs,
};
use clap::{Args, ValueEnum};
use rrv::matrix::RowUse;
use rrv::pipeline::{patch_table_path, Options, Origin, Rows};
use rrv::solve::compare::{reference_solution, run_compared, ReferenceKind, SolverRun};
use rrv::solve::{solver_by_name, SolveParams, Solver};
use rrv::study::{write_panels, Panel, PlotFormat, Series};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The reference the errors are measured against.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ReferenceChoice {
    /// Dense LU (systems of at most 4000 patches).
    Direct,
    /// Gauss-Seidel to a relative residual of 1e-12.
    Tight,
}

/// Arguments of `rrv compare`.
#[derive(Debug, Args)]
pub struct CompareArgs {
    /// The scene file: RRV XML, OBJ, glTF or PLY (by extension, or --format).
    pub(super) scene: PathBuf,
    #[command(flatten)]
    pub(super) cut: super::CutArgs,
    /// Solvers to compare, comma-separated (jacobi, gauss-seidel, sor, cg,
    /// progressive, direct; default all but direct). With --methods: the
    /// one solver of the matrix method (default gauss-seidel).
    #[arg(long, value_delimiter = ',')]
    pub(super) solvers: Option<Vec<String>>,
    /// Reference solution: `direct` (default up to 4000 patches) or `tight`.
    #[arg(long, value_enum, conflicts_with = "methods")]
    reference: Option<ReferenceChoice>,
    /// Compare discretizations instead of solvers, comma-separated:
    /// `matrix` (form factors and a solver) and `hierarchical` (once per
    /// --epsilons): time, links against non-zeros, memory, balance and
    /// area-weighted error against one reference.
    #[arg(long, alias = "method", value_enum, value_delimiter = ',')]
    pub(super) methods: Vec<super::compare_methods::MethodName>,
    /// With --methods: the hierarchical method's epsilons, one run each
    /// (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "1e-3,1e-4",
          value_parser = super::compare_methods::parse_epsilon, requires = "methods")]
    pub(super) epsilons: Vec<f64>,
    /// With --methods: measure the errors against this computed file of the
    /// same patches (for example `rrv compute --engine cpu --cpu-reference`)
    /// instead of the matrix method's answer.
    #[arg(long, requires = "methods")]
    pub(super) reference_file: Option<PathBuf>,
    /// Write the histories here (CSV: solver,iteration,elapsed_s,residual,error_rms,error_max).
    #[arg(long)]
    pub(super) csv: Option<PathBuf>,
    /// Draw error against time and against iterations here (.svg or .png).
    #[arg(long)]
    pub(super) plot: Option<PathBuf>,
    /// Load the form factors from this Matrix Market file (as written by
    /// `rrv form-factors -o` or `compute --save-matrix`, with its patch
    /// table F.patches.xml beside it) instead of computing them.
    #[arg(long)]
    pub(super) matrix: Option<PathBuf>,
    /// Stop each solver at this relative residual.
    #[arg(long, default_value_t = 1e-6, value_parser = parse_tolerance)]
    pub(super) tolerance: f64,
    /// Give up after this many iterations.
    #[arg(long, default_value_t = 10_000, value_parser = clap::value_parser!(u64).range(1..))]
    pub(super) max_iterations: u64,
    /// Keep the rows as computed instead of making them reciprocal (and,
    /// in a closed scene, closed) as `rrv compute` does (CG and progressive
    /// then converge to their own, reciprocal, system).
    #[arg(long)]
    pub(super) raw_rows: bool,
    #[command(flatten)]
    pub(super) engine: EngineArgs,
    /// No progress bar or engine message.
    #[arg(short, long)]
    pub(super) quiet: bool,
    #[command(flatten)]
    pub(super) overwrite: OverwriteArgs,
}

impl CompareArgs {
    /// Checks the plot's format and every output path before any work, and
    /// that no output would replace an input (the scene, `--matrix`,
    /// `--reference-file`).
    pub(super) fn check_outputs(&self) -> Result<(), Failure> {
        if let Some(plot) = &self.plot {
            PlotFormat::from_path(plot)?;
        }
        let outputs: Vec<&Path> = [self.plot.as_deref(), self.csv.as_deref()]
            .into_iter()
            .flatten()
            .collect();
        for output in &outputs {
            check_output_path(output)?;
        }
        let inputs: Vec<&Path> = [
            Some(self.scene.as_path()),
            self.matrix.as_deref(),
            self.reference_file.as_deref(),
        ]
        .into_iter()
        .flatten()
        .collect();
        refuse_inputs_as_outputs(&outputs, &inputs, self.overwrite)
    }
}

/// Runs `rrv compare`.
pub fn run(args: &CompareArgs) -> Result<(), Failure> {
    if !args.methods.is_empty() {
        return super::compare_methods::run(args);
    }
    // Every argument is checked before any work.
    let mut solvers: Vec<Box<dyn Solver>> = Vec::new();
    let default_solvers = ["jacobi", "gauss-seidel", "sor", "cg", "progressive"].map(String::from);
    for name in args.solvers.as_deref().unwrap_or(&default_solvers) {
        solvers.push(solver_by_name(name.trim())?);
    }
    if solvers.is_empty() {
        refuse!("--solvers names no solver");
    }
    args.check_outputs()?;

    // The system `rrv compute` solves for the same options.
    let mut options = Options::default();
    args.cut.apply(&mut options);
    options.scene_format = super::scene_format();
    options.file_access = super::file_access();
    options.engine = args.engine.options();
    options.matrix = args.matrix.clone();
    options.rows = if args.raw_rows {
        Rows::AsComputed
    } else {
        Rows::Reciprocal
    };
    // Every solver needs the whole matrix in memory.
    options.cache_bytes = usize::MAX;
    let mut watch = RowsWatch::new(args.quiet);
    let prepared = rrv::pipeline::prepare(&args.scene, &options, &mut watch)?;
    let n = prepared.mesh.patch_count();
    let system = &prepared.system;
    // Shooting reads the rows of emitters too: compute the union, so every
    // method finds the rows it reads.
    let ff = rrv::pipeline::form_factors(&prepared, &options, RowUse::Shooting, &mut watch)?;
    let source = match &ff.origin {
        Origin::Loaded(path) => format!(
            "loaded from {} (patch table {} matches)",
            path.display(),
            patch_table_path(path).display()
        ),
        Origin::Computed { engine, stats, .. } => format!(
            "{engine}; {} rows in {:.3} s",
            stats.distinct_rows,
            ff.elapsed.as_secs_f64()
        ),
    };
    let rows_said = match (&ff.reciprocity, prepared.closed) {
        (None, _) => "as computed".to_owned(),
        (Some(_), true) => "made reciprocal and closed, as rrv compute does: A_i F_ij averaged \
                            with A_j F_ji, rows balanced to sum 1"
            .to_owned(),
        (Some(_), false) => "made reciprocal, as rrv compute does: \
                             F_ij = (A_i F_ij + A_j F_ji) / 2 A_i"
            .to_owned(),
    };
    let mut matrix = ff
        .into_matrix()
        .expect("an unlimited cache assembles the matrix");

    let kind = match args.reference {
        Some(ReferenceChoice::Direct) => ReferenceKind::Direct,
        Some(ReferenceChoice::Tight) => ReferenceKind::Tight,
        None => ReferenceKind::automatic(n),
    };
    let (reference, reference_info) = reference_solution(system, &mut matrix, kind)?;
    let params = SolveParams::default()
        .with_tolerance(args.tolerance)
        .with_max_iterations(args.max_iterations as usize);
    let mut runs: Vec<SolverRun> = Vec::new();
    for solver in &solvers {
        let run = run_compared(solver.as_ref(), system, &mut matrix, &params, &reference)
            .map_err(|e| anyhow::Error::new(e).context(solver.name()))?;
        runs.push(run);
    }

    let mut out = String::new();
    let _ = writeln!(out, "scene       {} ({} patches)", args.scene.display(), n);
    let _ = writeln!(out, "matrix      {source}");
    let _ = writeln!(out, "rows        {rows_said}");
    let _ = writeln!(
        out,
        "reference   {} (residual {:.1e}, {:.3} s)",
        kind.name(),
        reference_info.final_residual,
        reference_info.elapsed.as_secs_f64()
    );
    let _ = writeln!(out, "tolerance   {:e} (relative residual)", args.tolerance);
    let _ = writeln!(out);
    out.push_str(&table(&runs));
    for run in &runs {
        if let Some(note) = &run.note {
            let _ = writeln!(out, "{}: {note}", run.solver);
        }
    }
    if let Some(path) = &args.csv {
        write_text(path, &csv_text(&runs))?;
        let _ = writeln!(out, "csv         {}", written(path));
    }
    if let Some(path) = &args.plot {
        write_panels(path, &panels(&runs, kind))?;
        let _ = writeln!(out, "plot        {}", written(path));
    }
    print_stdout(&out)
}

/// The table of iterations and time to reach residuals 1e-3 and 1e-6.
fn table(runs: &[SolverRun]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<13} {:>16} {:>16} {:>6} {:>10} {:>10} {:>10} {:>4}",
        "solver", "to 1e-3", "to 1e-6", "iters", "time s", "err rms", "err max", "conv"
    );
    for run in runs {
        let reach = |t: f64| {
            run.first_residual_below(t)
                .map(|r| format!("{} / {:.4}s", r.iteration, r.elapsed.as_secs_f64()))
                .unwrap_or_else(|| "-".into())
        };
        let (rms, max) = run
            .last()
            .map_or((f64::NAN, f64::NAN), |r| (r.error_rms, r.error_max));
        let _ = writeln!(
            out,
            "{:<13} {:>16} {:>16} {:>6} {:>10.4} {:>10.2e} {:>10.2e} {:>4}",
            run.solver,
            reach(1e-3),
            reach(1e-6),
            run.last().map_or(0, |r| r.iteration),
            run.elapsed.as_secs_f64(),
            rms,
            max,
            if run.converged { "yes" } else { "no" }
        );
    }
    let _ = writeln!(
        out,
        "(to 1e-3, to 1e-6: iterations / solver time until the residual first falls below; progressive counts N shots as one iteration)"
    );
    let _ = writeln!(
        out,
        "(err rms: sqrt(sum (B - B_ref)^2 / sum B_ref^2), over every patch and lit channel; \
         err max: max |B - B_ref| / max B_ref, per channel. The rms divides by the reference's \
         rms, the max by its largest value, so the rms is the larger where most patches are \
         much dimmer than the brightest)"
    );
    out
}

/// The CSV text of the histories.
fn csv_text(runs: &[SolverRun]) -> String {
    let mut text = String::from("solver,iteration,elapsed_s,residual,error_rms,error_max\n");
    for run in runs {
        for r in &run.records {
            let _ = writeln!(
                text,
                "{},{},{:.9},{:e},{:e},{:e}",
                run.solver,
                r.iteration,
                r.elapsed.as_secs_f64(),
                r.residual,
                r.error_rms,
                r.error_max
            );
        }
    }
    text
}

/// Writes a CSV's text through the atomic writer (a link followed, a
/// device written through).
pub(super) fn write_text(path: &Path, text: &str) -> anyhow::Result<()> {
    rrv::atomic_file::write_atomically(path, |out| out.write_all(text.as_bytes()))
        .map_err(|e| anyhow::Error::new(e).context(format!("writing {}", path.display())))
}

/// Error against time (log-log) and against iterations (log error).
fn panels(runs: &[SolverRun], kind: ReferenceKind) -> Vec<Panel> {
    let y_label = format!("relative rms error against {}", kind.name());
    let series = |x: &dyn Fn(&rrv::solve::compare::CompareRecord) -> f64| -> Vec<Series> {
        runs.iter()
            .map(|run| Series {
                label: run.solver.to_owned(),
                points: run.records.iter().map(|r| (x(r), r.error_rms)).collect(),
            })
            .collect()
    };
    vec![
        Panel {
            title: "error against solver time".into(),
            x_label: "time (s)".into(),
            y_label: y_label.clone(),
            log_x: true,
            log_y: true,
            series: series(&|r| r.elapsed.as_secs_f64()),
        },
        Panel {
            title: "error against iterations".into(),
            x_label: "iterations (progressive: sweeps of N shots)".into(),
            y_label,
            log_x: false,
            log_y: true,
            series: series(&|r| r.iteration as f64),
        },
    ]
}
