//! Format features the loaders must honour, on files the tests write: OBJ polygons, negative
//! indices and PBR MTL; PLY ASCII and binary with colours; glTF node transforms, strips and
//! fans, data URIs, texCoord sets, mirrored nodes, skins and ignored extensions.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use std::path::Path;

use common::{f32_bytes, u16_bytes, write_gltf};
use matany_formats::{LoadOptions, Loaded, load};
use serde_json::json;

fn load_ok(p: &Path) -> Loaded {
    load(p, &LoadOptions::default()).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn obj_quads_ngons_negative_indices_and_pbr_mtl() {
    let dir = tempfile::tempdir().unwrap();
    common::pattern(8, 8, 3).save(dir.path().join("albedo.png")).unwrap();
    image::GrayImage::from_fn(4, 4, |x, _| image::Luma([x as u8 * 60])).save(dir.path().join("rough.png")).unwrap();
    image::GrayImage::from_fn(4, 4, |_, y| image::Luma([y as u8 * 60])).save(dir.path().join("metal.png")).unwrap();
    common::flat_normal_map(4, 4).save(dir.path().join("normal map.png")).unwrap();
    std::fs::write(
        dir.path().join("m.mtl"),
        "newmtl wood\nKd 0.5 0.5 0.5\nmap_Kd albedo.png\nPr 0.3\nmap_Pr rough.png\nPm 0.0\nmap_Pm metal.png\nnorm -bm 0.5 normal map.png\n\
         newmtl steel\nKd 0.6 0.6 0.65\nPr 0.2\nPm 1\n",
    )
    .unwrap();
    std::fs::write(
        dir.path().join("m.obj"),
        "mtllib m.mtl\n\
         v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n\
         vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n\
         usemtl wood\n\
         f 1/1 2/2 3/3 4/4\n\
         v 2 0 0\nv 3 0 0\nv 3 1 0\nv 2.5 1.5 0\nv 2 1 0\n\
         usemtl steel\n\
         f -5 -4 -3 -2 -1\n",
    )
    .unwrap();
    let l = load_ok(&dir.path().join("m.obj"));
    let m = &l.mesh;
    assert_eq!(m.triangle_count(), 2 + 3, "a quad and a pentagon");
    assert_eq!(m.materials.len(), 2);
    assert_eq!(m.material_ids, [0, 0, 1, 1, 1]);
    let wood = &m.materials[0];
    // map_Kd replaces Kd; maps replace Pr/Pm.
    assert_eq!(wood.base_color_factor, [1.0; 4]);
    assert_eq!((wood.roughness_factor, wood.metallic_factor), (1.0, 1.0));
    assert_eq!(wood.normal_scale, 0.5);
    let mr = m.textures[wood.metallic_roughness_texture.unwrap().texture].image.to_rgb8();
    assert_eq!(*mr.get_pixel(3, 1), image::Rgb([255, 180, 60]));
    let steel = &m.materials[1];
    assert_eq!(steel.base_color_factor, [0.6, 0.6, 0.65, 1.0]);
    assert_eq!((steel.roughness_factor, steel.metallic_factor), (0.2, 1.0));
    // OBJ v up becomes glTF v down.
    let uv = m.uv0().unwrap();
    let v0 = m.positions.iter().position(|p| *p == [0.0, 0.0, 0.0]).unwrap();
    assert_eq!(uv[v0], [0.0, 1.0]);
    // No normals in the file: computed, facing +Z for this planar mesh.
    assert!(m.normals_computed && m.normals.iter().all(|n| common::approx(*n, [0.0, 0.0, 1.0], 1e-6)));
}

#[test]
fn obj_missing_texture_warns_and_falls_back_to_factors() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("a.mtl"), "newmtl red\nKd 1 0 0\nmap_Kd gone.png\n").unwrap();
    std::fs::write(dir.path().join("a.obj"), "mtllib a.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl red\nf 1 2 3\n").unwrap();
    let l = load_ok(&dir.path().join("a.obj"));
    assert!(l.warnings.iter().any(|w| w.contains("gone.png") && w.contains("not found")), "{:?}", l.warnings);
    let mat = &l.mesh.materials[0];
    assert!(mat.base_color_texture.is_none());
    assert_eq!(mat.base_color_factor, [1.0, 0.0, 0.0, 1.0]);
}

