//! FBX node transforms and the file's axis system and unit, in f64.
//!
//! Written by hand: fbxcel-dom exposes the properties but computes no transforms. The node
//! formula is the FBX SDK's (and Maya's), which Blender's importer and exporter follow too:
//!
//! ```text
//! world = parent · T · Roff · Rp · Rpre · R · Rpost⁻¹ · Rp⁻¹ · Soff · Sp · S · Sp⁻¹
//! ```
//!
//! with T = `Lcl Translation`, Roff = `RotationOffset`, Rp = `RotationPivot`, Rpre/Rpost =
//! `PreRotation`/`PostRotation` (XYZ Euler, degrees), R = `Lcl Rotation` in `RotationOrder`,
//! Soff = `ScalingOffset`, Sp = `ScalingPivot`, S = `Lcl Scaling`. As in ufbx (checked against
//! the FBX SDK) and three.js, `RotationActive` is not consulted, and the pre/post rotations are
//! always in XYZ order, the post-rotation inverted. (Blender 3.4's importer differs on exactly
//! these three points, for files Blender itself never writes: its exporter leaves pre/post
//! rotations at zero and always uses XYZ.) The geometry is then placed by the node's geometric
//! transform (`GeometricTranslation`, `GeometricRotation` in XYZ order, `GeometricScaling`),
//! which its children do not inherit.
//!
//! Matrices here are row-major, `m[row][column]`, acting on column vectors.

/// A row-major 4×4 matrix acting on column vectors.
pub(super) type Mat = [[f64; 4]; 4];

/// The identity.
pub(super) const IDENTITY: Mat = [[1., 0., 0., 0.], [0., 1., 0., 0.], [0., 0., 1., 0.], [0., 0., 0., 1.]];

/// `a · b`.
pub(super) fn mul(a: &Mat, b: &Mat) -> Mat {
    let mut out = [[0.0; 4]; 4];
    for r in 0..4 {
        for c in 0..4 {
            out[r][c] = (0..4).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    out
}

/// The product of `ms`, left to right.
fn chain(ms: &[Mat]) -> Mat {
    ms.iter().fold(IDENTITY, |acc, m| mul(&acc, m))
}

/// A translation.
pub(super) fn translation(t: [f64; 3]) -> Mat {
    let mut m = IDENTITY;
    for i in 0..3 {
        m[i][3] = t[i];
    }
    m
}

fn negated(t: [f64; 3]) -> [f64; 3] {
    t.map(|v| -v)
}

/// A scale along the axes.
pub(super) fn scaling(s: [f64; 3]) -> Mat {
    let mut m = IDENTITY;
    for i in 0..3 {
        m[i][i] = s[i];
    }
    m
}

/// The rotation by `degrees` about axis `axis` (0 = X, 1 = Y, 2 = Z), right-handed.
fn axis_rotation(axis: usize, degrees: f64) -> Mat {
    let (s, c) = degrees.to_radians().sin_cos();
    let (i, j) = ((axis + 1) % 3, (axis + 2) % 3);
    let mut m = IDENTITY;
    m[i][i] = c;
    m[i][j] = -s;
    m[j][i] = s;
    m[j][j] = c;
    m
}

/// The Euler rotation of `degrees` (about X, Y, Z) applied in `order`, FBX's `RotationOrder`
/// enum: 0 XYZ, 1 XZY, 2 YZX, 3 YXZ, 4 ZXY, 5 ZYX, 6 spheric XYZ (taken as XYZ). "XYZ" turns
/// about X first, so its matrix is Rz · Ry · Rx.
pub(super) fn euler(degrees: [f64; 3], order: i64) -> Mat {
    let axes: [usize; 3] = match order {
        1 => [0, 2, 1],
        2 => [1, 2, 0],
        3 => [1, 0, 2],
        4 => [2, 0, 1],
        5 => [2, 1, 0],
        _ => [0, 1, 2],
    };
    let r = |k: usize| axis_rotation(axes[k], degrees[axes[k]]);
    chain(&[r(2), r(1), r(0)])
}

/// The inverse of a rotation (its transpose).
fn transposed3(m: &Mat) -> Mat {
    let mut out = IDENTITY;
    for r in 0..3 {
        for c in 0..3 {
            out[r][c] = m[c][r];
        }
    }
    out
}

/// A node's transform properties, as read (defaults: zero, scale one, XYZ).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct NodeTransform {
    pub translation: [f64; 3],
    pub rotation: [f64; 3],
    pub scaling: [f64; 3],
    pub rotation_order: i64,
    pub pre_rotation: [f64; 3],
    pub post_rotation: [f64; 3],
    pub rotation_offset: [f64; 3],
    pub rotation_pivot: [f64; 3],
    pub scaling_offset: [f64; 3],
    pub scaling_pivot: [f64; 3],
    pub geometric_translation: [f64; 3],
    pub geometric_rotation: [f64; 3],
    pub geometric_scaling: [f64; 3],
}

impl Default for NodeTransform {
    fn default() -> Self {
        NodeTransform {
            translation: [0.0; 3],
            rotation: [0.0; 3],
            scaling: [1.0; 3],
            rotation_order: 0,
            pre_rotation: [0.0; 3],
            post_rotation: [0.0; 3],
            rotation_offset: [0.0; 3],
            rotation_pivot: [0.0; 3],
            scaling_offset: [0.0; 3],
            scaling_pivot: [0.0; 3],
            geometric_translation: [0.0; 3],
            geometric_rotation: [0.0; 3],
            geometric_scaling: [1.0; 3],
        }
    }
}

impl NodeTransform {
    /// The node's local matrix (what its children inherit).
    pub(super) fn local(&self) -> Mat {
        chain(&[
            translation(self.translation),
            translation(self.rotation_offset),
            translation(self.rotation_pivot),
            euler(self.pre_rotation, 0),
            euler(self.rotation, self.rotation_order),
            transposed3(&euler(self.post_rotation, 0)),
            translation(negated(self.rotation_pivot)),
            translation(self.scaling_offset),
            translation(self.scaling_pivot),
            scaling(self.scaling),
            translation(negated(self.scaling_pivot)),
        ])
    }

    /// The geometric transform: places the node's geometry, not inherited by children.
    pub(super) fn geometric(&self) -> Mat {
        chain(&[translation(self.geometric_translation), euler(self.geometric_rotation, 0), scaling(self.geometric_scaling)])
    }
}

/// `m · (p, 1)`.
pub(super) fn transform_point(m: &Mat, p: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|r| m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2] + m[r][3])
}

