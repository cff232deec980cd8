//! Turntable previews: the object relit while the camera circles it, as frames, a contact
//! sheet, or an animated GIF; and the built-in environments previews are lit by, so that
//! they need no downloads.

use std::ops::ControlFlow;

use matany_mesh::Mesh;

use crate::bvh::Bvh;
use crate::camera::Camera;
use crate::env::{Environment, EquirectMap, uv_to_direction};
use crate::error::{RenderError, Result};
use crate::image::Image;
use crate::image::contact_sheet;
use crate::light::Lighting;
use crate::material::Materials;
use crate::math::{Vec3, dot, normalize};
use crate::passes::{Pass, ViewOptions, render_view};
use crate::shade::Background;

/// How to film the turntable.
#[derive(Clone, Debug)]
pub struct Turntable {
    /// Number of frames in one full turn.
    pub frames: u32,
    /// Camera elevation in degrees.
    pub elevation: f32,
    /// Camera distance from the origin (the mesh should be normalized).
    pub distance: f32,
    /// Vertical field of view in radians.
    pub fov: f32,
    /// Per-frame rendering options (size, supersampling, tone map, background).
    pub view: ViewOptions,
}

impl Default for Turntable {
    fn default() -> Self {
        Turntable {
            frames: 24,
            elevation: 20.0,
            distance: crate::camera::REFERENCE_DISTANCE * 1.15,
            fov: crate::camera::reference_fov(),
            view: ViewOptions { size: 256, supersample: 2, ..ViewOptions::default() },
        }
    }
}

/// Renders the lit frames. `progress(done, total)` may break to cancel.
pub fn turntable(mesh: &Mesh, lighting: &Lighting, options: &Turntable, progress: &mut dyn FnMut(usize, usize) -> ControlFlow<()>) -> Result<Vec<Image>> {
    // Filtered as a viewer filters: a turntable is for looking at.
    let materials = Materials::new(mesh).filtered();
    let bvh = (lighting.shadows && !lighting.lights.is_empty()).then(|| Bvh::new(&mesh.positions, &mesh.triangles));
    let n = options.frames.max(1);
    let mut frames = Vec::with_capacity(n as usize);
    for k in 0..n {
        let azim = 360.0 * k as f32 / n as f32;
        let camera = Camera::orbit(azim, options.elevation, options.distance, options.fov);
        let mut view = options.view.clone();
        view.seed = view.seed.wrapping_add(k);
        let mut out = render_view(mesh, &materials, &camera, &[Pass::Lit], lighting, bvh.as_ref(), &view);
        frames.push(out.remove(0).1);
        if progress(k as usize + 1, n as usize).is_break() {
            return Err(RenderError::InvalidSetting("cancelled".into()));
        }
    }
    Ok(frames)
}

/// Encodes frames (display-referred, written through sRGB) as a looping animated GIF.
pub fn encode_gif(frames: &[Image], frame_ms: u32, background: [f32; 4]) -> Result<Vec<u8>> {
    use image::codecs::gif::{GifEncoder, Repeat};
    let mut out = Vec::new();
    {
        let mut enc = GifEncoder::new_with_speed(&mut out, 10);
        enc.set_repeat(Repeat::Infinite).map_err(|e| RenderError::Encode(e.to_string()))?;
        for f in frames {
            // GIF has one-bit alpha: composite over the background first.
            let flat = Image {
                width: f.width,
                height: f.height,
                pixels: f
                    .pixels
                    .iter()
                    .map(|p| {
                        let a = p[3];
                        let lin = |c: f32, b: f32| c * a + b * (1.0 - a);
                        [lin(p[0], background[0]), lin(p[1], background[1]), lin(p[2], background[2]), 1.0]
                    })
                    .collect(),
            };
            let frame = image::Frame::from_parts(flat.to_rgba8(true), 0, 0, image::Delay::from_numer_denom_ms(frame_ms, 1));
            enc.encode_frame(frame).map_err(|e| RenderError::Encode(e.to_string()))?;
        }
    }
    Ok(out)
}

/// A named lighting environment for previews.
pub struct PreviewEnvironment {
    /// Name shown in reports.
    pub name: String,
    /// The prefiltered environment.
    pub environment: Environment,
}

/// Angular falloff of a soft disc light of angular radius `radius` (radians) around `dir`.
fn disc(d: Vec3, dir: Vec3, radius: f32) -> f32 {
    let angle = dot(d, normalize(dir)).clamp(-1.0, 1.0).acos();
    (1.0 - ((angle - radius) / (0.35 * radius)).max(0.0)).clamp(0.0, 1.0)
}

fn procedural(name: &str, radiance: impl Fn(Vec3) -> Vec3) -> Result<PreviewEnvironment> {
    let (w, h) = (256u32, 128u32);
    let texels = (0..w * h).map(|i| radiance(uv_to_direction(((i % w) as f32 + 0.5) / w as f32, ((i / w) as f32 + 0.5) / h as f32))).collect();
    Ok(PreviewEnvironment { name: name.into(), environment: Environment::from_map(EquirectMap::new(w, h, texels)?, 1.0) })
}

/// Three built-in HDR environments — a studio with a key and a fill soft box, a clear sky
/// with a sun, and a low warm sunset — so previews need no downloads.
pub fn builtin_environments() -> Result<Vec<PreviewEnvironment>> {
    let studio = procedural("studio", |d| {
        let key = 9.0 * disc(d, [0.6, 0.6, 0.55], 0.35);
        let fill = 2.5 * disc(d, [-0.8, 0.25, 0.45], 0.45);
        let rim = 4.0 * disc(d, [0.0, 0.5, -0.9], 0.25);
        let base = if d[1] < 0.0 { 0.06 } else { 0.12 };
        [base + key + fill + rim; 3]
    })?;
    let sky = procedural("sky", |d| {
        let up = d[1].max(0.0);
        let sky = [0.85 - 0.5 * up, 0.9 - 0.35 * up, 1.0 - 0.1 * up];
        let sun = 60.0 * disc(d, [0.4, 0.75, 0.5], 0.05);
        if d[1] < 0.0 { [0.22, 0.2, 0.17] } else { [sky[0] + sun, sky[1] + sun * 0.95, sky[2] + sun * 0.85] }
    })?;
    let sunset = procedural("sunset", |d| {
        let h = (1.0 - d[1].abs()).powi(4);
        let sun = 40.0 * disc(d, [-0.9, 0.12, 0.3], 0.06);
        if d[1] < 0.0 { [0.12, 0.08, 0.06] } else { [0.15 + 1.2 * h + sun, 0.18 + 0.55 * h + 0.55 * sun, 0.35 + 0.2 * h + 0.25 * sun] }
    })?;
    Ok(vec![studio, sky, sunset])
}

/// A contact sheet of `mesh` turning under each environment: one row per environment,
/// `frames` azimuths per row, `size`² frames.
pub fn preview_sheet(mesh: &Mesh, environments: &[PreviewEnvironment], frames: u32, size: u32) -> Result<Image> {
    let grey = [0.18, 0.18, 0.18, 1.0];
    let options = Turntable {
        frames,
        elevation: 20.0,
        view: ViewOptions { size, supersample: 2, lit_background: Background::Color(grey), ..ViewOptions::default() },
        ..Turntable::default()
    };
    let mut all = Vec::new();
    for env in environments {
        let lighting = Lighting { environment: Some(env.environment.clone()), ..Lighting::default() };
        all.extend(turntable(mesh, &lighting, &options, &mut |_, _| ControlFlow::Continue(()))?);
    }
    Ok(contact_sheet(&all, frames, grey))
}
