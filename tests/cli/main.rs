//! The `rrv` binary end to end: `compute` (killed and resumed runs, saved
//! matrices, bad input), `compare`, the pipeline shared with the library and
//! the compute example, outputs (modes kept, pipes, signals, snapshot
//! numbering), exit statuses, the files a scene may read. One binary, so
//! the integration tests link wgpu, winit and plotters three times instead
//! of seventeen.

#[path = "../common/mod.rs"]
mod common;

mod cache;
mod compare;
mod compute;
mod import;
mod memory;
mod outputs;
mod pipeline;
mod scene_files;
