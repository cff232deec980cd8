//! Open surfaces wound inside out. The loader turns closed pieces by their volume; an open
//! piece (a barrel's stave, a scan with holes) encloses none, so its outside is found by
//! looking: from points of its surface, a ray along the winding's normal and one against it.
//! Outward, the front ray leaves the object and the back ray meets more of it; a piece whose
//! back rays leave clearly more often than its front rays faces in. Where both leave (a lone
//! sheet) or neither does, nothing says which way is out, and the piece is kept.

use matany_mesh::Mesh;
use matany_mesh::orient::consistent_pieces;
use matany_render::bvh::Bvh;
use matany_render::math::{Vec3, add, cross, length, normalize_or, scale, sub};

/// Rays cast in all, at most (two per sampled triangle): about 0.1 s on two cores.
const RAY_BUDGET: usize = 65_536;
/// Triangles sampled per piece, at least and at most.
const SAMPLES: (usize, usize) = (8, 64);

/// The open pieces of `mesh` that face in, as triangle lists (none when its normals come
/// from the file: they are the file's statement, whatever the winding).
pub fn inside_out_open_pieces(mesh: &Mesh) -> Vec<Vec<usize>> {
    if !mesh.normals_computed || mesh.triangles.is_empty() {
        return Vec::new();
    }
    let corners = |t: usize| mesh.triangles[t].map(|v| mesh.positions[v as usize]);
    let area = |t: usize| {
        let [a, b, c] = corners(t);
        0.5 * length(cross(sub(b, a), sub(c, a)))
    };
    let mut open: Vec<(Vec<usize>, f32)> = consistent_pieces(&mesh.positions, &mesh.triangles)
        .into_iter()
        .filter(|(_, closed)| !closed)
        .map(|(tris, _)| {
            let a = tris.iter().map(|&t| area(t)).sum::<f32>();
            (tris, a)
        })
        .filter(|(_, a)| *a > 0.0)
        .collect();
    if open.is_empty() {
        return Vec::new();
    }
    // The largest pieces first, while the budget lasts: they are what a user sees.
    open.sort_by(|a, b| b.1.total_cmp(&a.1));
    let total: f32 = open.iter().map(|p| p.1).sum();
    let bvh = Bvh::new(&mesh.positions, &mesh.triangles);
    let extent = mesh.bounds().map_or(1.0, |b| length(b.extent()));
    let eps = extent * 1e-4;
    let far = extent * 10.0;
    let mut budget = RAY_BUDGET / 2;
    let mut out = Vec::new();
    for (tris, a) in open {
        let want = ((a / total * budget as f32).ceil() as usize).clamp(SAMPLES.0, SAMPLES.1).min(tris.len());
        if want > budget {
            break;
        }
        budget -= want;
        let (mut front, mut back, mut seen) = (0usize, 0usize, 0usize);
        for k in 0..want {
            let t = tris[k * tris.len() / want];
            let [p0, p1, p2] = corners(t);
            let n = cross(sub(p1, p0), sub(p2, p0));
            if length(n) <= 0.0 {
                continue;
            }
            let n: Vec3 = normalize_or(n, [0.0, 1.0, 0.0]);
            let c = scale(add(add(p0, p1), p2), 1.0 / 3.0);
            let leaves = |dir: Vec3| !bvh.occluded(add(c, scale(dir, eps)), dir, far);
            front += leaves(n) as usize;
            back += leaves(scale(n, -1.0)) as usize;
            seen += 1;
        }
        // Clearly more back rays leave: at least twice as many, and a quarter of the samples more.
        if seen > 0 && back >= 2 * front && back >= front + seen.div_ceil(4) {
            out.push(tris);
        }
    }
    out.sort();
    out
}

/// `mesh` with its inside-out open pieces reversed and normals recomputed from the new
/// winding, and how many pieces were turned; None when there are none.
pub fn turn_open_pieces_outward(mesh: &Mesh) -> Option<(Mesh, usize)> {
    let pieces = inside_out_open_pieces(mesh);
    if pieces.is_empty() {
        return None;
    }
    let mut m = mesh.clone();
    for &t in pieces.iter().flatten() {
        m.triangles[t].swap(1, 2);
    }
    m.recompute_normals();
    Some((m, pieces.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An open box (a cube without its top) wound so that it faces out, or in; and a lone
    /// square sheet beside it.
    fn open_box(inward: bool) -> Mesh {
        let mut m = Mesh::default();
        // Four walls and a floor of a unit box, each a quad of two triangles.
        let quads: [[[f32; 3]; 4]; 5] = [
            [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 1.0], [0.0, 0.0, 1.0]],
            [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0]],
            [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 1.0, 1.0], [1.0, 0.0, 1.0]],
            [[1.0, 0.0, 1.0], [1.0, 1.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]],
            [[0.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]],
        ];
        for q in quads.iter().chain(std::iter::once(&[[3.0, 0.0, 0.0], [4.0, 0.0, 0.0], [4.0, 0.0, 1.0], [3.0, 0.0, 1.0]])) {
            let base = m.positions.len() as u32;
            m.positions.extend_from_slice(q);
            let (a, b) =
                if inward { ([base, base + 2, base + 1], [base, base + 3, base + 2]) } else { ([base, base + 1, base + 2], [base, base + 2, base + 3]) };
            m.triangles.extend([a, b]);
        }
        m.material_ids = vec![0; m.triangles.len()];
        m.materials.push(matany_mesh::Material::default());
        m.recompute_normals();
        m
    }

    /// Whether triangle `t` of `m` faces away from the box's centre.
    fn faces_out(m: &Mesh, t: usize) -> bool {
        let [a, b, c] = m.triangles[t].map(|v| m.positions[v as usize]);
        let n = cross(sub(b, a), sub(c, a));
        let d = sub(a, [0.5, 0.5, 0.5]);
        n[0] * d[0] + n[1] * d[1] + n[2] * d[2] > 0.0
    }

    #[test]
    fn an_open_box_facing_in_is_turned_and_a_lone_sheet_is_not() {
        let outward = open_box(false);
        assert!((0..10).all(|t| faces_out(&outward, t)), "the test's box faces out");
        assert!(inside_out_open_pieces(&outward).is_empty(), "a box facing out stays");
        let inward = open_box(true);
        assert_eq!(inside_out_open_pieces(&inward), vec![(0..10).collect::<Vec<usize>>()], "the box, not the sheet");
        let (turned, n) = turn_open_pieces_outward(&inward).expect("turned");
        assert_eq!(n, 1);
        assert!((0..10).all(|t| faces_out(&turned, t)));
        assert_eq!(turned.triangles[10..], inward.triangles[10..], "the sheet is as it was");
        // Normals follow: the floor's now point down, out of the box.
        let floor = turned.triangles[0].map(|v| turned.normals[v as usize]);
        assert!(floor.iter().all(|n| n[1] < 0.0), "{floor:?}");
        // Normals from the file are the file's word: nothing is turned.
        let mut given = inward.clone();
        given.normals_computed = false;
        assert!(inside_out_open_pieces(&given).is_empty());
    }
}
