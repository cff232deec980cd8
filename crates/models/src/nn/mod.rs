//! Building blocks with diffusers' semantics and key names.

pub mod attention;
pub mod blocks;
pub mod conv;
pub mod fused_attention;
pub mod matmul;
pub mod norm;
pub mod resnet;
pub mod simd;
