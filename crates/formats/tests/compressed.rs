//! Compressed glTF: Draco geometry (KHR_draco_mesh_compression) and KTX2 textures
//! (KHR_texture_basisu: Basis Universal ETC1S and UASTC, and uncompressed KTX2) decode to the
//! uncompressed originals within each codec's error, and corrupt streams are errors that name
//! the file and the JSON path, never a crash.
//!
//! Two sources of compressed files:
//! - tests/data/ holds a few tiny ones (see tests/data/README.md), so these run everywhere;
//! - with tools/gltf-transform installed (`npm ci --prefix tools/gltf-transform`), the tests
//!   also compress the project's meshes and textures at test time with gltf-transform's
//!   Draco encoder and Binomial's basisu encoder. Without it they skip with a message, unless
//!   `MATANY_REQUIRE_GLTF_TRANSFORM=1` (CI), when they fail instead.
#![allow(clippy::unwrap_used, clippy::print_stderr, missing_docs)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use base64::Engine as _;
use image::RgbaImage;
use matany_formats::export::{ExportOptions, write_glb};
use matany_formats::{LoadOptions, load};
use matany_mesh::{Limits, Mesh, MeshError};
use serde_json::json;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

fn load_ok(p: &Path) -> matany_formats::Loaded {
    load(p, &LoadOptions::default()).unwrap_or_else(|e| panic!("{e}"))
}

/// The smooth test picture the Basis files are encoded from (gradients, a soft disc and an
/// alpha ramp: content a texture codec is made for, unlike noise).
fn basis_source(w: u32, h: u32) -> RgbaImage {
    RgbaImage::from_fn(w, h, |x, y| {
        let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
        let d = ((u - 0.6).powi(2) + (v - 0.4).powi(2)).sqrt();
        let disc = (1.0 - (d * 4.0).min(1.0)) * 120.0;
        image::Rgba([(40.0 + 180.0 * u + disc * 0.5) as u8, (60.0 + 150.0 * v) as u8, (200.0 - 120.0 * u + disc * 0.4) as u8, (255.0 - 150.0 * v) as u8])
    })
}

// ---------------------------------------------------------------------------------------
// The npm tools.

/// gltf-transform's CLI and the basisu encoder from tools/gltf-transform.
struct Tools {
    gltf_transform: PathBuf,
    basisu: PathBuf,
}

fn tools() -> Option<Tools> {
    let root = common::workspace().join("tools/gltf-transform/node_modules");
    let arch = if cfg!(target_arch = "aarch64") { "arm64" } else { "x64" };
    let t = Tools { gltf_transform: root.join(".bin/gltf-transform"), basisu: root.join(format!("basisu/bin/linux/{arch}/basisu")) };
    if t.gltf_transform.exists() && t.basisu.exists() {
        return Some(t);
    }
    if std::env::var_os("MATANY_REQUIRE_GLTF_TRANSFORM").is_some_and(|v| v != "0") {
        panic!("MATANY_REQUIRE_GLTF_TRANSFORM is set but tools/gltf-transform is not installed: run `npm ci --prefix tools/gltf-transform`");
    }
    eprintln!("skipping: run `npm ci --prefix tools/gltf-transform` to compress test meshes and textures with gltf-transform and basisu");
    None
}

fn run(cmd: &mut Command) {
    let out = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    assert!(out.status.success(), "{cmd:?} failed:\n{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
}

impl Tools {
    /// `gltf-transform draco input output ARGS`.
    fn draco(&self, input: &Path, output: &Path, args: &[&str]) {
        self.transform("draco", input, output, args);
    }

    /// `gltf-transform COMMAND input output ARGS`.
    fn transform(&self, command: &str, input: &Path, output: &Path, args: &[&str]) {
        run(Command::new(&self.gltf_transform).arg(command).arg(input).arg(output).args(args));
    }

    /// `gltf-transform copy input output`: which writes the geometry uncompressed.
    fn copy(&self, input: &Path, output: &Path) {
        run(Command::new(&self.gltf_transform).arg("copy").arg(input).arg(output));
    }

    /// `basisu -ktx2 ARGS` on a PNG; returns the KTX2 file's bytes.
    fn basisu(&self, png: &Path, args: &[&str]) -> Vec<u8> {
        let out = png.with_extension(format!("{}.ktx2", args.join("").replace('-', "_")));
        run(Command::new(&self.basisu).current_dir(png.parent().unwrap()).args(["-ktx2", "-file"]).arg(png).args(args).arg("-output_file").arg(&out));
        std::fs::read(out).unwrap()
    }

    /// The base level as Binomial's own transcoder decodes it (`basisu -unpack`), through a
    /// target that keeps the codec's texels exactly: ASTC 4×4 for UASTC (a lossless
    /// transcode) and ETC2 RGBA for ETC1S (ETC1S is a subset of ETC1, its alpha of EAC).
    fn reference_texels(&self, ktx2: &[u8], dir: &Path, uastc: bool) -> RgbaImage {
        let work = dir.join("unpack");
        let _ = std::fs::remove_dir_all(&work);
        std::fs::create_dir(&work).unwrap();
        std::fs::write(work.join("t.ktx2"), ktx2).unwrap();
        run(Command::new(&self.basisu).current_dir(&work).args(["-unpack", "t.ktx2", "-no_ktx"]));
        let target = if uastc { "ASTC_RGBA" } else { "ETC2_RGBA" };
        image::open(work.join(format!("t_unpacked_rgba_{target}_0_0000.png"))).unwrap().to_rgba8()
    }
}

// ---------------------------------------------------------------------------------------
// Geometry comparison.

/// Draco's quantization settings as given to the encoder (gltf-transform's defaults: 14, 12
/// and 10 bits).
#[derive(Clone, Copy)]
struct Bits {
    position: u32,
    texcoord: u32,
    normal: u32,
}

const DEFAULT_BITS: Bits = Bits { position: 14, texcoord: 12, normal: 10 };

fn extent<const N: usize>(v: &[[f32; N]]) -> f32 {
    (0..N)
        .map(|k| {
            let (lo, hi) = v.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| (lo.min(p[k]), hi.max(p[k])));
            hi - lo
        })
        .fold(0.0, f32::max)
}

