//! Small hostile inputs must not take the machine: each case is made here, run through the
//! real binary under an address-space cap and a time limit, and must end with the exit code
//! of its cause, a message naming the file and what is wrong, and nothing written.
#![allow(clippy::unwrap_used, clippy::print_stderr, missing_docs)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use serde_json::json;

/// The address-space cap every run here gets (KiB, `ulimit -v`): well under what the cases
/// would allocate unchecked (16 GiB, 6 GB, 4 GB), and enough for the binary itself.
const ADDRESS_SPACE_KIB: u64 = 3 << 20;
/// The most one refusal may take.
const REFUSAL_SECONDS: f64 = 5.0;

/// Runs `matany ARGS` under the cap; returns its output and how long it took.
fn capped(args: &[&str]) -> (Output, Duration) {
    let start = Instant::now();
    let out = Command::new("sh")
        .arg("-c")
        .arg(format!("ulimit -v {ADDRESS_SPACE_KIB} && exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_matany"))
        .args(args)
        .output()
        .unwrap();
    (out, start.elapsed())
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// `matany ARGS` must exit `code` within the refusal time, saying each of `says`, and leave
/// `out` absent.
fn refused(args: &[&str], code: i32, says: &[&str], out: &Path) {
    let (o, took) = capped(args);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(code), "{args:?}: {t}");
    for s in says {
        assert!(t.contains(s), "{args:?}: expected {s:?} in: {t}");
    }
    assert!(took.as_secs_f64() < REFUSAL_SECONDS, "{args:?} took {took:?}");
    assert!(!out.exists(), "{args:?} left {}", out.display());
    assert!(!t.contains("panicked") && !t.contains("RUST_BACKTRACE"), "{args:?}: {t}");
}