fn ply_header(format: &str, n_vertices: usize, n_faces: usize) -> String {
    format!(
        "ply\nformat {format} 1.0\ncomment made by a test\nelement vertex {n_vertices}\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nelement face {n_faces}\nproperty list uchar int vertex_indices\nend_header\n"
    )
}

#[test]
fn ply_ascii_and_binary_with_vertex_colours() {
    let dir = tempfile::tempdir().unwrap();
    let verts = [([0.0f32, 0.0, 0.0], [255u8, 0, 0]), ([1.0, 0.0, 0.0], [0, 255, 0]), ([1.0, 1.0, 0.0], [0, 0, 255]), ([0.0, 1.0, 0.0], [128, 128, 128])];
    let mut ascii = ply_header("ascii", 4, 1);
    for (p, c) in &verts {
        ascii += &format!("{} {} {} {} {} {}\n", p[0], p[1], p[2], c[0], c[1], c[2]);
    }
    ascii += "4 0 1 2 3\n";
    std::fs::write(dir.path().join("a.ply"), ascii).unwrap();
    for (name, le) in [("le.ply", true), ("be.ply", false)] {
        let mut b = ply_header(if le { "binary_little_endian" } else { "binary_big_endian" }, 4, 1).into_bytes();
        for (p, c) in &verts {
            for x in p {
                b.extend(if le { x.to_le_bytes() } else { x.to_be_bytes() });
            }
            b.extend(c);
        }
        b.push(4);
        for i in [0i32, 1, 2, 3] {
            b.extend(if le { i.to_le_bytes() } else { i.to_be_bytes() });
        }
        std::fs::write(dir.path().join(name), b).unwrap();
    }
    for f in ["a.ply", "le.ply", "be.ply"] {
        let m = load_ok(&dir.path().join(f)).mesh;
        assert_eq!(m.triangle_count(), 2, "{f}");
        assert_eq!(m.positions[2], [1.0, 1.0, 0.0], "{f}");
        // Colours are stored linear: sRGB 128 is about 0.216.
        assert_eq!(m.colors[0], [1.0, 0.0, 0.0, 1.0], "{f}");
        assert!((m.colors[3][0] - 0.2158605).abs() < 1e-5, "{f}: {:?}", m.colors[3]);
        assert!(m.uv0().is_none());
    }
}

/// A unit right triangle in XY, indices [0, 1, 2], as a glTF buffer: positions at 0, normals
/// at 36, two UV sets at 72 and 96, indices at 120.
fn triangle_buffer() -> Vec<u8> {
    let mut b = f32_bytes(&[0., 0., 0., 1., 0., 0., 0., 1., 0.]);
    b.extend(f32_bytes(&[0., 0., 1., 0., 0., 1., 0., 0., 1.]));
    b.extend(f32_bytes(&[0., 0., 1., 0., 0., 1.]));
    b.extend(f32_bytes(&[0.5, 0.5, 0.75, 0.5, 0.5, 0.75]));
    b.extend(u16_bytes(&[0, 1, 2]));
    b
}

fn triangle_views() -> serde_json::Value {
    json!([
        { "buffer": 0, "byteOffset": 0, "byteLength": 36 },
        { "buffer": 0, "byteOffset": 36, "byteLength": 36 },
        { "buffer": 0, "byteOffset": 72, "byteLength": 24 },
        { "buffer": 0, "byteOffset": 96, "byteLength": 24 },
        { "buffer": 0, "byteOffset": 120, "byteLength": 6 }
    ])
}

