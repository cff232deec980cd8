//! 2D convolution as im2col + matrix multiplication, forward and backward.
//!
//! Written here because candle's CPU backward for `conv2d` runs a naive transposed convolution
//! (a dot product per output element) and treats the whole gradient map as a kernel for the
//! weight gradient — it dominated training time. Here the convolution is `W · im2col(x)`, so
//! autograd sees a matrix product (gemm, multi-threaded) plus two index shuffles, each the
//! other's adjoint: the gradient of im2col is col2im and vice versa.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, DType, Layout, Module, Result, Shape, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;

use crate::nn::matmul::{Mat, MatMut, matmul_into};

/// Geometry of one convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Geometry {
    c: usize,
    h: usize,
    w: usize,
    k: usize,
    stride: usize,
    pad: usize,
}

impl Geometry {
    fn out_h(&self) -> usize {
        (self.h + 2 * self.pad - self.k) / self.stride + 1
    }
    fn out_w(&self) -> usize {
        (self.w + 2 * self.pad - self.k) / self.stride + 1
    }

    /// The k·k rows of the column matrix of one input channel `src` (H × W), restricted to
    /// the output rows `oys`, into `dst` (k·k rows of `oys.len() · out_w` values). Each output
    /// row is a zero margin, one contiguous (or strided) span of input, a zero margin.
    fn im2col_band(&self, src: &[f32], oys: std::ops::Range<usize>, dst: &mut [f32]) {
        let ow = self.out_w();
        let band = oys.len() * ow;
        for ki in 0..self.k {
            for kj in 0..self.k {
                let (lo, hi) = self.valid_columns(kj);
                let row = &mut dst[(ki * self.k + kj) * band..(ki * self.k + kj + 1) * band];
                for (oy, line) in oys.clone().zip(row.chunks_exact_mut(ow)) {
                    let iy = (oy * self.stride + ki) as isize - self.pad as isize;
                    if iy < 0 || iy >= self.h as isize || lo == hi {
                        line.fill(0.0);
                        continue;
                    }
                    line[..lo].fill(0.0);
                    line[hi..].fill(0.0);
                    let srow = &src[iy as usize * self.w..(iy as usize + 1) * self.w];
                    let first = lo * self.stride + kj - self.pad;
                    if self.stride == 1 {
                        line[lo..hi].copy_from_slice(&srow[first..first + hi - lo]);
                    } else {
                        for (d, &v) in line[lo..hi].iter_mut().zip(srow[first..].iter().step_by(self.stride)) {
                            *d = v;
                        }
                    }
                }
            }
        }
    }

    /// For kernel column `kj`: the output columns `lo..hi` whose input column
    /// `ox·stride + kj − pad` lies inside the image (the others read padding).
    fn valid_columns(&self, kj: usize) -> (usize, usize) {
        let ow = self.out_w();
        // ox·stride + kj ≥ pad  and  ox·stride + kj < w + pad.
        let lo = self.pad.saturating_sub(kj).div_ceil(self.stride).min(ow);
        let hi = if self.w + self.pad > kj { (self.w + self.pad - kj).div_ceil(self.stride).min(ow) } else { 0 };
        (lo, hi.max(lo))
    }
}

/// [B, C, H, W] → [B, C·k·k, H_out·W_out].
struct Im2Col(Geometry);
/// [B, C·k·k, H_out·W_out] → [B, C, H, W], summing overlapping patches.
struct Col2Im(Geometry);

fn contiguous_f32<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        (CpuStorage::F32(_), None) => candle_core::bail!("im2col/col2im need contiguous input"),
        _ => candle_core::bail!("im2col/col2im support f32 only"),
    }
}

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "im2col"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = self.0;
        let x = contiguous_f32(s, l)?;
        let b = l.dims()[0];
        let (oh, ow) = (g.out_h(), g.out_w());
        let plane = oh * ow;
        let rows = g.c * g.k * g.k;
        let mut out = vec![0f32; b * rows * plane];
        // One task per (batch, channel): it writes its k·k rows of the column matrix.
        out.par_chunks_mut(g.k * g.k * plane).enumerate().for_each(|(bc, dst)| g.im2col_band(&x[bc * g.h * g.w..(bc + 1) * g.h * g.w], 0..oh, dst));
        Ok((CpuStorage::F32(out), Shape::from((b, rows, plane))))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad.contiguous()?.apply_op1_no_bwd(&Col2Im(self.0))?))
    }
}

