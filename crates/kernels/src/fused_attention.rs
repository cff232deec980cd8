//! Scaled dot-product attention as one CPU kernel: softmax(q·kᵀ·s)·v without materialising
//! the score matrix.
//!
//! Through candle ops, attention writes every score to memory three times (the product, the
//! softmax, the zeroed buffer behind each) — at 4096 tokens that is 64 MiB per head and pass,
//! far outside the caches, and with the compact model's 16-wide heads the product itself is a
//! thin matrix multiplication that gemm runs at a fraction of its speed. Here each task takes
//! a block of queries, computes its scores against all keys into a buffer that stays in L2,
//! applies the softmax there and multiplies by v, so the scores never reach main memory.
//! Backward recomputes the probabilities per query block (as flash attention does) in one
//! kernel too, so training memory stays bounded and the scores stay in cache.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::matmul::{Mat, MatMut, matmul_into};
use crate::panel::{self, tile_rows};
use crate::simd::{self, kernel, lanes_of};
use crate::{contiguous_f32, unpack_gradients};

/// Queries per task: the block's scores (`block × keys` f32) fit in about 1 MiB of L2.
fn query_block(keys: usize) -> usize {
    ((1usize << 18) / keys.max(1)).clamp(4, 64) / 4 * 4
}

/// `scores[i][j] = s · Σ_d q[i][d] · kt[d][j]` for the queries in `q` (row-major, `dim`
/// wide) against `keys` keys (`kt` is [dim, keys]), in [`panel::Product`]'s register tiles.
pub fn block_scores(q: &[f32], kt: &[f32], scores: &mut [f32], dim: usize, keys: usize, scale: f32) {
    panel::Product { a: q, b: kt, out: scores, k: dim, n: keys, ldb: keys, ldc: keys, scale, bias: None }.run()
}

/// `out[i] = inv[i] · Σ_j p[i][j] · v[j]` for heads whose width is a whole number of 4-vector
/// blocks (SD's 64 with AVX-512 or AVX2), in register tiles of R rows × 4 vectors: each key
/// broadcasts R probabilities and loads 4 vectors of v for 4·R fused multiply-adds (24 per
/// 10 loads with AVX-512; the 4 × 32 tiles made 8 per 6).
struct WeightedValues<'a> {
    p: &'a [f32],
    v: &'a [f32],
    out: &'a mut [f32],
    inv: &'a [f32],
    dim: usize,
    keys: usize,
}

impl pulp::WithSimd for WeightedValues<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        if tile_rows::<S>() == 8 { self.run::<S, 6>(simd) } else { self.run::<S, 3>(simd) }
    }
}

impl WeightedValues<'_> {
    #[inline(always)]
    fn run<S: pulp::Simd, const R: usize>(mut self, simd: S) {
        let block = 4 * lanes_of::<S>();
        let rows = self.p.len() / self.keys.max(1);
        let mut i0 = 0;
        while i0 < rows {
            let nr = R.min(rows - i0);
            for c0 in (0..self.dim).step_by(block) {
                if nr == R {
                    self.tile::<S, R>(simd, i0, c0);
                } else {
                    for i in i0..i0 + nr {
                        self.tile::<S, 1>(simd, i, c0);
                    }
                }
            }
            i0 += nr;
        }
    }

    #[inline(always)]
    fn tile<S: pulp::Simd, const R: usize>(&mut self, simd: S, i0: usize, c0: usize) {
        let lanes = lanes_of::<S>();
        let (dim, keys) = (self.dim, self.keys);
        let ps: [&[f32]; R] = std::array::from_fn(|r| &self.p[(i0 + r) * keys..(i0 + r + 1) * keys]);
        let mut acc = [[simd.splat_f32s(0.0); 4]; R];
        for j in 0..keys {
            let vr = &self.v[j * dim + c0..j * dim + c0 + 4 * lanes];
            let vv: [S::f32s; 4] = std::array::from_fn(|v| pulp::bytemuck::pod_read_unaligned(pulp::bytemuck::cast_slice(&vr[v * lanes..(v + 1) * lanes])));
            for (a, pr) in acc.iter_mut().zip(&ps) {
                let pv = simd.splat_f32s(pr[j]);
                for (av, &x) in a.iter_mut().zip(&vv) {
                    *av = simd.mul_add_f32s(pv, x, *av);
                }
            }
        }
        for (r, a) in acc.iter().enumerate() {
            let s = simd.splat_f32s(self.inv[i0 + r]);
            let dst = &mut self.out[(i0 + r) * dim + c0..(i0 + r) * dim + c0 + 4 * lanes];
            for (v, &av) in a.iter().enumerate() {
                dst[v * lanes..(v + 1) * lanes].copy_from_slice(pulp::bytemuck::cast_slice(std::slice::from_ref(&simd.mul_f32s(av, s))));
            }
        }
    }
}

