//! The Stable Diffusion VAE (`AutoencoderKL`, diffusers 0.28 `autoencoder_kl.py`, `vae.py`).
//!
//! `encode` returns the posterior mean (the reference's `latent_dist.mode()`), so it needs no
//! random numbers; callers multiply by [`VaeConfig::scaling_factor`].

use std::path::Path;

use candle_core::{DType, Device, Module, Result as CResult, Tensor};
use candle_nn::{Linear, VarBuilder, linear};

use matany_kernels::norm::{GroupNorm, group_norm};

use matany_kernels::conv::{Conv2d, ConvConfig, conv2d};
use serde::Deserialize;

use crate::error::{ModelsError, Result};
use crate::nn::resnet::{ResnetBlock2D, ResnetConfig, Upsample2D};

fn d_groups() -> usize {
    32
}
fn d_scaling() -> f64 {
    0.18215
}
fn d_one() -> usize {
    1
}
fn d_three() -> usize {
    3
}
fn d_four() -> usize {
    4
}

/// `vae/config.json`.
#[derive(Debug, Clone, Deserialize)]
pub struct VaeConfig {
    /// Image channels in.
    #[serde(default = "d_three")]
    pub in_channels: usize,
    /// Image channels out.
    #[serde(default = "d_three")]
    pub out_channels: usize,
    /// Channels per level.
    pub block_out_channels: Vec<usize>,
    /// Resnets per encoder block (decoder blocks have one more).
    #[serde(default = "d_one")]
    pub layers_per_block: usize,
    /// Latent channels.
    #[serde(default = "d_four")]
    pub latent_channels: usize,
    /// GroupNorm groups.
    #[serde(default = "d_groups")]
    pub norm_num_groups: usize,
    /// Latents are multiplied by this after encoding.
    #[serde(default = "d_scaling")]
    pub scaling_factor: f64,
}

const PAD1: ConvConfig = ConvConfig { padding: 1, stride: 1 };
const EPS: f64 = 1e-6;

/// The VAE's single-head self-attention with a GroupNorm and a residual (diffusers'
/// `Attention` as built by `UNetMidBlock2D`, biases on q, k, v).
#[derive(Debug, Clone)]
struct VaeAttention {
    group_norm: GroupNorm,
    to_q: Linear,
    to_k: Linear,
    to_v: Linear,
    to_out: Linear,
    max_score_elements: usize,
}

impl VaeAttention {
    fn new(vb: VarBuilder, c: usize, groups: usize) -> CResult<Self> {
        Ok(Self {
            group_norm: group_norm(groups, c, EPS, vb.pp("group_norm"))?,
            to_q: linear(c, c, vb.pp("to_q"))?,
            to_k: linear(c, c, vb.pp("to_k"))?,
            to_v: linear(c, c, vb.pp("to_v"))?,
            to_out: linear(c, c, vb.pp("to_out").pp("0"))?,
            max_score_elements: crate::nn::attention::DEFAULT_MAX_SCORE_ELEMENTS,
        })
    }

    fn forward(&self, xs: &Tensor) -> CResult<Tensor> {
        let (b, c, h, w) = xs.dims4()?;
        let x = self.group_norm.forward(xs)?.reshape((b, c, h * w))?.transpose(1, 2)?.contiguous()?;
        let (q, k, v) = (self.to_q.forward(&x)?, self.to_k.forward(&x)?, self.to_v.forward(&x)?);
        let out = crate::nn::attention::scaled_dot_product_attention(&q, &k, &v, 1.0 / (c as f64).sqrt(), self.max_score_elements)?;
        let out = self.to_out.forward(&out)?.transpose(1, 2)?.reshape((b, c, h, w))?;
        out + xs
    }
}

#[derive(Debug, Clone)]
struct VaeMid {
    resnets: Vec<ResnetBlock2D>,
    attention: VaeAttention,
}

