//! The released-weights path, on the reference's tiny random-weight models
//! (../shared/fixtures/official) assembled into diffusers pipeline folders, as
//! `xanderhuang/material_estimator` and `material_refiner` are laid out.
#![allow(clippy::unwrap_used, clippy::print_stderr, missing_docs)]

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use matany_mesh::Mesh;
use matany_mesh::rng::Rng;
use matany_pipeline::coarse::{CoarseSampling, NEGATIVE};
use matany_pipeline::{
    CoarseTexturer, CoarseView, DepthControlTexturer, LatentEstimator, LatentRefiner, MaterialEstimator, MaterialMaps, UvRefiner, ViewCondition,
};
use matany_render::{GBuffer, Image};

fn fixtures() -> Option<PathBuf> {
    matany_testdata::shared(env!("CARGO_MANIFEST_DIR"), "fixtures/official", "MATANY_FIXTURES", "matany-pipeline released")
}

/// A diffusers folder around one of the tiny U-Nets: the tiny VAE and text encoder, a
/// byte-level vocabulary with CLIP's special tokens, and the reference DDPM scheduler.
pub fn pipeline_folder(fx: &Path, dir: &Path, unet: &str) -> PathBuf {
    let scheduler = std::fs::read_to_string(fx.join("ddpm_x0_blend.scheduler_config.json")).unwrap();
    folder_around(fx, &dir.join(unet), &fx.join(unet), &scheduler)
}

/// A diffusers folder at `root` around the U-Net folder `unet` with the tiny VAE and text
/// encoder and the scheduler config `scheduler`.
fn folder_around(fx: &Path, root: &Path, unet: &Path, scheduler: &str) -> PathBuf {
    std::fs::create_dir_all(root.join("tokenizer")).unwrap();
    std::fs::create_dir_all(root.join("scheduler")).unwrap();
    for (name, src) in [("unet", unet.to_path_buf()), ("vae", fx.join("tiny_vae")), ("text_encoder", fx.join("tiny_text_encoder"))] {
        std::os::unix::fs::symlink(src, root.join(name)).unwrap();
    }
    std::fs::write(root.join("scheduler/scheduler_config.json"), scheduler).unwrap();
    std::fs::write(root.join("tokenizer/vocab.json"), r#"{"<|startoftext|>": 998, "<|endoftext|>": 999, "a</w>": 5}"#).unwrap();
    std::fs::write(root.join("tokenizer/merges.txt"), "#version: 0.2\n").unwrap();
    std::fs::write(
        root.join("model_index.json"),
        r#"{"_class_name": "StableDiffusionPipeline", "unet": ["diffusers", "UNet2DConditionModel"], "vae": ["diffusers", "AutoencoderKL"],
            "text_encoder": ["transformers", "CLIPTextModel"], "tokenizer": ["transformers", "CLIPTokenizer"], "scheduler": ["diffusers", "DDPMScheduler"]}"#,
    )
    .unwrap();
    root.to_path_buf()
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
    let view = ViewCondition { image: &image, normal: &normal, confidence: &keep, known: Some((&known, &keep)), prompt: "", from_prompt: false };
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

/// The tiny VAE's latent of `img` (posterior mean × scaling factor), computed here from the
/// VAE alone.
fn latent_of(fx: &Path, img: &Image) -> Tensor {
    let vae = matany_models::Vae::load(&fx.join("tiny_vae"), DType::F32, &Device::Cpu).unwrap();
    let s = img.width as usize;
    let v: Vec<f32> = (0..3).flat_map(|k| img.pixels.iter().map(move |p| p[k] * 2.0 - 1.0)).collect();
    vae.encode(&Tensor::from_vec(v, (1, 3, s, s), &Device::Cpu).unwrap()).unwrap()
}

fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar().unwrap()
}

