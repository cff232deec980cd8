//! The paint pipeline's geometry and bookkeeping, checked with an instrumented estimator whose
//! answer is known: it returns the input image's colour as its roughness-metallic map, so the
//! painted map must reproduce each material's colour, and the materials it is shown as "known"
//! in later views must be what earlier views produced.
#![allow(clippy::unwrap_used, missing_docs)]

use std::cell::RefCell;

use matany_mesh::rng::Rng;
use matany_mesh::uv::{UnwrapOptions, unwrap};
use matany_mesh::{Mesh, color, procedural};
use matany_pipeline::{InputKind, MaterialEstimator, MaterialMaps, PaintOptions, PipelineError, ViewCondition, paint};
use matany_render::Image;
use matany_render::camera::View;
use matany_texture::UvAtlas;

/// Records, per call, the confidence mask and how far the known materials are from the image.
struct Echo {
    size: u32,
    calls: RefCell<Vec<Call>>,
}

impl Echo {
    fn new(size: u32) -> Self {
        Echo { size, calls: RefCell::new(Vec::new()) }
    }
}

struct Call {
    confidence: Vec<f32>,
    object: Vec<bool>,
    /// Mean |known rm − image| over kept object pixels, and how many there were.
    known_error: (f32, usize),
}

impl MaterialEstimator for Echo {
    fn id(&self) -> String {
        "echo".into()
    }

    fn view_size(&self) -> u32 {
        self.size
    }

    fn estimate(&self, view: &ViewCondition<'_>, _steps: usize, _rng: &mut Rng) -> Result<MaterialMaps, PipelineError> {
        let (w, h) = (view.image.width, view.image.height);
        let mut rm = Image::new(w, h, [1.0; 4]);
        for (o, p) in rm.pixels.iter_mut().zip(&view.image.pixels) {
            *o = [1.0, p[0], p[1], 1.0];
        }
        // Object pixels: where the normal image is not the background's.
        let object: Vec<bool> = view.normal.pixels.iter().map(|p| p[3] > 0.5 && (p[0] - 1.0).abs() + (p[1] - 1.0).abs() + (p[2] - 1.0).abs() > 1e-3).collect();
        let mut sum = 0.0;
        let mut count = 0;
        if let Some((known, keep)) = view.known {
            for i in 0..object.len() {
                if object[i] && keep[i] > 0.5 {
                    sum += (known.rm.pixels[i][1] - view.image.pixels[i][0]).abs() + (known.rm.pixels[i][2] - view.image.pixels[i][1]).abs();
                    count += 1;
                }
            }
        }
        self.calls.borrow_mut().push(Call { confidence: view.confidence.to_vec(), object, known_error: (sum / count.max(1) as f32, count) });
        Ok(MaterialMaps { albedo: view.image.clone(), rm, bump: Image::new(w, h, [0.5, 0.5, 1.0, 1.0]) })
    }
}

/// The example barrel, normalized and unwrapped (so paint keeps its triangle order).
fn barrel() -> Mesh {
    let mut m = procedural::barrel();
    m.normalize();
    unwrap(&m, &UnwrapOptions::for_size(256), &|_, _, _| true).unwrap().0
}

fn options(kind: InputKind, views: &[(f32, f32)]) -> PaintOptions {
    PaintOptions {
        kind: Some(kind),
        views: views.iter().map(|&(azim, elev)| View { azim, elev }).collect(),
        uv_size: 256,
        refine_size: 0,
        ..PaintOptions::default()
    }
}

