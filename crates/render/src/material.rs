//! Evaluating a mesh's metallic-roughness materials at a surface point: textures decoded once
//! to linear float, sampled bilinearly with repeat wrapping (or, for views meant to be
//! looked at, trilinearly from a mip chain as a viewer does), factors and vertex colours
//! applied as glTF defines them, normal maps decoded through MikkTSpace tangents.

use std::collections::HashMap;
use std::sync::{Arc, OnceLock};

use matany_mesh::{Mesh, TextureRef};

use crate::math::{Vec3, bary3, cross, normalize_or, scale};

/// A texture sampled as linear float RGBA.
#[derive(Debug)]
pub struct LinearTexture {
    width: u32,
    height: u32,
    texels: Texels,
    /// Halved copies down to 1×1 (2×2 box filter in linear light), made when first sampled
    /// at a level.
    mips: OnceLock<Vec<LinearTexture>>,
}

/// How the texels are held. 8-bit sources, nearly all textures, stay 8-bit and are decoded
/// through a table when read: a quarter of float's memory, so a 16K² texture holds 1 GiB
/// instead of 4 while a view samples it. Deeper sources (16-bit normal maps, EXR) keep
/// float precision.
#[derive(Debug)]
enum Texels {
    /// RGBA bytes, row-major, with the linear value of each code for the colour channels
    /// (the sRGB curve for colour roles, code / 255 otherwise); alpha is always code / 255.
    Bytes { rgba: Vec<u8>, srgb: bool },
    /// Linear RGBA floats, row-major.
    Float(Vec<[f32; 4]>),
}

/// Linear value of each 8-bit code without a transfer curve (code / 255).
fn plain_table() -> &'static [f32; 256] {
    static TABLE: OnceLock<[f32; 256]> = OnceLock::new();
    TABLE.get_or_init(|| std::array::from_fn(|v| v as f32 / 255.0))
}

impl Texels {
    #[inline]
    fn get(&self, i: usize) -> [f32; 4] {
        match self {
            Texels::Bytes { rgba, srgb } => {
                let plain = plain_table();
                let colour = if *srgb { matany_mesh::color::srgb8_to_linear_table() } else { plain };
                let p = &rgba[4 * i..4 * i + 4];
                [colour[p[0] as usize], colour[p[1] as usize], colour[p[2] as usize], plain[p[3] as usize]]
            }
            Texels::Float(t) => t[i],
        }
    }

    /// Texels of the same kind holding `linear` (8-bit ones re-encoded, as a GPU stores an
    /// sRGB texture's mips).
    fn like(&self, linear: Vec<[f32; 4]>) -> Texels {
        match self {
            Texels::Bytes { srgb, .. } => {
                let plain = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
                let encoder = srgb.then(matany_mesh::color::Srgb8Encoder::default);
                let colour = |v: f32| encoder.as_ref().map_or_else(|| plain(v), |e| e.encode(v));
                let rgba = linear.iter().flat_map(|c| [colour(c[0]), colour(c[1]), colour(c[2]), plain(c[3])]).collect();
                Texels::Bytes { rgba, srgb: *srgb }
            }
            Texels::Float(_) => Texels::Float(linear),
        }
    }
}

impl LinearTexture {
    fn from_image(img: &image::DynamicImage, srgb: bool) -> LinearTexture {
        let color = img.color();
        let texels = if color.bytes_per_pixel() == color.channel_count() {
            Texels::Bytes { rgba: img.to_rgba8().into_raw(), srgb }
        } else {
            Texels::Float(matany_mesh::color::decode_linear(img, srgb).as_raw().chunks_exact(4).map(|p| [p[0], p[1], p[2], p[3]]).collect())
        };
        LinearTexture { width: img.width(), height: img.height(), texels, mips: OnceLock::new() }
    }

    /// This texture at half the size (odd sizes round up; the last row or column repeats).
    fn half(&self) -> LinearTexture {
        let (w, h) = ((self.width as usize).div_ceil(2), (self.height as usize).div_ceil(2));
        let at = |x: usize, y: usize| self.texels.get(y.min(self.height as usize - 1) * self.width as usize + x.min(self.width as usize - 1));
        let linear = (0..w * h)
            .map(|i| {
                let (x, y) = (2 * (i % w), 2 * (i / w));
                let q = [at(x, y), at(x + 1, y), at(x, y + 1), at(x + 1, y + 1)];
                std::array::from_fn(|k| 0.25 * (q[0][k] + q[1][k] + q[2][k] + q[3][k]))
            })
            .collect();
        LinearTexture { width: w as u32, height: h as u32, texels: self.texels.like(linear), mips: OnceLock::new() }
    }