/// Which latent goes into which conditioning channel (official-pipeline.md §2–§3): a swap of
/// image and normal, of two maps, a mask in [0, 1] rather than [−1, 1] or sampled at the
/// block corner rather than its centre would each fail here.
#[test]
fn the_released_adapters_put_each_latent_in_its_conditioning_channel() {
    let Some(fx) = fixtures() else { return };
    let d = tempfile::tempdir().unwrap();
    let est = LatentEstimator::load(&pipeline_folder(&fx, d.path(), "tiny_estimator_unet"), 32, DType::F32, &Device::Cpu).unwrap();
    let vae_cfg: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(fx.join("tiny_vae/config.json")).unwrap()).unwrap();
    let f = 1usize << (vae_cfg["block_out_channels"].as_array().unwrap().len() - 1);
    assert!(f >= 2, "the test needs blocks with a centre other than their corner");
    let (s, ls) = (32usize, 32 / f);
    // Per block a value P (a pattern over blocks) at its centre pixel, 1 − P elsewhere.
    let p = |bx: usize, by: usize| (bx + 2 * by).is_multiple_of(3) as u8 as f32;
    let mask = |i: usize| {
        let (x, y) = (i % s, i / s);
        let centre = x % f == f / 2 && y % f == f / 2;
        if centre { p(x / f, y / f) } else { 1.0 - p(x / f, y / f) }
    };
    let confidence: Vec<f32> = (0..s * s).map(mask).collect();
    let keep: Vec<f32> = (0..s * s).map(|i| 1.0 - mask(i)).collect();
    let known = MaterialMaps { albedo: pattern(32, 1), rm: pattern(32, 2), bump: pattern(32, 3) };
    let (image, normal) = (pattern(32, 4), pattern(32, 5));
    let view = ViewCondition { image: &image, normal: &normal, confidence: &confidence, known: Some((&known, &keep)), prompt: "", from_prompt: false };
    let (cond, blend) = est.condition(&view).unwrap();
    assert_eq!(cond.dims(), &[1, 9, ls, ls]);
    assert!(max_diff(&cond.narrow(1, 0, 4).unwrap(), &latent_of(&fx, &image)) < 1e-5, "channels 0..4: the image");
    assert!(max_diff(&cond.narrow(1, 4, 4).unwrap(), &latent_of(&fx, &normal)) < 1e-5, "channels 4..8: the normal map");
    let want_mask: Vec<f32> = (0..ls * ls).map(|i| 2.0 * p(i % ls, i / ls) - 1.0).collect();
    assert_eq!(
        cond.narrow(1, 8, 1).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        want_mask,
        "channel 8: the confidence, centre-sampled, in [−1, 1]"
    );
    let (init, keep_latent) = blend.unwrap();
    for (k, map) in known.as_array().iter().enumerate() {
        assert!(max_diff(&init.narrow(1, 4 * k, 4).unwrap(), &latent_of(&fx, map)) < 1e-5, "known latents {}..{}: map {k}", 4 * k, 4 * k + 4);
    }
    let want_keep: Vec<f32> = (0..ls * ls).map(|i| 1.0 - p(i % ls, i / ls)).collect();
    assert_eq!(keep_latent.flatten_all().unwrap().to_vec1::<f32>().unwrap(), want_keep);

    let refiner = LatentRefiner::load(&pipeline_folder(&fx, d.path(), "tiny_refiner_unet"), DType::F32, &Device::Cpu).unwrap();
    let ccm = pattern(32, 9);
    let cond = refiner.condition(&known, &ccm).unwrap();
    assert_eq!(cond.dims(), &[1, 16, ls, ls]);
    for (k, img) in [&ccm, &known.albedo, &known.rm, &known.bump].into_iter().enumerate() {
        assert!(max_diff(&cond.narrow(1, 4 * k, 4).unwrap(), &latent_of(&fx, img)) < 1e-5, "refiner channels {}..{}", 4 * k, 4 * k + 4);
    }
}

/// SD-1.5's own scheduler file (PNDM, ε-prediction), which the coarse texture runs as DDIM.
const SD15_SCHEDULER: &str = r#"{"_class_name": "PNDMScheduler", "_diffusers_version": "0.6.0", "beta_end": 0.012, "beta_schedule": "scaled_linear",
    "beta_start": 0.00085, "num_train_timesteps": 1000, "set_alpha_to_one": false, "skip_prk_steps": true, "steps_offset": 1, "trained_betas": null, "clip_sample": false}"#;

/// The tiny SD-1.5-layout U-Net and depth ControlNet (crates/models/tests/fixtures) as an SD
/// folder and a ControlNet folder.
fn texturer(fx: &Path, dir: &Path) -> DepthControlTexturer {
    let sd15 = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/tests/fixtures/sd15_tiny");
    let root = folder_around(fx, &dir.join("sd15"), &sd15.join("unet"), SD15_SCHEDULER);
    DepthControlTexturer::load(&root, &sd15.join("controlnet"), DType::F32, &Device::Cpu).unwrap_or_else(|e| panic!("{e}"))
}

