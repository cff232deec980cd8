//! A linear layer over the last dimension as one operation, forward and backward.
//!
//! candle-nn's `Linear` broadcasts W over the leading dimensions of a 3-D input and adds the
//! bias by broadcasting. Under autograd that is five graph nodes per layer, and its backward
//! sums a per-image copy of ∂W over the batch and ∂b over every token with candle's strided
//! reductions, each node's gradient also being zeroed and added into candle's gradient store.
//! Here the input's leading dimensions are rows of one matrix product: y = x Wᵀ + b forward,
//! and ∂x = ∂y W, ∂W = ∂yᵀ x, ∂b = Σ_rows ∂y from one backward kernel.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, DType, Layout, Module, Result, Shape, Tensor};
use candle_nn::VarBuilder;

use crate::nn::matmul::{Mat, MatMut, matmul_into};
use crate::nn::{contiguous_f32, unpack_gradients};

/// The shape of one product: x is [rows, inputs], W [outputs, inputs].
#[derive(Debug, Clone, Copy)]
struct Product {
    inputs: usize,
    outputs: usize,
}

impl Product {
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
        let mut y = vec![0f32; rows * o];
        if let Some(b) = bias {
            for row in y.chunks_mut(o) {
                row.copy_from_slice(b);
            }
        }
        let wt = Mat { data: w, rows: i, cols: o, row_stride: 1, col_stride: i };
        matmul_into(MatMut { data: &mut y, rows, cols: o, row_stride: o, col_stride: 1 }, Mat::row_major(x, rows, i), wt, bias.is_some(), rayon::current_num_threads());
        y
    }

    /// [∂x | ∂W | ∂b] (∂x only with `input_gradient`, ∂b only with `bias`) from ∂y, x and W.
    fn backward(&self, dy: &[f32], x: &[f32], w: &[f32], rows: usize, input_gradient: bool, bias: bool) -> Vec<f32> {
        let (i, o) = (self.inputs, self.outputs);
        let threads = rayon::current_num_threads();
        let dx_len = if input_gradient { rows * i } else { 0 };
        let mut out = vec![0f32; dx_len + o * i + if bias { o } else { 0 }];
        let (dx, rest) = out.split_at_mut(dx_len);
        let (dw, db) = rest.split_at_mut(o * i);
        if input_gradient {
            matmul_into(MatMut { data: dx, rows, cols: i, row_stride: i, col_stride: 1 }, Mat::row_major(dy, rows, o), Mat::row_major(w, o, i), false, threads);
        }
        let dyt = Mat { data: dy, rows: o, cols: rows, row_stride: 1, col_stride: o };
        matmul_into(MatMut { data: dw, rows: o, cols: i, row_stride: i, col_stride: 1 }, dyt, Mat::row_major(x, rows, i), false, threads);
        for row in dy.chunks(o).filter(|_| bias) {
            for (d, &g) in db.iter_mut().zip(row) {
                *d += g;
            }
        }
        out
    }
}

/// (x, W, b) → x Wᵀ + b.
struct BiasedProduct(Product);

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
struct PlainProduct(Product);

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
    p: Product,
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

/// A linear layer (`weight` [out, in], optional `bias` [out]) over the last dimension of its
/// input, with candle-nn's keys and initialization.
#[derive(Debug, Clone)]
pub struct Linear {
    inner: candle_nn::Linear,
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let w = self.inner.weight();
        if !(x.device().is_cpu() && x.dtype() == DType::F32 && w.dtype() == DType::F32) {
            // Accelerators and half precision: candle-nn's broadcast product.
            return self.inner.forward(x);
        }
        let (outputs, inputs) = w.dims2()?;
        let p = Product { inputs, outputs };
        match self.inner.bias() {
            Some(b) => x.contiguous()?.apply_op3(w, b, BiasedProduct(p)),
            None => x.contiguous()?.apply_op2(w, PlainProduct(p)),
        }
    }
}

/// A linear layer with bias from `vb`.
pub fn linear(inputs: usize, outputs: usize, vb: VarBuilder) -> Result<Linear> {
    Ok(Linear { inner: candle_nn::linear(inputs, outputs, vb)? })
}

/// A linear layer without bias from `vb`.
pub fn linear_no_bias(inputs: usize, outputs: usize, vb: VarBuilder) -> Result<Linear> {
    Ok(Linear { inner: candle_nn::linear_no_bias(inputs, outputs, vb)? })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::max_diff;
    use candle_core::{Device, Var};

    #[test]
    fn matches_candle_nn_s_linear_and_its_gradients() {
        let dev = Device::Cpu;
        // A 3-D input (tokens of a batch), a 2-D one, with and without bias.
        for (dims, bias) in [(vec![2usize, 5, 7], true), (vec![2, 5, 7], false), (vec![9, 7], true)] {
            let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, dims.as_slice(), &dev).unwrap()).unwrap();
            let w = Var::from_tensor(&Tensor::randn(0f32, 0.5, (6, 7), &dev).unwrap()).unwrap();
            let b = Var::from_tensor(&Tensor::randn(0f32, 0.5, 6, &dev).unwrap()).unwrap();
            let theirs = candle_nn::Linear::new(w.as_tensor().clone(), bias.then(|| b.as_tensor().clone()));
            let ours = Linear { inner: theirs.clone() };
            let (y1, y2) = (ours.forward(x.as_tensor()).unwrap(), theirs.forward(x.as_tensor()).unwrap());
            assert_eq!(y1.dims(), y2.dims());
            assert!(max_diff(&y1, &y2) < 1e-5, "forward {dims:?} bias={bias}");
            let r = Tensor::randn(0f32, 1.0, y1.dims(), &dev).unwrap();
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
    fn an_untracked_input_gets_no_gradient_and_the_same_weight_gradient() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1.0, (3, 4, 5), &dev).unwrap();
        let w = Var::from_tensor(&Tensor::randn(0f32, 0.5, (2, 5), &dev).unwrap()).unwrap();
        let b = Var::from_tensor(&Tensor::randn(0f32, 0.5, 2, &dev).unwrap()).unwrap();
        let ours = Linear { inner: candle_nn::Linear::new(w.as_tensor().clone(), Some(b.as_tensor().clone())) };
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
        let ours = Linear { inner: candle_nn::Linear::new(Tensor::zeros((2, 5), DType::F32, &dev).unwrap(), None) };
        assert!(ours.forward(&Tensor::zeros((3, 4), DType::F32, &dev).unwrap()).is_err());
    }
}
