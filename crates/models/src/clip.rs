//! The CLIP text encoder in Hugging Face's `CLIPTextModel` layout (`text_model.*`), as SD-2.x
//! ships OpenCLIP-H: token + position embeddings, pre-norm transformer layers with a causal
//! mask, final layer norm; the output is the last hidden state (no clip-skip).

use std::path::Path;

use candle_core::{D, DType, Device, IndexOp, Module, Result as CResult, Tensor};
use candle_nn::{Embedding, LayerNorm, Linear, VarBuilder, embedding, layer_norm, linear};
use serde::Deserialize;

use crate::error::{ModelsError, Result};

fn d_eps() -> f64 {
    1e-5
}
fn d_act() -> Activation {
    Activation::QuickGelu
}

/// The text encoder's MLP activation (`hidden_act`); others are refused when the config is
/// read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
pub enum Activation {
    /// Exact GELU (OpenCLIP, SD-2.x).
    #[serde(rename = "gelu")]
    Gelu,
    /// x·σ(1.702x) (OpenAI CLIP, SD-1.x).
    #[serde(rename = "quick_gelu")]
    QuickGelu,
}

/// `text_encoder/config.json`.
#[derive(Debug, Clone, Deserialize)]
pub struct ClipConfig {
    /// Width.
    pub hidden_size: usize,
    /// MLP width.
    pub intermediate_size: usize,
    /// Attention heads.
    pub num_attention_heads: usize,
    /// Layers.
    pub num_hidden_layers: usize,
    /// Sequence length (77).
    pub max_position_embeddings: usize,
    /// Vocabulary size.
    pub vocab_size: usize,
    /// The MLP's activation.
    #[serde(default = "d_act")]
    pub hidden_act: Activation,
    /// LayerNorm epsilon.
    #[serde(default = "d_eps")]
    pub layer_norm_eps: f64,
}

#[derive(Debug, Clone)]
struct Layer {
    ln1: LayerNorm,
    q: Linear,
    k: Linear,
    v: Linear,
    out: Linear,
    ln2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
}

/// The text encoder.
#[derive(Debug, Clone)]
pub struct ClipTextModel {
    token: Embedding,
    position: Embedding,
    layers: Vec<Layer>,
    final_norm: LayerNorm,
    heads: usize,
    quick_gelu: bool,
    /// The config it was built from.
    pub config: ClipConfig,
}

impl ClipTextModel {
    /// Builds the model under `text_model.`.
    pub fn new(vb: VarBuilder, cfg: &ClipConfig) -> CResult<Self> {
        let t = vb.pp("text_model");
        let d = cfg.hidden_size;
        let layers = (0..cfg.num_hidden_layers)
            .map(|i| {
                let l = t.pp("encoder").pp("layers").pp(i.to_string());
                let a = l.pp("self_attn");
                Ok(Layer {
                    ln1: layer_norm(d, cfg.layer_norm_eps, l.pp("layer_norm1"))?,
                    q: linear(d, d, a.pp("q_proj"))?,
                    k: linear(d, d, a.pp("k_proj"))?,
                    v: linear(d, d, a.pp("v_proj"))?,
                    out: linear(d, d, a.pp("out_proj"))?,
                    ln2: layer_norm(d, cfg.layer_norm_eps, l.pp("layer_norm2"))?,
                    fc1: linear(d, cfg.intermediate_size, l.pp("mlp").pp("fc1"))?,
                    fc2: linear(cfg.intermediate_size, d, l.pp("mlp").pp("fc2"))?,
                })
            })
            .collect::<CResult<Vec<_>>>()?;
        Ok(Self {
            token: embedding(cfg.vocab_size, d, t.pp("embeddings").pp("token_embedding"))?,
            position: embedding(cfg.max_position_embeddings, d, t.pp("embeddings").pp("position_embedding"))?,
            layers,
            final_norm: layer_norm(d, cfg.layer_norm_eps, t.pp("final_layer_norm"))?,
            heads: cfg.num_attention_heads,
            quick_gelu: cfg.hidden_act == Activation::QuickGelu,
            config: cfg.clone(),
        })
    }

