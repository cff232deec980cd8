//! Taking baked light out of a scan's base colour, on the asset's own textures (or its vertex
//! colours, when it has no texture: scanners export PLY and OBJ that way).
//!
//! A scan's texel is albedo × shading, and the shading of a real capture is low-frequency
//! light that depends on where the surface faces and what it can see: an environment
//! (irradiance is nine spherical-harmonic terms of the normal, Ramamoorthi & Hanrahan 2001)
//! dimmed by how much of the sky the point sees, plus a distant key light where the mesh
//! does not shadow it. Albedo varies with the material, not the orientation, so a least-
//! squares fit of texel luminance on those ten light terms over the whole surface recovers
//! the light up to the mean albedo. The key light's direction is searched over the sphere
//! (each candidate ray-cast for shadows), then refined. Dividing the texture by the fitted
//! shading gives the albedo, scaled so that a surface facing the light in the open keeps its
//! scanned colour: a capture is exposed for its lit side. The light's colour comes from
//! each channel fitted the same way, bounded (`MAX_CAST`). Its fine colour detail stays the
//! scan's (`chroma`).
//!
//! The fit's R² also tells a lit texture from an albedo one (`kind`): light explains much of
//! a lit texture's luminance, little of an albedo's.

use std::collections::BTreeSet;
use std::sync::Arc;

use image::imageops::FilterType;
use matany_mesh::color::luminance;
use matany_mesh::color::srgb_to_linear;
use matany_mesh::math::{fibonacci_sphere, normalized};
use matany_mesh::{Mesh, Texture};
use matany_render::bvh::Bvh;
use matany_render::env::sh9;
use matany_render::math::{Vec3, cross, dot, length, normalize, sub};
use matany_texture::light::{FactorRaster, LitTexels, encode_texels, light_visibility, sky_visibility};
use matany_texture::{SurfacePoint, TexelMap};

use crate::lsq::NormalEquations;

/// Texels per side at which light is fitted and computed, at most.
const LIGHT_SIZE: u32 = 256;
/// Vertices the light is fitted to, at most (about as many as texels in the light raster).
const FIT_VERTICES: usize = 65_536;
/// Rays per texel for sky visibility.
const SKY_RAYS: u32 = 16;
/// Texels used while searching the key light's direction.
const SEARCH_TEXELS: usize = 3000;
/// Candidate key directions in the first search pass.
const SEARCH_DIRECTIONS: usize = 160;
/// The fitted shading never drops below this share of its peak: deeper shadow is mostly
/// noise and texture, and dividing by it would blow up.
const MIN_SHADING: f32 = 0.12;
/// How far a channel's shading may stray from the luminance's, as a factor either way. A
/// channel's own fit sees the light's colour (a blue sky on the shaded side, a warm key on
/// the lit one) but also an albedo whose colour follows orientation (a green stem on top),
/// so the cast it removes is bounded. Chosen on the training assets' scans (`matany eval
/// --paint`, 22 de-lit; mean albedo RMSE of the 29 with grey light 0.1338): 1.1 → 0.1332,
/// 1.25 → 0.1330, 1.5 → 0.1333, 2 → 0.1335, unbounded 0.1336 (better than grey on 13,
/// worse on 2, the worst by 0.0031 at 1.25 and 0.0123 unbounded).
const MAX_CAST: f32 = 1.25;

/// The even spherical-harmonic terms of [`sh9`] (bands 0 and 2: f(n) = f(−n)).
const EVEN_BANDS: [usize; 6] = [0, 4, 5, 6, 7, 8];

