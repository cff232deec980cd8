//! U-Net blocks as diffusers 0.28 defines them (`unet_2d_blocks.py`): down, mid and up blocks
//! with and without cross-attention, and the VAE's encoder/decoder blocks.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Linear, VarBuilder, linear};

use super::attention::{Transformer2D, TransformerConfig};
use super::resnet::{Downsample2D, ResnetBlock2D, ResnetConfig, Upsample2D};

/// Sinusoidal timestep features (`get_timestep_embedding`): frequencies
/// exp(−ln(10⁴)·k/(half − shift)), [sin, cos] or [cos, sin] with `flip_sin_to_cos`.
#[derive(Debug, Clone, Copy)]
pub struct Timesteps {
    channels: usize,
    flip_sin_to_cos: bool,
    shift: f64,
}

impl Timesteps {
    /// Features of width `channels`.
    pub fn new(channels: usize, flip_sin_to_cos: bool, shift: f64) -> Self {
        Self { channels, flip_sin_to_cos, shift }
    }

    /// `t` [B] (f32) → [B, channels].
    pub fn forward(&self, t: &Tensor) -> Result<Tensor> {
        let half = self.channels / 2;
        let freqs: Vec<f32> = (0..half).map(|k| (-(10000f64.ln()) * k as f64 / (half as f64 - self.shift)).exp() as f32).collect();
        let freqs = Tensor::new(freqs.as_slice(), t.device())?.unsqueeze(0)?;
        let args = t.to_dtype(candle_core::DType::F32)?.unsqueeze(1)?.broadcast_mul(&freqs)?;
        let (sin, cos) = (args.sin()?, args.cos()?);
        if self.flip_sin_to_cos { Tensor::cat(&[cos, sin], 1) } else { Tensor::cat(&[sin, cos], 1) }
    }
}

/// `linear_2(silu(linear_1(x)))`.
#[derive(Debug, Clone)]
pub struct TimestepEmbedding {
    linear_1: Linear,
    linear_2: Linear,
}

impl TimestepEmbedding {
    /// From `channels` to `dim`.
    pub fn new(vb: VarBuilder, channels: usize, dim: usize) -> Result<Self> {
        Ok(Self { linear_1: linear(channels, dim, vb.pp("linear_1"))?, linear_2: linear(dim, dim, vb.pp("linear_2"))? })
    }

    /// Embeds the features.
    pub fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        self.linear_2.forward(&self.linear_1.forward(xs)?.silu()?)
    }
}

/// What a down or up block is made of.
#[derive(Debug, Clone, Copy)]
pub struct BlockConfig {
    /// Resnets (down: layers_per_block; up: layers_per_block + 1).
    pub layers: usize,
    /// Resnet settings.
    pub resnet: ResnetConfig,
    /// Cross-attention settings, or None for a plain block.
    pub attention: Option<TransformerConfig>,
    /// Whether the block changes resolution at its end.
    pub resample: bool,
    /// Downsampler padding.
    pub downsample_padding: usize,
}

/// DownBlock2D / CrossAttnDownBlock2D.
#[derive(Debug, Clone)]
pub struct DownBlock {
    resnets: Vec<ResnetBlock2D>,
    attentions: Vec<Transformer2D>,
    downsampler: Option<Downsample2D>,
}

impl DownBlock {
    /// A block from `in_channels` to `out_channels`.
    pub fn new(vb: VarBuilder, in_channels: usize, out_channels: usize, cfg: BlockConfig) -> Result<Self> {
        let resnets = (0..cfg.layers)
            .map(|i| ResnetBlock2D::new(vb.pp("resnets").pp(i.to_string()), if i == 0 { in_channels } else { out_channels }, out_channels, cfg.resnet))
            .collect::<Result<Vec<_>>>()?;
        let attentions = match cfg.attention {
            Some(a) => (0..cfg.layers).map(|i| Transformer2D::new(vb.pp("attentions").pp(i.to_string()), out_channels, a)).collect::<Result<Vec<_>>>()?,
            None => Vec::new(),
        };
        let downsampler = if cfg.resample { Some(Downsample2D::new(vb.pp("downsamplers").pp("0"), out_channels, cfg.downsample_padding)?) } else { None };
        Ok(Self { resnets, attentions, downsampler })
    }

    /// Returns the output and the skip states (one per resnet, plus the downsampled output).
    pub fn forward(&self, xs: &Tensor, temb: &Tensor, context: &Tensor) -> Result<(Tensor, Vec<Tensor>)> {
        let mut xs = xs.clone();
        let mut states = Vec::with_capacity(self.resnets.len() + 1);
        for (i, r) in self.resnets.iter().enumerate() {
            xs = r.forward(&xs, Some(temb))?;
            if let Some(a) = self.attentions.get(i) {
                xs = a.forward(&xs, context)?;
            }
            states.push(xs.clone());
        }
        if let Some(d) = &self.downsampler {
            xs = d.forward(&xs)?;
            states.push(xs.clone());
        }
        Ok((xs, states))
    }

