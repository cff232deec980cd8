//! A diffusers-layout ControlNet (`ControlNetModel`, SD-1.5 style): a copy of the U-Net's
//! encoder plus a conditioning-image embedding, whose zero-convolution outputs are added to
//! the base U-Net's skips and middle (the reference's texture stage uses the depth ControlNet).

use std::path::Path;

use candle_core::{DType, Device, Module, Result as CResult, Tensor};
use candle_nn::VarBuilder;

use matany_kernels::conv::{Conv2d, ConvConfig, conv2d};
use serde::Deserialize;

use crate::error::{ModelsError, Result};
use crate::nn::blocks::{DownBlock, MidBlock, TimestepEmbedding, Timesteps};
use crate::unet::layout;

fn d_cond() -> Vec<usize> {
    vec![16, 32, 96, 256]
}
fn d_three() -> usize {
    3
}

/// `controlnet/config.json` (the U-Net fields it shares, plus its own).
#[derive(Debug, Clone, Deserialize)]
pub struct ControlNetConfig {
    /// The shared U-Net encoder fields.
    #[serde(flatten)]
    pub unet: crate::config::UNetConfig,
    /// Channels of the conditioning image.
    #[serde(default = "d_three")]
    pub conditioning_channels: usize,
    /// Widths of the conditioning embedding's stages.
    #[serde(default = "d_cond")]
    pub conditioning_embedding_out_channels: Vec<usize>,
}

const PAD1: ConvConfig = ConvConfig { padding: 1, stride: 1 };

/// The ControlNet.
#[derive(Debug, Clone)]
pub struct ControlNet {
    conv_in: Conv2d,
    time_proj: Timesteps,
    time_embedding: TimestepEmbedding,
    cond_in: Conv2d,
    cond_blocks: Vec<Conv2d>,
    cond_out: Conv2d,
    down_blocks: Vec<DownBlock>,
    mid_block: MidBlock,
    zero_convs: Vec<Conv2d>,
    zero_mid: Conv2d,
}

/// What the ControlNet adds to the base U-Net.
#[derive(Debug, Clone)]
pub struct ControlResiduals {
    /// One per skip of the base U-Net's encoder, in order.
    pub down: Vec<Tensor>,
    /// Added to the middle block's output.
    pub mid: Tensor,
}

impl ControlNet {
    /// Builds the ControlNet with diffusers' key names.
    pub fn new(vb: VarBuilder, cfg: &ControlNetConfig) -> CResult<Self> {
        let u = &cfg.unet;
        let ch = &u.block_out_channels;
        let n = ch.len();
        let temb = ch[0] * 4;
        let ce = vb.pp("controlnet_cond_embedding");
        let cc = &cfg.conditioning_embedding_out_channels;
        let mut cond_blocks = Vec::new();
        for i in 0..cc.len() - 1 {
            cond_blocks.push(conv2d(cc[i], cc[i], 3, PAD1, ce.pp("blocks").pp((2 * i).to_string()))?);
            let s2 = ConvConfig { padding: 1, stride: 2 };
            cond_blocks.push(conv2d(cc[i], cc[i + 1], 3, s2, ce.pp("blocks").pp((2 * i + 1).to_string()))?);
        }
        let mut down_blocks = Vec::new();
        let mut zero_convs = vec![conv2d(ch[0], ch[0], 1, Default::default(), vb.pp("controlnet_down_blocks").pp("0"))?];
        for l in 0..n {
            down_blocks.push(DownBlock::new(vb.pp("down_blocks").pp(l.to_string()), if l == 0 { ch[0] } else { ch[l - 1] }, ch[l], layout::down_block(u, l))?);
            let outs = u.layers_per_block + usize::from(l + 1 < n);
            for _ in 0..outs {
                let k = zero_convs.len();
                zero_convs.push(conv2d(ch[l], ch[l], 1, Default::default(), vb.pp("controlnet_down_blocks").pp(k.to_string()))?);
            }
        }
        let mid_block = MidBlock::new(vb.pp("mid_block"), ch[n - 1], layout::mid_resnet(u), layout::transformer(u, n - 1))?;
        Ok(Self {
            conv_in: conv2d(u.in_channels, ch[0], 3, PAD1, vb.pp("conv_in"))?,
            time_proj: Timesteps::new(ch[0], u.flip_sin_to_cos, u.freq_shift),
            time_embedding: TimestepEmbedding::new(vb.pp("time_embedding"), ch[0], temb)?,
            cond_in: conv2d(cfg.conditioning_channels, cc[0], 3, PAD1, ce.pp("conv_in"))?,
            cond_blocks,
            cond_out: conv2d(cc[cc.len() - 1], ch[0], 3, PAD1, ce.pp("conv_out"))?,
            down_blocks,
            mid_block,
            zero_convs,
            zero_mid: conv2d(ch[n - 1], ch[n - 1], 1, Default::default(), vb.pp("controlnet_mid_block"))?,
        })
    }

    /// Loads a diffusers-layout ControlNet folder.
    pub fn load(dir: &Path, dtype: DType, device: &Device) -> Result<Self> {
        let path = dir.join("config.json");
        let text = std::fs::read_to_string(&path).map_err(|source| ModelsError::Io { path: path.clone(), source })?;
        let cfg: ControlNetConfig = serde_json::from_str(&text).map_err(|e| ModelsError::Config { path: path.clone(), message: e.to_string() })?;
        if cfg.conditioning_embedding_out_channels.is_empty()
            || cfg.unet.block_out_channels.is_empty()
            || cfg.unet.down_block_types.len() != cfg.unet.block_out_channels.len()
        {
            return Err(ModelsError::Config { path, message: "inconsistent block lists".into() });
        }
        let weights = crate::weights::find_weights(dir)?;
        crate::weights::load_checked(&weights, dtype, device, |vb| ControlNet::new(vb, &cfg))
    }

    /// Stride-2 stages of the conditioning embedding: the condition image is 2^this times
    /// the latent size.
    pub fn downsampling_steps(&self) -> usize {
        self.cond_blocks.len() / 2
    }

    /// `sample` [B, 4, h, w], `timestep` [B] or [1], `context` [B, L, D], `cond` [B, 3, 8h, 8w]
    /// in [0, 1]; residuals are multiplied by `scale`.
    pub fn forward(&self, sample: &Tensor, timestep: &Tensor, context: &Tensor, cond: &Tensor, scale: f64) -> Result<ControlResiduals> {
        let b = sample.dim(0)?;
        let t = layout::per_example(timestep, b)?;
        let temb = self.time_embedding.forward(&self.time_proj.forward(&t)?.to_dtype(sample.dtype())?)?;
        let mut c = self.cond_in.forward(cond)?.silu()?;
        for blk in &self.cond_blocks {
            c = blk.forward(&c)?.silu()?;
        }
        let c = self.cond_out.forward(&c)?;
        let mut x = (self.conv_in.forward(sample)? + c)?;
        let mut states = vec![x.clone()];
        for blk in &self.down_blocks {
            let (y, s) = blk.forward(&x, &temb, context)?;
            x = y;
            states.extend(s);
        }
        let x = self.mid_block.forward(&x, &temb, context)?;
        let down = states.iter().zip(&self.zero_convs).map(|(s, z)| z.forward(s).and_then(|r| r * scale)).collect::<CResult<Vec<_>>>()?;
        let mid = (self.zero_mid.forward(&x)? * scale)?;
        Ok(ControlResiduals { down, mid })
    }
}