fn barrel_view(azim: f32, size: u32) -> (Mesh, GBuffer) {
    let mut mesh = matany_mesh::procedural::barrel();
    mesh.normalize();
    let camera = matany_render::Camera::orbit(azim, 0.0, matany_render::camera::REFERENCE_DISTANCE, matany_render::camera::reference_fov());
    let g = GBuffer::render(&mesh, &camera, size, size);
    (mesh, g)
}

#[test]
fn the_coarse_texture_keeps_known_pixels_and_follows_seed_prompt_and_depth() {
    let Some(fx) = fixtures() else { return };
    let d = tempfile::tempdir().unwrap();
    let tex = texturer(&fx, d.path());
    let (_, g) = barrel_view(0.0, 32);
    let known = pattern(32, 1);
    // The left half is known, the right half new.
    let keep: Vec<f32> = (0..32 * 32).map(|i| if i % 32 < 16 { 1.0 } else { 0.0 }).collect();
    let prompt = matany_pipeline::coarse::view_prompt(&matany_render::camera::View { azim: 0.0, elev: 0.0 }, "a wooden barrel");
    assert_eq!(prompt, "the front view of a wooden barrel, best quality, extremely detailed");
    let view = CoarseView { gbuffer: &g, known: &known, keep: &keep, prompt: &prompt, negative: NEGATIVE, sampling: CoarseSampling::Inpaint };
    let a = tex.texture(&view, 3, &mut Rng::new(1)).unwrap();
    let new = |img: &Image| -> Vec<[f32; 4]> { img.pixels.iter().enumerate().filter(|(i, _)| i % 32 >= 16).map(|(_, p)| *p).collect() };
    for i in 0..32 * 32 {
        if i % 32 < 16 {
            assert_eq!(a.pixels[i], known.pixels[i], "kept pixel {i} changed");
        }
    }
    assert_ne!(new(&a), new(&known), "new pixels were not generated");
    assert_eq!(new(&a), new(&tex.texture(&view, 3, &mut Rng::new(1)).unwrap()), "same seed, same texture");
    assert_ne!(new(&a), new(&tex.texture(&view, 3, &mut Rng::new(2)).unwrap()));
    // The depth ControlNet and the prompt steer the result.
    let (_, g2) = barrel_view(90.0, 32);
    let (_, g3) = barrel_view(0.0, 32);
    let mut flat = g3.clone();
    flat.depth.iter_mut().for_each(|z| *z = 1.0);
    assert_ne!(new(&a), new(&tex.texture(&CoarseView { gbuffer: &flat, ..view }, 3, &mut Rng::new(1)).unwrap()), "depth ignored");
    let other = matany_pipeline::coarse::view_prompt(&matany_render::camera::View { azim: 180.0, elev: 0.0 }, "a wooden barrel");
    assert!(other.starts_with("the back view"));
    assert_ne!(new(&a), new(&tex.texture(&CoarseView { prompt: &other, ..view }, 3, &mut Rng::new(1)).unwrap()), "prompt ignored");
    // All known: nothing is generated.
    let all = vec![1.0f32; 32 * 32];
    assert_eq!(tex.texture(&CoarseView { gbuffer: &g2, keep: &all, ..view }, 2, &mut Rng::new(3)).unwrap().pixels, known.pixels);

    // The reference's sampler: the decoded image everywhere (known pixels too, through the
    // VAE), SDEdit strength steering how much of the known image survives, the negative
    // prompt read.
    let reference = CoarseView { sampling: CoarseSampling::Reference { strength: 1.0 }, ..view };
    let r1 = tex.texture(&reference, 4, &mut Rng::new(1)).unwrap();
    assert_ne!(r1.pixels[..16], known.pixels[..16], "the reference returns the decoded image, not the known pixels");
    assert_eq!(r1.pixels, tex.texture(&reference, 4, &mut Rng::new(1)).unwrap().pixels, "same seed, same texture");
    let half = tex.texture(&CoarseView { sampling: CoarseSampling::Reference { strength: 0.5 }, ..reference }, 4, &mut Rng::new(1)).unwrap();
    assert_ne!(half.pixels, r1.pixels, "strength ignored");
    let neg = tex.texture(&CoarseView { negative: matany_pipeline::preset::N_PROMPT, ..reference }, 4, &mut Rng::new(1)).unwrap();
    assert_ne!(neg.pixels, r1.pixels, "negative prompt ignored");
    // Everything generated: strength 0 runs one step from the known image barely noised and
    // stays closer to it than a run from pure noise. (Everything kept, both are the known
    // image's VAE round trip: the last re-noise is to t − 1 = 0, x₀ itself.)
    let none = vec![0.0f32; 32 * 32];
    let dist = |img: &Image| img.pixels.iter().zip(&known.pixels).map(|(p, q)| (0..3).map(|c| (p[c] - q[c]).abs()).sum::<f32>()).sum::<f32>();
    let faint = tex.texture(&CoarseView { sampling: CoarseSampling::Reference { strength: 0.0 }, keep: &none, ..reference }, 4, &mut Rng::new(1)).unwrap();
    let full = tex.texture(&CoarseView { keep: &none, ..reference }, 4, &mut Rng::new(1)).unwrap();
    let kept =
        |s: f32| tex.texture(&CoarseView { sampling: CoarseSampling::Reference { strength: s }, keep: &all, ..reference }, 4, &mut Rng::new(1)).unwrap().pixels;
    assert_eq!(kept(0.0), kept(1.0));
    assert!(dist(&faint) < dist(&full), "strength 0: {} vs strength 1: {}", dist(&faint), dist(&full));
}

