//! Element-wise math over f32 slices, compiled for the widest vectors the CPU has.
//!
//! candle's CPU `exp`, `softmax`, `gelu_erf` and `silu` call libm once per element; in
//! attention over thousands of tokens that scalar `expf` was the largest single cost of a
//! forward pass. Here `exp` and `erf` are branch-free polynomials that LLVM vectorizes, and
//! every loop runs inside `pulp`'s runtime dispatch (AVX-512, AVX2+FMA or scalar), so one
//! binary uses what the machine it runs on offers. Products that accumulate are written as
//! `mul_add`: Rust never contracts `a * b + c` itself, and under AVX2/AVX-512 `mul_add` is one
//! FMA instruction (on a CPU without FMA it is a slow libm call, but such CPUs predate 2013).
//!
//! Accuracy: `exp` has a relative error below 5e-7 on [-87, 88] (saturating outside), `erf`
//! an absolute error below 5e-7 (Abramowitz & Stegun 7.1.26 evaluated in f32) — both far below the 1e-4 the
//! fixture parity tests allow.

/// e^x for x in [-87.3, 88.3] (clamped outside, so the result stays finite and normal).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split in a part exact in f32 and the rest, so that x − n·ln2 loses nothing.
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Adding and subtracting 1.5·2²³ rounds to the nearest integer without a branch.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.3, 88.3);
    // t = 1.5·2²³ + n exactly, so n sits in t's low mantissa bits: the exponent field of 2ⁿ
    // comes from integer arithmetic on them (a float → int `as` cast would be scalarized).
    let t = x.mul_add(LOG2E, ROUND);
    let n = t - ROUND;
    let r = n.mul_add(-LN2_LO, n.mul_add(-LN2_HI, x));
    // e^r on |r| ≤ ln2/2: Taylor to degree 6 (truncation error < 1e-7 relative), by Horner
    // in fused multiply-adds.
    let p = r.mul_add(1.0 / 720.0, 1.0 / 120.0);
    let p = p.mul_add(r, 1.0 / 24.0);
    let p = p.mul_add(r, 1.0 / 6.0);
    let p = p.mul_add(r, 0.5);
    let p = p.mul_add(r, 1.0);
    let p = p.mul_add(r, 1.0);
    let scale = f32::from_bits(t.to_bits().wrapping_sub(ROUND.to_bits() - 127) << 23);
    p * scale
}

/// erf(x), absolute error below 5e-7.
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let a = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let poly = t * (0.254_829_6 + t * (-0.284_496_74 + t * (1.421_413_7 + t * (-1.453_152_1 + t * 1.061_405_4))));
    let y = 1.0 - poly * exp(-a * a);
    y.copysign(x)
}

/// The exact (erf) GELU, x·Φ(x).
#[inline(always)]
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// d/dx of [`gelu`]: Φ(x) + x·φ(x).
#[inline(always)]
pub fn gelu_grad(x: f32) -> f32 {
    const INV_SQRT_2PI: f32 = 0.398_942_3;
    0.5 * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2)) + x * INV_SQRT_2PI * exp(-0.5 * x * x)
}

