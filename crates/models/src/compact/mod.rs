//! The compact models: pixel-space triple-head U-Nets (3-channel heads) with a word-level text
//! encoder, sized to train and run on a laptop CPU, and their sampler.

use std::path::Path;

use crate::TripleHeadUNet;
use crate::config::UNetConfig;
use crate::scheduler::{self, Ddim, Denoiser, Known, Sampler, SchedulerConfig};
use candle_core::{DType, Device, Module, Result, Tensor};
use candle_nn::{Embedding, VarBuilder, embedding};
use matany_kernels::norm::{LayerNorm, layer_norm};

pub mod vocab;

pub use vocab::{MAX_WORDS, Vocabulary};

/// Which compact model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Per view: (image, normal, confidence) → (albedo, rm, bump).
    Estimator,
    /// In UV space: (coarse maps, CCM) → refined maps.
    Refiner,
}

/// Width of the text context.
pub const CONTEXT_DIM: usize = 64;

/// The U-Net config of a compact model (diffusers-style JSON, so the same loader reads it).
pub fn unet_config(role: Role) -> serde_json::Value {
    let in_channels = match role {
        // noisy_i (3) + image (3) + normal (3) + confidence (1)
        Role::Estimator => 10,
        // noisy_i (3) + material_i (3) + ccm (3)
        Role::Refiner => 9,
    };
    serde_json::json!({
        "_class_name": "UNet2DConditionModelPBR",
        "in_channels": in_channels,
        "out_channels": 3,
        "block_out_channels": [32, 64, 96, 128],
        "layers_per_block": 1,
        "attention_head_dim": [1, 2, 4, 4],
        "cross_attention_dim": CONTEXT_DIM,
        "use_linear_projection": true,
        "down_block_types": ["DownBlock2D", "DownBlock2D", "CrossAttnDownBlock2D", "DownBlock2D"],
        "up_block_types": ["UpBlock2D", "CrossAttnUpBlock2D", "UpBlock2D", "UpBlock2D"]
    })
}

/// The noise schedule (pixel space: DDPM's linear β, v-prediction as the paper).
pub fn scheduler_config() -> serde_json::Value {
    serde_json::json!({
        "num_train_timesteps": 1000, "beta_start": 0.0001, "beta_end": 0.02, "beta_schedule": "linear",
        "prediction_type": "v_prediction", "clip_sample": false, "set_alpha_to_one": true,
        "steps_offset": 0, "timestep_spacing": "trailing"
    })
}

/// The word-level text encoder trained jointly with the U-Net: word and position embeddings
/// followed by a layer norm, giving a [B, 8, 64] context for cross-attention.
#[derive(Debug, Clone)]
pub struct WordEncoder {
    words: Embedding,
    positions: Embedding,
    norm: LayerNorm,
}

impl WordEncoder {
    /// Builds the encoder under `text.`.
    pub fn new(vb: VarBuilder, vocab: usize) -> Result<Self> {
        Ok(Self {
            words: embedding(vocab, CONTEXT_DIM, vb.pp("words"))?,
            positions: embedding(MAX_WORDS, CONTEXT_DIM, vb.pp("positions"))?,
            norm: layer_norm(CONTEXT_DIM, 1e-5, vb.pp("norm"))?,
        })
    }

    /// Token ids [B, 8] (u32) → context [B, 8, 64].
    pub fn forward(&self, ids: &Tensor) -> Result<Tensor> {
        let pos = Tensor::arange(0u32, MAX_WORDS as u32, ids.device())?;
        let x = self.words.forward(ids)?.broadcast_add(&self.positions.forward(&pos)?)?;
        self.norm.forward(&x)
    }
}

/// A compact model: U-Net + text encoder + its schedule.
pub struct CompactModel {
    /// Which one.
    pub role: Role,
    /// The denoiser.
    pub unet: TripleHeadUNet,
    /// The prompt encoder.
    pub text: WordEncoder,
    /// The schedule.
    pub scheduler: SchedulerConfig,
    /// The prompt vocabulary.
    pub vocab: Vocabulary,
}

/// Denoising steps when a texture is given and its maps are estimated: one step from pure
/// noise is the model's x₀ prediction, the conditional mean — the estimate with the least
/// squared error, and ten times cheaper (measured in docs/models.md; single-step estimation
/// is also what fine-tuned diffusion depth/normal estimators settle on).
pub const ESTIMATION_STEPS: usize = 1;

/// Denoising steps when materials are generated from a prompt (texture-less inputs): here one
/// wants a sample, not the mean of every material the prompt allows.
pub const GENERATION_STEPS: usize = 10;

impl CompactModel {
    /// Builds the model from `vb` (a VarMap for training, safetensors for inference).
    pub fn new(role: Role, vb: VarBuilder) -> Result<Self> {
        let cfg: UNetConfig = serde_json::from_value(unet_config(role)).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let scheduler: SchedulerConfig = serde_json::from_value(scheduler_config()).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let vocab = Vocabulary::default();
        Ok(Self { role, unet: TripleHeadUNet::new(vb.pp("unet"), &cfg)?, text: WordEncoder::new(vb.pp("text"), vocab.len())?, scheduler, vocab })
    }

