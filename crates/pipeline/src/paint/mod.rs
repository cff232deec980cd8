//! `paint`: the whole Material Anything pipeline for one normalized mesh, in the order it
//! runs (ARCHITECTURE.md, "Data flow"): [`paint`] checks and orients the mesh,
//! `prepare` gives it UVs and decides its input kind, and `paint_prepared` takes one of
//! four paths — the constants (`paint_prior`), the parts' materials of a textured input
//! (`paint_understood`), the procedural library for a texture-less one (`paint_procedural`),
//! or the models (`paint_estimated`: progressive estimation view by view with known regions
//! blended in, in `progressive`, then UV refinement in `refine`). Every path ends in the maps
//! on the atlas and the painted mesh (`maps`).

use std::time::Instant;

use matany_mesh::rng::Rng;
use matany_mesh::uv::{UnwrapOptions, UnwrapPolicy, UvPurpose, needs_unwrap, unwrap};
use matany_mesh::{Mesh, color};
use matany_render::camera::{REFERENCE_DISTANCE, View, reference_fov};
use matany_render::{Camera, GBuffer, Image, Lighting, Materials, Pass, ViewOptions, render_view};
use matany_texture::bake::visibility_above;
use matany_texture::masks::{blend_mask, dilate};
use matany_texture::project::{project, sample_uv};
use matany_texture::{BakeOptions, BakeView, MaskOptions, UvAtlas, bake, best_views, erode, fill_all_maps, region_masks};
use rayon::prelude::*;

use crate::coarse::{CoarseSampling, CoarseTexturer, CoarseView, NEGATIVE, reference_view_prompt, view_prompt};
use crate::error::PipelineError;
use crate::kind::{Detection, InputKind, detect};
use crate::model::{MaterialEstimator, MaterialMaps, Shrinkage, UvRefiner, ViewCondition};
use crate::preset::{self, Preset};
use crate::procedural::{ProceduralMaps, ProceduralOptions};
use crate::progress::Progress;

mod maps;
mod progressive;
mod refine;

pub use maps::with_prior;
use maps::*;
use progressive::*;
use refine::*;

/// Settings for [`paint`].
#[derive(Clone, Debug)]
pub struct PaintOptions {
    /// Text prompt (steers texture-less inputs; recorded for all).
    pub prompt: String,
    /// The input kind, or None to detect it.
    pub kind: Option<InputKind>,
    /// Views in processing order.
    pub views: Vec<View>,
    /// Output map size in texels (square).
    pub uv_size: u32,
    /// Size the refiner works at (0: no refinement).
    pub refine_size: u32,
    /// Denoising steps per view; None: the estimator's default for the input
    /// ([`MaterialEstimator::default_steps`]; the coarse texture then takes [`COARSE_STEPS`]).
    pub steps: Option<usize>,
    /// Denoising steps of the refiner.
    pub refine_steps: usize,
    /// Seed of every random choice.
    pub seed: u64,
    /// Gutter texels padded around charts.
    pub padding: u32,
    /// How texture-less meshes are painted when no coarse texturer (image model) is given.
    pub texture_less: TextureLess,
    /// (part, material) choices for procedural painting, overriding its rules.
    pub part_materials: Vec<(String, String)>,
    /// The released weights' run settings ([`Preset`]); None for the compact models, which
    /// keep their own measured ones. `views`, `refine_size` and `refine_steps` are set from it
    /// by [`PaintOptions::released`]; the rest is read here.
    pub preset: Option<Preset>,
}

impl PaintOptions {
    /// The options with the preset's view set, refiner size and steps.
    pub fn released(self, preset: Preset) -> Self {
        PaintOptions { views: preset.views(), refine_size: preset.refine_size(), refine_steps: preset.refine_steps(), preset: Some(preset), ..self }
    }

    fn reference(&self) -> bool {
        self.preset == Some(Preset::Reference)
    }

    /// DDIM steps of the coarse texture: `steps` when chosen, else the preset's, else
    /// [`COARSE_STEPS`].
    pub fn coarse_steps(&self) -> usize {
        self.steps.unwrap_or(match self.preset {
            Some(p) => p.coarse_steps(),
            None => COARSE_STEPS,
        })
    }
}

/// How texture-less meshes are painted without an image model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TextureLess {
    /// The procedural material library, by the prompt and the mesh's parts.
    Procedural,
    /// The estimator's own prompt mode, view by view.
    Estimator,
}

