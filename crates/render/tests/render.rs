//! Renderer properties that would be false if it were wrong: analytic sphere normals and
//! depth, a white furnace, where a cube's triangles and UVs land, a real asset's albedo pass
//! against its texture, inverse-square falloff of Blender-watt point lights, and shadows.
#![allow(clippy::unwrap_used, clippy::print_stderr, missing_docs)]

use std::f32::consts::PI;
use std::path::PathBuf;
use std::sync::Arc;

use matany_mesh::{Material, Mesh, Texture, TextureRef};
use matany_render::bvh::Bvh;
use matany_render::camera::{Camera, reference_fov};
use matany_render::env::Environment;
use matany_render::gbuffer::GBuffer;
use matany_render::math::{Vec3, dot, normalize, sub};
use matany_render::raster::NONE;
use matany_render::shade::{Background, shade};
use matany_render::{Light, Lighting, Materials, Pass, ViewOptions, render_view};

/// The procedural UV sphere (analytic normals) with one material.
fn sphere(r: f32, rings: u32, segments: u32, material: Material) -> Mesh {
    let mut m = matany_mesh::procedural::uv_sphere(rings, segments, r);
    m.material_ids = vec![0; m.triangles.len()];
    m.materials = vec![material];
    m
}

fn plane_z(half: f32, z: f32, material: Material) -> Mesh {
    Mesh {
        positions: vec![[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]],
        normals: vec![[0.0, 0.0, 1.0]; 4],
        uv_sets: vec![vec![[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]]],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        material_ids: vec![0, 0],
        materials: vec![material],
        ..Mesh::default()
    }
}

fn matte(albedo: f32) -> Material {
    Material { base_color_factor: [albedo, albedo, albedo, 1.0], metallic_factor: 0.0, roughness_factor: 1.0, ..Material::default() }
}

/// Ray–sphere intersection at the origin: distance along `d` from `o`.
fn hit_sphere(o: Vec3, d: Vec3, r: f32) -> Option<f32> {
    let b = dot(o, d);
    let c = dot(o, o) - r * r;
    let disc = b * b - c;
    (disc > 0.0).then(|| -b - disc.sqrt())
}

#[test]
fn sphere_normals_and_depth_match_the_analytic_sphere() {
    let r = 0.4;
    let mesh = sphere(r, 96, 192, matte(0.5));
    let cam = Camera::orbit(30.0, 20.0, 1.2, reference_fov());
    let size = 128;
    let g = GBuffer::render(&mesh, &cam, size, size);
    let (mut checked, mut worst_angle, mut worst_depth) = (0, 0.0f32, 0.0f32);
    for y in 0..size {
        for x in 0..size {
            let dir = cam.ray_dir([x as f32 + 0.5, y as f32 + 0.5], size, size);
            let i = g.index(x, y);
            match hit_sphere(cam.eye, dir, r) {
                Some(t) => {
                    let p: Vec3 = std::array::from_fn(|k| cam.eye[k] + t * dir[k]);
                    // Skip the silhouette, where a tessellated sphere legitimately differs.
                    if dot(normalize(p), normalize(sub(cam.eye, p))) < 0.2 {
                        continue;
                    }
                    assert_ne!(g.triangle[i], NONE, "({x}, {y}) should be covered");
                    let n = normalize(p);
                    let angle = dot(g.normal[i], n).clamp(-1.0, 1.0).acos().to_degrees();
                    let depth = -cam.to_camera(p)[2];
                    worst_angle = worst_angle.max(angle);
                    worst_depth = worst_depth.max((g.depth[i] - depth).abs());
                    // Camera-space normal agrees with the world normal.
                    let nc = cam.dir_to_camera_space(n);
                    assert!(dot(nc, g.normal_cam[i]) > 0.999);
                    assert!((g.similarity[i] - dot(n, normalize(sub(cam.eye, p))).abs()).abs() < 0.01);
                    checked += 1;
                }
                None => {
                    // Well outside the silhouette nothing is drawn.
                    let closest = sub(cam.eye, std::array::from_fn(|k| dot(cam.eye, dir) * dir[k]));
                    if matany_render::math::length(closest) > r * 1.02 {
                        assert_eq!(g.triangle[i], NONE, "({x}, {y}) should be empty");
                    }
                }
            }
        }
    }
    assert!(checked > 3000, "{checked}");
    // Tessellation error bounds: a 192-segment sphere deviates by r(1 − cos(π/192)) ≈ 5e-5.
    assert!(worst_depth < 2e-3, "depth error {worst_depth}");
    assert!(worst_angle < 1.0, "normal error {worst_angle}°");
}