impl VaeMid {
    fn new(vb: VarBuilder, c: usize, groups: usize) -> CResult<Self> {
        let cfg = ResnetConfig { groups, eps: EPS, temb_channels: None, output_scale_factor: 1.0 };
        Ok(Self {
            resnets: vec![ResnetBlock2D::new(vb.pp("resnets").pp("0"), c, c, cfg)?, ResnetBlock2D::new(vb.pp("resnets").pp("1"), c, c, cfg)?],
            attention: VaeAttention::new(vb.pp("attentions").pp("0"), c, groups)?,
        })
    }

    fn forward(&self, xs: &Tensor) -> CResult<Tensor> {
        let x = self.resnets[0].forward(xs, None)?;
        let x = self.attention.forward(&x)?;
        self.resnets[1].forward(&x, None)
    }
}

/// The encoder's stride-2 convolution with diffusers' padding 0: pad right and bottom by one,
/// then convolve without padding.
#[derive(Debug, Clone)]
struct AsymmetricDownsample {
    conv: Conv2d,
}

impl AsymmetricDownsample {
    fn forward(&self, xs: &Tensor) -> CResult<Tensor> {
        let x = xs.pad_with_zeros(3, 0, 1)?.pad_with_zeros(2, 0, 1)?;
        self.conv.forward(&x)
    }
}

/// The AutoencoderKL.
#[derive(Debug, Clone)]
pub struct Vae {
    enc_conv_in: Conv2d,
    enc_blocks: Vec<(Vec<ResnetBlock2D>, Option<AsymmetricDownsample>)>,
    enc_mid: VaeMid,
    enc_norm_out: GroupNorm,
    enc_conv_out: Conv2d,
    quant_conv: Conv2d,
    post_quant_conv: Conv2d,
    dec_conv_in: Conv2d,
    dec_mid: VaeMid,
    dec_blocks: Vec<(Vec<ResnetBlock2D>, Option<Upsample2D>)>,
    dec_norm_out: GroupNorm,
    dec_conv_out: Conv2d,
    /// The config it was built from.
    pub config: VaeConfig,
}

impl Vae {
    /// Builds the VAE with diffusers' key names.
    pub fn new(vb: VarBuilder, cfg: &VaeConfig) -> CResult<Self> {
        let ch = &cfg.block_out_channels;
        let n = ch.len();
        let g = cfg.norm_num_groups;
        let rcfg = ResnetConfig { groups: g, eps: EPS, temb_channels: None, output_scale_factor: 1.0 };
        let e = vb.pp("encoder");
        let enc_conv_in = conv2d(cfg.in_channels, ch[0], 3, PAD1, e.pp("conv_in"))?;
        let mut enc_blocks = Vec::new();
        for i in 0..n {
            let b = e.pp("down_blocks").pp(i.to_string());
            let input = if i == 0 { ch[0] } else { ch[i - 1] };
            let resnets = (0..cfg.layers_per_block)
                .map(|j| ResnetBlock2D::new(b.pp("resnets").pp(j.to_string()), if j == 0 { input } else { ch[i] }, ch[i], rcfg))
                .collect::<CResult<Vec<_>>>()?;
            let down = if i + 1 < n {
                let c = ConvConfig { padding: 0, stride: 2 };
                Some(AsymmetricDownsample { conv: conv2d(ch[i], ch[i], 3, c, b.pp("downsamplers").pp("0").pp("conv"))? })
            } else {
                None
            };
            enc_blocks.push((resnets, down));
        }
        let enc_mid = VaeMid::new(e.pp("mid_block"), ch[n - 1], g)?;
        let enc_norm_out = group_norm(g, ch[n - 1], EPS, e.pp("conv_norm_out"))?;
        let enc_conv_out = conv2d(ch[n - 1], 2 * cfg.latent_channels, 3, PAD1, e.pp("conv_out"))?;
        let z = cfg.latent_channels;
        let quant_conv = conv2d(2 * z, 2 * z, 1, Default::default(), vb.pp("quant_conv"))?;
        let post_quant_conv = conv2d(z, z, 1, Default::default(), vb.pp("post_quant_conv"))?;
        let d = vb.pp("decoder");
        let rev: Vec<usize> = ch.iter().rev().copied().collect();
        let dec_conv_in = conv2d(z, rev[0], 3, PAD1, d.pp("conv_in"))?;
        let dec_mid = VaeMid::new(d.pp("mid_block"), rev[0], g)?;
        let mut dec_blocks = Vec::new();
        for i in 0..n {
            let b = d.pp("up_blocks").pp(i.to_string());
            let input = if i == 0 { rev[0] } else { rev[i - 1] };
            let resnets = (0..cfg.layers_per_block + 1)
                .map(|j| ResnetBlock2D::new(b.pp("resnets").pp(j.to_string()), if j == 0 { input } else { rev[i] }, rev[i], rcfg))
                .collect::<CResult<Vec<_>>>()?;
            let up = if i + 1 < n { Some(Upsample2D::new(b.pp("upsamplers").pp("0"), rev[i])?) } else { None };
            dec_blocks.push((resnets, up));
        }
        let dec_norm_out = group_norm(g, rev[n - 1], EPS, d.pp("conv_norm_out"))?;
        let dec_conv_out = conv2d(rev[n - 1], cfg.out_channels, 3, PAD1, d.pp("conv_out"))?;
        Ok(Self {
            enc_conv_in,
            enc_blocks,
            enc_mid,
            enc_norm_out,
            enc_conv_out,
            quant_conv,
            post_quant_conv,
            dec_conv_in,
            dec_mid,
            dec_blocks,
            dec_norm_out,
            dec_conv_out,
            config: cfg.clone(),
        })
    }

