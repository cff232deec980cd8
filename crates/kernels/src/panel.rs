//! `C = s · A · B (+ bias)` for a right factor stored row-major, in explicit register tiles:
//! attention's scores (q · kᵀ against kᵀ stored [dim, keys]) and the linear layers' forward
//! (x · Wᵀ against Wᵀ packed once in column panels, [`pack`]).
//!
//! Written here because gemm, which candle and the other kernels use, packs both factors on
//! every call: for the few-row products of a U-Net's low-resolution transformers (64 tokens ×
//! 1,280 channels, 77 text tokens) repacking the weights cost as much as the arithmetic, and it
//! ran them at half the rate of PyTorch's MKL. Here a tile of R rows × 3 vectors of columns
//! keeps 3·R accumulators in registers; each step broadcasts R values of A and loads 3
//! vectors of B (24 fused multiply-adds per 11 loads with AVX-512), and B is read as stored.

use rayon::prelude::*;

use crate::simd::lanes_of;

/// Rows per register tile: 8 with AVX-512's 32 registers (8 × 3 accumulators), 4 with 16.
pub(crate) fn tile_rows<S: pulp::Simd>() -> usize {
    if lanes_of::<S>() >= 16 { 8 } else { 4 }
}

/// One product: `out[i][j] = s · Σ_d a[i][d] · b[d][j] (+ bias[j])` for the `a.len() / k`
/// rows of `a` (row-major, `k` wide) and the `n` columns of `b` (`k` rows, `ldb` apart),
/// into `out` (rows `ldc` apart).
pub struct Product<'a> {
    /// Left factor, row-major, `k` wide.
    pub a: &'a [f32],
    /// Right factor: row d is `b[d·ldb..d·ldb + n]`.
    pub b: &'a [f32],
    /// Destination: row i is `out[i·ldc..i·ldc + n]`.
    pub out: &'a mut [f32],
    /// Inner dimension.
    pub k: usize,
    /// Columns computed.
    pub n: usize,
    /// Distance between rows of `b`.
    pub ldb: usize,
    /// Distance between rows of `out`.
    pub ldc: usize,
    /// Factor on the product.
    pub scale: f32,
    /// Added to every row (after the scale), `n` values.
    pub bias: Option<&'a [f32]>,
}

impl Product<'_> {
    /// Runs it on this thread, under the CPU's widest vectors.
    pub fn run(self) {
        crate::simd::arch().dispatch(self)
    }
}

impl pulp::WithSimd for Product<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        if tile_rows::<S>() == 8 { self.tiles::<S, 8>(simd) } else { self.tiles::<S, 4>(simd) }
    }
}

impl Product<'_> {
    #[inline(always)]
    fn tiles<S: pulp::Simd, const R: usize>(mut self, simd: S) {
        let lanes = lanes_of::<S>();
        let rows = self.a.len() / self.k.max(1);
        let (wide, vectors) = (self.n / (3 * lanes) * 3 * lanes, self.n / lanes * lanes);
        let mut i0 = 0;
        while i0 < rows {
            let nr = R.min(rows - i0);
            for i in (i0..i0 + nr).step_by(if nr == R { R } else { 1 }) {
                for j0 in (0..wide).step_by(3 * lanes) {
                    if nr == R { self.tile::<S, R, 3>(simd, i, j0) } else { self.tile::<S, 1, 3>(simd, i, j0) }
                }
                for j0 in (wide..vectors).step_by(lanes) {
                    if nr == R { self.tile::<S, R, 1>(simd, i, j0) } else { self.tile::<S, 1, 1>(simd, i, j0) }
                }
            }
            // The last columns, fewer than a vector: a row at a time, along the columns.
            for i in (i0..i0 + nr).filter(|_| vectors < self.n) {
                let dst = &mut self.out[i * self.ldc + vectors..i * self.ldc + self.n];
                dst.fill(0.0);
                for (d, &av) in self.a[i * self.k..(i + 1) * self.k].iter().enumerate() {
                    for (o, &bv) in dst.iter_mut().zip(&self.b[d * self.ldb + vectors..d * self.ldb + self.n]) {
                        *o = av.mul_add(bv, *o);
                    }
                }
                for (j, o) in dst.iter_mut().enumerate() {
                    *o = *o * self.scale + self.bias.map_or(0.0, |b| b[vectors + j]);
                }
            }
            i0 += nr;
        }
    }

    /// Rows i0.. (R of them) × columns j0.. (V vectors).
    #[inline(always)]
    fn tile<S: pulp::Simd, const R: usize, const V: usize>(&mut self, simd: S, i0: usize, j0: usize) {
        let lanes = lanes_of::<S>();
        let (k, ldb, ldc) = (self.k, self.ldb, self.ldc);
        let rows: [&[f32]; R] = std::array::from_fn(|r| &self.a[(i0 + r) * k..(i0 + r + 1) * k]);
        let mut acc = [[simd.splat_f32s(0.0); V]; R];
        for d in 0..k {
            let br = &self.b[d * ldb + j0..d * ldb + j0 + V * lanes];
            let bv: [S::f32s; V] = std::array::from_fn(|v| pulp::bytemuck::pod_read_unaligned(pulp::bytemuck::cast_slice(&br[v * lanes..(v + 1) * lanes])));
            for (acc_row, a_row) in acc.iter_mut().zip(&rows) {
                let av = simd.splat_f32s(a_row[d]);
                for (c, &b) in acc_row.iter_mut().zip(&bv) {
                    *c = simd.mul_add_f32s(av, b, *c);
                }
            }
        }
        let s = simd.splat_f32s(self.scale);
        let bias: [S::f32s; V] = match self.bias {
            Some(b) => std::array::from_fn(|v| pulp::bytemuck::pod_read_unaligned(pulp::bytemuck::cast_slice(&b[j0 + v * lanes..j0 + (v + 1) * lanes]))),
            None => [simd.splat_f32s(0.0); V],
        };
        for (r, acc_row) in acc.iter().enumerate() {
            let dst = &mut self.out[(i0 + r) * ldc + j0..(i0 + r) * ldc + j0 + V * lanes];
            for (v, &c) in acc_row.iter().enumerate() {
                dst[v * lanes..(v + 1) * lanes].copy_from_slice(pulp::bytemuck::cast_slice(std::slice::from_ref(&simd.mul_add_f32s(c, s, bias[v]))));
            }
        }
    }
}

