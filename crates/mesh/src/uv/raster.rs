//! Rasterizing triangles in UV space: which triangle covers each texel centre, and where.
//!
//! Texel (x, y) has its centre at uv = ((x + ½)/W, (y + ½)/H) (glTF convention: row 0 at the
//! top). Vertices are snapped to 1/256 texel and edge functions are evaluated in integers
//! with a top-left fill rule, so a texel centre on an edge shared by two triangles belongs to
//! exactly one of them: coverage counts are exact, which the overlap test relies on.

use rayon::prelude::*;

/// Sub-texel precision of snapped vertices (bits).
const SUBPIXEL_BITS: u32 = 8;
const SUBPIXEL: f64 = (1 << SUBPIXEL_BITS) as f64;
/// Rows per parallel band.
const BAND: usize = 16;

/// No triangle covers this texel.
pub const EMPTY: u32 = u32::MAX;

/// The result of [`rasterize`].
#[derive(Clone, Debug)]
pub struct UvRaster {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// Per texel, row-major: the first triangle (lowest index) covering its centre, or [`EMPTY`].
    pub triangle: Vec<u32>,
    /// Per texel: barycentric weights of the centre in that triangle (sum 1).
    pub bary: Vec<[f32; 3]>,
    /// Texels whose centre is covered by more than one triangle.
    pub overlapping: u64,
    /// Texels covered by more than one triangle of the same group (see [`rasterize`]).
    pub overlapping_within_group: u64,
    /// Texels covered at least once.
    pub covered: u64,
}

impl UvRaster {
    /// Row-major index of texel (x, y).
    pub fn index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }
}

struct Prepared {
    /// Snapped vertex coordinates (fixed point), oriented counter-clockwise in (x right, y down)
    /// image space... i.e. positive signed area.
    v: [[i64; 2]; 3],
    /// Permutation back to the triangle's own corner order (for barycentrics).
    order: [usize; 3],
    area2: i64,
    rows: (usize, usize),
    cols: (usize, usize),
}

fn prepare(uv: [[f32; 2]; 3], w: u32, h: u32) -> Option<Prepared> {
    if !uv.iter().flatten().all(|c| c.is_finite()) {
        return None;
    }
    let snap = |p: [f32; 2]| {
        [(p[0] as f64 * w as f64 * SUBPIXEL).round().clamp(-4e15, 4e15) as i64, (p[1] as f64 * h as f64 * SUBPIXEL).round().clamp(-4e15, 4e15) as i64]
    };
    let mut v = uv.map(snap);
    let mut order = [0, 1, 2];
    let mut area2 = (v[1][0] - v[0][0]) as i128 * (v[2][1] - v[0][1]) as i128 - (v[1][1] - v[0][1]) as i128 * (v[2][0] - v[0][0]) as i128;
    if area2 == 0 {
        return None;
    }
    if area2 < 0 {
        v.swap(1, 2);
        order.swap(1, 2);
        area2 = -area2;
    }
    // Texel centres are at (k + ½)·SUBPIXEL; find the range of k whose centres can be inside.
    let lo = |a: i64| ((a as f64 / SUBPIXEL) - 0.5).ceil().max(0.0) as usize;
    let hi = |a: i64, n: u32| (((a as f64 / SUBPIXEL) - 0.5).floor() + 1.0).clamp(0.0, n as f64) as usize;
    let (xmin, xmax) = (v.iter().map(|p| p[0]).min()?, v.iter().map(|p| p[0]).max()?);
    let (ymin, ymax) = (v.iter().map(|p| p[1]).min()?, v.iter().map(|p| p[1]).max()?);
    let rows = (lo(ymin), hi(ymax, h));
    let cols = (lo(xmin), hi(xmax, w));
    if rows.0 >= rows.1 || cols.0 >= cols.1 || area2 > i64::MAX as i128 {
        return None;
    }
    Some(Prepared { v, order, area2: area2 as i64, rows, cols })
}

/// Edge function of edge a→b at p, with the top-left rule folded in as a bias: a point exactly
/// on an edge counts only for top or left edges (in a y-down image with positive area).
#[inline]
fn edge(a: [i64; 2], b: [i64; 2], p: [i64; 2]) -> (i128, bool) {
    let e = (b[0] - a[0]) as i128 * (p[1] - a[1]) as i128 - (b[1] - a[1]) as i128 * (p[0] - a[0]) as i128;
    // With y down and positive area (clockwise on screen), a top edge is horizontal going
    // right... in these coordinates: dy == 0 && dx < 0, a left edge has dy > 0.
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let top_left = (dy == 0 && dx < 0) || dy > 0;
    (e, top_left)
}