fn triangle_accessors() -> serde_json::Value {
    json!([
        { "bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0] },
        { "bufferView": 1, "componentType": 5126, "count": 3, "type": "VEC3" },
        { "bufferView": 2, "componentType": 5126, "count": 3, "type": "VEC2" },
        { "bufferView": 3, "componentType": 5126, "count": 3, "type": "VEC2" },
        { "bufferView": 4, "componentType": 5123, "count": 3, "type": "SCALAR" }
    ])
}

#[test]
fn gltf_nodes_are_flattened_with_world_transforms() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nodes.gltf");
    write_gltf(
        &path,
        &triangle_buffer(),
        json!({
            "bufferViews": triangle_views(),
            "accessors": triangle_accessors(),
            "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0, "NORMAL": 1 }, "indices": 4 }] }],
            // Parent translates by (10, 0, 0) and scales by 2; child rotates 90° about Z; a
            // second root instance is mirrored in X.
            "nodes": [
                { "children": [1], "translation": [10, 0, 0], "scale": [2, 2, 2] },
                { "mesh": 0, "rotation": [0, 0, std::f64::consts::FRAC_1_SQRT_2, std::f64::consts::FRAC_1_SQRT_2] },
                { "mesh": 0, "scale": [-1, 1, 1] }
            ],
            "scenes": [{ "nodes": [0, 2] }],
            "scene": 0
        }),
    );
    let m = load_ok(&path).mesh;
    assert_eq!(m.triangle_count(), 2);
    // Rotated: (1,0,0) → (0,1,0); scaled ×2, moved +10 in x.
    assert!(common::approx(m.positions[1], [10.0, 2.0, 0.0], 1e-6), "{:?}", m.positions[1]);
    assert!(common::approx(m.positions[2], [8.0, 0.0, 0.0], 1e-6), "{:?}", m.positions[2]);
    // The mirrored copy keeps facing +Z: its winding was flipped along with the geometry.
    let t = m.triangles[1];
    let [a, b, c] = t.map(|i| m.positions[i as usize]);
    let n = matany_mesh::normals::area_weighted_face_normal(a, b, c);
    assert!(n[2] > 0.0, "{n:?}");
    assert!(common::approx(m.normals[t[0] as usize], [0.0, 0.0, 1.0], 1e-6));
}

#[test]
fn gltf_extras_of_any_json_type_and_application_attributes_load() {
    // glTF 2.0 allows any JSON value in "extras", and attributes named "_…" for applications.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("extras.gltf");
    write_gltf(
        &path,
        &triangle_buffer(),
        json!({
            "bufferViews": triangle_views(),
            "accessors": triangle_accessors(),
            "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0, "NORMAL": 1, "_SCALAR_FIELD": 2 }, "indices": 4, "extras": "x" }], "extras": 5 }],
            "nodes": [{ "mesh": 0, "extras": [1, 2] }],
            "scenes": [{ "nodes": [0], "extras": null }],
            "scene": 0,
            "extras": { "author": "someone", "tags": ["a", "b"] }
        }),
    );
    let m = load_ok(&path).mesh;
    assert_eq!(m.triangle_count(), 1);
}

