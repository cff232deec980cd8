//! Render benchmark: the 10 reference views of a 100K-triangle textured mesh at 768² —
//! G-buffer, unlit material passes, and lit images with shadows — in ms per view, triangles/s
//! and pixels/s, side by side with Blender Cycles rendering the same views (when `blender` is
//! on PATH; `bench/render_peer_blender.py`). Prints a Markdown table for BENCHMARKS.md.
//!
//! Run: `cargo bench -p matany-render --bench render` (MATANY_BENCH_NO_PEER=1 skips Blender).
#![allow(clippy::unwrap_used, clippy::print_stdout, clippy::print_stderr, missing_docs)]

use std::process::Command;
use std::sync::Arc;
use std::time::Instant;

use matany_formats::export::{ExportOptions, Placement, write_glb};
use matany_mesh::{Material, Mesh, Texture, TextureRef};
use matany_render::bvh::Bvh;
use matany_render::env::Environment;
use matany_render::{Camera, GBuffer, Light, Lighting, Materials, Pass, ToneMap, ViewOptions, ViewSet, render_view};

const SIZE: u32 = 768;
const LIGHT_SAMPLES: u32 = 16;

/// The point light and the white world the lit views have (the Blender peer gets the same).
const LIGHT_POSITION: [f32; 3] = [1.2, 1.8, 2.0];
const LIGHT_WATTS: f32 = 300.0;
const LIGHT_RADIUS: f32 = 0.1;
const WORLD_STRENGTH: f32 = 0.35;