fn dist<const N: usize>(a: [f32; N], b: [f32; N]) -> f32 {
    (0..N).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>().sqrt()
}

fn angle_deg(a: [f32; 3], b: [f32; 3]) -> f32 {
    let dot = (0..3).map(|k| a[k] * b[k]).sum::<f32>() / (dist(a, [0.0; 3]) * dist(b, [0.0; 3]));
    dot.clamp(-1.0, 1.0).acos().to_degrees()
}

/// A triangle by vertex ids, rotated to start at its smallest (winding kept).
fn canonical(t: [u32; 3]) -> [u32; 3] {
    let r = (0..3).min_by_key(|&i| t[i]).unwrap();
    [t[r], t[(r + 1) % 3], t[(r + 2) % 3]]
}

/// Asserts that `decoded` is `original` through Draco: every decoded vertex lies within the
/// quantization error of an original one (positions within the bounding box's diagonal /
/// 2^bits, UVs within their range / 2^bits per component, normals within the octahedral
/// step's angle), and the triangles, as sets of original vertices, are the same.
fn assert_draco_matches(name: &str, original: &Mesh, decoded: &Mesh, bits: Bits) {
    assert_eq!(decoded.triangle_count(), original.triangle_count(), "{name}: triangle count");
    assert_eq!(decoded.uv_sets.len(), original.uv_sets.len(), "{name}: UV sets");
    let b = original.bounds().unwrap();
    let pos_tol = dist(b.max, b.min) / (1u32 << bits.position) as f32;
    let uv_tol: Vec<f32> = original.uv_sets.iter().map(|s| extent(s).max(1e-6) / (1u32 << bits.texcoord) as f32).collect();
    // The octahedral grid's step is 2 / 2^bits over a square of side 2 (spanning 180°); half a
    // step along both axes, with the map's stretch of at most 2, bounds the angle.
    let normal_tol = 2.0 * 90.0 * 2.0 / (1u32 << bits.normal) as f32;
    // Originals welded by exact equality, so that duplicate vertices count as one.
    let mut weld: Vec<u32> = (0..original.positions.len() as u32).collect();
    let key = |i: usize| {
        let mut k: Vec<u32> = original.positions[i].iter().map(|c| c.to_bits()).collect();
        original.uv_sets.iter().for_each(|s| k.extend(s[i].iter().map(|c| c.to_bits())));
        if let Some(n) = original.normals.get(i) {
            k.extend(n.iter().map(|c| c.to_bits()));
        }
        k
    };
    let mut first = std::collections::HashMap::new();
    for i in 0..original.positions.len() {
        weld[i] = *first.entry(key(i)).or_insert(i as u32);
    }
    // Each decoded vertex's nearest original, by position, UVs and normal in tolerance units.
    let cost = |d: usize, o: usize| {
        let mut c = dist(decoded.positions[d], original.positions[o]) / pos_tol;
        for (s, tol) in uv_tol.iter().enumerate() {
            c += dist(decoded.uv_sets[s][d], original.uv_sets[s][o]) / tol;
        }
        if !original.normals.is_empty() {
            c += angle_deg(decoded.normals[d], original.normals[o]) / normal_tol;
        }
        c
    };
    let within = |d: usize, o: usize| {
        dist(decoded.positions[d], original.positions[o]) <= pos_tol
            && uv_tol.iter().enumerate().all(|(s, tol)| (0..2).all(|k| (decoded.uv_sets[s][d][k] - original.uv_sets[s][o][k]).abs() <= *tol))
            && (original.normals.is_empty() || angle_deg(decoded.normals[d], original.normals[o]) <= normal_tol)
    };
    let (mut worst_p, mut worst_uv, mut worst_n) = (0f32, 0f32, 0f32);
    // Per decoded vertex, the (welded) originals it is within tolerance of, nearest first:
    // at coarse quantization, distinct originals can be closer than one step.
    let mut candidates: Vec<Vec<u32>> = Vec::with_capacity(decoded.positions.len());
    for d in 0..decoded.positions.len() {
        let o = (0..original.positions.len()).min_by(|&a, &b| cost(d, a).total_cmp(&cost(d, b))).unwrap();
        let dp = dist(decoded.positions[d], original.positions[o]);
        assert!(dp <= pos_tol, "{name}: vertex {d} is {dp} from the nearest original ({o}), above {pos_tol}");
        worst_p = worst_p.max(dp);
        for (s, tol) in uv_tol.iter().enumerate() {
            for k in 0..2 {
                let du = (decoded.uv_sets[s][d][k] - original.uv_sets[s][o][k]).abs();
                assert!(du <= *tol, "{name}: vertex {d} TEXCOORD_{s} is off by {du}, above {tol}");
                worst_uv = worst_uv.max(du / tol);
            }
        }
        if !original.normals.is_empty() {
            let a = angle_deg(decoded.normals[d], original.normals[o]);
            assert!(a <= normal_tol, "{name}: vertex {d} normal is {a}° off, above {normal_tol}°");
            worst_n = worst_n.max(a);
        }
        let mut c = vec![weld[o]];
        for o2 in 0..original.positions.len() {
            if within(d, o2) && !c.contains(&weld[o2]) {
                c.push(weld[o2]);
            }
        }
        candidates.push(c);
    }
    // Every decoded triangle must take one original triangle (as welded vertices, winding
    // kept), each original used once.
    let mut remaining: std::collections::HashMap<[u32; 3], usize> = std::collections::HashMap::new();
    for t in &original.triangles {
        *remaining.entry(canonical(t.map(|i| weld[i as usize]))).or_default() += 1;
    }
    let mut unmatched = 0;
    for t in &decoded.triangles {
        let [a, b, c] = t.map(|i| &candidates[i as usize]);
        let found = a
            .iter()
            .flat_map(|&x| b.iter().flat_map(move |&y| c.iter().map(move |&z| canonical([x, y, z]))))
            .find(|k| remaining.get(k).is_some_and(|&n| n > 0));
        match found {
            Some(k) => *remaining.get_mut(&k).unwrap() -= 1,
            None => unmatched += 1,
        }
    }
    assert_eq!(unmatched, 0, "{name}: {unmatched} of {} decoded triangles are no original triangle", decoded.triangles.len());
    let want = original.triangles.len();
    eprintln!(
        "{name}: {want} triangles; worst position error {worst_p:.2e} (bound {pos_tol:.2e}), UV {:.0}% of its bound, normal {worst_n:.3}° (bound {normal_tol:.2}°)",
        worst_uv * 100.0
    );
}