    /// Caps attention memory.
    pub fn set_max_score_elements(&mut self, n: usize) {
        self.attentions.iter_mut().for_each(|a| a.set_max_score_elements(n));
    }
}

/// UpBlock2D / CrossAttnUpBlock2D.
#[derive(Debug, Clone)]
pub struct UpBlock {
    resnets: Vec<ResnetBlock2D>,
    attentions: Vec<Transformer2D>,
    upsampler: Option<Upsample2D>,
}

impl UpBlock {
    /// diffusers' channel bookkeeping: resnet i takes the previous output (`prev_out` for the
    /// first) plus a skip of `out_channels`, except the last, whose skip has `in_channels`.
    pub fn new(vb: VarBuilder, in_channels: usize, prev_out: usize, out_channels: usize, cfg: BlockConfig) -> Result<Self> {
        let resnets = (0..cfg.layers)
            .map(|i| {
                let skip = if i == cfg.layers - 1 { in_channels } else { out_channels };
                let input = if i == 0 { prev_out } else { out_channels };
                ResnetBlock2D::new(vb.pp("resnets").pp(i.to_string()), input + skip, out_channels, cfg.resnet)
            })
            .collect::<Result<Vec<_>>>()?;
        let attentions = match cfg.attention {
            Some(a) => (0..cfg.layers).map(|i| Transformer2D::new(vb.pp("attentions").pp(i.to_string()), out_channels, a)).collect::<Result<Vec<_>>>()?,
            None => Vec::new(),
        };
        let upsampler = if cfg.resample { Some(Upsample2D::new(vb.pp("upsamplers").pp("0"), out_channels)?) } else { None };
        Ok(Self { resnets, attentions, upsampler })
    }

    /// Number of skip states the block consumes.
    pub fn layers(&self) -> usize {
        self.resnets.len()
    }

    /// `skips` are consumed from the end, as diffusers pops `res_hidden_states_tuple`.
    pub fn forward(&self, xs: &Tensor, skips: &[Tensor], temb: &Tensor, context: &Tensor, upsample_size: Option<(usize, usize)>) -> Result<Tensor> {
        let mut xs = xs.clone();
        for (i, r) in self.resnets.iter().enumerate() {
            xs = Tensor::cat(&[&xs, &skips[skips.len() - 1 - i]], 1)?;
            xs = r.forward(&xs, Some(temb))?;
            if let Some(a) = self.attentions.get(i) {
                xs = a.forward(&xs, context)?;
            }
        }
        match &self.upsampler {
            Some(u) => u.forward(&xs, upsample_size),
            None => Ok(xs),
        }
    }

    /// Caps attention memory.
    pub fn set_max_score_elements(&mut self, n: usize) {
        self.attentions.iter_mut().for_each(|a| a.set_max_score_elements(n));
    }
}

/// UNetMidBlock2DCrossAttn: resnet, (transformer, resnet) × layers.
#[derive(Debug, Clone)]
pub struct MidBlock {
    resnets: Vec<ResnetBlock2D>,
    attentions: Vec<Transformer2D>,
}

impl MidBlock {
    /// With `attention` None this is the VAE's UNetMidBlock2D (whose attention is a
    /// single-head self-attention, built by [`MidBlock::new_vae`]).
    pub fn new(vb: VarBuilder, channels: usize, resnet: ResnetConfig, attention: TransformerConfig) -> Result<Self> {
        let resnets = (0..2).map(|i| ResnetBlock2D::new(vb.pp("resnets").pp(i.to_string()), channels, channels, resnet)).collect::<Result<Vec<_>>>()?;
        let attentions = vec![Transformer2D::new(vb.pp("attentions").pp("0"), channels, attention)?];
        Ok(Self { resnets, attentions })
    }

    /// Applies the block.
    pub fn forward(&self, xs: &Tensor, temb: &Tensor, context: &Tensor) -> Result<Tensor> {
        let mut xs = self.resnets[0].forward(xs, Some(temb))?;
        for (a, r) in self.attentions.iter().zip(&self.resnets[1..]) {
            xs = a.forward(&xs, context)?;
            xs = r.forward(&xs, Some(temb))?;
        }
        Ok(xs)
    }

    /// Caps attention memory.
    pub fn set_max_score_elements(&mut self, n: usize) {
        self.attentions.iter_mut().for_each(|a| a.set_max_score_elements(n));
    }
}

/// Applies `m` (candle's `Module`) — shorthand used by the models.
pub fn apply<M: Module>(m: &M, xs: &Tensor) -> Result<Tensor> {
    m.forward(xs)
}
