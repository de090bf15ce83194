//! `rrv compute`: the main job. Loads a scene, cuts it into patches,
//! computes (or loads) the form factors into the size-prioritized patch
//! cache, solves the radiosity system to a stated tolerance, and writes the
//! lit scene. Snapshots every K iterations and `--resume` let a killed run
//! continue; `--save-matrix` / `--matrix` keep the form factors on disk
//! beside their patch table so a repeated run does not recompute them.

use super::engine::EngineArgs;
use super::form_factors::{parse_threshold, RowsWatch};
use super::progress::Progress;
use super::{
    check_output_path, parse_tolerance, print_stdout, refuse, refuse_inputs_as_outputs, written,
    Failure, OverwriteArgs,
};
use clap::{Args, ValueEnum};
use rrv::matrix::{CacheReporter, RowEncoding};
use rrv::pipeline::error_estimate::ErrorEstimate;
use rrv::pipeline::{
    human_bytes, patch_table_path, Method, Observer, Options, Origin, Phase, Prepared, Report,
    Rows, SpillOptions,
};
use rrv::scene::{Rgb, SceneError};
use rrv::solve::IterationRecord;
use std::fmt::Write as _;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The solution methods.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SolverChoice {
    /// Jacobi iteration (the 2007 program's method; parallel).
    Jacobi,
    /// Gauss-Seidel iteration.
    GaussSeidel,
    /// Successive over-relaxation (`--omega`).
    Sor,
    /// Conjugate gradients on the area-symmetrized system (rho < 1).
    Cg,
    /// Progressive refinement (Southwell shooting).
    Progressive,
    /// Dense LU: the reference, for small systems.
    Direct,
}

/// How the equation is discretized (`--method`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum MethodChoice {
    /// A form factor per pair of patches, a sparse matrix, `--solver`.
    Matrix,
    /// Links between elements and clusters, refined by an error oracle
    /// (Jacobi over the links with push-pull; `--solver` does not apply).
    Hierarchical,
}

/// Arguments of `rrv compute`.
#[derive(Debug, Args)]
pub struct ComputeArgs {
    /// The scene file: RRV XML, OBJ, glTF or PLY (by extension, or --format).
    scene: PathBuf,
    /// Where to write the lit scene (RRV XML, the computed format).
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    cut: super::CutArgs,
    /// Solution method (default gauss-seidel; `--method hierarchical`
    /// sweeps its links by Jacobi only).
    #[arg(long, value_enum)]
    solver: Option<SolverChoice>,
    /// Discretization: the form-factor matrix, or hierarchical radiosity.
    #[arg(long, value_enum, default_value_t = MethodChoice::Matrix)]
    method: MethodChoice,
    /// Hierarchical: split a link while its error bound times the light
    /// it carries exceeds this fraction of the emitted power.
    #[arg(long, default_value_t = 1e-4)]
    epsilon: f64,
    /// Hierarchical: stop refining at this many links (a coarser answer, said so).
    #[arg(long, value_name = "LINKS")]
    link_budget: Option<usize>,
    /// Hierarchical: the most MiB the hierarchy and its links may take
    /// (default: half the memory available).
    #[arg(long, value_name = "MiB")]
    memory_budget: Option<usize>,
    /// Hierarchical: no clusters above the source triangles (every pair
    /// of source triangles is linked first).
    #[arg(long)]
    no_clustering: bool,
    /// Hierarchical: split the links above a leaf while what they
    /// misallocate to it passes this fraction of its total factor
    /// (default 0.04).
    #[arg(long, value_name = "T", conflicts_with = "no_factor_check")]
    factor_tolerance: Option<f64>,
    /// Hierarchical: the power oracle alone, no factor check (fewer links,
    /// leaves' totals less exact).
    #[arg(long)]
    no_factor_check: bool,
    /// Stop when max_i |E_i + rho_i sum_j F_ij B_j - B_i| / max_i |E_i| is at most this.
    #[arg(long, default_value_t = 1e-6, value_parser = parse_tolerance, allow_negative_numbers = true)]
    tolerance: f64,
    /// Give up after this many iterations (exit status 1: not converged).
    /// Jacobi needs about 14 000 at reflectivity 0.999.
    #[arg(long, default_value_t = 100_000)]
    max_iterations: usize,
    /// Jacobi only: exactly S steps from B = E, as the 2007 program did.
    #[arg(long)]
    steps: Option<usize>,
    /// SOR relaxation factor, in (0, 2).
    #[arg(long, default_value_t = 1.2, allow_negative_numbers = true)]
    omega: f64,
    /// Progressive only: overshooting factor (1 = none).
    #[arg(long, default_value_t = 1.0)]
    overshoot: f64,
    #[command(flatten)]
    engine: EngineArgs,
    /// Memory budget of the patch cache in MiB; the largest rows are evicted first.
    #[arg(long, default_value_t = 1024)]
    cache: usize,
    /// Keep rows that do not fit the budget as f32 (bit for bit the
    /// engine's) instead of 16-bit factors; a matrix that fits is always f32.
    #[arg(long)]
    exact_rows: bool,
    /// Where rows that do not fit the budget are spilled (a file without a
    /// name, gone on every exit) [default: the temporary directory].
    #[arg(long, value_name = "DIR")]
    spill_dir: Option<PathBuf>,
    /// Most MiB of the spill file; rows past it are recomputed.
    #[arg(long, value_name = "MiB", default_value_t = 32768)]
    spill_limit: u64,
    /// No spill file: rows that do not fit the budget are recomputed.
    #[arg(long, conflicts_with_all = ["spill_dir", "spill_limit"])]
    no_spill: bool,
    /// Drop form factors below this value (the lost mass is reported;
    /// computed form factors only, not with --matrix).
    #[arg(long, value_parser = parse_threshold)]
    threshold: Option<f32>,
    /// Write an intermediate result every K iterations (OUT.snapshot-NNNNNN.xml), K >= 1.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    snapshot_every: Option<u64>,
    /// Start from the radiosity of a computed file (a snapshot or an earlier
    /// output); snapshots go on numbering from a snapshot's iteration.
    #[arg(long, value_name = "FILE")]
    resume: Option<PathBuf>,
    /// Keep the form factors on disk (Matrix Market, with F.patches.xml
    /// beside it; the format `rrv form-factors -o` writes).
    #[arg(long, value_name = "F.mtx")]
    save_matrix: Option<PathBuf>,
    /// Use form factors saved by --save-matrix or `rrv form-factors -o`
    /// instead of computing them (F.patches.xml must be beside it).
    #[arg(long, value_name = "F.mtx", conflicts_with_all = ["save_matrix", "threshold"])]
    matrix: Option<PathBuf>,
    /// After the solve, estimate the answer's error from N patches whose
    /// rows the CPU reference engine computes again (first order: the
    /// error each sampled row puts into its own patch; see
    /// docs/accuracy-engines.md). Costs N CPU rows, at the reference
    /// settings with --cpu-reference.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    estimate_error: Option<u64>,
    /// No progress bars or engine messages (the summary is still printed).
    #[arg(short, long)]
    quiet: bool,
    #[command(flatten)]
    overwrite: OverwriteArgs,
}

