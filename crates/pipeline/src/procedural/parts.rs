//! A mesh split into the parts a prompt talks about, and the prompt's materials given to
//! them by rules a user can predict.
//!
//! *Pieces* are connected surfaces (triangles joined through shared vertices, within one
//! material slot); a single-piece mesh is split further where the surface folds sharply.
//! *Parts* are what gets a material: the material slots when the mesh has several, else the
//! input's named nodes or objects when it has several (a chest's "lid" and "latch"), else
//! pieces grouped by likeness (the 16 staves of a barrel are one part, its 4 hoops another).
//! Assignment: a prompt that names one material gives it to everything; "X with Y bands"
//! gives Y to the parts that look like bands (handles, legs, trim, lids likewise), or to the
//! smallest parts when none does, and X to the rest; slot names that name a material
//! ("iron", "wood") take it first.

use std::collections::{BTreeSet, HashMap};

use matany_mesh::Mesh;
use matany_render::math::{Vec3, cross, dot, length, normalize_or, sub};

/// A connected surface.
#[derive(Clone, Debug)]
pub struct Piece {
    /// Triangles.
    pub triangles: Vec<u32>,
    /// Surface area.
    pub area: f32,
    /// Area-weighted centre.
    pub centre: Vec3,
    /// Unit principal axis (of the area-weighted covariance).
    pub axis: Vec3,
    /// Extents along its principal axes, largest first.
    pub extents: [f32; 3],
    /// The material slot of its triangles.
    pub slot: u32,
    /// The input's node (or OBJ object) of its triangles, when the file had any.
    pub node: Option<u32>,
}

/// A part: pieces that share a material.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Part {
    /// Its name: the slot's, or "part1", "part2", … by decreasing area.
    pub name: String,
    /// Indices into the segmentation's pieces.
    #[serde(skip)]
    pub pieces: Vec<usize>,
    /// Separate surfaces in it (connected across split vertices).
    pub components: usize,
    /// Triangles in all.
    pub triangles: usize,
    /// Share of the surface area.
    pub area_share: f32,
    /// Whether it is shaped like bands around the object's axis.
    pub band_like: bool,
    /// Where its centre sits between the object's bottom (0) and top (1).
    pub height: f32,
}

/// The parts of a mesh.
#[derive(Clone, Debug)]
pub struct Segmentation {
    /// Every piece.
    pub pieces: Vec<Piece>,
    /// The parts, largest first.
    pub parts: Vec<Part>,
    /// Per triangle: its piece.
    pub piece_of: Vec<u32>,
    /// Per triangle: its part.
    pub part_of: Vec<u32>,
    /// How the parts were found.
    pub method: &'static str,
}

fn area_and_normal(mesh: &Mesh, t: usize) -> (f32, Vec3) {
    let [a, b, c] = mesh.corners(t);
    let n = cross(sub(b, a), sub(c, a));
    (0.5 * length(n), normalize_or(n, [0.0, 0.0, 1.0]))
}

struct UnionFind(Vec<u32>);

impl UnionFind {
    fn new(n: usize) -> Self {
        UnionFind((0..n as u32).collect())
    }
    fn find(&mut self, mut x: u32) -> u32 {
        while self.0[x as usize] != x {
            self.0[x as usize] = self.0[self.0[x as usize] as usize];
            x = self.0[x as usize];
        }
        x
    }
    fn join(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            self.0[ra.max(rb) as usize] = ra.min(rb);
        }
    }
}

/// Groups of triangles from a union-find, in order of first triangle.
fn groups(uf: &mut UnionFind, n: usize) -> Vec<Vec<u32>> {
    let mut index: HashMap<u32, usize> = HashMap::new();
    let mut out: Vec<Vec<u32>> = Vec::new();
    for t in 0..n as u32 {
        let r = uf.find(t);
        let k = *index.entry(r).or_insert_with(|| {
            out.push(Vec::new());
            out.len() - 1
        });
        out[k].push(t);
    }
    out
}

