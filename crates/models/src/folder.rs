//! Finding models: a diffusers-layout folder (`model_index.json` with `unet/`, `vae/`,
//! `text_encoder/`, `tokenizer/`, `scheduler/`), or a Hugging Face hub id resolved in the
//! local cache (`$HF_HUB_CACHE`, `$HF_HOME/hub` or `~/.cache/huggingface/hub`) — offline, once
//! a user has downloaded it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device};

use crate::clip::ClipTextModel;
use crate::error::{ModelsError, Result};
use crate::scheduler::SchedulerConfig;
use crate::tokenizer::ClipTokenizer;
use crate::unet::TripleHeadUNet;
use crate::vae::Vae;

/// Resolves `spec` — a folder, or a hub id `ORG/NAME` (optionally `ORG/NAME@REVISION`) in the
/// cache at `cache` (where `matany_hub::default_cache_dir` finds it; the CLI passes it) — to
/// a model folder.
pub fn resolve(spec: &str, cache: Option<&Path>) -> Result<PathBuf> {
    let p = Path::new(spec);
    if p.is_dir() {
        return Ok(p.to_path_buf());
    }
    let (id, rev) = spec.split_once('@').map_or((spec, None), |(a, b)| (a, Some(b)));
    let parts: Vec<&str> = id.split('/').collect();
    let is_hub_id = parts.len() == 2 && parts.iter().all(|s| !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)));
    if !is_hub_id {
        return Err(ModelsError::NotFound(format!("{spec}: no such folder (and not a hub id ORG/NAME)")));
    }
    let Some(cache) = cache else {
        return Err(ModelsError::NotFound(format!("{spec}: no Hugging Face cache folder is known (set HF_HOME)")));
    };
    let repo = cache.join(format!("models--{}--{}", parts[0], parts[1]));
    if !repo.is_dir() {
        return Err(ModelsError::NotFound(format!(
            "{spec}: not in the local Hugging Face cache ({}); download it once with `matany download {spec}`",
            repo.display()
        )));
    }
    let snapshots = repo.join("snapshots");
    // A revision can be a ref name (refs/<name> holds the commit) or a commit hash.
    let wanted = rev.unwrap_or("main");
    let commit = std::fs::read_to_string(repo.join("refs").join(wanted)).map(|s| s.trim().to_string()).unwrap_or_else(|_| wanted.to_string());
    let snap = snapshots.join(&commit);
    if snap.is_dir() {
        return Ok(snap);
    }
    if rev.is_none() {
        // No refs/main: take the most recently modified snapshot.
        let mut found: Vec<(std::time::SystemTime, PathBuf)> = std::fs::read_dir(&snapshots)
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| e.path().is_dir())
            .map(|e| (e.metadata().and_then(|m| m.modified()).unwrap_or(std::time::UNIX_EPOCH), e.path()))
            .collect();
        found.sort();
        if let Some((_, p)) = found.pop() {
            return Ok(p);
        }
    }
    Err(ModelsError::NotFound(format!("{spec}: revision {wanted} is not in {}; download it with `matany download {id}@{wanted}`", snapshots.display())))
}

/// A diffusers pipeline folder.
#[derive(Debug, Clone)]
pub struct ModelFolder {
    /// The folder.
    pub root: PathBuf,
    /// `model_index.json`: component name → (library, class).
    pub components: BTreeMap<String, (String, String)>,
}

impl ModelFolder {
    /// Opens a folder with a `model_index.json`.
    pub fn open(root: &Path) -> Result<Self> {
        let path = root.join("model_index.json");
        let text = std::fs::read_to_string(&path).map_err(|source| ModelsError::Io { path: path.clone(), source })?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| ModelsError::Config { path: path.clone(), message: e.to_string() })?;
        let mut components = BTreeMap::new();
        if let Some(obj) = v.as_object() {
            for (k, val) in obj {
                if let Some([lib, class]) = val.as_array().map(|a| a.as_slice()) {
                    components.insert(k.clone(), (lib.as_str().unwrap_or("").to_string(), class.as_str().unwrap_or("").to_string()));
                }
            }
        }
        Ok(Self { root: root.to_path_buf(), components })
    }

    /// The subfolder of component `name`, which must exist.
    pub fn component(&self, name: &str) -> Result<PathBuf> {
        let p = self.root.join(name);
        if p.is_dir() { Ok(p) } else { Err(ModelsError::NotFound(format!("{}: no {name}/ folder", self.root.display()))) }
    }
}

/// Everything a Material Anything pipeline (estimator or refiner) needs.
pub struct DiffusionModel {
    /// The triple-head U-Net.
    pub unet: TripleHeadUNet,
    /// The VAE.
    pub vae: Vae,
    /// The text encoder, if the folder has one.
    pub text_encoder: Option<ClipTextModel>,
    /// The tokenizer, if the folder has one.
    pub tokenizer: Option<ClipTokenizer>,
    /// The scheduler config.
    pub scheduler: SchedulerConfig,
}

impl DiffusionModel {
    /// Loads a pipeline folder (`unet/`, `vae/`, `scheduler/`, optionally `text_encoder/` and
    /// `tokenizer/`).
    pub fn load(folder: &ModelFolder, dtype: DType, device: &Device) -> Result<Self> {
        let unet = TripleHeadUNet::load(&folder.component("unet")?, dtype, device)?;
        let vae = Vae::load(&folder.component("vae")?, dtype, device)?;
        let text_encoder = match folder.component("text_encoder") {
            Ok(d) => Some(ClipTextModel::load(&d, dtype, device)?),
            Err(_) => None,
        };
        let tokenizer = match folder.component("tokenizer") {
            Ok(d) => Some(ClipTokenizer::load(&d)?),
            Err(_) => None,
        };
        let scheduler = SchedulerConfig::from_file(&folder.component("scheduler")?.join("scheduler_config.json"))?;
        Ok(Self { unet, vae, text_encoder, tokenizer, scheduler })
    }
}