/// The light fitted to a mesh's base colour.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct LightFit {
    /// Unit direction toward the key light (object space), if one improves the fit.
    pub toward_key: Option<Vec3>,
    /// Share of the luminance variance the fitted light explains.
    pub r2: f32,
    /// The same for the environment term alone (no key light).
    pub r2_ambient: f32,
    /// The same for sky visibility alone (luminance ≈ a + b·visibility): what an albedo
    /// with ambient occlusion painted in already shows, with no direction to it.
    pub r2_sky: f32,
    /// The same for the environment's even part alone (bands 0 and 2 times sky visibility):
    /// shading alike on opposite sides — painted-in darkening toward an object's silhouette
    /// or its poles, as albedo textures made from photographs carry — has no direction to it.
    pub r2_even: f32,
    /// The key light's share of the mean shading over the surface.
    pub key_share: f32,
    /// Texels the fit used.
    pub texels: usize,
    /// For several textures, the same shares of variance with each texture as it is rather
    /// than at a common brightness: the kind test asks both to call it lit.
    pub as_given: Option<LightStats>,
    /// Coefficients: nine environment terms (times sky visibility), then the key light's.
    #[serde(skip)]
    coefficients: Vec<f64>,
    /// The peak shading over open orientations (what divides the albedo's scale out).
    #[serde(skip)]
    peak: f64,
    /// Per RGB channel, the ten coefficients of that channel's own fit (the key light held),
    /// scaled to 1 at the peak's orientation: the light's colour. None when a channel's fit
    /// fails (the light is then grey).
    #[serde(skip)]
    channels: Option<[Vec<f64>; 3]>,
}

/// The shares of luminance variance the kind test reads (as in [`LightFit`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct LightStats {
    /// Explained by the fitted light.
    pub r2: f32,
    /// By sky visibility alone.
    pub r2_sky: f32,
    /// By the environment's even part alone.
    pub r2_even: f32,
}

/// Where a set of lit samples lives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Source {
    /// A base-colour texture's texels, on the light raster.
    Texture(usize),
    /// The mesh's vertex colours (a `vertices × 1` map of vertex points).
    Vertices,
}

/// One base-colour texture's texels, or the vertex colours, with what the fit needs.
struct TextureLight {
    source: Source,
    map: TexelMap,
    /// Linear colour of the texture at the light raster's texels (or of each vertex).
    colour: Vec<Vec3>,
    /// Their luminance.
    luminance: Vec<f32>,
    sky: Vec<f32>,
    /// How much of the surface each sample stands for, relative to the mean (None: all
    /// alike, as a texture's texels nearly are; a vertex stands for a third of the area of
    /// the triangles around it, and scanned meshes are dense where the detail is).
    area: Option<Vec<f32>>,
}

impl TextureLight {
    fn weight(&self, i: usize) -> f64 {
        self.area.as_ref().map_or(1.0, |a| a[i] as f64)
    }

    /// Scales the samples to a mean luminance of 1. One light lights every texture, but each
    /// texture holds its own material (a helmet's leather, glass and brass): fitted as they
    /// are, the difference between their albedos reads as variance that no light explains.
    /// The shading's scale cancels in the division (it is taken relative to its peak), so
    /// only the fit sees the scaled values.
    fn normalize_brightness(&mut self) {
        let (sum, n) = self.map.points.iter().zip(&self.luminance).filter(|(p, _)| p.is_some()).fold((0.0f64, 0usize), |(s, n), (_, &y)| (s + y as f64, n + 1));
        let mean = (sum / n.max(1) as f64) as f32;
        if mean > 1e-6 {
            self.luminance.iter_mut().for_each(|y| *y /= mean);
            self.colour.iter_mut().for_each(|c| c.iter_mut().for_each(|x| *x /= mean));
        }
    }
}

fn raster_size(w: u32, h: u32) -> (u32, u32) {
    let s = (LIGHT_SIZE as f32 / w.max(h).max(1) as f32).min(1.0);
    (((w as f32 * s).round() as u32).max(1), ((h as f32 * s).round() as u32).max(1))
}

fn epsilon(mesh: &Mesh) -> f32 {
    mesh.bounds().map_or(1e-4, |b| length(b.extent()) * 2e-4)
}

/// The base-colour textures of `mesh` with their texels on the surface; its vertex colours
/// when it has no base-colour texture (a scanner's PLY or OBJ).
fn gather(mesh: &Mesh, bvh: &Bvh) -> Vec<TextureLight> {
    let textures = gather_textures(mesh, bvh);
    if textures.is_empty() && !mesh.colors.is_empty() {
        // The fit needs no more samples than a texture's light raster gives it.
        let every = mesh.positions.len().div_ceil(FIT_VERTICES).max(1);
        return vec![gather_vertices(mesh, bvh, every)];
    }
    textures
}

