//! UV space: measuring whether UVs are usable, rasterizing triangles into texels, unwrapping a
//! fresh atlas and carrying textures over to it.

pub mod analysis;
pub mod dilate;
pub mod raster;
pub mod retile;
mod unwrap;

pub use analysis::{UvProblem, UvPurpose, UvReport, UvThresholds};
pub use retile::{Retiled, retile};
pub use unwrap::{UnwrapOptions, UnwrapPolicy, UnwrapStats, needs_unwrap, unwrap};
