//! The coarse texture of texture-less meshes with the released weights (official-pipeline.md
//! §4, "ControlNet (coarse texture)", after Text2Tex): per view, SD-1.5 guided by the depth
//! ControlNet and the prompt in-paints the pixels no earlier view has textured, RePaint-style —
//! at every DDIM step the known pixels' latents are replaced by the known image noised to the
//! step's level. The estimator then reads the coarse texture as a generated-lighting input.

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use matany_mesh::rng::Rng;
use matany_models::clip::ClipTextModel;
use matany_models::folder::ModelFolder;
use matany_models::scheduler::{self, Ddim, Denoiser, Known, Renoise, Sampler, SchedulerConfig};
use matany_models::tokenizer::ClipTokenizer;
use matany_models::{ConditionUNet, ControlNet, Vae};
use matany_render::camera::View;
use matany_render::{GBuffer, Image};

use crate::error::PipelineError;
use crate::model::{normals, signed_planes};
use crate::preset::{A_PROMPT, OBJAVERSE_SECTORS};

/// One view's inputs to the coarse texture.
pub struct CoarseView<'a> {
    /// The view's G-buffer (depth and coverage).
    pub gbuffer: &'a GBuffer,
    /// The coarse texture so far, projected into the view (sRGB over white).
    pub known: &'a Image,
    /// Per pixel: 1 where `known` is kept, 0 where new content is generated.
    pub keep: &'a [f32],
    /// The full prompt for this view ([`view_prompt`]).
    pub prompt: &'a str,
    /// The negative prompt ([`NEGATIVE`], or the reference's [`crate::preset::N_PROMPT`]).
    pub negative: &'a str,
    /// How the ControlNet samples.
    pub sampling: CoarseSampling,
}

/// How the coarse texture samples.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CoarseSampling {
    /// diffusers' DDIM timesteps; known latents re-noised to the level the step reached and
    /// kept only where their whole latent block is; known pixels copied back exactly.
    Inpaint,
    /// The reference's ControlNet code (models/ControlNet/gradio_depth2image.py with ldm's
    /// DDIM sampler): its timesteps from 999 ([`Ddim::ldm`]), SDEdit `strength` (1: from pure
    /// noise; less: from the known image noised to the first kept level), known latents
    /// re-noised to t − 1 after each step (ddim.py:182-185), the keep mask sampled at each
    /// latent block's centre (PIL NEAREST, gradio_depth2image.py:163), and the decoded image
    /// returned everywhere (its compose with the known image is commented out there).
    Reference {
        /// SDEdit strength in (0, 1].
        strength: f32,
    },
}

/// Makes a view's colours for a texture-less mesh.
pub trait CoarseTexturer {
    /// A stable identifier for reports.
    fn id(&self) -> String;
    /// The view's coarse texture (sRGB, the view's size): `known` where kept, generated
    /// elsewhere; every random number comes from `rng`.
    fn texture(&self, view: &CoarseView<'_>, steps: usize, rng: &mut Rng) -> Result<Image, PipelineError>;
}

/// The reference's per-view prompt: `the {front|side|back|top|bottom} view of {prompt}`, with
/// the ControlNet demo's quality words.
pub fn view_prompt(view: &View, prompt: &str) -> String {
    format!("the {} view of {prompt}, best quality, extremely detailed", sector_by_angle(view))
}

/// front, side, back, top or bottom by the view's angles.
fn sector_by_angle(view: &View) -> &'static str {
    let azim = view.azim.rem_euclid(360.0);
    if view.elev >= 60.0 {
        "top"
    } else if view.elev <= -60.0 {
        "bottom"
    } else if !(45.0..=315.0).contains(&azim) {
        "front"
    } else if (135.0..=225.0).contains(&azim) {
        "back"
    } else {
        "side"
    }
}

/// The reference's per-view prompt (scripts/generate_texture_pbr_3d.py:397 with
/// `--add_view_to_prompt`, and gradio_depth2image.py:92's `prompt + ', ' + a_prompt`): the
/// objaverse view set's sector names (lib/constants.py:167-178) for its views, the angle
/// rule of [`view_prompt`] for any other.
pub fn reference_view_prompt(view: &View, prompt: &str) -> String {
    let same = |a: f32, b: f32| ((a - b).rem_euclid(360.0)).min((b - a).rem_euclid(360.0)) < 0.5;
    let sector = OBJAVERSE_SECTORS
        .iter()
        .find(|((a, e), _)| (view.elev - e).abs() < 0.5 && (same(view.azim, *a) || e.abs() == 90.0))
        .map(|(_, name)| name.to_string())
        .unwrap_or_else(|| sector_by_angle(view).to_string());
    format!("the {sector} view of {prompt}, {A_PROMPT}")
}

/// The ControlNet demo's negative prompt.
pub const NEGATIVE: &str = "longbody, lowres, bad anatomy, bad hands, missing fingers, extra digit, fewer digits, cropped, worst quality, low quality";

