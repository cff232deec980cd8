//! Loading safetensors weights memory-mapped, with every missing, unexpected or mis-shaped
//! tensor reported by name. Pickle checkpoints are refused: they can run arbitrary code.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use candle_core::safetensors::{BufferedSafetensors, MmapedSafetensors};
use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder};

use crate::error::{ModelsError, Result};

/// Weight files in a diffusers model folder, in order of preference.
const CANDIDATES: [&str; 4] =
    ["diffusion_pytorch_model.safetensors", "model.safetensors", "diffusion_pytorch_model.fp16.safetensors", "model.fp16.safetensors"];

/// Finds the safetensors weights in a model folder; a folder holding only pickle weights gets
/// a message saying how to convert them.
pub fn find_weights(dir: &Path) -> Result<PathBuf> {
    for c in CANDIDATES {
        let p = dir.join(c);
        if p.is_file() {
            return Ok(p);
        }
    }
    for pickle in ["diffusion_pytorch_model.bin", "pytorch_model.bin", "model.ckpt", "model.pt"] {
        if dir.join(pickle).is_file() {
            return Err(ModelsError::Weights {
                path: dir.join(pickle),
                message: "pickle weights are not loaded (unpickling can run arbitrary code); convert them once with \
                          `python -c \"import torch, safetensors.torch as s; s.save_file(torch.load('IN.bin', map_location='cpu'), 'diffusion_pytorch_model.safetensors')\"` \
                          or `diffusers`' `save_pretrained(..., safe_serialization=True)`"
                    .into(),
            });
        }
    }
    Err(ModelsError::NotFound(format!("{}: no safetensors weights (expected one of {})", dir.display(), CANDIDATES.join(", "))))
}

/// Where the tensors come from: a memory-mapped file or bytes already in memory (weights
/// compiled into the binary).
enum Source {
    Mapped(MmapedSafetensors),
    Buffered(BufferedSafetensors),
}

impl Source {
    fn load(&self, name: &str, dev: &Device) -> candle_core::Result<Tensor> {
        match self {
            Source::Mapped(s) => s.load(name, dev),
            Source::Buffered(s) => s.load(name, dev),
        }
    }

    fn names(&self) -> BTreeSet<String> {
        match self {
            Source::Mapped(s) => s.tensors().into_iter().map(|(n, _)| n).collect(),
            Source::Buffered(s) => s.tensors().into_iter().map(|(n, _)| n).collect(),
        }
    }

    fn has(&self, name: &str) -> bool {
        match self {
            Source::Mapped(s) => s.get(name).is_ok(),
            Source::Buffered(s) => s.get(name).is_ok(),
        }
    }
}

/// A safetensors backend that remembers which tensors the model asked for.
struct Recording {
    st: Source,
    path: PathBuf,
    used: Arc<Mutex<BTreeSet<String>>>,
    problems: Arc<Mutex<Vec<String>>>,
}

impl SimpleBackend for Recording {
    fn get(&self, s: Shape, name: &str, _: Init, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        if let Ok(mut u) = self.used.lock() {
            u.insert(name.to_string());
        }
        let t = match self.st.load(name, dev) {
            Ok(t) => t,
            Err(_) => {
                if let Ok(mut p) = self.problems.lock() {
                    p.push(format!("missing tensor {name} (expected shape {s:?})"));
                }
                // Keep building so that every problem is reported at once.
                return Tensor::zeros(s, dtype, dev);
            }
        };
        if t.shape() != &s {
            if let Ok(mut p) = self.problems.lock() {
                p.push(format!("tensor {name} has shape {:?}, expected {s:?}", t.shape()));
            }
            return Tensor::zeros(s, dtype, dev);
        }
        t.to_dtype(dtype)
    }

    fn get_unchecked(&self, name: &str, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        if let Ok(mut u) = self.used.lock() {
            u.insert(name.to_string());
        }
        self.st.load(name, dev)?.to_dtype(dtype)
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.st.has(name)
    }
}