impl ComputeArgs {
    /// The library's options for these arguments.
    fn options(&self) -> Result<Options, Failure> {
        let solver = self.solver.unwrap_or(SolverChoice::GaussSeidel);
        if self.steps.is_some() && solver != SolverChoice::Jacobi {
            refuse!("--steps applies to --solver jacobi only");
        }
        let method = match solver {
            SolverChoice::Jacobi => Method::Jacobi { steps: self.steps },
            SolverChoice::GaussSeidel => Method::GaussSeidel,
            SolverChoice::Sor => Method::Sor { omega: self.omega },
            SolverChoice::Cg => Method::Cg,
            SolverChoice::Progressive => Method::Progressive {
                overshoot: self.overshoot,
            },
            SolverChoice::Direct => Method::Direct,
        };
        // Checked before any work.
        method.solver()?;
        let mut options = Options::default();
        self.cut.apply(&mut options);
        options.scene_format = super::scene_format();
        options.file_access = super::file_access();
        options.engine = self.engine.options();
        options.cache_bytes = self.cache.saturating_mul(1 << 20);
        options.row_encoding = if self.exact_rows {
            RowEncoding::Exact
        } else {
            RowEncoding::Compact
        };
        options.spill = (!self.no_spill).then(|| {
            SpillOptions::new(
                self.spill_dir.clone().unwrap_or_else(std::env::temp_dir),
                self.spill_limit.saturating_mul(1 << 20),
            )
        });
        options.threshold = self.threshold.unwrap_or(0.0);
        options.rows = Rows::Reciprocal;
        options.matrix = self.matrix.clone();
        options.save_matrix = self.save_matrix.clone();
        options.resume = self.resume.clone();
        options.method = method;
        options.tolerance = self.tolerance;
        options.max_iterations = self.max_iterations;
        Ok(options)
    }
}

/// The path of snapshot `iteration` of output `output`.
pub fn snapshot_path(output: &Path, iteration: usize) -> PathBuf {
    let stem = output
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    output.with_file_name(format!("{stem}.snapshot-{iteration:06}.xml"))
}

/// True when `name` is the name of a snapshot of output `output` (see
/// [`snapshot_path`]): `STEM.snapshot-`, six digits or more, `.xml`.
fn is_snapshot_name(output: &Path, name: &str) -> bool {
    let stem = output
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    name.strip_prefix(stem.as_str())
        .and_then(|rest| rest.strip_prefix(".snapshot-"))
        .and_then(|rest| rest.strip_suffix(".xml"))
        .is_some_and(|digits| digits.len() >= 6 && digits.bytes().all(|b| b.is_ascii_digit()))
}

/// What a snapshot's comment ends with before its iteration (see
/// [`SnapshotSource::write`]).
const SNAPSHOT_AFTER: &str = "; snapshot after iteration ";