/// Symmetric 3×3 eigen-decomposition by Jacobi rotations: (values, vectors as rows).
fn eigen3(mut a: [[f64; 3]; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..32 {
        let (mut p, mut q, mut big) = (0, 1, 0.0);
        for i in 0..3 {
            for j in i + 1..3 {
                if a[i][j].abs() > big {
                    big = a[i][j].abs();
                    p = i;
                    q = j;
                }
            }
        }
        if big < 1e-15 {
            break;
        }
        let theta = 0.5 * (2.0 * a[p][q]).atan2(a[q][q] - a[p][p]);
        let (s, c) = theta.sin_cos();
        for k in 0..3 {
            let (akp, akq) = (a[k][p], a[k][q]);
            a[k][p] = c * akp - s * akq;
            a[k][q] = s * akp + c * akq;
        }
        for k in 0..3 {
            let (apk, aqk) = (a[p][k], a[q][k]);
            a[p][k] = c * apk - s * aqk;
            a[q][k] = s * apk + c * aqk;
        }
        for row in v.iter_mut() {
            let (vp, vq) = (row[p], row[q]);
            row[p] = c * vp - s * vq;
            row[q] = s * vp + c * vq;
        }
    }
    let vals = [a[0][0], a[1][1], a[2][2]];
    let vecs = [[v[0][0], v[1][0], v[2][0]], [v[0][1], v[1][1], v[2][1]], [v[0][2], v[1][2], v[2][2]]];
    (vals, vecs)
}

fn describe(mesh: &Mesh, tris: Vec<u32>) -> Piece {
    let mut area = 0.0f64;
    let mut c = [0.0f64; 3];
    let verts: Vec<Vec3> = tris.iter().flat_map(|&t| mesh.triangles[t as usize]).map(|v| mesh.positions[v as usize]).collect();
    for &t in &tris {
        let (a, _) = area_and_normal(mesh, t as usize);
        let [p, q, r] = mesh.corners(t as usize);
        for k in 0..3 {
            c[k] += a as f64 * (p[k] + q[k] + r[k]) as f64 / 3.0;
        }
        area += a as f64;
    }
    let centre: Vec3 = if area > 0.0 { c.map(|v| (v / area) as f32) } else { verts.first().copied().unwrap_or([0.0; 3]) };
    let mut cov = [[0.0f64; 3]; 3];
    for p in &verts {
        let d = sub(*p, centre);
        for i in 0..3 {
            for j in 0..3 {
                cov[i][j] += (d[i] * d[j]) as f64;
            }
        }
    }
    let (vals, vecs) = eigen3(cov);
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| vals[b].total_cmp(&vals[a]));
    let axes: Vec<Vec3> = order.iter().map(|&k| vecs[k].map(|x| x as f32)).collect();
    let extents: [f32; 3] = std::array::from_fn(|k| {
        let (lo, hi) = verts.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| {
            let d = dot(sub(*p, centre), axes[k]);
            (lo.min(d), hi.max(d))
        });
        if verts.is_empty() { 0.0 } else { hi - lo }
    });
    let slot = tris.first().map_or(0, |&t| mesh.material_ids.get(t as usize).copied().unwrap_or(0));
    let node = tris.first().and_then(|&t| mesh.node_ids.get(t as usize).copied());
    Piece { triangles: tris, area: area as f32, centre, axis: normalize_or(axes[0], [0.0, 1.0, 0.0]), extents, slot, node }
}

/// Connected pieces within each material slot: triangles that share a vertex (by index, or
/// by position when `welded`: a UV seam or a flat-shaded crease splits vertices, not the
/// surface).
fn connected(mesh: &Mesh, welded: bool) -> Vec<Vec<u32>> {
    let n = mesh.triangles.len();
    let mut uf = UnionFind::new(n);
    let mut first: HashMap<([i64; 3], u32), u32> = HashMap::new();
    for (t, tri) in mesh.triangles.iter().enumerate() {
        let slot = mesh.material_ids.get(t).copied().unwrap_or(0);
        for &v in tri {
            let key = if welded { mesh.positions[v as usize].map(|c| (c * 1e5).round() as i64) } else { [v as i64, 0, 0] };
            match first.get(&(key, slot)) {
                Some(&o) => uf.join(o, t as u32),
                None => {
                    first.insert((key, slot), t as u32);
                }
            }
        }
    }
    groups(&mut uf, n)
}