    /// Trilinear sample at mip level `lod` (0 = this texture; each level halves it), as a
    /// viewer's mipmapped sampler: detail finer than a pixel averages instead of aliasing.
    pub fn sample_lod(&self, uv: [f32; 2], lod: f32) -> [f32; 4] {
        if lod.is_nan() || lod <= 0.0 {
            return self.sample(uv);
        }
        let mips = self.mips.get_or_init(|| {
            let mut chain: Vec<LinearTexture> = Vec::new();
            while chain.last().map_or(self.width.max(self.height), |m| m.width.max(m.height)) > 1 {
                let next = chain.last().map_or_else(|| self.half(), LinearTexture::half);
                chain.push(next);
            }
            chain
        });
        let lod = lod.min(mips.len() as f32);
        let l0 = lod.floor() as usize;
        let f = lod - l0 as f32;
        let level = |l: usize| if l == 0 { self.sample(uv) } else { mips[l - 1].sample(uv) };
        let a = level(l0);
        if f <= 0.0 || l0 >= mips.len() {
            return a;
        }
        let b = level(l0 + 1);
        std::array::from_fn(|k| a[k] + (b[k] - a[k]) * f)
    }

    /// Bilinear sample with repeat wrapping; texel centres at (i + ½)/size.
    pub fn sample(&self, uv: [f32; 2]) -> [f32; 4] {
        let (w, h) = (self.width as i64, self.height as i64);
        let x = uv[0] * w as f32 - 0.5;
        let y = uv[1] * h as f32 - 0.5;
        if !(x.is_finite() && y.is_finite()) {
            return self.texels.get(0);
        }
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let at = |xi: i64, yi: i64| self.texels.get((yi.rem_euclid(h) * w + xi.rem_euclid(w)) as usize);
        let (xi, yi) = (x0 as i64, y0 as i64);
        let (a, b, c, d) = (at(xi, yi), at(xi + 1, yi), at(xi, yi + 1), at(xi + 1, yi + 1));
        std::array::from_fn(|k| (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy)
    }
}

/// The material at one surface point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Surface {
    /// Linear base colour (albedo).
    pub base_color: Vec3,
    /// Opacity.
    pub alpha: f32,
    /// Metalness in [0, 1].
    pub metallic: f32,
    /// Perceptual roughness in [0, 1].
    pub roughness: f32,
    /// Tangent-space normal from the normal map (unit; (0, 0, 1) without a map).
    pub normal_ts: Vec3,
    /// The shading normal in world space (normal map applied).
    pub normal: Vec3,
    /// Linear emitted radiance.
    pub emissive: Vec3,
    /// Ambient occlusion (1 = none).
    pub occlusion: f32,
}

/// A mesh's materials made ready for sampling.
pub struct Materials<'a> {
    mesh: &'a Mesh,
    /// Per texture index: (linear, sRGB-decoded) versions, made on demand.
    textures: HashMap<(usize, bool), Arc<LinearTexture>>,
    tangents: Vec<[f32; 4]>,
    /// Per triangle: UV0 length per unit of surface length (√(UV area / area)), when
    /// textures are filtered by the pixel's footprint ([`Materials::filtered`]).
    uv_scale: Option<Vec<f32>>,
}