#[test]
fn white_furnace_conserves_energy() {
    // Under a uniform white environment of radiance 1, a lossless material reflects exactly
    // radiance 1 in every direction: white metal at any roughness, and white dielectric.
    let lighting = Lighting { environment: Some(Environment::uniform([1.0; 3], 1.0)), ..Lighting::default() };
    let cam = Camera::orbit(0.0, 0.0, 1.2, reference_fov());
    for (metallic, roughness) in [(1.0, 0.05), (1.0, 0.5), (1.0, 1.0), (0.0, 0.3), (0.0, 1.0)] {
        let mesh = sphere(0.4, 48, 96, Material { base_color_factor: [1.0; 4], metallic_factor: metallic, roughness_factor: roughness, ..Material::default() });
        let g = GBuffer::render(&mesh, &cam, 64, 64);
        let img = shade(&mesh, &Materials::new(&mesh), &g, &lighting, None, Background::Transparent, 0);
        let lit: Vec<f32> = img.pixels.iter().zip(&g.mask).filter(|(_, m)| **m > 0.0).map(|(p, _)| p[0]).collect();
        let (lo, hi) = lit.iter().fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        eprintln!("metallic {metallic} roughness {roughness}: {lo:.4}..{hi:.4}");
        assert!(lo > 0.98 && hi < 1.02, "metallic {metallic} roughness {roughness}: radiance {lo}..{hi}");
    }
}

#[test]
fn image_based_light_matches_the_brdf_integrated_over_a_sky() {
    // A sky brighter above than below (radiance 0.3 + 1.7·max(0, y)², smooth enough for the
    // irradiance's nine SH terms), seen by a grey dielectric and a tinted metal: the shaded
    // pixel must match the BRDF integrated against that sky over the hemisphere — the
    // renderer's split sum (prefiltered radiance, DFG table, multiple scattering) against a
    // plain quadrature. Under a uniform sky the same check holds by algebra whatever the
    // DFG table holds; here a wrong table is off by far more than the tolerance.
    let sky = |d: Vec3| 0.3 + 1.7 * d[1].max(0.0).powi(2);
    let (w, h) = (256u32, 128u32);
    let texels =
        (0..w * h).map(|i| [sky(matany_render::env::uv_to_direction(((i % w) as f32 + 0.5) / w as f32, ((i / w) as f32 + 0.5) / h as f32)); 3]).collect();
    let env = Environment::from_map(matany_render::env::EquirectMap::new(w, h, texels).unwrap(), 1.0);
    let lighting = Lighting { environment: Some(env), ..Lighting::default() };
    // Seen from 30° above the horizon, so the pixel at the centre faces partly up.
    let cam = Camera::orbit(0.0, 30.0, 1.2, reference_fov());
    for (base, metallic, roughness) in [([0.5f32, 0.5, 0.5], 0.0f32, 0.6f32), ([0.9, 0.6, 0.3], 1.0, 0.5), ([0.2, 0.4, 0.7], 0.0, 0.9)] {
        let mesh = sphere(
            0.4,
            64,
            128,
            Material { base_color_factor: [base[0], base[1], base[2], 1.0], metallic_factor: metallic, roughness_factor: roughness, ..Material::default() },
        );
        let g = GBuffer::render(&mesh, &cam, 64, 64);
        let img = shade(&mesh, &Materials::new(&mesh), &g, &lighting, None, Background::Transparent, 0);
        for px in [(32u32, 32u32), (32, 22), (40, 38)] {
            let i = (px.1 * 64 + px.0) as usize;
            assert!(g.mask[i] > 0.0);
            let n = normalize(g.normal[i]);
            let v = normalize(sub(cam.eye, g.position[i]));
            let (t, b) = matany_render::math::basis(n);
            let (nt, np) = (200, 400);
            let mut expect = [0.0f64; 3];
            for it in 0..nt {
                let theta = (it as f32 + 0.5) / nt as f32 * PI / 2.0;
                for jp in 0..np {
                    let phi = (jp as f32 + 0.5) / np as f32 * 2.0 * PI;
                    let l: Vec3 = std::array::from_fn(|k| theta.sin() * phi.cos() * t[k] + theta.sin() * phi.sin() * b[k] + theta.cos() * n[k]);
                    let f = matany_render::brdf::eval(base, metallic, roughness, n, v, l);
                    // `eval` is f(v, l) (n·l) already.
                    let wgt = (sky(l) * theta.sin()) as f64 * (PI as f64 / 2.0 / nt as f64) * (2.0 * PI as f64 / np as f64);
                    for k in 0..3 {
                        expect[k] += f[k] as f64 * wgt;
                    }
                }
            }
            let got = img.pixels[i];
            for k in 0..3 {
                let rel = (got[k] as f64 - expect[k]).abs() / expect[k].max(1e-3);
                assert!(
                    rel < 0.08,
                    "base {base:?} metallic {metallic} roughness {roughness} pixel {px:?} channel {k}: shaded {} vs integrated {:.4}",
                    got[k],
                    expect[k]
                );
            }
        }
    }
}

