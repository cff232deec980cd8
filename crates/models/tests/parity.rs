//! Golden-tensor parity with the reference implementation (diffusers 0.28.2, PyTorch 2.4,
//! float32 on CPU, random small weights): ../shared/fixtures/official. Max |error| ≤ 1e-4.
#![allow(clippy::unwrap_used, clippy::print_stderr, missing_docs)]

use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use matany_models::TripleHeadUNet;

fn fixtures() -> Option<PathBuf> {
    matany_testdata::shared(env!("CARGO_MANIFEST_DIR"), "fixtures/official", "MATANY_FIXTURES", "matany-models parity")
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

#[test]
fn vae_encode_mean_and_decode_match_the_reference() {
    let Some(dir) = fixtures() else { return };
    let d = dir.join("tiny_vae");
    let vae = matany_models::Vae::load(&d, DType::F32, &Device::Cpu).unwrap_or_else(|e| panic!("{e}"));
    let t = io(&d.join("io.safetensors"));
    let mean = vae.encode_mean(&t["image"]).unwrap();
    let e1 = max_abs_diff(&mean, &t["latent_mode"]);
    let decoded = vae.decode(&t["latent_mode"]).unwrap();
    let e2 = max_abs_diff(&decoded, &t["decoded"]);
    eprintln!("vae: encode {e1:e}, decode {e2:e}");
    assert!(e1 <= 1e-4 && e2 <= 1e-4, "{e1} {e2}");
    // The conditioning latents are the mean times the scaling factor.
    let scaled = vae.encode(&t["image"]).unwrap();
    assert!(max_abs_diff(&scaled, &(&t["latent_mode"] * 0.18215).unwrap()) <= 1e-4);
}

#[test]
fn text_encoder_matches_the_reference() {
    let Some(dir) = fixtures() else { return };
    let d = dir.join("tiny_text_encoder");
    let clip = matany_models::ClipTextModel::load(&d, DType::F32, &Device::Cpu).unwrap_or_else(|e| panic!("{e}"));
    let t = io(&d.join("io.safetensors"));
    let out = clip.forward(&t["input_ids"]).unwrap();
    let err = max_abs_diff(&out, &t["last_hidden_state"]);
    eprintln!("clip: {err:e}");
    assert!(err <= 1e-4, "{err}");
}

#[test]
fn controlnet_residuals_match_the_reference() {
    let Some(dir) = fixtures() else { return };
    let d = dir.join("tiny_controlnet");
    let cn = matany_models::ControlNet::load(&d, DType::F32, &Device::Cpu).unwrap_or_else(|e| panic!("{e}"));
    let t = io(&d.join("io.safetensors"));
    let ts = Tensor::new(&[500f32], &Device::Cpu).unwrap();
    let r = cn.forward(&t["sample"], &ts, &t["encoder_hidden_states"], &t["controlnet_cond"], 1.0).unwrap();
    assert_eq!(r.down.len(), 12);
    let mut worst = max_abs_diff(&r.mid, &t["mid"]);
    for (k, res) in r.down.iter().enumerate() {
        worst = worst.max(max_abs_diff(res, &t[&format!("down_{k}")]));
    }
    eprintln!("controlnet: {worst:e}");
    assert!(worst <= 1e-4, "{worst}");
}

fn scalar_t(t: &Tensor) -> usize {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()[0] as usize
}

#[test]
fn ddpm_x0_blend_steps_match_the_reference() {
    use matany_models::scheduler::{Ddpm, SchedulerConfig};
    let Some(dir) = fixtures() else { return };
    let cfg = SchedulerConfig::from_file(&dir.join("ddpm_x0_blend.scheduler_config.json")).unwrap();
    let s = Ddpm::new(&cfg, 50).unwrap();
    let t = io(&dir.join("ddpm_x0_blend.safetensors"));
    let expect: Vec<usize> = t["timesteps"].to_vec1::<f32>().unwrap().iter().map(|&v| v as usize).collect();
    assert_eq!(s.timesteps, expect);
    for k in 0..4 {
        let out = s
            .step(
                &t[&format!("s{k}_model_output")],
                scalar_t(&t[&format!("s{k}_t")]),
                &t[&format!("s{k}_sample")],
                Some(&t[&format!("s{k}_noise")]),
                Some((&t["init_latents"], &t["masks"])),
            )
            .unwrap();
        let err = max_abs_diff(&out, &t[&format!("s{k}_prev")]);
        eprintln!("ddpm step {k}: {err:e}");
        assert!(err <= 1e-4, "step {k}: {err}");
    }
}

#[test]
fn ddim_vpred_steps_match_the_reference() {
    use matany_models::scheduler::{Ddim, SchedulerConfig};
    let Some(dir) = fixtures() else { return };
    let cfg = SchedulerConfig::from_file(&dir.join("ddim_vpred.scheduler_config.json")).unwrap();
    let s = Ddim::new(&cfg, 20).unwrap();
    let t = io(&dir.join("ddim_vpred.safetensors"));
    let expect: Vec<usize> = t["timesteps"].to_vec1::<f32>().unwrap().iter().map(|&v| v as usize).collect();
    assert_eq!(s.timesteps, expect);
    let mut x = t["sample0"].clone();
    for k in 0..3 {
        let step_t = scalar_t(&t[&format!("s{k}_t")]);
        let out = s.step(&t[&format!("s{k}_model_output")], step_t, &x).unwrap();
        let err = max_abs_diff(&out, &t[&format!("s{k}_prev")]);
        eprintln!("ddim step {k}: {err:e}");
        assert!(err <= 1e-4, "step {k}: {err}");
        x = t[&format!("s{k}_prev")].clone();
    }
}

/// Copies every file of `from` into `to`.
fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

#[test]
fn a_pipeline_folder_in_the_hub_cache_loads_offline() {
    use matany_models::folder::{DiffusionModel, ModelFolder, resolve};
    let Some(dir) = fixtures() else { return };
    let cache = tempfile::tempdir().unwrap();
    let repo = cache.path().join("models--xanderhuang--material_estimator");
    let snap = repo.join("snapshots/0123abcd");
    copy_dir(&dir.join("tiny_estimator_unet"), &snap.join("unet"));
    copy_dir(&dir.join("tiny_vae"), &snap.join("vae"));
    copy_dir(&dir.join("tiny_text_encoder"), &snap.join("text_encoder"));
    std::fs::create_dir_all(snap.join("scheduler")).unwrap();
    std::fs::copy(dir.join("ddpm_x0_blend.scheduler_config.json"), snap.join("scheduler/scheduler_config.json")).unwrap();
    std::fs::write(snap.join("model_index.json"), r#"{"_class_name": "StableDiffusionPipelineSwitcher", "unet": ["unet_2d_condition_share", "UNet2DConditionModelPBR"], "vae": ["diffusers", "AutoencoderKL"]}"#).unwrap();
    std::fs::create_dir_all(repo.join("refs")).unwrap();
    std::fs::write(repo.join("refs/main"), "0123abcd").unwrap();

    let root = resolve("xanderhuang/material_estimator", Some(cache.path())).unwrap();
    assert_eq!(root, snap);
    let folder = ModelFolder::open(&root).unwrap();
    assert_eq!(folder.components["unet"].1, "UNet2DConditionModelPBR");
    let m = DiffusionModel::load(&folder, DType::F32, &Device::Cpu).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(m.unet.sample_channels(), 21);
    assert!(m.text_encoder.is_some() && m.tokenizer.is_none());
    // Unknown ids and missing downloads say what to do.
    let e = resolve("someone/else", Some(cache.path())).unwrap_err().to_string();
    assert!(e.contains("matany download someone/else"), "{e}");
}

#[test]
fn bad_weights_are_reported_by_name_and_pickles_refused() {
    use std::collections::HashMap;
    let Some(dir) = fixtures() else { return };
    let work = tempfile::tempdir().unwrap();
    let unet = work.path().join("unet");
    copy_dir(&dir.join("tiny_estimator_unet"), &unet);
    let weights = unet.join("diffusion_pytorch_model.safetensors");
    let mut t: HashMap<String, Tensor> = candle_core::safetensors::load(&weights, &Device::Cpu).unwrap();
    // One tensor renamed (missing + unexpected), one mis-shaped.
    let w = t.remove("conv_down.weight").unwrap();
    t.insert("conv_down.wieght".into(), w);
    t.insert("conv_out.1.bias".into(), Tensor::zeros(5, DType::F32, &Device::Cpu).unwrap());
    candle_core::safetensors::save(&t, &weights).unwrap();
    let e = TripleHeadUNet::load(&unet, DType::F32, &Device::Cpu).unwrap_err().to_string();
    assert!(e.contains("missing tensor conv_down.weight"), "{e}");
    assert!(e.contains("conv_out.1.bias has shape [5]"), "{e}");
    assert!(e.contains("unexpected tensor(s): conv_down.wieght"), "{e}");

    std::fs::remove_file(&weights).unwrap();
    std::fs::write(unet.join("diffusion_pytorch_model.bin"), b"PK\x03\x04 not really").unwrap();
    let e = TripleHeadUNet::load(&unet, DType::F32, &Device::Cpu).unwrap_err().to_string();
    assert!(e.contains("pickle") && e.contains("safetensors"), "{e}");
}