/// Every `every`-th vertex that a triangle uses, as a surface point (at that triangle's
/// corner), with its colour. Unlike a texture's texels, vertices are not resampled to a
/// light raster: each has its own colour to divide, so de-lighting takes them all.
fn gather_vertices(mesh: &Mesh, bvh: &Bvh, every: usize) -> TextureLight {
    let n = mesh.positions.len();
    let mut points: Vec<Option<SurfacePoint>> = vec![None; n];
    let mut area = vec![0.0f32; n];
    for (t, tri) in mesh.triangles.iter().enumerate() {
        let [a, b, c] = tri.map(|v| mesh.positions[v as usize]);
        let twice_area = cross(sub(b, a), sub(c, a));
        let face = normalized(twice_area);
        let third = length(twice_area) / 6.0;
        for (corner, &v) in tri.iter().enumerate() {
            area[v as usize] += third;
            let slot = &mut points[v as usize];
            if slot.is_none() && (v as usize).is_multiple_of(every) {
                let normal = mesh.normals.get(v as usize).copied().or(face).unwrap_or([0.0, 1.0, 0.0]);
                let mut bary = [0.0; 3];
                bary[corner] = 1.0;
                *slot = Some(SurfacePoint { triangle: t as u32, bary, position: mesh.positions[v as usize], normal, face_normal: face.unwrap_or(normal) });
            }
        }
    }
    let (used, total) = points.iter().zip(&area).filter(|(p, _)| p.is_some()).fold((0usize, 0.0f32), |(n, s), (_, a)| (n + 1, s + a));
    let mean = total / used.max(1) as f32;
    if mean > 0.0 {
        area.iter_mut().for_each(|a| *a /= mean);
    }
    let colour: Vec<Vec3> = (0..n).map(|v| mesh.colors.get(v).map_or([0.0; 3], |c| [c[0], c[1], c[2]])).collect();
    let luminance = colour.iter().map(|&c| luminance(c)).collect();
    let map = TexelMap { width: n as u32, height: 1, points };
    let sky = sky_visibility(bvh, &map.points, SKY_RAYS, epsilon(mesh));
    TextureLight { source: Source::Vertices, map, colour, luminance, sky, area: (mean > 0.0).then_some(area) }
}

/// The base-colour textures of `mesh` with their texels on the surface.
fn gather_textures(mesh: &Mesh, bvh: &Bvh) -> Vec<TextureLight> {
    let used: BTreeSet<usize> = mesh.materials.iter().filter_map(|m| m.base_color_texture.map(|r| r.texture)).collect();
    let eps = epsilon(mesh);
    used.into_iter()
        .filter_map(|t| {
            let tex = mesh.textures.get(t)?;
            let (lw, lh) = raster_size(tex.image.width(), tex.image.height());
            let map = TexelMap::base_color(mesh, t, lw, lh);
            // The texture averaged down to the light raster (a box-like filter: the light
            // raster's texel covers many of the texture's).
            let small = tex.image.resize_exact(lw, lh, FilterType::Triangle).to_rgba32f();
            let colour: Vec<Vec3> = small.pixels().map(|p| [p.0[0], p.0[1], p.0[2]].map(srgb_to_linear)).collect();
            let luminance = colour.iter().map(|&c| luminance(c)).collect();
            let sky = sky_visibility(bvh, &map.points, SKY_RAYS, eps);
            Some(TextureLight { source: Source::Texture(t), map, colour, luminance, sky, area: None })
        })
        .collect()
}

/// The design row of one texel: the environment's nine terms times sky visibility, then
/// the key light's max(0, n·l) times its visibility.
fn row(n: Vec3, sky: f32, key: f32, l: Option<Vec3>) -> [f64; 10] {
    let b = sh9(n);
    let mut r = [0.0f64; 10];
    for k in 0..9 {
        r[k] = (b[k] * sky) as f64;
    }
    if let Some(l) = l {
        r[9] = (key * dot(n, l).max(0.0)) as f64;
    }
    r
}

