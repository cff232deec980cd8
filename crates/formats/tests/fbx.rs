//! Binary FBX input: files Blender writes from a GLB matany exported come back with the same
//! triangles, positions (after FBX's axis and unit conversion), normals, UVs, materials and
//! texels; node transforms (rotation order, pre-rotation, pivots, geometric transforms) match
//! what Blender's own FBX importer makes of them; broken files are errors, never panics.
//!
//! The Blender checks skip (saying so) when `blender` is not installed, unless
//! MATANY_REQUIRE_BLENDER is set (CI installs Blender and sets it), as crates/cli/tests/cli.rs.
#![allow(clippy::unwrap_used, clippy::print_stderr, missing_docs)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use matany_formats::export::{ExportOptions, write_glb};
use matany_formats::{Format, LoadOptions, Loaded, load};
use matany_mesh::{Material, Mesh, MeshError, Texture, TextureRef};

// ---------------------------------------------------------------------------------------------
// A small binary FBX 7.4 writer, for files the tests build by hand.

/// A property value of a node record.
#[derive(Clone, Debug)]
enum P {
    I(i32),
    L(i64),
    D(f64),
    S(String),
    Ds(Vec<f64>),
    Is(Vec<i32>),
}

fn s(v: &str) -> P {
    P::S(v.to_string())
}

/// A node record.
#[derive(Clone, Debug)]
struct N {
    name: String,
    props: Vec<P>,
    children: Vec<N>,
}

fn n(name: &str, props: Vec<P>, children: Vec<N>) -> N {
    N { name: name.to_string(), props, children }
}

/// A `Properties70` `P` record: name, type, label, flags, values (typed as the FBX SDK and
/// Blender write them; Blender's importer checks).
fn prop(name: &str, ty: &str, label: &str, flags: &str, values: Vec<P>) -> N {
    let mut props = vec![s(name), s(ty), s(label), s(flags)];
    props.extend(values);
    n("P", props, vec![])
}

fn prop3(name: &str, v: [f64; 3]) -> N {
    let values = v.iter().map(|&x| P::D(x)).collect();
    if name.starts_with("Lcl ") { prop(name, name, "", "A", values) } else { prop(name, "Vector3D", "Vector", "", values) }
}

fn prop_int(name: &str, v: i32) -> N {
    prop(name, "int", "Integer", "", vec![P::I(v)])
}

fn prop_enum(name: &str, v: i32) -> N {
    prop(name, "enum", "", "", vec![P::I(v)])
}

fn prop_bool(name: &str, v: bool) -> N {
    prop(name, "bool", "", "", vec![P::I(i32::from(v))])
}

fn prop_double(name: &str, v: f64) -> N {
    prop(name, "double", "Number", "", vec![P::D(v)])
}

fn encode_prop(p: &P, out: &mut Vec<u8>) {
    match p {
        P::I(v) => {
            out.push(b'I');
            out.extend_from_slice(&v.to_le_bytes());
        }
        P::L(v) => {
            out.push(b'L');
            out.extend_from_slice(&v.to_le_bytes());
        }
        P::D(v) => {
            out.push(b'D');
            out.extend_from_slice(&v.to_le_bytes());
        }
        P::S(v) => {
            out.push(b'S');
            out.extend_from_slice(&(v.len() as u32).to_le_bytes());
            out.extend_from_slice(v.as_bytes());
        }
        P::Ds(v) => {
            out.push(b'd');
            out.extend_from_slice(&(v.len() as u32).to_le_bytes());
            out.extend_from_slice(&0u32.to_le_bytes());
            out.extend_from_slice(&(v.len() as u32 * 8).to_le_bytes());
            v.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
        }
        P::Is(v) => {
            out.push(b'i');
            out.extend_from_slice(&(v.len() as u32).to_le_bytes());
            out.extend_from_slice(&0u32.to_le_bytes());
            out.extend_from_slice(&(v.len() as u32 * 4).to_le_bytes());
            v.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
        }
    }
}

fn encode_node(node: &N, out: &mut Vec<u8>) {
    let start = out.len();
    out.extend_from_slice(&[0u8; 12]);
    out.push(node.name.len() as u8);
    out.extend_from_slice(node.name.as_bytes());
    let props_start = out.len();
    node.props.iter().for_each(|p| encode_prop(p, out));
    let props_len = out.len() - props_start;
    if !node.children.is_empty() || node.props.is_empty() {
        node.children.iter().for_each(|c| encode_node(c, out));
        out.extend_from_slice(&[0u8; 13]);
    }
    let end = out.len() as u32;
    out[start..start + 4].copy_from_slice(&end.to_le_bytes());
    out[start + 4..start + 8].copy_from_slice(&(node.props.len() as u32).to_le_bytes());
    out[start + 8..start + 12].copy_from_slice(&(props_len as u32).to_le_bytes());
}