/// The ControlNet depth image of a view, as the reference renders it: object depth reversed
/// into 50..255 (near is bright), background 10, on three equal channels in [0, 1].
pub fn depth_image(g: &GBuffer) -> Image {
    let (mut near, mut far) = (f32::INFINITY, f32::NEG_INFINITY);
    for (i, &d) in g.depth.iter().enumerate() {
        if g.mask[i] > 0.0 && d.is_finite() {
            near = near.min(d);
            far = far.max(d);
        }
    }
    let span = (far - near).max(1e-6);
    let mut img = Image::new(g.width, g.height, [10.0 / 255.0, 10.0 / 255.0, 10.0 / 255.0, 1.0]);
    for (i, p) in img.pixels.iter_mut().enumerate() {
        if g.mask[i] > 0.0 && g.depth[i].is_finite() {
            let v = (50.0 + 205.0 * (far - g.depth[i]) / span) / 255.0;
            *p = [v, v, v, 1.0];
        }
    }
    img
}

/// An image resized bilinearly (the ControlNet takes its condition at 8× the latent size,
/// which differs from the image size for VAEs that downsample less than 8×).
fn resize(img: &Image, w: u32, h: u32) -> Image {
    if img.width == w && img.height == h {
        return img.clone();
    }
    let src = image::Rgba32FImage::from_fn(img.width, img.height, |x, y| image::Rgba(img.get(x, y)));
    let scaled = image::imageops::resize(&src, w, h, image::imageops::FilterType::Triangle);
    let mut out = Image::new(w, h, [0.0; 4]);
    for (x, y, p) in scaled.enumerate_pixels() {
        out.set(x, y, p.0);
    }
    out
}

/// SD-1.5 and the depth ControlNet with the prompt pair (negative, positive) and the depth
/// image bound: classifier-free guidance over one batch of two.
struct Guided<'a> {
    texturer: &'a DepthControlTexturer,
    context: &'a Tensor,
    control_image: &'a Tensor,
}

impl Denoiser for Guided<'_> {
    fn predict(&self, x: &Tensor, t: usize) -> matany_models::Result<Tensor> {
        let s = self.texturer;
        let tt = Tensor::new(&[t as f32], x.device())?;
        let pair = Tensor::cat(&[x, x], 0)?;
        let control = s.controlnet.forward(&pair, &tt, self.context, self.control_image, s.control_scale)?;
        let out = s.unet.forward(&pair, &tt, self.context, Some(&control))?;
        let (uncond, cond) = (out.narrow(0, 0, 1)?, out.narrow(0, 1, 1)?);
        Ok((&uncond + ((&cond - &uncond)? * s.guidance)?)?)
    }
}

/// SD-1.5 (a diffusers folder) with the depth ControlNet (a diffusers `ControlNetModel` folder,
/// e.g. `lllyasviel/sd-controlnet-depth`).
pub struct DepthControlTexturer {
    unet: ConditionUNet,
    controlnet: ControlNet,
    vae: Vae,
    text: ClipTextModel,
    tokenizer: ClipTokenizer,
    scheduler: SchedulerConfig,
    /// Classifier-free guidance scale (the reference: 10).
    pub guidance: f64,
    /// ControlNet strength (the reference: 1 for new regions).
    pub control_scale: f64,
    factor: usize,
    cond_factor: usize,
    device: Device,
    dtype: DType,
    id: String,
}

impl DepthControlTexturer {
    /// Loads the SD folder (`unet/`, `vae/`, `text_encoder/`, `tokenizer/`, `scheduler/`) and the
    /// ControlNet folder.
    pub fn load(sd: &Path, controlnet: &Path, dtype: DType, device: &Device) -> Result<Self, PipelineError> {
        let folder = ModelFolder::open(sd)?;
        let unet = ConditionUNet::load(&folder.component("unet")?, dtype, device)?;
        if unet.config.in_channels != 4 {
            return Err(PipelineError::Model(format!(
                "{}: the U-Net takes {} channels; the coarse texture needs a plain text-to-image U-Net (4)",
                sd.display(),
                unet.config.in_channels
            )));
        }
        let vae = Vae::load(&folder.component("vae")?, dtype, device)?;
        let text = ClipTextModel::load(&folder.component("text_encoder")?, dtype, device)?;
        let tokenizer = ClipTokenizer::load(&folder.component("tokenizer")?)?;
        let scheduler = SchedulerConfig::from_file(&folder.component("scheduler")?.join("scheduler_config.json"))?;
        let control_dir = controlnet.to_path_buf();
        let controlnet = ControlNet::load(&control_dir, dtype, device)?;
        let factor = 1 << vae.config.block_out_channels.len().saturating_sub(1);
        let cond_factor = 1 << controlnet.downsampling_steps();
        Ok(Self {
            unet,
            controlnet,
            vae,
            text,
            tokenizer,
            scheduler,
            guidance: crate::preset::CONTROLNET_GUIDANCE,
            control_scale: 1.0,
            factor,
            cond_factor,
            device: device.clone(),
            dtype,
            id: format!("{} + {}", sd.display(), control_dir.display()),
        })
    }

