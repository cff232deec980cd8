//! The CPU renderer everything in matany sees objects through: the reference cameras and view
//! sets, a multi-threaded rasterizer producing G-buffers, unlit material passes, and
//! physically based shading (Cook–Torrance GGX, metallic-roughness) under point, area and
//! environment light with ray-cast shadows, plus tone mapping and turntable previews.

pub mod brdf;
pub mod bvh;
pub mod camera;
pub mod env;
mod error;
pub mod gbuffer;
pub mod image;
pub mod light;
pub mod material;
pub mod math;
pub mod noise;
pub mod passes;
pub mod preview;
pub mod raster;
pub mod shade;
pub mod tonemap;

pub use camera::{Camera, ViewSet};
pub use error::{RenderError, Result};
pub use gbuffer::GBuffer;
pub use image::{Encoding, Image};
pub use light::{Light, Lighting};
pub use material::Materials;
pub use passes::{Pass, ViewOptions, render_view};
pub use shade::Background;
pub use tonemap::ToneMap;
