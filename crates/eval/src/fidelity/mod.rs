//! Real-asset fidelity: what a user gets from `paint` on real meshes. Each asset with known
//! maps is turned into the inputs users have ([`variants`]: albedo-only, a scan with light
//! baked in on its own UVs, either of them in vertex colours, texture-less with a prompt),
//! painted with the options `paint` runs with, and the painted maps, the ground truth and the input are rendered unlit from
//! the reference views. Per map, the RMSE over covered pixels (display-encoded values in
//! [0, 1]) stands beside the *constants* baseline — the input as it is: its texture as
//! albedo (sRGB grey 0.5 for texture-less input), roughness 0.5, metallic 0, flat normal —
//! with the input-kind detection, the colour noise of the painted albedo against the
//! input's, and for texture-less input the CIELAB distance of the mean colour.

pub mod metrics;
pub mod variants;

use std::time::Instant;

use matany_mesh::Mesh;
use matany_mesh::rng::Rng;
use matany_pipeline::procedural::ProceduralOptions;
use matany_pipeline::{InputKind, MaterialEstimator, PaintOptions, PipelineError, Silent, UvRefiner, paint};
use matany_render::camera::{REFERENCE_DISTANCE, View, reference_fov};
use matany_render::env::Environment;
use matany_render::image::contact_sheet;
use matany_render::math::{Vec3, normalize};
use matany_render::{Camera, Image, Materials};

pub use metrics::{ChromaNoise, MapView, Sample};
pub use variants::{ScanLight, Variant};

use metrics::{CHANNELS, lab, normal_error, relit_view, squared_errors};

/// Settings for [`evaluate_asset`].
#[derive(Clone, Debug)]
pub struct FidelityOptions {
    /// Views the maps are compared from (the reference's 10 objaverse views).
    pub views: Vec<View>,
    /// Their size in pixels.
    pub size: u32,
    /// How `paint` runs.
    pub paint: PaintOptions,
    /// Environments a scan's light comes from (one per asset, chosen from the seed).
    pub environments: Vec<Environment>,
    /// The variants to make of every asset.
    pub variants: Vec<Variant>,
    /// Seed of the scan lights.
    pub seed: u64,
    /// The environment the relit error is measured under: one that neither the models nor
    /// the scan variants' light saw.
    pub relit: Option<Environment>,
}

/// An asset to evaluate on.
pub struct Asset {
    /// Its name in tables.
    pub name: String,
    /// The mesh, normalized, with its ground-truth materials.
    pub mesh: Mesh,
    /// What a user would type for it (texture-less variant).
    pub prompt: String,
}

/// The result of one variant of one asset.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Outcome {
    /// Asset name.
    pub asset: String,
    /// Which input.
    pub variant: Variant,
    /// The kind the variant is.
    pub expected_kind: InputKind,
    /// The kind `paint` detected.
    pub detected_kind: InputKind,
    /// Why.
    pub detection_reason: String,
    /// R² of the light fit behind the detection, when one was made, and its directional part.
    pub lighting_r2: Option<f32>,
    /// See `lighting_r2`.
    pub directional_r2: Option<f32>,
    /// What it explains beyond the light's even part (`Detection::beyond_even_r2`).
    #[serde(default)]
    pub beyond_even_r2: Option<f32>,
    /// RMSE per map (albedo, roughness, metallic, bump) of the painted maps.
    pub painted: [f64; 4],
    /// The same for the constants baseline.
    pub constants: [f64; 4],
    /// RMSE of the relit views (display values under the held-out environment): painted,
    /// constants. NaN when no relit environment was given (0 in JSON written before it).
    #[serde(default)]
    pub relit: [f64; 2],
    /// High-frequency chroma (RMS of a*, b* minus their 9×9 mean) of the input's albedo
    /// and of the painted albedo, over the views.
    pub chroma_input: f64,
    /// See `chroma_input`.
    pub chroma_painted: f64,
    /// The same for the ground-truth albedo (a de-lit scan is brighter than its lit input,
    /// and a*, b* grow with lightness: the truth is what "no new colour noise" compares to).
    pub chroma_truth: f64,
    /// CIELAB ΔE of the mean albedo colour to the truth's: painted, constants.
    pub mean_color_delta_e: [f64; 2],
    /// Covered pixels compared.
    pub pixels: u64,
    /// Per-pixel means relating the painted maps to the truth, for fitting a shrinkage.
    pub moments: Moments,
    /// Texture-less input: per library material, the truth under it beside what was painted.
    #[serde(default)]
    pub materials: Vec<MaterialStats>,
    /// Seconds per paint stage.
    pub timings: Vec<(String, f64)>,
}

