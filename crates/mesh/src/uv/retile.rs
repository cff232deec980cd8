//! UVs in another tile: charts that sit in [1, 2]² or further out (a whole-tile offset,
//! common in exported props and helmets) sample a repeating texture exactly as they would
//! in [0, 1]², so moving each chart by whole tiles keeps the artist's layout and every
//! texel, where a fresh unwrap would re-bake everything. Charts that span a tile border
//! (real tiling) cannot be moved into one tile; those meshes still need an unwrap.

use std::collections::HashMap;

use crate::mesh::Mesh;

/// What [`retile`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Retiled {
    /// Charts (UV0 islands) in the mesh.
    pub charts: usize,
    /// Charts moved by whole tiles.
    pub moved: usize,
}

/// How far past a tile border a chart may reach and still count as inside (float noise of
/// exporters that write 1.0000001).
const TOLERANCE: f32 = 1e-4;

/// `mesh` with each UV0 chart moved by whole tiles into [0, 1]², or None when there is no
/// UV0, nothing lies outside, or some chart spans a tile border.
pub fn retile(mesh: &Mesh) -> Option<(Mesh, Retiled)> {
    let uv = mesh.uv0()?;
    if uv.iter().all(|p| p.iter().all(|&c| (-TOLERANCE..=1.0 + TOLERANCE).contains(&c))) {
        return None;
    }
    // Charts: vertices joined through triangles (union-find over vertex indices).
    let mut parent: Vec<u32> = (0..uv.len() as u32).collect();
    for t in &mesh.triangles {
        let r0 = crate::math::union_root(&mut parent, t[0]);
        for &v in &t[1..] {
            let r = crate::math::union_root(&mut parent, v);
            if r != r0 {
                parent[r as usize] = r0;
            }
        }
    }
    let mut boxes: HashMap<u32, [f32; 4]> = HashMap::new();
    let used: Vec<bool> = {
        let mut u = vec![false; uv.len()];
        mesh.triangles.iter().flatten().for_each(|&v| u[v as usize] = true);
        u
    };
    for v in 0..uv.len() as u32 {
        if !used[v as usize] {
            continue;
        }
        let r = crate::math::union_root(&mut parent, v);
        let p = uv[v as usize];
        let b = boxes.entry(r).or_insert([f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY]);
        *b = [b[0].min(p[0]), b[1].min(p[1]), b[2].max(p[0]), b[3].max(p[1])];
    }
    let mut shift: HashMap<u32, [f32; 2]> = HashMap::new();
    for (&r, b) in &boxes {
        if !b.iter().all(|c| c.is_finite()) {
            return None;
        }
        let s = [(b[0] + TOLERANCE).floor(), (b[1] + TOLERANCE).floor()];
        if b[2] - s[0] > 1.0 + TOLERANCE || b[3] - s[1] > 1.0 + TOLERANCE {
            return None;
        }
        shift.insert(r, s);
    }
    let mut out = mesh.clone();
    let set = &mut out.uv_sets[0];
    for v in 0..set.len() as u32 {
        if !used[v as usize] {
            continue;
        }
        let s = shift[&crate::math::union_root(&mut parent, v)];
        set[v as usize] = [set[v as usize][0] - s[0], set[v as usize][1] - s[1]];
    }
    let moved = shift.values().filter(|s| **s != [0.0, 0.0]).count();
    Some((out, Retiled { charts: shift.len(), moved }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_quads(offset_a: [f32; 2], offset_b: [f32; 2]) -> Mesh {
        let quad = |o: [f32; 2]| [[0.1, 0.1], [0.4, 0.1], [0.4, 0.4], [0.1, 0.4]].map(|p| [p[0] + o[0], p[1] + o[1]]);
        let mut uv: Vec<[f32; 2]> = quad(offset_a).to_vec();
        uv.extend(quad(offset_b));
        Mesh {
            positions: vec![[0., 0., 0.], [1., 0., 0.], [1., 1., 0.], [0., 1., 0.], [0., 0., 1.], [1., 0., 1.], [1., 1., 1.], [0., 1., 1.]],
            uv_sets: vec![uv],
            triangles: vec![[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]],
            material_ids: vec![0; 4],
            ..Mesh::default()
        }
    }

    #[test]
    fn charts_in_other_tiles_move_home_by_whole_tiles() {
        let m = two_quads([1.0, 0.0], [-3.0, 2.0]);
        let (r, stats) = retile(&m).expect("movable");
        assert_eq!(stats, Retiled { charts: 2, moved: 2 });
        for (got, orig) in r.uv_sets[0].iter().zip(&m.uv_sets[0]) {
            // The same place within its tile: the fractional parts agree.
            assert!((got[0] - orig[0].rem_euclid(1.0)).abs() < 1e-6 && (got[1] - orig[1].rem_euclid(1.0)).abs() < 1e-6, "{got:?} from {orig:?}");
            assert!((0.0..=1.0).contains(&got[0]) && (0.0..=1.0).contains(&got[1]));
        }
    }

    #[test]
    fn a_chart_across_a_tile_border_or_uvs_already_home_are_left_alone() {
        assert!(retile(&two_quads([0.0, 0.0], [0.8, 0.0])).is_none(), "a chart spanning u = 1 cannot move into one tile");
        assert!(retile(&two_quads([0.0, 0.0], [0.5, 0.5])).is_none(), "nothing outside: nothing to do");
    }
}