/// The iteration a computed file was written after, when it is a snapshot
/// (its comment, the first thing after the XML declaration, ends with
/// "snapshot after iteration N"); `None` for an earlier output or any
/// other file. Only the start of a regular file is read.
fn snapshot_iteration(path: &Path) -> Option<usize> {
    use std::io::Read;
    /// The comment is on the second line; a cut's description is short.
    const HEAD: u64 = 16 << 10;
    // Asked before opening: opening a FIFO would wait for a writer.
    if !std::fs::metadata(path).ok()?.is_file() {
        return None;
    }
    let file = std::fs::File::open(path).ok()?;
    let mut head = Vec::new();
    file.take(HEAD).read_to_end(&mut head).ok()?;
    let head = String::from_utf8_lossy(&head);
    let rest = head.trim_start_matches('\u{feff}').trim_start();
    let rest = match rest.strip_prefix("<?xml") {
        Some(declared) => &declared[declared.find("?>")? + 2..],
        None => rest,
    };
    let comment = rest.trim_start().strip_prefix("<!--")?;
    let comment = comment[..comment.find("-->")?].trim();
    let (_, iteration) = comment.rsplit_once(SNAPSHOT_AFTER)?;
    iteration.parse().ok()
}

/// Before any snapshot, removes the temporaries of this output's snapshots
/// that an earlier, killed run left (older than this run), as a write
/// removes those of its own file: a resumed run does not write every
/// snapshot name again. Best effort; none beside a device or FIFO.
fn remove_stale_snapshot_temporaries(output: &Path) {
    let beside_a_file = rrv::atomic_file::Destination::of(output)
        .is_ok_and(|destination| destination.special.is_none());
    if beside_a_file {
        let folder = output.parent().unwrap_or(Path::new(""));
        let _ = rrv::atomic_file::remove_stale_temporaries_of(folder, |name| {
            is_snapshot_name(output, name)
        });
    }
}

/// Refuses `path` as an output when it is a device or FIFO and `what`
/// ("--snapshot-every writes snapshots") needs files beside it.
fn refuse_special_with_files_beside(path: &Path, what: &str) -> Result<(), Failure> {
    match rrv::atomic_file::Destination::of(path) {
        Ok(destination) => match destination.special {
            Some(kind) => refuse!(
                "{}: {what} beside it, and it is a {kind}; name a file instead",
                path.display()
            ),
            None => Ok(()),
        },
        Err(e) => refuse!("{}: {e}", path.display()),
    }
}

/// The progress bars, notices and snapshots of a compute run.
struct Watch<'a> {
    args: &'a ComputeArgs,
    /// What a snapshot needs of the prepared scene: its patches, camera
    /// and note (the cut).
    lit: Option<SnapshotSource>,
    rows: RowsWatch,
    solve: Option<Progress>,
    snapshots: usize,
    snapshot_error: Option<SceneError>,
    /// The iterations before this run's first: those of the snapshot it
    /// resumes from, so that its snapshots go on numbering from there.
    iterations_before: usize,
}

impl<'a> Watch<'a> {
    /// The watch of a run with `args`, its progress bars as `rows` says.
    fn new(args: &'a ComputeArgs, rows: RowsWatch) -> Watch<'a> {
        remove_stale_snapshot_temporaries(&args.output);
        Watch {
            args,
            lit: None,
            rows,
            solve: None,
            snapshots: 0,
            snapshot_error: None,
            iterations_before: args
                .resume
                .as_deref()
                .and_then(snapshot_iteration)
                .unwrap_or(0),
        }
    }
}

impl Observer for Watch<'_> {
    fn phase(&mut self, phase: Phase) {
        self.rows.phase(phase);
    }

    fn notice(&mut self, line: &str) {
        self.rows.notice(line);
    }

    fn prepared(&mut self, prepared: &Prepared) {
        self.lit = Some(SnapshotSource {
            mesh: prepared.mesh.clone(),
            camera: prepared.scene.camera,
            note: prepared.note(),
        });
        self.rows.restart();
    }

    fn cache_reporter(&mut self) -> Option<CacheReporter> {
        (!self.args.quiet).then(super::progress::cache_reporter)
    }

    fn rows(&mut self, done: usize, total: usize) {
        self.rows.rows(done, total);
    }

    fn iteration(&mut self, record: &IterationRecord, radiosity: &[Rgb]) -> ControlFlow<()> {
        let args = self.args;
        let bar = self.solve.get_or_insert_with(|| {
            Progress::new(
                "solve",
                args.steps.unwrap_or(args.max_iterations) as u64,
                args.quiet,
                "{prefix} iteration {pos} {msg} [{elapsed_precise}]",
            )
        });
        bar.update(
            record.iteration as u64,
            &format!("residual {:.3e}", record.residual),
        );
        if let (Some(k), Some(lit)) = (args.snapshot_every, &self.lit) {
            // Counted from the resumed snapshot's iteration, so that the
            // numbering goes on as in one uninterrupted run.
            let iteration = self.iterations_before + record.iteration;
            if (iteration as u64).is_multiple_of(k) {
                let path = snapshot_path(&args.output, iteration);
                if let Err(e) = lit.write(&path, iteration, radiosity) {
                    self.snapshot_error = Some(e);
                    return ControlFlow::Break(());
                }
                self.snapshots += 1;
            }
        }
        ControlFlow::Continue(())
    }
}

