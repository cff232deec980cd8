//! The triangle rasterizer: visibility per pixel sample, multi-threaded over screen tiles.
//!
//! Vertices are clipped against the near plane in camera space, projected, and snapped to
//! 1/256 pixel; coverage uses integer edge functions with a top-left fill rule, so a sample on
//! an edge shared by two triangles belongs to exactly one. Barycentrics are perspective
//! correct (1/w interpolated in screen space). Depth ties go to the lower triangle index, so
//! the result never depends on thread scheduling.

use rayon::prelude::*;

use crate::camera::Camera;
use crate::math::Vec3;

const SUB_BITS: u32 = 8;
const SUB: f64 = (1 << SUB_BITS) as f64;
const TILE: usize = 32;
/// Screen coordinates are clamped to this many pixels so fixed-point products fit in i64.
const MAX_COORD: f64 = (1 << 21) as f64;

/// No triangle covers this sample.
pub const NONE: u32 = u32::MAX;

/// Per-sample visibility: which triangle, where in it, and how far.
#[derive(Clone, Debug)]
pub struct Visibility {
    /// Width in samples.
    pub width: u32,
    /// Height in samples.
    pub height: u32,
    /// Triangle index per sample (row-major, row 0 at the top), or [`NONE`].
    pub triangle: Vec<u32>,
    /// Perspective-correct barycentric weights of the sample in its triangle.
    pub bary: Vec<[f32; 3]>,
    /// Distance along the view axis (camera-space −z); +∞ where empty.
    pub depth: Vec<f32>,
}

/// A screen-space triangle ready for scan conversion (possibly a piece of a near-clipped one).
#[derive(Clone, Copy)]
struct Setup {
    triangle: u32,
    /// Fixed-point screen coordinates, ordered for positive area.
    v: [[i64; 2]; 3],
    /// 1/depth at each vertex.
    inv_w: [f32; 3],
    /// Barycentric coordinates of each (clipped) vertex in the original triangle.
    orig: [[f32; 3]; 3],
    area2: i64,
    bbox: [usize; 4],
}

/// Clips a camera-space triangle against z = −near; returns up to 4 vertices (a convex
/// polygon), each with its barycentric coordinates in the original triangle.
fn clip_near(c: [Vec3; 3], near: f32) -> Vec<(Vec3, [f32; 3])> {
    let inside = |p: &Vec3| -p[2] >= near;
    let ident = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let mut out = Vec::with_capacity(4);
    for i in 0..3 {
        let (a, b) = (i, (i + 1) % 3);
        let (pa, pb) = (c[a], c[b]);
        if inside(&pa) {
            out.push((pa, ident[a]));
        }
        if inside(&pa) != inside(&pb) {
            let t = (-near - pa[2]) / (pb[2] - pa[2]);
            let p = crate::math::lerp(pa, pb, t);
            let w = std::array::from_fn(|k| ident[a][k] + t * (ident[b][k] - ident[a][k]));
            out.push((p, w));
        }
    }
    out
}

fn setup(triangle: u32, verts: &[(Vec3, [f32; 3])], camera: &Camera, width: u32, height: u32) -> Vec<Setup> {
    let mut out = Vec::new();
    if verts.len() < 3 {
        return out;
    }
    let proj: Vec<Option<([f64; 2], f32)>> =
        verts.iter().map(|(p, _)| camera.project_camera_space(*p, width, height).map(|s| ([s[0] as f64, s[1] as f64], 1.0 / -p[2]))).collect();
    for k in 1..verts.len() - 1 {
        let idx = [0, k, k + 1];
        let Some(pts) = idx.iter().map(|&i| proj[i]).collect::<Option<Vec<_>>>() else { continue };
        let mut v = [[0i64; 2]; 3];
        for (j, (s, _)) in pts.iter().enumerate() {
            v[j] = [(s[0].clamp(-MAX_COORD, MAX_COORD) * SUB).round() as i64, (s[1].clamp(-MAX_COORD, MAX_COORD) * SUB).round() as i64];
        }
        let mut inv_w = [pts[0].1, pts[1].1, pts[2].1];
        let mut orig = [verts[idx[0]].1, verts[idx[1]].1, verts[idx[2]].1];
        // Edge functions below assume positive area in (x right, y down) coordinates.
        let mut area2 = (v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[1][1] - v[0][1]) * (v[2][0] - v[0][0]);
        if area2 == 0 {
            continue;
        }
        if area2 < 0 {
            v.swap(1, 2);
            inv_w.swap(1, 2);
            orig.swap(1, 2);
            area2 = -area2;
        }
        let lo = |a: i64| ((a as f64 / SUB) - 0.5).ceil().max(0.0) as usize;
        let hi = |a: i64, n: u32| (((a as f64 / SUB) - 0.5).floor() + 1.0).clamp(0.0, n as f64) as usize;
        let xs = [v[0][0], v[1][0], v[2][0]];
        let ys = [v[0][1], v[1][1], v[2][1]];
        let bbox = [
            lo(*xs.iter().min().unwrap_or(&0)),
            lo(*ys.iter().min().unwrap_or(&0)),
            hi(*xs.iter().max().unwrap_or(&0), width),
            hi(*ys.iter().max().unwrap_or(&0), height),
        ];
        if bbox[0] >= bbox[2] || bbox[1] >= bbox[3] {
            continue;
        }
        out.push(Setup { triangle, v, inv_w, orig, area2, bbox });
    }
    out
}

