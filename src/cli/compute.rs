//! `rrv compute`: the main job. Loads a scene, cuts it into patches,
//! computes (or loads) the form factors into the size-prioritized patch
//! cache, solves the radiosity system to a stated tolerance, and writes the
//! lit scene. Snapshots every K iterations and `--resume` let a killed run
//! continue; `--save-matrix` / `--matrix` keep the form factors on disk
//! beside their patch table so a repeated run does not recompute them.

use super::engine::{make_engine, EngineArgs};
use super::form_factors::parse_threshold;
use super::info::human_bytes;
use super::progress::Progress;
use super::{
    bad_input, check_output_path, divide_scene, failure, load, parse_divide, parse_tolerance,
    print_stdout, refuse_inputs_as_outputs, written, Failure, OverwriteArgs,
};
use anyhow::anyhow;
use clap::{Args, ValueEnum};
use rrv::matrix::reciprocity::{make_reciprocal, ReciprocityOptions, ReciprocityReport};
use rrv::matrix::{
    load_matrix_market, needed_rows, save_matrix_market, CacheConfig, CacheStats, CompactCsr,
    IntoCsrError, MatrixError, PatchCache, RowSource,
};
use rrv::mesh::{enclosure_report, Mesh};
use rrv::scene::{load_scene, write_computed, Rgb};
use rrv::solve::{
    ConjugateGradient, Direct, GaussSeidel, Jacobi, Progressive, RadiositySystem, SolveParams,
    Solver, Sor,
};
use std::fmt::Write as _;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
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

/// Arguments of `rrv compute`.
#[derive(Debug, Args)]
pub struct ComputeArgs {
    /// The scene file (RRV XML).
    scene: PathBuf,
    /// Where to write the lit scene (RRV XML, the computed format).
    #[arg(short, long)]
    output: PathBuf,
    /// Largest patch area; without it every triangle is one patch.
    #[arg(long, value_parser = parse_divide)]
    divide: Option<f64>,
    /// Solution method.
    #[arg(long, value_enum, default_value_t = SolverChoice::GaussSeidel)]
    solver: SolverChoice,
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
    /// Drop form factors below this value (the lost mass is reported).
    #[arg(long, default_value_t = 0.0, value_parser = parse_threshold)]
    threshold: f32,
    /// Write an intermediate result every K iterations (OUT.snapshot-NNNNNN.xml), K >= 1.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    snapshot_every: Option<u64>,
    /// Start from the radiosity of a computed file (a snapshot or an earlier output).
    #[arg(long, value_name = "FILE")]
    resume: Option<PathBuf>,
    /// Keep the form factors on disk (Matrix Market, with F.patches.xml beside it).
    #[arg(long, value_name = "F.mtx")]
    save_matrix: Option<PathBuf>,
    /// Use form factors saved by --save-matrix instead of computing them.
    #[arg(long, value_name = "F.mtx", conflicts_with = "save_matrix")]
    matrix: Option<PathBuf>,
    /// No progress bars or engine messages (the summary is still printed).
    #[arg(short, long)]
    quiet: bool,
    #[command(flatten)]
    overwrite: OverwriteArgs,
}

impl ComputeArgs {
    fn solver(&self) -> Result<Box<dyn Solver>, Failure> {
        if self.steps.is_some() && self.solver != SolverChoice::Jacobi {
            return Err(bad_input(anyhow!(
                "--steps applies to --solver jacobi only"
            )));
        }
        if !(self.omega > 0.0 && self.omega < 2.0) {
            return Err(bad_input(anyhow!(
                "--omega must be in (0, 2), got {}",
                self.omega
            )));
        }
        if !(self.overshoot >= 1.0 && self.overshoot < 2.0) {
            return Err(bad_input(anyhow!(
                "--overshoot must be in [1, 2), got {}",
                self.overshoot
            )));
        }
        Ok(match self.solver {
            SolverChoice::Jacobi => Box::new(Jacobi { steps: self.steps }),
            SolverChoice::GaussSeidel => Box::new(GaussSeidel),
            SolverChoice::Sor => Box::new(Sor { omega: self.omega }),
            SolverChoice::Cg => Box::new(ConjugateGradient),
            SolverChoice::Progressive => Box::new(Progressive {
                overshoot: self.overshoot,
            }),
            SolverChoice::Direct => Box::new(Direct::default()),
        })
    }
}

