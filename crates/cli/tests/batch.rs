//! `matany batch`: resumable, shardable runs over many items; a killed run loses nothing and
//! repeats nothing; a corrupt item fails alone.
#![allow(clippy::unwrap_used, clippy::print_stderr, missing_docs)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn matany(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_matany")).args(args).output().unwrap()
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// Quick paint settings for every item.
const FAST: [&str; 9] = ["--", "--views", "0:0,180:0", "--steps", "1", "--uv-size", "64", "--refine-size", "0"];

fn octahedron(path: &Path) {
    std::fs::write(path, "v 1 0 0\nv -1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nv 0 0 -1\nf 1 3 5\nf 3 2 5\nf 2 4 5\nf 4 1 5\nf 3 1 6\nf 2 3 6\nf 4 2 6\nf 1 4 6\n")
        .unwrap();
}

fn status(out: &Path, id: &str) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(out.join(".matany-batch").join(format!("{id}.json"))).ok()?).ok()
}

fn leftovers(out: &Path) -> Vec<String> {
    std::fs::read_dir(out).unwrap().flatten().map(|e| e.file_name().to_string_lossy().to_string()).filter(|n| n.contains("partial")).collect()
}

#[test]
fn a_folder_batch_records_each_item_skips_done_ones_and_a_corrupt_item_fails_alone() {
    let d = tempfile::tempdir().unwrap();
    let input = d.path().join("meshes");
    std::fs::create_dir(&input).unwrap();
    octahedron(&input.join("octa.obj"));
    assert!(matany(&["example", "barrel", input.join("barrel.obj").to_str().unwrap()]).status.success());
    std::fs::write(input.join("broken.obj"), "v 1 2\nf 1 2 3\n").unwrap();
    let out = d.path().join("out");
    let mut args = vec!["batch", input.to_str().unwrap(), "-o", out.to_str().unwrap()];
    args.extend(FAST);
    let o = matany(&args);
    assert_eq!(o.status.code(), Some(1), "a failed item makes the batch fail: {}", text(&o));
    for id in ["octa", "barrel"] {
        assert_eq!(status(&out, id).unwrap()["state"], "done", "{}", text(&o));
        assert!(out.join(id).join("model.glb").is_file());
    }
    let broken = status(&out, "broken").unwrap();
    assert_eq!(broken["state"], "failed");
    assert!(broken["error"].as_str().unwrap().contains("broken.obj"), "{broken}");
    assert!(!out.join("broken").exists());
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
    // Re-run: nothing done is repeated, the failure is not retried…
    let stamp = std::fs::metadata(out.join("octa/model.glb")).unwrap().modified().unwrap();
    let o = matany(&args);
    assert!(text(&o).contains("2 done already, 1 failed before (--retry-failed), 0 to run"), "{}", text(&o));
    assert_eq!(std::fs::metadata(out.join("octa/model.glb")).unwrap().modified().unwrap(), stamp);
    // …unless asked.
    let mut retry = args.clone();
    retry.insert(4, "--retry-failed");
    let o = matany(&retry);
    assert!(text(&o).contains("1 to run") && text(&o).contains("broken: failed"), "{}", text(&o));
}

fn manifest(dir: &Path, n: usize) -> PathBuf {
    let mesh = dir.join("octa.obj");
    octahedron(&mesh);
    let lines: Vec<String> = (0..n).map(|i| format!("{{\"id\": \"item-{i}\", \"mesh\": \"octa.obj\", \"prompt\": \"a gold object\"}}")).collect();
    let p = dir.join("manifest.jsonl");
    std::fs::write(&p, lines.join("\n")).unwrap();
    p
}

#[test]
fn shards_run_in_parallel_cover_the_manifest_exactly_once() {
    let d = tempfile::tempdir().unwrap();
    let m = manifest(d.path(), 5);
    let out = d.path().join("out");
    let spawn = |shard: &str, env: &[(&str, &str)]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_matany"));
        c.args(["batch", m.to_str().unwrap(), "-o", out.to_str().unwrap(), "--shard", shard]).args(FAST);
        for (k, v) in env {
            c.env(k, v);
        }
        c.spawn().unwrap()
    };
    // Shard 0 by flag, shard 1 as a Slurm array task would see it.
    let a = spawn("0/2", &[]);
    let b = spawn("auto", &[("SLURM_ARRAY_TASK_ID", "1"), ("SLURM_ARRAY_TASK_COUNT", "2")]);
    for mut c in [a, b] {
        assert!(c.wait().unwrap().success());
    }
    let s0: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary-0-of-2.json")).unwrap()).unwrap();
    let s1: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary-1-of-2.json")).unwrap()).unwrap();
    assert_eq!((s0["ran"].as_u64(), s1["ran"].as_u64()), (Some(3), Some(2)));
    for i in 0..5 {
        assert_eq!(status(&out, &format!("item-{i}")).unwrap()["state"], "done");
    }
    // A Kubernetes Indexed Job must say how many completions there are.
    let o = Command::new(env!("CARGO_BIN_EXE_matany"))
        .args(["batch", m.to_str().unwrap(), "-o", out.to_str().unwrap()])
        .env("JOB_COMPLETION_INDEX", "0")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("--shards"));
    // Bad manifests are refused with the line named.
    std::fs::write(d.path().join("bad.jsonl"), "{\"id\": \"a\", \"mesh\": \"octa.obj\"}\n{\"id\": \"../x\", \"mesh\": \"octa.obj\"}\n").unwrap();
    let o = matany(&["batch", d.path().join("bad.jsonl").to_str().unwrap(), "-o", d.path().join("o2").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("bad.jsonl:2"), "{}", text(&o));
}

