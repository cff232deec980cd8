//! Element-wise and layout operations of the transformers, each a differentiable custom op:
//! softmax over the last dimension, GEGLU, and swapping the last two dimensions.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, D, DType, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::{contiguous_f32, rows_per_task, simd, transpose_window_par};

/// Whether `t` can go through this module's CPU kernels (f32 on the CPU); anything else takes
/// candle's own operations.
pub fn on_cpu_kernels(t: &Tensor) -> bool {
    t.device().is_cpu() && t.dtype() == DType::F32
}

/// Softmax over the last dimension in one vectorized pass per row (see [`simd`]); backward
/// is the closed form dx = y ⊙ (g − Σ g ⊙ y).
struct SoftmaxLastDim;

impl CustomOp1 for SoftmaxLastDim {
    fn name(&self) -> &'static str {
        "softmax-last-dim"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(self.name(), s, l)?;
        let n = l.dims().last().copied().unwrap_or(1).max(1);
        let mut out = crate::zeros(x.len());
        let task = rows_per_task(n) * n;
        out.par_chunks_mut(task).zip(x.par_chunks(task)).for_each(|(dst, src)| simd::softmax_rows(src, dst, n));
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, y: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let gy = (grad * y)?.sum_keepdim(D::Minus1)?;
        Ok(Some((y * grad.broadcast_sub(&gy)?)?))
    }
}

/// Softmax over the last dimension.
pub fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
    if on_cpu_kernels(x) { x.contiguous()?.apply_op1(SoftmaxLastDim) } else { candle_nn::ops::softmax_last_dim(x) }
}

/// GEGLU's gate, `h ⊙ gelu(g)` for `[h, g]` split along the last dimension, in one pass;
/// backward in one pass too.
struct Geglu;

impl CustomOp1 for Geglu {
    fn name(&self) -> &'static str {
        "geglu"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(self.name(), s, l)?;
        let mut dims = l.dims().to_vec();
        let two = dims.pop().unwrap_or(0);
        let n = two / 2;
        if n == 0 || !two.is_multiple_of(2) {
            candle_core::bail!("geglu needs an even, non-empty last dimension, got {two}");
        }
        dims.push(n);
        let mut out = crate::zeros(x.len() / 2);
        let rows = rows_per_task(n);
        out.par_chunks_mut(rows * n).zip(x.par_chunks(rows * two)).for_each(|(dst, src)| simd::geglu_rows(src, dst, n));
        Ok((CpuStorage::F32(out), Shape::from(dims)))
    }

    fn bwd(&self, x: &Tensor, _y: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(x.contiguous()?.apply_op2_no_bwd(&grad.contiguous()?, &GegluGrad)?))
    }
}

/// (x, ∂y) → ∂x for [`Geglu`], on the tensors' storage.
struct GegluGrad;

impl CustomOp2 for GegluGrad {
    fn name(&self) -> &'static str {
        "geglu-grad"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (xs, gs) = (contiguous_f32(self.name(), s1, l1)?, contiguous_f32(self.name(), s2, l2)?);
        let two = l1.dims().last().copied().unwrap_or(0);
        let n = two / 2;
        if n == 0 || gs.len() * 2 != xs.len() {
            candle_core::bail!("geglu-grad: input {:?} and gradient {:?} do not fit", l1.dims(), l2.dims());
        }
        let mut dx = crate::zeros(xs.len());
        let rows = rows_per_task(n);
        dx.par_chunks_mut(rows * two)
            .zip(xs.par_chunks(rows * two))
            .zip(gs.par_chunks(rows * n))
            .for_each(|((dst, src), gr)| simd::geglu_grad_rows(src, gr, dst, n));
        Ok((CpuStorage::F32(dx), l1.shape().clone()))
    }
}

/// [B, R, C] → [B, C, R]: a tiled transpose of each image's last two dimensions, with the
/// inverse transpose as its backward. The spatial transformers move between images
/// [B, C, H·W] and tokens [B, H·W, C] with it; candle's strided copy of the same permutation
/// ran 2.9 ms for 320 channels × 64² (a plain copy of it takes 0.35 ms).
struct SwapLastTwo {
    rows: usize,
    cols: usize,
}

/// Output rows (source columns) per task of [`SwapLastTwo`].
const SWAP_TILE: usize = 16;

impl CustomOp1 for SwapLastTwo {
    fn name(&self) -> &'static str {
        "swap-last-two"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(self.name(), s, l)?;
        let (r, c) = (self.rows, self.cols);
        let dims = l.dims();
        if dims.len() < 2 || dims[dims.len() - 2..] != [r, c] {
            candle_core::bail!("{}: input {dims:?} is not [.., {r}, {c}]", self.name());
        }
        let mut out = crate::zeros(x.len());
        if r * c > 0 {
            // Tasks of SWAP_TILE output rows (source columns) of one image each.
            out.par_chunks_mut(r * c).zip(x.par_chunks(r * c)).for_each(|(image, src)| transpose_window_par(src, r, c, c, image, SWAP_TILE));
        }
        let mut shape = dims.to_vec();
        let n = shape.len();
        shape.swap(n - 2, n - 1);
        Ok((CpuStorage::F32(out), Shape::from(shape)))
    }

    fn bwd(&self, _x: &Tensor, _y: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad.contiguous()?.apply_op1_no_bwd(&SwapLastTwo { rows: self.cols, cols: self.rows })?))
    }
}

