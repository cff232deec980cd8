//! Group normalization, optionally fused with the SiLU that follows it in every resnet, and
//! layer normalization over the last dimension, each as one CPU kernel forward and one
//! backward.
//!
//! candle-nn's GroupNorm is a chain of eight tensor operations; under autograd each keeps its
//! inputs and runs its own backward (broadcasts and reductions), which made normalization the
//! second cost of a training step. Here one pass computes each group's statistics and writes
//! the output, and the backward is the closed form
//! dx = rstd · (ĝ − mean(ĝ) − x̂ · mean(ĝ x̂)) with ĝ = γ · ∂L/∂z per group.

use std::sync::{Arc, OnceLock};

use candle_core::{CpuStorage, CustomOp3, DType, Layout, Module, Result, Shape, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;

#[derive(Debug, Clone)]
struct GroupNormOp {
    groups: usize,
    eps: f32,
    silu: bool,
    /// The forward pass's statistics, kept for the backward: the graph holds this op between
    /// the two, and recomputing them is two more passes over the input.
    kept: Arc<OnceLock<Vec<(f32, f32)>>>,
}

use crate::{contiguous_f32, rows_per_task, simd, unpack_gradients};

impl GroupNormOp {
    /// Per (batch, group): mean and 1/std.
    fn stats(&self, x: &[f32], b: usize, c: usize, hw: usize) -> Vec<(f32, f32)> {
        let cg = c / self.groups;
        (0..b * self.groups)
            .into_par_iter()
            .map(|bg| {
                let mut m = (0.0, 0.0);
                simd::moments(&x[bg * cg * hw..(bg + 1) * cg * hw], &mut m);
                (m.0 as f32, (1.0 / (m.1 + self.eps as f64).sqrt()) as f32)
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
        let mut out = crate::zeros(x.len());
        let stats = self.kept.get_or_init(|| stats);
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
        let affine = Tensor::cat(&[gamma, beta], 0)?;
        let all = x.contiguous()?.apply_op3_no_bwd(&grad.contiguous()?, &affine, &GroupNormGrad(self.clone()))?;
        unpack_gradients(&all, [Some(x), Some(gamma), Some(beta)])
    }
}

/// The backward of [`GroupNormOp`] on (x, ∂L/∂y, [γ, β]), as one flat tensor
/// [∂L/∂x, ∂L/∂γ, ∂L/∂β]: two passes per group straight over candle's storage, with the
/// group's means of ĝ and ĝx̂ taken from the per-channel sums (mean ĝ = Σ_c γ_c Σ ∂L/∂z, and
/// likewise for ĝx̂), so nothing but the result is allocated.
#[derive(Debug, Clone)]
struct GroupNormGrad(GroupNormOp);

impl CustomOp3 for GroupNormGrad {
    fn name(&self) -> &'static str {
        "group-norm-silu-grad"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, grad, affine) = (contiguous_f32(self.name(), s1, l1)?, contiguous_f32(self.name(), s2, l2)?, contiguous_f32(self.name(), s3, l3)?);
        let dims = l1.dims();
        let (b, c) = (dims[0], dims[1]);
        let hw: usize = dims[2..].iter().product();
        let GroupNormGrad(op) = self;
        let cg = c / op.groups;
        if grad.len() != x.len() || affine.len() != 2 * c {
            candle_core::bail!("{}: gradient or affine parameters do not match the input", self.name());
        }
        let (gamma, beta) = affine.split_at(c);
        let recomputed;
        let stats = match op.kept.get() {
            Some(kept) if kept.len() == b * op.groups => kept,
            _ => {
                recomputed = op.stats(x, b, c, hw);
                &recomputed
            }
        };
        let n = x.len();
        let mut out = crate::zeros(n + 2 * c);
        let (dx, params) = out.split_at_mut(n);
        let per_group: Vec<Vec<(f32, f32)>> = dx
            .par_chunks_mut(cg * hw)
            .enumerate()
            .map(|(bg, dx)| {
                let g0 = (bg % op.groups) * cg;
                let span = bg * cg * hw..(bg + 1) * cg * hw;
                let src = (&x[span.clone()], &grad[span]);
                let aff = (&gamma[g0..g0 + cg], &beta[g0..g0 + cg]);
                let mut chan = vec![(0f32, 0f32); cg];
                simd::group_norm_grad_sums(src, aff, stats[bg], op.silu, &mut chan, dx);
                let count = (cg * hw) as f64;
                let mean_g = chan.iter().zip(aff.0).map(|(&(_, db), &g)| (db * g) as f64).sum::<f64>() / count;
                let mean_gx = chan.iter().zip(aff.0).map(|(&(dg, _), &g)| (dg * g) as f64).sum::<f64>() / count;
                simd::group_norm_grad_input(src.0, aff.0, stats[bg], (mean_g as f32, mean_gx as f32), dx);
                chan
            })
            .collect();
        let (dgamma, dbeta) = params.split_at_mut(c);
        for (bg, chan) in per_group.into_iter().enumerate() {
            let g0 = (bg % op.groups) * cg;
            for (j, (dg, db)) in chan.into_iter().enumerate() {
                dgamma[g0 + j] += dg;
                dbeta[g0 + j] += db;
            }
        }
        Ok((CpuStorage::F32(out), Shape::from(n + 2 * c)))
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
            return x.contiguous()?.apply_op3(&self.weight, &self.bias, GroupNormOp { groups: self.groups, eps: self.eps as f32, silu, kept: Arc::default() });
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

/// Layer normalization of each row (the last dimension) of x, then γ x̂ + β.
///
/// Written here because candle-nn's fused layer norm has no backward (it is applied with
/// `apply_op3_no_bwd`): under it, γ, β and everything upstream of the norm got no gradient
/// from the normalized branch. Its composite fallback differentiates, as seven tensor ops.
#[derive(Debug, Clone, Copy)]
struct LayerNormOp {
    eps: f32,
}

impl LayerNormOp {
    /// Mean and 1/std of one row.
    fn stats(&self, row: &[f32]) -> (f32, f32) {
        let mut m = (0.0, 0.0);
        simd::moments(row, &mut m);
        (m.0 as f32, (1.0 / (m.1 + self.eps as f64).sqrt()) as f32)
    }

    /// The row length of `x`, against parameters (γ, β) that must each hold one value per
    /// column.
    fn check(&self, x: &Layout, params: &[&[f32]]) -> Result<usize> {
        let n = x.dims().last().copied().unwrap_or(0);
        if n == 0 || params.iter().any(|p| p.len() != n) {
            let widths: Vec<usize> = params.iter().map(|p| p.len()).collect();
            candle_core::bail!("layer-norm: input {:?} against parameters of {widths:?} values", x.dims());
        }
        Ok(n)
    }
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "layer-norm"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, gamma, beta) = (contiguous_f32(self.name(), s1, l1)?, contiguous_f32(self.name(), s2, l2)?, contiguous_f32(self.name(), s3, l3)?);
        let n = self.check(l1, &[gamma, beta])?;
        let mut out = crate::zeros(x.len());
        let rows = rows_per_task(n) * n;
        out.par_chunks_mut(rows).zip(x.par_chunks(rows)).for_each(|(dst, src)| {
            for (y, x) in dst.chunks_mut(n).zip(src.chunks(n)) {
                let (mean, rstd) = self.stats(x);
                for (((y, &x), &g), &b) in y.iter_mut().zip(x).zip(gamma).zip(beta) {
                    *y = ((x - mean) * rstd).mul_add(g, b);
                }
            }
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, gamma: &Tensor, beta: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let all = x.contiguous()?.apply_op3_no_bwd(&grad.contiguous()?, gamma, &LayerNormGrad(*self))?;
        unpack_gradients(&all, [Some(x), Some(gamma), Some(beta)])
    }
}

/// The backward of [`LayerNormOp`] on (x, ∂L/∂y, γ), as one flat tensor [∂x, ∂γ, ∂β]: per row
/// ∂x = rstd · (ĝ − mean(ĝ) − x̂ · mean(ĝ x̂)) with ĝ = γ ⊙ ∂y; ∂γ = Σ ∂y ⊙ x̂ and ∂β = Σ ∂y
/// over the rows, summed per task and then across tasks.
#[derive(Debug, Clone, Copy)]
struct LayerNormGrad(LayerNormOp);

impl CustomOp3 for LayerNormGrad {
    fn name(&self) -> &'static str {
        "layer-norm-grad"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, grad, gamma) = (contiguous_f32(self.name(), s1, l1)?, contiguous_f32(self.name(), s2, l2)?, contiguous_f32(self.name(), s3, l3)?);
        let LayerNormGrad(op) = *self;
        let n = op.check(l1, &[gamma])?;
        if grad.len() != x.len() {
            candle_core::bail!("{}: gradient {:?} does not match the input {:?}", self.name(), l2.dims(), l1.dims());
        }
        let len = x.len();
        let mut out = crate::zeros(len + 2 * n);
        let (dx, params) = out.split_at_mut(len);
        let rows = rows_per_task(n) * n;
        let partials: Vec<Vec<f32>> = dx
            .par_chunks_mut(rows)
            .zip(x.par_chunks(rows).zip(grad.par_chunks(rows)))
            .map(|(dx, (x, dy))| {
                // [∂γ | ∂β] of this task's rows.
                let mut sums = vec![0f32; 2 * n];
                let (dgamma, dbeta) = sums.split_at_mut(n);
                for ((dx, x), dy) in dx.chunks_mut(n).zip(x.chunks(n)).zip(dy.chunks(n)) {
                    let (mean, rstd) = op.stats(x);
                    let (mut sum_g, mut sum_gx) = (0f32, 0f32);
                    for ((&x, &dy), &g) in x.iter().zip(dy).zip(gamma) {
                        let xh = (x - mean) * rstd;
                        sum_g += g * dy;
                        sum_gx += g * dy * xh;
                    }
                    let (mean_g, mean_gx) = (sum_g / n as f32, sum_gx / n as f32);
                    for (i, ((dx, &x), &dy)) in dx.iter_mut().zip(x).zip(dy).enumerate() {
                        let xh = (x - mean) * rstd;
                        *dx = rstd * (gamma[i] * dy - mean_g - xh * mean_gx);
                        dgamma[i] += dy * xh;
                        dbeta[i] += dy;
                    }
                }
                sums
            })
            .collect();
        for part in partials {
            for (p, v) in params.iter_mut().zip(part) {
                *p += v;
            }
        }
        Ok((CpuStorage::F32(out), Shape::from(len + 2 * n)))
    }
}

/// LayerNorm over the last dimension with affine `weight`/`bias` (candle-nn's and diffusers'
/// keys), differentiable in all three inputs.
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if x.device().is_cpu() && x.dtype() == DType::F32 {
            return x.contiguous()?.apply_op3(&self.weight, &self.bias, LayerNormOp { eps: self.eps as f32 });
        }
        // Accelerators and half precision: candle-nn's composite layer norm, which differentiates.
        candle_nn::ops::layer_norm_slow(x, &self.weight, &self.bias, self.eps as f32)
    }
}

