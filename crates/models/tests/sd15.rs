//! The SD-1.5-layout U-Net with and without depth-ControlNet residuals against diffusers
//! 0.28.2 (tests/fixtures/make_sd15_tiny.py: tiny random models, float16 weights, float32
//! outputs). The fixture lives in the repository, so this runs on a fresh clone.
#![allow(clippy::unwrap_used, clippy::print_stderr, missing_docs)]

use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use matany_models::{ConditionUNet, ControlNet};

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/sd15_tiny")
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}

#[test]
fn sd15_unet_with_and_without_controlnet_matches_diffusers() {
    let d = fixture();
    let t = candle_core::safetensors::load(d.join("io.safetensors"), &Device::Cpu).unwrap();
    let unet = ConditionUNet::load(&d.join("unet"), DType::F32, &Device::Cpu).unwrap_or_else(|e| panic!("{e}"));
    let control = ControlNet::load(&d.join("controlnet"), DType::F32, &Device::Cpu).unwrap_or_else(|e| panic!("{e}"));
    let timestep = t["timestep"].to_dtype(DType::F32).unwrap();
    let context = &t["encoder_hidden_states"];
    let plain = unet.forward(&t["sample"], &timestep, context, None).unwrap();
    let e_plain = max_abs_diff(&plain, &t["output"]);
    let scale = t["scale"].to_vec1::<f32>().unwrap()[0] as f64;
    let residuals = control.forward(&t["sample"], &timestep, context, &t["controlnet_cond"], scale).unwrap();
    let controlled = unet.forward(&t["sample"], &timestep, context, Some(&residuals)).unwrap();
    let e_control = max_abs_diff(&controlled, &t["output_controlled"]);
    // The ControlNet must matter, or the second comparison would prove nothing.
    let effect = max_abs_diff(&t["output"], &t["output_controlled"]);
    eprintln!("plain {e_plain:e}, controlled {e_control:e}, control effect {effect}");
    assert!(effect > 0.1);
    assert!(e_plain <= 1e-4 && e_control <= 1e-4, "plain {e_plain}, controlled {e_control}");
}
