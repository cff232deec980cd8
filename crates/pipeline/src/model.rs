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

use crate::error::PipelineError;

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

/// How much of an estimate to keep, per map: where an estimator's maps are no better than a
/// prior on real assets, the output is pulled toward the prior — a (James–Stein-style)
/// shrinkage m = prior + λ·(estimate − prior), with λ fitted by least squares on assets kept
/// out of training. λ = 0 gives the prior, λ = 1 the estimate as it is.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Shrinkage {
    /// Roughness where nothing is known.
    pub prior_roughness: f32,
    /// Metallic where nothing is known.
    pub prior_metallic: f32,
    /// λ of roughness.
    pub roughness: f32,
    /// λ of metallic.
    pub metallic: f32,
    /// Metallic estimates up to this value count as none: m = prior + λ·max(0, p − τ)/(1 − τ).
    /// An estimator that gives wood a little metal everywhere but metal parts a lot keeps
    /// the parts and loses the haze.
    #[serde(default)]
    pub metallic_threshold: f32,
    /// λ of the normal map's tilt (the prior is the flat normal).
    pub bump: f32,
}

impl Shrinkage {
    /// Keeps every estimate as it is.
    pub const NONE: Shrinkage = Shrinkage { prior_roughness: 0.5, prior_metallic: 0.0, roughness: 1.0, metallic: 1.0, metallic_threshold: 0.0, bump: 1.0 };

    /// The metallic value for estimate `p`.
    pub fn metal(&self, p: f32) -> f32 {
        if self.metallic == 1.0 && self.metallic_threshold == 0.0 {
            return p;
        }
        let tau = self.metallic_threshold.clamp(0.0, 0.99);
        (self.prior_metallic + self.metallic * ((p - tau).max(0.0) / (1.0 - tau) - self.prior_metallic)).clamp(0.0, 1.0)
    }

    /// Whether every estimate is replaced by the prior (nothing of the estimator is kept).
    pub fn is_prior_only(&self) -> bool {
        self.roughness == 0.0 && self.metallic == 0.0 && self.bump == 0.0
    }

