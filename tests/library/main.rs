//! The library without a GPU: the scene reader and its errors, the CPU
//! reference engine, the patch cache, the solvers, vertex colours and the
//! exporters' round trips, and the OBJ and glTF importers.

#[path = "../common/mod.rs"]
mod common;

mod cpu_form_factors;
mod export_roundtrip;
mod import;
mod patch_cache;
mod scene_errors;
mod scene_reader;
mod solvers;
mod vertex_colors;
