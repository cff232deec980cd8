//! The released weights' reference preset: what `paint` hands the estimator and the refiner,
//! checked with recording stand-ins (no weights needed).
#![allow(clippy::unwrap_used, missing_docs)]

use std::cell::RefCell;

use matany_mesh::rng::Rng;
use matany_pipeline::{InputKind, MaterialEstimator, MaterialMaps, PaintOptions, PipelineError, Preset, UvRefiner, ViewCondition, paint};
use matany_render::camera::{REFERENCE_DISTANCE, reference_fov};
use matany_render::{Camera, GBuffer, Image};

/// What one estimate call was given.
struct Call {
    steps: usize,
    confidence: Vec<f32>,
    keep: Vec<f32>,
}

struct Recorder {
    calls: RefCell<Vec<Call>>,
}

impl MaterialEstimator for Recorder {
    fn id(&self) -> String {
        "recorder".into()
    }
    fn view_size(&self) -> u32 {
        64
    }
    fn estimate(&self, view: &ViewCondition<'_>, steps: usize, _: &mut Rng) -> Result<MaterialMaps, PipelineError> {
        let keep = view.known.map(|(_, k)| k.to_vec()).unwrap_or_default();
        self.calls.borrow_mut().push(Call { steps, confidence: view.confidence.to_vec(), keep });
        let grey = Image::new(64, 64, [0.5, 0.5, 0.5, 1.0]);
        Ok(MaterialMaps { albedo: grey.clone(), rm: grey.clone(), bump: grey })
    }
}

/// Returns constant maps and records its input.
struct RecordingRefiner {
    seen: RefCell<Option<(MaterialMaps, u32, usize)>>,
}

const REFINED: [f32; 4] = [0.2, 0.4, 0.6, 1.0];

impl UvRefiner for RecordingRefiner {
    fn id(&self) -> String {
        "recording refiner".into()
    }
    fn refine(&self, coarse: &MaterialMaps, ccm: &Image, steps: usize, _: &mut Rng) -> Result<MaterialMaps, PipelineError> {
        *self.seen.borrow_mut() = Some((coarse.clone(), ccm.width, steps));
        let c = Image::new(ccm.width, ccm.height, REFINED);
        Ok(MaterialMaps { albedo: c.clone(), rm: c.clone(), bump: c })
    }
}

fn barrel() -> matany_mesh::Mesh {
    let mut mesh = matany_mesh::procedural::barrel();
    mesh.normalize();
    mesh
}