#[test]
fn a_batch_killed_mid_item_finishes_every_item_exactly_once_when_rerun() {
    let d = tempfile::tempdir().unwrap();
    let m = manifest(d.path(), 3);
    let out = d.path().join("out");
    let args = [
        "batch",
        m.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--",
        "--views",
        "0:0,90:0,180:0,270:0",
        "--steps",
        "4",
        "--uv-size",
        "128",
        "--refine-size",
        "32",
    ];
    let mut child = Command::new(env!("CARGO_BIN_EXE_matany")).args(args).spawn().unwrap();
    // Kill it while the second item runs: once the first is done and the second's staging
    // folder exists (not after a guessed delay, which depends on the machine's speed).
    let t0 = Instant::now();
    while status(&out, "item-0").is_none() || leftovers(&out).is_empty() {
        assert!(t0.elapsed() < Duration::from_secs(300), "the second item never started");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(status(&out, "item-2").is_none(), "the kill came too late to interrupt the run");
    let first = status(&out, "item-0").unwrap()["seconds"].clone();
    let o = matany(&args);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("1 done already"), "the finished item is not repeated: {}", text(&o));
    assert_eq!(status(&out, "item-0").unwrap()["seconds"], first);
    for i in 0..3 {
        assert_eq!(status(&out, &format!("item-{i}")).unwrap()["state"], "done");
        assert!(out.join(format!("item-{i}/report.json")).is_file());
    }
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
}

/// A PNG whose header claims 100000 × 100000 pixels (40 GB decoded) in a few bytes.
fn png_bomb() -> Vec<u8> {
    fn crc(data: &[u8]) -> u32 {
        let mut c = 0xFFFF_FFFFu32;
        for &b in data {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
            }
        }
        !c
    }
    let mut ihdr = b"IHDR".to_vec();
    ihdr.extend(100_000u32.to_be_bytes());
    ihdr.extend(100_000u32.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend(13u32.to_be_bytes());
    png.extend(&ihdr);
    png.extend(crc(&ihdr).to_be_bytes());
    png
}

fn gltf_with(dir: &Path, name: &str, extra: &str) -> PathBuf {
    let p = dir.join(name);
    let positions = "AAAAAAAAAAAAAAAAAACAPwAAAAAAAAAAAAAAAAAAgD8AAAAA"; // (0,0,0) (1,0,0) (0,1,0)
    std::fs::write(&p, format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],{extra},"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}}}}]}}],"buffers":[{{"byteLength":36,"uri":"data:application/octet-stream;base64,{positions}"}}],"bufferViews":[{{"buffer":0,"byteLength":36}}],"accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}}]}}"#
    )).unwrap();
    p
}

