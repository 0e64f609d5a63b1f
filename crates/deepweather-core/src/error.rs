//! Error types of setup and I/O. `Simulation::step` itself cannot fail.

use thiserror::Error;

/// A problem with a scene: where it is (a dotted key path) and what is wrong.
#[derive(Debug, Clone, Error, PartialEq)]
#[error("{path}: {message}")]
pub struct SceneError {
    /// Dotted key path of the offending field, e.g. `layers[0].thickness`; `(toml)` for a
    /// syntax error, `(scene)` for the scene as a whole.
    pub path: String,
    /// What is wrong and what is allowed.
    pub message: String,
}

impl SceneError {
    pub fn new(path: impl Into<String>, message: impl Into<String>) -> Self {
        SceneError {
            path: path.into(),
            message: message.into(),
        }
    }
}

/// Errors of writing outputs.
#[derive(Debug, Error)]
pub enum OutputError {
    #[error("cannot write {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}
