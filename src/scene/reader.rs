//! The RRV XML reader (to be written): turns a scene file into a [`Scene`].

use super::Scene;
use std::path::{Path, PathBuf};

/// Everything that can be wrong with a scene file.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// Loads a scene file.
pub fn load_scene(path: &Path) -> Result<Scene, SceneError> {
    let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_scene(&text, path)
}

/// Parses scene text; `origin` names the file in errors and resolves `file=`.
pub fn parse_scene(_text: &str, _origin: &Path) -> Result<Scene, SceneError> {
    todo!("RRV XML reader")
}
