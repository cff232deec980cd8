//! `paint`: the whole Material Anything pipeline for one normalized mesh (DESIGN.md's data
//! flow): UVs, input kind, per-view G-buffers and inputs, progressive estimation with known
//! regions blended in, baking, UV refinement, detail transfer, seam padding and hole filling.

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
use crate::kind::{Detection, InputKind, detect};
use crate::model::{MaterialEstimator, MaterialMaps, Shrinkage, UvRefiner, ViewCondition};
use crate::preset::{self, Preset};
use crate::procedural::{ProceduralMaps, ProceduralOptions};
use crate::{PipelineError, Progress};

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

fn cancelled(progress: &dyn Progress) -> Result<(), PipelineError> {
    if progress.cancelled() { Err(PipelineError::Cancelled) } else { Ok(()) }
}

/// One view's fixed inputs.
struct ViewInputs {
    g: GBuffer,
    /// What the textures look like (sRGB over white), or clay for texture-less meshes.
    image: Image,
    normal: Image,
    mask: Vec<f32>,
}

/// `value` rounded to 8 bits, as the training data stores every image.
fn q8(v: f32) -> f32 {
    (v.clamp(0.0, 1.0) * 255.0).round() / 255.0
}

/// A pass composited over white (straight alpha), optionally through the sRGB curve, in 8-bit
/// steps: exactly the encoding `matany dataset` trains on.
fn over_white(img: &Image, srgb: bool) -> Image {
    let mut out = img.clone();
    for p in &mut out.pixels {
        let a = p[3];
        for k in 0..3 {
            let c = p[k] * a + (1.0 - a);
            p[k] = q8(if srgb { color::linear_to_srgb(c.clamp(0.0, 1.0)) } else { c });
        }
        p[3] = 1.0;
    }
    out
}

fn view_inputs(mesh: &Mesh, materials: &Materials<'_>, camera: &Camera, size: u32, kind: InputKind) -> ViewInputs {
    let opts = ViewOptions { size, supersample: 2, background: [1.0, 1.0, 1.0, 0.0], ..ViewOptions::default() };
    let passes = render_view(mesh, materials, camera, &[Pass::Albedo, Pass::Normal, Pass::Mask], &Lighting::default(), None, &opts);
    let get = |p: Pass| passes.iter().find(|(q, _)| *q == p).map(|(_, i)| i.clone()).unwrap_or_else(|| Image::new(size, size, [0.0; 4]));
    let mask: Vec<f32> = get(Pass::Mask).pixels.iter().map(|p| q8(p[3])).collect();
    let normal = over_white(&get(Pass::Normal), false);
    let image = if kind == InputKind::TextureLess {
        let mut img = Image::new(size, size, [1.0; 4]);
        for (i, p) in img.pixels.iter_mut().enumerate() {
            let n = normal.pixels[i];
            let c = q8(matany_models::compact::clay_shade([n[0], n[1], n[2]], mask[i], CLAY_LIGHT));
            *p = [c, c, c, 1.0];
        }
        img
    } else {
        over_white(&get(Pass::Albedo), true)
    };
    ViewInputs { g: GBuffer::render(mesh, camera, size, size), image, normal, mask }
}

/// Resamples `maps` (with their `known` texels) onto the texel centres of another atlas size.
/// Texels with no known source stay `None`.
fn resample(maps: &[&Image], known: &[bool], size: u32) -> Vec<Option<Vec<[f32; 4]>>> {
    (0..(size * size) as usize)
        .into_par_iter()
        .map(|i| {
            let uv = [((i as u32 % size) as f32 + 0.5) / size as f32, ((i as u32 / size) as f32 + 0.5) / size as f32];
            let first = sample_uv(maps[0], known, uv)?;
            let mut v = vec![first];
            v.extend(maps[1..].iter().map(|m| sample_uv(m, known, uv).unwrap_or(first)));
            Some(v)
        })
        .collect()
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
    understood: crate::textured::Understood,
    atlas: &UvAtlas,
    options: &PaintOptions,
    progress: &mut dyn Progress,
    mut watch: Stopwatch,
) -> Painted {
    progress.stage("materials", 0);
    let uv_size = atlas.size;
    let (mut rm, mut known) = understood.rm_map(atlas);
    let seen = known.clone();
    let bump = Image::new(uv_size, uv_size, [0.5, 0.5, 1.0, 1.0]);
    fill_all_maps(&mut [&mut rm], &mut known, atlas, options.padding);
    for px in &mut rm.pixels {
        (px[0], px[3]) = (1.0, 1.0);
    }
    let albedo =
        kept_albedo(&p.mesh, p.unwrapped.is_none(), atlas, &Materials::new(&p.mesh), options.padding).unwrap_or_else(|| Image::new(uv_size, uv_size, [1.0; 4]));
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

/// The progressive loop's fixed settings.
struct Progressive<'a> {
    estimator: &'a dyn MaterialEstimator,
    /// The coarse texturer (texture-less meshes with an image model).
    texturer: Option<&'a dyn CoarseTexturer>,
    options: &'a PaintOptions,
    /// The UV state's atlas.
    state_atlas: &'a UvAtlas,
    /// Which view sees each state texel best.
    best: &'a [u16],
    estimate_kind: InputKind,
    from_prompt: bool,
    steps: usize,
}