#[inline]
fn edge(a: [i64; 2], b: [i64; 2], p: [i64; 2]) -> (i64, bool) {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let e = dx * (p[1] - a[1]) - dy * (p[0] - a[0]);
    (e, (dy == 0 && dx < 0) || dy > 0)
}

/// Rasterizes `triangles` (indexing `positions`, world space) as seen by `camera` into a
/// `width × height` grid of samples at pixel centres.
pub fn rasterize(positions: &[Vec3], triangles: &[[u32; 3]], camera: &Camera, width: u32, height: u32) -> Visibility {
    let cam: Vec<Vec3> = positions.par_iter().map(|&p| camera.to_camera(p)).collect();
    let setups: Vec<Setup> = triangles
        .par_iter()
        .enumerate()
        .flat_map_iter(|(t, tri)| {
            let c = tri.map(|i| cam[i as usize]);
            let all_in = c.iter().all(|p| -p[2] >= camera.near);
            let verts: Vec<(Vec3, [f32; 3])> =
                if all_in { vec![(c[0], [1.0, 0.0, 0.0]), (c[1], [0.0, 1.0, 0.0]), (c[2], [0.0, 0.0, 1.0])] } else { clip_near(c, camera.near) };
            setup(t as u32, &verts, camera, width, height)
        })
        .collect();

    let (w, h) = (width as usize, height as usize);
    let (tiles_x, tiles_y) = (w.div_ceil(TILE), h.div_ceil(TILE));
    let mut bins: Vec<Vec<u32>> = vec![Vec::new(); tiles_x * tiles_y];
    for (i, s) in setups.iter().enumerate() {
        for ty in s.bbox[1] / TILE..=(s.bbox[3] - 1) / TILE {
            for tx in s.bbox[0] / TILE..=(s.bbox[2] - 1) / TILE {
                bins[ty * tiles_x + tx].push(i as u32);
            }
        }
    }

    struct TileOut {
        x0: usize,
        y0: usize,
        tw: usize,
        th: usize,
        tri: Vec<u32>,
        bary: Vec<[f32; 3]>,
        depth: Vec<f32>,
    }
    let tiles: Vec<TileOut> = (0..tiles_x * tiles_y)
        .into_par_iter()
        .map(|tile| {
            let (x0, y0) = ((tile % tiles_x) * TILE, (tile / tiles_x) * TILE);
            let (tw, th) = (TILE.min(w - x0), TILE.min(h - y0));
            let mut tri = vec![NONE; tw * th];
            let mut bary = vec![[0.0f32; 3]; tw * th];
            let mut depth = vec![f32::INFINITY; tw * th];
            for &si in &bins[tile] {
                let s = &setups[si as usize];
                let (xa, xb) = (s.bbox[0].max(x0), s.bbox[2].min(x0 + tw));
                let (ya, yb) = (s.bbox[1].max(y0), s.bbox[3].min(y0 + th));
                for y in ya..yb {
                    let py = ((y as i64) << SUB_BITS) + (1 << (SUB_BITS - 1));
                    for x in xa..xb {
                        let px = ((x as i64) << SUB_BITS) + (1 << (SUB_BITS - 1));
                        let q = [px, py];
                        let (e0, t0) = edge(s.v[1], s.v[2], q);
                        let (e1, t1) = edge(s.v[2], s.v[0], q);
                        let (e2, t2) = edge(s.v[0], s.v[1], q);
                        let inside = |e: i64, tl: bool| e > 0 || (e == 0 && tl);
                        if !(inside(e0, t0) && inside(e1, t1) && inside(e2, t2)) {
                            continue;
                        }
                        let a = s.area2 as f32;
                        let l = [e0 as f32 / a, e1 as f32 / a, e2 as f32 / a];
                        // Perspective-correct weights: interpolate λ/w, renormalize.
                        let pw = [l[0] * s.inv_w[0], l[1] * s.inv_w[1], l[2] * s.inv_w[2]];
                        let sum = pw[0] + pw[1] + pw[2];
                        if !(sum > 0.0) {
                            continue;
                        }
                        let d = 1.0 / sum;
                        let i = (y - y0) * tw + (x - x0);
                        if d < depth[i] || (d == depth[i] && s.triangle < tri[i]) {
                            depth[i] = d;
                            tri[i] = s.triangle;
                            let wv = [pw[0] * d, pw[1] * d, pw[2] * d];
                            // Back to the original triangle's corners (near-clipped pieces).
                            bary[i] = std::array::from_fn(|k| wv[0] * s.orig[0][k] + wv[1] * s.orig[1][k] + wv[2] * s.orig[2][k]);
                        }
                    }
                }
            }
            TileOut { x0, y0, tw, th, tri, bary, depth }
        })
        .collect();

    let mut vis = Visibility { width, height, triangle: vec![NONE; w * h], bary: vec![[0.0; 3]; w * h], depth: vec![f32::INFINITY; w * h] };
    for t in tiles {
        for row in 0..t.th {
            let dst = (t.y0 + row) * w + t.x0;
            let src = row * t.tw;
            vis.triangle[dst..dst + t.tw].copy_from_slice(&t.tri[src..src + t.tw]);
            vis.bary[dst..dst + t.tw].copy_from_slice(&t.bary[src..src + t.tw]);
            vis.depth[dst..dst + t.tw].copy_from_slice(&t.depth[src..src + t.tw]);
        }
    }
    vis
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Camera, reference_fov};

    #[test]
    fn a_square_facing_the_camera_covers_exactly_its_pixels() {
        // A square from −0.3 to 0.3 at z = 0 seen from z = 1.2 with focal 2: it spans
        // 2·0.3/1.2 = half the image width, centred.
        let cam = Camera::orbit(0.0, 0.0, 1.2, reference_fov());
        let p = [[-0.3, -0.3, 0.0], [0.3, -0.3, 0.0], [0.3, 0.3, 0.0], [-0.3, 0.3, 0.0]];
        let tris = [[0, 1, 2], [0, 2, 3]];
        let v = rasterize(&p, &tris, &cam, 64, 64);
        let covered = v.triangle.iter().filter(|&&t| t != NONE).count();
        assert_eq!(covered, 32 * 32);
        for y in 0..64 {
            for x in 0..64 {
                let inside = (16..48).contains(&x) && (16..48).contains(&y);
                assert_eq!(v.triangle[y * 64 + x] != NONE, inside, "({x}, {y})");
                if inside {
                    assert!((v.depth[y * 64 + x] - 1.2).abs() < 1e-5);
                }
            }
        }
    }

    #[test]
    fn nearer_triangles_win_and_near_clipping_keeps_the_visible_part() {
        let cam = Camera::orbit(0.0, 0.0, 1.0, reference_fov());
        // A far quad and a nearer one over its left half; a third crosses the near plane.
        let p = [
            [-0.2, -0.2, 0.0],
            [0.2, -0.2, 0.0],
            [0.2, 0.2, 0.0],
            [-0.2, 0.2, 0.0],
            [-0.3, -0.1, 0.5],
            [0.0, -0.1, 0.5],
            [0.0, 0.1, 0.5],
            [-0.3, 0.1, 0.5],
            [0.0, 0.15, 2.0],
            [0.1, 0.15, 0.5],
            [0.1, 0.25, 0.5],
        ];
        let tris = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [8, 9, 10]];
        let v = rasterize(&p, &tris, &cam, 80, 80);
        let at = |x: usize, y: usize| v.triangle[y * 80 + x];
        assert!(matches!(at(30, 40), 2 | 3), "near quad in front");
        assert!(matches!(at(50, 40), 0 | 1), "far quad on the right");
        // The clipped triangle still shows where it is in front of the camera.
        assert!(v.triangle.contains(&4));
        // Perspective-correct barycentrics reproduce positions.
        for i in 0..v.triangle.len() {
            let t = v.triangle[i];
            if t == NONE || t == 4 {
                continue;
            }
            let b = v.bary[i];
            let tri = tris[t as usize];
            let pos: Vec3 = std::array::from_fn(|k| (0..3).map(|c| b[c] * p[tri[c] as usize][k]).sum());
            let expect_z = if t < 2 { 0.0 } else { 0.5 };
            assert!((pos[2] - expect_z).abs() < 1e-5 && (v.depth[i] - (1.0 - expect_z)).abs() < 1e-4);
        }
    }
}
