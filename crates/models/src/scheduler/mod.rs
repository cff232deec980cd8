//! Noise schedules and samplers, from diffusers' `scheduler_config.json`: the reference's DDPM
//! step with known-region blending in x₀ space (official-pipeline.md §2) and DDIM (η = 0),
//! with ε-, v- and sample-prediction, "leading", "trailing" and "linspace" spacing.

mod ddim;
mod ddpm;
mod sampler;

use std::path::Path;

use candle_core::Tensor;
use serde::Deserialize;

pub use ddim::Ddim;
pub use ddpm::Ddpm;
pub use sampler::{Denoiser, Known, Renoise, Sampler, sample};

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
fn d_schedule() -> BetaSchedule {
    BetaSchedule::Linear
}
fn d_pred() -> Prediction {
    Prediction::Epsilon
}
fn d_true() -> bool {
    true
}
fn d_range() -> f64 {
    1.0
}
fn d_spacing() -> Spacing {
    Spacing::Leading
}
fn d_variance() -> Variance {
    Variance::FixedSmall
}

/// `scheduler/scheduler_config.json` (DDPMScheduler / DDIMScheduler fields).
#[derive(Debug, Clone, Deserialize)]
pub struct SchedulerConfig {
    /// The diffusers class the file names (`_class_name`); None when it names none.
    #[serde(rename = "_class_name", default)]
    pub class_name: Option<String>,
    /// Training timesteps.
    #[serde(default = "d_train")]
    pub num_train_timesteps: usize,
    /// First β.
    #[serde(default = "d_start")]
    pub beta_start: f64,
    /// Last β.
    #[serde(default = "d_end")]
    pub beta_end: f64,
    /// How β grows.
    #[serde(default = "d_schedule")]
    pub beta_schedule: BetaSchedule,
    /// What the model predicts.
    #[serde(default = "d_pred")]
    pub prediction_type: Prediction,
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
    /// How inference timesteps are spread.
    #[serde(default = "d_spacing")]
    pub timestep_spacing: Spacing,
    /// DDPM variance.
    #[serde(default = "d_variance")]
    pub variance_type: Variance,
}

/// `beta_schedule`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum BetaSchedule {
    /// β linear in t.
    #[serde(rename = "linear")]
    Linear,
    /// √β linear in t (Stable Diffusion).
    #[serde(rename = "scaled_linear")]
    ScaledLinear,
    /// The cosine schedule (Nichol & Dhariwal 2021).
    #[serde(rename = "squaredcos_cap_v2")]
    SquaredCosCapV2,
}

/// `timestep_spacing`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum Spacing {
    /// 0, n/steps, … shifted by `steps_offset`.
    #[serde(rename = "leading")]
    Leading,
    /// Counted down from the last training timestep.
    #[serde(rename = "trailing")]
    Trailing,
    /// Evenly over [0, n − 1], rounded.
    #[serde(rename = "linspace")]
    Linspace,
}

impl Spacing {
    /// diffusers' name.
    pub fn name(self) -> &'static str {
        match self {
            Spacing::Leading => "leading",
            Spacing::Trailing => "trailing",
            Spacing::Linspace => "linspace",
        }
    }
}

/// DDPM's `variance_type`. The learned kinds are refused when the config is read: they need
/// a U-Net that predicts its variance, which no Material Anything model does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum Variance {
    /// σ² = β̃_t = (1 − ᾱ_prev)/(1 − ᾱ_t) β_t.
    #[serde(rename = "fixed_small")]
    FixedSmall,
    /// The same σ, computed through its logarithm.
    #[serde(rename = "fixed_small_log")]
    FixedSmallLog,
    /// σ² = β_t.
    #[serde(rename = "fixed_large")]
    FixedLarge,
}

impl Variance {
    /// diffusers' name.
    pub fn name(self) -> &'static str {
        match self {
            Variance::FixedSmall => "fixed_small",
            Variance::FixedSmallLog => "fixed_small_log",
            Variance::FixedLarge => "fixed_large",
        }
    }
}

/// The two samplers a scheduler class runs as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SamplerKind {
    /// `DDPMScheduler`: ancestral, noise drawn at every step.
    Ddpm,
    /// `DDIMScheduler`: deterministic (η = 0).
    Ddim,
}

impl SamplerKind {
    /// The diffusers class name.
    pub fn class(self) -> &'static str {
        match self {
            SamplerKind::Ddpm => "DDPMScheduler",
            SamplerKind::Ddim => "DDIMScheduler",
        }
    }
}