/// What the progressive loop carries from view to view.
struct ProgressState {
    /// Each finished view's maps.
    outputs: Vec<MaterialMaps>,
    /// The materials so far in UV space (the state atlas).
    state: MaterialMaps,
    /// Which state texels some view has written.
    known_uv: Vec<bool>,
    /// The coarse texture so far in UV space (texture-less meshes with a texturer).
    coarse_uv: Image,
    /// The reference: the views' update regions so far.
    update_region: Vec<bool>,
    /// The reference: the charts' grown mask, where the albedo blur may reach.
    grown_charts: Vec<bool>,
}

/// One view's masks in view space.
struct ViewMasks {
    /// Pixels an earlier view's materials project onto.
    known_px: Vec<bool>,
    /// The reference's new / update / known regions.
    regions: matany_texture::RegionMasks,
    /// Pixels the object covers.
    covered: Vec<bool>,
}

impl Progressive<'_> {
    /// Estimates every view in order, each seeing the materials of all earlier ones
    /// projected into it (blended into every denoising step inside the eroded known mask),
    /// and a coarse texture generated first where a texturer is given.
    fn run(&self, inputs: &mut [ViewInputs], rng: &mut Rng, progress: &mut dyn Progress) -> Result<(Vec<MaterialMaps>, Vec<ViewReport>), PipelineError> {
        let state_atlas = self.state_atlas;
        let state_size = state_atlas.size;
        let white = [1.0f32; 4];
        let mut st = ProgressState {
            outputs: Vec::new(),
            state: MaterialMaps {
                albedo: Image::new(state_size, state_size, white),
                rm: Image::new(state_size, state_size, white),
                bump: Image::new(state_size, state_size, white),
            },
            known_uv: vec![false; (state_size * state_size) as usize],
            coarse_uv: Image::new(state_size, state_size, white),
            update_region: vec![false; state_atlas.len()],
            grown_charts: if self.options.reference() {
                dilate(&state_atlas.chart_mask(), state_size, state_size, 3, preset::REFINED_GROW)
            } else {
                Vec::new()
            },
        };
        let mut reports = Vec::new();
        for k in 0..inputs.len() {
            reports.push(self.view(k, inputs, &mut st, rng)?);
            progress.advance(k + 1);
            cancelled(progress)?;
        }
        Ok((st.outputs, reports))
    }

    /// How far known regions are eroded so new content overlaps their rim (4 pixels at the
    /// reference's 768² views).
    fn erosion(&self) -> u32 {
        ((4 * self.estimator.view_size()) as f32 / 768.0).round().max(1.0) as u32
    }

    /// View `k`: its coarse texture (with a texturer), its estimate with the earlier views'
    /// materials blended in, the bake into the state, and the reference's update pass.
    fn view(&self, k: usize, inputs: &mut [ViewInputs], st: &mut ProgressState, rng: &mut Rng) -> Result<ViewReport, PipelineError> {
        let (options, reference) = (self.options, self.options.reference());
        let t0 = Instant::now();
        let n = inputs[k].g.len();
        let white = [1.0f32; 4];
        // The coarse texture rides along as a fourth map when there is one.
        let uv_maps: Vec<&Image> =
            if self.texturer.is_some() { vec![&st.state.albedo, &st.state.rm, &st.state.bump, &st.coarse_uv] } else { st.state.as_array().to_vec() };
        let (mut projected, known_px) = project(&uv_maps, &st.known_uv, &inputs[k].g, white);
        let regions = region_masks(&inputs[k].g, &known_px, self.best, self.state_atlas.size, k as u16, &MaskOptions::default());
        let covered: Vec<bool> = inputs[k].mask.iter().map(|&m| m > 0.0).collect();
        let masks = ViewMasks { known_px, regions, covered };
        if let Some(texturer) = self.texturer {
            let size = self.estimator.view_size();
            let known = projected.pop().unwrap_or_else(|| Image::new(size, size, white));
            let generated = self.coarse_texture(k, texturer, &inputs[k].g, &known, &masks, rng)?;
            inputs[k].image = on_white(&generated, &inputs[k].mask);
        }
        let (keep, confidence) = self.estimate_masks(&masks);
        let keep_mask: Vec<f32> = keep.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
        let known_maps = MaterialMaps { albedo: projected[0].clone(), rm: projected[1].clone(), bump: projected[2].clone() };
        let view = &inputs[k];
        let cond = ViewCondition {
            image: &view.image,
            normal: &view.normal,
            confidence: &confidence,
            known: Some((&known_maps, &keep_mask)),
            prompt: &options.prompt,
            from_prompt: self.from_prompt,
        };
        let mut view_rng = Rng::child(rng.next_u64(), k as u64);
        let maps = self.estimator.estimate(&cond, self.steps, &mut view_rng)?;
        st.outputs.push(maps);
        self.bake_state(k, inputs, st);
        let mut updated_pixels = 0;
        if reference {
            // The reference blurs the albedo state on the edges of the update regions so
            // far, then (with a texturer) re-textures and re-estimates this view's update
            // region: scripts/generate_texture_pbr_3d.py:486-520 and 556-639.
            let update_uv = texels_hit(self.state_atlas, &inputs[k].g, &masks.regions.update);
            for (acc, u) in st.update_region.iter_mut().zip(&update_uv) {
                *acc |= *u;
            }
            blur_edges(&mut st.state.albedo, &st.update_region, &st.grown_charts);
            if let Some(texturer) = self.texturer {
                let mut pass = UpdatePass { state: &mut st.state, coarse_uv: &mut st.coarse_uv, known_uv: &st.known_uv };
                updated_pixels =
                    self.update(k, texturer, &mut inputs[k], &masks.regions, &update_uv, &mut pass, &mut st.outputs[k], options.coarse_steps(), rng)?;
            }
        }
        let new_pixels = masks.regions.new.iter().filter(|&&b| b).count();
        let known_pixels = (0..n).filter(|&i| masks.covered[i] && masks.known_px[i]).count();
        Ok(ViewReport {
            azim: options.views[k].azim,
            elev: options.views[k].elev,
            new_pixels,
            known_pixels,
            updated_pixels,
            seconds: t0.elapsed().as_secs_f64(),
        })
    }

    /// View `k`'s coarse texture: generated where no earlier view textured it, `known` (the
    /// coarse texture so far, projected) kept elsewhere.
    fn coarse_texture(
        &self,
        k: usize,
        texturer: &dyn CoarseTexturer,
        g: &GBuffer,
        known: &Image,
        masks: &ViewMasks,
        rng: &mut Rng,
    ) -> Result<Image, PipelineError> {
        let (options, size, n) = (self.options, self.estimator.view_size(), g.len());
        let (keep, prompt, negative, sampling) = if options.reference() {
            // gradio_depth2image.py:129-163: new ∪ background is generated, dilated.
            let generate: Vec<bool> = (0..n).map(|i| masks.regions.new[i] || !masks.covered[i]).collect();
            let generate = dilate(&generate, size, size, preset::UNKNOWN_DILATE.0, preset::UNKNOWN_DILATE.1);
            (
                generate.iter().map(|&g| if g { 0.0 } else { 1.0 }).collect::<Vec<f32>>(),
                reference_view_prompt(&options.views[k], &options.prompt),
                preset::N_PROMPT,
                CoarseSampling::Reference { strength: preset::NEW_STRENGTH },
            )
        } else {
            // Only pixels no earlier view textured are generated; the rest keep the
            // coarse texture, eroded so new content overlaps their rim.
            let keep = erode(&masks.known_px, size, size, 3, self.erosion());
            (keep.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect(), view_prompt(&options.views[k], &options.prompt), NEGATIVE, CoarseSampling::Inpaint)
        };
        let cv = CoarseView { gbuffer: g, known, keep: &keep, prompt: &prompt, negative, sampling };
        let mut tex_rng = Rng::child(rng.next_u64(), 0xC0 + k as u64);
        texturer.texture(&cv, options.coarse_steps(), &mut tex_rng)
    }

    /// The estimator's x₀-blend mask (true = keep) and illumination confidence for a view.
    fn estimate_masks(&self, masks: &ViewMasks) -> (Vec<bool>, Vec<f32>) {
        let size = self.estimator.view_size();
        let ViewMasks { known_px, regions, covered } = masks;
        let n = covered.len();
        if self.options.reference() {
            // The released weights were trained by the reference's code, which feeds every
            // input the same masks (scripts/generate_texture_pbr_3d.py:449, 575-576 and
            // pipeline_stable_diffusion_switcher.py:1098, 1122): blend = 1 − new eroded
            // 5×5 four times, confidence = 1 − new un-eroded. The paper's per-kind
            // confidence rule is not what they saw.
            return (blend_mask(&regions.new, size, size), regions.new.iter().map(|&b| if b { 0.0 } else { 1.0 }).collect());
        }
        // Keep (x₀-blend) the background and known pixels, eroded so new content
        // overlaps the known region's rim; generate the rest.
        let keep: Vec<bool> = (0..n).map(|i| !covered[i] || known_px[i]).collect();
        // A coarse texture is generated content: it is read as generated lighting.
        let confidence = match self.estimate_kind {
            InputKind::Scanned => vec![1.0; n],
            InputKind::TextureLess if self.texturer.is_some() => (0..n).map(|i| if covered[i] && !known_px[i] { 0.0 } else { 1.0 }).collect(),
            InputKind::Albedo | InputKind::TextureLess => vec![0.0; n],
            InputKind::Generated => (0..n).map(|i| if covered[i] && !known_px[i] { 0.0 } else { 1.0 }).collect(),
        };
        (erode(&keep, size, size, 3, self.erosion()), confidence)
    }

    /// The views so far into the UV state (with the coarse texture as a fourth map).
    fn bake_state(&self, k: usize, inputs: &[ViewInputs], st: &mut ProgressState) {
        let state_size = self.state_atlas.size;
        let with_coarse = self.texturer.is_some();
        let images: Vec<Vec<&Image>> = st
            .outputs
            .iter()
            .zip(inputs.iter())
            .map(|(m, v)| if with_coarse { vec![&m.albedo, &m.rm, &m.bump, &v.image] } else { m.as_array().to_vec() })
            .collect();
        let bake_views: Vec<BakeView<'_>> = images.iter().zip(inputs.iter()).map(|(im, v)| BakeView { gbuffer: &v.g, images: im }).collect();
        let bake_options = BakeOptions { exponents: vec![1.0, 1.0, 6.0, 1.0], ..BakeOptions::default() };
        if self.options.reference() {
            // The view writes only the texels no earlier view wrote
            // (generate_texture_pbr_3d.py:460-483 back-projects its new region alone).
            let baked = bake(self.state_atlas, &bake_views[k..], &bake_options);
            let mut targets: Vec<&mut Image> = vec![&mut st.state.albedo, &mut st.state.rm, &mut st.state.bump, &mut st.coarse_uv];
            for (i, seen) in baked.known_mask().into_iter().enumerate() {
                if seen && !st.known_uv[i] {
                    for (t, m) in targets.iter_mut().zip(&baked.maps) {
                        t.pixels[i] = m.pixels[i];
                    }
                    st.known_uv[i] = true;
                }
            }
        } else {
            // Bake every view so far into the state: later views see all earlier materials.
            let baked = bake(self.state_atlas, &bake_views, &bake_options);
            st.known_uv = baked.known_mask();
            let mut it = baked.maps.into_iter();
            let white = [1.0f32; 4];
            let mut next = || it.next().unwrap_or_else(|| Image::new(state_size, state_size, white));
            st.state = MaterialMaps { albedo: next(), rm: next(), bump: next() };
            st.coarse_uv = next();
        }
    }
}