const MAGIC: &[u8] = b"Kaydara FBX Binary  \0";

/// A whole binary FBX 7.4 file with `top` as its top-level records.
fn fbx_bytes(top: &[N]) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    out.extend_from_slice(&[0x1A, 0x00]);
    out.extend_from_slice(&7400u32.to_le_bytes());
    top.iter().for_each(|t| encode_node(t, &mut out));
    out.extend_from_slice(&[0u8; 13]);
    // The footer as the FBX SDK writes it (fbxcel only warns when it differs).
    out.extend_from_slice(&[0xfa, 0xbc, 0xab, 0x09, 0xd0, 0xc8, 0xd4, 0x66, 0xb1, 0x76, 0xfb, 0x83, 0x1c, 0xf7, 0x26, 0x7e]);
    out.extend_from_slice(&[0u8; 4]);
    while !out.len().is_multiple_of(16) {
        out.push(0);
    }
    out.extend_from_slice(&7400u32.to_le_bytes());
    out.extend_from_slice(&[0u8; 120]);
    out.extend_from_slice(&[0xf8, 0x5a, 0x8c, 0x6a, 0xde, 0xf5, 0xd9, 0x7e, 0xec, 0xe9, 0x0c, 0xe3, 0x75, 0x8f, 0x29, 0x0b]);
    out
}

/// `GlobalSettings` for the given up axis (the front and right axes follow, right-handed) and
/// centimetres per unit.
fn global_settings(z_up: bool, unit_cm: f64) -> N {
    let (up, front, front_sign) = if z_up { (2, 1, -1) } else { (1, 2, 1) };
    n(
        "GlobalSettings",
        vec![],
        vec![
            n("Version", vec![P::I(1000)], vec![]),
            n(
                "Properties70",
                vec![],
                vec![
                    prop_int("UpAxis", up),
                    prop_int("UpAxisSign", 1),
                    prop_int("FrontAxis", front),
                    prop_int("FrontAxisSign", front_sign),
                    prop_int("CoordAxis", 0),
                    prop_int("CoordAxisSign", 1),
                    prop_double("UnitScaleFactor", unit_cm),
                    prop_double("OriginalUnitScaleFactor", unit_cm),
                ],
            ),
        ],
    )
}

fn object(kind: &str, id: i64, name: &str, class: &str, children: Vec<N>) -> N {
    n(kind, vec![P::L(id), P::S(format!("{name}\u{0}\u{1}{kind}")), s(class)], children)
}

fn connect(src: i64, dst: i64) -> N {
    n("C", vec![s("OO"), P::L(src), P::L(dst)], vec![])
}

/// A mesh geometry: control points and polygons (last corner of each as `-(i + 1)`), with
/// per-corner normals, and UVs through an index when given.
fn geometry(id: i64, name: &str, points: &[[f64; 3]], polygons: &[&[i32]], uv: Option<(&[[f64; 2]], Vec<i32>)>, materials: Option<Vec<i32>>) -> N {
    let mut pvi = Vec::new();
    for poly in polygons {
        for (k, &i) in poly.iter().enumerate() {
            pvi.push(if k + 1 == poly.len() { -i - 1 } else { i });
        }
    }
    let mut children = vec![n("Vertices", vec![P::Ds(points.iter().flatten().copied().collect())], vec![]), n("PolygonVertexIndex", vec![P::Is(pvi)], vec![])];
    if let Some((uvs, index)) = uv {
        children.push(n(
            "LayerElementUV",
            vec![P::I(0)],
            vec![
                n("Name", vec![s("UVMap")], vec![]),
                n("MappingInformationType", vec![s("ByPolygonVertex")], vec![]),
                n("ReferenceInformationType", vec![s("IndexToDirect")], vec![]),
                n("UV", vec![P::Ds(uvs.iter().flatten().copied().collect())], vec![]),
                n("UVIndex", vec![P::Is(index)], vec![]),
            ],
        ));
    }
    if let Some(ids) = materials {
        children.push(n(
            "LayerElementMaterial",
            vec![P::I(0)],
            vec![
                n("MappingInformationType", vec![s("ByPolygon")], vec![]),
                n("ReferenceInformationType", vec![s("IndexToDirect")], vec![]),
                n("Materials", vec![P::Is(ids)], vec![]),
            ],
        ));
    }
    object("Geometry", id, name, "Mesh", children)
}

