//! Runs a compact model (weights as `matany train` writes them) on a batch from a
//! safetensors file and writes what it predicts: the candle side of the check that weights
//! trained elsewhere (tools/gpu-train, PyTorch) load and compute here as they did there.
//!
//! Input tensors: `sample` [B, 16 | 21, H, W] f32 (the 9 noisy channels, then the condition),
//! `t` [B] f32 (timesteps), `tokens` [B, 8] u32 (prompt word ids). Output: `context`
//! [B, 8, 64] (the word encoder's) and `out` [B, 9, H, W] (the U-Net's).
//!
//! `cargo run --release -p matany-models --example compact_forward -- estimator|refiner MODEL IN OUT`
#![allow(clippy::print_stdout, clippy::print_stderr, missing_docs)]

use std::collections::HashMap;
use std::path::Path;
use std::process::ExitCode;

use candle_core::{Device, Tensor};
use matany_models::compact::{CompactModel, Role};

fn run(role: &str, model: &Path, input: &Path, output: &Path) -> Result<(), String> {
    let role = match role {
        "estimator" => Role::Estimator,
        "refiner" => Role::Refiner,
        other => return Err(format!("role must be estimator or refiner, not {other:?}")),
    };
    let dev = Device::Cpu;
    let m = CompactModel::load(role, model, &dev).map_err(|e| e.to_string())?;
    let t = candle_core::safetensors::load(input, &dev).map_err(|e| format!("{}: {e}", input.display()))?;
    let get = |k: &str| t.get(k).cloned().ok_or_else(|| format!("{}: no tensor {k}", input.display()));
    let context = m.text.forward(&get("tokens")?).map_err(|e| e.to_string())?;
    let out = m.unet.forward(&get("sample")?, &get("t")?, &context).map_err(|e| e.to_string())?;
    let tensors: HashMap<String, Tensor> = [("context".to_string(), context), ("out".to_string(), out)].into();
    candle_core::safetensors::save(&tensors, output).map_err(|e| format!("{}: {e}", output.display()))
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [role, model, input, output] = args.as_slice() else {
        eprintln!("usage: compact_forward estimator|refiner MODEL.safetensors IN.safetensors OUT.safetensors");
        return ExitCode::from(2);
    };
    match run(role, Path::new(model), Path::new(input), Path::new(output)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