/// The prepared scene as a snapshot writes it.
struct SnapshotSource {
    mesh: std::sync::Arc<rrv::mesh::Mesh>,
    camera: Option<rrv::scene::Camera>,
    note: String,
}

impl SnapshotSource {
    /// Writes the patches with `radiosity` after `iteration` to `path`
    /// (atomically), the cut and the iteration in a comment (which
    /// [`snapshot_iteration`] reads back).
    fn write(&self, path: &Path, iteration: usize, radiosity: &[Rgb]) -> Result<(), SceneError> {
        let mut lit = self.mesh.to_scene(Some(radiosity));
        lit.camera = self.camera;
        let note = format!("{}{SNAPSHOT_AFTER}{iteration}", self.note);
        rrv::scene::writer::write_computed_noted(path, &lit, Some(&note))
    }
}

/// Runs `rrv compute`.
pub fn run(args: &ComputeArgs) -> Result<(), Failure> {
    let start = Instant::now();
    if args.method == MethodChoice::Hierarchical {
        return run_hierarchical(args, start);
    }
    let options = args.options()?;
    super::check_xml_output(&args.output)?;
    if let Some(path) = &args.save_matrix {
        check_output_path(path)?;
    }
    let saved_table = args.save_matrix.as_deref().map(patch_table_path);
    let loaded_table = args.matrix.as_deref().map(patch_table_path);
    let outputs: Vec<&Path> = [Some(args.output.as_path()), args.save_matrix.as_deref()]
        .into_iter()
        .chain([saved_table.as_deref()])
        .flatten()
        .collect();
    let inputs: Vec<&Path> = [
        Some(args.scene.as_path()),
        args.resume.as_deref(),
        args.matrix.as_deref(),
        loaded_table.as_deref(),
    ]
    .into_iter()
    .flatten()
    .collect();
    refuse_inputs_as_outputs(&outputs, &inputs, args.overwrite)?;
    // Snapshots go beside the output, the patch table beside a saved
    // matrix: a device or FIFO has no beside.
    if args.snapshot_every.is_some() {
        refuse_special_with_files_beside(&args.output, "--snapshot-every writes snapshots")?;
    }
    if let Some(path) = &args.save_matrix {
        refuse_special_with_files_beside(path, "--save-matrix writes the patch table")?;
    }
    let mut watch = Watch::new(args, RowsWatch::bar_only(args.quiet));
    let computed = rrv::pipeline::compute(&args.scene, &options, &mut watch);
    if let Some(bar) = &mut watch.solve {
        bar.finish();
    }
    if let Some(e) = watch.snapshot_error.take() {
        return Err(e.into());
    }
    let mut report = computed?;
    // The output was checked before any work: failing now is the
    // environment's doing (a full disk, /dev/full).
    let writing = Instant::now();
    watch.phase(Phase::Writing);
    report.write(&args.output)?;
    let writing = writing.elapsed();
    let estimating = Instant::now();
    let estimate = args.estimate_error.map(|count| {
        watch.phase(Phase::EstimatingError);
        if !args.quiet {
            super::progress::line(&format!(
                "estimating the error from {count} CPU reference rows"
            ));
        }
        // Kept as its message: the answer is written either way.
        let params = if args.engine.cpu_reference {
            rrv::formfactor::cpu::CpuParams::reference()
        } else {
            rrv::formfactor::cpu::CpuParams::default()
        };
        // A line at least every 5 s without a terminal, as in every phase.
        let started = Instant::now();
        let quiet = args.quiet;
        let progress = |done: usize, total: usize| {
            if quiet || !super::progress::line_due() {
                return;
            }
            let elapsed = started.elapsed().as_secs_f64();
            let left = elapsed / done.max(1) as f64 * total.saturating_sub(done) as f64;
            super::progress::line(&format!(
                "error estimate: {done}/{total} reference rows and columns, {elapsed:.0} s, \
                 about {left:.0} s left"
            ));
        };
        rrv::pipeline::error_estimate::estimate_error_observed(
            &mut report,
            count as usize,
            params,
            &progress,
        )
        .map_err(|e| rrv::error::chain(&e))
    });
    watch.phase(Phase::Done);
    let phases = Phases {
        writing,
        estimating: estimating.elapsed(),
        start,
    };
    print_stdout(&summary(
        args,
        &report,
        estimate.as_ref(),
        watch.snapshots,
        &phases,
    ))?;
    let info = &report.solution.info;
    if !info.converged && args.steps.is_none() {
        return Err(NotConverged(format!(
            "the {} solver did not reach tolerance {:.1e} in {} iterations (residual {:.3e}); \
             the unconverged result was written",
            info.method, args.tolerance, info.iterations, info.residual
        ))
        .into());
    }
    Ok(())
}

