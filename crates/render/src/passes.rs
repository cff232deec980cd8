//! The images the pipeline and the training data are made of: unlit material passes (as the
//! reference's emission passes), geometry passes, and the lit image.

use matany_mesh::Mesh;
use rayon::prelude::*;

use crate::bvh::Bvh;
use crate::camera::Camera;
use crate::gbuffer::GBuffer;
use crate::image::{Encoding, Image};
use crate::light::Lighting;
use crate::material::{Materials, Surface};
use crate::shade::{Background, shade};
use crate::tonemap::{ToneMap, tonemap};

/// A kind of image.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Pass {
    /// Base colour (linear; written sRGB).
    Albedo,
    /// (1, roughness, metallic): the reference's packing.
    RoughnessMetallic,
    /// The tangent-space normal map texel, (0.5, 0.5, 1) where there is none.
    Bump,
    /// Camera-space interpolated vertex normal stored as (n + 1)/2.
    Normal,
    /// Object position + 0.5 (the CCM colours).
    Position,
    /// The reference's ControlNet depth: reversed, 50..255 over the object, 10 outside.
    Depth,
    /// Coverage.
    Mask,
    /// |cos(normal, direction to the camera)|.
    Similarity,
    /// UV0 as (u, v, 0).
    Uv,
    /// Shaded under the lighting, tone-mapped.
    Lit,
}

impl Pass {
    /// Every pass, in a stable order.
    pub const ALL: [Pass; 10] =
        [Pass::Albedo, Pass::RoughnessMetallic, Pass::Bump, Pass::Normal, Pass::Position, Pass::Depth, Pass::Mask, Pass::Similarity, Pass::Uv, Pass::Lit];

    /// The pass's name in file names and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Pass::Albedo => "albedo",
            Pass::RoughnessMetallic => "rm",
            Pass::Bump => "bump",
            Pass::Normal => "normal",
            Pass::Position => "position",
            Pass::Depth => "depth",
            Pass::Mask => "mask",
            Pass::Similarity => "similarity",
            Pass::Uv => "uv",
            Pass::Lit => "lit",
        }
    }

    /// Parses a pass name.
    pub fn parse(s: &str) -> Option<Pass> {
        Pass::ALL.into_iter().find(|p| p.name() == s.trim().to_ascii_lowercase())
    }

    /// How the pass is written to an 8-bit PNG: colour through sRGB, data as is.
    pub fn png_encoding(self) -> Encoding {
        match self {
            Pass::Albedo | Pass::Lit => Encoding::Srgb8,
            _ => Encoding::Linear8,
        }
    }
}

/// How to render a view.
#[derive(Clone, Debug)]
pub struct ViewOptions {
    /// Output width and height in pixels.
    pub size: u32,
    /// Samples per pixel along each axis (1 = none; 2 = 4 samples per pixel).
    pub supersample: u32,
    /// Colour of empty pixels in unlit passes (the reference renders on white).
    pub background: [f32; 4],
    /// Background of the lit pass.
    pub lit_background: Background,
    /// Exposure in stops for the lit pass.
    pub exposure: f32,
    /// View transform of the lit pass.
    pub tone_map: ToneMap,
    /// Seed for light sampling.
    pub seed: u32,
}

impl Default for ViewOptions {
    fn default() -> Self {
        ViewOptions {
            size: 512,
            supersample: 1,
            background: [1.0, 1.0, 1.0, 0.0],
            lit_background: Background::Transparent,
            exposure: 0.0,
            tone_map: ToneMap::Filmic,
            seed: 0,
        }
    }
}

/// The material at every covered pixel of `g` (None where empty), for the unlit passes.
pub fn surfaces(materials: &Materials<'_>, g: &GBuffer) -> Vec<Option<Surface>> {
    let filtered = materials.is_filtered();
    (0..g.len())
        .into_par_iter()
        .map(|i| (g.mask[i] > 0.0).then(|| materials.surface_seen(g.triangle[i], g.bary[i], g.normal[i], if filtered { g.footprint(i) } else { 0.0 })))
        .collect()
}

/// One unlit pass from a G-buffer (at the G-buffer's resolution). `surfaces` (from
/// [`surfaces`]) is required for albedo, rm and bump.
pub fn unlit_pass(pass: Pass, surfaces: Option<&[Option<Surface>]>, g: &GBuffer, background: [f32; 4]) -> Image {
    let mut img = Image::new(g.width, g.height, background);
    let (mut dmin, mut dmax) = (f32::INFINITY, f32::NEG_INFINITY);
    if pass == Pass::Depth {
        for i in 0..g.len() {
            if g.mask[i] > 0.0 {
                dmin = dmin.min(g.depth[i]);
                dmax = dmax.max(g.depth[i]);
            }
        }
        img.pixels.iter_mut().for_each(|p| *p = [10.0 / 255.0, 10.0 / 255.0, 10.0 / 255.0, 1.0]);
    }
    img.pixels.par_iter_mut().enumerate().for_each(|(i, px)| {
        if g.mask[i] == 0.0 {
            return;
        }
        let rgb: [f32; 3] = match pass {
            Pass::Albedo | Pass::RoughnessMetallic | Pass::Bump => {
                let Some(Some(s)) = surfaces.map(|s| s[i]) else { return };
                match pass {
                    Pass::Albedo => s.base_color,
                    Pass::RoughnessMetallic => [1.0, s.roughness, s.metallic],
                    _ => s.normal_ts.map(|c| c * 0.5 + 0.5),
                }
            }
            Pass::Normal => g.normal_cam[i].map(|c| c * 0.5 + 0.5),
            Pass::Position => g.position[i].map(|c| c + 0.5),
            Pass::Depth => {
                let t = if dmax > dmin { (dmax - g.depth[i]) / (dmax - dmin) } else { 1.0 };
                [(50.0 + 205.0 * t) / 255.0; 3]
            }
            Pass::Mask => [1.0; 3],
            Pass::Similarity => [g.similarity[i]; 3],
            Pass::Uv => [g.uv[i][0], g.uv[i][1], 0.0],
            Pass::Lit => [0.0; 3],
        };
        *px = [rgb[0], rgb[1], rgb[2], 1.0];
    });
    img
}

/// Renders `passes` of `mesh` from `camera`. `bvh` enables shadows in the lit pass.
pub fn render_view(
    mesh: &Mesh,
    materials: &Materials<'_>,
    camera: &Camera,
    passes: &[Pass],
    lighting: &Lighting,
    bvh: Option<&Bvh>,
    options: &ViewOptions,
) -> Vec<(Pass, Image)> {
    let ss = options.supersample.max(1);
    let g = GBuffer::render(mesh, camera, options.size * ss, options.size * ss);
    let needs_material = passes.iter().any(|p| matches!(p, Pass::Albedo | Pass::RoughnessMetallic | Pass::Bump));
    let surf = needs_material.then(|| surfaces(materials, &g));
    passes
        .iter()
        .map(|&pass| {
            let img = match pass {
                Pass::Lit => {
                    let radiance = shade(mesh, materials, &g, lighting, bvh, options.lit_background, options.seed);
                    // Tone-map per sample, then average: edges blend in display space.
                    let mut img = tonemap(&radiance, options.exposure, options.tone_map).downsample(ss);
                    if options.lit_background == Background::Transparent {
                        img.unpremultiply();
                    }
                    img
                }
                _ => unlit_pass(pass, surf.as_deref(), &g, options.background).downsample(ss),
            };
            (pass, img)
        })
        .collect()
}
