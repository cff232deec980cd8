//! The CPU kernels under matany's networks, each a differentiable candle custom op (forward
//! and backward written for f32 on the CPU; other devices and types take candle's own
//! operations): convolution with a kernel picked per layer (`conv`, over `shifted`'s direct
//! register-tiled kernels, `winograd` and im2col + gemm through `matmul`), fused attention
//! (`fused_attention`), GroupNorm and LayerNorm (`norm`), linear layers with weights packed in
//! column panels (`linear`, `panel`), the transformers' element-wise and layout ops (`ops`),
//! vectorized math under runtime AVX-512 / AVX2 dispatch (`simd`), AdamW (`optim`), and the
//! thread pool the work runs on (`pool`). The layers here carry diffusers' key names through
//! candle-nn's `VarBuilder`; the networks built of them are `matany-models`.

pub mod conv;
pub mod fused_attention;
pub mod linear;
pub mod matmul;
pub mod norm;
pub mod ops;
pub mod optim;
pub mod panel;
pub mod pool;
#[cfg(test)]
mod seeded;
mod shifted;
pub mod simd;
pub mod winograd;

use candle_core::{CpuStorage, Layout, Result, Tensor};
use rayon::prelude::*;

/// The f32 elements behind a contiguous CPU tensor, for the kernels of this crate and the
/// networks' own custom ops (each called on the storage candle hands a custom op).
pub fn contiguous_f32<'a>(op: &str, s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        (CpuStorage::F32(_), None) => candle_core::bail!("{op}: the kernel needs a contiguous input"),
        _ => candle_core::bail!("{op}: the kernel supports f32 only"),
    }
}

/// `dst` [cols, rows] ← the `rows` × `cols` window of `src` whose rows start `stride` apart,
/// in square tiles so that both sides stream through whole cache lines.
pub(crate) fn transpose_window(src: &[f32], rows: usize, cols: usize, stride: usize, dst: &mut [f32]) {
    transpose_window_into(src, rows, cols, stride, dst, rows);
}

/// [`transpose_window`] into a destination whose rows start `dst_stride` ≥ `rows` apart.
pub(crate) fn transpose_window_into(src: &[f32], rows: usize, cols: usize, stride: usize, dst: &mut [f32], dst_stride: usize) {
    const TILE: usize = 16;
    for r0 in (0..rows).step_by(TILE) {
        for c0 in (0..cols).step_by(TILE) {
            for r in r0..(r0 + TILE).min(rows) {
                let line = &src[r * stride + c0..r * stride + (c0 + TILE).min(cols)];
                for (j, &v) in line.iter().enumerate() {
                    dst[(c0 + j) * dst_stride + r] = v;
                }
            }
        }
    }
}

/// [`transpose_window`] on the pool's threads, each task writing `span` rows of `dst` (source
/// columns).
pub(crate) fn transpose_window_par(src: &[f32], rows: usize, cols: usize, stride: usize, dst: &mut [f32], span: usize) {
    if rows == 0 {
        return;
    }
    dst[..rows * cols].par_chunks_mut(span * rows).enumerate().for_each(|(t, part)| transpose_window(&src[t * span..], rows, part.len() / rows, stride, part));
}

/// Below this many values a buffer is zeroed by the calling thread alone.
const PARALLEL_ZEROS: usize = 1 << 16;

/// `n` zeros for an op's output, written by the pool's threads when there are many. Zeroed
/// by the calling thread alone (`vec![0; n]`, a memset of reused memory) while the other
/// waited, a 2 MB output took 0.17 ms of GroupNorm's 0.35 ms forward; this way 0.04–0.06 ms,
/// and the pass that then writes it ran faster too (0.14 → 0.09 ms), its lines already in
/// the cache of the thread that writes them.
pub fn zeros(n: usize) -> Vec<f32> {
    let mut v = Vec::new();
    extend_zeros(&mut v, n);
    v
}

/// Appends `n` zeros to `v`, as [`zeros`] writes them.
pub(crate) fn extend_zeros(v: &mut Vec<f32>, n: usize) {
    if n < PARALLEL_ZEROS {
        v.resize(v.len() + n, 0.0);
    } else {
        v.par_extend(rayon::iter::repeat_n(0f32, n));
    }
}

/// Rows handed to one rayon task: enough work (≥ 64K elements) to amortize the hand-off.
pub(crate) fn rows_per_task(row_len: usize) -> usize {
    (65_536 / row_len.max(1)).max(1)
}

/// The gradients of a three-input op whose backward kernel returns them as one flat tensor
/// (a custom op has one output): split in order and shaped like `inputs`. An input given as
/// `None` has no gradient in `packed` and gets none.
///
/// The gradient of an activation is a view of `packed`, consumed a few ops later. That of a
/// variable (a weight) is copied out: the gradient store keeps it until the optimizer step,
/// and a view would keep all of `packed`, the input gradient included, alive with it (the
/// training step's peak went from 0.52 to 0.73 GB).
pub(crate) fn unpack_gradients(packed: &Tensor, inputs: [Option<&Tensor>; 3]) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
    let mut start = 0;
    let mut part = |t: Option<&Tensor>| -> Result<Option<Tensor>> {
        let Some(t) = t else { return Ok(None) };
        let n = t.elem_count();
        let g = if t.is_variable() { copied_part(packed, start, n, t)? } else { packed.narrow(0, start, n)?.reshape(t.shape())? };
        start += n;
        Ok(Some(g))
    };
    Ok((part(inputs[0])?, part(inputs[1])?, part(inputs[2])?))
}

