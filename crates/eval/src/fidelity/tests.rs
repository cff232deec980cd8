use std::sync::Arc;

use matany_mesh::color::linear_to_srgb;
use matany_mesh::{Material, Texture, TextureRef};
use matany_render::ViewSet;

use super::JOINT_BINS;
use super::*;

/// A UV sphere of radius 0.45 with equirectangular UVs and one material.
fn sphere(material: Material) -> Mesh {
    let mut m = matany_mesh::procedural::uv_sphere(24, 48, 0.45);
    m.materials = vec![material];
    m
}

fn flat(albedo: f32, roughness: f32, metallic: f32) -> Material {
    Material { base_color_factor: [albedo, albedo, albedo, 1.0], roughness_factor: roughness, metallic_factor: metallic, ..Material::default() }
}

#[test]
fn the_rmse_of_known_constant_maps_is_their_difference() {
    let truth = sphere(flat(0.2, 0.7, 1.0));
    let input = sphere(flat(0.2, 0.5, 0.0));
    // A painted mesh with other factors and a constant tilted normal map.
    let texel = [204u8, 128, 230, 255];
    let mut painted = sphere(flat(0.5, 0.4, 0.25));
    painted.textures = vec![Texture {
        name: "n".into(),
        image: Arc::new(image::DynamicImage::ImageRgba8(image::RgbaImage::from_pixel(4, 4, image::Rgba(texel)))),
        source: None,
    }];
    painted.materials[0].normal_texture = Some(TextureRef::uv0(0));
    let views = ViewSet::Objaverse10.views();
    let meshes = Compared { truth: &truth, input: &input, painted: &painted };
    let Comparison { painted: p, constants: c, chroma, delta_e: de, pixels, moments, .. } = compare(&meshes, &views[..3], 64, false, None, None);
    assert!(pixels > 3 * 1000, "{pixels} pixels");
    let albedo = (linear_to_srgb(0.5) - linear_to_srgb(0.2)) as f64;
    let t = [texel[0], texel[1], texel[2]].map(|b| 2.0 * b as f64 / 255.0 - 1.0);
    let len = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
    let bump = ((t[0] / len).powi(2) + (t[1] / len).powi(2) + (t[2] / len - 1.0).powi(2)) / 4.0 / 3.0;
    let expected = [albedo, 0.3, 0.75, bump.sqrt()];
    for m in 0..4 {
        assert!((p[m] - expected[m]).abs() < 2e-3, "map {m}: {} vs {}", p[m], expected[m]);
    }
    // The constants are the input's albedo (exact), 0.5, 0 and the flat normal.
    let expected_c = [0.0, 0.2, 1.0, 0.0];
    for m in 0..4 {
        assert!((c[m] - expected_c[m]).abs() < 1e-5, "constants map {m}: {} vs {}", c[m], expected_c[m]);
    }
    // Truth roughness 0.7 against estimate 0.4: mean p = 0.4, t = 0.7, p t = 0.28.
    assert!(
        (moments.roughness[0] - 0.4).abs() < 1e-4 && (moments.roughness[1] - 0.7).abs() < 1e-4 && (moments.roughness[3] - 0.28).abs() < 1e-4,
        "{moments:?}"
    );
    assert!(chroma.iter().all(|&c| c < 1e-3), "grey spheres have no chroma: {chroma:?}");
    // Grey 0.2 vs 0.5 linear: ΔE is the L* difference.
    let l = |v: f32| metrics::lab([linear_to_srgb(v); 3])[0] as f64;
    assert!((de[0] - (l(0.5) - l(0.2))).abs() < 0.05 && de[1].abs() < 1e-3, "{de:?}");
}

#[test]
fn variants_keep_only_what_the_user_would_have() {
    let mut m = sphere(Material {
        metallic_roughness_texture: Some(TextureRef::uv0(0)),
        normal_texture: Some(TextureRef::uv0(0)),
        base_color_texture: Some(TextureRef::uv0(0)),
        ..flat(0.8, 0.3, 1.0)
    });
    m.textures = vec![Texture {
        name: "t".into(),
        image: Arc::new(image::DynamicImage::ImageRgba8(image::RgbaImage::from_pixel(4, 4, image::Rgba([100, 150, 200, 255])))),
        source: None,
    }];
    let a = variants::albedo_only(&m);
    let mat = &a.materials[0];
    assert_eq!((mat.metallic_roughness_texture, mat.normal_texture, mat.base_color_texture), (None, None, Some(TextureRef::uv0(0))));
    assert_eq!((mat.metallic_factor, mat.roughness_factor), (0.0, 0.5));
    let t = variants::texture_less(&m);
    assert!(t.textures.is_empty() && t.materials[0].base_color_texture.is_none());
}