#[test]
fn white_furnace_through_the_hdr_prefiltering_path() {
    // The same test through an equirectangular map: SH projection and GGX prefiltering of a
    // constant map must give back the constant.
    let map = matany_render::env::EquirectMap::new(128, 64, vec![[1.0; 3]; 128 * 64]).unwrap();
    let lighting = Lighting { environment: Some(Environment::from_map(map, 1.0)), ..Lighting::default() };
    let cam = Camera::orbit(0.0, 0.0, 1.2, reference_fov());
    for (metallic, roughness) in [(1.0, 0.2), (1.0, 0.8), (0.0, 0.5)] {
        let mesh = sphere(0.4, 32, 64, Material { base_color_factor: [1.0; 4], metallic_factor: metallic, roughness_factor: roughness, ..Material::default() });
        let g = GBuffer::render(&mesh, &cam, 48, 48);
        let img = shade(&mesh, &Materials::new(&mesh), &g, &lighting, None, Background::Transparent, 0);
        for (p, m) in img.pixels.iter().zip(&g.mask) {
            if *m > 0.0 {
                assert!((p[0] - 1.0).abs() < 0.02, "metallic {metallic} roughness {roughness}: {}", p[0]);
            }
        }
    }
}

#[test]
fn cube_triangles_and_uvs_land_where_expected() {
    // A unit cube whose +Z face (triangles 0 and 1) maps UV (0,0) at its top-left corner and
    // (1,1) at its bottom-right, seen head-on.
    let p = [[-0.25, -0.25, 0.25], [0.25, -0.25, 0.25], [0.25, 0.25, 0.25], [-0.25, 0.25, 0.25]];
    let mut mesh = Mesh {
        positions: p.to_vec(),
        uv_sets: vec![vec![[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]]],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        material_ids: vec![0, 0],
        materials: vec![matte(0.5)],
        ..Mesh::default()
    };
    // The other five faces, so that only the front is visible from the front.
    let back = [[-0.25, -0.25, -0.25], [0.25, -0.25, -0.25], [0.25, 0.25, -0.25], [-0.25, 0.25, -0.25]];
    mesh.positions.extend(back);
    mesh.uv_sets[0].extend([[0.0; 2]; 4]);
    for t in [[5, 4, 7], [5, 7, 6], [4, 0, 3], [4, 3, 7], [1, 5, 6], [1, 6, 2], [3, 2, 6], [3, 6, 7], [4, 5, 1], [4, 1, 0]] {
        mesh.triangles.push(t);
        mesh.material_ids.push(0);
    }
    mesh.recompute_normals();
    let cam = Camera::orbit(0.0, 0.0, 1.2, reference_fov());
    let size = 96;
    let g = GBuffer::render(&mesh, &cam, size, size);
    for y in 0..size {
        for x in 0..size {
            let i = g.index(x, y);
            let dir = cam.ray_dir([x as f32 + 0.5, y as f32 + 0.5], size, size);
            // Where the pixel's ray meets the plane z = 0.25.
            let t = (0.25 - cam.eye[2]) / dir[2];
            let q = [cam.eye[0] + t * dir[0], cam.eye[1] + t * dir[1]];
            let inside = q[0].abs() < 0.249 && q[1].abs() < 0.249;
            if inside {
                assert!(g.triangle[i] <= 1, "({x}, {y}) hit triangle {}", g.triangle[i]);
                let expect = [q[0] / 0.5 + 0.5, 0.5 - q[1] / 0.5];
                assert!((g.uv[i][0] - expect[0]).abs() < 1e-3 && (g.uv[i][1] - expect[1]).abs() < 1e-3, "uv {:?} vs {expect:?}", g.uv[i]);
                // Which of the two triangles: the diagonal runs from corner 0 to corner 2.
                let above_diagonal = q[1] > q[0];
                if (q[1] - q[0]).abs() > 0.01 {
                    assert_eq!(g.triangle[i], if above_diagonal { 1 } else { 0 });
                }
            } else if q[0].abs() > 0.32 || q[1].abs() > 0.32 {
                assert_eq!(g.triangle[i], NONE, "({x}, {y})");
            }
        }
    }
}

