//! Group normalization, optionally fused with the SiLU that follows it in every resnet, as one
//! CPU kernel forward and one backward.
//!
//! candle-nn's GroupNorm is a chain of eight tensor operations; under autograd each keeps its
//! inputs and runs its own backward (broadcasts and reductions), which made normalization the
//! second cost of a training step. Here one pass computes each group's statistics and writes
//! the output, and the backward is the closed form
//! dx = rstd · (ĝ − mean(ĝ) − x̂ · mean(ĝ x̂)) with ĝ = γ · ∂L/∂z per group.

use candle_core::{CpuStorage, CustomOp3, DType, Layout, Module, Result, Shape, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;

#[derive(Debug, Clone, Copy)]
struct GroupNormOp {
    groups: usize,
    eps: f32,
    silu: bool,
}

use crate::nn::{contiguous_f32, simd};

impl GroupNormOp {
    /// Per (batch, group): mean and 1/std.
    fn stats(&self, x: &[f32], b: usize, c: usize, hw: usize) -> Vec<(f32, f32)> {
        let cg = c / self.groups;
        (0..b * self.groups)
            .into_par_iter()
            .map(|bg| {
                let s = &x[bg * cg * hw..(bg + 1) * cg * hw];
                let n = s.len() as f64;
                let mean = s.iter().map(|&v| v as f64).sum::<f64>() / n;
                let var = s.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
                (mean as f32, (1.0 / (var + self.eps as f64).sqrt()) as f32)
            })
            .collect()
    }
}

impl CustomOp3 for GroupNormOp {
    fn name(&self) -> &'static str {
        "group-norm-silu"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, gamma, beta) = (contiguous_f32(self.name(), s1, l1)?, contiguous_f32(self.name(), s2, l2)?, contiguous_f32(self.name(), s3, l3)?);
        let dims = l1.dims();
        let (b, c) = (dims[0], dims[1]);
        let hw: usize = dims[2..].iter().product();
        let cg = c / self.groups;
        let stats = self.stats(x, b, c, hw);
        let mut out = vec![0f32; x.len()];
        out.par_chunks_mut(hw).enumerate().for_each(|(bc, dst)| {
            let ch = bc % c;
            let (mean, rstd) = stats[(bc / c) * self.groups + ch / cg];
            let (g, be) = (gamma[ch] * rstd, beta[ch] - mean * rstd * gamma[ch]);
            let src = &x[bc * hw..(bc + 1) * hw];
            if self.silu {
                simd::affine_silu(src, dst, g, be);
            } else {
                for (d, &v) in dst.iter_mut().zip(src) {
                    *d = v * g + be;
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from(dims)))
    }

    fn bwd(&self, x: &Tensor, gamma: &Tensor, beta: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let dims = x.dims().to_vec();
        let (b, c) = (dims[0], dims[1]);
        let hw: usize = dims[2..].iter().product();
        let cg = c / self.groups;
        let xs = x.flatten_all()?.to_vec1::<f32>()?;
        let gs = gamma.to_vec1::<f32>()?;
        let bs = beta.to_vec1::<f32>()?;
        let gr = grad.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
        let stats = self.stats(&xs, b, c, hw);
        // Per (batch, group): dx and the per-channel contributions to dγ, dβ.
        type GroupGrads = (Vec<f32>, Vec<(f32, f32)>);
        let per_group: Vec<GroupGrads> = (0..b * self.groups)
            .into_par_iter()
            .map(|bg| {
                let (mean, rstd) = stats[bg];
                let g0 = (bg % self.groups) * cg;
                let base = bg * cg * hw;
                let n = (cg * hw) as f64;
                let mut gz = vec![0f32; cg * hw];
                let mut xhat = vec![0f32; cg * hw];
                let mut chan = vec![(0f32, 0f32); cg];
                let src = (&xs[base..base + cg * hw], &gr[base..base + cg * hw]);
                let affine = (&gs[g0..g0 + cg], &bs[g0..g0 + cg]);
                simd::group_norm_grad(src, affine, (mean, rstd), self.silu, (&mut gz, &mut xhat), &mut chan);
                let mean_g = gz.iter().map(|&v| v as f64).sum::<f64>() / n;
                let mean_gx = gz.iter().zip(&xhat).map(|(&g, &xh)| (g * xh) as f64).sum::<f64>() / n;
                let dx: Vec<f32> = gz.iter().zip(&xhat).map(|(&g, &xh)| rstd * (g - mean_g as f32 - xh * mean_gx as f32)).collect();
                (dx, chan)
            })
            .collect();
        let mut dx = Vec::with_capacity(xs.len());
        let mut dgamma = vec![0f32; c];
        let mut dbeta = vec![0f32; c];
        for (bg, (d, chan)) in per_group.into_iter().enumerate() {
            dx.extend(d);
            let g0 = (bg % self.groups) * cg;
            for (j, (dg, db)) in chan.into_iter().enumerate() {
                dgamma[g0 + j] += dg;
                dbeta[g0 + j] += db;
            }
        }
        let dev = x.device();
        Ok((Some(Tensor::from_vec(dx, dims, dev)?), Some(Tensor::from_vec(dgamma, c, dev)?), Some(Tensor::from_vec(dbeta, c, dev)?)))
    }
}

/// GroupNorm over [B, C, …] with affine `weight`/`bias` (diffusers' keys), optionally
/// followed by SiLU in the same pass.
#[derive(Debug, Clone)]
pub struct GroupNorm {
    weight: Tensor,
    bias: Tensor,
    groups: usize,
    eps: f64,
}

impl GroupNorm {
    /// Loads `weight` and `bias` of `channels`.
    pub fn new(groups: usize, channels: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        if groups == 0 || !channels.is_multiple_of(groups) {
            candle_core::bail!("{channels} channels cannot form {groups} groups");
        }
        let weight = vb.get_with_hints(channels, "weight", candle_nn::Init::Const(1.0))?;
        let bias = vb.get_with_hints(channels, "bias", candle_nn::Init::Const(0.0))?;
        Ok(Self { weight, bias, groups, eps })
    }

    fn apply(&self, x: &Tensor, silu: bool) -> Result<Tensor> {
        if x.device().is_cpu() && x.dtype() == DType::F32 {
            return x.contiguous()?.apply_op3(&self.weight, &self.bias, GroupNormOp { groups: self.groups, eps: self.eps as f32, silu });
        }
        // Accelerators and half precision: candle's composite group norm.
        let c = x.dim(1)?;
        let gn = candle_nn::GroupNorm::new(self.weight.clone(), self.bias.clone(), c, self.groups, self.eps)?;
        let y = gn.forward(x)?;
        if silu { y.silu() } else { Ok(y) }
    }

    /// Normalizes then applies SiLU.
    pub fn forward_silu(&self, x: &Tensor) -> Result<Tensor> {
        self.apply(x, true)
    }
}

impl Module for GroupNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.apply(x, false)
    }
}

