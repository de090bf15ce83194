//! Solvers of the radiosity system B_i = E_i + rho_i sum_j F_ij B_j, all
//! behind one [`Solver`] trait: parameters in ([`SolveParams`]), a
//! [`Solution`] with its convergence history out ([`SolveInfo`]). Every
//! method treats the three colour channels in one pass over the matrix,
//! accumulates in f64 (form factors stay f32), allocates nothing inside its
//! iterations, and stops on the relative residual
//! max_i |E_i + rho_i sum_j F_ij B_j - B_i| / max_i |E_i| (per channel, the
//! largest over channels) or after `max_iterations`, reporting then that it
//! did not converge rather than failing.
//!
//! The matrix comes through [`RowSource`], so a solver does not know
//! whether rows are assembled or recomputed by a cache. Work a scene does
//! not need is skipped: a channel without emission anywhere has the zero
//! solution, a patch without reflectivity has B_i = E_i and its row is
//! never read (shooting reads the rows of emitters), and every method stops
//! as soon as the tolerance is met.
//!
//! Methods: [`Jacobi`] (rayon-parallel on an assembled matrix; with fixed
//! `steps` it is the 2007 program's iteration), [`GaussSeidel`] and [`Sor`],
//! [`ConjugateGradient`] on the area-symmetrized system, [`Progressive`]
//! Southwell shooting, and the dense [`Direct`] LU reference.

// Per-patch, per-channel index loops read several parallel arrays at once;
// iterator chains over them would hide the arithmetic.
#![allow(clippy::needless_range_loop)]

pub mod cg;
pub mod compare;
pub mod direct;
pub mod gauss_seidel;
pub mod jacobi;
pub mod progressive;

pub use cg::ConjugateGradient;
pub use direct::Direct;
pub use gauss_seidel::{GaussSeidel, Sor};
pub use jacobi::Jacobi;
pub use progressive::Progressive;

use crate::matrix::{MatrixError, RowBlock, RowSource, RowUse, RowView};
use crate::memory::{try_collect, OutOfMemory};
use crate::mesh::Mesh;
use crate::scene::Rgb;
use rayon::prelude::*;
use std::ops::ControlFlow;
use std::time::{Duration, Instant};

/// The per-patch data of a radiosity system (the matrix comes apart, as a
/// [`RowSource`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RadiositySystem {
    /// Patch areas A_i (positive).
    pub area: Vec<f64>,
    /// Emission E_i per channel (>= 0).
    pub emission: Vec<Rgb>,
    /// Reflectivity rho_i per channel, in [0, 1].
    pub reflectivity: Vec<Rgb>,
    /// The radiosity iterations start from (and shooting resumes from).
    pub initial: Vec<Rgb>,
}

impl RadiositySystem {
    /// A system starting from B = E.
    pub fn new(area: Vec<f64>, emission: Vec<Rgb>, reflectivity: Vec<Rgb>) -> RadiositySystem {
        let initial = emission.clone();
        RadiositySystem {
            area,
            emission,
            reflectivity,
            initial,
        }
    }

    /// The system of a mesh's patches, starting where the 2007 program
    /// started: B = max(radiosity attribute, emission), channel-wise.
    ///
    /// A patch wholly inside another closed body ([`Mesh::is_hidden`])
    /// takes no part: no emission, no reflection, B = 0 (it needs no row,
    /// and its light, which nothing could see, stays out of the energy
    /// balance; its area stays, unused). A patch partly inside one counts
    /// with its exposed area ([`Mesh::exposed_area`]).
    pub fn from_mesh(mesh: &Mesh) -> RadiositySystem {
        RadiositySystem::try_from_mesh(mesh).unwrap_or_else(|e| panic!("{e}"))
    }

