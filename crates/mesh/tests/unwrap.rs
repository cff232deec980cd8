//! Unwrapping gives a valid, deterministic atlas and carries textures over so that every
//! surface point keeps its colour and its object-space normal.
#![allow(clippy::unwrap_used, missing_docs)]

use std::sync::Arc;

use image::DynamicImage;
use matany_formats::{LoadOptions, load};
use matany_mesh::procedural::seamed_sphere;
use matany_mesh::uv::{UnwrapOptions, UvPurpose, UvReport, UvThresholds, unwrap};
use matany_mesh::{Material, Mesh, Texture, TextureRef};

fn quiet(_: &str, _: usize, _: Option<usize>) -> bool {
    true
}

fn assert_bakeable(m: &Mesh) {
    let r = UvReport::of(m);
    assert_eq!(r.problem(UvPurpose::Bake, &UvThresholds::default()), None, "{r:?}");
    assert_eq!(r.degenerate_triangles, 0);
    assert!(m.uv0().unwrap().iter().all(|p| (0.0..=1.0).contains(&p[0]) && (0.0..=1.0).contains(&p[1])));
}

#[test]
fn a_mesh_without_uvs_gets_a_valid_atlas_that_keeps_its_geometry() {
    let mut m = seamed_sphere(0.5, 24, 48);
    m.uv_sets.clear();
    m.colors = m.positions.iter().map(|p| [p[0] + 0.5, 0.5, 0.5, 1.0]).collect();
    let (u, stats) = unwrap(&m, &UnwrapOptions::default(), &quiet).unwrap();
    assert_bakeable(&u);
    assert_eq!(u.triangle_count(), m.triangle_count());
    assert!(stats.charts >= 1 && stats.utilization > 0.3, "{stats:?}");
    // Same triangles, corner for corner; attributes travel with their vertices.
    for t in 0..m.triangle_count() {
        assert_eq!(u.corners(t), m.corners(t));
        for k in 0..3 {
            let (a, b) = (m.triangles[t][k] as usize, u.triangles[t][k] as usize);
            assert_eq!(u.normals[b], m.normals[a]);
            assert_eq!(u.colors[b], m.colors[a]);
        }
    }
}

#[test]
fn unwrapping_is_deterministic() {
    let mut m = seamed_sphere(0.5, 20, 40);
    m.uv_sets.clear();
    let (a, _) = unwrap(&m, &UnwrapOptions::default(), &quiet).unwrap();
    let (b, _) = unwrap(&m, &UnwrapOptions::default(), &quiet).unwrap();
    let bits = |m: &Mesh| m.uv0().unwrap().iter().map(|p| [p[0].to_bits(), p[1].to_bits()]).collect::<Vec<_>>();
    assert!(bits(&a) == bits(&b));
}

#[test]
fn the_bunny_unwraps_into_a_bakeable_atlas() {
    let Some(dir) = matany_testdata::shared(env!("CARGO_MANIFEST_DIR"), "assets", "MATANY_ASSETS", "matany-mesh unwrap tests") else { return };
    let m = load(&dir.join("untextured-stanford-bunny/stanford-bunny.obj"), &LoadOptions::default()).unwrap().mesh;
    let (u, stats) = unwrap(&m, &UnwrapOptions::for_size(1024), &quiet).unwrap();
    assert_bakeable(&u);
    assert!(stats.utilization > 0.4, "{stats:?}");
}