/// A GLB of `doc` with `bin` as its binary chunk.
fn glb(doc: &serde_json::Value, bin: &[u8]) -> Vec<u8> {
    let mut j = serde_json::to_vec(doc).unwrap();
    while !j.len().is_multiple_of(4) {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while !b.len().is_multiple_of(4) {
        b.push(0);
    }
    let total = 12 + 8 + j.len() + if b.is_empty() { 0 } else { 8 + b.len() };
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&j);
    if !b.is_empty() {
        out.extend_from_slice(&(b.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&b);
    }
    out
}

/// A grid of `n`×`n` quads (2n² triangles) as a GLB's binary chunk and its JSON, with
/// `primitives` primitives reusing the one set of accessors and `nodes` nodes instancing the
/// mesh.
fn shared_grid(n: u32, primitives: usize, nodes: usize) -> Vec<u8> {
    let mut bin = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            for v in [i as f32 / n as f32, j as f32 / n as f32, 0.0] {
                bin.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    let positions_len = bin.len();
    for j in 0..n {
        for i in 0..n {
            let a = j * (n + 1) + i;
            for v in [a, a + 1, a + n + 2, a, a + n + 2, a + n + 1] {
                bin.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    let vertices = (n + 1) * (n + 1);
    let doc = json!({
        "asset": { "version": "2.0" },
        "buffers": [{ "byteLength": bin.len() }],
        "bufferViews": [
            { "buffer": 0, "byteOffset": 0, "byteLength": positions_len },
            { "buffer": 0, "byteOffset": positions_len, "byteLength": bin.len() - positions_len }
        ],
        "accessors": [
            { "bufferView": 0, "componentType": 5126, "count": vertices, "type": "VEC3", "min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 0.0] },
            { "bufferView": 1, "componentType": 5125, "count": 6 * n * n, "type": "SCALAR" }
        ],
        "meshes": [{ "primitives": vec![json!({ "attributes": { "POSITION": 0 }, "indices": 1 }); primitives] }],
        "nodes": (0..nodes).map(|k| json!({ "mesh": 0, "translation": [k as f32, 0.0, 0.0] })).collect::<Vec<_>>(),
        "scenes": [{ "nodes": (0..nodes).collect::<Vec<_>>() }]
    });
    glb(&doc, &bin)
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn a_meshopt_count_of_2_to_the_31_is_refused_before_decoding() {
    let d = tempfile::tempdir().unwrap();
    let doc = json!({
        "asset": { "version": "2.0" },
        "extensionsUsed": ["EXT_meshopt_compression"],
        "extensionsRequired": ["EXT_meshopt_compression"],
        "buffers": [
            { "byteLength": 16 },
            { "byteLength": 96, "extensions": { "EXT_meshopt_compression": { "fallback": true } } }
        ],
        "bufferViews": [{
            "buffer": 1, "byteOffset": 0, "byteLength": 96, "byteStride": 12,
            "extensions": { "EXT_meshopt_compression": { "buffer": 0, "byteOffset": 0, "byteLength": 16, "byteStride": 8, "count": 2147483648u64, "mode": "ATTRIBUTES" } }
        }],
        "accessors": [{ "bufferView": 0, "componentType": 5126, "count": 8, "type": "VEC3", "min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 1.0] }],
        "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0 } }] }],
        "nodes": [{ "mesh": 0 }],
        "scenes": [{ "nodes": [0] }]
    });
    let p = write(d.path(), "meshopt.glb", &glb(&doc, &[0u8; 16]));
    let out = d.path().join("out.glb");
    refused(&["convert", s(&p), s(&out)], 2, &["meshopt.glb", "count 2147483648", "byteLength 96"], &out);
}

#[test]
fn geometry_amplified_by_shared_accessors_and_instancing_is_refused_before_it_is_copied() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("out.glb");
    // 2,000 primitives reusing one 5,000-triangle mesh: 10 M triangles from a 150 KB file.
    let p = write(d.path(), "shared.glb", &shared_grid(50, 2000, 1));
    assert!(std::fs::metadata(&p).unwrap().len() < 400_000);
    refused(&["convert", "--max-memory", "1", s(&p), s(&out)], 2, &["shared.glb", "mesh bytes after instancing", "--max-memory"], &out);
    // 20,000 instances of it: 100 M triangles, above the default triangle limit.
    let p = write(d.path(), "instanced.glb", &shared_grid(50, 1, 20_000));
    refused(&["convert", s(&p), s(&out)], 2, &["instanced.glb", "triangle count is 100000000", "--max-triangles"], &out);
    // Within the limits it loads: 1,000 instances with room for them.
    let p = write(d.path(), "fine.glb", &shared_grid(10, 1, 1_000));
    let (o, _) = capped(&["info", "--json", s(&p)]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["triangles"], 200_000);
}

#[test]
fn a_texture_paint_cannot_hold_is_refused_with_the_memory_it_needs() {
    let d = tempfile::tempdir().unwrap();
    // A 16384² PNG of one colour is 1 MB on disk and 1 GiB decoded.
    // Streamed row by row: the test never holds the image.
    {
        use std::io::Write as _;
        let file = std::io::BufWriter::new(std::fs::File::create(d.path().join("big.png")).unwrap());
        let mut enc = png::Encoder::new(file, 16384, 16384);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::High);
        let mut header = enc.write_header().unwrap();
        let mut rows = header.stream_writer().unwrap();
        let row = vec![128u8; 16384 * 3];
        for _ in 0..16384 {
            rows.write_all(&row).unwrap();
        }
        rows.finish().unwrap();
    }
    std::fs::write(d.path().join("big.mtl"), "newmtl m\nmap_Kd big.png\n").unwrap();
    let obj = write(d.path(), "big.obj", b"mtllib big.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nusemtl m\nf 1/1 2/2 3/3\n");
    let out = d.path().join("out");
    // Decoding alone is above a 1 GiB limit's share for decoding.
    refused(&["paint", "--max-memory", "1", s(&obj), "-o", s(&out)], 2, &["big.png", "decoded texture bytes", "--max-memory"], &out);
    // Decoded within the limit, painting it is not: refused before any stage, with the estimate.
    let (o, took) = capped(&["paint", "--max-memory", "5", s(&obj), "-o", s(&out)]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(t.contains("big.obj: painting it needs about") && t.contains("--max-memory"), "{t}");
    assert!(took.as_secs_f64() < 30.0, "{took:?}");
    assert!(!out.exists());
}

#[test]
fn special_files_are_refused_before_they_are_read() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("out.glb");
    let zero = d.path().join("zero.glb");
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
    refused(&["convert", s(&zero), s(&out)], 2, &["zero.glb", "not a regular file"], &out);
    let fifo = d.path().join("pipe.obj");
    let made = Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(made.success());
    refused(&["info", s(&fifo)], 2, &["pipe.obj", "not a regular file"], &out);
}

#[test]
fn obj_work_grows_with_the_file_not_faster() {
    let d = tempfile::tempdir().unwrap();
    // 20,000 `mtllib` lines naming one 1.4 MB library: read once.
    let mtl: String = (0..20_000).map(|i| format!("newmtl material_{i:05}\nKd 0.5 0.5 0.5\nKs 0.1 0.1 0.1\nNs 10\nd 1\n")).collect();
    assert!(mtl.len() > 1_000_000);
    std::fs::write(d.path().join("lib.mtl"), mtl).unwrap();
    let mut obj = "mtllib lib.mtl\n".repeat(20_000);
    obj.push_str("v 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl material_00007\nf 1 2 3\n");
    let p = write(d.path(), "libs.obj", obj.as_bytes());
    let (o, took) = capped(&["info", "--json", s(&p)]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(took.as_secs_f64() < REFUSAL_SECONDS, "{took:?}");
    // One 100,000-corner face (a star: nearly every corner reflex) and a 20,000-corner one:
    // triangulated and loaded in seconds, not the minutes plain ear clipping took.
    for (n, name) in [(100_000usize, "star100k.obj"), (20_000, "star20k.obj")] {
        let mut text_obj = String::new();
        for i in 0..n {
            let t = std::f64::consts::TAU * i as f64 / n as f64;
            let r = if i % 2 == 0 { 1.0 } else { 0.6 };
            text_obj.push_str(&format!("v {:.6} {:.6} 0\n", r * t.cos(), r * t.sin()));
        }
        text_obj.push('f');
        for i in 1..=n {
            text_obj.push_str(&format!(" {i}"));
        }
        text_obj.push('\n');
        let p = write(d.path(), name, text_obj.as_bytes());
        let (o, took) = capped(&["info", "--json", s(&p)]);
        assert!(o.status.success(), "{}", text(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["triangles"], n as u64 - 2);
        assert!(took.as_secs_f64() < REFUSAL_SECONDS, "{name}: info took {took:?}");
    }
}

#[test]
fn files_that_are_not_what_their_name_says_are_named_for_what_they_are() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("out.glb");
    let bytes = shared_grid(2, 1, 1);
    let as_obj = write(d.path(), "mesh.obj", &bytes);
    refused(&["convert", s(&as_obj), s(&out)], 2, &["mesh.obj", "not an OBJ text file", "it is a GLB"], &out);
    let mut wrong = bytes.clone();
    wrong[..4].copy_from_slice(b"GLTF");
    let p = write(d.path(), "magic.glb", &wrong);
    refused(&["convert", s(&p), s(&out)], 2, &["magic.glb", "not a glTF file", "47 4c 54 46"], &out);
    // glTF 1.0 is not read as if it were 2.0.
    let v1 = json!({ "asset": { "version": "1.0" }, "scenes": [{ "nodes": [] }] });
    let p = write(d.path(), "old.gltf", &serde_json::to_vec(&v1).unwrap());
    refused(&["convert", s(&p), s(&out)], 2, &["old.gltf", "asset.version", "glTF version \"1.0\""], &out);
    // A buffer whose URI names a folder.
    std::fs::create_dir(d.path().join("data.bin")).unwrap();
    let doc = json!({ "asset": { "version": "2.0" }, "buffers": [{ "byteLength": 36, "uri": "data.bin" }] });
    let p = write(d.path(), "folder.gltf", &serde_json::to_vec(&doc).unwrap());
    refused(&["convert", s(&p), s(&out)], 2, &["folder.gltf", "buffers[0].uri", "is a folder"], &out);
}

#[test]
fn an_output_is_written_by_one_run_and_never_over_its_input() {
    let d = tempfile::tempdir().unwrap();
    let glb_path = write(d.path(), "a.glb", &shared_grid(2, 1, 1));
    let before = std::fs::read(&glb_path).unwrap();
    let (o, _) = capped(&["convert", s(&glb_path), s(&glb_path)]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("the output is the input"), "{}", text(&o));
    assert_eq!(std::fs::read(&glb_path).unwrap(), before, "the input was changed");
    // A folder another live run has claimed is refused; the claim of a run that is gone is
    // taken over.
    let obj = write(d.path(), "tri.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n");
    let out = d.path().join("painted");
    let lock = d.path().join(".painted.lock");
    std::fs::write(&lock, std::process::id().to_string()).unwrap();
    let (o, _) = capped(&["paint", s(&obj), "-o", s(&out), "--uv-size", "64"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("another matany run") && text(&o).contains(&std::process::id().to_string()), "{}", text(&o));
    assert!(!out.exists());
    let mut gone = Command::new("true").spawn().unwrap();
    let dead = gone.id();
    gone.wait().unwrap();
    std::fs::write(&lock, dead.to_string()).unwrap();
    let (o, _) = capped(&["paint", s(&obj), "-o", s(&out), "--uv-size", "64"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(out.join("model.glb").is_file());
    assert!(!lock.exists(), "the claim outlived the run");
}
