//! The writer of computed scenes (to be written).

use super::{Scene, SceneError};
use std::path::Path;

/// Writes `scene` in the 2007 computed format to `path`, atomically.
pub fn write_computed(_path: &Path, _scene: &Scene) -> Result<(), SceneError> {
    todo!("writer")
}

/// Writes `scene` in the 2007 computed format to `out`.
pub fn write_computed_to(_out: &mut dyn std::io::Write, _scene: &Scene) -> std::io::Result<()> {
    todo!("writer")
}
