//! The engine options shared by `form-factors`, `compute` and `compare`:
//! `--engine auto|gpu|cpu`, `--resolution`, `--no-normalize`. Choosing
//! and building the engine (and the GPU to CPU fallback) is the library's
//! ([`rrv::pipeline::make_engine`]).

use clap::builder::TypedValueParser as _;
use clap::{Args, ValueEnum};
use rrv::pipeline::{default_resolution, EngineChoice as Choice, EngineOptions};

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

fn resolution_help() -> String {
    format!(
        "Hemicube resolution: pixels across the top face (GPU engine) [default: {}]",
        default_resolution()
    )
}

/// Engine options shared by the commands that compute form factors.
#[derive(Debug, Clone, Args)]
pub struct EngineArgs {
    /// Form-factor engine.
    #[arg(long, value_enum, default_value_t = EngineChoice::Auto)]
    pub engine: EngineChoice,
    #[arg(long, help = resolution_help(), value_parser = clap::value_parser!(u32).range(8..=4096))]
    pub resolution: Option<u32>,
    /// Keep the raw delta form-factor table instead of normalizing it to
    /// sum 1 (GPU engine).
    #[arg(long)]
    pub no_normalize: bool,
    /// GPU engine: senders nearer than this many receiver radii get the
    /// CPU engine's area-integrated factor instead of the hemicube's point
    /// factor (0: hemicube rows as they are).
    #[arg(long, value_name = "RADII", default_value_t = rrv::formfactor::near_field::DEFAULT_REACH)]
    pub near_field: f64,
    /// GPU engine: the most a row's near pairs may cost, in pairs the
    /// hemicube saw whole (4 for one it saw partly hidden); the pairs of
    /// highest priority are kept.
    #[arg(long, value_name = "PAIRS", default_value_t = rrv::formfactor::near_field::DEFAULT_BUDGET,
          value_parser = clap::value_parser!(u64).range(1..=1_000_000).map(|v| v as usize))]
    pub near_field_budget: usize,
    /// GPU engine: a near pair is corrected when its priority (unoccluded
    /// factor times (radius / distance)^2, an estimate of the hemicube's
    /// error on it) reaches this; 0 corrects every near pair.
    #[arg(long, value_name = "P", default_value_t = rrv::formfactor::near_field::DEFAULT_MIN_PRIORITY)]
    pub near_field_min_priority: f64,
    /// CPU engine: the accuracy tests' reference settings (every partly
    /// hidden and near pair refined to 1e-7 on its factor; rows of closed
    /// scenes sum to 1 within 1e-5) at many times the default's cost.
    #[arg(long)]
    pub cpu_reference: bool,
}

impl EngineArgs {
    /// The library's engine options.
    pub fn options(&self) -> EngineOptions {
        let mut options = EngineOptions::default();
        options.choice = match self.engine {
            EngineChoice::Auto => Choice::Auto,
            EngineChoice::Gpu => Choice::Gpu,
            EngineChoice::Cpu => Choice::Cpu,
        };
        options.resolution = self.resolution;
        options.normalize = !self.no_normalize;
        options.near_field = self.near_field;
        options.near_field_budget = self.near_field_budget;
        options.near_field_min_priority = self.near_field_min_priority;
        options.cpu_reference = self.cpu_reference;
        options
    }
}