    /// Pixels per latent pixel of the VAE.
    pub fn factor(&self) -> usize {
        self.factor
    }

    fn context(&self, prompts: &[&str]) -> Result<Tensor, PipelineError> {
        let mut ids = Vec::new();
        for p in prompts {
            ids.extend(self.tokenizer.encode(p)?);
        }
        let n = ids.len() / prompts.len();
        self.text.forward(&Tensor::from_vec(ids, (prompts.len(), n), &self.device)?).map_err(PipelineError::from)
    }

    /// A per-pixel mask → latent resolution: a latent pixel is kept only if every pixel it
    /// covers is (the reference dilates the unknown region).
    fn keep_latent(&self, keep: &[f32], w: usize, h: usize) -> Result<Tensor, PipelineError> {
        let f = self.factor;
        let (lw, lh) = (w / f, h / f);
        let v: Vec<f32> = (0..lh * lw)
            .map(|i| {
                let (lx, ly) = (i % lw, i / lw);
                let all = (0..f * f).all(|k| keep[(ly * f + k / f) * w + lx * f + k % f] >= 0.5);
                if all { 1.0 } else { 0.0 }
            })
            .collect();
        Tensor::from_vec(v, (1, 1, lh, lw), &self.device).and_then(|t| t.to_dtype(self.dtype)).map_err(PipelineError::from)
    }
}

impl CoarseTexturer for DepthControlTexturer {
    fn id(&self) -> String {
        self.id.clone()
    }

    fn texture(&self, view: &CoarseView<'_>, steps: usize, rng: &mut Rng) -> Result<Image, PipelineError> {
        let (w, h) = (view.known.width as usize, view.known.height as usize);
        let f = self.factor;
        if w % f != 0 || h % f != 0 {
            return Err(PipelineError::Invalid(format!("{}: view size {w}×{h} is not a multiple of {f}", self.id)));
        }
        let (lw, lh) = (w / f, h / f);
        let d = &self.device;
        let context = self.context(&[view.negative, view.prompt])?;
        let depth = resize(&depth_image(view.gbuffer), (lw * self.cond_factor) as u32, (lh * self.cond_factor) as u32);
        let dt = self.dtype;
        let control_image = signed_planes(&[&depth], d)?.affine(0.5, 0.5).and_then(|t| t.repeat((2, 1, 1, 1))?.to_dtype(dt))?;
        let known = self.vae.encode(&signed_planes(&[view.known], d)?.to_dtype(dt)?)?;
        let noise = |rng: &mut Rng| normals(rng, (1, 4, lh, lw), d, dt);
        let reference = matches!(view.sampling, CoarseSampling::Reference { .. });
        let keep = match view.sampling {
            CoarseSampling::Inpaint => self.keep_latent(view.keep, w, h)?,
            CoarseSampling::Reference { .. } => {
                Tensor::from_vec(crate::released::centre_samples(view.keep, w, h, f), (1, 1, lh, lw), d).and_then(|t| t.to_dtype(dt))?
            }
        };
        let ddim = match view.sampling {
            CoarseSampling::Inpaint => Ddim::new(&self.scheduler, steps.max(1)),
            CoarseSampling::Reference { strength } => Ddim::ldm(&self.scheduler, steps.max(1), strength as f64),
        }?;
        let n = self.scheduler.num_train_timesteps;
        // q_sample(x₀, 999) is pure noise in ldm (its ddpm.py special-cases the last level).
        let first = ddim.timesteps.first().copied().unwrap_or(n - 1);
        let x = if reference && first < n - 1 { ddim.add_noise(&known, &noise(rng)?, first)? } else { noise(rng)? };
        let denoiser = Guided { texturer: self, context: &context, control_image: &control_image };
        let level = if reference { Renoise::OneBelow } else { Renoise::Reached };
        let mut draw = || Ok(noise(rng)?);
        let x = scheduler::sample(&denoiser, &Sampler::Ddim(ddim), x, Some(Known::Repaint { init: &known, mask: &keep, level }), &mut draw)?;
        let decoded = self.vae.decode(&(x / self.vae.config.scaling_factor)?).and_then(|t| Ok(t.to_dtype(DType::F32)?))?;
        let v = decoded.squeeze(0)?.to_vec3::<f32>()?;
        if v.len() < 3 || v[0].len() != h || v[0][0].len() != w {
            return Err(PipelineError::Runtime(format!("{}: decoded an image of another size than the {w}×{h} view", self.id)));
        }
        // Known pixels are kept exactly; the VAE's round trip only touches the new ones.
        let mut img = view.known.clone();
        for (i, p) in img.pixels.iter_mut().enumerate() {
            if view.keep[i] < 0.5 || reference {
                let (y, x) = (i / w, i % w);
                *p = [0, 1, 2].map(|k| (v[k][y][x] * 0.5 + 0.5).clamp(0.0, 1.0)).into_iter().chain([1.0]).collect::<Vec<_>>().try_into().unwrap_or([1.0; 4]);
            }
        }
        Ok(img)
    }
}
