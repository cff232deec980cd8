//! 3×3, stride-1, padding-1 convolution by Winograd's minimal filtering F(2×2, 3×3)
//! (Lavin & Gray, "Fast Algorithms for Convolutional Neural Networks", 2016).
//!
//! Each 2×2 block of output pixels comes from a 4×4 patch of input: with the patch
//! transformed as V = Bᵀ d B and the kernel as U = G g Gᵀ, the block is Y = Aᵀ (U ⊙ V) A, and
//! summed over input channels the 16 element-wise products become 16 matrix products
//! M_ξ = U_ξ · V_ξ ([C_out × C_in] · [C_in × tiles]). That is 16 multiplications per 4 outputs
//! where im2col takes 36: the products, which are almost all of a 3×3 layer's time, shrink
//! 2.25×. The transforms only add and halve (coefficients 0, ±½, ±1), so the result differs
//! from the direct sum by rounding alone (≈1e-6 relative here).
//!
//! Tile rows are taken in bands so that the transformed input of one band stays within a few
//! MiB; the input and output transforms run along whole tile rows in vector lanes, with the
//! stride-2 patch overlap turned into contiguous even/odd column arrays.
//!
//! Written here because no crate offers it for candle's CPU tensors (candle's own `conv2d`
//! is im2col). The weights are transformed on every call, a pass bound by memory (≈ 4 ms for
//! 640 × 640 × 3 × 3 here): that is why small images keep im2col (see `conv.rs`), and caching
//! the transformed weights, at 16/9 of their size, is what would extend it to them.

use rayon::prelude::*;

use crate::matmul::{Mat, MatMut, matmul_into};
use crate::simd::kernel;

/// Floats of transformed input per band (16 MiB).
pub(crate) const BAND_ELEMENTS: usize = 1 << 22;

/// U = G g Gᵀ for every (output, input) channel pair: `[co][16][ci]`, so that U_ξ is the
/// matrix with rows `16·ci` apart.
fn transform_weights(w: &[f32], co: usize, ci: usize) -> Vec<f32> {
    let mut u = vec![0f32; co * 16 * ci];
    u.par_chunks_mut(16 * ci).enumerate().for_each(|(o, uo)| {
        for i in 0..ci {
            let g = &w[(o * ci + i) * 9..(o * ci + i + 1) * 9];
            // G g: rows g0, (g0+g1+g2)/2, (g0−g1+g2)/2, g2 of the 3×3 kernel.
            let mut t = [[0f32; 3]; 4];
            for j in 0..3 {
                let (a, b, c) = (g[j], g[3 + j], g[6 + j]);
                t[0][j] = a;
                t[1][j] = 0.5 * (a + b + c);
                t[2][j] = 0.5 * (a - b + c);
                t[3][j] = c;
            }
            // (G g) Gᵀ, the same combination along the other axis.
            for (r, row) in t.iter().enumerate() {
                let (a, b, c) = (row[0], row[1], row[2]);
                let out = [a, 0.5 * (a + b + c), 0.5 * (a - b + c), c];
                for (s, v) in out.into_iter().enumerate() {
                    uo[(4 * r + s) * ci + i] = v;
                }
            }
        }
    });
    u
}

