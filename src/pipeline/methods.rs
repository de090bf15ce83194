//! The two discretizations compared on one scene: the matrix method (a
//! form factor per pair of patches, then a solver) and the hierarchical
//! method (links between nodes of a hierarchy) at one or more epsilons,
//! each run through the same pipeline entry a user calls ([`super::compute`],
//! [`super::compute_hierarchical`]) on the same patches, and measured the
//! same way: time from the first form factor or link to the answer (the
//! scene's loading and cutting left out), the entries stored (non-zeros or
//! links) and their memory, the energy balance, and after every iteration
//! the error against one reference. That is what `rrv compare --methods`
//! prints, writes and plots: a point per run on a time-against-error curve,
//! and each run's history towards it.
//!
//! The error is area-weighted, because the methods are compared on meshes
//! whose patches differ in size by orders of magnitude:
//! sqrt(sum_i A_i |B_i - R_i|^2 / sum_i A_i |R_i|^2) over patches and the
//! channels the reference lights, A_i the exposed area the system weighs.
//! The reference is a computed file with the same patches (for example the
//! matrix method with the CPU reference engine), or, without one, the
//! matrix method's own answer: then its run's error is its solve's alone
//! and the others' is their distance from the matrix method.

use super::{
    compute, compute_hierarchical, patches_of_file, prepare, CacheReporter, Observer, Options,
    Origin, PipelineError, Prepared,
};
use crate::hierarchical::HierarchicalParams;
use crate::scene::Rgb;
use crate::solve::compare::area_weighted_errors;
use crate::solve::IterationRecord;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// One method to run.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum MethodSpec {
    /// [`super::compute`] with the options as given (their engine, solver
    /// and tolerance).
    Matrix,
    /// [`super::compute_hierarchical`] with these parameters.
    Hierarchical(HierarchicalParams),
}

impl MethodSpec {
    /// A short name for tables and legends: `matrix`, `hierarchical 1e-4`.
    pub fn label(&self) -> String {
        match self {
            MethodSpec::Matrix => "matrix".to_owned(),
            MethodSpec::Hierarchical(p) => format!("hierarchical {:.0e}", p.refine_epsilon),
        }
    }
}

/// Where the errors are measured from.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum ReferenceSource {
    /// A computed file with the same patches.
    File(PathBuf),
    /// The answer of the run at this index (the matrix method).
    Run(usize),
}

/// One iteration of a compared run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MethodRecord {
    /// Iterations (sweeps) done.
    pub iteration: usize,
    /// Time since the run's first form factor or link, the time spent
    /// measuring errors taken out.
    pub elapsed: Duration,
    /// The method's own residual (see [`IterationRecord`] and
    /// [`crate::hierarchical::Sweep`]).
    pub residual: f64,
    /// Area-weighted relative rms error against the reference.
    pub error_rms: f64,
    /// max |B - R| / max R, the largest over channels.
    pub error_max: f64,
}

/// The outcome of one run.
#[derive(Clone, Debug, PartialEq)]
pub struct MethodRun {
    /// What ran.
    pub spec: MethodSpec,
    /// [`MethodSpec::label`].
    pub label: String,
    /// Non-zero factors (matrix) or links (hierarchical).
    pub entries: usize,
    /// `non-zeros` or `links`.
    pub entry_kind: &'static str,
    /// Bytes of the factors (8 a non-zero) or of the hierarchy and links.
    pub memory_bytes: usize,
    /// Form factors or refinement.
    pub setup_time: Duration,
    /// The solve (sweeps).
    pub solve_time: Duration,
    /// Both (the scene's loading and cutting left out).
    pub time: Duration,
    /// |emitted - absorbed - escaped| / emitted, brightest channel; `None`
    /// when lit patches have no row.
    pub balance_error: Option<f64>,
    /// Whether the solve met its tolerance.
    pub converged: bool,
    /// What limited the run (a budget, refinement not settled).
    pub note: Option<String>,
    /// One record per iteration; the last is the answer's.
    pub history: Vec<MethodRecord>,
    /// The answer's per-patch error, which the dim patches weigh in as
    /// much as the bright: the exposed-area-weighted rms over patches of
    /// (B_i / R_i - 1), B and R the channels' mean, patches with R_i > 0.
    pub patch_error_rms: f64,
    /// The patch at least half exposed whose B_i / R_i - 1 is largest in
    /// magnitude, and that value.
    pub worst_patch: Option<(usize, f64)>,
    /// The answer, B per patch.
    pub radiosity: Vec<Rgb>,
}