/// The progressive state an update pass rewrites.
struct UpdatePass<'a> {
    state: &'a mut MaterialMaps,
    coarse_uv: &'a mut Image,
    known_uv: &'a [bool],
}

impl Progressive<'_> {
    /// The reference's update pass for view `k` (scripts/generate_texture_pbr_3d.py:556-639),
    /// when its update region is over [`preset::UPDATE_MIN_SHARE`] of the object: the view is
    /// re-rendered from the state, its update region (and background, dilated) re-textured by
    /// SDEdit at [`preset::UPDATE_STRENGTH`], the result estimated again with the first pass's
    /// masks, and the update texels rewritten — albedo half and half with what was there,
    /// roughness-metallic, bump and the coarse texture replaced. The view's estimate becomes
    /// the new one. Returns the update region's pixels (0: no pass).
    #[allow(clippy::too_many_arguments)]
    fn update(
        &self,
        k: usize,
        texturer: &dyn CoarseTexturer,
        view: &mut ViewInputs,
        regions: &matany_texture::RegionMasks,
        update_uv: &[bool],
        pass: &mut UpdatePass<'_>,
        output: &mut MaterialMaps,
        coarse_steps: usize,
        rng: &mut Rng,
    ) -> Result<usize, PipelineError> {
        let size = self.estimator.view_size();
        let covered: Vec<bool> = view.mask.iter().map(|&m| m > 0.0).collect();
        let update_n = regions.update.iter().filter(|&&u| u).count();
        let all_n = covered.iter().filter(|&&c| c).count();
        if update_n == 0 || update_n as f32 <= preset::UPDATE_MIN_SHARE * all_n as f32 {
            return Ok(0);
        }
        let white = [1.0f32; 4];
        let (mut projected, _) = project(&[&pass.state.albedo, &pass.state.rm, &pass.state.bump, &*pass.coarse_uv], pass.known_uv, &view.g, white);
        let current = projected.pop().unwrap_or_else(|| Image::new(size, size, white));
        let generate: Vec<bool> = (0..view.g.len()).map(|i| regions.update[i] || !covered[i]).collect();
        let keep: Vec<f32> =
            dilate(&generate, size, size, preset::UNKNOWN_DILATE.0, preset::UNKNOWN_DILATE.1).iter().map(|&g| if g { 0.0 } else { 1.0 }).collect();
        let prompt = reference_view_prompt(&self.options.views[k], &self.options.prompt);
        let cv = CoarseView {
            gbuffer: &view.g,
            known: &current,
            keep: &keep,
            prompt: &prompt,
            negative: preset::N_PROMPT,
            sampling: CoarseSampling::Reference { strength: preset::UPDATE_STRENGTH },
        };
        let mut tex_rng = Rng::child(rng.next_u64(), 0xD0 + k as u64);
        let diffused = texturer.texture(&cv, coarse_steps, &mut tex_rng)?;
        view.image = on_white(&diffused, &view.mask);
        // The first pass's masks: 1 − new blended and trusted.
        let blend: Vec<f32> = blend_mask(&regions.new, size, size).iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
        let confidence: Vec<f32> = regions.new.iter().map(|&b| if b { 0.0 } else { 1.0 }).collect();
        let known_maps = MaterialMaps { albedo: projected[0].clone(), rm: projected[1].clone(), bump: projected[2].clone() };
        let cond = ViewCondition {
            image: &view.image,
            normal: &view.normal,
            confidence: &confidence,
            known: Some((&known_maps, &blend)),
            prompt: &self.options.prompt,
            from_prompt: false,
        };
        let mut view_rng = Rng::child(rng.next_u64(), 0x100 + k as u64);
        *output = self.estimator.estimate(&cond, self.steps, &mut view_rng)?;
        let images = [&output.albedo, &output.rm, &output.bump, &view.image];
        let baked = bake(
            self.state_atlas,
            &[BakeView { gbuffer: &view.g, images: &images }],
            &BakeOptions { exponents: vec![1.0, 1.0, 6.0, 1.0], ..BakeOptions::default() },
        );
        let baked_known = baked.known_mask();
        for i in 0..update_uv.len() {
            if !(update_uv[i] && baked_known[i]) {
                continue;
            }
            let old = pass.state.albedo.pixels[i];
            let new = baked.maps[0].pixels[i];
            pass.state.albedo.pixels[i] = if pass.known_uv[i] { std::array::from_fn(|c| 0.5 * (old[c] + new[c])) } else { new };
            pass.state.rm.pixels[i] = baked.maps[1].pixels[i];
            pass.state.bump.pixels[i] = baked.maps[2].pixels[i];
            pass.coarse_uv.pixels[i] = baked.maps[3].pixels[i];
        }
        Ok(update_n)
    }
}