/// A solve that stopped before its tolerance: the result is written, and
/// the exit status is 1 (the run did not do what was asked, though no
/// input was wrong).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(super) struct NotConverged(pub(super) String);

/// The phases of a run the pipeline's report does not time.
struct Phases {
    /// Writing the lit scene.
    writing: std::time::Duration,
    /// The error estimate (zero without `--estimate-error`).
    estimating: std::time::Duration,
    /// When the run started.
    start: Instant,
}

/// The summary `rrv compute` prints.
fn summary(
    args: &ComputeArgs,
    report: &Report,
    estimate: Option<&Result<ErrorEstimate, String>>,
    snapshots: usize,
    phases: &Phases,
) -> String {
    let mesh = &report.prepared.mesh;
    let ff = &report.form_factors;
    let info = &report.solution.info;
    let mut out = String::new();
    let _ = writeln!(out, "scene        {}", args.scene.display());
    let _ = writeln!(
        out,
        "patches      {} ({} entities); {}",
        mesh.patch_count(),
        mesh.entity_names().len(),
        report.prepared.cut.describe()
    );
    if mesh.hidden_and_partial_counts() != (0, 0) {
        let _ = writeln!(out, "hidden       {}", super::hidden_summary(mesh));
    }
    match &ff.origin {
        Origin::Loaded(path) => {
            let _ = writeln!(
                out,
                "form factors loaded from {} (patch table {} matches; engine not called)",
                path.display(),
                patch_table_path(path).display()
            );
        }
        Origin::Computed {
            engine,
            stats,
            assembled,
        } => {
            let seconds = ff.elapsed.as_secs_f64();
            let _ = writeln!(out, "engine       {engine}");
            if let Some(near) = ff.near_field.as_ref().map(|n| n.info()) {
                let _ = writeln!(
                    out,
                    "near field   {} pairs corrected in {} rows ({} shadow-clipped; {} left to the hemicube, too much between; {} dropped by the budget of {} a row), {:.1} s on its worker threads",
                    near.pairs,
                    near.rows,
                    near.clipped,
                    near.crowded,
                    near.dropped,
                    ff.near_field.as_ref().map_or(0, |n| n.budget()),
                    near.seconds
                );
                if near.refused > 0 {
                    let _ = writeln!(
                        out,
                        "             {} rows kept as the hemicube computed them: their correction summed past 1 or was not finite",
                        near.refused
                    );
                }
            }
            let computed = stats.distinct_rows;
            let _ = writeln!(
                out,
                "rows         {} computed, {} skipped (no reflectivity: B = E; or hidden), {:.3} s, {} per second",
                computed,
                stats.skipped_rows,
                seconds,
                super::progress::rate(computed as f64 / seconds.max(1e-9))
            );
            let _ = writeln!(
                out,
                "non-zeros    {} ({})",
                stats.distinct_nnz,
                human_bytes(stats.distinct_nnz as f64 * 8.0)
            );
            if *assembled {
                let _ = writeln!(
                    out,
                    "cache        every row fits the {} MiB budget: one CSR matrix, engine not called again",
                    args.cache
                );
            } else if let Some(s) = ff.cache_stats() {
                let _ = writeln!(
                    out,
                    "cache        {} MiB budget, {} rows: {} hits, {} misses, {} rows recomputed, peak {} in memory",
                    args.cache,
                    if args.exact_rows { "exact f32" } else { "16-bit" },
                    s.hits,
                    s.misses,
                    s.recomputed_rows,
                    human_bytes(s.peak_resident_bytes as f64)
                );
                if !args.no_spill {
                    let _ = writeln!(
                        out,
                        "disk tier    {} rows, {} in the spill file (limit {} MiB), {} rows read back, {} damaged blocks recomputed{}",
                        s.spilled_rows,
                        human_bytes(s.disk_bytes as f64),
                        args.spill_limit,
                        s.disk_reads,
                        s.disk_faults,
                        ff.spill_failure()
                            .map(|why| format!("; {why}, later rows recomputed"))
                            .unwrap_or_default()
                    );
                }
            }
            if let Some(threshold) = args.threshold.filter(|&t| t > 0.0) {
                let _ = writeln!(
                    out,
                    "threshold    {threshold}: dropped {:.3e} of the power leaving computed rows (largest row {:.3e}){}",
                    stats.lost_mass.area_weighted,
                    stats.lost_mass.max_row,
                    if report.prepared.closed {
                        "; the closed scene's rows are then balanced to sum 1, which puts that \
                         power back on the factors kept"
                    } else {
                        "; it is lost to the solve"
                    }
                );
            }
        }
    }
    if let Some(path) = &ff.saved {
        let _ = writeln!(
            out,
            "matrix       saved to {} with its patch table {} (rows as computed; read back by --matrix)",
            written(path),
            patch_table_path(path).display()
        );
    }
    match &ff.reciprocity {
        Some(r) if report.prepared.closed => {
            let _ = writeln!(
                out,
                "reciprocity  closed scene: A_i F_ij averaged with A_j F_ji and rows balanced to sum 1 \
                 ({} rows, {} Newton steps{}): error {:.3}% -> {:.1e}, {:.2}% of the exchanged power moved \
                 (factors changed {:.1}% rms, {:.0}% at most)",
                r.closed_rows,
                r.newton_steps,
                if r.converged { "" } else { ", NOT converged" },
                100.0 * r.reciprocity_error_before,
                r.reciprocity_error_after,
                100.0 * r.moved_mass,
                100.0 * r.rms_relative_change,
                100.0 * r.max_relative_change
            );
        }
        Some(r) => {
            let _ = writeln!(
                out,
                "reciprocity  open scene: A_i F_ij averaged with A_j F_ji (every solver solves this \
                 system): error {:.3}% -> {:.1e}, {:.2}% of the exchanged power moved",
                100.0 * r.reciprocity_error_before,
                r.reciprocity_error_after,
                100.0 * r.moved_mass
            );
        }
        None => match &ff.out_of_core {
            Some(o) => {
                let _ = writeln!(
                    out,
                    "reciprocity  rows past the cache budget: A_i F_ij averaged with A_j F_ji out of \
                     core ({} passes over the rows as computed, {} buckets of columns read back, \
                     {} column entries at most, {} of scratch){}; the same system as in memory{}",
                    o.averaging.passes,
                    o.averaging.buckets_read,
                    o.averaging.peak_column_entries,
                    human_bytes(o.averaging.scratch_bytes as f64),
                    if o.assembled {
                        ", then fitting the budget and balanced in memory"
                    } else {
                        ""
                    },
                    if report.prepared.closed && !o.assembled {
                        " but for the closing of rows, by a row scale rather than a symmetric \
                         balance"
                    } else {
                        ""
                    }
                );
            }
            None => {
                let _ = writeln!(
                    out,
                    "reciprocity  rows as computed, NOT averaged with A_j F_ji (they do not fit the \
                     cache budget, and without the disk tier they cannot be read back to be \
                     averaged): the answer differs from an in-memory run by about the \
                     reciprocity error"
                );
            }
        },
    }
    let _ = writeln!(
        out,
        "solve        {}: {} iterations, {}; residual {:.3e} by the stopping rule \
         (max_i |E_i + rho_i sum_j F_ij B_j - B_i| / max_i |E_i|, at the last iteration), \
         {:.3e} measured again on the radiosity written",
        info.method,
        info.iterations,
        if info.converged {
            "converged"
        } else {
            "NOT converged"
        },
        info.residual,
        info.final_residual,
    );
    let skipped: Vec<&str> = ["red", "green", "blue"]
        .iter()
        .zip(info.skipped_channels)
        .filter(|(_, s)| *s)
        .map(|(n, _)| *n)
        .collect();
    if !skipped.is_empty() {
        let _ = writeln!(
            out,
            "channels     {} not solved: nothing emits there",
            skipped.join(", ")
        );
    }
    if info.final_residual > 10.0 * args.tolerance && info.converged {
        let _ = writeln!(
            out,
            "note         {} solves the reciprocity-averaged system (A_i F_ij and A_j F_ji averaged); \
             on the rows as given its residual is {:.3e}",
            info.method, info.final_residual
        );
    }
    if let Some(note) = &info.note {
        let _ = writeln!(out, "note         {note}");
    }
    let balance = &report.balance;
    let c = energy_line(&mut out, balance);
    let missed = balance.relative_error(c);
    if balance.unaccounted == 0 && missed > BALANCE_NOTE_ABOVE && !info.converged {
        // Unconverged, the balance cannot close whatever the rows are; the
        // reason (reflectivity 1 in a closed scene, too few iterations) is
        // the solve's, not the rows'.
        let _ = writeln!(
            out,
            "note         the balance misses by {:.0}% because the solve stopped before it \
             converged{}",
            100.0 * missed,
            if info.note.is_some() {
                " (see the note above)"
            } else {
                ""
            }
        );
    } else if balance.unaccounted == 0 && missed > BALANCE_NOTE_ABOVE {
        let _ = writeln!(
            out,
            "note         the balance misses by {:.0}%: the rows are that far from reciprocal \
             (A_i F_ij against A_j F_ji), as hemicubes at patch centroids are where patches are \
             large or surfaces closer together than a patch is wide{}; a smaller --divide \
             brings it down",
            100.0 * missed,
            if ff.reciprocity.is_none() {
                ", and these rows could not be averaged (raise --cache to hold the matrix)"
            } else {
                ""
            }
        );
    }
    match estimate {
        Some(Ok(estimate)) => {
            let _ = writeln!(out, "error est.   {}", estimate.describe());
        }
        // The answer is written and right; only its estimate is missing.
        Some(Err(e)) => {
            let _ = writeln!(out, "error est.   failed: {e}");
        }
        None => {}
    }
    let t = &report.timings;
    let rows = t.form_factors.saturating_sub(ff.averaging);
    let mut line = format!(
        "time         {:.3} s loading and cutting, {:.3} s {}, {:.3} s averaging, {:.3} s solve, \
         {:.3} s writing",
        t.prepare.as_secs_f64(),
        rows.as_secs_f64(),
        if matches!(ff.origin, Origin::Loaded(_)) {
            "loading the matrix"
        } else {
            "rows"
        },
        ff.averaging.as_secs_f64(),
        t.solve.as_secs_f64(),
        phases.writing.as_secs_f64(),
    );
    if estimate.is_some() {
        let _ = write!(
            line,
            ", {:.3} s error estimate",
            phases.estimating.as_secs_f64()
        );
    }
    let _ = writeln!(
        out,
        "{line}, {:.3} s in all",
        phases.start.elapsed().as_secs_f64()
    );
    written_lines(&mut out, args, snapshots);
    out
}

