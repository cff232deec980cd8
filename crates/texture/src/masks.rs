//! Per-view region masks (Text2Tex's `build_diffusion_mask`, official-pipeline.md §4) and the
//! morphology they use: which pixels of a view are new (never textured), which are updated
//! (this view sees them best, or they border new regions), and which are kept.

use rayon::prelude::*;

use matany_mesh::uv::raster::EMPTY;
use matany_render::GBuffer;

use crate::atlas::UvAtlas;
use crate::bake::visibility;

/// Morphological erosion with a `kernel`×`kernel` square, `iterations` times, as OpenCV's
/// `cv2.erode` with its default border (outside the image counts as set).
pub fn erode(mask: &[bool], width: u32, height: u32, kernel: u32, iterations: u32) -> Vec<bool> {
    morph(mask, width, height, kernel, iterations, true)
}

/// Morphological dilation (outside the image counts as unset).
pub fn dilate(mask: &[bool], width: u32, height: u32, kernel: u32, iterations: u32) -> Vec<bool> {
    morph(mask, width, height, kernel, iterations, false)
}

fn morph(mask: &[bool], width: u32, height: u32, kernel: u32, iterations: u32, erode: bool) -> Vec<bool> {
    let (w, h) = (width as usize, height as usize);
    let r = (kernel / 2) as i64;
    let mut cur = mask.to_vec();
    for _ in 0..iterations {
        // Separable: rows, then columns. Erosion is AND over the window, dilation OR.
        let pass = |src: &[bool], horizontal: bool| -> Vec<bool> {
            (0..w * h)
                .into_par_iter()
                .map(|i| {
                    let (x, y) = ((i % w) as i64, (i / w) as i64);
                    let mut acc = erode;
                    for d in -r..=r {
                        let (nx, ny) = if horizontal { (x + d, y) } else { (x, y + d) };
                        let v = if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 { erode } else { src[ny as usize * w + nx as usize] };
                        if erode { acc &= v } else { acc |= v }
                    }
                    acc
                })
                .collect()
        };
        let rows = pass(&cur, true);
        cur = pass(&rows, false);
    }
    cur
}

/// The reference's known-region blend mask (official-pipeline.md §2): 1 where materials are
/// known or the pixel is background — `1 − new` — eroded by a 5×5 square four times (at 768²)
/// so that generated content overlaps the known region's rim.
pub fn blend_mask(new: &[bool], width: u32, height: u32) -> Vec<bool> {
    let known_or_background: Vec<bool> = new.iter().map(|&n| !n).collect();
    erode(&known_or_background, width, height, 5, 4)
}

/// For every chart texel, the view (among all planned views) that sees it at the highest
/// |cos|: Text2Tex's similarity cache. `u16::MAX` where no view sees it.
pub fn best_views(atlas: &UvAtlas, views: &[&GBuffer], depth_tolerance: f32) -> Vec<u16> {
    (0..atlas.len())
        .into_par_iter()
        .map(|i| {
            if atlas.triangle[i] == EMPTY {
                return u16::MAX;
            }
            let mut best = (0.0f32, u16::MAX);
            for (v, g) in views.iter().enumerate() {
                if let Some((_, sim)) = visibility(g, atlas.triangle[i], atlas.position[i], atlas.normal[i], depth_tolerance)
                    && sim > best.0
                {
                    best = (sim, v as u16);
                }
            }
            best.1
        })
        .collect()
}

/// Settings for [`region_masks`].
#[derive(Clone, Copy, Debug)]
pub struct MaskOptions {
    /// Pixels seen at |cos| below this are not valid for generation (test.sh `view_threshold`).
    pub view_threshold: f32,
    /// Width in pixels of the band around new regions that is regenerated too, so new and old
    /// content meet without a visible edge.
    pub boundary: u32,
}

impl Default for MaskOptions {
    fn default() -> Self {
        MaskOptions { view_threshold: 0.1, boundary: 2 }
    }
}

/// The three regions of a view.
#[derive(Clone, Debug, PartialEq)]
pub struct RegionMasks {
    /// Covered and seen at a usable angle.
    pub valid: Vec<bool>,
    /// Valid and not textured yet: generate.
    pub new: Vec<bool>,
    /// Textured, but this view sees it best or it borders a new region: regenerate.
    pub update: Vec<bool>,
    /// Textured and left as it is.
    pub keep: Vec<bool>,
}

/// Builds the region masks of view `view` (index into the views `best_view` was made from)
/// from its G-buffer, the per-pixel known mask (from [`crate::project::project`]) and the
/// similarity cache.
pub fn region_masks(g: &GBuffer, known: &[bool], best_view: &[u16], atlas_size: u32, view: u16, options: &MaskOptions) -> RegionMasks {
    let n = g.len();
    let valid: Vec<bool> = (0..n).map(|i| g.mask[i] > 0.0 && g.similarity[i] >= options.view_threshold).collect();
    let new: Vec<bool> = (0..n).map(|i| valid[i] && !known[i]).collect();
    let band = dilate(&new, g.width, g.height, 3, options.boundary);
    let owns = |i: usize| {
        let s = atlas_size as i64;
        let uv = g.uv[i];
        let x = ((uv[0] * atlas_size as f32).floor() as i64).rem_euclid(s);
        let y = ((uv[1] * atlas_size as f32).floor() as i64).rem_euclid(s);
        best_view[(y * s + x) as usize] == view
    };
    let update: Vec<bool> = (0..n).map(|i| valid[i] && known[i] && (band[i] || owns(i))).collect();
    let keep: Vec<bool> = (0..n).map(|i| valid[i] && known[i] && !update[i]).collect();
    RegionMasks { valid, new, update, keep }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erosion_and_dilation_by_a_square() {
        // A 9×9 block in a 21×21 image: a 5×5 erosion removes 2 texels from each side per pass.
        let (w, h) = (21u32, 21u32);
        let mask: Vec<bool> = (0..w * h).map(|i| (6..15).contains(&(i % w)) && (6..15).contains(&(i / w))).collect();
        let e = erode(&mask, w, h, 5, 1);
        assert_eq!(e.iter().filter(|&&b| b).count(), 5 * 5);
        let e2 = erode(&mask, w, h, 5, 2);
        assert_eq!(e2.iter().filter(|&&b| b).count(), 1);
        let d = dilate(&mask, w, h, 3, 2);
        assert_eq!(d.iter().filter(|&&b| b).count(), 13 * 13);
        // The image border does not erode (cv2's default border).
        let full = vec![true; (w * h) as usize];
        assert!(erode(&full, w, h, 5, 4).iter().all(|&b| b));
        // The blend mask shrinks the known region by 4 × 2 = 8 pixels around a new region.
        let new: Vec<bool> = (0..w * h).map(|i| i % w == 10 && i / w == 10).collect();
        let b = blend_mask(&new, w, h);
        assert!(!b[(10 * w + 18) as usize] && b[(10 * w + 19) as usize]);
    }
}