impl Default for PaintOptions {
    fn default() -> Self {
        PaintOptions {
            prompt: String::new(),
            kind: None,
            views: matany_render::ViewSet::Default6.views(),
            uv_size: 1024,
            refine_size: 256,
            steps: None,
            refine_steps: 4,
            seed: 0,
            padding: 8,
            texture_less: TextureLess::Procedural,
            part_materials: Vec::new(),
            preset: None,
        }
    }
}

/// What happened to one view.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ViewReport {
    /// Azimuth in degrees.
    pub azim: f32,
    /// Elevation in degrees.
    pub elev: f32,
    /// Object pixels generated fresh.
    pub new_pixels: usize,
    /// Object pixels initialised from earlier views.
    pub known_pixels: usize,
    /// Object pixels re-textured and re-estimated by the reference's update pass.
    pub updated_pixels: usize,
    /// Seconds spent on the view.
    pub seconds: f64,
}

/// The result of [`paint`].
pub struct Painted {
    /// The mesh (normalized, `to_world` kept) with one new material using the maps.
    pub mesh: Mesh,
    /// sRGB albedo at `uv_size`².
    pub albedo: Image,
    /// R = 1, G = roughness, B = metallic (the reference's packing).
    pub rm: Image,
    /// Tangent-space normal map.
    pub bump: Image,
    /// The input kind used and why.
    pub detection: Detection,
    /// Why the mesh was unwrapped, if it was.
    pub unwrapped: Option<String>,
    /// UV charts moved by whole tiles into [0, 1]² instead of unwrapping.
    pub retiled: Option<matany_mesh::uv::Retiled>,
    /// Per view.
    pub views: Vec<ViewReport>,
    /// Seconds per stage, in order.
    pub timings: Vec<(String, f64)>,
    /// Chart texels no view saw (filled by the refiner or from 3D neighbours).
    pub unseen_texels: usize,
    /// Per texel of the maps: whether some view saw it.
    pub seen: Vec<bool>,
    /// Denoising steps the estimator ran per view.
    pub steps: usize,
    /// The light fitted to a scan and divided out of its textures.
    pub delit: Option<crate::delight::LightFit>,
    /// How far the estimates were pulled toward the prior (textured inputs).
    pub shrinkage: Option<Shrinkage>,
    /// What the procedural texturer did (texture-less inputs painted procedurally).
    pub procedural: Option<crate::procedural::ProceduralReport>,
    /// Textured inputs: each part's class, roughness and metalness and the cue behind them
    /// (None when nothing named a material and the constants were kept everywhere).
    pub materials: Option<crate::textured::TexturedReport>,
    /// Where the released weights' run left the reference's path, and how.
    pub fallbacks: Vec<String>,
    /// Open pieces found wound inside out (normals from the winding, facing in) and turned
    /// before painting ([`crate::orient`]).
    pub turned_inside_out: usize,
}

/// The texture-less input's light: upper left, toward the camera.
const CLAY_LIGHT: [f32; 3] = [-0.35, 0.45, 0.82];

/// DDIM steps of the coarse texture when not chosen (the ControlNet demo's default).
pub const COARSE_STEPS: usize = 20;

/// Progressive estimation keeps its UV state at most this large: views are small, so a
/// bigger state would only cost time.
const STATE_SIZE: u32 = 512;