/// Indices (texture, texel) of every mapped texel.
fn texels(lights: &[TextureLight]) -> Vec<(usize, usize)> {
    lights.iter().enumerate().flat_map(|(k, t)| t.map.points.iter().enumerate().filter(|(_, p)| p.is_some()).map(move |(i, _)| (k, i))).collect()
}

/// Least squares over `picked` texels with key direction `l` (None: environment only), key
/// visibilities `vis` (parallel to `picked`) and per-texel weights.
fn fit(lights: &[TextureLight], picked: &[(usize, usize)], l: Option<Vec3>, vis: &[f32], weights: Option<&[f64]>) -> Option<crate::lsq::Fit> {
    let cols = if l.is_some() { 10 } else { 9 };
    let mut eq = NormalEquations::new(cols);
    for (j, &(k, i)) in picked.iter().enumerate() {
        let t = &lights[k];
        let Some(p) = t.map.points[i] else { continue };
        let r = row(p.normal, t.sky[i], vis[j], l);
        eq.add(&r[..cols], t.luminance[i] as f64, weights.map_or(1.0, |w| w[j]) * t.weight(i));
    }
    eq.solve(1e-6)
}

fn visibilities(lights: &[TextureLight], picked: &[(usize, usize)], bvh: &Bvh, l: Vec3, eps: f32) -> Vec<f32> {
    let points: Vec<_> = picked.iter().map(|&(k, i)| lights[k].map.points[i]).collect();
    light_visibility(bvh, &points, l, eps)
}

/// Directions within `angle` radians of `d`: a ring of `count` at that angle and one at half.
fn around(d: Vec3, angle: f32, count: usize) -> Vec<Vec3> {
    let (t, b) = matany_render::math::basis(d);
    let mut out = Vec::new();
    for (a, m) in [(angle, count), (angle * 0.5, count / 2)] {
        for k in 0..m {
            let phi = std::f32::consts::TAU * k as f32 / m as f32;
            let (s, c) = a.sin_cos();
            out.push(normalize(std::array::from_fn(|i| c * d[i] + s * (phi.cos() * t[i] + phi.sin() * b[i]))));
        }
    }
    out
}

/// Shading of a fit at normal `n` in the open (full sky, unshadowed key).
fn open_shading(coefficients: &[f64], n: Vec3, l: Option<Vec3>) -> f64 {
    let r = row(n, 1.0, 1.0, l);
    coefficients.iter().zip(r.iter()).map(|(c, x)| c * x).sum()
}

/// Fits the light baked into `mesh`'s base-colour textures; None when there are none (or
/// too few mapped texels to fit ten terms).
pub fn fit_light(mesh: &Mesh) -> Option<LightFit> {
    let bvh = Bvh::new(&mesh.positions, &mesh.triangles);
    fit_scaled(mesh, &bvh, gather(mesh, &bvh)).map(|(fit, _)| fit)
}

/// The fit over every texture brought to a mean luminance of 1 (one light over several
/// materials: [`TextureLight::normalize_brightness`]), with the kind test's numbers of the
/// textures as they are beside it when there are several; and the scaled samples.
fn fit_scaled(mesh: &Mesh, bvh: &Bvh, mut lights: Vec<TextureLight>) -> Option<(LightFit, Vec<TextureLight>)> {
    let textures = lights.iter().filter(|t| matches!(t.source, Source::Texture(_))).count();
    // One texture scaled is the same fit (R² and the shading relative to its peak do not see
    // a scale), so only several need the second.
    let as_given = if textures > 1 { fit_gathered(mesh, bvh, &lights).map(|f| LightStats { r2: f.r2, r2_sky: f.r2_sky, r2_even: f.r2_even }) } else { None };
    for t in lights.iter_mut().filter(|t| matches!(t.source, Source::Texture(_))) {
        t.normalize_brightness();
    }
    let mut fit = fit_gathered(mesh, bvh, &lights)?;
    fit.as_given = as_given;
    Some((fit, lights))
}

