//! A linear layer over the last dimension as one operation, forward and backward.
//!
//! candle-nn's `Linear` broadcasts W over the leading dimensions of a 3-D input and adds the
//! bias by broadcasting. Under autograd that is five graph nodes per layer, and its backward
//! sums a per-image copy of ∂W over the batch and ∂b over every token with candle's strided
//! reductions, each node's gradient also being zeroed and added into candle's gradient store.
//! Here the input's leading dimensions are rows of one matrix product: y = x Wᵀ + b forward,
//! and ∂x = ∂y W, ∂W = ∂yᵀ x, ∂b = Σ_rows ∂y from one backward kernel. Weights that do not
//! train (inference) are packed once at load, as Wᵀ in column panels: the forward then runs
//! on [`panel`]'s register tiles reading them as stored, where gemm repacked the whole weight
//! matrix on every call.

use std::sync::Arc;

use candle_core::{CpuStorage, CustomOp2, CustomOp3, DType, Device, Layout, Module, Result, Shape, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;

use crate::matmul::{Mat, MatMut, matmul_into};
use crate::panel;
use crate::{contiguous_f32, rows_per_task, unpack_gradients};

/// The shape of one product: x is [rows, inputs], W [outputs, inputs].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Dims {
    inputs: usize,
    outputs: usize,
}

impl Dims {
    fn rows(&self, name: &str, x: &Layout, w: &Layout) -> Result<usize> {
        let (xd, wd) = (x.dims(), w.dims());
        if wd != [self.outputs, self.inputs] || xd.last() != Some(&self.inputs) {
            candle_core::bail!("{name}: input {xd:?} against weights {wd:?}");
        }
        Ok(x.shape().elem_count() / self.inputs.max(1))
    }

    /// The output shape: x's with its last dimension replaced by the outputs.
    fn output_shape(&self, x: &Layout) -> Shape {
        let mut dims = x.dims().to_vec();
        if let Some(last) = dims.last_mut() {
            *last = self.outputs;
        }
        Shape::from(dims)
    }

    /// y = x Wᵀ (+ b, one per output, when given).
    fn forward(&self, x: &[f32], w: &[f32], bias: Option<&[f32]>, rows: usize) -> Vec<f32> {
        let (i, o) = (self.inputs, self.outputs);
        let mut y = crate::zeros(rows * o);
        if let Some(b) = bias {
            // On the pool: the calling thread alone took a third of a 1024 × 96 → 768
            // layer's forward writing the 3 MB of biases.
            y.par_chunks_mut(o * rows_per_task(o)).for_each(|part| {
                for row in part.chunks_exact_mut(o) {
                    row.copy_from_slice(b);
                }
            });
        }
        let wt = Mat { data: w, rows: i, cols: o, row_stride: 1, col_stride: i };
        matmul_into(
            MatMut { data: &mut y, rows, cols: o, row_stride: o, col_stride: 1 },
            Mat::row_major(x, rows, i),
            wt,
            bias.is_some(),
            rayon::current_num_threads(),
        );
        y
    }

    /// [∂x | ∂W | ∂b] (∂x only with `input_gradient`, ∂b only with `bias`) from ∂y, x and W.
    fn backward(&self, dy: &[f32], x: &[f32], w: &[f32], rows: usize, input_gradient: bool, bias: bool) -> Vec<f32> {
        let (i, o) = (self.inputs, self.outputs);
        let threads = rayon::current_num_threads();
        let dx_len = if input_gradient { rows * i } else { 0 };
        let mut out = crate::zeros(dx_len + o * i + if bias { o } else { 0 });
        let (dx, rest) = out.split_at_mut(dx_len);
        let (dw, db) = rest.split_at_mut(o * i);
        if input_gradient {
            matmul_into(MatMut { data: dx, rows, cols: i, row_stride: i, col_stride: 1 }, Mat::row_major(dy, rows, o), Mat::row_major(w, o, i), false, threads);
        }
        let dyt = Mat { data: dy, rows: o, cols: rows, row_stride: 1, col_stride: o };
        matmul_into(MatMut { data: dw, rows: o, cols: i, row_stride: i, col_stride: 1 }, dyt, Mat::row_major(x, rows, i), false, threads);
        if bias {
            column_sums(dy, o, db);
        }
        out
    }
}