/// Paints `mesh` (normalized: centred, longest side 1). An albedo input (or a scan, once
/// de-lit) keeps its albedo and gets the estimator's maps shrunk toward its prior — the
/// prior alone, without running it, when the estimator keeps nothing. Texture-less meshes get
/// a coarse texture view by view from `texturer` when one is given (the released weights'
/// path) and are then estimated as generated-lighting inputs; without one they are painted
/// procedurally (or by the estimator's own prompt mode, `TextureLess::Estimator`).
pub fn paint(
    mesh: &Mesh,
    estimator: &dyn MaterialEstimator,
    refiner: Option<&dyn UvRefiner>,
    texturer: Option<&dyn CoarseTexturer>,
    options: &PaintOptions,
    progress: &mut dyn Progress,
) -> Result<Painted, PipelineError> {
    if options.views.is_empty() {
        return Err(PipelineError::Invalid("no views to paint from".into()));
    }
    // A library caller's mesh gets the checks a loaded one had (lengths, indices, finite
    // values), so that no stage indexes out of bounds on it.
    mesh.check().map_err(|m| PipelineError::Invalid(format!("the mesh is not usable: {m}")))?;
    check_surface(mesh)?;
    let mut watch = Stopwatch::new();
    // Normals computed from a winding that faces in would make every stage look at the
    // inside (the loader turns closed pieces; open ones are found here by looking).
    let turned = crate::orient::turn_open_pieces_outward(mesh);
    if mesh.normals_computed {
        watch.lap("orient");
    }
    let mesh = turned.as_ref().map_or(mesh, |(m, _)| m);
    let p = prepare(mesh, estimator, options, progress, &mut watch)?;
    let released_without_texturer = options.preset.is_some() && p.detection.kind == InputKind::TextureLess && texturer.is_none();
    let mut painted = paint_prepared(p, estimator, refiner, texturer, options, progress, watch)?;
    painted.turned_inside_out = turned.map_or(0, |(_, n)| n);
    // The reference always textures a texture-less mesh from its prompt first; say so when
    // that could not happen here.
    if released_without_texturer {
        painted.fallbacks.push(match options.texture_less {
            TextureLess::Procedural => "texture-less mesh without a coarse texturer (SD-1.5 + depth ControlNet): painted by the procedural material library instead of the reference's generated texture".into(),
            TextureLess::Estimator => "texture-less mesh without a coarse texturer (SD-1.5 + depth ControlNet): the released estimator was shown clay shading, an input it was never trained on".into(),
        });
    }
    Ok(painted)
}

/// A mesh without area has no surface to give materials (and no UV atlas to hold them).
fn check_surface(mesh: &Mesh) -> Result<(), PipelineError> {
    let area: f64 = (0..mesh.triangle_count())
        .map(|t| {
            let [a, b, c] = mesh.corners(t);
            let n = matany_mesh::normals::area_weighted_face_normal(a, b, c);
            0.5 * ((n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) as f64).sqrt()
        })
        .sum();
    if area.is_infinite() {
        return Err(PipelineError::Invalid(
            "the mesh's surface area overflows: its coordinates are too large to paint (near the largest float); rescale it".into(),
        ));
    }
    if !(area > 1e-12) {
        return Err(PipelineError::Invalid(format!("the mesh has no surface to paint: its {} triangles all have zero area", mesh.triangle_count())));
    }
    Ok(())
}

/// Detects the kind, de-lights a scan, moves tiled UV charts home or unwraps.
fn prepare(
    mesh: &Mesh,
    estimator: &dyn MaterialEstimator,
    options: &PaintOptions,
    progress: &mut dyn Progress,
    watch: &mut Stopwatch,
) -> Result<Prepared, PipelineError> {
    // The input kind, from the textures as the user made them.
    let (detection, fit) = match options.kind {
        Some(kind) => (Detection { kind, reason: "chosen with --input-kind".into(), lighting_r2: None, directional_r2: None, beyond_even_r2: None }, None),
        None => detect(mesh),
    };
    watch.lap("detect");
    // A scan's baked light is fitted and divided out of its textures; from here on it is an
    // albedo input (confidence 0: nothing left to un-light).
    let (mut given, delit) = if detection.kind == InputKind::Scanned {
        progress.stage("de-light", 0);
        let fitted = match fit {
            Some(f) => Some((crate::delight::delight(mesh, &f), f)),
            None => crate::delight::fit_and_delight(mesh),
        };
        watch.lap("de-light");
        match fitted {
            Some((m, f)) => (m, Some(f)),
            None => (mesh.clone(), None),
        }
    } else {
        (mesh.clone(), None)
    };
    let estimate_kind = if delit.is_some() { InputKind::Albedo } else { detection.kind };
    // UVs: the output needs one unique atlas; textured inputs are re-baked into it. Charts
    // that only sit in another tile are moved home instead, keeping the artist's layout.
    let mut retiled = None;
    if let Some((m, r)) = matany_mesh::uv::retile(&given)
        && needs_unwrap(&m, UnwrapPolicy::Auto, UvPurpose::Bake).is_none()
    {
        retiled = Some(r);
        given = m;
    }
    let unwrapped = needs_unwrap(&given, UnwrapPolicy::Auto, UvPurpose::Bake);
    // An albedo input whose estimator keeps nothing of its estimates (every shrinkage λ is
    // 0: on real assets it was no better than the prior) gets the prior without running it,
    // and its other maps need no re-baking.
    let shrinkage = estimator.shrinkage();
    let prior_only = estimate_kind == InputKind::Albedo && shrinkage.is_prior_only();
    let uv_size = options.uv_size.max(16);
    let (mesh, vertex_sources) = match &unwrapped {
        Some(_) => {
            progress.stage("unwrap", 0);
            let (m, stats) =
                unwrap(&given, &UnwrapOptions { base_color_only: prior_only, ..UnwrapOptions::for_mesh(uv_size, given.triangle_count()) }, &|_, _, _| true)?;
            (m, Some(stats.vertex_sources))
        }
        None => (given.clone(), None),
    };
    watch.lap("unwrap");
    Ok(Prepared { detection, delit, retiled, unwrapped, given, mesh, vertex_sources, estimate_kind, shrinkage, prior_only })
}

