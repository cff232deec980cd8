//! Inputs kept from fuzzing (fuzz/regressions/TARGET/*) must load or fail with an error —
//! never panic — and the fuzzers' seed files (fuzz/seeds/TARGET/*) must load.
#![allow(clippy::unwrap_used, missing_docs)]

use std::path::{Path, PathBuf};

use matany_formats::{LoadOptions, image_io, load};
use matany_mesh::{Limits, Location};

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir).map(|rd| rd.flatten().map(|e| e.path()).filter(|p| p.is_file()).collect()).unwrap_or_default();
    v.sort();
    v
}

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz")
}

/// Runs `bytes` through the decoder of `target` (a copy under the right extension).
fn decode(target: &str, bytes: &[u8], scratch: &Path) -> Result<(), String> {
    match target {
        "image" => image_io::decode_image(bytes, Path::new("regression.png"), &Location::File, &Limits { max_texture_pixels: 1 << 22, ..Limits::default() })
            .map(|_| ())
            .map_err(|e| e.to_string()),
        "hdr" => Ok(()),
        ext => {
            let p = scratch.join(format!("input.{ext}"));
            std::fs::write(&p, bytes).unwrap();
            load(&p, &LoadOptions::default()).map(|_| ()).map_err(|e| e.to_string())
        }
    }
}

#[test]
fn fuzz_seeds_load_and_kept_crashes_fail_cleanly() {
    let scratch = tempfile::tempdir().unwrap();
    let mut seeds = 0;
    for target in ["obj", "gltf", "glb", "ply", "image", "fbx"] {
        for f in files(&fuzz_dir().join("seeds").join(target)) {
            let r = decode(target, &std::fs::read(&f).unwrap(), scratch.path());
            assert!(r.is_ok(), "seed {} does not load: {r:?}", f.display());
            seeds += 1;
        }
        for f in files(&fuzz_dir().join("regressions").join(target)) {
            let bytes = std::fs::read(&f).unwrap();
            let r = std::panic::catch_unwind(|| decode(target, &bytes, scratch.path()));
            assert!(r.is_ok(), "{} panics", f.display());
        }
    }
    assert!(seeds >= 5, "the fuzz seeds are missing from fuzz/seeds");
}