fn fit_gathered(mesh: &Mesh, bvh: &Bvh, lights: &[TextureLight]) -> Option<LightFit> {
    let eps = epsilon(mesh);
    let all = texels(lights);
    if all.len() < 64 {
        return None;
    }
    // A spread subsample for the search (every k-th texel, deterministic).
    let stride = all.len().div_ceil(SEARCH_TEXELS).max(1);
    let sub: Vec<(usize, usize)> = all.iter().copied().step_by(stride).collect();
    let ambient = fit(lights, &sub, None, &vec![0.0; sub.len()], None)?;
    let score = |l: Vec3| -> (f64, Vec3) {
        let vis = visibilities(lights, &sub, bvh, l, eps);
        match fit(lights, &sub, Some(l), &vis, None) {
            // A key light that darkens what it faces is not a light.
            Some(f) if f.beta[9] > 0.0 => (f.r2, l),
            _ => (ambient.r2, l),
        }
    };
    let mut best = fibonacci_sphere(SEARCH_DIRECTIONS).map(score).fold((f64::NEG_INFINITY, [0.0, 1.0, 0.0]), |a, b| if b.0 > a.0 { b } else { a });
    for angle in [12f32, 5.0, 2.0] {
        for d in around(best.1, angle.to_radians(), 12) {
            let s = score(d);
            if s.0 > best.0 {
                best = s;
            }
        }
    }
    // A key light must earn its place: a clear gain over the environment alone.
    let key = (best.0 > ambient.r2 + 0.01).then_some(best.1);
    // The final fit over every texel, reweighted twice toward relative error (a texel is
    // albedo × shading, so its spread grows with the shading).
    let vis_all = match key {
        Some(l) => visibilities(lights, &all, bvh, l, eps),
        None => vec![0.0; all.len()],
    };
    let mut weights: Option<Vec<f64>> = None;
    let mut result = None;
    for _ in 0..3 {
        let f = fit(lights, &all, key, &vis_all, weights.as_deref())?;
        let cols = f.beta.len();
        let shading: Vec<f64> = all
            .iter()
            .enumerate()
            .map(|(j, &(k, i))| {
                let t = &lights[k];
                let p = t.map.points[i].map_or([0.0, 1.0, 0.0], |p| p.normal);
                let r = row(p, t.sky[i], vis_all[j], key);
                f.beta.iter().zip(&r[..cols]).map(|(c, x)| c * x).sum()
            })
            .collect();
        let floor = shading.iter().cloned().fold(0.0f64, f64::max) * MIN_SHADING as f64;
        weights = Some(shading.iter().map(|s| 1.0 / s.max(floor).max(1e-6).powi(2)).collect());
        result = Some((f, shading));
    }
    let (f, shading) = result?;
    let mut coefficients = f.beta.clone();
    coefficients.resize(10, 0.0);
    let (peak, peak_normal) =
        fibonacci_sphere(2048).map(|n| (open_shading(&coefficients, n, key), n)).fold((0.0f64, [0.0, 1.0, 0.0]), |a, b| if b.0 > a.0 { b } else { a });
    if !(peak > 0.0) {
        return None;
    }
    let channels = channel_fits(lights, &all, key, &vis_all, weights.as_deref().unwrap_or(&[]), peak_normal);
    // R² on the luminance (not reweighted toward relative error), for the kind test.
    let (mut ss_res, mut sum, mut sum2, mut n) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (j, &(k, i)) in all.iter().enumerate() {
        let (y, w) = (lights[k].luminance[i] as f64, lights[k].weight(i));
        ss_res += w * (y - shading[j]).powi(2);
        sum += w * y;
        sum2 += w * y * y;
        n += w;
    }
    let ss_tot = sum2 - sum * sum / n;
    // Relative to Σwy², as in `lsq`: one colour all over leaves only rounding in ss_tot,
    // which must not read as brightness a light explains (a flat-coloured quad was
    // "scanned" at R² 0.99).
    let r2 = if ss_tot > 1e-8 * sum2 { (1.0 - ss_res / ss_tot).clamp(0.0, 1.0) } else { 0.0 };
    let key_part: f64 = match key {
        Some(l) => all
            .iter()
            .enumerate()
            .map(|(j, &(k, i))| {
                lights[k].weight(i) * lights[k].map.points[i].map_or(0.0, |p| coefficients[9] * (vis_all[j] * dot(p.normal, l).max(0.0)) as f64)
            })
            .sum(),
        None => 0.0,
    };
    let total: f64 = all.iter().zip(&shading).map(|(&(k, i), s)| lights[k].weight(i) * s).sum();
    let mut sky_eq = NormalEquations::new(2);
    for &(k, i) in &all {
        sky_eq.add(&[1.0, lights[k].sky[i] as f64], lights[k].luminance[i] as f64, lights[k].weight(i));
    }
    let r2_sky = sky_eq.solve(1e-9).map_or(0.0, |f| f.r2) as f32;
    // With a constant beside them, so that they hold the sky-alone fit too (r2_even ≥ r2_sky).
    let mut even_eq = NormalEquations::new(EVEN_BANDS.len() + 1);
    for &(k, i) in &all {
        let Some(p) = lights[k].map.points[i] else { continue };
        let b = sh9(p.normal);
        let r: Vec<f64> = std::iter::once(1.0).chain(EVEN_BANDS.map(|j| (b[j] * lights[k].sky[i]) as f64)).collect();
        even_eq.add(&r, lights[k].luminance[i] as f64, lights[k].weight(i));
    }
    let r2_even = even_eq.solve(1e-9).map_or(0.0, |f| f.r2) as f32;
    Some(LightFit {
        toward_key: key,
        r2: r2 as f32,
        r2_ambient: ambient.r2 as f32,
        r2_sky,
        r2_even,
        key_share: if total > 0.0 { (key_part / total) as f32 } else { 0.0 },
        texels: all.len(),
        coefficients,
        peak,
        channels,
        as_given: None,
    })
}