/// The upper-left 3×3 block's determinant (negative: the transform mirrors).
pub(super) fn det3(m: &Mat) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0]) + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// The matrix that carries normals: the inverse transpose of the upper 3×3, up to a positive
/// factor (normals are renormalized): the cofactor matrix, which is det · inverse transpose,
/// with the determinant's sign taken out.
pub(super) fn normal_matrix(m: &Mat) -> [[f64; 3]; 3] {
    let sign = if det3(m) < 0.0 { -1.0 } else { 1.0 };
    let mut out = [[0.0; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            let (r1, r2) = ((r + 1) % 3, (r + 2) % 3);
            let (c1, c2) = ((c + 1) % 3, (c + 2) % 3);
            out[r][c] = sign * (m[r1][c1] * m[r2][c2] - m[r1][c2] * m[r2][c1]);
        }
    }
    out
}

/// `n · v`, normalized (zero when degenerate: [`crate::Mesh`]'s loaders repair those).
pub(super) fn transform_normal(n: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    let w: [f64; 3] = std::array::from_fn(|r| n[r][0] * v[0] + n[r][1] * v[1] + n[r][2] * v[2]);
    let len = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    if len > 0.0 && len.is_finite() { w.map(|c| c / len) } else { [0.0; 3] }
}

/// One axis of the file's frame: which coordinate (0 X, 1 Y, 2 Z) and its sign.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Axis {
    pub index: usize,
    pub sign: f64,
}

/// `GlobalSettings`: how the file's axes lie and how long its unit is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct AxisSystem {
    /// The file's up direction (`UpAxis`, `UpAxisSign`).
    pub up: Axis,
    /// The file's front direction, toward a viewer looking at the model's front
    /// (`FrontAxis`, `FrontAxisSign`): +Z in a Y-up right-handed file, −Y in a Z-up one.
    pub front: Axis,
    /// The file's right direction (`CoordAxis`, `CoordAxisSign`).
    pub right: Axis,
    /// Centimetres per file unit (`UnitScaleFactor`; FBX's base unit is the centimetre).
    pub unit_cm: f64,
}

impl Default for AxisSystem {
    /// What the FBX SDK assumes without `GlobalSettings`: Y up, +Z front, +X right, centimetres.
    fn default() -> Self {
        AxisSystem { up: Axis { index: 1, sign: 1.0 }, front: Axis { index: 2, sign: 1.0 }, right: Axis { index: 0, sign: 1.0 }, unit_cm: 1.0 }
    }
}