/// Rasterizes `triangles` (indexing `uvs`) into a `width × height` texel grid.
///
/// `groups`, if given, assigns each triangle a group (e.g. its material); overlaps between
/// triangles of the same group are counted separately. Multi-threaded over row bands;
/// deterministic (the lowest-index triangle wins a texel).
pub fn rasterize(uvs: &[[f32; 2]], triangles: &[[u32; 3]], groups: Option<&[u32]>, width: u32, height: u32) -> UvRaster {
    let w = width as usize;
    let n_texels = w * height as usize;
    let prepared: Vec<Option<Prepared>> = triangles
        .par_iter()
        .map(|t| {
            let uv = t.map(|i| uvs.get(i as usize).copied().unwrap_or([f32::NAN; 2]));
            prepare(uv, width, height)
        })
        .collect();
    let n_bands = (height as usize).div_ceil(BAND).max(1);
    let mut bands: Vec<Vec<u32>> = vec![Vec::new(); n_bands];
    for (t, p) in prepared.iter().enumerate() {
        if let Some(p) = p {
            for band in p.rows.0 / BAND..=((p.rows.1 - 1) / BAND) {
                bands[band].push(t as u32);
            }
        }
    }
    let group_of = |t: u32| groups.map_or(0, |g| g.get(t as usize).copied().unwrap_or(0));
    if groups.is_some() {
        // Same-group triangles then reach a texel one after another, so comparing with the
        // last group seen there finds every within-group overlap.
        for band in &mut bands {
            band.sort_by_key(|&t| (group_of(t), t));
        }
    }
    let mut triangle = vec![EMPTY; n_texels];
    let mut bary = vec![[0.0f32; 3]; n_texels];
    let counts: Vec<(u64, u64, u64)> = triangle
        .par_chunks_mut(w * BAND)
        .zip(bary.par_chunks_mut(w * BAND))
        .enumerate()
        .map(|(band, (tri_rows, bary_rows))| {
            let y0 = band * BAND;
            let y1 = (y0 + BAND).min(height as usize);
            let (mut overlapping, mut within, mut covered) = (0u64, 0u64, 0u64);
            // Per texel of the band: the last group seen, and whether the texel was already
            // counted as overlapping (bit 0) and as overlapping within a group (bit 1).
            let mut last_group = vec![u32::MAX; tri_rows.len()];
            let mut counted = vec![0u8; tri_rows.len()];
            for &t in &bands[band] {
                let Some(p) = &prepared[t as usize] else { continue };
                let g = group_of(t);
                for y in p.rows.0.max(y0)..p.rows.1.min(y1) {
                    let py = (y as i64 * 2 + 1) << (SUBPIXEL_BITS - 1);
                    for x in p.cols.0..p.cols.1 {
                        let px = (x as i64 * 2 + 1) << (SUBPIXEL_BITS - 1);
                        let q = [px, py];
                        let (e0, t0) = edge(p.v[1], p.v[2], q);
                        let (e1, t1) = edge(p.v[2], p.v[0], q);
                        let (e2, t2) = edge(p.v[0], p.v[1], q);
                        let inside = |e: i128, tl: bool| e > 0 || (e == 0 && tl);
                        if !(inside(e0, t0) && inside(e1, t1) && inside(e2, t2)) {
                            continue;
                        }
                        let i = (y - y0) * w + x;
                        let prev = tri_rows[i];
                        if prev == EMPTY {
                            covered += 1;
                        } else {
                            if counted[i] & 1 == 0 {
                                overlapping += 1;
                                counted[i] |= 1;
                            }
                            if last_group[i] == g && counted[i] & 2 == 0 {
                                within += 1;
                                counted[i] |= 2;
                            }
                        }
                        last_group[i] = g;
                        if prev == EMPTY || t < prev {
                            tri_rows[i] = t;
                            let a = p.area2 as f64;
                            let mut b = [0.0f32; 3];
                            b[p.order[0]] = (e0 as f64 / a) as f32;
                            b[p.order[1]] = (e1 as f64 / a) as f32;
                            b[p.order[2]] = (e2 as f64 / a) as f32;
                            bary_rows[i] = b;
                        }
                    }
                }
            }
            (overlapping, within, covered)
        })
        .collect();
    let (overlapping, overlapping_within_group, covered) = counts.iter().fold((0, 0, 0), |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2));
    UvRaster { width, height, triangle, bary, overlapping, overlapping_within_group, covered }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_triangles_of_a_square_cover_every_texel_exactly_once() {
        let uvs = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let tris = [[0, 1, 2], [0, 2, 3]];
        for size in [1, 7, 64] {
            let r = rasterize(&uvs, &tris, None, size, size);
            assert_eq!(r.covered, (size * size) as u64, "size {size}");
            assert_eq!(r.overlapping, 0, "size {size}");
        }
    }

    #[test]
    fn barycentrics_reproduce_the_texel_centre() {
        let uvs = [[0.1, 0.2], [0.9, 0.3], [0.4, 0.95]];
        let r = rasterize(&uvs, &[[0, 1, 2]], None, 32, 32);
        assert!(r.covered > 100);
        for y in 0..32 {
            for x in 0..32 {
                let i = r.index(x, y);
                if r.triangle[i] == EMPTY {
                    continue;
                }
                let b = r.bary[i];
                let u = b[0] * uvs[0][0] + b[1] * uvs[1][0] + b[2] * uvs[2][0];
                let v = b[0] * uvs[0][1] + b[1] * uvs[1][1] + b[2] * uvs[2][1];
                assert!((u - (x as f32 + 0.5) / 32.0).abs() < 1e-4 && (v - (y as f32 + 0.5) / 32.0).abs() < 1e-4);
                assert!(b.iter().all(|&w| w >= -1e-6));
            }
        }
    }

    #[test]
    fn overlaps_are_counted_per_group() {
        // The same square twice: every texel overlaps; only group 0 overlaps itself.
        let uvs = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let tris = [[0, 1, 2], [0, 2, 3], [0, 1, 2], [0, 2, 3], [0, 2, 1]];
        let r = rasterize(&uvs, &tris, Some(&[0, 0, 1, 1, 0]), 16, 16);
        assert_eq!(r.covered, 256);
        assert_eq!(r.overlapping, 256);
        // Triangle 4 (group 0) is triangle 0 (group 0) wound the other way: it overlaps
        // exactly the texels triangle 0 won, which include half the square (120 texels).
        let won_by_0 = r.triangle.iter().filter(|&&t| t == 0).count() as u64;
        assert!(won_by_0 >= 120);
        assert_eq!(r.overlapping_within_group, won_by_0);
        assert!(r.triangle.iter().all(|&t| t < 2), "the lowest index must win");
    }
}
