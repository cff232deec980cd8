//! DDIM (Song et al. 2021) with η = 0, as diffusers' DDIMScheduler.

use candle_core::Tensor;

use super::{Prediction, SchedulerConfig, blend_x0, predict_x0};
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
    /// ε̂ is re-derived from the clipped (and blended) x₀ (diffusers'
    /// `use_clipped_model_output`), so that a known region replaced in x₀ moves the sample
    /// toward it rather than only toward the network's own guess.
    clipped_model_output: bool,
}

impl Ddim {
    /// Prepares `steps` inference steps.
    pub fn new(config: &SchedulerConfig, steps: usize) -> Result<Self> {
        let err = |m: String| ModelsError::Invalid(m);
        let alphas_cumprod = config.alphas_cumprod().map_err(err)?;
        let final_alpha_cumprod = if config.set_alpha_to_one { 1.0 } else { alphas_cumprod[0] };
        Ok(Self {
            timesteps: config.timesteps(steps).map_err(err)?,
            prediction: config.prediction_type,
            config: config.clone(),
            alphas_cumprod,
            final_alpha_cumprod,
            steps,
            listed_prev: false,
            clipped_model_output: false,
        })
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
        Ok(Self {
            timesteps: ascending.into_iter().rev().collect(),
            prediction: config.prediction_type,
            config,
            alphas_cumprod,
            final_alpha_cumprod,
            steps,
            listed_prev: true,
            clipped_model_output: false,
        })
    }

    /// The compact models' sampler: x₀ clamped to [−1, 1] (their data range, whatever the
    /// config says), ε̂ re-derived from the clamped and blended x₀, each step to the next
    /// listed timestep. With `set_alpha_to_one` the last step returns that x₀ itself.
    pub fn compact(config: &SchedulerConfig, steps: usize) -> Result<Self> {
        let clamped = SchedulerConfig { clip_sample: true, clip_sample_range: 1.0, ..config.clone() };
        Ok(Self { listed_prev: true, clipped_model_output: true, ..Self::new(&clamped, steps)? })
    }

    /// The timestep a step from `t` lands on; None for the final ᾱ (1 or ᾱ₀).
    pub fn prev_timestep(&self, t: usize) -> Option<usize> {
        let prev = match self.timesteps.iter().position(|&s| s == t) {
            Some(k) if self.listed_prev => self.timesteps.get(k + 1).map_or(-1, |&p| p as i64),
            _ => t as i64 - (self.config.num_train_timesteps / self.steps) as i64,
        };
        (prev >= 0).then_some(prev as usize)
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
        self.step_blended(model_output, t, sample, None)
    }

    /// [`Ddim::step`] with x₀ ← x₀ (1 − m) + m · init after clipping where `blend` = (init, m).
    pub fn step_blended(&self, model_output: &Tensor, t: usize, sample: &Tensor, blend: Option<(&Tensor, &Tensor)>) -> Result<Tensor> {
        if t >= self.config.num_train_timesteps {
            return Err(ModelsError::Invalid(format!("timestep {t} out of range")));
        }
        let abar = self.alphas_cumprod[t];
        let abar_prev = self.prev_timestep(t).map_or(self.final_alpha_cumprod, |p| self.alphas_cumprod[p]);
        let mut x0 = predict_x0(self.prediction, model_output, sample, abar)?;
        let model_eps = match self.prediction {
            _ if self.clipped_model_output => None,
            Prediction::Epsilon => Some(model_output.clone()),
            Prediction::V => Some(((model_output * abar.sqrt())? + (sample * (1.0 - abar).sqrt())?)?),
            Prediction::Sample => Some(((sample - (&x0 * abar.sqrt())?)? / (1.0 - abar).sqrt())?),
        };
        if self.config.clip_sample {
            let r = self.config.clip_sample_range;
            x0 = x0.clamp(-r, r)?;
        }
        if let Some((init, mask)) = blend {
            x0 = blend_x0(&x0, init, mask)?;
        }
        let eps = match model_eps {
            Some(eps) => eps,
            None => ((sample - (&x0 * abar.sqrt())?)? / (1.0 - abar).sqrt().max(1e-6))?,
        };
        Ok(((x0 * abar_prev.sqrt())? + (eps * (1.0 - abar_prev).sqrt())?)?)
    }
}