#[test]
fn point_light_falloff_is_inverse_square_in_blender_watts() {
    // A matte plane facing +Z lit head-on by a point light on the axis, seen from the light.
    let mesh = plane_z(0.5, 0.0, matte(0.5));
    let materials = Materials::new(&mesh);
    let cam = Camera::orbit(0.0, 0.0, 0.5, reference_fov());
    let g = GBuffer::render(&mesh, &cam, 9, 9);
    let centre = g.index(4, 4);
    let radiance_at = |d: f32| {
        let lighting = Lighting { lights: vec![Light::point([0.0, 0.0, d], 1000.0)], ..Lighting::default() };
        shade(&mesh, &materials, &g, &lighting, None, Background::Transparent, 0).pixels[centre][0]
    };
    let (near, far) = (radiance_at(1.0), radiance_at(2.0));
    assert!((near / far - 4.0).abs() < 0.01, "{near} / {far}");
    // Absolute: irradiance E = P/(4π)/d², reflected by the BRDF (v = l = n here).
    let f = matany_render::brdf::eval([0.5; 3], 0.0, 1.0, [0.0, 0.0, 1.0], normalize(sub(cam.eye, g.position[centre])), [0.0, 0.0, 1.0]);
    let expect = f[0] * 1000.0 / (4.0 * PI);
    assert!((near - expect).abs() / expect < 0.01, "{near} vs {expect}");
    // And the matte part alone is albedo/π · E.
    assert!(near > 0.5 / PI * 1000.0 / (4.0 * PI) * 0.95);
}