/// Splits one piece where the surface folds by more than `crease_deg` between neighbouring
/// triangles (edges found by welded position, so split vertices still count as shared).
fn split_at_creases(mesh: &Mesh, tris: &[u32], crease_deg: f32) -> Vec<Vec<u32>> {
    let key = |p: Vec3| p.map(|c| (c * 1e5).round() as i64);
    let mut edges: HashMap<([i64; 3], [i64; 3]), Vec<u32>> = HashMap::new();
    for (k, &t) in tris.iter().enumerate() {
        let c = mesh.corners(t as usize);
        for e in 0..3 {
            let (a, b) = (key(c[e]), key(c[(e + 1) % 3]));
            edges.entry(if a < b { (a, b) } else { (b, a) }).or_default().push(k as u32);
        }
    }
    let normals: Vec<Vec3> = tris.iter().map(|&t| area_and_normal(mesh, t as usize).1).collect();
    let cos = crease_deg.to_radians().cos();
    let mut uf = UnionFind::new(tris.len());
    for ts in edges.values() {
        for i in 0..ts.len() {
            for j in i + 1..ts.len() {
                if dot(normals[ts[i] as usize], normals[ts[j] as usize]) > cos {
                    uf.join(ts[i], ts[j]);
                }
            }
        }
    }
    groups(&mut uf, tris.len()).into_iter().map(|g| g.into_iter().map(|k| tris[k as usize]).collect()).collect()
}

/// Whether two pieces look alike (areas and extents within 30 %).
fn alike(a: &Piece, b: &Piece) -> bool {
    let close = |x: f32, y: f32| (x - y).abs() <= 0.3 * x.max(y).max(1e-6);
    close(a.area, b.area) && (0..3).all(|k| close(a.extents[k], b.extents[k]) || (a.extents[k] - b.extents[k]).abs() < 0.02)
}

/// Whether `pieces` wrap around the vertical line through `centre` as bands do: each piece
/// a narrow ring (points at nearly one distance from the line, most of the way round, short
/// along it).
fn band_like(mesh: &Mesh, pieces: &[&Piece], centre: Vec3) -> bool {
    pieces.iter().all(|p| {
        let pts: Vec<Vec3> = p.triangles.iter().flat_map(|&t| mesh.triangles[t as usize]).map(|v| mesh.positions[v as usize]).collect();
        let radial: Vec<f32> = pts.iter().map(|q| ((q[0] - centre[0]).powi(2) + (q[2] - centre[2]).powi(2)).sqrt()).collect();
        let (rmin, rmax) = radial.iter().fold((f32::MAX, 0.0f32), |(lo, hi), &r| (lo.min(r), hi.max(r)));
        let (ymin, ymax) = pts.iter().fold((f32::MAX, f32::MIN), |(lo, hi), q| (lo.min(q[1]), hi.max(q[1])));
        let mut sectors = [false; 12];
        for q in &pts {
            let a = (q[2] - centre[2]).atan2(q[0] - centre[0]);
            sectors[(((a + std::f32::consts::PI) / std::f32::consts::TAU * 12.0) as usize).min(11)] = true;
        }
        rmax > 0.0 && rmin > 0.75 * rmax && sectors.iter().filter(|&&s| s).count() >= 11 && (ymax - ymin) < 0.6 * rmax
    })
}

/// Splits `mesh` into pieces and parts.
pub fn segment(mesh: &Mesh) -> Segmentation {
    let n = mesh.triangles.len();
    let (raw, slots, named_nodes, method) = find_components(mesh);
    let components: Vec<Piece> = raw.into_iter().map(|t| describe(mesh, t)).collect();
    let part_pieces = group_parts(mesh, &components, &slots, &named_nodes, method);
    let mut parts = describe_parts(mesh, &components, &part_pieces);
    let mut part_of = vec![0u32; n];
    for (pi, part) in parts.iter().enumerate() {
        for &k in &part.pieces {
            for &t in &components[k].triangles {
                part_of[t as usize] = pi as u32;
            }
        }
    }
    let (pieces, piece_of) = pieces_of_parts(mesh, &mut parts, &part_of);
    Segmentation { pieces, parts, piece_of, part_of, method }
}