/// What the model predicts (`prediction_type`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum Prediction {
    /// The noise ε.
    #[serde(rename = "epsilon")]
    Epsilon,
    /// v = √ᾱ ε − √(1 − ᾱ) x₀ (Salimans & Ho 2022).
    #[serde(rename = "v_prediction")]
    V,
    /// x₀ itself.
    #[serde(rename = "sample")]
    Sample,
}

impl Prediction {
    /// diffusers' name.
    pub fn name(self) -> &'static str {
        match self {
            Prediction::Epsilon => "epsilon",
            Prediction::V => "v_prediction",
            Prediction::Sample => "sample",
        }
    }
}

impl SchedulerConfig {
    /// Reads a scheduler config.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| ModelsError::Io { path: path.to_path_buf(), source })?;
        let cfg: SchedulerConfig = serde_json::from_str(&text).map_err(|e| ModelsError::Config { path: path.to_path_buf(), message: e.to_string() })?;
        cfg.alphas_cumprod().map_err(|m| ModelsError::Config { path: path.to_path_buf(), message: m })?;
        Ok(cfg)
    }

    /// The sampler of the class the file names (`fallback` when it names none, e.g. the
    /// class `model_index.json` gives). Classes other than DDPM and DDIM are refused rather
    /// than run as something else.
    pub fn sampler(&self, fallback: Option<&str>) -> std::result::Result<SamplerKind, String> {
        match self.class_name.as_deref().or(fallback) {
            Some("DDPMScheduler") | None => Ok(SamplerKind::Ddpm),
            Some("DDIMScheduler") => Ok(SamplerKind::Ddim),
            Some(c) => Err(format!(
                "scheduler class {c:?} is not supported (matany runs DDPMScheduler and DDIMScheduler); change scheduler/scheduler_config.json's _class_name to one of them"
            )),
        }
    }

    /// The config as the reference's pipelines leave it after loading (diffusers' deprecation
    /// rewrites in `__init__`, pipeline_stable_diffusion_uv.py:199-224): `steps_offset` 1 and
    /// `clip_sample` false, whatever the file says.
    pub fn with_pipeline_rewrites(&self) -> Self {
        SchedulerConfig { steps_offset: 1, clip_sample: false, ..self.clone() }
    }

    /// ᾱ_t for every training timestep, computed in f32 as diffusers does.
    pub fn alphas_cumprod(&self) -> std::result::Result<Vec<f64>, String> {
        let n = self.num_train_timesteps;
        if n == 0 {
            return Err("num_train_timesteps is 0".into());
        }
        let lin = |a: f32, b: f32| -> Vec<f32> { (0..n).map(|i| if n == 1 { a } else { a + (b - a) * i as f32 / (n - 1) as f32 }).collect() };
        let betas: Vec<f32> = match self.beta_schedule {
            BetaSchedule::Linear => lin(self.beta_start as f32, self.beta_end as f32),
            BetaSchedule::ScaledLinear => lin((self.beta_start as f32).sqrt(), (self.beta_end as f32).sqrt()).iter().map(|b| b * b).collect(),
            BetaSchedule::SquaredCosCapV2 => {
                // Nichol & Dhariwal 2021; betas_for_alpha_bar with a float division (i/n).
                let f = |t: f64| ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2).cos().powi(2);
                (0..n).map(|i| (1.0 - f((i + 1) as f64 / n as f64) / f(i as f64 / n as f64)).min(0.999) as f32).collect()
            }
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
        Ok(match self.timestep_spacing {
            Spacing::Linspace => (0..steps).rev().map(|i| ((n - 1) as f64 * i as f64 / (steps - 1).max(1) as f64).round() as usize).collect(),
            Spacing::Trailing => {
                let ratio = n as f64 / steps as f64;
                (0..steps).map(|i| ((n as f64 - i as f64 * ratio).round() as usize).saturating_sub(1)).collect()
            }
            Spacing::Leading => {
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

/// x₀ (1 − m) + m · init (m broadcasts over channels): the known region replaced in x₀ space.
pub(crate) fn blend_x0(x0: &Tensor, init: &Tensor, mask: &Tensor) -> candle_core::Result<Tensor> {
    x0.broadcast_mul(&mask.affine(-1.0, 1.0)?)? + init.broadcast_mul(mask)?
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn config(json: &str) -> SchedulerConfig {
        serde_json::from_str(json).unwrap()
    }

    #[test]
    fn classes_pick_the_sampler_and_others_are_refused() {
        assert_eq!(config(r#"{"_class_name": "DDIMScheduler"}"#).sampler(None), Ok(SamplerKind::Ddim));
        assert_eq!(config(r#"{}"#).sampler(Some("DDIMScheduler")), Ok(SamplerKind::Ddim));
        assert_eq!(config(r#"{"_class_name": "DDPMScheduler"}"#).sampler(Some("DDIMScheduler")), Ok(SamplerKind::Ddpm));
        assert!(config(r#"{"_class_name": "EulerDiscreteScheduler"}"#).sampler(None).unwrap_err().contains("EulerDiscreteScheduler"));
        let rewritten = config(r#"{"steps_offset": 0}"#).with_pipeline_rewrites();
        assert_eq!((rewritten.steps_offset, rewritten.clip_sample), (1, false));
        assert_eq!(rewritten.timesteps(50).unwrap()[49], 1);
    }

    /// The injected noise's scale is σ_t: √((1−ᾱ_prev)/(1−ᾱ_t) β_t) for fixed_small and its
    /// log form, √β_t for fixed_large.
    #[test]
    fn ddpm_variance_kinds_scale_the_noise_by_their_sigma() {
        let d = Device::Cpu;
        let x = Tensor::zeros((1, 1, 2, 2), candle_core::DType::F32, &d).unwrap();
        let z = Tensor::ones((1, 1, 2, 2), candle_core::DType::F32, &d).unwrap();
        let added = |variance: &str| {
            let s = Ddpm::new(&config(&format!(r#"{{"variance_type": "{variance}", "clip_sample": false}}"#)), 10).unwrap();
            let t = s.timesteps[3];
            let with = s.step(&x, t, &x, Some(&z), None).unwrap();
            let without = s.step(&x, t, &x, None, None).unwrap();
            ((with - without).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap()[0] as f64, t)
        };
        let abar = config("{}").alphas_cumprod().unwrap();
        let (small, t) = added("fixed_small");
        let (abar_t, abar_prev) = (abar[t], abar[t - 100]);
        let beta = 1.0 - abar_t / abar_prev;
        assert!((small - ((1.0 - abar_prev) / (1.0 - abar_t) * beta).sqrt()).abs() < 1e-5, "{small}");
        assert!((added("fixed_small_log").0 - small).abs() < 1e-7);
        assert!((added("fixed_large").0 - beta.sqrt()).abs() < 1e-5);
        // The learned kinds (and any other unknown name) are refused when the file is read.
        let e = serde_json::from_str::<SchedulerConfig>(r#"{"variance_type": "learned"}"#).unwrap_err().to_string();
        assert!(e.contains("learned") && e.contains("fixed_small"), "{e}");
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod ldm_tests {
    use super::*;

    #[test]
    fn the_reference_controlnet_runs_51_timesteps_from_999_and_strength_truncates_them() {
        let cfg: SchedulerConfig =
            serde_json::from_str(r#"{"beta_schedule": "scaled_linear", "beta_start": 0.00085, "beta_end": 0.012, "clip_sample": true}"#).unwrap();
        let full = Ddim::ldm(&cfg, 50, 1.0).unwrap();
        assert_eq!(full.timesteps.len(), 51);
        assert_eq!((full.timesteps[0], full.timesteps[1], full.timesteps[49], full.timesteps[50]), (999, 979, 19, 1));
        // Strength 0.5: int(50 · 0.5) + 1 = 26 timesteps, the largest 499.
        let half = Ddim::ldm(&cfg, 50, 0.5).unwrap();
        assert_eq!((half.timesteps.len(), half.timesteps[0], half.timesteps[25]), (26, 499, 1));
        // Each step lands on the next listed level; the last on ᾱ₀; no clipping. With an
        // ε-prediction of 0 the step is x₀ = x/√ᾱ_t scaled by √ᾱ_prev.
        let abar = cfg.alphas_cumprod().unwrap();
        let d = candle_core::Device::Cpu;
        let x = Tensor::new(&[[[[3.0f32]]]], &d).unwrap();
        let zero = Tensor::new(&[[[[0.0f32]]]], &d).unwrap();
        let out = |t: usize| full.step(&zero, t, &x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap()[0] as f64;
        assert!((out(999) - 3.0 / abar[999].sqrt() * abar[979].sqrt()).abs() < 1e-3 * out(999).abs());
        assert!((out(1) - 3.0 / abar[1].sqrt() * abar[0].sqrt()).abs() < 1e-5);
    }
}