    /// Loads weights saved by the trainer.
    pub fn load(role: Role, path: &Path, device: &Device) -> crate::Result<Self> {
        crate::weights::load_checked(path, DType::F32, device, |vb| CompactModel::new(role, vb))
    }

    /// Loads weights from safetensors bytes (the models compiled into the binary).
    pub fn from_bytes(role: Role, bytes: Vec<u8>, name: &str, device: &Device) -> crate::Result<Self> {
        crate::weights::load_checked_bytes(bytes, Path::new(name), DType::F32, device, |vb| CompactModel::new(role, vb))
    }

    /// The context for `prompts`.
    pub fn encode_prompts(&self, prompts: &[&str], device: &Device) -> Result<Tensor> {
        let ids: Vec<u32> = prompts.iter().flat_map(|p| self.vocab.encode(p)).collect();
        self.text.forward(&Tensor::from_vec(ids, (prompts.len(), MAX_WORDS), device)?)
    }

    /// Deterministic DDIM sampling: `cond` [B, C, H, W] (the conditioning channels after the
    /// 9 noisy ones), `noise` [B, 9, H, W] from the caller's seeded generator, `steps` steps.
    /// `known` = (x₀ of known regions, mask) replaces x₀ where the mask is 1 at every step, as
    /// the reference's progressive estimator does. Returns x₀ in [−1, 1].
    pub fn sample(&self, cond: &Tensor, context: &Tensor, noise: &Tensor, steps: usize, known: Option<(&Tensor, &Tensor)>) -> Result<Tensor> {
        let ddim = Ddim::compact(&self.scheduler, steps.max(1)).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let denoiser = Conditioned { unet: &self.unet, cond, context };
        let known = known.map(|(init, mask)| Known::X0 { init, mask });
        let mut no_noise = || Err(crate::ModelsError::Invalid("DDIM draws no noise".into()));
        scheduler::sample(&denoiser, &Sampler::Ddim(ddim), noise.clone(), known, &mut no_noise).map_err(|e| match e {
            crate::ModelsError::Candle(e) => e,
            other => candle_core::Error::Msg(other.to_string()),
        })
    }
}

/// A compact U-Net with its conditioning channels and prompt context bound.
struct Conditioned<'a> {
    unet: &'a TripleHeadUNet,
    cond: &'a Tensor,
    context: &'a Tensor,
}

impl Denoiser for Conditioned<'_> {
    fn predict(&self, x: &Tensor, t: usize) -> crate::Result<Tensor> {
        let input = Tensor::cat(&[x, self.cond], 1)?;
        let tt = Tensor::new(&[t as f32], x.device())?;
        self.unet.forward(&input, &tt, self.context)
    }
}

/// The input image of a texture-less view: grey clay shaded from the camera-space normal
/// pass (encoded n·0.5+0.5, values in [0, 1]) under a directional light `l` (camera space),
/// composited over white by `mask` (in [0, 1]); sRGB-encoded grey in [0, 1]. Training data
/// and `matany paint` make texture-less inputs with this same function.
pub fn clay_shade(normal: [f32; 3], mask: f32, l: [f32; 3]) -> f32 {
    let n = normal.map(|c| c * 2.0 - 1.0);
    let shade = 0.15 + 0.75 * (n[0] * l[0] + n[1] * l[1] + n[2] * l[2]).max(0.0);
    let srgb = |c: f32| if c <= 0.003_130_8 { 12.92 * c } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 };
    srgb(0.6 * shade) * mask + (1.0 - mask)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::VarMap;

    /// Training reaches every weight: the text encoder (upstream of its layer norm) and the
    /// transformers' layer norms included. Under candle-nn's layer norm, which has no
    /// backward, 24 of the estimator's variables and all of the text encoder's got none.
    #[test]
    fn every_variable_gets_a_gradient() {
        let dev = Device::Cpu;
        for role in [Role::Estimator, Role::Refiner] {
            let varmap = VarMap::new();
            let model = CompactModel::new(role, VarBuilder::from_varmap(&varmap, DType::F32, &dev)).unwrap();
            let (b, s) = (2, 16);
            let x = crate::seeded::randn(0f32, 1.0, (b, model.unet.sample_channels(), s, s), &dev).unwrap();
            let t = Tensor::new(&[300f32, 700.0], &dev).unwrap();
            let context = model.encode_prompts(&["rusty metal", "polished wood"], &dev).unwrap();
            let v = model.unet.forward(&x, &t, &context).unwrap();
            let grads = v.sqr().unwrap().mean_all().unwrap().backward().unwrap();
            let data = varmap.data().lock().unwrap();
            let mut without: Vec<&String> = data.iter().filter(|(_, var)| grads.get(var.as_tensor()).is_none()).map(|(k, _)| k).collect();
            without.sort();
            assert!(without.is_empty(), "{role:?}: {} of {} variables get no gradient: {without:?}", without.len(), data.len());
            for name in ["text.words.weight", "text.norm.weight"] {
                let g = grads.get(data[name].as_tensor()).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                assert!(g > 0.0, "{role:?}: {name}'s gradient is zero");
            }
        }
    }
}