/// Whether [`WeightedValues`] takes heads `dim` wide on this CPU.
fn four_vector_heads(dim: usize) -> bool {
    let block = 4 * simd::lanes();
    dim.is_multiple_of(block) && block >= 32
}

kernel! {
    /// `out[i] = softmax(scores[i]) · v` for each `keys`-wide row of `scores` (overwritten by
    /// the unnormalised exponentials); `v` is [keys, dim].
    pub fn block_softmax_times_v<'a>(scores: &'a mut [f32], v: &'a [f32], out: &'a mut [f32], dim: usize, keys: usize) {
        let rows = scores.len() / keys;
        // Exponentials and their sums; the division is applied to the (narrower) output.
        let mut inv = [0f32; 64];
        for (i, row) in scores.chunks_mut(keys).enumerate() {
            inv[i] = 1.0 / simd::exp_shifted(row);
        }
        if four_vector_heads(dim) {
            crate::simd::arch().dispatch(WeightedValues { p: scores, v, out, inv: &inv[..rows], dim, keys });
            return;
        }
        // Tiles of 8 queries × 16 channels, or 4 × 32 or 8 × 24 (the compact models' heads)
        // where the width allows, then 8 × 8 for a remaining half vector: eight independent
        // accumulators hide the FMA latency, where the per-row loop below waits on one.
        let mut done = [0usize; 64];
        let mut i0 = 0;
        while i0 + 8 <= rows {
            let end = if dim % 32 == 0 {
                pv_tiles::<4, 32>(scores, v, out, dim, keys, i0, &inv, 0);
                pv_tiles::<4, 32>(scores, v, out, dim, keys, i0 + 4, &inv, 0)
            } else if dim % 24 == 0 {
                pv_tiles::<8, 24>(scores, v, out, dim, keys, i0, &inv, 0)
            } else {
                let end = pv_tiles::<8, 16>(scores, v, out, dim, keys, i0, &inv, 0);
                pv_tiles::<8, 8>(scores, v, out, dim, keys, i0, &inv, end)
            };
            done[i0..i0 + 8].fill(end);
            i0 += 8;
        }
        // Whatever the tiles left: the last rows, and the last channels of every row.
        for i in 0..rows {
            let start = if i < i0 { done[i] } else { 0 };
            if start == dim {
                continue;
            }
            let o = &mut out[i * dim + start..(i + 1) * dim];
            o.fill(0.0);
            for j in 0..keys {
                let p = scores[i * keys + j];
                for (o, &vv) in o.iter_mut().zip(&v[j * dim + start..(j + 1) * dim]) {
                    *o = p.mul_add(vv, *o);
                }
            }
            for x in o.iter_mut() {
                *x *= inv[i];
            }
        }
    }
}

/// `out[i0..i0 + R][c..c + C] = inv ⊙ (p · v)` for every full `C`-wide channel block from
/// channel `from` on; returns the first channel not covered.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn pv_tiles<const R: usize, const C: usize>(p: &[f32], v: &[f32], out: &mut [f32], dim: usize, keys: usize, i0: usize, inv: &[f32; 64], from: usize) -> usize {
    let full = from + (dim - from) / C * C;
    let rows: [&[f32]; R] = std::array::from_fn(|r| &p[(i0 + r) * keys..(i0 + r + 1) * keys]);
    for c0 in (from..full).step_by(C) {
        let mut acc = [[0f32; C]; R];
        for j in 0..keys {
            let vj = &v[j * dim + c0..j * dim + c0 + C];
            for r in 0..R {
                let pr = rows[r][j];
                for c in 0..C {
                    acc[r][c] = pr.mul_add(vj[c], acc[r][c]);
                }
            }
        }
        for r in 0..R {
            let o = &mut out[(i0 + r) * dim + c0..(i0 + r) * dim + c0 + C];
            for c in 0..C {
                o[c] = acc[r][c] * inv[i0 + r];
            }
        }
    }
    full
}