/// A view's colours over white outside the object (its coverage `mask`), in 8-bit steps.
fn on_white(img: &Image, mask: &[f32]) -> Image {
    let mut out = img.clone();
    for (i, p) in out.pixels.iter_mut().enumerate() {
        let m = mask[i];
        *p = [q8(p[0] * m + (1.0 - m)), q8(p[1] * m + (1.0 - m)), q8(p[2] * m + (1.0 - m)), 1.0];
    }
    out
}

/// The atlas texels whose point view `g` sees (at a usable angle) on a pixel of `pixels`.
fn texels_hit(atlas: &UvAtlas, g: &GBuffer, pixels: &[bool]) -> Vec<bool> {
    let w = g.width as usize;
    (0..atlas.len())
        .into_par_iter()
        .map(|i| {
            atlas.in_chart(i)
                && visibility_above(g, atlas.triangle[i], atlas.position[i], atlas.normal[i], 2.5, 0.1)
                    .is_some_and(|(px, _)| pixels[px[1] as usize * w + px[0] as usize])
        })
        .collect()
}

/// scripts/generate_texture_pbr_3d.py:498-520: `albedo` blurred (σ [`preset::ALBEDO_EDGE_SIGMA`])
/// on the edges of `region` (Pillow's FIND_EDGES of a binary mask: its texels with a
/// neighbour outside it), grown by 4 × MaxFilter(5), within `within`.
fn blur_edges(albedo: &mut Image, region: &[bool], within: &[bool]) {
    let s = albedo.width as usize;
    let edge: Vec<bool> = (0..region.len())
        .map(|i| {
            let (x, y) = ((i % s) as i64, (i / s) as i64);
            region[i]
                && (-1..=1)
                    .flat_map(|dy| (-1..=1).map(move |dx| (x + dx, y + dy)))
                    .any(|(nx, ny)| nx >= 0 && ny >= 0 && nx < s as i64 && ny < s as i64 && !region[ny as usize * s + nx as usize])
        })
        .collect();
    let edge = dilate(&edge, s as u32, s as u32, preset::EDGE_DILATE.0, preset::EDGE_DILATE.1);
    if !edge.iter().zip(within).any(|(&e, &w)| e && w) {
        return;
    }
    let src = image::Rgba32FImage::from_fn(albedo.width, albedo.height, |x, y| image::Rgba(albedo.get(x, y)));
    let blurred = image::imageops::blur(&src, preset::ALBEDO_EDGE_SIGMA);
    for (i, p) in albedo.pixels.iter_mut().enumerate() {
        if edge[i] && within[i] {
            *p = blurred.get_pixel((i % s) as u32, (i / s) as u32).0;
        }
    }
}