#[test]
fn a_scan_darkens_what_faces_away_from_the_light_and_keeps_the_albedo_where_lit() {
    // A white-textured sphere under a uniform environment and a key light from +Y.
    let mut m = sphere(Material { base_color_texture: Some(TextureRef::uv0(0)), ..flat(1.0, 0.5, 0.0) });
    m.textures = vec![Texture {
        name: "t".into(),
        image: Arc::new(image::DynamicImage::ImageRgba8(image::RgbaImage::from_pixel(64, 32, image::Rgba([128, 128, 128, 255])))),
        source: None,
    }];
    let light = ScanLight { environment: Environment::uniform([1.0; 3], 1.0), toward_key: [0.0, 1.0, 0.0], key_share: 0.5, exposure: 1.0 };
    let lit = variants::scan(&m, &light);
    let img = lit.textures[0].image.to_rgba8();
    // Row 0 of the equirect UVs is the top pole (facing the key), the last row the bottom.
    let top = img.get_pixel(10, 0).0[0] as f32;
    let bottom = img.get_pixel(10, 31).0[0] as f32;
    // Raw shading 0.5·(sky = 1) + 0.5·4·(n·l): 2.5 facing the key, 0.5 away from it; scaled
    // so that the peak is the exposure 1: the top keeps the albedo, the bottom gets a fifth.
    let albedo = matany_mesh::color::srgb_to_linear(128.0 / 255.0);
    let expect_bottom = 255.0 * linear_to_srgb(albedo * 0.2);
    assert!((top - 128.0).abs() < 3.0, "top {top}");
    assert!((bottom - expect_bottom).abs() < 3.0, "bottom {bottom} vs {expect_bottom}");
}

#[test]
fn the_fitted_shrinkage_recovers_a_known_linear_relation() {
    // Estimates p of roughness spread over [0.2, 0.8] with truth t = 0.3 + 0.5 p: λ = 0.5 and
    // prior 0.6; a normal tilt half the estimate's: λ = 0.5.
    let outcomes: Vec<Outcome> = (0..4)
        .map(|k| {
            let mut m = Moments::default();
            let ps: Vec<f64> = (0..100).map(|i| 0.2 + 0.6 * ((i * 37 + k * 11) % 100) as f64 / 99.0).collect();
            for &p in &ps {
                let t = 0.3 + 0.5 * p;
                for (j, v) in [p, t, p * p, p * t, t * t].into_iter().enumerate() {
                    m.roughness[j] += v / 100.0;
                }
                let tm = 0.25 * p;
                for (j, v) in [p, tm, p * p, p * tm, tm * tm].into_iter().enumerate() {
                    m.metallic[j] += v / 100.0;
                }
            }
            m.bump = [0.04, 0.02, 0.015];
            // Metallic: haze of 0.2 on dielectric texels, 0.9 on the metal ones (a tenth).
            m.metallic_joint = vec![0.0; JOINT_BINS * JOINT_BINS];
            let bin = |v: f64| ((v * JOINT_BINS as f64) as usize).min(JOINT_BINS - 1);
            m.metallic_joint[bin(0.2) * JOINT_BINS + bin(0.0)] = 0.9;
            m.metallic_joint[bin(0.9) * JOINT_BINS + bin(1.0)] = 0.1;
            Outcome {
                asset: format!("a{k}"),
                variant: Variant::AlbedoOnly,
                expected_kind: InputKind::Albedo,
                detected_kind: InputKind::Albedo,
                detection_reason: String::new(),
                lighting_r2: None,
                directional_r2: None,
                beyond_even_r2: None,
                painted: [0.0; 4],
                constants: [0.0; 4],
                relit: [0.0; 2],
                chroma_input: 0.0,
                chroma_painted: 0.0,
                chroma_truth: 0.0,
                mean_color_delta_e: [0.0; 2],
                pixels: 100,
                moments: m,
                materials: Vec::new(),
                timings: Vec::new(),
            }
        })
        .collect();
    let s = fit_shrinkage(&outcomes);
    assert!((s.roughness - 0.5).abs() < 1e-4 && (s.prior_roughness - 0.6).abs() < 1e-4, "{s:?}");
    // The haze is cut off by a threshold above it and the metal kept.
    assert!(s.metallic_threshold >= 0.2 && s.metallic_threshold < 0.9 && s.metallic > 0.8 && s.prior_metallic == 0.0, "{s:?}");
    assert!((s.bump - 0.5).abs() < 1e-6, "{s:?}");
}

