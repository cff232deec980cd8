//! Golden-tensor parity with the reference implementation (diffusers 0.28.2, PyTorch 2.4,
//! float32 on CPU, random small weights): ../shared/fixtures/official. Max |error| ≤ 1e-4.
#![allow(clippy::unwrap_used, clippy::print_stderr, missing_docs)]

use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use matany_models::TripleHeadUNet;

fn fixtures() -> Option<PathBuf> {
    let dir = std::env::var_os("MATANY_FIXTURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/fixtures/official"));
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("skipping: reference fixtures not found at {} (set MATANY_FIXTURES)", dir.display());
        None
    }
}

fn io(path: &std::path::Path) -> std::collections::HashMap<String, Tensor> {
    candle_core::safetensors::load(path, &Device::Cpu).unwrap()
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}

fn unet_parity(name: &str) {
    let Some(dir) = fixtures() else { return };
    let d = dir.join(name);
    let model = TripleHeadUNet::load(&d, DType::F32, &Device::Cpu).unwrap_or_else(|e| panic!("{e}"));
    let t = io(&d.join("io.safetensors"));
    let out = model.forward(&t["sample"], &t["timestep"], &t["encoder_hidden_states"]).unwrap();
    let err = max_abs_diff(&out, &t["output"]);
    eprintln!("{name}: max |error| {err:e}");
    assert!(err <= 1e-4, "{name}: max |error| {err}");
}

#[test]
fn estimator_unet_matches_the_reference() {
    unet_parity("tiny_estimator_unet");
}

#[test]
fn refiner_unet_matches_the_reference() {
    unet_parity("tiny_refiner_unet");
}
