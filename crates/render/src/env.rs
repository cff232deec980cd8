//! Environment lighting: a uniform white world (the reference training renders' ENV light) or
//! an equirectangular HDR map (Radiance `.hdr`, OpenEXR), prefiltered for the split-sum
//! approximation — 9 spherical-harmonic coefficients for diffuse irradiance, a GGX-convolved
//! mip chain for specular — so that relit previews are noise-free and fast.
//!
//! Direction ↔ map (Y up): u = ½ + atan2(x, −z)/2π, v = acos(y)/π, so the map's centre lies
//! toward −Z (behind an object seen from the front camera) and its top row is straight up.

use std::f32::consts::PI;
use std::path::Path;

use rayon::prelude::*;

use crate::brdf::sample_ggx_half;
use crate::error::{RenderError, Result};
use crate::math::{Vec3, basis, dot, normalize};

/// An equirectangular RGB radiance map.
#[derive(Clone, Debug)]
pub struct EquirectMap {
    width: u32,
    height: u32,
    texels: Vec<Vec3>,
}

impl EquirectMap {
    /// A map from raw texels (row-major, row 0 = up).
    pub fn new(width: u32, height: u32, texels: Vec<Vec3>) -> Result<EquirectMap> {
        if width < 2 || height < 1 || texels.len() != width as usize * height as usize {
            return Err(RenderError::InvalidSetting(format!("environment map {width}×{height} with {} texels", texels.len())));
        }
        if texels.iter().flatten().any(|c| !c.is_finite() || *c < 0.0) {
            return Err(RenderError::InvalidSetting("environment map has negative or non-finite texels".into()));
        }
        Ok(EquirectMap { width, height, texels })
    }

    /// Reads a Radiance `.hdr` or OpenEXR file, refusing anything above `max_pixels`.
    pub fn open(path: &Path, max_pixels: u64) -> Result<EquirectMap> {
        let env_err = |message: String| RenderError::Environment { path: path.to_path_buf(), message };
        let bytes = std::fs::read(path).map_err(|e| RenderError::Mesh(matany_mesh::MeshError::io(path, e)))?;
        let format = image::guess_format(&bytes).map_err(|_| env_err("not a Radiance .hdr or OpenEXR file".into()))?;
        if !matches!(format, image::ImageFormat::Hdr | image::ImageFormat::OpenExr) {
            return Err(env_err(format!("{format:?} is not an HDR format; use a Radiance .hdr or OpenEXR map")));
        }
        let reader = image::ImageReader::with_format(std::io::Cursor::new(&bytes), format);
        let (w, h) = reader.into_dimensions().map_err(|e| env_err(describe_exr_error(&e.to_string())))?;
        if w as u64 * h as u64 > max_pixels {
            return Err(env_err(format!("{w}×{h} is above the limit of {max_pixels} pixels")));
        }
        let img = image::ImageReader::with_format(std::io::Cursor::new(&bytes), format)
            .decode()
            .map_err(|e| env_err(describe_exr_error(&e.to_string())))?
            .to_rgb32f();
        let texels = img.pixels().map(|p| p.0.map(|c| if c.is_finite() { c.max(0.0) } else { 0.0 })).collect();
        EquirectMap::new(w, h, texels).map_err(|e| env_err(e.to_string()))
    }

    fn texel(&self, x: i64, y: i64) -> Vec3 {
        let x = x.rem_euclid(self.width as i64) as usize;
        let y = y.clamp(0, self.height as i64 - 1) as usize;
        self.texels[y * self.width as usize + x]
    }

    /// Bilinear lookup in direction `d` (unit).
    pub fn lookup(&self, d: Vec3) -> Vec3 {
        let (u, v) = direction_to_uv(d);
        let x = u * self.width as f32 - 0.5;
        let y = v * self.height as f32 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let (xi, yi) = (x0 as i64, y0 as i64);
        let (a, b, c, e) = (self.texel(xi, yi), self.texel(xi + 1, yi), self.texel(xi, yi + 1), self.texel(xi + 1, yi + 1));
        std::array::from_fn(|k| (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + e[k] * fx) * fy)
    }

