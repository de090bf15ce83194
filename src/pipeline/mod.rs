//! The whole computation as one library call: options in, a report out.
//! [`compute`] loads a scene, cuts it into patches, obtains the form
//! factors (computed by the chosen engine into the patch cache, or loaded
//! from a saved matrix whose patch table must match), applies the one rule
//! for which system is solved ([`Rows`]), solves it, and measures the
//! energy balance. The stages are public too ([`prepare`],
//! [`form_factors`], [`solve`]) so that `rrv compute`, `rrv form-factors`
//! and `rrv compare` are argument parsing and printing over the same path,
//! and a library user solves the system `rrv compute` solves.
//!
//! Long stages report to an [`Observer`]: notices (which engine, a GPU to
//! CPU fallback, an option the engine ignores), rows done, and every solver
//! iteration (where `rrv compute` writes its snapshots).

mod balance;
mod engine;
pub mod error_estimate;
mod footprint;
mod hierarchical;
mod methods;

pub use balance::{energy_balance, EnergyBalance};
pub use engine::{default_resolution, make_engine, EngineChoice, EngineOptions};
pub use footprint::{matrix_per_patch, MemoryEstimate, Workload, BASE_BYTES, PER_THREAD_BYTES};
pub use hierarchical::{
    compute_hierarchical, compute_hierarchical_scene, Algorithm, HierarchicalReport,
};
pub use methods::{
    compare_methods, MethodComparison, MethodRecord, MethodRun, MethodSpec, ReferenceSource,
};

use crate::formfactor::FormFactorError;
use crate::matrix::reciprocal_rows::{AveragingStats, RawRows, ReciprocalRowsEngine};
use crate::matrix::reciprocity::{into_reciprocal, ReciprocityOptions, ReciprocityReport};
use crate::matrix::{
    load_matrix_market, needed_rows, save_matrix_market, CacheConfig, CacheReporter, CacheStats,
    CompactCsr, IntoCsrError, MatrixError, PatchCache, RowEncoding, RowSource, RowUse,
};
use crate::memory::{Available, OutOfMemory};
use crate::mesh::{
    divide_for_patches, enclosure_report, ChosenDivide, DivideError, Mesh, DEFAULT_TARGET_PATCHES,
};
use crate::scene::{load_scene, write_computed, FileAccess, Rgb, Scene, SceneError, SceneFormat};
use crate::solve::{
    ConjugateGradient, Direct, GaussSeidel, IterationRecord, Jacobi, Progressive, RadiositySystem,
    Solution, SolveError, SolveParams, Solver, Sor,
};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The row-sum tolerance within which a closed scene's rows are balanced
/// to sum exactly 1.
pub const CLOSE_TOLERANCE: f64 = 1e-2;

/// Which system is solved from the rows the engine computed (or the file
/// held).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub enum Rows {
    /// The one rule every command follows: the rows are made reciprocal
    /// (A_i F_ij averaged with A_j F_ji) and, in a closed scene, balanced
    /// so that every row sums to 1 ([`into_reciprocal`], in the matrix's own
    /// storage). Every solver then
    /// converges to the same answer. When the rows do not fit the cache
    /// budget they stay as computed (the report says so).
    #[default]
    Reciprocal,
    /// The rows as computed (`rrv form-factors`, `compare --raw-rows`).
    AsComputed,
}

/// The solution method and its parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum Method {
    /// Jacobi iteration; `steps`: exactly that many from B = E.
    Jacobi {
        /// Fixed step count (the 2007 program's way), or `None`.
        steps: Option<usize>,
    },
    /// Gauss-Seidel iteration.
    GaussSeidel,
    /// Successive over-relaxation.
    Sor {
        /// Relaxation factor in (0, 2).
        omega: f64,
    },
    /// Conjugate gradients on the area-symmetrized system.
    Cg,
    /// Progressive refinement (Southwell shooting).
    Progressive {
        /// Overshooting factor in [1, 2).
        overshoot: f64,
    },
    /// Dense LU, for small systems.
    Direct,
}

impl Method {
    /// The method a solver name of [`crate::solve::SOLVER_NAMES`] gives,
    /// with the solvers' default parameters (`rrv compare --methods`).
    pub fn from_name(name: &str) -> Result<Method, PipelineError> {
        Ok(match name {
            "jacobi" => Method::Jacobi { steps: None },
            "gauss-seidel" | "gs" => Method::GaussSeidel,
            "sor" => Method::Sor {
                omega: Sor::default().omega,
            },
            "cg" => Method::Cg,
            "progressive" => Method::Progressive {
                overshoot: Progressive::default().overshoot,
            },
            "direct" => Method::Direct,
            other => {
                return Err(PipelineError::Option(format!(
                    "unknown solver {other:?} (expected one of {})",
                    crate::solve::SOLVER_NAMES.join(", ")
                )))
            }
        })
    }

    /// The solver, its parameters checked.
    pub fn solver(self) -> Result<Box<dyn Solver>, PipelineError> {
        Ok(match self {
            Method::Jacobi { steps } => Box::new(Jacobi { steps }),
            Method::GaussSeidel => Box::new(GaussSeidel),
            Method::Sor { omega } if omega > 0.0 && omega < 2.0 => Box::new(Sor { omega }),
            Method::Sor { omega } => {
                return Err(PipelineError::Option(format!(
                    "--omega must be in (0, 2), got {omega}"
                )))
            }
            Method::Cg => Box::new(ConjugateGradient),
            Method::Progressive { overshoot } if (1.0..2.0).contains(&overshoot) => {
                Box::new(Progressive { overshoot })
            }
            Method::Progressive { overshoot } => {
                return Err(PipelineError::Option(format!(
                    "--overshoot must be in [1, 2), got {overshoot}"
                )))
            }
            Method::Direct => Box::new(Direct::default()),
        })
    }
}

