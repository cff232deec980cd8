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
