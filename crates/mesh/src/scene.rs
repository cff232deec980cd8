//! The scene graph a file had — nodes with names, parents and local transforms — kept beside
//! the merged mesh so that export can write the hierarchy back: engines and scripts find parts
//! by node and mesh name, and an artist's pivots and placements are part of the asset.
//!
//! Matrices are column-major 4×4 (`m[column][row]`), as glTF stores them.

/// A column-major 4×4 matrix.
pub type Mat4 = [[f32; 4]; 4];

/// The identity matrix.
pub const IDENTITY: Mat4 = [[1., 0., 0., 0.], [0., 1., 0., 0.], [0., 0., 1., 0.], [0., 0., 0., 1.]];

/// `a · b`.
pub fn mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut out = [[0.0; 4]; 4];
    for c in 0..4 {
        for r in 0..4 {
            out[c][r] = (0..4).map(|k| a[k][r] * b[c][k]).sum();
        }
    }
    out
}

/// `m · (p, 1)`.
pub fn transform_point(m: &Mat4, p: [f32; 3]) -> [f32; 3] {
    std::array::from_fn(|r| m[0][r] * p[0] + m[1][r] * p[1] + m[2][r] * p[2] + m[3][r])
}

/// `m · (v, 0)`.
pub fn transform_vector(m: &Mat4, v: [f32; 3]) -> [f32; 3] {
    std::array::from_fn(|r| m[0][r] * v[0] + m[1][r] * v[1] + m[2][r] * v[2])
}

/// The determinant of the upper-left 3×3 block (negative: the transform mirrors).
pub fn det3(m: &Mat4) -> f32 {
    m[0][0] * (m[1][1] * m[2][2] - m[2][1] * m[1][2]) - m[1][0] * (m[0][1] * m[2][2] - m[2][1] * m[0][2]) + m[2][0] * (m[0][1] * m[1][2] - m[1][1] * m[0][2])
}

/// The cofactor matrix of the upper-left 3×3 block (= det · inverse-transpose).
fn cofactor3(m: &Mat4) -> Mat4 {
    let a = |c: usize, r: usize| m[c][r];
    let mut n = IDENTITY;
    for c in 0..3 {
        for r in 0..3 {
            let (c1, c2) = ((c + 1) % 3, (c + 2) % 3);
            let (r1, r2) = ((r + 1) % 3, (r + 2) % 3);
            n[c][r] = a(c1, r1) * a(c2, r2) - a(c2, r1) * a(c1, r2);
        }
    }
    n
}

/// The inverse-transpose of the upper-left 3×3 block: what carries normals. A singular block
/// keeps its cofactors (normals still point somewhere sensible, and are renormalized later).
pub fn normal_matrix(m: &Mat4) -> Mat4 {
    let d = det3(m);
    let s = if d.abs() > 0.0 { 1.0 / d } else { 1.0 };
    let mut n = cofactor3(m);
    for col in n.iter_mut().take(3) {
        for v in col.iter_mut().take(3) {
            *v *= s;
        }
    }
    n
}

/// The inverse of an affine matrix (last row 0 0 0 1), or None when it is singular.
pub fn inverse_affine(m: &Mat4) -> Option<Mat4> {
    let det = det3(m);
    if !(det.abs() > 1e-20) || !det.is_finite() {
        return None;
    }
    // inverse(A) = cofactor(A)ᵀ / det.
    let cof = cofactor3(m);
    let mut inv = IDENTITY;
    for c in 0..3 {
        for r in 0..3 {
            inv[c][r] = cof[r][c] / det;
        }
    }
    let t = transform_vector(&inv, [m[3][0], m[3][1], m[3][2]]);
    inv[3] = [-t[0], -t[1], -t[2], 1.0];
    inv.iter().flatten().all(|v| v.is_finite()).then_some(inv)
}

/// A local transform as translation, rotation and scale, applied scale first: what glTF
/// nodes store and what every engine's transform component holds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trs {
    /// Translation.
    pub translation: [f32; 3],
    /// Unit quaternion `[x, y, z, w]`.
    pub rotation: [f32; 4],
    /// Per-axis scale.
    pub scale: [f32; 3],
}

impl Default for Trs {
    fn default() -> Self {
        Trs::IDENTITY
    }
}

impl Trs {
    /// No translation, rotation or scale.
    pub const IDENTITY: Trs = Trs { translation: [0.0; 3], rotation: [0.0, 0.0, 0.0, 1.0], scale: [1.0; 3] };

    /// `T · R · S`.
    pub fn matrix(&self) -> Mat4 {
        let [x, y, z, w] = self.rotation;
        let [sx, sy, sz] = self.scale;
        let r = [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + z * w), 2.0 * (x * z - y * w)],
            [2.0 * (x * y - z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + x * w)],
            [2.0 * (x * z + y * w), 2.0 * (y * z - x * w), 1.0 - 2.0 * (x * x + y * y)],
        ];
        let [tx, ty, tz] = self.translation;
        [
            [r[0][0] * sx, r[0][1] * sx, r[0][2] * sx, 0.0],
            [r[1][0] * sy, r[1][1] * sy, r[1][2] * sy, 0.0],
            [r[2][0] * sz, r[2][1] * sz, r[2][2] * sz, 0.0],
            [tx, ty, tz, 1.0],
        ]
    }

    /// Whether every value is finite.
    pub fn is_finite(&self) -> bool {
        self.translation.iter().chain(&self.rotation).chain(&self.scale).all(|v| v.is_finite())
    }
}