impl MethodRun {
    /// The answer's area-weighted rms and max errors.
    pub fn final_errors(&self) -> Option<(f64, f64)> {
        self.history.last().map(|r| (r.error_rms, r.error_max))
    }
}

/// Everything [`compare_methods`] found.
#[non_exhaustive]
pub struct MethodComparison {
    /// The scene as cut (every run used these patches).
    pub prepared: Prepared,
    /// The runs, in the order given.
    pub runs: Vec<MethodRun>,
    /// What the errors are measured against.
    pub reference: ReferenceSource,
}

/// Runs every method of `methods` on the scene at `path` cut as `options`
/// says, and measures each against `reference_file` (a computed file with
/// the same patches) or, without one, against the matrix method's answer,
/// which `methods` must then hold. The scene is prepared once first, so
/// that a reference file of other patches is refused before any work; the
/// matrix run goes first when its answer is the reference.
pub fn compare_methods(
    path: &Path,
    options: &Options,
    methods: &[MethodSpec],
    reference_file: Option<&Path>,
    observer: &mut dyn Observer,
) -> Result<MethodComparison, PipelineError> {
    if methods.is_empty() {
        return Err(PipelineError::Option("no method to compare".into()));
    }
    let matrix_index = methods.iter().position(|m| *m == MethodSpec::Matrix);
    let reference_source = match (reference_file, matrix_index) {
        (Some(file), _) => ReferenceSource::File(file.to_owned()),
        (None, Some(m)) => ReferenceSource::Run(m),
        (None, None) => {
            return Err(PipelineError::Option(
                "the methods compared need a reference: the matrix method among them, or a \
                 computed file of the same patches"
                    .into(),
            ))
        }
    };
    let prepared = prepare(path, options, observer)?;
    let area = prepared.system.area.clone();
    let mut reference = match reference_file {
        Some(file) => Some(patches_of_file(file, &prepared.mesh, "reference file")?),
        None => None,
    };
    let mut order: Vec<usize> = (0..methods.len()).collect();
    if let ReferenceSource::Run(m) = reference_source {
        order.retain(|&i| i != m);
        order.insert(0, m);
    }
    let mut runs: Vec<Option<MethodRun>> = vec![None; methods.len()];
    for &index in &order {
        let spec = &methods[index];
        let mut recorder = Recorder {
            inner: &mut *observer,
            reference: reference.as_deref(),
            area: &area,
            measuring: Duration::ZERO,
            history: Vec::new(),
            kept: Vec::new(),
        };
        let mut run = match spec {
            MethodSpec::Matrix => {
                let report = compute(path, options, &mut recorder)?;
                let info = &report.solution.info;
                let entries = match &report.form_factors.origin {
                    Origin::Computed { stats, .. } => stats.distinct_nnz as usize,
                    Origin::Loaded(_) => report.form_factors.matrix().map_or(0, |m| m.nnz()),
                };
                let balance = &report.balance;
                let c = balance.brightest_channel();
                MethodRun {
                    spec: spec.clone(),
                    label: spec.label(),
                    entries,
                    entry_kind: "non-zeros",
                    memory_bytes: entries.saturating_mul(8),
                    setup_time: report.timings.form_factors,
                    solve_time: report.timings.solve,
                    time: Duration::ZERO,
                    balance_error: (balance.unaccounted == 0).then(|| balance.relative_error(c)),
                    converged: info.converged,
                    note: info.note.clone(),
                    history: Vec::new(),
                    patch_error_rms: f64::NAN,
                    worst_patch: None,
                    radiosity: report.solution.radiosity,
                }
            }
            MethodSpec::Hierarchical(params) => {
                let report = compute_hierarchical(path, options, params, &mut recorder)?;
                let info = &report.solution.info;
                let balance = &report.balance;
                let c = balance.brightest_channel();
                let mut notes = Vec::new();
                if let Some(hit) = &info.budget_hit {
                    notes.push(format!("stopped by {hit}"));
                }
                if !info.settled {
                    notes.push(format!("refinement not settled in {} rounds", info.rounds));
                }
                MethodRun {
                    spec: spec.clone(),
                    label: spec.label(),
                    entries: info.links,
                    entry_kind: "links",
                    memory_bytes: info.memory_bytes,
                    setup_time: info.refine_time,
                    solve_time: info.solve_time,
                    time: Duration::ZERO,
                    balance_error: Some(balance.relative_error(c)),
                    converged: info.converged,
                    note: (!notes.is_empty()).then(|| notes.join("; ")),
                    history: Vec::new(),
                    patch_error_rms: f64::NAN,
                    worst_patch: None,
                    radiosity: report.solution.radiosity,
                }
            }
        };
        let Recorder {
            measuring,
            mut history,
            kept,
            ..
        } = recorder;
        run.solve_time = run.solve_time.saturating_sub(measuring);
        run.time = run.setup_time + run.solve_time;
        let reference = reference.get_or_insert_with(|| run.radiosity.clone());
        // The reference's own run kept its iterates to be measured now.
        history.extend(kept.iter().map(|(record, b)| {
            let (error_rms, error_max) = area_weighted_errors(b, reference, &area);
            MethodRecord {
                error_rms,
                error_max,
                ..*record
            }
        }));
        // The matrix method's iterations count from its solve: its form
        // factors come first.
        if matches!(spec, MethodSpec::Matrix) {
            for record in &mut history {
                record.elapsed += run.setup_time;
            }
        }
        // The answer's own record ends every history (the last sweep's
        // radiosity may not be the one returned).
        let (error_rms, error_max) = area_weighted_errors(&run.radiosity, reference, &area);
        let last = history.last().copied();
        if last.map(|h| (h.error_rms, h.error_max)) != Some((error_rms, error_max)) {
            history.push(MethodRecord {
                iteration: last.map_or(0, |h| h.iteration),
                elapsed: run.time,
                residual: last.map_or(f64::NAN, |h| h.residual),
                error_rms,
                error_max,
            });
        }
        run.history = history;
        (run.patch_error_rms, run.worst_patch) = patch_errors(&run.radiosity, reference, &prepared);
        runs[index] = Some(run);
    }
    Ok(MethodComparison {
        prepared,
        runs: runs
            .into_iter()
            .map(|r| r.expect("every method ran"))
            .collect(),
        reference: reference_source,
    })
}