    /// Half-resolution copy (2×2 box filter), for the mip chain.
    fn half(&self) -> EquirectMap {
        let (w, h) = ((self.width / 2).max(2), (self.height / 2).max(1));
        let texels = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as i64 * 2, (i / w) as i64 * 2);
                let s = [self.texel(x, y), self.texel(x + 1, y), self.texel(x, y + 1), self.texel(x + 1, y + 1)];
                std::array::from_fn(|k| 0.25 * (s[0][k] + s[1][k] + s[2][k] + s[3][k]))
            })
            .collect();
        EquirectMap { width: w, height: h, texels }
    }
}

/// EXR decoders name DWA compression in their own words; say plainly what to do.
fn describe_exr_error(msg: &str) -> String {
    let lower = msg.to_ascii_lowercase();
    if lower.contains("dwa") || lower.contains("compression") {
        format!(
            "unsupported OpenEXR compression ({msg}); DWAA/DWAB cannot be decoded here — re-save the map with ZIP, PIZ or no compression, or use a Radiance .hdr"
        )
    } else {
        format!("unreadable HDR image: {msg}")
    }
}

/// The map coordinates of direction `d`.
pub fn direction_to_uv(d: Vec3) -> (f32, f32) {
    let u = 0.5 + d[0].atan2(-d[2]) / (2.0 * PI);
    let v = d[1].clamp(-1.0, 1.0).acos() / PI;
    (u, v)
}

/// The direction of map coordinates (u, v).
pub fn uv_to_direction(u: f32, v: f32) -> Vec3 {
    let phi = (u - 0.5) * 2.0 * PI;
    let theta = v * PI;
    [theta.sin() * phi.sin(), theta.cos(), -theta.sin() * phi.cos()]
}

/// Real spherical harmonics up to band 2 at direction `d` (Ramamoorthi & Hanrahan 2001).
pub fn sh9(d: Vec3) -> [f32; 9] {
    let [x, y, z] = d;
    [
        0.282_095,
        0.488_603 * y,
        0.488_603 * z,
        0.488_603 * x,
        1.092_548 * x * y,
        1.092_548 * y * z,
        0.315_392 * (3.0 * z * z - 1.0),
        1.092_548 * x * z,
        0.546_274 * (x * x - y * y),
    ]
}

/// Convolution of SH band l with the clamped cosine lobe: Â_l = π, 2π/3, π/4.
const SH_COSINE: [f32; 9] = [PI, 2.0 * PI / 3.0, 2.0 * PI / 3.0, 2.0 * PI / 3.0, PI / 4.0, PI / 4.0, PI / 4.0, PI / 4.0, PI / 4.0];

/// Number of prefiltered roughness levels.
const LEVELS: usize = 7;

/// Environment lighting ready for shading.
#[derive(Clone, Debug)]
pub struct Environment {
    /// Irradiance SH coefficients (already convolved with the cosine lobe).
    irradiance_sh: [Vec3; 9],
    /// Specular radiance prefiltered for roughness k/(LEVELS − 1); level 0 is the map itself.
    levels: Vec<EquirectMap>,
    /// Multiplier on everything (Blender's world "strength").
    pub strength: f32,
    /// Rotation about +Y in radians (turns the map around the object).
    pub rotation: f32,
    /// Whether the map is a constant colour (then lookups are exact and cheap).
    uniform: Option<Vec3>,
}

impl Environment {
    /// A uniform environment of radiance `color · strength` from every direction.
    pub fn uniform(color: Vec3, strength: f32) -> Environment {
        let mut sh = [[0.0; 3]; 9];
        // Only the constant band is non-zero: E = π L, so coefficient 0 is L/Y₀·Y₀… exactly
        // 2√π L before convolution; after it, the irradiance evaluates to π L.
        sh[0] = color.map(|c| c * PI / 0.282_095);
        Environment { irradiance_sh: sh, levels: Vec::new(), strength, rotation: 0.0, uniform: Some(color) }
    }

