//! rrv: a diffuse radiosity renderer.
//!
//! The crate reads scenes in the RRV XML format of the 2007 C++/OpenGL
//! program (`scene`), cuts their surfaces into patches (`mesh`), computes
//! form factors with GPU hemicubes or an exact CPU reference (`formfactor`,
//! `gpu`), keeps the rows in a size-prioritized cache and assembles a sparse
//! matrix (`matrix`), and solves the radiosity system (`solve`). The module
//! order is the order of dependence: a module may use the ones above it in
//! this list, never the ones below (see `docs/ARCHITECTURE.md`).

pub mod export;
pub mod formfactor;
pub mod gpu;
pub mod matrix;
pub mod mesh;
pub mod scene;
pub mod solve;
pub mod study;