// ---------------------------------------------------------------------------------------
// Texel comparison.

/// Mean absolute error per channel (0–255) of `got` against `want`.
fn mean_abs_error(got: &RgbaImage, want: &RgbaImage) -> [f64; 4] {
    assert_eq!(got.dimensions(), want.dimensions());
    let mut e = [0f64; 4];
    for (a, b) in got.pixels().zip(want.pixels()) {
        for k in 0..4 {
            e[k] += (a[k] as f64 - b[k] as f64).abs();
        }
    }
    e.map(|x| x / (want.width() * want.height()) as f64)
}

/// A unit quad with UVs, as a glTF buffer: positions at 0, UVs at 48, indices at 80.
fn quad_buffer() -> Vec<u8> {
    let mut b = common::f32_bytes(&[0., 0., 0., 1., 0., 0., 1., 1., 0., 0., 1., 0.]);
    b.extend(common::f32_bytes(&[0., 1., 1., 1., 1., 0., 0., 0.]));
    b.extend(common::u16_bytes(&[0, 1, 2, 0, 2, 3]));
    b
}

/// A glTF quad whose base colour and metallic-roughness textures show `image` (a glTF image
/// object) through KHR_texture_basisu, with an optional core fallback image.
fn basisu_gltf(path: &Path, image: serde_json::Value, fallback: Option<serde_json::Value>) {
    let mut images = vec![image];
    let mut texture = json!({ "extensions": { "KHR_texture_basisu": { "source": 0 } } });
    if let Some(f) = fallback {
        images.push(f);
        texture["source"] = json!(1);
    }
    common::write_gltf(
        path,
        &quad_buffer(),
        json!({
            "extensionsUsed": ["KHR_texture_basisu"],
            "extensionsRequired": ["KHR_texture_basisu"],
            "bufferViews": [
                { "buffer": 0, "byteOffset": 0, "byteLength": 48 },
                { "buffer": 0, "byteOffset": 48, "byteLength": 32 },
                { "buffer": 0, "byteOffset": 80, "byteLength": 12 }
            ],
            "accessors": [
                { "bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0] },
                { "bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC2" },
                { "bufferView": 2, "componentType": 5123, "count": 6, "type": "SCALAR" }
            ],
            "images": images,
            "textures": [texture],
            "materials": [{ "pbrMetallicRoughness": { "baseColorTexture": { "index": 0 }, "metallicRoughnessTexture": { "index": 0 } } }],
            "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0, "TEXCOORD_0": 1 }, "indices": 2, "material": 0 }] }],
            "nodes": [{ "mesh": 0 }],
            "scenes": [{ "nodes": [0] }]
        }),
    );
}

/// Loads a KTX2 file's bytes through a glTF quad (as a file beside it), returning the base
/// colour texture as RGBA.
fn load_ktx2(dir: &Path, name: &str, ktx2: &[u8]) -> RgbaImage {
    std::fs::write(dir.join(format!("{name}.ktx2")), ktx2).unwrap();
    let gltf = dir.join(format!("{name}.gltf"));
    basisu_gltf(&gltf, json!({ "uri": format!("{name}.ktx2"), "mimeType": "image/ktx2" }), None);
    let l = load_ok(&gltf);
    let m = &l.mesh;
    let t = m.materials[0].base_color_texture.unwrap().texture;
    assert_eq!(m.materials[0].metallic_roughness_texture.unwrap().texture, t, "one image, decoded once");
    m.textures[t].image.to_rgba8()
}

/// KTX2 is decoded wherever a texture comes from: an MTL's `map_Kd` of a KTX2 file gives the
/// very texels the glTF path gives, and a corrupt one is refused naming the file.
#[test]
fn ktx2_textures_named_by_an_mtl_decode_as_through_gltf() {
    let dir = tempfile::tempdir().unwrap();
    for file in ["basis-etc1s.ktx2", "basis-uastc-zstd.ktx2"] {
        let ktx2 = std::fs::read(data(file)).unwrap();
        let via_gltf = load_ktx2(dir.path(), "g", &ktx2);
        std::fs::write(dir.path().join("t.ktx2"), &ktx2).unwrap();
        std::fs::write(dir.path().join("quad.mtl"), "newmtl m\nKd 1 1 1\nmap_Kd t.ktx2\n").unwrap();
        std::fs::write(dir.path().join("quad.obj"), "mtllib quad.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 1\nvt 1 1\nvt 1 0\nusemtl m\nf 1/1 2/2 3/3\n").unwrap();
        let l = load_ok(&dir.path().join("quad.obj"));
        assert!(l.warnings.is_empty(), "{file}: {:?}", l.warnings);
        let t = l.mesh.materials[0].base_color_texture.expect("a base colour texture").texture;
        assert_eq!(l.mesh.textures[t].image.to_rgba8(), via_gltf, "{file}");
    }
    let mut bad = std::fs::read(data("basis-etc1s.ktx2")).unwrap();
    bad.truncate(60);
    std::fs::write(dir.path().join("t.ktx2"), &bad).unwrap();
    let e = load_err(&dir.path().join("quad.obj"), &LoadOptions::default()).to_string();
    assert!(e.contains("t.ktx2") && e.contains("corrupt KTX2"), "{e}");
}

fn assert_texels_close(name: &str, got: &RgbaImage, want: &RgbaImage, bound: f64) {
    let e = mean_abs_error(got, want);
    eprintln!("{name}: mean absolute error per channel {e:.2?} (bound {bound})");
    assert!(e.iter().all(|&x| x <= bound), "{name}: mean absolute error {e:.2?} above {bound}");
}

/// Mean absolute error bounds (0–255 per channel): UASTC is near-lossless; ETC1S trades
/// quality for size (one endpoint pair and selector set per block from shared codebooks).
const UASTC_MAE: f64 = 4.0;
const ETC1S_MAE: f64 = 8.0;

// ---------------------------------------------------------------------------------------
// Committed files.

/// The committed Draco spheres decode to `common::uv_sphere(0.5, 8, 16)`, which they were
/// made from (tests/data/README.md): edgebreaker and sequential connectivity.
#[test]
fn committed_draco_spheres_decode_within_quantization() {
    let original = common::uv_sphere(0.5, 8, 16);
    for file in ["sphere-draco-edgebreaker.glb", "sphere-draco-sequential.glb"] {
        let l = load_ok(&data(file));
        assert!(l.warnings.is_empty(), "{file}: {:?}", l.warnings);
        assert!(!l.mesh.normals_computed, "{file}: normals come from the stream");
        assert_draco_matches(file, &original, &l.mesh, DEFAULT_BITS);
    }
}

/// The committed UASTC (Zstandard-supercompressed) and ETC1S (BasisLZ) KTX2 files decode to
/// the picture they were encoded from within the codec's error; KHR_texture_basisu's source
/// wins over a core fallback, and a KTX2 image embedded as a data URI decodes too.
#[test]
fn committed_basis_ktx2_textures_decode_within_codec_error() {
    let dir = tempfile::tempdir().unwrap();
    let source = basis_source(30, 22);
    for (file, bound) in [("basis-uastc-zstd.ktx2", UASTC_MAE), ("basis-etc1s.ktx2", ETC1S_MAE)] {
        let bytes = std::fs::read(data(file)).unwrap();
        let got = load_ktx2(dir.path(), file.trim_end_matches(".ktx2"), &bytes);
        assert_texels_close(file, &got, &source, bound);
    }
    // A fallback PNG of other content is not what the texture shows.
    let bytes = std::fs::read(data("basis-uastc-zstd.ktx2")).unwrap();
    image::RgbaImage::new(4, 4).save(dir.path().join("fallback.png")).unwrap();
    let uri = format!("data:image/ktx2;base64,{}", base64::engine::general_purpose::STANDARD.encode(&bytes));
    let gltf = dir.path().join("fallback.gltf");
    basisu_gltf(&gltf, json!({ "uri": uri }), Some(json!({ "uri": "fallback.png" })));
    let l = load_ok(&gltf);
    let t = &l.mesh.textures[l.mesh.materials[0].base_color_texture.unwrap().texture];
    assert_eq!(t.image.width(), 30);
    assert_texels_close("data URI", &t.image.to_rgba8(), &source, UASTC_MAE);
}

/// Writes a one-level KTX2 file of an uncompressed format, Zstandard-supercompressed when
/// `zstd` (as a frame of raw blocks: what matters here is the container, not the ratio).
fn plain_ktx2(format: ktx2::Format, w: u32, h: u32, texels: &[u8], zstd: bool) -> Vec<u8> {
    let (basic, type_size) = ktx2::dfd::Basic::from_format(format).unwrap();
    let dfd_block = ktx2::dfd::Block::Basic(basic).to_vec();
    let mut dfd = ((4 + dfd_block.len()) as u32).to_le_bytes().to_vec();
    dfd.extend(dfd_block);
    let level = if zstd {
        // Frame header: single segment, 4-byte content size; then raw blocks of ≤ 128 KiB.
        let mut f = 0xFD2F_B528u32.to_le_bytes().to_vec();
        f.push(0xA0);
        f.extend((texels.len() as u32).to_le_bytes());
        let chunks: Vec<&[u8]> = texels.chunks(1 << 17).collect();
        for (i, c) in chunks.iter().enumerate() {
            let last = u32::from(i + 1 == chunks.len());
            f.extend(&((c.len() as u32) << 3 | last).to_le_bytes()[..3]);
            f.extend(*c);
        }
        f
    } else {
        texels.to_vec()
    };
    let dfd_offset = 80 + 24;
    let level_offset = (dfd_offset + dfd.len()).next_multiple_of(16);
    let header = ktx2::Header {
        format: Some(format),
        type_size,
        pixel_width: w,
        pixel_height: h,
        pixel_depth: 0,
        layer_count: 0,
        face_count: 1,
        level_count: 1,
        supercompression_scheme: zstd.then_some(ktx2::SupercompressionScheme::Zstandard),
        index: ktx2::Index {
            dfd_byte_offset: dfd_offset as u32,
            dfd_byte_length: dfd.len() as u32,
            kvd_byte_offset: 0,
            kvd_byte_length: 0,
            sgd_byte_offset: 0,
            sgd_byte_length: 0,
        },
    };
    let mut out = header.as_bytes().to_vec();
    out.extend(
        ktx2::LevelIndex { byte_offset: level_offset as u64, byte_length: level.len() as u64, uncompressed_byte_length: texels.len() as u64 }.as_bytes(),
    );
    out.extend(dfd);
    out.resize(level_offset, 0);
    out.extend(level);
    out
}

/// KTX2 holding uncompressed 8-bit texels decodes exactly, channels in RGBA order (BGR
/// formats swizzled, one- and two-channel formats as a GPU samples them), plain or
/// Zstandard-supercompressed.
#[test]
fn uncompressed_ktx2_formats_decode_exactly() {
    use ktx2::Format as F;
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (7, 5);
    let src = common::pattern(w, h, 3).to_rgba8();
    let pick = |channels: &[usize]| -> Vec<u8> { src.pixels().flat_map(|p| channels.iter().map(|&c| p[c]).collect::<Vec<_>>()).collect() };
    type Expect = Box<dyn Fn(&image::Rgba<u8>) -> [u8; 4]>;
    let cases: Vec<(&str, F, Vec<u8>, bool, Expect)> = vec![
        ("rgba8-srgb", F::R8G8B8A8_SRGB, pick(&[0, 1, 2, 3]), false, Box::new(|p| p.0)),
        ("rgba8-unorm-zstd", F::R8G8B8A8_UNORM, pick(&[0, 1, 2, 3]), true, Box::new(|p| p.0)),
        ("bgra8", F::B8G8R8A8_SRGB, pick(&[2, 1, 0, 3]), false, Box::new(|p| p.0)),
        ("rgb8-zstd", F::R8G8B8_SRGB, pick(&[0, 1, 2]), true, Box::new(|p| [p[0], p[1], p[2], 255])),
        ("rg8", F::R8G8_UNORM, pick(&[0, 1]), false, Box::new(|p| [p[0], p[1], 0, 255])),
        ("r8", F::R8_UNORM, pick(&[0]), false, Box::new(|p| [p[0], 0, 0, 255])),
    ];
    for (name, format, texels, zstd, expect) in cases {
        let got = load_ktx2(dir.path(), name, &plain_ktx2(format, w, h, &texels, zstd));
        let want = RgbaImage::from_fn(w, h, |x, y| image::Rgba(expect(src.get_pixel(x, y))));
        assert_eq!(got.as_raw(), want.as_raw(), "{name}");
    }
}

fn load_err(p: &Path, options: &LoadOptions) -> MeshError {
    match std::panic::catch_unwind(|| load(p, options)) {
        Ok(Ok(_)) => panic!("{} loaded", p.display()),
        Ok(Err(e)) => e,
        Err(_) => panic!("{}: the loader panicked", p.display()),
    }
}

/// What cannot be decoded is refused by name: block-compressed KTX2 formats, cubemaps; and
/// a base level above `max_texture_pixels` is refused from the header alone.
#[test]
fn unsupported_and_oversized_ktx2_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let opts = LoadOptions::default();
    let mut bc7 = plain_ktx2(ktx2::Format::R8G8B8A8_SRGB, 4, 4, &[0; 64], false);
    bc7[12..16].copy_from_slice(&ktx2::Format::BC7_SRGB_BLOCK.value().to_le_bytes());
    std::fs::write(dir.path().join("bc7.ktx2"), &bc7).unwrap();
    basisu_gltf(&dir.path().join("bc7.gltf"), json!({ "uri": "bc7.ktx2" }), None);
    let e = load_err(&dir.path().join("bc7.gltf"), &opts);
    assert!(matches!(e, MeshError::Unsupported { .. }) && e.to_string().contains("BC7_SRGB_BLOCK") && e.to_string().contains("bc7.gltf at images[0]"), "{e}");

    let mut cube = plain_ktx2(ktx2::Format::R8G8B8A8_SRGB, 4, 4, &[0; 64], false);
    cube[36..40].copy_from_slice(&6u32.to_le_bytes());
    std::fs::write(dir.path().join("cube.ktx2"), &cube).unwrap();
    basisu_gltf(&dir.path().join("cube.gltf"), json!({ "uri": "cube.ktx2" }), None);
    let e = load_err(&dir.path().join("cube.gltf"), &opts);
    assert!(matches!(e, MeshError::Unsupported { .. }) && e.to_string().contains("cubemap"), "{e}");

    std::fs::copy(data("basis-etc1s.ktx2"), dir.path().join("big.ktx2")).unwrap();
    basisu_gltf(&dir.path().join("big.gltf"), json!({ "uri": "big.ktx2" }), None);
    let small = LoadOptions { limits: Limits { max_texture_pixels: 100, ..Limits::default() } };
    let e = load_err(&dir.path().join("big.gltf"), &small);
    assert!(matches!(e, MeshError::Limit { actual: 660, .. }), "{e}");
}