#[test]
fn a_generated_bad_input_corpus_gets_exit_2_a_message_naming_the_file_and_no_output() {
    use std::os::unix::ffi::OsStrExt;
    let d = tempfile::tempdir().unwrap();
    let dir = d.path().join("corpus");
    std::fs::create_dir(&dir).unwrap();
    let w = |name: &str, bytes: &[u8]| {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };
    let mut glb = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/seeds/glb/octa.glb")).unwrap();
    glb.truncate(glb.len() / 2);
    w("bomb.png", &png_bomb());
    let corpus: Vec<PathBuf> = vec![
        w("truncated.glb", &glb),
        w("truncated.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\0\0"),
        w("absurd.ply", b"ply\nformat ascii 1.0\nelement vertex 99999999999\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n"),
        w("nan.obj", b"v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n"),
        w("zero-area.obj", b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n"),
        w("no-triangles.obj", b"v 0 0 0\nv 1 0 0\n"),
        w("empty.gltf", b""),
        gltf_with(&dir, "cycle.gltf", r#""nodes":[{"mesh":0,"children":[1]},{"children":[0]}]"#),
        w("dotdot.gltf", br#"{"asset":{"version":"2.0"},"buffers":[{"byteLength":4,"uri":"../secret.bin"}]}"#),
        w("absolute.gltf", br#"{"asset":{"version":"2.0"},"buffers":[{"byteLength":4,"uri":"/etc/passwd"}]}"#),
        w("http.gltf", br#"{"asset":{"version":"2.0"},"buffers":[{"byteLength":4,"uri":"http://example.com/x.bin"}]}"#),
        w("bomb.obj", b"mtllib bomb.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl m\nf 1/1 2/2 3/3\n"),
        w("no-extension", b"not a mesh"),
    ];
    std::fs::write(dir.join("bomb.mtl"), "newmtl m\nmap_Kd bomb.png\n").unwrap();
    let non_utf8 = dir.join(std::ffi::OsStr::from_bytes(b"caf\xe9.obj"));
    std::fs::write(&non_utf8, b"v 0 0 0\nv 1 0 0\nf 1 2 3\n").unwrap();
    let out = d.path().join("out");
    for input in corpus.iter().chain([&non_utf8]) {
        let o = Command::new(env!("CARGO_BIN_EXE_matany"))
            .arg("paint")
            .arg(input)
            .arg("-o")
            .arg(&out)
            .args(["--views", "0:0", "--steps", "1", "--uv-size", "64", "--refine-size", "0"])
            .output()
            .unwrap();
        let name = input.file_name().unwrap().to_string_lossy().to_string();
        assert_eq!(o.status.code(), Some(2), "{name}: {}", text(&o));
        // The whole name of the file at fault ("htt" would match the refused URI itself): the
        // input, or for the texture bomb the texture it points to.
        let at_fault = if name == "bomb.obj" { "bomb.png".to_string() } else { name.clone() };
        assert!(text(&o).contains(&at_fault), "{name}: the message names {at_fault}: {}", text(&o));
        assert!(!out.exists(), "{name}: wrote output");
        let strays: Vec<String> =
            std::fs::read_dir(d.path()).unwrap().flatten().map(|e| e.file_name().to_string_lossy().to_string()).filter(|n| n != "corpus").collect();
        assert!(strays.is_empty(), "{name}: left {strays:?}");
    }
}

#[test]
fn dataset_batches_write_one_dataset_per_item() {
    let d = tempfile::tempdir().unwrap();
    let m = d.path().join("shards.jsonl");
    std::fs::write(&m, "{\"id\": \"s1\", \"args\": [\"--objects\", \"1\", \"--seed\", \"1\", \"--view-size\", \"16\", \"--uv-size\", \"16\"]}\n{\"id\": \"s2\", \"args\": [\"--objects\", \"1\", \"--seed\", \"2\", \"--view-size\", \"16\", \"--uv-size\", \"16\"]}\n").unwrap();
    let out = d.path().join("out");
    let o = matany(&["batch", m.to_str().unwrap(), "-o", out.to_str().unwrap(), "--job", "dataset", "--jobs", "2"]);
    assert!(o.status.success(), "{}", text(&o));
    for id in ["s1", "s2"] {
        assert_eq!(status(&out, id).unwrap()["state"], "done");
        let meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join(id).join("dataset.json")).unwrap()).unwrap();
        assert_eq!(meta["seed"], if id == "s1" { 1 } else { 2 });
    }
    // A folder of meshes is a paint batch only.
    let o = matany(&["batch", d.path().to_str().unwrap(), "-o", out.to_str().unwrap(), "--job", "dataset"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
}

#[test]
fn a_library_laid_out_one_folder_per_asset_is_found_recursively() {
    let d = tempfile::tempdir().unwrap();
    let input = d.path().join("library");
    for sub in ["barrels/oak", "shapes", ".git"] {
        std::fs::create_dir_all(input.join(sub)).unwrap();
    }
    assert!(matany(&["example", "barrel", input.join("barrels/oak/model.obj").to_str().unwrap()]).status.success());
    octahedron(&input.join("shapes/octa.obj"));
    octahedron(&input.join("top.obj"));
    // Hidden folders, textures and material libraries are not assets.
    octahedron(&input.join(".git/ignored.obj"));
    std::fs::write(input.join("shapes/octa_albedo.png"), b"not read").unwrap();
    let out = d.path().join("out");
    let mut args = vec!["batch", input.to_str().unwrap(), "-o", out.to_str().unwrap()];
    args.extend(FAST);
    let o = matany(&args);
    assert!(o.status.success(), "{}", text(&o));
    for id in ["barrels_oak_model", "shapes_octa", "top"] {
        assert_eq!(status(&out, id).map(|s| s["state"].clone()), Some(serde_json::json!("done")), "{id}: {}", text(&o));
        assert!(out.join(id).join("model.glb").is_file());
    }
    let items: Vec<String> = std::fs::read_dir(out.join(".matany-batch")).unwrap().flatten().map(|e| e.file_name().to_string_lossy().to_string()).collect();
    assert_eq!(items.len(), 3, "{items:?}");
}