#[test]
fn painted_maps_reproduce_what_the_views_saw_and_known_regions_are_projected_back() {
    let mesh = barrel();
    let echo = Echo::new(256);
    let six = [(0.0, 0.0), (90.0, 0.0), (270.0, 0.0), (0.0, 90.0), (180.0, 0.0), (0.0, -90.0)];
    let painted = paint(&mesh, &echo, None, None, &options(InputKind::Albedo, &six), &mut matany_pipeline::Silent).unwrap();

    // Every chart texel's roughness/metallic is its material's sRGB colour (R, G).
    let atlas = UvAtlas::new(&painted.mesh, 256);
    let (mut good, mut total) = (0, 0);
    for i in 0..atlas.len() {
        // Texels no view saw (the staves under the hoops) are filled from 3D neighbours,
        // which may belong to the other material.
        if !atlas.in_chart(i) || !painted.seen[i] {
            continue;
        }
        let material = &mesh.materials[mesh.material_ids[atlas.triangle[i] as usize] as usize];
        let expected = [color::linear_to_srgb(material.base_color_factor[0]), color::linear_to_srgb(material.base_color_factor[1])];
        let got = painted.rm.pixels[i];
        total += 1;
        if (got[1] - expected[0]).abs() < 0.03 && (got[2] - expected[1]).abs() < 0.03 {
            good += 1;
        }
    }
    let fraction = good as f64 / total as f64;
    // Texels along material borders mix neighbours at 64² views; the rest must be exact.
    assert!(fraction > 0.9, "only {:.1}% of {total} texels carry their material's colour", 100.0 * fraction);

    // Later views are shown what earlier ones produced.
    let calls = echo.calls.borrow();
    assert_eq!(calls.len(), 6);
    assert_eq!(calls[0].known_error.1, 0, "the first view knows nothing");
    for (k, c) in calls.iter().enumerate().skip(1) {
        assert!(c.known_error.1 > 0, "view {k} is shown no known pixels");
        assert!(c.known_error.0 < 0.05, "view {k}: known materials are {} off what earlier views produced", c.known_error.0);
    }
    // Albedo-only input: confidence 0 everywhere.
    assert!(calls.iter().all(|c| c.confidence.iter().all(|&v| v == 0.0)));
    assert_eq!(painted.views.len(), 6);
    assert!(painted.views[4].known_pixels > 0, "the back view overlaps the side views");
}

#[test]
fn confidence_follows_the_input_kind() {
    let mesh = barrel();
    let views = [(0.0, 0.0), (60.0, 0.0)];
    let run = |kind| {
        let echo = Echo::new(64);
        paint(&mesh, &echo, None, None, &options(kind, &views), &mut matany_pipeline::Silent).unwrap();
        echo.calls.into_inner()
    };
    // Real baked lighting is trusted everywhere.
    assert!(run(InputKind::Scanned).iter().all(|c| c.confidence.iter().all(|&v| v == 1.0)));
    // Generated lighting: 0 where the view is new, 1 where materials are already known.
    let calls = run(InputKind::Generated);
    let object = |c: &Call| c.object.iter().filter(|&&o| o).count();
    let zeros = |c: &Call| c.object.iter().zip(&c.confidence).filter(|&(&o, &v)| o && v == 0.0).count();
    assert_eq!(zeros(&calls[0]), object(&calls[0]), "first view: all new");
    let (z, o) = (zeros(&calls[1]), object(&calls[1]));
    assert!(z > 0 && z < o, "second view overlaps the first: {z} of {o} object pixels new");
    assert!(run(InputKind::TextureLess).iter().all(|c| c.confidence.iter().all(|&v| v == 0.0)));
}

#[test]
fn same_seed_same_maps_and_no_views_is_an_error() {
    let mesh = barrel();
    let echo = Echo::new(64);
    let o = options(InputKind::Albedo, &[(0.0, 0.0), (180.0, 0.0)]);
    let a = paint(&mesh, &echo, None, None, &o, &mut matany_pipeline::Silent).unwrap();
    let b = paint(&mesh, &echo, None, None, &o, &mut matany_pipeline::Silent).unwrap();
    assert_eq!(a.albedo.pixels, b.albedo.pixels);
    assert_eq!(a.rm.pixels, b.rm.pixels);
    let none = PaintOptions { views: vec![], ..o };
    assert!(matches!(paint(&mesh, &echo, None, None, &none, &mut matany_pipeline::Silent), Err(PipelineError::Invalid(_))));
}

