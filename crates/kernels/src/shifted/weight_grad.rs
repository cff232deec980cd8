//! The weight gradient of [`Shifted::backward`]: each task's ∂W, summed over its grid
//! positions of every image, by one of two kernels — [`OuterWeightGrad`] (∂y channels-last,
//! the output channels along the vector lanes) for 3×3 kernels with at least a vector of
//! output channels, [`WeightGrad`] (the grid along the lanes) otherwise.

use rayon::prelude::*;

use super::{BLOCKS_PER_THREAD, Shifted, TILE_PIXELS};
use crate::simd::lanes_of;
use crate::transpose_window_into;

impl Shifted {
    /// Each task's ∂W by [`OuterWeightGrad`] (∂y channels-last, the output channels along the
    /// vector lanes), for 3×3 kernels with at least a vector (`lanes`) of output channels.
    pub(super) fn channels_last_weight_gradient_partials(&self, dy: &[f32], xp: &[f32], co: usize, lanes: usize) -> Vec<Vec<f32>> {
        let (plane, wp, c, kk) = (self.plane(), self.wp(), self.c, self.k * self.k);
        let (oh, ow) = (self.out_h(), self.out_w());
        let co_pad = co.next_multiple_of(lanes);
        let parts = (BLOCKS_PER_THREAD * rayon::current_num_threads()).min(oh);
        let rows = oh.div_ceil(parts);
        (0..oh)
            .step_by(rows)
            .collect::<Vec<_>>()
            .par_iter()
            .map(|&r0| {
                let rows = r0..(r0 + rows).min(oh);
                let len = rows.len() * wp;
                // The task's ∂y on the padded grid, [images, len, co_pad], zero in the
                // dropped columns and the channels past co.
                let mut dyt = vec![0f32; self.images * len * co_pad];
                for (image, dst) in dyt.chunks_exact_mut(len * co_pad).enumerate() {
                    for (r, oy) in rows.clone().enumerate() {
                        transpose_window_into(&dy[image * co * oh * ow + oy * ow..], co, ow, oh * ow, &mut dst[r * wp * co_pad..], co_pad);
                    }
                }
                // ∂W channels-last, [C, 9, co_pad], as the kernel's vectors hold it.
                let mut dwt = vec![0f32; c * kk * co_pad];
                crate::simd::arch().dispatch(OuterWeightGrad {
                    x: xp,
                    dyt: &dyt,
                    c,
                    co_pad,
                    images: self.images,
                    plane,
                    wp,
                    start: rows.start * wp,
                    len,
                    dwt: &mut dwt,
                });
                let mut dw = vec![0f32; co * c * kk];
                transpose_window_into(&dwt, c * kk, co, co_pad, &mut dw, c * kk);
                dw
            })
            .collect()
    }

    /// Each task's ∂W by [`WeightGrad`] (the output channels in rows, the grid along the
    /// vector lanes), for kernels other than 3×3 or fewer output channels than a vector holds.
    pub(super) fn weight_gradient_partials(&self, dy: &[f32], xp: &[f32], co: usize) -> Vec<Vec<f32>> {
        let (plane, wp, c, kk) = (self.plane(), self.wp(), self.c, self.k * self.k);
        let (oh, ow) = (self.out_h(), self.out_w());
        let offsets: Vec<usize> = (0..kk).map(|t| self.offset(t)).collect();
        // Tasks of output rows (or channels) of every image at once: the sums then run over
        // all the images' positions before their one horizontal reduction.
        let all = Shifted { images: 1, ..*self };
        all.blocks(&(0..=co).collect::<Vec<_>>())
            .par_iter()
            .map(|b| {
                // The task's ∂y on the padded grid, [images, channels, len], zero in the
                // dropped columns and the tail.
                let len = (b.rows.len() * wp).next_multiple_of(TILE_PIXELS);
                let mut dyp = vec![0f32; self.images * b.channels.len() * len];
                for (i, dst) in dyp.chunks_exact_mut(len).enumerate() {
                    let (image, o) = (i / b.channels.len(), b.channels.start + i % b.channels.len());
                    let src = &dy[(image * co + o) * oh * ow..];
                    for (r, oy) in b.rows.clone().enumerate() {
                        dst[r * wp..r * wp + ow].copy_from_slice(&src[oy * ow..(oy + 1) * ow]);
                    }
                }
                let mut dw = vec![0f32; co * c * kk];
                crate::simd::arch().dispatch(WeightGrad {
                    x: xp,
                    dy: &dyp,
                    offsets: &offsets,
                    c,
                    images: self.images,
                    channels: b.channels.clone(),
                    plane,
                    start: b.rows.start * wp,
                    len,
                    dw: &mut dw,
                });
                dw
            })
            .collect()
    }
}

/// Taps per pass of the weight-gradient kernel: a 3×3 kernel's nine in one (larger kernels
/// take several passes, the last one partly wasted).
const GRAD_TAPS: usize = 9;

