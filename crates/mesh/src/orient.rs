//! Closed surfaces wound inside out. A mesh without normals gets them from its winding; when
//! every face of a closed piece winds the other way (a common export fault), those normals all
//! point inward, and everything that looks outward from the surface — sky visibility, cavities,
//! edges, back-face culling in viewers — sees the inside. A closed, consistently wound piece
//! encloses a volume whose sign says which way it winds, so such pieces can be turned
//! outward without guessing; open pieces are left alone (no volume says where their outside is).

use std::collections::HashMap;

use rayon::slice::ParallelSliceMut;

use crate::math::{cross, sub, union_root};
use crate::mesh::Mesh;
use crate::normals::position_groups;

/// The consistently wound pieces of `positions`/`triangles`: each piece's triangles (in
/// order) and whether it is closed. Vertices at the same position are one (UV seams split
/// vertices, not surfaces); triangles join across an edge they share with no third and
/// traverse in opposite directions, and a piece is closed when every edge of it is such an
/// edge. Pieces come in the order of their first triangle.
pub fn consistent_pieces(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<(Vec<usize>, bool)> {
    let (id, _) = position_groups(positions);
    // Every directed edge as (undirected key, triangle, runs low → high), sorted by key so
    // that the triangles on an edge sit together (a sort is several times quicker than a map
    // of lists on multi-million-triangle scans).
    let mut edges: Vec<(u64, u32, bool)> = Vec::with_capacity(triangles.len() * 3);
    for (t, tri) in triangles.iter().enumerate() {
        for e in 0..3 {
            let (a, b) = (id[tri[e] as usize], id[tri[(e + 1) % 3] as usize]);
            if a != b {
                edges.push((((a.min(b) as u64) << 32) | a.max(b) as u64, t as u32, a < b));
            }
        }
    }
    edges.par_sort_unstable_by_key(|e| e.0);
    let mut parent: Vec<u32> = (0..triangles.len() as u32).collect();
    let mut open = vec![false; triangles.len()];
    for sides in edges.chunk_by(|x, y| x.0 == y.0) {
        match sides {
            [(_, s, ds), (_, t, dt)] if ds != dt => {
                let (a, b) = (union_root(&mut parent, *s), union_root(&mut parent, *t));
                parent[a as usize] = b;
            }
            // A border, a fold of three or more faces, or two faces wound against each other.
            _ => sides.iter().for_each(|&(_, t, _)| open[t as usize] = true),
        }
    }
    let mut index: HashMap<u32, usize> = HashMap::new();
    let mut pieces: Vec<(Vec<usize>, bool)> = Vec::new();
    for t in 0..triangles.len() {
        let root = union_root(&mut parent, t as u32);
        let k = *index.entry(root).or_insert_with(|| {
            pieces.push((Vec::new(), true));
            pieces.len() - 1
        });
        pieces[k].0.push(t);
        pieces[k].1 &= !open[t];
    }
    pieces
}

/// The triangles of every closed, consistently wound piece of `positions`/`triangles` whose
/// winding encloses a negative volume (faces toward the inside) and that lies in no outward
/// piece's bounding box (where it may be a cavity's wall); pieces as [`consistent_pieces`]
/// finds them.
pub fn inside_out_pieces(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<Vec<usize>> {
    // Per closed piece: its triangles, six times its signed volume (about its first vertex:
    // smaller terms than about an origin far from it) and its bounding box.
    type Closed = (Vec<usize>, f64, [[f32; 3]; 2]);
    let closed: Vec<Closed> = consistent_pieces(positions, triangles)
        .into_iter()
        .filter(|(tris, closed)| *closed && tris.len() >= 4)
        .map(|(tris, _)| {
            let o = positions[triangles[tris[0]][0] as usize];
            let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
            let mut volume = 0.0f64;
            for &t in &tris {
                let [a, b, c] = triangles[t].map(|v| sub(positions[v as usize], o));
                let n = cross(b, c);
                volume += (a[0] as f64) * (n[0] as f64) + (a[1] as f64) * (n[1] as f64) + (a[2] as f64) * (n[2] as f64);
                for v in triangles[t] {
                    let q = positions[v as usize];
                    for k in 0..3 {
                        lo[k] = lo[k].min(q[k]);
                        hi[k] = hi[k].max(q[k]);
                    }
                }
            }
            (tris, volume, [lo, hi])
        })
        .collect();
    // A piece facing in may be a cavity: the inner wall of a hollow object faces its hollow.
    // One inside another outward piece's box is taken for one and kept; the rest are inside
    // out. (Only the boxes are compared: a part wound inside out within a larger part's box
    // is kept too, as it was.)
    let inner = |b: &[[f32; 3]; 2], of: &[[f32; 3]; 2]| (0..3).all(|k| of[0][k] <= b[0][k] && b[1][k] <= of[1][k]);
    let outward: Vec<&[[f32; 3]; 2]> = closed.iter().filter(|c| c.1 > 0.0).map(|c| &c.2).collect();
    let inward: Vec<&Closed> = closed.iter().filter(|c| c.1 < 0.0).collect();
    // Comparing every pair is quadratic: past this many, nothing is turned.
    if inward.len().saturating_mul(outward.len()) > 50_000_000 {
        return Vec::new();
    }
    let mut out: Vec<Vec<usize>> = inward.into_iter().filter(|c| !outward.iter().any(|o| inner(&c.2, o))).map(|c| c.0.clone()).collect();
    out.sort();
    out
}

impl Mesh {
    /// Turns every closed piece wound inside out (see [`inside_out_pieces`]) outward by
    /// reversing its triangles; returns how many pieces were turned. For meshes whose
    /// normals are computed from the winding; normals a file gives are its own statement.
    pub fn orient_closed_pieces_outward(&mut self) -> usize {
        let pieces = inside_out_pieces(&self.positions, &self.triangles);
        for &t in pieces.iter().flatten() {
            self.triangles[t].swap(1, 2);
        }
        pieces.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit cube, outward wound, its 24 vertices split per face (as UV seams split them).
    fn cube(offset: [f32; 3]) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let mut p = Vec::new();
        let mut t = Vec::new();
        for axis in 0..3 {
            for side in [0.0f32, 1.0] {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let base = p.len() as u32;
                for (du, dv) in [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)] {
                    let mut q = [0.0f32; 3];
                    q[axis] = side;
                    q[u] = du;
                    q[v] = dv;
                    p.push([q[0] + offset[0], q[1] + offset[1], q[2] + offset[2]]);
                }
                // (u, v) runs counter-clockwise seen from +axis: outward on the far side.
                if side == 1.0 {
                    t.push([base, base + 1, base + 2]);
                    t.push([base, base + 2, base + 3]);
                } else {
                    t.push([base, base + 2, base + 1]);
                    t.push([base, base + 3, base + 2]);
                }
            }
        }
        (p, t)
    }

    fn outward(p: &[[f32; 3]], t: &[[u32; 3]], tri: usize, centre: [f32; 3]) -> bool {
        let [a, b, c] = t[tri].map(|v| p[v as usize]);
        let n = cross(sub(b, a), sub(c, a));
        let d = sub(a, centre);
        n[0] * d[0] + n[1] * d[1] + n[2] * d[2] > 0.0
    }

    #[test]
    fn an_inside_out_closed_piece_is_turned_and_the_rest_are_not() {
        // Two cubes, the second wound inside out, and an open square wound "inward" (there is
        // no inward for it): only the second cube is turned, and then faces out everywhere.
        let (mut p, mut t) = cube([0.0; 3]);
        let (p2, t2) = cube([3.0, 0.0, 0.0]);
        let off = p.len() as u32;
        p.extend(p2);
        t.extend(t2.iter().map(|tri| [tri[0] + off, tri[2] + off, tri[1] + off]));
        let off = p.len() as u32;
        p.extend([[0.0, 5.0, 0.0], [1.0, 5.0, 0.0], [1.0, 5.0, 1.0], [0.0, 5.0, 1.0]]);
        t.extend([[off, off + 1, off + 2], [off, off + 2, off + 3]]);
        assert_eq!(inside_out_pieces(&p, &t), vec![(12..24).collect::<Vec<usize>>()]);
        let mut mesh = Mesh { positions: p.clone(), triangles: t.clone(), material_ids: vec![0; t.len()], ..Mesh::default() };
        assert_eq!(mesh.orient_closed_pieces_outward(), 1);
        assert!((0..12).all(|k| outward(&mesh.positions, &mesh.triangles, k, [0.5, 0.5, 0.5])));
        assert!((12..24).all(|k| outward(&mesh.positions, &mesh.triangles, k, [3.5, 0.5, 0.5])));
        assert_eq!(mesh.triangles[24..], t[24..], "the open square is as it was");
        assert_eq!(mesh.orient_closed_pieces_outward(), 0, "nothing left to turn");
    }

    #[test]
    fn a_cavity_s_wall_facing_its_hollow_is_left_alone() {
        // A hollow cube: the outer wall faces out, the inner (a smaller cube inside it) faces
        // the hollow, so its volume is negative, as an inside-out piece's is. It stays.
        let (mut p, mut t) = cube([0.0; 3]);
        let (inner, ti) = cube([0.0; 3]);
        let off = p.len() as u32;
        p.extend(inner.iter().map(|q| q.map(|c| 0.25 + 0.5 * c)));
        t.extend(ti.iter().map(|tri| [tri[0] + off, tri[2] + off, tri[1] + off]));
        assert!(inside_out_pieces(&p, &t).is_empty());
        // The whole hollow cube inside out: the outer wall turns; the inner one, now facing
        // into the wall, encloses a positive volume and is not touched either way.
        let flipped: Vec<[u32; 3]> = t.iter().map(|tri| [tri[0], tri[2], tri[1]]).collect();
        assert_eq!(inside_out_pieces(&p, &flipped), vec![(0..12).collect::<Vec<usize>>()]);
    }

    #[test]
    fn a_piece_wound_against_itself_or_with_a_hole_is_left_alone() {
        // One face of the inside-out cube flipped back: not consistently wound, so no volume
        // can be trusted; the same cube missing a face is open.
        let (p, t) = cube([0.0; 3]);
        let mut mixed: Vec<[u32; 3]> = t.iter().map(|tri| [tri[0], tri[2], tri[1]]).collect();
        mixed[0] = t[0];
        mixed[1] = t[1];
        assert!(inside_out_pieces(&p, &mixed).is_empty());
        let holed: Vec<[u32; 3]> = t.iter().skip(2).map(|tri| [tri[0], tri[2], tri[1]]).collect();
        assert!(inside_out_pieces(&p, &holed).is_empty());
    }
}
