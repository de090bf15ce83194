//! Building scenes in code (to be written).

/// Builds a [`super::Scene`] by instantiating objects under transforms.
#[derive(Debug, Default)]
pub struct SceneBuilder {}