/// An estimator whose estimates are all to be replaced by the prior: `paint` must not run it.
struct PriorOnly;

impl MaterialEstimator for PriorOnly {
    fn id(&self) -> String {
        "prior".into()
    }

    fn view_size(&self) -> u32 {
        32
    }

    fn estimate(&self, _view: &ViewCondition<'_>, _steps: usize, _rng: &mut Rng) -> Result<MaterialMaps, PipelineError> {
        panic!("a prior-only estimator is never asked to estimate");
    }

    fn shrinkage(&self) -> matany_pipeline::Shrinkage {
        matany_pipeline::Shrinkage { prior_roughness: 0.61, prior_metallic: 0.0, roughness: 0.0, metallic: 0.0, metallic_threshold: 0.0, bump: 0.0 }
    }
}

/// A sphere with a striped albedo texture (colour independent of where the surface faces),
/// and a second copy beside it sharing the same UVs when `overlapping`.
fn albedo_sphere(overlapping: bool) -> (Mesh, image::RgbaImage) {
    let mut m = procedural::uv_sphere(16, 32, 0.25);
    if overlapping {
        let n = m.positions.len() as u32;
        let copy: Vec<[f32; 3]> = m.positions.iter().map(|p| [p[0] + 0.6, p[1], p[2]]).collect();
        m.positions.extend(copy);
        m.normals.extend(m.normals.clone());
        let uv = m.uv_sets[0].clone();
        m.uv_sets[0].extend(uv);
        let tris: Vec<[u32; 3]> = m.triangles.iter().map(|t| t.map(|v| v + n)).collect();
        m.triangles.extend(tris);
        m.material_ids = vec![0; m.triangles.len()];
    }
    let img =
        image::RgbaImage::from_fn(64, 32, |x, y| if (x / 4 + y / 8) % 2 == 0 { image::Rgba([200, 40, 30, 255]) } else { image::Rgba([30, 90, 160, 255]) });
    m.textures = vec![matany_mesh::Texture { name: "stripes".into(), image: std::sync::Arc::new(image::DynamicImage::ImageRgba8(img.clone())), source: None }];
    m.materials =
        vec![matany_mesh::Material { name: "painted".into(), base_color_texture: Some(matany_mesh::TextureRef::uv0(0)), ..matany_mesh::Material::default() }];
    m.normalize();
    (m, img)
}

#[test]
fn an_albedo_input_keeps_every_texel_and_gets_the_prior() {
    for overlapping in [false, true] {
        let (mesh, img) = albedo_sphere(overlapping);
        let options = PaintOptions { kind: Some(InputKind::Albedo), uv_size: 64, ..PaintOptions::default() };
        let painted = paint(&mesh, &PriorOnly, None, None, &options, &mut matany_pipeline::Silent).unwrap();
        // The GLB's mesh: the input's own material and texture, byte for byte, on its UVs.
        let out = &painted.mesh;
        assert_eq!(out.materials.len(), 1, "overlapping {overlapping}");
        let m = &out.materials[0];
        assert_eq!(m.name, "painted");
        let tex = &out.textures[m.base_color_texture.unwrap().texture];
        assert!(tex.image.to_rgba8().as_raw() == img.as_raw(), "overlapping {overlapping}: the albedo texture changed");
        assert_eq!(out.uv_sets[0], mesh.uv_sets[0]);
        assert_eq!((m.roughness_factor, m.metallic_factor, m.metallic_roughness_texture, m.normal_texture), (0.61, 0.0, None, None));
        // The maps written beside it are the prior's constants.
        assert!(painted.rm.pixels.iter().all(|p| p[1] == 0.61 && p[2] == 0.0));
        assert!(painted.bump.pixels.iter().all(|p| *p == [0.5, 0.5, 1.0, 1.0]));
        if !overlapping {
            // One texture on the input's own UVs: albedo.png is that texture itself.
            assert_eq!((painted.albedo.width, painted.albedo.height), (64, 32));
            for (p, q) in painted.albedo.pixels.iter().zip(img.pixels()) {
                assert_eq!([p[0], p[1], p[2]].map(|c| (c * 255.0).round() as u8), [q.0[0], q.0[1], q.0[2]]);
            }
        }
    }
}

