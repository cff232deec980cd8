use std::sync::Arc;

use matany_mesh::color::linear_to_srgb;
use matany_mesh::{Material, TextureRef};

use super::*;

const W: u32 = 128;
const H: u32 = 64;

/// An albedo that ignores orientation: stripes of two colours along the azimuth, finer
/// speckle on top.
fn albedo(x: u32, y: u32) -> [f32; 3] {
    let stripe = (x / 8).is_multiple_of(2);
    let speck = ((x * 7 + y * 13) % 5) as f32 / 5.0 * 0.1;
    if stripe { [0.55 + speck, 0.35, 0.2] } else { [0.15 + speck, 0.3, 0.45] }
}

/// The unit normal at texel (x, y) of the sphere's equirectangular texture.
fn normal_at(x: u32, y: u32) -> [f32; 3] {
    let (u, v) = ((x as f32 + 0.5) / W as f32, (y as f32 + 0.5) / H as f32);
    let (theta, phi) = (v * std::f32::consts::PI, u * std::f32::consts::TAU);
    [theta.sin() * phi.cos(), theta.cos(), theta.sin() * phi.sin()]
}

fn textured_sphere(texel: impl Fn(u32, u32) -> [f32; 3]) -> Mesh {
    let mut m = matany_mesh::procedural::uv_sphere(32, 64, 0.45);
    let img = image::RgbaImage::from_fn(W, H, |x, y| {
        let c = texel(x, y).map(|v| (linear_to_srgb(v.clamp(0.0, 1.0)) * 255.0).round() as u8);
        image::Rgba([c[0], c[1], c[2], 255])
    });
    m.textures = vec![Texture { name: "t".into(), image: Arc::new(image::DynamicImage::ImageRgba8(img)), source: None }];
    m.materials = vec![Material { base_color_texture: Some(TextureRef::uv0(0)), ..Material::default() }];
    m
}

/// Shading 0.3 (sky; a convex sphere sees all of it) + 0.7·max(0, n·l), which peaks at 1.
fn shading(n: [f32; 3], l: [f32; 3]) -> f32 {
    0.3 + 0.7 * dot(n, l).max(0.0)
}

fn rmse(mesh: &Mesh) -> f64 {
    let img = mesh.textures[0].image.to_rgba8();
    let mut sum = 0.0;
    // Rows near the poles squeeze many texels onto a few triangles: measure between them.
    let rows = 6..H - 6;
    let count = rows.len() as f64 * W as f64 * 3.0;
    for y in rows {
        for x in 0..W {
            let a = albedo(x, y).map(|v| linear_to_srgb(v) as f64);
            let p = img.get_pixel(x, y).0;
            for k in 0..3 {
                sum += (p[k] as f64 / 255.0 - a[k]).powi(2);
            }
        }
    }
    (sum / count).sqrt()
}

#[test]
fn light_on_a_convex_object_is_divided_out() {
    // On a convex sphere a key light and the environment's nine terms cannot be told apart
    // (no shadows; a clamped cosine is nearly band-limited), and neither needs to be: the
    // fitted shading is the same.
    let l = normalize([0.5, 0.7, 0.3]);
    let lit = textured_sphere(|x, y| albedo(x, y).map(|a| a * shading(normal_at(x, y), l)));
    let (delit, fit) = fit_and_delight(&lit).expect("a textured mesh has a fit");
    assert!(fit.r2 > 0.5, "light explains a lit texture: R² {}", fit.r2);
    let (before, after) = (rmse(&lit), rmse(&delit));
    assert!(after < 0.25 * before, "albedo RMSE {after:.4} after de-lighting vs {before:.4} lit");
}

