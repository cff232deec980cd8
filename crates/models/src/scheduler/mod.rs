//! Noise schedules and samplers, from diffusers' `scheduler_config.json`: the reference's DDPM
//! step with known-region blending in x₀ space (official-pipeline.md §2) and DDIM (η = 0),
//! with ε-, v- and sample-prediction, "leading", "trailing" and "linspace" spacing.

mod ddim;
mod ddpm;

use std::path::Path;

use candle_core::Tensor;
use serde::Deserialize;

pub use ddim::Ddim;
pub use ddpm::Ddpm;

use crate::error::{ModelsError, Result};

fn d_train() -> usize {
    1000
}
fn d_start() -> f64 {
    0.0001
}
fn d_end() -> f64 {
    0.02
}
fn d_schedule() -> String {
    "linear".into()
}
fn d_pred() -> String {
    "epsilon".into()
}
fn d_true() -> bool {
    true
}
fn d_range() -> f64 {
    1.0
}
fn d_spacing() -> String {
    "leading".into()
}
fn d_variance() -> String {
    "fixed_small".into()
}

/// `scheduler/scheduler_config.json` (DDPMScheduler / DDIMScheduler fields).
#[derive(Debug, Clone, Deserialize)]
pub struct SchedulerConfig {
    /// Training timesteps.
    #[serde(default = "d_train")]
    pub num_train_timesteps: usize,
    /// First β.
    #[serde(default = "d_start")]
    pub beta_start: f64,
    /// Last β.
    #[serde(default = "d_end")]
    pub beta_end: f64,
    /// "linear", "scaled_linear" or "squaredcos_cap_v2".
    #[serde(default = "d_schedule")]
    pub beta_schedule: String,
    /// "epsilon", "v_prediction" or "sample".
    #[serde(default = "d_pred")]
    pub prediction_type: String,
    /// Clamp x₀ (diffusers' default is true; the reference's DDPM config must say false).
    #[serde(default = "d_true")]
    pub clip_sample: bool,
    /// Clamp range.
    #[serde(default = "d_range")]
    pub clip_sample_range: f64,
    /// DDIM: ᾱ before the first step is 1 (else ᾱ₀).
    #[serde(default = "d_true")]
    pub set_alpha_to_one: bool,
    /// Added to "leading" timesteps.
    #[serde(default)]
    pub steps_offset: usize,
    /// "leading", "trailing" or "linspace".
    #[serde(default = "d_spacing")]
    pub timestep_spacing: String,
    /// DDPM variance: "fixed_small" (others are not used by the reference).
    #[serde(default = "d_variance")]
    pub variance_type: String,
}

/// What the model predicts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Prediction {
    /// The noise ε.
    Epsilon,
    /// v = √ᾱ ε − √(1 − ᾱ) x₀ (Salimans & Ho 2022).
    V,
    /// x₀ itself.
    Sample,
}

impl SchedulerConfig {
    /// Reads a scheduler config.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| ModelsError::Io { path: path.to_path_buf(), source })?;
        let cfg: SchedulerConfig = serde_json::from_str(&text).map_err(|e| ModelsError::Config { path: path.to_path_buf(), message: e.to_string() })?;
        cfg.prediction().map_err(|m| ModelsError::Config { path: path.to_path_buf(), message: m })?;
        cfg.alphas_cumprod().map_err(|m| ModelsError::Config { path: path.to_path_buf(), message: m })?;
        if !matches!(cfg.timestep_spacing.as_str(), "leading" | "trailing" | "linspace") {
            return Err(ModelsError::Config { path: path.to_path_buf(), message: format!("unsupported timestep_spacing {:?}", cfg.timestep_spacing) });
        }
        Ok(cfg)
    }

    /// The prediction type.
    pub fn prediction(&self) -> std::result::Result<Prediction, String> {
        match self.prediction_type.as_str() {
            "epsilon" => Ok(Prediction::Epsilon),
            "v_prediction" => Ok(Prediction::V),
            "sample" => Ok(Prediction::Sample),
            p => Err(format!("unsupported prediction_type {p:?}")),
        }
    }

    /// ᾱ_t for every training timestep, computed in f32 as diffusers does.
    pub fn alphas_cumprod(&self) -> std::result::Result<Vec<f64>, String> {
        let n = self.num_train_timesteps;
        if n == 0 {
            return Err("num_train_timesteps is 0".into());
        }
        let lin = |a: f32, b: f32| -> Vec<f32> { (0..n).map(|i| if n == 1 { a } else { a + (b - a) * i as f32 / (n - 1) as f32 }).collect() };
        let betas: Vec<f32> = match self.beta_schedule.as_str() {
            "linear" => lin(self.beta_start as f32, self.beta_end as f32),
            "scaled_linear" => lin((self.beta_start as f32).sqrt(), (self.beta_end as f32).sqrt()).iter().map(|b| b * b).collect(),
            "squaredcos_cap_v2" => {
                // Nichol & Dhariwal 2021; betas_for_alpha_bar with a float division (i/n).
                let f = |t: f64| ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2).cos().powi(2);
                (0..n).map(|i| (1.0 - f((i + 1) as f64 / n as f64) / f(i as f64 / n as f64)).min(0.999) as f32).collect()
            }
            s => return Err(format!("unsupported beta_schedule {s:?}")),
        };
        let mut acc = 1.0f32;
        Ok(betas
            .iter()
            .map(|b| {
                acc *= 1.0 - b;
                acc as f64
            })
            .collect())
    }

    /// The inference timesteps for `steps` steps, largest first.
    pub fn timesteps(&self, steps: usize) -> std::result::Result<Vec<usize>, String> {
        let n = self.num_train_timesteps;
        if steps == 0 || steps > n {
            return Err(format!("{steps} inference steps for {n} training timesteps"));
        }
        Ok(match self.timestep_spacing.as_str() {
            "linspace" => (0..steps).rev().map(|i| ((n - 1) as f64 * i as f64 / (steps - 1).max(1) as f64).round() as usize).collect(),
            "trailing" => {
                let ratio = n as f64 / steps as f64;
                (0..steps).map(|i| ((n as f64 - i as f64 * ratio).round() as usize).saturating_sub(1)).collect()
            }
            _ => {
                let ratio = n / steps;
                (0..steps).rev().map(|i| (i * ratio + self.steps_offset).min(n - 1)).collect()
            }
        })
    }
}

/// x₀ predicted from the model output at ᾱ_t.
pub(crate) fn predict_x0(pred: Prediction, model_output: &Tensor, sample: &Tensor, abar: f64) -> candle_core::Result<Tensor> {
    match pred {
        Prediction::Epsilon => (sample - (model_output * (1.0 - abar).sqrt())?)? / abar.sqrt(),
        Prediction::V => (sample * abar.sqrt())? - (model_output * (1.0 - abar).sqrt())?,
        Prediction::Sample => Ok(model_output.clone()),
    }
}