/// How a scene is cut into patches when no `divide` is given.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PatchTarget {
    /// The finest cut with at most this many patches
    /// ([`divide_for_patches`]).
    Count(u64),
    /// One patch per triangle, as read.
    Triangles,
}

/// The cut a scene was given: the `divide` asked for, one chosen for a
/// patch target, or none.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Cut {
    /// `divide` as given.
    Given(f64),
    /// Chosen for a target patch count.
    Chosen(ChosenDivide),
    /// One patch per triangle.
    Triangles,
}

impl Cut {
    /// The cut for `scene` under `options`.
    pub fn for_scene(scene: &Scene, options: &Options, path: &Path) -> Result<Cut, PipelineError> {
        Ok(match (options.divide, options.patches) {
            (Some(divide), _) => Cut::Given(divide),
            (None, PatchTarget::Triangles) => Cut::Triangles,
            (None, PatchTarget::Count(target)) => {
                Cut::Chosen(divide_for_patches(scene, target).map_err(|source| {
                    PipelineError::Divide {
                        path: path.to_owned(),
                        source,
                    }
                })?)
            }
        })
    }

    /// The area limit (`None`: one patch per triangle).
    pub fn divide(&self) -> Option<f64> {
        match self {
            Cut::Given(divide) => Some(*divide),
            Cut::Chosen(chosen) => chosen.divide,
            Cut::Triangles => None,
        }
    }

    /// What the cut is, for a summary and the computed file: "divide 2000
    /// (chosen: the finest cut with at most 3000 patches)".
    pub fn describe(&self) -> String {
        match self {
            Cut::Given(divide) => format!("divide {divide} (given)"),
            Cut::Chosen(
                chosen @ ChosenDivide {
                    divide: Some(divide),
                    target,
                    triangles,
                    ..
                },
            ) => {
                if chosen.budget() == *target {
                    format!(
                        "divide {divide} (chosen: the finest cut with at most {target} patches)"
                    )
                } else {
                    format!(
                        "divide {divide} (chosen: the scene's {triangles} triangles pass the \
                         target of {target} patches, so the finest cut with at most {target} \
                         more, the largest triangles first)"
                    )
                }
            }
            Cut::Chosen(ChosenDivide { target, .. }) => format!(
                "none (chosen: the scene's triangles alone reach the target of {target} patches)"
            ),
            Cut::Triangles => "none (one patch per triangle, as asked)".to_owned(),
        }
    }
}

/// Everything [`compute`] is told. The defaults are `rrv compute`'s.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct Options {
    /// Largest patch area; `None`: the cut `patches` says.
    pub divide: Option<f64>,
    /// The cut when `divide` is `None`: a target patch count (by default
    /// [`DEFAULT_TARGET_PATCHES`]) or one patch per triangle.
    pub patches: PatchTarget,
    /// The scene file's format; `None`: from its extension.
    pub scene_format: Option<SceneFormat>,
    /// The folders, besides the scene's own, that the files the scene
    /// names may come from (`--allow-path`).
    pub file_access: FileAccess,
    /// The form-factor engine.
    pub engine: EngineOptions,
    /// Memory budget of the patch cache, bytes.
    pub cache_bytes: usize,
    /// How rows are kept once the matrix no longer fits the budget as f32.
    pub row_encoding: RowEncoding,
    /// The disk tier for rows the memory budget cannot keep; `None`:
    /// such rows are recomputed when needed again.
    pub spill: Option<SpillOptions>,
    /// Form factors below this are dropped (computed rows only).
    pub threshold: f32,
    /// Which system is solved.
    pub rows: Rows,
    /// Load the form factors from this Matrix Market file (with its patch
    /// table beside it, [`patch_table_path`]) instead of computing them.
    pub matrix: Option<PathBuf>,
    /// Save the form factors (as computed, before [`Rows`] applies) here,
    /// with the patch table beside it.
    pub save_matrix: Option<PathBuf>,
    /// Start from the radiosity of this computed file.
    pub resume: Option<PathBuf>,
    /// The solution method.
    pub method: Method,
    /// Stop at this relative residual.
    pub tolerance: f64,
    /// Give up after this many iterations.
    pub max_iterations: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            divide: None,
            patches: PatchTarget::Count(DEFAULT_TARGET_PATCHES),
            scene_format: None,
            file_access: FileAccess::default(),
            engine: EngineOptions::default(),
            cache_bytes: 1024 << 20,
            row_encoding: RowEncoding::Compact,
            spill: Some(SpillOptions::default()),
            threshold: 0.0,
            rows: Rows::Reciprocal,
            matrix: None,
            save_matrix: None,
            resume: None,
            method: Method::GaussSeidel,
            tolerance: 1e-6,
            max_iterations: 100_000,
        }
    }
}