/// The name of triangle `t`'s node, when the input had nodes.
fn node_name(mesh: &Mesh, t: u32) -> Option<String> {
    mesh.node_ids.get(t as usize).map(|&n| mesh.nodes[n as usize].display_name(n as usize))
}

/// The components parts are made of (their triangles), the mesh's material slots and named
/// nodes, and how the parts will be found: by slots, nodes, creases or connected pieces.
fn find_components(mesh: &Mesh) -> (Vec<Vec<u32>>, BTreeSet<u32>, BTreeSet<String>, &'static str) {
    let n = mesh.triangles.len();
    // Components (what parts are made of) join across split vertices; pieces (what
    // patterns follow: a stave, a plank) do not.
    let mut raw = connected(mesh, true);
    let slots: BTreeSet<u32> = mesh.material_ids.iter().copied().collect();
    // Nodes count by name: an artist's two "handle" nodes are one part.
    let named_nodes: BTreeSet<String> = (0..n as u32).filter_map(|t| node_name(mesh, t)).collect();
    let mut method = if slots.len() > 1 {
        "material slots"
    } else if named_nodes.len() > 1 {
        "nodes"
    } else {
        "connected pieces"
    };
    if method == "nodes" {
        // A welded component may touch two nodes (a lid resting on its box): split it.
        raw = raw
            .into_iter()
            .flat_map(|c| {
                let mut by: std::collections::BTreeMap<u32, Vec<u32>> = std::collections::BTreeMap::new();
                for t in c {
                    by.entry(mesh.node_ids[t as usize]).or_default().push(t);
                }
                by.into_values()
            })
            .collect();
    }
    if raw.len() == 1
        && slots.len() <= 1
        && method != "nodes"
        && let Some(kept) = crease_parts(mesh, &raw[0])
    {
        raw = kept;
        method = "creases";
    }
    (raw, slots, named_nodes, method)
}

/// The one component `tris` of a mesh split where its surface folds sharply, when that gives
/// at least two real parts.
fn crease_parts(mesh: &Mesh, tris: &[u32]) -> Option<Vec<Vec<u32>>> {
    let split = split_at_creases(mesh, tris, 40.0);
    let total = mesh.triangles.len().max(1);
    // Keep a crease split only when it gives real parts (each at least 2 % of triangles).
    let big: Vec<Vec<u32>> = split.iter().filter(|g| g.len() * 50 >= total).cloned().collect();
    if big.len() < 2 {
        return None;
    }
    let mut rest: Vec<u32> = split.into_iter().filter(|g| g.len() * 50 < total).flatten().collect();
    let mut kept = big;
    // Slivers between the big regions go to the largest one.
    kept.sort_by_key(|g| std::cmp::Reverse(g.len()));
    kept[0].append(&mut rest);
    Some(kept)
}

/// The components of each part, with its name (empty for parts grouped by likeness): slots
/// when there are several; else named nodes; else pieces grouped by likeness.
fn group_parts(mesh: &Mesh, components: &[Piece], slots: &BTreeSet<u32>, named_nodes: &BTreeSet<String>, method: &str) -> Vec<(String, Vec<usize>)> {
    let mut part_pieces: Vec<(String, Vec<usize>)> = Vec::new();
    if slots.len() > 1 {
        for &s in slots {
            let ps: Vec<usize> = (0..components.len()).filter(|&i| components[i].slot == s).collect();
            if !ps.is_empty() {
                let name = mesh.materials.get(s as usize).map(|m| m.name.clone()).unwrap_or_default();
                part_pieces.push((name, ps));
            }
        }
    } else if method == "nodes" {
        for name in named_nodes {
            let ps: Vec<usize> =
                (0..components.len()).filter(|&i| components[i].triangles.first().and_then(|&t| node_name(mesh, t)).as_ref() == Some(name)).collect();
            // A node whose triangles all went to pieces led by another node's is no part.
            if !ps.is_empty() {
                part_pieces.push((name.clone(), ps));
            }
        }
    } else {
        let mut order: Vec<usize> = (0..components.len()).collect();
        order.sort_by(|&a, &b| components[b].area.total_cmp(&components[a].area));
        for i in order {
            match part_pieces.iter_mut().find(|(_, g)| alike(&components[g[0]], &components[i])) {
                Some((_, g)) => g.push(i),
                None => part_pieces.push((String::new(), vec![i])),
            }
        }
    }
    part_pieces
}