/// Builds a model from a safetensors file with `build`, then checks that every tensor it
/// asked for existed with the right shape and that the file holds nothing it did not use.
pub fn load_checked<T>(path: &Path, dtype: DType, device: &Device, build: impl FnOnce(VarBuilder) -> candle_core::Result<T>) -> Result<T> {
    // Memory-mapped: weights are paged in as they are used, never copied whole.
    // SAFETY: the map is read-only and lives in `Source::Mapped` as long as the tensors built
    // from it; the one thing the type system cannot promise is that no other process
    // truncates or rewrites the file meanwhile (then reads could fault or see new bytes).
    // Model files are treated as read-only while loaded, as every memory-mapping loader
    // (safetensors, candle, PyTorch's mmap=True) assumes.
    #[allow(unsafe_code)]
    let st = unsafe { MmapedSafetensors::new(path) }
        .map_err(|e| ModelsError::Weights { path: path.to_path_buf(), message: format!("not a readable safetensors file: {e}") })?;
    build_checked(Source::Mapped(st), path, dtype, device, build)
}

/// [`load_checked`] for safetensors bytes in memory; `name` stands for the path in messages.
pub fn load_checked_bytes<T>(
    bytes: Vec<u8>,
    name: &Path,
    dtype: DType,
    device: &Device,
    build: impl FnOnce(VarBuilder) -> candle_core::Result<T>,
) -> Result<T> {
    let st = BufferedSafetensors::new(bytes)
        .map_err(|e| ModelsError::Weights { path: name.to_path_buf(), message: format!("not a readable safetensors buffer: {e}") })?;
    build_checked(Source::Buffered(st), name, dtype, device, build)
}

fn build_checked<T>(st: Source, path: &Path, dtype: DType, device: &Device, build: impl FnOnce(VarBuilder) -> candle_core::Result<T>) -> Result<T> {
    let all = st.names();
    let used = Arc::new(Mutex::new(BTreeSet::new()));
    let problems = Arc::new(Mutex::new(Vec::new()));
    let backend = Recording { st, path: path.to_path_buf(), used: used.clone(), problems: problems.clone() };
    let _ = &backend.path;
    let vb = VarBuilder::from_backend(Box::new(backend), dtype, device.clone());
    let model = build(vb)?;
    let mut problems = problems.lock().map(|p| p.clone()).unwrap_or_default();
    let used = used.lock().map(|u| u.clone()).unwrap_or_default();
    let unexpected: Vec<&String> = all.difference(&used).collect();
    if !unexpected.is_empty() {
        let shown: Vec<&str> = unexpected.iter().take(10).map(|s| s.as_str()).collect();
        problems.push(format!("{} unexpected tensor(s): {}{}", unexpected.len(), shown.join(", "), if unexpected.len() > 10 { ", …" } else { "" }));
    }
    if !problems.is_empty() {
        let n = problems.len();
        let shown: Vec<String> = problems.into_iter().take(20).collect();
        return Err(ModelsError::Weights {
            path: path.to_path_buf(),
            message: format!("weights do not match the config ({n} problem(s)): {}", shown.join("; ")),
        });
    }
    Ok(model)
}

/// A backend that makes freshly initialised weights (candle's default initialisers) as plain
/// tensors rather than trainable variables: inference on them records no autograd graph, so
/// intermediate activations are freed as soon as they are used. For benchmarks and tests.
struct RandomInit;

impl SimpleBackend for RandomInit {
    fn get(&self, s: Shape, _name: &str, h: Init, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        Ok(h.var(s, dtype, dev)?.as_detached_tensor())
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("random weights have no shape for {name}")
    }

    fn contains_tensor(&self, _name: &str) -> bool {
        true
    }
}

/// A `VarBuilder` of freshly initialised, non-trainable weights (see [`RandomInit`]).
pub fn random_weights(dtype: DType, device: &Device) -> VarBuilder<'static> {
    VarBuilder::from_backend(Box::new(RandomInit), dtype, device.clone())
}
