//! Light at surface points, ray-cast against the mesh: how much of the sky a point sees
//! (cosine-weighted ambient occlusion) and whether a distant key light reaches it. Baking
//! light into a texture (a scan's look) and taking it out again (de-lighting) both need them.

use std::f32::consts::PI;

use rayon::prelude::*;

use matany_render::bvh::Bvh;
use matany_render::math::{Vec3, add, basis, dot, hash, scale, unit};

use crate::texels::SurfacePoint;

/// A light factor per texel of a coarse raster (`None` where no surface maps).
#[derive(Clone, Debug)]
pub struct FactorRaster {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// Per texel, linear RGB.
    pub factor: Vec<Option<Vec3>>,
}

impl FactorRaster {
    /// The factor at the centre of texel (x, y) of a `w × h` image, bilinear over the
    /// raster's texels that have a value; `None` where none of the four has one.
    fn at(&self, x: u32, y: u32, w: u32, h: u32) -> Option<Vec3> {
        let (lw, lh) = (self.width as i64, self.height as i64);
        let fx = (x as f32 + 0.5) / w as f32 * lw as f32 - 0.5;
        let fy = (y as f32 + 0.5) / h as f32 * lh as f32 - 0.5;
        let (x0, y0) = (fx.floor(), fy.floor());
        let (ax, ay) = (fx - x0, fy - y0);
        let mut acc = [0.0f32; 3];
        let mut wsum = 0.0;
        for (dx, dy, wt) in [(0, 0, (1.0 - ax) * (1.0 - ay)), (1, 0, ax * (1.0 - ay)), (0, 1, (1.0 - ax) * ay), (1, 1, ax * ay)] {
            let (sx, sy) = ((x0 as i64 + dx).clamp(0, lw - 1), (y0 as i64 + dy).clamp(0, lh - 1));
            if let Some(s) = self.factor[(sy * lw + sx) as usize] {
                for k in 0..3 {
                    acc[k] += wt * s[k];
                }
                wsum += wt;
            }
        }
        (wsum > 0.0).then(|| acc.map(|a| a / wsum))
    }

    /// The raster with its values grown `texels` past chart borders, so that bilinear
    /// lookups at a finer resolution near a seam read the chart's own light.
    pub fn grown(&self, texels: u32) -> FactorRaster {
        let rgba: Vec<Option<[f32; 4]>> = self.factor.iter().map(|f| f.map(|c| [c[0], c[1], c[2], 1.0])).collect();
        let grown = matany_mesh::uv::dilate::dilate(&rgba, self.width, self.height, texels);
        FactorRaster { width: self.width, height: self.height, factor: grown.into_iter().map(|c| c.map(|c| [c[0], c[1], c[2]])).collect() }
    }

    /// A copy of the sRGB texture `image` with each texel's linear colour c replaced by
    /// `apply(c, factor)` (clamped to [0, 1]; alpha kept). Texels far from every chart
    /// keep their colour.
    pub fn modulate(&self, image: &image::DynamicImage, apply: &(dyn Fn(Vec3, Vec3) -> Vec3 + Sync)) -> image::DynamicImage {
        let lit = LitTexels::new(self, image);
        encode_texels(image, &|i| lit.factor(i).map(|f| apply(lit.linear[i], f)))
    }
}

/// A texture's texels, linear, with the light of a [`FactorRaster`] looked up per texel on
/// demand (a 4096² texture's factors would be 200 MB held).
pub struct LitTexels {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// Linear RGB per texel, row-major.
    pub linear: Vec<Vec3>,
    grown: FactorRaster,
}

impl LitTexels {
    /// The texels of the sRGB texture `image` under `raster`'s light.
    pub fn new(raster: &FactorRaster, image: &image::DynamicImage) -> LitTexels {
        LitTexels { width: image.width(), height: image.height(), linear: linear_texels(image), grown: raster.grown(4) }
    }

    /// The factor at texel `i` (row-major), `None` far from every chart.
    pub fn factor(&self, i: usize) -> Option<Vec3> {
        let w = self.width.max(1) as usize;
        self.grown.at((i % w) as u32, (i / w) as u32, self.width, self.height)
    }
}