/// UV refinement: the refiner sees the whole atlas (coarse maps + CCM) at `refine_size` and
/// fills the chart texels no view saw; with `correct_seen` its change is added to seen texels
/// too. `maps` are albedo, rm, bump (and the input image) at the atlas size.
#[allow(clippy::too_many_arguments)]
fn refine_into(
    mesh: &Mesh,
    refiner: &dyn UvRefiner,
    options: &PaintOptions,
    maps: &mut [Image],
    known: &mut [bool],
    chart: &[bool],
    correct_seen: bool,
    rng: &mut Rng,
) -> Result<(), PipelineError> {
    let uv_size = maps[0].width;
    let r = options.refine_size.div_ceil(8) * 8;
    let r_atlas = UvAtlas::new(mesh, r);
    let ccm = r_atlas.ccm(5);
    let coarse_values = resample(&[&maps[0], &maps[1], &maps[2]], known, r);
    let defaults = [[1.0, 1.0, 1.0, 1.0], [1.0, 1.0, 0.0, 1.0], [0.5, 0.5, 1.0, 1.0]];
    let mut coarse = [0, 1, 2].map(|_| Image::new(r, r, [0.0, 0.0, 0.0, 1.0]));
    let mut coarse_known = vec![false; (r * r) as usize];
    for i in 0..(r * r) as usize {
        match (&coarse_values[i], r_atlas.in_chart(i)) {
            (Some(v), _) => {
                for c in 0..3 {
                    coarse[c].pixels[i] = v[c];
                }
                coarse_known[i] = true;
            }
            // Outside charts the training data holds each map's neutral value.
            (None, false) => {
                for c in 0..3 {
                    coarse[c].pixels[i] = defaults[c];
                }
            }
            (None, true) => {}
        }
    }
    let [ca, cr, cb] = coarse;
    let coarse = MaterialMaps { albedo: ca, rm: cr, bump: cb };
    let refined = refiner.refine(&coarse, &ccm, options.refine_steps, rng)?;
    let all = vec![true; (r * r) as usize];
    let refined_arr = refined.as_array();
    let coarse_arr = coarse.as_array();
    let updates: Vec<Option<[[f32; 4]; 3]>> = (0..known.len())
        .into_par_iter()
        .map(|i| {
            if !chart[i] || (known[i] && !correct_seen) {
                return None;
            }
            let uv = [((i as u32 % uv_size) as f32 + 0.5) / uv_size as f32, ((i as u32 / uv_size) as f32 + 0.5) / uv_size as f32];
            let mut out = [[0.0f32; 4]; 3];
            for c in 0..3 {
                let rv = sample_uv(refined_arr[c], &all, uv)?;
                // Seen texels: the estimate plus the refiner's change at its resolution.
                out[c] = match (known[i], sample_uv(coarse_arr[c], &coarse_known, uv)) {
                    (true, Some(cv)) => std::array::from_fn(|k| if k == 3 { 1.0 } else { (maps[c].pixels[i][k] + rv[k] - cv[k]).clamp(0.0, 1.0) }),
                    _ => [rv[0], rv[1], rv[2], 1.0],
                };
            }
            Some(out)
        })
        .collect();
    for (i, u) in updates.into_iter().enumerate() {
        if let Some(u) = u {
            for c in 0..3 {
                maps[c].pixels[i] = u[c];
            }
            known[i] = true;
        }
    }
    Ok(())
}

