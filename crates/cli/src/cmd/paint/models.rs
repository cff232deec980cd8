//! Which models paint runs with: the compact models compiled into the binary (or a folder of
//! them), or the released Material Anything weights from a diffusers folder or the Hugging
//! Face cache, with the refiner and the coarse texturer of texture-less meshes found beside
//! them; and what a run on the released weights will cost on this machine.

use super::*;

/// The compact models, compiled in so that the binary needs no files beside it.
#[cfg(feature = "embedded-models")]
pub(super) const ESTIMATOR: &[u8] = include_bytes!("../../../../../models/compact/estimator.safetensors");
/// The estimator's earlier checkpoint that generates from prompts (docs/models.md).
#[cfg(feature = "embedded-models")]
pub(super) const ESTIMATOR_PROMPT: &[u8] = include_bytes!("../../../../../models/compact/estimator-prompt.safetensors");
#[cfg(feature = "embedded-models")]
pub(super) const REFINER: &[u8] = include_bytes!("../../../../../models/compact/refiner.safetensors");
// A build without them (`--no-default-features`) is 28 MB smaller: the data-making binary
// that tools/gpu-train carries to an accelerator machine, where what travels is limited.
#[cfg(not(feature = "embedded-models"))]
pub(super) const ESTIMATOR: &[u8] = &[];
#[cfg(not(feature = "embedded-models"))]
pub(super) const ESTIMATOR_PROMPT: &[u8] = &[];
#[cfg(not(feature = "embedded-models"))]
pub(super) const REFINER: &[u8] = &[];
/// How far the built-in estimator's maps of textured inputs are pulled toward a prior,
/// fitted on the training assets (docs/models.md).
pub(super) const SHRINKAGE: &str = include_str!("../../../../../models/compact/shrinkage.json");

/// The compact models of one `--model`, with their ids.
pub struct CompactModels {
    /// The estimator.
    pub estimator: (CompactModel, String),
    /// The estimator weights that generate from prompts, when they are another checkpoint.
    pub prompt: Option<(CompactModel, String)>,
    /// The refiner.
    pub refiner: (CompactModel, String),
    /// The estimator's shrinkage toward a prior (none when the folder has no
    /// shrinkage.json).
    pub shrinkage: matany_pipeline::Shrinkage,
}

impl CompactModels {
    /// The estimator for `paint`.
    pub fn paint_estimator(self) -> std::result::Result<(CompactEstimator, (CompactModel, String)), PipelineError> {
        let (e, eid) = self.estimator;
        let mut est = CompactEstimator::new(e, eid)?.with_shrinkage(self.shrinkage);
        if let Some((p, pid)) = self.prompt {
            est = est.with_prompt_model(p, pid)?;
        }
        Ok((est, self.refiner))
    }
}

/// The compact models `spec` names: "compact" (built in) or a folder holding
/// estimator.safetensors and refiner.safetensors (and optionally estimator-prompt.safetensors,
/// the checkpoint that generates from prompts, and shrinkage.json, how far its estimates are
/// pulled toward a prior).
pub fn compact_models(spec: &str) -> Result<CompactModels> {
    let model_err = crate::common::model_error;
    // The built-in weights failing is a build defect, not the user's input.
    let built_in = |e: matany_models::ModelsError| anyhow::Error::new(e);
    let cpu = candle_core::Device::Cpu;
    if spec == "compact" {
        if ESTIMATOR.is_empty() {
            anyhow::bail!("this matany was built without its compact models (the embedded-models feature): pass --model FOLDER");
        }
        let version = env!("CARGO_PKG_VERSION");
        let e = CompactModel::from_bytes(Role::Estimator, ESTIMATOR.to_vec(), "built-in compact estimator", &cpu).map_err(built_in)?;
        let p = CompactModel::from_bytes(Role::Estimator, ESTIMATOR_PROMPT.to_vec(), "built-in compact prompt estimator", &cpu).map_err(built_in)?;
        let r = CompactModel::from_bytes(Role::Refiner, REFINER.to_vec(), "built-in compact refiner", &cpu).map_err(built_in)?;
        let shrinkage = serde_json::from_str(SHRINKAGE).map_err(|e| anyhow::anyhow!("built-in shrinkage.json: {e}"))?;
        return Ok(CompactModels {
            shrinkage,
            estimator: (e, format!("matany-compact-estimator {version}")),
            prompt: Some((p, format!("matany-compact-estimator-prompt {version}"))),
            refiner: (r, format!("matany-compact-refiner {version}")),
        });
    }
    let dir = Path::new(spec);
    let (est, refi, prompt) = (dir.join("estimator.safetensors"), dir.join("refiner.safetensors"), dir.join("estimator-prompt.safetensors"));
    if est.is_file() && refi.is_file() {
        let e = CompactModel::load(Role::Estimator, &est, &cpu).map_err(model_err)?;
        let r = CompactModel::load(Role::Refiner, &refi, &cpu).map_err(model_err)?;
        let p =
            if prompt.is_file() { Some((CompactModel::load(Role::Estimator, &prompt, &cpu).map_err(model_err)?, prompt.display().to_string())) } else { None };
        let shrink_path = dir.join("shrinkage.json");
        let shrinkage = if shrink_path.is_file() {
            let text = std::fs::read_to_string(&shrink_path).map_err(|e| anyhow::Error::new(BadInput(format!("{}: {e}", shrink_path.display()))))?;
            serde_json::from_str(&text).map_err(|e| anyhow::Error::new(BadInput(format!("{}: {e}", shrink_path.display()))))?
        } else {
            matany_pipeline::Shrinkage::NONE
        };
        return Ok(CompactModels { shrinkage, estimator: (e, est.display().to_string()), prompt: p, refiner: (r, refi.display().to_string()) });
    }
    Err(anyhow::Error::new(BadInput(format!("--model {spec}: not \"compact\" and not a folder with estimator.safetensors and refiner.safetensors"))))
}

