//! ResnetBlock2D, Downsample2D and Upsample2D as diffusers 0.28 defines them
//! (`diffusers/models/resnet.py`, `downsampling.py`, `upsampling.py`); field names are the
//! checkpoint's keys.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Linear, VarBuilder, linear};

use crate::nn::norm::{GroupNorm, group_norm};

use crate::nn::conv::{Conv2d, ConvConfig, conv2d};

/// `h = conv2(silu(norm2(conv1(silu(norm1(x))) + proj(silu(temb))))); out = (shortcut(x) + h) / s`.
#[derive(Debug, Clone)]
pub struct ResnetBlock2D {
    norm1: GroupNorm,
    conv1: Conv2d,
    time_emb_proj: Option<Linear>,
    norm2: GroupNorm,
    conv2: Conv2d,
    conv_shortcut: Option<Conv2d>,
    output_scale_factor: f64,
}

/// Settings shared by a block's resnets.
#[derive(Debug, Clone, Copy)]
pub struct ResnetConfig {
    /// GroupNorm groups.
    pub groups: usize,
    /// GroupNorm epsilon.
    pub eps: f64,
    /// Width of the time embedding, if the block takes one.
    pub temb_channels: Option<usize>,
    /// The residual sum is divided by this.
    pub output_scale_factor: f64,
}

const PAD1: ConvConfig = ConvConfig { padding: 1, stride: 1 };

impl ResnetBlock2D {
    /// A resnet from `in_channels` to `out_channels`.
    pub fn new(vb: VarBuilder, in_channels: usize, out_channels: usize, cfg: ResnetConfig) -> Result<Self> {
        let norm1 = group_norm(cfg.groups, in_channels, cfg.eps, vb.pp("norm1"))?;
        let conv1 = conv2d(in_channels, out_channels, 3, PAD1, vb.pp("conv1"))?;
        let time_emb_proj = match cfg.temb_channels {
            Some(t) => Some(linear(t, out_channels, vb.pp("time_emb_proj"))?),
            None => None,
        };
        let norm2 = group_norm(cfg.groups, out_channels, cfg.eps, vb.pp("norm2"))?;
        let conv2 = conv2d(out_channels, out_channels, 3, PAD1, vb.pp("conv2"))?;
        // diffusers: use_in_shortcut = in_channels != out_channels, a 1×1 convolution.
        let conv_shortcut = if in_channels != out_channels {
            Some(conv2d(in_channels, out_channels, 1, ConvConfig::default(), vb.pp("conv_shortcut"))?)
        } else {
            None
        };
        Ok(Self { norm1, conv1, time_emb_proj, norm2, conv2, conv_shortcut, output_scale_factor: cfg.output_scale_factor })
    }

    /// Applies the block; `temb` is [B, T].
    pub fn forward(&self, xs: &Tensor, temb: Option<&Tensor>) -> Result<Tensor> {
        let normed = self.norm1.forward_silu(xs)?;
        let h = match (temb, &self.time_emb_proj) {
            (Some(t), Some(proj)) => self.conv1.forward_plus(&normed, &proj.forward(&t.silu()?)?)?,
            _ => self.conv1.forward(&normed)?,
        };
        let h = self.conv2.forward(&self.norm2.forward_silu(&h)?)?;
        let shortcut = match &self.conv_shortcut {
            Some(c) => c.forward(xs)?,
            None => xs.clone(),
        };
        let out = (shortcut + h)?;
        if self.output_scale_factor == 1.0 { Ok(out) } else { out / self.output_scale_factor }
    }
}

/// A stride-2 3×3 convolution (`downsamplers.0.conv`).
#[derive(Debug, Clone)]
pub struct Downsample2D {
    conv: Conv2d,
}

impl Downsample2D {
    /// `padding` is the block's `downsample_padding` (1 in SD).
    pub fn new(vb: VarBuilder, channels: usize, padding: usize) -> Result<Self> {
        let cfg = ConvConfig { padding, stride: 2 };
        Ok(Self { conv: conv2d(channels, channels, 3, cfg, vb.pp("conv"))? })
    }

    /// Halves the resolution.
    pub fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        self.conv.forward(xs)
    }
}

/// Nearest-neighbour ×2 (or to a given size) then a 3×3 convolution (`upsamplers.0.conv`).
#[derive(Debug, Clone)]
pub struct Upsample2D {
    conv: Conv2d,
}

impl Upsample2D {
    /// An upsampler for `channels` channels.
    pub fn new(vb: VarBuilder, channels: usize) -> Result<Self> {
        Ok(Self { conv: conv2d(channels, channels, 3, PAD1, vb.pp("conv"))? })
    }

    /// Doubles the resolution, or resizes to `size` (to match an odd-sized skip).
    pub fn forward(&self, xs: &Tensor, size: Option<(usize, usize)>) -> Result<Tensor> {
        let (_, _, h, w) = xs.dims4()?;
        let (th, tw) = size.unwrap_or((2 * h, 2 * w));
        let up = xs.upsample_nearest2d(th, tw)?;
        self.conv.forward(&up)
    }
}
