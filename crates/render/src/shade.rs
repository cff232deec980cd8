//! Physically based shading of a G-buffer: direct light from point and area lights (with
//! ray-cast shadows) and image-based light from the environment (split sum with multiple
//! scattering), in linear radiance.

use std::f32::consts::PI;

use rayon::prelude::*;

use matany_mesh::Mesh;

use crate::brdf::{ShadingPoint, ibl_weights};
use crate::bvh::Bvh;
use crate::gbuffer::GBuffer;
use crate::image::Image;
use crate::light::{Light, Lighting};
use crate::material::Materials;
use crate::math::{Vec3, add, basis, dot, hash, length, mul, normalize, scale, sub, unit};
use crate::raster::NONE;

/// What empty pixels show.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Background {
    /// Transparent black (alpha 0), for compositing and training data.
    Transparent,
    /// A constant colour (linear RGBA).
    Color([f32; 4]),
    /// The environment itself, as seen through the camera.
    Environment,
}

/// Shades every covered pixel of `g`. `bvh` (built from the same mesh) enables shadows;
/// `seed` varies the light-sampling pattern between renders.
pub fn shade(mesh: &Mesh, materials: &Materials<'_>, g: &GBuffer, lighting: &Lighting, bvh: Option<&Bvh>, background: Background, seed: u32) -> Image {
    let eps = mesh.bounds().map_or(1e-4, |b| length(b.extent()) * 2e-4);
    let cam = g.camera;
    // Stratification needs a square number of samples.
    let side = (lighting.light_samples.max(1) as f32).sqrt().ceil() as u32;
    let samples = side * side;
    let (w, h) = (g.width, g.height);
    let filtered = materials.is_filtered();
    let pixels: Vec<[f32; 4]> = (0..g.len())
        .into_par_iter()
        .map(|i| {
            let t = g.triangle[i];
            if t == NONE {
                return match background {
                    Background::Transparent => [0.0; 4],
                    Background::Color(c) => c,
                    Background::Environment => {
                        let px = [(i as u32 % w) as f32 + 0.5, (i as u32 / w) as f32 + 0.5];
                        let d = cam.ray_dir(px, w, h);
                        let c = lighting.environment.as_ref().map_or([0.0; 3], |e| e.background(d));
                        [c[0], c[1], c[2], 1.0]
                    }
                };
            }
            let p = g.position[i];
            let v = normalize(sub(cam.eye, p));
            // Two-sided: a surface seen from behind is lit as its other side.
            let flip = dot(g.face_normal[i], v) < 0.0;
            let (n_interp, n_face) = if flip { (scale(g.normal[i], -1.0), scale(g.face_normal[i], -1.0)) } else { (g.normal[i], g.face_normal[i]) };
            let s = materials.surface_seen(t, g.bary[i], n_interp, if filtered { g.footprint(i) } else { 0.0 });
            let n = s.normal;
            let origin = add(p, scale(n_face, eps));
            let brdf = ShadingPoint::new(s.base_color, s.metallic, s.roughness, n, v);
            let mut radiance = s.emissive;
            let pixel_seed = hash(i as u32 ^ hash(seed));
            for (li, light) in lighting.lights.iter().enumerate() {
                let light_seed = hash(pixel_seed ^ (li as u32).wrapping_mul(0x9E37_79B9));
                match light {
                    Light::Point { position, power, color, radius } => {
                        let count = if *radius > 0.0 { samples } else { 1 };
                        let intensity = Light::point_intensity(*power);
                        for k in 0..count {
                            let mut lp = *position;
                            if *radius > 0.0 {
                                // A point on the disk the sphere presents to p.
                                let (tu, tv) = basis(normalize(sub(*position, p)));
                                let (a, b) = stratified(k, count, light_seed);
                                let r = radius * a.sqrt();
                                let phi = 2.0 * PI * b;
                                lp = add(lp, add(scale(tu, r * phi.cos()), scale(tv, r * phi.sin())));
                            }
                            let to = sub(lp, p);
                            let d = length(to);
                            let l = scale(to, 1.0 / d.max(1e-12));
                            if dot(n_face, l) <= 0.0 && dot(n, l) <= 0.0 {
                                continue;
                            }
                            if lighting.shadows && bvh.is_some_and(|b| b.occluded(origin, l, d - 2.0 * eps)) {
                                continue;
                            }
                            let f = brdf.eval(l);
                            let e = intensity / (d * d) / count as f32;
                            radiance = add(radiance, scale(mul(f, *color), e));
                        }
                    }
                    Light::Area { center, facing, half_u, half_v, power, color } => {
                        let le = Light::area_radiance(*power, *half_u, *half_v);
                        let area = 4.0 * length(crate::math::cross(*half_u, *half_v));
                        for k in 0..samples {
                            let (a, b) = stratified(k, samples, light_seed);
                            let q = add(*center, add(scale(*half_u, 2.0 * a - 1.0), scale(*half_v, 2.0 * b - 1.0)));
                            let to = sub(q, p);
                            let d = length(to);
                            let l = scale(to, 1.0 / d.max(1e-12));
                            let cos_light = -dot(*facing, l);
                            if cos_light <= 0.0 || dot(n, l) <= 0.0 {
                                continue;
                            }
                            if lighting.shadows && bvh.is_some_and(|b| b.occluded(origin, l, d - 2.0 * eps)) {
                                continue;
                            }
                            let f = brdf.eval(l);
                            // Solid-angle conversion: dω = cos_light dA / d².
                            let weight = le * cos_light * area / (d * d * samples as f32);
                            radiance = add(radiance, scale(mul(f, *color), weight));
                        }
                    }
                }
            }
            if let Some(env) = &lighting.environment {
                let n_dot_v = dot(n, v).max(1e-4);
                let (ws, wi) = ibl_weights(s.base_color, s.metallic, s.roughness, n_dot_v);
                let r = sub(scale(n, 2.0 * dot(n, v)), v);
                let spec = env.specular(normalize(r), s.roughness);
                let irr = env.irradiance(n);
                let ibl: Vec3 = std::array::from_fn(|k| ws[k] * spec[k] + wi[k] * irr[k] / PI);
                radiance = add(radiance, scale(ibl, s.occlusion));
            }
            [radiance[0], radiance[1], radiance[2], 1.0]
        })
        .collect();
    Image { width: w, height: h, pixels }
}

/// The k-th of n stratified 2D samples, jittered by `seed` (deterministic per pixel).
fn stratified(k: u32, n: u32, seed: u32) -> (f32, f32) {
    let side = (n as f32).sqrt().ceil() as u32;
    let (cx, cy) = (k % side, k / side);
    let h1 = hash(seed ^ k.wrapping_mul(0x85EB_CA6B));
    let h2 = hash(h1);
    ((cx as f32 + unit(h1)) / side as f32, ((cy as f32 + unit(h2)) / side as f32).min(1.0))
}
