//! Stride-1 convolutions as k² shifted matrix products over one zero-padded copy of the input,
//! forward and backward, with no column matrix.
//!
//! With the input padded to rows of Wp = W + 2p and the outputs laid on that same padded
//! grid, the tap (i, j) of every output pixel q reads the padded input at q + i·Wp + j: one
//! shifted window of the padded image. So y = Σ_taps W_tap · X_shifted is k² products
//! summing over C each, where im2col writes (and gemm then reads) a k²× larger column matrix
//! and col2im folds its gradient back. The padded grid has k − 1 extra columns per row, whose
//! outputs are dropped (and whose gradients are zero).
//!
//! The grid is cut into blocks of whole output rows, one rayon task each, and every block runs
//! its k² products on one thread: one parallel region per layer rather than k² of them, each
//! of which would wake the pool's other workers and wait for them again.
//!
//! The input gradient is itself such a convolution: ∂y, padded by k − 1 − p, correlated with
//! the kernels flipped in space and transposed in channels. The weight gradient sums each
//! block's ∂y · X_shiftedᵀ.
//!
//! Hand-written because candle has no such kernel: its CPU conv2d is im2col + matmul.

use rayon::prelude::*;

use crate::nn::bias_gradient;
use crate::nn::matmul::{Mat, MatMut, matmul_into};

/// One stride-1 convolution of `images` images [C, H, W] with a k×k kernel and padding
/// p ≤ k − 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Shifted {
    pub images: usize,
    pub c: usize,
    pub h: usize,
    pub w: usize,
    pub k: usize,
    pub pad: usize,
}

/// Output rows `rows` of image `image`: one task's share of the grid.
#[derive(Debug, Clone)]
struct Block {
    image: usize,
    rows: std::ops::Range<usize>,
}

impl Shifted {
    fn wp(&self) -> usize {
        self.w + 2 * self.pad
    }
    fn out_h(&self) -> usize {
        self.h + 2 * self.pad + 1 - self.k
    }
    fn out_w(&self) -> usize {
        self.wp() + 1 - self.k
    }
    /// Floats per padded image: its (H + 2p)·Wp values and k − 1 of slack, so that the last
    /// tap's window of the last output row stays inside the image.
    fn plane(&self) -> usize {
        (self.h + 2 * self.pad) * self.wp() + self.k - 1
    }
    fn offset(&self, tap: usize) -> usize {
        (tap / self.k) * self.wp() + tap % self.k
    }

    /// About two blocks per thread (so that an uneven one does not leave a thread idle),
    /// each of whole output rows of one image.
    fn blocks(&self) -> Vec<Block> {
        let (oh, target) = (self.out_h(), 2 * rayon::current_num_threads());
        let per_image = target.div_ceil(self.images).clamp(1, oh.max(1));
        let rows = oh.div_ceil(per_image).max(1);
        (0..self.images).flat_map(|image| (0..oh).step_by(rows).map(move |r| Block { image, rows: r..(r + rows).min(oh) })).collect()
    }

    /// `x` [B, C, H, W] → padded [B, C, plane].
    fn pad_input(&self, x: &[f32]) -> Vec<f32> {
        let (plane, wp, hw) = (self.plane(), self.wp(), self.h * self.w);
        let mut xp = vec![0f32; self.images * self.c * plane];
        xp.par_chunks_mut(plane).zip(x.par_chunks(hw)).for_each(|(img, src)| {
            for (y, line) in src.chunks_exact(self.w).enumerate() {
                let at = (y + self.pad) * wp + self.pad;
                img[at..at + self.w].copy_from_slice(line);
            }
        });
        xp
    }

    /// W [co, C, k, k] → [k², co, C]: one dense row-major matrix per tap.
    fn taps(&self, w: &[f32], co: usize) -> Vec<f32> {
        let kk = self.k * self.k;
        let mut t = vec![0f32; w.len()];
        for (o, filter) in w.chunks_exact(self.c * kk).enumerate() {
            for (ch, taps) in filter.chunks_exact(kk).enumerate() {
                for (tap, &v) in taps.iter().enumerate() {
                    t[(tap * co + o) * self.c + ch] = v;
                }
            }
        }
        t
    }

    /// `y = W ⊛ x + b` for x [B, C, H, W], W [co, C, k, k]: [B, co, out_h, out_w].
    pub fn forward(&self, x: &[f32], w: &[f32], bias: &[f32], co: usize) -> Vec<f32> {
        let (plane, wp, c) = (self.plane(), self.wp(), self.c);
        let (oh, ow) = (self.out_h(), self.out_w());
        let xp = self.pad_input(x);
        let taps = self.taps(w, co);
        // Each block's outputs on the padded grid, [co, rows · Wp].
        let blocks = self.blocks();
        let results: Vec<Vec<f32>> = blocks
            .par_iter()
            .map(|b| {
                let len = b.rows.len() * wp;
                let mut yb = Vec::with_capacity(co * len);
                for &v in bias {
                    yb.resize(yb.len() + len, v);
                }
                let image = &xp[b.image * c * plane..(b.image + 1) * c * plane];
                for tap in 0..self.k * self.k {
                    let start = b.rows.start * wp + self.offset(tap);
                    let wt = Mat::row_major(&taps[tap * co * c..][..co * c], co, c);
                    let xs = Mat { data: &image[start..], rows: c, cols: len, row_stride: plane, col_stride: 1 };
                    matmul_into(MatMut { data: &mut yb, rows: co, cols: len, row_stride: len, col_stride: 1 }, wt, xs, true, 1);
                }
                yb
            })
            .collect();
        let mut out = vec![0f32; self.images * co * oh * ow];
        out.par_chunks_mut(oh * ow).enumerate().for_each(|(i, dst)| {
            let (image, o) = (i / co, i % co);
            for (b, yb) in blocks.iter().zip(&results).filter(|(b, _)| b.image == image) {
                let len = b.rows.len() * wp;
                for (r, oy) in b.rows.clone().enumerate() {
                    dst[oy * ow..(oy + 1) * ow].copy_from_slice(&yb[o * len + r * wp..][..ow]);
                }
            }
        });
        out
    }

