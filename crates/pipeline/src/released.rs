//! The released Material Anything weights (diffusers folders, SD-2.1-based latent models)
//! behind the same traits as the compact models: the estimator and refiner pipelines of the
//! reference (official-pipeline.md §2–§3) — VAE-encoded conditions, the DDPM sampler with
//! x₀-space known-region blending, VAE decoding of the three heads.

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use matany_mesh::rng::Rng;
use matany_models::folder::{DiffusionModel, ModelFolder};
use matany_models::scheduler::{self, Ddim, Ddpm, Denoiser, Known, Sampler, SamplerKind, SchedulerConfig};
use matany_render::Image;

use crate::error::PipelineError;
use crate::model::{MaterialEstimator, MaterialMaps, UvRefiner, ViewCondition, maps_from, normals, signed_planes};

/// How a pipeline samples, as the reference loads each one.
#[derive(Clone, Debug)]
struct Sampling {
    kind: SamplerKind,
    config: SchedulerConfig,
    /// Known latents are blended in x₀ space at every step (the estimator).
    blend: bool,
}

impl Sampling {
    /// The estimator: lib/diffusion_helper.py:53 replaces whatever scheduler the folder names
    /// with the project's DDPM (models/scheduling_ddpm.py) read from the same config file,
    /// after the pipeline's load-time rewrites ran, so the file's values hold verbatim —
    /// `clip_sample` included — and the known region is blended at every step.
    fn estimator(config: &SchedulerConfig) -> Self {
        Sampling { kind: SamplerKind::Ddpm, config: config.clone(), blend: true }
    }

    /// The refiner: the class the folder names (lib/diffusion_helper.py:60-65 keeps it), with
    /// the UV pipeline's rewrites (`steps_offset` 1, `clip_sample` false) applied.
    fn refiner(config: &SchedulerConfig, folder: &ModelFolder) -> Result<Self, PipelineError> {
        let named = folder.components.get("scheduler").map(|(_, class)| class.as_str());
        let kind = config.sampler(named).map_err(|m| PipelineError::Model(format!("{}: {m}", folder.root.display())))?;
        Ok(Sampling { kind, config: config.with_pipeline_rewrites(), blend: false })
    }

    /// What a report says of it.
    fn describe(&self) -> String {
        let c = &self.config;
        format!(
            "{} ({}, {} spacing, steps_offset {}, clip_sample {}{}{})",
            self.kind.class(),
            c.prediction_type.name(),
            c.timestep_spacing.name(),
            c.steps_offset,
            c.clip_sample,
            if self.kind == SamplerKind::Ddpm { format!(", {}", c.variance_type.name()) } else { String::new() },
            if self.blend { ", known region blended in x₀ at every step" } else { "" }
        )
    }
}

/// A loaded pipeline folder and what every call shares.
struct Latent {
    model: DiffusionModel,
    sampling: Sampling,
    /// The empty prompt's context (both reference pipelines run with `''`, guidance off).
    context: Tensor,
    /// Image pixels per latent pixel.
    factor: usize,
    device: Device,
    /// The weights' dtype: inputs are cast to it, outputs back to f32.
    dtype: DType,
    id: String,
}

impl Latent {
    fn load(root: &Path, dtype: DType, device: &Device, refiner: bool) -> Result<Self, PipelineError> {
        let folder = ModelFolder::open(root)?;
        let model = DiffusionModel::load(&folder, dtype, device)?;
        let sampling = if refiner { Sampling::refiner(&model.scheduler, &folder)? } else { Sampling::estimator(&model.scheduler) };
        // Fail at load, not after the first view's minutes of work.
        if sampling.kind == SamplerKind::Ddpm {
            Ddpm::new(&sampling.config, 1).map_err(|e| PipelineError::Model(format!("{}: {e}", root.display())))?;
        }
        let (Some(text), Some(tokenizer)) = (&model.text_encoder, &model.tokenizer) else {
            return Err(PipelineError::Model(format!("{}: needs text_encoder/ and tokenizer/", root.display())));
        };
        let ids = tokenizer.encode("")?;
        let n = ids.len();
        let context = text.forward(&Tensor::from_vec(ids, (1, n), device)?)?;
        let factor = 1 << model.vae.config.block_out_channels.len().saturating_sub(1);
        Ok(Latent { model, sampling, context, factor, device: device.clone(), dtype, id: root.display().to_string() })
    }