/// A relative energy-balance error above which the summary explains it.
const BALANCE_NOTE_ABOVE: f64 = 0.05;

/// `rrv compute --method hierarchical`: the same preparation, output,
/// progress and snapshots as the matrix method, the hierarchical solver
/// instead of form factors and `--solver`.
fn run_hierarchical(args: &ComputeArgs, start: Instant) -> Result<(), Failure> {
    if args.matrix.is_some()
        || args.save_matrix.is_some()
        || args.threshold.is_some()
        || args.estimate_error.is_some()
    {
        refuse!(
            "--matrix, --save-matrix, --threshold and --estimate-error apply to --method matrix \
             only"
        );
    }
    if let Some(solver) = args.solver.filter(|&s| s != SolverChoice::Jacobi) {
        refuse!(
            "--method hierarchical sweeps its links by Jacobi with push-pull; --solver {} \
             applies to --method matrix (give --solver jacobi, or none)",
            solver
                .to_possible_value()
                .map_or_else(|| format!("{solver:?}"), |v| v.get_name().to_owned())
        );
    }
    let options = args.options()?;
    let mut params = rrv::hierarchical::HierarchicalParams::default();
    params.refine_epsilon = args.epsilon;
    params.link_budget = args.link_budget;
    params.memory_budget_bytes = args.memory_budget.map(|m| m.saturating_mul(1 << 20));
    params.clustering = !args.no_clustering;
    if args.no_factor_check {
        params.factor_tolerance = None;
    } else if let Some(t) = args.factor_tolerance {
        params.factor_tolerance = Some(t);
    }
    params
        .validate()
        .map_err(rrv::pipeline::PipelineError::Hierarchical)?;
    super::check_xml_output(&args.output)?;
    let inputs: Vec<&Path> = [Some(args.scene.as_path()), args.resume.as_deref()]
        .into_iter()
        .flatten()
        .collect();
    refuse_inputs_as_outputs(&[args.output.as_path()], &inputs, args.overwrite)?;
    if args.snapshot_every.is_some() {
        refuse_special_with_files_beside(&args.output, "--snapshot-every writes snapshots")?;
    }
    let mut watch = Watch::new(args, RowsWatch::new(args.quiet));
    let computed = rrv::pipeline::compute_hierarchical(&args.scene, &options, &params, &mut watch);
    if let Some(bar) = &mut watch.solve {
        bar.finish();
    }
    if let Some(e) = watch.snapshot_error.take() {
        return Err(e.into());
    }
    let report = computed?;
    report.write(&args.output)?;
    print_stdout(&hierarchical_summary(args, &report, watch.snapshots, start))?;
    let info = &report.solution.info;
    if !info.converged {
        return Err(NotConverged(format!(
            "the hierarchical solve did not reach tolerance {:.1e} in {} sweeps (residual {:.3e}); \
             the unconverged result was written",
            args.tolerance, info.iterations, info.residual
        ))
        .into());
    }
    Ok(())
}