/// Records what the estimator is shown.
struct Recorder {
    seen: std::cell::RefCell<Vec<(Image, Vec<f32>)>>,
}

impl MaterialEstimator for Recorder {
    fn id(&self) -> String {
        "recorder".into()
    }
    fn view_size(&self) -> u32 {
        32
    }
    fn estimate(&self, view: &ViewCondition<'_>, _: usize, _: &mut Rng) -> Result<MaterialMaps, matany_pipeline::PipelineError> {
        self.seen.borrow_mut().push((view.image.clone(), view.confidence.to_vec()));
        let grey = Image::new(32, 32, [0.5, 0.5, 0.5, 1.0]);
        Ok(MaterialMaps { albedo: view.image.clone(), rm: grey.clone(), bump: grey })
    }
}

#[test]
fn texture_less_meshes_get_a_coarse_texture_and_are_estimated_as_generated_lighting() {
    let Some(fx) = fixtures() else { return };
    let d = tempfile::tempdir().unwrap();
    let tex = texturer(&fx, d.path());
    let (mesh, _) = barrel_view(0.0, 32);
    let views: Vec<matany_render::camera::View> = [(0.0, 0.0), (90.0, 0.0)].iter().map(|&(azim, elev)| matany_render::camera::View { azim, elev }).collect();
    let options = matany_pipeline::PaintOptions {
        kind: Some(matany_pipeline::InputKind::TextureLess),
        views,
        uv_size: 128,
        refine_size: 0,
        steps: Some(2),
        prompt: "a barrel".into(),
        ..Default::default()
    };
    let rec = Recorder { seen: Default::default() };
    let painted = matany_pipeline::paint(&mesh, &rec, None, Some(&tex), &options, &mut matany_pipeline::Silent).unwrap();
    let seen = rec.seen.borrow();
    assert_eq!(seen.len(), 2);
    let (_, g0) = barrel_view(0.0, 32);
    let object: Vec<usize> = (0..g0.len()).filter(|&i| g0.mask[i] > 0.99).collect();
    // Not clay: clay is grey; the generated texture has colour.
    let chroma = object.iter().map(|&i| (seen[0].0.pixels[i][0] - seen[0].0.pixels[i][2]).abs()).fold(0.0f32, f32::max);
    assert!(chroma > 0.02, "view 0 looks like grey clay (max |R − B| {chroma})");
    // The first view is all new (confidence 0 on the object); the second trusts what the
    // first one painted and nothing else.
    assert!(object.iter().all(|&i| seen[0].1[i] == 0.0));
    let (_, g1) = barrel_view(90.0, 32);
    let obj1: Vec<usize> = (0..g1.len()).filter(|&i| g1.mask[i] > 0.99).collect();
    let trusted = obj1.iter().filter(|&&i| seen[1].1[i] == 1.0).count();
    assert!(trusted > 0 && trusted < obj1.len(), "view 1 trusts {trusted} of {} object pixels", obj1.len());
    // Without the texturer, asked to use the estimator's prompt mode, the same run shows the
    // estimator clay.
    let rec2 = Recorder { seen: Default::default() };
    let estimator_mode = matany_pipeline::PaintOptions { texture_less: matany_pipeline::TextureLess::Estimator, ..options.clone() };
    matany_pipeline::paint(&mesh, &rec2, None, None, &estimator_mode, &mut matany_pipeline::Silent).unwrap();
    let clay = &rec2.seen.borrow()[0].0;
    assert!(object.iter().all(|&i| (clay.pixels[i][0] - clay.pixels[i][2]).abs() < 1e-6));
    assert_eq!(painted.albedo.width, 128);
}