/// `db += Σ_rows dy` for dy [rows, width], each task summing its own rows, the partial sums
/// then added in task order (the same bytes for any number of threads).
fn column_sums(dy: &[f32], width: usize, db: &mut [f32]) {
    let partials: Vec<Vec<f32>> = dy
        .par_chunks(width * rows_per_task(width))
        .map(|part| {
            let mut sums = vec![0f32; width];
            for row in part.chunks_exact(width) {
                for (s, &g) in sums.iter_mut().zip(row) {
                    *s += g;
                }
            }
            sums
        })
        .collect();
    for sums in partials {
        for (d, s) in db.iter_mut().zip(sums) {
            *d += s;
        }
    }
}

/// (x, W, b) → x Wᵀ + b.
struct BiasedProduct(Dims);

impl CustomOp3 for BiasedProduct {
    fn name(&self) -> &'static str {
        "linear"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, w, b) = (contiguous_f32(self.name(), s1, l1)?, contiguous_f32(self.name(), s2, l2)?, contiguous_f32(self.name(), s3, l3)?);
        let rows = self.0.rows(self.name(), l1, l2)?;
        if b.len() != self.0.outputs {
            candle_core::bail!("{}: {} biases for {} outputs", self.name(), b.len(), self.0.outputs);
        }
        Ok((CpuStorage::F32(self.0.forward(x, w, Some(b), rows)), self.0.output_shape(l1)))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, b: &Tensor, _y: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let input_gradient = x.track_op();
        let packed = grad.contiguous()?.apply_op3_no_bwd(&x.contiguous()?, &w.contiguous()?, &ProductGrad { p: self.0, input_gradient, bias: true })?;
        unpack_gradients(&packed, [input_gradient.then_some(x), Some(w), Some(b)])
    }
}

/// (x, W) → x Wᵀ.
struct PlainProduct(Dims);

impl CustomOp2 for PlainProduct {
    fn name(&self) -> &'static str {
        "linear"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, w) = (contiguous_f32(self.name(), s1, l1)?, contiguous_f32(self.name(), s2, l2)?);
        let rows = self.0.rows(self.name(), l1, l2)?;
        Ok((CpuStorage::F32(self.0.forward(x, w, None, rows)), self.0.output_shape(l1)))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, _y: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let input_gradient = x.track_op();
        let packed = grad.contiguous()?.apply_op3_no_bwd(&x.contiguous()?, &w.contiguous()?, &ProductGrad { p: self.0, input_gradient, bias: false })?;
        let (dx, dw, _) = unpack_gradients(&packed, [input_gradient.then_some(x), Some(w), None])?;
        Ok((dx, dw))
    }
}

/// (∂y, x, W) → [∂x | ∂W | ∂b] flattened into one tensor (a custom op has one output).
struct ProductGrad {
    p: Dims,
    input_gradient: bool,
    bias: bool,
}

impl CustomOp3 for ProductGrad {
    fn name(&self) -> &'static str {
        "linear-grad"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (dy, x, w) = (contiguous_f32(self.name(), s1, l1)?, contiguous_f32(self.name(), s2, l2)?, contiguous_f32(self.name(), s3, l3)?);
        let rows = self.p.rows(self.name(), l2, l3)?;
        if dy.len() != rows * self.p.outputs {
            candle_core::bail!("{}: gradient {:?} does not match the input {:?}", self.name(), l1.dims(), l2.dims());
        }
        let packed = self.p.backward(dy, x, w, rows, self.input_gradient, self.bias);
        let n = packed.len();
        Ok((CpuStorage::F32(packed), Shape::from(n)))
    }
}

/// (x, b) → x Wᵀ + b for weights packed by [`panel::pack`], forward only (their weights are
/// not variables and the input needs no gradient); an empty b is no bias.
struct PackedProduct {
    p: Dims,
    panels: Arc<Vec<f32>>,
}