/// Columns per panel of [`pack`]: one AVX-512 tile (3 × 16) or two AVX2 ones (3 × 8).
pub const PANEL: usize = 48;

/// W [outputs, inputs] (row-major) → Wᵀ in column panels, [⌈outputs / PANEL⌉, inputs,
/// PANEL], the last panel padded with zeros: each panel is the right factor of one column
/// block, contiguous. (Wᵀ read in place has rows `outputs` apart, and at 1,280 or 10,240
/// outputs, a multiple of 4 KiB, every row of a tile's panel lands in the same L1 set.)
pub fn pack(w: &[f32], outputs: usize, inputs: usize) -> Vec<f32> {
    let panels = outputs.div_ceil(PANEL);
    let mut packed = vec![0f32; panels * inputs * PANEL];
    for (o, row) in w.chunks_exact(inputs.max(1)).enumerate().take(outputs) {
        let (p, lane) = (o / PANEL, o % PANEL);
        for (d, &v) in row.iter().enumerate() {
            packed[(p * inputs + d) * PANEL + lane] = v;
        }
    }
    packed
}

/// The inverse of [`pack`]: W [outputs, inputs].
pub fn unpack(packed: &[f32], outputs: usize, inputs: usize) -> Vec<f32> {
    let mut w = vec![0f32; outputs * inputs];
    for (o, row) in w.chunks_exact_mut(inputs.max(1)).enumerate() {
        let (p, lane) = (o / PANEL, o % PANEL);
        for (d, v) in row.iter_mut().enumerate() {
            *v = packed[(p * inputs + d) * PANEL + lane];
        }
    }
    w
}

/// Rows per task of [`packed_product`] at most: the task's rows of x (at 1,280 inputs,
/// 640 KB) stay in L2 while every panel passes over them.
const TASK_ROWS: usize = 128;