/// The summary `rrv compute --method hierarchical` prints.
fn hierarchical_summary(
    args: &ComputeArgs,
    report: &rrv::pipeline::HierarchicalReport,
    snapshots: usize,
    start: Instant,
) -> String {
    let mesh = &report.prepared.mesh;
    let info = &report.solution.info;
    let mut out = String::new();
    let _ = writeln!(out, "scene        {}", args.scene.display());
    let _ = writeln!(
        out,
        "patches      {} ({} entities, {} source triangles); {}",
        mesh.patch_count(),
        mesh.entity_names().len(),
        mesh.sources().len(),
        report.prepared.cut.describe()
    );
    let _ = writeln!(
        out,
        "method       hierarchical: {} elements, {} clusters, epsilon {:.1e}",
        info.elements, info.clusters, args.epsilon
    );
    let _ = writeln!(
        out,
        "links        {} ({} nodes linked), {} refinements in {} rounds{}, {} links estimated, {:.3} s",
        info.links,
        info.linked_nodes,
        info.refinements,
        info.rounds,
        if info.settled { "" } else { " (refinement NOT settled)" },
        info.evaluations,
        info.refine_time.as_secs_f64()
    );
    let _ = writeln!(
        out,
        "memory       {}",
        human_bytes(info.memory_bytes as f64)
    );
    if let Some(hit) = &info.budget_hit {
        let _ = writeln!(out, "budget       {hit}");
    }
    if report.prepared.closed {
        let _ = writeln!(
            out,
            "closure      closed scene: {} of the leaves' factor totals closed to 1 (largest |1 - total| {:.2e})",
            info.closed_leaves, info.closure_error
        );
    }
    let _ = writeln!(
        out,
        "solve        jacobi over links with push-pull: {} sweeps, {}; residual {:.3e} (max |B_new - B_old| / max E)",
        info.iterations,
        if info.converged { "converged" } else { "NOT converged" },
        info.residual
    );
    energy_line(&mut out, &report.balance);
    let _ = writeln!(
        out,
        "time         {:.3} s refine, {:.3} s solve, {:.3} s in all",
        info.refine_time.as_secs_f64(),
        info.solve_time.as_secs_f64(),
        start.elapsed().as_secs_f64()
    );
    written_lines(&mut out, args, snapshots);
    out
}