#[test]
fn a_shadowed_point_loses_exactly_the_direct_light() {
    // Plane at z = 0, a small occluder at z = 0.5 between it and a point light at z = 2.
    let mut mesh = plane_z(0.5, 0.0, matte(0.8));
    let occluder = plane_z(0.05, 0.5, matte(0.8));
    let base = mesh.positions.len() as u32;
    mesh.positions.extend(occluder.positions);
    mesh.normals.extend(occluder.normals);
    mesh.uv_sets[0].extend(occluder.uv_sets[0].iter().copied());
    mesh.triangles.extend(occluder.triangles.iter().map(|t| t.map(|v| v + base)));
    mesh.material_ids.extend([0, 0]);
    let materials = Materials::new(&mesh);
    let bvh = Bvh::new(&mesh.positions, &mesh.triangles);
    // Look from the side so the occluder does not hide the plane's centre from the camera.
    let cam = Camera::look_at([0.0, -1.2, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0], reference_fov());
    let size = 64;
    let g = GBuffer::render(&mesh, &cam, size, size);
    let ambient = 0.2;
    let lighting =
        Lighting { lights: vec![Light::point([0.0, 0.0, 2.0], 500.0)], environment: Some(Environment::uniform([1.0; 3], ambient)), ..Lighting::default() };
    let img = shade(&mesh, &materials, &g, &lighting, Some(&bvh), Background::Transparent, 0);
    let unshadowed_lighting = Lighting { shadows: false, ..lighting.clone() };
    let free = shade(&mesh, &materials, &g, &unshadowed_lighting, Some(&bvh), Background::Transparent, 0);
    let env_only = Lighting { lights: vec![], ..lighting.clone() };
    let ambient_img = shade(&mesh, &materials, &g, &env_only, None, Background::Transparent, 0);
    let (mut umbra, mut lit) = (0, 0);
    for i in 0..g.len() {
        if g.triangle[i] > 1 {
            continue;
        }
        let p = g.position[i];
        // The umbra is the occluder's shadow: |x|, |y| < 0.05 · 2/1.5 on the plane.
        let (ax, ay) = (p[0].abs(), p[1].abs());
        if ax < 0.06 && ay < 0.06 {
            assert!((img.pixels[i][0] - ambient_img.pixels[i][0]).abs() < 1e-4, "umbra pixel keeps only the ambient light");
            assert!(free.pixels[i][0] > ambient_img.pixels[i][0] * 1.5, "the light would have reached it");
            umbra += 1;
        } else if ax > 0.08 || ay > 0.08 {
            assert!((img.pixels[i][0] - free.pixels[i][0]).abs() < 1e-5, "lit pixels are unaffected by shadows");
            lit += 1;
        }
    }
    assert!(umbra > 10 && lit > 100, "{umbra} {lit}");
}

fn assets() -> Option<PathBuf> {
    matany_testdata::shared(env!("CARGO_MANIFEST_DIR"), "assets", "MATANY_ASSETS", "matany-render tests")
}

/// Möller–Trumbore over every triangle: the nearest hit's (triangle, barycentrics).
fn brute_force_hit(mesh: &Mesh, o: Vec3, d: Vec3) -> Option<(usize, [f32; 3])> {
    let mut best: Option<(f32, usize, [f32; 3])> = None;
    for (t, tri) in mesh.triangles.iter().enumerate() {
        let [a, b, c] = tri.map(|v| mesh.positions[v as usize]);
        let (e1, e2) = (sub(b, a), sub(c, a));
        let p = matany_render::math::cross(d, e2);
        let det = dot(e1, p);
        if det.abs() < 1e-12 {
            continue;
        }
        let s = sub(o, a);
        let u = dot(s, p) / det;
        let q = matany_render::math::cross(s, e1);
        let v = dot(d, q) / det;
        let dist = dot(e2, q) / det;
        if u >= 0.0 && v >= 0.0 && u + v <= 1.0 && dist > 0.0 && best.is_none_or(|bst| dist < bst.0) {
            best = Some((dist, t, [1.0 - u - v, u, v]));
        }
    }
    best.map(|(_, t, b)| (t, b))
}