    /// [`RadiositySystem::from_mesh`], or [`OutOfMemory`] when its vectors
    /// cannot be allocated (the memory guard counts them, so only a
    /// machine that lost memory since gets here).
    pub fn try_from_mesh(mesh: &Mesh) -> Result<RadiositySystem, OutOfMemory> {
        let p = mesh.patches();
        let hidden = |i: usize| mesh.is_hidden(crate::mesh::PatchId(i as u32));
        let unless_hidden = |i: usize, c: Rgb| if hidden(i) { Rgb::default() } else { c };
        Ok(RadiositySystem {
            area: try_collect(
                (0..p.len()).map(|i| {
                    if hidden(i) {
                        p[i].area
                    } else {
                        mesh.exposed_area(crate::mesh::PatchId(i as u32))
                    }
                }),
                "the patch areas",
            )?,
            emission: try_collect(
                (0..p.len()).map(|i| unless_hidden(i, p[i].material.emission)),
                "the emission",
            )?,
            reflectivity: try_collect(
                (0..p.len()).map(|i| unless_hidden(i, p[i].material.reflectivity)),
                "the reflectivity",
            )?,
            initial: try_collect(
                (0..p.len())
                    .map(|i| unless_hidden(i, p[i].material.radiosity.max(p[i].material.emission))),
                "the starting radiosity",
            )?,
        })
    }

    /// Number of patches.
    pub fn patch_count(&self) -> usize {
        self.area.len()
    }

    /// Checks lengths and values: areas positive and finite, emission
    /// finite and >= 0, reflectivity in [0, 1], initial radiosity finite.
    /// Reflectivity exactly 1 is legal here (methods that cannot cope say so).
    pub fn validate(&self) -> Result<(), SolveError> {
        let n = self.area.len();
        for (what, len) in [
            ("emission", self.emission.len()),
            ("reflectivity", self.reflectivity.len()),
            ("initial radiosity", self.initial.len()),
        ] {
            if len != n {
                return Err(SolveError::LengthMismatch {
                    what,
                    expected: n,
                    got: len,
                });
            }
        }
        for i in 0..n {
            let a = self.area[i];
            if !a.is_finite() || a <= 0.0 {
                return Err(SolveError::InvalidValue {
                    what: "area",
                    patch: i,
                    channel: None,
                    value: a,
                    expected: "finite and > 0",
                });
            }
            for c in 0..3 {
                let e = self.emission[i][c];
                if !e.is_finite() || e < 0.0 {
                    return Err(SolveError::InvalidValue {
                        what: "emission",
                        patch: i,
                        channel: Some(c),
                        value: e,
                        expected: "finite and >= 0",
                    });
                }
                let r = self.reflectivity[i][c];
                if !(0.0..=1.0).contains(&r) {
                    return Err(SolveError::InvalidValue {
                        what: "reflectivity",
                        patch: i,
                        channel: Some(c),
                        value: r,
                        expected: "in [0, 1]",
                    });
                }
                let b = self.initial[i][c];
                if !b.is_finite() {
                    return Err(SolveError::InvalidValue {
                        what: "initial radiosity",
                        patch: i,
                        channel: Some(c),
                        value: b,
                        expected: "finite",
                    });
                }
            }
        }
        Ok(())
    }

    /// Power emitted per channel, sum_i A_i E_i.
    pub fn emitted_power(&self) -> Rgb {
        let mut p = Rgb::BLACK;
        for (a, e) in self.area.iter().zip(&self.emission) {
            p = p + *e * *a;
        }
        p
    }

    /// Power absorbed per channel by a solution, sum_i A_i (1 - rho_i) B_i.
    pub fn absorbed_power(&self, radiosity: &[Rgb]) -> Rgb {
        let mut p = Rgb::BLACK;
        for i in 0..self.area.len().min(radiosity.len()) {
            let rho = self.reflectivity[i];
            for c in 0..3 {
                p[c] += self.area[i] * (1.0 - rho[c]) * radiosity[i][c];
            }
        }
        p
    }
}

/// What a solve is asked to do.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct SolveParams<'a> {
    /// Stop when the relative residual is at most this (default 1e-6).
    pub tolerance: f64,
    /// Give up after this many iterations (default 10 000); the solution is
    /// returned with `converged: false`.
    pub max_iterations: usize,
    /// A known solution to record the error against in the history.
    pub reference: Option<&'a [Rgb]>,
}

impl Default for SolveParams<'_> {
    fn default() -> Self {
        SolveParams {
            tolerance: 1e-6,
            max_iterations: 10_000,
            reference: None,
        }
    }
}

with_setters!(SolveParams<'a> {
    with_tolerance => tolerance: f64,
    with_max_iterations => max_iterations: usize,
    with_reference => reference: Option<&'a [Rgb]>,
});

