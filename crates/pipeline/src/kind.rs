//! The four kinds of input the paper handles, and telling them apart from the textures.
//!
//! Texture-less and textured meshes differ by what the materials hold. Among textured ones, an
//! albedo texture and a texture with lighting baked in differ by whether brightness follows the
//! surface orientation: baked light makes surfaces facing the light brighter, so luminance is
//! well explained by a linear function of the normal. Albedo varies with the material, not the
//! orientation. We fit luminance ≈ a + b·n over the surface and call the texture lit when that
//! fit explains a large share of the variance (R²). Generated (inconsistent) lighting cannot be
//! told from real lighting by this test; the user says so with `--input-kind generated`.

use matany_mesh::Mesh;
use matany_mesh::uv::raster::EMPTY;
use matany_render::Materials;

/// What the input mesh carries, which decides the confidence masks (paper §3.2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputKind {
    /// No appearance at all: materials come from the prompt (confidence 0).
    TextureLess,
    /// An albedo texture without lighting (confidence 0: nothing to un-light).
    Albedo,
    /// A texture with real, consistent baked lighting (confidence 1).
    Scanned,
    /// A texture with generated, partly inconsistent lighting (confidence 1 where materials
    /// are already known from earlier views, 0 where new).
    Generated,
}

impl InputKind {
    /// The name used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            InputKind::TextureLess => "textureless",
            InputKind::Albedo => "albedo",
            InputKind::Scanned => "scanned",
            InputKind::Generated => "generated",
        }
    }
}

/// The detected kind and why.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Detection {
    /// The kind.
    pub kind: InputKind,
    /// One sentence for the user.
    pub reason: String,
    /// R² of luminance against the normal (None when there was no texture to test).
    pub lighting_r2: Option<f32>,
}

/// R² above which a base-colour texture is taken to carry baked lighting.
pub const LIT_R2: f32 = 0.25;

/// Detects the kind of `mesh` (normalized, with UV0 when textured).
pub fn detect(mesh: &Mesh) -> Detection {
    let has_base_texture = mesh.materials.iter().any(|m| m.base_color_texture.is_some());
    if !has_base_texture && mesh.colors.is_empty() {
        return Detection {
            kind: InputKind::TextureLess,
            reason: "no base-colour texture or vertex colours (flat material factors are not an appearance to keep)".into(),
            lighting_r2: None,
        };
    }
    let pbr_maps = mesh.materials.iter().any(|m| m.metallic_roughness_texture.is_some() || m.normal_texture.is_some());
    let r2 = lighting_r2(mesh);
    if pbr_maps {
        return Detection {
            kind: InputKind::Albedo,
            reason: format!("has metallic-roughness or normal maps, so its base colour is an albedo (lighting fit R² = {r2:.2})"),
            lighting_r2: Some(r2),
        };
    }
    if r2 >= LIT_R2 {
        Detection {
            kind: InputKind::Scanned,
            reason: format!("brightness follows surface orientation (R² = {r2:.2} ≥ {LIT_R2}): lighting is baked in; pass --input-kind generated if it came from a generator"),
            lighting_r2: Some(r2),
        }
    } else {
        Detection { kind: InputKind::Albedo, reason: format!("brightness does not follow surface orientation (R² = {r2:.2} < {LIT_R2}): an albedo texture"), lighting_r2: Some(r2) }
    }
}

/// R² of the least-squares fit luminance ≈ a + b·n over the surface, sampled on a UV grid
/// (one sample per covered texel of a 128² atlas, so area in UV weighs the fit).
pub fn lighting_r2(mesh: &Mesh) -> f32 {
    let Some(uv) = mesh.uv0() else { return 0.0 };
    let r = matany_mesh::uv::raster::rasterize(uv, &mesh.triangles, None, 128, 128);
    let materials = Materials::new(mesh);
    let mut rows: Vec<([f64; 4], f64)> = Vec::new();
    for i in 0..r.triangle.len() {
        let t = r.triangle[i];
        if t == EMPTY {
            continue;
        }
        let tri = mesh.triangles[t as usize];
        let b = r.bary[i];
        let n = std::array::from_fn::<f32, 3, _>(|k| tri.iter().zip(b).map(|(&v, w)| mesh.normals.get(v as usize).map_or(0.0, |nv| nv[k]) * w).sum());
        let s = materials.surface(t, b, n);
        let y = 0.2126 * s.base_color[0] + 0.7152 * s.base_color[1] + 0.0722 * s.base_color[2];
        rows.push(([1.0, n[0] as f64, n[1] as f64, n[2] as f64], y as f64));
    }
    r_squared(&rows)
}

/// R² of an ordinary least-squares fit of y on x (normal equations, 4×4).
fn r_squared(rows: &[([f64; 4], f64)]) -> f32 {
    if rows.len() < 8 {
        return 0.0;
    }
    let mut ata = [[0.0f64; 4]; 4];
    let mut aty = [0.0f64; 4];
    for (x, y) in rows {
        for i in 0..4 {
            aty[i] += x[i] * y;
            for j in 0..4 {
                ata[i][j] += x[i] * x[j];
            }
        }
    }
    for i in 0..4 {
        // A whisker of ridge keeps flat meshes (one normal everywhere) solvable.
        ata[i][i] += 1e-9 * rows.len() as f64;
    }
    let Some(beta) = solve4(ata, aty) else { return 0.0 };
    let mean = rows.iter().map(|r| r.1).sum::<f64>() / rows.len() as f64;
    let (mut ss_res, mut ss_tot) = (0.0, 0.0);
    for (x, y) in rows {
        let p: f64 = (0..4).map(|i| beta[i] * x[i]).sum();
        ss_res += (y - p) * (y - p);
        ss_tot += (y - mean) * (y - mean);
    }
    if ss_tot <= 1e-12 { 0.0 } else { (1.0 - ss_res / ss_tot).clamp(0.0, 1.0) as f32 }
}

/// Gaussian elimination with partial pivoting.
fn solve4(mut a: [[f64; 4]; 4], mut b: [f64; 4]) -> Option<[f64; 4]> {
    for c in 0..4 {
        let p = (c..4).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
        if a[p][c].abs() < 1e-14 {
            return None;
        }
        a.swap(c, p);
        b.swap(c, p);
        for r in c + 1..4 {
            let f = a[r][c] / a[c][c];
            for k in c..4 {
                a[r][k] -= f * a[c][k];
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = [0.0; 4];
    for r in (0..4).rev() {
        x[r] = (b[r] - (r + 1..4).map(|k| a[r][k] * x[k]).sum::<f64>()) / a[r][r];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn r_squared_is_one_for_an_exact_linear_law_and_small_for_noise() {
        let mut state = 1u64;
        let mut rnd = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 33) as f64 / (1u64 << 31) as f64 - 0.5
        };
        let exact: Vec<([f64; 4], f64)> = (0..500)
            .map(|_| {
                let n = [rnd(), rnd(), rnd()];
                ([1.0, n[0], n[1], n[2]], 0.3 + 0.5 * n[1] - 0.2 * n[0])
            })
            .collect();
        assert!((r_squared(&exact) - 1.0).abs() < 1e-6);
        let noise: Vec<([f64; 4], f64)> = (0..500).map(|_| ([1.0, rnd(), rnd(), rnd()], rnd())).collect();
        assert!(r_squared(&noise) < 0.05, "{}", r_squared(&noise));
    }
}
