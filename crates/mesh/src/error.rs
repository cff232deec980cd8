//! The crate's error type: every variant names the file and, where it applies, the line or the
//! JSON path of what is wrong, so that a user can find and fix it.

use std::path::PathBuf;

/// Where in a file a problem was found.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Location {
    /// Nowhere more precise than the file.
    File,
    /// A 1-based line of a text format (OBJ, MTL, ASCII PLY).
    Line(usize),
    /// A JSON path into a glTF document, e.g. `meshes[0].primitives[1].indices`.
    Json(String),
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Location::File => Ok(()),
            Location::Line(n) => write!(f, ":{n}"),
            Location::Json(p) => write!(f, " at {p}"),
        }
    }
}

/// Errors from loading, checking, unwrapping and exporting meshes.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MeshError {
    /// The file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The file's contents are malformed or inconsistent.
    #[error("{}{location}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Where in the file.
        location: Location,
        /// What is wrong, in words a user can act on.
        message: String,
    },
    /// The file uses a format, extension or encoding matany does not read.
    #[error("{}{location}: unsupported {what}", path.display())]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// Where in the file.
        location: Location,
        /// What is not supported (named, e.g. "image format KTX2").
        what: String,
    },
    /// The input exceeds a configured resource limit.
    #[error("{}: {what} is {actual}, above the limit of {limit} ({})", path.display(), crate::limits::flag_for(what).map_or_else(|| "see --help".to_string(), |f| format!("raise it with {f}")))]
    Limit {
        /// The file.
        path: PathBuf,
        /// What was counted.
        what: &'static str,
        /// The count found.
        actual: u64,
        /// The configured limit.
        limit: u64,
    },
    /// A reference to an external resource that matany refuses to follow.
    #[error("{}{location}: refused URI {uri:?}: {reason}", path.display())]
    RefusedUri {
        /// The file holding the reference.
        path: PathBuf,
        /// Where in the file.
        location: Location,
        /// The URI as written.
        uri: String,
        /// Why it was refused.
        reason: &'static str,
    },
    /// The mesh is valid as a file but cannot be processed (e.g. no triangles).
    #[error("{}: {message}", path.display())]
    Unusable {
        /// The file (or the output being produced).
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// UV unwrapping failed.
    #[error("UV unwrapping failed: {0}")]
    Unwrap(#[from] uvunwrap::Error),
    /// Image encoding failed while exporting.
    #[error("{}: could not encode image: {source}", path.display())]
    Encode {
        /// The output.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
    /// The operation was cancelled through the progress callback.
    #[error("cancelled")]
    Cancelled,
}

impl MeshError {
    /// A malformed-input error at `location` in `path`.
    pub fn invalid(path: impl Into<PathBuf>, location: Location, message: impl Into<String>) -> Self {
        MeshError::Invalid { path: path.into(), location, message: message.into() }
    }

    /// An unsupported-feature error at `location` in `path`.
    pub fn unsupported(path: impl Into<PathBuf>, location: Location, what: impl Into<String>) -> Self {
        MeshError::Unsupported { path: path.into(), location, what: what.into() }
    }

    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        MeshError::Io { path: path.into(), source }
    }

    /// Whether the error is the user's input (as opposed to the machine failing us).
    /// The CLI maps these to exit code 2.
    pub fn is_bad_input(&self) -> bool {
        match self {
            MeshError::Io { source, .. } => matches!(
                source.kind(),
                std::io::ErrorKind::NotFound
                    | std::io::ErrorKind::InvalidData
                    | std::io::ErrorKind::UnexpectedEof
                    | std::io::ErrorKind::PermissionDenied
                    | std::io::ErrorKind::IsADirectory
            ),
            MeshError::Invalid { .. } | MeshError::Unsupported { .. } | MeshError::Limit { .. } | MeshError::RefusedUri { .. } | MeshError::Unusable { .. } => {
                true
            }
            MeshError::Unwrap(_) | MeshError::Encode { .. } | MeshError::Cancelled => false,
        }
    }
}

/// The crate's result type.
pub type Result<T, E = MeshError> = std::result::Result<T, E>;