/// The committed Draco sphere as a .gltf (JSON and its binary chunk), to edit.
fn draco_sphere_gltf() -> (serde_json::Value, Vec<u8>) {
    let glb = std::fs::read(data("sphere-draco-edgebreaker.glb")).unwrap();
    let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    let json: serde_json::Value = serde_json::from_slice(&glb[20..20 + json_len]).unwrap();
    let bin_at = 20 + json_len;
    let bin_len = u32::from_le_bytes(glb[bin_at..bin_at + 4].try_into().unwrap()) as usize;
    (json, glb[bin_at + 8..bin_at + 8 + bin_len].to_vec())
}

fn write_edited(path: &Path, json: &serde_json::Value, bin: &[u8]) {
    let mut extra = json.clone();
    extra.as_object_mut().unwrap().remove("buffers");
    common::write_gltf(path, bin, extra);
}

/// The Draco stream's byte range in the sphere's buffer.
fn draco_range(json: &serde_json::Value) -> (usize, usize) {
    let view = json["meshes"][0]["primitives"][0]["extensions"]["KHR_draco_mesh_compression"]["bufferView"].as_u64().unwrap() as usize;
    let v = &json["bufferViews"][view];
    let at = v["byteOffset"].as_u64().unwrap_or(0) as usize;
    (at, at + v["byteLength"].as_u64().unwrap() as usize)
}

