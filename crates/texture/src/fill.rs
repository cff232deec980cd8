//! Seam padding and hole filling in UV space.
//!
//! - [`pad`] grows every chart outward by N texels (gutters), never writing inside a chart.
//! - [`fill_holes_3d`] gives chart texels that no view saw the value of the nearest known
//!   surface point in 3D, which crosses seams: the two sides of a UV seam are far apart in the
//!   atlas but touch on the surface. The reference cannot do this; it fills in 2D only.
//! - [`fill_voronoi`] gives every remaining texel the value of its nearest known texel in UV,
//!   as the reference's `lib/voronoi.py` does (it uses jump flooding; an exact linear-time
//!   distance transform is used here, see [`nearest_known`]).

use rayon::prelude::*;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use matany_render::Image;

use crate::atlas::UvAtlas;

/// For every texel, the index of the nearest `known` texel in UV (exact Euclidean distance)
/// and the squared distance to it; (`u32::MAX`, ∞) when nothing is known.
///
/// Felzenszwalb & Huttenlocher's separable distance transform with the argmin carried along:
/// a sweep down and up each column, then the lower envelope of parabolas along each row —
/// linear in the number of texels, where jump flooding needs log₂(size) full passes.
pub fn nearest_known(known: &[bool], width: u32, height: u32) -> (Vec<u32>, Vec<f32>) {
    let (w, h) = (width as usize, height as usize);
    const NO: u32 = u32::MAX;
    // Pass 1: per column, the nearest known row above or below (as a row index).
    let columns: Vec<Vec<u32>> = (0..w)
        .into_par_iter()
        .map(|x| {
            let mut row = vec![NO; h];
            let mut last = NO;
            for y in 0..h {
                if known[y * w + x] {
                    last = y as u32;
                }
                row[y] = last;
            }
            let mut next = NO;
            for y in (0..h).rev() {
                if known[y * w + x] {
                    next = y as u32;
                }
                let better = match (row[y], next) {
                    (NO, n) => n,
                    (p, NO) => p,
                    (p, n) => {
                        if (y as i64 - p as i64).abs() <= (n as i64 - y as i64).abs() {
                            p
                        } else {
                            n
                        }
                    }
                };
                row[y] = better;
            }
            row
        })
        .collect();
    // Pass 2: per row, minimise (x − x')² + g(x')² over x'.
    let rows: Vec<(Vec<u32>, Vec<f32>)> = (0..h)
        .into_par_iter()
        .map(|y| {
            let g2 = |x: usize| -> f64 {
                let r = columns[x][y];
                if r == NO {
                    f64::INFINITY
                } else {
                    let d = y as f64 - r as f64;
                    d * d
                }
            };
            // Lower envelope of the parabolas with finite height.
            let mut v: Vec<usize> = Vec::with_capacity(w);
            let mut z: Vec<f64> = Vec::with_capacity(w + 1);
            for q in 0..w {
                let fq = g2(q);
                if !fq.is_finite() {
                    continue;
                }
                loop {
                    let Some(&p) = v.last() else {
                        v.push(q);
                        z.clear();
                        z.push(f64::NEG_INFINITY);
                        break;
                    };
                    let fp = g2(p);
                    let s = ((fq + (q * q) as f64) - (fp + (p * p) as f64)) / (2.0 * (q as f64 - p as f64));
                    if s <= *z.last().unwrap_or(&f64::NEG_INFINITY) {
                        v.pop();
                        z.pop();
                        continue;
                    }
                    v.push(q);
                    z.push(s);
                    break;
                }
            }
            let mut seed = vec![NO; w];
            let mut dist = vec![f32::INFINITY; w];
            if v.is_empty() {
                return (seed, dist);
            }
            let mut k = 0;
            for x in 0..w {
                while k + 1 < v.len() && z[k + 1] < x as f64 {
                    k += 1;
                }
                let p = v[k];
                let d = (x as f64 - p as f64).powi(2) + g2(p);
                seed[x] = (columns[p][y] as usize * w + p) as u32;
                dist[x] = d as f32;
            }
            (seed, dist)
        })
        .collect();
    let mut seed = Vec::with_capacity(w * h);
    let mut dist = Vec::with_capacity(w * h);
    for (s, d) in rows {
        seed.extend(s);
        dist.extend(d);
    }
    (seed, dist)
}

/// Seam padding: every texel outside the charts within `texels` of a known texel takes the
/// nearest known value. Texels inside charts are never written.
pub fn pad(img: &mut Image, known: &mut [bool], atlas: &UvAtlas, texels: u32) {
    pad_maps(&mut [img], known, atlas, texels);
}

fn pad_maps(maps: &mut [&mut Image], known: &mut [bool], atlas: &UvAtlas, texels: u32) -> usize {
    let (seed, dist) = nearest_known(known, atlas.size, atlas.size);
    let limit = (texels as f32 + 0.5).powi(2);
    let mut n = 0;
    for i in 0..known.len() {
        if !known[i] && !atlas.in_chart(i) && dist[i] <= limit && seed[i] != u32::MAX {
            for m in maps.iter_mut() {
                m.pixels[i] = m.pixels[seed[i] as usize];
            }
            known[i] = true;
            n += 1;
        }
    }
    n
}

