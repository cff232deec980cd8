//! Material Anything's paint pipeline on matany's own parts (DESIGN.md, "Data flow"): input
//! kinds and their confidence masks, progressive per-view estimation with known regions
//! blended in, UV refinement, detail transfer and hole filling, and the output folder (GLB,
//! maps, relit preview, report).
//!
//! The models are traits ([`model::MaterialEstimator`], [`model::UvRefiner`]): the compact
//! models compiled into the binary implement them, and so can the released weights.

pub mod budget;
pub mod coarse;
pub mod delight;
pub mod kind;
pub mod lsq;
pub mod model;
pub mod orient;
pub mod output;
pub mod paint;
pub mod preset;
pub mod procedural;
pub mod released;
pub mod textured;

pub use coarse::{CoarseTexturer, CoarseView, DepthControlTexturer};
pub use kind::{Detection, InputKind, detect, is_texture_less};
pub use model::{CompactEstimator, CompactRefiner, MaterialEstimator, MaterialMaps, Shrinkage, UvRefiner, ViewCondition};
pub use paint::{PaintOptions, Painted, TextureLess, paint, with_prior};
pub use preset::Preset;
pub use released::{LatentEstimator, LatentRefiner};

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

/// Progress of a run, reported stage by stage; the CLI draws bars from it.
pub trait Progress {
    /// A new stage starts with `total` steps (0: unknown).
    fn stage(&mut self, name: &str, total: usize);
    /// `done` steps of the current stage are finished.
    fn advance(&mut self, done: usize);
    /// Whether the user asked to stop.
    fn cancelled(&self) -> bool {
        false
    }
}

/// Progress that goes nowhere (tests, library callers that do not care).
pub struct Silent;

impl Progress for Silent {
    fn stage(&mut self, _: &str, _: usize) {}
    fn advance(&mut self, _: usize) {}
}

/// Peak resident memory of this process in bytes (Linux; None elsewhere).
pub fn peak_memory() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}