/// softmax(q · kᵀ · scale) · v for q [N, L, D], kᵀ [N, D, Lk], v [N, Lk, D] (f32, contiguous).
struct Attention {
    scale: f32,
    /// Query rows per chunk in the backward pass.
    backward_chunk: usize,
}

impl CustomOp3 for Attention {
    fn name(&self) -> &'static str {
        "fused-attention"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (q, kt, v) = (contiguous_f32(self.name(), s1, l1)?, contiguous_f32(self.name(), s2, l2)?, contiguous_f32(self.name(), s3, l3)?);
        let (n, l, dim) = l1.shape().dims3()?;
        let (n2, dim2, keys) = l2.shape().dims3()?;
        let (n3, keys3, dim3) = l3.shape().dims3()?;
        if n2 != n || n3 != n || dim2 != dim || dim3 != dim || keys3 != keys || keys == 0 || dim == 0 {
            candle_core::bail!("fused attention: q {:?}, kᵀ {:?}, v {:?} do not fit", l1.dims(), l2.dims(), l3.dims());
        }
        let block = query_block(keys);
        let blocks_per_head = l.div_ceil(block);
        let mut out = crate::zeros(n * l * dim);
        // One task per (head, query block); each writes its own rows of the output.
        let tasks: Vec<(usize, &mut [f32])> = out.chunks_mut(l * dim).enumerate().flat_map(|(h, o)| o.chunks_mut(block * dim).map(move |c| (h, c))).collect();
        debug_assert_eq!(tasks.len(), n * blocks_per_head);
        tasks.into_par_iter().enumerate().for_each_init(Vec::new, |scores: &mut Vec<f32>, (t, (h, o))| {
            let b = t % blocks_per_head;
            let rows = o.len() / dim;
            scores.resize(rows * keys, 0.0);
            let qb = &q[(h * l + b * block) * dim..(h * l + b * block + rows) * dim];
            block_scores(qb, &kt[h * dim * keys..(h + 1) * dim * keys], scores, dim, keys, self.scale);
            block_softmax_times_v(scores, &v[h * keys * dim..(h + 1) * keys * dim], o, dim, keys);
        });
        Ok((CpuStorage::F32(out), Shape::from((n, l, dim))))
    }

    fn bwd(&self, q: &Tensor, kt: &Tensor, v: &Tensor, _out: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        // A custom op takes at most three inputs: q and ∂out travel as one [N, 2L, D] tensor.
        let qg = Tensor::cat(&[&q.contiguous()?, &grad.contiguous()?], 1)?;
        let packed = qg.apply_op3_no_bwd(&kt.contiguous()?, &v.contiguous()?, &AttentionGrad { scale: self.scale, chunk: self.backward_chunk })?;
        unpack_gradients(&packed, [Some(q), Some(kt), Some(v)])
    }
}

/// The backward of [`Attention`] on ([q; ∂out], kᵀ, v), as one flat tensor [∂q | ∂kᵀ | ∂v].
/// One task per head walks its queries in blocks: it recomputes the block's probabilities P
/// into a buffer that stays in cache, then ∂P = ∂out · vᵀ, ∂S = P ⊙ (∂P − rowsum(∂P ⊙ P)) · s,
/// ∂q = ∂S · k, and accumulates ∂kᵀ += qᵀ · ∂S and ∂v += Pᵀ · ∂out over the blocks. Through
/// candle's ops these were a dozen passes over every head's full score matrix.
struct AttentionGrad {
    scale: f32,
    /// Most query rows per block.
    chunk: usize,
}