/// The linear RGB of every texel of the sRGB image `image`, row-major.
pub fn linear_texels(image: &image::DynamicImage) -> Vec<Vec3> {
    // 8-bit sources (nearly all) go straight from their bytes through the curve's table:
    // no float RGBA copy of the whole texture on the way (16 bytes a texel).
    let from_codes = |raw: &[u8], channels: usize| {
        let table = matany_mesh::color::srgb8_to_linear_table();
        raw.par_chunks(channels).map(|p| [table[p[0] as usize], table[p[1] as usize], table[p[2] as usize]]).collect()
    };
    if let Some(rgb) = image.as_rgb8() {
        return from_codes(rgb.as_raw(), 3);
    }
    if let Some(rgba) = image.as_rgba8() {
        return from_codes(rgba.as_raw(), 4);
    }
    matany_mesh::color::decode_linear(image, true).as_raw().par_chunks(4).map(|p| [p[0], p[1], p[2]]).collect()
}

/// `image` (sRGB) as 8-bit RGBA with each texel i that `colour(i)` gives a linear colour
/// for set to it (clamped to [0, 1]); alpha and the other texels kept. Rows in parallel.
pub fn encode_texels(image: &image::DynamicImage, colour: &(dyn Fn(usize) -> Option<Vec3> + Sync)) -> image::DynamicImage {
    let encode = matany_mesh::color::Srgb8Encoder::default();
    let mut out = image.to_rgba8();
    let w = out.width().max(1) as usize;
    out.par_chunks_mut(4 * w).enumerate().for_each(|(y, row)| {
        for (x, p) in row.chunks_exact_mut(4).enumerate() {
            if let Some(c) = colour(y * w + x) {
                p[..3].copy_from_slice(&c.map(|c| encode.encode(c)));
            }
        }
    });
    image::DynamicImage::ImageRgba8(out)
}

/// The ray origin for a point: pushed off the surface along the face normal, on the side
/// the shading normal faces (the renderers are two-sided).
fn origin(p: &SurfacePoint, eps: f32) -> (Vec3, Vec3) {
    let f = if dot(p.face_normal, p.normal) < 0.0 { scale(p.face_normal, -1.0) } else { p.face_normal };
    (add(p.position, scale(f, eps)), f)
}

/// Fraction of the cosine-weighted hemisphere around each point's normal that reaches the
/// sky (1: open, 0: enclosed), from `rays` stratified rays per point, deterministic per
/// point index. `eps` offsets rays from the surface (object units).
pub fn sky_visibility(bvh: &Bvh, points: &[Option<SurfacePoint>], rays: u32, eps: f32) -> Vec<f32> {
    sky_visibility_within(bvh, points, rays, eps, f32::INFINITY)
}

/// [`sky_visibility`] counting only what blocks a ray within `reach` (object units): local
/// occlusion — cavities and creases — at a fraction of the cost, since open rays stop early.
pub fn sky_visibility_within(bvh: &Bvh, points: &[Option<SurfacePoint>], rays: u32, eps: f32, reach: f32) -> Vec<f32> {
    cosine_rays(bvh, points, rays, eps, reach, &|_| [1.0; 3]).into_iter().map(|v| v[0]).collect()
}

/// Per point, the mean over the cosine-weighted hemisphere around its normal of
/// `radiance(direction)` where the ray escapes the mesh and 0 where it is blocked: the
/// irradiance over π of a distant environment, each direction's own occlusion counted (a
/// cavity sees the sky above it, not around it). `rays` stratified rays per point,
/// deterministic per point index.
pub fn sky_light(bvh: &Bvh, points: &[Option<SurfacePoint>], rays: u32, eps: f32, radiance: &(dyn Fn(Vec3) -> Vec3 + Sync)) -> Vec<Vec3> {
    cosine_rays(bvh, points, rays, eps, f32::INFINITY, radiance)
}

/// The mean of `radiance` over the open cosine-weighted directions around each point
/// (blocked within `reach`: 0).
fn cosine_rays(bvh: &Bvh, points: &[Option<SurfacePoint>], rays: u32, eps: f32, reach: f32, radiance: &(dyn Fn(Vec3) -> Vec3 + Sync)) -> Vec<Vec3> {
    let side = (rays.max(1) as f32).sqrt().ceil() as u32;
    let rays = side * side;
    points
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let Some(p) = p else { return [0.0; 3] };
            let (o, f) = origin(p, eps);
            let n = p.normal;
            let (t, b) = basis(n);
            let seed = hash(i as u32 ^ 0x5bd1_e995);
            let mut sum = [0.0f32; 3];
            for k in 0..rays {
                // Cosine-weighted direction from a jittered stratum (Malley's method).
                let (sx, sy) = (k % side, k / side);
                let h = hash(seed ^ k.wrapping_mul(0x9E37_79B9));
                let u1 = (sx as f32 + unit(h)) / side as f32;
                let u2 = (sy as f32 + unit(hash(h))) / side as f32;
                let r = u1.sqrt();
                let phi = 2.0 * PI * u2;
                let z = (1.0 - u1).max(0.0).sqrt();
                let d = add(add(scale(t, r * phi.cos()), scale(b, r * phi.sin())), scale(n, z));
                // A direction below the geometric surface would start inside the mesh.
                if dot(d, f) <= 0.0 {
                    continue;
                }
                if !bvh.occluded(o, d, reach) {
                    sum = add(sum, radiance(d));
                }
            }
            scale(sum, 1.0 / rays as f32)
        })
        .collect()
}