/// Fills chart texels that are not `known` from the nearest known surface point in 3D.
/// Returns how many texels were filled.
pub fn fill_holes_3d(img: &mut Image, known: &mut [bool], atlas: &UvAtlas) -> usize {
    fill_holes_3d_maps(&mut [img], known, atlas)
}

fn fill_holes_3d_maps(maps: &mut [&mut Image], known: &mut [bool], atlas: &UvAtlas) -> usize {
    let s = atlas.size as usize;
    let holes: Vec<usize> = (0..atlas.len()).filter(|&i| atlas.in_chart(i) && !known[i]).collect();
    if holes.is_empty() {
        return 0;
    }
    // Candidate sources: known chart texels on the edge of the known region (next to a hole
    // or to a chart border); the nearest known point to any hole is always such a texel.
    let sources: Vec<usize> = (0..atlas.len())
        .into_par_iter()
        .filter(|&i| {
            if !(known[i] && atlas.in_chart(i)) {
                return false;
            }
            let (x, y) = (i % s, i / s);
            [(0i64, 1i64), (1, 0), (0, -1), (-1, 0)].iter().any(|(dx, dy)| {
                let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                if nx < 0 || ny < 0 || nx >= s as i64 || ny >= s as i64 {
                    return true;
                }
                let j = ny as usize * s + nx as usize;
                !atlas.in_chart(j) || !known[j]
            })
        })
        .collect();
    if sources.is_empty() {
        return 0;
    }
    let points: Vec<[f32; 3]> = sources.iter().map(|&i| atlas.position[i]).collect();
    let Ok(tree) = ImmutableKdTree::<f32, 3>::new_from_slice(&points) else { return 0 };
    let from: Vec<(usize, usize)> = holes
        .par_iter()
        .map(|&i| {
            let nearest = tree.query(&atlas.position[i]).nearest_one::<SquaredEuclidean<f32>>().execute();
            (i, sources[nearest.item as usize])
        })
        .collect();
    for &(i, src) in &from {
        for m in maps.iter_mut() {
            m.pixels[i] = m.pixels[src];
        }
        known[i] = true;
    }
    from.len()
}

/// Gives every unknown texel the value of its nearest known texel in UV (the reference's
/// nearest-seed Voronoi fill). Returns how many texels were filled; none are left unknown
/// unless none was known.
pub fn fill_voronoi(img: &mut Image, known: &mut [bool]) -> usize {
    fill_voronoi_maps(&mut [img], known)
}

fn fill_voronoi_maps(maps: &mut [&mut Image], known: &mut [bool]) -> usize {
    let Some(first) = maps.first() else { return 0 };
    let (seed, _) = nearest_known(known, first.width, first.height);
    let mut n = 0;
    for i in 0..known.len() {
        if !known[i] && seed[i] != u32::MAX {
            for m in maps.iter_mut() {
                m.pixels[i] = m.pixels[seed[i] as usize];
            }
            known[i] = true;
            n += 1;
        }
    }
    n
}

/// What [`fill_all`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FillStats {
    /// Chart texels filled from 3D neighbours.
    pub holes_3d: usize,
    /// Texels written by seam padding.
    pub padded: usize,
    /// Texels filled by the final nearest-seed pass.
    pub voronoi: usize,
}

/// The full treatment for one map: 3D hole filling inside charts, `padding` texels of
/// gutter, then nearest-seed fill of everything left, so no texel stays empty.
pub fn fill_all(img: &mut Image, known: &mut [bool], atlas: &UvAtlas, padding: u32) -> FillStats {
    fill_all_maps(&mut [img], known, atlas, padding)
}

/// [`fill_all`] for several maps that share one known mask (albedo, rm, bump baked
/// together): the searches run once and every map is filled from the same sources.
pub fn fill_all_maps(maps: &mut [&mut Image], known: &mut [bool], atlas: &UvAtlas, padding: u32) -> FillStats {
    let holes_3d = fill_holes_3d_maps(maps, known, atlas);
    let padded = pad_maps(maps, known, atlas, padding);
    let voronoi = fill_voronoi_maps(maps, known);
    FillStats { holes_3d, padded, voronoi }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_known_matches_brute_force() {
        let (w, h) = (37u32, 23u32);
        let mut state = 7u32;
        let known: Vec<bool> = (0..w * h)
            .map(|_| {
                state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
                (state >> 16).is_multiple_of(29)
            })
            .collect();
        let (seed, dist) = nearest_known(&known, w, h);
        for i in 0..(w * h) as usize {
            let (x, y) = ((i % w as usize) as i64, (i / w as usize) as i64);
            let best = (0..(w * h) as usize)
                .filter(|&j| known[j])
                .map(|j| {
                    let (a, b) = ((j % w as usize) as i64, (j / w as usize) as i64);
                    (x - a).pow(2) + (y - b).pow(2)
                })
                .min()
                .unwrap();
            assert_eq!(dist[i] as i64, best, "texel {i}");
            let s = seed[i] as usize;
            assert!(known[s]);
            let (a, b) = ((s % w as usize) as i64, (s / w as usize) as i64);
            assert_eq!((x - a).pow(2) + (y - b).pow(2), best);
        }
    }
}