    /// Prefilters an HDR map (parallel; about a second for a 1K map on two cores).
    pub fn from_map(map: EquirectMap, strength: f32) -> Environment {
        // Irradiance: project radiance onto SH with the solid angle of each texel.
        let (w, h) = (map.width, map.height);
        let rows: Vec<[Vec3; 9]> = (0..h)
            .into_par_iter()
            .map(|y| {
                let mut acc = [[0.0f32; 3]; 9];
                let theta = (y as f32 + 0.5) / h as f32 * PI;
                let d_omega = (2.0 * PI / w as f32) * (PI / h as f32) * theta.sin();
                for x in 0..w {
                    let d = uv_to_direction((x as f32 + 0.5) / w as f32, (y as f32 + 0.5) / h as f32);
                    let c = map.texels[(y * w + x) as usize];
                    let basis = sh9(d);
                    for k in 0..9 {
                        for ch in 0..3 {
                            acc[k][ch] += c[ch] * basis[k] * d_omega;
                        }
                    }
                }
                acc
            })
            .collect();
        let mut sh = [[0.0f32; 3]; 9];
        for r in &rows {
            for k in 0..9 {
                for ch in 0..3 {
                    sh[k][ch] += r[k][ch];
                }
            }
        }
        for k in 0..9 {
            sh[k] = sh[k].map(|c| c * SH_COSINE[k]);
        }

        // Specular: filtered importance sampling of GGX (Křivánek & Colbert 2008) from a mip
        // chain of the source, with n = v = r (the split-sum assumption).
        let mut mips = vec![map.clone()];
        while mips.last().is_some_and(|m| m.width > 8) {
            let next = mips.last().map(EquirectMap::half);
            if let Some(n) = next {
                mips.push(n);
            }
        }
        let mut levels = vec![map.clone()];
        for level in 1..LEVELS {
            let roughness = level as f32 / (LEVELS - 1) as f32;
            let alpha = roughness * roughness;
            let (lw, lh) = ((w >> level.min(3)).max(16), (h >> level.min(3)).max(8));
            let samples = 96u32;
            let texel_omega = 4.0 * PI / (w as f32 * h as f32);
            let texels: Vec<Vec3> = (0..lw * lh)
                .into_par_iter()
                .map(|i| {
                    let (x, y) = (i % lw, i / lw);
                    let n = uv_to_direction((x as f32 + 0.5) / lw as f32, (y as f32 + 0.5) / lh as f32);
                    let (t, b) = basis(n);
                    let mut acc = [0.0f32; 3];
                    let mut weight = 0.0f32;
                    for s in 0..samples {
                        let u = [s as f32 / samples as f32, s.reverse_bits() as f32 * (1.0 / 4_294_967_296.0)];
                        let hl = sample_ggx_half(u, alpha);
                        let hw: Vec3 = std::array::from_fn(|k| hl[0] * t[k] + hl[1] * b[k] + hl[2] * n[k]);
                        let n_dot_h = hl[2];
                        let l: Vec3 = std::array::from_fn(|k| 2.0 * n_dot_h * hw[k] - n[k]);
                        let n_dot_l = dot(n, l);
                        if n_dot_l <= 0.0 {
                            continue;
                        }
                        // pdf(l) = D(h)(n·h) / (4 v·h) = D/4 when n = v.
                        let pdf = crate::brdf::d_ggx(n_dot_h, alpha) / 4.0;
                        let sample_omega = 1.0 / (samples as f32 * pdf.max(1e-8));
                        let lod = (0.5 * (sample_omega / texel_omega).log2() + 1.0).clamp(0.0, (mips.len() - 1) as f32);
                        let c = lookup_lod(&mips, normalize(l), lod);
                        for k in 0..3 {
                            acc[k] += c[k] * n_dot_l;
                        }
                        weight += n_dot_l;
                    }
                    acc.map(|c| c / weight.max(1e-8))
                })
                .collect();
            levels.push(EquirectMap { width: lw, height: lh, texels });
        }
        Environment { irradiance_sh: sh, levels, strength, rotation: 0.0, uniform: None }
    }

    fn rotate(&self, d: Vec3) -> Vec3 {
        if self.rotation == 0.0 {
            return d;
        }
        let (s, c) = self.rotation.sin_cos();
        [c * d[0] + s * d[2], d[1], -s * d[0] + c * d[2]]
    }