#[test]
fn per_material_statistics_follow_the_triangles_labels() {
    // Truth: the upper hemisphere rough 0.2, the lower 0.8 (two slots); labels split the
    // same triangles, so each label sees only its own half's truth.
    let mut truth = sphere(flat(0.5, 0.2, 0.0));
    truth.materials.push(flat(0.5, 0.8, 1.0));
    let upper: Vec<bool> = (0..truth.triangles.len()).map(|t| truth.corners(t).iter().map(|c| c[1]).sum::<f32>() > 0.0).collect();
    truth.material_ids = upper.iter().map(|&u| if u { 0 } else { 1 }).collect();
    let input = sphere(flat(1.0, 0.5, 0.0));
    // The painted sphere has a constant tilted normal map: its relief is the tilt's.
    let texel = [204u8, 128, 230, 255];
    let mut painted = sphere(flat(0.5, 0.4, 0.0));
    painted.textures = vec![Texture {
        name: "n".into(),
        image: Arc::new(image::DynamicImage::ImageRgba8(image::RgbaImage::from_pixel(4, 4, image::Rgba(texel)))),
        source: None,
    }];
    painted.materials[0].normal_texture = Some(TextureRef::uv0(0));
    // Labels 1 and 2 are two parts of one material: they count as one.
    let labels: Vec<u32> = upper.iter().enumerate().map(|(t, &u)| if u { 1 + (t % 2) as u32 } else { 0 }).collect();
    let views = ViewSet::Objaverse10.views();
    let meshes = Compared { truth: &truth, input: &input, painted: &painted };
    let c = compare(&meshes, &views, 64, true, Some((&["lower".to_string(), "upper".to_string(), "upper".to_string()], &labels)), None);
    assert_eq!(c.materials.iter().map(|m| m.material.as_str()).collect::<Vec<_>>(), ["lower", "upper"]);
    let (lower, upper) = (&c.materials[0], &c.materials[1]);
    assert!((upper.truth_roughness[0] - 0.2).abs() < 1e-5 && (lower.truth_roughness[0] - 0.8).abs() < 1e-5, "{:?}", c.materials);
    assert!((upper.truth_metallic - 0.0).abs() < 1e-6 && (lower.truth_metallic - 1.0).abs() < 1e-6);
    assert!((upper.painted_roughness - 0.4).abs() < 1e-5 && (lower.painted_roughness - 0.4).abs() < 1e-5);
    assert_eq!(upper.pixels + lower.pixels, c.pixels);
    // Each label's truth roughness has no spread within its half.
    assert!((upper.truth_roughness[1] - 0.04).abs() < 1e-5 && (lower.truth_roughness[1] - 0.64).abs() < 1e-5);
    // Relief: none in the truth's flat normals; the painted tilt's |n − n_g|² / 4 everywhere.
    let t = [texel[0], texel[1], texel[2]].map(|b| 2.0 * b as f64 / 255.0 - 1.0);
    let len = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
    let tilt = ((t[0] / len).powi(2) + (t[1] / len).powi(2) + (t[2] / len - 1.0).powi(2)) / 4.0;
    for m in [upper, lower] {
        assert!(m.truth_bump.abs() < 1e-9, "{m:?}");
        assert!((m.painted_bump - tilt).abs() < 2e-3 * tilt.max(1e-3) + 1e-4, "{} vs {tilt}", m.painted_bump);
    }
    let table = material_markdown(&[Outcome {
        asset: "s".into(),
        variant: Variant::TextureLess,
        expected_kind: InputKind::TextureLess,
        detected_kind: InputKind::TextureLess,
        detection_reason: String::new(),
        lighting_r2: None,
        directional_r2: None,
        beyond_even_r2: None,
        painted: [0.0; 4],
        constants: [0.0; 4],
        relit: [0.0; 2],
        chroma_input: 0.0,
        chroma_painted: 0.0,
        chroma_truth: 0.0,
        mean_color_delta_e: [0.0; 2],
        pixels: c.pixels,
        moments: c.moments.clone(),
        materials: c.materials.clone(),
        timings: Vec::new(),
    }]);
    assert!(table.contains("| upper | 1 | 0.200 | 0.000 | 0.400 | 0.000 | 0.000 |"), "{table}");
}