/// Corrupt Draco streams are errors naming the file and the stream's JSON path: truncated,
/// not Draco, a newer bitstream, a count past the limits; and no corruption of any byte
/// crashes the loader (some still decode: a flipped bit in a coordinate is a valid stream).
#[test]
fn corrupt_draco_streams_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let (json, bin) = draco_sphere_gltf();
    let (start, end) = draco_range(&json);
    let view = json["meshes"][0]["primitives"][0]["extensions"]["KHR_draco_mesh_compression"]["bufferView"].as_u64().unwrap();
    let at = "meshes[0].primitives[0].extensions.KHR_draco_mesh_compression.bufferView";
    let opts = LoadOptions::default();
    let case = |name: &str, json: &serde_json::Value, bin: &[u8]| {
        let p = dir.path().join(name);
        write_edited(&p, json, bin);
        let e = load_err(&p, &opts);
        assert!(e.to_string().contains(&format!("{name} at {at}")), "{name}: {e}");
        e
    };
    let mut truncated = json.clone();
    truncated["bufferViews"][view as usize]["byteLength"] = json!((end - start) / 2);
    let e = case("truncated.gltf", &truncated, &bin);
    assert!(e.to_string().contains("corrupt Draco stream"), "{e}");
    let mut b = bin.clone();
    b[start..start + 5].copy_from_slice(b"DRACX");
    case("magic.gltf", &json, &b);
    let mut b = bin.clone();
    b[start + 6] = 3;
    let e = case("version.gltf", &json, &b);
    assert!(matches!(e, MeshError::Unsupported { .. }) && e.to_string().contains("2.3"), "{e}");
    let e = load_err(&data("sphere-draco-edgebreaker.glb"), &LoadOptions { limits: Limits { max_triangles: 100, ..Limits::default() } });
    assert!(matches!(e, MeshError::Limit { .. }), "{e}");
    let mut b = bin.clone();
    b[start + (end - start) / 2..end].fill(0xff);
    case("overwritten.gltf", &json, &b);

    // Every byte of the stream, in turn, set to other values.
    let mut failures = 0;
    for i in start..end {
        for v in [0x00, 0xff, bin[i] ^ 0x10] {
            let mut b = bin.clone();
            b[i] = v;
            let p = dir.path().join("mutated.gltf");
            write_edited(&p, &json, &b);
            match std::panic::catch_unwind(|| load(&p, &opts)) {
                Ok(Ok(_)) => {}
                Ok(Err(e)) => {
                    failures += 1;
                    assert!(e.to_string().contains("mutated.gltf"), "{e}");
                }
                Err(_) => panic!("byte {} of the stream set to {v:#x}: the loader panicked", i - start),
            }
        }
    }
    assert!(failures > 0);
}