/// The path of the patch table saved beside a matrix file.
pub fn patch_table_path(matrix: &Path) -> PathBuf {
    matrix.with_extension("patches.xml")
}

/// The path of snapshot `iteration` of output `output`.
pub fn snapshot_path(output: &Path, iteration: usize) -> PathBuf {
    let stem = output
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    output.with_file_name(format!("{stem}.snapshot-{iteration:06}.xml"))
}

/// Checks that the patches of a computed file are the patches of `mesh`
/// (same count, same corners) and returns their radiosity.
fn patches_of_file(path: &Path, mesh: &Mesh, what: &str) -> Result<Vec<Rgb>, Failure> {
    let scene = load_scene(path).map_err(bad_input)?;
    let triangles: Vec<_> = scene.triangles().collect();
    if triangles.len() != mesh.patch_count() {
        return Err(bad_input(anyhow!(
            "{}: {what} has {} patches but the scene cut at this divide has {}",
            path.display(),
            triangles.len(),
            mesh.patch_count()
        )));
    }
    let (lo, hi) = mesh.bounding_box();
    let tolerance = 1e-6 * (hi - lo).max_element().max(f64::MIN_POSITIVE);
    for (i, (t, p)) in triangles.iter().zip(&mesh.patches).enumerate() {
        let off = t
            .vertices
            .iter()
            .zip(&p.vertices)
            .map(|(a, b)| (*a - *b).length())
            .fold(0.0, f64::max);
        if off > tolerance {
            return Err(bad_input(anyhow!(
                "{}: patch {i} of the {what} does not match the scene's patch {i} \
                 (corners differ by {off:.3e}); was it made from another scene or divide?",
                path.display()
            )));
        }
    }
    Ok(triangles.iter().map(|t| t.material.radiosity).collect())
}

/// Refuses `path` as an output when it is a device or FIFO and `what`
/// ("--snapshot-every writes snapshots") needs files beside it.
fn refuse_special_with_files_beside(path: &Path, what: &str) -> Result<(), Failure> {
    let destination = rrv::atomic_file::Destination::of(path).map_err(failure)?;
    match destination.special {
        Some(kind) => Err(bad_input(anyhow!(
            "{}: {what} beside it, and it is a {kind}; name a file instead",
            path.display()
        ))),
        None => Ok(()),
    }
}

/// Where the matrix came from, for the summary.
enum MatrixOrigin {
    Computed {
        engine: String,
        stats: CacheStats,
        seconds: f64,
        assembled: bool,
    },
    Loaded(PathBuf),
}