/// Each channel fitted on its own with the luminance fit's key light, visibilities and
/// weights, scaled to 1 at `peak_normal` (the open orientation where the luminance peaks):
/// the albedo's mean colour divides out, the light's colour remains.
fn channel_fits(lights: &[TextureLight], all: &[(usize, usize)], key: Option<Vec3>, vis: &[f32], weights: &[f64], peak_normal: Vec3) -> Option<[Vec<f64>; 3]> {
    let cols = if key.is_some() { 10 } else { 9 };
    let mut eqs: [NormalEquations; 3] = std::array::from_fn(|_| NormalEquations::new(cols));
    for (j, &(k, i)) in all.iter().enumerate() {
        let t = &lights[k];
        let Some(p) = t.map.points[i] else { continue };
        let r = row(p.normal, t.sky[i], vis[j], key);
        for (c, eq) in eqs.iter_mut().enumerate() {
            eq.add(&r[..cols], t.colour[i][c] as f64, weights.get(j).copied().unwrap_or(1.0) * t.weight(i));
        }
    }
    let mut out: [Vec<f64>; 3] = Default::default();
    for (c, eq) in eqs.iter().enumerate() {
        let mut beta = eq.solve(1e-6)?.beta;
        beta.resize(10, 0.0);
        let at_peak = open_shading(&beta, peak_normal, key);
        if !(at_peak > 0.0) {
            return None;
        }
        out[c] = beta.iter().map(|b| b / at_peak).collect();
    }
    Some(out)
}

/// `mesh` with the light of `fit` divided out of every base-colour texture. Texels no
/// triangle maps keep their colour.
pub fn delight(mesh: &Mesh, fit: &LightFit) -> Mesh {
    let bvh = Bvh::new(&mesh.positions, &mesh.triangles);
    let lights = gather(mesh, &bvh);
    delight_gathered(mesh, &bvh, &lights, fit)
}