impl CustomOp2 for PackedProduct {
    fn name(&self) -> &'static str {
        "linear-packed"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, b) = (contiguous_f32(self.name(), s1, l1)?, contiguous_f32(self.name(), s2, l2)?);
        let Dims { inputs, outputs } = self.p;
        if l1.dims().last() != Some(&inputs) || !(b.is_empty() || b.len() == outputs) {
            candle_core::bail!("{}: input {:?} against {outputs}×{inputs} weights and {} biases", self.name(), l1.dims(), b.len());
        }
        let rows: usize = l1.dims()[..l1.dims().len() - 1].iter().product();
        let mut y = crate::zeros(rows * outputs);
        panel::packed_product(x, &self.panels, (!b.is_empty()).then_some(b), &mut y, inputs, outputs);
        Ok((CpuStorage::F32(y), self.p.output_shape(l1)))
    }
}

/// How a [`Linear`] holds its weights.
#[derive(Debug, Clone)]
enum Weights {
    /// W [out, in] as loaded: variables (training), other devices and dtypes.
    Plain(Tensor),
    /// f32 CPU weights that are not variables (inference), as Wᵀ in column panels
    /// ([`panel::pack`]); the only copy held.
    Packed { panels: Arc<Vec<f32>>, p: Dims, device: Device },
}

/// A linear layer (`weight` [out, in], optional `bias` [out]) over the last dimension of its
/// input, with candle-nn's keys and initialization.
#[derive(Debug, Clone)]
pub struct Linear {
    weights: Weights,
    bias: Option<Tensor>,
}

impl Linear {
    fn new(inner: candle_nn::Linear) -> Result<Self> {
        let (w, bias) = (inner.weight(), inner.bias().cloned());
        if w.device().is_cpu() && w.dtype() == DType::F32 && !w.is_variable() {
            let (outputs, inputs) = w.dims2()?;
            let w = w.contiguous()?;
            let (storage, layout) = w.storage_and_layout();
            let candle_core::Storage::Cpu(cpu) = &*storage else { candle_core::bail!("linear: weights off the CPU") };
            let panels = Arc::new(panel::pack(contiguous_f32("linear", cpu, layout)?, outputs, inputs));
            drop(storage);
            return Ok(Linear { weights: Weights::Packed { panels, p: Dims { inputs, outputs }, device: w.device().clone() }, bias });
        }
        Ok(Linear { weights: Weights::Plain(w.clone()), bias })
    }

    /// W [out, in] (a copy when packed).
    fn weight(&self) -> Result<Tensor> {
        match &self.weights {
            Weights::Plain(w) => Ok(w.clone()),
            Weights::Packed { panels, p, device } => Tensor::from_vec(panel::unpack(panels, p.outputs, p.inputs), (p.outputs, p.inputs), device),
        }
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if let (Weights::Packed { panels, p, .. }, false, true) = (&self.weights, x.track_op(), x.device().is_cpu() && x.dtype() == DType::F32) {
            let b = match &self.bias {
                Some(b) => b.clone(),
                None => Tensor::zeros(0, DType::F32, x.device())?,
            };
            return x.contiguous()?.apply_op2_no_bwd(&b, &PackedProduct { p: *p, panels: panels.clone() });
        }
        // A differentiated product (or a packed layer given another dtype) needs W as
        // [out, in]: for packed weights, a copy.
        let w = self.weight()?;
        if !(x.device().is_cpu() && x.dtype() == DType::F32 && w.dtype() == DType::F32) {
            // Accelerators and half precision: candle-nn's broadcast product.
            return candle_nn::Linear::new(w, self.bias.clone()).forward(x);
        }
        let (outputs, inputs) = w.dims2()?;
        let p = Dims { inputs, outputs };
        match &self.bias {
            Some(b) => x.contiguous()?.apply_op3(&w, b, BiasedProduct(p)),
            None => x.contiguous()?.apply_op2(&w, PlainProduct(p)),
        }
    }
}

/// A linear layer with bias from `vb`.
pub fn linear(inputs: usize, outputs: usize, vb: VarBuilder) -> Result<Linear> {
    Linear::new(candle_nn::linear(inputs, outputs, vb)?)
}