/// One task's weight gradient: ∂W[o, c, tap] = Σ_q ∂y[o, q] · x[c, q + offset(tap)] over
/// the task's grid positions q of every image, with `dy` the task's ∂y on the padded grid
/// [images, channels, len] and `x` the whole padded batch.
struct WeightGrad<'a> {
    x: &'a [f32],
    dy: &'a [f32],
    offsets: &'a [usize],
    c: usize,
    images: usize,
    /// The output channels summed; `dy` holds theirs, from the first on, for each image.
    channels: std::ops::Range<usize>,
    plane: usize,
    start: usize,
    len: usize,
    dw: &'a mut [f32],
}

impl pulp::WithSimd for WeightGrad<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        // 3 × 9 accumulators take 27 of AVX-512's 32 registers (2 channels ran 5–8 % slower,
        // the loads then feeding fewer multiply-adds); 9 of 16 with AVX2.
        if lanes_of::<S>() >= 16 { self.sums::<S, 3>(simd) } else { self.sums::<S, 1>(simd) }
    }
}

impl WeightGrad<'_> {
    /// Input channels outer, so a channel's shifted windows stay in cache while every group
    /// of output channels reads them.
    #[inline(always)]
    fn sums<S: pulp::Simd, const R: usize>(mut self, simd: S) {
        for ch in 0..self.c {
            for first in (0..self.offsets.len()).step_by(GRAD_TAPS) {
                let mut o = self.channels.start;
                while o + R <= self.channels.end {
                    self.tile::<S, R>(simd, ch, o, first);
                    o += R;
                }
                for o in o..self.channels.end {
                    self.tile::<S, 1>(simd, ch, o, first);
                }
            }
        }
    }

    /// ∂W of `R` output channels from `o0`, input channel `ch`, taps `first..first + 9`: R × 9
    /// vector accumulators of partial sums over the grid, each step loading R vectors of ∂y
    /// and 9 shifted vectors of x for 9·R fused multiply-adds.
    #[inline(always)]
    fn tile<S: pulp::Simd, const R: usize>(&mut self, simd: S, ch: usize, o0: usize, first: usize) {
        let lanes = lanes_of::<S>();
        let taps = (self.offsets.len() - first).min(GRAD_TAPS);
        // Taps past the last repeat it, and their sums are dropped.
        let off: [usize; GRAD_TAPS] = std::array::from_fn(|t| self.offsets[first + t.min(taps - 1)]);
        let len = self.len;
        let local = o0 - self.channels.start;
        let mut acc = [[simd.splat_f32s(0.0); GRAD_TAPS]; R];
        for image in 0..self.images {
            // Every window exactly `len` long, so that the loop's indexing needs no bounds
            // checks (which otherwise outnumber the loop's arithmetic).
            let xc = &self.x[(image * self.c + ch) * self.plane + self.start..];
            let xs: [&[f32]; GRAD_TAPS] = std::array::from_fn(|t| &xc[off[t]..off[t] + len]);
            let dyi = &self.dy[(image * self.channels.len() + local) * len..];
            let dys: [&[f32]; R] = std::array::from_fn(|r| &dyi[r * len..(r + 1) * len]);
            for i in 0..len / lanes {
                let q = i * lanes;
                let d: [S::f32s; R] = std::array::from_fn(|r| pulp::bytemuck::pod_read_unaligned(pulp::bytemuck::cast_slice(&dys[r][q..q + lanes])));
                for t in 0..GRAD_TAPS {
                    let xv: S::f32s = pulp::bytemuck::pod_read_unaligned(pulp::bytemuck::cast_slice(&xs[t][q..q + lanes]));
                    for r in 0..R {
                        acc[r][t] = simd.mul_add_f32s(d[r], xv, acc[r][t]);
                    }
                }
            }
        }
        let kk = self.offsets.len();
        for (r, a) in acc.iter().enumerate() {
            for (t, &v) in a.iter().enumerate().take(taps) {
                self.dw[((o0 + r) * self.c + ch) * kk + first + t] = simd.reduce_sum_f32s(v);
            }
        }
    }
}

/// One task's weight gradient of a 3×3 convolution with ∂y channels-last: ∂W[o, c, 3i + j] =
/// Σ_q ∂y[q, o] · x[c, q + i·Wp + j] over the task's grid positions q of every image, with
/// `dyt` the task's ∂y [images, len, co_pad] and `x` the whole padded batch.
///
/// The output channels lie along the vector lanes and x is broadcast, as in a matrix product
/// over the positions: a register tile of OV vectors of output channels × NC input channels ×
/// the 3 taps of one kernel row (2 × 4 with AVX-512: 2 vector loads and 12 broadcasts per
/// position for 24 fused multiply-adds), with no horizontal reduction. [`WeightGrad`], with the grid along the
/// lanes, streams 3 channels of ∂y and 9 shifted windows of x per 27 multiply-adds.
struct OuterWeightGrad<'a> {
    x: &'a [f32],
    dyt: &'a [f32],
    c: usize,
    co_pad: usize,
    images: usize,
    plane: usize,
    wp: usize,
    /// The task's first grid position in each image.
    start: usize,
    /// Grid positions per image.
    len: usize,
    /// The task's ∂W channels-last, [C, 9, co_pad], added to.
    dwt: &'a mut [f32],
}

