//! The hierarchical method as a pipeline entry: the same preparation as
//! the matrix method ([`super::prepare`]: scene, cut at `--divide`,
//! values checked, `--resume`), then [`crate::hierarchical::solve`]
//! instead of form factors and a solver, and a report whose lit scene is
//! the mesh's patches with their radiosity, so the writers, `render`,
//! `export` and `view` read it as they read the matrix method's output.

use super::{
    available_memory, prepare_for, prepare_scene_for, EnergyBalance, Observer, Options,
    PipelineError, Prepared, Workload,
};
use crate::hierarchical::{HierarchicalParams, HierarchicalSolution};
use crate::scene::Scene;
use crate::solve::IterationRecord;
use std::path::Path;
use std::time::{Duration, Instant};

/// How the radiosity equation is discretized and solved.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub enum Algorithm {
    /// A form factor per pair of patches, a sparse matrix, a solver
    /// ([`super::Method`]).
    #[default]
    Matrix,
    /// Links between nodes of a hierarchy ([`crate::hierarchical`]).
    Hierarchical,
}

/// Everything [`compute_hierarchical`] found.
#[non_exhaustive]
pub struct HierarchicalReport {
    /// The scene, its patches and the system.
    pub prepared: Prepared,
    /// Radiosity per patch and the solver's report.
    pub solution: HierarchicalSolution,
    /// Emitted, absorbed and escaped power.
    pub balance: EnergyBalance,
    /// Loading and cutting.
    pub prepare_time: Duration,
}

impl HierarchicalReport {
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

/// The hierarchical method for the scene at `path`. `options` gives the
/// divide (the finest elements), `resume`, `tolerance` and
/// `max_iterations` (they override `params`'); the form-factor and solver
/// options do not apply. Without a memory budget in `params`, half the
/// memory available is the budget.
pub fn compute_hierarchical(
    path: &Path,
    options: &Options,
    params: &HierarchicalParams,
    observer: &mut dyn Observer,
) -> Result<HierarchicalReport, PipelineError> {
    let params = checked(options, params)?;
    let start = Instant::now();
    let prepared = prepare_for(path, options, observer, Workload::Hierarchical)?;
    finish(prepared, start, &params, observer)
}

/// [`compute_hierarchical`] for a scene built in code (`name` stands for
/// its path in messages).
pub fn compute_hierarchical_scene(
    name: &Path,
    scene: Scene,
    options: &Options,
    params: &HierarchicalParams,
    observer: &mut dyn Observer,
) -> Result<HierarchicalReport, PipelineError> {
    let params = checked(options, params)?;
    let start = Instant::now();
    let prepared = prepare_scene_for(name, scene, options, Workload::Hierarchical)?;
    observer.prepared(&prepared);
    finish(prepared, start, &params, observer)
}

fn checked(
    options: &Options,
    params: &HierarchicalParams,
) -> Result<HierarchicalParams, PipelineError> {
    let mut params = params.clone();
    params.tolerance = options.tolerance;
    params.max_iterations = options.max_iterations;
    if params.memory_budget_bytes.is_none() {
        params.memory_budget_bytes = available_memory().map(|b| (b / 2) as usize);
    }
    params.validate().map_err(PipelineError::Hierarchical)?;
    Ok(params)
}

fn finish(
    prepared: Prepared,
    start: Instant,
    params: &HierarchicalParams,
    observer: &mut dyn Observer,
) -> Result<HierarchicalReport, PipelineError> {
    let prepare_time = start.elapsed();
    let solution = crate::hierarchical::solve(
        &prepared.mesh,
        &prepared.system,
        prepared.closed,
        params,
        &mut |sweep| {
            let record = IterationRecord {
                iteration: sweep.iteration,
                elapsed: sweep.elapsed,
                residual: sweep.residual,
                error: None,
                ambient: None,
            };
            observer.iteration(&record, sweep.radiosity)
        },
    )
    .map_err(PipelineError::Hierarchical)?;
    let balance = EnergyBalance {
        emitted: solution.emitted,
        absorbed: solution.absorbed,
        escaped: solution.escaped,
        unaccounted: 0,
    };
    Ok(HierarchicalReport {
        prepared,
        solution,
        balance,
        prepare_time,
    })
}
