//! The plain SD-1.x/2.x U-Net (`UNet2DConditionModel`) with diffusers' key names, taking the
//! residuals of a ControlNet: the texture-less path's coarse texture (official-pipeline.md §4,
//! "ControlNet (coarse texture)") runs SD-1.5 with the depth ControlNet through it.

use std::path::Path;

use candle_core::{DType, Device, Module, Result as CResult, Tensor};
use candle_nn::VarBuilder;

use crate::config::UNetConfig;
use crate::controlnet::ControlResiduals;
use crate::error::{ModelsError, Result};
use crate::nn::blocks::{DownBlock, MidBlock, TimestepEmbedding, Timesteps, UpBlock};
use crate::unet::layout;
use matany_kernels::conv::{Conv2d, ConvConfig, conv2d};
use matany_kernels::norm::{GroupNorm, group_norm};

const PAD1: ConvConfig = ConvConfig { padding: 1, stride: 1 };

/// The model.
#[derive(Debug, Clone)]
pub struct ConditionUNet {
    conv_in: Conv2d,
    time_proj: Timesteps,
    time_embedding: TimestepEmbedding,
    down_blocks: Vec<DownBlock>,
    mid_block: MidBlock,
    up_blocks: Vec<UpBlock>,
    conv_norm_out: GroupNorm,
    conv_out: Conv2d,
    /// The config it was built from.
    pub config: UNetConfig,
}

impl ConditionUNet {
    /// Builds the model with diffusers' key names.
    pub fn new(vb: VarBuilder, cfg: &UNetConfig) -> CResult<Self> {
        let ch = &cfg.block_out_channels;
        let n = ch.len();
        let temb = ch[0] * 4;
        let down_blocks = (0..n)
            .map(|l| DownBlock::new(vb.pp("down_blocks").pp(l.to_string()), if l == 0 { ch[0] } else { ch[l - 1] }, ch[l], layout::down_block(cfg, l)))
            .collect::<CResult<Vec<_>>>()?;
        let mid_block = MidBlock::new(vb.pp("mid_block"), ch[n - 1], layout::mid_resnet(cfg), layout::transformer(cfg, n - 1))?;
        let up_blocks = (0..n)
            .map(|i| {
                let (input, prev, out) = layout::up_channels(cfg, i);
                UpBlock::new(vb.pp("up_blocks").pp(i.to_string()), input, prev, out, layout::up_block(cfg, i))
            })
            .collect::<CResult<Vec<_>>>()?;
        Ok(Self {
            conv_in: conv2d(cfg.in_channels, ch[0], 3, PAD1, vb.pp("conv_in"))?,
            time_proj: Timesteps::new(ch[0], cfg.flip_sin_to_cos, cfg.freq_shift),
            time_embedding: TimestepEmbedding::new(vb.pp("time_embedding"), ch[0], temb)?,
            down_blocks,
            mid_block,
            up_blocks,
            conv_norm_out: group_norm(cfg.norm_num_groups, ch[0], cfg.norm_eps, vb.pp("conv_norm_out"))?,
            conv_out: conv2d(ch[0], cfg.out_channels, 3, PAD1, vb.pp("conv_out"))?,
            config: cfg.clone(),
        })
    }

    /// Loads a diffusers-layout `unet/` folder (config.json + safetensors).
    pub fn load(dir: &Path, dtype: DType, device: &Device) -> Result<Self> {
        let path = dir.join("config.json");
        let cfg = UNetConfig::from_file(&path)?;
        if cfg.block_out_channels.is_empty()
            || cfg.down_block_types.len() != cfg.block_out_channels.len()
            || cfg.up_block_types.len() != cfg.block_out_channels.len()
        {
            return Err(ModelsError::Config { path, message: "block lists of different lengths".into() });
        }
        let weights = crate::weights::find_weights(dir)?;
        crate::weights::load_checked(&weights, dtype, device, |vb| ConditionUNet::new(vb, &cfg))
    }

    /// Caps the attention scores materialised at once (memory-efficient attention).
    pub fn set_max_score_elements(&mut self, n: usize) {
        for b in &mut self.down_blocks {
            b.set_max_score_elements(n);
        }
        self.mid_block.set_max_score_elements(n);
        for b in &mut self.up_blocks {
            b.set_max_score_elements(n);
        }
    }

    /// One denoising evaluation: `sample` [B, in, h, w], `timestep` [B] or [1], `context`
    /// [B, L, D], and optionally a ControlNet's residuals (already scaled) → [B, out, h, w].
    pub fn forward(&self, sample: &Tensor, timestep: &Tensor, context: &Tensor, control: Option<&ControlResiduals>) -> Result<Tensor> {
        let (b, c, _, _) = sample.dims4()?;
        if c != self.config.in_channels {
            return Err(ModelsError::Invalid(format!("U-Net input has {c} channels, the model expects {}", self.config.in_channels)));
        }
        let t = layout::per_example(timestep, b)?;
        let temb = self.time_embedding.forward(&self.time_proj.forward(&t)?.to_dtype(sample.dtype())?)?;
        let mut x = self.conv_in.forward(sample)?;
        let mut stack = vec![x.clone()];
        for block in &self.down_blocks {
            let (y, states) = block.forward(&x, &temb, context)?;
            x = y;
            stack.extend(states);
        }
        if let Some(r) = control {
            if r.down.len() != stack.len() {
                return Err(ModelsError::Invalid(format!("the ControlNet gives {} residuals, the U-Net has {} skips", r.down.len(), stack.len())));
            }
            stack = stack.iter().zip(&r.down).map(|(s, d)| s + d).collect::<CResult<Vec<_>>>()?;
        }
        x = self.mid_block.forward(&x, &temb, context)?;
        if let Some(r) = control {
            x = (x + &r.mid)?;
        }
        for block in &self.up_blocks {
            let k = block.layers();
            let skips = stack.split_off(stack.len() - k);
            let size = stack.last().map(|s| s.dims4()).transpose()?.map(|(_, _, h, w)| (h, w));
            x = block.forward(&x, &skips, &temb, context, size)?;
        }
        Ok(self.conv_out.forward(&self.conv_norm_out.forward_silu(&x)?)?)
    }
}