/// 1 / (1 + e^(−x)).
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// Defines a slice kernel that runs under the best instruction set of this CPU: the body
/// becomes `pulp::WithSimd::with_simd` of a private struct, which pulp calls from a function
/// compiled for AVX-512 (or AVX2+FMA); being `#[inline(always)]`, the body and the math it
/// calls are compiled for those instructions too. (A closure would not be: it stays a separate
/// function built for the baseline x86-64.)
macro_rules! kernel {
    ($(#[$m:meta])* pub fn $name:ident<$lt:lifetime>($($a:ident: $t:ty),* $(,)?) $body:block) => {
        $(#[$m])*
        pub fn $name<$lt>($($a: $t),*) {
            struct Op<$lt> { $($a: $t),* }
            impl<$lt> ::pulp::WithSimd for Op<$lt> {
                type Output = ();
                #[inline(always)]
                fn with_simd<S: ::pulp::Simd>(self, _: S) {
                    let Op { $($a),* } = self;
                    $body
                }
            }
            $crate::simd::arch().dispatch(Op { $($a),* })
        }
    };
}

pub(crate) use kernel;

/// The instruction set every kernel runs with: the widest this CPU has, or the one the
/// environment variable `MATANY_SIMD` names — `scalar`, or `avx2` where the CPU has it — so
/// that the narrower paths most users' CPUs take are tested on a machine that has wider ones
/// (`.ci/run` runs the kernels' tests under each), and can be compared. Read once: every
/// kernel of a process runs on the same lanes that its packed weights were laid out for.
pub fn arch() -> pulp::Arch {
    static ARCH: std::sync::OnceLock<pulp::Arch> = std::sync::OnceLock::new();
    *ARCH.get_or_init(|| match std::env::var("MATANY_SIMD").as_deref() {
        Ok("scalar") => pulp::Arch::Scalar,
        #[cfg(target_arch = "x86_64")]
        Ok("avx2") => pulp::x86::V3::try_new().map_or_else(pulp::Arch::new, pulp::Arch::V3),
        _ => pulp::Arch::new(),
    })
}

/// f32 lanes of `S`'s vectors (16 with AVX-512, 8 with AVX2, 4 with NEON).
pub(crate) fn lanes_of<S: pulp::Simd>() -> usize {
    size_of::<S::f32s>() / size_of::<f32>()
}

/// f32 lanes of the widest vectors this CPU has.
pub(crate) fn lanes() -> usize {
    struct Lanes;
    impl pulp::WithSimd for Lanes {
        type Output = usize;
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _: S) -> usize {
            lanes_of::<S>()
        }
    }
    arch().dispatch(Lanes)
}

kernel! {
    /// Softmax of each row of `n` values of `src` into `dst`.
    pub fn softmax_rows<'a>(src: &'a [f32], dst: &'a mut [f32], n: usize) {
        for (d, s) in dst.chunks_mut(n).zip(src.chunks(n)) {
            softmax_row(s, d);
        }
    }
}

kernel! {
    /// Softmax of each row of `n` values of `x`, in place.
    pub fn softmax_in_place<'a>(x: &'a mut [f32], n: usize) {
        for row in x.chunks_mut(n) {
            softmax_row_in_place(row);
        }
    }
}

kernel! {
    /// GEGLU's gate per row: `dst = h ⊙ gelu(g)` where each row of `src` is `[h, g]`, `n` wide each.
    pub fn geglu_rows<'a>(src: &'a [f32], dst: &'a mut [f32], n: usize) {
        for (d, hg) in dst.chunks_mut(n).zip(src.chunks(2 * n)) {
            let (h, g) = hg.split_at(n);
            for ((d, &h), &g) in d.iter_mut().zip(h).zip(g) {
                *d = h * gelu(g);
            }
        }
    }
}

kernel! {
    /// Backward of [`geglu_rows`]: rows of `dst` are `[∂h, ∂g]` for the output gradient `grad`.
    pub fn geglu_grad_rows<'a>(src: &'a [f32], grad: &'a [f32], dst: &'a mut [f32], n: usize) {
        for ((d, hg), gr) in dst.chunks_mut(2 * n).zip(src.chunks(2 * n)).zip(grad.chunks(n)) {
            let (h, g) = hg.split_at(n);
            let (dh, dg) = d.split_at_mut(n);
            for i in 0..n {
                dh[i] = gr[i] * gelu(g[i]);
                dg[i] = gr[i] * h[i] * gelu_grad(g[i]);
            }
        }
    }
}

kernel! {
    /// `dst = silu(a·src + b)`.
    pub fn affine_silu<'a>(src: &'a [f32], dst: &'a mut [f32], a: f32, b: f32) {
        for (d, &v) in dst.iter_mut().zip(src) {
            let z = v * a + b;
            *d = z * sigmoid(z);
        }
    }
}

