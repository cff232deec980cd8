//! Broken and hostile input gets an error that names the file (and the line or JSON path), is
//! classified as bad input, and never panics.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use std::path::{Path, PathBuf};

use common::{f32_bytes, u16_bytes, write_gltf};
use matany_formats::{LoadOptions, load};
use matany_mesh::{Limits, MeshError};
use serde_json::json;

fn err(p: &Path) -> MeshError {
    match load(p, &LoadOptions::default()) {
        Ok(_) => panic!("{} loaded but should not have", p.display()),
        Err(e) => {
            assert!(e.is_bad_input(), "{e} should count as bad input");
            assert!(e.to_string().contains(&*p.file_name().unwrap().to_string_lossy()), "{e} does not name the file");
            e
        }
    }
}

fn write(dir: &Path, name: &str, bytes: impl AsRef<[u8]>) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn obj_errors_carry_the_line() {
    let d = tempfile::tempdir().unwrap();
    let cases = [
        ("nan.obj", "v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", ":3:", "not a finite"),
        ("inf.obj", "v 0 0 0\nv 1e39 0 0\nv 0 1 0\nf 1 2 3\n", ":2:", "not a finite"),
        ("range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf 1 2 9\n", ":5:", "vertex 9"),
        ("zero.obj", "v 0 0 0\nf 0 1 2\n", ":2:", "index 0"),
        ("short.obj", "v 0 0 0\nv 1 0 0\nf 1 2\n", ":3:", "at least 3"),
        ("word.obj", "v 0 0 zero\n", ":1:", "expected a number"),
    ];
    for (name, text, line, what) in cases {
        let e = err(&write(d.path(), name, text)).to_string();
        assert!(e.contains(line) && e.contains(what), "{name}: {e}");
    }
}

#[test]
fn empty_and_triangle_free_files_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let e = err(&write(d.path(), "empty.obj", "")).to_string();
    assert!(e.contains("no triangles"), "{e}");
    let e = err(&write(d.path(), "points.obj", "v 0 0 0\nv 1 0 0\n")).to_string();
    assert!(e.contains("no triangles"), "{e}");
}

#[test]
fn ply_truncated_and_out_of_range() {
    let d = tempfile::tempdir().unwrap();
    let header = "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n";
    let mut full = header.as_bytes().to_vec();
    full.extend(f32_bytes(&[0., 0., 0., 1., 0., 0., 0., 1., 0.]));
    full.push(3);
    for i in [0i32, 1, 7] {
        full.extend(i.to_le_bytes());
    }
    let e = err(&write(d.path(), "range.ply", &full)).to_string();
    assert!(e.contains("vertex 7"), "{e}");
    err(&write(d.path(), "truncated.ply", &full[..header.len() + 20]));
    // A header promising far more vertices than the file holds.
    let lie = header.replace("element vertex 3", "element vertex 4000000000");
    err(&write(d.path(), "lie.ply", lie));
    err(&write(d.path(), "garbage.ply", "ply\nthis is not a header\n"));
}

