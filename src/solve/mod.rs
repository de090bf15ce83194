//! Solvers (to be written).