/// The reference's UV refinement (scripts/generate_texture_pbr_3d.py:712-726 and
/// lib/projection_helper.py:807-810): every texel no view saw enters the refiner white in
/// all three maps, and the refined maps are the result on the charts grown by
/// [`preset::REFINED_GROW`] texels; the fill that follows extends them beyond.
fn refine_everywhere(
    mesh: &Mesh,
    refiner: &dyn UvRefiner,
    options: &PaintOptions,
    maps: &mut [Image],
    known: &mut [bool],
    chart: &[bool],
    rng: &mut Rng,
) -> Result<(), PipelineError> {
    let uv_size = maps[0].width;
    let r = options.refine_size.div_ceil(8) * 8;
    let r_atlas = UvAtlas::new(mesh, r);
    let ccm = r_atlas.ccm(5);
    let values = resample(&[&maps[0], &maps[1], &maps[2]], known, r);
    let mut coarse = [0, 1, 2].map(|_| Image::new(r, r, preset::REFINER_HOLE));
    for (i, v) in values.iter().enumerate() {
        // A texel is a hole when the bake gave its nearest output texel no weight.
        let uv = [((i as u32 % r) as f32 + 0.5) / r as f32, ((i as u32 / r) as f32 + 0.5) / r as f32];
        if let (Some(v), true) = (v, matany_texture::project::known_at(known, uv_size, uv)) {
            for c in 0..3 {
                coarse[c].pixels[i] = v[c];
            }
        }
    }
    let [albedo, rm, bump] = coarse;
    let refined = refiner.refine(&MaterialMaps { albedo, rm, bump }, &ccm, options.refine_steps, rng)?;
    let grown = dilate(chart, uv_size, uv_size, 3, preset::REFINED_GROW);
    let all = vec![true; (r * r) as usize];
    let refined = refined.as_array();
    let values: Vec<Option<[[f32; 4]; 3]>> = (0..known.len())
        .into_par_iter()
        .map(|i| {
            let uv = [((i as u32 % uv_size) as f32 + 0.5) / uv_size as f32, ((i as u32 / uv_size) as f32 + 0.5) / uv_size as f32];
            grown[i].then(|| [0, 1, 2].map(|c| sample_uv(refined[c], &all, uv).map_or([1.0; 4], |v| [v[0], v[1], v[2], 1.0])))
        })
        .collect();
    for (i, v) in values.into_iter().enumerate() {
        known[i] = v.is_some();
        if let Some(v) = v {
            for c in 0..3 {
                maps[c].pixels[i] = v[c];
            }
        }
    }
    Ok(())
}