    /// Images in [0, 1] → their latents (posterior mean × scaling factor), concatenated
    /// along channels: [1, 4·n, h, w].
    fn encode(&self, images: &[&Image]) -> Result<Tensor, PipelineError> {
        let (w, h) = (images[0].width as usize, images[0].height as usize);
        if w % self.factor != 0 || h % self.factor != 0 {
            return Err(PipelineError::Invalid(format!("{}: image size {w}×{h} is not a multiple of {}", self.id, self.factor)));
        }
        let batch = signed_planes(images, &self.device)?.reshape((images.len(), 3, h, w)).and_then(|t| t.to_dtype(self.dtype))?;
        let lat = self.model.vae.encode(&batch)?;
        let (n, c, lh, lw) = lat.dims4()?;
        lat.reshape((1, n * c, lh, lw)).map_err(PipelineError::from)
    }

    /// Latents [1, 12, h, w] → the three maps through the VAE decoder.
    fn decode(&self, latents: &Tensor) -> Result<MaterialMaps, PipelineError> {
        let (_, c, h, w) = latents.dims4()?;
        let scaled = (latents / self.model.vae.config.scaling_factor)?.reshape((3, c / 3, h, w))?;
        let images = self.model.vae.decode(&scaled).and_then(|t| Ok(t.to_dtype(DType::F32)?))?;
        let (_, _, ih, iw) = images.dims4()?;
        maps_from(&images.reshape((1, 9, ih, iw))?)
    }

    /// A per-pixel mask → latent resolution, NEAREST as the reference's PIL resize: each latent
    /// pixel takes its block's centre pixel (f·x + f/2, f·y + f/2).
    fn mask_latent(&self, values: &[f32], w: usize, h: usize) -> Result<Tensor, PipelineError> {
        let v = centre_samples(values, w, h, self.factor);
        let (lw, lh) = (w / self.factor, h / self.factor);
        Tensor::from_vec(v, (1, 1, lh, lw), &self.device).and_then(|t| t.to_dtype(self.dtype)).map_err(PipelineError::from)
    }

    /// The reference's sampling loop, `cond` appended at every step: the estimator's DDPM with
    /// x₀ blending of the known region, or the refiner's scheduler class without blending.
    fn sample(&self, cond: &Tensor, steps: usize, blend: Option<(&Tensor, &Tensor)>, rng: &mut Rng) -> Result<Tensor, PipelineError> {
        let known = blend.filter(|_| self.sampling.blend).map(|(init, mask)| Known::X0 { init, mask });
        let (_, _, h, w) = cond.dims4()?;
        let mut noise = || Ok(normals(rng, (1, 12, h, w), &self.device, self.dtype)?);
        let scheduler = &self.sampling.config;
        let sampler = match self.sampling.kind {
            SamplerKind::Ddpm => Sampler::Ddpm(Ddpm::new(scheduler, steps.max(1))?),
            SamplerKind::Ddim => Sampler::Ddim(Ddim::new(scheduler, steps.max(1))?),
        };
        let denoiser = LatentDenoiser { latent: self, cond };
        let x = noise()?;
        Ok(scheduler::sample(&denoiser, &sampler, x, known, &mut noise)?)
    }
}

/// A released U-Net with its conditioning latents and the empty prompt bound.
struct LatentDenoiser<'a> {
    latent: &'a Latent,
    cond: &'a Tensor,
}

impl Denoiser for LatentDenoiser<'_> {
    fn predict(&self, x: &Tensor, t: usize) -> matany_models::Result<Tensor> {
        let input = Tensor::cat(&[x, self.cond], 1)?;
        let tt = Tensor::new(&[t as f32], &self.latent.device)?;
        self.latent.model.unet.forward(&input, &tt, &self.latent.context)
    }
}

/// PIL's NEAREST downscale by an integer `factor`: the centre pixel of every block.
pub fn centre_samples(values: &[f32], w: usize, h: usize, factor: usize) -> Vec<f32> {
    let (lw, lh) = (w / factor, h / factor);
    let half = factor / 2;
    (0..lh * lw).map(|i| values[((i / lw) * factor + half) * w + (i % lw) * factor + half]).collect()
}

/// The released material estimator (`xanderhuang/material_estimator` or a folder like it).
pub struct LatentEstimator {
    latent: Latent,
    size: u32,
}

