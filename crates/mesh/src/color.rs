//! sRGB transfer functions (IEC 61966-2-1), the one place colour-space conversion lives.

/// Decodes one sRGB-encoded value in [0, 1] to linear light.
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) }
}

/// Encodes one linear value in [0, 1] as sRGB.
pub fn linear_to_srgb(c: f32) -> f32 {
    if c <= 0.003_130_8 { c * 12.92 } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 }
}

/// Linear values → 8-bit sRGB codes, `round(255 · linear_to_srgb(clamp(c, 0, 1)))`, without a
/// `powf` per value: the code is found from a 4096-bucket table and the exact thresholds where
/// it steps up. The thresholds are searched over the f32 bit patterns with the curve itself,
/// so the codes are the curve's, bit for bit (the curve is monotone). At 4096² an atlas is
/// 50 M colour values, half a second of `powf` on two cores.
pub struct Srgb8Encoder {
    /// `step[k]`: the smallest value whose code is above k.
    step: [f32; 255],
    /// Code of each bucket's lowest value, c = b / 4096.
    start: Vec<u8>,
}

const BUCKETS: usize = 4096;

fn srgb8_by_curve(c: f32) -> u8 {
    (linear_to_srgb(c.clamp(0.0, 1.0)) * 255.0).round() as u8
}

impl Default for Srgb8Encoder {
    fn default() -> Self {
        let step = std::array::from_fn(|k| {
            // Smallest non-negative f32 (ordered as its bits) with code > k.
            let (mut lo, mut hi) = (0u32, 1.0f32.to_bits());
            while lo < hi {
                let mid = lo + (hi - lo) / 2;
                if srgb8_by_curve(f32::from_bits(mid)) as usize > k { hi = mid } else { lo = mid + 1 }
            }
            f32::from_bits(lo)
        });
        let start = (0..=BUCKETS).map(|b| srgb8_by_curve(b as f32 / BUCKETS as f32)).collect();
        Srgb8Encoder { step, start }
    }
}

impl Srgb8Encoder {
    /// The 8-bit sRGB code of linear `c` (NaN and below 0 give 0, above 1 gives 255).
    #[inline]
    pub fn encode(&self, c: f32) -> u8 {
        if !(c > 0.0) {
            return 0;
        }
        if c >= 1.0 {
            return 255;
        }
        let mut code = self.start[(c * BUCKETS as f32) as usize];
        while code < 255 && c >= self.step[code as usize] {
            code += 1;
        }
        code
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_8_bit_encoder_gives_the_curve_s_codes() {
        let e = Srgb8Encoder::default();
        let mut values: Vec<f32> = (0..=1 << 20).map(|i| i as f32 / (1 << 20) as f32).collect();
        // Every threshold and its neighbouring floats, where a wrong code would show first.
        for &t in &e.step {
            let b = t.to_bits();
            values.extend((b.saturating_sub(3)..=b + 3).map(f32::from_bits));
        }
        values.extend([-1.0, -0.0, 1e-30, 0.003_130_8, 0.999_999_9, 1.0, 1.5, f32::INFINITY, f32::NAN]);
        for c in values {
            assert_eq!(e.encode(c), srgb8_by_curve(c), "{c:e}");
        }
        // And the codes are the ones the curve gives at known points.
        for code in [1u8, 10, 128, 200, 254] {
            assert_eq!(e.encode(srgb_to_linear(f32::from(code) / 255.0)), code);
        }
    }

    #[test]
    fn transfer_functions_invert_each_other_and_hit_known_points() {
        for i in 0..=255 {
            let c = i as f32 / 255.0;
            assert!((linear_to_srgb(srgb_to_linear(c)) - c).abs() < 1e-5);
        }
        // Mid-grey 0.5 sRGB is about 21.4 % linear.
        assert!((srgb_to_linear(0.5) - 0.214_041).abs() < 1e-5);
    }
}