/// Elements per partial sum of [`moments`]: the f32 lane sums of one block stay exact to
/// ~1e-6 relative; blocks are added in f64.
const BLOCK: usize = 1024;

kernel! {
    /// Mean and (biased) variance of `x` into `out`, two passes (the variance of the
    /// deviations, so no cancellation), each in f32 vector lanes per block of [`BLOCK`] and f64
    /// across blocks.
    pub fn moments<'a>(x: &'a [f32], out: &'a mut (f64, f64)) {
        let n = x.len().max(1) as f64;
        let mean = x.chunks(BLOCK).map(|b| sum(b) as f64).sum::<f64>() / n;
        let m = mean as f32;
        let var = x.chunks(BLOCK).map(|b| sum_sq_dev(b, m) as f64).sum::<f64>() / n;
        *out = (mean, var);
    }
}

/// The upstream gradient through the SiLU that followed the normalization (when `silu`), at
/// the normalized value `xh` with affine `(γ, β)`.
#[inline(always)]
fn through_silu(g: f32, xh: f32, gamma: f32, beta: f32, silu: bool) -> f32 {
    if !silu {
        return g;
    }
    let z = xh.mul_add(gamma, beta);
    let s = sigmoid(z);
    g * s * z.mul_add(1.0 - s, 1.0)
}

kernel! {
    /// GroupNorm backward, first pass over one group of `gamma.len()` channels: per channel,
    /// Σ ∂L/∂z·x̂ and Σ ∂L/∂z (`chan`: the contributions to ∂L/∂γ and ∂L/∂β), where ∂L/∂z is
    /// the output gradient `grad`, taken back through the SiLU when `silu`. ∂L/∂z itself is
    /// left in `gz` for the second pass, which then needs no second sigmoid per element.
    pub fn group_norm_grad_sums<'a>(
        src: (&'a [f32], &'a [f32]),
        affine: (&'a [f32], &'a [f32]),
        stats: (f32, f32),
        silu: bool,
        chan: &'a mut [(f32, f32)],
        gz: &'a mut [f32],
    ) {
        let ((x, grad), (gamma, beta), (mean, rstd)) = (src, affine, stats);
        let hw = x.len() / gamma.len().max(1);
        for (j, ch) in chan.iter_mut().enumerate() {
            let span = j * hw..(j + 1) * hw;
            let (mut dg, mut db) = ([0f32; LANES], [0f32; LANES]);
            let (xs, gs, zs) = (&x[span.clone()], &grad[span.clone()], &mut gz[span]);
            let full = hw / LANES * LANES;
            let mut tail = (0f32, 0f32);
            for ((&xv, &gv), z) in xs[full..].iter().zip(&gs[full..]).zip(&mut zs[full..]) {
                let xh = (xv - mean) * rstd;
                let g = through_silu(gv, xh, gamma[j], beta[j], silu);
                *z = g;
                tail = (g.mul_add(xh, tail.0), tail.1 + g);
            }
            for ((xb, gb), zb) in xs[..full].chunks_exact(LANES).zip(gs[..full].chunks_exact(LANES)).zip(zs[..full].chunks_exact_mut(LANES)) {
                for l in 0..LANES {
                    let xh = (xb[l] - mean) * rstd;
                    let g = through_silu(gb[l], xh, gamma[j], beta[j], silu);
                    zb[l] = g;
                    dg[l] = g.mul_add(xh, dg[l]);
                    db[l] += g;
                }
            }
            *ch = (dg.iter().sum::<f32>() + tail.0, db.iter().sum::<f32>() + tail.1);
        }
    }
}

