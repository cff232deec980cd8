//! The diffusion runtime on candle: Material Anything's triple-head U-Net, the SD VAE, the CLIP
//! text encoder, the depth ControlNet and the schedulers, loading the released weights from
//! diffusers-layout folders (or the Hugging Face cache) with the reference's exact semantics.
//!
//! Parity with the reference is pinned by golden tensors (`../shared/fixtures/official`).

pub mod clip;
pub mod compact;
pub mod config;
pub mod controlnet;
mod error;
pub mod folder;
pub mod nn;
pub mod scheduler;
#[cfg(test)]
mod seeded;
pub mod tokenizer;
pub mod unet;
pub mod vae;
pub mod weights;

pub use clip::ClipTextModel;
pub use controlnet::{ControlNet, ControlResiduals};
pub use error::{ModelsError, Result};
pub use unet::{ConditionUNet, Head, InputLayout, TripleHeadUNet};
pub use vae::Vae;