impl CustomOp3 for AttentionGrad {
    fn name(&self) -> &'static str {
        "fused-attention-grad"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (qg, kt, v) = (contiguous_f32(self.name(), s1, l1)?, contiguous_f32(self.name(), s2, l2)?, contiguous_f32(self.name(), s3, l3)?);
        let (n, l2x, dim) = l1.shape().dims3()?;
        let (n2, dim2, keys) = l2.shape().dims3()?;
        let (n3, keys3, dim3) = l3.shape().dims3()?;
        if n2 != n || n3 != n || dim2 != dim || dim3 != dim || keys3 != keys || keys == 0 || dim == 0 || l2x % 2 != 0 {
            candle_core::bail!("{}: [q; ∂out] {:?}, kᵀ {:?}, v {:?} do not fit", self.name(), l1.dims(), l2.dims(), l3.dims());
        }
        let l = l2x / 2;
        let block = query_block(keys).min(self.chunk).max(1);
        let (q_len, k_len) = (n * l * dim, n * dim * keys);
        let mut out = crate::zeros(q_len + 2 * k_len);
        let (dq, rest) = out.split_at_mut(q_len);
        let (dkt, dv) = rest.split_at_mut(k_len);
        let heads = dq.par_chunks_mut(l * dim).zip(dkt.par_chunks_mut(dim * keys)).zip(dv.par_chunks_mut(keys * dim)).enumerate();
        heads.for_each_init(
            || (Vec::new(), Vec::new()),
            |(p, dp): &mut (Vec<f32>, Vec<f32>), (h, ((dq, dkt), dv))| {
                let (q, g) = qg[h * 2 * l * dim..(h + 1) * 2 * l * dim].split_at(l * dim);
                let (kt, v) = (&kt[h * dim * keys..(h + 1) * dim * keys], &v[h * keys * dim..(h + 1) * keys * dim]);
                for r0 in (0..l).step_by(block) {
                    let rows = block.min(l - r0);
                    let span = r0 * dim..(r0 + rows) * dim;
                    p.resize(rows * keys, 0.0);
                    dp.resize(rows * keys, 0.0);
                    block_scores(&q[span.clone()], kt, p, dim, keys, self.scale);
                    simd::softmax_in_place(p, keys);
                    // ∂P = ∂out · vᵀ.
                    let vt = Mat { data: v, rows: dim, cols: keys, row_stride: 1, col_stride: dim };
                    matmul_into(
                        MatMut { data: dp, rows, cols: keys, row_stride: keys, col_stride: 1 },
                        Mat::row_major(&g[span.clone()], rows, dim),
                        vt,
                        false,
                        1,
                    );
                    // ∂S, over ∂P.
                    for (dpr, pr) in dp.chunks_mut(keys).zip(p.chunks(keys)) {
                        let dot: f32 = dpr.iter().zip(pr).map(|(a, b)| a * b).sum();
                        for (d, &pv) in dpr.iter_mut().zip(pr) {
                            *d = pv * (*d - dot) * self.scale;
                        }
                    }
                    let k = Mat { data: kt, rows: keys, cols: dim, row_stride: 1, col_stride: keys };
                    matmul_into(
                        MatMut { data: &mut dq[span.clone()], rows, cols: dim, row_stride: dim, col_stride: 1 },
                        Mat::row_major(dp, rows, keys),
                        k,
                        false,
                        1,
                    );
                    let qt = Mat { data: &q[span.clone()], rows: dim, cols: rows, row_stride: 1, col_stride: dim };
                    matmul_into(MatMut { data: dkt, rows: dim, cols: keys, row_stride: keys, col_stride: 1 }, qt, Mat::row_major(dp, rows, keys), true, 1);
                    let pt = Mat { data: p, rows: keys, cols: rows, row_stride: 1, col_stride: keys };
                    matmul_into(MatMut { data: dv, rows: keys, cols: dim, row_stride: dim, col_stride: 1 }, pt, Mat::row_major(&g[span], rows, dim), true, 1);
                }
            },
        );
        let len = out.len();
        Ok((CpuStorage::F32(out), Shape::from(len)))
    }
}