kernel! {
    /// V = Bᵀ d B for the tiles of tile rows `ty0..ty0 + rows` of one channel `src` (h × w),
    /// into `dst` as 16 rows of `rows · tw` tiles. Along a row of input, tile tx's patch columns
    /// are x[2tx−1], x[2tx], x[2tx+1], x[2tx+2] = O[tx], E[tx], O[tx+1], E[tx+1] with E/O the
    /// even and odd columns, so the horizontal transform is four contiguous vector sums.
    pub fn input_tiles<'a>(src: &'a [f32], dims: (usize, usize), tile_rows: (usize, usize), dst: &'a mut [f32]) {
        let ((h, w), (ty0, rows)) = (dims, tile_rows);
        let tw = w.div_ceil(2);
        let t = rows * tw;
        // Horizontal transforms of every input row the band reads, once (neighbouring tile
        // rows share two input rows): hr[l][s][tx] for input row 2·ty0 − 1 + l.
        let band_lines = 2 * rows + 2;
        let mut hr = vec![0f32; band_lines * 4 * tw];
        let (mut even, mut odd) = (vec![0f32; tw + 1], vec![0f32; tw + 1]);
        for (l, line) in hr.chunks_exact_mut(4 * tw).enumerate() {
            let iy = (2 * ty0 + l) as isize - 1;
            if iy < 0 || iy >= h as isize {
                continue;
            }
            let row = &src[iy as usize * w..(iy as usize + 1) * w];
            // E[k] = x[2k], O[k] = x[2k − 1], zero outside the row.
            even.fill(0.0);
            odd.fill(0.0);
            for (k, pair) in row.chunks_exact(2).enumerate() {
                even[k] = pair[0];
                odd[k + 1] = pair[1];
            }
            if w % 2 == 1 {
                even[w / 2] = row[w - 1];
            }
            let (h0, rest) = line.split_at_mut(tw);
            let (h1, rest) = rest.split_at_mut(tw);
            let (h2, h3) = rest.split_at_mut(tw);
            for x in 0..tw {
                h0[x] = odd[x] - odd[x + 1];
                h1[x] = even[x] + odd[x + 1];
                h2[x] = odd[x + 1] - even[x];
                h3[x] = even[x] - even[x + 1];
            }
        }
        for ty in 0..rows {
            // Vertical: V[4i + s] from the four rows' transforms at column s.
            for s in 0..4 {
                let row = |r: usize| &hr[((2 * ty + r) * 4 + s) * tw..((2 * ty + r) * 4 + s + 1) * tw];
                let (d0, d1, d2, d3) = (row(0), row(1), row(2), row(3));
                let at = |i: usize| (4 * i + s) * t + ty * tw;
                let (v0, rest) = dst[at(0)..].split_at_mut(tw);
                let (v1, rest) = rest[at(1) - at(0) - tw..].split_at_mut(tw);
                let (v2, rest) = rest[at(2) - at(1) - tw..].split_at_mut(tw);
                let v3 = &mut rest[at(3) - at(2) - tw..][..tw];
                for x in 0..tw {
                    let (a, b, c, d) = (d0[x], d1[x], d2[x], d3[x]);
                    v0[x] = a - c;
                    v1[x] = b + c;
                    v2[x] = c - b;
                    v3[x] = b - d;
                }
            }
        }
    }
}

kernel! {
    /// Y = Aᵀ M A + bias for the tiles of tile rows `ty0..ty0 + rows` of one output channel:
    /// `m` holds the 16 rows of `rows · tw` products, `dst` is the channel's h × w plane.
    pub fn output_tiles<'a>(m: &'a [f32], bias: f32, dims: (usize, usize), tile_rows: (usize, usize), dst: &'a mut [f32]) {
        let ((h, w), (ty0, rows)) = (dims, tile_rows);
        let tw = w.div_ceil(2);
        let t = rows * tw;
        let (mut y0, mut y1) = (vec![0f32; 2 * tw], vec![0f32; 2 * tw]);
        // Aᵀ M, rows m0 + m1 + m2 (`a`) and m1 − m2 − m3 (`b`) for each column s.
        let (mut a, mut b) = (vec![0f32; 4 * tw], vec![0f32; 4 * tw]);
        for ty in 0..rows {
            let el = |xi: usize| &m[xi * t + ty * tw..xi * t + (ty + 1) * tw];
            for s in 0..4 {
                let (m0, m1, m2, m3) = (el(s), el(4 + s), el(8 + s), el(12 + s));
                let (a, b) = (&mut a[s * tw..(s + 1) * tw], &mut b[s * tw..(s + 1) * tw]);
                for x in 0..tw {
                    a[x] = m0[x] + m1[x] + m2[x];
                    b[x] = m1[x] - m2[x] - m3[x];
                }
            }
            // (Aᵀ M) A along the columns: outputs (2tx, 2tx + 1) of both output rows.
            for (rowt, y) in [(&a, &mut y0), (&b, &mut y1)] {
                let (c0, c1, c2, c3) = (&rowt[..tw], &rowt[tw..2 * tw], &rowt[2 * tw..3 * tw], &rowt[3 * tw..]);
                for (x, pair) in y.chunks_exact_mut(2).enumerate() {
                    pair[0] = c0[x] + c1[x] + c2[x] + bias;
                    pair[1] = c1[x] - c2[x] - c3[x] + bias;
                }
            }
            let oy = 2 * (ty0 + ty);
            dst[oy * w..(oy + 1) * w].copy_from_slice(&y0[..w]);
            if oy + 1 < h {
                dst[(oy + 1) * w..(oy + 2) * w].copy_from_slice(&y1[..w]);
            }
        }
    }
}

