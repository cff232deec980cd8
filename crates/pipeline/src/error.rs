//! The pipeline's one error type, sorted into bad input and failures while running.

/// Errors of the pipeline.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Loading, unwrapping or exporting the mesh failed.
    #[error(transparent)]
    Mesh(#[from] matany_mesh::MeshError),
    /// Rendering failed.
    #[error(transparent)]
    Render(#[from] matany_render::RenderError),
    /// A model failed to load or run: a weights or config file that cannot be read counts as
    /// bad input, a tensor operation that fails as a runtime failure.
    #[error("model: {0}")]
    Models(#[from] matany_models::ModelsError),
    /// A model folder or file that cannot serve here (wrong channels, missing components).
    #[error("model: {0}")]
    Model(String),
    /// A model ran but produced something the pipeline cannot use.
    #[error("model output: {0}")]
    Runtime(String),
    /// A setting or input the pipeline cannot work with.
    #[error("{0}")]
    Invalid(String),
    /// Writing an output failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The user interrupted the run; nothing was written.
    #[error("cancelled")]
    Cancelled,
}

impl From<candle_core::Error> for PipelineError {
    fn from(e: candle_core::Error) -> Self {
        PipelineError::Models(matany_models::ModelsError::Candle(e))
    }
}

impl PipelineError {
    /// Whether the error comes from what the user gave (a mesh, a setting, a model folder):
    /// the CLI exits 2 for these and 1 for failures while running.
    pub fn is_bad_input(&self) -> bool {
        match self {
            PipelineError::Mesh(e) => e.is_bad_input(),
            PipelineError::Render(e) => e.is_bad_input(),
            PipelineError::Models(e) => e.is_bad_input(),
            PipelineError::Model(_) | PipelineError::Invalid(_) => true,
            PipelineError::Runtime(_) | PipelineError::Io { .. } | PipelineError::Cancelled => false,
        }
    }
}
