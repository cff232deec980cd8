//! Mesh and texture files: loaders for OBJ/MTL, glTF/GLB (with Draco, meshopt, quantized
//! attributes, KTX2/Basis and WebP textures), PLY and binary FBX into one
//! [`matany_mesh::Mesh`], and GLB/OBJ export. Every loader is bounded by
//! [`matany_mesh::Limits`] before it allocates, and every failure names the file and where in
//! it (a JSON path, a line, an FBX record).
//!
//! Conventions (ARCHITECTURE.md): right-handed, +Y up; UVs with origin at the image's top-left and
//! v down (glTF), flipped on OBJ/PLY input and output; colour factors linear, base-colour and
//! emissive textures sRGB, everything else linear; metallic-roughness textures pack
//! G = roughness, B = metallic.

pub mod export;
#[cfg(feature = "load")]
pub mod image_io;
#[cfg(feature = "load")]
pub mod load;

#[cfg(feature = "load")]
pub use load::{Format, LoadOptions, Loaded, load};
