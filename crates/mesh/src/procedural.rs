//! Meshes matany generates itself, so that examples and tests run on a fresh clone with no
//! downloads.

use crate::math::normalized;
use crate::mesh::{Material, Mesh};

/// A wooden barrel: 16 bulging staves (each its own flat-shaded strip, so planks show), two
/// lids, and three iron hoops. Two materials, "wood" and "iron"; no UVs and no textures (the
/// texture-less input the pipeline paints). About 1 unit tall, Y up, standing on y = 0.
pub fn barrel() -> Mesh {
    const STAVES: u32 = 16;
    const ROWS: u32 = 16;
    let (height, r_end, r_mid) = (1.0f32, 0.34f32, 0.40f32);
    // The profile bulges like a real barrel: a parabola from the ends to the middle.
    let radius = |y: f32| {
        let t = 2.0 * y / height - 1.0;
        r_end + (r_mid - r_end) * (1.0 - t * t)
    };
    let slope = |y: f32| {
        let t = 2.0 * y / height - 1.0;
        -(r_mid - r_end) * 2.0 * t * 2.0 / height
    };
    let mut m = Mesh {
        materials: vec![
            Material { name: "wood".into(), base_color_factor: [0.42, 0.26, 0.13, 1.0], metallic_factor: 0.0, roughness_factor: 0.75, ..Material::default() },
            Material { name: "iron".into(), base_color_factor: [0.32, 0.32, 0.34, 1.0], metallic_factor: 1.0, roughness_factor: 0.45, ..Material::default() },
        ],
        ..Mesh::default()
    };
    let tau = std::f32::consts::TAU;
    // Staves.
    for s in 0..STAVES {
        let (a0, a1) = (tau * s as f32 / STAVES as f32, tau * (s + 1) as f32 / STAVES as f32);
        let mid = 0.5 * (a0 + a1);
        let base = m.positions.len() as u32;
        for r in 0..=ROWS {
            let y = height * r as f32 / ROWS as f32;
            let rad = radius(y);
            // Flat across the stave, following the bulge along it.
            let n = normalized([mid.cos(), -slope(y), mid.sin()]).unwrap_or([mid.cos(), 0.0, mid.sin()]);
            for a in [a0, a1] {
                m.positions.push([rad * a.cos(), y, rad * a.sin()]);
                m.normals.push(n);
            }
        }
        for r in 0..ROWS {
            let (i0, i1, i2, i3) = (base + 2 * r, base + 2 * r + 1, base + 2 * r + 2, base + 2 * r + 3);
            m.triangles.push([i0, i2, i1]);
            m.triangles.push([i1, i2, i3]);
            m.material_ids.extend([0, 0]);
        }
    }
    // Lids, set slightly into the ends as real barrels have them.
    for (y, up) in [(0.03f32, -1.0f32), (height - 0.03, 1.0)] {
        let centre = m.positions.len() as u32;
        m.positions.push([0.0, y, 0.0]);
        m.normals.push([0.0, up, 0.0]);
        let rad = radius(y) * 0.985;
        for k in 0..32 {
            let a = tau * k as f32 / 32.0;
            m.positions.push([rad * a.cos(), y, rad * a.sin()]);
            m.normals.push([0.0, up, 0.0]);
        }
        for k in 0..32 {
            let (p, q) = (centre + 1 + k, centre + 1 + (k + 1) % 32);
            m.triangles.push(if up > 0.0 { [centre, q, p] } else { [centre, p, q] });
            m.material_ids.push(0);
        }
    }
    // Iron hoops: short bands just outside the staves.
    for yc in [0.12f32, 0.36, 0.64, 0.88] {
        let base = m.positions.len() as u32;
        let (y0, y1) = (yc - 0.03, yc + 0.03);
        for k in 0..48 {
            let a = tau * k as f32 / 48.0;
            for y in [y0, y1] {
                let rad = radius(y) + 0.008;
                m.positions.push([rad * a.cos(), y, rad * a.sin()]);
                m.normals.push(normalized([a.cos(), -slope(y), a.sin()]).unwrap_or([a.cos(), 0.0, a.sin()]));
            }
        }
        for k in 0..48 {
            let (i0, i1) = (base + 2 * k, base + 2 * k + 1);
            let (j0, j1) = (base + 2 * ((k + 1) % 48), base + 2 * ((k + 1) % 48) + 1);
            m.triangles.push([i0, i1, j0]);
            m.triangles.push([j0, i1, j1]);
            m.material_ids.extend([1, 1]);
        }
    }
    m
}