/// Bilinear sample (repeat) of an RGBA8 image in [0, 1] units, as the unwrapper does.
fn sample(img: &image::RgbaImage, uv: [f32; 2]) -> [f32; 4] {
    let (w, h) = img.dimensions();
    let (x, y) = (uv[0] * w as f32 - 0.5, uv[1] * h as f32 - 0.5);
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let at = |xi: f32, yi: f32| {
        let p = img.get_pixel((xi as i64).rem_euclid(w as i64) as u32, (yi as i64).rem_euclid(h as i64) as u32);
        p.0.map(|c| c as f32 / 255.0)
    };
    let (a, b, c, d) = (at(x0, y0), at(x0 + 1.0, y0), at(x0, y0 + 1.0), at(x0 + 1.0, y0 + 1.0));
    std::array::from_fn(|k| (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy)
}

fn centroid_uv(m: &Mesh, t: usize) -> [f32; 2] {
    let uv = m.uv0().unwrap();
    let c = m.triangles[t].map(|v| uv[v as usize]);
    [(c[0][0] + c[1][0] + c[2][0]) / 3.0, (c[0][1] + c[1][1] + c[2][1]) / 3.0]
}

#[test]
fn textures_are_rebaked_so_surface_colours_stay_put() {
    // A smooth texture (the atlas resamples it, so detail finer than a texel cannot survive).
    let smooth = image::RgbaImage::from_fn(128, 128, |x, y| {
        let (u, v) = (x as f32 / 127.0, y as f32 / 127.0);
        image::Rgba([(u * 255.0) as u8, (v * 255.0) as u8, (((u * std::f32::consts::TAU).sin() * 0.5 + 0.5) * 255.0) as u8, 255])
    });
    let mut m = seamed_sphere(0.5, 16, 32);
    m.textures.push(Texture { name: "smooth".into(), image: Arc::new(DynamicImage::ImageRgba8(smooth.clone())), source: None });
    m.materials[0].base_color_texture = Some(TextureRef::uv0(0));
    let (u, stats) = unwrap(&m, &UnwrapOptions::for_size(512), &quiet).unwrap();
    assert_eq!(stats.textures_rebaked, 1);
    let atlas = u.textures[u.materials[0].base_color_texture.unwrap().texture].image.to_rgba8();
    assert_eq!(atlas.dimensions(), (512, 512));
    let mut worst = 0.0f32;
    let mut total = 0.0f32;
    for t in 0..m.triangle_count() {
        let before = sample(&smooth, centroid_uv(&m, t));
        let after = sample(&atlas, centroid_uv(&u, t));
        let e = (0..3).map(|k| (before[k] - after[k]).abs()).fold(0.0, f32::max);
        worst = worst.max(e);
        total += e;
    }
    let mean = total / m.triangle_count() as f32;
    // Two 8-bit quantisations and two bilinear resamplings (one through sRGB decoding).
    assert!(mean < 2.0 / 255.0 && worst < 8.0 / 255.0, "mean {mean}, worst {worst}");
}

#[test]
fn normal_maps_are_rebaked_into_the_new_tangent_frames() {
    // A flat square facing +Z whose UVs are rotated 90° against the geometry; its normal map
    // tilts every normal the same way in tangent space.
    let mut m = Mesh {
        positions: vec![[0., 0., 0.], [1., 0., 0.], [1., 1., 0.], [0., 1., 0.]],
        normals: vec![[0., 0., 1.]; 4],
        uv_sets: vec![vec![[0., 0.], [0., 1.], [1., 1.], [1., 0.]]],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        material_ids: vec![0, 0],
        materials: vec![Material::default()],
        ..Mesh::default()
    };
    let ts = [0.4f32, -0.3, (1.0f32 - 0.25).sqrt()];
    let texel = ts.map(|c| ((c * 0.5 + 0.5) * 255.0).round() as u8);
    m.textures.push(Texture { name: "n".into(), image: Arc::new(DynamicImage::ImageRgb8(image::RgbImage::from_pixel(8, 8, image::Rgb(texel)))), source: None });
    m.materials[0].normal_texture = Some(TextureRef::uv0(0));
    // Object-space normal through the old frame: T = dP/du, B = −dP/dv (glTF, v down).
    // Old UVs: u grows along +y, v grows along +x, so T = +y and B = −x.
    let expected = [-ts[1], ts[0], ts[2]];
    let (u, _) = unwrap(&m, &UnwrapOptions::for_size(64), &quiet).unwrap();
    let n_img = u.textures[u.materials[0].normal_texture.unwrap().texture].image.to_rgba8();
    for t in 0..u.triangle_count() {
        let uv = u.uv0().unwrap();
        let [p0, p1, p2] = u.corners(t);
        let [a, b, c] = u.triangles[t].map(|v| uv[v as usize]);
        let (e1, e2) = ([p1[0] - p0[0], p1[1] - p0[1]], [p2[0] - p0[0], p2[1] - p0[1]]);
        let (du1, dv1, du2, dv2) = (b[0] - a[0], b[1] - a[1], c[0] - a[0], c[1] - a[1]);
        let r = 1.0 / (du1 * dv2 - du2 * dv1);
        let dpdu = [(e1[0] * dv2 - e2[0] * dv1) * r, (e1[1] * dv2 - e2[1] * dv1) * r];
        let dpdv = [(e2[0] * du1 - e1[0] * du2) * r, (e2[1] * du1 - e1[1] * du2) * r];
        let len = |v: [f32; 2]| (v[0] * v[0] + v[1] * v[1]).sqrt();
        let (tt, bb) = ([dpdu[0] / len(dpdu), dpdu[1] / len(dpdu)], [-dpdv[0] / len(dpdv), -dpdv[1] / len(dpdv)]);
        let s = sample(&n_img, centroid_uv(&u, t)).map(|c| c * 2.0 - 1.0);
        let obj = [s[0] * tt[0] + s[1] * bb[0], s[0] * tt[1] + s[1] * bb[1], s[2]];
        for k in 0..3 {
            assert!((obj[k] - expected[k]).abs() < 0.03, "triangle {t}: {obj:?} vs {expected:?}");
        }
    }
}