with_setters!(Options {
    with_divide => divide: Option<f64>,
    with_patches => patches: PatchTarget,
    with_scene_format => scene_format: Option<SceneFormat>,
    with_file_access => file_access: FileAccess,
    with_engine => engine: EngineOptions,
    with_cache_bytes => cache_bytes: usize,
    with_row_encoding => row_encoding: RowEncoding,
    with_spill => spill: Option<SpillOptions>,
    with_threshold => threshold: f32,
    with_rows => rows: Rows,
    with_matrix => matrix: Option<PathBuf>,
    with_save_matrix => save_matrix: Option<PathBuf>,
    with_resume => resume: Option<PathBuf>,
    with_method => method: Method,
    with_tolerance => tolerance: f64,
    with_max_iterations => max_iterations: usize,
});

/// Where and how large the cache's spill file is.
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub struct SpillOptions {
    /// The directory of the spill file (a file without a name there, gone
    /// on every exit).
    pub dir: PathBuf,
    /// Most bytes of the file; rows past it are recomputed.
    pub limit_bytes: u64,
}

impl SpillOptions {
    /// A spill file in `dir` of at most `limit_bytes`.
    pub fn new(dir: PathBuf, limit_bytes: u64) -> Self {
        SpillOptions { dir, limit_bytes }
    }
}

impl Default for SpillOptions {
    /// The temporary directory, at most 32 GiB.
    fn default() -> Self {
        SpillOptions::new(std::env::temp_dir(), 32 << 30)
    }
}

with_setters!(SpillOptions {
    with_dir => dir: PathBuf,
    with_limit_bytes => limit_bytes: u64,
});

/// A phase of a run, as [`Observer::phase`] is told it begins: what a
/// caller that shows progress names while the phase runs (rows, the solve
/// and the error estimate also report their own progress; the others
/// have none to report).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Phase {
    /// Reading the scene, cutting it into patches, finding hidden ones.
    Loading,
    /// Reading a form-factor matrix (`--matrix`).
    ReadingMatrix,
    /// Computing form-factor rows.
    Rows,
    /// Gathering the rows of the cache into one matrix.
    Assembling,
    /// Making the factors reciprocal (and rows closed).
    Averaging,
    /// Writing the matrix (`--save-matrix`).
    SavingMatrix,
    /// The solver's iterations.
    Solving,
    /// The energy balance of the solution.
    Checking,
    /// Writing the lit scene.
    Writing,
    /// Estimating the error from reference rows.
    EstimatingError,
    /// Nothing more to report.
    Done,
}

impl Phase {
    /// What the phase does, as a progress line names it; `None` for
    /// [`Phase::Done`].
    pub fn describe(self) -> Option<&'static str> {
        Some(match self {
            Phase::Loading => "loading and cutting the scene",
            Phase::ReadingMatrix => "reading the form-factor matrix",
            Phase::Rows => "computing form-factor rows",
            Phase::Assembling => "assembling the rows into one matrix",
            Phase::Averaging => "averaging A_i F_ij with A_j F_ji",
            Phase::SavingMatrix => "saving the form-factor matrix",
            Phase::Solving => "solving",
            Phase::Checking => "checking the energy balance",
            Phase::Writing => "writing the lit scene",
            Phase::EstimatingError => "estimating the error",
            Phase::Done => return None,
        })
    }
}

/// What the pipeline tells its caller while it works.
pub trait Observer {
    /// A phase begins (and the one before it has ended).
    fn phase(&mut self, phase: Phase) {
        let _ = phase;
    }
    /// A line for the user (engine chosen, a fallback, an ignored option,
    /// degenerate triangles dropped).
    fn notice(&mut self, line: &str) {
        let _ = line;
    }
    /// The scene is cut into patches and its system checked.
    fn prepared(&mut self, prepared: &Prepared) {
        let _ = prepared;
    }
    /// `done` of `total` form-factor rows computed.
    fn rows(&mut self, done: usize, total: usize) {
        let _ = (done, total);
    }
    /// A reporter the patch cache calls (at most every 250 ms) while it
    /// computes, evicts, spills and serves rows past its budget; `None`:
    /// none.
    fn cache_reporter(&mut self) -> Option<CacheReporter> {
        None
    }
    /// An iteration finished; `Break` stops the solve.
    fn iteration(&mut self, record: &IterationRecord, radiosity: &[Rgb]) -> ControlFlow<()> {
        let _ = (record, radiosity);
        ControlFlow::Continue(())
    }
}

/// An observer that ignores everything.
pub struct Silent;

impl Observer for Silent {}

