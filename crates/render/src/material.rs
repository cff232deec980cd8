//! Evaluating a mesh's metallic-roughness materials at a surface point: textures decoded once
//! to linear float, sampled bilinearly with repeat wrapping (or, for views meant to be
//! looked at, trilinearly from a mip chain as a viewer does), factors and vertex colours
//! applied as glTF defines them, normal maps decoded through MikkTSpace tangents.

use std::collections::HashMap;
use std::sync::{Arc, OnceLock};

use matany_mesh::color::srgb_to_linear;
use matany_mesh::{Mesh, TextureRef};

use crate::math::{Vec3, bary3, cross, normalize_or, scale};

/// A linear float RGBA texture.
#[derive(Debug)]
pub struct LinearTexture {
    width: u32,
    height: u32,
    texels: Vec<[f32; 4]>,
    /// Halved copies down to 1×1 (2×2 box filter), made when first sampled at a level.
    mips: OnceLock<Vec<LinearTexture>>,
}

impl LinearTexture {
    fn from_image(img: &image::DynamicImage, srgb: bool) -> LinearTexture {
        let f = img.to_rgba32f();
        let texels = f
            .pixels()
            .map(|p| {
                let mut c = p.0;
                if srgb {
                    for v in &mut c[..3] {
                        *v = srgb_to_linear(*v);
                    }
                }
                c
            })
            .collect();
        LinearTexture { width: f.width(), height: f.height(), texels, mips: OnceLock::new() }
    }

    /// This texture at half the size (odd sizes round up; the last row or column repeats).
    fn half(&self) -> LinearTexture {
        let (w, h) = ((self.width as usize).div_ceil(2), (self.height as usize).div_ceil(2));
        let at = |x: usize, y: usize| self.texels[y.min(self.height as usize - 1) * self.width as usize + x.min(self.width as usize - 1)];
        let texels = (0..w * h)
            .map(|i| {
                let (x, y) = (2 * (i % w), 2 * (i / w));
                let q = [at(x, y), at(x + 1, y), at(x, y + 1), at(x + 1, y + 1)];
                std::array::from_fn(|k| 0.25 * (q[0][k] + q[1][k] + q[2][k] + q[3][k]))
            })
            .collect();
        LinearTexture { width: w as u32, height: h as u32, texels, mips: OnceLock::new() }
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
            return self.texels[0];
        }
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let at = |xi: i64, yi: i64| self.texels[(yi.rem_euclid(h) * w + xi.rem_euclid(w)) as usize];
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
                normal = normalize_or(
                    std::array::from_fn(|k| normal_ts[0] * t_o[k] + normal_ts[1] * b_o[k] + normal_ts[2] * n[k]),
                    n,
                );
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