/// Truncated and corrupted KTX2 files are errors naming the file and image, never a crash.
/// The glb fuzz target's Draco find: a stream whose wrapped-difference range has its minimum
/// above its maximum, where the decoder's clamp panicked. Refused as corrupt, by the decoder's
/// own check rather than by catching the panic.
#[test]
fn a_draco_wrapped_range_with_min_above_max_is_refused_by_the_decoder() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/glb/draco-wrapped-range-min-above-max.glb");
    let e = load_err(&p, &LoadOptions::default()).to_string();
    assert!(e.contains("KHR_draco_mesh_compression") && e.contains("wrapped prediction range is empty or too wide"), "{e}");
}

/// The glb fuzz target's second Draco find: edgebreaker symbols claimed beyond the stream's
/// bits, where the bit reader indexed past its last byte. Refused as corrupt by the decoder.
#[test]
fn draco_symbols_past_the_end_of_their_bits_are_refused_by_the_decoder() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/glb/draco-edgebreaker-bits-past-the-end.glb");
    let e = load_err(&p, &LoadOptions::default()).to_string();
    assert!(e.contains("KHR_draco_mesh_compression") && e.contains("the symbol bits end before the symbols do"), "{e}");
}

#[test]
fn truncated_and_corrupt_ktx2_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let opts = LoadOptions::default();
    for file in ["basis-uastc-zstd.ktx2", "basis-etc1s.ktx2"] {
        let bytes = std::fs::read(data(file)).unwrap();
        basisu_gltf(&dir.path().join("t.gltf"), json!({ "uri": "t.ktx2" }), None);
        let step = (bytes.len() / 40).max(1);
        for len in (12..bytes.len()).step_by(step) {
            std::fs::write(dir.path().join("t.ktx2"), &bytes[..len]).unwrap();
            let e = load_err(&dir.path().join("t.gltf"), &opts);
            assert!(e.to_string().contains("t.gltf at images[0]") && e.to_string().contains("KTX2"), "{file} cut to {len} bytes: {e}");
        }
        for i in (0..bytes.len()).step_by(3) {
            for v in [0x00, 0xff, bytes[i] ^ 0x04] {
                let mut b = bytes.clone();
                b[i] = v;
                std::fs::write(dir.path().join("t.ktx2"), &b).unwrap();
                match std::panic::catch_unwind(|| load(&dir.path().join("t.gltf"), &opts)) {
                    Ok(Ok(_)) => {}
                    // A limit error names the file (limits are not where in it).
                    Ok(Err(e @ MeshError::Limit { .. })) => assert!(e.to_string().contains("t.gltf"), "{e}"),
                    Ok(Err(e)) => assert!(e.to_string().contains("t.gltf at images[0]"), "{e}"),
                    Err(_) => panic!("{file}: byte {i} set to {v:#x}: the loader panicked"),
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// Made at test time with gltf-transform and basisu.

/// The project's meshes compressed by gltf-transform's Draco encoder decode to what the
/// uncompressed files load as: the textured sphere the tests use (UV seams, MikkTSpace
/// tangents) and, when ../shared is there, real assets; with both connectivity encoders, at
/// the default, fastest and slowest decodable encoder speeds, and with coarser quantization.
#[test]
fn gltf_transform_draco_of_project_meshes_decodes_within_quantization() {
    let Some(tools) = tools() else { return };
    let dir = tempfile::tempdir().unwrap();
    let sphere = dir.path().join("sphere.glb");
    write_glb(&common::textured_sphere(), &sphere, &ExportOptions::default()).unwrap();
    let mut inputs = vec![sphere];
    for rel in ["WaterBottle/WaterBottle.gltf", "BoomBox/BoomBox.gltf"] {
        if let Some(p) = matany_testdata::asset(env!("CARGO_MANIFEST_DIR"), rel, "matany-formats compressed: Draco of real assets") {
            inputs.push(p);
        }
    }
    let coarse = Bits { position: 10, texcoord: 10, normal: 8 };
    let variants: [(&str, &[&str], Bits); 5] = [
        ("edgebreaker", &[], DEFAULT_BITS),
        ("sequential", &["--method", "sequential"], DEFAULT_BITS),
        ("fast", &["--encode-speed", "10", "--decode-speed", "10"], DEFAULT_BITS),
        ("slow", &["--encode-speed", "2", "--decode-speed", "2"], DEFAULT_BITS),
        ("coarse", &["--quantize-position", "10", "--quantize-texcoord", "10", "--quantize-normal", "8"], coarse),
    ];
    for input in &inputs {
        let original = load_ok(input).mesh;
        let stem = input.file_stem().unwrap().to_string_lossy().into_owned();
        for (variant, args, bits) in &variants {
            let out = dir.path().join(format!("{stem}-{variant}.glb"));
            tools.draco(input, &out, args);
            let decoded = load_ok(&out);
            let text = std::fs::read(&out).unwrap();
            assert!(text.windows(26).any(|w| w == b"KHR_draco_mesh_compression"), "{stem}-{variant}: not Draco-compressed");
            assert_draco_matches(&format!("{stem}-{variant}"), &original, &decoded.mesh, *bits);
            assert_eq!(decoded.mesh.materials.len(), original.materials.len());
            assert_eq!(decoded.mesh.textures.len(), original.textures.len());
        }
    }
    // Draco's slowest settings (speed 0–1) predict seamed attributes with the constrained
    // multi-parallelogram scheme, which the decoder lacks: refused by name, and the conversion
    // the message gives writes a file that loads.
    let slowest = dir.path().join("sphere-slowest.glb");
    tools.draco(&inputs[0], &slowest, &["--encode-speed", "0", "--decode-speed", "0"]);
    let e = load_err(&slowest, &LoadOptions::default()).to_string();
    assert!(e.contains("sphere-slowest.glb at meshes[0].primitives[0].extensions.KHR_draco_mesh_compression") && e.contains("unsupported Draco"), "{e}");
    assert!(e.contains("npx @gltf-transform/cli copy in.glb out.glb"), "{e}");
    let converted = dir.path().join("sphere-converted.glb");
    tools.copy(&slowest, &converted);
    assert_draco_matches("sphere-slowest, converted", &load_ok(&inputs[0]).mesh, &load_ok(&converted).mesh, DEFAULT_BITS);
}

/// KHR_mesh_quantization, as gltf-transform writes it alone (`quantize`) and under meshopt
/// compression (`meshopt`, which quantizes first, as gltfpack does): integer positions,
/// normals, tangents and UVs, with node transforms that undo the positions' scale, load
/// within the quantization's error of the uncompressed mesh. Without the extension listed,
/// integer positions are refused by name.
#[test]
fn gltf_transform_quantized_and_meshopt_meshes_load_within_quantization() {
    let Some(tools) = tools() else { return };
    let dir = tempfile::tempdir().unwrap();
    let sphere = dir.path().join("sphere.glb");
    write_glb(&common::textured_sphere(), &sphere, &ExportOptions::default()).unwrap();
    let mut inputs = vec![sphere];
    if let Some(p) = matany_testdata::asset(env!("CARGO_MANIFEST_DIR"), "WaterBottle/WaterBottle.gltf", "matany-formats compressed: quantized real asset") {
        inputs.push(p);
    }
    let coarse = Bits { position: 10, texcoord: 10, normal: 8 };
    // meshopt's default level ("high") also re-encodes normals and tangents with its
    // octahedral filter at 8 bits (gltf-transform's getMeshoptFilter); "medium" leaves them.
    let octahedral = Bits { normal: 8, ..DEFAULT_BITS };
    let variants: [(&str, &str, &[&str], Bits); 4] = [
        ("quantize", "quantize", &[], DEFAULT_BITS),
        ("quantize-coarse", "quantize", &["--quantize-position", "10", "--quantize-texcoord", "10", "--quantize-normal", "8"], coarse),
        ("meshopt-medium", "meshopt", &["--level", "medium"], DEFAULT_BITS),
        ("meshopt", "meshopt", &[], octahedral),
    ];
    for input in &inputs {
        let original = load_ok(input).mesh;
        let stem = input.file_stem().unwrap().to_string_lossy().into_owned();
        for (variant, command, args, bits) in &variants {
            let out = dir.path().join(format!("{stem}-{variant}.glb"));
            tools.transform(command, input, &out, args);
            let bytes = std::fs::read(&out).unwrap();
            assert!(bytes.windows(21).any(|w| w == b"KHR_mesh_quantization"), "{stem}-{variant}: not quantized");
            let decoded = load_ok(&out);
            assert_draco_matches(&format!("{stem}-{variant}"), &original, &decoded.mesh, *bits);
            assert_eq!(decoded.mesh.materials.len(), original.materials.len());
        }
    }
    // The same file with the extension's name removed from extensionsUsed/Required.
    let quantized = dir.path().join("sphere-quantize.glb");
    let glb_bytes = std::fs::read(&quantized).unwrap();
    let glb = gltf::Glb::from_slice(&glb_bytes).unwrap();
    let mut json: serde_json::Value = serde_json::from_slice(&glb.json).unwrap();
    for key in ["extensionsUsed", "extensionsRequired"] {
        if let Some(list) = json[key].as_array_mut() {
            list.retain(|e| e != "KHR_mesh_quantization");
        }
    }
    let unlisted = dir.path().join("unlisted.gltf");
    write_edited(&unlisted, &json, glb.bin.as_deref().unwrap());
    let e = load_err(&unlisted, &LoadOptions::default()).to_string();
    assert!(e.contains("unlisted.gltf at meshes[0].primitives[0].attributes.POSITION") && e.contains("needs KHR_mesh_quantization"), "{e}");
}

/// Textures encoded by Binomial's basisu to KTX2 decode within the codec's error, to the
/// very texels Binomial's own transcoder makes of them: UASTC
/// (Zstandard-supercompressed and plain, sRGB and linear) and ETC1S (with and without
/// mipmaps), of a picture with alpha at a size that is no multiple of the 4×4 blocks, and of
/// a real texture when ../shared is there.
#[test]
fn basisu_encoded_textures_decode_within_codec_error() {
    let Some(tools) = tools() else { return };
    let dir = tempfile::tempdir().unwrap();
    let mut sources = vec![("picture", basis_source(61, 37))];
    if let Some(p) = matany_testdata::asset(env!("CARGO_MANIFEST_DIR"), "BoomBox/BoomBox_baseColor.png", "matany-formats compressed: KTX2 of a real texture") {
        let full = image::open(p).unwrap().to_rgba8();
        sources.push(("boombox", image::imageops::crop_imm(&full, 700, 700, 96, 80).to_image()));
    }
    let variants: [(&str, &[&str], f64); 5] = [
        ("uastc-zstd", &["-uastc"], UASTC_MAE),
        ("uastc", &["-uastc", "-ktx2_no_zstandard"], UASTC_MAE),
        ("uastc-linear", &["-uastc", "-linear"], UASTC_MAE),
        ("etc1s", &[], ETC1S_MAE),
        ("etc1s-mipmaps", &["-mipmap"], ETC1S_MAE),
    ];
    for (name, source) in &sources {
        let png = dir.path().join(format!("{name}.png"));
        source.save(&png).unwrap();
        for (variant, args, bound) in &variants {
            let ktx2 = tools.basisu(&png, args);
            let got = load_ktx2(dir.path(), &format!("{name}-{variant}"), &ktx2);
            assert_texels_close(&format!("{name}-{variant}"), &got, source, *bound);
            let reference = tools.reference_texels(&ktx2, dir.path(), variant.starts_with("uastc"));
            assert!(got == reference, "{name}-{variant}: the texels differ from Binomial's transcoder's");
        }
    }
}

/// Remakes tests/data's compressed files (run by hand with the tools installed:
/// `cargo test -p matany-mesh --test compressed -- --ignored regenerate`).
#[test]
#[ignore]
fn regenerate_committed_data() {
    let tools = tools().expect("tools/gltf-transform is needed");
    let dir = tempfile::tempdir().unwrap();
    let sphere = dir.path().join("sphere.glb");
    write_glb(&common::uv_sphere(0.5, 8, 16), &sphere, &ExportOptions::default()).unwrap();
    tools.draco(&sphere, &data("sphere-draco-edgebreaker.glb"), &[]);
    tools.draco(&sphere, &data("sphere-draco-sequential.glb"), &["--method", "sequential"]);
    let png = dir.path().join("picture.png");
    basis_source(30, 22).save(&png).unwrap();
    std::fs::write(data("basis-uastc-zstd.ktx2"), tools.basisu(&png, &["-uastc"])).unwrap();
    std::fs::write(data("basis-etc1s.ktx2"), tools.basisu(&png, &[])).unwrap();
}