#[test]
fn half_precision_weights_give_the_f32_results_to_half_precision() {
    let Some(fx) = fixtures() else { return };
    let d = tempfile::tempdir().unwrap();
    let root = pipeline_folder(&fx, d.path(), "tiny_estimator_unet");
    let known = MaterialMaps { albedo: pattern(32, 1), rm: pattern(32, 2), bump: pattern(32, 3) };
    let keep = vec![1.0f32; 32 * 32];
    let (image, normal) = (pattern(32, 4), pattern(32, 5));
    let half_keep: Vec<f32> = (0..32 * 32).map(|i| if i % 32 < 16 { 1.0 } else { 0.0 }).collect();
    let view = ViewCondition { image: &image, normal: &normal, confidence: &keep, known: Some((&known, &half_keep)), prompt: "", from_prompt: false };
    let run = |dtype| LatentEstimator::load(&root, 32, dtype, &Device::Cpu).unwrap().estimate(&view, 3, &mut Rng::new(4)).unwrap();
    let (full, half) = (run(DType::F32), run(DType::F16));
    for (a, b) in full.as_array().iter().zip(half.as_array()) {
        let err = a.pixels.iter().zip(&b.pixels).flat_map(|(p, q)| (0..3).map(move |c| (p[c] - q[c]).abs())).fold(0.0f32, f32::max);
        eprintln!("estimator f16 vs f32: max {err}");
        assert!(err > 0.0 && err < 0.03, "f16 differs from f32 by {err}");
    }
    let tex = {
        let sd15 = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/tests/fixtures/sd15_tiny");
        let root = folder_around(&fx, &d.path().join("sd15-half"), &sd15.join("unet"), SD15_SCHEDULER);
        DepthControlTexturer::load(&root, &sd15.join("controlnet"), DType::F16, &Device::Cpu).unwrap()
    };
    let (_, g) = barrel_view(0.0, 32);
    let blank = Image::new(32, 32, [1.0; 4]);
    let none = vec![0.0f32; 32 * 32];
    let out = tex
        .texture(
            &CoarseView { gbuffer: &g, known: &blank, keep: &none, prompt: "a barrel", negative: NEGATIVE, sampling: CoarseSampling::Inpaint },
            2,
            &mut Rng::new(0),
        )
        .unwrap();
    let full = texturer(&fx, d.path())
        .texture(
            &CoarseView { gbuffer: &g, known: &blank, keep: &none, prompt: "a barrel", negative: NEGATIVE, sampling: CoarseSampling::Inpaint },
            2,
            &mut Rng::new(0),
        )
        .unwrap();
    let err = out.pixels.iter().zip(&full.pixels).flat_map(|(p, q)| (0..3).map(move |c| (p[c] - q[c]).abs())).fold(0.0f32, f32::max);
    eprintln!("coarse texture f16 vs f32: max {err}");
    assert!(err > 0.0 && err < 0.05, "f16 coarse texture differs from f32 by {err}");
}

/// A DDIM-class scheduler file as SD-2.1's, `clip_sample` absent (diffusers' default: true).
const DDIM_NO_CLIP_KEY: &str = r#"{"_class_name": "DDIMScheduler", "num_train_timesteps": 1000, "beta_start": 0.00085, "beta_end": 0.012,
    "beta_schedule": "scaled_linear", "prediction_type": "v_prediction", "set_alpha_to_one": false, "steps_offset": 0}"#;