kernel! {
    /// GroupNorm backward, second pass: ∂L/∂x = rstd·(ĝ − mean ĝ − x̂·mean(ĝ x̂)) with
    /// ĝ = γ·∂L/∂z, given the group's two means (`means`) and ∂L/∂z in `dx`, which it
    /// overwrites.
    pub fn group_norm_grad_input<'a>(
        x: &'a [f32],
        gamma: &'a [f32],
        stats: (f32, f32),
        means: (f32, f32),
        dx: &'a mut [f32],
    ) {
        let ((mean, rstd), (mean_g, mean_gx)) = (stats, means);
        let hw = x.len() / gamma.len().max(1);
        for j in 0..gamma.len() {
            let span = j * hw..(j + 1) * hw;
            for (&xv, d) in x[span.clone()].iter().zip(&mut dx[span]) {
                let xh = (xv - mean) * rstd;
                *d = rstd * xh.mul_add(-mean_gx, *d * gamma[j] - mean_g);
            }
        }
    }
}

/// Lanes of the reductions below: wide enough for one AVX-512 register.
const LANES: usize = 16;

/// max over a non-empty slice, in vector lanes.
#[inline(always)]
pub fn max(x: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for i in 0..LANES {
            acc[i] = acc[i].max(c[i]);
        }
    }
    tail.iter().fold(acc.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b)), |a, &b| a.max(b))
}

/// Σ x, in vector lanes.
#[inline(always)]
pub fn sum(x: &[f32]) -> f32 {
    let mut acc = [0f32; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for i in 0..LANES {
            acc[i] += c[i];
        }
    }
    acc.iter().sum::<f32>() + tail.iter().sum::<f32>()
}

/// Σ (x − m)², in vector lanes.
#[inline(always)]
pub fn sum_sq_dev(x: &[f32], m: f32) -> f32 {
    let mut acc = [0f32; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for i in 0..LANES {
            let d = c[i] - m;
            acc[i] = d.mul_add(d, acc[i]);
        }
    }
    acc.iter().sum::<f32>() + tail.iter().map(|&v| (v - m) * (v - m)).sum::<f32>()
}

/// `row ← e^(row − max row)` in place; returns the sum of the new values (the softmax's
/// denominator).
#[inline(always)]
pub fn exp_shifted(row: &mut [f32]) -> f32 {
    let m = max(row);
    for v in row.iter_mut() {
        *v = exp(*v - m);
    }
    sum(row)
}

/// Softmax of `src` into `dst` (same length).
#[inline(always)]
pub fn softmax_row(src: &[f32], dst: &mut [f32]) {
    dst.copy_from_slice(src);
    softmax_row_in_place(dst);
}

