//! Helpers shared by the integration tests: the optional real assets, the Khronos validator,
//! and small meshes and glTF files the tests build themselves.
#![allow(dead_code, clippy::unwrap_used, clippy::print_stderr, missing_docs)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use base64::Engine as _;
use image::DynamicImage;
use matany_mesh::{Mesh, Texture, TextureRef};

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
}

/// `../shared/assets` beside the checkout, or None (with a message) when it is absent.
pub fn assets() -> Option<PathBuf> {
    matany_testdata::shared(env!("CARGO_MANIFEST_DIR"), "assets", "MATANY_ASSETS", "matany-formats tests")
}

/// Runs the Khronos glTF validator on `files`; returns the number of errors per file, or
/// None when the validator is not installed (and MATANY_REQUIRE_VALIDATOR is unset).
pub fn validate(files: &[PathBuf]) -> Option<Vec<(PathBuf, u64, String)>> {
    let tool = workspace().join("tools/gltf-validator");
    let installed = tool.join("node_modules/gltf-validator").is_dir();
    if !installed {
        if std::env::var_os("MATANY_REQUIRE_VALIDATOR").is_some() {
            panic!("MATANY_REQUIRE_VALIDATOR is set but the validator is missing: run `npm ci --prefix tools/gltf-validator`");
        }
        eprintln!("skipping validation: run `npm ci --prefix tools/gltf-validator` to install the Khronos glTF validator");
        return None;
    }
    let out = Command::new("node").arg(tool.join("validate.mjs")).args(files).output().expect("running node");
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let mut results = Vec::new();
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap_or_else(|e| panic!("validator output {line:?}: {e}"));
        results.push((PathBuf::from(v["file"].as_str().unwrap()), v["errors"].as_u64().unwrap(), line.to_string()));
    }
    assert_eq!(results.len(), files.len(), "validator stdout: {text}\nstderr: {}", String::from_utf8_lossy(&out.stderr));
    Some(results)
}

/// Asserts that the validator reports zero errors for every file (when it is installed).
pub fn assert_valid(files: &[PathBuf]) {
    if let Some(results) = validate(files) {
        for (file, errors, line) in results {
            assert_eq!(errors, 0, "{} has validation errors: {line}", file.display());
        }
    }
}

/// A deterministic RGBA8 test pattern: every texel different.
pub fn pattern(w: u32, h: u32, seed: u32) -> DynamicImage {
    DynamicImage::ImageRgba8(image::RgbaImage::from_fn(w, h, |x, y| {
        let k = x.wrapping_mul(73).wrapping_add(y.wrapping_mul(151)).wrapping_add(seed.wrapping_mul(97));
        image::Rgba([(x * 255 / w.max(1)) as u8, (y * 255 / h.max(1)) as u8, (k % 251) as u8, 255 - (k % 7) as u8])
    }))
}

/// A UV sphere of radius `r` with a seam (duplicated vertices) and UVs in [0, 1].
pub fn uv_sphere(r: f32, rings: u32, segments: u32) -> Mesh {
    matany_mesh::procedural::seamed_sphere(r, rings, segments)
}

/// The sphere with base-colour, metallic-roughness and normal textures.
pub fn textured_sphere() -> Mesh {
    let mut m = uv_sphere(0.5, 16, 32);
    m.textures = vec![
        Texture { name: "albedo".into(), image: Arc::new(pattern(64, 32, 1)), source: None },
        Texture { name: "mr".into(), image: Arc::new(pattern(32, 32, 2)), source: None },
        Texture { name: "normal".into(), image: Arc::new(flat_normal_map(16, 16)), source: None },
    ];
    let mat = &mut m.materials[0];
    mat.base_color_texture = Some(TextureRef::uv0(0));
    mat.metallic_roughness_texture = Some(TextureRef::uv0(1));
    mat.normal_texture = Some(TextureRef::uv0(2));
    mat.metallic_factor = 1.0;
    mat.roughness_factor = 1.0;
    m
}

/// A tangent-space normal map that is flat (0.5, 0.5, 1) with a little deterministic noise.
pub fn flat_normal_map(w: u32, h: u32) -> DynamicImage {
    DynamicImage::ImageRgb8(image::RgbImage::from_fn(w, h, |x, y| image::Rgb([128 + (x % 3) as u8, 128 + (y % 2) as u8, 255])))
}

/// Writes a minimal glTF document whose single buffer holds `bin`, embedded as a data URI,
/// merging `extra` (meshes, nodes, …) into the root.
pub fn write_gltf(path: &Path, bin: &[u8], extra: serde_json::Value) {
    let uri = format!("data:application/octet-stream;base64,{}", base64::engine::general_purpose::STANDARD.encode(bin));
    let mut doc = serde_json::json!({
        "asset": { "version": "2.0" },
        "buffers": [{ "byteLength": bin.len(), "uri": uri }],
    });
    for (k, v) in extra.as_object().unwrap() {
        doc[k] = v.clone();
    }
    std::fs::write(path, serde_json::to_vec_pretty(&doc).unwrap()).unwrap();
}

/// Little-endian bytes of f32s.
pub fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|f| f.to_le_bytes()).collect()
}

/// Little-endian bytes of u16s, padded to 4 bytes.
pub fn u16_bytes(v: &[u16]) -> Vec<u8> {
    let mut b: Vec<u8> = v.iter().flat_map(|f| f.to_le_bytes()).collect();
    while !b.len().is_multiple_of(4) {
        b.push(0);
    }
    b
}

pub fn approx(a: [f32; 3], b: [f32; 3], tol: f32) -> bool {
    (0..3).all(|k| (a[k] - b[k]).abs() <= tol * (1.0 + b[k].abs()))
}