/// The fitted shading per channel at normal `n` with sky visibility `sky` and key-light
/// visibility `key`, relative to the open, light-facing peak: the luminance's, tinted by
/// each channel's own fit within `MAX_CAST` of it.
fn channel_shading(fit: &LightFit, n: Vec3, sky: f32, key: f32) -> Vec3 {
    let r = row(n, sky, key, fit.toward_key);
    let s: f64 = fit.coefficients.iter().zip(r.iter()).map(|(c, x)| c * x).sum();
    let rel = ((s / fit.peak) as f32).max(MIN_SHADING);
    match &fit.channels {
        Some(channels) => std::array::from_fn(|c| {
            let own = (channels[c].iter().zip(r.iter()).map(|(a, x)| a * x).sum::<f64>() as f32).max(MIN_SHADING);
            rel * (own / rel).clamp(1.0 / MAX_CAST, MAX_CAST)
        }),
        None => [rel; 3],
    }
}

fn delight_gathered(mesh: &Mesh, bvh: &Bvh, lights: &[TextureLight], fit: &LightFit) -> Mesh {
    let eps = epsilon(mesh);
    let mut out = mesh.clone();
    for t in lights {
        if t.source == Source::Vertices {
            out.colors = delit_vertex_colours(mesh, bvh, fit, eps);
            continue;
        }
        let vis = match fit.toward_key {
            Some(l) => light_visibility(bvh, &t.map.points, l, eps),
            None => vec![0.0; t.map.len()],
        };
        let factor = t.map.points.iter().enumerate().map(|(i, p)| p.map(|p| channel_shading(fit, p.normal, t.sky[i], vis[i]))).collect();
        let raster = FactorRaster { width: t.map.width, height: t.map.height, factor };
        let Source::Texture(texture) = t.source else { continue };
        let Some(tex) = mesh.textures.get(texture) else { continue };
        let lit = LitTexels::new(&raster, &tex.image);
        let divided = |i: usize| lit.factor(i).map(|f| std::array::from_fn(|k| (lit.linear[i][k] / f[k]).clamp(0.0, 1.0)));
        let kept = chroma::ChromaKept::new(&lit.linear, chroma::Layout::Texture { width: lit.width as usize }, &divided);
        let albedo = encode_texels(&tex.image, &|i| kept.colour(i));
        out.textures[texture] = Texture { name: format!("{} (de-lit)", tex.name), image: Arc::new(albedo), source: None };
    }
    out
}

/// The vertex colours of `mesh` with the light of `fit` divided out, the scan's fine chroma
/// kept as a texture's is (over the surface's neighbourhood instead of the texel grid).
/// Vertices no triangle uses keep their colour; alpha stays.
fn delit_vertex_colours(mesh: &Mesh, bvh: &Bvh, fit: &LightFit, eps: f32) -> Vec<[f32; 4]> {
    let t = &gather_vertices(mesh, bvh, 1);
    let vis = match fit.toward_key {
        Some(l) => light_visibility(bvh, &t.map.points, l, eps),
        None => vec![0.0; t.map.len()],
    };
    let factor: Vec<Option<Vec3>> = t.map.points.iter().enumerate().map(|(i, p)| p.map(|p| channel_shading(fit, p.normal, t.sky[i], vis[i]))).collect();
    let divided = |i: usize| factor[i].map(|f| std::array::from_fn(|k| (t.colour[i][k] / f[k]).clamp(0.0, 1.0)));
    let positions: Vec<Option<Vec3>> = t.map.points.iter().map(|p| p.map(|p| p.position)).collect();
    let kept = chroma::ChromaKept::new(&t.colour, chroma::Layout::Points(&positions), &divided);
    mesh.colors.iter().enumerate().map(|(i, c)| kept.colour(i).map_or(*c, |d| [d[0], d[1], d[2], c[3]])).collect()
}

/// Fits and removes the light in one pass (a texture's rays for sky visibility are cast
/// once; vertex colours are fitted on a subset and divided at every vertex).
pub fn fit_and_delight(mesh: &Mesh) -> Option<(Mesh, LightFit)> {
    let bvh = Bvh::new(&mesh.positions, &mesh.triangles);
    let (fit, lights) = fit_scaled(mesh, &bvh, gather(mesh, &bvh))?;
    Some((delight_gathered(mesh, &bvh, &lights, &fit), fit))
}

mod chroma;

#[cfg(test)]
mod tests;