#[test]
fn a_kept_estimator_leaves_an_albedo_the_atlas_would_resample_as_given() {
    // Two spheres on the same UVs (the atlas must be new), each its own material and texture.
    let (mut mesh, first) = albedo_sphere(true);
    let second = image::RgbaImage::from_fn(32, 16, |x, y| image::Rgba([(x * 8) as u8, (y * 16) as u8, 77, 255]));
    mesh.textures.push(matany_mesh::Texture { name: "ramp".into(), image: std::sync::Arc::new(image::DynamicImage::ImageRgba8(second.clone())), source: None });
    mesh.materials.push(matany_mesh::Material {
        name: "ramp".into(),
        base_color_texture: Some(matany_mesh::TextureRef::uv0(1)),
        ..matany_mesh::Material::default()
    });
    let half = mesh.triangles.len() / 2;
    mesh.material_ids = (0..mesh.triangles.len()).map(|t| u32::from(t >= half)).collect();
    let options = PaintOptions {
        kind: Some(InputKind::Albedo),
        uv_size: 64,
        views: vec![View { azim: 0.0, elev: 0.0 }, View { azim: 180.0, elev: 0.0 }],
        ..PaintOptions::default()
    };
    let painted = paint(&mesh, &Echo::new(32), None, None, &options, &mut matany_pipeline::Silent).unwrap();
    assert!(painted.unwrapped.is_some(), "overlapping UVs take a new atlas");
    let out = &painted.mesh;
    // Each slot keeps its own texture, byte for byte, on UV0 …
    assert_eq!(out.materials.iter().map(|m| m.name.as_str()).collect::<Vec<_>>(), ["painted", "ramp"]);
    for (m, img) in out.materials.iter().zip([&first, &second]) {
        let r = m.base_color_texture.unwrap();
        assert_eq!(r.tex_coord, 0);
        assert!(out.textures[r.texture].image.to_rgba8().as_raw() == img.as_raw(), "{}: the albedo texture changed", m.name);
        // … the estimated maps on the atlas, UV1.
        assert_eq!((m.metallic_roughness_texture.unwrap().tex_coord, m.metallic_factor, m.roughness_factor), (1, 1.0, 1.0));
    }
    assert_eq!(out.material_ids, mesh.material_ids);
    // Every corner's UV0 is the input's own at that corner (vertices split at the atlas's
    // seams carry the UVs of the vertex they copy).
    assert_eq!(out.uv_sets.len(), 2);
    for (t, (a, b)) in out.triangles.iter().zip(&mesh.triangles).enumerate() {
        for k in 0..3 {
            assert_eq!(out.uv_sets[0][a[k] as usize], mesh.uv_sets[0][b[k] as usize], "triangle {t} corner {k}");
        }
    }
    // The atlas UVs do not overlap, as the estimated maps need: a texel per triangle.
    let raster = matany_mesh::uv::raster::rasterize(&out.uv_sets[1], &out.triangles, None, 256, 256);
    let covered: std::collections::BTreeSet<u32> = raster.triangle.iter().copied().filter(|&t| t != matany_mesh::uv::raster::EMPTY).collect();
    assert!(covered.len() > out.triangles.len() * 9 / 10, "{} of {} triangles in the atlas", covered.len(), out.triangles.len());
    // And it goes through the GLB writer and back as it is.
    let (bytes, _) = matany_formats::export::glb_bytes(out, &matany_formats::export::ExportOptions::default(), std::path::Path::new("out.glb")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("out.glb"), &bytes).unwrap();
    let back = matany_formats::load(&dir.path().join("out.glb"), &matany_formats::LoadOptions::default()).unwrap().mesh;
    for (m, img) in back.materials.iter().zip([&first, &second]) {
        assert!(back.textures[m.base_color_texture.unwrap().texture].image.to_rgba8().as_raw() == img.as_raw(), "{}: the GLB's albedo changed", m.name);
        assert_eq!(m.metallic_roughness_texture.unwrap().tex_coord, 1);
    }
}

