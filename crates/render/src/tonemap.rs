//! From scene radiance to display values: exposure, then a view transform, then (when the
//! image is written) the sRGB curve.

use crate::image::Image;

/// A view transform.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ToneMap {
    /// Clamp to [0, 1] (Blender's "Standard").
    Standard,
    /// A filmic curve that rolls highlights off instead of clipping them (the ACES fit of
    /// Narkowicz 2015).
    #[default]
    Filmic,
}

impl ToneMap {
    /// Parses "standard" or "filmic".
    pub fn parse(s: &str) -> Option<ToneMap> {
        match s.to_ascii_lowercase().as_str() {
            "standard" => Some(ToneMap::Standard),
            "filmic" | "aces" => Some(ToneMap::Filmic),
            _ => None,
        }
    }

    /// Maps one linear value.
    #[inline]
    pub fn apply(self, x: f32) -> f32 {
        let x = x.max(0.0);
        match self {
            ToneMap::Standard => x.min(1.0),
            ToneMap::Filmic => ((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14)).clamp(0.0, 1.0),
        }
    }
}

/// Applies `2^exposure` and the tone map to RGB; alpha is kept.
pub fn tonemap(img: &Image, exposure: f32, map: ToneMap) -> Image {
    let gain = exposure.exp2();
    Image {
        width: img.width,
        height: img.height,
        pixels: img.pixels.iter().map(|p| [map.apply(p[0] * gain), map.apply(p[1] * gain), map.apply(p[2] * gain), p[3]]).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filmic_is_monotone_and_bounded() {
        let mut prev = -1.0;
        for i in 0..1000 {
            let y = ToneMap::Filmic.apply(i as f32 * 0.05);
            assert!(y >= prev && (0.0..=1.0).contains(&y));
            prev = y;
        }
        assert_eq!(ToneMap::Filmic.apply(0.0), 0.0);
        assert_eq!(ToneMap::Standard.apply(2.0), 1.0);
    }
}
