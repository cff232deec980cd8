//! The two diffusion models the pipeline drives, behind traits so that the compact models and
//! the released weights are interchangeable: a per-view material estimator and a UV refiner.
//!
//! Images cross this boundary as the pipeline keeps them: [`Image`]s with values in [0, 1] —
//! albedo and input images sRGB-encoded, roughness-metallic packed (R = 1, G = roughness,
//! B = metallic), bump and normals as (n + 1)/2. Models map them to their own ranges.

use candle_core::{Device, Tensor};
use matany_mesh::rng::Rng;
use matany_models::compact::{CompactModel, Role};
use matany_render::Image;

use crate::PipelineError;

/// The three material maps of one view (or one UV atlas).
#[derive(Clone, Debug)]
pub struct MaterialMaps {
    /// sRGB albedo.
    pub albedo: Image,
    /// R = 1, G = roughness, B = metallic.
    pub rm: Image,
    /// Tangent-space normal, (n + 1)/2.
    pub bump: Image,
}

impl MaterialMaps {
    /// The maps in head order: albedo, rm, bump.
    pub fn as_array(&self) -> [&Image; 3] {
        [&self.albedo, &self.rm, &self.bump]
    }
}

/// What the estimator sees of one view.
pub struct ViewCondition<'a> {
    /// The input image (lit render, albedo render or clay shading), sRGB in [0, 1].
    pub image: &'a Image,
    /// Camera-space normals, (n + 1)/2.
    pub normal: &'a Image,
    /// Per pixel illumination confidence in [0, 1].
    pub confidence: &'a [f32],
    /// Materials already known in this view (projected from UV space) and the mask (1 =
    /// keep) that blends them into every denoising step, as the reference does.
    pub known: Option<(&'a MaterialMaps, &'a [f32])>,
    /// The text prompt.
    pub prompt: &'a str,
    /// Whether the materials come from the prompt alone (texture-less input without a coarse
    /// texture) rather than being estimated from the image.
    pub from_prompt: bool,
}

/// A per-view material estimator.
pub trait MaterialEstimator {
    /// A stable identifier for reports (model name and version or path).
    fn id(&self) -> String;
    /// The image size it works at (views are rendered at this size).
    fn view_size(&self) -> u32;
    /// Estimates the view's materials with `steps` denoising steps; every random number comes
    /// from `rng`.
    fn estimate(&self, view: &ViewCondition<'_>, steps: usize, rng: &mut Rng) -> Result<MaterialMaps, PipelineError>;
    /// Steps when the caller does not choose: `from_prompt` when materials are generated
    /// from the prompt alone (texture-less input without a coarse texture).
    fn default_steps(&self, from_prompt: bool) -> usize {
        let _ = from_prompt;
        10
    }
}

/// A UV-space refiner: coarse maps with holes (zero where unknown) and the CCM → full maps.
pub trait UvRefiner {
    /// A stable identifier for reports.
    fn id(&self) -> String;
    /// Refines maps of one size (any multiple of 8).
    fn refine(&self, coarse: &MaterialMaps, ccm: &Image, steps: usize, rng: &mut Rng) -> Result<MaterialMaps, PipelineError>;
}

pub(crate) fn ml(e: impl std::fmt::Display) -> PipelineError {
    PipelineError::Model(e.to_string())
}

/// Planes of `images` (RGB each) as a signed [1, 3·n, H, W] tensor.
pub(crate) fn signed_planes(images: &[&Image], device: &Device) -> Result<Tensor, PipelineError> {
    let (w, h) = (images[0].width as usize, images[0].height as usize);
    let mut v = Vec::with_capacity(images.len() * 3 * w * h);
    for img in images {
        for k in 0..3 {
            v.extend(img.pixels.iter().map(|p| p[k] * 2.0 - 1.0));
        }
    }
    Tensor::from_vec(v, (1, images.len() * 3, h, w), device).map_err(ml)
}

fn signed_plane(values: &[f32], w: usize, h: usize, device: &Device) -> Result<Tensor, PipelineError> {
    Tensor::from_vec(values.iter().map(|c| c * 2.0 - 1.0).collect::<Vec<f32>>(), (1, 1, h, w), device).map_err(ml)
}

/// x₀ [1, 9, H, W] in [−1, 1] → three maps (alpha 1).
pub(crate) fn maps_from(x0: &Tensor) -> Result<MaterialMaps, PipelineError> {
    let v = x0.squeeze(0).map_err(ml)?.to_vec3::<f32>().map_err(ml)?;
    let (h, w) = (v[0].len(), v[0][0].len());
    let map = |c: usize| {
        let mut img = Image::new(w as u32, h as u32, [0.0, 0.0, 0.0, 1.0]);
        for y in 0..h {
            for x in 0..w {
                img.pixels[y * w + x] = [0, 1, 2].map(|k| (v[c + k][y][x] * 0.5 + 0.5).clamp(0.0, 1.0)).into_iter().chain([1.0]).collect::<Vec<_>>().try_into().unwrap_or([0.0; 4]);
            }
        }
        img
    };
    let mut rm = map(3);
    // The R channel of rm is 1 by convention; the model's guess there carries nothing.
    for p in &mut rm.pixels {
        p[0] = 1.0;
    }
    Ok(MaterialMaps { albedo: map(0), rm, bump: map(6) })
}

/// Standard normal noise of `shape` from the caller's generator.
pub(crate) fn noise(rng: &mut Rng, shape: (usize, usize, usize, usize), device: &Device) -> Result<Tensor, PipelineError> {
    let n = shape.0 * shape.1 * shape.2 * shape.3;
    Tensor::from_vec((0..n).map(|_| rng.normal()).collect::<Vec<f32>>(), shape, device).map_err(ml)
}

/// The compact estimator: pixel space, (image, normal, confidence) conditioning, word prompts.
pub struct CompactEstimator {
    model: CompactModel,
    id: String,
    /// The weights for generating from a prompt, when they differ from the estimating ones.
    prompt_model: Option<(CompactModel, String)>,
    device: Device,
}

impl CompactEstimator {
    /// Wraps a loaded compact estimator; `id` names it in reports.
    pub fn new(model: CompactModel, id: String) -> Result<Self, PipelineError> {
        if model.role != Role::Estimator {
            return Err(PipelineError::Model(format!("{id}: not an estimator")));
        }
        Ok(Self { model, id, prompt_model: None, device: Device::Cpu })
    }