/// The mesh ready to paint: its kind known, a scan's light divided out, its UVs moved home
/// or unwrapped into a unique atlas.
struct Prepared {
    detection: Detection,
    delit: Option<crate::delight::LightFit>,
    retiled: Option<matany_mesh::uv::Retiled>,
    /// Why the mesh was unwrapped, if it was.
    unwrapped: Option<String>,
    /// Before unwrapping: the user's own UVs and materials (de-lit, retiled).
    given: Mesh,
    /// With a unique UV0 atlas.
    mesh: Mesh,
    /// After an unwrap, the vertex of `given` each vertex of `mesh` copies.
    vertex_sources: Option<Vec<u32>>,
    /// The kind the estimator treats it as (a de-lit scan is an albedo input).
    estimate_kind: InputKind,
    shrinkage: Shrinkage,
    /// An albedo input whose estimator keeps nothing: the prior, without running it.
    prior_only: bool,
}

impl Prepared {
    /// Whether the GLB can keep the input's own materials and textures on its own UVs, the
    /// painted maps beside them on the atlas.
    fn keeps_textures(&self) -> bool {
        !self.given.materials.is_empty()
            && self.given.material_ids.len() == self.mesh.triangles.len()
            && needs_unwrap(&self.given, UnwrapPolicy::Auto, UvPurpose::KeepTextures).is_none()
    }

    /// The result with these maps and the mesh `out` (with the maps attached).
    #[allow(clippy::too_many_arguments)]
    fn painted(
        self,
        out: Mesh,
        maps: [Image; 3],
        seen: Vec<bool>,
        views: Vec<ViewReport>,
        unseen_texels: usize,
        steps: usize,
        procedural: Option<crate::procedural::ProceduralReport>,
        watch: Stopwatch,
    ) -> Painted {
        let [albedo, rm, bump] = maps;
        let shrinkage = (self.estimate_kind != InputKind::TextureLess).then_some(self.shrinkage);
        Painted {
            mesh: out,
            albedo,
            rm,
            bump,
            detection: self.detection,
            delit: self.delit,
            unwrapped: self.unwrapped,
            retiled: self.retiled,
            views,
            timings: watch.timings,
            unseen_texels,
            seen,
            steps,
            shrinkage,
            procedural,
            materials: None,
            fallbacks: Vec::new(),
            turned_inside_out: 0,
        }
    }
}

/// [`paint`] once the mesh is prepared.
fn paint_prepared(
    p: Prepared,
    estimator: &dyn MaterialEstimator,
    refiner: Option<&dyn UvRefiner>,
    texturer: Option<&dyn CoarseTexturer>,
    options: &PaintOptions,
    progress: &mut dyn Progress,
    watch: Stopwatch,
) -> Result<Painted, PipelineError> {
    // Textured parts that the prompt, their names or an override give a material get its
    // roughness and metalness; the rest keep the prior's constants.
    if p.prior_only {
        let s = &p.shrinkage;
        if let Some(understood) = crate::textured::understand(&p.mesh, &options.prompt, &options.part_materials, (s.prior_roughness, s.prior_metallic))? {
            let atlas = UvAtlas::new(&p.mesh, options.uv_size.max(16));
            return Ok(paint_understood(p, understood, &atlas, options, progress, watch));
        }
    }
    // The prior's constant maps need no atlas when the albedo is the atlas texture itself.
    if p.prior_only && kept_albedo_source(&p.mesh).is_some() {
        return Ok(paint_prior(p, None, options, progress, watch));
    }
    let atlas = UvAtlas::new(&p.mesh, options.uv_size.max(16));
    if p.detection.kind == InputKind::TextureLess && texturer.is_none() && options.texture_less == TextureLess::Procedural {
        return paint_procedural(p, &atlas, options, progress, watch);
    }
    if p.prior_only {
        return Ok(paint_prior(p, Some(&atlas), options, progress, watch));
    }
    // An estimator paints every part from what it sees: a pinned material would be dropped.
    if !options.part_materials.is_empty() {
        return Err(PipelineError::Invalid(format!(
            "--part-material: the estimator \"{}\" paints every part from its views and cannot pin one; pinned materials apply to the compact models' textured and procedural paths",
            estimator.id()
        )));
    }
    paint_estimated(p, &atlas, estimator, refiner, texturer, options, progress, watch)
}