/// One node of the input's scene graph.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Node {
    /// The node's name in the file (may be empty).
    pub name: String,
    /// The name of the mesh the node holds (may be empty).
    pub mesh_name: String,
    /// The parent node: always earlier in [`crate::Mesh::nodes`], so one pass in order sees
    /// every parent before its children.
    pub parent: Option<u32>,
    /// Transform relative to the parent.
    pub transform: Trs,
}

impl Node {
    /// The name to write: the node's own, else its mesh's, else one made from its index.
    pub fn display_name(&self, index: usize) -> String {
        [&self.name, &self.mesh_name].into_iter().find(|n| !n.is_empty()).cloned().unwrap_or_else(|| format!("node{index}"))
    }
}

/// Each node's transform to the scene's frame (`world[i] = world[parent] · local[i]`).
pub fn world_matrices(nodes: &[Node]) -> Vec<Mat4> {
    let mut world: Vec<Mat4> = Vec::with_capacity(nodes.len());
    for node in nodes {
        let local = node.transform.matrix();
        let w = match node.parent.and_then(|p| world.get(p as usize)) {
            Some(parent) => mul(parent, &local),
            None => local,
        };
        world.push(w);
    }
    world
}

/// Checks the node list's invariants: parents earlier than children, finite transforms.
pub(crate) fn check_nodes(nodes: &[Node]) -> std::result::Result<(), String> {
    for (i, node) in nodes.iter().enumerate() {
        if let Some(p) = node.parent
            && p as usize >= i
        {
            return Err(format!("node {i} has parent {p}, which does not come before it"));
        }
        if !node.transform.is_finite() {
            return Err(format!("node {i} ({:?}) has a non-finite transform", node.name));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f32; 3], b: [f32; 3]) -> bool {
        a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-5)
    }

    #[test]
    fn trs_matrix_scales_then_rotates_then_translates() {
        // 90° about +Z: x → y. Scale 2 along x first, then move by (1, 0, 0).
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let trs = Trs { translation: [1.0, 0.0, 0.0], rotation: [0.0, 0.0, h, h], scale: [2.0, 1.0, 1.0] };
        let m = trs.matrix();
        assert!(close(transform_point(&m, [1.0, 0.0, 0.0]), [1.0, 2.0, 0.0]));
        assert!(close(transform_point(&m, [0.0, 1.0, 0.0]), [0.0, 0.0, 0.0]));
        assert!(close(transform_point(&m, [0.0, 0.0, 3.0]), [1.0, 0.0, 3.0]));
    }

    #[test]
    fn inverse_affine_undoes_a_sheared_mirrored_matrix() {
        let h = 0.5f32;
        let a = Trs { translation: [3.0, -1.0, 2.0], rotation: [h, h, h, h], scale: [2.0, -0.5, 4.0] }.matrix();
        let b = Trs { translation: [0.0, 5.0, 0.0], rotation: [0.0, 0.6, 0.0, 0.8], scale: [1.0, 3.0, 1.0] }.matrix();
        // Non-uniform scale under a rotation: a shear no TRS holds.
        let m = mul(&a, &b);
        let inv = inverse_affine(&m).expect("invertible");
        for p in [[0.3, -2.0, 7.0], [1.0, 1.0, 1.0], [-4.0, 0.0, 0.5]] {
            let back = transform_point(&inv, transform_point(&m, p));
            assert!(back.iter().zip(&p).all(|(x, y)| (x - y).abs() < 1e-4), "{back:?} vs {p:?}");
        }
        assert!(det3(&m) < 0.0);
        let singular = Trs { scale: [1.0, 0.0, 1.0], ..Trs::IDENTITY }.matrix();
        assert!(inverse_affine(&singular).is_none());
    }

    #[test]
    fn world_matrices_compose_parent_before_child() {
        let nodes = vec![
            Node { name: "root".into(), transform: Trs { translation: [0.0, 1.0, 0.0], scale: [2.0; 3], ..Trs::IDENTITY }, ..Node::default() },
            Node { name: "child".into(), parent: Some(0), transform: Trs { translation: [1.0, 0.0, 0.0], ..Trs::IDENTITY }, ..Node::default() },
        ];
        let w = world_matrices(&nodes);
        // The child's origin: scaled by the root, then lifted.
        assert!(close(transform_point(&w[1], [0.0; 3]), [2.0, 1.0, 0.0]));
        assert!(check_nodes(&nodes).is_ok());
        let bad = vec![Node { parent: Some(0), ..Node::default() }];
        assert!(check_nodes(&bad).is_err());
    }
}