/// Errors of the evaluation.
#[derive(Debug, thiserror::Error)]
pub enum FidelityError {
    /// Painting failed.
    #[error("{asset} ({variant}): {source}")]
    Paint {
        /// Asset name.
        asset: String,
        /// Variant name.
        variant: &'static str,
        /// Why.
        #[source]
        source: Box<PipelineError>,
    },
    /// A setting cannot be used.
    #[error("{0}")]
    Invalid(String),
}

impl FidelityError {
    /// Whether what the user gave is at fault (the asset's mesh, a setting): exit 2.
    pub fn is_bad_input(&self) -> bool {
        match self {
            FidelityError::Paint { source, .. } => source.is_bad_input(),
            FidelityError::Invalid(_) => true,
        }
    }
}

/// A stable 64-bit hash of a name (FNV-1a), so that an asset's scan light does not depend
/// on which other assets are evaluated with it.
fn name_hash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// The scan light of `asset`: an environment from `environments`, turned at random, and a
/// key light 20–65° above the horizon from any side; key share 0.45–0.75 and exposure
/// 0.8–1.2 so that no single brightness is built into what the evaluation rewards.
pub fn scan_light(asset: &str, environments: &[Environment], seed: u64) -> Option<ScanLight> {
    let mut rng = Rng::child(seed, name_hash(asset));
    let (environment, toward_key) = environment_and_direction(&mut rng, environments, (20.0, 65.0))?;
    Some(ScanLight { environment, toward_key, key_share: rng.range(0.45, 0.75), exposure: rng.range(0.8, 1.2) })
}

/// One of `environments`, turned about +Y at random, and a direction from any side at an
/// elevation in `degrees` above the horizon (None without environments).
fn environment_and_direction(rng: &mut Rng, environments: &[Environment], degrees: (f32, f32)) -> Option<(Environment, Vec3)> {
    let mut environment = environments.get(rng.below(environments.len()))?.clone();
    environment.rotation = rng.range(0.0, std::f32::consts::TAU);
    let azim = rng.range(0.0, std::f32::consts::TAU);
    let elev = rng.range(degrees.0, degrees.1).to_radians();
    Some((environment, normalize([elev.cos() * azim.sin(), elev.sin(), elev.cos() * azim.cos()])))
}

/// The traced scan light of `asset`: an environment from `environments` turned at random, a
/// sun 10–70° above the horizon sharing 30–80 % of the open light, a colour cast of up to
/// ±15 % between red and blue, an exposure of ×0.5 to ×2 (log-uniform). Drawn apart from
/// [`scan_light`]'s stream.
pub fn traced_light(asset: &str, environments: &[Environment], seed: u64) -> Option<variants::TracedLight> {
    let mut rng = Rng::child(seed ^ 0x7261_6365_6421, name_hash(asset));
    let (environment, toward_sun) = environment_and_direction(&mut rng, environments, (10.0, 70.0))?;
    let warm = rng.range(-0.15, 0.15);
    Some(variants::TracedLight {
        environment,
        toward_sun,
        sun_share: rng.range(0.3, 0.8),
        cast: [1.0 + warm, 1.0, 1.0 - warm],
        exposure: 2f32.powf(rng.range(-1.0, 1.0)),
    })
}