/// The parts of `part_pieces` (indices into `components`), largest first, the unnamed ones
/// named "part1", "part2", … by that order.
fn describe_parts(mesh: &Mesh, components: &[Piece], part_pieces: &[(String, Vec<usize>)]) -> Vec<Part> {
    let total_area: f32 = components.iter().map(|p| p.area).sum::<f32>().max(1e-12);
    let bounds = mesh.bounds();
    let (ylo, yhi) = bounds.map_or((0.0, 1.0), |b| (b.min[1], b.max[1]));
    let centre = bounds.map_or([0.0; 3], |b| std::array::from_fn(|k| 0.5 * (b.min[k] + b.max[k])));
    let mut parts: Vec<Part> = part_pieces
        .iter()
        .filter(|(_, ps)| !ps.is_empty())
        .map(|(name, ps)| {
            let area: f32 = ps.iter().map(|&i| components[i].area).sum();
            let refs: Vec<&Piece> = ps.iter().map(|&i| &components[i]).collect();
            let cy = ps.iter().map(|&i| components[i].centre[1] * components[i].area).sum::<f32>() / area.max(1e-12);
            Part {
                name: name.clone(),
                pieces: ps.clone(),
                components: ps.len(),
                triangles: ps.iter().map(|&i| components[i].triangles.len()).sum(),
                area_share: area / total_area,
                band_like: band_like(mesh, &refs, centre),
                height: if yhi > ylo { (cy - ylo) / (yhi - ylo) } else { 0.5 },
            }
        })
        .collect();
    parts.sort_by(|a, b| b.area_share.total_cmp(&a.area_share));
    for (k, p) in parts.iter_mut().enumerate() {
        if p.name.is_empty() {
            p.name = format!("part{}", k + 1);
        }
    }
    parts
}

/// The mesh's pieces and each triangle's piece, with the parts' piece lists (until now
/// indices of components) renamed to them.
fn pieces_of_parts(mesh: &Mesh, parts: &mut [Part], part_of: &[u32]) -> (Vec<Piece>, Vec<u32>) {
    // Pieces: index-connected surfaces, each inside one component; the parts' piece lists
    // name them from here on.
    let pieces: Vec<Piece> = connected(mesh, false).into_iter().map(|t| describe(mesh, t)).collect();
    let mut piece_of = vec![0u32; mesh.triangles.len()];
    for (k, p) in pieces.iter().enumerate() {
        for &t in &p.triangles {
            piece_of[t as usize] = k as u32;
        }
    }
    for part in parts.iter_mut() {
        part.pieces.clear();
    }
    for (k, p) in pieces.iter().enumerate() {
        if let Some(&t) = p.triangles.first() {
            parts[part_of[t as usize] as usize].pieces.push(k);
        }
    }
    (pieces, piece_of)
}