impl<'a> Materials<'a> {
    /// Decodes every texture the materials use and prepares tangents (generated with MikkTSpace
    /// when the mesh has a normal map and none of its own).
    pub fn new(mesh: &'a Mesh) -> Materials<'a> {
        let mut textures = HashMap::new();
        for m in &mesh.materials {
            for (role, r) in m.texture_slots() {
                textures
                    .entry((r.texture, role.is_srgb()))
                    .or_insert_with(|| Arc::new(LinearTexture::from_image(&mesh.textures[r.texture].image, role.is_srgb())));
            }
        }
        let tangents = match mesh.materials.iter().find_map(|m| m.normal_texture) {
            Some(r) if mesh.tangents.is_empty() => {
                let mut m = mesh.clone();
                if m.generate_tangents(r.tex_coord as usize) { m.tangents } else { Vec::new() }
            }
            _ => mesh.tangents.clone(),
        };
        Materials { mesh, textures, tangents, uv_scale: None }
    }

    /// Samples textures through mip chains by each pixel's footprint
    /// ([`Materials::surface_seen`]), as a real-time viewer does: for views meant to be looked
    /// at (turntables). Measurements and bakes read the texels themselves.
    pub fn filtered(mut self) -> Materials<'a> {
        let mesh = self.mesh;
        let uv0 = mesh.uv0();
        self.uv_scale = Some(
            mesh.triangles
                .iter()
                .map(|tri| {
                    let p = tri.map(|v| mesh.positions[v as usize]);
                    let area = crate::math::length(cross(crate::math::sub(p[1], p[0]), crate::math::sub(p[2], p[0])));
                    let uv_area = uv0.map_or(0.0, |uv| {
                        let c = tri.map(|v| uv[v as usize]);
                        ((c[1][0] - c[0][0]) * (c[2][1] - c[0][1]) - (c[2][0] - c[0][0]) * (c[1][1] - c[0][1])).abs()
                    });
                    if area > 0.0 { (uv_area / area).sqrt() } else { 0.0 }
                })
                .collect(),
        );
        self
    }

    fn uv(&self, set: u32, tri: [u32; 3], b: [f32; 3]) -> [f32; 2] {
        match self.mesh.uv_sets.get(set as usize) {
            Some(uv) => {
                let c = tri.map(|v| uv[v as usize]);
                [0, 1].map(|k| c[0][k] * b[0] + c[1][k] * b[1] + c[2][k] * b[2])
            }
            None => [0.0; 2],
        }
    }

    /// Texture `r` at barycentrics `b` of `tri`; `footprint` is the UV length one pixel
    /// covers there (0: point-sampled, bilinear).
    fn tex(&self, r: Option<TextureRef>, srgb: bool, tri: [u32; 3], b: [f32; 3], footprint: f32) -> Option<[f32; 4]> {
        let r = r?;
        let t = self.textures.get(&(r.texture, srgb))?;
        let uv = self.uv(r.tex_coord, tri, b);
        Some(if footprint > 0.0 { t.sample_lod(uv, (footprint * t.width.max(t.height) as f32).log2()) } else { t.sample(uv) })
    }

    /// The material of triangle `t` at barycentrics `b`, with interpolated normal `n`.
    pub fn surface(&self, t: u32, b: [f32; 3], n: Vec3) -> Surface {
        self.surface_at(t, b, n, 0.0)
    }

    /// Whether textures are sampled by footprint ([`Materials::filtered`]): callers need
    /// not work a footprint out otherwise.
    pub fn is_filtered(&self) -> bool {
        self.uv_scale.is_some()
    }

    /// [`Materials::surface`] as a pixel sees it: where textures are [`filtered`], through
    /// mip levels for a pixel `footprint` long on the surface (object units); as `surface`
    /// otherwise.
    ///
    /// [`filtered`]: Materials::filtered
    pub fn surface_seen(&self, t: u32, b: [f32; 3], n: Vec3, footprint: f32) -> Surface {
        let uv_footprint = self.uv_scale.as_ref().and_then(|s| s.get(t as usize)).map_or(0.0, |s| s * footprint);
        self.surface_at(t, b, n, uv_footprint)
    }