/// The per-patch relative errors of `b` against `reference`:
/// ([`MethodRun::patch_error_rms`], [`MethodRun::worst_patch`]).
fn patch_errors(b: &[Rgb], reference: &[Rgb], prepared: &Prepared) -> (f64, Option<(usize, f64)>) {
    let mean = |x: &Rgb| (x[0] + x[1] + x[2]) / 3.0;
    let (mut weight, mut sum_sq) = (0.0, 0.0);
    let mut worst: Option<(usize, f64)> = None;
    for (i, (x, r)) in b.iter().zip(reference).enumerate() {
        let (a, r) = (prepared.system.area[i], mean(r));
        if a <= 0.0 || r <= 0.0 {
            continue;
        }
        let d = mean(x) / r - 1.0;
        weight += a;
        sum_sq += a * d * d;
        let id = crate::mesh::PatchId(i as u32);
        if prepared.mesh.exposure(id).fraction >= 0.5
            && worst.is_none_or(|(_, w)| d.abs() > w.abs())
        {
            worst = Some((i, d));
        }
    }
    let rms = if weight > 0.0 {
        (sum_sq / weight).sqrt()
    } else {
        0.0
    };
    (rms, worst)
}

/// Forwards to the caller's observer, and records every iteration: its
/// errors at once when the reference is known, else the iterate itself, to
/// be measured when it is.
struct Recorder<'a> {
    inner: &'a mut dyn Observer,
    reference: Option<&'a [Rgb]>,
    area: &'a [f64],
    measuring: Duration,
    history: Vec<MethodRecord>,
    kept: Vec<(MethodRecord, Vec<Rgb>)>,
}

impl Observer for Recorder<'_> {
    fn notice(&mut self, line: &str) {
        self.inner.notice(line);
    }

    fn rows(&mut self, done: usize, total: usize) {
        self.inner.rows(done, total);
    }

    fn cache_reporter(&mut self) -> Option<CacheReporter> {
        self.inner.cache_reporter()
    }

    fn iteration(&mut self, record: &IterationRecord, radiosity: &[Rgb]) -> ControlFlow<()> {
        let started = Instant::now();
        let mut entry = MethodRecord {
            iteration: record.iteration,
            elapsed: record.elapsed.saturating_sub(self.measuring),
            residual: record.residual,
            error_rms: f64::NAN,
            error_max: f64::NAN,
        };
        match self.reference {
            Some(reference) => {
                (entry.error_rms, entry.error_max) =
                    area_weighted_errors(radiosity, reference, self.area);
                self.history.push(entry);
            }
            None => self.kept.push((entry, radiosity.to_vec())),
        }
        self.measuring += started.elapsed();
        self.inner.iteration(record, radiosity)
    }
}