/// One entry of the convergence history.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IterationRecord {
    /// Iterations done (progressive: shots / patches, rounded up).
    pub iteration: usize,
    /// Time since the solve started.
    pub elapsed: Duration,
    /// Relative residual of the current iterate: exact, or a rigorous upper
    /// bound where the method gets one for free (see each method).
    pub residual: f64,
    /// max |B - reference| / max |reference|, when a reference was given.
    pub error: Option<f64>,
    /// Progressive only: the ambient term to add (times rho_i) for display.
    pub ambient: Option<Rgb>,
}

/// How a solve went.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct SolveInfo {
    /// The method's name as the CLI spells it.
    pub method: &'static str,
    /// Whether the tolerance was met.
    pub converged: bool,
    /// Whether the observer asked to stop.
    pub stopped_by_observer: bool,
    /// Iterations done.
    pub iterations: usize,
    /// The residual the stopping rule judged (last history entry).
    pub residual: f64,
    /// The exact relative residual of the returned solution, measured
    /// afterwards on the rows given (for CG and progressive this also shows
    /// any non-reciprocity of the rows, which those methods average away).
    pub final_residual: f64,
    /// The convergence history, one record per iteration.
    pub history: Vec<IterationRecord>,
    /// Time the solve took.
    pub elapsed: Duration,
    /// Channels skipped because nothing emits in them (zero solution).
    pub skipped_channels: [bool; 3],
    /// Patches whose row was never read (no reflectivity; shooting: nor
    /// emission).
    pub skipped_rows: usize,
    /// Progressive: the final ambient term.
    pub ambient: Option<Rgb>,
    /// A diagnosis when the solve did not converge (e.g. reflectivity 1 in
    /// a closed scene makes the system singular).
    pub note: Option<String>,
}

/// Radiosity per patch and how it was found.
#[derive(Clone, Debug, PartialEq)]
pub struct Solution {
    /// B per patch.
    pub radiosity: Vec<Rgb>,
    /// The report.
    pub info: SolveInfo,
}

/// The progress hook: called after every iteration with its record and the
/// current radiosity; `ControlFlow::Break(())` stops the solve (the result
/// is then returned with `stopped_by_observer`).
pub type Observer<'a> = dyn FnMut(&IterationRecord, &[Rgb]) -> ControlFlow<()> + 'a;

/// What can go wrong before or during a solve.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SolveError {
    /// Per-patch arrays of different lengths.
    #[error("{what} has {got} entries for {expected} patches")]
    LengthMismatch {
        /// Which array.
        what: &'static str,
        /// Patches.
        expected: usize,
        /// Entries.
        got: usize,
    },
    /// A value out of range or not a number.
    #[error("{what} of patch {patch}{} is {value}, expected {expected}", channel_name(*channel))]
    InvalidValue {
        /// Which quantity.
        what: &'static str,
        /// The patch.
        patch: usize,
        /// The colour channel, if any.
        channel: Option<usize>,
        /// The value found.
        value: f64,
        /// What it should be.
        expected: &'static str,
    },
    /// A solver parameter out of range.
    #[error("invalid solver parameter: {0}")]
    InvalidParameter(String),
    /// The matrix layer failed (engine, row invariants).
    #[error(transparent)]
    Matrix(#[from] MatrixError),
    /// A method that needs reflectivity below 1.
    #[error("{method} needs reflectivity below 1, but patch {patch}{} has {value}; use another solver (jacobi, gauss-seidel, sor, progressive)", channel_name(Some(*channel)))]
    ReflectivityOne {
        /// The method.
        method: &'static str,
        /// The patch.
        patch: usize,
        /// The channel.
        channel: usize,
        /// The reflectivity.
        value: f64,
    },
    /// The direct solver's size limit.
    #[error("{method} solves at most {limit} patches densely, this system has {patches}; use an iterative solver")]
    TooLarge {
        /// The method.
        method: &'static str,
        /// Patches in the system.
        patches: usize,
        /// The limit.
        limit: usize,
    },
    /// The system has no unique solution.
    #[error("the radiosity system is singular in the {} channel ({reason})", ["red", "green", "blue"][*channel])]
    Singular {
        /// The channel.
        channel: usize,
        /// Why it was judged singular.
        reason: String,
    },
    /// The result is not a radiosity: a value is not finite, or negative
    /// beyond the tolerance (the system has no physical solution, as when
    /// form factors of a row sum to more than 1).
    #[error("the {method} solve gave patch {patch}{} the radiosity {value} after {iterations} iterations, which no light can have: the system has no physical solution (do form factors of a row sum to more than 1?)", channel_name(Some(*channel)))]
    NotPhysical {
        /// The method.
        method: &'static str,
        /// The first patch found with such a value.
        patch: usize,
        /// Its channel.
        channel: usize,
        /// The value.
        value: f64,
        /// Iterations done.
        iterations: usize,
    },
    /// The method broke down numerically.
    #[error("{method} broke down: {reason}")]
    Breakdown {
        /// The method.
        method: &'static str,
        /// What happened.
        reason: String,
    },
}