/// What can go wrong in the pipeline. Each variant keeps its cause as its
/// source and says its [`Kind`].
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PipelineError {
    /// The scene (or a resumed file, or a patch table) cannot be read.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// The cut into patches is refused.
    #[error("{}", path.display())]
    Divide {
        /// The scene.
        path: PathBuf,
        /// Why.
        source: DivideError,
    },
    /// The cut would need more memory than the process may allocate.
    #[error(
        "{}: {} would make {patches} patches, and {what} them needs about {} of memory ({}), \
         more than the {}; a larger --divide or a smaller --patches makes fewer patches",
        path.display(),
        describe_divide(*divide),
        human_bytes(estimate.total as f64),
        estimate.describe(),
        available.describe(),
        what = if estimate.per_patch > 0 { "computing with" } else { "cutting" }
    )]
    TooLarge {
        /// The scene.
        path: PathBuf,
        /// The divide asked for or chosen (infinity: none).
        divide: f64,
        /// Patches it would make.
        patches: u64,
        /// What they would need.
        estimate: MemoryEstimate,
        /// What the process may allocate.
        available: Available,
    },
    /// An allocation failed although the estimate fitted (an environment
    /// failure).
    #[error(transparent)]
    OutOfMemory(#[from] OutOfMemory),
    /// A computed file (resumed file, patch table) has other patches than
    /// the scene at this divide.
    #[error("{}: {what} {detail}", path.display())]
    PatchMismatch {
        /// The file.
        path: PathBuf,
        /// "resumed file", "patch table of the matrix".
        what: &'static str,
        /// How they differ.
        detail: String,
    },
    /// The patch table beside a matrix is missing.
    #[error(
        "{}: the patch table of the matrix {} is missing (`rrv form-factors -o` and \
         `rrv compute --save-matrix` write it beside the matrix)",
        table.display(),
        matrix.display()
    )]
    NoPatchTable {
        /// The matrix.
        matrix: PathBuf,
        /// The missing table.
        table: PathBuf,
        /// Why it cannot be read.
        source: std::io::Error,
    },
    /// The scene's values, or a resumed file's, are refused by the solver.
    #[error("{}", path.display())]
    System {
        /// The file whose values are wrong.
        path: PathBuf,
        /// What is wrong.
        source: SolveError,
    },
    /// Options that do not go together or are out of range.
    #[error("{0}")]
    Option(String),
    /// The engine could not be made or failed.
    #[error("the form-factor engine failed")]
    Engine(#[source] FormFactorError),
    /// The matrix layer failed (a loaded file, the cache, a row).
    #[error(transparent)]
    Matrix(#[from] MatrixError),
    /// The solve failed.
    #[error(transparent)]
    Solve(SolveError),
    /// The hierarchical method refused its parameters or failed.
    #[error(transparent)]
    Hierarchical(crate::hierarchical::HierarchicalError),
    /// `save_matrix` needs every row in memory.
    #[error(
        "--save-matrix needs the whole matrix in memory, but it does not fit the {budget} MiB \
         cache budget (raise --cache)",
        budget = budget_bytes >> 20
    )]
    SaveNeedsMatrix {
        /// The budget.
        budget_bytes: usize,
    },
}

pub use crate::units::human_bytes;

/// "divide 0.5", or "one patch per triangle" for no divide.
fn describe_divide(divide: f64) -> String {
    if divide.is_finite() {
        format!("divide {divide}")
    } else {
        "one patch per triangle".to_owned()
    }
}

/// The path of the patch table saved beside a matrix file.
pub fn patch_table_path(matrix: &Path) -> PathBuf {
    matrix.with_extension("patches.xml")
}

/// A scene cut into patches, and the system to solve on them.
#[derive(Debug)]
#[non_exhaustive]
pub struct Prepared {
    /// The scene as read.
    pub scene: Scene,
    /// Its patches.
    pub mesh: Arc<Mesh>,
    /// Areas, emission, reflectivity, start (resumed radiosity, if any).
    pub system: RadiositySystem,
    /// Whether the scene is a closed enclosure.
    pub closed: bool,
    /// How it was cut.
    pub cut: Cut,
}

impl Prepared {
    /// The patches with `radiosity` in the computed format (the scene's
    /// camera kept): the lit scene of a report, or a snapshot of one.
    pub fn lit_scene(&self, radiosity: &[Rgb]) -> Scene {
        let mut lit = self.mesh.to_scene(Some(radiosity));
        lit.camera = self.scene.camera;
        lit
    }

    /// The comment a computed file carries: how the scene was cut
    /// ("rrv compute: divide 2000 (chosen: ...)").
    pub fn note(&self) -> String {
        format!("rrv compute: {}", self.cut.describe())
    }

    /// Writes the patches with `radiosity` to `path` (atomically), with
    /// [`Prepared::note`] in a comment.
    pub fn write_lit(&self, path: &Path, radiosity: &[Rgb]) -> Result<(), PipelineError> {
        let mut lit = self.mesh.try_to_scene(Some(radiosity))?;
        lit.camera = self.scene.camera;
        Ok(crate::scene::writer::write_computed_noted(
            path,
            &lit,
            Some(&self.note()),
        )?)
    }
}

/// Loads the scene at `path`, cuts it at `options.divide` (first refusing
/// a cut that needs more memory than the machine has available), checks
/// its values and, with `options.resume`, starts from that file's
/// radiosity.
pub fn prepare(
    path: &Path,
    options: &Options,
    observer: &mut dyn Observer,
) -> Result<Prepared, PipelineError> {
    let workload = Workload::Matrix {
        cache_bytes: options.cache_bytes as u64,
    };
    prepare_for(path, options, observer, workload)
}

/// [`prepare`] for a run that goes on to `workload`.
fn prepare_for(
    path: &Path,
    options: &Options,
    observer: &mut dyn Observer,
    workload: Workload,
) -> Result<Prepared, PipelineError> {
    observer.phase(Phase::Loading);
    let imported = crate::scene::load_with(path, options.scene_format, &options.file_access)?;
    for notice in &imported.notices {
        observer.notice(&format!("warning: {notice}"));
    }
    let scene = imported.scene;
    for warning in degenerate_warning(path, &scene)
        .into_iter()
        .chain(duplicate_warning(path, &scene))
    {
        observer.notice(&warning);
    }
    let prepared = prepare_scene_for(path, scene, options, workload)?;
    observer.prepared(&prepared);
    Ok(prepared)
}

