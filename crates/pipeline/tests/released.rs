//! The released-weights path, on the reference's tiny random-weight models
//! (../shared/fixtures/official) assembled into diffusers pipeline folders, as
//! `xanderhuang/material_estimator` and `material_refiner` are laid out.
#![allow(clippy::unwrap_used, clippy::print_stderr, missing_docs)]

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use matany_mesh::rng::Rng;
use matany_pipeline::{LatentEstimator, LatentRefiner, MaterialEstimator, MaterialMaps, UvRefiner, ViewCondition};
use matany_render::Image;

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

/// A diffusers folder around one of the tiny U-Nets: the tiny VAE and text encoder, a
/// byte-level vocabulary with CLIP's special tokens, and the reference DDPM scheduler.
pub fn pipeline_folder(fx: &Path, dir: &Path, unet: &str) -> PathBuf {
    let root = dir.join(unet);
    std::fs::create_dir_all(root.join("tokenizer")).unwrap();
    std::fs::create_dir_all(root.join("scheduler")).unwrap();
    for (name, src) in [("unet", unet), ("vae", "tiny_vae"), ("text_encoder", "tiny_text_encoder")] {
        std::os::unix::fs::symlink(fx.join(src), root.join(name)).unwrap();
    }
    std::fs::copy(fx.join("ddpm_x0_blend.scheduler_config.json"), root.join("scheduler/scheduler_config.json")).unwrap();
    std::fs::write(root.join("tokenizer/vocab.json"), r#"{"<|startoftext|>": 998, "<|endoftext|>": 999, "a</w>": 5}"#).unwrap();
    std::fs::write(root.join("tokenizer/merges.txt"), "#version: 0.2\n").unwrap();
    std::fs::write(
        root.join("model_index.json"),
        r#"{"_class_name": "StableDiffusionPipeline", "unet": ["diffusers", "UNet2DConditionModel"], "vae": ["diffusers", "AutoencoderKL"],
            "text_encoder": ["transformers", "CLIPTextModel"], "tokenizer": ["transformers", "CLIPTokenizer"], "scheduler": ["diffusers", "DDPMScheduler"]}"#,
    )
    .unwrap();
    root
}

fn pattern(size: u32, seed: u64) -> Image {
    let mut rng = Rng::new(seed);
    let mut img = Image::new(size, size, [1.0; 4]);
    for p in &mut img.pixels {
        *p = [rng.unit(), rng.unit(), rng.unit(), 1.0];
    }
    img
}

/// decode(encode(image)) through the tiny VAE, as the reference's latents round-trip.
fn vae_round_trip(fx: &Path, images: &[&Image]) -> Vec<Vec<[f32; 4]>> {
    let vae = matany_models::Vae::load(&fx.join("tiny_vae"), DType::F32, &Device::Cpu).unwrap();
    let s = images[0].width as usize;
    images
        .iter()
        .map(|img| {
            let v: Vec<f32> = (0..3).flat_map(|k| img.pixels.iter().map(move |p| p[k] * 2.0 - 1.0)).collect();
            let x = Tensor::from_vec(v, (1, 3, s, s), &Device::Cpu).unwrap();
            let lat = vae.encode(&x).unwrap();
            let out = vae.decode(&(lat / vae.config.scaling_factor).unwrap()).unwrap().affine(0.5, 0.5).unwrap().clamp(0.0, 1.0).unwrap();
            let o: Vec<f32> = out.flatten_all().unwrap().to_vec1().unwrap();
            (0..s * s).map(|i| [o[i], o[s * s + i], o[2 * s * s + i], 1.0]).collect()
        })
        .collect()
}

#[test]
fn a_fully_known_view_returns_the_known_maps_through_the_vae() {
    let Some(fx) = fixtures() else { return };
    let d = tempfile::tempdir().unwrap();
    let est = LatentEstimator::load(&pipeline_folder(&fx, d.path(), "tiny_estimator_unet"), 32, DType::F32, &Device::Cpu).unwrap();
    assert_eq!(est.view_size(), 32);
    let known = MaterialMaps { albedo: pattern(32, 1), rm: pattern(32, 2), bump: pattern(32, 3) };
    let keep = vec![1.0f32; 32 * 32];
    let (image, normal) = (pattern(32, 4), pattern(32, 5));
    let view = ViewCondition { image: &image, normal: &normal, confidence: &keep, known: Some((&known, &keep)), prompt: "" };
    // With the blend mask 1 everywhere, x₀ is the known latents at every step and the last
    // DDPM step (ᾱ_prev = 1, σ = 0) returns them exactly: the output is the VAE round trip.
    let out = est.estimate(&view, 3, &mut Rng::new(0)).unwrap();
    let expected = vae_round_trip(&fx, &known.as_array());
    for (k, (got, want)) in out.as_array().iter().zip(&expected).enumerate() {
        let err = got.pixels.iter().zip(want).flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]).abs())).fold(0.0f32, f32::max);
        // rm's R channel is set to 1 by convention.
        let err_gb = got.pixels.iter().zip(want).flat_map(|(a, b)| (1..3).map(move |c| (a[c] - b[c]).abs())).fold(0.0f32, f32::max);
        assert!(if k == 1 { err_gb } else { err } < 1e-4, "map {k}: max error {err} / {err_gb}");
    }
    // With nothing known the result depends on the noise: another seed, other maps.
    let free = ViewCondition { known: None, ..view };
    let a = est.estimate(&free, 2, &mut Rng::new(1)).unwrap();
    let b = est.estimate(&free, 2, &mut Rng::new(1)).unwrap();
    let c = est.estimate(&free, 2, &mut Rng::new(2)).unwrap();
    assert_eq!(a.albedo.pixels, b.albedo.pixels, "same seed, same maps");
    assert_ne!(a.albedo.pixels, c.albedo.pixels);
}

#[test]
fn the_refiner_runs_and_wrong_folders_are_refused_by_name() {
    let Some(fx) = fixtures() else { return };
    let d = tempfile::tempdir().unwrap();
    let refiner = LatentRefiner::load(&pipeline_folder(&fx, d.path(), "tiny_refiner_unet"), DType::F32, &Device::Cpu).unwrap();
    let coarse = MaterialMaps { albedo: pattern(32, 1), rm: pattern(32, 2), bump: pattern(32, 3) };
    let out = refiner.refine(&coarse, &pattern(32, 9), 2, &mut Rng::new(0)).unwrap();
    assert_eq!((out.albedo.width, out.bump.height), (32, 32));
    // An estimator folder is not a refiner, and vice versa.
    let e = LatentRefiner::load(&pipeline_folder(&fx, &d.path().join("x"), "tiny_estimator_unet"), DType::F32, &Device::Cpu).err().unwrap();
    assert!(e.to_string().contains("a refiner takes 28"), "{e}");
    let e = LatentEstimator::load(&d.path().join("tiny_refiner_unet"), 32, DType::F32, &Device::Cpu).err().unwrap();
    assert!(e.to_string().contains("an estimator takes 21"), "{e}");
}