#[test]
fn a_kept_estimator_carries_only_the_uv_sets_the_kept_textures_read() {
    // The texture reads UV1; UV0 is a lightmap-style set no kept texture uses.
    let (mut mesh, img) = albedo_sphere(true);
    let own = mesh.uv_sets[0].clone();
    mesh.uv_sets = vec![own.iter().map(|uv| [uv[1], uv[0]]).collect(), own.clone()];
    mesh.materials[0].base_color_texture = Some(matany_mesh::TextureRef { texture: 0, tex_coord: 1 });
    let options = PaintOptions { kind: Some(InputKind::Albedo), uv_size: 64, views: vec![View { azim: 0.0, elev: 0.0 }], ..PaintOptions::default() };
    let painted = paint(&mesh, &Echo::new(32), None, None, &options, &mut matany_pipeline::Silent).unwrap();
    let out = &painted.mesh;
    let m = &out.materials[0];
    // The texture's own set is now UV0 and the atlas UV1: two sets, as engines read them.
    assert_eq!(out.uv_sets.len(), 2);
    assert_eq!((m.base_color_texture.unwrap().tex_coord, m.metallic_roughness_texture.unwrap().tex_coord), (0, 1));
    assert!(out.textures[m.base_color_texture.unwrap().texture].image.to_rgba8().as_raw() == img.as_raw());
    for (a, b) in out.triangles.iter().zip(&mesh.triangles) {
        for k in 0..3 {
            assert_eq!(out.uv_sets[0][a[k] as usize], own[b[k] as usize]);
        }
    }
}

#[test]
fn a_kept_estimator_keeps_an_albedo_s_alpha_and_its_mode() {
    // One texture on a unique UV0 (no new atlas), with a cut-out in its alpha.
    let (mut mesh, _) = albedo_sphere(false);
    let cutout = image::RgbaImage::from_fn(64, 32, |x, y| image::Rgba([200, 40, 30, if (x + y) % 3 == 0 { 0 } else { 255 }]));
    mesh.textures[0].image = std::sync::Arc::new(image::DynamicImage::ImageRgba8(cutout.clone()));
    mesh.materials[0].alpha_mode = matany_mesh::AlphaMode::Mask;
    mesh.materials[0].alpha_cutoff = 0.4;
    let options = PaintOptions { kind: Some(InputKind::Albedo), uv_size: 64, views: vec![View { azim: 0.0, elev: 0.0 }], ..PaintOptions::default() };
    let painted = paint(&mesh, &Echo::new(32), None, None, &options, &mut matany_pipeline::Silent).unwrap();
    assert!(painted.unwrapped.is_none());
    let m = &painted.mesh.materials[0];
    assert_eq!((m.alpha_mode, m.alpha_cutoff), (matany_mesh::AlphaMode::Mask, 0.4));
    assert!(
        painted.mesh.textures[m.base_color_texture.unwrap().texture].image.to_rgba8().as_raw() == cutout.as_raw(),
        "the texture, alpha included, is the input's"
    );
    // Without an unwrap the atlas is the input's UV0: one set, the estimated maps on it.
    assert_eq!((painted.mesh.uv_sets.len(), m.metallic_roughness_texture.unwrap().tex_coord), (1, 0));
    assert_eq!(painted.mesh.uv_sets[0], mesh.uv_sets[0]);
}