#[test]
fn a_shadowing_key_light_is_found_and_its_shadow_divided_out() {
    // The sphere under an untextured disc that hangs between it and the light.
    let l = normalize([0.6, 0.6, 0.2]);
    let mut mesh = textured_sphere(albedo);
    let centre = l.map(|c| 0.62 * c);
    let (t, b) = matany_render::math::basis(l);
    let base = mesh.positions.len() as u32;
    mesh.positions.push(centre);
    mesh.normals.push(l);
    for k in 0..24 {
        let phi = std::f32::consts::TAU * k as f32 / 24.0;
        mesh.positions.push(std::array::from_fn(|i| centre[i] + 0.3 * (phi.cos() * t[i] + phi.sin() * b[i])));
        mesh.normals.push(l);
    }
    for k in 0..24u32 {
        mesh.triangles.push([base, base + 1 + k, base + 1 + (k + 1) % 24]);
        mesh.material_ids.push(1);
    }
    mesh.uv_sets[0].resize(mesh.positions.len(), [0.0; 2]);
    mesh.materials.push(Material { name: "disc".into(), ..Material::default() });
    // Bake 0.3·sky + 0.7·shadow·max(0, n·l), ray-cast against the whole mesh.
    let bvh = Bvh::new(&mesh.positions, &mesh.triangles);
    let map = TexelMap::base_color(&mesh, 0, W, H);
    let sky = sky_visibility(&bvh, &map.points, 64, 1e-4);
    let key = light_visibility(&bvh, &map.points, l, 1e-4);
    let shadowed = key.iter().zip(&map.points).filter(|(v, p)| **v == 0.0 && p.is_some_and(|p| dot(p.normal, l) > 0.3)).count();
    assert!(shadowed > 200, "the disc shadows part of the lit side ({shadowed} texels)");
    let factor = map.points.iter().enumerate().map(|(i, p)| p.map(|p| [0.3 * sky[i] + 0.7 * key[i] * dot(p.normal, l).max(0.0); 3])).collect();
    let lit_img = FactorRaster { width: W, height: H, factor }.modulate(&mesh.textures[0].image, &|c, f| std::array::from_fn(|k| c[k] * f[k]));
    let mut lit = mesh.clone();
    lit.textures[0].image = Arc::new(lit_img);
    let (delit, fit) = fit_and_delight(&lit).expect("a textured mesh has a fit");
    let found = fit.toward_key.expect("a key light");
    let angle = dot(found, l).clamp(-1.0, 1.0).acos().to_degrees();
    assert!(angle < 5.0, "key light off by {angle:.1}°");
    let (before, after) = (rmse(&lit), rmse(&delit));
    assert!(after < 0.3 * before, "albedo RMSE {after:.4} after de-lighting vs {before:.4} lit");
}

#[test]
fn an_albedo_texture_is_not_explained_by_light() {
    let plain = textured_sphere(albedo);
    let fit = fit_light(&plain).expect("a textured mesh has a fit");
    assert!(fit.r2 < 0.1, "R² {} for a texture whose colour ignores orientation", fit.r2);
}

#[test]
fn no_texture_gives_no_fit() {
    assert!(fit_light(&matany_mesh::procedural::uv_sphere(8, 16, 0.45)).is_none());
}

#[test]
fn a_coloured_light_is_fitted_per_channel() {
    // A bluish sky everywhere and a warm key from one side: the shaded side's light is
    // bluer than the lit side's by B / R 1.42, which grey light would leave in the albedo.
    let l = normalize([0.5, 0.6, 0.4]);
    let (sky, key) = ([0.24, 0.26, 0.32], [0.72, 0.66, 0.58]);
    let light = |n: [f32; 3]| -> [f32; 3] { std::array::from_fn(|c| sky[c] + key[c] * dot(n, l).max(0.0)) };
    let lit = textured_sphere(|x, y| {
        let (a, s) = (albedo(x, y), light(normal_at(x, y)));
        std::array::from_fn(|c| a[c] * s[c])
    });
    let fit = fit_light(&lit).expect("a textured mesh has a fit");
    let blue_over_red = |s: [f32; 3]| s[2] / s[0];
    let away = l.map(|c| -c);
    let truth = blue_over_red(light(away)) / blue_over_red(light(l));
    let fitted = blue_over_red(channel_shading(&fit, away, 1.0, 0.0)) / blue_over_red(channel_shading(&fit, l, 1.0, 1.0));
    assert!((truth - 1.42).abs() < 0.01, "{truth}");
    assert!((fitted / truth).ln().abs() < 0.1, "the shaded side's light is bluer by {fitted:.3}, truly {truth:.3}");
    let grey = LightFit { channels: None, ..fit.clone() };
    let g = blue_over_red(channel_shading(&grey, away, 1.0, 0.0)) / blue_over_red(channel_shading(&grey, l, 1.0, 1.0));
    assert!((g - 1.0).abs() < 1e-6, "grey light has no cast: {g}");
}

