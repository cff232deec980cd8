//! AdamW (Loshchilov & Hutter 2019) as three in-place passes per parameter.
//!
//! candle-nn's `AdamW` (and a step written with candle's tensor ops) takes about a dozen
//! element-wise operations per parameter, each allocating and writing a new tensor. Updating
//! the first moment, the second moment and then the parameter in place reads and writes each
//! value once, the least memory traffic the update can have (θ, m, v read and written, g read
//! twice). The arithmetic is candle-nn's, in f32.

use candle_core::{CpuStorage, DType, InplaceOp2, InplaceOp3, Layout, Result, Tensor, Var};
use rayon::prelude::*;

/// Values per rayon task (a parameter smaller than this is one task).
const CHUNK: usize = 1 << 14;

/// The settings of one update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamWStep {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Added to √v̂.
    pub eps: f64,
    /// Decoupled weight decay λ: θ ← θ (1 − lr λ) before the Adam step.
    pub weight_decay: f64,
    /// The 1-based step count, for the bias corrections 1 − βᵗ.
    pub step: usize,
    /// Factor on the gradient (global-norm clipping), 1 for none.
    pub grad_scale: f64,
}

impl AdamWStep {
    /// Updates `theta` with gradient `g`, and its moments `m` and `v`: in place for contiguous
    /// f32 tensors on the CPU, with candle's ops (replacing `m` and `v`) otherwise.
    pub fn update(&self, theta: &Var, m: &mut Tensor, v: &mut Tensor, g: &Tensor) -> Result<()> {
        let fast = [theta.as_tensor(), &*m, &*v, g].iter().all(|t| t.device().is_cpu() && t.dtype() == DType::F32 && t.is_contiguous())
            && m.shape() == theta.shape()
            && v.shape() == theta.shape()
            && g.shape() == theta.shape();
        if fast {
            m.inplace_op2(g, &FirstMoment(*self))?;
            v.inplace_op2(g, &SecondMoment(*self))?;
            return theta.as_tensor().inplace_op3(m, v, &Parameter(*self));
        }
        let g = (g * self.grad_scale)?;
        *m = ((&*m * self.beta1)? + (&g * (1.0 - self.beta1))?)?;
        *v = ((&*v * self.beta2)? + (g.sqr()? * (1.0 - self.beta2))?)?;
        let (c1, c2) = self.corrections();
        let update = ((&*m * (1.0 / c1))? / ((&*v * (1.0 / c2))?.sqrt()? + self.eps)?)?;
        theta.set(&((theta.as_tensor() * (1.0 - self.lr * self.weight_decay))? - (update * self.lr)?)?)
    }

    fn corrections(&self) -> (f64, f64) {
        (1.0 - self.beta1.powi(self.step as i32), 1.0 - self.beta2.powi(self.step as i32))
    }
}

fn slice<'a>(op: &str, s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    crate::contiguous_f32(op, s, l)
}

fn slice_mut<'a>(op: &str, s: &'a mut CpuStorage, l: &Layout) -> Result<&'a mut [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&mut v[a..b]),
        _ => candle_core::bail!("{op}: the kernel needs a contiguous f32 tensor"),
    }
}

/// m ← β1 m + (1 − β1) s g.
struct FirstMoment(AdamWStep);

impl InplaceOp2 for FirstMoment {
    fn name(&self) -> &'static str {
        "adamw-first-moment"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<()> {
        let (m, g) = (slice_mut(self.name(), s1, l1)?, slice(self.name(), s2, l2)?);
        let (b1, a) = (self.0.beta1 as f32, ((1.0 - self.0.beta1) * self.0.grad_scale) as f32);
        m.par_chunks_mut(CHUNK).zip(g.par_chunks(CHUNK)).for_each(|(m, g)| {
            for (m, &g) in m.iter_mut().zip(g) {
                *m = *m * b1 + a * g;
            }
        });
        Ok(())
    }
}

/// v ← β2 v + (1 − β2) (s g)².
struct SecondMoment(AdamWStep);

impl InplaceOp2 for SecondMoment {
    fn name(&self) -> &'static str {
        "adamw-second-moment"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<()> {
        let (v, g) = (slice_mut(self.name(), s1, l1)?, slice(self.name(), s2, l2)?);
        let (b2, a, s) = (self.0.beta2 as f32, (1.0 - self.0.beta2) as f32, self.0.grad_scale as f32);
        v.par_chunks_mut(CHUNK).zip(g.par_chunks(CHUNK)).for_each(|(v, g)| {
            for (v, &g) in v.iter_mut().zip(g) {
                let g = s * g;
                *v = *v * b2 + a * (g * g);
            }
        });
        Ok(())
    }
}

/// θ ← θ (1 − lr λ) − lr (m / c1) / (√(v / c2) + ε).
struct Parameter(AdamWStep);