    /// Gradients of [`Shifted::forward`] for the output gradient `dy`, as [∂x | ∂W | ∂b].
    pub fn backward(&self, dy: &[f32], x: &[f32], w: &[f32], co: usize) -> Vec<f32> {
        let (plane, wp, c, k) = (self.plane(), self.wp(), self.c, self.k);
        let (oh, ow, kk) = (self.out_h(), self.out_w(), k * k);
        // ∂x: ∂y correlated with W flipped in space and transposed in channels, [C, co, k, k].
        let mut flipped = vec![0f32; w.len()];
        for o in 0..co {
            for ch in 0..c {
                for tap in 0..kk {
                    flipped[(ch * co + o) * kk + (kk - 1 - tap)] = w[(o * c + ch) * kk + tap];
                }
            }
        }
        let adjoint = Shifted { images: self.images, c: co, h: oh, w: ow, k, pad: k - 1 - self.pad };
        let dx = adjoint.forward(dy, &flipped, &vec![0f32; c], c);
        // ∂W_tap = Σ over blocks of ∂y · X_shiftedᵀ, [co, C] stored column-major: gemm then
        // reads ∂y through its transpose (rows · Wp × co, built per block), contiguous along co.
        let xp = self.pad_input(x);
        let partials: Vec<Vec<f32>> = self
            .blocks()
            .par_iter()
            .map(|b| {
                let len = b.rows.len() * wp;
                let mut dyt = vec![0f32; len * co];
                for o in 0..co {
                    let src = &dy[(b.image * co + o) * oh * ow..];
                    for (r, oy) in b.rows.clone().enumerate() {
                        for (ox, &v) in src[oy * ow..(oy + 1) * ow].iter().enumerate() {
                            dyt[(r * wp + ox) * co + o] = v;
                        }
                    }
                }
                let image = &xp[b.image * c * plane..(b.image + 1) * c * plane];
                let dy_view = Mat { data: &dyt, rows: co, cols: len, row_stride: 1, col_stride: co };
                let mut dtaps = vec![0f32; kk * c * co];
                for (tap, d) in dtaps.chunks_exact_mut(c * co).enumerate() {
                    let start = b.rows.start * wp + self.offset(tap);
                    let xs_t = Mat { data: &image[start..], rows: len, cols: c, row_stride: 1, col_stride: plane };
                    matmul_into(MatMut { data: d, rows: co, cols: c, row_stride: 1, col_stride: co }, dy_view, xs_t, false, 1);
                }
                dtaps
            })
            .collect();
        let mut packed = dx;
        let dx_len = packed.len();
        packed.resize(dx_len + co * c * kk + co, 0.0);
        let (dw, db) = packed[dx_len..].split_at_mut(co * c * kk);
        for d in &partials {
            for (tap, m) in d.chunks_exact(c * co).enumerate() {
                for (ch, col) in m.chunks_exact(co).enumerate() {
                    for (o, &v) in col.iter().enumerate() {
                        dw[(o * c + ch) * kk + tap] += v;
                    }
                }
            }
        }
        bias_gradient(dy, oh * ow, db);
        packed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::direct_convolution;

    fn signal(n: usize, seed: f32) -> Vec<f32> {
        (0..n).map(|i| ((i as f32 * 0.7548 + seed).sin() * 43758.547).fract() - 0.5).collect()
    }

    #[test]
    fn forward_and_gradients_match_the_definition() {
        // Odd and even sizes, one and several images, 3×3 and 5×5, "same" and "valid".
        for (images, c, h, w, co, k, pad) in [(1, 3, 5, 7, 4, 3, 1), (3, 5, 6, 4, 2, 3, 1), (2, 2, 7, 6, 3, 5, 2), (2, 4, 6, 5, 3, 3, 0), (1, 1, 1, 1, 2, 3, 1)] {
            let s = Shifted { images, c, h, w, k, pad };
            let x = signal(images * c * h * w, 0.1);
            let wt = signal(co * c * k * k, 0.2);
            let bias = signal(co, 0.3);
            let dy = signal(images * co * s.out_h() * s.out_w(), 0.4);
            let (y, dx, dw, db) = direct_convolution(&x, &wt, &bias, (c, h, w), co, (k, pad), &dy);
            let close = |name: &str, ours: &[f32], want: &[f64]| {
                assert_eq!(ours.len(), want.len(), "{name}");
                let d = ours.iter().zip(want).map(|(&a, &b)| (a as f64 - b).abs()).fold(0.0, f64::max);
                assert!(d < 1e-5, "{name} of {images}×{c}×{h}×{w} k{k} p{pad}: {d}");
            };
            close("y", &s.forward(&x, &wt, &bias, co), &y);
            let packed = s.backward(&dy, &x, &wt, co);
            let (gx, rest) = packed.split_at(x.len());
            let (gw, gb) = rest.split_at(wt.len());
            close("∂x", gx, &dx);
            close("∂W", gw, &dw);
            close("∂b", gb, &db);
        }
    }
}
