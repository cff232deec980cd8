//! Seeded initialization of a model's variables. candle draws initial weights from its CPU
//! device's generator, which cannot be seeded; a run that should be the same run twice (a
//! resumed one compared with an uninterrupted one, a bug reproduced) needs its initial
//! weights to come from the run's seed. This backend gives a `VarBuilder` the same variables
//! a `VarMap` would — the same initialization families and parameters — drawn from a stream
//! per variable name, so the order layers are built in does not matter either.

use candle_core::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::init::{Init, NormalOrUniform};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{VarBuilder, VarMap};

use crate::noise::Rng;

/// A `VarMap` whose new variables are drawn from `seed`.
pub struct SeededVarMap {
    varmap: VarMap,
    seed: u64,
}

/// FNV-1a of a variable name.
fn name_hash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// A tensor of `shape` drawn as `init` describes, from `rng`.
fn draw(init: Init, shape: &Shape, rng: &mut Rng, dtype: DType, dev: &Device) -> Result<Tensor> {
    let n = shape.elem_count();
    let uniform = |rng: &mut Rng, lo: f64, up: f64| -> Vec<f32> { (0..n).map(|_| (lo + (up - lo) * rng.unit() as f64) as f32).collect() };
    let normal = |rng: &mut Rng, mean: f64, std: f64| -> Vec<f32> { (0..n).map(|_| (mean + std * rng.normal() as f64) as f32).collect() };
    let values = match init {
        Init::Const(c) => vec![c as f32; n],
        Init::Uniform { lo, up } => uniform(rng, lo, up),
        Init::Randn { mean, stdev } => normal(rng, mean, stdev),
        Init::Kaiming { dist, fan, non_linearity } => {
            // As candle_nn::Init::var: std = gain / √fan, a uniform bound of √3·std.
            let std = non_linearity.gain() / (fan.for_shape(shape) as f64).sqrt();
            match dist {
                NormalOrUniform::Uniform => uniform(rng, -(3f64.sqrt()) * std, 3f64.sqrt() * std),
                NormalOrUniform::Normal => normal(rng, 0.0, std),
            }
        }
    };
    Tensor::from_vec(values, shape.clone(), dev)?.to_dtype(dtype)
}

impl SeededVarMap {
    /// New variables of `varmap` (which keeps them, as usual) come from `seed`.
    pub fn new(varmap: &VarMap, seed: u64) -> Self {
        SeededVarMap { varmap: varmap.clone(), seed }
    }

    /// A builder over it.
    pub fn builder(self, dtype: DType, dev: &Device) -> VarBuilder<'static> {
        VarBuilder::from_backend(Box::new(self), dtype, dev.clone())
    }
}

impl SimpleBackend for SeededVarMap {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        let mut data = self.varmap.data().lock().map_err(|_| candle_core::Error::Msg("poisoned variable map".into()))?;
        if let Some(v) = data.get(name) {
            if v.shape() != &s {
                candle_core::bail!("shape mismatch for {name}: {:?} vs {:?}", v.shape(), s);
            }
            return Ok(v.as_tensor().clone());
        }
        let mut rng = Rng::child(self.seed, name_hash(name));
        let var = Var::from_tensor(&draw(h, &s, &mut rng, dtype, dev)?)?;
        data.insert(name.to_string(), var.clone());
        Ok(var.as_tensor().clone())
    }

    fn get_unchecked(&self, _name: &str, _dtype: DType, _dev: &Device) -> Result<Tensor> {
        candle_core::bail!("a seeded variable map creates variables; it has none to look up unchecked")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.varmap.data().lock().is_ok_and(|d| d.contains_key(name))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_weights_and_the_families_hold() {
        let make = |seed: u64| {
            let vm = VarMap::new();
            let vb = SeededVarMap::new(&vm, seed).builder(DType::F32, &Device::Cpu);
            let w = vb.get_with_hints((64, 32, 3, 3), "conv.weight", candle_nn::init::DEFAULT_KAIMING_UNIFORM).unwrap();
            let b = vb.get_with_hints(64, "conv.bias", Init::Const(0.5)).unwrap();
            (w.flatten_all().unwrap().to_vec1::<f32>().unwrap(), b.to_vec1::<f32>().unwrap(), vm)
        };
        let (a, bias, vm) = make(3);
        let (a2, _, _) = make(3);
        let (c, _, _) = make(4);
        assert_eq!(a, a2);
        assert_ne!(a, c);
        assert!(bias.iter().all(|&v| v == 0.5));
        // Kaiming uniform for fan-in 32·9 and ReLU gain: bound √3·√2/√288 = 0.1443.
        let bound = 3f32.sqrt() * 2f32.sqrt() / 288f32.sqrt();
        assert!(a.iter().all(|v| v.abs() <= bound));
        let mean_sq = a.iter().map(|v| v * v).sum::<f32>() / a.len() as f32;
        assert!((mean_sq - bound * bound / 3.0).abs() < 0.05 * bound * bound / 3.0, "variance {mean_sq}");
        assert_eq!(vm.all_vars().len(), 2);
    }
}