/// Runs `rrv compute`.
pub fn run(args: &ComputeArgs) -> Result<(), Failure> {
    let start = Instant::now();
    let solver = args.solver()?;
    check_output_path(&args.output)?;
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
    let scene = load(&args.scene)?;
    let closed = enclosure_report(&scene).is_closed();
    let mesh = Arc::new(divide_scene(
        &args.scene,
        &scene,
        args.divide.unwrap_or(f64::INFINITY),
    )?);
    let mut system = RadiositySystem::from_mesh(&mesh);
    // Bad values are refused before any form factor is computed.
    system.validate().map_err(bad_input)?;
    if let Some(resume) = &args.resume {
        system.initial = patches_of_file(resume, &mesh, "resumed file")?;
        system
            .validate()
            .map_err(|e| bad_input(anyhow::Error::new(e).context(resume.display().to_string())))?;
    }
    let needed = needed_rows(&system.emission, &system.reflectivity, solver.row_use());
    let close_tolerance = closed.then_some(1e-2);

    // Form factors: loaded, or computed into the cache.
    let phase = Instant::now();
    let mut csr_storage: Option<CompactCsr> = None;
    let mut cache_storage: Option<Box<PatchCache>> = None;
    let mut reciprocity: Option<ReciprocityReport> = None;
    let origin = if let Some(path) = &args.matrix {
        // The matrix itself is named when it is missing, not the table beside it.
        if let Err(source) = std::fs::metadata(path) {
            return Err(bad_input(MatrixError::Io {
                path: path.clone(),
                source,
            }));
        }
        patches_of_file(&patch_table_path(path), &mesh, "patch table of the matrix")?;
        let mut csr = load_matrix_market(path, mesh.patch_count()).map_err(bad_input)?;
        if let Some(t) = close_tolerance {
            // Closed scene: reciprocal and closed, for every solver alike.
            let out = make_reciprocal(&csr, &system.area, &ReciprocityOptions::closed(t))
                .map_err(failure)?;
            csr = out.matrix;
            reciprocity = Some(out.report);
        }
        csr_storage = Some(csr);
        MatrixOrigin::Loaded(path.clone())
    } else {
        let engine = make_engine(mesh.clone(), &args.engine, args.quiet)?;
        let engine_name = engine.describe();
        let config = CacheConfig {
            budget_bytes: args.cache.saturating_mul(1 << 20),
            threshold: args.threshold,
            close_rows: close_tolerance,
            ..CacheConfig::default()
        };
        let mut cache = PatchCache::new(engine, needed.clone(), config).map_err(bad_input)?;
        let total = needed.iter().filter(|&&x| x).count() as u64;
        let mut bar = Progress::new(
            "form factors",
            total,
            args.quiet,
            "{prefix} [{bar:30}] {pos}/{len} rows {msg} ({eta} left)",
        );
        let fits = cache
            .fill_with_progress(&mut |done, _| {
                let rate = done as f64 / phase.elapsed().as_secs_f64().max(1e-9);
                bar.update(done as u64, &format!("{rate:.0} hemicubes/s"));
            })
            .map_err(failure)?;
        bar.finish();
        let seconds = phase.elapsed().as_secs_f64();
        if fits {
            match cache.into_csr() {
                Ok((mut csr, stats)) => {
                    if let Some(t) = close_tolerance {
                        // Closed scene: reciprocal and closed, for every solver alike.
                        let out =
                            make_reciprocal(&csr, &system.area, &ReciprocityOptions::closed(t))
                                .map_err(failure)?;
                        csr = out.matrix;
                        reciprocity = Some(out.report);
                    }
                    csr_storage = Some(csr);
                    MatrixOrigin::Computed {
                        engine: engine_name,
                        stats,
                        seconds,
                        assembled: true,
                    }
                }
                Err(IntoCsrError::Matrix(e)) => return Err(failure(e)),
                Err(IntoCsrError::DoesNotFit(_)) => unreachable!("fill said every row fits"),
            }
        } else {
            let stats = cache.stats();
            cache_storage = Some(Box::new(cache));
            MatrixOrigin::Computed {
                engine: engine_name,
                stats,
                seconds,
                assembled: false,
            }
        }
    };
    let form_factor_seconds = phase.elapsed().as_secs_f64();
    if let Some(path) = &args.save_matrix {
        let csr = csr_storage.as_ref().ok_or_else(|| {
            failure(anyhow!(
                "--save-matrix needs the whole matrix in memory, but it does not fit the \
                 {} MiB cache budget (raise --cache)",
                args.cache
            ))
        })?;
        save_matrix_market(path, csr).map_err(failure)?;
        write_computed(&patch_table_path(path), &mesh.to_scene(None)).map_err(failure)?;
    }
    let rows: &mut dyn RowSource = match (&mut csr_storage, &mut cache_storage) {
        (Some(csr), _) => csr,
        (None, Some(cache)) => cache.as_mut(),
        (None, None) => unreachable!("a matrix or a cache exists"),
    };

    // The solve.
    let params = SolveParams {
        tolerance: args.tolerance,
        max_iterations: args.max_iterations,
        reference: None,
    };
    let mut bar = Progress::new(
        "solve",
        args.steps.unwrap_or(args.max_iterations) as u64,
        args.quiet,
        "{prefix} iteration {pos} {msg} [{elapsed_precise}]",
    );
    let mut snapshot_error: Option<Failure> = None;
    let mut snapshots = 0usize;
    let solution = solver
        .solve(&system, rows, &params, &mut |record, radiosity| {
            bar.update(
                record.iteration as u64,
                &format!("residual {:.3e}", record.residual),
            );
            if let Some(k) = args.snapshot_every {
                if (record.iteration as u64).is_multiple_of(k) {
                    let path = snapshot_path(&args.output, record.iteration);
                    if let Err(e) = write_computed(&path, &mesh.to_scene(Some(radiosity))) {
                        snapshot_error = Some(failure(e));
                        return ControlFlow::Break(());
                    }
                    snapshots += 1;
                }
            }
            ControlFlow::Continue(())
        })
        .map_err(bad_input)?;
    bar.finish();
    if let Some(e) = snapshot_error {
        return Err(e);
    }
    let info = &solution.info;
    let balance = energy_balance(&system, rows, &solution.radiosity, &needed);
    let mut lit = mesh.to_scene(Some(&solution.radiosity));
    lit.camera = scene.camera;
    // The output was checked before any work: failing now is the
    // environment's doing (a full disk, /dev/full), exit 1.
    write_computed(&args.output, &lit).map_err(failure)?;

    // The summary.
    let mut out = String::new();
    let _ = writeln!(out, "scene        {}", args.scene.display());
    let _ = writeln!(
        out,
        "patches      {} ({} entities)",
        mesh.patch_count(),
        mesh.entity_names.len()
    );
    match &origin {
        MatrixOrigin::Loaded(path) => {
            let _ = writeln!(
                out,
                "form factors loaded from {} (engine not called)",
                path.display()
            );
        }
        MatrixOrigin::Computed {
            engine,
            stats,
            seconds,
            assembled,
        } => {
            let _ = writeln!(out, "engine       {engine}");
            let computed = stats.distinct_rows;
            let _ = writeln!(
                out,
                "rows         {} computed, {} skipped (no reflectivity: B = E; or hidden), {:.3} s, {:.0} per second",
                computed,
                stats.skipped_rows,
                seconds,
                computed as f64 / seconds.max(1e-9)
            );
            if mesh.hidden_and_partial_counts() != (0, 0) {
                let _ = writeln!(out, "hidden       {}", super::hidden_summary(&mesh));
            }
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
            } else if let Some(cache) = &cache_storage {
                let s = cache.stats();
                let _ = writeln!(
                    out,
                    "cache        {} MiB budget: {} hits, {} misses, {} rows recomputed, peak {}",
                    args.cache,
                    s.hits,
                    s.misses,
                    s.recomputed_rows,
                    human_bytes(s.peak_resident_bytes as f64)
                );
            }
            if args.threshold > 0.0 {
                let _ = writeln!(
                    out,
                    "threshold    {}: lost mass {:.3e} of the power leaving computed rows (largest row {:.3e})",
                    args.threshold, stats.lost_mass.area_weighted, stats.lost_mass.max_row
                );
            }
        }
    }
    if let Some(r) = &reciprocity {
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
    let solve_seconds = info.elapsed.as_secs_f64();
    let _ = writeln!(
        out,
        "solve        {} : {} iterations, residual {:.3e} (final {:.3e}), {}",
        info.method,
        info.iterations,
        info.residual,
        info.final_residual,
        if info.converged {
            "converged".to_owned()
        } else {
            "NOT converged".to_owned()
        }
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
             on the rows as the engine computed them its residual is {:.3e}",
            info.method, info.final_residual
        );
    }
    if let Some(note) = &info.note {
        let _ = writeln!(out, "note         {note}");
    }
    let emitted = system.emitted_power();
    let channel = (0..3)
        .max_by(|&a, &b| emitted[a].total_cmp(&emitted[b]))
        .unwrap_or(0);
    let accounted = balance.absorbed[channel] + balance.escaped[channel];
    let _ = writeln!(
        out,
        "energy       {} channel: emitted {:.6e} = absorbed {:.6e} + escaped {:.6e} {}",
        ["red", "green", "blue"][channel],
        emitted[channel],
        balance.absorbed[channel],
        balance.escaped[channel],
        if balance.unaccounted > 0 {
            format!(
                "(not checked: {} lit patches have no row)",
                balance.unaccounted
            )
        } else {
            format!(
                "(balance error {:.2e})",
                balance_error(emitted[channel], accounted)
            )
        }
    );
    let missed = balance_error(emitted[channel], accounted);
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
             large or surfaces closer together than a patch is wide; a smaller --divide \
             brings it down",
            100.0 * missed
        );
    }
    let _ = writeln!(
        out,
        "time         {:.3} s form factors, {:.3} s solve, {:.3} s in all",
        form_factor_seconds,
        solve_seconds,
        start.elapsed().as_secs_f64()
    );
    if snapshots > 0 {
        let _ = writeln!(
            out,
            "snapshots    {snapshots} written beside {}",
            args.output.display()
        );
    }
    let _ = writeln!(out, "written      {}", written(&args.output));
    print_stdout(&out)?;
    if !info.converged && args.steps.is_none() {
        return Err(failure(anyhow!(
            "the {} solver did not reach tolerance {:.1e} in {} iterations (residual {:.3e}); \
             the unconverged result was written",
            info.method,
            args.tolerance,
            info.iterations,
            info.residual
        )));
    }
    Ok(())
}

