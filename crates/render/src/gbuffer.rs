//! G-buffers: per-pixel geometry of a mesh seen by a camera (official-pipeline.md §4): depth,
//! world and camera-space normals, face normals, object position, UV, triangle id, coverage
//! and the reference's "similarity" |cos(normal, direction to the camera)|.

use rayon::prelude::*;

use matany_mesh::Mesh;

use crate::camera::Camera;
use crate::math::{Vec3, bary3, cross, dot, normalize, normalize_or, sub};
use crate::raster::{NONE, rasterize};

/// Per-pixel geometry. Empty pixels have mask 0, depth +∞, triangle [`NONE`] and zero vectors.
#[derive(Clone, Debug)]
pub struct GBuffer {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// The camera it was rendered from.
    pub camera: Camera,
    /// 1 where a triangle covers the pixel centre.
    pub mask: Vec<f32>,
    /// Distance along the view axis.
    pub depth: Vec<f32>,
    /// Object-space position.
    pub position: Vec<Vec3>,
    /// Interpolated vertex normal (unit, world space).
    pub normal: Vec<Vec3>,
    /// The triangle's geometric normal (unit, world space, from its winding).
    pub face_normal: Vec<Vec3>,
    /// `normal` in camera space (+x right, +y up, +z toward the camera).
    pub normal_cam: Vec<Vec3>,
    /// UV0 (glTF convention), zero when the mesh has none.
    pub uv: Vec<[f32; 2]>,
    /// Triangle index.
    pub triangle: Vec<u32>,
    /// Perspective-correct barycentrics in that triangle.
    pub bary: Vec<[f32; 3]>,
    /// |cos| between `normal` and the direction to the camera.
    pub similarity: Vec<f32>,
}

impl GBuffer {
    /// Rasterizes `mesh` (its own coordinates are the world) from `camera`.
    pub fn render(mesh: &Mesh, camera: &Camera, width: u32, height: u32) -> GBuffer {
        let vis = rasterize(&mesh.positions, &mesh.triangles, camera, width, height);
        let n = vis.triangle.len();
        let uv0 = mesh.uv0();
        // (mask, position, normal, face normal, camera-space normal, uv, similarity)
        type Pixel = (f32, Vec3, Vec3, Vec3, Vec3, [f32; 2], f32);
        let per_pixel: Vec<Pixel> = (0..n)
            .into_par_iter()
            .map(|i| {
                let t = vis.triangle[i];
                if t == NONE {
                    return (0.0, [0.0; 3], [0.0; 3], [0.0; 3], [0.0; 3], [0.0; 2], 0.0);
                }
                let tri = mesh.triangles[t as usize];
                let b = vis.bary[i];
                let corners = tri.map(|v| mesh.positions[v as usize]);
                let p = bary3(corners, b);
                let face = normalize(cross(sub(corners[1], corners[0]), sub(corners[2], corners[0])));
                let normal =
                    if mesh.normals.len() == mesh.positions.len() { normalize_or(bary3(tri.map(|v| mesh.normals[v as usize]), b), face) } else { face };
                let uv = uv0.map_or([0.0; 2], |uv| {
                    let c = tri.map(|v| uv[v as usize]);
                    [0, 1].map(|k| c[0][k] * b[0] + c[1][k] * b[1] + c[2][k] * b[2])
                });
                let to_cam = normalize(sub(camera.eye, p));
                let sim = dot(normal, to_cam).abs();
                (1.0, p, normal, face, camera.dir_to_camera_space(normal), uv, sim)
            })
            .collect();
        let mut g = GBuffer {
            width,
            height,
            camera: *camera,
            mask: Vec::with_capacity(n),
            depth: vis.depth,
            position: Vec::with_capacity(n),
            normal: Vec::with_capacity(n),
            face_normal: Vec::with_capacity(n),
            normal_cam: Vec::with_capacity(n),
            uv: Vec::with_capacity(n),
            triangle: vis.triangle,
            bary: vis.bary,
            similarity: Vec::with_capacity(n),
        };
        for (m, p, nrm, f, nc, uv, s) in per_pixel {
            g.mask.push(m);
            g.position.push(p);
            g.normal.push(nrm);
            g.face_normal.push(f);
            g.normal_cam.push(nc);
            g.uv.push(uv);
            g.similarity.push(s);
        }
        g
    }

    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.mask.len()
    }

    /// Whether the buffer has no pixels.
    pub fn is_empty(&self) -> bool {
        self.mask.is_empty()
    }

    /// How long a stretch of surface pixel `i` covers (object units): its width on a plane
    /// square to the view axis at its depth, lengthened by how much more slanted the surface
    /// is to the pixel's ray than that plane (up to 4×: a mipmapped sampler takes the longer
    /// axis of the footprint). 0 where nothing is seen.
    pub fn footprint(&self, i: usize) -> f32 {
        if self.mask[i] == 0.0 {
            return 0.0;
        }
        let width = self.depth[i] / (0.5 * self.height as f32 * self.camera.focal());
        let to_cam = normalize(sub(self.camera.eye, self.position[i]));
        let stretch = dot(to_cam, self.camera.back).abs() / self.similarity[i].max(1e-6);
        width * stretch.clamp(1.0, 4.0)
    }

    /// Row-major index of pixel (x, y).
    #[inline]
    pub fn index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }
}