    /// Generates from prompts with `model` (another checkpoint of the estimator) instead.
    pub fn with_prompt_model(mut self, model: CompactModel, id: String) -> Result<Self, PipelineError> {
        if model.role != Role::Estimator {
            return Err(PipelineError::Model(format!("{id}: not an estimator")));
        }
        self.prompt_model = Some((model, id));
        Ok(self)
    }
}

impl MaterialEstimator for CompactEstimator {
    fn id(&self) -> String {
        match &self.prompt_model {
            Some((_, p)) => format!("{} (prompt mode: {p})", self.id),
            None => self.id.clone(),
        }
    }

    fn view_size(&self) -> u32 {
        64
    }

    fn default_steps(&self, from_prompt: bool) -> usize {
        if from_prompt { matany_models::compact::GENERATION_STEPS } else { matany_models::compact::ESTIMATION_STEPS }
    }

    fn estimate(&self, view: &ViewCondition<'_>, steps: usize, rng: &mut Rng) -> Result<MaterialMaps, PipelineError> {
        let (w, h) = (view.image.width as usize, view.image.height as usize);
        let d = &self.device;
        let cond = Tensor::cat(&[signed_planes(&[view.image, view.normal], d)?, signed_plane(view.confidence, w, h, d)?], 1).map_err(ml)?;
        let model = match (&self.prompt_model, view.from_prompt) {
            (Some((m, _)), true) => m,
            _ => &self.model,
        };
        let context = model.encode_prompts(&[view.prompt], d).map_err(ml)?;
        let known = match view.known {
            Some((maps, mask)) => Some((signed_planes(&maps.as_array(), d)?, Tensor::from_vec(mask.to_vec(), (1, 1, h, w), d).map_err(ml)?)),
            None => None,
        };
        let x0 = model.sample(&cond, &context, &noise(rng, (1, 9, h, w), d)?, steps, known.as_ref().map(|(a, b)| (a, b))).map_err(ml)?;
        maps_from(&x0)
    }
}

/// The compact refiner: pixel space, conditioned on [CCM, albedo, rm, bump].
pub struct CompactRefiner {
    model: CompactModel,
    id: String,
    device: Device,
}

impl CompactRefiner {
    /// Wraps a loaded compact refiner.
    pub fn new(model: CompactModel, id: String) -> Result<Self, PipelineError> {
        if model.role != Role::Refiner {
            return Err(PipelineError::Model(format!("{id}: not a refiner")));
        }
        Ok(Self { model, id, device: Device::Cpu })
    }
}

impl UvRefiner for CompactRefiner {
    fn id(&self) -> String {
        self.id.clone()
    }

    fn refine(&self, coarse: &MaterialMaps, ccm: &Image, steps: usize, rng: &mut Rng) -> Result<MaterialMaps, PipelineError> {
        let (w, h) = (ccm.width as usize, ccm.height as usize);
        let d = &self.device;
        let cond = signed_planes(&[ccm, &coarse.albedo, &coarse.rm, &coarse.bump], d)?;
        let context = self.model.encode_prompts(&[""], d).map_err(ml)?;
        let x0 = self.model.sample(&cond, &context, &noise(rng, (1, 9, h, w), d)?, steps, None).map_err(ml)?;
        maps_from(&x0)
    }
}
