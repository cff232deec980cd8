//! Vertex normals: area-weighted averages of face normals, smooth across UV seams.

use std::collections::HashMap;

use crate::math::{cross, normalized, sub};
use crate::mesh::Mesh;

/// `(b − a) × (c − a)`: the face normal scaled by twice the triangle's area, so summing these
/// weights each face by its area.
pub fn area_weighted_face_normal(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> [f32; 3] {
    cross(sub(b, a), sub(c, a))
}

/// Vertices grouped by exact position: each vertex's group and the number of groups. Keyed
/// by bit patterns (±0 as one) so that it is deterministic and merges no distinct positions:
/// vertices split only for UV seams are one point of the surface.
pub fn position_groups(positions: &[[f32; 3]]) -> (Vec<u32>, usize) {
    let mut groups: HashMap<[u32; 3], u32> = HashMap::with_capacity(positions.len());
    let group_of = positions
        .iter()
        .map(|p| {
            let key = p.map(|c| if c == 0.0 { 0 } else { c.to_bits() });
            let next = groups.len() as u32;
            *groups.entry(key).or_insert(next)
        })
        .collect();
    (group_of, groups.len())
}

/// Area-weighted vertex normals.
///
/// Vertices at the same position share one normal, so that vertices split only for UV seams
/// (as in most exported meshes) do not show a shading seam. Vertices that touch no triangle or
/// only degenerate ones get +Y.
pub fn compute_vertex_normals(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<[f32; 3]> {
    let (group_of, groups) = position_groups(positions);
    let mut sums = vec![[0.0f64; 3]; groups];
    for tri in triangles {
        let [a, b, c] = tri.map(|i| positions[i as usize]);
        let n = area_weighted_face_normal(a, b, c);
        for &v in tri {
            let s = &mut sums[group_of[v as usize] as usize];
            for k in 0..3 {
                s[k] += n[k] as f64;
            }
        }
    }
    group_of
        .iter()
        .map(|&g| {
            let s = sums[g as usize];
            let l = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
            if l > 0.0 && l.is_finite() { [(s[0] / l) as f32, (s[1] / l) as f32, (s[2] / l) as f32] } else { [0.0, 1.0, 0.0] }
        })
        .collect()
}

impl Mesh {
    /// Replaces the normals with area-weighted vertex normals.
    pub fn recompute_normals(&mut self) {
        self.normals = compute_vertex_normals(&self.positions, &self.triangles);
        self.normals_computed = true;
    }

    /// Makes every normal unit length; zero or non-finite ones are recomputed from the faces.
    /// Returns how many normals had to be repaired.
    pub fn repair_normals(&mut self) -> usize {
        if self.normals.len() != self.positions.len() {
            self.recompute_normals();
            return self.positions.len();
        }
        let mut computed: Option<Vec<[f32; 3]>> = None;
        let mut repaired = 0;
        for i in 0..self.normals.len() {
            match normalized(self.normals[i]) {
                Some(n) => self.normals[i] = n,
                None => {
                    let c = computed.get_or_insert_with(|| compute_vertex_normals(&self.positions, &self.triangles));
                    self.normals[i] = c[i];
                    repaired += 1;
                }
            }
        }
        repaired
    }

    /// Makes every tangent's xyz unit length and w exactly ±1; drops all tangents when any is
    /// unusable (renderers then generate their own, which beats a few broken ones).
    pub fn repair_tangents(&mut self) -> bool {
        let ok = self.tangents.iter().all(|t| normalized([t[0], t[1], t[2]]).is_some() && t[3].is_finite());
        if !ok {
            self.tangents.clear();
            return false;
        }
        for t in &mut self.tangents {
            let n = normalized([t[0], t[1], t[2]]).unwrap_or([1.0, 0.0, 0.0]);
            *t = [n[0], n[1], n[2], if t[3] < 0.0 { -1.0 } else { 1.0 }];
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cube_corner_normal_is_the_diagonal() {
        // A unit cube with 8 shared vertices: every corner touches three faces of equal area,
        // so the area-weighted normal is the normalized diagonal.
        let p = [[0., 0., 0.], [1., 0., 0.], [1., 1., 0.], [0., 1., 0.], [0., 0., 1.], [1., 0., 1.], [1., 1., 1.], [0., 1., 1.]];
        let t = [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [3, 6, 2], [3, 7, 6], [0, 4, 7], [0, 7, 3], [1, 2, 6], [1, 6, 5]];
        let n = compute_vertex_normals(&p, &t);
        let d = 1.0 / 3f32.sqrt();
        assert!(n[6].iter().all(|c| (c - d).abs() < 1e-6), "{:?}", n[6]);
        assert!(n[0].iter().all(|c| (c + d).abs() < 1e-6), "{:?}", n[0]);
    }

    #[test]
    fn area_weighting_favours_the_larger_face() {
        // Vertex 0 is shared by a big triangle in the XY plane and a small one in the XZ plane.
        let p = [[0., 0., 0.], [4., 0., 0.], [0., 4., 0.], [0., 0., -1.], [1., 0., 0.]];
        let t = [[0, 1, 2], [0, 4, 3]];
        let n = compute_vertex_normals(&p, &t);
        // Big face normal +Z with weight 16, small face normal +Y with weight 1.
        let expect = normalized([0.0, 1.0, 16.0]).unwrap();
        for k in 0..3 {
            assert!((n[0][k] - expect[k]).abs() < 1e-6, "{:?} vs {:?}", n[0], expect);
        }
    }

    #[test]
    fn split_vertices_at_the_same_position_share_a_normal() {
        let p = [[0., 0., 0.], [1., 0., 0.], [0., 1., 0.], [0., 0., 0.], [0., 0., 1.]];
        let t = [[0, 1, 2], [3, 4, 1]];
        let n = compute_vertex_normals(&p, &t);
        assert_eq!(n[0], n[3]);
    }
}
