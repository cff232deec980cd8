//! One polygon face (OBJ `f`, PLY faces, FBX polygons) as triangles.
//!
//! The polygon is projected onto the plane of its Newell normal and triangulated by earcut
//! (the `earcut` crate: Mapbox's algorithm, with a z-order index above 80 corners), so a
//! 100,000-corner face takes milliseconds where plain ear clipping takes minutes.

/// Triangles of a planar-ish polygon given by its 3D corners, as index triples into `pts`,
/// each wound as the polygon is. Degenerate polygons (no area, or corners earcut cannot
/// use) fall back to a fan from the first corner.
pub(crate) fn triangulate(pts: &[[f64; 3]]) -> Vec<[usize; 3]> {
    let n = pts.len();
    if n < 3 {
        return Vec::new();
    }
    if n == 3 {
        return vec![[0, 1, 2]];
    }
    let fan = || (1..n - 1).map(|i| [0, i, i + 1]).collect::<Vec<_>>();
    // Newell's normal gives the polygon's orientation even when it is concave.
    let mut normal = [0.0f64; 3];
    for i in 0..n {
        let (a, b) = (pts[i], pts[(i + 1) % n]);
        normal[0] += (a[1] - b[1]) * (a[2] + b[2]);
        normal[1] += (a[2] - b[2]) * (a[0] + b[0]);
        normal[2] += (a[0] - b[0]) * (a[1] + b[1]);
    }
    let len = (normal[0] * normal[0] + normal[1] * normal[1] + normal[2] * normal[2]).sqrt();
    if !(len > 0.0 && len.is_finite()) {
        return fan();
    }
    // Project onto the plane by dropping the normal's dominant axis, mirrored so that the
    // polygon runs counter-clockwise in the projection.
    let axis = (0..3).max_by(|&a, &b| normal[a].abs().total_cmp(&normal[b].abs())).unwrap_or(2);
    let (u, v) = match axis {
        0 => (1, 2),
        1 => (2, 0),
        _ => (0, 1),
    };
    let sign = if normal[axis] >= 0.0 { 1.0 } else { -1.0 };
    let flat: Vec<[f64; 2]> = pts.iter().map(|p| [p[u], p[v] * sign]).collect();
    let mut indices: Vec<usize> = Vec::with_capacity(3 * (n - 2));
    earcut::Earcut::new().earcut(flat.iter().copied(), &[] as &[usize], &mut indices);
    if indices.is_empty() {
        return fan();
    }
    let cross = |a: [f64; 2], b: [f64; 2], c: [f64; 2]| (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    indices.chunks_exact(3).map(|t| if cross(flat[t[0]], flat[t[1]], flat[t[2]]) < 0.0 { [t[0], t[2], t[1]] } else { [t[0], t[1], t[2]] }).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Signed areas of `tris` over `pts` in the xy plane.
    fn areas(pts: &[[f64; 3]], tris: &[[usize; 3]]) -> Vec<f64> {
        tris.iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| pts[i]);
                0.5 * ((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))
            })
            .collect()
    }

    #[test]
    fn concave_polygon_triangulates_inside() {
        // An L-shaped hexagon: a fan from corner 0 would put a triangle outside it.
        let pts = [[0., 0., 0.], [2., 0., 0.], [2., 1., 0.], [1., 1., 0.], [1., 2., 0.], [0., 2., 0.]];
        let tris = triangulate(&pts);
        assert_eq!(tris.len(), 4);
        let a = areas(&pts, &tris);
        // The L has area 3, and every triangle keeps the polygon's (counter-clockwise) winding.
        assert!((a.iter().sum::<f64>() - 3.0).abs() < 1e-12, "{a:?}");
        assert!(a.iter().all(|&x| x > 0.0), "{a:?}");
        // Wound the other way, the triangles are too.
        let reversed: Vec<[f64; 3]> = pts.iter().rev().copied().collect();
        assert!(areas(&reversed, &triangulate(&reversed)).iter().all(|&x| x < 0.0));
    }

    #[test]
    fn a_100000_corner_star_triangulates_fast_and_covers_exactly_its_area() {
        // A star: corners alternate between two radii, so nearly every corner is reflex
        // or an ear blocked by its neighbours (the worst case for plain ear clipping).
        let n = 100_000;
        let pts: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                let t = std::f64::consts::TAU * i as f64 / n as f64;
                let r = if i % 2 == 0 { 1.0 } else { 0.6 };
                [r * t.cos(), r * t.sin(), 0.0]
            })
            .collect();
        let shoelace: f64 = (0..n)
            .map(|i| {
                let (a, b) = (pts[i], pts[(i + 1) % n]);
                0.5 * (a[0] * b[1] - b[0] * a[1])
            })
            .sum();
        let start = std::time::Instant::now();
        let tris = triangulate(&pts);
        let took = start.elapsed();
        assert_eq!(tris.len(), n - 2);
        let a = areas(&pts, &tris);
        assert!(a.iter().all(|&x| x > 0.0));
        assert!((a.iter().sum::<f64>() - shoelace).abs() < 1e-9 * shoelace.abs().max(1.0), "{} vs {shoelace}", a.iter().sum::<f64>());
        // Debug builds are ~20× slower than release; plain ear clipping took minutes here.
        assert!(took.as_secs_f64() < 5.0, "{took:?}");
    }

    #[test]
    fn degenerate_polygons_fan() {
        let line = [[0., 0., 0.], [1., 0., 0.], [2., 0., 0.], [3., 0., 0.]];
        assert_eq!(triangulate(&line), vec![[0, 1, 2], [0, 2, 3]]);
        assert!(triangulate(&line[..2]).is_empty());
    }
}