impl CustomOp1 for Col2Im {
    fn name(&self) -> &'static str {
        "col2im"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = self.0;
        let cols = contiguous_f32(s, l)?;
        let b = l.dims()[0];
        let (oh, ow) = (g.out_h(), g.out_w());
        let plane = oh * ow;
        let mut out = vec![0f32; b * g.c * g.h * g.w];
        out.par_chunks_mut(g.h * g.w).enumerate().for_each(|(bc, dst)| {
            let src = &cols[bc * g.k * g.k * plane..(bc + 1) * g.k * g.k * plane];
            for ki in 0..g.k {
                for kj in 0..g.k {
                    let (lo, hi) = g.valid_columns(kj);
                    let row = &src[(ki * g.k + kj) * plane..(ki * g.k + kj + 1) * plane];
                    for (oy, line) in row.chunks_exact(ow).enumerate() {
                        let iy = (oy * g.stride + ki) as isize - g.pad as isize;
                        if iy < 0 || iy >= g.h as isize || lo == hi {
                            continue;
                        }
                        let drow = &mut dst[iy as usize * g.w..(iy as usize + 1) * g.w];
                        let first = lo * g.stride + kj - g.pad;
                        if g.stride == 1 {
                            for (d, &v) in drow[first..first + hi - lo].iter_mut().zip(&line[lo..hi]) {
                                *d += v;
                            }
                        } else {
                            for (d, &v) in drow[first..].iter_mut().step_by(g.stride).zip(&line[lo..hi]) {
                                *d += v;
                            }
                        }
                    }
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((b, g.c, g.h, g.w))))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad.contiguous()?.apply_op1_no_bwd(&Im2Col(self.0))?))
    }
}

/// Inference forward (no autograd): `y = W ⊛ x + b` without the full column matrix. Output
/// rows are taken in bands whose column matrix stays within a few MiB, and each band's product
/// is written by gemm straight into its place in the output, on top of the bias.
struct ConvForward {
    g: Geometry,
    bias: Option<Vec<f32>>,
}

/// Floats of column matrix per band (8 MiB).
const BAND_ELEMENTS: usize = 1 << 21;

impl CustomOp2 for ConvForward {
    fn name(&self) -> &'static str {
        "conv2d-forward"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = self.g;
        let (x, w) = (contiguous_f32(s1, l1)?, contiguous_f32(s2, l2)?);
        let b = l1.dims()[0];
        let co = l2.dims()[0];
        let (oh, ow) = (g.out_h(), g.out_w());
        let plane = oh * ow;
        let kk = g.c * g.k * g.k;
        let mut out = vec![0f32; b * co * plane];
        if let Some(bias) = &self.bias {
            out.par_chunks_mut(plane).enumerate().for_each(|(i, p)| p.fill(bias[i % co]));
        }
        let threads = rayon::current_num_threads();
        let weights = Mat::row_major(w, co, kk);
        let pointwise = g.k == 1 && g.stride == 1 && g.pad == 0;
        let band_rows = if pointwise { oh } else { (BAND_ELEMENTS / (kk * ow).max(1)).clamp(1, oh) };
        let mut cols = if pointwise { Vec::new() } else { vec![0f32; kk * band_rows * ow] };
        for (xb, yb) in x.chunks_exact(g.c * g.h * g.w).zip(out.chunks_exact_mut(co * plane)) {
            for oy0 in (0..oh).step_by(band_rows) {
                let oys = oy0..(oy0 + band_rows).min(oh);
                let pixels = oys.len() * ow;
                let rhs = if pointwise {
                    Mat::row_major(xb, g.c, plane)
                } else {
                    let cols = &mut cols[..kk * pixels];
                    cols.par_chunks_mut(g.k * g.k * pixels).zip(xb.par_chunks(g.h * g.w)).for_each(|(dst, src)| g.im2col_band(src, oys.clone(), dst));
                    Mat::row_major(cols, kk, pixels)
                };
                let dst = MatMut { data: &mut yb[oy0 * ow..], rows: co, cols: pixels, row_stride: plane, col_stride: 1 };
                matmul_into(dst, weights, rhs, self.bias.is_some(), threads);
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((b, co, oh, ow))))
    }
}

/// Settings of a [`Conv2d`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvConfig {
    /// Zero padding on every side.
    pub padding: usize,
    /// Stride.
    pub stride: usize,
}

