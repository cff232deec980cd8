//! Every real asset in ../shared/assets loads with the properties its README documents, and
//! survives export to GLB (validator-clean) and back.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use std::path::Path;

use matany_formats::export::{ExportOptions, write_glb};
use matany_formats::{Format, LoadOptions, load};

struct Expect {
    file: &'static str,
    format: Format,
    triangles: usize,
    materials: usize,
    uvs: bool,
    normals_in_file: bool,
    textured: bool,
}

const EXPECTED: &[Expect] = &[
    Expect { file: "WaterBottle/WaterBottle.gltf", format: Format::Gltf, triangles: 4510, materials: 1, uvs: true, normals_in_file: true, textured: true },
    Expect { file: "BoomBox/BoomBox.gltf", format: Format::Gltf, triangles: 6036, materials: 1, uvs: true, normals_in_file: true, textured: true },
    Expect { file: "FlightHelmet/FlightHelmet.gltf", format: Format::Gltf, triangles: 94722, materials: 6, uvs: true, normals_in_file: true, textured: true },
    Expect { file: "Fox/Fox.glb", format: Format::Glb, triangles: 576, materials: 1, uvs: true, normals_in_file: false, textured: true },
    Expect {
        file: "polyhaven-painted_wooden_cabinet/painted_wooden_cabinet_1k.gltf",
        format: Format::Gltf,
        triangles: 2227,
        materials: 1,
        uvs: true,
        normals_in_file: true,
        textured: true,
    },
    Expect { file: "polyhaven-sofa_03/sofa_03_1k.gltf", format: Format::Gltf, triangles: 8004, materials: 2, uvs: true, normals_in_file: true, textured: true },
    Expect {
        file: "polyhaven-wooden_table_02/wooden_table_02_1k.gltf",
        format: Format::Gltf,
        triangles: 196,
        materials: 1,
        uvs: true,
        normals_in_file: true,
        textured: true,
    },
    Expect {
        file: "yellow_bell_pepper/yellow_bell_pepper_no_stem_low.gltf",
        format: Format::Gltf,
        triangles: 968,
        materials: 1,
        uvs: true,
        normals_in_file: true,
        textured: true,
    },
    Expect { file: "untextured-spot/spot.obj", format: Format::Obj, triangles: 5856, materials: 1, uvs: true, normals_in_file: false, textured: false },
    Expect {
        file: "untextured-stanford-bunny/stanford-bunny.obj",
        format: Format::Obj,
        triangles: 69451,
        materials: 1,
        uvs: false,
        normals_in_file: false,
        textured: false,
    },
];