fn model(id: i64, name: &str, props: Vec<N>) -> N {
    object("Model", id, name, "Mesh", vec![n("Version", vec![P::I(232)], vec![]), n("Properties70", vec![], props)])
}

fn material(id: i64, name: &str, diffuse: [f64; 3]) -> N {
    object("Material", id, name, "", vec![n("Properties70", vec![], vec![prop("DiffuseColor", "Color", "", "A", diffuse.iter().map(|&x| P::D(x)).collect())])])
}

/// The top-level records of a file holding `objects` connected by `connections`.
fn document(settings: N, objects: Vec<N>, connections: Vec<N>) -> Vec<N> {
    vec![
        n("FBXHeaderExtension", vec![], vec![n("FBXHeaderVersion", vec![P::I(1003)], vec![]), n("FBXVersion", vec![P::I(7400)], vec![])]),
        n("Creator", vec![s("matany tests")], vec![]),
        settings,
        n(
            "Documents",
            vec![],
            vec![n("Count", vec![P::I(1)], vec![]), n("Document", vec![P::L(1), s(""), s("Scene")], vec![n("RootNode", vec![P::L(0)], vec![])])],
        ),
        n("References", vec![], vec![]),
        n("Definitions", vec![], vec![n("Version", vec![P::I(100)], vec![])]),
        n("Objects", vec![], objects),
        n("Connections", vec![], connections),
    ]
}

/// A unit quad (one polygon, four corners) with UVs and a cube-ish second part, two
/// materials, under a translated model in a Z-up file measured in metres.
fn quad_file() -> Vec<u8> {
    let points = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.5, 1.0]];
    let uvs = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]];
    let polygons: [&[i32]; 2] = [&[0, 1, 2, 3], &[0, 1, 4]];
    fbx_bytes(&document(
        global_settings(true, 100.0),
        vec![
            geometry(10, "Quad", &points, &polygons, Some((&uvs, vec![0, 1, 2, 3, 0, 1, 4])), Some(vec![0, 1])),
            model(20, "Quad", vec![prop3("Lcl Translation", [10.0, 20.0, 30.0])]),
            material(30, "Red", [1.0, 0.0, 0.0]),
            material(31, "Blue", [0.0, 0.0, 1.0]),
        ],
        vec![connect(20, 0), connect(10, 20), connect(30, 20), connect(31, 20)],
    ))
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn load_ok(p: &Path) -> Loaded {
    load(p, &LoadOptions::default()).unwrap_or_else(|e| panic!("{e}"))
}

fn load_err(p: &Path) -> MeshError {
    match std::panic::catch_unwind(|| load(p, &LoadOptions::default())) {
        Err(_) => panic!("loading {} panicked", p.display()),
        Ok(Ok(_)) => panic!("{} loaded but should not have", p.display()),
        Ok(Err(e)) => {
            assert!(e.is_bad_input(), "{e} should count as bad input");
            assert!(e.to_string().contains(&*p.file_name().unwrap().to_string_lossy()), "{e} does not name the file");
            e
        }
    }
}

fn close(a: [f32; 3], b: [f32; 3], tol: f32) -> bool {
    (0..3).all(|i| (a[i] - b[i]).abs() <= tol)
}

#[test]
fn a_hand_built_file_loads_with_polygon_ends_materials_and_the_axis_conversion() {
    let d = tempfile::tempdir().unwrap();
    let path = write(d.path(), "quad.fbx", &quad_file());
    assert_eq!(Format::detect(&path).unwrap(), Format::Fbx);
    // Detected from its first bytes too.
    let renamed = write(d.path(), "quad.bin", &quad_file());
    assert_eq!(Format::detect(&renamed).unwrap(), Format::Fbx);
    let loaded = load_ok(&path);
    let m = &loaded.mesh;
    assert_eq!(loaded.format, Format::Fbx);
    // The quad becomes two triangles, the triangle stays one.
    assert_eq!(m.triangle_count(), 3, "{:?}", m.triangles);
    let names: Vec<&str> = m.materials.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, ["Red", "Blue"]);
    assert_eq!(m.material_ids, [0, 0, 1]);
    // The model is kept as a node by name (its transform applied to the geometry).
    assert_eq!(m.nodes.iter().map(|n| n.name.as_str()).collect::<Vec<_>>(), ["Quad"]);
    assert_eq!(m.node_ids, [0, 0, 0]);
    assert_eq!(m.materials[0].base_color_factor, [1.0, 0.0, 0.0, 1.0]);
    // Z up in metres: file (x, y, z) + (10, 20, 30) lands at matany (x, z, −y).
    let apex = m.positions.iter().copied().find(|p| (p[1] - 31.0).abs() < 1e-5).expect("the apex");
    assert!(close(apex, [10.5, 31.0, -20.5], 1e-5), "{apex:?}");
    let b = m.bounds().unwrap();
    assert!(close(b.min, [10.0, 30.0, -21.0], 1e-5) && close(b.max, [11.0, 31.0, -20.0], 1e-5), "{b:?}");
    // The quad faces file +Z (counter-clockwise from above): matany +Y.
    for t in 0..2 {
        let [a, b, c] = m.corners(t);
        let cross = (b[2] - a[2]) * (c[0] - a[0]) - (b[0] - a[0]) * (c[2] - a[2]);
        assert!(cross > 0.0, "triangle {t} faces down");
    }
    // UVs flipped to the top-left origin: the corner at file uv (1, 1) has v = 0.
    let corner = m.positions.iter().position(|p| close(*p, [11.0, 30.0, -21.0], 1e-5)).unwrap();
    assert_eq!(m.uv_sets[0][corner], [1.0, 0.0]);
}