/// [`prepare`] for a scene already read (`path` names it in messages).
pub fn prepare_scene(
    path: &Path,
    scene: Scene,
    options: &Options,
) -> Result<Prepared, PipelineError> {
    let workload = Workload::Matrix {
        cache_bytes: options.cache_bytes as u64,
    };
    prepare_scene_for(path, scene, options, workload)
}

/// [`prepare_scene`] for a run that goes on to `workload`, whose memory is
/// checked before the cut.
fn prepare_scene_for(
    path: &Path,
    scene: Scene,
    options: &Options,
    workload: Workload,
) -> Result<Prepared, PipelineError> {
    let closed = enclosure_report(&scene).is_closed();
    let cut = Cut::for_scene(&scene, options, path)?;
    let mesh = Arc::new(divide_for(path, &scene, cut.divide(), workload)?);
    let mut system = RadiositySystem::try_from_mesh(&mesh)?;
    let invalid = |path: &Path| {
        let path = path.to_owned();
        move |source| PipelineError::System { path, source }
    };
    system.validate().map_err(invalid(path))?;
    if let Some(resume) = &options.resume {
        system.initial = patches_of_file(resume, &mesh, "resumed file")?;
        system.validate().map_err(invalid(resume))?;
    }
    Ok(Prepared {
        scene,
        mesh,
        system,
        closed,
        cut,
    })
}

/// "warning: PATH: dropped N degenerate (zero-area) triangles", when the
/// reader dropped any.
pub fn degenerate_warning(path: &Path, scene: &Scene) -> Option<String> {
    let n = scene.degenerate_dropped;
    (n > 0).then(|| {
        format!(
            "warning: {}: dropped {n} degenerate (zero-area) triangle{}",
            path.display(),
            if n == 1 { "" } else { "s" }
        )
    })
}

/// "warning: PATH: dropped N duplicate triangles (the same corners as an
/// earlier one)", when the reader dropped any ([`Scene::duplicate_dropped`]).
pub fn duplicate_warning(path: &Path, scene: &Scene) -> Option<String> {
    let n = scene.duplicate_dropped;
    (n > 0).then(|| {
        format!(
            "warning: {}: dropped {n} duplicate triangle{} (the same corners as an earlier one)",
            path.display(),
            if n == 1 { "" } else { "s" }
        )
    })
}

/// Cuts `scene` (read from `path`) at `divide` (`None`: one patch per
/// triangle), first refusing a cut that needs more patches than ids can
/// number or more memory than the process may allocate
/// ([`crate::memory::available_memory`]) for the cut alone.
pub fn divide_checked(
    path: &Path,
    scene: &Scene,
    divide: Option<f64>,
) -> Result<Mesh, PipelineError> {
    divide_for(path, scene, divide, Workload::Mesh)
}

/// [`divide_checked`] for a run that goes on to `workload`: the memory
/// the whole run needs ([`MemoryEstimate`]) is checked before the cut.
pub fn divide_for(
    path: &Path,
    scene: &Scene,
    divide: Option<f64>,
    workload: Workload,
) -> Result<Mesh, PipelineError> {
    let divide = divide.unwrap_or(f64::INFINITY);
    let named = |source| PipelineError::Divide {
        path: path.to_owned(),
        source,
    };
    let subdivision = crate::mesh::estimate_subdivision(scene, divide).map_err(named)?;
    let threads = rayon::current_num_threads();
    let estimate = MemoryEstimate::new(&subdivision, workload, threads);
    if let Some(available) = crate::memory::available_memory() {
        let estimate = match available.limit {
            crate::memory::Limit::AddressSpace => estimate.under_address_space_limit(threads),
            crate::memory::Limit::Machine => estimate,
        };
        if estimate.total > available.bytes {
            return Err(PipelineError::TooLarge {
                path: path.to_owned(),
                divide,
                patches: estimate.patches,
                estimate,
                available,
            });
        }
    }
    crate::mesh::divide(scene, divide).map_err(|source| match source {
        DivideError::OutOfMemory(e) => PipelineError::OutOfMemory(e),
        other => named(other),
    })
}

/// The bytes the process may still allocate (see
/// [`crate::memory::available_memory`]).
fn available_memory() -> Option<u64> {
    crate::memory::available_memory().map(|a| a.bytes)
}

/// Checks that the patches of the computed file at `path` are the patches
/// of `mesh` (same count, same corners) and returns their radiosity.
fn patches_of_file(
    path: &Path,
    mesh: &Mesh,
    what: &'static str,
) -> Result<Vec<Rgb>, PipelineError> {
    let scene = load_scene(path)?;
    let triangles: Vec<_> = scene.triangles().collect();
    let mismatch = |detail: String| PipelineError::PatchMismatch {
        path: path.to_owned(),
        what,
        detail,
    };
    if triangles.len() != mesh.patch_count() {
        return Err(mismatch(format!(
            "has {} patches but the scene cut at this divide has {}",
            triangles.len(),
            mesh.patch_count()
        )));
    }
    let (lo, hi) = mesh.bounding_box();
    let tolerance = 1e-6 * (hi - lo).max_element().max(f64::MIN_POSITIVE);
    for (i, (t, p)) in triangles.iter().zip(mesh.patches()).enumerate() {
        let off = t
            .vertices
            .iter()
            .zip(&p.vertices)
            .map(|(a, b)| (*a - *b).length())
            .fold(0.0, f64::max);
        if off > tolerance {
            return Err(mismatch(format!(
                "does not match the scene: its patch {i} differs from the scene's patch {i} \
                 (corners differ by {off:.3e}); was it made from another scene or divide?"
            )));
        }
    }
    Ok(triangles.iter().map(|t| t.material.radiosity).collect())
}

