//! What a `paint` run will need in memory, estimated from the mesh and the options before it
//! starts, so that a run too large for the machine is refused with the number instead of
//! ending in the out-of-memory killer halfway.
//!
//! The costs were measured (peak resident memory, BENCHMARKS.md → Memory) on a quad with one
//! texture of 4096², 8192² and 16384², and on a 2 M-triangle sphere, each painted with the
//! compact models at the default options, and rounded up.

use matany_mesh::Mesh;

use crate::PaintOptions;

/// The run's fixed part: the compact models, views and buffers at the default sizes.
const BASE_BYTES: u64 = 500 << 20;
/// Per texel of the input's textures (measured 29–36: the texture as bytes and as linear
/// light, the painted albedo at its size, the de-light's per-texel work).
const TEXTURE_TEXEL_BYTES: u64 = 40;
/// Per triangle (measured ~500: the mesh and its copies, the BVH, per-view rasters).
const TRIANGLE_BYTES: u64 = 600;
/// Per texel of the output atlas (the painted maps, their weights and refinement at float).
const ATLAS_TEXEL_BYTES: u64 = 160;

/// Bytes `paint` is estimated to need for `mesh` with `options`, by part.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MemoryEstimate {
    /// The input's textures, as the run holds and works on them.
    pub textures: u64,
    /// The geometry and what is built on it.
    pub geometry: u64,
    /// The output maps and the fixed part of the run.
    pub rest: u64,
}

impl MemoryEstimate {
    /// The whole estimate in bytes.
    pub fn total(&self) -> u64 {
        self.textures.saturating_add(self.geometry).saturating_add(self.rest)
    }
}

impl std::fmt::Display for MemoryEstimate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
        write!(
            f,
            "about {:.1} GiB ({:.1} for textures, {:.1} for geometry, {:.1} for the maps and models)",
            gib(self.total()),
            gib(self.textures),
            gib(self.geometry),
            gib(self.rest)
        )
    }
}

/// What painting `mesh` with `options` is estimated to need.
pub fn paint_memory(mesh: &Mesh, options: &PaintOptions) -> MemoryEstimate {
    let used = mesh.used_textures();
    let texels: u64 = used.iter().filter_map(|&t| mesh.textures.get(t)).map(|t| t.image.width() as u64 * t.image.height() as u64).sum();
    let atlas = options.uv_size as u64 * options.uv_size as u64;
    MemoryEstimate {
        textures: texels.saturating_mul(TEXTURE_TEXEL_BYTES),
        geometry: (mesh.triangles.len() as u64).saturating_mul(TRIANGLE_BYTES),
        rest: BASE_BYTES.saturating_add(atlas.saturating_mul(ATLAS_TEXEL_BYTES)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_estimate_grows_with_each_texture_the_materials_use_and_with_the_triangles() {
        let mut mesh = matany_mesh::procedural::uv_sphere(8, 16, 1.0);
        let options = PaintOptions::default();
        let bare = paint_memory(&mesh, &options);
        assert_eq!(bare.textures, 0);
        assert_eq!(bare.geometry, mesh.triangles.len() as u64 * TRIANGLE_BYTES);
        let image = std::sync::Arc::new(image::DynamicImage::new_rgb8(512, 256));
        mesh.textures.push(matany_mesh::Texture { name: "a".into(), image: image.clone(), source: None });
        // A texture no material uses costs nothing: it is not painted from.
        assert_eq!(paint_memory(&mesh, &options).textures, 0);
        mesh.materials[0].base_color_texture = Some(matany_mesh::TextureRef::uv0(0));
        assert_eq!(paint_memory(&mesh, &options).textures, 512 * 256 * TEXTURE_TEXEL_BYTES);
        let big = PaintOptions { uv_size: 4096, ..PaintOptions::default() };
        assert!(paint_memory(&mesh, &big).rest > paint_memory(&mesh, &options).rest + (2 << 30));
    }
}