#[test]
fn broken_files_are_errors_that_name_the_file() {
    let d = tempfile::tempdir().unwrap();
    let good = quad_file();
    // Truncated anywhere in the records: an error, never a panic.
    let records_end = good.len() - 176;
    for (k, cut) in (0..records_end).step_by(7).enumerate() {
        let p = write(d.path(), &format!("cut{k}.fbx"), &good[..cut]);
        load_err(&p);
    }
    // Garbage after the magic.
    let mut x = 0x9e37_79b9u32;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        x
    };
    let mut garbage = good[..27].to_vec();
    garbage.extend((0..4096).map(|_| next() as u8));
    // Any single corrupted byte: loaded or refused, never a panic.
    let p = d.path().join("mutated.fbx");
    for _ in 0..1500 {
        let mut bytes = good.clone();
        let at = 27 + next() as usize % (records_end - 27);
        bytes[at] = next() as u8;
        std::fs::write(&p, &bytes).unwrap();
        let result = std::panic::catch_unwind(|| load(&p, &LoadOptions::default()));
        assert!(result.is_ok(), "byte {at} set to {} made the loader panic", bytes[at]);
    }
    let e = load_err(&write(d.path(), "garbage.fbx", &garbage)).to_string();
    assert!(e.contains("malformed binary FBX"), "{e}");
    // Not FBX at all, and ASCII FBX (refused with what to do).
    let e = load_err(&write(d.path(), "text.fbx", b"hello")).to_string();
    assert!(e.contains("not a binary FBX"), "{e}");
    let ascii = b"; FBX 7.4.0 project file\n; ----------------------------------------------------\n\nFBXHeaderExtension:  {\n}\n";
    let e = load_err(&write(d.path(), "ascii.fbx", ascii));
    assert!(matches!(e, MeshError::Unsupported { .. }), "{e}");
    assert!(e.to_string().contains("ASCII FBX") && e.to_string().contains("re-export"), "{e}");
    // A polygon corner naming a control point that does not exist.
    let points = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let bad = fbx_bytes(&document(
        global_settings(false, 1.0),
        vec![geometry(10, "Tri", &points, &[&[0, 1, 7]], None, None), model(20, "Tri", vec![])],
        vec![connect(20, 0), connect(10, 20)],
    ));
    let e = load_err(&write(d.path(), "range.fbx", &bad)).to_string();
    assert!(e.contains("Geometry \"Tri\".PolygonVertexIndex[2]") && e.contains("control point 7"), "{e}");
    // A UV index out of range.
    let uvs = [[0.0, 0.0]];
    let bad = fbx_bytes(&document(
        global_settings(false, 1.0),
        vec![geometry(10, "Tri", &points, &[&[0, 1, 2]], Some((&uvs, vec![0, 0, 5])), None), model(20, "Tri", vec![])],
        vec![connect(20, 0), connect(10, 20)],
    ));
    let e = load_err(&write(d.path(), "uv.fbx", &bad)).to_string();
    assert!(e.contains("UVIndex") && e.contains("index 5"), "{e}");
    // Models parented in a cycle.
    let bad = fbx_bytes(&document(
        global_settings(false, 1.0),
        vec![geometry(10, "Tri", &points, &[&[0, 1, 2]], None, None), model(20, "A", vec![]), model(21, "B", vec![])],
        vec![connect(20, 21), connect(21, 20), connect(10, 20)],
    ));
    let e = load_err(&write(d.path(), "cycle.fbx", &bad)).to_string();
    assert!(e.contains("cycle"), "{e}");
    // A triangle limit below the file's count is refused before the mesh is built.
    let p = write(d.path(), "limit.fbx", &good);
    let limits = matany_mesh::Limits { max_triangles: 2, ..Default::default() };
    let e = load(&p, &LoadOptions { limits }).unwrap_err();
    assert!(matches!(e, MeshError::Limit { what: "triangle count", .. }), "{e}");
}

