//! rrv: a diffuse radiosity renderer.
//!
//! The crate reads scenes in the RRV XML format of the 2007 C++/OpenGL
//! program (`scene`), cuts their surfaces into patches (`mesh`), computes
//! form factors with GPU hemicubes or an exact CPU reference (`formfactor`,
//! on the wgpu set-up of `gpu`), keeps the rows in a size-prioritized cache
//! and assembles a sparse matrix (`matrix`), solves the radiosity system
//! (`solve`), and shows and exports the result (`render`, `export`).
//! `pipeline` runs the whole computation as one call (what `rrv compute`
//! does), and `error` says of every error whether the input or the
//! environment is at fault. Each module depends only on those before it
//! in that order; `atomic_file`, `srgb`, `units` and `memory` (what a run
//! may allocate, and allocation that fails as an error) are leaves below
//! them all, and `tests/library/architecture.rs` checks the order (see
//! `docs/ARCHITECTURE.md`).

#![warn(missing_docs)]

#[macro_use]
mod builder;

pub mod atomic_file;
pub mod error;
pub mod export;
pub mod formfactor;
pub mod gpu;
pub mod hierarchical;
pub mod matrix;
pub mod memory;
pub mod mesh;
pub mod pipeline;
pub mod render;
pub mod scene;
pub mod solve;
pub mod srgb;
pub mod study;
pub mod units;