/// The prior's constant maps. The GLB keeps the input's own materials, textures and UVs —
/// every albedo texel as given — with the prior's roughness and metallic as factors, when
/// its UVs can hold textures; the PNG maps are in the atlas as always. `atlas` is needed
/// only when the albedo is not one atlas texture already.
fn paint_prior(p: Prepared, atlas: Option<&UvAtlas>, options: &PaintOptions, progress: &mut dyn Progress, mut watch: Stopwatch) -> Painted {
    progress.stage("prior", 0);
    let uv_size = options.uv_size.max(16);
    let s = &p.shrinkage;
    let rm = Image::new(uv_size, uv_size, [1.0, s.prior_roughness, s.prior_metallic, 1.0]);
    let bump = Image::new(uv_size, uv_size, [0.5, 0.5, 1.0, 1.0]);
    // After an unwrap the atlas texture is the re-baked base colour itself.
    let albedo = kept_albedo_texture(&p.mesh)
        .or_else(|| atlas.and_then(|a| kept_albedo(&p.mesh, false, a, &Materials::new(&p.mesh), options.padding)))
        .unwrap_or_else(|| Image::new(uv_size, uv_size, [1.0; 4]));
    let seen = match atlas {
        Some(a) => a.chart_mask(),
        None => matany_mesh::uv::raster::rasterize(p.mesh.uv0().unwrap_or(&[]), &p.mesh.triangles, None, uv_size, uv_size)
            .triangle
            .iter()
            .map(|&t| t != matany_mesh::uv::raster::EMPTY)
            .collect(),
    };
    watch.lap("prior");
    let out = if needs_unwrap(&p.given, UnwrapPolicy::Auto, UvPurpose::KeepTextures).is_none() {
        with_prior(&p.given, s)
    } else {
        with_maps(&p.mesh, &albedo, &rm, &bump)
    };
    p.painted(out, [albedo, rm, bump], seen, Vec::new(), 0, 0, None, watch)
}

/// A textured input whose parts the prompt, names or overrides speak for: its albedo as
/// given, each part's roughness and metalness from its class (`textured.rs`), a flat normal.
fn paint_understood(
    p: Prepared,
    mut understood: crate::textured::Understood,
    atlas: &UvAtlas,
    options: &PaintOptions,
    progress: &mut dyn Progress,
    mut watch: Stopwatch,
) -> Painted {
    progress.stage("materials", 0);
    let uv_size = atlas.size;
    let materials = Materials::new(&p.mesh);
    // Each texel's base colour decides where a metal part is bare metal; without a metal
    // part nothing reads it.
    let base = if understood.has_metal() { base_colors(atlas, &materials) } else { Vec::new() };
    let (mut rm, mut known) = understood.rm_map(atlas, &base);
    let seen = known.clone();
    let bump = Image::new(uv_size, uv_size, [0.5, 0.5, 1.0, 1.0]);
    fill_all_maps(&mut [&mut rm], &mut known, atlas, options.padding);
    for px in &mut rm.pixels {
        (px[0], px[3]) = (1.0, 1.0);
    }
    let albedo = kept_albedo(&p.mesh, p.unwrapped.is_none(), atlas, &materials, options.padding).unwrap_or_else(|| Image::new(uv_size, uv_size, [1.0; 4]));
    watch.lap("materials");
    let out = if p.keeps_textures() {
        with_maps_beside_given(&p.given, &p.mesh, p.vertex_sources.as_deref(), &rm, &bump)
    } else {
        with_maps(&p.mesh, &albedo, &rm, &bump)
    };
    let mut painted = p.painted(out, [albedo, rm, bump], seen, Vec::new(), 0, 0, None, watch);
    painted.materials = Some(understood.report);
    painted
}

