//! The noise and the seeded generator procedural shapes and materials draw from: solid
//! value noise lives with the renderer (`matany_render::noise`), the generator with the mesh
//! crate, so that the paint pipeline's procedural materials and the training data share them.

pub use matany_mesh::rng::Rng;
pub use matany_render::noise::{cellular, fbm, value};