/// softmax(q · kᵀ · scale) · v for q [N, L, D], k and v [N, Lk, D], f32 on the CPU; the
/// backward pass holds at most `max_score_elements` probabilities at once.
pub fn attention(q: &Tensor, k: &Tensor, v: &Tensor, scale: f64, max_score_elements: usize) -> Result<Tensor> {
    let (n, _, _) = q.dims3()?;
    let keys = k.dim(1)?;
    let kt = crate::ops::swap_last_two(k)?;
    let backward_chunk = (max_score_elements / (n * keys).max(1)).max(1);
    q.contiguous()?.apply_op3(&kt, &v.contiguous()?, Attention { scale: scale as f32, backward_chunk })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::max_diff;
    use candle_core::{D, DType, Device, Var};

    fn reference(q: &Tensor, k: &Tensor, v: &Tensor, scale: f64) -> Tensor {
        let s = (q.matmul(&k.t().unwrap()).unwrap() * scale).unwrap();
        candle_nn::ops::softmax(&s, D::Minus1).unwrap().matmul(v).unwrap()
    }

    #[test]
    fn matches_softmax_of_scores_times_values() {
        let dev = Device::Cpu;
        // Query counts off the 8-, 6- and 4-row tiles, key counts off the 3-vector tile (77 =
        // text tokens; 4,100 = SD 512²'s 4,096 tokens and a few), head widths of the compact
        // (16, 24) and SD (64) models, two 4-vector blocks (128) and odd ones (40 = 32 + 8
        // takes the half-vector tile too).
        for &(n, l, keys, dim) in &[
            (2, 37, 77, 16),
            (3, 130, 200, 64),
            (1, 8, 128, 40),
            (2, 5, 3, 7),
            (1, 1100, 300, 16),
            (2, 70, 90, 24),
            (1, 16, 33, 28),
            (2, 75, 4100, 64),
            (1, 19, 61, 128),
        ] {
            let q = (crate::seeded::randn(0f32, 1.0, (n, l, dim), &dev).unwrap() * 2.0).unwrap();
            let k = crate::seeded::randn(0f32, 1.0, (n, keys, dim), &dev).unwrap();
            let v = crate::seeded::randn(0f32, 1.0, (n, keys, dim), &dev).unwrap();
            let scale = 1.0 / (dim as f64).sqrt();
            let got = attention(&q, &k, &v, scale, 1 << 20).unwrap();
            let want = reference(&q, &k, &v, scale);
            let d = max_diff(&got, &want);
            assert!(d < 2e-5, "n {n} l {l} keys {keys} dim {dim}: {d}");
        }
    }

    #[test]
    fn gradients_match_candle_s_autograd_in_chunks() {
        let dev = Device::Cpu;
        // Query rows per block of 7 (uneven blocks), of the L2-sized default (one block of 130
        // and the text's 77 keys, off the 64-key tile) and of 5; heads 16, 24 and 64 wide.
        for (n, l, keys, dim, rows) in [(2, 45, 70, 16, 7), (3, 130, 77, 24, 1 << 20), (1, 70, 33, 64, 5)] {
            let q = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (n, l, dim), &dev).unwrap()).unwrap();
            let k = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (n, keys, dim), &dev).unwrap()).unwrap();
            let v = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (n, keys, dim), &dev).unwrap()).unwrap();
            let w = crate::seeded::randn(0f32, 1.0, (n, l, dim), &dev).unwrap();
            let got = attention(&q, &k, &v, 0.25, rows * n * keys).unwrap();
            let want = reference(&q, &k, &v, 0.25);
            let g1 = (got * &w).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (want * &w).unwrap().sum_all().unwrap().backward().unwrap();
            for (name, var) in [("q", &q), ("k", &k), ("v", &v)] {
                let d = max_diff(g1.get(var).unwrap(), g2.get(var).unwrap());
                assert!(d < 1e-4, "d{name} ({n}, {l}, {keys}, {dim}) in blocks of {rows}: {d}");
            }
        }
        let (n, l, keys, dim) = (2, 45, 70, 16);
        let q = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (n, l, dim), &dev).unwrap()).unwrap();
        let k = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (n, keys, dim), &dev).unwrap()).unwrap();
        let v = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (n, keys, dim), &dev).unwrap()).unwrap();
        let w = crate::seeded::randn(0f32, 1.0, (n, l, dim), &dev).unwrap();
        let g1 = (attention(&q, &k, &v, 0.25, 7 * n * keys).unwrap() * &w).unwrap().sum_all().unwrap().backward().unwrap();
        // And one finite difference per input, in f64 on the reference.
        let loss = |q: &Tensor, k: &Tensor, v: &Tensor| -> f64 {
            (attention(q, k, v, 0.25, 1 << 20).unwrap() * &w).unwrap().sum_all().unwrap().to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
        };
        let bump = |t: &Tensor, i: usize, h: f32| -> Tensor {
            let mut x = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            x[i] += h;
            Tensor::from_vec(x, t.shape(), &dev).unwrap()
        };
        let i = 123;
        let h = 1e-2;
        let fd = (loss(&bump(&q, i, h), &k, &v) - loss(&bump(&q, i, -h), &k, &v)) / (2.0 * h as f64);
        let an = g1.get(&q).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap()[i] as f64;
        assert!((fd - an).abs() < 1e-2 * (1.0 + fd.abs()), "dq[{i}]: {fd} vs {an}");
    }
}
