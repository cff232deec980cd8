//! The `matany` binary end to end: `info`, `convert`, and exit code 2 with no output for bad
//! input.
#![allow(clippy::unwrap_used, clippy::print_stderr, missing_docs)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn matany(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_matany")).args(args).output().unwrap()
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// A closed octahedron without UVs or normals, as OBJ.
fn octahedron(dir: &Path) -> PathBuf {
    let p = dir.join("octa.obj");
    std::fs::write(
        &p,
        "v 1 0 0\nv -1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nv 0 0 -1\n\
         f 1 3 5\nf 3 2 5\nf 2 4 5\nf 4 1 5\nf 3 1 6\nf 2 3 6\nf 4 2 6\nf 1 4 6\n",
    )
    .unwrap();
    p
}

fn validator_errors(file: &Path) -> Option<u64> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/gltf-validator");
    if !root.join("node_modules/gltf-validator").is_dir() {
        assert!(std::env::var_os("MATANY_REQUIRE_VALIDATOR").is_none(), "validator required but not installed");
        eprintln!("skipping validation: run `npm ci --prefix tools/gltf-validator`");
        return None;
    }
    let out = Command::new("node").arg(root.join("validate.mjs")).arg(file).output().unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    Some(v["errors"].as_u64().unwrap())
}

