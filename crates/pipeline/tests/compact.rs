//! The pipeline with the shipped compact models: what the paper's method promises users —
//! prompts steer texture-less meshes, and baked lighting is taken out of scanned textures.
#![allow(clippy::unwrap_used, clippy::print_stderr, missing_docs)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::Device;
use matany_formats::LoadOptions;
use matany_mesh::uv::{UnwrapOptions, unwrap};
use matany_mesh::{Material, Mesh, Texture, TextureRef, color, procedural};
use matany_models::compact::{CompactModel, Role};
use matany_pipeline::{CompactEstimator, CompactRefiner, InputKind, PaintOptions, Silent, paint};
use matany_render::camera::{REFERENCE_DISTANCE, reference_fov};
use matany_render::{Camera, Lighting, Materials, Pass, ViewOptions, render_view};
use matany_texture::UvAtlas;

fn models() -> (CompactEstimator, CompactRefiner) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/compact");
    let e = CompactModel::load(Role::Estimator, &dir.join("estimator.safetensors"), &Device::Cpu).unwrap();
    let p = CompactModel::load(Role::Estimator, &dir.join("estimator-prompt.safetensors"), &Device::Cpu).unwrap();
    let r = CompactModel::load(Role::Refiner, &dir.join("refiner.safetensors"), &Device::Cpu).unwrap();
    let est = CompactEstimator::new(e, "estimator".into()).unwrap().with_prompt_model(p, "prompt estimator".into()).unwrap();
    (est, CompactRefiner::new(r, "refiner".into()).unwrap())
}

fn mean_metallic(rm: &matany_render::Image, atlas: &UvAtlas) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for i in 0..atlas.len() {
        if atlas.in_chart(i) {
            s += rm.pixels[i][2] as f64;
            n += 1;
        }
    }
    s / n as f64
}

#[test]
fn a_gold_prompt_gives_a_more_metallic_barrel_than_a_wooden_one() {
    let (est, refiner) = models();
    let mut barrel = procedural::barrel();
    barrel.normalize();
    let barrel = unwrap(&barrel, &UnwrapOptions::for_size(256), &|_, _, _| true).unwrap().0;
    let run = |prompt: &str| {
        let views = [0.0, 90.0, 180.0, 270.0].map(|azim| matany_render::camera::View { azim, elev: 15.0 }).to_vec();
        let o = PaintOptions { prompt: prompt.into(), kind: Some(InputKind::TextureLess), views, uv_size: 256, refine_size: 64, ..PaintOptions::default() };
        let p = paint(&barrel, &est, Some(&refiner), None, &o, &mut Silent).unwrap();
        mean_metallic(&p.rm, &UvAtlas::new(&p.mesh, 256))
    };
    let (gold, wooden) = (run("a gold barrel"), run("a wooden barrel"));
    eprintln!("mean metallic: gold {gold:.3}, wooden {wooden:.3}");
    // Gold is a metal and wood is not: the prompt's word decides, whatever the texturer.
    assert!(gold >= 0.9 && wooden <= 0.1, "mean metallic: gold {gold:.3}, wooden {wooden:.3}");
}

fn shared_asset(rel: &str) -> Option<PathBuf> {
    matany_testdata::asset(env!("CARGO_MANIFEST_DIR"), rel, "matany-pipeline compact")
}

/// Albedo renders (sRGB, over white) and coverage of `mesh` from four sides.
fn albedo_views(mesh: &Mesh) -> Vec<(Vec<[f32; 4]>, Vec<f32>)> {
    let materials = Materials::new(mesh);
    [0.0f32, 90.0, 180.0, 270.0]
        .iter()
        .map(|&azim| {
            let cam = Camera::orbit(azim, 15.0, REFERENCE_DISTANCE, reference_fov());
            let opts = ViewOptions { size: 128, supersample: 2, ..ViewOptions::default() };
            let passes = render_view(mesh, &materials, &cam, &[Pass::Albedo, Pass::Mask], &Lighting::default(), None, &opts);
            let albedo =
                passes[0].1.pixels.iter().map(|p| [color::linear_to_srgb(p[0]), color::linear_to_srgb(p[1]), color::linear_to_srgb(p[2]), p[3]]).collect();
            (albedo, passes[1].1.pixels.iter().map(|p| p[3]).collect())
        })
        .collect()
}

fn albedo_rmse(a: &[(Vec<[f32; 4]>, Vec<f32>)], b: &[(Vec<[f32; 4]>, Vec<f32>)]) -> f64 {
    let (mut s, mut n) = (0.0f64, 0usize);
    for ((pa, ma), (pb, mb)) in a.iter().zip(b) {
        for i in 0..pa.len() {
            if ma[i] > 0.99 && mb[i] > 0.99 {
                for k in 0..3 {
                    s += ((pa[i][k] - pb[i][k]) as f64).powi(2);
                    n += 1;
                }
            }
        }
    }
    (s / n.max(1) as f64).sqrt()
}

#[test]
fn painting_a_scanned_style_texture_brings_the_albedo_closer_to_the_truth() {
    let Some(path) = shared_asset("WaterBottle/WaterBottle.gltf") else { return };
    let mut truth = matany_formats::load(&path, &LoadOptions::default()).unwrap().mesh;
    truth.normalize();
    // The "scan": the true albedo with strong directional light baked into one colour
    // texture, as a photogrammetry capture would carry it.
    let size = 512u32;
    let atlas = UvAtlas::new(&truth, size);
    let materials = Materials::new(&truth);
    let l = {
        let v = [0.5f32, 0.7, 0.5];
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        v.map(|c| c / n)
    };
    let mut lit = image::RgbImage::new(size, size);
    for i in 0..atlas.len() {
        if !atlas.in_chart(i) {
            continue;
        }
        let s = materials.surface(atlas.triangle[i], atlas.bary[i], atlas.normal[i]);
        let n = atlas.normal[i];
        let shade = 0.2 + 1.3 * (n[0] * l[0] + n[1] * l[1] + n[2] * l[2]).max(0.0);
        let px = s.base_color.map(|c| (color::linear_to_srgb((c * shade).clamp(0.0, 1.0)) * 255.0).round() as u8);
        lit.put_pixel(i as u32 % size, i as u32 / size, image::Rgb(px));
    }
    let mut scan = truth.clone();
    scan.textures = vec![Texture { name: "scan".into(), image: Arc::new(image::DynamicImage::ImageRgb8(lit)), source: None }];
    scan.materials = vec![Material { name: "scan".into(), base_color_texture: Some(TextureRef::uv0(0)), ..Material::default() }];
    scan.material_ids = vec![0; scan.triangles.len()];
    let (est, refiner) = models();
    let o = PaintOptions { kind: Some(InputKind::Scanned), uv_size: size, ..PaintOptions::default() };
    let painted = paint(&scan, &est, Some(&refiner), None, &o, &mut Silent).unwrap();
    let (t, s, p) = (albedo_views(&truth), albedo_views(&scan), albedo_views(&painted.mesh));
    let (lit_error, painted_error) = (albedo_rmse(&s, &t), albedo_rmse(&p, &t));
    eprintln!("albedo RMSE vs the truth: painted {painted_error:.4}, lit input {lit_error:.4}");
    assert!(painted_error < lit_error, "albedo RMSE vs the truth: painted {painted_error:.4}, lit input {lit_error:.4}");
}
