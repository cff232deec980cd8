//! Projecting UV maps into a view (UV → view): what the current textures look like from a
//! camera, and which pixels are already known. The progressive estimator initialises known
//! regions from this.

use rayon::prelude::*;

use matany_render::{GBuffer, Image};

/// Bilinear lookup in a UV map at `uv`, using only `known` texels; texel centres at
/// (i + ½)/size, repeat wrapping.
pub fn sample_uv(map: &Image, known: &[bool], uv: [f32; 2]) -> Option<[f32; 4]> {
    let (w, h) = (map.width as i64, map.height as i64);
    let (x, y) = (uv[0] * w as f32 - 0.5, uv[1] * h as f32 - 0.5);
    if !(x.is_finite() && y.is_finite()) {
        return None;
    }
    let (x0, y0) = (x.floor() as i64, y.floor() as i64);
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let mut acc = [0.0f32; 4];
    let mut wsum = 0.0f32;
    for (dx, dy, wt) in [(0, 0, (1.0 - fx) * (1.0 - fy)), (1, 0, fx * (1.0 - fy)), (0, 1, (1.0 - fx) * fy), (1, 1, fx * fy)] {
        let i = ((y0 + dy).rem_euclid(h) * w + (x0 + dx).rem_euclid(w)) as usize;
        if wt > 0.0 && known[i] {
            for k in 0..4 {
                acc[k] += wt * map.pixels[i][k];
            }
            wsum += wt;
        }
    }
    (wsum > 0.0).then(|| acc.map(|a| a / wsum))
}

/// Whether the texel nearest `uv` is known.
pub fn known_at(known: &[bool], size: u32, uv: [f32; 2]) -> bool {
    let s = size as i64;
    let x = ((uv[0] * size as f32).floor() as i64).rem_euclid(s);
    let y = ((uv[1] * size as f32).floor() as i64).rem_euclid(s);
    known[(y * s + x) as usize]
}

/// Renders `maps` (all of one size, with `known` texels) into the view of `g`. Returns one
/// image per map (`background` where empty or unknown) and the per-pixel known mask.
pub fn project(maps: &[&Image], known: &[bool], g: &GBuffer, background: [f32; 4]) -> (Vec<Image>, Vec<bool>) {
    let per_pixel: Vec<(bool, Vec<[f32; 4]>)> = (0..g.len())
        .into_par_iter()
        .map(|i| {
            if g.mask[i] <= 0.0 {
                return (false, Vec::new());
            }
            let uv = g.uv[i];
            // Known when any texel of the bilinear footprint is: pixels on a chart's edge map
            // to texel centres just outside it.
            let Some(first) = maps.first().and_then(|m| sample_uv(m, known, uv)) else {
                return (false, Vec::new());
            };
            let mut values = vec![first];
            values.extend(maps[1..].iter().map(|m| sample_uv(m, known, uv).unwrap_or(background)));
            (true, values)
        })
        .collect();
    let mut images: Vec<Image> = maps.iter().map(|_| Image::new(g.width, g.height, background)).collect();
    let mut mask = Vec::with_capacity(per_pixel.len());
    for (i, (k, values)) in per_pixel.into_iter().enumerate() {
        for (img, v) in images.iter_mut().zip(values) {
            img.pixels[i] = v;
        }
        mask.push(k);
    }
    (images, mask)
}