#[test]
fn gltf_strips_fans_and_texcoord_sets() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("modes.gltf");
    // A quad as a 4-vertex strip and as a 4-vertex fan.
    let mut bin = f32_bytes(&[0., 0., 0., 1., 0., 0., 0., 1., 0., 1., 1., 0.]);
    bin.extend(f32_bytes(&[0., 0., 0., 1., 0., 0., 1., 1., 0., 0., 1., 0.]));
    bin.extend(f32_bytes(&[0., 0., 1., 0., 0., 1., 1., 1.]));
    bin.extend(f32_bytes(&[0.5, 0.5, 0.6, 0.5, 0.5, 0.6, 0.6, 0.6]));
    write_gltf(
        &path,
        &bin,
        json!({
            "bufferViews": [
                { "buffer": 0, "byteOffset": 0, "byteLength": 48 },
                { "buffer": 0, "byteOffset": 48, "byteLength": 48 },
                { "buffer": 0, "byteOffset": 96, "byteLength": 32 },
                { "buffer": 0, "byteOffset": 128, "byteLength": 32 }
            ],
            "accessors": [
                { "bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0] },
                { "bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0] },
                { "bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC2" },
                { "bufferView": 3, "componentType": 5126, "count": 4, "type": "VEC2" }
            ],
            "materials": [{ "pbrMetallicRoughness": { "baseColorTexture": { "index": 0, "texCoord": 1 } } }],
            "textures": [{ "source": 0 }],
            "images": [{ "uri": "tex.png" }],
            "meshes": [{ "primitives": [
                { "attributes": { "POSITION": 0 }, "mode": 5 },
                { "attributes": { "POSITION": 1, "TEXCOORD_0": 2, "TEXCOORD_1": 3 }, "mode": 6, "material": 0 }
            ] }],
            "nodes": [{ "mesh": 0 }],
            "scenes": [{ "nodes": [0] }]
        }),
    );
    common::pattern(4, 4, 0).save(dir.path().join("tex.png")).unwrap();
    let m = load_ok(&path).mesh;
    assert_eq!(m.triangle_count(), 4);
    // Every triangle, strip and fan alike, faces +Z (consistent winding).
    for t in 0..4 {
        let [a, b, c] = m.corners(t);
        assert!(matany_mesh::normals::area_weighted_face_normal(a, b, c)[2] > 0.0, "triangle {t}");
    }
    assert_eq!(m.uv_sets.len(), 2);
    assert_eq!(m.materials.len(), 2, "the strip has no material: a default one is added");
    let textured = m.materials.iter().find(|x| x.base_color_texture.is_some()).unwrap();
    assert_eq!(textured.base_color_texture.unwrap().tex_coord, 1);
    assert_eq!(m.uv_sets[1][4..], [[0.5, 0.5], [0.6, 0.5], [0.5, 0.6], [0.6, 0.6]]);
}

#[test]
fn gltf_skins_load_in_bind_pose_and_material_extensions_warn() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("skin.gltf");
    let mut bin = triangle_buffer();
    // One inverse bind matrix (identity) at byte 128.
    bin.extend(f32_bytes(&[1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.]));
    let mut views = triangle_views();
    views.as_array_mut().unwrap().push(json!({ "buffer": 0, "byteOffset": 128, "byteLength": 64 }));
    let mut accessors = triangle_accessors();
    accessors.as_array_mut().unwrap().push(json!({ "bufferView": 5, "componentType": 5126, "count": 1, "type": "MAT4" }));
    write_gltf(
        &path,
        &bin,
        json!({
            "extensionsUsed": ["KHR_materials_clearcoat"],
            "bufferViews": views,
            "accessors": accessors,
            "materials": [{ "extensions": { "KHR_materials_clearcoat": { "clearcoatFactor": 1 } } }],
            "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0 }, "indices": 4, "material": 0 }] }],
            "skins": [{ "joints": [1], "inverseBindMatrices": 5 }],
            // The skinned node's own transform must be ignored (glTF 2.0 §3.7.3).
            "nodes": [{ "mesh": 0, "skin": 0, "translation": [100, 0, 0] }, { "name": "joint" }],
            "scenes": [{ "nodes": [0, 1] }]
        }),
    );
    let l = load_ok(&path);
    assert_eq!(l.mesh.positions[1], [1.0, 0.0, 0.0]);
    assert!(l.warnings.iter().any(|w| w.contains("KHR_materials_clearcoat")), "{:?}", l.warnings);
}

#[test]
fn gltf_texture_transforms_are_baked_into_the_uvs_and_emissive_strength_applies() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("transform.gltf");
    common::pattern(4, 4, 1).save(dir.path().join("t.png")).unwrap();
    write_gltf(
        &path,
        &triangle_buffer(),
        json!({
            "extensionsUsed": ["KHR_texture_transform", "KHR_materials_emissive_strength"],
            "extensionsRequired": ["KHR_texture_transform"],
            "bufferViews": triangle_views(),
            "accessors": triangle_accessors(),
            "images": [{ "uri": "t.png" }],
            "textures": [{ "source": 0 }],
            "materials": [{
                "pbrMetallicRoughness": {
                    "baseColorTexture": { "index": 0, "extensions": { "KHR_texture_transform": { "offset": [0.5, 0.0], "scale": [0.5, 0.5] } } },
                    "metallicRoughnessTexture": { "index": 0, "extensions": { "KHR_texture_transform": { "offset": [0.5, 0.0], "scale": [0.5, 0.5] } } }
                },
                "normalTexture": { "index": 0, "extensions": { "KHR_texture_transform": { "rotation": 1.5707964, "texCoord": 1 } } },
                "emissiveFactor": [0.5, 0.25, 1.0],
                "extensions": { "KHR_materials_emissive_strength": { "emissiveStrength": 4.0 } }
            }],
            "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2, "TEXCOORD_1": 3 }, "indices": 4, "material": 0 }] }],
            "nodes": [{ "mesh": 0 }],
            "scenes": [{ "nodes": [0] }]
        }),
    );
    let l = load_ok(&path);
    let m = &l.mesh;
    let mat = &m.materials[0];
    // Base colour and metallic-roughness agree: UV0 itself moved, uv' = 0.5·uv + (0.5, 0).
    assert_eq!(mat.base_color_texture.map(|r| r.tex_coord), Some(0));
    assert_eq!(mat.metallic_roughness_texture.map(|r| r.tex_coord), Some(0));
    let uv0 = &m.uv_sets[0];
    for (got, src) in uv0.iter().zip([[0.0f32, 0.0], [1.0, 0.0], [0.0, 1.0]]) {
        let want = [0.5 * src[0] + 0.5, 0.5 * src[1]];
        assert!((got[0] - want[0]).abs() < 1e-6 && (got[1] - want[1]).abs() < 1e-6, "{got:?} vs {want:?}");
    }
    // The normal map reads TEXCOORD_1 rotated by 90°: (u, v) → (v, −u), in a set of its own.
    let set = mat.normal_texture.map(|r| r.tex_coord).unwrap() as usize;
    assert!(set >= 1);
    for (got, src) in m.uv_sets[set].iter().zip([[0.5f32, 0.5], [0.75, 0.5], [0.5, 0.75]]) {
        assert!((got[0] - src[1]).abs() < 1e-5 && (got[1] + src[0]).abs() < 1e-5, "{got:?} from {src:?}");
    }
    assert_eq!(mat.emissive_factor, [2.0, 1.0, 4.0]);
    assert!(!l.warnings.iter().any(|w| w.contains("KHR_texture_transform")), "{:?}", l.warnings);
}