/// The sphere's vertices coloured by `colour(normal)`, with no texture: a scanner's export.
fn vertex_coloured_sphere(colour: impl Fn([f32; 3]) -> [f32; 3]) -> Mesh {
    let mut m = matany_mesh::procedural::uv_sphere(48, 96, 0.45);
    m.colors = m
        .normals
        .iter()
        .map(|&n| {
            let c = colour(n);
            [c[0], c[1], c[2], 1.0]
        })
        .collect();
    m.textures.clear();
    m.materials = vec![Material::default()];
    m
}

/// Stripes of two colours along the azimuth (as `albedo`'s), which ignore where the surface
/// faces.
fn banded(n: [f32; 3]) -> [f32; 3] {
    let azimuth = n[2].atan2(n[0]) + std::f32::consts::PI;
    if (azimuth / std::f32::consts::TAU * 16.0) as i32 % 2 == 0 { [0.55, 0.35, 0.2] } else { [0.15, 0.3, 0.45] }
}

/// RMSE in sRGB of `mesh`'s vertex colours against `banded`, up to one exposure (the
/// least-squares scale: de-lighting keeps the lit side's brightness, not the albedo's).
fn vertex_rmse(mesh: &Mesh) -> f64 {
    let pairs: Vec<([f32; 3], [f32; 3])> = mesh.colors.iter().zip(&mesh.normals).map(|(c, &n)| ([c[0], c[1], c[2]], banded(n))).collect();
    let (num, den) = pairs.iter().fold((0.0f64, 0.0f64), |(a, b), (c, t)| {
        (a + (0..3).map(|k| (c[k] * t[k]) as f64).sum::<f64>(), b + (0..3).map(|k| (t[k] * t[k]) as f64).sum::<f64>())
    });
    let s = (num / den) as f32;
    let sum: f64 = pairs
        .iter()
        .map(|(c, t)| (0..3).map(|k| (linear_to_srgb(c[k].clamp(0.0, 1.0)) - linear_to_srgb((s * t[k]).clamp(0.0, 1.0))).powi(2) as f64).sum::<f64>())
        .sum();
    (sum / (3 * pairs.len()) as f64).sqrt()
}

#[test]
fn lit_vertex_colours_are_detected_and_divided_out() {
    let l = normalize([0.5, 0.7, 0.3]);
    let lit = vertex_coloured_sphere(|n| banded(n).map(|a| a * shading(n, l)));
    let (detection, _) = crate::kind::detect(&lit);
    assert_eq!(detection.kind, crate::kind::InputKind::Scanned, "{}", detection.reason);
    let (delit, fit) = fit_and_delight(&lit).expect("vertex colours have a fit");
    assert!(fit.r2 > 0.5, "light explains lit vertex colours: R² {}", fit.r2);
    assert_eq!(delit.colors.len(), lit.colors.len());
    assert!(delit.textures.is_empty(), "no texture is made up");
    let (before, after) = (vertex_rmse(&lit), vertex_rmse(&delit));
    assert!(after < 0.4 * before, "vertex colour RMSE {after:.4} after de-lighting vs {before:.4} lit");
    // Unlit vertex colours are an albedo, and say so.
    let (detection, _) = crate::kind::detect(&vertex_coloured_sphere(banded));
    assert_eq!(detection.kind, crate::kind::InputKind::Albedo, "{}", detection.reason);
    assert!(detection.reason.contains("vertex colours"), "{}", detection.reason);
}

