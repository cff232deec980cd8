//! A bounding volume hierarchy over a mesh's triangles, for shadow rays.
//!
//! Written here rather than taken from a crate: shadows need an any-hit query on our own
//! triangle arrays with a flat, cache-friendly node layout, and the BVH crates on crates.io
//! either return candidate boxes only (leaving the triangle test to the caller) or bring a
//! linear-algebra dependency for three-component vectors. Built with binned SAH (12 bins),
//! traversed with an explicit stack; the ray–triangle test is Möller–Trumbore.

use crate::math::{Vec3, cross, dot, sub};

const BINS: usize = 12;
const LEAF: usize = 4;

#[derive(Clone, Copy, Debug)]
struct Aabb {
    min: Vec3,
    max: Vec3,
}

impl Aabb {
    const EMPTY: Aabb = Aabb { min: [f32::INFINITY; 3], max: [f32::NEG_INFINITY; 3] };

    fn grow(&mut self, p: Vec3) {
        for k in 0..3 {
            self.min[k] = self.min[k].min(p[k]);
            self.max[k] = self.max[k].max(p[k]);
        }
    }

    /// The union with `o`, component by component: an empty `o` (min +∞, max −∞) leaves the
    /// box as it is. (Growing by o's corners instead would take max up to +∞.)
    fn merge(&mut self, o: &Aabb) {
        for k in 0..3 {
            self.min[k] = self.min[k].min(o.min[k]);
            self.max[k] = self.max[k].max(o.max[k]);
        }
    }

    fn area(&self) -> f32 {
        let e = sub(self.max, self.min);
        if e[0] < 0.0 { 0.0 } else { 2.0 * (e[0] * e[1] + e[1] * e[2] + e[2] * e[0]) }
    }
}

#[derive(Clone, Copy, Debug)]
struct Node {
    bounds: Aabb,
    /// Leaf: first triangle in `order`; inner: index of the right child (left is next).
    start: u32,
    /// Leaf: triangle count (> 0); inner: 0.
    count: u32,
}

/// The hierarchy, with its own copy of the triangles' corners.
pub struct Bvh {
    nodes: Vec<Node>,
    /// Triangle corners, in leaf order.
    tris: Vec<[Vec3; 3]>,
}

impl Bvh {
    /// Builds a BVH over `triangles` (indexing `positions`).
    pub fn new(positions: &[Vec3], triangles: &[[u32; 3]]) -> Bvh {
        let corners: Vec<[Vec3; 3]> = triangles.iter().map(|t| t.map(|i| positions[i as usize])).collect();
        let bounds: Vec<Aabb> = corners
            .iter()
            .map(|c| {
                let mut b = Aabb::EMPTY;
                c.iter().for_each(|p| b.grow(*p));
                b
            })
            .collect();
        let centroids: Vec<Vec3> = bounds.iter().map(|b| std::array::from_fn(|k| 0.5 * (b.min[k] + b.max[k]))).collect();
        let mut order: Vec<u32> = (0..corners.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * corners.len() / LEAF + 1);
        if !order.is_empty() {
            build(&mut nodes, &mut order, 0, 0, &bounds, &centroids);
        }
        let tris = order.iter().map(|&i| corners[i as usize]).collect();
        Bvh { nodes, tris }
    }

    /// Whether anything blocks the segment from `origin` along unit `dir` before `t_max`.
    pub fn occluded(&self, origin: Vec3, dir: Vec3, t_max: f32) -> bool {
        if self.nodes.is_empty() {
            return false;
        }
        let inv = dir.map(|d| 1.0 / d);
        let mut stack = [0u32; 64];
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let index = stack[sp];
            let node = &self.nodes[index as usize];
            if !hit_box(&node.bounds, origin, inv, t_max) {
                continue;
            }
            if node.count > 0 {
                for t in &self.tris[node.start as usize..(node.start + node.count) as usize] {
                    if let Some(d) = intersect(origin, dir, t)
                        && d < t_max
                    {
                        return true;
                    }
                }
            } else if sp + 2 <= stack.len() {
                // The left child follows its parent; `start` is the right child.
                stack[sp] = node.start;
                stack[sp + 1] = index + 1;
                sp += 2;
            }
        }
        false
    }

    /// Nearest hit distance along the ray by testing every triangle (a reference for tests).
    pub fn first_hit_brute_force(&self, origin: Vec3, dir: Vec3) -> Option<f32> {
        let mut best: Option<f32> = None;
        for t in &self.tris {
            if let Some(d) = intersect(origin, dir, t)
                && best.is_none_or(|b| d < b)
            {
                best = Some(d);
            }
        }
        best
    }
}

