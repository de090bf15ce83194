//! Choosing a form-factor engine from the command line: `--engine auto`
//! uses the GPU hemicube engine when wgpu finds an adapter (and says which),
//! otherwise the CPU reference engine, with a message; `gpu` and `cpu` force
//! one. Shared by `form-factors`, `compute` and `compare`.

use super::{bad_input, failure, Failure};
use clap::{Args, ValueEnum};
use rrv::formfactor::cpu::{CpuParams, CpuReferenceEngine};
use rrv::formfactor::gpu::{GpuHemicubeEngine, HemicubeParams};
use rrv::formfactor::near_field::{NearFieldEngine, NearFieldParams};
use rrv::formfactor::FormFactorEngine;
use rrv::gpu::GpuContext;
use rrv::mesh::Mesh;
use std::sync::Arc;

/// Which engine computes the form factors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum EngineChoice {
    /// The GPU hemicube engine when an adapter exists, else the CPU engine.
    Auto,
    /// The GPU hemicube engine (fails without an adapter).
    Gpu,
    /// The exact CPU reference engine (analytic factors, ray-cast visibility).
    Cpu,
}

/// Engine options shared by the commands that compute form factors.
#[derive(Debug, Clone, Args)]
pub struct EngineArgs {
    /// Form-factor engine.
    #[arg(long, value_enum, default_value_t = EngineChoice::Auto)]
    pub engine: EngineChoice,
    /// Hemicube resolution: pixels across the top face (GPU engine).
    #[arg(long, value_parser = clap::value_parser!(u32).range(8..=4096))]
    pub resolution: Option<u32>,
    /// Keep the raw delta form-factor table instead of normalizing it to sum 1.
    #[arg(long)]
    pub no_normalize: bool,
    /// GPU engine: senders nearer than this many receiver radii get the
    /// CPU engine's area-integrated factor instead of the hemicube's point
    /// factor (0: hemicube rows as they are).
    #[arg(long, value_name = "RADII", default_value_t = NEAR_FIELD_DEFAULT)]
    pub near_field: f64,
}

const NEAR_FIELD_DEFAULT: f64 = rrv::formfactor::near_field::DEFAULT_REACH;

/// Builds the engine the arguments ask for, printing which one it is
/// unless `quiet`.
pub fn make_engine(
    mesh: Arc<Mesh>,
    args: &EngineArgs,
    quiet: bool,
) -> Result<Box<dyn FormFactorEngine>, Failure> {
    let say = |line: String| {
        if !quiet {
            eprintln!("rrv: {line}");
        }
    };
    if args.engine == EngineChoice::Cpu {
        if args.resolution.is_some() {
            say("--resolution applies to the GPU engine only; ignored".into());
        }
        if args.near_field != NEAR_FIELD_DEFAULT {
            say("--near-field applies to the GPU engine only; ignored".into());
        }
        return Ok(Box::new(cpu_engine(mesh)?));
    }
    let context = match GpuContext::new() {
        Ok(context) => Arc::new(context),
        Err(e) if args.engine == EngineChoice::Auto => {
            say(format!(
                "no GPU adapter ({e}); using the CPU reference engine"
            ));
            return Ok(Box::new(cpu_engine(mesh)?));
        }
        Err(e) => return Err(failure(anyhow::Error::new(e).context("--engine gpu"))),
    };
    let summary = context.adapter_summary();
    let mut params = HemicubeParams {
        normalize: !args.no_normalize,
        ..HemicubeParams::default()
    };
    if let Some(r) = args.resolution {
        params.resolution = r;
    }
    say(format!(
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
    let near = NearFieldParams::with_reach(args.near_field);
    near.validate().map_err(bad_input)?;
    let engine = GpuHemicubeEngine::new(context, mesh.clone(), params).map_err(bad_input)?;
    if near.reach == 0.0 {
        return Ok(Box::new(engine));
    }
    say(format!(
        "near field: senders within {} receiver radii from the CPU engine",
        near.reach
    ));
    let engine = NearFieldEngine::new(Box::new(engine), mesh, near).map_err(bad_input)?;
    Ok(Box::new(engine))
}

fn cpu_engine(mesh: Arc<Mesh>) -> Result<CpuReferenceEngine, Failure> {
    let params = CpuParams::default();
    params.validate().map_err(bad_input)?;
    Ok(CpuReferenceEngine::new(mesh, params))
}