impl AxisSystem {
    /// Whether the three axes are distinct coordinates with signs ±1 and the unit is usable.
    pub(super) fn is_valid(&self) -> bool {
        let mut seen = [false; 3];
        for a in [self.up, self.front, self.right] {
            if a.index > 2 || seen[a.index] || a.sign.abs() != 1.0 {
                return false;
            }
            seen[a.index] = true;
        }
        self.unit_cm.is_finite() && self.unit_cm > 0.0
    }

    /// The matrix from file coordinates to matany's: right-handed, +X right, +Y up, +Z front
    /// (glTF's frame), in metres. A left-handed file maps with a mirror (negative
    /// determinant), which the caller answers by flipping the winding.
    pub(super) fn to_matany(self) -> Mat {
        let metres = self.unit_cm / 100.0;
        let mut m = [[0.0; 4]; 4];
        m[3][3] = 1.0;
        for (row, axis) in [self.right, self.up, self.front].into_iter().enumerate() {
            m[row][axis.index] = axis.sign * metres;
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() < 1e-12)
    }

    #[test]
    fn euler_orders_turn_about_the_first_axis_first() {
        // XYZ: 90° about X takes +Y to +Z, then 90° about Z takes +Z to +Z (unchanged).
        let m = euler([90.0, 0.0, 90.0], 0);
        assert!(close(transform_point(&m, [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]));
        // ZYX: about Z first takes +Y to −X, then about X leaves −X.
        let m = euler([90.0, 0.0, 90.0], 5);
        assert!(close(transform_point(&m, [0.0, 1.0, 0.0]), [-1.0, 0.0, 0.0]));
    }

    #[test]
    fn pivots_and_pre_rotation_follow_the_sdk_formula() {
        // A 90° turn about Z around the pivot (1, 0, 0) keeps the pivot fixed.
        let t = NodeTransform { rotation: [0.0, 0.0, 90.0], rotation_pivot: [1.0, 0.0, 0.0], ..NodeTransform::default() };
        assert!(close(transform_point(&t.local(), [1.0, 0.0, 0.0]), [1.0, 0.0, 0.0]));
        assert!(close(transform_point(&t.local(), [2.0, 0.0, 0.0]), [1.0, 1.0, 0.0]));
        // Pre-rotation applies before the rotation, in XYZ order whatever the node's order:
        // 90° about X then 90° about Z (pre) before the node's own 90° about Y (order ZYX).
        let t = NodeTransform { pre_rotation: [90.0, 0.0, 90.0], rotation: [0.0, 90.0, 0.0], rotation_order: 5, ..NodeTransform::default() };
        let expected = transform_point(&euler([90.0, 0.0, 90.0], 0), transform_point(&euler([0.0, 90.0, 0.0], 0), [1.0, 0.0, 0.0]));
        assert!(close(transform_point(&t.local(), [1.0, 0.0, 0.0]), expected));
        // Post-rotation is inverted.
        let t = NodeTransform { post_rotation: [0.0, 0.0, 90.0], ..NodeTransform::default() };
        assert!(close(transform_point(&t.local(), [1.0, 0.0, 0.0]), [0.0, -1.0, 0.0]));
        // Scaling about its pivot.
        let t = NodeTransform { scaling: [2.0; 3], scaling_pivot: [1.0, 1.0, 1.0], ..NodeTransform::default() };
        assert!(close(transform_point(&t.local(), [1.0, 1.0, 1.0]), [1.0, 1.0, 1.0]));
    }

    #[test]
    fn z_up_centimetres_become_y_up_metres() {
        // Blender's native frame as its exporter writes it: up +Z, front −Y, right +X.
        let z_up = AxisSystem { up: Axis { index: 2, sign: 1.0 }, front: Axis { index: 1, sign: -1.0 }, right: Axis { index: 0, sign: 1.0 }, unit_cm: 100.0 };
        assert!(z_up.is_valid());
        let m = z_up.to_matany();
        assert!(close(transform_point(&m, [0.0, 0.0, 1.0]), [0.0, 1.0, 0.0]), "up");
        assert!(close(transform_point(&m, [0.0, -1.0, 0.0]), [0.0, 0.0, 1.0]), "front");
        assert!(det3(&m) > 0.0, "right-handed stays right-handed");
        let m = AxisSystem::default().to_matany();
        assert!(close(transform_point(&m, [100.0, 0.0, 0.0]), [1.0, 0.0, 0.0]), "centimetres");
    }
}
