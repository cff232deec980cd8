//! Baking views into UV space (view → UV).
//!
//! Gathered per texel, not scattered per pixel: every chart texel asks every view whether it
//! is visible there (projected into the view and depth-tested against the view's G-buffer)
//! and, if so, samples the view's images bilinearly. Views are combined with weights
//! |cos(normal, direction to the camera)|^k — k = 1 for albedo and roughness-metallic, 6 for
//! bump, as the reference's final bake (official-pipeline.md §4) — so there are no scattered
//! holes from rounding, and grazing views count little.

use rayon::prelude::*;

use matany_render::math::{Vec3, dot, length, normalize, sub};
use matany_render::raster::NONE;
use matany_render::{GBuffer, Image};

use crate::atlas::UvAtlas;

/// One view to bake from: its G-buffer (which holds the camera) and images of the same size.
#[derive(Clone, Copy)]
pub struct BakeView<'a> {
    /// The view's G-buffer.
    pub gbuffer: &'a GBuffer,
    /// The images to bake, e.g. [albedo, rm, bump]; all of the G-buffer's size.
    pub images: &'a [&'a Image],
}

/// Settings for [`bake`].
#[derive(Clone, Debug)]
pub struct BakeOptions {
    /// Per image, the exponent k of the view-cosine weight (default 1).
    pub exponents: Vec<f32>,
    /// Views seeing a texel at |cos| below this are ignored (the reference's view threshold).
    pub min_similarity: f32,
    /// Depth tolerance in pixel footprints for the visibility test.
    pub depth_tolerance: f32,
}

impl Default for BakeOptions {
    fn default() -> Self {
        BakeOptions { exponents: Vec::new(), min_similarity: 0.1, depth_tolerance: 2.5 }
    }
}

impl BakeOptions {
    /// The reference's weights for [albedo, rm, bump]: cos¹, cos¹, cos⁶.
    pub fn materials() -> BakeOptions {
        BakeOptions { exponents: vec![1.0, 1.0, 6.0], ..BakeOptions::default() }
    }
}

/// The result of [`bake`].
#[derive(Clone, Debug)]
pub struct Baked {
    /// One UV map per input image; alpha is 1 where some view saw the texel.
    pub maps: Vec<Image>,
    /// Per texel, Σ over views of |cos| (0 where no view saw it): a confidence.
    pub weight: Vec<f32>,
    /// Per texel, the best |cos| any view achieved.
    pub best_similarity: Vec<f32>,
    /// Per texel, the index of that view (u16::MAX where none).
    pub best_view: Vec<u16>,
}

impl Baked {
    /// Whether texel `i` was seen by some view.
    pub fn known(&self, i: usize) -> bool {
        self.weight[i] > 0.0
    }

    /// The coverage as a mask.
    pub fn known_mask(&self) -> Vec<bool> {
        self.weight.iter().map(|&w| w > 0.0).collect()
    }
}

/// Whether world point `p` with normal `n` is visible in `g`, and if so at which continuous
/// pixel position and with which |cos|.
pub fn visibility(g: &GBuffer, triangle: u32, p: Vec3, n: Vec3, depth_tolerance: f32) -> Option<([f32; 2], f32)> {
    visibility_above(g, triangle, p, n, depth_tolerance, 0.0)
}

/// [`visibility`], rejecting views that see the point at |cos| below `min_similarity` before
/// touching the G-buffer (most rejections need no memory access at all).
pub fn visibility_above(g: &GBuffer, triangle: u32, p: Vec3, n: Vec3, depth_tolerance: f32, min_similarity: f32) -> Option<([f32; 2], f32)> {
    let cam = &g.camera;
    let to_cam = normalize(sub(cam.eye, p));
    let cos = dot(n, to_cam);
    let sim = cos.abs();
    if sim < min_similarity {
        return None;
    }
    let c = cam.to_camera(p);
    let px = cam.project_camera_space(c, g.width, g.height)?;
    let (x, y) = (px[0].floor() as i64, px[1].floor() as i64);
    if x < 0 || y < 0 || x >= g.width as i64 || y >= g.height as i64 {
        return None;
    }
    let i = g.index(x as u32, y as u32);
    let gt = g.triangle[i];
    if gt == NONE {
        return None;
    }
    let same_triangle = gt == triangle;
    // A surface seen from behind is visible only when it is the one rendered there (thin,
    // single-sided geometry); otherwise it is the far side of something.
    if same_triangle {
        return Some((px, sim));
    }
    if cos <= 0.0 {
        return None;
    }
    let depth = -c[2];
    // One pixel covers depth·2·tan(fov/2)/H of surface at normal incidence; slanted surfaces
    // change depth faster across a pixel.
    let footprint = depth * 2.0 / (cam.focal() * g.height as f32);
    let tol = depth_tolerance * footprint / sim.max(0.2);
    if (g.depth[i] - depth).abs() > tol || length(sub(g.position[i], p)) > 2.0 * tol + footprint {
        return None;
    }
    Some((px, sim))
}