#[test]
fn albedo_pass_of_a_real_asset_matches_its_base_colour_texture() {
    let Some(dir) = assets() else { return };
    let mut mesh = matany_formats::load(&dir.join("BoomBox/BoomBox.gltf"), &Default::default()).unwrap().mesh;
    mesh.normalize();
    let texture = image::open(dir.join("BoomBox/BoomBox_baseColor.png")).unwrap().to_rgba8();
    let cam = Camera::orbit(20.0, 10.0, 1.2, reference_fov());
    let size = 64;
    let materials = Materials::new(&mesh);
    let options = ViewOptions { size, ..ViewOptions::default() };
    let albedo = render_view(&mesh, &materials, &cam, &[Pass::Albedo], &Lighting::default(), None, &options).remove(0).1.to_rgba8(true);
    let uv = mesh.uv0().unwrap();
    let mut checked = 0;
    for (x, y) in (0..size).step_by(5).flat_map(|y| (0..size).step_by(5).map(move |x| (x, y))) {
        let dir = cam.ray_dir([x as f32 + 0.5, y as f32 + 0.5], size, size);
        let Some((t, b)) = brute_force_hit(&mesh, cam.eye, dir) else { continue };
        let c = mesh.triangles[t].map(|v| uv[v as usize]);
        let u = [0, 1].map(|k| b[0] * c[0][k] + b[1] * c[1][k] + b[2] * c[2][k]);
        let tx = ((u[0].rem_euclid(1.0) * texture.width() as f32) as u32).min(texture.width() - 1);
        let ty = ((u[1].rem_euclid(1.0) * texture.height() as f32) as u32).min(texture.height() - 1);
        // Compare with the texel's 3×3 neighbourhood range (bilinear filtering blends them).
        let mut lo = [255u8; 3];
        let mut hi = [0u8; 3];
        for dy in -1i64..=1 {
            for dx in -1i64..=1 {
                let p = texture
                    .get_pixel((tx as i64 + dx).clamp(0, texture.width() as i64 - 1) as u32, (ty as i64 + dy).clamp(0, texture.height() as i64 - 1) as u32);
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
        }
        let got = albedo.get_pixel(x, y);
        for k in 0..3 {
            assert!(
                got[k].saturating_add(2) >= lo[k] && got[k] <= hi[k].saturating_add(2),
                "pixel ({x}, {y}) channel {k}: {} not in {}..{}",
                got[k],
                lo[k],
                hi[k]
            );
        }
        checked += 1;
    }
    assert!(checked > 60, "{checked}");
}

#[test]
fn hdr_environments_load_and_light_upward_faces_from_the_sky() {
    let Some(dir) = assets() else { return };
    for f in ["hdri-noon_grass_1k/noon_grass_1k.hdr", "hdri-studio_small_05_1k/studio_small_05_1k.hdr", "hdri-courtyard-exr/courtyard.exr"] {
        let map = matany_render::env::EquirectMap::open(&dir.join(f), 1 << 24).unwrap_or_else(|e| panic!("{e}"));
        let env = Environment::from_map(map, 1.0);
        let (up, down) = (env.irradiance([0.0, 1.0, 0.0]), env.irradiance([0.0, -1.0, 0.0]));
        // Every one of these maps is brighter above the horizon than below.
        assert!(up[1] > down[1], "{f}: up {up:?} down {down:?}");
    }
    // Anything that is not an HDR image is refused with a message naming the file.
    let err = matany_render::env::EquirectMap::open(&dir.join("BoomBox/BoomBox_baseColor.png"), 1 << 24).unwrap_err().to_string();
    assert!(err.contains("BoomBox_baseColor.png") && err.contains("HDR"), "{err}");
    let small = matany_render::env::EquirectMap::open(&dir.join("hdri-noon_grass_1k/noon_grass_1k.hdr"), 1000).unwrap_err().to_string();
    assert!(small.contains("limit"), "{small}");
}

#[test]
fn textured_quad_albedo_is_the_texture_through_srgb() {
    // A head-on quad whose texture is a known gradient: the albedo pass, written as sRGB,
    // reproduces the texels.
    let tex = image::RgbaImage::from_fn(16, 16, |x, y| image::Rgba([(x * 16) as u8, (y * 16) as u8, 100, 255]));
    let mut mesh = plane_z(0.5, 0.0, Material { base_color_texture: Some(TextureRef::uv0(0)), ..matte(1.0) });
    mesh.textures.push(Texture { name: "t".into(), image: Arc::new(image::DynamicImage::ImageRgba8(tex.clone())), source: None });
    let cam = Camera::orbit(0.0, 0.0, 1.0, reference_fov());
    let materials = Materials::new(&mesh);
    let options = ViewOptions { size: 32, ..ViewOptions::default() };
    let img = render_view(&mesh, &materials, &cam, &[Pass::Albedo], &Lighting::default(), None, &options).remove(0).1.to_rgba8(true);
    // The quad fills the image: pixel 2i+1 lies a quarter texel past texel i's centre. The
    // last row and column are skipped: repeat wrapping blends them with the first.
    for ty in 0..15 {
        for tx in 0..15 {
            let got = img.get_pixel(2 * tx + 1, 2 * ty + 1);
            let want = tex.get_pixel(tx, ty);
            for k in 0..3 {
                assert!((got[k] as i32 - want[k] as i32).abs() <= 8, "texel ({tx}, {ty}) channel {k}: {} vs {}", got[k], want[k]);
            }
        }
    }
}

#[test]
fn a_filtered_view_shows_a_checkerboard_finer_than_its_pixels_as_its_mean() {
    // A 256² black-and-white checkerboard of single texels on a quad that fills a 29² view:
    // about 9 texels per pixel (not a whole number, so pixel centres fall at every phase). Point-sampled, each pixel shows one texel, black or white; through
    // the mip chain (filtered materials, as turntables use) every pixel shows the mean grey.
    // Head-on at 256², a texel per pixel, filtering keeps the texels.
    let tex = image::RgbaImage::from_fn(256, 256, |x, y| if (x + y) % 2 == 0 { image::Rgba([255, 255, 255, 255]) } else { image::Rgba([0, 0, 0, 255]) });
    let mut mesh = plane_z(0.5, 0.0, Material { base_color_texture: Some(TextureRef::uv0(0)), ..matte(1.0) });
    mesh.textures.push(Texture { name: "checker".into(), image: Arc::new(image::DynamicImage::ImageRgba8(tex.clone())), source: None });
    let cam = Camera::orbit(0.0, 0.0, 1.0, reference_fov());
    let albedo = |materials: &Materials<'_>, size: u32| {
        render_view(&mesh, materials, &cam, &[Pass::Albedo], &Lighting::default(), None, &ViewOptions { size, ..ViewOptions::default() }).remove(0).1
    };
    let spread = |img: &matany_render::Image| {
        let v: Vec<f32> = img.pixels.iter().map(|p| p[0]).collect();
        let m = v.iter().sum::<f32>() / v.len() as f32;
        (m, (v.iter().map(|x| (x - m).powi(2)).sum::<f32>() / v.len() as f32).sqrt())
    };
    let (point, filtered) = (Materials::new(&mesh), Materials::new(&mesh).filtered());
    let (_, point_sd) = spread(&albedo(&point, 29));
    let (mean, filtered_sd) = spread(&albedo(&filtered, 29));
    assert!(point_sd > 0.1, "point-sampled pixels show single texels: sd {point_sd}");
    assert!(filtered_sd < 0.05 && (mean - 0.5).abs() < 0.05, "filtered pixels are the mean: {mean} ± {filtered_sd}");
    // A texel per pixel: the filtered view is the point-sampled one.
    let (a, b) = (albedo(&point, 256), albedo(&filtered, 256));
    let worst = a.pixels.iter().zip(&b.pixels).map(|(p, q)| (p[0] - q[0]).abs()).fold(0.0f32, f32::max);
    assert!(worst < 0.02, "head-on at a texel per pixel, filtering changes a pixel by {worst}");
}