/// The default environment of the relit error: an overcast sky (brighter toward the zenith,
/// a dim brown ground) with a soft low sun — unlike the preview environments, the scans'
/// built-in light and the training renders, so that no model or threshold saw it.
pub fn relit_environment() -> Result<Environment, matany_render::RenderError> {
    let (w, h) = (256u32, 128u32);
    let sun = normalize([-0.55, 0.35, -0.75]);
    let texels = (0..w * h)
        .map(|i| {
            let d = matany_render::env::uv_to_direction(((i % w) as f32 + 0.5) / w as f32, ((i / w) as f32 + 0.5) / h as f32);
            if d[1] < 0.0 {
                return [0.16, 0.13, 0.1];
            }
            let cos = matany_render::math::dot(d, sun).clamp(-1.0, 1.0);
            let glow = 6.0 * ((cos - 0.96) / 0.04).max(0.0).powi(2);
            let sky = 0.55 + 0.45 * d[1];
            [sky * 0.95 + glow, sky * 0.97 + glow * 0.9, sky + glow * 0.75]
        })
        .collect();
    Ok(Environment::from_map(matany_render::env::EquirectMap::new(w, h, texels)?, 1.0))
}

/// The input mesh of `variant`, and the kind it is.
pub fn make_variant(asset: &Asset, variant: Variant, opts: &FidelityOptions) -> Result<(Mesh, InputKind), FidelityError> {
    Ok(match variant {
        Variant::AlbedoOnly | Variant::AlbedoPrompt => (variants::albedo_only(&asset.mesh), InputKind::Albedo),
        Variant::Scan | Variant::VertexScan => {
            let light = scan_light(&asset.name, &opts.environments, opts.seed)
                .ok_or_else(|| FidelityError::Invalid("scan variants need at least one environment".into()))?;
            let scan = variants::scan(&asset.mesh, &light);
            (if variant == Variant::VertexScan { variants::into_vertex_colours(&scan) } else { scan }, InputKind::Scanned)
        }
        Variant::ScanTraced | Variant::VertexScanTraced => {
            let light = traced_light(&asset.name, &opts.environments, opts.seed)
                .ok_or_else(|| FidelityError::Invalid("scan variants need at least one environment".into()))?;
            let scan = variants::traced_scan(&asset.mesh, &light);
            (if variant == Variant::VertexScanTraced { variants::into_vertex_colours(&scan) } else { scan }, InputKind::Scanned)
        }
        Variant::VertexAlbedo => (variants::into_vertex_colours(&variants::albedo_only(&asset.mesh)), InputKind::Albedo),
        Variant::TextureLess => (variants::texture_less(&asset.mesh), InputKind::TextureLess),
    })
}

/// Means over covered pixels that relate estimates p to truths t for a least-squares
/// shrinkage t ≈ prior + λ (p − prior): roughness and metallic as [p, t, p², p t, t²]; the
/// normal map as its tilt d = n − n_geometric, [|d_p|², d_p·d_t, |d_t|²].
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Moments {
    /// Roughness: mean p, t, p², p t, t².
    pub roughness: [f64; 5],
    /// Metallic: the same.
    pub metallic: [f64; 5],
    /// Normal tilt: mean |d_p|², d_p·d_t, |d_t|².
    pub bump: [f64; 3],
    /// Metallic: the joint distribution of (estimate, truth) over 16 × 16 bins, row = the
    /// estimate's bin, as fractions of the pixels.
    #[serde(default)]
    pub metallic_joint: Vec<f64>,
}

/// Bins per axis of [`Moments::metallic_joint`].
pub const JOINT_BINS: usize = 16;