/// Bilinear sample of `img` at continuous pixel position `px`, using only pixels covered in
/// `g` (so silhouettes do not blend in the background).
pub fn sample_covered(img: &Image, g: &GBuffer, px: [f32; 2]) -> Option<[f32; 4]> {
    let (x, y) = (px[0] - 0.5, px[1] - 0.5);
    let (x0, y0) = (x.floor() as i64, y.floor() as i64);
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let mut acc = [0.0f32; 4];
    let mut wsum = 0.0f32;
    for (dx, dy, w) in [(0, 0, (1.0 - fx) * (1.0 - fy)), (1, 0, fx * (1.0 - fy)), (0, 1, (1.0 - fx) * fy), (1, 1, fx * fy)] {
        let (sx, sy) = (x0 + dx, y0 + dy);
        if sx < 0 || sy < 0 || sx >= img.width as i64 || sy >= img.height as i64 || w <= 0.0 {
            continue;
        }
        let i = sy as usize * img.width as usize + sx as usize;
        if g.mask[i] <= 0.0 {
            continue;
        }
        let c = img.pixels[i];
        for k in 0..4 {
            acc[k] += w * c[k];
        }
        wsum += w;
    }
    (wsum > 0.0).then(|| acc.map(|a| a / wsum))
}

/// sim^k, with integer exponents (the reference's 1 and 6) by multiplication.
#[inline]
fn weight(sim: f32, k: f32) -> f32 {
    if k == 1.0 {
        sim
    } else if k.fract() == 0.0 && (0.0..=16.0).contains(&k) {
        sim.powi(k as i32)
    } else {
        sim.powf(k)
    }
}

/// Most images one bake can carry (per-texel accumulators live on the stack).
pub const MAX_IMAGES: usize = 8;

/// Bakes `views` into the atlas (at most [`MAX_IMAGES`] images per view; extra are ignored).
///
/// Work is split into 64×64-texel tiles, and within a tile view by view: the texels of a tile
/// land in one small region of each view, so that view's G-buffer and images stay in cache.
pub fn bake(atlas: &UvAtlas, views: &[BakeView<'_>], options: &BakeOptions) -> Baked {
    const TILE: usize = 64;
    let n_images = views.first().map_or(0, |v| v.images.len()).min(MAX_IMAGES);
    let exp: Vec<f32> = (0..n_images).map(|k| options.exponents.get(k).copied().unwrap_or(1.0)).collect();
    let s = atlas.size as usize;
    let tiles_x = s.div_ceil(TILE);
    struct TileOut {
        x0: usize,
        y0: usize,
        tw: usize,
        th: usize,
        values: Vec<[f32; 4]>,
        weight: Vec<f32>,
        best: Vec<f32>,
        best_view: Vec<u16>,
    }
    let tiles: Vec<TileOut> = (0..tiles_x * tiles_x)
        .into_par_iter()
        .map(|t| {
            let (x0, y0) = ((t % tiles_x) * TILE, (t / tiles_x) * TILE);
            let (tw, th) = (TILE.min(s - x0), TILE.min(s - y0));
            let n = tw * th;
            let mut sums = vec![[0.0f32; 4]; n * n_images];
            let mut wsums = vec![0.0f32; n * n_images];
            let mut out =
                TileOut { x0, y0, tw, th, values: vec![[0.0; 4]; n * n_images], weight: vec![0.0; n], best: vec![0.0; n], best_view: vec![u16::MAX; n] };
            let texels: Vec<(usize, usize)> = (0..n)
                .filter_map(|k| {
                    let i = (y0 + k / tw) * s + x0 + k % tw;
                    atlas.in_chart(i).then_some((k, i))
                })
                .collect();
            if texels.is_empty() {
                return out;
            }
            for (v, view) in views.iter().enumerate() {
                for &(k, i) in &texels {
                    let Some((px, sim)) =
                        visibility_above(view.gbuffer, atlas.triangle[i], atlas.position[i], atlas.normal[i], options.depth_tolerance, options.min_similarity)
                    else {
                        continue;
                    };
                    let mut any = false;
                    for (m, img) in view.images.iter().take(n_images).enumerate() {
                        if let Some(c) = sample_covered(img, view.gbuffer, px) {
                            let w = weight(sim, exp[m]);
                            let acc = &mut sums[k * n_images + m];
                            for ch in 0..4 {
                                acc[ch] += w * c[ch];
                            }
                            wsums[k * n_images + m] += w;
                            any = true;
                        }
                    }
                    if any {
                        out.weight[k] += sim;
                        if sim > out.best[k] {
                            out.best[k] = sim;
                            out.best_view[k] = v as u16;
                        }
                    }
                }
            }
            for k in 0..n {
                for m in 0..n_images {
                    let w = wsums[k * n_images + m];
                    if w > 0.0 {
                        let a = sums[k * n_images + m];
                        out.values[m * n + k] = [a[0] / w, a[1] / w, a[2] / w, 1.0];
                    }
                }
            }
            out
        })
        .collect();
    let size = atlas.size;
    let mut maps: Vec<Image> = (0..n_images).map(|_| Image::new(size, size, [0.0; 4])).collect();
    let mut weight = vec![0.0f32; s * s];
    let mut best_similarity = vec![0.0f32; s * s];
    let mut best_view = vec![u16::MAX; s * s];
    for t in tiles {
        let n = t.tw * t.th;
        for row in 0..t.th {
            let dst = (t.y0 + row) * s + t.x0;
            let src = row * t.tw;
            for (m, map) in maps.iter_mut().enumerate() {
                map.pixels[dst..dst + t.tw].copy_from_slice(&t.values[m * n + src..m * n + src + t.tw]);
            }
            weight[dst..dst + t.tw].copy_from_slice(&t.weight[src..src + t.tw]);
            best_similarity[dst..dst + t.tw].copy_from_slice(&t.best[src..src + t.tw]);
            best_view[dst..dst + t.tw].copy_from_slice(&t.best_view[src..src + t.tw]);
        }
    }
    Baked { maps, weight, best_similarity, best_view }
}