/// A group norm from `vb`.
pub fn group_norm(groups: usize, channels: usize, eps: f64, vb: VarBuilder) -> Result<GroupNorm> {
    GroupNorm::new(groups, channels, eps, vb)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn matches_candle_s_group_norm_and_its_gradients() {
        let dev = Device::Cpu;
        for silu in [false, true] {
            let x = Var::from_tensor(&(Tensor::randn(0f32, 2.0, (2, 8, 5, 3), &dev).unwrap() + 0.7).unwrap()).unwrap();
            let g = Var::from_tensor(&Tensor::randn(1f32, 0.3, 8, &dev).unwrap()).unwrap();
            let b = Var::from_tensor(&Tensor::randn(0f32, 0.3, 8, &dev).unwrap()).unwrap();
            let ours = GroupNorm { weight: g.as_tensor().clone(), bias: b.as_tensor().clone(), groups: 4, eps: 1e-5 };
            let reference = candle_nn::GroupNorm::new(g.as_tensor().clone(), b.as_tensor().clone(), 8, 4, 1e-5).unwrap();
            let y1 = ours.apply(x.as_tensor(), silu).unwrap();
            let mut y2 = reference.forward(x.as_tensor()).unwrap();
            if silu {
                y2 = y2.silu().unwrap();
            }
            assert!(max_diff(&y1, &y2) < 1e-5, "forward silu={silu}");
            let w = Tensor::randn(0f32, 1.0, y1.dims(), &dev).unwrap();
            let g1 = (y1 * &w).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (y2 * &w).unwrap().sum_all().unwrap().backward().unwrap();
            for v in [&x, &g, &b] {
                let d = max_diff(g1.get(v.as_tensor()).unwrap(), g2.get(v.as_tensor()).unwrap());
                assert!(d < 1e-4, "gradient silu={silu}: {d}");
            }
        }
    }
}
