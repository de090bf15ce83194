//! Sparse rows, the patch cache and CSR assembly (to be written).
