//! The one sampling loop every diffusion model here runs: a [`Denoiser`] (the network with its
//! conditions) stepped by a [`Sampler`] (DDPM or DDIM) from an initial sample, with the known
//! region held either in x₀ space inside each step (the reference's estimator, the compact
//! models) or RePaint-style after it (the coarse texture's in-painting).

use candle_core::Tensor;

use super::{Ddim, Ddpm};
use crate::error::Result;

/// A network with its conditions bound: the model output (what the scheduler's
/// `prediction_type` names) for the noisy sample `x` at timestep `t`.
pub trait Denoiser {
    /// One network evaluation.
    fn predict(&self, x: &Tensor, t: usize) -> Result<Tensor>;
}

/// The two samplers.
#[derive(Debug, Clone)]
pub enum Sampler {
    /// Ancestral: fresh noise at every step.
    Ddpm(Ddpm),
    /// Deterministic (η = 0).
    Ddim(Ddim),
}

impl Sampler {
    /// Inference timesteps, largest first.
    pub fn timesteps(&self) -> &[usize] {
        match self {
            Sampler::Ddpm(s) => &s.timesteps,
            Sampler::Ddim(s) => &s.timesteps,
        }
    }
}

/// Which noise level RePaint re-noises the known region to after a step from `t`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Renoise {
    /// The level the step reached (diffusers' t − n/steps; level 0 is still noised).
    Reached,
    /// t − 1, and the clean known latents at 0 (ldm's DDIM sampler as the reference's
    /// ControlNet code patches it, ddim.py:182-185).
    OneBelow,
}

/// A region whose content is known.
#[derive(Debug, Clone, Copy)]
pub enum Known<'a> {
    /// x₀ ← x₀ (1 − m) + m · init inside every step, before the posterior (DDPM) or the
    /// DDIM update (official-pipeline.md §2).
    X0 {
        /// The known x₀.
        init: &'a Tensor,
        /// 1 where known (broadcast over channels).
        mask: &'a Tensor,
    },
    /// x ← x (1 − m) + m · q(init, level) after every step (RePaint).
    Repaint {
        /// The known x₀.
        init: &'a Tensor,
        /// 1 where known.
        mask: &'a Tensor,
        /// The level the known region is noised to.
        level: Renoise,
    },
}