#[test]
fn schedulers_are_read_as_the_reference_loads_each_pipeline() {
    let Some(fx) = fixtures() else { return };
    let d = tempfile::tempdir().unwrap();
    // The refiner keeps the class the folder names, with the UV pipeline's load-time rewrites:
    // DDIM, steps_offset 1, no clipping.
    let root = folder_around(&fx, &d.path().join("refiner"), &fx.join("tiny_refiner_unet"), DDIM_NO_CLIP_KEY);
    let refiner = LatentRefiner::load(&root, DType::F32, &Device::Cpu).unwrap();
    let s = refiner.sampler().unwrap();
    assert!(s.starts_with("DDIMScheduler") && s.contains("steps_offset 1") && s.contains("clip_sample false") && !s.contains("blended"), "{s}");
    // The estimator always runs the reference's DDPM with the file verbatim (clip_sample's
    // default true, steps_offset 0) and the known region blended.
    let root = folder_around(&fx, &d.path().join("estimator"), &fx.join("tiny_estimator_unet"), DDIM_NO_CLIP_KEY);
    let est = LatentEstimator::load(&root, 32, DType::F32, &Device::Cpu).unwrap();
    let s = est.sampler().unwrap();
    assert!(s.starts_with("DDPMScheduler") && s.contains("steps_offset 0") && s.contains("clip_sample true") && s.contains("blended"), "{s}");
    // No class in the file: the one model_index.json names.
    let nameless = DDIM_NO_CLIP_KEY.replace(r#""_class_name": "DDIMScheduler", "#, "");
    let root = folder_around(&fx, &d.path().join("nameless"), &fx.join("tiny_refiner_unet"), &nameless);
    let index = std::fs::read_to_string(root.join("model_index.json")).unwrap().replace("DDPMScheduler", "DDIMScheduler");
    std::fs::write(root.join("model_index.json"), index).unwrap();
    assert!(LatentRefiner::load(&root, DType::F32, &Device::Cpu).unwrap().sampler().unwrap().starts_with("DDIMScheduler"));
    // A class matany does not run, and a variance the estimator cannot sample, are refused
    // at load with the folder named.
    let pndm = DDIM_NO_CLIP_KEY.replace("DDIMScheduler", "PNDMScheduler");
    let root = folder_around(&fx, &d.path().join("pndm"), &fx.join("tiny_refiner_unet"), &pndm);
    let e = LatentRefiner::load(&root, DType::F32, &Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("PNDMScheduler") && e.contains("pndm"), "{e}");
    let learned = DDIM_NO_CLIP_KEY.replace(r#""steps_offset": 0"#, r#""steps_offset": 0, "variance_type": "learned_range""#);
    let root = folder_around(&fx, &d.path().join("learned"), &fx.join("tiny_estimator_unet"), &learned);
    let e = LatentEstimator::load(&root, 32, DType::F32, &Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("learned_range") && e.contains("learned"), "{e}");
}

#[test]
fn latent_masks_take_each_blocks_centre_pixel_as_pil_nearest() {
    // A 16² ramp to 2²: PIL's NEAREST returns a[4,4], a[4,12], a[12,4], a[12,12].
    let ramp: Vec<f32> = (0..256).map(|i| i as f32).collect();
    assert_eq!(matany_pipeline::released::centre_samples(&ramp, 16, 16, 8), vec![4.0 * 16.0 + 4.0, 4.0 * 16.0 + 12.0, 12.0 * 16.0 + 4.0, 12.0 * 16.0 + 12.0]);
}

#[test]
fn the_reference_preset_re_textures_and_re_estimates_update_regions() {
    let Some(fx) = fixtures() else { return };
    let d = tempfile::tempdir().unwrap();
    let tex = texturer(&fx, d.path());
    let (mesh, _) = barrel_view(0.0, 32);
    let options = matany_pipeline::PaintOptions {
        kind: Some(matany_pipeline::InputKind::TextureLess),
        uv_size: 128,
        steps: Some(2),
        prompt: "a barrel".into(),
        ..Default::default()
    }
    .released(matany_pipeline::Preset::Reference);
    let rec = Recorder { seen: Default::default() };
    let painted = matany_pipeline::paint(&mesh, &rec, None, Some(&tex), &options, &mut matany_pipeline::Silent).unwrap();
    let updated: Vec<usize> = painted.views.iter().map(|v| v.updated_pixels).collect();
    assert_eq!(updated.len(), 10);
    // View 0 has nothing to update; later views overlapping earlier ones do, and each update
    // pass estimates the view a second time.
    assert_eq!(updated[0], 0);
    let passes = updated.iter().filter(|&&u| u > 0).count();
    assert!(passes > 0, "{updated:?}");
    assert_eq!(rec.seen.borrow().len(), 10 + passes);
    // The second estimate of a view trusts all but its new region, as the first.
    let seen = rec.seen.borrow();
    let k = updated.iter().position(|&u| u > 0).unwrap();
    let first = k + updated[..k].iter().filter(|&&u| u > 0).count();
    assert_eq!(seen[first].1, seen[first + 1].1);
    assert_ne!(seen[first].0.pixels, seen[first + 1].0.pixels, "the update pass re-textured nothing");
}