/// Per point: 1 where a distant light from unit direction `toward_light` reaches it
/// unblocked, 0 where the mesh casts a shadow (or the point faces away geometrically).
pub fn light_visibility(bvh: &Bvh, points: &[Option<SurfacePoint>], toward_light: Vec3, eps: f32) -> Vec<f32> {
    points
        .par_iter()
        .map(|p| {
            let Some(p) = p else { return 0.0 };
            let (o, f) = origin(p, eps);
            if dot(f, toward_light) <= 0.0 || bvh.occluded(o, toward_light, f32::INFINITY) { 0.0 } else { 1.0 }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_texels_of_every_8_bit_layout_are_the_curve_s_values() {
        let rgba = image::RgbaImage::from_fn(7, 3, |x, y| image::Rgba([(x * 37) as u8, (y * 90) as u8, (x * y * 11) as u8, 200]));
        let reference =
            |img: &image::DynamicImage| -> Vec<Vec3> { matany_mesh::color::decode_linear(img, true).as_raw().chunks(4).map(|p| [p[0], p[1], p[2]]).collect() };
        for img in [
            image::DynamicImage::ImageRgba8(rgba.clone()),
            image::DynamicImage::ImageRgb8(image::DynamicImage::ImageRgba8(rgba.clone()).to_rgb8()),
            image::DynamicImage::ImageLuma8(image::DynamicImage::ImageRgba8(rgba).to_luma8()),
        ] {
            assert_eq!(linear_texels(&img), reference(&img), "{:?}", img.color());
        }
    }

    fn point(position: Vec3, normal: Vec3) -> Option<SurfacePoint> {
        Some(SurfacePoint { triangle: 0, bary: [1.0, 0.0, 0.0], position, normal, face_normal: normal })
    }

    /// A floor (z = 0, facing +z) of two triangles spanning [−1, 1]², and optionally a
    /// roof over it at z = `roof`.
    fn scene(roof: Option<f32>) -> Bvh {
        let mut pos = vec![[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]];
        let mut tris = vec![[0u32, 1, 2], [0, 2, 3]];
        if let Some(z) = roof {
            pos.extend([[-50.0, -50.0, z], [50.0, -50.0, z], [50.0, 50.0, z], [-50.0, 50.0, z]]);
            tris.extend([[4u32, 6, 5], [4, 7, 6]]);
        }
        Bvh::new(&pos, &tris)
    }

    #[test]
    fn an_open_floor_sees_the_whole_sky_and_a_covered_one_none() {
        let pts = vec![point([0.0, 0.0, 0.0], [0.0, 0.0, 1.0]), None];
        assert_eq!(sky_visibility(&scene(None), &pts, 16, 1e-4), vec![1.0, 0.0]);
        assert_eq!(sky_visibility(&scene(Some(0.5)), &pts, 16, 1e-4), vec![0.0, 0.0]);
    }

    #[test]
    fn sky_light_integrates_the_radiance_over_the_open_cosine_lobe() {
        let pts = vec![point([0.0, 0.0, 0.0], [0.0, 0.0, 1.0])];
        // Radiance cos θ toward the zenith: the cosine-weighted mean of cos θ is 2/3.
        let zenith = |d: Vec3| [d[2].max(0.0), 2.0 * d[2].max(0.0), 0.0];
        let open = sky_light(&scene(None), &pts, 256, 1e-4, &zenith)[0];
        assert!((open[0] - 2.0 / 3.0).abs() < 0.01 && (open[1] - 4.0 / 3.0).abs() < 0.02 && open[2] == 0.0, "{open:?}");
        // A roof takes all of it; a half-open wall (radiance only from x > 0) half of a uniform sky.
        assert_eq!(sky_light(&scene(Some(0.5)), &pts, 64, 1e-4, &zenith)[0], [0.0; 3]);
        let half = sky_light(&scene(None), &pts, 256, 1e-4, &|d: Vec3| if d[0] > 0.0 { [1.0; 3] } else { [0.0; 3] })[0];
        assert!((half[0] - 0.5).abs() < 0.02, "{half:?}");
    }

    #[test]
    fn a_roof_beyond_the_reach_does_not_count() {
        let pts = vec![point([0.0, 0.0, 0.0], [0.0, 0.0, 1.0])];
        assert_eq!(sky_visibility_within(&scene(Some(0.5)), &pts, 16, 1e-4, 0.4), vec![1.0]);
        // Within reach of every ray (the roof spans ±50 at height 0.5).
        assert_eq!(sky_visibility_within(&scene(Some(0.5)), &pts, 16, 1e-4, 200.0), vec![0.0]);
    }

    #[test]
    fn a_point_in_a_groove_sees_the_cosine_weighted_opening() {
        // Two walls x = ±w at height h around the origin: the open solid angle's
        // cosine-weighted share is the fraction of the projected disk inside |x| < w/√(w²+h²)…
        // measured against a dense numeric integral instead of a closed form.
        let (w, h) = (0.3f32, 1.0f32);
        let pos = vec![[-w, -50.0, 0.0], [-w, 50.0, 0.0], [-w, 50.0, h], [-w, -50.0, h], [w, -50.0, 0.0], [w, 50.0, 0.0], [w, 50.0, h], [w, -50.0, h]];
        let tris = vec![[0u32, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]];
        let bvh = Bvh::new(&pos, &tris);
        let pts = vec![point([0.0, 0.0, 0.0], [0.0, 0.0, 1.0])];
        let v = sky_visibility(&bvh, &pts, 4096, 1e-4)[0];
        // A cosine-weighted direction (r cos φ, r sin φ, √(1−r²)) escapes when its slope
        // |x|/z stays below w/h: integrate over the unit disk (uniform in area).
        let n = 2000;
        let mut open = 0u64;
        for i in 0..n {
            for j in 0..n {
                let (x, y) = (2.0 * (i as f32 + 0.5) / n as f32 - 1.0, 2.0 * (j as f32 + 0.5) / n as f32 - 1.0);
                let rr = x * x + y * y;
                if rr >= 1.0 {
                    continue;
                }
                if x.abs() / (1.0 - rr).sqrt() < w / h {
                    open += 1;
                }
            }
        }
        let expected = open as f32 / (n as f32 * n as f32 * PI / 4.0);
        assert!((v - expected).abs() < 0.02, "groove visibility {v} vs {expected}");
    }

    #[test]
    fn modulating_by_a_factor_scales_linear_colour_and_leaves_unmapped_texels() {
        // A 2×1 raster: left texel factor 0.5, right unmapped and too far to grow into for a
        // texture 40 texels wide (4 grown coarse texels cover it all, so use 1×1 + None).
        let raster = FactorRaster { width: 1, height: 1, factor: vec![Some([0.5, 0.25, 1.0])] };
        let img = image::DynamicImage::ImageRgba8(image::RgbaImage::from_pixel(4, 4, image::Rgba([188, 188, 188, 77])));
        let out = raster.modulate(&img, &|c, f| std::array::from_fn(|k| c[k] * f[k])).to_rgba8();
        let lin = matany_mesh::color::srgb_to_linear(188.0 / 255.0);
        let expect = [0.5f32, 0.25, 1.0].map(|f| (matany_mesh::color::linear_to_srgb(lin * f) * 255.0).round() as u8);
        let p = out.get_pixel(2, 1).0;
        assert_eq!([p[0], p[1], p[2], p[3]], [expect[0], expect[1], expect[2], 77]);
        let empty = FactorRaster { width: 1, height: 1, factor: vec![None] };
        assert_eq!(empty.modulate(&img, &|c, _| c).to_rgba8().get_pixel(0, 0).0, [188, 188, 188, 77]);
    }

    #[test]
    fn a_roof_casts_a_shadow_only_on_what_it_covers() {
        let bvh = {
            // A small roof over x < 0 only.
            let pos = vec![[-1.0, -1.0, 0.5], [0.0, -1.0, 0.5], [0.0, 1.0, 0.5], [-1.0, 1.0, 0.5]];
            Bvh::new(&pos, &[[0, 1, 2], [0, 2, 3]])
        };
        let pts = vec![point([-0.5, 0.0, 0.0], [0.0, 0.0, 1.0]), point([0.5, 0.0, 0.0], [0.0, 0.0, 1.0]), point([0.5, 0.0, 0.0], [0.0, 0.0, -1.0])];
        assert_eq!(light_visibility(&bvh, &pts, [0.0, 0.0, 1.0], 1e-4), vec![0.0, 1.0, 0.0]);
    }
}
