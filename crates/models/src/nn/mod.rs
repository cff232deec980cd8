//! Building blocks with diffusers' semantics and key names.

pub mod attention;
pub mod blocks;
pub mod conv;
pub mod fused_attention;
pub mod matmul;
pub mod norm;
pub mod resnet;
pub mod simd;
pub mod winograd;

use candle_core::{CpuStorage, Layout, Result};

/// The f32 elements behind a contiguous CPU tensor, for the kernels of this module (each
/// called on the storage candle hands a custom op).
pub(crate) fn contiguous_f32<'a>(op: &str, s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        (CpuStorage::F32(_), None) => candle_core::bail!("{op}: the kernel needs a contiguous input"),
        _ => candle_core::bail!("{op}: the kernel supports f32 only"),
    }
}
