//! Material Anything's paint pipeline on matany's own parts (ARCHITECTURE.md, "Data flow"): input
//! kinds and their confidence masks, progressive per-view estimation with known regions
//! blended in, UV refinement, detail transfer and hole filling, and the output folder (GLB,
//! maps, relit preview, report).
//!
//! The models are traits ([`model::MaterialEstimator`], [`model::UvRefiner`]): the compact
//! models compiled into the binary implement them, and so can the released weights.

pub mod budget;
pub mod coarse;
pub mod delight;
mod error;
pub mod kind;
pub mod lsq;
pub mod model;
pub mod orient;
pub mod output;
pub mod paint;
pub mod preset;
pub mod procedural;
mod progress;
pub mod released;
pub mod textured;

pub use coarse::{CoarseTexturer, CoarseView, DepthControlTexturer};
pub use error::PipelineError;
pub use kind::{Detection, InputKind, detect, is_texture_less};
pub use model::{CompactEstimator, CompactRefiner, MaterialEstimator, MaterialMaps, Shrinkage, UvRefiner, ViewCondition};
pub use paint::{PaintOptions, Painted, TextureLess, paint, with_prior};
pub use preset::Preset;
pub use progress::{Progress, Silent};
pub use released::{LatentEstimator, LatentRefiner};

/// Peak resident memory of this process in bytes (Linux; None elsewhere).
pub fn peak_memory() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}
