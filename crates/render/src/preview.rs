//! Turntable previews: the object relit while the camera circles it, as frames, a contact
//! sheet, or an animated GIF.

use std::ops::ControlFlow;

use matany_mesh::Mesh;

use crate::bvh::Bvh;
use crate::camera::Camera;
use crate::error::{RenderError, Result};
use crate::image::Image;
use crate::light::Lighting;
use crate::material::Materials;
use crate::passes::{Pass, ViewOptions, render_view};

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