/// A UV sphere of `radius` around the origin with `rings` × `segments` quads, unit normals and
/// equirectangular UVs (u = azimuth / 2π from +X toward +Z, v = polar angle / π from +Y, so
/// row 0 of a texture sits at the top pole); one default material. For tests that need a
/// surface whose every texel's normal is known in closed form.
pub fn uv_sphere(rings: u32, segments: u32, radius: f32) -> Mesh {
    let mut m = Mesh::default();
    let mut uv = Vec::new();
    for r in 0..=rings {
        let v = r as f32 / rings as f32;
        let theta = v * std::f32::consts::PI;
        for s in 0..=segments {
            let u = s as f32 / segments as f32;
            let phi = u * std::f32::consts::TAU;
            let n = [theta.sin() * phi.cos(), theta.cos(), theta.sin() * phi.sin()];
            m.positions.push(n.map(|c| radius * c));
            m.normals.push(n);
            uv.push([u, v]);
        }
    }
    m.uv_sets = vec![uv];
    let row = segments + 1;
    for r in 0..rings {
        for s in 0..segments {
            let (a, b, c, d) = (r * row + s, r * row + s + 1, (r + 1) * row + s, (r + 1) * row + s + 1);
            m.triangles.push([a, b, d]);
            m.triangles.push([a, d, c]);
        }
    }
    m.material_ids = vec![0; m.triangles.len()];
    m.materials = vec![Material::default()];
    m
}

/// A UV sphere of radius `r` with a seam (duplicated vertices), UVs in [0, 1] and no
/// degenerate triangles at the poles (the pole vertices no triangle uses are dropped, as
/// exporters drop them): what a modelling tool exports, for tests of unwrapping and export.
pub fn seamed_sphere(r: f32, rings: u32, segments: u32) -> Mesh {
    let mut m = Mesh::default();
    let mut uv = Vec::new();
    for i in 0..=rings {
        let theta = std::f32::consts::PI * i as f32 / rings as f32;
        for j in 0..=segments {
            let phi = 2.0 * std::f32::consts::PI * j as f32 / segments as f32;
            let n = [theta.sin() * phi.cos(), theta.cos(), -theta.sin() * phi.sin()];
            m.positions.push(n.map(|c| c * r));
            m.normals.push(n);
            uv.push([j as f32 / segments as f32, i as f32 / rings as f32]);
        }
    }
    let row = segments + 1;
    for i in 0..rings {
        for j in 0..segments {
            let (a, b, c, d) = (i * row + j, i * row + j + 1, (i + 1) * row + j, (i + 1) * row + j + 1);
            if i != 0 {
                m.triangles.push([a, c, b]);
            }
            if i != rings - 1 {
                m.triangles.push([b, c, d]);
            }
        }
    }
    m.uv_sets.push(uv);
    // Drop the pole vertices no triangle uses (exporters drop them too).
    let mut used = vec![false; m.positions.len()];
    m.triangles.iter().flatten().for_each(|&v| used[v as usize] = true);
    let remap: Vec<u32> = used
        .iter()
        .scan(0u32, |n, &u| {
            let i = *n;
            if u {
                *n += 1;
            }
            Some(i)
        })
        .collect();
    let keep = |v: &mut Vec<[f32; 3]>| *v = v.iter().zip(&used).filter(|(_, u)| **u).map(|(p, _)| *p).collect();
    keep(&mut m.positions);
    keep(&mut m.normals);
    m.uv_sets[0] = m.uv_sets[0].iter().zip(&used).filter(|(_, u)| **u).map(|(p, _)| *p).collect();
    m.triangles.iter_mut().for_each(|t| *t = t.map(|v| remap[v as usize]));
    m.material_ids = vec![0; m.triangles.len()];
    m.materials.push(Material { name: "sphere".into(), ..Material::default() });
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn barrel_is_consistent_and_outward_facing() {
        let m = barrel();
        assert!(m.check().is_ok());
        let b = m.bounds().unwrap_or_else(|| panic!("empty"));
        assert!((b.max[1] - 1.0).abs() < 1e-6 && b.min[1].abs() < 1e-6);
        // Every face normal agrees with its vertex normals (outward, as rendered).
        for t in 0..m.triangle_count() {
            let [a, b, c] = m.corners(t);
            let n = crate::normals::area_weighted_face_normal(a, b, c);
            let vn = m.normals[m.triangles[t][0] as usize];
            assert!(n[0] * vn[0] + n[1] * vn[1] + n[2] * vn[2] > 0.0, "triangle {t} faces inward");
        }
        assert_eq!(m.material_ids.iter().filter(|&&id| id == 1).count(), 4 * 96);
    }
}