/// The models a run uses.
pub(super) struct Models {
    pub(super) estimator: Box<dyn MaterialEstimator>,
    pub(super) refiner: Option<Box<dyn UvRefiner>>,
    pub(super) name: String,
}

/// The files of a diffusers-layout repository the loaders read: configs, tokenizer files and
/// full-precision safetensors weights (not the fp16, pickle, ONNX or single-file copies many
/// repositories also hold).
pub(super) const DIFFUSERS_FILES: [&str; 4] = ["*.json", "*.txt", "*diffusion_pytorch_model.safetensors", "*/model.safetensors"];

/// Finds model folders: a folder, or a hub id in the local cache; with `--download`, a hub id
/// the cache lacks is fetched into it first. Nothing touches the network otherwise.
#[derive(Clone, Copy)]
pub(super) struct Finder {
    pub(super) download: bool,
    pub(super) quiet: bool,
}

impl Finder {
    /// `spec`'s folder; errors name `flag`.
    fn folder(&self, flag: &str, spec: &str) -> Result<PathBuf> {
        let cache = matany_hub::default_cache_dir();
        let found = matany_models::folder::resolve(spec, cache.as_deref());
        let repo = match (&found, self.download && !Path::new(spec).exists()) {
            (Err(_), true) => spec.parse::<matany_hub::RepoSpec>().ok(),
            _ => None,
        };
        let found = match repo {
            Some(repo) => {
                crate::cmd::download::fetch(&repo, DIFFUSERS_FILES.map(String::from).to_vec(), self.quiet)
                    .with_context(|| format!("{flag} {spec}: downloading"))?;
                matany_models::folder::resolve(spec, cache.as_deref())
            }
            None => found,
        };
        found.map_err(|e| anyhow::Error::new(BadInput(format!("{flag} {spec}: {e}"))))
    }
}

#[allow(clippy::print_stderr)]
pub(super) fn load_models(spec: &str, refiner: &str, view_size: Option<u32>, dtype: DType, device: &candle_core::Device, finder: Finder) -> Result<Models> {
    let pe = pipeline_error;
    let cpu = device.clone();
    let is_compact = spec == "compact" || Path::new(spec).join("estimator.safetensors").is_file();
    if is_compact {
        let (estimator, (r, rid)) = compact_models(spec)?.paint_estimator().map_err(pe)?;
        let refiner: Option<Box<dyn UvRefiner>> = match refiner {
            "auto" | "compact" => Some(Box::new(CompactRefiner::new(r, rid).map_err(pe)?)),
            "none" => None,
            other => Some(Box::new(LatentRefiner::load(&finder.folder("--refiner", other)?, dtype, &cpu).map_err(pe)?)),
        };
        return Ok(Models { estimator: Box::new(estimator), refiner, name: spec.into() });
    }
    let root = finder.folder("--model", spec)?;
    let estimator = LatentEstimator::load(&root, view_size.unwrap_or(768), dtype, &cpu).map_err(pe)?;
    let refiner: Option<Box<dyn UvRefiner>> = match refiner {
        "none" => None,
        "compact" => {
            let (r, rid) = compact_models("compact")?.refiner;
            Some(Box::new(CompactRefiner::new(r, rid).map_err(pe)?))
        }
        "auto" => {
            let sibling = spec.replace("material_estimator", "material_refiner");
            match (sibling != spec).then(|| finder.folder("--refiner", &sibling)) {
                Some(Ok(dir)) => Some(Box::new(LatentRefiner::load(&dir, dtype, &cpu).map_err(pe)?)),
                _ => {
                    eprintln!("note: no released refiner found next to {spec}; painting without UV refinement (see --refiner)");
                    None
                }
            }
        }
        other => Some(Box::new(LatentRefiner::load(&finder.folder("--refiner", other)?, dtype, &cpu).map_err(pe)?)),
    };
    Ok(Models { estimator: Box::new(estimator), refiner, name: spec.into() })
}