#[test]
fn the_reference_preset_runs_the_reference_steps_sizes_views_and_masks() {
    let mesh = barrel();
    let est = Recorder { calls: RefCell::new(Vec::new()) };
    let refiner = RecordingRefiner { seen: RefCell::new(None) };
    let options = PaintOptions { kind: Some(InputKind::Generated), uv_size: 1024, ..PaintOptions::default() }.released(Preset::Reference);
    let painted = paint(&mesh, &est, Some(&refiner), None, &options, &mut matany_pipeline::Silent).unwrap();
    let calls = est.calls.borrow();
    // 10 objaverse views, 50 estimator steps each.
    assert_eq!(calls.len(), 10);
    assert!(calls.iter().all(|c| c.steps == 50));
    assert_eq!(painted.steps, 50);
    // View 0: everything valid is new. Confidence = 1 − new (background and grazing pixels
    // 1, whatever the kind); the blend mask is 1 − new eroded 5×5 four times.
    let view = &options.views[0];
    let g = GBuffer::render(&mesh, &Camera::orbit(view.azim, view.elev, REFERENCE_DISTANCE, reference_fov()), 64, 64);
    let new: Vec<bool> = (0..g.len()).map(|i| g.mask[i] > 0.0 && g.similarity[i] >= 0.1).collect();
    assert!(new.iter().any(|&b| b) && g.mask.iter().zip(&new).any(|(&m, &n)| m > 0.0 && !n), "the view has grazing pixels to check");
    let want_conf: Vec<f32> = new.iter().map(|&n| if n { 0.0 } else { 1.0 }).collect();
    assert_eq!(calls[0].confidence, want_conf);
    let want_keep: Vec<f32> = matany_texture::masks::blend_mask(&new, 64, 64).iter().map(|&k| if k { 1.0 } else { 0.0 }).collect();
    assert_eq!(calls[0].keep, want_keep);
    // 3×3 erosion would keep more: the 5×5 × 4 one is what ran.
    let eroded3: usize = matany_texture::erode(&new.iter().map(|&n| !n).collect::<Vec<_>>(), 64, 64, 3, 4).iter().filter(|&&k| k).count();
    assert!(want_keep.iter().filter(|&&k| k == 1.0).count() < eroded3);
    // The refiner: 1024² (the maps' size, as in the reference), 50 steps, every texel no view
    // saw white in all three maps.
    let (coarse, size, steps) = refiner.seen.borrow().clone().unwrap();
    assert_eq!((size, steps), (1024, 50));
    let atlas = matany_texture::UvAtlas::new(&painted.mesh, 1024);
    let outside: Vec<usize> = (0..atlas.len()).filter(|&i| !atlas.in_chart(i)).step_by(97).collect();
    assert!(!outside.is_empty());
    for m in coarse.as_array() {
        assert!(outside.iter().all(|&i| m.pixels[i] == [1.0, 1.0, 1.0, 1.0]), "a hole is not white");
    }
    let unseen: Vec<usize> = (0..atlas.len()).filter(|&i| atlas.in_chart(i) && !painted.seen[i]).collect();
    assert!(unseen.iter().all(|&i| coarse.bump.pixels[i] == [1.0; 4]), "an unseen chart texel is not white");
    // Seen texels carry the estimates (grey), not white.
    assert!(coarse.albedo.pixels.iter().any(|p| (p[0] - 0.5).abs() < 0.01));
    // The final maps are the refiner's everywhere (no kept input, no shrinkage), then filled.
    for p in &painted.albedo.pixels {
        assert!((p[0] - REFINED[0]).abs() < 1e-6 && (p[2] - REFINED[2]).abs() < 1e-6, "{p:?}");
    }
    assert!(painted.rm.pixels.iter().all(|p| (p[1] - REFINED[1]).abs() < 1e-6 && (p[2] - REFINED[2]).abs() < 1e-6));
    assert!(painted.fallbacks.is_empty());
}

#[test]
fn the_fast_preset_keeps_the_quick_settings_and_compact_runs_ignore_presets() {
    let mesh = barrel();
    let est = Recorder { calls: RefCell::new(Vec::new()) };
    let refiner = RecordingRefiner { seen: RefCell::new(None) };
    let options = PaintOptions { kind: Some(InputKind::Generated), uv_size: 128, ..PaintOptions::default() }.released(Preset::Fast);
    assert_eq!((options.views.len(), options.refine_size, options.refine_steps, options.coarse_steps()), (6, 256, 4, 20));
    let painted = paint(&mesh, &est, Some(&refiner), None, &options, &mut matany_pipeline::Silent).unwrap();
    assert!(est.calls.borrow().iter().all(|c| c.steps == 10));
    // Seen texels keep the estimates (roughness 0.5): the refiner only fills.
    let seen = painted.rm.pixels.iter().zip(&painted.seen).filter(|(_, s)| **s).map(|(p, _)| p[1]).collect::<Vec<_>>();
    assert!(!seen.is_empty() && seen.iter().all(|&v| (v - 0.5).abs() < 0.01));
    // Compact options carry no preset: the estimator's own default steps.
    let compact = PaintOptions { kind: Some(InputKind::Generated), uv_size: 128, ..PaintOptions::default() };
    assert_eq!((compact.preset, compact.views.len(), compact.refine_size, compact.refine_steps), (None, 6, 256, 4));
}

#[test]
fn texture_less_meshes_without_an_image_model_are_recorded_as_a_fallback() {
    let mesh = barrel();
    let est = Recorder { calls: RefCell::new(Vec::new()) };
    let options = PaintOptions { kind: Some(InputKind::TextureLess), uv_size: 128, prompt: "a wooden barrel".into(), ..PaintOptions::default() }
        .released(Preset::Reference);
    let painted = paint(&mesh, &est, None, None, &options, &mut matany_pipeline::Silent).unwrap();
    assert_eq!(painted.fallbacks.len(), 1);
    assert!(painted.fallbacks[0].contains("procedural"), "{:?}", painted.fallbacks);
    let clay = PaintOptions { texture_less: matany_pipeline::TextureLess::Estimator, ..options };
    let painted = paint(&mesh, &est, None, None, &clay, &mut matany_pipeline::Silent).unwrap();
    assert!(painted.fallbacks[0].contains("clay"), "{:?}", painted.fallbacks);
}