/// Texture-less meshes without an image model to texture them: the procedural library's
/// materials, written straight into the atlas (docs/texture-less.md).
fn paint_procedural(p: Prepared, atlas: &UvAtlas, options: &PaintOptions, progress: &mut dyn Progress, mut watch: Stopwatch) -> Result<Painted, PipelineError> {
    progress.stage("procedural materials", 0);
    let popts = ProceduralOptions { prompt: options.prompt.clone(), part_materials: options.part_materials.clone(), seed: options.seed };
    let ProceduralMaps { mut albedo, mut rm, mut bump, mut known, report } = crate::procedural::texture(&p.mesh, atlas, &popts)?;
    watch.lap("procedural");
    let seen = known.clone();
    progress.stage("fill", 0);
    fill_all_maps(&mut [&mut albedo, &mut rm, &mut bump], &mut known, atlas, options.padding);
    watch.lap("fill");
    let out = with_maps(&p.mesh, &albedo, &rm, &bump);
    Ok(p.painted(out, [albedo, rm, bump], seen, Vec::new(), 0, 0, Some(report), watch))
}

/// The paper's path: progressive estimation view by view, the final bake, UV refinement,
/// detail transfer, fill, and the shrinkage toward the prior.
#[allow(clippy::too_many_arguments)]
fn paint_estimated(
    p: Prepared,
    atlas: &UvAtlas,
    estimator: &dyn MaterialEstimator,
    refiner: Option<&dyn UvRefiner>,
    texturer: Option<&dyn CoarseTexturer>,
    options: &PaintOptions,
    progress: &mut dyn Progress,
    mut watch: Stopwatch,
) -> Result<Painted, PipelineError> {
    let mut rng = Rng::new(options.seed);
    let uv_size = atlas.size;
    let (kind, estimate_kind) = (p.detection.kind, p.estimate_kind);
    let mesh = &p.mesh;
    let materials = Materials::new(mesh);
    let state_size = if options.reference() { preset::STATE_SIZE } else { uv_size.min(STATE_SIZE) };
    let state_atlas = if state_size == uv_size { atlas.clone() } else { UvAtlas::new(mesh, state_size) };
    // Views: G-buffers and inputs, and which view sees each texel best.
    let size = estimator.view_size();
    let cameras: Vec<Camera> = options.views.iter().map(|v| Camera::orbit(v.azim, v.elev, REFERENCE_DISTANCE, reference_fov())).collect();
    progress.stage("render views", cameras.len());
    let mut inputs: Vec<ViewInputs> = cameras.iter().map(|c| view_inputs(mesh, &materials, c, size, estimate_kind)).collect();
    let best = best_views(&state_atlas, &inputs.iter().map(|v| &v.g).collect::<Vec<&GBuffer>>(), 2.5);
    watch.lap("render views");
    cancelled(progress)?;

    // Progressive estimation, view by view.
    progress.stage("estimate", inputs.len());
    let texturer = texturer.filter(|_| kind == InputKind::TextureLess);
    let from_prompt = kind == InputKind::TextureLess && texturer.is_none();
    let steps = options.steps.unwrap_or_else(|| match options.preset {
        Some(p) => p.estimator_steps(),
        None => estimator.default_steps(from_prompt),
    });
    let progressive = Progressive { estimator, texturer, options, state_atlas: &state_atlas, best: &best, estimate_kind, from_prompt, steps };
    let (outputs, reports) = progressive.run(&mut inputs, &mut rng, progress)?;
    watch.lap("estimate");

    // Final bake at the output size, with the input image for detail transfer.
    progress.stage("bake", 0);
    let images: Vec<[&Image; 4]> = outputs.iter().zip(&inputs).map(|(m, v)| [&m.albedo, &m.rm, &m.bump, &v.image]).collect();
    let bake_views: Vec<BakeView<'_>> = images.iter().zip(&inputs).map(|(im, v)| BakeView { gbuffer: &v.g, images: im }).collect();
    let baked = bake(atlas, &bake_views, &BakeOptions { exponents: vec![1.0, 1.0, 6.0, 1.0], ..BakeOptions::default() });
    let seen = baked.known_mask();
    let mut known = seen.clone();
    let mut maps = baked.maps;
    let chart = atlas.chart_mask();
    let unseen_texels = (0..known.len()).filter(|&i| chart[i] && !known[i]).count();
    watch.lap("bake");
    cancelled(progress)?;

    // UV refinement: the refiner sees the whole atlas (coarse maps + CCM) and fills the texels
    // no view saw. Where a texture was given, seen texels keep the per-view estimates: adding
    // the refiner's change there measured worse — on held-out UV data its roughness and bump
    // are further from the truth than the coarse maps it was given (docs/models.md), and on
    // the scanned-style WaterBottle test (step-1,500 estimator) the albedo RMSE went from 0.151
    // without it to 0.202 with it. Texture-less maps have no input to stay faithful to: there the refiner's change
    // is added to seen texels too, which ties the views' generated content together.
    let correct_seen = kind == InputKind::TextureLess;
    let reference = options.reference();
    let refine_reference = reference && options.refine_size >= 16;
    if let Some(refiner) = refiner.filter(|_| refine_reference || (options.refine_size >= 16 && (unseen_texels > 0 || correct_seen))) {
        progress.stage("refine", 0);
        let mut refine_rng = Rng::child(rng.next_u64(), 0xF1);
        if refine_reference {
            refine_everywhere(mesh, refiner, options, &mut maps, &mut known, &chart, &mut refine_rng)?;
        } else {
            refine_into(mesh, refiner, options, &mut maps, &mut known, &chart, correct_seen, &mut refine_rng)?;
        }
        watch.lap("refine");
        cancelled(progress)?;
    }

    // (The reference has no detail transfer, shrinkage or kept albedo: its final maps are the
    // refiner's, generate_texture_pbr_3d.py:712-726.)
    if estimate_kind == InputKind::Generated && !reference {
        progress.stage("detail", 0);
        transfer_detail(&mut maps, &base_colors(atlas, &materials), &seen);
        watch.lap("detail");
    }

    progress.stage("fill", 0);
    let [albedo, rm, bump] = finished_maps(&p, maps, &mut known, atlas, &materials, options)?;
    watch.lap("fill");
    // An albedo input keeps its own materials and textures in the GLB, on its own UVs — the
    // very files, alpha and all, however many — and the estimated maps join them on the
    // atlas; albedo.png is the atlas's copy.
    let out = if estimate_kind == InputKind::Albedo && !reference && p.keeps_textures() {
        with_maps_beside_given(&p.given, mesh, p.vertex_sources.as_deref(), &rm, &bump)
    } else {
        with_maps(mesh, &albedo, &rm, &bump)
    };
    Ok(p.painted(out, [albedo, rm, bump], seen, reports, unseen_texels, steps, None, watch))
}

