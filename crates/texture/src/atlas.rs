//! The UV atlas rasterized once: per texel the triangle, barycentrics, object position and
//! normal, and the chart mask; and the canonical coordinate map (CCM) built from it
//! (official-pipeline.md §4: position + 0.5, white outside charts, dilated 3×3 five times).

use rayon::prelude::*;

use matany_mesh::Mesh;
use matany_mesh::uv::raster::{EMPTY, rasterize};
use matany_render::Image;
use matany_render::math::{Vec3, bary3, cross, normalize, normalize_or, sub};

/// A mesh's UV0 atlas at a fixed resolution. Texel (x, y) has its centre at
/// uv = ((x + ½)/size, (y + ½)/size), glTF convention (row 0 at the top).
#[derive(Clone, Debug)]
pub struct UvAtlas {
    /// Width and height in texels.
    pub size: u32,
    /// Per texel: triangle index or [`EMPTY`].
    pub triangle: Vec<u32>,
    /// Per texel: barycentrics of the texel centre in its triangle.
    pub bary: Vec<[f32; 3]>,
    /// Per texel: object-space position (zero outside charts).
    pub position: Vec<Vec3>,
    /// Per texel: unit interpolated vertex normal (zero outside charts).
    pub normal: Vec<Vec3>,
}

impl UvAtlas {
    /// Rasterizes `mesh`'s UV0 at `size`²; a mesh without UVs gives an empty atlas.
    pub fn new(mesh: &Mesh, size: u32) -> UvAtlas {
        let n = size as usize * size as usize;
        let Some(uv) = mesh.uv0() else {
            return UvAtlas { size, triangle: vec![EMPTY; n], bary: vec![[0.0; 3]; n], position: vec![[0.0; 3]; n], normal: vec![[0.0; 3]; n] };
        };
        let r = rasterize(uv, &mesh.triangles, None, size, size);
        let has_normals = mesh.normals.len() == mesh.positions.len();
        let (position, normal): (Vec<Vec3>, Vec<Vec3>) = (0..n)
            .into_par_iter()
            .map(|i| {
                let t = r.triangle[i];
                if t == EMPTY {
                    return ([0.0; 3], [0.0; 3]);
                }
                let tri = mesh.triangles[t as usize];
                let c = tri.map(|v| mesh.positions[v as usize]);
                let face = normalize(cross(sub(c[1], c[0]), sub(c[2], c[0])));
                let nrm = if has_normals { normalize_or(bary3(tri.map(|v| mesh.normals[v as usize]), r.bary[i]), face) } else { face };
                (bary3(c, r.bary[i]), nrm)
            })
            .unzip();
        UvAtlas { size, triangle: r.triangle, bary: r.bary, position, normal }
    }

    /// Number of texels.
    pub fn len(&self) -> usize {
        self.triangle.len()
    }

    /// Whether the atlas has no texels.
    pub fn is_empty(&self) -> bool {
        self.triangle.is_empty()
    }

    /// Whether texel `i` lies inside a chart.
    #[inline]
    pub fn in_chart(&self, i: usize) -> bool {
        self.triangle[i] != EMPTY
    }

    /// The chart mask.
    pub fn chart_mask(&self) -> Vec<bool> {
        self.triangle.iter().map(|&t| t != EMPTY).collect()
    }

    /// The CCM as the reference makes it: position + 0.5 inside charts, white outside, then
    /// grown by `dilations` passes of a 3×3 dilation (the reference uses 5) so that bilinear
    /// lookups near seams stay on the surface's coordinates. Alpha is 1 inside charts.
    pub fn ccm(&self, dilations: u32) -> Image {
        let s = self.size;
        let texels: Vec<Option<[f32; 4]>> =
            self.position.iter().enumerate().map(|(i, p)| self.in_chart(i).then_some([p[0] + 0.5, p[1] + 0.5, p[2] + 0.5, 1.0])).collect();
        let grown = matany_mesh::uv::dilate::dilate_owned(texels, s, s, dilations);
        let mut img = Image::new(s, s, [1.0, 1.0, 1.0, 0.0]);
        for (px, t) in img.pixels.iter_mut().zip(grown) {
            if let Some(t) = t {
                *px = t;
            }
        }
        // Grown texels carry the colour but stay transparent: they are not surface.
        for (i, px) in img.pixels.iter_mut().enumerate() {
            px[3] = if self.in_chart(i) { 1.0 } else { 0.0 };
        }
        img
    }
}