/// The words of a name as files spell them: split at anything not a letter or digit and at
/// camel-case and digit boundaries ("LeatherPartsMat", "iron_bands2" → leather, parts, mat;
/// iron, bands, 2), lower case.
pub fn name_words(name: &str) -> Vec<String> {
    let mut words = Vec::new();
    let mut word = String::new();
    let mut prev: Option<char> = None;
    for c in name.chars() {
        let boundary = match prev {
            _ if !c.is_ascii_alphanumeric() => true,
            Some(p) => (p.is_ascii_lowercase() && c.is_ascii_uppercase()) || (p.is_ascii_digit() != c.is_ascii_digit()),
            None => false,
        };
        if boundary && !word.is_empty() {
            words.push(std::mem::take(&mut word));
        }
        if c.is_ascii_alphanumeric() {
            word.push(c.to_ascii_lowercase());
        }
        prev = Some(c);
    }
    if !word.is_empty() {
        words.push(word);
    }
    words
}

/// How well `part` fits a part word ("bands", "legs", …): higher is better, 0 = not at all.
pub fn role_fit(part: &Part, role: &str) -> f32 {
    let small = (1.0 - part.area_share).max(0.0);
    let stem = role.trim_end_matches('s');
    // A part the file names after the role ("table_leg_02", "Lid") is that part, whatever
    // its shape.
    // A grip is the handle, and a handle the grip.
    let also = match stem {
        "grip" => "handle",
        "handle" => "grip",
        _ => stem,
    };
    // Words for any part ("parts", "details") name none: "MetalPartsMat" is not the glass.
    let generic = matches!(stem, "part" | "detail" | "accent");
    let named = stem.len() >= 3 && !generic && name_words(&part.name).iter().any(|w| [stem, also].contains(&w.trim_end_matches('s')));
    if named {
        return 3.0 + small;
    }
    match stem {
        "band" | "hoop" | "ring" | "strap" => {
            if part.band_like {
                2.0 + small
            } else {
                0.0
            }
        }
        "leg" | "feet" | "foot" | "base" | "stand" => (1.0 - part.height) * small,
        "lid" | "cap" | "top" | "knob" => part.height * small,
        "seat" | "cushion" => small * (1.0 - (part.height - 0.45).abs()),
        _ => small,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_barrel_splits_into_staves_lids_and_hoops_with_or_without_its_slots() {
        let barrel = matany_mesh::procedural::barrel();
        let s = segment(&barrel);
        assert_eq!(s.method, "material slots");
        assert_eq!(s.parts.iter().map(|p| p.name.as_str()).collect::<Vec<_>>(), vec!["wood", "iron"]);
        assert!(s.parts[1].band_like && !s.parts[0].band_like);
        let mut merged = barrel.clone();
        merged.material_ids.iter_mut().for_each(|m| *m = 0);
        let s = segment(&merged);
        assert_eq!(s.method, "connected pieces");
        // 16 staves, 2 lids, 4 hoops: three parts.
        assert_eq!(s.parts.len(), 3, "{:?}", s.parts);
        let bands: Vec<&Part> = s.parts.iter().filter(|p| p.band_like).collect();
        assert_eq!(bands.len(), 1);
        assert_eq!(bands[0].components, 4);
        // The hoops' triangles are exactly the iron slot's.
        let hoop_tris: usize = bands[0].triangles;
        assert_eq!(hoop_tris, barrel.material_ids.iter().filter(|&&m| m == 1).count());
        assert!(role_fit(bands[0], "bands") > role_fit(&s.parts[0], "bands"));
    }

    #[test]
    fn names_split_into_words_at_separators_case_and_digits() {
        assert_eq!(name_words("LeatherPartsMat"), ["leather", "parts", "mat"]);
        assert_eq!(name_words("iron_bands2"), ["iron", "bands", "2"]);
        assert_eq!(name_words("Material.001"), ["material", "001"]);
        // An all-capitals word stays one word.
        assert_eq!(name_words("WOOD-top"), ["wood", "top"]);
        assert!(name_words("").is_empty() && name_words("__").is_empty());
    }

    #[test]
    fn principal_axes_follow_the_longest_direction() {
        let barrel = matany_mesh::procedural::barrel();
        let s = segment(&barrel);
        // Each stave runs up the barrel.
        for p in s.pieces.iter().filter(|p| p.slot == 0 && p.extents[0] > 0.8) {
            assert!(p.axis[1].abs() > 0.95, "stave axis {:?}", p.axis);
        }
    }
}