// ---------------------------------------------------------------------------------------------
// Blender round trips.

/// Runs a Python script in Blender (background, factory settings) with `args` after `--`;
/// None, after saying why, when Blender is not installed and MATANY_REQUIRE_BLENDER is unset.
fn blender(dir: &Path, script: &str, args: &[&Path]) -> Option<String> {
    let file = dir.join("script.py");
    std::fs::write(&file, script).unwrap();
    let run = Command::new("blender").args(["-b", "--factory-startup", "--python-exit-code", "1", "--python"]).arg(&file).arg("--").args(args).output();
    match run {
        Ok(o) => {
            let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
            assert!(o.status.success(), "Blender failed:\n{text}");
            Some(text)
        }
        Err(e) => {
            assert!(std::env::var_os("MATANY_REQUIRE_BLENDER").is_none(), "Blender required (MATANY_REQUIRE_BLENDER is set) but not runnable: {e}");
            eprintln!("skipping the Blender FBX check: `blender` is not installed ({e}); install Blender to run it");
            None
        }
    }
}

/// Imports a GLB, saves its images as PNG files under `textures/`, and exports binary FBX
/// three ways: Y up with the textures copied beside it, Z up with FBX's unit set to metres and
/// relative texture paths, and with absolute texture paths.
const GLB_TO_FBX: &str = r#"
import os, sys
import bpy
import numpy

# Debian's Blender 3.4 glTF importer still uses `numpy.bool`, which the numpy it ships with
# (1.24) removed; the alias is restored for the import (tools/blender-check/report.py).
if not hasattr(numpy, "bool"):
    numpy.bool = bool

glb, out = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=glb)
textures = os.path.join(out, "textures")
os.makedirs(textures, exist_ok=True)
for img in bpy.data.images:
    if img.packed_file is None:
        continue
    name = bpy.path.clean_name(img.name)
    if not name.lower().endswith(".png"):
        name += ".png"
    path = os.path.join(textures, name)
    with open(path, "wb") as f:
        f.write(img.packed_file.data)
    img.filepath = path
    img.unpack(method="REMOVE")
    img.filepath = path
    img.reload()

for sub in ["copy", "absolute"]:
    os.makedirs(os.path.join(out, sub), exist_ok=True)
bpy.ops.export_scene.fbx(filepath=os.path.join(out, "copy", "yup.fbx"), path_mode="COPY", embed_textures=False)
bpy.ops.export_scene.fbx(filepath=os.path.join(out, "zup.fbx"), path_mode="RELATIVE", axis_up="Z", axis_forward="Y", apply_scale_options="FBX_SCALE_UNITS")
bpy.ops.export_scene.fbx(filepath=os.path.join(out, "absolute", "abs.fbx"), path_mode="ABSOLUTE")
print("MATANY images", sorted(os.listdir(textures)))
"#;

/// The test asset: a textured sphere (base colour, metallic-roughness and normal maps) and a
/// small untextured sphere with its own material, moved and scaled, then normalized so that
/// the GLB's node carries the placement.
fn original() -> Mesh {
    let mut m = common::textured_sphere();
    m.materials[0].name = "textured".into();
    let small = common::uv_sphere(0.2, 6, 10);
    let base = m.positions.len() as u32;
    m.positions.extend(small.positions.iter().map(|p| [p[0] + 0.9, p[1] + 0.3, p[2] - 0.4]));
    m.normals.extend_from_slice(&small.normals);
    m.uv_sets[0].extend_from_slice(&small.uv_sets[0]);
    m.triangles.extend(small.triangles.iter().map(|t| t.map(|i| i + base)));
    m.material_ids.extend(std::iter::repeat_n(1, small.triangles.len()));
    m.materials.push(Material {
        name: "painted".into(),
        base_color_factor: [0.8, 0.2, 0.1, 1.0],
        roughness_factor: 0.3,
        metallic_factor: 0.7,
        ..Material::default()
    });
    for p in &mut m.positions {
        *p = [p[0] * 3.0 + 5.0, p[1] * 3.0 - 2.0, p[2] * 3.0 + 10.0];
    }
    m.normalize();
    assert!(!m.to_world.is_identity());
    m
}

/// The mesh in the user's frame (where the GLB's node puts it).
fn placed(m: &Mesh) -> Vec<[f32; 3]> {
    m.positions.iter().map(|&p| m.to_world.apply(p)).collect()
}