/// The power balance of a solution, per channel.
struct EnergyBalance {
    /// sum_i A_i (1 - rho_i) H_i with H_i = sum_j F_ij B_j the light arriving at i.
    absorbed: Rgb,
    /// sum_i A_i B_i (1 - sum_j F_ij): the light leaving an open scene.
    escaped: Rgb,
    /// Patches with light whose row was never computed (no reflectivity):
    /// where their light goes, and what they absorb, is not known.
    unaccounted: usize,
}

/// Emitted power equals absorbed plus escaped power at convergence. Each
/// patch's arriving light is gathered from its own row, so the balance holds
/// for the system as solved; it is exact up to the solve's residual when
/// the rows are reciprocal, and shows the engine's reciprocity error when
/// they are not.
fn energy_balance(
    system: &RadiositySystem,
    rows: &mut dyn RowSource,
    b: &[Rgb],
    needed: &[bool],
) -> EnergyBalance {
    let mut balance = EnergyBalance {
        absorbed: Rgb::BLACK,
        escaped: Rgb::BLACK,
        unaccounted: 0,
    };
    for i in 0..system.patch_count() {
        if !needed[i] {
            if !b[i].is_black() || !system.emission[i].is_black() {
                balance.unaccounted += 1;
            }
            continue;
        }
        let Ok(view) = rows.row(i) else {
            balance.unaccounted += 1;
            continue;
        };
        let (arriving, sum) = view.gather_sum(b);
        let area = system.area[i];
        let rho = system.reflectivity[i];
        for c in 0..3 {
            balance.absorbed[c] += area * (1.0 - rho[c]) * arriving[c];
            balance.escaped[c] += area * b[i][c] * (1.0 - sum).max(0.0);
        }
    }
    balance
}

/// A relative energy-balance error above which the summary explains it.
const BALANCE_NOTE_ABOVE: f64 = 0.05;

fn balance_error(emitted: f64, accounted: f64) -> f64 {
    if emitted == 0.0 {
        0.0
    } else {
        (emitted - accounted).abs() / emitted
    }
}
