//! Vector helpers (`matany_mesh::math`, shared with the mesh crate) and the hash the
//! renderer's per-pixel random streams draw from.

pub use matany_mesh::math::{Vec3, add, bary3, basis, cross, dot, length, lerp, mul, normalize, normalize_or, scale, sub};

/// A deterministic hash of integers to a u32 (PCG-style), for per-pixel random streams that do
/// not depend on thread scheduling.
#[inline]
pub fn hash(mut x: u32) -> u32 {
    x = x.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let w = ((x >> ((x >> 28) + 4)) ^ x).wrapping_mul(277_803_737);
    (w >> 22) ^ w
}

/// A uniform float in [0, 1) from a hash.
#[inline]
pub fn unit(h: u32) -> f32 {
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}
