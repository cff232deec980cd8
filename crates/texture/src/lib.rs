//! UV space, where the progressive pipeline keeps its materials between views: the atlas and
//! its canonical coordinate map, baking views into UV maps, projecting UV maps back into
//! views, Text2Tex-style region masks, seam padding and hole filling; and the texels of a
//! mesh's own textures on its surface, with the light that reaches them.

pub mod atlas;
pub mod bake;
pub mod fill;
pub mod light;
pub mod masks;
pub mod project;
pub mod texels;

pub use atlas::UvAtlas;
pub use bake::{BakeOptions, BakeView, Baked, bake};
pub use fill::{FillStats, fill_all, fill_all_maps};
pub use masks::{MaskOptions, RegionMasks, best_views, blend_mask, erode, region_masks};
pub use project::project;
pub use texels::{SurfacePoint, TexelMap};