    /// Loads a diffusers-layout `text_encoder/` folder.
    pub fn load(dir: &Path, dtype: DType, device: &Device) -> Result<Self> {
        let path = dir.join("config.json");
        let text = std::fs::read_to_string(&path).map_err(|source| ModelsError::Io { path: path.clone(), source })?;
        let cfg: ClipConfig = serde_json::from_str(&text).map_err(|e| ModelsError::Config { path: path.clone(), message: e.to_string() })?;
        if cfg.num_attention_heads == 0 || !cfg.hidden_size.is_multiple_of(cfg.num_attention_heads) {
            return Err(ModelsError::Config {
                path,
                message: format!("unsupported text encoder (hidden {} with {} heads)", cfg.hidden_size, cfg.num_attention_heads),
            });
        }
        let weights = crate::weights::find_weights(dir)?;
        crate::weights::load_checked(&weights, dtype, device, |vb| ClipTextModel::new(vb, &cfg))
    }

    /// Token ids [B, L] (u32 or i64) → last hidden state [B, L, D].
    pub fn forward(&self, ids: &Tensor) -> Result<Tensor> {
        let ids = ids.to_dtype(DType::U32)?;
        let (b, l) = ids.dims2()?;
        if l > self.config.max_position_embeddings {
            return Err(ModelsError::Invalid(format!("{l} tokens, the encoder takes at most {}", self.config.max_position_embeddings)));
        }
        let positions = Tensor::arange(0u32, l as u32, ids.device())?;
        let mut x = self.token.forward(&ids)?.broadcast_add(&self.position.forward(&positions)?)?;
        let d = self.config.hidden_size;
        let hd = d / self.heads;
        // Causal mask: token i attends to tokens ≤ i.
        let mask: Vec<f32> = (0..l).flat_map(|i| (0..l).map(move |j| if j > i { f32::NEG_INFINITY } else { 0.0 })).collect();
        let mask = Tensor::from_vec(mask, (l, l), ids.device())?.to_dtype(x.dtype())?;
        for layer in &self.layers {
            let h = layer.ln1.forward(&x)?;
            let split = |t: Tensor| t.reshape((b, l, self.heads, hd))?.transpose(1, 2)?.contiguous();
            let q = (split(layer.q.forward(&h)?)? * (1.0 / (hd as f64).sqrt()))?;
            let k = split(layer.k.forward(&h)?)?;
            let v = split(layer.v.forward(&h)?)?;
            let scores = q.matmul(&k.transpose(2, 3)?.contiguous()?)?.broadcast_add(&mask)?;
            let attn = candle_nn::ops::softmax(&scores.to_dtype(DType::F32)?, D::Minus1)?.to_dtype(x.dtype())?;
            let o = attn.matmul(&v)?.transpose(1, 2)?.reshape((b, l, d))?;
            x = (x + layer.out.forward(&o)?)?;
            let h = layer.fc1.forward(&layer.ln2.forward(&x)?)?;
            let h = if self.quick_gelu { (&h * candle_nn::ops::sigmoid(&(&h * 1.702)?)?)? } else { h.gelu_erf()? };
            x = (x + layer.fc2.forward(&h)?)?;
        }
        let _ = x.i(0)?;
        Ok(self.final_norm.forward(&x)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_text_encoder_config_with_zero_heads_is_refused_by_name() {
        let dir = tempfile::tempdir().expect("temp dir");
        let cfg = serde_json::json!({
            "vocab_size": 10, "hidden_size": 8, "intermediate_size": 16, "num_hidden_layers": 1,
            "num_attention_heads": 0, "max_position_embeddings": 4, "hidden_act": "gelu", "layer_norm_eps": 1e-5
        });
        std::fs::write(dir.path().join("config.json"), cfg.to_string()).expect("write");
        let e = ClipTextModel::load(dir.path(), DType::F32, &Device::Cpu).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("config.json") && e.contains("0 heads"), "{e}");
    }
}
