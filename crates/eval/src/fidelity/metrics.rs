//! What the comparison measures per view: the maps as a viewer shows them, unlit, and the
//! high-frequency chroma that reads as colour noise.

use matany_mesh::Mesh;
use matany_mesh::color::linear_to_srgb;
use matany_render::env::Environment;
use matany_render::math::Vec3;
use matany_render::passes::surfaces;
use matany_render::shade::shade;
use matany_render::{Background, Camera, GBuffer, Lighting, Materials};

/// A mesh's materials seen from one camera, unlit, per pixel (`None` where the mesh does
/// not cover the pixel).
pub struct MapView {
    /// Per pixel: (sRGB albedo, roughness, metallic, shading normal in object space).
    pub pixels: Vec<Option<Sample>>,
    /// Per pixel: the triangle seen (meaningful where `pixels` has a sample).
    pub triangle: Vec<u32>,
    /// Side in pixels.
    pub size: u32,
}

/// One covered pixel.
#[derive(Clone, Copy, Debug)]
pub struct Sample {
    /// Display-encoded (sRGB) albedo.
    pub albedo: Vec3,
    /// Roughness.
    pub roughness: f32,
    /// Metallic.
    pub metallic: f32,
    /// The shading normal after normal mapping.
    pub normal: Vec3,
    /// The interpolated vertex normal (what a flat normal map gives).
    pub geometric_normal: Vec3,
}

impl MapView {
    /// Renders `mesh` from `camera` at `size`² (one sample per pixel; coverage is exact).
    pub fn render(mesh: &Mesh, materials: &Materials<'_>, camera: &Camera, size: u32) -> MapView {
        let g = GBuffer::render(mesh, camera, size, size);
        let surf = surfaces(materials, &g);
        let pixels = surf
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let s = s.as_ref().filter(|_| g.mask[i] >= 1.0)?;
                Some(Sample {
                    albedo: s.base_color.map(|c| linear_to_srgb(c.clamp(0.0, 1.0))),
                    roughness: s.roughness,
                    metallic: s.metallic,
                    normal: s.normal,
                    geometric_normal: g.normal[i],
                })
            })
            .collect();
        MapView { pixels, triangle: g.triangle, size }
    }
}

/// `mesh` as a viewer shows it under `environment` alone (image-based light, no other light,
/// exposure 0, the standard view transform: clamped, then sRGB-encoded), per pixel; `None`
/// where the mesh does not wholly cover the pixel.
pub fn relit_view(mesh: &Mesh, materials: &Materials<'_>, camera: &Camera, size: u32, environment: &Environment) -> Vec<Option<Vec3>> {
    let g = GBuffer::render(mesh, camera, size, size);
    let lighting = Lighting { lights: Vec::new(), environment: Some(environment.clone()), shadows: false, light_samples: 1 };
    let radiance = shade(mesh, materials, &g, &lighting, None, Background::Transparent, 0);
    radiance.pixels.iter().enumerate().map(|(i, p)| (g.mask[i] >= 1.0).then(|| [0, 1, 2].map(|k| linear_to_srgb(p[k].clamp(0.0, 1.0))))).collect()
}

/// Squared errors of one pixel per map (albedo, roughness, metallic, bump), each summed
/// over the channels it is measured on, with the channel counts (3, 1, 1, 3).
///
/// Bump is compared as the normal it produces: a tangent-space texel t maps to the shading
/// normal T·t through an orthonormal frame, so Σ over channels of ((t₁ − t₂)/2)², the
/// squared error of the (n + 1)/2-encoded texels, equals |n₁ − n₂|²/4 in object space. That
/// keeps the measure exact when the painted mesh was re-unwrapped and its tangent frames
/// differ from the asset's.
pub fn squared_errors(pred: &Sample, truth: &Sample) -> [f64; 4] {
    let d2 = |a: f32, b: f32| ((a - b) as f64).powi(2);
    let albedo = (0..3).map(|k| d2(pred.albedo[k], truth.albedo[k])).sum();
    [albedo, d2(pred.roughness, truth.roughness), d2(pred.metallic, truth.metallic), normal_error(pred.normal, truth.normal)]
}

/// |n₁ − n₂|² / 4 summed over the channels: the bump part of [`squared_errors`].
pub fn normal_error(a: Vec3, b: Vec3) -> f64 {
    (0..3).map(|k| ((a[k] - b[k]) as f64).powi(2) / 4.0).sum()
}

