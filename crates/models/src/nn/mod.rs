//! Building blocks with diffusers' semantics and key names.

pub mod attention;
pub mod blocks;
pub mod conv;
pub mod fused_attention;
pub mod matmul;
pub mod norm;
pub mod resnet;
mod shifted;
pub mod simd;
pub mod winograd;

use candle_core::{CpuStorage, Layout, Result, Tensor};

/// The f32 elements behind a contiguous CPU tensor, for the kernels of this module (each
/// called on the storage candle hands a custom op).
pub(crate) fn contiguous_f32<'a>(op: &str, s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        (CpuStorage::F32(_), None) => candle_core::bail!("{op}: the kernel needs a contiguous input"),
        _ => candle_core::bail!("{op}: the kernel supports f32 only"),
    }
}

/// The gradients of a three-input op whose backward kernel returns them as one flat tensor
/// (a custom op has one output): split in order and shaped like `inputs`.
pub(crate) fn unpack_gradients(packed: &Tensor, inputs: [&Tensor; 3]) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
    let mut start = 0;
    let mut part = |t: &Tensor| -> Result<Option<Tensor>> {
        let n = t.elem_count();
        let g = packed.narrow(0, start, n)?.reshape(t.shape())?;
        start += n;
        Ok(Some(g))
    };
    Ok((part(inputs[0])?, part(inputs[1])?, part(inputs[2])?))
}

/// Largest absolute difference of two tensors (for the kernels' tests).
#[cfg(test)]
#[allow(clippy::unwrap_used)]
pub(crate) fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}