impl LatentEstimator {
    /// Loads a diffusers folder; views are rendered at `size`² (the reference: 768).
    pub fn load(root: &Path, size: u32, dtype: DType, device: &Device) -> Result<Self, PipelineError> {
        let latent = Latent::load(root, dtype, device, false)?;
        if latent.model.unet.sample_channels() != 21 {
            return Err(PipelineError::Model(format!(
                "{}: the U-Net takes {} channels, an estimator takes 21 (12 noisy + image, normal, mask)",
                root.display(),
                latent.model.unet.sample_channels()
            )));
        }
        let f = latent.factor as u32;
        Ok(Self { size: size.div_ceil(f) * f, latent })
    }
}

impl LatentEstimator {
    /// What the U-Net reads after its 12 noisy channels, as `estimate` builds it: channels
    /// 0..4 the image's latent and 4..8 the normal map's (VAE posterior means × scaling
    /// factor), 8 the confidence mask in [−1, 1] (1 where the lighting is trusted: known or
    /// realistic; −1 where the view is new), each latent pixel its block's centre; and the
    /// known region's latents (albedo, rm, bump: 12 channels) with their latent mask.
    pub fn condition(&self, view: &ViewCondition<'_>) -> Result<(Tensor, Option<(Tensor, Tensor)>), PipelineError> {
        let (w, h) = (view.image.width as usize, view.image.height as usize);
        let l = &self.latent;
        let mask = l.mask_latent(view.confidence, w, h)?.affine(2.0, -1.0)?;
        let cond = Tensor::cat(&[&l.encode(&[view.image, view.normal])?, &mask], 1)?;
        let blend = match view.known {
            Some((maps, keep)) => Some((l.encode(&maps.as_array())?, l.mask_latent(keep, w, h)?)),
            None => None,
        };
        Ok((cond, blend))
    }
}

impl MaterialEstimator for LatentEstimator {
    fn id(&self) -> String {
        self.latent.id.clone()
    }

    fn view_size(&self) -> u32 {
        self.size
    }

    fn sampler(&self) -> Option<String> {
        Some(self.latent.sampling.describe())
    }

    fn estimate(&self, view: &ViewCondition<'_>, steps: usize, rng: &mut Rng) -> Result<MaterialMaps, PipelineError> {
        let w = view.image.width as usize;
        let l = &self.latent;
        let (cond, blend) = self.condition(view)?;
        let x = l.sample(&cond, steps, blend.as_ref().map(|(a, b)| (a, b)), rng)?;
        let mut maps = l.decode(&x)?;
        for img in [&mut maps.albedo, &mut maps.rm, &mut maps.bump] {
            if img.width as usize != w {
                return Err(PipelineError::Runtime(format!("{}: decoded {}² for a {w}² view", l.id, img.width)));
            }
        }
        Ok(maps)
    }
}

/// The released UV refiner (`xanderhuang/material_refiner` or a folder like it).
pub struct LatentRefiner {
    latent: Latent,
}

impl LatentRefiner {
    /// Loads a diffusers folder.
    pub fn load(root: &Path, dtype: DType, device: &Device) -> Result<Self, PipelineError> {
        let latent = Latent::load(root, dtype, device, true)?;
        if latent.model.unet.sample_channels() != 28 {
            return Err(PipelineError::Model(format!(
                "{}: the U-Net takes {} channels, a refiner takes 28 (12 noisy + CCM and three maps)",
                root.display(),
                latent.model.unet.sample_channels()
            )));
        }
        Ok(Self { latent })
    }
}

impl LatentRefiner {
    /// What the U-Net reads after its 12 noisy channels, as `refine` builds it: the latents
    /// (posterior mean × scaling factor) of the CCM (channels 0..4), then the coarse albedo
    /// (4..8), roughness-metallic (8..12) and bump (12..16) maps.
    pub fn condition(&self, coarse: &MaterialMaps, ccm: &Image) -> Result<Tensor, PipelineError> {
        self.latent.encode(&[ccm, &coarse.albedo, &coarse.rm, &coarse.bump])
    }
}

impl UvRefiner for LatentRefiner {
    fn id(&self) -> String {
        self.latent.id.clone()
    }

    fn sampler(&self) -> Option<String> {
        Some(self.latent.sampling.describe())
    }

    fn refine(&self, coarse: &MaterialMaps, ccm: &Image, steps: usize, rng: &mut Rng) -> Result<MaterialMaps, PipelineError> {
        let x = self.latent.sample(&self.condition(coarse, ccm)?, steps, None, rng)?;
        self.latent.decode(&x)
    }
}
