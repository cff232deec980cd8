//! Meshes and their PBR materials: one [`Mesh`] type, loaders for OBJ/MTL, glTF/GLB and PLY,
//! normalization, UV analysis and unwrapping, and GLB/OBJ export.
//!
//! Conventions (DESIGN.md): right-handed, +Y up; UVs with origin at the image's top-left and
//! v down (glTF), flipped on OBJ/PLY input and output; colour factors linear, base-colour and
//! emissive textures sRGB, everything else linear; metallic-roughness textures pack
//! G = roughness, B = metallic.

pub mod color;
mod error;
pub mod export;
pub mod image_io;
mod limits;
pub mod load;
pub mod math;
mod mesh;
mod normalize;
pub mod normals;
pub mod orient;
pub mod procedural;
pub mod rng;
pub mod scene;
mod tangents;
pub mod uv;

pub use error::{Location, MeshError, Result};
pub use limits::Limits;
pub use load::{Format, LoadOptions, Loaded, load};
pub use mesh::{Aabb, AlphaMode, Material, Mesh, Similarity, Texture, TextureRef, TextureRole};
pub use scene::{Node, Trs};