/// A layer norm over rows of `size` from `vb` (weight initialized to 1, bias to 0).
pub fn layer_norm(size: usize, eps: f64, vb: VarBuilder) -> Result<LayerNorm> {
    let weight = vb.get_with_hints(size, "weight", candle_nn::Init::Const(1.0))?;
    let bias = vb.get_with_hints(size, "bias", candle_nn::Init::Const(0.0))?;
    Ok(LayerNorm { weight, bias, eps })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::max_diff;
    use candle_core::{Device, Var};

    #[test]
    fn matches_candle_s_group_norm_and_its_gradients() {
        let dev = Device::Cpu;
        // 15 and 35 pixels per channel: all tail, and vector lanes plus a tail.
        for (silu, w) in [(false, 3), (true, 3), (false, 7), (true, 7)] {
            let x = Var::from_tensor(&(crate::seeded::randn(0f32, 2.0, (2, 8, 5, w), &dev).unwrap() + 0.7).unwrap()).unwrap();
            let g = Var::from_tensor(&crate::seeded::randn(1f32, 0.3, 8, &dev).unwrap()).unwrap();
            let b = Var::from_tensor(&crate::seeded::randn(0f32, 0.3, 8, &dev).unwrap()).unwrap();
            let ours = GroupNorm { weight: g.as_tensor().clone(), bias: b.as_tensor().clone(), groups: 4, eps: 1e-5 };
            let reference = candle_nn::GroupNorm::new(g.as_tensor().clone(), b.as_tensor().clone(), 8, 4, 1e-5).unwrap();
            let y1 = ours.apply(x.as_tensor(), silu).unwrap();
            let mut y2 = reference.forward(x.as_tensor()).unwrap();
            if silu {
                y2 = y2.silu().unwrap();
            }
            assert!(max_diff(&y1, &y2) < 1e-5, "forward silu={silu}");
            let w = crate::seeded::randn(0f32, 1.0, y1.dims(), &dev).unwrap();
            let g1 = (y1 * &w).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (y2 * &w).unwrap().sum_all().unwrap().backward().unwrap();
            for v in [&x, &g, &b] {
                let d = max_diff(g1.get(v.as_tensor()).unwrap(), g2.get(v.as_tensor()).unwrap());
                assert!(d < 1e-4, "gradient silu={silu}: {d}");
            }
        }
    }

    #[test]
    fn layer_norm_matches_candle_s_composite_and_its_gradients() {
        let dev = Device::Cpu;
        // Rows of 5 (all tail) and 96 columns; 1,500 rows of 96 span three rayon tasks, so ∂γ
        // and ∂β are summed across tasks.
        for (rows, n) in [(7, 5), (1500, 96)] {
            let x = Var::from_tensor(&(crate::seeded::randn(0f32, 2.0, (rows, n), &dev).unwrap() + 0.7).unwrap()).unwrap();
            let g = Var::from_tensor(&crate::seeded::randn(1f32, 0.3, n, &dev).unwrap()).unwrap();
            let b = Var::from_tensor(&crate::seeded::randn(0f32, 0.3, n, &dev).unwrap()).unwrap();
            let ours = LayerNorm { weight: g.as_tensor().clone(), bias: b.as_tensor().clone(), eps: 1e-5 };
            let y1 = ours.forward(x.as_tensor()).unwrap();
            let y2 = candle_nn::ops::layer_norm_slow(x.as_tensor(), g.as_tensor(), b.as_tensor(), 1e-5).unwrap();
            assert!(max_diff(&y1, &y2) < 1e-5, "forward {rows}×{n}");
            let w = crate::seeded::randn(0f32, 1.0, y1.dims(), &dev).unwrap();
            let g1 = (y1 * &w).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (y2 * &w).unwrap().sum_all().unwrap().backward().unwrap();
            for (name, v) in [("x", &x), ("γ", &g), ("β", &b)] {
                let (a, r) = (g1.get(v.as_tensor()).unwrap(), g2.get(v.as_tensor()).unwrap());
                let scale = r.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap().max(1.0);
                let d = max_diff(a, r);
                assert!(d < 1e-5 * scale, "∂{name} {rows}×{n}: {d} (largest {scale})");
            }
        }
    }

    #[test]
    fn layer_norm_rejects_parameters_of_the_wrong_width() {
        let dev = Device::Cpu;
        let x = Tensor::zeros((3, 8), DType::F32, &dev).unwrap();
        let ours = LayerNorm { weight: Tensor::ones(7, DType::F32, &dev).unwrap(), bias: Tensor::zeros(7, DType::F32, &dev).unwrap(), eps: 1e-5 };
        assert!(ours.forward(&x).is_err());
    }
}