/// The base colour (factors, texture and vertex colours; linear) at every chart texel.
fn base_colors(atlas: &UvAtlas, materials: &Materials<'_>) -> Vec<Option<[f32; 3]>> {
    (0..atlas.len())
        .into_par_iter()
        .map(|i| atlas.in_chart(i).then(|| materials.surface(atlas.triangle[i], atlas.bary[i], atlas.normal[i]).base_color))
        .collect()
}

/// The input's albedo as the output's: when the mesh keeps its UVs and every triangle's
/// base colour is one texture on UV0 with a white factor and no vertex colours, that texture
/// itself (every texel exact, at its own resolution); otherwise the base colour sampled at
/// each chart texel of the atlas, padded and filled as the other maps. None when the mesh has
/// no base colour to keep.
fn kept_albedo(mesh: &Mesh, same_uvs: bool, atlas: &UvAtlas, materials: &Materials<'_>, padding: u32) -> Option<Image> {
    if same_uvs && let Some(img) = kept_albedo_texture(mesh) {
        return Some(img);
    }
    let base = base_colors(atlas, materials);
    let size = atlas.size;
    let mut img = Image::new(size, size, [1.0; 4]);
    let mut known = vec![false; atlas.len()];
    for (i, c) in base.iter().enumerate() {
        if let Some(c) = c {
            img.pixels[i] =
                [0, 1, 2].map(|k| color::linear_to_srgb(c[k].clamp(0.0, 1.0))).into_iter().chain([1.0]).collect::<Vec<_>>().try_into().unwrap_or([1.0; 4]);
            known[i] = true;
        }
    }
    if !known.iter().any(|&k| k) {
        return None;
    }
    fill_all_maps(&mut [&mut img], &mut known, atlas, padding);
    for p in &mut img.pixels {
        p[3] = 1.0;
    }
    Some(img)
}

/// The one base-colour texture every triangle uses on UV0 with a white factor and no vertex
/// colours; None when the base colour is anything else.
fn kept_albedo_source(mesh: &Mesh) -> Option<&matany_mesh::Texture> {
    let first = mesh.materials.first()?.base_color_texture;
    let one_texture = mesh.colors.is_empty()
        && first.is_some_and(|r| r.tex_coord == 0)
        && mesh
            .material_ids
            .iter()
            .all(|&m| mesh.materials.get(m as usize).is_some_and(|mat| mat.base_color_texture == first && mat.base_color_factor[..3] == [1.0, 1.0, 1.0]));
    mesh.textures.get(first.filter(|_| one_texture)?.texture)
}

/// [`kept_albedo_source`]'s texture as an image (every texel exact).
fn kept_albedo_texture(mesh: &Mesh) -> Option<Image> {
    let rgba = kept_albedo_source(mesh)?.image.to_rgba8();
    let mut img = Image::new(rgba.width(), rgba.height(), [0.0; 4]);
    img.pixels.par_iter_mut().zip(rgba.as_raw().par_chunks(4)).for_each(|(p, q)| *p = [q[0] as f32 / 255.0, q[1] as f32 / 255.0, q[2] as f32 / 255.0, 1.0]);
    Some(img)
}

/// `mesh` with its own materials and base colours, their roughness and metallic the prior's
/// constants and no metallic-roughness, normal or occlusion map (the maps a painter replaces).
pub fn with_prior(mesh: &Mesh, prior: &Shrinkage) -> Mesh {
    let mut out = mesh.clone();
    without_replaced_maps(&mut out);
    for m in &mut out.materials {
        m.roughness_factor = prior.prior_roughness;
        m.metallic_factor = prior.prior_metallic;
    }
    out
}

/// Takes the maps a painter replaces — metallic-roughness, normal, occlusion, and the
/// tangents of the normal map — off `mesh`'s materials, and the textures no material uses
/// any more (a validator flags unused ones) out of it.
fn without_replaced_maps(mesh: &mut Mesh) {
    for m in &mut mesh.materials {
        m.metallic_roughness_texture = None;
        m.normal_texture = None;
        m.occlusion_texture = None;
    }
    mesh.tangents.clear();
    let used = mesh.used_textures();
    let remap: std::collections::HashMap<usize, usize> = used.iter().enumerate().map(|(new, &old)| (old, new)).collect();
    mesh.textures = used.iter().map(|&t| mesh.textures[t].clone()).collect();
    for m in &mut mesh.materials {
        for r in [&mut m.base_color_texture, &mut m.emissive_texture].into_iter().flatten() {
            r.texture = remap[&r.texture];
        }
    }
}

/// The estimated maps as glTF textures: metallic-roughness (G roughness, B metallic) and the
/// normal map, None when it is flat — its 8-bit texels (128, 128, 255) would tilt every
/// normal by 0.2°, and no map is what flat means.
fn map_textures(rm: &Image, bump: &Image) -> (matany_mesh::Texture, Option<matany_mesh::Texture>) {
    let mut gltf_mr = rm.clone();
    for p in &mut gltf_mr.pixels {
        p[0] = 0.0;
    }
    let flat = bump.pixels.iter().all(|p| (p[0] - 0.5).abs() < 1e-6 && (p[1] - 0.5).abs() < 1e-6 && (p[2] - 1.0).abs() < 1e-6);
    (rgb_texture("metallicRoughness", gltf_mr.to_rgba8(false)), (!flat).then(|| rgb_texture("normal", bump.to_rgba8(false))))
}