/// Where the form factors came from (exhaustive: a caller says which).
#[derive(Clone, Debug)]
pub enum Origin {
    /// Computed by an engine into the patch cache.
    Computed {
        /// The engine's description.
        engine: String,
        /// The cache's statistics after the fill.
        stats: Box<CacheStats>,
        /// Whether every row fitted the budget (one CSR matrix, the engine
        /// not called again).
        assembled: bool,
    },
    /// Loaded from a Matrix Market file.
    Loaded(PathBuf),
}

/// The form factors of a prepared scene, ready to solve.
#[non_exhaustive]
pub struct FormFactors {
    storage: Storage,
    /// Where they came from.
    pub origin: Origin,
    /// Which rows exist (the others: no reflectivity, or hidden).
    pub needed: Vec<bool>,
    /// What making the rows reciprocal (and closed) changed; `None` when
    /// the rows are as computed.
    pub reciprocity: Option<ReciprocityReport>,
    /// How the rows were made reciprocal when they did not fit the cache
    /// budget ([`crate::matrix::reciprocal_rows`]); `None` when they fit,
    /// or stayed as computed.
    pub out_of_core: Option<OutOfCoreAveraging>,
    /// Where the rows as computed were saved.
    pub saved: Option<PathBuf>,
    /// Time to compute or load them, made reciprocal.
    pub elapsed: Duration,
    /// The part of `elapsed` spent making the rows reciprocal in memory
    /// ([`into_reciprocal`]; zero when they stayed as computed).
    pub averaging: Duration,
    /// The near-field correction of the computed rows, if any: what it
    /// did, rows recomputed later included
    /// ([`crate::formfactor::near_field::NearField::info`]).
    pub near_field: Option<Arc<crate::formfactor::near_field::NearField>>,
}

enum Storage {
    Matrix(CompactCsr),
    Cache(Box<PatchCache>),
}

impl FormFactors {
    /// The rows to solve with.
    pub fn rows(&mut self) -> &mut dyn RowSource {
        match &mut self.storage {
            Storage::Matrix(m) => m,
            Storage::Cache(c) => c.as_mut(),
        }
    }

    /// The assembled matrix, when every row fitted the cache budget.
    pub fn matrix(&self) -> Option<&CompactCsr> {
        match &self.storage {
            Storage::Matrix(m) => Some(m),
            Storage::Cache(_) => None,
        }
    }

    /// The assembled matrix, taken out.
    pub fn into_matrix(self) -> Option<CompactCsr> {
        match self.storage {
            Storage::Matrix(m) => Some(m),
            Storage::Cache(_) => None,
        }
    }

    /// Why the cache's disk tier stopped taking rows, once it has.
    pub fn spill_failure(&self) -> Option<&str> {
        match &self.storage {
            Storage::Cache(c) => c.spill_failure(),
            Storage::Matrix(_) => None,
        }
    }

    /// The cache's statistics now, when the rows are in a cache.
    pub fn cache_stats(&self) -> Option<CacheStats> {
        match &self.storage {
            Storage::Cache(c) => Some(c.stats()),
            Storage::Matrix(_) => None,
        }
    }
}