#[test]
fn gltf_webp_textures_load_and_basisu_sources_are_honoured() {
    let dir = tempfile::tempdir().unwrap();
    let img = common::pattern(8, 4, 5).to_rgba8();
    image::DynamicImage::ImageRgba8(img.clone()).save_with_format(dir.path().join("t.webp"), image::ImageFormat::WebP).unwrap();
    let doc = |texture: serde_json::Value, required: &str| {
        json!({
            "extensionsUsed": [required],
            "extensionsRequired": [required],
            "bufferViews": triangle_views(),
            "accessors": triangle_accessors(),
            "images": [{ "uri": "t.webp" }],
            "textures": [texture],
            "materials": [{ "pbrMetallicRoughness": { "baseColorTexture": { "index": 0 } } }],
            "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0, "TEXCOORD_0": 2 }, "indices": 4, "material": 0 }] }],
            "nodes": [{ "mesh": 0 }],
            "scenes": [{ "nodes": [0] }]
        })
    };
    let webp = dir.path().join("webp.gltf");
    write_gltf(&webp, &triangle_buffer(), doc(json!({ "extensions": { "EXT_texture_webp": { "source": 0 } } }), "EXT_texture_webp"));
    let l = load_ok(&webp);
    let t = &l.mesh.textures[l.mesh.materials[0].base_color_texture.unwrap().texture];
    assert_eq!(t.image.to_rgba8().as_raw(), img.as_raw(), "lossless WebP decodes to the same texels");
    let ktx = dir.path().join("ktx.gltf");
    write_gltf(&ktx, &triangle_buffer(), doc(json!({ "extensions": { "KHR_texture_basisu": { "source": 0 } } }), "KHR_texture_basisu"));
    // KHR_texture_basisu's source is read (real KTX2 files: tests/compressed.rs); an image is
    // decoded by what its bytes are.
    let l = load_ok(&ktx);
    let t = &l.mesh.textures[l.mesh.materials[0].base_color_texture.unwrap().texture];
    assert_eq!(t.image.to_rgba8().as_raw(), img.as_raw());
}

