//! Shared wgpu set-up (to be written).