impl Moments {
    fn add(&mut self, p: &Sample, t: &Sample) {
        let scalar = |m: &mut [f64; 5], p: f32, t: f32| {
            let (p, t) = (p as f64, t as f64);
            for (k, v) in [p, t, p * p, p * t, t * t].into_iter().enumerate() {
                m[k] += v;
            }
        };
        scalar(&mut self.roughness, p.roughness, t.roughness);
        scalar(&mut self.metallic, p.metallic, t.metallic);
        let dp: [f64; 3] = std::array::from_fn(|k| (p.normal[k] - t.geometric_normal[k]) as f64);
        let dt: [f64; 3] = std::array::from_fn(|k| (t.normal[k] - t.geometric_normal[k]) as f64);
        let dot = |a: &[f64; 3], b: &[f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        for (k, v) in [dot(&dp, &dp), dot(&dp, &dt), dot(&dt, &dt)].into_iter().enumerate() {
            self.bump[k] += v;
        }
        if self.metallic_joint.is_empty() {
            self.metallic_joint = vec![0.0; JOINT_BINS * JOINT_BINS];
        }
        let bin = |v: f32| ((v.clamp(0.0, 1.0) * JOINT_BINS as f32) as usize).min(JOINT_BINS - 1);
        self.metallic_joint[bin(p.metallic) * JOINT_BINS + bin(t.metallic)] += 1.0;
    }

    fn scaled(mut self, n: u64) -> Moments {
        let s = 1.0 / n.max(1) as f64;
        self.roughness.iter_mut().chain(self.metallic.iter_mut()).chain(self.bump.iter_mut()).chain(self.metallic_joint.iter_mut()).for_each(|v| *v *= s);
        self
    }
}

/// The shrinkage that minimises the squared error over `outcomes` (each asset weighing the
/// same): roughness by a free linear fit t ≈ a + λ p (prior a / (1 − λ)), metallic and the
/// normal tilt through a prior of 0 and flat, each λ clamped to [0, 1].
pub fn fit_shrinkage(outcomes: &[Outcome]) -> matany_pipeline::Shrinkage {
    let n = outcomes.len().max(1) as f64;
    let mean = |f: &dyn Fn(&Moments) -> f64| outcomes.iter().map(|o| f(&o.moments)).sum::<f64>() / n;
    let r: [f64; 5] = std::array::from_fn(|k| mean(&|m| m.roughness[k]));
    let m: [f64; 5] = std::array::from_fn(|k| mean(&|m| m.metallic[k]));
    let b: [f64; 3] = std::array::from_fn(|k| mean(&|m| m.bump[k]));
    let var_p = r[2] - r[0] * r[0];
    let cov = r[3] - r[0] * r[1];
    let lambda_r = if var_p > 1e-9 { (cov / var_p).clamp(0.0, 1.0) } else { 0.0 };
    // With λ fixed, the best prior makes the mean right: a = t̄ − λ p̄ = (1 − λ) prior.
    let prior_r = if lambda_r < 0.999 { (r[1] - lambda_r * r[0]) / (1.0 - lambda_r) } else { 0.5 };
    let _ = m;
    let (lambda_m, tau) = fit_metal_threshold(outcomes);
    let lambda_b = if b[0] > 1e-9 { (b[1] / b[0]).clamp(0.0, 1.0) } else { 0.0 };
    matany_pipeline::Shrinkage {
        prior_roughness: prior_r.clamp(0.0, 1.0) as f32,
        prior_metallic: 0.0,
        roughness: lambda_r as f32,
        metallic: lambda_m,
        metallic_threshold: tau,
        bump: lambda_b as f32,
    }
}

/// (λ, τ) of metallic m = λ·max(0, p − τ)/(1 − τ) with the least squared error over the
/// assets' joint (estimate, truth) histograms (each asset weighing the same): τ from a
/// grid, λ by least squares for each τ, clamped to [0, 1].
fn fit_metal_threshold(outcomes: &[Outcome]) -> (f32, f32) {
    let n = outcomes.len().max(1) as f64;
    let centre = |k: usize| (k as f64 + 0.5) / JOINT_BINS as f64;
    let mut best = (f64::INFINITY, 0.0f32, 0.0f32);
    for step in 0..=14 {
        let tau = 0.05 * step as f64;
        // Σ w g t and Σ w g², g = max(0, p − τ)/(1 − τ).
        let (mut gt, mut gg, mut tt) = (0.0, 0.0, 0.0);
        for o in outcomes {
            for (i, w) in o.moments.metallic_joint.iter().enumerate() {
                let (p, t) = (centre(i / JOINT_BINS), centre(i % JOINT_BINS));
                let g = (p - tau).max(0.0) / (1.0 - tau);
                gt += w * g * t / n;
                gg += w * g * g / n;
                tt += w * t * t / n;
            }
        }
        let lambda = if gg > 1e-12 { (gt / gg).clamp(0.0, 1.0) } else { 0.0 };
        let err = tt - 2.0 * lambda * gt + lambda * lambda * gg;
        if err < best.0 - 1e-12 {
            best = (err, lambda as f32, tau as f32);
        }
    }
    if best.1 == 0.0 { (0.0, 0.0) } else { (best.1, best.2) }
}

/// Sums of squared errors per map.
#[derive(Clone, Copy, Debug, Default)]
struct Errors {
    sum: [f64; 4],
    pixels: u64,
}

impl Errors {
    fn add(&mut self, e: [f64; 4]) {
        for m in 0..4 {
            self.sum[m] += e[m];
        }
        self.pixels += 1;
    }

