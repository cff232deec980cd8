//! MikkTSpace tangents (through `bevy_mikktspace`, a byte-identical port of the reference C
//! code), so normal maps decode the same in matany's renderer as in Blender and every engine.

use bevy_mikktspace::{Geometry, TangentSpace, generate_tangents};

use crate::mesh::Mesh;

struct Adapter<'a> {
    mesh: &'a Mesh,
    uv: &'a [[f32; 2]],
    out: Vec<Option<[f32; 4]>>,
}

impl Geometry for Adapter<'_> {
    fn num_faces(&self) -> usize {
        self.mesh.triangles.len()
    }
    fn num_vertices_of_face(&self, _face: usize) -> usize {
        3
    }
    fn position(&self, face: usize, vert: usize) -> [f32; 3] {
        self.mesh.positions[self.mesh.triangles[face][vert] as usize]
    }
    fn normal(&self, face: usize, vert: usize) -> [f32; 3] {
        self.mesh.normals[self.mesh.triangles[face][vert] as usize]
    }
    fn tex_coord(&self, face: usize, vert: usize) -> [f32; 2] {
        // MikkTSpace expects v up (OpenGL); glTF's v points down, and glTF normal maps are
        // defined with +Y toward the image top, so v is flipped for the computation.
        let [u, v] = self.uv[self.mesh.triangles[face][vert] as usize];
        [u, 1.0 - v]
    }
    fn set_tangent(&mut self, t: Option<TangentSpace>, face: usize, vert: usize) {
        let v = self.mesh.triangles[face][vert] as usize;
        if self.out[v].is_none() {
            self.out[v] = t.map(|t| t.tangent_encoded());
        }
    }
}

impl Mesh {
    /// Computes per-vertex MikkTSpace tangents from the normals and UV set `uv_set`; returns
    /// false (and leaves the mesh unchanged) when the mesh lacks normals or that UV set.
    ///
    /// Vertices shared by faces that disagree (rare: only at UV-degenerate corners) take the
    /// first face's tangent.
    pub fn generate_tangents(&mut self, uv_set: usize) -> bool {
        let Some(uv) = self.uv_sets.get(uv_set) else { return false };
        if self.normals.len() != self.positions.len() || self.triangles.is_empty() {
            return false;
        }
        let mut a = Adapter { mesh: self, uv, out: vec![None; self.positions.len()] };
        if generate_tangents(&mut a).is_err() {
            return false;
        }
        let out = a.out;
        self.tangents = out.into_iter().map(|t| t.unwrap_or([1.0, 0.0, 0.0, 1.0])).collect();
        self.repair_tangents();
        true
    }
}