/// `y = W ⊛ x + b` for x [B, ci, h, w], W [co, ci, 3, 3], padding 1, stride 1, with the
/// transformed input of a band of tile rows kept within `band_elements` floats.
pub(crate) fn conv3x3(x: &[f32], w: &[f32], bias: &[f32], (ci, h, wd): (usize, usize, usize), co: usize, band_elements: usize) -> Vec<f32> {
    let (th, tw) = (h.div_ceil(2), wd.div_ceil(2));
    let plane = h * wd;
    let images = x.len() / (ci * plane);
    let u = transform_weights(w, co, ci);
    let band_rows = (band_elements / (16 * ci * tw).max(1)).clamp(1, th);
    let threads = rayon::current_num_threads();
    let mut out = vec![0f32; images * co * plane];
    let (mut v, mut m) = (Vec::new(), Vec::new());
    for (image, (xb, yb)) in x.chunks_exact(ci * plane).zip(out.chunks_exact_mut(co * plane)).enumerate() {
        // One bias per channel, or per (image, channel).
        let bias = &bias[(image * co) % bias.len()..];
        for ty0 in (0..th).step_by(band_rows) {
            let rows = band_rows.min(th - ty0);
            let t = rows * tw;
            v.resize(ci * 16 * t, 0.0);
            v.par_chunks_mut(16 * t).zip(xb.par_chunks(plane)).for_each(|(dst, src)| input_tiles(src, (h, wd), (ty0, rows), dst));
            m.resize(co * 16 * t, 0.0);
            for xi in 0..16 {
                let lhs = Mat { data: &u[xi * ci..], rows: co, cols: ci, row_stride: 16 * ci, col_stride: 1 };
                let rhs = Mat { data: &v[xi * t..], rows: ci, cols: t, row_stride: 16 * t, col_stride: 1 };
                let dst = MatMut { data: &mut m[xi * t..], rows: co, cols: t, row_stride: 16 * t, col_stride: 1 };
                matmul_into(dst, lhs, rhs, false, threads);
            }
            yb.par_chunks_mut(plane).zip(m.par_chunks(16 * t)).enumerate().for_each(|(o, (dst, mo))| output_tiles(mo, bias[o], (h, wd), (ty0, rows), dst));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::direct_convolution;

    #[test]
    fn matches_the_direct_convolution_on_odd_sizes_and_several_bands() {
        let val = |i: usize, f: f32| ((i as f32 * f).sin() * 1.7) + 0.1;
        // (images, ci, h, w, co, band floats): even and odd sizes, one pixel wide, a band per
        // tile row and one band for all.
        for (b, ci, h, wd, co, band) in
            [(2, 3, 6, 8, 4, 1 << 22), (1, 5, 7, 9, 3, 1 << 22), (1, 4, 9, 5, 2, 1), (2, 2, 1, 1, 3, 1), (1, 6, 11, 13, 5, 16 * 6 * 7 * 2)]
        {
            let x: Vec<f32> = (0..b * ci * h * wd).map(|i| val(i, 0.37)).collect();
            let w: Vec<f32> = (0..co * ci * 9).map(|i| val(i, 0.91) * 0.3).collect();
            let bias: Vec<f32> = (0..co).map(|i| val(i, 2.3)).collect();
            let got = conv3x3(&x, &w, &bias, (ci, h, wd), co, band);
            let (want, ..) = direct_convolution(&x, &w, &bias, (ci, h, wd), co, (3, 1), &vec![0.0; b * co * h * wd]);
            let worst = got.iter().zip(&want).map(|(&g, &w)| (g as f64 - w).abs()).fold(0.0, f64::max);
            assert!(worst < 1e-4, "b{b} ci{ci} {h}×{wd} co{co} band {band}: {worst}");
        }
    }
}