/// A bumpy latitude-longitude sphere of exactly 100,000 triangles with UVs and a 1024²
/// base-colour texture.
fn textured_mesh() -> Mesh {
    let (rings, segments) = (201u32, 250u32);
    let mut m = Mesh::default();
    let mut uv = Vec::new();
    for i in 0..=rings {
        let theta = std::f32::consts::PI * i as f32 / rings as f32;
        for j in 0..=segments {
            let phi = std::f32::consts::TAU * j as f32 / segments as f32;
            let r = 0.5 + 0.03 * (7.0 * phi).sin() * (5.0 * theta).cos();
            m.positions.push([r * theta.sin() * phi.cos(), r * theta.cos(), r * theta.sin() * phi.sin()]);
            uv.push([j as f32 / segments as f32, i as f32 / rings as f32]);
        }
    }
    let row = segments + 1;
    for i in 0..rings {
        for j in 0..segments {
            let (a, b, c, d) = (i * row + j, i * row + j + 1, (i + 1) * row + j, (i + 1) * row + j + 1);
            if i != 0 {
                m.triangles.push([a, b, c]);
            }
            if i != rings - 1 {
                m.triangles.push([b, d, c]);
            }
        }
    }
    assert_eq!(m.triangles.len(), 100_000);
    m.uv_sets.push(uv);
    m.material_ids = vec![0; m.triangles.len()];
    let tex = image::RgbaImage::from_fn(1024, 1024, |x, y| image::Rgba([(x / 4) as u8, (y / 4) as u8, ((x ^ y) & 0xff) as u8, 255]));
    m.textures.push(Texture { name: "pattern".into(), image: Arc::new(image::DynamicImage::ImageRgba8(tex)), source: None });
    m.materials.push(Material { base_color_texture: Some(TextureRef::uv0(0)), metallic_factor: 0.0, roughness_factor: 0.5, ..Material::default() });
    m.recompute_normals();
    m
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Timings of matany's stages, in seconds per view (the BVH build once), and its lit images.
struct Timings {
    gbuffer: Vec<f64>,
    albedo: Vec<f64>,
    unlit: Vec<f64>,
    bvh: f64,
    lit: Vec<f64>,
    lit_images: Vec<image::RgbaImage>,
}

/// What Blender Cycles reported (its timings and version), and the mean sRGB value of the lit
/// images over pixels both cover: (matany's, Cycles').
#[derive(Default)]
struct PeerRun {
    report: Option<serde_json::Value>,
    agreement: Option<(f64, f64)>,
}

fn main() {
    let mesh = textured_mesh();
    let cameras = ViewSet::Objaverse10.cameras();
    let lighting = Lighting {
        lights: vec![Light::Point { position: LIGHT_POSITION, power: LIGHT_WATTS, color: [1.0; 3], radius: LIGHT_RADIUS }],
        environment: Some(Environment::uniform([1.0; 3], WORLD_STRENGTH)),
        shadows: true,
        light_samples: LIGHT_SAMPLES,
    };
    let threads = rayon::current_num_threads();
    let timings = time_matany(&mesh, &cameras, &lighting);
    eprintln!("matany done");

    // Peer: Blender Cycles on the same GLB, cameras and light.
    let blender = std::env::var_os("MATANY_BENCH_NO_PEER").is_none() && Command::new("blender").arg("--version").output().is_ok_and(|o| o.status.success());
    let peer = if blender {
        run_blender_peer(&mesh, &cameras, threads, &timings.lit_images)
    } else {
        eprintln!("Blender peer skipped (apt install blender to compare)");
        PeerRun::default()
    };
    print_table(&mesh, threads, &timings, &peer);
}

/// matany's G-buffers, unlit passes and lit images of every view, each timed.
fn time_matany(mesh: &Mesh, cameras: &[Camera], lighting: &Lighting) -> Timings {
    let materials = Materials::new(mesh);
    // Warm up (page in textures, build the DFG table).
    let _ = GBuffer::render(mesh, &cameras[0], 64, 64);

    let t = Instant::now();
    let mut gbuffer = Vec::new();
    for c in cameras {
        let s = Instant::now();
        std::hint::black_box(GBuffer::render(mesh, c, SIZE, SIZE));
        gbuffer.push(s.elapsed().as_secs_f64());
    }
    eprintln!("G-buffers: {:.2} s", t.elapsed().as_secs_f64());
    let unlit_passes = [Pass::Albedo, Pass::RoughnessMetallic, Pass::Bump, Pass::Normal, Pass::Position];
    let opts = ViewOptions { size: SIZE, ..ViewOptions::default() };
    let mut albedo = Vec::new();
    for c in cameras {
        let s = Instant::now();
        std::hint::black_box(render_view(mesh, &materials, c, &[Pass::Albedo], lighting, None, &opts));
        albedo.push(s.elapsed().as_secs_f64());
    }
    let mut unlit = Vec::new();
    for c in cameras {
        let s = Instant::now();
        std::hint::black_box(render_view(mesh, &materials, c, &unlit_passes, lighting, None, &opts));
        unlit.push(s.elapsed().as_secs_f64());
    }
    let s = Instant::now();
    let bvh = Bvh::new(&mesh.positions, &mesh.triangles);
    let bvh_s = s.elapsed().as_secs_f64();
    let mut lit = Vec::new();
    let mut lit_images = Vec::new();
    for (i, c) in cameras.iter().enumerate() {
        let s = Instant::now();
        // Standard view transform, as the Blender peer is set up, so the images compare.
        let view = ViewOptions { seed: i as u32, tone_map: ToneMap::Standard, ..opts.clone() };
        let img = render_view(mesh, &materials, c, &[Pass::Lit], lighting, Some(&bvh), &view).remove(0).1;
        lit.push(s.elapsed().as_secs_f64());
        lit_images.push(img.to_rgba8(true));
    }
    Timings { gbuffer, albedo, unlit, bvh: bvh_s, lit, lit_images }
}

/// Blender Cycles rendering the same views of the mesh (written as a GLB) with the same
/// light (`bench/render_peer_blender.py`), and how its lit images agree with `lit_images`.
fn run_blender_peer(mesh: &Mesh, cameras: &[Camera], threads: usize, lit_images: &[image::RgbaImage]) -> PeerRun {
    let dir = tempfile::tempdir().unwrap();
    let glb = dir.path().join("mesh.glb");
    write_glb(mesh, &glb, &ExportOptions { placement: Placement::Normalized, ..Default::default() }).unwrap();
    let setup = serde_json::json!({
        "eyes": cameras.iter().map(|c| c.eye).collect::<Vec<_>>(),
        "fov": cameras[0].fov_y,
        "threads": threads,
        "light_position": LIGHT_POSITION,
        "light_watts": LIGHT_WATTS,
        "light_radius": LIGHT_RADIUS,
        "world_strength": WORLD_STRENGTH,
    });
    let setup_path = dir.path().join("setup.json");
    std::fs::write(&setup_path, setup.to_string()).unwrap();
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench/render_peer_blender.py");
    eprintln!("Blender Cycles …");
    let out = Command::new("blender")
        .args(["-b", "--factory-startup", "-noaudio", "-P"])
        .arg(&script)
        .arg("--")
        .arg(&glb)
        .arg(dir.path())
        .arg(SIZE.to_string())
        .arg(LIGHT_SAMPLES.to_string())
        .arg(&setup_path)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let report = text.lines().find_map(|l| l.strip_prefix("MATANY_PEER ")).and_then(|j| serde_json::from_str(j).ok());
    let agreement = agreement(dir.path(), lit_images);
    if report.is_none() {
        eprintln!("Blender run failed:\n{}\n{}", text, String::from_utf8_lossy(&out.stderr));
    }
    PeerRun { report, agreement }
}

/// How closely the two renderers agree: mean 8-bit sRGB value over pixels both cover, of
/// `lit_images` and of the peer's `lit_NN.png` in `dir` (matany's, the peer's).
fn agreement(dir: &std::path::Path, lit_images: &[image::RgbaImage]) -> Option<(f64, f64)> {
    let (mut ours, mut theirs, mut n) = (0.0f64, 0.0f64, 0u64);
    for (i, img) in lit_images.iter().enumerate() {
        let Ok(b) = image::open(dir.join(format!("lit_{i:02}.png"))) else { continue };
        let b = b.to_rgba8();
        for (p, q) in img.pixels().zip(b.pixels()) {
            if p[3] == 255 && q[3] == 255 {
                ours += (p[0] as u32 + p[1] as u32 + p[2] as u32) as f64;
                theirs += (q[0] as u32 + q[1] as u32 + q[2] as u32) as f64;
                n += 3;
            }
        }
    }
    (n > 0).then(|| (ours / n as f64, theirs / n as f64))
}

/// The Markdown table for BENCHMARKS.md, with the notes under it.
fn print_table(mesh: &Mesh, threads: usize, timings: &Timings, peer: &PeerRun) {
    let px = (SIZE * SIZE) as f64;
    let tris = mesh.triangle_count() as f64;
    println!("Render, 10 objaverse views of a 100,000-triangle textured mesh at {SIZE}², {threads} threads (mean per view)\n");
    println!("| stage | matany ms/view | triangles/s | pixels/s | Blender Cycles ms/view | speed-up |");
    println!("|---|---:|---:|---:|---:|---:|");
    let row = |name: &str, t: f64, peer_t: Option<f64>| {
        let (p, r) = match peer_t {
            Some(p) => (format!("{:.0}", p * 1e3), format!("{:.1}×", p / t)),
            None => ("—".into(), "—".into()),
        };
        println!("| {name} | {:.0} | {:.1} M | {:.1} M | {p} | {r} |", t * 1e3, tris / t / 1e6, px / t / 1e6);
    };
    let report = peer.report.as_ref();
    let peer_mean = |k: &str| report.and_then(|p| p[k].as_array().map(|a| mean(&a.iter().filter_map(|v| v.as_f64()).collect::<Vec<_>>())));
    let bvh_s = timings.bvh;
    row("G-buffer (depth, normals, position, UV, ids, mask, similarity)", mean(&timings.gbuffer), None);
    row("albedo pass (unlit, G-buffer included)", mean(&timings.albedo), peer_mean("albedo_s"));
    row("five unlit passes (albedo, rm, bump, normal, position)", mean(&timings.unlit), None);
    row(&format!("lit, point light + white world, shadows, {LIGHT_SAMPLES} light samples"), mean(&timings.lit) + bvh_s / 10.0, peer_mean("lit_s"));
    println!(
        "\nBVH build {:.0} ms (counted in the lit row). Blender renders one albedo pass per view at 1 sample (its emission passes) and the lit image at {LIGHT_SAMPLES} samples{}.",
        bvh_s * 1e3,
        report.and_then(|p| p["version"].as_str().map(|v| format!(", Blender {v}"))).unwrap_or_default()
    );
    if let Some((ours, theirs)) = peer.agreement {
        println!(
            "Lit images agree with Cycles': mean sRGB value {ours:.1} (matany) vs {theirs:.1} (Cycles) over pixels both cover ({:+.1} %).",
            100.0 * (ours / theirs - 1.0)
        );
    }
}