/// Runs `sampler` from `x` (the initial sample): each step one `denoiser` call; `noise` draws
/// every random tensor (DDPM's per-step noise, RePaint's re-noising) in a fixed order from the
/// caller's seeded generator. Returns the final sample (for DDIM with ᾱ_final = 1, x₀).
pub fn sample(
    denoiser: &dyn Denoiser,
    sampler: &Sampler,
    mut x: Tensor,
    known: Option<Known<'_>>,
    noise: &mut dyn FnMut() -> Result<Tensor>,
) -> Result<Tensor> {
    let blend = match known {
        Some(Known::X0 { init, mask }) => Some((init, mask)),
        _ => None,
    };
    for &t in sampler.timesteps() {
        let out = denoiser.predict(&x, t)?;
        x = match sampler {
            Sampler::Ddpm(s) => {
                let z = noise()?;
                s.step(&out, t, &x, Some(&z), blend)?
            }
            Sampler::Ddim(s) => s.step_blended(&out, t, &x, blend)?,
        };
        if let Some(Known::Repaint { init, mask, level }) = known {
            let Sampler::Ddim(ddim) = sampler else {
                return Err(crate::ModelsError::Invalid("RePaint blending runs with DDIM".into()));
            };
            let to = match level {
                Renoise::Reached => ddim.prev_timestep(t),
                Renoise::OneBelow => t.checked_sub(1).filter(|&p| p > 0),
            };
            let known_t = match to {
                Some(p) => ddim.add_noise(init, &noise()?, p)?,
                None => init.clone(),
            };
            x = super::blend_x0(&x, &known_t, mask)?;
        }
    }
    Ok(x)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::scheduler::SchedulerConfig;
    use candle_core::Device;

    /// A stand-in network: a fixed affine map of the sample, different per timestep, plus
    /// its mean, so that pixels see each other as a network's do.
    struct Affine;

    impl Denoiser for Affine {
        fn predict(&self, x: &Tensor, t: usize) -> Result<Tensor> {
            Ok(x.affine(0.3 + t as f64 * 1e-4, 0.05)?.broadcast_add(&(x.mean_all()? * 0.5)?)?)
        }
    }

    fn compact_config() -> SchedulerConfig {
        serde_json::from_value(crate::compact::scheduler_config()).unwrap()
    }

    /// The compact models' DDIM written out step by step from the formulas (v-prediction,
    /// x₀ = √ᾱ x − √(1−ᾱ) v clamped to ±1 and blended, ε̂ from that x₀, the next listed
    /// ᾱ, x₀ itself after the last step): the shared loop gives the same tensor.
    #[test]
    fn the_compact_sampler_is_ddim_with_clipped_model_output() {
        let d = Device::Cpu;
        let cfg = compact_config();
        let x_init = crate::seeded::randn(0f32, 1.0, (1, 3, 4, 4), &d).unwrap();
        let init = crate::seeded::randn(0f32, 0.5, (1, 3, 4, 4), &d).unwrap();
        let mask = Tensor::from_vec((0..16).map(|i| (i % 3 == 0) as u8 as f32).collect::<Vec<_>>(), (1, 1, 4, 4), &d).unwrap();
        for steps in [1, 4, 7] {
            let abar = cfg.alphas_cumprod().unwrap();
            let ts = cfg.timesteps(steps).unwrap();
            let mut x = x_init.clone();
            let mut x0 = x.clone();
            for (k, &t) in ts.iter().enumerate() {
                let v = Affine.predict(&x, t).unwrap();
                let a = abar[t];
                x0 = ((&x * a.sqrt()).unwrap() - (&v * (1.0 - a).sqrt()).unwrap()).unwrap().clamp(-1.0, 1.0).unwrap();
                x0 = (x0.broadcast_mul(&mask.affine(-1.0, 1.0).unwrap()).unwrap() + init.broadcast_mul(&mask).unwrap()).unwrap();
                let Some(&next) = ts.get(k + 1) else { break };
                let eps = ((&x - (&x0 * a.sqrt()).unwrap()).unwrap() / (1.0 - a).sqrt()).unwrap();
                x = ((&x0 * abar[next].sqrt()).unwrap() + (eps * (1.0 - abar[next]).sqrt()).unwrap()).unwrap();
            }
            let ddim = Ddim::compact(&cfg, steps).unwrap();
            let got = sample(&Affine, &Sampler::Ddim(ddim), x_init.clone(), Some(Known::X0 { init: &init, mask: &mask }), &mut || unreachable!()).unwrap();
            let diff = (got - &x0).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(diff < 1e-6, "{steps} steps: {diff}");
            // diffusers' DDIM (ε̂ from the model, no clamp) lands elsewhere once there is a
            // second step: the test tells them apart.
            if steps == 1 {
                continue;
            }
            let plain = sample(
                &Affine,
                &Sampler::Ddim(Ddim::new(&cfg, steps).unwrap()),
                x_init.clone(),
                Some(Known::X0 { init: &init, mask: &mask }),
                &mut || unreachable!(),
            )
            .unwrap();
            assert!((plain - &x0).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap() > 1e-3);
        }
    }

    /// RePaint ends on the clean known latents where the mask is 1 (both re-noising rules
    /// reach level "none" after the last step), draws one noise tensor per re-noised step,
    /// and leaves the rest to the sampler.
    #[test]
    fn repaint_keeps_the_known_region_and_draws_noise_per_renoised_step() {
        let d = Device::Cpu;
        let cfg: SchedulerConfig = serde_json::from_str(r#"{"beta_schedule": "scaled_linear", "beta_start": 0.00085, "beta_end": 0.012}"#).unwrap();
        let init = crate::seeded::randn(0f32, 1.0, (1, 4, 2, 2), &d).unwrap();
        let mask = Tensor::new(&[[[[1f32, 0.0], [0.0, 1.0]]]], &d).unwrap();
        for (sampler, level, draws) in [(Ddim::new(&cfg, 5).unwrap(), Renoise::Reached, 4), (Ddim::ldm(&cfg, 5, 1.0).unwrap(), Renoise::OneBelow, 5)] {
            let mut n = 0;
            let mut noise = || {
                n += 1;
                crate::seeded::randn(0f32, 1.0, (1, 4, 2, 2), &d).map_err(Into::into)
            };
            let x = Tensor::ones((1, 4, 2, 2), candle_core::DType::F32, &d).unwrap();
            let out = sample(&Affine, &Sampler::Ddim(sampler), x, Some(Known::Repaint { init: &init, mask: &mask, level }), &mut noise).unwrap();
            assert_eq!(n, draws, "{level:?}");
            let (o, i) = (out.flatten_all().unwrap().to_vec1::<f32>().unwrap(), init.flatten_all().unwrap().to_vec1::<f32>().unwrap());
            for c in 0..4 {
                assert_eq!((o[c * 4], o[c * 4 + 3]), (i[c * 4], i[c * 4 + 3]), "{level:?}");
                assert_ne!(o[c * 4 + 1], i[c * 4 + 1]);
            }
        }
    }
}
