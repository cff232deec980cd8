//! The triple-head U-Net (`UNet2DConditionModelPBR`, official-pipeline.md §1): three branches
//! (albedo, roughness-metallic, bump) of conv_in, the first down block, the last up block,
//! norm_out and conv_out around one shared middle; fused by `conv_down`/`conv_down_res`.

use std::path::Path;

use candle_core::{DType, Device, Module, Result as CResult, Tensor};
use candle_nn::VarBuilder;

use matany_kernels::norm::{GroupNorm, group_norm};

use matany_kernels::conv::{Conv2d, ConvConfig, conv2d};

use crate::config::UNetConfig;
use crate::error::{ModelsError, Result};
use crate::nn::blocks::{DownBlock, MidBlock, TimestepEmbedding, Timesteps, UpBlock};
use crate::unet::layout;

/// The three heads, in channel order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Head {
    /// Albedo.
    Albedo = 0,
    /// Roughness-metallic.
    RoughMetal = 1,
    /// Bump (tangent-space normal).
    Bump = 2,
}

/// How the input channels are split among the heads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputLayout {
    /// Estimator: head i sees [noisy_i, condition…] (image, normal, mask).
    Estimator,
    /// Refiner (`uv_cond`): head i sees [noisy_i, material_i, ccm] from
    /// [noisy ×3, ccm, albedo, rm, bump].
    Refiner,
}

const PAD1: ConvConfig = ConvConfig { padding: 1, stride: 1 };

/// The model.
#[derive(Debug, Clone)]
pub struct TripleHeadUNet {
    conv_in: Vec<Conv2d>,
    time_proj: Timesteps,
    time_embedding: TimestepEmbedding,
    down_blocks_outer: Vec<DownBlock>,
    conv_down: Conv2d,
    conv_down_res: Conv2d,
    down_blocks: Vec<DownBlock>,
    mid_block: MidBlock,
    up_blocks: Vec<UpBlock>,
    up_blocks_outer: Vec<UpBlock>,
    conv_norm_out: Vec<GroupNorm>,
    conv_out: Vec<Conv2d>,
    /// Channels per head (4 for latent models).
    pub head_channels: usize,
    /// How inputs map to heads.
    pub layout: InputLayout,
    /// The config it was built from.
    pub config: UNetConfig,
}

impl TripleHeadUNet {
    /// Builds the model; key names follow the reference exactly.
    pub fn new(vb: VarBuilder, cfg: &UNetConfig) -> CResult<Self> {
        let ch = &cfg.block_out_channels;
        let n = ch.len();
        let c0 = ch[0];
        let temb = c0 * 4;
        let hc = cfg.out_channels;
        let layout = if cfg.in_channels == 3 * hc { InputLayout::Refiner } else { InputLayout::Estimator };
        let down_cfg = |level: usize| layout::down_block(cfg, level);
        let heads3 =
            |name: &str, f: &dyn Fn(VarBuilder) -> CResult<Conv2d>| -> CResult<Vec<Conv2d>> { (0..3).map(|i| f(vb.pp(name).pp(i.to_string()))).collect() };
        let conv_in = heads3("conv_in", &|v| conv2d(cfg.in_channels, c0, 3, PAD1, v))?;
        let down_blocks_outer =
            (0..3).map(|i| DownBlock::new(vb.pp("down_blocks_outer").pp(i.to_string()), c0, c0, down_cfg(0))).collect::<CResult<Vec<_>>>()?;
        let conv_down = conv2d(3 * c0, c0, 3, PAD1, vb.pp("conv_down"))?;
        let conv_down_res = conv2d(3 * c0, c0, 3, PAD1, vb.pp("conv_down_res"))?;
        // Shared down blocks are SD's levels 1..n, stored as down_blocks.0..n−1.
        let down_blocks =
            (1..n).map(|l| DownBlock::new(vb.pp("down_blocks").pp((l - 1).to_string()), ch[l - 1], ch[l], down_cfg(l))).collect::<CResult<Vec<_>>>()?;
        let mid_block = MidBlock::new(vb.pp("mid_block"), ch[n - 1], layout::mid_resnet(cfg), layout::transformer(cfg, n - 1))?;
        // Up blocks follow diffusers' reversed bookkeeping; SD's up block i (level n−1−i).
        let up_cfg = |i: usize| layout::up_block(cfg, i);
        let up_channels = |i: usize| layout::up_channels(cfg, i);
        let up_blocks = (0..n - 1)
            .map(|i| {
                let (input, prev, out) = up_channels(i);
                UpBlock::new(vb.pp("up_blocks").pp(i.to_string()), input, prev, out, up_cfg(i))
            })
            .collect::<CResult<Vec<_>>>()?;
        let up_blocks_outer = (0..3)
            .map(|h| {
                let (input, prev, out) = up_channels(n - 1);
                UpBlock::new(vb.pp("up_blocks_outer").pp(h.to_string()), input, prev, out, up_cfg(n - 1))
            })
            .collect::<CResult<Vec<_>>>()?;
        let conv_norm_out =
            (0..3).map(|i| group_norm(cfg.norm_num_groups, c0, cfg.norm_eps, vb.pp("conv_norm_out").pp(i.to_string()))).collect::<CResult<Vec<_>>>()?;
        let conv_out = heads3("conv_out", &|v| conv2d(c0, hc, 3, PAD1, v))?;
        Ok(Self {
            conv_in,
            time_proj: Timesteps::new(c0, cfg.flip_sin_to_cos, cfg.freq_shift),
            time_embedding: TimestepEmbedding::new(vb.pp("time_embedding"), c0, temb)?,
            down_blocks_outer,
            conv_down,
            conv_down_res,
            down_blocks,
            mid_block,
            up_blocks,
            up_blocks_outer,
            conv_norm_out,
            conv_out,
            head_channels: hc,
            layout,
            config: cfg.clone(),
        })
    }