/// A linear layer without bias from `vb`.
pub fn linear_no_bias(inputs: usize, outputs: usize, vb: VarBuilder) -> Result<Linear> {
    Linear::new(candle_nn::linear_no_bias(inputs, outputs, vb)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::max_diff;
    use candle_core::{Device, Var};

    #[test]
    fn matches_candle_nn_s_linear_and_its_gradients() {
        let dev = Device::Cpu;
        // A 3-D input (tokens of a batch), a 2-D one, with and without bias.
        for (dims, bias) in [(vec![2usize, 5, 7], true), (vec![2, 5, 7], false), (vec![9, 7], true)] {
            let x = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, dims.as_slice(), &dev).unwrap()).unwrap();
            let w = Var::from_tensor(&crate::seeded::randn(0f32, 0.5, (6, 7), &dev).unwrap()).unwrap();
            let b = Var::from_tensor(&crate::seeded::randn(0f32, 0.5, 6, &dev).unwrap()).unwrap();
            let theirs = candle_nn::Linear::new(w.as_tensor().clone(), bias.then(|| b.as_tensor().clone()));
            let ours = Linear { weights: Weights::Plain(w.as_tensor().clone()), bias: bias.then(|| b.as_tensor().clone()) };
            let (y1, y2) = (ours.forward(x.as_tensor()).unwrap(), theirs.forward(x.as_tensor()).unwrap());
            assert_eq!(y1.dims(), y2.dims());
            assert!(max_diff(&y1, &y2) < 1e-5, "forward {dims:?} bias={bias}");
            let r = crate::seeded::randn(0f32, 1.0, y1.dims(), &dev).unwrap();
            let g1 = (y1 * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (y2 * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let vars: Vec<&Var> = if bias { vec![&x, &w, &b] } else { vec![&x, &w] };
            for v in vars {
                let d = max_diff(g1.get(v.as_tensor()).unwrap(), g2.get(v.as_tensor()).unwrap());
                assert!(d < 1e-4, "gradient {dims:?} bias={bias}: {d}");
            }
            if !bias {
                assert!(g1.get(b.as_tensor()).is_none());
            }
        }
    }

    #[test]
    fn bias_rows_and_gradients_over_several_tasks_cover_every_row() {
        // Small integers sum exactly in f32, whatever the grouping: 60,000 rows of 5 split
        // into 5 tasks must give exactly each column's total.
        let (rows, width) = (60_000usize, 5usize);
        assert!(rows > 3 * rows_per_task(width));
        let dy: Vec<f32> = (0..rows * width).map(|i| ((i * 7 + i / 13) % 11) as f32 - 5.0).collect();
        let mut db = vec![1f32; width];
        column_sums(&dy, width, &mut db);
        for (j, &d) in db.iter().enumerate() {
            let exact: f64 = 1.0 + (0..rows).map(|r| f64::from(dy[r * width + j])).sum::<f64>();
            assert_eq!(f64::from(d), exact, "column {j}");
        }
        // And the forward's bias rows, written by the same tasks: with zero weights, every
        // row is the bias.
        let p = Dims { inputs: 3, outputs: width };
        let bias: Vec<f32> = (0..width).map(|j| j as f32 - 1.5).collect();
        let y = p.forward(&vec![1f32; rows * 3], &vec![0f32; width * 3], Some(&bias), rows);
        assert!(y.chunks_exact(width).all(|row| row == bias.as_slice()));
    }

    #[test]
    fn an_untracked_input_gets_no_gradient_and_the_same_weight_gradient() {
        let dev = Device::Cpu;
        let x = crate::seeded::randn(0f32, 1.0, (3, 4, 5), &dev).unwrap();
        let w = Var::from_tensor(&crate::seeded::randn(0f32, 0.5, (2, 5), &dev).unwrap()).unwrap();
        let b = Var::from_tensor(&crate::seeded::randn(0f32, 0.5, 2, &dev).unwrap()).unwrap();
        let ours = Linear { weights: Weights::Plain(w.as_tensor().clone()), bias: Some(b.as_tensor().clone()) };
        let g1 = ours.forward(&x).unwrap().sqr().unwrap().sum_all().unwrap().backward().unwrap();
        let xv = Var::from_tensor(&x).unwrap();
        let g2 = ours.forward(xv.as_tensor()).unwrap().sqr().unwrap().sum_all().unwrap().backward().unwrap();
        assert!(g1.get(&x).is_none());
        assert_eq!(max_diff(g1.get(w.as_tensor()).unwrap(), g2.get(w.as_tensor()).unwrap()), 0.0);
        assert_eq!(max_diff(g1.get(b.as_tensor()).unwrap(), g2.get(b.as_tensor()).unwrap()), 0.0);
    }

    #[test]
    fn weights_of_the_wrong_width_are_an_error() {
        let dev = Device::Cpu;
        let ours = Linear::new(candle_nn::Linear::new(Tensor::zeros((2, 5), DType::F32, &dev).unwrap(), None)).unwrap();
        assert!(matches!(ours.weights, Weights::Packed { .. }));
        assert!(ours.forward(&Tensor::zeros((3, 4), DType::F32, &dev).unwrap()).is_err());
        let ours = Linear { weights: Weights::Plain(Tensor::zeros((2, 5), DType::F32, &dev).unwrap()), bias: None };
        assert!(ours.forward(&Tensor::zeros((3, 4), DType::F32, &dev).unwrap()).is_err());
    }

    #[test]
    fn frozen_weights_run_packed_and_match_candle_nn_s_linear() {
        let dev = Device::Cpu;
        // Text-token and batch-of-tokens shapes, odd widths, with and without bias (the
        // product's own splits are tested in `panel.rs`); and a tracked input through the
        // same frozen weights, which differentiates.
        for (dims, o, bias) in [(vec![1usize, 77, 33], 130, true), (vec![2, 300, 20], 50, false), (vec![5, 7], 3, true)] {
            let i = *dims.last().unwrap();
            let w = crate::seeded::randn(0f32, 0.5, (o, i), &dev).unwrap();
            let b = crate::seeded::randn(0f32, 0.5, o, &dev).unwrap();
            let theirs = candle_nn::Linear::new(w.clone(), bias.then(|| b.clone()));
            let ours = Linear::new(theirs.clone()).unwrap();
            assert!(matches!(ours.weights, Weights::Packed { .. }), "plain f32 weights are packed");
            assert_eq!(max_diff(&ours.weight().unwrap(), &w), 0.0, "and unpack to themselves");
            let x = crate::seeded::randn(0f32, 1.0, dims.as_slice(), &dev).unwrap();
            let (y1, y2) = (ours.forward(&x).unwrap(), theirs.forward(&x).unwrap());
            assert_eq!(y1.dims(), y2.dims());
            assert!(max_diff(&y1, &y2) < 1e-5, "forward {dims:?} → {o} bias={bias}: {}", max_diff(&y1, &y2));
            let xv = Var::from_tensor(&x).unwrap();
            let r = crate::seeded::randn(0f32, 1.0, y1.dims(), &dev).unwrap();
            let g1 = (ours.forward(xv.as_tensor()).unwrap() * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (theirs.forward(xv.as_tensor()).unwrap() * &r).unwrap().sum_all().unwrap().backward().unwrap();
            assert!(max_diff(g1.get(xv.as_tensor()).unwrap(), g2.get(xv.as_tensor()).unwrap()) < 1e-4, "∂x {dims:?}");
        }
        let vm = candle_nn::VarMap::new();
        let trained = linear(4, 3, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
        assert!(matches!(trained.weights, Weights::Plain(_)), "variables stay as they are");
    }

    #[test]
    fn empty_inputs_give_empty_outputs() {
        let dev = Device::Cpu;
        let w = crate::seeded::randn(0f32, 0.5, (3, 4), &dev).unwrap();
        let b = crate::seeded::randn(0f32, 0.5, 3, &dev).unwrap();
        let ours = Linear::new(candle_nn::Linear::new(w, Some(b))).unwrap();
        let y = ours.forward(&Tensor::zeros((2, 0, 4), DType::F32, &dev).unwrap()).unwrap();
        assert_eq!(y.dims(), [2, 0, 3]);
    }
}