    /// Irradiance E(n) arriving at a surface with normal `n`.
    pub fn irradiance(&self, n: Vec3) -> Vec3 {
        let basis = sh9(self.rotate(n));
        let mut e = [0.0f32; 3];
        for k in 0..9 {
            for ch in 0..3 {
                e[ch] += self.irradiance_sh[k][ch] * basis[k];
            }
        }
        e.map(|c| c.max(0.0) * self.strength)
    }

    /// Radiance prefiltered for `roughness` around reflection direction `r`.
    pub fn specular(&self, r: Vec3, roughness: f32) -> Vec3 {
        if let Some(c) = self.uniform {
            return c.map(|v| v * self.strength);
        }
        let r = self.rotate(r);
        let x = roughness.clamp(0.0, 1.0) * (LEVELS - 1) as f32;
        let (l0, f) = (x.floor() as usize, x - x.floor());
        let a = self.levels[l0].lookup(r);
        let c = if f > 0.0 && l0 + 1 < self.levels.len() {
            let b = self.levels[l0 + 1].lookup(r);
            std::array::from_fn(|k| a[k] * (1.0 - f) + b[k] * f)
        } else {
            a
        };
        c.map(|v| v * self.strength)
    }

    /// Radiance seen directly in direction `d` (the background).
    pub fn background(&self, d: Vec3) -> Vec3 {
        match self.uniform {
            Some(c) => c.map(|v| v * self.strength),
            None => self.levels[0].lookup(self.rotate(d)).map(|v| v * self.strength),
        }
    }
}

fn lookup_lod(mips: &[EquirectMap], d: Vec3, lod: f32) -> Vec3 {
    let l0 = lod.floor() as usize;
    let f = lod - l0 as f32;
    let a = mips[l0].lookup(d);
    if f > 0.0 && l0 + 1 < mips.len() {
        let b = mips[l0 + 1].lookup(d);
        std::array::from_fn(|k| a[k] * (1.0 - f) + b[k] * f)
    } else {
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uv_and_direction_invert() {
        for d in [[0.0, 0.0, -1.0], normalize([1.0, 0.5, 0.2]), normalize([-0.3, -0.8, 0.4])] {
            let (u, v) = direction_to_uv(d);
            let back = uv_to_direction(u, v);
            assert!((0..3).all(|k| (back[k] - d[k]).abs() < 1e-5), "{d:?} {back:?}");
        }
        assert_eq!(direction_to_uv([0.0, 0.0, -1.0]), (0.5, 0.5));
    }

    #[test]
    fn constant_map_prefilters_to_the_constant() {
        let map = EquirectMap::new(64, 32, vec![[0.5, 1.0, 2.0]; 64 * 32]).unwrap();
        let env = Environment::from_map(map, 1.0);
        for n in [[0.0, 1.0, 0.0], normalize([1.0, -1.0, 0.3])] {
            let e = env.irradiance(n);
            // E = π L for a constant environment.
            assert!((e[0] / PI - 0.5).abs() < 0.01 && (e[2] / PI - 2.0).abs() < 0.02, "{e:?}");
            let s = env.specular(n, 0.7);
            assert!((s[1] - 1.0).abs() < 0.01, "{s:?}");
        }
        let u = Environment::uniform([1.0; 3], 2.0);
        assert!((u.irradiance([0.0, 0.0, 1.0])[0] - 2.0 * PI).abs() < 1e-4);
    }

    #[test]
    fn a_bright_sky_lights_upward_normals_more() {
        // Upper hemisphere 1, lower 0: E(up) = π, E(down) = 0, E(side) = π/2.
        let (w, h) = (128u32, 64u32);
        let texels = (0..w * h).map(|i| if (i / w) < h / 2 { [1.0; 3] } else { [0.0; 3] }).collect();
        let env = Environment::from_map(EquirectMap::new(w, h, texels).unwrap(), 1.0);
        let up = env.irradiance([0.0, 1.0, 0.0])[0];
        let side = env.irradiance([1.0, 0.0, 0.0])[0];
        // Band-limited to l ≤ 2, SH overshoots a little at the pole.
        assert!((up / PI - 1.0).abs() < 0.1, "{up}");
        assert!((side / PI - 0.5).abs() < 0.03, "{side}");
    }
}