impl Default for ConvConfig {
    fn default() -> Self {
        ConvConfig { padding: 0, stride: 1 }
    }
}

/// A square-kernel 2D convolution with bias (keys `weight` [C_out, C_in, k, k], `bias`).
#[derive(Debug, Clone)]
pub struct Conv2d {
    weight: Tensor,
    bias: Option<Tensor>,
    cfg: ConvConfig,
}

impl Conv2d {
    /// Wraps existing weights.
    pub fn from_weights(weight: Tensor, bias: Option<Tensor>, cfg: ConvConfig) -> Result<Self> {
        let (_, _, k, k2) = weight.dims4()?;
        if k != k2 {
            candle_core::bail!("only square kernels are supported, got {k}×{k2}");
        }
        Ok(Self { weight, bias, cfg })
    }

    /// The weights.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    fn forward_banded(&self, x: &Tensor) -> Result<Tensor> {
        let (_, c, h, w) = x.dims4()?;
        let (_, ci, k, _) = self.weight.dims4()?;
        if ci != c {
            candle_core::bail!("conv2d: input has {c} channels, the weights expect {ci}");
        }
        let g = Geometry { c, h, w, k, stride: self.cfg.stride, pad: self.cfg.padding };
        if h + 2 * g.pad < k || w + 2 * g.pad < k {
            candle_core::bail!("conv2d: a {h}×{w} input is smaller than the {k}×{k} kernel");
        }
        let bias = match &self.bias {
            Some(b) => Some(b.to_dtype(DType::F32)?.to_vec1::<f32>()?),
            None => None,
        };
        x.contiguous()?.apply_op2_no_bwd(&self.weight.contiguous()?, &ConvForward { g, bias })
    }

    fn forward_im2col(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        let (co, _, k, _) = self.weight.dims4()?;
        let g = Geometry { c, h, w, k, stride: self.cfg.stride, pad: self.cfg.padding };
        let (oh, ow) = (g.out_h(), g.out_w());
        let cols = if k == 1 && self.cfg.stride == 1 && self.cfg.padding == 0 {
            x.reshape((b, c, h * w))?
        } else {
            x.contiguous()?.apply_op1(Im2Col(g))?
        };
        let wm = self.weight.reshape((co, c * k * k))?;
        let y = wm.broadcast_matmul(&cols)?;
        let y = match &self.bias {
            Some(bias) => y.broadcast_add(&bias.reshape((co, 1))?)?,
            None => y,
        };
        y.reshape((b, co, oh, ow))
    }
}

impl Module for Conv2d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if x.device().is_cpu() && x.dtype() == DType::F32 {
            // Training differentiates through im2col and a matrix product; inference takes the
            // banded kernel.
            if x.track_op() || self.weight.track_op() || self.bias.as_ref().is_some_and(|b| b.track_op()) {
                return self.forward_im2col(x);
            }
            return self.forward_banded(x);
        }
        // Accelerators and other dtypes: the backend's own convolution.
        let y = x.conv2d(&self.weight, self.cfg.padding, self.cfg.stride, 1, 1)?;
        match &self.bias {
            Some(b) => y.broadcast_add(&b.reshape((1, (), 1, 1))?),
            None => Ok(y),
        }
    }
}