fn channel_name(c: Option<usize>) -> String {
    match c {
        Some(c) => format!(
            " ({} channel)",
            ["red", "green", "blue"].get(c).unwrap_or(&"?")
        ),
        None => String::new(),
    }
}

/// A radiosity solver.
pub trait Solver {
    /// The name the CLI uses (`jacobi`, `gauss-seidel`, `sor`, `cg`,
    /// `progressive`, `direct`).
    fn name(&self) -> &'static str;

    /// Which rows the method reads (for [`crate::matrix::needed_rows`]).
    fn row_use(&self) -> RowUse {
        RowUse::Gathering
    }

    /// Solves `system` with the matrix from `rows`, calling `observer`
    /// after every iteration. The system is validated before any work.
    fn solve(
        &self,
        system: &RadiositySystem,
        rows: &mut dyn RowSource,
        params: &SolveParams,
        observer: &mut Observer,
    ) -> Result<Solution, SolveError>;

    /// [`Solver::solve`] without an observer.
    fn solve_silent(
        &self,
        system: &RadiositySystem,
        rows: &mut dyn RowSource,
        params: &SolveParams,
    ) -> Result<Solution, SolveError> {
        self.solve(system, rows, params, &mut |_, _| ControlFlow::Continue(()))
    }
}

/// The solver the CLI names, with default settings (`jacobi`,
/// `gauss-seidel`, `sor`, `cg`, `progressive`, `direct`).
pub fn solver_by_name(name: &str) -> Result<Box<dyn Solver>, SolveError> {
    Ok(match name {
        "jacobi" => Box::new(Jacobi::default()),
        "gauss-seidel" | "gs" => Box::new(GaussSeidel),
        "sor" => Box::new(Sor::default()),
        "cg" => Box::new(ConjugateGradient),
        "progressive" => Box::new(Progressive::default()),
        "direct" => Box::new(Direct::default()),
        other => {
            return Err(SolveError::InvalidParameter(format!(
                "unknown solver {other:?} (expected one of {})",
                SOLVER_NAMES.join(", ")
            )))
        }
    })
}

/// Every solver name [`solver_by_name`] accepts.
pub const SOLVER_NAMES: [&str; 6] = [
    "jacobi",
    "gauss-seidel",
    "sor",
    "cg",
    "progressive",
    "direct",
];

/// Every method with its default settings, in the order of
/// [`SOLVER_NAMES`] (for comparisons, tests and benchmarks).
pub fn every_solver() -> Vec<Box<dyn Solver>> {
    SOLVER_NAMES
        .iter()
        .map(|name| solver_by_name(name).expect("every listed name is a solver"))
        .collect()
}

/// What every method derives from the system before iterating.
pub(crate) struct Prepared {
    /// Channels with emission somewhere.
    pub active: [bool; 3],
    /// 1 / max_i E_i per active channel, 0 for inactive ones.
    pub inv_max_e: [f64; 3],
    /// Patches that reflect in some active channel: their rows are read.
    pub reflects: Vec<bool>,
    /// Number of patches not reflecting.
    pub skipped_rows: usize,
}

