//! sRGB transfer functions (IEC 61966-2-1) and CIELAB, the one place colour-space conversion
//! lives.

/// Decodes one sRGB-encoded value in [0, 1] to linear light.
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) }
}

/// Encodes one linear value in [0, 1] as sRGB.
pub fn linear_to_srgb(c: f32) -> f32 {
    if c <= 0.003_130_8 { c * 12.92 } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 }
}

/// The linear value of each 8-bit sRGB code: the curve per code, computed once, for decoding
/// 8-bit textures without a `powf` per channel per texel.
pub fn srgb8_to_linear_table() -> &'static [f32; 256] {
    static TABLE: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| std::array::from_fn(|v| srgb_to_linear(v as f32 / 255.0)))
}

/// A texture in linear float RGBA (the colour channels decoded from sRGB for colour roles).
///
/// 8-bit textures, nearly all of them, decode through a 256-entry table: the same values as
/// the sRGB curve per channel, without its `powf` on every channel of every source texel
/// (FlightHelmet's six 2048² textures are 75 M of them).
pub fn decode_linear(img: &image::DynamicImage, srgb: bool) -> image::Rgba32FImage {
    let color = img.color();
    if srgb && color.bytes_per_pixel() == color.channel_count() {
        let table = srgb8_to_linear_table();
        let rgba8 = img.to_rgba8();
        let (w, h) = rgba8.dimensions();
        let mut out = vec![0.0f32; rgba8.as_raw().len()];
        use rayon::prelude::*;
        out.par_chunks_mut(4).zip(rgba8.as_raw().par_chunks(4)).for_each(|(o, p)| {
            for k in 0..3 {
                o[k] = table[p[k] as usize];
            }
            o[3] = p[3] as f32 / 255.0;
        });
        if let Some(f) = image::ImageBuffer::from_raw(w, h, out) {
            return f;
        }
    }
    let mut f = img.to_rgba32f();
    if srgb {
        use rayon::prelude::*;
        f.par_chunks_mut(4).for_each(|p| {
            for c in &mut p[..3] {
                *c = srgb_to_linear(*c);
            }
        });
    }
    f
}

/// D65 white in XYZ, the reference white of sRGB and of CIELAB here.
const WHITE: [f32; 3] = [0.950_47, 1.0, 1.088_83];
/// CIELAB's ε = (6/29)³ and κ = (29/3)³: where the cube root meets its linear toe.
const LAB_EPSILON: f32 = 216.0 / 24_389.0;
const LAB_KAPPA: f32 = 24_389.0 / 27.0;

/// Relative luminance of a linear sRGB (Rec. 709) colour.
pub fn luminance(c: [f32; 3]) -> f32 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

/// CIELAB (D65) of a linear sRGB colour.
pub fn linear_to_lab(lin: [f32; 3]) -> [f32; 3] {
    let x = (0.412_456_4 * lin[0] + 0.357_576_1 * lin[1] + 0.180_437_5 * lin[2]) / WHITE[0];
    let y = 0.212_672_9 * lin[0] + 0.715_152_2 * lin[1] + 0.072_175 * lin[2];
    let z = (0.019_333_9 * lin[0] + 0.119_192 * lin[1] + 0.950_304_1 * lin[2]) / WHITE[2];
    let f = |t: f32| if t > LAB_EPSILON { t.cbrt() } else { (LAB_KAPPA * t + 16.0) / 116.0 };
    let (fx, fy, fz) = (f(x), f(y), f(z));
    [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
}

/// Linear sRGB of a CIELAB (D65) colour, the inverse of [`linear_to_lab`] (not clamped:
/// colours outside the sRGB gamut come out below 0 or above 1).
pub fn lab_to_linear(lab: [f32; 3]) -> [f32; 3] {
    let fy = (lab[0] + 16.0) / 116.0;
    let (fx, fz) = (fy + lab[1] / 500.0, fy - lab[2] / 200.0);
    let f_inv = |f: f32| if f.powi(3) > LAB_EPSILON { f.powi(3) } else { (116.0 * f - 16.0) / LAB_KAPPA };
    let (x, y, z) = (f_inv(fx) * WHITE[0], f_inv(fy), f_inv(fz) * WHITE[2]);
    [3.240_454_2 * x - 1.537_138_5 * y - 0.498_531_4 * z, -0.969_266 * x + 1.876_010_8 * y + 0.041_556 * z, 0.055_643_4 * x - 0.204_025_9 * y + 1.057_225_2 * z]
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

    #[test]
    fn the_8_bit_srgb_table_gives_the_curve_s_values() {
        let raw: Vec<u8> = (0..=255u8).flat_map(|v| [v, 255 - v, v / 3, v]).collect();
        let img = image::DynamicImage::ImageRgba8(image::ImageBuffer::from_raw(16, 16, raw).expect("16×16"));
        let mut plain = img.to_rgba32f();
        plain.pixels_mut().for_each(|p| p.0[..3].iter_mut().for_each(|c| *c = srgb_to_linear(*c)));
        assert_eq!(decode_linear(&img, true), plain);
        let rgb = image::DynamicImage::ImageRgb8(img.to_rgb8());
        let mut plain = rgb.to_rgba32f();
        plain.pixels_mut().for_each(|p| p.0[..3].iter_mut().for_each(|c| *c = srgb_to_linear(*c)));
        assert_eq!(decode_linear(&rgb, true), plain);
        assert_eq!(decode_linear(&img, false), img.to_rgba32f());
    }

    #[test]
    fn lab_hits_known_values_and_inverts() {
        let lab = |srgb: [f32; 3]| linear_to_lab(srgb.map(srgb_to_linear));
        let white = lab([1.0, 1.0, 1.0]);
        assert!((white[0] - 100.0).abs() < 0.01 && white[1].abs() < 0.01 && white[2].abs() < 0.01, "{white:?}");
        // sRGB red is L* 53.24, a* 80.09, b* 67.20 (D65); blue L* 32.30, a* 79.19, b* −107.86.
        let red = lab([1.0, 0.0, 0.0]);
        assert!((red[0] - 53.24).abs() < 0.05 && (red[1] - 80.09).abs() < 0.1 && (red[2] - 67.20).abs() < 0.1, "{red:?}");
        let blue = lab([0.0, 0.0, 1.0]);
        assert!((blue[0] - 32.30).abs() < 0.05 && (blue[1] - 79.19).abs() < 0.1 && (blue[2] + 107.86).abs() < 0.1, "{blue:?}");
        // Round trips over the cube, dark toe included.
        for r in 0..=8 {
            for g in 0..=8 {
                for b in 0..=8 {
                    let c = [r, g, b].map(|v| (v as f32 / 8.0).powi(3));
                    let back = lab_to_linear(linear_to_lab(c));
                    assert!((0..3).all(|k| (back[k] - c[k]).abs() < 2e-5), "{c:?} → {back:?}");
                }
            }
        }
    }
}