/// A convolution from `vb` (`weight`, `bias`).
pub fn conv2d(c_in: usize, c_out: usize, k: usize, cfg: ConvConfig, vb: VarBuilder) -> Result<Conv2d> {
    let init = candle_nn::init::DEFAULT_KAIMING_NORMAL;
    let weight = vb.get_with_hints((c_out, c_in, k, k), "weight", init)?;
    let bound = 1.0 / ((c_in * k * k) as f64).sqrt();
    let bias = vb.get_with_hints(c_out, "bias", candle_nn::Init::Uniform { lo: -bound, up: bound })?;
    Conv2d::from_weights(weight, Some(bias), cfg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn forward_and_gradients_match_candle_s_convolution() {
        let dev = Device::Cpu;
        for (k, stride, pad) in [(3, 1, 1), (3, 2, 1), (1, 1, 0), (3, 2, 0), (5, 1, 2)] {
            let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (2, 3, 9, 8), &dev).unwrap()).unwrap();
            let w = Var::from_tensor(&Tensor::randn(0f32, 1.0, (4, 3, k, k), &dev).unwrap()).unwrap();
            let b = Var::from_tensor(&Tensor::randn(0f32, 1.0, 4, &dev).unwrap()).unwrap();
            let ours = Conv2d::from_weights(w.as_tensor().clone(), Some(b.as_tensor().clone()), ConvConfig { padding: pad, stride }).unwrap();
            let y = ours.forward(x.as_tensor()).unwrap();
            let reference = x.as_tensor().conv2d(w.as_tensor(), pad, stride, 1, 1).unwrap().broadcast_add(&b.as_tensor().reshape((1, 4, 1, 1)).unwrap()).unwrap();
            assert!(max_diff(&y, &reference) < 1e-4, "forward k{k} s{stride} p{pad}");
            // candle's own conv2d backward mis-sizes the input gradient for strided
            // convolutions of odd-sized inputs; strided gradients are checked against finite
            // differences below instead.
            if stride != 1 {
                continue;
            }
            // A loss that weights every output differently.
            let wts = Tensor::randn(0f32, 1.0, y.dims(), &dev).unwrap();
            let g1 = (y * &wts).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (reference * &wts).unwrap().sum_all().unwrap().backward().unwrap();
            for v in [&x, &w, &b] {
                let (a, c) = (g1.get(v.as_tensor()).unwrap(), g2.get(v.as_tensor()).unwrap());
                assert!(max_diff(a, c) < 1e-3, "gradient k{k} s{stride} p{pad}: {}", max_diff(a, c));
            }
        }
    }

    #[test]
    fn inference_kernel_matches_candle_s_convolution() {
        let dev = Device::Cpu;
        // Plain tensors take the banded kernel; the last case needs two bands (64 · 9 · 64
        // column values per output row, 2²¹ per band) and has no bias.
        for (b, c, h, w, co, k, stride, pad, bias) in [(2, 3, 9, 8, 4, 3, 1, 1, true), (1, 3, 9, 8, 4, 3, 2, 1, true), (2, 5, 7, 6, 3, 1, 1, 0, true), (1, 3, 9, 8, 4, 3, 2, 0, true), (1, 2, 6, 7, 3, 5, 1, 2, true), (1, 64, 64, 64, 8, 3, 1, 1, false)] {
            let x = Tensor::randn(0f32, 1.0, (b, c, h, w), &dev).unwrap();
            let wt = Tensor::randn(0f32, 1.0, (co, c, k, k), &dev).unwrap();
            let bs = bias.then(|| Tensor::randn(0f32, 1.0, co, &dev).unwrap());
            let ours = Conv2d::from_weights(wt.clone(), bs.clone(), ConvConfig { padding: pad, stride }).unwrap().forward(&x).unwrap();
            let mut reference = x.conv2d(&wt, pad, stride, 1, 1).unwrap();
            if let Some(bs) = &bs {
                reference = reference.broadcast_add(&bs.reshape((1, co, 1, 1)).unwrap()).unwrap();
            }
            assert_eq!(ours.dims(), reference.dims());
            let d = max_diff(&ours, &reference);
            assert!(d < 1e-4, "b{b} c{c} {h}×{w} k{k} s{stride} p{pad}: {d}");
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let dev = Device::Cpu;
        let x0 = Tensor::randn(0f64, 1.0, (1, 2, 5, 5), &dev).unwrap().to_dtype(DType::F32).unwrap();
        let w = Tensor::randn(0f32, 1.0, (3, 2, 3, 3), &dev).unwrap();
        let conv = Conv2d::from_weights(w, None, ConvConfig { padding: 1, stride: 2 }).unwrap();
        let xv = Var::from_tensor(&x0).unwrap();
        let f = |x: &Tensor| conv.forward(x).unwrap().sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() as f64;
        let grads = conv.forward(xv.as_tensor()).unwrap().sqr().unwrap().sum_all().unwrap().backward().unwrap();
        let g = grads.get(xv.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let base = x0.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for i in [0usize, 7, 12, 24, 33, 49] {
            let h = 1e-2f32;
            let mut plus = base.clone();
            plus[i] += h;
            let mut minus = base.clone();
            minus[i] -= h;
            let tp = Tensor::from_vec(plus, (1, 2, 5, 5), &dev).unwrap();
            let tm = Tensor::from_vec(minus, (1, 2, 5, 5), &dev).unwrap();
            let fd = (f(&tp) - f(&tm)) / (2.0 * h as f64);
            assert!((fd - g[i] as f64).abs() < 1e-2 * (1.0 + fd.abs()), "element {i}: {fd} vs {}", g[i]);
        }
    }
}