impl Prepared {
    pub(crate) fn new(
        system: &RadiositySystem,
        rows: &dyn RowSource,
        params: &SolveParams,
    ) -> Result<Prepared, SolveError> {
        system.validate()?;
        let n = system.patch_count();
        if rows.patch_count() != n {
            return Err(SolveError::LengthMismatch {
                what: "form-factor matrix",
                expected: n,
                got: rows.patch_count(),
            });
        }
        if !params.tolerance.is_finite() || params.tolerance <= 0.0 {
            return Err(SolveError::InvalidParameter(format!(
                "tolerance must be finite and > 0, got {}",
                params.tolerance
            )));
        }
        if let Some(r) = params.reference {
            if r.len() != n {
                return Err(SolveError::LengthMismatch {
                    what: "reference solution",
                    expected: n,
                    got: r.len(),
                });
            }
        }
        let mut max_e = [0.0f64; 3];
        for e in &system.emission {
            for c in 0..3 {
                max_e[c] = max_e[c].max(e[c]);
            }
        }
        let active = [max_e[0] > 0.0, max_e[1] > 0.0, max_e[2] > 0.0];
        let inv_max_e = [0, 1, 2].map(|c| if active[c] { 1.0 / max_e[c] } else { 0.0 });
        let reflects: Vec<bool> = system
            .reflectivity
            .iter()
            .map(|r| (0..3).any(|c| active[c] && r[c] > 0.0))
            .collect();
        let skipped_rows = reflects.iter().filter(|&&r| !r).count();
        Ok(Prepared {
            active,
            inv_max_e,
            reflects,
            skipped_rows,
        })
    }

    /// The starting vector: `initial` on reflecting patches, E on the
    /// others, 0 in channels without emission.
    pub(crate) fn start(&self, system: &RadiositySystem) -> Vec<Rgb> {
        (0..system.patch_count())
            .map(|i| {
                let mut b = if self.reflects[i] {
                    system.initial[i]
                } else {
                    system.emission[i]
                };
                for c in 0..3 {
                    if !self.active[c] {
                        b[c] = 0.0;
                    } else if system.reflectivity[i][c] == 0.0 {
                        b[c] = system.emission[i][c];
                    }
                }
                b
            })
            .collect()
    }

    /// Largest of `|v_c| / max E_c` over active channels (NaN when any
    /// active component is NaN).
    #[inline]
    pub(crate) fn norm(&self, v: [f64; 3]) -> f64 {
        let mut m = 0.0f64;
        for c in 0..3 {
            if self.active[c] {
                m = max_or_nan(m, v[c].abs() * self.inv_max_e[c]);
            }
        }
        m
    }

    /// The exact relative residual of `b` on the given rows (one pass;
    /// parallel on an assembled matrix).
    pub(crate) fn residual(
        &self,
        system: &RadiositySystem,
        rows: &mut dyn RowSource,
        b: &[Rgb],
    ) -> Result<f64, SolveError> {
        let n = system.patch_count();
        let one = |i: usize, g: Rgb| -> f64 {
            let e = system.emission[i];
            let rho = system.reflectivity[i];
            let mut r = [0.0; 3];
            for c in 0..3 {
                if self.active[c] {
                    r[c] = e[c] + rho[c] * g[c] - b[i][c];
                }
            }
            self.norm(r)
        };
        if let Some(csr) = rows.as_csr() {
            return Ok((0..n)
                .into_par_iter()
                .with_min_len(256)
                .map(|i| {
                    let g = if self.reflects[i] {
                        csr.row_view(i).gather(b)
                    } else {
                        Rgb::BLACK
                    };
                    one(i, g)
                })
                .reduce(|| 0.0, max_or_nan));
        }
        let mut prefetch = Prefetcher::new(&self.reflects);
        let mut worst = 0.0f64;
        for i in 0..n {
            let g = if self.reflects[i] {
                prefetch.row(rows, i)?.gather(b)
            } else {
                Rgb::BLACK
            };
            worst = max_or_nan(worst, one(i, g));
        }
        Ok(worst)
    }

    /// A note for a solve that did not converge: reflectivity 1 somewhere
    /// makes a closed system singular.
    pub(crate) fn non_convergence_note(&self, system: &RadiositySystem) -> Option<String> {
        for (i, rho) in system.reflectivity.iter().enumerate() {
            for c in 0..3 {
                if self.active[c] && rho[c] >= 1.0 {
                    return Some(format!(
                        "patch {i} has reflectivity 1{}: in a closed scene the system is singular (no energy leaves it) and no method converges",
                        channel_name(Some(c))
                    ));
                }
            }
        }
        None
    }
}