/// Detail transfer: the views are small, so for generated-lighting inputs the albedo's fine
/// detail comes from the input texture itself — lit = albedo × shading with shading smooth,
/// so albedo_hi = input_hi × (albedo / input) at the views' resolution. `maps` are the baked
/// albedo, rm, bump and input image; `input_hi` the input's base colour per texel.
fn transfer_detail(maps: &mut [Image], input_hi: &[Option<[f32; 3]>], seen: &[bool]) {
    let (albedo, rest) = maps.split_at_mut(1);
    let input_low = &rest[2];
    for (i, hi) in input_hi.iter().enumerate() {
        let (Some(hi), true) = (hi, seen[i]) else { continue };
        let p = &mut albedo[0].pixels[i];
        for k in 0..3 {
            let est = color::srgb_to_linear(p[k]);
            let low = color::srgb_to_linear(input_low.pixels[i][k]).max(0.02);
            let ratio = (est / low).clamp(0.0, 8.0);
            p[k] = color::linear_to_srgb((hi[k].clamp(0.0, 1.0) * ratio).clamp(0.0, 1.0));
        }
    }
}

/// Seam padding and hole filling (every texel ends up with a value), the packing conventions
/// (opaque, rm's unused R = 1), then what textured inputs keep of their own.
fn finished_maps(
    p: &Prepared,
    mut maps: Vec<Image>,
    known: &mut [bool],
    atlas: &UvAtlas,
    materials: &Materials,
    options: &PaintOptions,
) -> Result<[Image; 3], PipelineError> {
    let reference = options.reference();
    maps.truncate(3);
    let [mut albedo, mut rm, mut bump]: [Image; 3] = maps.try_into().map_err(|_| PipelineError::Invalid("bake returned too few maps".into()))?;
    fill_all_maps(&mut [&mut albedo, &mut rm, &mut bump], known, atlas, options.padding);
    for img in [&mut albedo, &mut rm, &mut bump] {
        for p in &mut img.pixels {
            p[3] = 1.0;
        }
    }
    for p in &mut rm.pixels {
        p[0] = 1.0;
    }
    // Textured inputs keep their maps where the estimator is not sure (see `Shrinkage`).
    if p.estimate_kind != InputKind::TextureLess && !reference {
        p.shrinkage.apply(&mut rm, &mut bump);
    }
    // An albedo (given, or a scan's once de-lit) is the user's: it is kept as it is — the
    // very texture when the layout allows, else sampled texel by texel into the atlas —
    // rather than re-estimated from views a fraction of its resolution.
    let albedo = if p.estimate_kind == InputKind::Albedo && !reference {
        kept_albedo(&p.mesh, p.unwrapped.is_none(), atlas, materials, options.padding).unwrap_or(albedo)
    } else {
        albedo
    };
    Ok([albedo, rm, bump])
}

