//! Small vector helpers on `[f32; 3]`, the representation `Mesh` uses, so geometry flows
//! between crates without conversion (the renderer re-exports them as `matany_render::math`).

/// A 3-vector.
pub type Vec3 = [f32; 3];

/// `a + b`.
#[inline]
pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a − b`.
#[inline]
pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `s · a`.
#[inline]
pub fn scale(a: Vec3, s: f32) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// `a · b`.
#[inline]
pub fn dot(a: Vec3, b: Vec3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `a × b`.
#[inline]
pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// `|a|`.
#[inline]
pub fn length(a: Vec3) -> f32 {
    dot(a, a).sqrt()
}

/// `a / |a|`, or `fallback` for a zero or non-finite vector.
#[inline]
pub fn normalize_or(a: Vec3, fallback: Vec3) -> Vec3 {
    let l = length(a);
    if l > 1e-20 && l.is_finite() { scale(a, 1.0 / l) } else { fallback }
}

/// `a / |a|` (zero stays zero).
#[inline]
pub fn normalize(a: Vec3) -> Vec3 {
    normalize_or(a, [0.0; 3])
}

/// Component-wise product.
#[inline]
pub fn mul(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] * b[0], a[1] * b[1], a[2] * b[2]]
}

/// `a + t (b − a)`.
#[inline]
pub fn lerp(a: Vec3, b: Vec3, t: f32) -> Vec3 {
    [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2])]
}

/// Weighted sum of three vectors (barycentric interpolation).
#[inline]
pub fn bary3(v: [Vec3; 3], w: [f32; 3]) -> Vec3 {
    std::array::from_fn(|k| v[0][k] * w[0] + v[1][k] * w[1] + v[2][k] * w[2])
}

/// An orthonormal basis (t, b) completing the unit vector `n` (Duff et al. 2017, "Building
/// an Orthonormal Basis, Revisited").
pub fn basis(n: Vec3) -> (Vec3, Vec3) {
    let sign = 1.0f32.copysign(n[2]);
    let a = -1.0 / (sign + n[2]);
    let b = n[0] * n[1] * a;
    ([1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0]], [b, sign + n[1] * n[1] * a, -n[1]])
}

/// `a / |a|` component by component (a division, not a multiplication by 1/|a|: the
/// loaders' and exporters' normals keep their bits), or None for a (near) zero vector.
#[inline]
pub fn normalized(a: Vec3) -> Option<Vec3> {
    let l = length(a);
    (l > 1e-20 && l.is_finite()).then(|| a.map(|c| c / l))
}
/// The root of `x` in a union-find forest held as parent links, halving the path on the way.
pub(crate) fn union_root(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        parent[x as usize] = parent[parent[x as usize] as usize];
        x = parent[x as usize];
    }
    x
}

/// `n` directions spread evenly over the unit sphere (a Fibonacci lattice), deterministic:
/// for searching and sampling over all orientations.
pub fn fibonacci_sphere(n: usize) -> impl Iterator<Item = Vec3> {
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    (0..n).map(move |i| {
        let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
        let r = (1.0 - y * y).max(0.0).sqrt();
        let phi = golden * i as f32;
        [r * phi.cos(), y, r * phi.sin()]
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn basis_is_orthonormal() {
        for n in [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], normalize([1.0, 2.0, 3.0]), normalize([-0.3, 0.1, -0.9])] {
            let (t, b) = basis(n);
            assert!((length(t) - 1.0).abs() < 1e-5 && (length(b) - 1.0).abs() < 1e-5);
            assert!(dot(t, n).abs() < 1e-5 && dot(b, n).abs() < 1e-5 && dot(t, b).abs() < 1e-5);
            // Right-handed: t × b = n.
            let c = cross(t, b);
            assert!((0..3).all(|k| (c[k] - n[k]).abs() < 1e-5));
        }
    }
}