#[test]
fn one_light_over_textures_of_different_materials_is_fitted_as_one() {
    // The sphere's two halves (x < 0 and x > 0) hold materials of their own textures, one
    // dark and one light (a helmet's leather beside its brass), lit by one key light from
    // above. Fitted on the raw texels, the step between the halves reads as light from +x,
    // which de-lighting would then divide out: the dark half brightened, the light one
    // darkened.
    let l = normalize([0.1, 0.9, 0.2]);
    let scale = [0.25f32, 1.6];
    let mut mesh = textured_sphere(|x, y| albedo(x, y).map(|a| a * scale[0] * shading(normal_at(x, y), l)));
    let light = textured_sphere(|x, y| albedo(x, y).map(|a| a * scale[1] * shading(normal_at(x, y), l)));
    mesh.textures.push(light.textures[0].clone());
    mesh.materials.push(Material { base_color_texture: Some(TextureRef::uv0(1)), ..Material::default() });
    mesh.material_ids = (0..mesh.triangles.len()).map(|t| if mesh.corners(t).iter().map(|p| p[0]).sum::<f32>() > 0.0 { 1 } else { 0 }).collect();
    let (delit, fit) = fit_and_delight(&mesh).expect("a textured mesh has a fit");
    assert!(fit.r2 > 0.8, "one light explains both textures: R² {}", fit.r2);
    // Each texture against its own albedo, over the texels its half maps (x < 0: azimuth in
    // the second and third quarters of the equirectangular texture).
    for (k, s) in scale.iter().enumerate() {
        let (mut before, mut after, mut n) = (0.0f64, 0.0f64, 0.0f64);
        let lit_img = mesh.textures[k].image.to_rgba8();
        let out_img = delit.textures[k].image.to_rgba8();
        for y in 8..H - 8 {
            for x in 0..W {
                let nx = normal_at(x, y)[0];
                if (k == 0 && nx > -0.2) || (k == 1 && nx < 0.2) {
                    continue;
                }
                // The de-lit albedo keeps the texture's own scale; compare in linear light.
                let truth = albedo(x, y).map(|a| (a * s).min(1.0));
                for c in 0..3 {
                    let lit = srgb_to_linear(lit_img.get_pixel(x, y).0[c] as f32 / 255.0);
                    let out = srgb_to_linear(out_img.get_pixel(x, y).0[c] as f32 / 255.0);
                    before += ((lit - truth[c]) as f64).powi(2);
                    after += ((out - truth[c]) as f64).powi(2);
                    n += 1.0;
                }
            }
        }
        let (before, after) = ((before / n).sqrt(), (after / n).sqrt());
        assert!(after < 0.5 * before, "texture {k}: albedo RMSE {after:.4} de-lit vs {before:.4} lit");
    }
}

#[test]
fn one_light_over_a_dark_and_a_light_texture_is_detected_as_a_scan() {
    // The mesh of the test above: two materials of very different brightness, one light.
    // Fitted at one brightness each and as they are, both must call it lit, and do.
    let l = normalize([0.1, 0.9, 0.2]);
    let mut mesh = textured_sphere(|x, y| albedo(x, y).map(|a| a * 0.25 * shading(normal_at(x, y), l)));
    let light = textured_sphere(|x, y| albedo(x, y).map(|a| a * 1.6 * shading(normal_at(x, y), l)));
    mesh.textures.push(light.textures[0].clone());
    mesh.materials.push(Material { base_color_texture: Some(TextureRef::uv0(1)), ..Material::default() });
    mesh.material_ids = (0..mesh.triangles.len()).map(|t| if mesh.corners(t).iter().map(|p| p[0]).sum::<f32>() > 0.0 { 1 } else { 0 }).collect();
    let (detection, fit) = crate::kind::detect(&mesh);
    let fit = fit.expect("a fit");
    assert!(fit.as_given.is_some(), "two textures are also fitted as they are");
    assert_eq!(detection.kind, crate::kind::InputKind::Scanned, "{}", detection.reason);
    // The same two textures without light stay albedo.
    let mut plain = textured_sphere(|x, y| albedo(x, y).map(|a| a * 0.25));
    plain.textures.push(textured_sphere(|x, y| albedo(x, y).map(|a| a * 1.6)).textures[0].clone());
    plain.materials = mesh.materials.clone();
    plain.material_ids = mesh.material_ids.clone();
    let (detection, _) = crate::kind::detect(&plain);
    assert_eq!(detection.kind, crate::kind::InputKind::Albedo, "{}", detection.reason);
}