#[test]
fn info_reports_geometry_and_uv_status_as_json() {
    let d = tempfile::tempdir().unwrap();
    let obj = octahedron(d.path());
    let o = matany(&["info", "--json", obj.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["triangles"], 8);
    assert_eq!(v["vertices"], 6);
    assert_eq!(v["uv"]["present"], false);
    assert_eq!(v["uv_problem_for_painting"], "the mesh has no UVs");
    assert_eq!(v["size"], serde_json::json!([2.0, 2.0, 2.0]));
    let o = matany(&["info", obj.to_str().unwrap()]);
    assert!(o.status.success() && text(&o).contains("triangles  8"), "{}", text(&o));
}

#[test]
fn convert_unwraps_and_writes_a_valid_glb_in_the_original_placement() {
    let d = tempfile::tempdir().unwrap();
    let obj = octahedron(d.path());
    let glb = d.path().join("out/octa.glb");
    let o = matany(&["convert", obj.to_str().unwrap(), glb.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("unwrapping UVs: the mesh has no UVs"), "{}", text(&o));
    let info = matany(&["info", "--json", glb.to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!(v["triangles"], 8);
    assert_eq!(v["uv"]["present"], true);
    assert_eq!(v["uv_problem_for_painting"], serde_json::Value::Null);
    assert_eq!(v["bounds_min"], serde_json::json!([-1.0, -1.0, -1.0]));
    if let Some(errors) = validator_errors(&glb) {
        assert_eq!(errors, 0);
    }
    // And to OBJ, normalized.
    let out_obj = d.path().join("octa_unit.obj");
    let o = matany(&["convert", "--normalized", obj.to_str().unwrap(), out_obj.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let info = matany(&["info", "--json", out_obj.to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!(v["size"], serde_json::json!([1.0, 1.0, 1.0]));
    assert!(d.path().join("octa_unit.mtl").is_file());
}

#[test]
fn bad_input_exits_with_2_and_writes_nothing() {
    let d = tempfile::tempdir().unwrap();
    let broken = d.path().join("broken.obj");
    std::fs::write(&broken, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n").unwrap();
    let http = d.path().join("net.gltf");
    std::fs::write(&http, r#"{"asset":{"version":"2.0"},"buffers":[{"byteLength":4,"uri":"https://example.com/x.bin"}]}"#).unwrap();
    let out = d.path().join("out.glb");
    for (input, expect) in [(broken.to_str().unwrap(), "broken.obj:4"), (http.to_str().unwrap(), "refused URI"), ("/nonexistent/model.obj", "model.obj")] {
        let o = matany(&["convert", input, out.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{input}: {}", text(&o));
        assert!(text(&o).contains(expect), "{input}: {}", text(&o));
        let o = matany(&["info", input]);
        assert_eq!(o.status.code(), Some(2), "{input}: {}", text(&o));
    }
    let o = matany(&["convert", octahedron(d.path()).to_str().unwrap(), d.path().join("x.fbx").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    // Nothing but the inputs is left, not even temporary files.
    let mut names: Vec<String> = std::fs::read_dir(d.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    assert_eq!(names, ["broken.obj", "net.gltf", "octa.obj"]);
}

/// The faces of an OBJ (1-based corners), with its vertices.
fn obj_faces(text: &str) -> (Vec<[f32; 3]>, Vec<Vec<usize>>) {
    let mut v = Vec::new();
    let mut f = Vec::new();
    for line in text.lines() {
        let mut w = line.split_whitespace();
        match w.next() {
            Some("v") => v.push(std::array::from_fn(|_| w.next().unwrap().parse().unwrap())),
            Some("f") => f.push(w.map(|c| c.split('/').next().unwrap().parse().unwrap()).collect()),
            _ => {}
        }
    }
    (v, f)
}

#[test]
fn convert_turns_an_open_box_wound_inside_out_as_paint_does() {
    // A box without its top (an open surface: no volume says which side is out), every face
    // wound so that its normal points into the box, and no normals in the file.
    let d = tempfile::tempdir().unwrap();
    let input = d.path().join("open-box.obj");
    let mut obj = String::new();
    let quads: [[[f32; 3]; 4]; 5] = [
        [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 1.0], [0.0, 0.0, 1.0]],
        [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0]],
        [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 1.0, 1.0], [1.0, 0.0, 1.0]],
        [[1.0, 0.0, 1.0], [1.0, 1.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]],
        [[0.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]],
    ];
    for (k, q) in quads.iter().enumerate() {
        for p in q {
            obj += &format!("v {} {} {}\n", p[0], p[1], p[2]);
        }
        let b = 4 * k + 1;
        obj += &format!("f {} {} {}\nf {} {} {}\n", b, b + 2, b + 1, b, b + 3, b + 2);
    }
    std::fs::write(&input, obj).unwrap();
    let out = d.path().join("out.obj");
    let o = matany(&["convert", input.to_str().unwrap(), out.to_str().unwrap(), "--unwrap", "never"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("turned outward"), "{}", text(&o));
    let (v, faces) = obj_faces(&std::fs::read_to_string(&out).unwrap());
    assert_eq!(faces.len(), 10);
    // Every face of the output faces away from the box's centre (in the user's placement).
    for f in &faces {
        let [a, b, c] = [f[0], f[1], f[2]].map(|i| v[i - 1]);
        let n = [
            (b[1] - a[1]) * (c[2] - a[2]) - (b[2] - a[2]) * (c[1] - a[1]),
            (b[2] - a[2]) * (c[0] - a[0]) - (b[0] - a[0]) * (c[2] - a[2]),
            (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]),
        ];
        let centre = [(a[0] + b[0] + c[0]) / 3.0 - 0.5, (a[1] + b[1] + c[1]) / 3.0 - 0.5, (a[2] + b[2] + c[2]) / 3.0 - 0.5];
        assert!(n[0] * centre[0] + n[1] * centre[1] + n[2] * centre[2] > 0.0, "face {f:?} faces in");
    }
}

#[test]
fn render_writes_every_pass_of_every_view_and_preview_writes_a_turntable() {
    let d = tempfile::tempdir().unwrap();
    let obj = octahedron(d.path());
    let out = d.path().join("views");
    let o =
        matany(&["render", obj.to_str().unwrap(), "--views", "default6", "--passes", "albedo,normal,depth,lit", "--size", "32", "-o", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    for v in 0..6 {
        for p in ["albedo", "normal", "depth", "lit"] {
            let f = out.join(format!("{v:02}_{p}.png"));
            let img = image::open(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display())).to_rgba8();
            assert_eq!(img.dimensions(), (32, 32));
        }
    }
    // The front view's normal pass: the centre of the octahedron faces the camera (+z → blue).
    let n = image::open(out.join("00_normal.png")).unwrap().to_rgba8();
    let c = n.get_pixel(16, 16);
    assert!(c[2] > 200 && c[3] == 255, "{c:?}");
    let exr =
        matany(&["render", obj.to_str().unwrap(), "--views", "0,0", "--passes", "position", "--linear", "exr", "--size", "16", "-o", out.to_str().unwrap()]);
    assert!(exr.status.success() && out.join("00_position.exr").is_file(), "{}", text(&exr));

    let sheet = d.path().join("turn.png");
    let o = matany(&["preview", obj.to_str().unwrap(), "--frames", "4", "--size", "32", "-o", sheet.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(image::open(&sheet).unwrap().to_rgba8().dimensions(), (64, 64));
    assert!(d.path().join("turn.gif").is_file());
}

#[test]
fn render_rejects_bad_passes_lights_and_environments_with_exit_2() {
    let d = tempfile::tempdir().unwrap();
    let obj = octahedron(d.path());
    let not_hdr = d.path().join("sky.png");
    image::RgbImage::new(8, 4).save(&not_hdr).unwrap();
    let out = d.path().join("out");
    for args in [
        vec!["--passes", "albedo,sparkle"],
        vec!["--light", "laser:1,2,3"],
        vec!["--light", "point:1,2:100"],
        vec!["--views", "0,0;banana"],
        vec!["--env", not_hdr.to_str().unwrap()],
    ] {
        let mut all = vec!["render", obj.to_str().unwrap(), "-o", out.to_str().unwrap(), "--size", "16"];
        all.extend(args.iter().copied());
        let o = matany(&all);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o));
    }
    assert!(!out.join("00_albedo.png").exists());
}

/// What Blender makes of a GLB on import (tools/blender-check/report.py): per material, the
/// image feeding each Principled BSDF input with its colour space and size. None when
/// Blender is not installed (CI installs it and sets `MATANY_REQUIRE_BLENDER`).
fn blender_report(file: &Path) -> Option<serde_json::Value> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/blender-check/report.py");
    let report = file.with_extension("blender.json");
    let run =
        Command::new("blender").args(["-b", "--factory-startup", "--python-exit-code", "1", "--python"]).arg(&script).arg("--").arg(file).arg(&report).output();
    match run {
        Ok(o) => {
            assert!(o.status.success() && report.is_file(), "Blender could not import {}: {}", file.display(), text(&o));
            Some(serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap())
        }
        Err(e) => {
            assert!(std::env::var_os("MATANY_REQUIRE_BLENDER").is_none(), "Blender required but not runnable: {e}");
            eprintln!("skipping the Blender import check: `blender` is not installed ({e})");
            None
        }
    }
}

/// What three.js's GLTFLoader makes of a GLB under node (tools/threejs-check/report.mjs): per
/// material, each texture's colour space, size and identity. None when its npm package is not
/// installed (CI installs it and sets `MATANY_REQUIRE_THREEJS`).
fn threejs_report(file: &Path) -> Option<serde_json::Value> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/threejs-check");
    if !root.join("node_modules/three").is_dir() {
        assert!(std::env::var_os("MATANY_REQUIRE_THREEJS").is_none(), "three.js required but not installed");
        eprintln!("skipping the three.js import check: run `npm ci --prefix tools/threejs-check`");
        return None;
    }
    let report = file.with_extension("three.json");
    let o = Command::new("node").arg(root.join("report.mjs")).arg(file).arg(&report).output().unwrap();
    assert!(o.status.success() && report.is_file(), "three.js could not load {}: {}", file.display(), text(&o));
    Some(serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap())
}

/// The sizes of a material's base colour, metallic-roughness and normal images (None where
/// it has none).
type MapSizes = [Option<(u32, u32)>; 3];

/// Per material of a GLB (by name), the sizes of the images its textures hold.
fn glb_materials(file: &Path) -> Vec<(String, MapSizes)> {
    let bytes = std::fs::read(file).unwrap();
    let doc = glb_json(file);
    let len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let bin = &bytes[20 + len + 8..];
    let size = |info: &serde_json::Value| -> Option<(u32, u32)> {
        let texture = &doc["textures"][info.get("index")?.as_u64()? as usize];
        let view = &doc["bufferViews"][doc["images"][texture["source"].as_u64()? as usize]["bufferView"].as_u64()? as usize];
        let start = view["byteOffset"].as_u64().unwrap_or(0) as usize;
        let img = image::load_from_memory(&bin[start..start + view["byteLength"].as_u64()? as usize]).unwrap();
        Some((img.width(), img.height()))
    };
    doc["materials"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            let pbr = &m["pbrMetallicRoughness"];
            (m["name"].as_str().unwrap().to_string(), [size(&pbr["baseColorTexture"]), size(&pbr["metallicRoughnessTexture"]), size(&m["normalTexture"])])
        })
        .collect()
}

/// The painted GLBs as artists' tools read them: every material the GLB names arrives in
/// Blender and in three.js with its base colour as an sRGB image, roughness and metallic from
/// the one non-colour packed image, and the normal map as non-colour data (in Blender through
/// a Normal Map node), each at the size written and none where the GLB has none — on the
/// texture-less barrel and on a real asset.
#[test]
fn painted_glbs_import_into_blender_and_threejs_with_every_map_wired() {
    let d = tempfile::tempdir().unwrap();
    let obj = d.path().join("barrel.obj");
    assert!(matany(&["example", "barrel", obj.to_str().unwrap()]).status.success());
    let mut inputs = vec![obj];
    if let Some(assets) = matany_testdata::shared(env!("CARGO_MANIFEST_DIR"), "assets", "MATANY_ASSETS", "matany cli blender") {
        inputs.push(assets.join("WaterBottle/WaterBottle.gltf"));
    }
    for (k, input) in inputs.iter().enumerate() {
        let out = d.path().join(format!("out{k}"));
        let o = matany(&[
            "paint",
            input.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--views",
            "0:0,180:0",
            "--steps",
            "1",
            "--uv-size",
            "128",
            "--refine-size",
            "32",
            "--refine-steps",
            "1",
        ]);
        assert!(o.status.success(), "{}", text(&o));
        let glb = out.join("model.glb");
        let mut written = glb_materials(&glb);
        written.sort();
        if k == 0 {
            let s = Some((128, 128));
            assert_eq!(written, [("iron".to_string(), [s; 3]), ("wood".to_string(), [s; 3])], "the barrel keeps its slots, each with all three maps");
        }
        if let Some(three) = threejs_report(&glb) {
            for (m, _) in THREEJS.check(&three, &written, input) {
                assert_eq!(m["type"], "MeshStandardMaterial", "{}: {m}", input.display());
            }
        }
        if let Some(blender) = blender_report(&glb) {
            for (m, [_, _, normal]) in BLENDER.check(&blender, &written, input) {
                assert_eq!(m["normal_map_node"].as_bool(), Some(normal.is_some()), "{}: the normal map through a Normal Map node: {m}", input.display());
            }
        }
    }
}

/// The JSON chunk of a GLB.
fn glb_json(file: &Path) -> serde_json::Value {
    let bytes = std::fs::read(file).unwrap();
    let len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    serde_json::from_slice(&bytes[20..20 + len]).unwrap()
}

/// Each node's name, its parent's name and its mesh's name, as the glTF holds them.
fn glb_nodes(doc: &serde_json::Value) -> Vec<(String, Option<String>, Option<String>)> {
    let nodes = doc["nodes"].as_array().unwrap();
    let name = |i: usize| nodes[i]["name"].as_str().unwrap_or("").to_string();
    let parent = |i: usize| nodes.iter().position(|n| n["children"].as_array().is_some_and(|c| c.iter().any(|c| c.as_u64() == Some(i as u64))));
    (0..nodes.len())
        .map(|i| (name(i), parent(i).map(name), nodes[i]["mesh"].as_u64().map(|m| doc["meshes"][m as usize]["name"].as_str().unwrap_or("").to_string())))
        .collect()
}

/// A painted real asset with several named nodes comes out with the same nodes, parents,
/// transforms and mesh names, and Blender and three.js see those objects by name;
/// `--single-mesh` writes one node instead.
#[test]
fn painted_glbs_keep_the_input_s_nodes_in_blender_and_threejs() {
    let Some(assets) = matany_testdata::shared(env!("CARGO_MANIFEST_DIR"), "assets", "MATANY_ASSETS", "matany cli nodes") else { return };
    let input = assets.join("polyhaven-painted_wooden_cabinet/painted_wooden_cabinet_1k.gltf");
    let d = tempfile::tempdir().unwrap();
    let fast = ["--views", "0:0,180:0", "--steps", "1", "--uv-size", "128", "--refine-size", "32", "--refine-steps", "1"];
    let paint = |out: &Path, extra: &[&str]| {
        let o = matany(&[&["paint", input.to_str().unwrap(), "-o", out.to_str().unwrap()], &fast[..], extra].concat());
        assert!(o.status.success(), "{}", text(&o));
        out.join("model.glb")
    };
    let glb = paint(&d.path().join("kept"), &[]);
    let source: serde_json::Value = serde_json::from_slice(&std::fs::read(&input).unwrap()).unwrap();
    let (want, got) = (glb_nodes(&source), glb_nodes(&glb_json(&glb)));
    assert!(want.len() >= 5, "{want:?}");
    assert_eq!(got, want, "nodes, parents and mesh names");
    for key in ["translation", "rotation", "scale"] {
        // As f32, the precision glTF readers keep.
        let values = |doc: &serde_json::Value| -> Vec<Option<Vec<f32>>> {
            doc["nodes"].as_array().unwrap().iter().map(|n| n[key].as_array().map(|v| v.iter().map(|x| x.as_f64().unwrap() as f32).collect())).collect()
        };
        assert_eq!(values(&glb_json(&glb)), values(&source), "node {key}s");
    }
    let names: Vec<String> = want.iter().map(|n| n.0.clone()).collect();
    if let Some(three) = threejs_report(&glb) {
        let objects: Vec<&str> = three["objects"].as_array().unwrap().iter().map(|o| o.as_str().unwrap()).collect();
        for n in &names {
            assert!(objects.contains(&n.as_str()), "three.js has no object {n:?}: {objects:?}");
        }
    }
    if let Some(blender) = blender_report(&glb) {
        let objects = blender["objects"].as_array().unwrap();
        for (n, parent, _) in &want {
            let o = objects.iter().find(|o| o["name"] == n.as_str()).unwrap_or_else(|| panic!("Blender has no object {n:?}: {objects:?}"));
            assert_eq!(o["parent"].as_str(), parent.as_deref(), "{n}'s parent in Blender");
        }
    }
    let single = glb_nodes(&glb_json(&paint(&d.path().join("single"), &["--single-mesh"])));
    assert_eq!(single.iter().map(|n| n.0.as_str()).collect::<Vec<_>>(), ["matany"]);
}

/// How a consumer's report names what it found.
struct Consumer {
    name: &'static str,
    /// The base colour, roughness, metallic and normal entries of a material.
    keys: [&'static str; 4],
    /// A texture's colour space, and what identifies it.
    space: &'static str,
    id: &'static str,
    /// The colour space of colour and of data textures.
    srgb: &'static str,
    data: &'static str,
}

/// Blender (tools/blender-check/report.py).
const BLENDER: Consumer =
    Consumer { name: "Blender", keys: ["base_color", "roughness", "metallic", "normal"], space: "colorspace", id: "name", srgb: "sRGB", data: "Non-Color" };
/// three.js: colour textures "srgb", data textures "" (NoColorSpace).
const THREEJS: Consumer =
    Consumer { name: "three.js", keys: ["map", "roughnessMap", "metalnessMap", "normalMap"], space: "colorSpace", id: "uuid", srgb: "srgb", data: "" };

impl Consumer {
    /// Checks that the consumer sees exactly the GLB's materials (`written`, sorted by name),
    /// each texture in its colour space at the size written, roughness and metallic from one
    /// texture, and nothing where the GLB has nothing. Returns the report's materials with
    /// the sizes they were checked against, for checks of the consumer's own.
    fn check<'a>(&self, report: &'a serde_json::Value, written: &[(String, MapSizes)], input: &Path) -> Vec<(&'a serde_json::Value, MapSizes)> {
        let mut seen: Vec<&serde_json::Value> = report["materials"].as_array().unwrap().iter().collect();
        seen.sort_by_key(|m| m["name"].as_str().unwrap().to_string());
        assert_eq!(
            seen.iter().map(|m| m["name"].as_str().unwrap()).collect::<Vec<_>>(),
            written.iter().map(|w| w.0.as_str()).collect::<Vec<_>>(),
            "{}: {}: {report}",
            self.name,
            input.display()
        );
        let texture = |m: &serde_json::Value, key: &str| -> Option<(String, (u32, u32))> {
            let t = m.get(key).filter(|t| !t.is_null())?;
            Some((t[self.space].as_str().unwrap().to_string(), (t["size"][0].as_u64().unwrap() as u32, t["size"][1].as_u64().unwrap() as u32)))
        };
        let [base_key, roughness_key, metallic_key, normal_key] = self.keys;
        seen.into_iter()
            .zip(written)
            .map(|(m, (name, sizes))| {
                let [base, rm, normal] = *sizes;
                let what = format!("{}: {}: material {name}: {m}", self.name, input.display());
                assert_eq!(texture(m, base_key), base.map(|s| (self.srgb.to_string(), s)), "{what}");
                for key in [roughness_key, metallic_key] {
                    assert_eq!(texture(m, key), rm.map(|s| (self.data.to_string(), s)), "{key}: {what}");
                }
                if rm.is_some() {
                    assert_eq!(m[roughness_key][self.id], m[metallic_key][self.id], "roughness and metallic come from the one packed texture: {what}");
                }
                assert_eq!(texture(m, normal_key), normal.map(|s| (self.data.to_string(), s)), "{what}");
                (m, *sizes)
            })
            .collect()
    }
}

#[test]
fn paint_writes_every_output_deterministically_and_a_valid_glb() {
    let d = tempfile::tempdir().unwrap();
    let obj = d.path().join("barrel.obj");
    let o = matany(&["example", "barrel", obj.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let run = |out: &Path| {
        let o = matany(&[
            "paint",
            obj.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--prompt",
            "a wooden barrel with rusty iron bands",
            "--views",
            "0:0,180:0",
            "--steps",
            "2",
            "--uv-size",
            "128",
            "--refine-size",
            "32",
            "--refine-steps",
            "1",
            "--seed",
            "5",
        ]);
        assert!(o.status.success(), "{}", text(&o));
        text(&o)
    };
    let (a, b) = (d.path().join("a"), d.path().join("b"));
    let log = run(&a);
    assert!(log.contains("input kind: textureless"), "the detected kind and its reason are printed: {log}");
    run(&b);
    for f in ["model.glb", "albedo.png", "roughness.png", "metallic.png", "bump.png", "rm.png", "preview.png"] {
        let (x, y) = (std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap());
        assert!(!x.is_empty());
        assert!(x == y, "{f} differs between two runs with the same seed");
    }
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(a.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["input_kind"], "textureless");
    assert_eq!(report["seed"], 5);
    // Texture-less: painted procedurally, each slot's material and why in the report.
    let parts: Vec<(String, String)> = report["procedural"]["assignments"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| (a["part"].as_str().unwrap().to_string(), a["material"].as_str().unwrap().to_string()))
        .collect();
    assert_eq!(parts, vec![("wood".to_string(), "wood".to_string()), ("iron".to_string(), "rusty iron".to_string())]);
    assert!(log.contains("rusty iron"), "the parts are printed: {log}");
    assert!(report["seconds"]["total"].as_f64().unwrap() > 0.0);
    let albedo = image::open(a.join("albedo.png")).unwrap();
    assert_eq!((albedo.width(), albedo.height()), (128, 128));
    if let Some(errors) = validator_errors(&a.join("model.glb")) {
        assert_eq!(errors, 0);
    }
    // The GLB is back in the user's placement: the barrel stands on y = 0, 1 unit tall.
    let o = matany(&["info", "--json", a.join("model.glb").to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let (min, size) = (v["bounds_min"][1].as_f64().unwrap(), v["size"][1].as_f64().unwrap());
    assert!(min.abs() < 1e-4 && (size - 1.0).abs() < 1e-4, "{v}");
    assert_eq!(v["uv_problem_for_painting"], serde_json::Value::Null, "the painted UVs are a valid atlas");
    // No staging folders are left behind.
    assert_eq!(std::fs::read_dir(d.path()).unwrap().filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().starts_with('.')).count(), 0);
}

#[test]
fn a_textured_input_takes_its_slot_names_and_overrides_and_reports_them() {
    // The painted barrel is a textured mesh whose slots are called "wood" and "iron".
    let d = tempfile::tempdir().unwrap();
    let obj = d.path().join("barrel.obj");
    assert!(matany(&["example", "barrel", obj.to_str().unwrap()]).status.success());
    let first = d.path().join("first");
    let o = matany(&[
        "paint",
        obj.to_str().unwrap(),
        "-o",
        first.to_str().unwrap(),
        "--prompt",
        "a wooden barrel with iron bands",
        "--views",
        "0:0",
        "--uv-size",
        "64",
        "--refine-size",
        "0",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let glb = first.join("model.glb");
    let out = d.path().join("second");
    let o = matany(&[
        "paint",
        glb.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--input-kind",
        "albedo",
        "--part-material",
        "iron=brass",
        "--uv-size",
        "64",
        "--refine-size",
        "0",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("brass"), "the parts are printed: {}", text(&o));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let parts: Vec<(String, String, String)> = report["part_materials"]["parts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["part"].as_str().unwrap().to_string(), p["material"].as_str().unwrap_or("").to_string(), p["cue"].as_str().unwrap().to_string()))
        .collect();
    assert_eq!(parts, vec![("wood".into(), "wood".into(), "slot-name".into()), ("iron".into(), "brass".into(), "override".into())]);
    // Brass is metal: the metallic map is not the constants' 0 everywhere.
    let metallic = image::open(out.join("metallic.png")).unwrap().to_luma8();
    assert!(metallic.pixels().any(|p| p.0[0] == 255) && metallic.pixels().any(|p| p.0[0] == 0));
    if let Some(errors) = validator_errors(&out.join("model.glb")) {
        assert_eq!(errors, 0);
    }
}

/// A sphere as an ASCII PLY with 8-bit vertex colours lit from one side (stripes of two
/// colours along the azimuth times 0.25 + 0.75·max(0, n·l)), or unlit: a scanner's export.
fn vertex_coloured_sphere_ply(path: &Path, lit: bool) {
    let (rows, cols) = (40usize, 80usize);
    let l = [0.4f32, 0.8, 0.45];
    let norm = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
    let mut vertices = String::new();
    for i in 0..rows {
        for j in 0..cols {
            let (theta, phi) = (0.02 + (std::f32::consts::PI - 0.04) * i as f32 / (rows - 1) as f32, std::f32::consts::TAU * j as f32 / cols as f32);
            let n = [theta.sin() * phi.cos(), theta.cos(), theta.sin() * phi.sin()];
            let shade = if lit { 0.25 + 0.75 * ((n[0] * l[0] + n[1] * l[1] + n[2] * l[2]) / norm).max(0.0) } else { 1.0 };
            let albedo: [f32; 3] = if (j / 5) % 2 == 0 { [0.7, 0.5, 0.3] } else { [0.5, 0.6, 0.7] };
            let c = albedo.map(|a| (a * shade).powf(1.0 / 2.2) * 255.0);
            vertices += &format!("{} {} {} {} {} {}\n", 0.5 * n[0], 0.5 * n[1], 0.5 * n[2], c[0].round(), c[1].round(), c[2].round());
        }
    }
    let mut faces = Vec::new();
    for i in 0..rows - 1 {
        for j in 0..cols {
            let (a, b, c, d) = (i * cols + j, (i + 1) * cols + j, (i + 1) * cols + (j + 1) % cols, i * cols + (j + 1) % cols);
            faces.push(format!("3 {a} {c} {b}"));
            faces.push(format!("3 {a} {d} {c}"));
        }
    }
    let header = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        rows * cols,
        faces.len()
    );
    std::fs::write(path, header + &vertices + &faces.join("\n") + "\n").unwrap();
}

#[test]
fn paint_de_lights_a_vertex_coloured_scan_and_keeps_unlit_vertex_colours() {
    let d = tempfile::tempdir().unwrap();
    for (lit, kind) in [(true, "scanned"), (false, "albedo")] {
        let ply = d.path().join(format!("{kind}.ply"));
        vertex_coloured_sphere_ply(&ply, lit);
        let out = d.path().join(kind);
        let o = matany(&["paint", ply.to_str().unwrap(), "-o", out.to_str().unwrap(), "--uv-size", "128"]);
        assert!(o.status.success(), "{}", text(&o));
        assert!(text(&o).contains(&format!("input kind: {kind}")), "{}", text(&o));
        let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
        assert_eq!(report["input_kind"], kind);
        assert_eq!(report["delit"].is_null(), !lit, "a fitted light is reported for the scan only: {}", report["delit"]);
        if let Some(errors) = validator_errors(&out.join("model.glb")) {
            assert_eq!(errors, 0);
        }
    }
}

/// A real asset made into a vertex-coloured scan and vertex-coloured albedo by `eval --paint`:
/// the scan's light comes out of its vertex colours, the albedo's colours are kept.
#[test]
fn eval_paint_de_lights_a_real_vertex_coloured_scan_and_keeps_a_vertex_coloured_albedo() {
    let Some(assets) = matany_testdata::shared(env!("CARGO_MANIFEST_DIR"), "assets", "MATANY_ASSETS", "matany cli eval vertex colours") else { return };
    let d = tempfile::tempdir().unwrap();
    let json = d.path().join("real.json");
    let asset = assets.join("polyhaven-painted_wooden_cabinet/painted_wooden_cabinet_1k.gltf");
    let o = matany(&["eval", "--paint", asset.to_str().unwrap(), "--variants", "vertex-scan,vertex-albedo", "--json", json.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let outcomes = v["outcomes"].as_array().unwrap();
    let albedo = |o: &serde_json::Value, k: &str| o[k][0].as_f64().unwrap();
    let scan = outcomes.iter().find(|o| o["variant"] == "vertex-scan").unwrap();
    assert_eq!(scan["detected_kind"], "scanned", "{scan}");
    assert!(
        albedo(scan, "painted") < 0.75 * albedo(scan, "constants"),
        "de-lit albedo {} vs the lit vertex colours' {}",
        albedo(scan, "painted"),
        albedo(scan, "constants")
    );
    let kept = outcomes.iter().find(|o| o["variant"] == "vertex-albedo").unwrap();
    assert_eq!(kept["detected_kind"], "albedo", "{kept}");
    assert!((albedo(kept, "painted") - albedo(kept, "constants")).abs() < 1e-9, "vertex-coloured albedo kept: {kept}");
}

#[test]
fn paint_turns_an_open_mesh_wound_inside_out_and_paints_it_as_the_one_wound_outward() {
    // The example barrel without normals, as given and with every face reversed. Its staves
    // and hoops are open surfaces (no volume says where their outside is), so the loader
    // leaves them; `paint` finds them facing in by looking along and against their normals,
    // turns them and says so. Before, every point of the reversed barrel looked enclosed and
    // its iron bands rusted all over.
    let d = tempfile::tempdir().unwrap();
    let obj = d.path().join("barrel.obj");
    assert!(matany(&["example", "barrel", obj.to_str().unwrap()]).status.success());
    let src = std::fs::read_to_string(&obj).unwrap();
    let rewrite = |reverse: bool| -> String {
        let mut out = String::new();
        for line in src.lines().filter(|l| !l.starts_with("vn ")) {
            if let Some(rest) = line.strip_prefix("f ") {
                // Keep position and texture indices, drop the normal's.
                let mut corners: Vec<String> =
                    rest.split_whitespace().map(|c| c.split('/').take(2).filter(|p| !p.is_empty()).collect::<Vec<_>>().join("/")).collect();
                if reverse {
                    corners.reverse();
                }
                out += &format!("f {}\n", corners.join(" "));
            } else {
                out += line;
                out.push('\n');
            }
        }
        out
    };
    let metal = |name: &str, text_of: String| -> (f64, serde_json::Value, String) {
        let mesh = d.path().join(format!("{name}.obj"));
        std::fs::write(&mesh, text_of).unwrap();
        let out = d.path().join(name);
        let o =
            matany(&["paint", mesh.to_str().unwrap(), "--prompt", "a wooden barrel with rusty iron bands", "-o", out.to_str().unwrap(), "--uv-size", "256"]);
        assert!(o.status.success(), "{}", text(&o));
        let rm = image::open(out.join("metallic.png")).unwrap().to_luma8();
        let fraction = rm.pixels().filter(|p| p[0] > 178).count() as f64 / rm.pixels().len() as f64;
        let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
        (fraction, report["turned_inside_out"].clone(), text(&o))
    };
    let (outward, none, _) = metal("outward", rewrite(false));
    let (reversed, turned, said) = metal("reversed", rewrite(true));
    assert_eq!(none, 0, "nothing to turn in the barrel as made");
    assert!(turned.as_u64().unwrap_or(0) > 0 && said.contains("wound inside out"), "{turned}: {said}");
    assert!(outward > 0.1, "the bands are mostly bare iron: {outward}");
    assert!((reversed - outward).abs() < 0.01, "metal fraction {reversed} reversed vs {outward} as made");
}

#[test]
fn paint_rejects_bad_input_with_exit_2_and_writes_nothing() {
    let d = tempfile::tempdir().unwrap();
    let obj = octahedron(d.path());
    let out = d.path().join("out");
    for args in [
        vec!["paint", "missing.obj", "-o", out.to_str().unwrap()],
        vec!["paint", obj.to_str().unwrap(), "-o", out.to_str().unwrap(), "--views", "0:0,abc"],
        vec!["paint", obj.to_str().unwrap(), "-o", out.to_str().unwrap(), "--model", "/nonexistent/folder"],
    ] {
        let o = matany(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o));
        assert!(!out.exists(), "{args:?} wrote output");
    }
    // A compact model folder whose weights are not safetensors: the user's file, so exit 2,
    // and the message names it.
    let models = d.path().join("models");
    std::fs::create_dir(&models).unwrap();
    for f in ["estimator.safetensors", "refiner.safetensors"] {
        std::fs::write(models.join(f), b"not a safetensors file").unwrap();
    }
    let o = matany(&["paint", obj.to_str().unwrap(), "-o", out.to_str().unwrap(), "--model", models.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("estimator.safetensors") && text(&o).contains("not a readable safetensors file"), "{}", text(&o));
    assert!(!out.exists());
    // An -o that is a file, or a folder of someone else's files: a bad argument, refused
    // before painting, the file and the folder left as they were.
    let file = d.path().join("taken.txt");
    std::fs::write(&file, b"mine").unwrap();
    let theirs = d.path().join("theirs");
    std::fs::create_dir(&theirs).unwrap();
    std::fs::write(theirs.join("notes.txt"), b"mine").unwrap();
    for taken in [&file, &theirs] {
        let o = matany(&["paint", obj.to_str().unwrap(), "-o", taken.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{}", text(&o));
        assert!(text(&o).contains("is not a matany output folder"), "{}", text(&o));
    }
    assert_eq!(std::fs::read(&file).unwrap(), b"mine");
    assert_eq!(std::fs::read_dir(&theirs).unwrap().count(), 1);
}

/// The reference's tiny random-weight models, when ../shared is beside the checkout.
fn fixtures() -> Option<PathBuf> {
    matany_testdata::shared(env!("CARGO_MANIFEST_DIR"), "fixtures/official", "MATANY_FIXTURES", "matany cli")
}

/// A folder laid out like xanderhuang/material_estimator and material_refiner under `dir`:
/// the fixtures' tiny VAE and text encoder beside `unet`, with `scheduler`'s config.
fn released_folder(dir: &Path, fx: &Path, name: &str, unet: PathBuf, scheduler: PathBuf) -> PathBuf {
    let root = dir.join(name);
    for sub in ["tokenizer", "scheduler"] {
        std::fs::create_dir_all(root.join(sub)).unwrap();
    }
    for (name, src) in [("unet", unet), ("vae", fx.join("tiny_vae")), ("text_encoder", fx.join("tiny_text_encoder"))] {
        std::os::unix::fs::symlink(src, root.join(name)).unwrap();
    }
    std::fs::copy(scheduler, root.join("scheduler/scheduler_config.json")).unwrap();
    std::fs::write(root.join("tokenizer/vocab.json"), r#"{"<|startoftext|>": 998, "<|endoftext|>": 999}"#).unwrap();
    std::fs::write(root.join("tokenizer/merges.txt"), "#version: 0.2\n").unwrap();
    std::fs::write(root.join("model_index.json"), r#"{"unet": ["diffusers", "UNet2DConditionModel"], "vae": ["diffusers", "AutoencoderKL"]}"#).unwrap();
    root
}

/// The tiny estimator's released-layout folder in `dir`, and the example barrel beside it.
fn released_estimator_and_barrel(dir: &Path, fx: &Path) -> (PathBuf, PathBuf) {
    let unet = "tiny_estimator_unet";
    let est = released_folder(dir, fx, unet, fx.join(unet), fx.join("ddpm_x0_blend.scheduler_config.json"));
    let obj = dir.join("barrel.obj");
    assert!(matany(&["example", "barrel", obj.to_str().unwrap()]).status.success());
    (est, obj)
}

#[test]
fn paint_runs_the_released_pipeline_layout_from_diffusers_folders() {
    let Some(fx) = fixtures() else { return };
    let d = tempfile::tempdir().unwrap();
    let (est, obj) = released_estimator_and_barrel(d.path(), &fx);
    let unet = "tiny_refiner_unet";
    let refi = released_folder(d.path(), &fx, unet, fx.join(unet), fx.join("ddpm_x0_blend.scheduler_config.json"));
    let out = d.path().join("out");
    let o = matany(&[
        "paint",
        obj.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--model",
        est.to_str().unwrap(),
        "--refiner",
        refi.to_str().unwrap(),
        "--view-size",
        "32",
        "--views",
        "0:0,180:0",
        "--steps",
        "2",
        "--uv-size",
        "64",
        "--refine-size",
        "32",
        "--refine-steps",
        "2",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["estimator"], est.display().to_string());
    assert_eq!(report["refiner"], refi.display().to_string());
    assert_eq!(report["view_size"], 32);
    // The reference preset is the default with released weights; explicit choices win.
    assert_eq!(report["preset"], "reference");
    assert_eq!((report["refine_size"].as_u64(), report["refine_steps"].as_u64()), (Some(32), Some(2)));
    // The barrel is texture-less and no SD-1.5 is at hand: painted procedurally, and said so.
    assert!(report["fallbacks"][0].as_str().unwrap().contains("procedural"), "{report}");
    assert!(report["estimator_sampler"].as_str().unwrap().starts_with("DDPMScheduler"), "{report}");
    assert!(report["refiner_sampler"].as_str().unwrap().contains("clip_sample false"), "{report}");
    assert!(text(&o).contains("note: the released weights on a CPU: about"), "{}", text(&o));
    if let Some(errors) = validator_errors(&out.join("model.glb")) {
        assert_eq!(errors, 0);
    }
    // --preset is for the released weights only.
    let o = matany(&["paint", obj.to_str().unwrap(), "-o", d.path().join("compact-preset").to_str().unwrap(), "--preset", "fast"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("--preset") && !d.path().join("compact-preset").exists(), "{}", text(&o));
    // A refiner folder given as the estimator is refused with exit code 2.
    let o = matany(&["paint", obj.to_str().unwrap(), "-o", d.path().join("bad").to_str().unwrap(), "--model", refi.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("an estimator takes 21"), "{}", text(&o));
}

#[test]
fn paint_takes_a_coarse_texture_from_an_sd15_layout_and_refuses_bad_ones() {
    let Some(fx) = fixtures() else { return };
    let d = tempfile::tempdir().unwrap();
    let (est, obj) = released_estimator_and_barrel(d.path(), &fx);
    // The texture-less barrel with a coarse texture from the tiny SD-1.5 layout and depth
    // ControlNet (crates/models/tests/fixtures), in half precision.
    let sd15 = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/tests/fixtures/sd15_tiny");
    let sd = released_folder(d.path(), &fx, "sd15", sd15.join("unet"), fx.join("ddim_vpred.scheduler_config.json"));
    let base = |out: &Path| -> Vec<String> {
        [
            "paint",
            obj.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--model",
            est.to_str().unwrap(),
            "--refiner",
            "none",
            "--view-size",
            "32",
            "--views",
            "0:0,180:0",
            "--steps",
            "2",
            "--uv-size",
            "64",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let out = d.path().join("coarse");
    let mut args = base(&out);
    args.extend(["--texture-model", sd.to_str().unwrap(), "--controlnet", sd15.join("controlnet").to_str().unwrap(), "--dtype", "f16"].map(String::from));
    let o = matany(&args.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", text(&o));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert!(report["coarse_texture"].as_str().unwrap().contains("sd15"), "{report}");
    assert_eq!(report["dtype"], "f16");
    assert_eq!((report["steps"].as_u64(), report["coarse_steps"].as_u64(), report["views"].as_array().map(|v| v.len())), (Some(2), Some(2), Some(2)));
    assert_eq!(report["fallbacks"].as_array().map(|f| f.len()), Some(0));
    // Bad coarse-texture models and devices: exit 2, nothing written.
    for extra in [
        vec!["--texture-model", "/nonexistent/sd15"],
        vec!["--texture-model", sd.to_str().unwrap(), "--controlnet", "/nonexistent/cn"],
        vec!["--device", "tpu"],
        vec!["--device", "cuda:x"],
    ] {
        let out = d.path().join("refused");
        let mut args = base(&out);
        args.extend(extra.iter().map(|s| s.to_string()));
        let o = matany(&args.iter().map(|s| s.as_str()).collect::<Vec<_>>());
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {}", text(&o));
        assert!(!out.exists());
    }
}

#[test]
fn dataset_then_eval_reports_every_map_for_the_model_and_both_baselines() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    // Every view light-less, so the light-less rows exist whichever views are picked.
    let o =
        matany(&["dataset", "-o", data.to_str().unwrap(), "--objects", "2", "--seed", "3", "--view-size", "32", "--uv-size", "32", "--mix", "light-less=1"]);
    assert!(o.status.success(), "{}", text(&o));
    let json = d.path().join("eval.json");
    let o = matany(&["eval", "--data", data.to_str().unwrap(), "--views", "4", "--steps", "1", "--refine-steps", "1", "--json", json.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let rows = v["rows"].as_array().unwrap();
    for space in ["image", "uv"] {
        for method in ["matany", "train-mean", "input-as-albedo"] {
            let row = rows
                .iter()
                .find(|r| r["space"] == space && r["split"] == "all" && r["method"] == method)
                .unwrap_or_else(|| panic!("no {space}/{method} row: {v}"));
            let rmse = row["rmse"].as_array().unwrap();
            assert_eq!(rmse.len(), 4);
            assert!(rmse.iter().all(|x| x.as_f64().is_some_and(|x| (0.0..=1.0).contains(&x))), "{row}");
        }
    }
    // Light-less views show the albedo itself: taking the input as albedo is exact there,
    // and the training mean is not.
    let row = |method: &str| {
        rows.iter()
            .find(|r| r["space"] == "image" && r["split"] == "light-less" && r["method"] == method)
            .unwrap_or_else(|| panic!("no light-less {method} row: {v}"))
    };
    assert!(row("input-as-albedo")["rmse"][0].as_f64().unwrap() < 1e-6, "{}", row("input-as-albedo"));
    assert!(row("train-mean")["rmse"][0].as_f64().unwrap() > 0.01, "{}", row("train-mean"));
}

#[test]
fn a_signal_stops_paint_with_128_plus_its_number_and_nothing_written() {
    // SIGTERM is how job schedulers, `kill` and containers stop a run; SIGINT is Ctrl-C.
    for (signal, code) in [("TERM", 143), ("INT", 130)] {
        let d = tempfile::tempdir().unwrap();
        let obj = d.path().join("barrel.obj");
        assert!(matany(&["example", "barrel", obj.to_str().unwrap()]).status.success());
        let out = d.path().join("out");
        // The estimator's path, many steps: long enough to be stopped halfway.
        let child = Command::new(env!("CARGO_BIN_EXE_matany"))
            .args(["paint", obj.to_str().unwrap(), "-o", out.to_str().unwrap(), "--texture-less", "estimator", "--steps", "50", "--views", "10"])
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Once the run has claimed its output folder, it is painting.
        let lock = d.path().join(".out.lock");
        let t0 = std::time::Instant::now();
        while !lock.exists() {
            assert!(t0.elapsed().as_secs() < 120, "the run never started");
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        std::thread::sleep(std::time::Duration::from_millis(300));
        assert!(Command::new("kill").args([format!("-{signal}"), child.id().to_string()]).status().unwrap().success());
        let o = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(code), "SIG{signal}: {err}");
        assert!(err.contains("nothing was written"), "SIG{signal}: {err}");
        assert!(!out.exists(), "SIG{signal}: the output folder was written");
        let mut names: Vec<String> = std::fs::read_dir(d.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        names.sort();
        assert_eq!(names, ["barrel.mtl", "barrel.obj"], "SIG{signal}: nothing but the input is left");
    }
}

/// The lines of `paint --progress json`'s standard output, each parsed.
fn progress_lines(o: &Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&o.stdout).lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}"))).collect()
}

#[test]
fn paint_progress_json_reports_every_stage_in_order_and_a_last_line() {
    let d = tempfile::tempdir().unwrap();
    let obj = d.path().join("barrel.obj");
    assert!(matany(&["example", "barrel", obj.to_str().unwrap()]).status.success());
    let out = d.path().join("out");
    let o = matany(&["paint", obj.to_str().unwrap(), "-o", out.to_str().unwrap(), "--uv-size", "256", "--progress", "json"]);
    assert!(o.status.success(), "{}", text(&o));
    let lines = progress_lines(&o);
    let stages: Vec<&str> = lines.iter().filter(|l| l["event"] == "stage").map(|l| l["stage"].as_str().unwrap()).collect();
    assert_eq!(stages.first(), Some(&"load"), "{stages:?}");
    assert!(stages.ends_with(&["preview", "write"]), "{stages:?}");
    assert!(stages.len() >= 4, "the pipeline's own stages are reported: {stages:?}");
    // Time and each stage's steps only go forward; a step count never passes its total.
    let mut last_elapsed = 0.0;
    let mut done_in_stage = 0;
    for l in &lines {
        let elapsed = l["elapsed"].as_f64().unwrap();
        assert!(elapsed >= last_elapsed, "{l}");
        last_elapsed = elapsed;
        match l["event"].as_str().unwrap() {
            "stage" => done_in_stage = 0,
            "progress" => {
                let (done, total) = (l["done"].as_u64().unwrap(), l["total"].as_u64().unwrap());
                assert!(done >= done_in_stage && (total == 0 || done <= total), "{l}");
                done_in_stage = done;
            }
            "done" => {}
            other => panic!("unknown event {other}: {l}"),
        }
    }
    let last = lines.last().unwrap();
    assert_eq!(last["event"], "done", "{last}");
    let files: Vec<PathBuf> = last["files"].as_array().unwrap().iter().map(|f| PathBuf::from(f.as_str().unwrap())).collect();
    assert!(files.iter().any(|f| f.ends_with("model.glb")) && files.iter().all(|f| f.is_file()), "{files:?}");
    assert!(Path::new(last["report"].as_str().unwrap()).is_file());

    // A failure ends the stream with its exit code and the message naming the file.
    let flat = d.path().join("no-faces.obj");
    std::fs::write(&flat, "v 0 0 0\nv 1 0 0\nv 0 1 0\n").unwrap();
    let o = matany(&["paint", flat.to_str().unwrap(), "-o", d.path().join("out2").to_str().unwrap(), "--progress", "json"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let lines = progress_lines(&o);
    let last = lines.last().unwrap();
    assert_eq!((last["event"].as_str(), last["exit_code"].as_u64()), (Some("error"), Some(2)), "{last}");
    assert!(last["message"].as_str().unwrap().contains("no-faces.obj"), "{last}");
}

#[test]
fn eval_reads_its_meshes_within_the_limit_flags() {
    let d = tempfile::tempdir().unwrap();
    let obj = d.path().join("barrel.obj");
    assert!(matany(&["example", "barrel", obj.to_str().unwrap()]).status.success());
    let o = matany(&["eval", "--paint", obj.to_str().unwrap(), "--variants", "albedo-only", "--max-triangles", "100"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("barrel.obj") && text(&o).contains("--max-triangles"), "{}", text(&o));
}
