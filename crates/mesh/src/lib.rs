//! Meshes and their PBR materials: one [`Mesh`] type, normals and tangents, normalization,
//! orientation, UV analysis and unwrapping. Reading and writing files is `matany-formats`.
//!
//! Conventions (ARCHITECTURE.md): right-handed, +Y up; UVs with origin at the image's top-left and
//! v down (glTF), flipped on OBJ/PLY input and output; colour factors linear, base-colour and
//! emissive textures sRGB, everything else linear; metallic-roughness textures pack
//! G = roughness, B = metallic.

pub mod color;
mod error;
pub mod files;
mod limits;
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
pub use mesh::{Aabb, AlphaMode, Material, Mesh, Similarity, Texture, TextureRef, TextureRole};
pub use scene::{Node, Trs};