#[test]
fn reference_prompts_name_the_ten_objaverse_views() {
    let names: Vec<String> =
        matany_render::ViewSet::Objaverse10.views().iter().map(|v| matany_pipeline::coarse::reference_view_prompt(v, "a barrel")).collect();
    let sectors = ["front", "front right", "front left", "right", "left", "back right", "back left", "back", "top", "bottom"];
    for (got, s) in names.iter().zip(sectors) {
        assert_eq!(got, &format!("the {s} view of a barrel, best quality, high quality, extremely detailed, good geometry"));
    }
    assert_eq!(names.len(), 10);
    assert_eq!(matany_pipeline::preset::N_PROMPT, "deformed, extra digit, fewer digits, cropped, worst quality, low quality, smoke");
    // A view outside the table falls back to the angle rule.
    let odd = matany_pipeline::coarse::reference_view_prompt(&matany_render::camera::View { azim: 60.0, elev: 10.0 }, "a barrel");
    assert!(odd.starts_with("the side view of a barrel, best quality, high quality"), "{odd}");
}

/// Records each coarse-texture call and paints a colour.
struct RecordingTexturer {
    calls: RefCell<Vec<(String, String, matany_pipeline::coarse::CoarseSampling, usize)>>,
}

impl matany_pipeline::CoarseTexturer for RecordingTexturer {
    fn id(&self) -> String {
        "recording texturer".into()
    }
    fn texture(&self, view: &matany_pipeline::CoarseView<'_>, steps: usize, _: &mut Rng) -> Result<Image, PipelineError> {
        let n = self.calls.borrow().len() as f32;
        self.calls.borrow_mut().push((view.prompt.to_string(), view.negative.to_string(), view.sampling, steps));
        Ok(Image::new(view.known.width, view.known.height, [0.8, 0.3, (n * 0.05).min(1.0), 1.0]))
    }
}

#[test]
fn texture_less_reference_runs_use_the_reference_prompts_steps_and_update_strength() {
    use matany_pipeline::coarse::CoarseSampling;
    let mesh = barrel();
    let est = Recorder { calls: RefCell::new(Vec::new()) };
    let tex = RecordingTexturer { calls: RefCell::new(Vec::new()) };
    let options = PaintOptions { kind: Some(InputKind::TextureLess), uv_size: 128, prompt: "a wooden barrel".into(), ..PaintOptions::default() }
        .released(Preset::Reference);
    let painted = paint(&mesh, &est, None, Some(&tex), &options, &mut matany_pipeline::Silent).unwrap();
    let calls = tex.calls.borrow();
    let updates: Vec<usize> = painted.views.iter().map(|v| v.updated_pixels).collect();
    let passes = updates.iter().filter(|&&u| u > 0).count();
    assert!(passes > 0, "{updates:?}");
    assert_eq!(calls.len(), 10 + passes);
    assert_eq!(est.calls.borrow().len(), 10 + passes);
    assert!(est.calls.borrow().iter().all(|c| c.steps == 50));
    // Per view: the first pass from pure noise, then (where the view updates) strength 0.5,
    // both 50 steps, with the reference's prompt for that view and its negative prompt.
    let mut c = calls.iter();
    for (k, view) in options.views.iter().enumerate() {
        let want = matany_pipeline::coarse::reference_view_prompt(view, "a wooden barrel");
        let (prompt, negative, sampling, steps) = c.next().unwrap();
        assert_eq!(
            (prompt, negative.as_str(), *sampling, *steps),
            (&want, matany_pipeline::preset::N_PROMPT, CoarseSampling::Reference { strength: 1.0 }, 50),
            "view {k}"
        );
        if updates[k] > 0 {
            let (prompt, _, sampling, steps) = c.next().unwrap();
            assert_eq!((prompt, *sampling, *steps), (&want, CoarseSampling::Reference { strength: 0.5 }, 50), "view {k} update");
        }
    }
    assert!(calls[0].0.starts_with("the front view of a wooden barrel, best quality, high quality"));
}