/// The larger of two values, NaN when either is NaN. `f64::max` returns
/// the other operand of a NaN, which would let a diverged iterate's NaN
/// residual pass for 0 and the stopping rule call it converged; every
/// residual and bound of the solvers is reduced with this instead.
#[inline]
pub(crate) fn max_or_nan(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

/// The solution a method returns, checked: every value finite, none
/// negative beyond `tolerance * max E` of its channel (rounding in the
/// iterations; those are set to 0, so that the result is a radiosity the
/// reader accepts). Anything else is [`SolveError::NotPhysical`]: a result
/// is never returned, written or reported with such a value.
pub(crate) fn checked_solution(
    prep: &Prepared,
    params: &SolveParams,
    mut radiosity: Vec<Rgb>,
    info: SolveInfo,
) -> Result<Solution, SolveError> {
    for (i, b) in radiosity.iter_mut().enumerate() {
        for c in 0..3 {
            let v = b[c];
            let slack = if prep.inv_max_e[c] > 0.0 {
                params.tolerance / prep.inv_max_e[c]
            } else {
                0.0
            };
            if !v.is_finite() || v < -slack {
                return Err(SolveError::NotPhysical {
                    method: info.method,
                    patch: i,
                    channel: c,
                    value: v,
                    iterations: info.iterations,
                });
            }
            if v < 0.0 {
                b[c] = 0.0;
            }
        }
    }
    Ok(Solution { radiosity, info })
}

/// Reads rows ahead of a sequential sweep over a row source that is not an
/// assembled matrix: the next needed rows, a block at a time, through
/// [`RowSource::read_block`] (which the patch cache decodes side by side),
/// then hands them out one by one. The rows are the values `row` gives,
/// so the sweep computes exactly what it would row by row. On an
/// assembled matrix it reads rows in place.
pub(crate) struct Prefetcher<'a> {
    needed: &'a [bool],
    ids: Vec<u32>,
    block: RowBlock,
    pos: usize,
}

/// Rows read ahead at once in a sweep (a patch cache cuts them into its
/// engine batches for misses).
const PREFETCH_BATCH: usize = 128;

impl<'a> Prefetcher<'a> {
    pub(crate) fn new(needed: &'a [bool]) -> Prefetcher<'a> {
        Prefetcher {
            needed,
            ids: Vec::with_capacity(PREFETCH_BATCH),
            block: RowBlock::default(),
            pos: 0,
        }
    }

    /// Restarts for a new sweep.
    pub(crate) fn reset(&mut self) {
        self.block.clear();
        self.pos = 0;
    }

    /// Row `i` (increasing within a sweep).
    #[inline]
    pub(crate) fn row<'r>(
        &'r mut self,
        rows: &'r mut dyn RowSource,
        i: usize,
    ) -> Result<RowView<'r>, MatrixError> {
        if rows.as_csr().is_some() {
            return rows.row(i);
        }
        if !(self.pos < self.block.len() && self.block.row_index(self.pos) == i) {
            self.ids.clear();
            self.ids.push(i as u32);
            let mut k = i + 1;
            while k < self.needed.len() && self.ids.len() < PREFETCH_BATCH {
                if self.needed[k] {
                    self.ids.push(k as u32);
                }
                k += 1;
            }
            rows.read_block(&self.ids, &mut self.block)?;
            self.pos = 0;
        }
        let k = self.pos;
        self.pos += 1;
        Ok(self.block.view(k))
    }
}

/// Records iterations, measures errors against a reference and calls the
/// observer.
pub(crate) struct Recorder<'o, 'p> {
    start: Instant,
    history: Vec<IterationRecord>,
    reference: Option<&'p [Rgb]>,
    inv_max_ref: [f64; 3],
    observer: &'o mut Observer<'o>,
    stopped: bool,
}