#[test]
fn every_asset_loads_as_documented() {
    let Some(dir) = common::assets() else { return };
    for e in EXPECTED {
        let path = dir.join(e.file);
        let loaded = load(&path, &LoadOptions::default()).unwrap_or_else(|err| panic!("{err}"));
        let m = &loaded.mesh;
        assert_eq!(loaded.format, e.format, "{}", e.file);
        assert_eq!(m.triangle_count(), e.triangles, "{}", e.file);
        assert_eq!(m.materials.len(), e.materials, "{}", e.file);
        assert_eq!(m.uv0().is_some(), e.uvs, "{}", e.file);
        assert_eq!(!m.normals_computed, e.normals_in_file, "{}", e.file);
        assert_eq!(m.has_textures(), e.textured, "{}", e.file);
        assert!(m.check().is_ok());
        // Normals are unit length everywhere, whether read or computed.
        assert!(m.normals.iter().all(|n| ((n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt() - 1.0).abs() < 1e-4), "{}", e.file);
    }
}

#[test]
fn flight_helmet_keeps_its_six_materials_and_node_transforms() {
    let Some(dir) = common::assets() else { return };
    let m = load(&dir.join("FlightHelmet/FlightHelmet.gltf"), &LoadOptions::default()).unwrap().mesh;
    let names: Vec<&str> = m.materials.iter().map(|m| m.name.as_str()).collect();
    for n in ["LeatherPartsMat", "RubberWoodMat", "GlassPlasticMat", "MetalPartsMat", "LensesMat", "HoseMat"] {
        assert!(names.contains(&n), "{names:?}");
    }
    // Every material has its own three textures (ORM shared between occlusion and MR).
    for mat in &m.materials {
        assert!(mat.base_color_texture.is_some() && mat.normal_texture.is_some());
        assert_eq!(mat.occlusion_texture.map(|t| t.texture), mat.metallic_roughness_texture.map(|t| t.texture));
    }
    assert_eq!(m.textures.len(), 15);
    // The helmet stands on the ground, about 0.72 tall once node transforms are applied.
    let b = m.bounds().unwrap();
    assert!(b.min[1].abs() < 1e-3 && (b.max[1] - 0.716).abs() < 1e-2, "{b:?}");
}

#[test]
fn base_color_texels_match_the_png_on_disk() {
    let Some(dir) = common::assets() else { return };
    let m = load(&dir.join("BoomBox/BoomBox.gltf"), &LoadOptions::default()).unwrap().mesh;
    let t = m.materials[0].base_color_texture.unwrap();
    let on_disk = image::open(dir.join("BoomBox/BoomBox_baseColor.png")).unwrap().to_rgba8();
    assert_eq!(m.textures[t.texture].image.to_rgba8(), on_disk);
}

#[test]
fn generated_tangents_agree_with_the_water_bottle_s_authored_ones() {
    // WaterBottle ships TANGENT; MikkTSpace on its normals and UVs must reproduce their
    // handedness everywhere and their direction closely (the authoring tool's welding differs).
    let Some(dir) = common::assets() else { return };
    let m = load(&dir.join("WaterBottle/WaterBottle.gltf"), &LoadOptions::default()).unwrap().mesh;
    assert_eq!(m.tangents.len(), m.positions.len());
    let mut g = m.clone();
    g.tangents.clear();
    assert!(g.generate_tangents(0));
    let same_sign = m.tangents.iter().zip(&g.tangents).filter(|(a, b)| a[3] == b[3]).count();
    let mean_dot: f32 = m.tangents.iter().zip(&g.tangents).map(|(a, b)| a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).sum::<f32>() / m.tangents.len() as f32;
    assert_eq!(same_sign, m.tangents.len());
    assert!(mean_dot > 0.95, "{mean_dot}");
}

#[test]
fn skinned_fox_loads_in_bind_pose() {
    let Some(dir) = common::assets() else { return };
    let m = load(&dir.join("Fox/Fox.glb"), &LoadOptions::default()).unwrap().mesh;
    // In bind pose the fox stands on y = 0 and is longest along z.
    let b = m.bounds().unwrap();
    let e = b.extent();
    assert!(b.min[1].abs() < 1.0, "{b:?}");
    assert!(e[2] > e[1] && e[1] > e[0], "{e:?}");
}

#[test]
fn assets_round_trip_through_glb_and_validate() {
    let Some(dir) = common::assets() else { return };
    let out = tempfile::tempdir().unwrap();
    let mut written = Vec::new();
    for e in EXPECTED.iter().filter(|e| e.textured) {
        let original = load(&dir.join(e.file), &LoadOptions::default()).unwrap().mesh;
        let name = Path::new(e.file).file_stem().unwrap().to_string_lossy().into_owned();
        let glb = out.path().join(format!("{name}.glb"));
        // The single-mesh layout writes positions as they are: bit for bit.
        write_glb(&original, &glb, &ExportOptions { hierarchy: false, ..Default::default() }).unwrap();
        let back = load(&glb, &LoadOptions::default()).unwrap().mesh;
        assert_eq!(back.triangle_count(), original.triangle_count(), "{name}");
        assert_eq!(back.materials.len(), original.materials.len(), "{name}");
        // Same triangles (primitives are grouped by material: compare as sets of corners).
        let key = |m: &matany_mesh::Mesh| {
            let mut v: Vec<[u32; 9]> = (0..m.triangle_count())
                .map(|t| {
                    let c = m.corners(t);
                    std::array::from_fn(|k| c[k / 3][k % 3].to_bits())
                })
                .collect();
            v.sort_unstable();
            v
        };
        assert!(key(&back) == key(&original), "{name}: geometry changed");
        // Texels survive exactly (PNG is lossless; JPEG sources were decoded once).
        for (m0, m1) in original.materials.iter().zip(&back.materials) {
            for ((r0, t0), (r1, t1)) in m0.texture_slots().zip(m1.texture_slots()) {
                assert_eq!(r0, r1);
                assert!(*original.textures[t0.texture].image == *back.textures[t1.texture].image, "{name}: {} texels changed", r0.name());
            }
        }
        written.push(glb);
        written.push(keeps_its_scene(&original, out.path(), &name));
    }
    common::assert_valid(&written);
}

/// Written with its hierarchy, the asset keeps every node that holds triangles, by name and in
/// order, with the same triangles on each; geometry round-trips through each node's frame
/// within float rounding. Returns the file written.
fn keeps_its_scene(original: &matany_mesh::Mesh, dir: &Path, name: &str) -> std::path::PathBuf {
    let glb = dir.join(format!("{name}-scene.glb"));
    write_glb(original, &glb, &ExportOptions::default()).unwrap();
    let back = load(&glb, &LoadOptions::default()).unwrap().mesh;
    // Nodes holding triangles, in order, with their triangle counts.
    let owners = |m: &matany_mesh::Mesh| -> Vec<(String, usize)> {
        let mut count = vec![0usize; m.nodes.len()];
        m.node_ids.iter().for_each(|&n| count[n as usize] += 1);
        m.nodes.iter().zip(count).filter(|(_, c)| *c > 0).map(|(n, c)| (n.name.clone(), c)).collect()
    };
    assert!(!original.nodes.is_empty(), "{name}: glTF nodes not kept");
    assert_eq!(owners(&back), owners(original), "{name}: nodes");
    // Triangles in order of (node, material) on both sides.
    let ordered = |m: &matany_mesh::Mesh| {
        let rank: Vec<usize> = {
            let mut seen = vec![usize::MAX; m.nodes.len()];
            let mut next = 0;
            for &n in &m.node_ids {
                if seen[n as usize] == usize::MAX {
                    seen[n as usize] = next;
                    next += 1;
                }
            }
            seen
        };
        let mut order: Vec<usize> = (0..m.triangle_count()).collect();
        order.sort_by_key(|&t| (rank[m.node_ids[t] as usize], m.material_ids[t]));
        order.into_iter().flat_map(|t| m.corners(t)).collect::<Vec<_>>()
    };
    let extent = original.bounds().map_or(1.0, |b| b.extent().into_iter().fold(0.0, f32::max));
    let (a, b) = (ordered(&back), ordered(original));
    let worst = a.iter().zip(&b).flat_map(|(p, q)| (0..3).map(move |k| (p[k] - q[k]).abs())).fold(0.0f32, f32::max);
    assert!(worst <= 1e-5 * extent, "{name}: a corner moved by {worst} (extent {extent})");
    glb
}