/// Seconds per U-Net step of an SD-2.1-size model on one 64² latent on the 2-core CPU of
/// BENCHMARKS.md (6.1–9.5 s measured; the cost grows at least linearly with latent pixels).
pub(super) const CPU_SECONDS_PER_64SQ_STEP: f64 = 7.0;

/// The released path's time estimate on a CPU, from the measured per-step cost: estimator
/// steps × views, refiner steps, coarse-texture steps × views (two U-Net + ControlNet
/// passes each, for classifier-free guidance, the ControlNet counted as 0.3 U-Net), and with
/// `update` at most one update pass per later view (half the coarse steps, a second estimate).
pub fn released_estimate(view_size: u32, views: usize, steps: usize, refine: Option<(u32, usize)>, coarse_steps: Option<usize>, update: bool) -> String {
    let per_step = |image: u32| CPU_SECONDS_PER_64SQ_STEP * ((image / 8) as f64 / 64.0).powi(2);
    let updates = if update { views.saturating_sub(1) } else { 0 };
    let estimate = per_step(view_size) * (steps * (views + updates)) as f64;
    let refine = refine.filter(|(s, _)| *s >= 16).map_or(0.0, |(s, n)| per_step(s) * n as f64);
    let coarse = coarse_steps.map_or(0.0, |n| 2.0 * 1.3 * per_step(view_size) * (n * views + (n / 2 + 1) * updates) as f64);
    let total = estimate + refine + coarse;
    format!(
        "note: the released weights on a CPU: about {:.0} min or more ({} views × {steps} estimator steps at {view_size}², {:.0} min; refiner {:.0} min; coarse texture {:.0} min{}), at about {CPU_SECONDS_PER_64SQ_STEP} s per step per 64² latents (BENCHMARKS.md) and 4 GB per SD-2.1-size model in f32; --preset fast or --device cuda is quicker",
        total / 60.0,
        views,
        estimate / 60.0,
        refine / 60.0,
        coarse / 60.0,
        if update { "; update passes included" } else { "" }
    )
}

/// SD-1.5 ids tried, in order, when --texture-model is "auto".
pub(super) const SD15_IDS: [&str; 2] = ["stable-diffusion-v1-5/stable-diffusion-v1-5", "runwayml/stable-diffusion-v1-5"];

/// The coarse texturer for a texture-less mesh, if one is asked for or found.
#[allow(clippy::print_stderr)]
pub(super) fn load_texturer(
    spec: &str,
    controlnet: &str,
    released: bool,
    quiet: bool,
    dtype: DType,
    device: &candle_core::Device,
    finder: Finder,
) -> Result<Option<DepthControlTexturer>> {
    let pe = |e: PipelineError| pipeline_error(e).context("--texture-model");
    let cache = matany_hub::default_cache_dir();
    let resolve = |s: &str| matany_models::folder::resolve(s, cache.as_deref());
    let sd = match spec {
        "none" => return Ok(None),
        "auto" if !released => return Ok(None),
        "auto" => {
            // Found in the cache, or (with --download) fetched; a download that fails leaves
            // the mesh to the fallback, as a missing model does, with the reason.
            let found =
                SD15_IDS.iter().find_map(|id| resolve(id).ok()).map(Ok).or_else(|| finder.download.then(|| finder.folder("--texture-model", SD15_IDS[0])));
            match found {
                Some(Ok(dir)) => dir,
                Some(Err(e)) => {
                    if !quiet {
                        eprintln!("note: SD-1.5 could not be downloaded ({e:#}); the texture-less mesh takes the fallback (see --texture-model)");
                    }
                    return Ok(None);
                }
                None => {
                    if !quiet {
                        eprintln!(
                            "note: SD-1.5 ({}) is not in the local cache; the texture-less mesh is estimated from clay shading (see --texture-model, --download)",
                            SD15_IDS[0]
                        );
                    }
                    return Ok(None);
                }
            }
        }
        other => finder.folder("--texture-model", other)?,
    };
    let control = finder.folder("--controlnet", controlnet)?;
    Ok(Some(DepthControlTexturer::load(&sd, &control, dtype, device).map_err(pe)?))
}