/// Deepest level built; traversal's fixed stack holds one entry per level plus one.
const MAX_DEPTH: u32 = 60;

fn build(nodes: &mut Vec<Node>, order: &mut [u32], offset: u32, depth: u32, bounds: &[Aabb], centroids: &[Vec3]) -> u32 {
    let mut b = Aabb::EMPTY;
    let mut cb = Aabb::EMPTY;
    for &i in order.iter() {
        b.merge(&bounds[i as usize]);
        cb.grow(centroids[i as usize]);
    }
    let index = nodes.len() as u32;
    nodes.push(Node { bounds: b, start: offset, count: order.len() as u32 });
    if order.len() <= LEAF || depth >= MAX_DEPTH {
        return index;
    }
    // Binned SAH over the axis of largest centroid extent.
    let ext = sub(cb.max, cb.min);
    let axis = if ext[0] >= ext[1] && ext[0] >= ext[2] {
        0
    } else if ext[1] >= ext[2] {
        1
    } else {
        2
    };
    if !(ext[axis] > 0.0) {
        return index;
    }
    let bin_of = |c: Vec3| (((c[axis] - cb.min[axis]) / ext[axis] * BINS as f32) as usize).min(BINS - 1);
    let mut bin_bounds = [Aabb::EMPTY; BINS];
    let mut bin_count = [0usize; BINS];
    for &i in order.iter() {
        let k = bin_of(centroids[i as usize]);
        bin_bounds[k].merge(&bounds[i as usize]);
        bin_count[k] += 1;
    }
    let mut best = (f32::INFINITY, 0);
    for split in 1..BINS {
        let (mut lb, mut rb) = (Aabb::EMPTY, Aabb::EMPTY);
        let (mut lc, mut rc) = (0, 0);
        for k in 0..split {
            lb.merge(&bin_bounds[k]);
            lc += bin_count[k];
        }
        for k in split..BINS {
            rb.merge(&bin_bounds[k]);
            rc += bin_count[k];
        }
        if lc == 0 || rc == 0 {
            continue;
        }
        let cost = lb.area() * lc as f32 + rb.area() * rc as f32;
        if cost < best.0 {
            best = (cost, split);
        }
    }
    let mid = if best.1 == 0 {
        // No split with a finite cost: the median below.
        0
    } else {
        let split = best.1;
        let mut i = 0;
        for j in 0..order.len() {
            if bin_of(centroids[order[j] as usize]) < split {
                order.swap(i, j);
                i += 1;
            }
        }
        i
    };
    if mid == 0 || mid == order.len() {
        // All centroids in one bin: fall back to a median split.
        order.sort_by(|&a, &c| centroids[a as usize][axis].total_cmp(&centroids[c as usize][axis]));
    }
    let mid = if mid == 0 || mid == order.len() { order.len() / 2 } else { mid };
    let (left, right) = order.split_at_mut(mid);
    build(nodes, left, offset, depth + 1, bounds, centroids);
    let r = build(nodes, right, offset + mid as u32, depth + 1, bounds, centroids);
    nodes[index as usize].start = r;
    nodes[index as usize].count = 0;
    index
}