/// Values `start..start + n` of the CPU f32 tensor `packed` as a tensor of their own, shaped
/// like `t` (`Tensor::copy` of a narrowed view clones all of the view's storage).
fn copied_part(packed: &Tensor, start: usize, n: usize, t: &Tensor) -> Result<Tensor> {
    let (storage, layout) = packed.storage_and_layout();
    match (&*storage, layout.contiguous_offsets()) {
        (candle_core::Storage::Cpu(CpuStorage::F32(data)), Some((offset, _))) => {
            Tensor::from_slice(&data[offset + start..offset + start + n], t.shape(), t.device())
        }
        _ => candle_core::bail!("unpack_gradients: the packed gradients must be a contiguous f32 CPU tensor"),
    }
}

/// ∂b of a convolution whose output gradient `dy` is [B, co, plane]: `db` gets each channel's
/// sum over pixels added to it, over all images (co values) or per image (B·co values).
pub(crate) fn bias_gradient(dy: &[f32], plane: usize, db: &mut [f32]) {
    let co = db.len();
    // Each plane's sum on the pool's threads (a serial pass over ∂y was 2 % of the training
    // step's samples on the calling thread), added in the same order as before.
    let sums: Vec<f32> = dy.par_chunks_exact(plane.max(1)).with_min_len((1 << 14) / plane.max(1) + 1).map(simd::sum).collect();
    for (i, s) in sums.into_iter().enumerate() {
        db[i % co] += s;
    }
}

/// Largest absolute difference of two tensors (the kernels' tests, and the networks' tests
/// above them, compare with it).
#[allow(clippy::unwrap_used)]
pub fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}

/// A stride-1 convolution of x [B, C, H, W] with W [co, C, k, k] (`kernel` = (k, padding))
/// and its gradients for the output gradient `dy`, summed by their definitions in f64 (for
/// the kernels' tests): (y, ∂x, ∂W, ∂b).
#[cfg(test)]
pub(crate) fn direct_convolution(
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    (c, h, wd): (usize, usize, usize),
    co: usize,
    (k, pad): (usize, usize),
    dy: &[f32],
) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let images = x.len() / (c * h * wd);
    let (oh, ow) = (h + 2 * pad + 1 - k, wd + 2 * pad + 1 - k);
    let mut y = vec![0f64; images * co * oh * ow];
    let (mut dx, mut dw, mut db) = (vec![0f64; x.len()], vec![0f64; w.len()], vec![0f64; co]);
    for b in 0..images {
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
                                let (iy, ix) = ((oy + i) as isize - pad as isize, (ox + j) as isize - pad as isize);
                                if iy < 0 || ix < 0 || iy >= h as isize || ix >= wd as isize {
                                    continue;
                                }
                                let xi = ((b * c + ch) * h + iy as usize) * wd + ix as usize;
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn zeros_are_zeros_of_the_asked_length_on_both_sides_of_the_parallel_threshold() {
        for n in [0, 1, PARALLEL_ZEROS - 1, PARALLEL_ZEROS, 3 * PARALLEL_ZEROS + 5] {
            let z = zeros(n);
            assert_eq!(z.len(), n);
            assert!(z.iter().all(|&v| v == 0.0), "{n}");
            // Appended after what the vector holds, which stays.
            let mut v = vec![7f32; 3];
            extend_zeros(&mut v, n);
            assert_eq!(v.len(), 3 + n);
            assert_eq!(&v[..3], &[7.0; 3]);
            assert!(v[3..].iter().all(|&x| x == 0.0), "{n}");
        }
    }

    /// The patched gradient store (vendor/candle-core) stores a tensor's first gradient as it
    /// is and adds every later one: a tensor used by several ops, and by the same op twice,
    /// gets the sum over every use.
    #[test]
    fn gradients_accumulate_over_every_use() {
        let dev = Device::Cpu;
        let x = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (3, 4), &dev).unwrap()).unwrap();
        let c = crate::seeded::randn(0f32, 1.0, (4, 3), &dev).unwrap();
        let xt = x.as_tensor();
        // f = Σ (x + x) ⊙ x + Σ row 0 of x + Σ xᵀ ⊙ c, so ∂f/∂x = 4x + [row 0 is 1] + cᵀ.
        let f = ((xt + xt).unwrap() * xt).unwrap().sum_all().unwrap();
        let f = (f + xt.narrow(0, 0, 1).unwrap().sum_all().unwrap()).unwrap();
        let f = (f + (xt.t().unwrap() * &c).unwrap().sum_all().unwrap()).unwrap();
        let g = f.backward().unwrap().get(xt).unwrap().to_vec2::<f32>().unwrap();
        let (xv, cv) = (xt.to_vec2::<f32>().unwrap(), c.to_vec2::<f32>().unwrap());
        for i in 0..3 {
            for j in 0..4 {
                let expected = 4.0 * xv[i][j] + if i == 0 { 1.0 } else { 0.0 } + cv[j][i];
                assert!((g[i][j] - expected).abs() < 1e-5, "∂f/∂x[{i}][{j}] = {} against {expected}", g[i][j]);
            }
        }
    }
}
