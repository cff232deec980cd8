//! Deterministic 3D value noise and fractal sums, the raw material of procedural textures.
//! Hash-based (no tables, no global state): the same seed and point give the same value on
//! every machine.

use crate::math::hash;

#[inline]
fn lattice(seed: u32, x: i32, y: i32, z: i32) -> f32 {
    let h = hash(seed ^ hash((x as u32).wrapping_mul(73_856_093) ^ hash((y as u32).wrapping_mul(19_349_663) ^ hash((z as u32).wrapping_mul(83_492_791)))));
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

#[inline]
fn smooth(t: f32) -> f32 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// Value noise in [0, 1] with quintic interpolation.
pub fn value(seed: u32, p: [f32; 3]) -> f32 {
    let f = p.map(f32::floor);
    let i = f.map(|v| v as i32);
    let t = [smooth(p[0] - f[0]), smooth(p[1] - f[1]), smooth(p[2] - f[2])];
    let mut acc = 0.0;
    for dz in 0..2 {
        for dy in 0..2 {
            for dx in 0..2 {
                let w = (if dx == 1 { t[0] } else { 1.0 - t[0] }) * (if dy == 1 { t[1] } else { 1.0 - t[1] }) * (if dz == 1 { t[2] } else { 1.0 - t[2] });
                acc += w * lattice(seed, i[0] + dx, i[1] + dy, i[2] + dz);
            }
        }
    }
    acc
}

/// Fractal sum of `octaves` octaves (gain ½, lacunarity 2), normalized to [0, 1].
pub fn fbm(seed: u32, p: [f32; 3], octaves: u32) -> f32 {
    let (mut sum, mut amp, mut norm, mut freq) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * value(seed.wrapping_add(o * 1013), p.map(|c| c * freq));
        norm += amp;
        amp *= 0.5;
        freq *= 2.0;
    }
    sum / norm
}

/// Distance to the nearest feature point of a jittered cubic grid (Worley noise), for
/// cellular textures such as leather and stone.
pub fn cellular(seed: u32, p: [f32; 3]) -> f32 {
    let f = p.map(f32::floor);
    let mut best = f32::MAX;
    for dz in -1..=1 {
        for dy in -1..=1 {
            for dx in -1..=1 {
                let c = [f[0] as i32 + dx, f[1] as i32 + dy, f[2] as i32 + dz];
                let j = [lattice(seed, c[0], c[1], c[2]), lattice(seed ^ 0x51ed, c[0], c[1], c[2]), lattice(seed ^ 0xa3c5, c[0], c[1], c[2])];
                let q = [c[0] as f32 + j[0], c[1] as f32 + j[1], c[2] as f32 + j[2]];
                let d = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2);
                best = best.min(d);
            }
        }
    }
    best.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_bounded_and_continuous() {
        for i in 0..200 {
            let p = [i as f32 * 0.137, i as f32 * 0.071, 1.3];
            let v = value(7, p);
            assert!((0.0..=1.0).contains(&v));
            assert_eq!(v, value(7, p));
            let near = value(7, [p[0] + 1e-4, p[1], p[2]]);
            assert!((v - near).abs() < 1e-2);
        }
        assert_ne!(value(1, [0.5, 0.5, 0.5]), value(2, [0.5, 0.5, 0.5]));
    }
}