#[test]
fn gltf_meshopt_compressed_geometry_decodes_to_the_original() {
    use base64::Engine as _;
    let dir = tempfile::tempdir().unwrap();
    // A quad of two triangles, uncompressed for reference.
    let positions: Vec<[f32; 3]> = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]];
    let idx: Vec<u32> = vec![0, 1, 2, 0, 2, 3];
    let pos_enc = meshopt::encode_vertex_buffer(&positions).unwrap();
    let idx_enc = meshopt::encode_index_buffer(&idx, positions.len()).unwrap();
    let mut packed = pos_enc.clone();
    while !packed.len().is_multiple_of(4) {
        packed.push(0);
    }
    let idx_at = packed.len();
    packed.extend(&idx_enc);
    let uri = format!("data:application/octet-stream;base64,{}", base64::engine::general_purpose::STANDARD.encode(&packed));
    let doc = json!({
        "asset": { "version": "2.0" },
        "extensionsUsed": ["EXT_meshopt_compression"],
        "extensionsRequired": ["EXT_meshopt_compression"],
        "buffers": [
            { "byteLength": packed.len(), "uri": uri },
            { "byteLength": 60, "extensions": { "EXT_meshopt_compression": { "fallback": true } } }
        ],
        "bufferViews": [
            { "buffer": 1, "byteOffset": 0, "byteLength": 48, "byteStride": 12,
              "extensions": { "EXT_meshopt_compression": { "buffer": 0, "byteOffset": 0, "byteLength": pos_enc.len(), "byteStride": 12, "count": 4, "mode": "ATTRIBUTES" } } },
            { "buffer": 1, "byteOffset": 48, "byteLength": 12,
              "extensions": { "EXT_meshopt_compression": { "buffer": 0, "byteOffset": idx_at, "byteLength": idx_enc.len(), "byteStride": 2, "count": 6, "mode": "TRIANGLES" } } }
        ],
        "accessors": [
            { "bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0] },
            { "bufferView": 1, "componentType": 5123, "count": 6, "type": "SCALAR" }
        ],
        "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0 }, "indices": 1 }] }],
        "nodes": [{ "mesh": 0 }],
        "scenes": [{ "nodes": [0] }]
    });
    let path = dir.path().join("meshopt.gltf");
    std::fs::write(&path, serde_json::to_vec(&doc).unwrap()).unwrap();
    let l = load_ok(&path);
    assert_eq!(l.mesh.positions, positions, "positions decode exactly");
    assert_eq!(l.mesh.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    // Corrupt compressed bytes: refused with the view named, not a crash.
    let mut bad = doc.clone();
    bad["bufferViews"][0]["extensions"]["EXT_meshopt_compression"]["byteLength"] = json!(3);
    let bad_path = dir.path().join("bad.gltf");
    std::fs::write(&bad_path, serde_json::to_vec(&bad).unwrap()).unwrap();
    let e = load(&bad_path, &LoadOptions::default()).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(e.contains("bufferViews[0]"), "{e}");
}

/// The glb fuzz target's meshopt find: a TRIANGLES-mode view whose count is no multiple of 3,
/// which meshoptimizer's C decoder asserts on (an abort no loader can catch). Refused first.
#[test]
fn a_meshopt_triangle_view_with_a_count_not_a_multiple_of_3_is_refused() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/glb/meshopt-triangles-count-not-multiple-of-3.glb");
    let Err(e) = load(&p, &LoadOptions::default()) else { panic!("{}: loaded", p.display()) };
    let e = e.to_string();
    // Its count (2881) is both no multiple of 3 and more than the view holds (5760 bytes of
    // u16): either refusal comes before the decoder is called.
    assert!(e.contains("EXT_meshopt_compression") && (e.contains("not a multiple of 3") || e.contains("more than the view's byteLength")), "{e}");
}

#[test]
fn a_closed_obj_wound_inside_out_without_normals_is_turned_outward_with_a_warning() {
    // A cube whose faces all wind clockwise seen from outside, and no normals: computed from
    // the winding, every normal would point into the cube. The loader reverses it and says so;
    // the same cube wound outward loads untouched and without the warning.
    let cube = |reverse: bool| {
        let faces = [[1, 2, 3, 4], [5, 8, 7, 6], [1, 5, 6, 2], [2, 6, 7, 3], [3, 7, 8, 4], [5, 1, 4, 8]];
        let mut s = String::from("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n");
        for f in faces {
            // Listed clockwise from outside: the inside-out cube as given.
            let f = if reverse { f } else { [f[3], f[2], f[1], f[0]] };
            s += &format!("f {} {} {} {}\n", f[0], f[1], f[2], f[3]);
        }
        s
    };
    let dir = tempfile::tempdir().unwrap();
    for (name, inside_out) in [("inside_out.obj", true), ("outward.obj", false)] {
        std::fs::write(dir.path().join(name), cube(inside_out)).unwrap();
        let l = load_ok(&dir.path().join(name));
        let m = &l.mesh;
        let turned = l.warnings.iter().any(|w| w.contains("wound inside out"));
        assert_eq!(turned, inside_out, "{name}: {:?}", l.warnings);
        // Every normal points away from the cube's centre.
        for (p, n) in m.positions.iter().zip(&m.normals) {
            let d = [p[0] - 0.5, p[1] - 0.5, p[2] - 0.5];
            assert!(d[0] * n[0] + d[1] * n[1] + d[2] * n[2] > 0.0, "{name}: normal {n:?} at {p:?}");
        }
    }
}