impl pulp::WithSimd for OuterWeightGrad<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        // 2 × 12 accumulators take 24 of AVX-512's 32 registers. With AVX2's 16, 2 vectors of
        // output channels × 2 input channels × 3 taps (12) load 2 vectors and broadcast 6
        // values per 12 multiply-adds, where 1 × 4 × 3 took 13 loads for 12: the compact
        // layers' backward 72.3 → 63.4 and 56.3 → 53.6 ms in two alternated runs.
        let lanes = lanes_of::<S>();
        if lanes >= 16 {
            self.run::<S, 2, 4>(simd)
        } else if self.co_pad.is_multiple_of(2 * lanes) {
            self.run::<S, 2, 2>(simd)
        } else {
            self.run::<S, 1, 4>(simd)
        }
    }
}

impl OuterWeightGrad<'_> {
    #[inline(always)]
    fn run<S: pulp::Simd, const OV: usize, const NC: usize>(mut self, simd: S) {
        let lanes = lanes_of::<S>();
        for o0 in (0..self.co_pad).step_by(OV * lanes) {
            let whole = o0 + OV * lanes <= self.co_pad;
            for c0 in (0..self.c).step_by(NC) {
                for i in 0..3 {
                    for image in 0..self.images {
                        if whole { self.tile::<S, OV, NC>(simd, o0, c0, i, image) } else { self.tile::<S, 1, NC>(simd, o0, c0, i, image) }
                    }
                }
            }
        }
    }

    /// Adds image `image`'s share of ∂W for output channels `o0..o0 + OV·lanes`, input
    /// channels `c0..c0 + 4` (fewer past the last), kernel row `i`. The sums live for one
    /// image's positions only: carried over all of them (a loop nest deeper), LLVM stored 14
    /// of the 24 every step.
    #[inline(always)]
    fn tile<S: pulp::Simd, const OV: usize, const NC: usize>(&mut self, simd: S, o0: usize, c0: usize, i: usize, image: usize) {
        let lanes = lanes_of::<S>();
        let (len, co_pad) = (self.len, self.co_pad);
        let channels = NC.min(self.c - c0);
        // Windows exactly len + 2 long (channels past the last repeat it; their sums are
        // dropped), so that the loop's indexing needs no bounds checks.
        let xs: [&[f32]; NC] = std::array::from_fn(|n| {
            let at = (image * self.c + c0 + n.min(channels - 1)) * self.plane + self.start + i * self.wp;
            &self.x[at..at + len + 2]
        });
        let dyi = &self.dyt[image * len * co_pad..(image + 1) * len * co_pad];
        // acc[n][j][v]: input channel c0 + n, tap (i, j), output-channel vector v.
        let mut acc = [[[simd.splat_f32s(0.0); OV]; 3]; NC];
        for (row, q) in dyi.chunks_exact(co_pad).zip(0..len) {
            let row = &row[o0..o0 + OV * lanes];
            let d: [S::f32s; OV] = std::array::from_fn(|v| pulp::bytemuck::pod_read_unaligned(pulp::bytemuck::cast_slice(&row[v * lanes..(v + 1) * lanes])));
            for (a3, xc) in acc.iter_mut().zip(&xs) {
                for (a, &x) in a3.iter_mut().zip(&xc[q..q + 3]) {
                    let b = simd.splat_f32s(x);
                    for (s, &dv) in a.iter_mut().zip(&d) {
                        *s = simd.mul_add_f32s(dv, b, *s);
                    }
                }
            }
        }
        // Added as whole vectors into ∂W channels-last; one scalar per output channel cost
        // a third as much as the sums themselves on 16² images (72 positions per task).
        for (t, sums) in acc.iter().flatten().enumerate().take(3 * channels) {
            let (n, j) = (t / 3, t % 3);
            let at = ((c0 + n) * 9 + 3 * i + j) * co_pad + o0;
            let dst: &mut [f32] = &mut self.dwt[at..at + OV * lanes];
            let old: [S::f32s; OV] = std::array::from_fn(|v| pulp::bytemuck::pod_read_unaligned(pulp::bytemuck::cast_slice(&dst[v * lanes..(v + 1) * lanes])));
            let new: [S::f32s; OV] = std::array::from_fn(|v| simd.add_f32s(old[v], sums[v]));
            dst.copy_from_slice(pulp::bytemuck::cast_slice(&new));
        }
    }
}
