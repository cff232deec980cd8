//! Resource limits on untrusted input, in one place.
//!
//! Every loader checks counts against these before allocating, and images are measured from
//! their headers before any pixel is decoded, so a hostile or broken file fails fast with a
//! message instead of exhausting memory.

/// Upper bounds on what one input may make matany allocate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Limits {
    /// Largest accepted input file, in bytes.
    pub max_file_bytes: u64,
    /// Most triangles after triangulation.
    pub max_triangles: u64,
    /// Most vertices.
    pub max_vertices: u64,
    /// Most pixels in one texture (width × height), checked before decoding.
    pub max_texture_pixels: u64,
    /// Most textures in one asset.
    pub max_textures: u64,
}

impl Default for Limits {
    /// Generous for real assets (a 16K² texture, 50 M triangles, 4 GiB files) yet bounded.
    fn default() -> Self {
        Limits {
            max_file_bytes: 4 << 30,
            max_triangles: 50_000_000,
            max_vertices: 50_000_000,
            max_texture_pixels: 16384 * 16384,
            max_textures: 1024,
        }
    }
}