/// Seconds per stage, in order.
struct Stopwatch {
    timings: Vec<(String, f64)>,
    clock: Instant,
}

impl Stopwatch {
    fn new() -> Self {
        Stopwatch { timings: Vec::new(), clock: Instant::now() }
    }

    fn lap(&mut self, name: &str) {
        self.timings.push((name.to_string(), self.clock.elapsed().as_secs_f64()));
        self.clock = Instant::now();
    }
}

fn cancelled(progress: &dyn Progress) -> Result<(), PipelineError> {
    if progress.cancelled() { Err(PipelineError::Cancelled) } else { Ok(()) }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The painted mesh keeps the input's material slots — names, sidedness, which triangles
    /// use which — all reading the one atlas, with factors that leave the textures as they are.
    #[test]
    fn painted_materials_keep_the_input_slots_on_one_atlas() {
        let mut mesh = matany_mesh::procedural::barrel();
        mesh.materials[1].double_sided = true;
        let img = |c: f32| Image::new(8, 8, [c, c, c, 1.0]);
        let out = with_maps(&mesh, &img(0.3), &img(0.6), &Image::new(8, 8, [0.5, 0.6, 0.9, 1.0]));
        let names: Vec<&str> = out.materials.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(names, ["wood", "iron"]);
        assert_eq!(out.material_ids, mesh.material_ids);
        assert!(mesh.material_ids.contains(&0) && mesh.material_ids.contains(&1));
        assert_eq!(out.materials.iter().map(|m| m.double_sided).collect::<Vec<_>>(), [false, true]);
        for m in &out.materials {
            assert_eq!(
                (m.base_color_texture.map(|t| t.texture), m.metallic_roughness_texture.map(|t| t.texture), m.normal_texture.map(|t| t.texture)),
                (Some(0), Some(1), Some(2))
            );
            assert_eq!((m.base_color_factor, m.metallic_factor, m.roughness_factor), ([1.0; 4], 1.0, 1.0));
        }
        assert_eq!(out.textures.len(), 3);
    }

    /// Only texels within 8 (4 × MaxFilter(5)) of the region's inner edge and inside
    /// `within` change; a flat albedo stays flat.
    #[test]
    fn albedo_is_blurred_on_update_region_edges_only() {
        let s = 64usize;
        let region: Vec<bool> = (0..s * s).map(|i| i % s < 32).collect();
        let within: Vec<bool> = (0..s * s).map(|i| i / s < 48).collect();
        let mut albedo = Image::new(s as u32, s as u32, [0.0; 4]);
        for (i, p) in albedo.pixels.iter_mut().enumerate() {
            let v = ((i % s + i / s) % 2) as f32;
            *p = [v, v, v, 1.0];
        }
        let before = albedo.clone();
        blur_edges(&mut albedo, &region, &within);
        for i in 0..s * s {
            let (x, y) = (i % s, i / s);
            let changed = albedo.pixels[i] != before.pixels[i];
            let near = (23..=39).contains(&x);
            assert_eq!(changed, near && y < 48, "texel ({x}, {y})");
        }
        let mut flat = Image::new(s as u32, s as u32, [0.3, 0.3, 0.3, 1.0]);
        blur_edges(&mut flat, &region, &within);
        assert!(flat.pixels.iter().all(|p| (p[0] - 0.3).abs() < 1e-5));
    }
}
