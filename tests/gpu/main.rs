//! Tests that draw on a GPU adapter (Mesa's llvmpipe in CI; without an
//! adapter they fail under CI and skip, saying so, elsewhere): hemicube form
//! factors, the engines' agreement, furnaces, the Cornell box's solvers, the
//! 2007 program's scenes, offscreen pictures and the window viewer.

#[path = "../common/mod.rs"]
mod common;

mod compat_2007;
mod cornell_solvers;
mod engines_agree;
mod error_estimate;
mod furnace;
mod gpu_form_factors;
mod render;
mod viewer;