/// Softmax of `row`, in place.
#[inline(always)]
pub fn softmax_row_in_place(row: &mut [f32]) {
    let inv = 1.0 / exp_shifted(row);
    for v in row.iter_mut() {
        *v *= inv;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_instruction_set_named_by_matany_simd_is_the_one_that_runs() {
        let widest = {
            struct Widest;
            impl pulp::WithSimd for Widest {
                type Output = usize;
                #[inline(always)]
                fn with_simd<S: pulp::Simd>(self, _: S) -> usize {
                    lanes_of::<S>()
                }
            }
            pulp::Arch::new().dispatch(Widest)
        };
        let expected = match std::env::var("MATANY_SIMD").as_deref() {
            Ok("scalar") => lanes_of::<pulp::Scalar>(),
            #[cfg(target_arch = "x86_64")]
            Ok("avx2") if pulp::x86::V3::try_new().is_some() => 8,
            _ => widest,
        };
        assert_eq!(lanes(), expected);
    }

    #[test]
    fn exp_matches_libm() {
        let mut worst = 0f64;
        for i in -8700..=8800 {
            let x = i as f32 * 0.01 + 0.003;
            let want = (x as f64).exp();
            let got = exp(x) as f64;
            worst = worst.max(((got - want) / want).abs());
        }
        assert!(worst < 5e-7, "relative error {worst}");
        // Saturates instead of overflowing to infinity or NaN.
        assert!(exp(1000.0).is_finite() && exp(1000.0) > 1e38);
        assert!(exp(f32::NEG_INFINITY) >= 0.0 && exp(f32::NEG_INFINITY) < 1e-37);
    }

    #[test]
    fn erf_gelu_and_gradient_match_references() {
        for i in -600..=600 {
            let x = i as f32 * 0.01;
            let e = libm_erf(x as f64);
            assert!((erf(x) as f64 - e).abs() < 5e-7, "erf({x}) = {} vs {e}", erf(x));
            let g = 0.5 * x as f64 * (1.0 + libm_erf(x as f64 / 2f64.sqrt()));
            assert!((gelu(x) as f64 - g).abs() < 1e-6, "gelu({x})");
            // Central difference of the f64 reference.
            let h = 1e-4;
            let gp = |x: f64| 0.5 * x * (1.0 + libm_erf(x / 2f64.sqrt()));
            let d = (gp(x as f64 + h) - gp(x as f64 - h)) / (2.0 * h);
            assert!((gelu_grad(x) as f64 - d).abs() < 1e-5, "gelu'({x})");
        }
    }

    /// erf in f64 by its Maclaurin series (|x| ≤ 3) or the continued fraction of erfc.
    fn libm_erf(x: f64) -> f64 {
        let a = x.abs();
        let v = if a < 3.0 {
            let (mut term, mut s, mut n) = (a, a, 0.0);
            while term.abs() > 1e-17 * s.abs().max(1e-300) {
                n += 1.0;
                term *= -a * a / n;
                s += term / (2.0 * n + 1.0);
            }
            s * 2.0 / std::f64::consts::PI.sqrt()
        } else {
            let mut f = 0.0;
            for k in (1..60).rev() {
                f = k as f64 / 2.0 / (a + f);
            }
            1.0 - (-a * a).exp() / std::f64::consts::PI.sqrt() / (a + f)
        };
        v.copysign(x)
    }

    #[test]
    fn kernels_agree_with_the_scalar_math() {
        let src: Vec<f32> = (0..2 * 3 * 19).map(|i| (i as f32 * 0.37).sin() * 4.0).collect();
        let mut out = vec![0f32; 3 * 19];
        geglu_rows(&src, &mut out, 19);
        for r in 0..3 {
            for i in 0..19 {
                let (h, g) = (src[r * 38 + i], src[r * 38 + 19 + i]);
                assert!((out[r * 19 + i] - h * gelu(g)).abs() < 1e-6);
            }
        }
        let mut silu = vec![0f32; src.len()];
        affine_silu(&src, &mut silu, 0.5, -0.25);
        for (y, &x) in silu.iter().zip(&src) {
            let z = (0.5 * x - 0.25) as f64;
            assert!((*y as f64 - z / (1.0 + (-z).exp())).abs() < 1e-6);
        }
    }

    #[test]
    fn moments_match_f64_on_an_offset_signal() {
        // A large mean over a small spread is where a one-pass f32 variance would fail.
        let x: Vec<f32> = (0..100_003).map(|i| 1000.0 + (i as f32 * 0.013).sin() * 0.5).collect();
        let mean = x.iter().map(|&v| v as f64).sum::<f64>() / x.len() as f64;
        let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / x.len() as f64;
        let mut got = (0.0, 0.0);
        moments(&x, &mut got);
        assert!((got.0 - mean).abs() < 1e-4, "mean {} vs {mean}", got.0);
        assert!((got.1 / var - 1.0).abs() < 1e-4, "variance {} vs {var}", got.1);
    }

    #[test]
    fn softmax_and_reductions() {
        let row: Vec<f32> = (0..37).map(|i| (i as f32 * 0.7).sin() * 5.0).collect();
        let want: Vec<f64> = {
            let m = row.iter().cloned().fold(f32::MIN, f32::max) as f64;
            let e: Vec<f64> = row.iter().map(|&v| (v as f64 - m).exp()).collect();
            let s: f64 = e.iter().sum();
            e.iter().map(|v| v / s).collect()
        };
        assert_eq!(max(&row), row.iter().cloned().fold(f32::MIN, f32::max));
        let mut out = vec![0f32; row.len()];
        softmax_rows(&row, &mut out, row.len());
        for (g, w) in out.iter().zip(&want) {
            assert!((*g as f64 - w).abs() < 1e-7);
        }
    }
}
