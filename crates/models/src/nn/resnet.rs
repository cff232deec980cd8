//! ResnetBlock2D, Downsample2D and Upsample2D as diffusers 0.28 defines them
//! (`diffusers/models/resnet.py`, `downsampling.py`, `upsampling.py`); field names are the
//! checkpoint's keys.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, DType, Layout, Module, Result, Shape, Tensor};
use candle_nn::{Linear, VarBuilder, linear};
use rayon::prelude::*;

use matany_kernels::contiguous_f32;
use matany_kernels::conv::{Conv2d, ConvConfig, conv2d};
use matany_kernels::norm::{GroupNorm, group_norm};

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
        let conv_shortcut =
            if in_channels != out_channels { Some(conv2d(in_channels, out_channels, 1, ConvConfig::default(), vb.pp("conv_shortcut"))?) } else { None };
        Ok(Self { norm1, conv1, time_emb_proj, norm2, conv2, conv_shortcut, output_scale_factor: cfg.output_scale_factor })
    }

    /// Applies the block; `temb` is [B, T].
    pub fn forward(&self, xs: &Tensor, temb: Option<&Tensor>) -> Result<Tensor> {
        // The normalized input dies with this statement, before the second half allocates
        // (at the VAE's 512² that is 0.16 GB of peak).
        let h = match (self.norm1.forward_silu(xs)?, temb, &self.time_emb_proj) {
            (normed, Some(t), Some(proj)) => self.conv1.forward_plus(&normed, &proj.forward(&t.silu()?)?)?,
            (normed, ..) => self.conv1.forward(&normed)?,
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
        let up =
            if (th, tw) == (2 * h, 2 * w) && xs.device().is_cpu() && xs.dtype() == DType::F32 { xs.apply_op1(Double)? } else { xs.upsample_nearest2d(th, tw)? };
        self.conv.forward(&up)
    }
}

/// Nearest-neighbour doubling of [B, C, H, W] on the CPU (candle's kernel), with a backward
/// that sums each 2 × 2 block of the gradient: candle differentiates `upsample_nearest2d` as
/// a grouped convolution with a ones kernel, which its CPU backend runs one multiply-add at a
/// time.
struct Double;

impl CustomOp1 for Double {
    fn name(&self) -> &'static str {
        "upsample-nearest-2x"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        // candle's own forward; only its backward is replaced.
        let (b, c, h, w) = l.shape().dims4()?;
        Ok((s.upsample_nearest2d(l, 2 * h, 2 * w)?, Shape::from((b, c, 2 * h, 2 * w))))
    }

    fn bwd(&self, _x: &Tensor, _y: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad.contiguous()?.apply_op1_no_bwd(&BlockSum)?))
    }
}

/// Each 2 × 2 block of [B, C, 2H, 2W] summed: the gradient of [`Double`].
struct BlockSum;

impl CustomOp1 for BlockSum {
    fn name(&self) -> &'static str {
        "upsample-nearest-2x-grad"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = contiguous_f32(self.name(), s, l)?;
        let (b, c, h2, w2) = l.shape().dims4()?;
        let (h, w) = (h2 / 2, w2 / 2);
        let mut out = matany_kernels::zeros(b * c * h * w);
        out.par_chunks_mut(h * w).zip(g.par_chunks(h2 * w2)).for_each(|(dst, src)| {
            for (row, pair) in dst.chunks_exact_mut(w).zip(src.chunks_exact(2 * w2)) {
                let (top, bottom) = pair.split_at(w2);
                for (x, d) in row.iter_mut().enumerate() {
                    *d = top[2 * x] + top[2 * x + 1] + bottom[2 * x] + bottom[2 * x + 1];
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((b, c, h, w))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use matany_kernels::max_diff;

    #[test]
    fn doubling_and_its_gradient_match_candle_s_upsampling() {
        let dev = Device::Cpu;
        let x = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (2, 3, 5, 7), &dev).unwrap()).unwrap();
        let ours = x.as_tensor().apply_op1(Double).unwrap();
        let reference = x.as_tensor().upsample_nearest2d(10, 14).unwrap();
        assert_eq!(max_diff(&ours, &reference), 0.0);
        let wts = crate::seeded::randn(0f32, 1.0, (2, 3, 10, 14), &dev).unwrap();
        let g1 = (ours * &wts).unwrap().sum_all().unwrap().backward().unwrap();
        let g2 = (reference * &wts).unwrap().sum_all().unwrap().backward().unwrap();
        assert!(max_diff(g1.get(x.as_tensor()).unwrap(), g2.get(x.as_tensor()).unwrap()) < 1e-6);
    }
}