/// `out = x · Wᵀ + bias` for x [rows, k], Wᵀ packed by [`pack`] (`n` outputs) and out
/// [rows, n], on rayon's threads: by blocks of rows, every panel over each block, where there
/// are rows enough for two full tasks per thread (or too few panels to share); otherwise by
/// groups of panels (each written to its own buffer, then copied into place).
pub fn packed_product(x: &[f32], packed: &[f32], bias: Option<&[f32]>, out: &mut [f32], k: usize, n: usize) {
    let rows = x.len().checked_div(k).unwrap_or(out.len() / n.max(1));
    if rows == 0 || n == 0 || k == 0 {
        // Nothing to sum: the bias alone.
        for row in out.chunks_mut(n.max(1)) {
            match bias {
                Some(b) => row.copy_from_slice(&b[..row.len()]),
                None => row.fill(0.0),
            }
        }
        return;
    }
    let panels = n.div_ceil(PANEL);
    let threads = rayon::current_num_threads();
    let run = |x: &[f32], out: &mut [f32], ldc: usize, p: usize, col0: usize| {
        let width = PANEL.min(n - p * PANEL);
        let b = &packed[p * k * PANEL..(p + 1) * k * PANEL];
        Product { a: x, b, out: &mut out[col0..], k, n: width, ldb: PANEL, ldc, scale: 1.0, bias: bias.map(|b| &b[p * PANEL..p * PANEL + width]) }.run();
    };
    let per = rows.div_ceil(2 * threads).next_multiple_of(8).clamp(8, TASK_ROWS);
    // By rows, every task passes over all of Wᵀ: where the rows are few, tasks by panels
    // read it once (64 rows × 1,280 → 10,240: 13 → 8 ms) — given panels enough to share.
    if rows >= 2 * threads * TASK_ROWS || panels < 2 * threads {
        out.par_chunks_mut(per * n).zip(x.par_chunks(per * k)).for_each(|(out, x)| {
            for p in 0..panels {
                run(x, out, n, p, p * PANEL);
            }
        });
        return;
    }
    let group = panels.div_ceil(2 * threads);
    let parts: Vec<(usize, Vec<f32>)> = (0..panels)
        .into_par_iter()
        .step_by(group)
        .map(|p0| {
            let cols = (PANEL * group).min(n - p0 * PANEL);
            let mut part = vec![0f32; rows * cols];
            for p in p0..(p0 + group).min(panels) {
                run(x, &mut part, cols, p, (p - p0) * PANEL);
            }
            (p0 * PANEL, part)
        })
        .collect();
    out.par_chunks_mut(n).enumerate().for_each(|(i, row)| {
        for (j0, part) in &parts {
            let cols = part.len() / rows;
            row[*j0..j0 + cols].copy_from_slice(&part[i * cols..(i + 1) * cols]);
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn signal(n: usize, seed: f32) -> Vec<f32> {
        (0..n).map(|i| ((i as f32 * 0.37 + seed).sin() * 1.3).fract()).collect()
    }

    #[test]
    fn products_match_the_definition() {
        // Rows off the 8-row tile, columns off the 3-vector tile and below one vector, a
        // right factor wider than the columns computed (ldb > n), with and without bias;
        // and through packed panels, split by rows (600 rows, or three panels) and by groups of
        // panels.
        for (rows, k, n, ldb, bias) in [
            (13, 7, 61, 61, true),
            (8, 20, 48, 50, false),
            (3, 5, 9, 9, true),
            (130, 33, 200, 200, true),
            (40, 64, 300, 300, false),
            (300, 16, 100, 100, true),
            (600, 9, 300, 300, false),
        ] {
            let (a, b) = (signal(rows * k, 0.1), signal(k * ldb, 0.7));
            let bv = signal(n, 1.9);
            let bias_of = |j: usize| if bias { bv[j] as f64 } else { 0.0 };
            let product = |i: usize, j: usize| (0..k).map(|d| a[i * k + d] as f64 * b[d * ldb + j] as f64).sum::<f64>();
            let mut out = vec![f32::NAN; rows * (n + 3)];
            Product { a: &a, b: &b, out: &mut out, k, n, ldb, ldc: n + 3, scale: 0.5, bias: bias.then_some(&bv[..]) }.run();
            for i in 0..rows {
                for j in 0..n {
                    assert!((out[i * (n + 3) + j] as f64 - (0.5 * product(i, j) + bias_of(j))).abs() < 1e-5, "{rows}×{k}×{n}: ({i}, {j})");
                }
                assert!(out[i * (n + 3) + n..(i + 1) * (n + 3)].iter().all(|v| v.is_nan()), "the columns past n are untouched");
            }
            if ldb == n {
                // The same product through packed panels: x · Wᵀ with W = bᵀ [n, k].
                let w: Vec<f32> = (0..n * k).map(|jd| b[(jd % k) * ldb + jd / k]).collect();
                let packed = pack(&w, n, k);
                assert_eq!(unpack(&packed, n, k), w);
                let mut par = vec![0f32; rows * n];
                packed_product(&a, &packed, bias.then_some(&bv[..]), &mut par, k, n);
                for i in 0..rows {
                    for j in 0..n {
                        assert!((par[i * n + j] as f64 - (product(i, j) + bias_of(j))).abs() < 1e-5, "packed {rows}×{k}×{n}: ({i}, {j})");
                    }
                }
            }
        }
    }
}
