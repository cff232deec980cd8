//! Where the texels of one of the mesh's *own* textures lie on the surface: the texture's UV
//! set rasterized at a chosen resolution over the triangles whose material uses it. Unlike
//! [`crate::UvAtlas`] (UV0, one unique atlas), this follows whatever layout the artist made:
//! any UV set, tiling UVs (each triangle is moved by whole tiles into [0, 1]², as repeat
//! wrapping samples it), several materials sharing one image.

use rayon::prelude::*;

use matany_mesh::Mesh;
use matany_mesh::uv::raster::{EMPTY, rasterize};
use matany_render::math::{Vec3, bary3, cross, normalize_or, sub};

/// One texel's surface point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    /// Triangle of the mesh.
    pub triangle: u32,
    /// Barycentrics of the texel centre in it.
    pub bary: [f32; 3],
    /// Object-space position.
    pub position: Vec3,
    /// Unit interpolated vertex normal.
    pub normal: Vec3,
    /// Unit geometric normal of the triangle.
    pub face_normal: Vec3,
}

/// A texture's texels on the surface, row-major, `None` where no triangle maps.
#[derive(Clone, Debug)]
pub struct TexelMap {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// Per texel.
    pub points: Vec<Option<SurfacePoint>>,
}

impl TexelMap {
    /// Rasterizes the triangles for which `uses(triangle)` gives the UV set they sample the
    /// texture with (None: not this texture) at `width × height`.
    pub fn new(mesh: &Mesh, width: u32, height: u32, uses: &dyn Fn(usize) -> Option<usize>) -> TexelMap {
        let n = width as usize * height as usize;
        // A triangle soup with each triangle's corners moved by whole tiles so that its
        // centroid lies in [0, 1)²: repeat wrapping samples it at the same texels.
        let mut soup_uv: Vec<[f32; 2]> = Vec::new();
        let mut soup_tri: Vec<[u32; 3]> = Vec::new();
        let mut source: Vec<u32> = Vec::new();
        for t in 0..mesh.triangles.len() {
            let Some(set) = uses(t) else { continue };
            let Some(uv) = mesh.uv_sets.get(set) else { continue };
            let c = mesh.triangles[t].map(|v| uv.get(v as usize).copied().unwrap_or([0.0; 2]));
            let shift = [0, 1].map(|k| ((c[0][k] + c[1][k] + c[2][k]) / 3.0).floor());
            if !shift.iter().all(|s| s.is_finite()) {
                continue;
            }
            let base = soup_uv.len() as u32;
            soup_uv.extend(c.iter().map(|p| [p[0] - shift[0], p[1] - shift[1]]));
            soup_tri.push([base, base + 1, base + 2]);
            source.push(t as u32);
        }
        if soup_tri.is_empty() {
            return TexelMap { width, height, points: vec![None; n] };
        }
        let r = rasterize(&soup_uv, &soup_tri, None, width, height);
        let has_normals = mesh.normals.len() == mesh.positions.len();
        let points = (0..n)
            .into_par_iter()
            .map(|i| {
                let s = r.triangle[i];
                if s == EMPTY {
                    return None;
                }
                let t = source[s as usize];
                let tri = mesh.triangles[t as usize];
                let c = tri.map(|v| mesh.positions[v as usize]);
                let bary = r.bary[i];
                let smooth = has_normals.then(|| normalize_or(bary3(tri.map(|v| mesh.normals[v as usize]), bary), [0.0; 3]));
                // A triangle without area (a UV sphere's pole) has no face normal of its own:
                // it borrows the interpolated one.
                let face_normal = normalize_or(cross(sub(c[1], c[0]), sub(c[2], c[0])), smooth.unwrap_or([0.0, 0.0, 1.0]));
                let normal = match smooth {
                    Some(n) if n != [0.0; 3] => n,
                    _ => face_normal,
                };
                Some(SurfacePoint { triangle: t, bary, position: bary3(c, bary), normal, face_normal })
            })
            .collect();
        TexelMap { width, height, points }
    }

    /// The texels of texture `texture` as the base colour of the materials that use it.
    pub fn base_color(mesh: &Mesh, texture: usize, width: u32, height: u32) -> TexelMap {
        TexelMap::new(mesh, width, height, &|t| {
            let m = mesh.materials.get(*mesh.material_ids.get(t)? as usize)?;
            m.base_color_texture.filter(|r| r.texture == texture).map(|r| r.tex_coord as usize)
        })
    }

    /// Number of texels.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the map has no texels.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One quad split in two, with UVs shifted by `tile`.
    fn quad(tile: [f32; 2]) -> Mesh {
        Mesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
            normals: vec![[0.0, 0.0, 1.0]; 4],
            uv_sets: vec![[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]].into_iter().map(|p: [f32; 2]| [p[0] + tile[0], p[1] + tile[1]]).collect()],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            material_ids: vec![0, 0],
            materials: vec![matany_mesh::Material::default()],
            ..Mesh::default()
        }
    }

    #[test]
    fn texels_land_where_the_uvs_put_them_and_whole_tiles_wrap() {
        for tile in [[0.0, 0.0], [1.0, 0.0], [-2.0, 3.0]] {
            let mesh = quad(tile);
            let map = TexelMap::new(&mesh, 8, 8, &|_| Some(0));
            assert!(map.points.iter().all(Option::is_some), "tile {tile:?}: every texel is on the quad");
            // UV (u, v) of this quad is position (u, v): texel (x, y) sits at ((x+½)/8, (y+½)/8).
            for y in 0..8 {
                for x in 0..8 {
                    let p = map.points[y * 8 + x].as_ref().map(|p| p.position).unwrap_or([9.0; 3]);
                    assert!(
                        (p[0] - (x as f32 + 0.5) / 8.0).abs() < 1e-4 && (p[1] - (y as f32 + 0.5) / 8.0).abs() < 1e-4,
                        "tile {tile:?} texel ({x}, {y}) at {p:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn only_the_triangles_that_use_the_texture_are_rasterized() {
        let mesh = quad([0.0, 0.0]);
        let map = TexelMap::new(&mesh, 8, 8, &|t| (t == 0).then_some(0));
        let covered = map.points.iter().filter(|p| p.is_some()).count();
        // Triangle 0 covers the half below the diagonal u = v (inclusive of the texels on it by
        // the fill rule: 28 strictly below, some of the 8 on it).
        assert!((28..=36).contains(&covered), "{covered}");
        assert!(map.points.iter().flatten().all(|p| p.triangle == 0));
    }
}
