//! DDIM (Song et al. 2021) with η = 0, as diffusers' DDIMScheduler.

use candle_core::Tensor;

use super::{Prediction, SchedulerConfig, predict_x0};
use crate::error::{ModelsError, Result};

/// A deterministic DDIM sampler.
#[derive(Debug, Clone)]
pub struct Ddim {
    config: SchedulerConfig,
    alphas_cumprod: Vec<f64>,
    final_alpha_cumprod: f64,
    /// Inference timesteps, largest first.
    pub timesteps: Vec<usize>,
    prediction: Prediction,
    steps: usize,
    /// Each step goes to the next timestep of the list (ldm's sampler) rather than to
    /// t − n/steps (diffusers').
    listed_prev: bool,
}

impl Ddim {
    /// Prepares `steps` inference steps.
    pub fn new(config: &SchedulerConfig, steps: usize) -> Result<Self> {
        let err = |m: String| ModelsError::Invalid(m);
        let alphas_cumprod = config.alphas_cumprod().map_err(err)?;
        let final_alpha_cumprod = if config.set_alpha_to_one { 1.0 } else { alphas_cumprod[0] };
        Ok(Self { timesteps: config.timesteps(steps).map_err(err)?, prediction: config.prediction().map_err(err)?, config: config.clone(), alphas_cumprod, final_alpha_cumprod, steps, listed_prev: false })
    }

    /// The sampler of the reference's ControlNet code (ldm's DDIMSampler as patched there,
    /// models/ControlNet/ldm/modules/diffusionmodules/util.py `make_ddim_timesteps` and
    /// ldm/models/diffusion/ddim.py `make_schedule`): timesteps 1 + [0, n−2−(k−1)c, …, n−2−c,
    /// n−2] with c = n / steps — for 50 steps the 51 values 999, 979, …, 19, 1 — truncated to
    /// the smallest ⌊steps · strength⌋ + 1 (SDEdit strength), each step going to the next
    /// listed timestep and the last to ᾱ₀; no clipping.
    pub fn ldm(config: &SchedulerConfig, steps: usize, strength: f64) -> Result<Self> {
        let err = |m: String| ModelsError::Invalid(m);
        let n = config.num_train_timesteps;
        if steps == 0 || steps > n || n < 2 || !(0.0..=1.0).contains(&strength) {
            return Err(err(format!("{steps} ldm DDIM steps at strength {strength} for {n} training timesteps")));
        }
        let c = n / steps;
        // range(n − 2, 0, −c) + [0], reversed, + 1.
        let mut listed: Vec<usize> = (0..).map(|k| (n - 2) as i64 - k * c as i64).take_while(|&t| t > 0).map(|t| t as usize).collect();
        listed.push(0);
        let mut ascending: Vec<usize> = listed.into_iter().rev().map(|t| t + 1).collect();
        ascending.truncate((steps as f64 * strength) as usize + 1);
        let alphas_cumprod = config.alphas_cumprod().map_err(err)?;
        let final_alpha_cumprod = alphas_cumprod[0];
        let config = SchedulerConfig { clip_sample: false, ..config.clone() };
        Ok(Self { timesteps: ascending.into_iter().rev().collect(), prediction: config.prediction().map_err(err)?, config, alphas_cumprod, final_alpha_cumprod, steps, listed_prev: true })
    }

    /// ᾱ at timestep `t`.
    pub fn alpha_cumprod(&self, t: usize) -> f64 {
        self.alphas_cumprod[t.min(self.alphas_cumprod.len() - 1)]
    }

    /// `q(x_t | x₀)`: √ᾱ_t x₀ + √(1−ᾱ_t) ε (used for RePaint-style blending of known regions).
    pub fn add_noise(&self, x0: &Tensor, noise: &Tensor, t: usize) -> Result<Tensor> {
        let abar = self.alpha_cumprod(t);
        Ok(((x0 * abar.sqrt())? + (noise * (1.0 - abar).sqrt())?)?)
    }

    /// x_{t−Δ} = √ᾱ_prev x₀ + √(1 − ᾱ_prev) ε̂ with ε̂ and x₀ from the prediction.
    pub fn step(&self, model_output: &Tensor, t: usize, sample: &Tensor) -> Result<Tensor> {
        let n = self.config.num_train_timesteps;
        if t >= n {
            return Err(ModelsError::Invalid(format!("timestep {t} out of range")));
        }
        let prev = match self.timesteps.iter().position(|&s| s == t) {
            Some(k) if self.listed_prev => self.timesteps.get(k + 1).map_or(-1, |&p| p as i64),
            _ => t as i64 - (n / self.steps) as i64,
        };
        let abar = self.alphas_cumprod[t];
        let abar_prev = if prev >= 0 { self.alphas_cumprod[prev as usize] } else { self.final_alpha_cumprod };
        let mut x0 = predict_x0(self.prediction, model_output, sample, abar)?;
        let eps = match self.prediction {
            Prediction::Epsilon => model_output.clone(),
            Prediction::V => ((model_output * abar.sqrt())? + (sample * (1.0 - abar).sqrt())?)?,
            Prediction::Sample => ((sample - (&x0 * abar.sqrt())?)? / (1.0 - abar).sqrt())?,
        };
        if self.config.clip_sample {
            let r = self.config.clip_sample_range;
            x0 = x0.clamp(-r, r)?;
        }
        Ok(((x0 * abar_prev.sqrt())? + (eps * (1.0 - abar_prev).sqrt())?)?)
    }
}