    fn rmse(&self) -> [f64; 4] {
        std::array::from_fn(|m| if self.pixels == 0 { f64::NAN } else { (self.sum[m] / (self.pixels * CHANNELS[m]) as f64).sqrt() })
    }
}

/// The three meshes compared on one asset's views.
pub struct Compared<'a> {
    /// Ground truth.
    pub truth: &'a Mesh,
    /// What the user gave.
    pub input: &'a Mesh,
    /// What `paint` made.
    pub painted: &'a Mesh,
}

/// What [`compare`] measured.
#[derive(Clone, Debug, Default)]
pub struct Comparison {
    /// RMSE per map (albedo, roughness, metallic, bump) of the painted maps.
    pub painted: [f64; 4],
    /// The same for the constants baseline.
    pub constants: [f64; 4],
    /// RMSE of the relit views: painted, constants (NaN without an environment).
    pub relit: [f64; 2],
    /// High-frequency chroma: input, painted, truth.
    pub chroma: [f64; 3],
    /// CIELAB ΔE of the mean albedo to the truth's: painted, constants.
    pub delta_e: [f64; 2],
    /// Covered pixels compared.
    pub pixels: u64,
    /// Per-pixel means for a shrinkage fit.
    pub moments: Moments,
    /// Per labelled material (when labels were given), the truth beside what was painted.
    pub materials: Vec<MaterialStats>,
}

/// One material's pixels on one asset: the truth under it beside what was painted there.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MaterialStats {
    /// The material's name.
    pub material: String,
    /// Covered pixels it was painted on.
    pub pixels: u64,
    /// Mean CIELAB of the truth's albedo there, and of the painted albedo.
    pub truth_lab: [f64; 3],
    /// See `truth_lab`.
    pub painted_lab: [f64; 3],
    /// Mean roughness of the truth there, and its mean square.
    pub truth_roughness: [f64; 2],
    /// Mean painted roughness there.
    pub painted_roughness: f64,
    /// Mean metallic of the truth there, and of the painted maps.
    pub truth_metallic: f64,
    /// See `truth_metallic`.
    pub painted_metallic: f64,
    /// Mean square departure of the truth's shading normal from the geometric one there, in
    /// the bump metric's units (|n − n_g|² / 4 per channel, summed): the relief's strength,
    /// and what a flat normal map's squared bump error is.
    pub truth_bump: f64,
    /// See `truth_bump`, for the painted maps.
    pub painted_bump: f64,
}