    /// Loads a diffusers-layout `vae/` folder.
    pub fn load(dir: &Path, dtype: DType, device: &Device) -> Result<Self> {
        let path = dir.join("config.json");
        let text = std::fs::read_to_string(&path).map_err(|source| ModelsError::Io { path: path.clone(), source })?;
        let cfg: VaeConfig = serde_json::from_str(&text).map_err(|e| ModelsError::Config { path: path.clone(), message: e.to_string() })?;
        if cfg.block_out_channels.is_empty() {
            return Err(ModelsError::Config { path, message: "block_out_channels is empty".into() });
        }
        let weights = crate::weights::find_weights(dir)?;
        crate::weights::load_checked(&weights, dtype, device, |vb| Vae::new(vb, &cfg))
    }

    /// Image in [−1, 1], [B, 3, H, W] → the posterior mean [B, latent, H/f, W/f] (not scaled).
    pub fn encode_mean(&self, image: &Tensor) -> Result<Tensor> {
        let mut x = self.enc_conv_in.forward(image)?;
        for (resnets, down) in &self.enc_blocks {
            for r in resnets {
                x = r.forward(&x, None)?;
            }
            if let Some(d) = down {
                x = d.forward(&x)?;
            }
        }
        x = self.enc_mid.forward(&x)?;
        x = self.enc_conv_out.forward(&self.enc_norm_out.forward_silu(&x)?)?;
        let moments = self.quant_conv.forward(&x)?;
        Ok(moments.narrow(1, 0, self.config.latent_channels)?)
    }

    /// The reference's conditioning latents: mean × scaling factor.
    pub fn encode(&self, image: &Tensor) -> Result<Tensor> {
        Ok((self.encode_mean(image)? * self.config.scaling_factor)?)
    }

    /// Latents (not scaled) → image in about [−1, 1].
    pub fn decode(&self, latents: &Tensor) -> Result<Tensor> {
        let mut x = self.dec_conv_in.forward(&self.post_quant_conv.forward(latents)?)?;
        x = self.dec_mid.forward(&x)?;
        for (resnets, up) in &self.dec_blocks {
            for r in resnets {
                x = r.forward(&x, None)?;
            }
            if let Some(u) = up {
                x = u.forward(&x, None)?;
            }
        }
        Ok(self.dec_conv_out.forward(&self.dec_norm_out.forward_silu(&x)?)?)
    }
}