fn rgb_texture(name: &str, img: image::RgbaImage) -> matany_mesh::Texture {
    matany_mesh::Texture {
        name: name.into(),
        image: std::sync::Arc::new(image::DynamicImage::ImageRgb8(image::DynamicImage::ImageRgba8(img).to_rgb8())),
        source: None,
    }
}

/// An albedo input with estimated maps: the input's own materials and base colours — every
/// texel as given, alpha included, on its own UVs — with the estimated maps on the atlas.
/// `atlas_mesh` is `given` with UV0 the atlas;
/// `sources` names the vertex of `given` each of its vertices copies (None: no unwrap, the
/// same vertices, and the atlas is the input's own UV0). After an unwrap the UV sets the kept
/// textures read come first, numbered from 0, and the atlas follows: TEXCOORD_1 for the
/// usual one-set input, as engines that read two sets expect.
pub fn with_maps_beside_given(given: &Mesh, atlas_mesh: &Mesh, sources: Option<&[u32]>, rm: &Image, bump: &Image) -> Mesh {
    let mut out = atlas_mesh.clone();
    out.textures = given.textures.clone();
    out.materials = given.materials.clone();
    out.material_ids = given.material_ids.clone();
    without_replaced_maps(&mut out);
    let atlas_set = match sources {
        // `atlas_mesh` is `given` itself, its own UV sets and colours.
        None => 0,
        Some(s) => {
            let used: std::collections::BTreeSet<u32> = out.materials.iter().flat_map(|m| m.texture_slots().map(|(_, r)| r.tex_coord)).collect();
            let renumber: std::collections::HashMap<u32, u32> = used.iter().enumerate().map(|(new, &old)| (old, new as u32)).collect();
            for m in &mut out.materials {
                for r in [&mut m.base_color_texture, &mut m.emissive_texture].into_iter().flatten() {
                    r.tex_coord = renumber[&r.tex_coord];
                }
            }
            out.uv_sets = used.iter().map(|&k| s.iter().map(|&i| given.uv_sets[k as usize][i as usize]).collect()).collect();
            out.uv_sets.extend(atlas_mesh.uv_sets.first().cloned());
            out.colors = if given.colors.is_empty() { Vec::new() } else { s.iter().map(|&i| given.colors[i as usize]).collect() };
            out.uv_sets.len().saturating_sub(1) as u32
        }
    };
    let (mr, normal) = map_textures(rm, bump);
    let at = |k: usize| Some(matany_mesh::TextureRef { texture: k, tex_coord: atlas_set });
    let (mr_at, normal_at) = (out.textures.len(), out.textures.len() + 1);
    let has_normal = normal.is_some();
    out.textures.extend(std::iter::once(mr).chain(normal));
    for m in &mut out.materials {
        m.metallic_roughness_texture = at(mr_at);
        (m.metallic_factor, m.roughness_factor) = (1.0, 1.0);
        m.normal_texture = if has_normal { at(normal_at) } else { None };
        m.normal_scale = 1.0;
    }
    out
}

/// `mesh` with its materials replaced by one that uses the maps (glTF packing for
/// metallic-roughness; MikkTSpace tangents are made at export).
pub fn with_maps(mesh: &Mesh, albedo: &Image, rm: &Image, bump: &Image) -> Mesh {
    let (mr, normal) = map_textures(rm, bump);
    let flat = normal.is_none();
    let mut out = mesh.clone();
    out.textures = std::iter::once(rgb_texture("albedo", albedo.to_rgba8(false))).chain(std::iter::once(mr)).chain(normal).collect();
    // Every material slot stays, by name and sidedness, on the same triangles: engines and
    // scripts look parts up by material name. They all read the one atlas.
    let painted = |name: &str, double_sided: bool| matany_mesh::Material {
        name: if name.is_empty() { "matany".into() } else { name.into() },
        base_color_factor: [1.0; 4],
        base_color_texture: Some(matany_mesh::TextureRef::uv0(0)),
        metallic_factor: 1.0,
        roughness_factor: 1.0,
        metallic_roughness_texture: Some(matany_mesh::TextureRef::uv0(1)),
        normal_texture: (!flat).then(|| matany_mesh::TextureRef::uv0(2)),
        double_sided,
        ..matany_mesh::Material::default()
    };
    out.materials = mesh.materials.iter().map(|m| painted(&m.name, m.double_sided)).collect();
    if out.materials.is_empty() || out.material_ids.len() != out.triangles.len() {
        out.materials = vec![painted("", false)];
        out.material_ids = vec![0; out.triangles.len()];
    }
    out.colors.clear();
    out.tangents.clear();
    out.uv_sets.truncate(1);
    out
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