/// Measures `painted` against `truth` (and the constants baseline from `input`) over the
/// views: per-map RMSE (painted, constants), chroma noise (input, painted, truth), mean-colour ΔE
/// (painted, constants) and the pixel count. `grey_input`: the constants' albedo is sRGB
/// grey 0.5 instead of the input's (texture-less input has no colour of its own).
/// `labels`: a material name per label and a label per triangle of the truth mesh, for
/// per-material statistics.
pub fn compare(
    meshes: &Compared<'_>,
    views: &[View],
    size: u32,
    grey_input: bool,
    labels: Option<(&[String], &[u32])>,
    relit: Option<&Environment>,
) -> Comparison {
    let (mt, mi, mp) = (Materials::new(meshes.truth), Materials::new(meshes.input), Materials::new(meshes.painted));
    // Relit, the truth shows its materials without its emission (no input keeps it), and the
    // constants are the input as it is: its albedo (grey when texture-less), 0.5, 0, flat.
    let lit = relit.map(|env| (env, variants::without_emission(meshes.truth), variants::constants(meshes.input, grey_input)));
    let lit_materials = lit.as_ref().map(|(_, t, c)| (Materials::new(t), Materials::new(c)));
    let mut relit_sum = [0.0f64; 2];
    let mut relit_pixels = 0u64;
    let (mut painted_e, mut constant_e) = (Errors::default(), Errors::default());
    let (mut chroma_in, mut chroma_out, mut chroma_truth) = (ChromaNoise::default(), ChromaNoise::default(), ChromaNoise::default());
    let mut lab_sum = [[0.0f64; 3]; 3];
    let mut moments = Moments::default();
    // One entry per distinct name (several parts may have one material).
    let mut materials: Vec<MaterialStats> = Vec::new();
    let mut entry_of_label: Vec<usize> = Vec::new();
    for name in labels.map_or(&[][..], |(names, _)| names) {
        let k = materials.iter().position(|m| m.material == *name).unwrap_or_else(|| {
            materials.push(MaterialStats { material: name.clone(), ..MaterialStats::default() });
            materials.len() - 1
        });
        entry_of_label.push(k);
    }
    for v in views {
        let cam = Camera::orbit(v.azim, v.elev, REFERENCE_DISTANCE, reference_fov());
        let truth = MapView::render(meshes.truth, &mt, &cam, size);
        let input = MapView::render(meshes.input, &mi, &cam, size);
        let painted = MapView::render(meshes.painted, &mp, &cam, size);
        chroma_in.add(&input);
        chroma_out.add(&painted);
        chroma_truth.add(&truth);
        if let (Some((env, lit_truth, lit_constants)), Some((mlt, mlc))) = (&lit, &lit_materials) {
            let (t, p, c) = (
                relit_view(lit_truth, mlt, &cam, size, env),
                relit_view(meshes.painted, &mp, &cam, size, env),
                relit_view(lit_constants, mlc, &cam, size, env),
            );
            for i in 0..t.len() {
                let (Some(t), Some(p), Some(c)) = (t[i], p[i], c[i]) else { continue };
                let d2 = |a: [f32; 3]| (0..3).map(|k| ((a[k] - t[k]) as f64).powi(2)).sum::<f64>();
                relit_sum[0] += d2(p);
                relit_sum[1] += d2(c);
                relit_pixels += 1;
            }
        }
        for i in 0..truth.pixels.len() {
            let (Some(t), Some(p), Some(inp)) = (truth.pixels[i], painted.pixels[i], input.pixels[i]) else { continue };
            let albedo = if grey_input { [0.5; 3] } else { inp.albedo };
            let constant = Sample { albedo, roughness: 0.5, metallic: 0.0, normal: t.geometric_normal, geometric_normal: t.geometric_normal };
            painted_e.add(squared_errors(&p, &t));
            moments.add(&p, &t);
            constant_e.add(squared_errors(&constant, &t));
            let labs = [t.albedo, p.albedo, albedo].map(lab);
            for (k, l) in labs.iter().enumerate() {
                for ch in 0..3 {
                    lab_sum[k][ch] += l[ch] as f64;
                }
            }
            if let Some(s) =
                labels.and_then(|(_, of)| of.get(truth.triangle[i] as usize)).and_then(|&k| entry_of_label.get(k as usize)).and_then(|&k| materials.get_mut(k))
            {
                s.pixels += 1;
                for ch in 0..3 {
                    s.truth_lab[ch] += labs[0][ch] as f64;
                    s.painted_lab[ch] += labs[1][ch] as f64;
                }
                let r = t.roughness as f64;
                s.truth_roughness[0] += r;
                s.truth_roughness[1] += r * r;
                s.painted_roughness += p.roughness as f64;
                s.truth_metallic += t.metallic as f64;
                s.painted_metallic += p.metallic as f64;
                // The squared bump error a flat normal map would have here.
                s.truth_bump += normal_error(t.normal, t.geometric_normal);
                s.painted_bump += normal_error(p.normal, p.geometric_normal);
            }
        }
    }
    for s in &mut materials {
        let k = 1.0 / s.pixels.max(1) as f64;
        s.truth_lab.iter_mut().chain(s.painted_lab.iter_mut()).chain(s.truth_roughness.iter_mut()).for_each(|v| *v *= k);
        s.painted_roughness *= k;
        s.truth_metallic *= k;
        s.painted_metallic *= k;
        s.truth_bump *= k;
        s.painted_bump *= k;
    }
    materials.retain(|s| s.pixels > 0);
    let n = painted_e.pixels.max(1) as f64;
    let mean = |k: usize| lab_sum[k].map(|s| s / n);
    let delta = |a: [f64; 3], b: [f64; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    let relit = relit_sum.map(|e| if relit_pixels == 0 { f64::NAN } else { (e / (3 * relit_pixels) as f64).sqrt() });
    Comparison {
        painted: painted_e.rmse(),
        constants: constant_e.rmse(),
        relit,
        chroma: [chroma_in.value(), chroma_out.value(), chroma_truth.value()],
        delta_e: [delta(mean(1), mean(0)), delta(mean(2), mean(0))],
        pixels: painted_e.pixels,
        moments: moments.scaled(painted_e.pixels),
        materials,
    }
}

/// Input, painted and ground truth under `environment`, one row each of `frames` turntable
/// frames at `size`².
pub fn side_by_side(meshes: &Compared<'_>, environment: &Environment, frames: u32, size: u32) -> Result<Image, PipelineError> {
    let env = [matany_render::preview::PreviewEnvironment { name: String::new(), environment: environment.clone() }];
    let rows = [meshes.input, meshes.painted, meshes.truth]
        .iter()
        .map(|m| matany_render::preview::preview_sheet(m, &env, frames, size))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(contact_sheet(&rows, 1, [0.18, 0.18, 0.18, 1.0]))
}

/// Paints every variant of `asset` and measures it. `on_painted` sees each painted mesh
/// (for previews).
pub fn evaluate_asset(
    asset: &Asset,
    estimator: &dyn MaterialEstimator,
    refiner: Option<&dyn UvRefiner>,
    opts: &FidelityOptions,
    on_painted: &mut dyn FnMut(Variant, &Compared<'_>),
) -> Result<Vec<Outcome>, FidelityError> {
    let mut out = Vec::new();
    for &variant in &opts.variants {
        let (input, expected_kind) = make_variant(asset, variant, opts)?;
        let mut options = opts.paint.clone();
        options.kind = None;
        if matches!(variant, Variant::TextureLess | Variant::AlbedoPrompt) {
            options.prompt = asset.prompt.clone();
        }
        let t0 = Instant::now();
        let painted = paint(&input, estimator, refiner, None, &options, &mut Silent).map_err(|source| FidelityError::Paint {
            asset: asset.name.clone(),
            variant: variant.name(),
            source: Box::new(source),
        })?;
        let mut timings = painted.timings.clone();
        timings.push(("total".into(), t0.elapsed().as_secs_f64()));
        let meshes = Compared { truth: &asset.mesh, input: &input, painted: &painted.mesh };
        // Which library material each triangle got, for texture-less input.
        let labels = if variant == Variant::TextureLess {
            let popts = ProceduralOptions { prompt: options.prompt.clone(), part_materials: options.part_materials.clone(), seed: options.seed };
            matany_pipeline::procedural::triangle_materials(&input, &popts).ok()
        } else {
            None
        };
        let c = compare(
            &meshes,
            &opts.views,
            opts.size,
            variant == Variant::TextureLess,
            labels.as_ref().map(|(n, of)| (n.as_slice(), of.as_slice())),
            opts.relit.as_ref(),
        );
        on_painted(variant, &meshes);
        out.push(Outcome {
            asset: asset.name.clone(),
            variant,
            expected_kind,
            detected_kind: painted.detection.kind,
            detection_reason: painted.detection.reason.clone(),
            lighting_r2: painted.detection.lighting_r2,
            directional_r2: painted.detection.directional_r2,
            beyond_even_r2: painted.detection.beyond_even_r2,
            painted: c.painted,
            constants: c.constants,
            relit: c.relit,
            chroma_input: c.chroma[0],
            chroma_painted: c.chroma[1],
            chroma_truth: c.chroma[2],
            mean_color_delta_e: c.delta_e,
            pixels: c.pixels,
            moments: c.moments,
            materials: c.materials,
            timings,
        });
    }
    Ok(out)
}

/// The outcomes as Markdown: one row per asset and variant, then per variant the mean over
/// assets (of each asset's RMSE, as every asset counts the same) and the detection score.
pub fn markdown(outcomes: &[Outcome]) -> String {
    let mut s = String::from(
        "| asset | input | method | albedo | roughness | metallic | bump | relit | detected | chroma in / out / truth |\n|---|---|---|---:|---:|---:|---:|---:|---|---|\n",
    );
    let fmt = |v: &[f64; 4]| v.iter().map(|x| format!("{x:.4}")).collect::<Vec<_>>().join(" | ");
    for o in outcomes {
        let ok = if o.detected_kind == o.expected_kind { "✓" } else { "✗" };
        s += &format!(
            "| {} | {} | matany | {} | {:.4} | {} {} | {:.2} / {:.2} / {:.2} |\n",
            o.asset,
            o.variant.name(),
            fmt(&o.painted),
            o.relit[0],
            o.detected_kind.name(),
            ok,
            o.chroma_input,
            o.chroma_painted,
            o.chroma_truth
        );
        s += &format!("| {} | {} | constants | {} | {:.4} | | |\n", o.asset, o.variant.name(), fmt(&o.constants), o.relit[1]);
    }
    let mut variants: Vec<Variant> = outcomes.iter().map(|o| o.variant).collect();
    variants.sort();
    variants.dedup();
    s += "\n| input | assets | method | albedo | roughness | metallic | bump | relit | detection right |\n|---|---:|---|---:|---:|---:|---:|---:|---:|\n";
    for v in variants {
        let of: Vec<&Outcome> = outcomes.iter().filter(|o| o.variant == v).collect();
        let mean = |f: &dyn Fn(&Outcome) -> [f64; 4]| -> [f64; 4] { std::array::from_fn(|m| of.iter().map(|o| f(o)[m]).sum::<f64>() / of.len() as f64) };
        let right = of.iter().filter(|o| o.detected_kind == o.expected_kind).count();
        let relit = |k: usize| of.iter().map(|o| o.relit[k]).sum::<f64>() / of.len() as f64;
        s += &format!("| {} | {} | matany | {} | {:.4} | {right}/{} |\n", v.name(), of.len(), fmt(&mean(&|o| o.painted)), relit(0), of.len());
        s += &format!("| {} | {} | constants | {} | {:.4} | |\n", v.name(), of.len(), fmt(&mean(&|o| o.constants)), relit(1));
    }
    s
}

/// The library materials of texture-less outcomes against the truth under them, as
/// Markdown: per material, the assets it was painted on, then means over those assets (each
/// counting the same) of the truth's roughness and its spread within the asset, the painted
/// roughness, the truth's and the painted metallic, and the CIELAB ΔE of the mean colours.
/// Empty when no outcome has per-material statistics.
pub fn material_markdown(outcomes: &[Outcome]) -> String {
    let mut names: Vec<&str> = outcomes.iter().flat_map(|o| o.materials.iter().map(|m| m.material.as_str())).collect();
    names.sort_unstable();
    names.dedup();
    if names.is_empty() {
        return String::new();
    }
    let mut s = String::from(
        "| material | assets | truth roughness | its spread | painted roughness | truth metallic | painted metallic | ΔE of mean colour | truth relief | painted relief |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for name in names {
        let of: Vec<&MaterialStats> = outcomes.iter().flat_map(|o| o.materials.iter().filter(|m| m.material == name)).collect();
        let n = of.len() as f64;
        let mean = |f: &dyn Fn(&MaterialStats) -> f64| of.iter().map(|m| f(m)).sum::<f64>() / n;
        let spread = mean(&|m| (m.truth_roughness[1] - m.truth_roughness[0] * m.truth_roughness[0]).max(0.0).sqrt());
        let de = mean(&|m| (0..3).map(|k| (m.truth_lab[k] - m.painted_lab[k]).powi(2)).sum::<f64>().sqrt());
        // Relief as the RMS of the normal's departure (the bump metric's units).
        s += &format!(
            "| {name} | {} | {:.3} | {spread:.3} | {:.3} | {:.3} | {:.3} | {de:.1} | {:.4} | {:.4} |\n",
            of.len(),
            mean(&|m| m.truth_roughness[0]),
            mean(&|m| m.painted_roughness),
            mean(&|m| m.truth_metallic),
            mean(&|m| m.painted_metallic),
            mean(&|m| (m.truth_bump / 3.0).sqrt()),
            mean(&|m| (m.painted_bump / 3.0).sqrt())
        );
    }
    s
}

#[cfg(test)]
mod tests;