/// Computes (or loads) the form factors of `prepared` for a solve that
/// reads rows as `row_use` says, saves them when asked, and applies
/// [`Options::rows`].
pub fn form_factors(
    prepared: &Prepared,
    options: &Options,
    row_use: RowUse,
    observer: &mut dyn Observer,
) -> Result<FormFactors, PipelineError> {
    let start = Instant::now();
    let system = &prepared.system;
    let needed = needed_rows(&system.emission, &system.reflectivity, row_use);
    let reciprocal = options.rows == Rows::Reciprocal;
    let mut out_of_core = None;
    let mut near_field = None;
    let (storage, origin) = if let Some(path) = &options.matrix {
        if options.threshold > 0.0 {
            return Err(PipelineError::Option(
                "--threshold applies to form factors being computed, not to a loaded --matrix"
                    .into(),
            ));
        }
        // The matrix itself is named when it is missing, not the table beside it.
        if let Err(source) = std::fs::metadata(path) {
            return Err(MatrixError::Io {
                path: path.clone(),
                source,
            }
            .into());
        }
        let table = patch_table_path(path);
        if let Err(source) = std::fs::metadata(&table) {
            return Err(PipelineError::NoPatchTable {
                matrix: path.clone(),
                table,
                source,
            });
        }
        patches_of_file(&table, &prepared.mesh, "patch table of the matrix")?;
        observer.phase(Phase::ReadingMatrix);
        let csr = load_matrix_market(path, prepared.mesh.patch_count())?;
        (Storage::Matrix(csr), Origin::Loaded(path.clone()))
    } else {
        let engine = make_engine(prepared.mesh.clone(), &options.engine, observer)?;
        near_field = engine.near_field_correction();
        let engine_name = engine.describe();
        let config = CacheConfig {
            budget_bytes: options.cache_bytes,
            threshold: options.threshold,
            close_rows: (reciprocal && prepared.closed).then_some(CLOSE_TOLERANCE),
            encoding: options.row_encoding,
            ..CacheConfig::default()
        };
        let mut cache = PatchCache::new(engine, needed.clone(), config)?;
        if let Some(spill) = &options.spill {
            cache.enable_spill(&spill.dir, spill.limit_bytes)?;
        }
        if let Some(reporter) = observer.cache_reporter() {
            cache.set_reporter(reporter);
        }
        if reciprocal && options.spill.is_some() {
            // Past the arena these rows will be averaged out of core: their
            // share of the budget from then on (see `average_out_of_core`).
            cache.set_budget_past_arena(options.cache_bytes / 4);
        }
        let total = needed.iter().filter(|&&x| x).count();
        observer.phase(Phase::Rows);
        let fits = cache.fill_with_progress(&mut |done, _| observer.rows(done, total))?;
        if fits {
            observer.phase(Phase::Assembling);
            let (csr, stats) = cache.into_csr().map_err(|e| match e {
                IntoCsrError::Matrix(e) => PipelineError::Matrix(e),
                IntoCsrError::DoesNotFit(_) => unreachable!("fill said every row fits"),
            })?;
            let origin = Origin::Computed {
                engine: engine_name,
                stats: Box::new(stats),
                assembled: true,
            };
            (Storage::Matrix(csr), origin)
        } else if reciprocal
            && options.spill.is_some()
            && cache.spill_failure().is_none()
            && cache.keeps_every_needed_row()
        {
            let raw_stats = cache.stats();
            let (storage, averaging) = average_out_of_core(
                cache,
                prepared,
                options,
                &needed,
                (reciprocal && prepared.closed).then_some(CLOSE_TOLERANCE),
                observer,
            )?;
            out_of_core = Some(averaging);
            let origin = Origin::Computed {
                engine: engine_name,
                stats: Box::new(raw_stats),
                assembled: false,
            };
            (storage, origin)
        } else {
            // Solved as computed: the rows get the whole budget back.
            cache.set_budget(options.cache_bytes);
            let origin = Origin::Computed {
                engine: engine_name,
                stats: Box::new(cache.stats()),
                assembled: false,
            };
            (Storage::Cache(Box::new(cache)), origin)
        }
    };
    let mut saved = None;
    if let Some(path) = &options.save_matrix {
        let (Storage::Matrix(csr), None) = (&storage, out_of_core) else {
            return Err(PipelineError::SaveNeedsMatrix {
                budget_bytes: options.cache_bytes,
            });
        };
        observer.phase(Phase::SavingMatrix);
        save_matrix(path, csr, &prepared.mesh)?;
        saved = Some(path.clone());
    }
    let averaging_start = Instant::now();
    let (storage, reciprocity) = match storage {
        Storage::Matrix(csr) if reciprocal => {
            let close = ReciprocityOptions {
                close_tolerance: prepared.closed.then_some(CLOSE_TOLERANCE),
                ..ReciprocityOptions::default()
            };
            observer.phase(Phase::Averaging);
            let out = into_reciprocal(csr, &system.area, &close).map_err(|e| match e {
                crate::matrix::reciprocity::ReciprocityError::Matrix(e) => PipelineError::Matrix(e),
                other => PipelineError::Option(other.to_string()),
            })?;
            (Storage::Matrix(out.matrix), Some(out.report))
        }
        other => (other, None),
    };
    let averaging = averaging_start.elapsed();
    Ok(FormFactors {
        storage,
        origin,
        needed,
        reciprocity,
        out_of_core,
        saved,
        elapsed: start.elapsed(),
        averaging,
        near_field,
    })
}

/// What making rows that do not fit in memory reciprocal did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub struct OutOfCoreAveraging {
    /// Passes over the rows as computed (one per bucket of columns) and
    /// the most column entries held at once.
    pub averaging: AveragingStats,
    /// Whether the averaged rows fit the budget after all (they were then
    /// balanced in memory, exactly as a matrix that fits).
    pub assembled: bool,
    /// Whether the rows as computed were freed once every averaged row was
    /// kept in memory or on disk.
    pub released: bool,
}

/// Averages the rows in `raw` (filled, every needed row kept in memory or
/// on disk) into a second cache. While it is filled the rows as computed
/// get a quarter of the budget (from the moment they left the `f32` arena:
/// `set_budget_past_arena`, so that they never fill the whole budget in
/// compact blocks first), the columns of one bucket half (sized exactly
/// from the column counts), the averaged rows a quarter; once every
/// averaged row is kept the rows as computed are freed and the averaged
/// rows get the whole budget.
fn average_out_of_core(
    mut raw: PatchCache,
    prepared: &Prepared,
    options: &Options,
    needed: &[bool],
    close_rows: Option<f64>,
    observer: &mut dyn Observer,
) -> Result<(Storage, OutOfCoreAveraging), PipelineError> {
    let budget = options.cache_bytes;
    let spill = options.spill.as_ref().expect("checked by the caller");
    observer.notice(
        "rows past the cache budget: averaging A_i F_ij with A_j F_ji out of core, as in memory",
    );
    observer.phase(Phase::Averaging);
    raw.set_budget(budget / 4);
    let raw = RawRows::new(Box::new(raw));
    let engine = ReciprocalRowsEngine::new(
        prepared.mesh.clone(),
        raw.clone(),
        prepared.system.area.clone(),
        needed.to_vec(),
        (budget / 2).max(1 << 16),
        &spill.dir,
    )
    .map_err(PipelineError::Engine)?;
    let stats = engine.stats_handle();
    let config = CacheConfig {
        budget_bytes: budget / 4,
        threshold: 0.0,
        close_rows,
        encoding: options.row_encoding,
        ..CacheConfig::default()
    };
    let mut averaged = PatchCache::new(Box::new(engine), needed.to_vec(), config)?;
    averaged.enable_spill(&spill.dir, spill.limit_bytes)?;
    if let Some(reporter) = observer.cache_reporter() {
        averaged.set_reporter(reporter);
    }
    let fits = averaged.fill()?;
    let released = averaged.keeps_every_needed_row();
    if released {
        raw.release();
        averaged.set_budget(budget);
    }
    let storage = if fits {
        let (csr, _) = averaged.into_csr().map_err(|e| match e {
            IntoCsrError::Matrix(e) => PipelineError::Matrix(e),
            IntoCsrError::DoesNotFit(_) => unreachable!("fill said every row fits"),
        })?;
        raw.release();
        Storage::Matrix(csr)
    } else {
        Storage::Cache(Box::new(averaged))
    };
    let averaging = *stats.lock().unwrap_or_else(|e| e.into_inner());
    Ok((
        storage,
        OutOfCoreAveraging {
            averaging,
            assembled: fits,
            released: released || fits,
        },
    ))
}