impl<'o, 'p> Recorder<'o, 'p> {
    pub(crate) fn new(params: &SolveParams<'p>, observer: &'o mut Observer<'o>) -> Self {
        let mut inv_max_ref = [0.0; 3];
        if let Some(r) = params.reference {
            let mut m = [0.0f64; 3];
            for b in r {
                for c in 0..3 {
                    m[c] = m[c].max(b[c].abs());
                }
            }
            inv_max_ref = m.map(|m| if m > 0.0 { 1.0 / m } else { 0.0 });
        }
        Recorder {
            start: Instant::now(),
            history: Vec::with_capacity(params.max_iterations.clamp(1, 1 << 16) + 1),
            reference: params.reference,
            inv_max_ref,
            observer,
            stopped: false,
        }
    }

    /// Records one iteration; returns true when the observer asked to stop.
    pub(crate) fn record(
        &mut self,
        iteration: usize,
        residual: f64,
        b: &[Rgb],
        ambient: Option<Rgb>,
    ) -> bool {
        let error = self.reference.map(|r| {
            let mut worst = 0.0f64;
            for (x, y) in b.iter().zip(r) {
                for c in 0..3 {
                    worst = worst.max((x[c] - y[c]).abs() * self.inv_max_ref[c]);
                }
            }
            worst
        });
        let rec = IterationRecord {
            iteration,
            elapsed: self.start.elapsed(),
            residual,
            error,
            ambient,
        };
        self.history.push(rec);
        if (self.observer)(&rec, b).is_break() {
            self.stopped = true;
        }
        // A residual that is no longer a number (or infinite) never comes
        // back: the iterate has diverged, and iterating on is wasted.
        self.stopped || !residual.is_finite()
    }

    /// The finished report.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn finish(
        self,
        method: &'static str,
        prep: &Prepared,
        system: &RadiositySystem,
        converged: bool,
        final_residual: f64,
        ambient: Option<Rgb>,
    ) -> SolveInfo {
        let last = self.history.last().copied();
        SolveInfo {
            method,
            converged,
            stopped_by_observer: self.stopped,
            iterations: last.map_or(0, |r| r.iteration),
            residual: last.map_or(final_residual, |r| r.residual),
            final_residual,
            history: self.history,
            elapsed: self.start.elapsed(),
            skipped_channels: prep.active.map(|a| !a),
            skipped_rows: prep.skipped_rows,
            ambient,
            note: if converged {
                None
            } else {
                prep.non_convergence_note(system)
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{divide, PatchId};
    use crate::scene::shapes::axis_box;
    use crate::scene::{Material, Scene};
    use glam::DVec3;

    #[test]
    fn hidden_patches_take_no_part_and_partly_hidden_ones_count_their_exposed_area() {
        // An emitting box standing on the floor of a closed room, off the
        // grid of the floor's patches: its bottom is hidden (and must not
        // emit into the balance), the floor under it too, and floor patches
        // along its edges are partly hidden.
        let glowing = Material {
            emission: Rgb([1.0, 1.0, 1.0]),
            reflectivity: Rgb([0.5, 0.5, 0.5]),
            ..Material::default()
        };
        let grey = Material {
            reflectivity: Rgb([0.5, 0.5, 0.5]),
            ..Material::default()
        };
        let scene = Scene {
            entities: vec![
                axis_box("room", DVec3::ZERO, DVec3::splat(4.0), true, grey),
                axis_box(
                    "box",
                    DVec3::new(1.1, 0.0, 0.95),
                    DVec3::new(2.1, 1.0, 1.95),
                    false,
                    glowing,
                ),
            ],
            ..Scene::default()
        };
        let mesh = divide(&scene, 0.05).unwrap();
        let system = RadiositySystem::from_mesh(&mesh);
        let (hidden, partial) = mesh.hidden_and_partial_counts();
        assert!(hidden > 0 && partial > 0);
        let mut emitted = 0.0;
        for i in 0..mesh.patch_count() {
            let id = PatchId(i as u32);
            let patch = &mesh.patches()[i];
            if mesh.is_hidden(id) {
                assert!(system.emission[i].is_black() && system.reflectivity[i].is_black());
                assert!(system.initial[i].is_black());
            } else {
                assert_eq!(system.area[i], mesh.exposed_area(id));
                assert_eq!(system.emission[i], patch.material.emission);
                emitted += system.area[i] * system.emission[i].0[0];
            }
        }
        // Five faces of the unit box emit; the bottom, on the floor, does not.
        assert!((emitted - 5.0).abs() < 1e-9, "emitted power {emitted}");
        system.validate().unwrap();
    }
}