/// `x` [B, R, C] → [B, C, R], contiguous.
pub fn swap_last_two(x: &Tensor) -> Result<Tensor> {
    let (_, r, c) = x.dims3()?;
    if on_cpu_kernels(x) { x.contiguous()?.apply_op1(SwapLastTwo { rows: r, cols: c }) } else { x.transpose(1, 2)?.contiguous() }
}

/// GEGLU of `x` [.., 2n] (the first half times GELU of the second), differentiable.
pub fn geglu(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Geglu)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::max_diff;
    use candle_core::{Device, Var};

    #[test]
    fn softmax_kernel_matches_candle_forward_and_backward() {
        let dev = Device::Cpu;
        // 37 columns: a vector body plus a tail; scaled so exp sees a wide range.
        let x = candle_core::Var::from_tensor(&(crate::seeded::randn(0f32, 1.0, (3, 5, 37), &dev).unwrap() * 12.0).unwrap()).unwrap();
        let w = crate::seeded::randn(0f32, 1.0, (3, 5, 37), &dev).unwrap();
        let ours = softmax_last_dim(x.as_tensor()).unwrap();
        // candle's fused softmax has no backward; its composed one does.
        let theirs = candle_nn::ops::softmax(x.as_tensor(), D::Minus1).unwrap();
        assert!(max_diff(&ours, &theirs) < 1e-6);
        let g1 = (ours * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let g2 = (theirs * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let d = max_diff(g1.get(&x).unwrap(), g2.get(&x).unwrap());
        assert!(d < 1e-5, "gradient {d}");
    }

    #[test]
    fn geglu_kernel_matches_candle_forward_and_backward() {
        let dev = Device::Cpu;
        let x = candle_core::Var::from_tensor(&(crate::seeded::randn(0f32, 1.0, (2, 7, 2 * 21), &dev).unwrap() * 3.0).unwrap()).unwrap();
        let w = crate::seeded::randn(0f32, 1.0, (2, 7, 21), &dev).unwrap();
        let ours = x.as_tensor().apply_op1(Geglu).unwrap();
        let parts = x.as_tensor().chunk(2, D::Minus1).unwrap();
        let theirs = (&parts[0] * parts[1].gelu_erf().unwrap()).unwrap();
        assert!(max_diff(&ours, &theirs) < 1e-5);
        let g1 = (ours * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let g2 = (theirs * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let d = max_diff(g1.get(&x).unwrap(), g2.get(&x).unwrap());
        assert!(d < 1e-4, "gradient {d}");
        // And against finite differences of the forward, at a few inputs.
        let base = x.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let grad = g1.get(&x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let loss = |v: &[f32]| -> f64 {
            let t = Tensor::from_slice(v, (2, 7, 42), &dev).unwrap().apply_op1(Geglu).unwrap();
            (t * &w).unwrap().sum_all().unwrap().to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
        };
        for i in [0usize, 5, 20, 21, 30, 41, 100, 587] {
            let h = 1e-2f32;
            let (mut p, mut m) = (base.clone(), base.clone());
            p[i] += h;
            m[i] -= h;
            let fd = (loss(&p) - loss(&m)) / (2.0 * h as f64);
            assert!((fd - grad[i] as f64).abs() < 2e-2 * (1.0 + fd.abs()), "element {i}: {fd} vs {}", grad[i]);
        }
    }

    #[test]
    fn swapping_the_last_two_dimensions_matches_candle_s_transpose_and_its_gradient() {
        let dev = Device::Cpu;
        // Sides off the 16-wide tiles, several images, and one image of SD's channels.
        for (b, r, c) in [(3, 20, 37), (1, 5, 16), (2, 33, 3), (1, 320, 64)] {
            let x = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (b, r, c), &dev).unwrap()).unwrap();
            let ours = swap_last_two(x.as_tensor()).unwrap();
            let theirs = x.as_tensor().transpose(1, 2).unwrap().contiguous().unwrap();
            assert_eq!(ours.dims(), [b, c, r]);
            assert_eq!(max_diff(&ours, &theirs), 0.0, "{b}×{r}×{c}");
            let w = crate::seeded::randn(0f32, 1.0, (b, c, r), &dev).unwrap();
            let g1 = (ours * &w).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (theirs * &w).unwrap().sum_all().unwrap().backward().unwrap();
            assert_eq!(max_diff(g1.get(x.as_tensor()).unwrap(), g2.get(x.as_tensor()).unwrap()), 0.0, "gradient {b}×{r}×{c}");
        }
    }
}