#[inline]
fn hit_box(b: &Aabb, o: Vec3, inv: Vec3, t_max: f32) -> bool {
    let mut t0 = 0.0f32;
    let mut t1 = t_max;
    for k in 0..3 {
        let (mut a, mut c) = ((b.min[k] - o[k]) * inv[k], (b.max[k] - o[k]) * inv[k]);
        if a > c {
            std::mem::swap(&mut a, &mut c);
        }
        // NaN (0 · ∞ on a slab boundary) must not reject the box.
        if a > t0 {
            t0 = a;
        }
        if c < t1 {
            t1 = c;
        }
        if t0 > t1 {
            return false;
        }
    }
    true
}

/// Möller–Trumbore: distance along `dir` to triangle `t`, if hit in front of `o`.
#[inline]
fn intersect(o: Vec3, dir: Vec3, t: &[Vec3; 3]) -> Option<f32> {
    let e1 = sub(t[1], t[0]);
    let e2 = sub(t[2], t[0]);
    let p = cross(dir, e2);
    let det = dot(e1, p);
    if det.abs() < 1e-12 {
        return None;
    }
    let inv = 1.0 / det;
    let s = sub(o, t[0]);
    let u = dot(s, p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = cross(s, e1);
    let v = dot(dir, q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let d = dot(e2, q) * inv;
    (d > 0.0).then_some(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::normalize;

    #[test]
    fn boxes_stay_tight_when_bins_are_empty() {
        // Two clusters of small triangles with empty space between them (so most SAH bins
        // are empty): a point in the gap lies in the root's box and no other. A merge that
        // let an empty bin's box grow the union to infinity once split such meshes at random.
        let mut pos = Vec::new();
        let mut tris = Vec::new();
        let mut h = 99u32;
        let mut rnd = || {
            h = crate::math::hash(h);
            crate::math::unit(h) * 2.0 - 1.0
        };
        for i in 0..2000u32 {
            let side = if i % 2 == 0 { -3.0 } else { 3.0 };
            let c = [side + 0.5 * rnd(), 0.5 * rnd(), 0.5 * rnd()];
            for _ in 0..3 {
                pos.push([c[0] + 0.01 * rnd(), c[1] + 0.01 * rnd(), c[2] + 0.01 * rnd()]);
            }
            tris.push([3 * i, 3 * i + 1, 3 * i + 2]);
        }
        let bvh = Bvh::new(&pos, &tris);
        let inside = |b: &Aabb, p: Vec3| (0..3).all(|k| b.min[k] <= p[k] && p[k] <= b.max[k]);
        let containing = bvh.nodes.iter().filter(|n| inside(&n.bounds, [0.0, 0.0, 0.0])).count();
        assert_eq!(containing, 1, "only the root's box reaches into the gap");
        // And a point inside a cluster sits in about one box per level, not in most of them.
        let depth_like = bvh.nodes.iter().filter(|n| inside(&n.bounds, [3.0, 0.0, 0.0])).count();
        assert!(depth_like < 40, "{depth_like} of {} boxes contain one point", bvh.nodes.len());
    }

    #[test]
    fn occlusion_matches_brute_force() {
        // A field of small random triangles; compare BVH any-hit against testing every one.
        let mut pos = Vec::new();
        let mut tris = Vec::new();
        let mut h = 12345u32;
        let mut rnd = || {
            h = crate::math::hash(h);
            crate::math::unit(h) * 2.0 - 1.0
        };
        for i in 0..500u32 {
            let c = [rnd(), rnd(), rnd()];
            for _ in 0..3 {
                pos.push([c[0] + 0.1 * rnd(), c[1] + 0.1 * rnd(), c[2] + 0.1 * rnd()]);
            }
            tris.push([3 * i, 3 * i + 1, 3 * i + 2]);
        }
        let bvh = Bvh::new(&pos, &tris);
        for _ in 0..400 {
            let o = [rnd() * 1.5, rnd() * 1.5, rnd() * 1.5];
            let d = normalize([rnd(), rnd(), rnd()]);
            let t_max = 1.0 + rnd().abs();
            let brute = bvh.first_hit_brute_force(o, d).is_some_and(|t| t < t_max);
            assert_eq!(bvh.occluded(o, d, t_max), brute);
        }
    }
}