/// Channels each map is measured on.
pub const CHANNELS: [u64; 4] = [3, 1, 1, 3];

/// CIELAB (D65) of an sRGB colour.
pub fn lab(srgb: Vec3) -> Vec3 {
    matany_mesh::color::linear_to_lab(srgb.map(matany_mesh::color::srgb_to_linear))
}

/// Running sums for the high-frequency chroma of albedo images: per pixel whose 9×9
/// neighbourhood is wholly covered, a* and b* minus their 9×9 means; the result is the
/// root mean square of those residuals over both channels.
#[derive(Clone, Copy, Debug, Default)]
pub struct ChromaNoise {
    sum: f64,
    count: u64,
}

impl ChromaNoise {
    /// Adds one view's albedo.
    pub fn add(&mut self, view: &MapView) {
        let s = view.size as usize;
        let ab: Vec<Option<[f32; 2]>> = view
            .pixels
            .iter()
            .map(|p| {
                p.map(|p| {
                    let l = lab(p.albedo);
                    [l[1], l[2]]
                })
            })
            .collect();
        const R: usize = 4;
        for y in R..s.saturating_sub(R) {
            for x in R..s.saturating_sub(R) {
                let Some(c) = ab[y * s + x] else { continue };
                let mut mean = [0.0f32; 2];
                let mut full = true;
                'window: for yy in y - R..=y + R {
                    for xx in x - R..=x + R {
                        match ab[yy * s + xx] {
                            Some(v) => {
                                mean[0] += v[0];
                                mean[1] += v[1];
                            }
                            None => {
                                full = false;
                                break 'window;
                            }
                        }
                    }
                }
                if !full {
                    continue;
                }
                let k = ((2 * R + 1) * (2 * R + 1)) as f32;
                for ch in 0..2 {
                    self.sum += ((c[ch] - mean[ch] / k) as f64).powi(2);
                }
                self.count += 2;
            }
        }
    }

    /// The RMS residual (0 when nothing was measured).
    pub fn value(&self) -> f64 {
        if self.count == 0 { 0.0 } else { (self.sum / self.count as f64).sqrt() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view_of(size: u32, albedo: impl Fn(usize, usize) -> Vec3) -> MapView {
        let s = size as usize;
        let pixels = (0..s * s)
            .map(|i| Some(Sample { albedo: albedo(i % s, i / s), roughness: 0.5, metallic: 0.0, normal: [0.0, 0.0, 1.0], geometric_normal: [0.0, 0.0, 1.0] }))
            .collect();
        MapView { pixels, triangle: vec![0; s * s], size }
    }

    #[test]
    fn chroma_noise_ignores_smooth_colour_and_grey_texture_but_sees_speckle() {
        let mut smooth = ChromaNoise::default();
        smooth.add(&view_of(32, |x, _| [0.3 + 0.01 * x as f32, 0.2, 0.1]));
        let mut grey = ChromaNoise::default();
        grey.add(&view_of(32, |x, y| [((x * 7 + y * 13) % 5) as f32 / 5.0; 3]));
        let mut speckle = ChromaNoise::default();
        speckle.add(&view_of(32, |x, y| if (x + y) % 2 == 0 { [0.6, 0.3, 0.3] } else { [0.3, 0.6, 0.3] }));
        assert!(smooth.value() < 0.5, "smooth {}", smooth.value());
        assert!(grey.value() < 0.05, "grey {}", grey.value());
        assert!(speckle.value() > 10.0, "speckle {}", speckle.value());
    }

    #[test]
    fn the_bump_error_of_a_tilted_normal_is_the_encoded_texel_error() {
        let flat = Sample { albedo: [0.5; 3], roughness: 0.5, metallic: 0.0, normal: [0.0, 0.0, 1.0], geometric_normal: [0.0, 0.0, 1.0] };
        // A texel (0.5 + 0.3, 0.5, z) ↔ normal (0.6, 0, 0.8): encoded error² = 0.3² + ((1 − 0.8)/2)².
        let tilted = Sample { normal: [0.6, 0.0, 0.8], ..flat };
        let e = squared_errors(&tilted, &flat);
        assert!((e[3] - (0.09 + 0.01)).abs() < 1e-6, "{e:?}");
        assert_eq!(&e[..3], &[0.0, 0.0, 0.0]);
    }
}
