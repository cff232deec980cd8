//! load → export → load keeps geometry, UVs, materials and texels, for GLB and OBJ, on meshes
//! the tests make themselves; every GLB written passes the Khronos validator.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use matany_formats::export::{ExportOptions, Placement, write_glb, write_obj};
use matany_formats::{LoadOptions, load};
use matany_mesh::{Mesh, Similarity};

fn load_mesh(p: &std::path::Path) -> Mesh {
    load(p, &LoadOptions::default()).unwrap_or_else(|e| panic!("{e}")).mesh
}

#[test]
fn glb_round_trip_is_exact() {
    let dir = tempfile::tempdir().unwrap();
    let mut m = common::textured_sphere();
    m.colors = m.positions.iter().map(|p| [p[0] + 0.5, p[1] + 0.5, 0.25, 1.0]).collect();
    let path = dir.path().join("sphere.glb");
    write_glb(&m, &path, &ExportOptions::default()).unwrap();
    let back = load_mesh(&path);
    assert!(back.positions == m.positions, "positions changed");
    assert!(back.triangles == m.triangles, "triangles changed");
    assert!(back.uv_sets == m.uv_sets, "UVs changed");
    assert!(back.colors == m.colors, "colours changed");
    for (a, b) in back.normals.iter().zip(&m.normals) {
        assert!(common::approx(*a, *b, 1e-6));
    }
    // Tangents were generated for the normal map and written.
    assert_eq!(back.tangents.len(), back.positions.len());
    let (m0, m1) = (&m.materials[0], &back.materials[0]);
    assert_eq!(m0.base_color_factor, m1.base_color_factor);
    for ((r0, t0), (r1, t1)) in m0.texture_slots().zip(m1.texture_slots()) {
        assert_eq!(r0, r1);
        assert_eq!(m.textures[t0.texture].image.to_rgba8(), back.textures[t1.texture].image.to_rgba8(), "{}", r0.name());
    }
    common::assert_valid(&[path]);
}

#[test]
fn glb_restores_the_original_placement_after_normalization() {
    let dir = tempfile::tempdir().unwrap();
    let mut m = common::uv_sphere(3.0, 8, 12);
    for p in &mut m.positions {
        *p = [p[0] + 10.0, p[1] - 4.0, p[2] + 100.0];
    }
    let original = m.positions.clone();
    m.normalize();
    assert!(m.bounds().unwrap().max.iter().all(|&c| c <= 0.5 + 1e-6));
    let placed = dir.path().join("placed.glb");
    let unit = dir.path().join("unit.glb");
    write_glb(&m, &placed, &ExportOptions::default()).unwrap();
    write_glb(&m, &unit, &ExportOptions { placement: Placement::Normalized, ..Default::default() }).unwrap();
    let back = load_mesh(&placed);
    assert_eq!(back.positions.len(), original.len());
    for (a, b) in back.positions.iter().zip(&original) {
        assert!(common::approx(*a, *b, 1e-5), "{a:?} vs {b:?}");
    }
    let back = load_mesh(&unit);
    assert!(back.positions == m.positions, "normalized positions changed");
    common::assert_valid(&[placed, unit]);
}

#[test]
fn obj_round_trip_keeps_geometry_uvs_and_material_channels() {
    let dir = tempfile::tempdir().unwrap();
    let mut m = common::textured_sphere();
    m.materials[0].roughness_factor = 1.0;
    m.materials[0].metallic_factor = 1.0;
    m.to_world = Similarity { scale: 2.5, translation: [1.0, 2.0, 3.0] };
    let path = dir.path().join("sphere.obj");
    let report = write_obj(&m, &path, &ExportOptions::default()).unwrap();
    assert!(report.files.iter().all(|f| f.is_file()));
    let back = load_mesh(&path);
    // OBJ vertices are rebuilt from face corners, so compare triangle by triangle (one
    // material: the triangle order is kept). The writer prints the shortest text that parses
    // back to the same f32, so positions are exact; OBJ stores v up, and 1 − (1 − v) may
    // differ from v in the last bit.
    assert_eq!(back.triangles.len(), m.triangles.len());
    let (uv0, uv1) = (m.uv0().unwrap(), back.uv0().unwrap());
    for (t0, t1) in m.triangles.iter().zip(&back.triangles) {
        for k in 0..3 {
            let (a, b) = (t0[k] as usize, t1[k] as usize);
            assert_eq!(back.positions[b], m.to_world.apply(m.positions[a]));
            assert!((uv1[b][0] - uv0[a][0]).abs() < 1e-6 && (uv1[b][1] - uv0[a][1]).abs() < 1e-6);
        }
    }
    let (t0, t1) = (&m.textures, &back.textures);
    let (m0, m1) = (&m.materials[0], &back.materials[0]);
    assert_eq!(t0[m0.base_color_texture.unwrap().texture].image.to_rgba8(), t1[m1.base_color_texture.unwrap().texture].image.to_rgba8());
    assert_eq!(t0[m0.normal_texture.unwrap().texture].image.to_rgb8(), t1[m1.normal_texture.unwrap().texture].image.to_rgb8());
    // Roughness and metallic travel as separate grey maps and are packed again: G and B
    // come back exactly.
    let mr0 = t0[m0.metallic_roughness_texture.unwrap().texture].image.to_rgba8();
    let mr1 = t1[m1.metallic_roughness_texture.unwrap().texture].image.to_rgba8();
    for (a, b) in mr0.pixels().zip(mr1.pixels()) {
        assert_eq!((a[1], a[2]), (b[1], b[2]));
    }
    assert_eq!((m1.roughness_factor, m1.metallic_factor), (1.0, 1.0));
}

#[test]
fn obj_with_factors_only_keeps_them() {
    let dir = tempfile::tempdir().unwrap();
    let mut m = common::uv_sphere(1.0, 6, 8);
    let mat = &mut m.materials[0];
    mat.base_color_factor = [0.2, 0.4, 0.6, 1.0];
    mat.roughness_factor = 0.35;
    mat.metallic_factor = 0.75;
    mat.emissive_factor = [0.1, 0.0, 0.0];
    let path = dir.path().join("plain.obj");
    write_obj(&m, &path, &ExportOptions::default()).unwrap();
    let back = load_mesh(&path);
    let b = &back.materials[0];
    assert_eq!(b.base_color_factor, [0.2, 0.4, 0.6, 1.0]);
    assert_eq!((b.roughness_factor, b.metallic_factor), (0.35, 0.75));
    assert_eq!(b.emissive_factor, [0.1, 0.0, 0.0]);
}

#[test]
fn a_failed_export_leaves_no_file_behind() {
    let dir = tempfile::tempdir().unwrap();
    let mut m = common::uv_sphere(1.0, 4, 4);
    // A material id out of range makes the mesh unusable: nothing may be written.
    m.material_ids[0] = 7;
    let path = dir.path().join("broken.glb");
    assert!(write_glb(&m, &path, &ExportOptions::default()).is_err());
    assert!(write_obj(&m, &dir.path().join("broken.obj"), &ExportOptions::default()).is_err());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}