#[test]
fn glb_truncated_or_corrupt() {
    let d = tempfile::tempdir().unwrap();
    let sphere = common::uv_sphere(1.0, 4, 6);
    let (bytes, _) = matany_formats::export::glb_bytes(&sphere, &Default::default(), Path::new("x.glb")).unwrap();
    for cut in [10, 40, bytes.len() / 2, bytes.len() - 4] {
        err(&write(d.path(), &format!("cut{cut}.glb"), &bytes[..cut]));
    }
    let mut bad = bytes.clone();
    bad[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
    err(&write(d.path(), "chunk.glb", bad));
    let e = err(&write(d.path(), "notjson.gltf", "{ this is not json")).to_string();
    assert!(e.contains("JSON"), "{e}");
}

fn gltf_triangle(dir: &Path, name: &str, indices: [u16; 3], extra: serde_json::Value) -> PathBuf {
    let mut bin = f32_bytes(&[0., 0., 0., 1., 0., 0., 0., 1., 0.]);
    bin.extend(u16_bytes(&indices));
    let mut doc = json!({
        "bufferViews": [{ "buffer": 0, "byteOffset": 0, "byteLength": 36 }, { "buffer": 0, "byteOffset": 36, "byteLength": 6 }],
        "accessors": [
            { "bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0] },
            { "bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR" }
        ],
        "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0 }, "indices": 1 }] }],
        "nodes": [{ "mesh": 0 }],
        "scenes": [{ "nodes": [0] }]
    });
    for (k, v) in extra.as_object().unwrap() {
        doc[k] = v.clone();
    }
    let p = dir.join(name);
    write_gltf(&p, &bin, doc);
    p
}

#[test]
fn gltf_structural_errors_name_the_json_path() {
    let d = tempfile::tempdir().unwrap();
    let e = err(&gltf_triangle(d.path(), "index.gltf", [0, 1, 5], json!({}))).to_string();
    assert!(e.contains("meshes[0].primitives[0].indices") && e.contains("index 5"), "{e}");

    let e = err(&gltf_triangle(d.path(), "cycle.gltf", [0, 1, 2], json!({ "nodes": [{ "mesh": 0, "children": [1] }, { "children": [0] }] }))).to_string();
    assert!(e.contains("nodes[") && e.contains("cycle"), "{e}");

    let e = err(&gltf_triangle(
        d.path(),
        "overrun.gltf",
        [0, 1, 2],
        json!({ "accessors": [
            { "bufferView": 0, "componentType": 5126, "count": 300, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0] },
            { "bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR" }
        ] }),
    ))
    .to_string();
    assert!(e.contains("attributes") && e.contains("buffer view"), "{e}");

    // (Draco, once the example here, is decoded now: tests/compressed.rs.)
    let e = err(&gltf_triangle(
        d.path(),
        "unknown.gltf",
        [0, 1, 2],
        json!({ "extensionsUsed": ["EXT_matany_unknown"], "extensionsRequired": ["EXT_matany_unknown"] }),
    ))
    .to_string();
    assert!(e.contains("unsupported") && e.contains("extensionsRequired"), "{e}");

    let e = err(&gltf_triangle(d.path(), "nan.gltf", [0, 1, 2], json!({ "nodes": [{ "mesh": 0, "translation": [0, 1e39, 0] }] }))).to_string();
    assert!(e.contains("nodes[0]"), "{e}");
}

#[test]
fn gltf_uris_outside_the_folder_or_on_the_network_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let secret = d.path().join("secret.bin");
    std::fs::write(&secret, [0u8; 64]).unwrap();
    let inner = d.path().join("asset");
    std::fs::create_dir(&inner).unwrap();
    for (name, uri) in [
        ("dotdot.gltf", "../secret.bin"),
        ("encoded.gltf", "%2E%2E/secret.bin"),
        ("absolute.gltf", secret.to_str().unwrap()),
        ("http.gltf", "http://example.com/a.bin"),
        ("file.gltf", "file:///etc/passwd"),
    ] {
        let doc = json!({ "asset": { "version": "2.0" }, "buffers": [{ "byteLength": 64, "uri": uri }] });
        let p = write(&inner, name, serde_json::to_vec(&doc).unwrap());
        let e = err(&p);
        assert!(matches!(e, MeshError::RefusedUri { .. }), "{name}: {e}");
        assert!(e.to_string().contains("buffers[0].uri"), "{name}: {e}");
    }
    // The same for images, and for MTL files and textures referenced by OBJ.
    let p = gltf_triangle(
        &inner,
        "img.gltf",
        [0, 1, 2],
        json!({
            "materials": [{ "pbrMetallicRoughness": { "baseColorTexture": { "index": 0 } } }],
            "textures": [{ "source": 0 }],
            "images": [{ "uri": "../../etc/x.png" }],
            "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0 }, "indices": 1, "material": 0 }] }]
        }),
    );
    assert!(matches!(err(&p), MeshError::RefusedUri { .. }));
    std::fs::write(inner.join("m.mtl"), "newmtl a\nmap_Kd ../secret.png\n").unwrap();
    let p = write(&inner, "tex.obj", "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n");
    // The error is in the MTL file, so that is the file (and line) it names.
    let e = load(&p, &LoadOptions::default()).unwrap_err();
    assert!(matches!(e, MeshError::RefusedUri { .. }) && e.to_string().contains("m.mtl:2"), "{e}");
    let p = write(&inner, "lib.obj", "mtllib /etc/passwd\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
    assert!(matches!(err(&p), MeshError::RefusedUri { .. }));
}

#[test]
fn unsupported_and_oversized_images_are_refused_missing_ones_warn() {
    let d = tempfile::tempdir().unwrap();
    let with_image = |name: &str, uri: &str| {
        gltf_triangle(
            d.path(),
            name,
            [0, 1, 2],
            json!({
                "materials": [{ "pbrMetallicRoughness": { "baseColorTexture": { "index": 0 } } }],
                "textures": [{ "source": 0 }],
                "images": [{ "uri": uri }],
                "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0 }, "indices": 1, "material": 0 }] }]
            }),
        )
    };
    let mut ktx = b"\xABKTX 20\xBB\r\n\x1A\n".to_vec();
    ktx.extend([0u8; 100]);
    std::fs::write(d.path().join("t.ktx2"), ktx).unwrap();
    let e = err(&with_image("ktx.gltf", "t.ktx2")).to_string();
    assert!(e.contains("KTX2") && e.contains("images[0]"), "{e}");

    image::RgbImage::new(300, 300).save(d.path().join("big.png")).unwrap();
    let p = with_image("big.gltf", "big.png");
    let small = LoadOptions { limits: Limits { max_texture_pixels: 256 * 256, ..Limits::default() } };
    let e = load(&p, &small).unwrap_err();
    assert!(matches!(e, MeshError::Limit { .. }) && e.to_string().contains("90000"), "{e}");
    if let Err(e) = load(&p, &LoadOptions::default()) {
        panic!("{e}");
    }

    std::fs::write(d.path().join("junk.png"), b"\x89PNG\r\n\x1a\nnot really").unwrap();
    err(&with_image("junk.gltf", "junk.png"));

    let l = load(&with_image("missing.gltf", "nowhere.png"), &LoadOptions::default()).unwrap();
    assert!(l.warnings.iter().any(|w| w.contains("nowhere.png")), "{:?}", l.warnings);
    assert!(l.mesh.materials[0].base_color_texture.is_none());
}

#[test]
fn limits_are_enforced_before_allocation() {
    let d = tempfile::tempdir().unwrap();
    let p = write(d.path(), "many.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n");
    let tight = LoadOptions { limits: Limits { max_triangles: 1, ..Limits::default() } };
    let e = load(&p, &tight).unwrap_err();
    assert!(matches!(e, MeshError::Limit { what: "triangle count", .. }), "{e}");
    let tiny = LoadOptions { limits: Limits { max_file_bytes: 8, ..Limits::default() } };
    assert!(matches!(load(&p, &tiny).unwrap_err(), MeshError::Limit { what: "file size in bytes", .. }));
}

#[test]
fn non_utf8_names_and_unknown_formats() {
    let d = tempfile::tempdir().unwrap();
    // OBJ text with Latin-1 bytes in a comment and a material name still loads.
    let mut obj = b"# caf\xe9\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl m\xe9tal\nf 1 2 3\n".to_vec();
    obj.extend(b"\n");
    let p = write(d.path(), "latin1.obj", obj);
    assert_eq!(load(&p, &LoadOptions::default()).unwrap().mesh.triangle_count(), 1);
    let e = err(&write(d.path(), "model.stl", "solid x\nendsolid\n")).to_string();
    assert!(e.contains("unsupported"), "{e}");
    let e = load(&d.path().join("absent.obj"), &LoadOptions::default()).unwrap_err();
    assert!(e.is_bad_input() && e.to_string().contains("absent.obj"), "{e}");
}

#[cfg(unix)]
#[test]
fn only_regular_files_are_read() {
    let dir = tempfile::tempdir().unwrap();
    // A link to an endless device: its metadata says 0 bytes, and a read never ends.
    let zero = dir.path().join("zero.glb");
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
    assert!(err(&zero).to_string().contains("not a regular file"));
    // A pipe nobody writes to: opening it for reading would block forever.
    let fifo = dir.path().join("pipe.obj");
    if std::process::Command::new("mkfifo").arg(&fifo).status().is_ok_and(|s| s.success()) {
        assert!(err(&fifo).to_string().contains("not a regular file"));
    }
    // A link to a regular file is followed.
    let obj = write(dir.path(), "tri.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
    let link = dir.path().join("link.obj");
    std::os::unix::fs::symlink(&obj, &link).unwrap();
    assert_eq!(load(&link, &LoadOptions::default()).unwrap().mesh.triangle_count(), 1);
}
