//! The crate's error type.

use std::path::PathBuf;

/// Errors from rendering and from reading environment maps.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RenderError {
    /// A mesh-level problem (loading textures, writing files).
    #[error(transparent)]
    Mesh(#[from] matany_mesh::MeshError),
    /// An environment map could not be used.
    #[error("{}: {message}", path.display())]
    Environment {
        /// The file.
        path: PathBuf,
        /// What is wrong, in words a user can act on.
        message: String,
    },
    /// Encoding an output image failed.
    #[error("could not encode image: {0}")]
    Encode(String),
    /// A setting is out of range.
    #[error("{0}")]
    InvalidSetting(String),
}

impl RenderError {
    /// Whether the error is the user's input (exit code 2 in the CLI).
    pub fn is_bad_input(&self) -> bool {
        match self {
            RenderError::Mesh(e) => e.is_bad_input(),
            RenderError::Environment { .. } | RenderError::InvalidSetting(_) => true,
            RenderError::Encode(_) => false,
        }
    }
}

/// The crate's result type.
pub type Result<T, E = RenderError> = std::result::Result<T, E>;