/// The summary's energy line for the brightest channel (both methods):
/// what was measured and the difference, or why it cannot be checked.
/// Returns the channel.
fn energy_line(out: &mut String, balance: &rrv::pipeline::EnergyBalance) -> usize {
    let c = balance.brightest_channel();
    let accounted = balance.absorbed[c] + balance.escaped[c];
    let _ = writeln!(
        out,
        "energy       {} channel: emitted {:.6e}, absorbed {:.6e} + escaped {:.6e} = {:.6e}; {}",
        ["red", "green", "blue"][c],
        balance.emitted[c],
        balance.absorbed[c],
        balance.escaped[c],
        accounted,
        if balance.unaccounted > 0 {
            format!(
                "not checked: {} lit patches have no row, so where their light goes is unknown",
                balance.unaccounted
            )
        } else {
            format!(
                "difference {:.3e} ({:.2}% of emitted)",
                balance.difference(c),
                100.0 * balance.relative_error(c)
            )
        }
    );
    c
}

/// The summary's last lines (both methods): snapshots and the output.
fn written_lines(out: &mut String, args: &ComputeArgs, snapshots: usize) {
    if snapshots > 0 {
        // A resumed snapshot's iterations come first in the numbering.
        let numbering = match args.resume.as_deref().and_then(snapshot_iteration) {
            Some(before) => format!(" (numbered on from the resumed iteration {before})"),
            None => String::new(),
        };
        let _ = writeln!(
            out,
            "snapshots    {snapshots} written beside {}{numbering}",
            args.output.display()
        );
    }
    let _ = writeln!(out, "written      {}", written(&args.output));
}

#[cfg(test)]
mod tests {
    use super::{is_snapshot_name, snapshot_iteration, snapshot_path};
    use std::path::Path;

    #[test]
    fn a_snapshot_says_its_iteration_and_other_files_none() {
        let dir = tempfile::tempdir().unwrap();
        let file = |name: &str, text: &str| {
            let path = dir.path().join(name);
            std::fs::write(&path, text).unwrap();
            path
        };
        let snapshot = file(
            "a.xml",
            "<?xml version=\"1.0\" encoding=\"utf-8\"?>\n<!-- rrv compute: divide 0.5 \
             (given); snapshot after iteration 40 -->\n<scene/>",
        );
        assert_eq!(snapshot_iteration(&snapshot), Some(40));
        let bom = file(
            "b.xml",
            "\u{feff}<!-- rrv compute: x; snapshot after iteration 7 --><scene/>",
        );
        assert_eq!(snapshot_iteration(&bom), Some(7));
        for (name, text) in [
            (
                "output.xml",
                "<?xml version=\"1.0\"?>\n<!-- rrv compute: divide 0.5 -->\n<scene/>",
            ),
            (
                "plain.xml",
                "<scene><!-- snapshot after iteration 3 --></scene>",
            ),
            (
                "late.xml",
                "<scene/>\n<!-- x; snapshot after iteration 3 -->",
            ),
            ("junk.xml", "<!-- x; snapshot after iteration 3a -->"),
        ] {
            assert_eq!(snapshot_iteration(&file(name, text)), None, "{name}");
        }
        assert_eq!(snapshot_iteration(&dir.path().join("missing.xml")), None);
        assert_eq!(snapshot_iteration(dir.path()), None);
    }

    #[test]
    fn snapshot_names_are_recognized_by_their_output() {
        let out = Path::new("runs/lit.xml");
        let name = snapshot_path(out, 31);
        let name = name.file_name().unwrap().to_str().unwrap();
        assert_eq!(name, "lit.snapshot-000031.xml");
        assert!(is_snapshot_name(out, name));
        assert!(is_snapshot_name(out, "lit.snapshot-1234567.xml"));
        for other in [
            "lit.xml",
            "lit.snapshot-31.xml",
            "other.snapshot-000031.xml",
            "lit.snapshot-00003x.xml",
            "lit.snapshot-000031.xml.tmp",
        ] {
            assert!(!is_snapshot_name(out, other), "{other}");
        }
    }
}