    /// Loads a diffusers-layout `unet/` folder (config.json + safetensors).
    pub fn load(dir: &Path, dtype: DType, device: &Device) -> Result<Self> {
        let cfg = UNetConfig::from_file(&dir.join("config.json"))?;
        let weights = crate::weights::find_weights(dir)?;
        crate::weights::load_checked(&weights, dtype, device, |vb| TripleHeadUNet::new(vb, &cfg))
    }

    /// Caps the attention scores materialised at once (memory-efficient attention).
    pub fn set_max_score_elements(&mut self, n: usize) {
        for b in self.down_blocks_outer.iter_mut().chain(&mut self.down_blocks) {
            b.set_max_score_elements(n);
        }
        self.mid_block.set_max_score_elements(n);
        for b in self.up_blocks.iter_mut().chain(&mut self.up_blocks_outer) {
            b.set_max_score_elements(n);
        }
    }

    /// Channels of `sample` this model expects.
    pub fn sample_channels(&self) -> usize {
        match self.layout {
            InputLayout::Estimator => 3 * self.head_channels + (self.config.in_channels - self.head_channels),
            InputLayout::Refiner => 7 * self.head_channels,
        }
    }

    /// Head `i`'s input slice of `sample`.
    fn head_input(&self, sample: &Tensor, i: usize) -> CResult<Tensor> {
        let hc = self.head_channels;
        let noisy = sample.narrow(1, hc * i, hc)?;
        match self.layout {
            InputLayout::Estimator => {
                let cond = sample.narrow(1, 3 * hc, sample.dim(1)? - 3 * hc)?;
                Tensor::cat(&[&noisy, &cond], 1)
            }
            InputLayout::Refiner => {
                let ccm = sample.narrow(1, 3 * hc, hc)?;
                let material = sample.narrow(1, 4 * hc + hc * i, hc)?;
                Tensor::cat(&[&noisy, &material, &ccm], 1)
            }
        }
    }

    /// One denoising evaluation: `sample` [B, 12 + C_cond, h, w] (see [`InputLayout`]),
    /// `timestep` [B] or [1], `context` [B, 77, D] → [B, 3·head_channels, h, w] ordered
    /// albedo | rm | bump.
    pub fn forward(&self, sample: &Tensor, timestep: &Tensor, context: &Tensor) -> Result<Tensor> {
        let (b, c, _, _) = sample.dims4()?;
        if c != self.sample_channels() {
            return Err(ModelsError::Invalid(format!("U-Net input has {c} channels, the model expects {}", self.sample_channels())));
        }
        let t = layout::per_example(timestep, b)?;
        let dtype = sample.dtype();
        let temb = self.time_embedding.forward(&self.time_proj.forward(&t)?.to_dtype(dtype)?)?;
        // Per head: conv_in and the first down block; the skip stack gets
        // [conv_in_i, r0_i, r1_i] for each head in turn.
        let mut stack: Vec<Tensor> = Vec::new();
        let mut downs = Vec::with_capacity(3);
        for i in 0..3 {
            let h = self.conv_in[i].forward(&self.head_input(sample, i)?)?;
            let (d, mut states) = self.down_blocks_outer[i].forward(&h, &temb, context)?;
            // The downsampled state is replaced by conv_down_res below.
            states.pop();
            stack.push(h);
            stack.extend(states);
            downs.push(d);
        }
        let fused = Tensor::cat(&downs, 1)?;
        let mut x = self.conv_down.forward(&fused)?;
        stack.push(self.conv_down_res.forward(&fused)?);
        for block in &self.down_blocks {
            let (y, states) = block.forward(&x, &temb, context)?;
            x = y;
            stack.extend(states);
        }
        x = self.mid_block.forward(&x, &temb, context)?;
        for block in &self.up_blocks {
            let k = block.layers();
            let skips = stack.split_off(stack.len() - k);
            // Upsample to the next skip's size (diffusers' forward_upsample_size for odd sizes).
            let size = stack.last().map(|s| s.dims4()).transpose()?.map(|(_, _, h, w)| (h, w));
            x = block.forward(&x, &skips, &temb, context, size)?;
        }
        // The 3 · layers remaining skips are consumed from the front, one group per head.
        let per_head = self.up_blocks_outer[0].layers();
        let mut outs = Vec::with_capacity(3);
        for i in 0..3 {
            let skips = &stack[per_head * i..per_head * (i + 1)];
            let y = self.up_blocks_outer[i].forward(&x, skips, &temb, context, None)?;
            let y = self.conv_out[i].forward(&self.conv_norm_out[i].forward_silu(&y)?)?;
            outs.push(y);
        }
        Ok(Tensor::cat(&outs, 1)?)
    }
}