fn nearest(points: &[[f32; 3]], q: [f32; 3]) -> (usize, f32) {
    points
        .iter()
        .enumerate()
        .map(|(i, p)| (i, ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap()
}

/// A triangle's corners as position keys, for matching triangles across files.
fn key(p: [f32; 3]) -> [i64; 3] {
    p.map(|c| (c * 1e4).round() as i64)
}

/// Compares a mesh loaded from Blender's FBX with the original, corner by corner.
fn assert_matches_original(label: &str, original: &Mesh, loaded: &Loaded) {
    let m = &loaded.mesh;
    let want = placed(original);
    assert_eq!(m.triangle_count(), original.triangle_count(), "{label}: triangle count");
    let (a, b) = (m.bounds().unwrap(), matany_mesh::Aabb::around(&want).unwrap());
    assert!(close(a.min, b.min, 1e-4) && close(a.max, b.max, 1e-4), "{label}: bounds {a:?} vs {b:?}");
    for (i, &p) in m.positions.iter().enumerate() {
        let (_, dist) = nearest(&want, p);
        assert!(dist <= 1e-4, "{label}: loaded vertex {i} {p:?} is {dist} from every original vertex");
    }
    for (i, &p) in want.iter().enumerate() {
        let (_, dist) = nearest(&m.positions, p);
        assert!(dist <= 1e-4, "{label}: original vertex {i} {p:?} is {dist} from every loaded vertex");
    }
    // Triangles matched by their corner positions: normals, UVs and materials per corner.
    let mut by_corners = std::collections::HashMap::new();
    for (t, tri) in original.triangles.iter().enumerate() {
        let mut k: Vec<[i64; 3]> = tri.iter().map(|&v| key(want[v as usize])).collect();
        k.sort();
        by_corners.insert(k, t);
    }
    assert_eq!(m.uv_sets.len(), 1, "{label}: one UV set");
    for (t, tri) in m.triangles.iter().enumerate() {
        let mut k: Vec<[i64; 3]> = tri.iter().map(|&v| key(m.positions[v as usize])).collect();
        k.sort();
        let Some(&o) = by_corners.get(&k) else { panic!("{label}: loaded triangle {t} matches no original triangle") };
        let name = |mesh: &Mesh, t: usize| mesh.materials[mesh.material_ids[t] as usize].name.clone();
        assert_eq!(name(m, t), name(original, o), "{label}: triangle {t}'s material");
        for &v in tri {
            let p = m.positions[v as usize];
            let w = *original.triangles[o].iter().find(|&&w| key(want[w as usize]) == key(p)).unwrap() as usize;
            let (n0, n1) = (original.normals[w], m.normals[v as usize]);
            let dot = n0[0] * n1[0] + n0[1] * n1[1] + n0[2] * n1[2];
            assert!(dot > 0.9999, "{label}: normal at {p:?}: {n1:?}, original {n0:?}");
            let (uv0, uv1) = (original.uv_sets[0][w], m.uv_sets[0][v as usize]);
            assert!((uv0[0] - uv1[0]).abs() < 1e-5 && (uv0[1] - uv1[1]).abs() < 1e-5, "{label}: uv at {p:?}: {uv1:?}, original {uv0:?}");
        }
        // Front faces stay counter-clockwise: the winding agrees with the normals.
        let [a, b, c] = m.corners(t);
        let (e1, e2) = ([b[0] - a[0], b[1] - a[1], b[2] - a[2]], [c[0] - a[0], c[1] - a[1], c[2] - a[2]]);
        let face = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
        let n = m.normals[tri[0] as usize];
        assert!(face[0] * n[0] + face[1] * n[1] + face[2] * n[2] > 0.0, "{label}: triangle {t} is wound backwards");
    }
    // Materials: names, the textured one's maps with their texels, the painted one's factors.
    let mat = |name: &str| m.materials.iter().find(|x| x.name == name).unwrap_or_else(|| panic!("{label}: no material {name:?}: {:?}", m.materials));
    let textured = mat("textured");
    let base = textured.base_color_texture.unwrap_or_else(|| panic!("{label}: base colour texture not found: {:?}", loaded.warnings));
    let texels = |t: TextureRef| m.textures[t.texture].image.to_rgba8();
    let original_texels = |t: Option<TextureRef>| original.textures[t.unwrap().texture].image.to_rgba8();
    assert!(texels(base) == original_texels(original.materials[0].base_color_texture), "{label}: base colour texels differ");
    assert_eq!(textured.base_color_factor, [1.0; 4], "{label}: textured base colour factor");
    let normal = textured.normal_texture.unwrap_or_else(|| panic!("{label}: normal map not found: {:?}", loaded.warnings));
    assert!(texels(normal) == original_texels(original.materials[0].normal_texture), "{label}: normal map texels differ");
    let painted = mat("painted");
    for (got, want) in painted.base_color_factor.iter().zip([0.8, 0.2, 0.1, 1.0]) {
        assert!((got - want).abs() < 1e-3, "{label}: painted base colour {:?}", painted.base_color_factor);
    }
    assert!((painted.roughness_factor - 0.3).abs() < 1e-3, "{label}: roughness {}", painted.roughness_factor);
    assert!((painted.metallic_factor - 0.7).abs() < 1e-3, "{label}: metallic {}", painted.metallic_factor);
}

#[test]
fn blender_fbx_round_trip_keeps_geometry_materials_and_texels() {
    let d = tempfile::tempdir().unwrap();
    let m = original();
    let glb = d.path().join("asset.glb");
    write_glb(&m, &glb, &ExportOptions::default()).unwrap();
    let out = d.path().join("blender");
    std::fs::create_dir_all(&out).unwrap();
    let Some(log) = blender(d.path(), GLB_TO_FBX, &[&glb, &out]) else { return };
    assert!(log.contains("MATANY images"), "{log}");

    for (label, file) in [("Y up, textures copied", out.join("copy/yup.fbx")), ("Z up, metres, relative textures", out.join("zup.fbx"))] {
        let loaded = load_ok(&file);
        assert_eq!(loaded.format, Format::Fbx);
        assert!(loaded.warnings.is_empty(), "{label}: {:?}", loaded.warnings);
        assert_matches_original(label, &m, &loaded);
        let base = loaded.mesh.materials.iter().find_map(|x| x.base_color_texture).unwrap();
        let source = loaded.mesh.textures[base.texture].source.clone().unwrap();
        assert!(source.starts_with(file.parent().unwrap()), "{label}: texture read from {}", source.display());
    }

    // Absolute paths from "the artist's machine" are never followed: the texture is missing
    // (a warning naming it, not an error) until a file of that name sits beside the FBX.
    let abs = out.join("absolute/abs.fbx");
    let loaded = load_ok(&abs);
    let textured = loaded.mesh.materials.iter().find(|x| x.name == "textured").unwrap();
    assert!(textured.base_color_texture.is_none());
    let warned = loaded.warnings.iter().find(|w| w.contains("not found")).unwrap_or_else(|| panic!("{:?}", loaded.warnings));
    assert!(warned.contains("abs.fbx") && warned.contains(".png"), "{warned}");
    for f in std::fs::read_dir(out.join("textures")).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, out.join("absolute").join(f.file_name().unwrap())).unwrap();
    }
    let loaded = load_ok(&abs);
    assert_matches_original("absolute paths, textures beside", &m, &loaded);

    // Blender's own file, truncated: an error, never a panic.
    let bytes = std::fs::read(out.join("copy/yup.fbx")).unwrap();
    for (k, cut) in [27, 100, bytes.len() / 3, bytes.len() / 2, bytes.len() - 300].into_iter().enumerate() {
        let p = d.path().join(format!("cut{k}.fbx"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        load_err(&p);
    }
}

/// Imports an FBX with Blender's importer and prints its mesh objects' world-space vertices
/// in matany's frame (Blender is Z up in metres; matany Y up: (x, z, −y)).
const FBX_WORLD_VERTICES: &str = r#"
import sys
import bpy

fbx, = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.fbx(filepath=fbx)
for obj in bpy.data.objects:
    if obj.type != "MESH":
        continue
    for v in obj.data.vertices:
        w = obj.matrix_world @ v.co
        print("MATANY v %.9f %.9f %.9f" % (w.x, w.z, -w.y))
"#;

#[test]
fn node_transforms_match_blenders_fbx_importer() {
    // Two nested models with the parts of the FBX transform formula where Blender's importer
    // follows the FBX SDK: rotation order, pre-rotation (in XYZ order), rotation and scaling
    // pivots and offsets, non-uniform scale, a geometric transform, in a Z-up file in inches.
    // (Blender 3.4 does not invert post-rotations and applies pre-rotations in the node's own
    // order; the unit tests in src/load/fbx/transform.rs cover those the SDK's way.)
    let points = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 1.0, 0.0], [0.0, 1.0, 0.5], [1.0, 0.5, 3.0]];
    let polygons: [&[i32]; 3] = [&[0, 1, 2, 3], &[0, 1, 4], &[2, 3, 4]];
    let parent = model(
        20,
        "Parent",
        vec![
            prop3("Lcl Translation", [3.0, -1.0, 2.0]),
            prop3("Lcl Rotation", [30.0, -45.0, 60.0]),
            prop3("Lcl Scaling", [1.5, 1.5, 1.5]),
            prop_enum("RotationOrder", 4),
            prop_bool("RotationActive", true),
            prop3("RotationPivot", [0.5, 0.25, -1.0]),
            prop3("RotationOffset", [0.1, 0.2, 0.3]),
        ],
    );
    let child = model(
        21,
        "Child",
        vec![
            prop3("Lcl Translation", [-2.0, 0.5, 1.0]),
            prop3("Lcl Rotation", [10.0, 20.0, 30.0]),
            // Non-uniform, yet commuting with the geometric rotation about Z: Blender cannot
            // hold the shear other combinations make (its objects are loc/rot/scale).
            prop3("Lcl Scaling", [2.0, 2.0, 0.5]),
            prop_bool("RotationActive", true),
            prop3("PreRotation", [-90.0, 0.0, 10.0]),
            prop3("ScalingPivot", [0.3, -0.2, 0.1]),
            prop3("ScalingOffset", [0.05, 0.0, -0.05]),
            prop3("GeometricTranslation", [0.2, 0.4, -0.6]),
            prop3("GeometricRotation", [0.0, 0.0, 45.0]),
            prop3("GeometricScaling", [1.0, 1.0, 2.0]),
        ],
    );
    let bytes = fbx_bytes(&document(
        global_settings(true, 2.54),
        vec![geometry(10, "Part", &points, &polygons, None, None), parent, child],
        vec![connect(20, 0), connect(21, 20), connect(10, 21)],
    ));
    let d = tempfile::tempdir().unwrap();
    let path = write(d.path(), "nested.fbx", &bytes);
    let loaded = load_ok(&path);
    let Some(log) = blender(d.path(), FBX_WORLD_VERTICES, &[&path]) else { return };
    let theirs: Vec<[f32; 3]> = log
        .lines()
        .filter_map(|l| l.strip_prefix("MATANY v "))
        .map(|l| {
            let v: Vec<f32> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            [v[0], v[1], v[2]]
        })
        .collect();
    assert_eq!(theirs.len(), points.len(), "Blender's vertices: {log}");
    let ours = &loaded.mesh.positions;
    for &p in &theirs {
        let (_, dist) = nearest(ours, p);
        assert!(dist <= 1e-4, "Blender puts a vertex at {p:?}; matany's nearest is {dist} away: {ours:?}");
    }
    for &p in ours {
        let (_, dist) = nearest(&theirs, p);
        assert!(dist <= 1e-4, "matany puts a vertex at {p:?}; Blender's nearest is {dist} away: {theirs:?}");
    }
}

