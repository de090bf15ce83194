//! The library without a GPU: the scene reader and its errors, the files
//! a scene may read (and the instancing bound), the CPU reference engine,
//! the form-factor row's constructor, the patch cache, the solvers,
//! hierarchical radiosity, vertex colours, the exporters' round trips,
//! the OBJ and glTF importers, and a seeded mutation fuzz of every reader
//! of outside input (`fuzz_readers`).

#[path = "../common/mod.rs"]
mod common;

mod architecture;
mod cache_tiers;
mod cpu_form_factors;
mod export_roundtrip;
mod form_factor_row;
mod fuzz_readers;
mod hierarchical;
mod import;
mod patch_cache;
mod scene_errors;
mod scene_files;
mod scene_reader;
mod solvers;
mod vertex_colors;
