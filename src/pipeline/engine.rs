//! Choosing the form-factor engine: `Auto` takes the GPU hemicube engine
//! when wgpu finds an adapter and falls back to the CPU reference engine
//! (with a notice saying why) when it finds none; `Gpu` and `Cpu` force
//! one. Options that the chosen engine does not use are named in a notice,
//! never ignored silently.

use super::{Observer, PipelineError};
use crate::formfactor::cpu::{CpuParams, CpuReferenceEngine};
use crate::formfactor::gpu::{GpuHemicubeEngine, HemicubeParams};
use crate::formfactor::near_field::{
    NearFieldEngine, NearFieldParams, DEFAULT_BUDGET, DEFAULT_MIN_PRIORITY, DEFAULT_REACH,
};
use crate::formfactor::FormFactorEngine;
use crate::gpu::GpuContext;
use crate::mesh::Mesh;
use std::sync::Arc;

/// Which engine computes the form factors.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub enum EngineChoice {
    /// The GPU hemicube engine when an adapter exists, else the CPU engine.
    #[default]
    Auto,
    /// The GPU hemicube engine (an error without an adapter).
    Gpu,
    /// The exact CPU reference engine (analytic factors, ray-cast visibility).
    Cpu,
}

/// How the engine is chosen and set up.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct EngineOptions {
    /// Which engine.
    pub choice: EngineChoice,
    /// Hemicube resolution (GPU engine); `None` takes
    /// [`HemicubeParams::default`]'s.
    pub resolution: Option<u32>,
    /// Normalize the delta form-factor table to sum 1 (GPU engine).
    pub normalize: bool,
    /// GPU engine: senders nearer than this many receiver radii get the
    /// CPU engine's area-integrated factor (0: hemicube rows as they are).
    pub near_field: f64,
    /// GPU engine: the most a row's near pairs may cost
    /// ([`NearFieldParams::budget`]).
    pub near_field_budget: usize,
    /// GPU engine: the least priority of a corrected near pair
    /// ([`NearFieldParams::min_priority`]).
    pub near_field_min_priority: f64,
    /// CPU engine: [`CpuParams::reference`] (partly hidden and near pairs
    /// refined to an absolute tolerance, rows closed within 1e-5) instead
    /// of the defaults, at many times the cost where much is partly
    /// hidden.
    pub cpu_reference: bool,
}

impl Default for EngineOptions {
    fn default() -> Self {
        EngineOptions {
            choice: EngineChoice::Auto,
            resolution: None,
            normalize: true,
            near_field: DEFAULT_REACH,
            near_field_budget: DEFAULT_BUDGET,
            near_field_min_priority: DEFAULT_MIN_PRIORITY,
            cpu_reference: false,
        }
    }
}

with_setters!(EngineOptions {
    with_choice => choice: EngineChoice,
    with_resolution => resolution: Option<u32>,
    with_normalize => normalize: bool,
    with_near_field => near_field: f64,
    with_near_field_budget => near_field_budget: usize,
    with_near_field_min_priority => near_field_min_priority: f64,
    with_cpu_reference => cpu_reference: bool,
});

/// The default hemicube resolution, in pixels across the top face.
pub fn default_resolution() -> u32 {
    HemicubeParams::default().resolution
}

/// Builds the engine `options` ask for over `mesh`, telling `observer`
/// which one it is and which options it does not use.
pub fn make_engine(
    mesh: Arc<Mesh>,
    options: &EngineOptions,
    observer: &mut dyn Observer,
) -> Result<Box<dyn FormFactorEngine>, PipelineError> {
    if options.choice == EngineChoice::Cpu {
        return cpu_engine(mesh, options, observer);
    }
    let context = match GpuContext::new() {
        Ok(context) => Arc::new(context),
        Err(e) if options.choice == EngineChoice::Auto => {
            observer.notice(&format!(
                "no GPU adapter ({}); using the CPU reference engine",
                crate::error::chain(&e)
            ));
            return cpu_engine(mesh, options, observer);
        }
        Err(e) => return Err(PipelineError::Engine(e.into())),
    };
    if options.cpu_reference {
        observer.notice(
            "--cpu-reference applies to the CPU engine (and to --estimate-error's rows) only",
        );
    }
    let summary = context.adapter_summary();
    let mut params = HemicubeParams {
        normalize: options.normalize,
        ..HemicubeParams::default()
    };
    if let Some(r) = options.resolution {
        params.resolution = r;
    }
    observer.notice(&format!(
        "GPU hemicubes at {} pixels on {} ({}{})",
        params.resolution,
        summary.name,
        summary.backend,
        if summary.is_software {
            ", software adapter"
        } else {
            ""
        }
    ));
    let near = NearFieldParams::default()
        .with_reach(options.near_field)
        .with_budget(options.near_field_budget)
        .with_min_priority(options.near_field_min_priority);
    near.validate().map_err(PipelineError::Engine)?;
    let engine =
        GpuHemicubeEngine::new(context, mesh.clone(), params).map_err(PipelineError::Engine)?;
    if near.reach == 0.0 {
        return Ok(Box::new(engine));
    }
    observer.notice(&format!(
        "near field: senders within {} receiver radii from the CPU engine",
        near.reach
    ));
    let engine =
        NearFieldEngine::new(Box::new(engine), mesh, near).map_err(PipelineError::Engine)?;
    Ok(Box::new(engine))
}

fn cpu_engine(
    mesh: Arc<Mesh>,
    options: &EngineOptions,
    observer: &mut dyn Observer,
) -> Result<Box<dyn FormFactorEngine>, PipelineError> {
    if options.resolution.is_some() {
        observer.notice("--resolution applies to the GPU engine only; ignored");
    }
    if !options.normalize {
        observer.notice("--no-normalize applies to the GPU engine only; ignored");
    }
    if options.near_field != DEFAULT_REACH
        || options.near_field_budget != DEFAULT_BUDGET
        || options.near_field_min_priority != DEFAULT_MIN_PRIORITY
    {
        observer.notice("--near-field and its budget apply to the GPU engine only; ignored");
    }
    let params = if options.cpu_reference {
        observer.notice("CPU engine at its reference settings (CpuParams::reference)");
        CpuParams::reference()
    } else {
        CpuParams::default()
    };
    params.validate().map_err(PipelineError::Engine)?;
    Ok(Box::new(CpuReferenceEngine::new(mesh, params)))
}