/// Textures embedded in the FBX (Blender's `embed_textures`) are decoded from the file.
#[test]
fn embedded_textures_are_read_from_the_file() {
    let d = tempfile::tempdir().unwrap();
    let mut m = original();
    m.textures.truncate(1);
    m.materials[0].metallic_roughness_texture = None;
    m.materials[0].normal_texture = None;
    let glb = d.path().join("asset.glb");
    write_glb(&m, &glb, &ExportOptions::default()).unwrap();
    let script = GLB_TO_FBX.replace(
        "bpy.ops.export_scene.fbx(filepath=os.path.join(out, \"copy\", \"yup.fbx\"), path_mode=\"COPY\", embed_textures=False)",
        "bpy.ops.export_scene.fbx(filepath=os.path.join(out, \"copy\", \"yup.fbx\"), path_mode=\"COPY\", embed_textures=True)",
    );
    assert_ne!(script, GLB_TO_FBX);
    let out = d.path().join("blender");
    std::fs::create_dir_all(&out).unwrap();
    if blender(d.path(), &script, &[&glb, &out]).is_none() {
        return;
    }
    let lonely = d.path().join("lonely");
    std::fs::create_dir_all(&lonely).unwrap();
    let file = lonely.join("embedded.fbx");
    std::fs::copy(out.join("copy/yup.fbx"), &file).unwrap();
    let loaded = load_ok(&file);
    let textured = loaded.mesh.materials.iter().find(|x| x.name == "textured").unwrap();
    let base = textured.base_color_texture.unwrap_or_else(|| panic!("{:?}", loaded.warnings));
    let t: &Texture = &loaded.mesh.textures[base.texture];
    assert!(t.source.is_none(), "read from {:?}", t.source);
    assert!(Arc::clone(&t.image).to_rgba8() == m.textures[0].image.to_rgba8());
}
