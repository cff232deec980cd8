//! Stride-1 convolutions as k² shifted matrix products over one zero-padded copy of the input,
//! forward and backward, with no column matrix.
//!
//! With the input padded to rows of Wp = W + 2p and the outputs laid on that same padded
//! grid, the tap (i, j) of every output pixel q reads the padded input at q + i·Wp + j: one
//! shifted window of the whole padded batch. So y = Σ_taps W_tap · X_shifted is k² products
//! summing over C each, where im2col writes (and gemm then reads) a 9× larger column matrix
//! and col2im folds its gradient back. The padded grid has 2p extra columns per row, whose
//! outputs are dropped (and whose gradients are zero). The images of a batch lie one after
//! another along the grid, so each tap is one product for the whole batch.
//!
//! Hand-written because candle has no such kernel: its CPU conv2d is im2col + matmul.

use rayon::prelude::*;

use crate::nn::matmul::{Mat, MatMut, matmul_into};

/// One stride-1 convolution of `images` images [C, H, W] with a k×k kernel and padding p.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Shifted {
    pub images: usize,
    pub c: usize,
    pub h: usize,
    pub w: usize,
    pub k: usize,
    pub pad: usize,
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
    /// The grid positions one product covers: every image's output rows (Wp wide), and the
    /// gaps between images.
    fn span(&self) -> usize {
        (self.images - 1) * self.plane() + self.out_h() * self.wp()
    }
    fn offset(&self, tap: usize) -> usize {
        (tap / self.k) * self.wp() + tap % self.k
    }

    /// `x` [B, C, H, W] → padded [C, B·plane]: channel-major, so that one channel of every
    /// image is one row of each shifted product.
    fn pad_input(&self, x: &[f32]) -> Vec<f32> {
        let (plane, wp, hw) = (self.plane(), self.wp(), self.h * self.w);
        let row = self.images * plane;
        let mut xp = vec![0f32; self.c * row];
        xp.par_chunks_mut(row).enumerate().for_each(|(ch, dst)| {
            for (b, img) in dst.chunks_exact_mut(plane).enumerate() {
                let src = &x[(b * self.c + ch) * hw..][..hw];
                for (y, line) in src.chunks_exact(self.w).enumerate() {
                    let at = (y + self.pad) * wp + self.pad;
                    img[at..at + self.w].copy_from_slice(line);
                }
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
        let (plane, wp, span) = (self.plane(), self.wp(), self.span());
        let (oh, ow) = (self.out_h(), self.out_w());
        let threads = rayon::current_num_threads();
        let xp = self.pad_input(x);
        let taps = self.taps(w, co);
        let mut yp = vec![0f32; co * span];
        yp.par_chunks_mut(span).zip(bias).for_each(|(row, &b)| row.fill(b));
        for tap in 0..self.k * self.k {
            let off = self.offset(tap);
            let wt = Mat::row_major(&taps[tap * co * self.c..][..co * self.c], co, self.c);
            let xs = Mat { data: &xp[off..], rows: self.c, cols: span, row_stride: self.images * plane, col_stride: 1 };
            matmul_into(MatMut { data: &mut yp, rows: co, cols: span, row_stride: span, col_stride: 1 }, wt, xs, true, threads);
        }
        let mut out = vec![0f32; self.images * co * oh * ow];
        out.par_chunks_mut(oh * ow).enumerate().for_each(|(i, dst)| {
            let (b, o) = (i / co, i % co);
            let src = &yp[o * span + b * plane..];
            for (oy, line) in dst.chunks_exact_mut(ow).enumerate() {
                line.copy_from_slice(&src[oy * wp..oy * wp + ow]);
            }
        });
        out
    }

    /// Gradients of [`Shifted::forward`] for the output gradient `dy`, as [∂x | ∂W | ∂b].
    pub fn backward(&self, dy: &[f32], x: &[f32], w: &[f32], co: usize) -> Vec<f32> {
        let (plane, wp, span) = (self.plane(), self.wp(), self.span());
        let (oh, ow, kk) = (self.out_h(), self.out_w(), self.k * self.k);
        let (c, row) = (self.c, self.images * plane);
        let threads = rayon::current_num_threads();
        let xp = self.pad_input(x);
        let taps = self.taps(w, co);
        // ∂y on the padded grid, row-major [co, span] and transposed [span, co]; zero at the
        // dropped columns and between images, so those positions add nothing.
        let mut dyp = vec![0f32; co * span];
        dyp.par_chunks_mut(span).enumerate().for_each(|(o, dst)| {
            for b in 0..self.images {
                let src = &dy[(b * co + o) * oh * ow..][..oh * ow];
                for (oy, line) in src.chunks_exact(ow).enumerate() {
                    let at = b * plane + oy * wp;
                    dst[at..at + ow].copy_from_slice(line);
                }
            }
        });
        let mut dyt = vec![0f32; span * co];
        transpose(&dyp, co, span, &mut dyt);
        let mut packed = vec![0f32; x.len() + co * c * kk + co];
        let (dx, rest) = packed.split_at_mut(x.len());
        let (dw, db) = rest.split_at_mut(co * c * kk);
        for (o, g) in db.iter_mut().enumerate() {
            *g = crate::nn::simd::sum(&dyp[o * span..(o + 1) * span]);
        }
        // Per tap: ∂W_tap = ∂y · X_shiftedᵀ ([co, C], stored column-major: gemm then reads ∂y
        // through its transpose, contiguous along co) and ∂X_shifted += W_tapᵀ · ∂y.
        let mut dtaps = vec![0f32; kk * c * co];
        let mut dxp = vec![0f32; c * row];
        for tap in 0..kk {
            let off = self.offset(tap);
            let xs_t = Mat { data: &xp[off..], rows: span, cols: c, row_stride: 1, col_stride: row };
            let dy_view = Mat { data: &dyt, rows: co, cols: span, row_stride: 1, col_stride: co };
            matmul_into(MatMut { data: &mut dtaps[tap * c * co..][..c * co], rows: co, cols: c, row_stride: 1, col_stride: co }, dy_view, xs_t, false, threads);
            let wt_t = Mat { data: &taps[tap * co * c..][..co * c], rows: c, cols: co, row_stride: 1, col_stride: c };
            matmul_into(MatMut { data: &mut dxp[off..], rows: c, cols: span, row_stride: row, col_stride: 1 }, wt_t, Mat::row_major(&dyp, co, span), true, threads);
        }
        for (tap, m) in dtaps.chunks_exact(c * co).enumerate() {
            for (ch, col) in m.chunks_exact(co).enumerate() {
                for (o, &v) in col.iter().enumerate() {
                    dw[(o * c + ch) * kk + tap] = v;
                }
            }
        }
        let hw = self.h * self.w;
        dx.par_chunks_mut(hw).enumerate().for_each(|(i, dst)| {
            let (b, ch) = (i / c, i % c);
            let src = &dxp[ch * row + b * plane..];
            for (y, line) in dst.chunks_exact_mut(self.w).enumerate() {
                let at = (y + self.pad) * wp + self.pad;
                line.copy_from_slice(&src[at..at + self.w]);
            }
        });
        packed
    }
}

/// `dst` [cols, rows] ← `src` [rows, cols], in square tiles so that both sides stream
/// through whole cache lines.
fn transpose(src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
    const TILE: usize = 16;
    dst.par_chunks_mut(TILE * rows).enumerate().for_each(|(t, out)| {
        let c0 = t * TILE;
        for r in 0..rows {
            for (j, &v) in src[r * cols + c0..r * cols + (c0 + TILE).min(cols)].iter().enumerate() {
                out[j * rows + r] = v;
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The convolution and its gradients by their definitions, in f64.
    fn direct(s: &Shifted, x: &[f32], w: &[f32], bias: &[f32], co: usize, dy: &[f32]) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
        let (oh, ow, k, c) = (s.out_h(), s.out_w(), s.k, s.c);
        let mut y = vec![0f64; s.images * co * oh * ow];
        let (mut dx, mut dw, mut db) = (vec![0f64; x.len()], vec![0f64; w.len()], vec![0f64; co]);
        for b in 0..s.images {
            for o in 0..co {
                for oy in 0..oh {
                    for ox in 0..ow {
                        let yi = ((b * co + o) * oh + oy) * ow + ox;
                        let g = dy[yi] as f64;
                        let mut acc = bias[o] as f64;
                        db[o] += g;
                        for ch in 0..c {
                            for i in 0..k {
                                for j in 0..k {
                                    let (iy, ix) = ((oy + i) as isize - s.pad as isize, (ox + j) as isize - s.pad as isize);
                                    if iy < 0 || ix < 0 || iy >= s.h as isize || ix >= s.w as isize {
                                        continue;
                                    }
                                    let xi = ((b * c + ch) * s.h + iy as usize) * s.w + ix as usize;
                                    let wi = ((o * c + ch) * k + i) * k + j;
                                    acc += w[wi] as f64 * x[xi] as f64;
                                    dx[xi] += w[wi] as f64 * g;
                                    dw[wi] += x[xi] as f64 * g;
                                }
                            }
                        }
                        y[yi] = acc;
                    }
                }
            }
        }
        (y, dx, dw, db)
    }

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
            let (y, dx, dw, db) = direct(&s, &x, &wt, &bias, co, &dy);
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