impl InplaceOp3 for Parameter {
    fn name(&self) -> &'static str {
        "adamw-parameter"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<()> {
        let (theta, m, v) = (slice_mut(self.name(), s1, l1)?, slice(self.name(), s2, l2)?, slice(self.name(), s3, l3)?);
        let p = &self.0;
        let (c1, c2) = p.corrections();
        let (decay, lr, eps) = ((1.0 - p.lr * p.weight_decay) as f32, p.lr as f32, p.eps as f32);
        let (sm, sv) = ((1.0 / c1) as f32, (1.0 / c2) as f32);
        theta.par_chunks_mut(CHUNK).zip(m.par_chunks(CHUNK)).zip(v.par_chunks(CHUNK)).for_each(|((t, m), v)| {
            for ((t, &m), &v) in t.iter_mut().zip(m).zip(v) {
                *t = *t * decay - lr * ((m * sm) / ((v * sv).sqrt() + eps));
            }
        });
        Ok(())
    }
}

/// AdamW over a set of variables, with candle-nn's `Optimizer`-like `backward_step`.
#[derive(Debug)]
pub struct AdamW {
    vars: Vec<(Var, Tensor, Tensor)>,
    settings: AdamWStep,
}

impl AdamW {
    /// Zero moments for every variable; `settings.step` counts from there.
    pub fn new(vars: Vec<Var>, lr: f64, (beta1, beta2): (f64, f64), eps: f64, weight_decay: f64) -> Result<Self> {
        let vars = vars.into_iter().map(|v| Ok((v.clone(), v.zeros_like()?, v.zeros_like()?))).collect::<Result<Vec<_>>>()?;
        Ok(Self { vars, settings: AdamWStep { lr, beta1, beta2, eps, weight_decay, step: 0, grad_scale: 1.0 } })
    }

    /// One update from the gradients of `loss`.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.settings.step += 1;
        for (var, m, v) in &mut self.vars {
            if let Some(g) = grads.get(var.as_tensor()) {
                self.settings.update(var, m, v, g)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::max_diff;
    use candle_core::Device;
    use candle_nn::Optimizer;

    #[test]
    fn in_place_steps_match_candle_nn_s_adamw() {
        let dev = Device::Cpu;
        // Sizes below and above one task, and a scalar.
        let init: Vec<Tensor> = [vec![3usize, 5], vec![40_000], vec![1]].iter().map(|s| crate::seeded::randn(0f32, 1.0, s.as_slice(), &dev).unwrap()).collect();
        let ours: Vec<Var> = init.iter().map(|t| Var::from_tensor(t).unwrap()).collect();
        let theirs: Vec<Var> = init.iter().map(|t| Var::from_tensor(t).unwrap()).collect();
        let mut a = AdamW::new(ours.clone(), 1e-2, (0.9, 0.999), 1e-8, 0.01).unwrap();
        let mut b =
            candle_nn::AdamW::new(theirs.clone(), candle_nn::ParamsAdamW { lr: 1e-2, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.01 }).unwrap();
        let targets: Vec<Tensor> = init.iter().map(|t| crate::seeded::randn(0f32, 1.0, t.shape(), &dev).unwrap()).collect();
        let loss = |vars: &[Var]| -> Tensor {
            let terms: Vec<Tensor> = vars.iter().zip(&targets).map(|(v, t)| (v.as_tensor() - t).unwrap().sqr().unwrap().sum_all().unwrap()).collect();
            Tensor::stack(&terms, 0).unwrap().sum_all().unwrap()
        };
        for _ in 0..5 {
            a.backward_step(&loss(&ours)).unwrap();
            b.backward_step(&loss(&theirs)).unwrap();
        }
        for (x, y) in ours.iter().zip(&theirs) {
            assert!(max_diff(x.as_tensor(), y.as_tensor()) < 1e-6, "{}", max_diff(x.as_tensor(), y.as_tensor()));
        }
        // And the parameters did move (by about lr per step).
        assert!(max_diff(ours[1].as_tensor(), &init[1]) > 1e-2);
    }

    #[test]
    fn the_fallback_path_matches_the_in_place_one() {
        let dev = Device::Cpu;
        let t0 = crate::seeded::randn(0f32, 1.0, 64, &dev).unwrap();
        let g = crate::seeded::randn(0f32, 1.0, 64, &dev).unwrap();
        let step = AdamWStep { lr: 1e-2, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.01, step: 3, grad_scale: 0.5 };
        let (fast, slow) = (Var::from_tensor(&t0).unwrap(), Var::from_tensor(&t0).unwrap());
        let moments = || (crate::seeded::randn(0f32, 1.0, 64, &dev).unwrap().abs().unwrap(), crate::seeded::randn(0f32, 1.0, 64, &dev).unwrap().abs().unwrap());
        let (m0, v0) = moments();
        let (mut m1, mut v1) = (m0.copy().unwrap(), v0.copy().unwrap());
        step.update(&fast, &mut m1, &mut v1, &g).unwrap();
        // A strided gradient takes candle's ops.
        let (mut m2, mut v2) = (m0.copy().unwrap(), v0.copy().unwrap());
        let strided = Tensor::stack(&[&g, &g], 1).unwrap().narrow(1, 0, 1).unwrap().squeeze(1).unwrap();
        assert!(!strided.is_contiguous());
        step.update(&slow, &mut m2, &mut v2, &strided).unwrap();
        for (a, b) in [(fast.as_tensor(), slow.as_tensor()), (&m1, &m2), (&v1, &v2)] {
            assert!(max_diff(a, b) < 1e-6, "{}", max_diff(a, b));
        }
    }
}