    /// Shrinks `rm` (R = 1, G = roughness, B = metallic) and the tangent-space `bump` in place.
    pub fn apply(&self, rm: &mut Image, bump: &mut Image) {
        // λ = 1 keeps values bit for bit (prior + (v − prior) need not round to v).
        let pull = |prior: f32, lambda: f32, v: f32| if lambda == 1.0 { v } else { (prior + lambda * (v - prior)).clamp(0.0, 1.0) };
        for p in &mut rm.pixels {
            p[1] = pull(self.prior_roughness, self.roughness, p[1]);
            p[2] = self.metal(p[2]);
        }
        if self.bump == 1.0 {
            return;
        }
        for p in &mut bump.pixels {
            // t = flat + λ (t − flat), renormalised, in the (n + 1)/2 encoding.
            let t = [0, 1, 2].map(|k| 2.0 * p[k] - 1.0);
            let s = [self.bump * t[0], self.bump * t[1], 1.0 + self.bump * (t[2] - 1.0)];
            let len = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
            let n = if len > 1e-6 && s[2] > 0.0 { s.map(|c| c / len) } else { [0.0, 0.0, 1.0] };
            for k in 0..3 {
                p[k] = 0.5 * n[k] + 0.5;
            }
        }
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
    /// How far its estimates of textured inputs are pulled toward a prior.
    fn shrinkage(&self) -> Shrinkage {
        Shrinkage::NONE
    }
    /// The sampler it runs, for reports (None: not a diffusion sampler).
    fn sampler(&self) -> Option<String> {
        None
    }
}

/// A UV-space refiner: coarse maps with holes (zero where unknown) and the CCM → full maps.
pub trait UvRefiner {
    /// A stable identifier for reports.
    fn id(&self) -> String;
    /// Refines maps of one size (any multiple of 8).
    fn refine(&self, coarse: &MaterialMaps, ccm: &Image, steps: usize, rng: &mut Rng) -> Result<MaterialMaps, PipelineError>;
    /// The sampler it runs, for reports (None: not a diffusion sampler).
    fn sampler(&self) -> Option<String> {
        None
    }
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
    Tensor::from_vec(v, (1, images.len() * 3, h, w), device).map_err(PipelineError::from)
}

fn signed_plane(values: &[f32], w: usize, h: usize, device: &Device) -> Result<Tensor, PipelineError> {
    Tensor::from_vec(values.iter().map(|c| c * 2.0 - 1.0).collect::<Vec<f32>>(), (1, 1, h, w), device).map_err(PipelineError::from)
}

/// x₀ [1, 9, H, W] in [−1, 1] → three maps (alpha 1).
pub(crate) fn maps_from(x0: &Tensor) -> Result<MaterialMaps, PipelineError> {
    let v = x0.squeeze(0)?.to_vec3::<f32>()?;
    let (h, w) = (v[0].len(), v[0][0].len());
    let map = |c: usize| {
        let mut img = Image::new(w as u32, h as u32, [0.0, 0.0, 0.0, 1.0]);
        for y in 0..h {
            for x in 0..w {
                img.pixels[y * w + x] =
                    [0, 1, 2].map(|k| (v[c + k][y][x] * 0.5 + 0.5).clamp(0.0, 1.0)).into_iter().chain([1.0]).collect::<Vec<_>>().try_into().unwrap_or([0.0; 4]);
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
    Ok(normals(rng, shape, device, candle_core::DType::F32)?)
}

/// [`noise`] in the weights' dtype, as the samplers' noise draws want it.
pub(crate) fn normals(rng: &mut Rng, shape: (usize, usize, usize, usize), device: &Device, dtype: candle_core::DType) -> candle_core::Result<Tensor> {
    let n = shape.0 * shape.1 * shape.2 * shape.3;
    Tensor::from_vec(rng.normals(n), shape, device)?.to_dtype(dtype)
}

/// The compact estimator: pixel space, (image, normal, confidence) conditioning, word prompts.
pub struct CompactEstimator {
    model: CompactModel,
    id: String,
    /// The weights for generating from a prompt, when they differ from the estimating ones.
    prompt_model: Option<(CompactModel, String)>,
    shrinkage: Shrinkage,
    device: Device,
}

impl CompactEstimator {
    /// Wraps a loaded compact estimator; `id` names it in reports.
    pub fn new(model: CompactModel, id: String) -> Result<Self, PipelineError> {
        if model.role != Role::Estimator {
            return Err(PipelineError::Model(format!("{id}: not an estimator")));
        }
        Ok(Self { model, id, prompt_model: None, shrinkage: Shrinkage::NONE, device: Device::Cpu })
    }

    /// Pulls its estimates of textured inputs toward a prior by `shrinkage`.
    pub fn with_shrinkage(mut self, shrinkage: Shrinkage) -> Self {
        self.shrinkage = shrinkage;
        self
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

    fn shrinkage(&self) -> Shrinkage {
        self.shrinkage
    }

    fn default_steps(&self, from_prompt: bool) -> usize {
        if from_prompt { matany_models::compact::GENERATION_STEPS } else { matany_models::compact::ESTIMATION_STEPS }
    }

    fn estimate(&self, view: &ViewCondition<'_>, steps: usize, rng: &mut Rng) -> Result<MaterialMaps, PipelineError> {
        let (w, h) = (view.image.width as usize, view.image.height as usize);
        let d = &self.device;
        let cond = Tensor::cat(&[signed_planes(&[view.image, view.normal], d)?, signed_plane(view.confidence, w, h, d)?], 1)?;
        let model = match (&self.prompt_model, view.from_prompt) {
            (Some((m, _)), true) => m,
            _ => &self.model,
        };
        let context = model.encode_prompts(&[view.prompt], d)?;
        let known = match view.known {
            Some((maps, mask)) => Some((signed_planes(&maps.as_array(), d)?, Tensor::from_vec(mask.to_vec(), (1, 1, h, w), d)?)),
            None => None,
        };
        let x0 = model.sample(&cond, &context, &noise(rng, (1, 9, h, w), d)?, steps, known.as_ref().map(|(a, b)| (a, b)))?;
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
        let context = self.model.encode_prompts(&[""], d)?;
        let x0 = self.model.sample(&cond, &context, &noise(rng, (1, 9, h, w), d)?, steps, None)?;
        maps_from(&x0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_confidence_gives_the_prior_and_full_confidence_the_estimate() {
        let mut rm = Image::new(2, 1, [1.0, 0.9, 0.8, 1.0]);
        rm.pixels[1] = [1.0, 0.1, 0.3, 1.0];
        let tilted = [0.5 + 0.3, 0.5, 0.5 + 0.4, 1.0];
        let mut bump = Image::new(2, 1, tilted);
        let prior = Shrinkage { prior_roughness: 0.6, prior_metallic: 0.05, roughness: 0.0, metallic: 0.0, metallic_threshold: 0.0, bump: 0.0 };
        let (mut r0, mut b0) = (rm.clone(), bump.clone());
        prior.apply(&mut r0, &mut b0);
        for p in &r0.pixels {
            assert!((p[1] - 0.6).abs() < 1e-6 && (p[2] - 0.05).abs() < 1e-6, "{p:?}");
        }
        for p in &b0.pixels {
            assert!((p[0] - 0.5).abs() < 1e-6 && (p[1] - 0.5).abs() < 1e-6 && (p[2] - 1.0).abs() < 1e-6, "{p:?}");
        }
        let (mut r1, mut b1) = (rm.clone(), bump.clone());
        Shrinkage::NONE.apply(&mut r1, &mut b1);
        assert_eq!(r1.pixels, rm.pixels);
        for (p, q) in b1.pixels.iter().zip(&bump.pixels) {
            for k in 0..3 {
                assert!((p[k] - q[k]).abs() < 1e-6, "{p:?} vs {q:?}");
            }
        }
        // Half way: roughness half way to the prior.
        let half = Shrinkage { roughness: 0.5, ..prior };
        half.apply(&mut rm, &mut bump);
        assert!((rm.pixels[0][1] - 0.75).abs() < 1e-6 && (rm.pixels[1][1] - 0.35).abs() < 1e-6);
        // A threshold: haze below it goes, what is above keeps λ of its excess.
        let t = Shrinkage { metallic: 1.0, metallic_threshold: 0.3, prior_metallic: 0.0, ..prior };
        assert_eq!(t.metal(0.2), 0.0);
        assert!((t.metal(0.65) - 0.5).abs() < 1e-6 && (t.metal(1.0) - 1.0).abs() < 1e-6);
    }
}