/// Writes `matrix` in Matrix Market format to `path` and the patch table
/// of `mesh` beside it ([`patch_table_path`]): the one matrix format that
/// `rrv form-factors -o`, `compute --save-matrix`, `compute --matrix` and
/// `compare --matrix` write and read alike.
pub fn save_matrix(path: &Path, matrix: &CompactCsr, mesh: &Mesh) -> Result<(), PipelineError> {
    save_matrix_market(path, matrix)?;
    write_computed(&patch_table_path(path), &mesh.to_scene(None))?;
    Ok(())
}

/// Solves the prepared system with `form_factors`, then measures its
/// energy balance.
pub fn solve(
    prepared: &Prepared,
    form_factors: &mut FormFactors,
    options: &Options,
    observer: &mut dyn Observer,
) -> Result<(Solution, EnergyBalance), PipelineError> {
    let solver = options.method.solver()?;
    let params = SolveParams {
        tolerance: options.tolerance,
        max_iterations: options.max_iterations,
        reference: None,
    };
    observer.phase(Phase::Solving);
    let solution = solver
        .solve(
            &prepared.system,
            form_factors.rows(),
            &params,
            &mut |record, b| observer.iteration(record, b),
        )
        .map_err(PipelineError::Solve)?;
    let needed = form_factors.needed.clone();
    observer.phase(Phase::Checking);
    let balance = energy_balance(
        &prepared.system,
        form_factors.rows(),
        &solution.radiosity,
        &needed,
    )?;
    Ok((solution, balance))
}

/// Wall time of each stage.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[non_exhaustive]
pub struct Timings {
    /// Loading and cutting.
    pub prepare: Duration,
    /// Computing or loading the form factors (and making them reciprocal).
    pub form_factors: Duration,
    /// The solve and the energy balance.
    pub solve: Duration,
}

/// Everything [`compute`] found.
#[non_exhaustive]
pub struct Report {
    /// The scene, its patches and the system.
    pub prepared: Prepared,
    /// The form factors, their origin, cache statistics and reciprocity.
    pub form_factors: FormFactors,
    /// The radiosity and how the solve went.
    pub solution: Solution,
    /// Emitted, absorbed and escaped power.
    pub balance: EnergyBalance,
    /// Time per stage.
    pub timings: Timings,
}

impl Report {
    /// The lit scene in the computed format (the scene's camera kept).
    pub fn lit_scene(&self) -> Scene {
        self.prepared.lit_scene(&self.solution.radiosity)
    }

    /// Writes the lit scene to `path` (atomically), with the cut it was
    /// computed at in a comment.
    pub fn write(&self, path: &Path) -> Result<(), PipelineError> {
        self.prepared.write_lit(path, &self.solution.radiosity)
    }
}

/// The whole computation for the scene at `path`: [`prepare`],
/// [`form_factors`] for the rows the method reads, and [`solve`].
pub fn compute(
    path: &Path,
    options: &Options,
    observer: &mut dyn Observer,
) -> Result<Report, PipelineError> {
    // The method is checked before any work.
    options.method.solver()?;
    let start = Instant::now();
    let prepared = prepare(path, options, observer)?;
    finish(prepared, start, options, observer)
}

/// [`compute`] for a scene built in code (`name` stands for its path in
/// messages).
pub fn compute_scene(
    name: &Path,
    scene: Scene,
    options: &Options,
    observer: &mut dyn Observer,
) -> Result<Report, PipelineError> {
    options.method.solver()?;
    let start = Instant::now();
    observer.phase(Phase::Loading);
    let prepared = prepare_scene(name, scene, options)?;
    observer.prepared(&prepared);
    finish(prepared, start, options, observer)
}

fn finish(
    prepared: Prepared,
    start: Instant,
    options: &Options,
    observer: &mut dyn Observer,
) -> Result<Report, PipelineError> {
    let prepare_time = start.elapsed();
    let row_use = options.method.solver()?.row_use();
    let mut form_factors = form_factors(&prepared, options, row_use, observer)?;
    let start = Instant::now();
    let (solution, balance) = solve(&prepared, &mut form_factors, options, observer)?;
    Ok(Report {
        timings: Timings {
            prepare: prepare_time,
            form_factors: form_factors.elapsed,
            solve: start.elapsed(),
        },
        prepared,
        form_factors,
        solution,
        balance,
    })
}