    fn surface_at(&self, t: u32, b: [f32; 3], n: Vec3, fp: f32) -> Surface {
        let mesh = self.mesh;
        let tri = mesh.triangles[t as usize];
        let m = &mesh.materials[mesh.material_ids[t as usize] as usize];
        let mut base = m.base_color_factor;
        if let Some(c) = self.tex(m.base_color_texture, true, tri, b, fp) {
            base = std::array::from_fn(|k| base[k] * c[k]);
        }
        if !mesh.colors.is_empty() {
            let c = tri.map(|v| mesh.colors[v as usize]);
            for k in 0..4 {
                base[k] *= c[0][k] * b[0] + c[1][k] * b[1] + c[2][k] * b[2];
            }
        }
        let (mut roughness, mut metallic) = (m.roughness_factor, m.metallic_factor);
        if let Some(mr) = self.tex(m.metallic_roughness_texture, false, tri, b, fp) {
            roughness *= mr[1];
            metallic *= mr[2];
        }
        let occlusion = self.tex(m.occlusion_texture, false, tri, b, fp).map_or(1.0, |o| 1.0 + m.occlusion_strength * (o[0] - 1.0));
        let mut emissive = m.emissive_factor;
        if let Some(e) = self.tex(m.emissive_texture, true, tri, b, fp) {
            emissive = std::array::from_fn(|k| emissive[k] * e[k]);
        }
        let mut normal_ts = [0.0, 0.0, 1.0];
        let mut normal = n;
        if let Some(tn) = self.tex(m.normal_texture, false, tri, b, fp) {
            let s = m.normal_scale;
            normal_ts = normalize_or([(2.0 * tn[0] - 1.0) * s, (2.0 * tn[1] - 1.0) * s, 2.0 * tn[2] - 1.0], [0.0, 0.0, 1.0]);
            if self.tangents.len() == mesh.positions.len() {
                let tv = tri.map(|v| self.tangents[v as usize]);
                let t_xyz = bary3(tv.map(|t| [t[0], t[1], t[2]]), b);
                let sign = if tv[0][3] < 0.0 { -1.0 } else { 1.0 };
                // Gram–Schmidt against the interpolated normal, bitangent = sign · n × t
                // (glTF 2.0 §3.7.2.1).
                let d = crate::math::dot(t_xyz, n);
                let t_o = normalize_or(crate::math::sub(t_xyz, scale(n, d)), [1.0, 0.0, 0.0]);
                let b_o = scale(cross(n, t_o), sign);
                normal = normalize_or(std::array::from_fn(|k| normal_ts[0] * t_o[k] + normal_ts[1] * b_o[k] + normal_ts[2] * n[k]), n);
            }
        }
        Surface {
            base_color: [base[0], base[1], base[2]],
            alpha: base[3],
            metallic: metallic.clamp(0.0, 1.0),
            roughness: roughness.clamp(0.0, 1.0),
            normal_ts,
            normal,
            emissive,
            occlusion,
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use matany_mesh::color::srgb_to_linear;

    #[test]
    fn an_8_bit_texture_is_held_in_bytes_and_reads_back_each_code_s_linear_value() {
        let img = image::DynamicImage::ImageRgba8(image::RgbaImage::from_fn(4, 2, |x, y| image::Rgba([(x * 60) as u8, (y * 200) as u8, 17, 128])));
        let t = LinearTexture::from_image(&img, true);
        let Texels::Bytes { rgba, .. } = &t.texels else { panic!("an 8-bit source must stay 8-bit") };
        assert_eq!(rgba.len(), 4 * 4 * 2);
        // A texel centre reads that texel alone: exactly the sRGB curve of its codes.
        let c = t.sample([(2.0 + 0.5) / 4.0, (1.0 + 0.5) / 2.0]);
        assert_eq!(c, [srgb_to_linear(120.0 / 255.0), srgb_to_linear(200.0 / 255.0), srgb_to_linear(17.0 / 255.0), 128.0 / 255.0]);
        let plain = LinearTexture::from_image(&img, false).sample([(2.0 + 0.5) / 4.0, (1.0 + 0.5) / 2.0]);
        assert_eq!(plain, [120.0 / 255.0, 200.0 / 255.0, 17.0 / 255.0, 128.0 / 255.0]);
    }

    #[test]
    fn a_16_bit_texture_keeps_its_precision_and_mips_average_in_linear_light() {
        let img = image::DynamicImage::ImageRgba16(image::ImageBuffer::from_fn(2, 2, |_, _| image::Rgba([1000u16, 30000, 65535, 65535])));
        let t = LinearTexture::from_image(&img, false);
        assert!(matches!(t.texels, Texels::Float(_)));
        assert!((t.sample([0.25, 0.25])[0] - 1000.0 / 65535.0).abs() < 1e-7);
        // Black and white halves: the 1×1 mip is their mean in linear light (0.5), stored as
        // the sRGB code nearest it (188), not the mean of the codes (128).
        let bw = image::DynamicImage::ImageRgba8(image::RgbaImage::from_fn(2, 2, |x, _| image::Rgba([if x == 0 { 0 } else { 255 }; 4])));
        let t = LinearTexture::from_image(&bw, true);
        let top = t.sample_lod([0.5, 0.5], 1.0)[0];
        assert!((top - srgb_to_linear(188.0 / 255.0)).abs() < 1e-6, "{top}");
    }
}
