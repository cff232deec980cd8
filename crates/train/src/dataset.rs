//! `matany dataset`: Material3D-style training data rendered with matany's own renderer.
//!
//! Per object: a procedural shape with procedural materials (or a real asset with its ground
//! truth maps), unwrapped; its maps baked from the solid textures into UV space; the 10
//! reference training cameras (official-pipeline.md §5) rendered as albedo, roughness-
//! metallic, bump, normal and mask passes and as lit images under the supplement's lighting
//! (point, area, white world, HDR, none); one estimator sample per view, of one of four input
//! kinds — realistic lighting (confidence 1), light-less albedo (confidence 0), the
//! inconsistent-lighting simulation (two lightings stitched, one part degraded, confidence 0
//! there), or texture-less clay shading (confidence 0: the caption decides) — and one refiner
//! sample per object (masked, degraded UV maps with the CCM).
//! Written as safetensors shards of u8 tensors, deterministic per seed.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::{Device, Tensor};
use image::DynamicImage;
use matany_mesh::uv::{UnwrapOptions, unwrap};
use matany_mesh::{Mesh, Texture, TextureRef};
use matany_render::camera::training_rig;
use matany_render::env::{Environment, EquirectMap};
use matany_render::math::{Vec3, normalize, scale};
use matany_render::{Background, Image, Light, Lighting, Materials, Pass, ToneMap, ViewOptions, render_view};
use matany_texture::UvAtlas;
use rayon::prelude::*;

use crate::noise::Rng;
use crate::shapes::generate;
use matany_models::compact::Vocabulary;

/// Settings for [`write_dataset`].
#[derive(Clone, Debug)]
pub struct DatasetOptions {
    /// Number of objects.
    pub objects: usize,
    /// Seed of every random choice.
    pub seed: u64,
    /// View image size (square).
    pub view_size: u32,
    /// UV map size for the refiner samples.
    pub uv_size: u32,
    /// Objects per shard.
    pub shard_objects: usize,
    /// HDR environment maps to light with (may be empty).
    pub environments: Vec<PathBuf>,
    /// Real textured assets whose own maps are the ground truth (each used `asset_repeats`
    /// times under different random rotations, after the procedural objects).
    pub assets: Vec<PathBuf>,
    /// Rotations per asset.
    pub asset_repeats: usize,
    /// How often each input kind is drawn.
    pub mix: KindMix,
    /// Hue and value jitter of real assets' albedo (each repeat its own): 0 keeps colours.
    pub albedo_jitter: f32,
}

impl Default for DatasetOptions {
    fn default() -> Self {
        DatasetOptions {
            objects: 100,
            seed: 0,
            view_size: 64,
            uv_size: 128,
            shard_objects: 25,
            environments: Vec::new(),
            assets: Vec::new(),
            asset_repeats: 4,
            mix: KindMix::default(),
            albedo_jitter: 0.0,
        }
    }
}

/// Relative frequencies of the input kinds of estimator samples.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct KindMix {
    /// The albedo itself.
    pub light_less: f32,
    /// The albedo under a smooth random gain: what de-lighting a scan leaves behind.
    pub de_lit: f32,
    /// Texture-less clay shading.
    pub texture_less: f32,
    /// One realistic lighting.
    pub realistic: f32,
    /// Two lightings stitched, one part degraded.
    pub unrealistic: f32,
}

impl Default for KindMix {
    /// The paper's mix as the first shipped runs used it.
    fn default() -> Self {
        KindMix { light_less: 0.15, de_lit: 0.0, texture_less: 0.15, realistic: 0.35, unrealistic: 0.35 }
    }
}

impl KindMix {
    /// Parses "light-less=0.5,de-lit=0.2,…" (kinds not named get 0).
    pub fn parse(s: &str) -> Result<KindMix, String> {
        let mut m = KindMix { light_less: 0.0, de_lit: 0.0, texture_less: 0.0, realistic: 0.0, unrealistic: 0.0 };
        for part in s.split(',').filter(|p| !p.trim().is_empty()) {
            let (k, v) = part.split_once('=').ok_or_else(|| format!("'{part}' is not KIND=WEIGHT"))?;
            let v: f32 =
                v.trim().parse().ok().filter(|v: &f32| v.is_finite() && *v >= 0.0).ok_or_else(|| format!("'{part}': the weight is not a number ≥ 0"))?;
            match k.trim() {
                "light-less" => m.light_less = v,
                "de-lit" => m.de_lit = v,
                "texture-less" => m.texture_less = v,
                "realistic" => m.realistic = v,
                "unrealistic" => m.unrealistic = v,
                other => return Err(format!("unknown kind '{other}' (light-less, de-lit, texture-less, realistic, unrealistic)")),
            }
        }
        if m.light_less + m.de_lit + m.texture_less + m.realistic + m.unrealistic <= 0.0 {
            return Err("the weights sum to zero".into());
        }
        Ok(m)
    }

    /// The kind for a uniform draw `u` in [0, 1).
    fn pick(&self, u: f32) -> InputKind {
        let w = [self.light_less, self.texture_less, self.realistic, self.unrealistic, self.de_lit];
        let total: f32 = w.iter().sum();
        let kinds = [InputKind::LightLess, InputKind::TextureLess, InputKind::Realistic, InputKind::Unrealistic, InputKind::DeLit];
        let mut acc = 0.0;
        for (k, wk) in kinds.into_iter().zip(w) {
            acc += wk / total;
            if u < acc {
                return k;
            }
        }
        kinds.into_iter().zip(w).rev().find(|(_, wk)| *wk > 0.0).map_or(InputKind::LightLess, |(k, _)| k)
    }
}

/// Input kinds, as the paper's Table 3 splits them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[repr(u8)]
pub enum InputKind {
    /// No lighting: the albedo itself (confidence 0).
    LightLess = 0,
    /// Realistic lighting (confidence 1).
    Realistic = 1,
    /// Inconsistent lighting: stitched and partly degraded (confidence 1 on the clean part).
    Unrealistic = 2,
    /// A texture-less mesh: grey clay shading only (confidence 0), so the caption alone
    /// decides the materials.
    TextureLess = 3,
    /// The albedo under a smooth random gain (confidence 0): a scan after de-lighting, whose
    /// residual light is low-frequency.
    DeLit = 4,
}

/// A texture-less view's input image ([`matany_models::compact::clay_shade`]) from u8 passes.
pub fn clay_image(normal: &[[u8; 3]], mask: &[u8], l: [f32; 3]) -> Vec<[u8; 3]> {
    normal.iter().zip(mask).map(|(n, &m)| [to_u8(matany_models::compact::clay_shade(n.map(|c| c as f32 / 255.0), m as f32 / 255.0, l)); 3]).collect()
}

/// A light direction for [`clay_image`]: upper front, slightly to one side.
pub fn clay_light(rng: &mut Rng) -> [f32; 3] {
    let v = [rng.range(-0.6, 0.6), rng.range(0.1, 0.7), 1.0];
    let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    v.map(|c| c / len)
}

/// Errors from dataset writing and reading.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file operation failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// An environment map failed to load.
    #[error(transparent)]
    Render(#[from] matany_render::RenderError),
    /// A shard, mesh or setting the user gave is malformed.
    #[error("{0}")]
    Invalid(String),
    /// A model or an output failed while running.
    #[error("{0}")]
    Runtime(String),
    /// Cancelled through the progress callback.
    #[error("cancelled")]
    Cancelled,
}

impl DatasetError {
    /// Whether what the user gave is at fault (a missing or malformed shard, mesh or setting,
    /// a folder that cannot be read or written): the CLI exits 2 for these, 1 otherwise.
    pub fn is_bad_input(&self) -> bool {
        match self {
            DatasetError::Io { source, .. } => matches!(
                source.kind(),
                std::io::ErrorKind::NotFound
                    | std::io::ErrorKind::InvalidData
                    | std::io::ErrorKind::UnexpectedEof
                    | std::io::ErrorKind::PermissionDenied
                    | std::io::ErrorKind::IsADirectory
                    | std::io::ErrorKind::NotADirectory
            ),
            DatasetError::Invalid(_) => true,
            DatasetError::Render(e) => e.is_bad_input(),
            DatasetError::Candle(_) | DatasetError::Runtime(_) | DatasetError::Cancelled => false,
        }
    }
}

/// Height field (in texture space) to a tangent-space normal map, OpenGL +Y, by central
/// differences; `strength` scales the slopes (height units per texel).
fn height_to_normals(h: &[f32], size: usize, strength: f32) -> Vec<[f32; 3]> {
    let at = |x: i64, y: i64| h[(y.clamp(0, size as i64 - 1) as usize) * size + x.clamp(0, size as i64 - 1) as usize];
    (0..size * size)
        .map(|i| {
            let (x, y) = ((i % size) as i64, (i / size) as i64);
            let du = (at(x + 1, y) - at(x - 1, y)) * 0.5;
            // Rows grow downward; tangent-space +Y points up the image.
            let dv = (at(x, y - 1) - at(x, y + 1)) * 0.5;
            let n = normalize([-du * strength, -dv * strength, 1.0]);
            n.map(|c| c * 0.5 + 0.5)
        })
        .collect()
}

/// The object's maps baked from its solid textures into a `size`² atlas, attached as
/// textures (one shared set for every part). Returns the textured mesh.
fn texture_object(mesh: &Mesh, materials: &[crate::materials::ProceduralMaterial], size: u32) -> Mesh {
    let atlas = UvAtlas::new(mesh, size);
    let n = atlas.len();
    let mut albedo = Image::new(size, size, [0.0; 4]);
    let mut mr = Image::new(size, size, [0.0; 4]);
    let mut height = Image::new(size, size, [0.0; 4]);
    let samples: Vec<Option<crate::materials::Sample>> = (0..n)
        .into_par_iter()
        .map(|i| atlas.in_chart(i).then(|| materials[mesh.material_ids[atlas.triangle[i] as usize] as usize].sample(atlas.position[i])))
        .collect();
    let mut known = vec![false; n];
    for (i, s) in samples.iter().enumerate() {
        if let Some(s) = s {
            albedo.pixels[i] = [s.albedo[0], s.albedo[1], s.albedo[2], 1.0];
            mr.pixels[i] = [1.0, s.roughness, s.metallic, 1.0];
            height.pixels[i] = [s.height, 0.0, 0.0, 1.0];
            known[i] = true;
        }
    }
    {
        let mut maps = [&mut albedo, &mut mr, &mut height];
        let mut k = known.clone();
        matany_texture::fill_all_maps(&mut maps, &mut k, &atlas, 4);
    }
    let h: Vec<f32> = height.pixels.iter().map(|p| p[0]).collect();
    let normals = height_to_normals(&h, size as usize, size as f32 / 64.0);
    let to8 = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    let albedo_img = image::RgbaImage::from_fn(size, size, |x, y| {
        let p = albedo.get(x, y);
        image::Rgba([
            to8(matany_mesh::color::linear_to_srgb(p[0])),
            to8(matany_mesh::color::linear_to_srgb(p[1])),
            to8(matany_mesh::color::linear_to_srgb(p[2])),
            255,
        ])
    });
    let mr_img = image::RgbImage::from_fn(size, size, |x, y| {
        let p = mr.get(x, y);
        image::Rgb([255, to8(p[1]), to8(p[2])])
    });
    let n_img = image::RgbImage::from_fn(size, size, |x, y| {
        let p = normals[(y * size + x) as usize];
        image::Rgb([to8(p[0]), to8(p[1]), to8(p[2])])
    });
    let mut out = mesh.clone();
    out.textures = vec![
        Texture { name: "albedo".into(), image: Arc::new(DynamicImage::ImageRgba8(albedo_img)), source: None },
        Texture { name: "mr".into(), image: Arc::new(DynamicImage::ImageRgb8(mr_img)), source: None },
        Texture { name: "normal".into(), image: Arc::new(DynamicImage::ImageRgb8(n_img)), source: None },
    ];
    for m in &mut out.materials {
        m.base_color_factor = [1.0; 4];
        m.metallic_factor = 1.0;
        m.roughness_factor = 1.0;
        m.base_color_texture = Some(TextureRef::uv0(0));
        m.metallic_roughness_texture = Some(TextureRef::uv0(1));
        m.normal_texture = Some(TextureRef::uv0(2));
    }
    out
}

/// A real asset turned about +Y by a random angle and tilted a little (its normals and
/// tangents with it), renormalized.
fn rotated(mesh: &Mesh, rng: &mut Rng) -> Mesh {
    let (a, tilt) = (rng.range(0.0, std::f32::consts::TAU), rng.range(-0.3, 0.3));
    let (sa, ca, st, ct) = (a.sin(), a.cos(), tilt.sin(), tilt.cos());
    let rot = |v: [f32; 3]| {
        let y = [ca * v[0] + sa * v[2], v[1], -sa * v[0] + ca * v[2]];
        [y[0], ct * y[1] - st * y[2], st * y[1] + ct * y[2]]
    };
    let mut m = mesh.clone();
    m.positions.iter_mut().for_each(|p| *p = rot(*p));
    m.normals.iter_mut().for_each(|n| *n = rot(*n));
    m.tangents.iter_mut().for_each(|t| {
        let r = rot([t[0], t[1], t[2]]);
        *t = [r[0], r[1], r[2], t[3]];
    });
    m.normalize();
    m.to_world = matany_mesh::Similarity::IDENTITY;
    m
}

/// Loads the training assets: normalized, with a unique atlas (textures re-baked when their
/// UVs overlap), named by their folder.
pub fn load_assets(paths: &[PathBuf]) -> Result<Vec<(String, Mesh)>, DatasetError> {
    paths
        .iter()
        .map(|p| {
            let mut m = matany_formats::load(p, &Default::default()).map_err(|e| DatasetError::Invalid(e.to_string()))?.mesh;
            m.normalize();
            if matany_mesh::uv::needs_unwrap(&m, matany_mesh::uv::UnwrapPolicy::Auto, matany_mesh::uv::UvPurpose::Bake).is_some() {
                m = unwrap(&m, &UnwrapOptions::for_size(512), &|_, _, _| true).map_err(|e| DatasetError::Runtime(e.to_string()))?.0;
            }
            let name = p.parent().and_then(|d| d.file_name()).map(|n| n.to_string_lossy().replace(['_', '-'], " ")).unwrap_or_default();
            Ok((format!("a {name}"), m))
        })
        .collect()
}

/// Points on the hemisphere around direction `axis` (polar angle ≤ 60°), as the supplement
/// places lights "rotated with the camera".
fn around(axis: Vec3, rng: &mut Rng) -> Vec3 {
    let theta = rng.range(0.0, 60f32.to_radians());
    let phi = rng.range(0.0, std::f32::consts::TAU);
    let (t, b) = matany_render::math::basis(axis);
    normalize(std::array::from_fn(|k| theta.cos() * axis[k] + theta.sin() * (phi.cos() * t[k] + phi.sin() * b[k])))
}

/// The supplement's lighting recipes in matany's units. The paper's scenes have extent 2 (ours
/// 1), so distances halve and, for the same irradiance, powers quarter.
fn random_lighting(kind: usize, camera_dir: Vec3, rng: &mut Rng, envs: &[Arc<Environment>]) -> Lighting {
    let mut l = Lighting { light_samples: 4, ..Lighting::default() };
    match kind {
        0 => {
            let n = 1 + rng.below(3);
            let total = rng.range(900.0, 2400.0) / 4.0;
            for _ in 0..n {
                let d = around(camera_dir, rng);
                l.lights.push(Light::Point { position: scale(d, rng.range(2.0, 2.5)), power: total / n as f32, color: [1.0; 3], radius: rng.range(0.12, 0.5) });
            }
            l.environment = Some(Environment::uniform([1.0; 3], 0.1));
        }
        1 => {
            let d = around(camera_dir, rng);
            let p = scale(d, rng.range(2.0, 2.5));
            l.lights.push(Light::area_facing(p, [0.0; 3], rng.range(1.5, 5.0), rng.range(1000.0, 2000.0) / 4.0));
            l.environment = Some(Environment::uniform([1.0; 3], 0.1));
        }
        2 => l.environment = Some(Environment::uniform([1.0; 3], rng.range(0.5, 3.0))),
        _ => {
            if envs.is_empty() {
                l.environment = Some(Environment::uniform([1.0; 3], rng.range(0.5, 3.0)));
            } else {
                let mut e = (*envs[rng.below(envs.len())]).clone();
                e.rotation = rng.range(0.0, std::f32::consts::TAU);
                e.strength = rng.range(0.6, 1.6);
                l.environment = Some(e);
            }
        }
    }
    l
}

/// A soft random region (union of discs) for stitching and masking.
fn blob_mask(size: usize, rng: &mut Rng) -> Vec<bool> {
    let discs: Vec<([f32; 2], f32)> = (0..1 + rng.below(3)).map(|_| ([rng.unit(), rng.unit()], rng.range(0.2, 0.5))).collect();
    (0..size * size)
        .map(|i| {
            let p = [((i % size) as f32 + 0.5) / size as f32, ((i / size) as f32 + 0.5) / size as f32];
            discs.iter().any(|(c, r)| (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) < r * r)
        })
        .collect()
}

/// Blur (3×3 box, `passes` times) and colour shift: the degradations of the simulation.
fn degrade(img: &mut [[f32; 3]], size: usize, rng: &mut Rng) {
    let passes = rng.below(3);
    for _ in 0..passes {
        let src = img.to_vec();
        for y in 0..size {
            for x in 0..size {
                let mut acc = [0.0f32; 3];
                let mut n = 0.0;
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                        if nx >= 0 && ny >= 0 && (nx as usize) < size && (ny as usize) < size {
                            let c = src[ny as usize * size + nx as usize];
                            for k in 0..3 {
                                acc[k] += c[k];
                            }
                            n += 1.0;
                        }
                    }
                }
                img[y * size + x] = acc.map(|a| a / n);
            }
        }
    }
    let gain = [rng.range(0.7, 1.3), rng.range(0.7, 1.3), rng.range(0.7, 1.3)];
    let offset = rng.range(-0.08, 0.08);
    for p in img.iter_mut() {
        *p = std::array::from_fn(|k| (p[k] * gain[k] + offset).clamp(0.0, 1.0));
    }
}

/// The albedo pass (linear, straight alpha over white) under a smooth random gain of up to
/// ±25 % (a bilinear 3×3 field, grey): the low-frequency light de-lighting leaves in a scan.
fn residual_light(albedo: &Image, size: usize, rng: &mut Rng) -> Vec<[u8; 3]> {
    let amp = rng.range(0.05, 0.25);
    let field: Vec<f32> = (0..9).map(|_| 1.0 + amp * (2.0 * rng.unit() - 1.0)).collect();
    albedo
        .pixels
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let (x, y) = ((i % size) as f32 / size as f32 * 2.0, (i / size) as f32 / size as f32 * 2.0);
            let (x0, y0) = ((x as usize).min(1), (y as usize).min(1));
            let (fx, fy) = (x - x0 as f32, y - y0 as f32);
            let at = |dx: usize, dy: usize| field[(y0 + dy) * 3 + x0 + dx];
            let g = (at(0, 0) * (1.0 - fx) + at(1, 0) * fx) * (1.0 - fy) + (at(0, 1) * (1.0 - fx) + at(1, 1) * fx) * fy;
            let a = p[3];
            std::array::from_fn(|k| to_u8(matany_mesh::color::linear_to_srgb(((p[k] * g).clamp(0.0, 1.0) * a + (1.0 - a)).clamp(0.0, 1.0))))
        })
        .collect()
}

/// A copy of `mesh` whose base-colour textures have their hue turned by up to `amount`
/// turns and their value scaled by up to ±`amount`·2 (the same shift for every texture):
/// so that the estimator learns materials from more than one asset's exact colours.
fn jitter_albedo(mesh: &Mesh, amount: f32, rng: &mut Rng) -> Mesh {
    if amount <= 0.0 {
        return mesh.clone();
    }
    let hue = rng.range(-amount, amount);
    let gain = 1.0 + rng.range(-2.0 * amount, 2.0 * amount);
    let mut out = mesh.clone();
    let used: std::collections::BTreeSet<usize> = mesh.materials.iter().filter_map(|m| m.base_color_texture.map(|r| r.texture)).collect();
    for t in used {
        let mut img = mesh.textures[t].image.to_rgba8();
        for p in img.pixels_mut() {
            let c = [p.0[0], p.0[1], p.0[2]].map(|v| v as f32 / 255.0);
            let (h, s, v) = rgb_to_hsv(c);
            let rgb = crate::materials::hsv_to_rgb((h + hue).rem_euclid(1.0), s, (v * gain).clamp(0.0, 1.0));
            for k in 0..3 {
                p.0[k] = to_u8(rgb[k]);
            }
        }
        out.textures[t] = Texture { name: mesh.textures[t].name.clone(), image: Arc::new(DynamicImage::ImageRgba8(img)), source: None };
    }
    out
}

fn rgb_to_hsv(c: [f32; 3]) -> (f32, f32, f32) {
    let max = c[0].max(c[1]).max(c[2]);
    let min = c[0].min(c[1]).min(c[2]);
    let d = max - min;
    let h = if d <= 1e-6 {
        0.0
    } else if max == c[0] {
        ((c[1] - c[2]) / d).rem_euclid(6.0) / 6.0
    } else if max == c[1] {
        ((c[2] - c[0]) / d + 2.0) / 6.0
    } else {
        ((c[0] - c[1]) / d + 4.0) / 6.0
    };
    (h, if max > 0.0 { d / max } else { 0.0 }, max)
}

/// One estimator sample: everything as display-encoded u8 images of `size`².
pub struct ViewSample {
    /// Input image (sRGB).
    pub image: Vec<[u8; 3]>,
    /// Camera-space normal (n + 1)/2.
    pub normal: Vec<[u8; 3]>,
    /// Illumination confidence (255 = trust the lighting).
    pub confidence: Vec<u8>,
    /// Object coverage.
    pub mask: Vec<u8>,
    /// Ground truth albedo (sRGB), rm (1, r, m), bump (tangent normal).
    pub albedo: Vec<[u8; 3]>,
    /// Ground-truth roughness-metallic.
    pub rm: Vec<[u8; 3]>,
    /// Ground-truth bump.
    pub bump: Vec<[u8; 3]>,
    /// Input kind.
    pub kind: InputKind,
}

/// One refiner sample in UV space.
pub struct UvSample {
    /// Degraded, masked coarse maps (albedo sRGB, rm, bump) and the ground truth.
    pub coarse: [Vec<[u8; 3]>; 3],
    /// Ground truth maps.
    pub truth: [Vec<[u8; 3]>; 3],
    /// The CCM.
    pub ccm: Vec<[u8; 3]>,
    /// 255 where coarse texels are trustworthy.
    pub confidence: Vec<u8>,
    /// Chart coverage.
    pub chart: Vec<u8>,
}

/// Everything made for one object.
pub struct ObjectSamples {
    /// Caption.
    pub caption: String,
    /// One per training camera.
    pub views: Vec<ViewSample>,
    /// The refiner sample.
    pub uv: UvSample,
}

fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

fn rgb8(img: &Image, srgb: bool, background: [f32; 3]) -> Vec<[u8; 3]> {
    img.pixels
        .iter()
        .map(|p| {
            let a = p[3];
            std::array::from_fn(|k| {
                // Composite the (straight-alpha) colour over the background.
                let c = p[k] * a + background[k] * (1.0 - a);
                to_u8(if srgb { matany_mesh::color::linear_to_srgb(c.clamp(0.0, 1.0)) } else { c })
            })
        })
        .collect()
}

/// Renders every sample of object `index`.
pub fn object_samples(opts: &DatasetOptions, index: u64, envs: &[Arc<Environment>], assets: &[(String, Mesh)]) -> ObjectSamples {
    let mut rng = Rng::child(opts.seed ^ 0xA5A5, index);
    let (textured, caption) = if (index as usize) < opts.objects || assets.is_empty() {
        let obj = generate(opts.seed, index);
        let (unwrapped, _) = unwrap(&obj.mesh, &UnwrapOptions::for_size(256), &|_, _, _| true).unwrap_or_else(|_| (obj.mesh.clone(), Default::default()));
        (texture_object(&unwrapped, &obj.materials, 256), obj.caption)
    } else {
        let (name, mesh) = &assets[(index as usize - opts.objects) % assets.len()];
        let turned = rotated(mesh, &mut rng);
        (jitter_albedo(&turned, opts.albedo_jitter, &mut rng), name.clone())
    };
    let materials = Materials::new(&textured);
    let bvh = matany_render::bvh::Bvh::new(&textured.positions, &textured.triangles);
    let s = opts.view_size;
    let n = (s * s) as usize;
    let white = [1.0f32; 3];
    let mut views = Vec::new();
    for cam in training_rig() {
        let view_opts = ViewOptions {
            size: s,
            supersample: 2,
            background: [1.0, 1.0, 1.0, 0.0],
            lit_background: Background::Transparent,
            tone_map: ToneMap::Filmic,
            seed: rng.next_u64() as u32,
            exposure: 0.0,
        };
        let passes = [Pass::Albedo, Pass::RoughnessMetallic, Pass::Bump, Pass::Normal, Pass::Mask];
        let unlit = render_view(&textured, &materials, &cam, &passes, &Lighting::default(), None, &view_opts);
        let get = |p: Pass| unlit.iter().find(|(q, _)| *q == p).map(|(_, i)| i.clone()).unwrap_or_else(|| Image::new(s, s, [0.0; 4]));
        let mask_img = get(Pass::Mask);
        let mask: Vec<u8> = mask_img.pixels.iter().map(|p| to_u8(p[3])).collect();
        let albedo_img = get(Pass::Albedo);
        let albedo = rgb8(&albedo_img, true, white);
        let rm = rgb8(&get(Pass::RoughnessMetallic), false, white);
        let bump = rgb8(&get(Pass::Bump), false, white);
        let normal = rgb8(&get(Pass::Normal), false, white);
        let camera_dir = cam.back;
        let lit = |rng: &mut Rng| {
            let kind = rng.below(4);
            let lighting = random_lighting(kind, camera_dir, rng, envs);
            let img = render_view(&textured, &materials, &cam, &[Pass::Lit], &lighting, Some(&bvh), &view_opts).remove(0).1;
            img.pixels
                .iter()
                .map(|p| std::array::from_fn::<f32, 3, _>(|k| matany_mesh::color::linear_to_srgb((p[k] * p[3] + (1.0 - p[3])).clamp(0.0, 1.0))))
                .collect::<Vec<[f32; 3]>>()
        };
        let (image, confidence, kind) = match opts.mix.pick(rng.unit()) {
            InputKind::LightLess => (albedo.clone(), vec![0u8; n], InputKind::LightLess),
            InputKind::DeLit => (residual_light(&albedo_img, s as usize, &mut rng), vec![0u8; n], InputKind::DeLit),
            InputKind::TextureLess => {
                let l = clay_light(&mut rng);
                (clay_image(&normal, &mask, l), vec![0u8; n], InputKind::TextureLess)
            }
            InputKind::Realistic => {
                let img = lit(&mut rng);
                (img.iter().map(|c| c.map(to_u8)).collect(), vec![255u8; n], InputKind::Realistic)
            }
            InputKind::Unrealistic => {
                // Two lightings stitched; one part degraded; confidence marks the clean part.
                let a = lit(&mut rng);
                let mut b = lit(&mut rng);
                degrade(&mut b, s as usize, &mut rng);
                let region = blob_mask(s as usize, &mut rng);
                let img: Vec<[u8; 3]> = (0..n).map(|i| if region[i] { b[i] } else { a[i] }.map(to_u8)).collect();
                (img, region.iter().map(|&r| if r { 0 } else { 255 }).collect(), InputKind::Unrealistic)
            }
        };
        views.push(ViewSample { image, normal, confidence, mask: mask.clone(), albedo, rm, bump, kind });
    }
    // Refiner sample: ground-truth UV maps, the CCM, and a degraded, masked copy.
    let u = opts.uv_size;
    let atlas = UvAtlas::new(&textured, u);
    let un = atlas.len();
    // Ground truth per texel from the material itself (textures and factors alike).
    let surf: Vec<Option<matany_render::material::Surface>> =
        (0..un).into_par_iter().map(|i| atlas.in_chart(i).then(|| materials.surface(atlas.triangle[i], atlas.bary[i], atlas.normal[i]))).collect();
    let mut truth: [Vec<[u8; 3]>; 3] = [vec![[255; 3]; un], vec![[255, 255, 0]; un], vec![[128, 128, 255]; un]];
    for (i, s) in surf.iter().enumerate() {
        if let Some(s) = s {
            truth[0][i] = s.base_color.map(|c| to_u8(matany_mesh::color::linear_to_srgb(c.clamp(0.0, 1.0))));
            truth[1][i] = [255, to_u8(s.roughness), to_u8(s.metallic)];
            truth[2][i] = s.normal_ts.map(|c| to_u8(c * 0.5 + 0.5));
        }
    }
    let ccm_img = atlas.ccm(5);
    let ccm: Vec<[u8; 3]> = ccm_img.pixels.iter().map(|p| [to_u8(p[0]), to_u8(p[1]), to_u8(p[2])]).collect();
    let chart: Vec<u8> = (0..un).map(|i| if atlas.in_chart(i) { 255 } else { 0 }).collect();
    let holes = blob_mask(u as usize, &mut rng);
    let degraded_region = blob_mask(u as usize, &mut rng);
    let mut coarse = truth.clone();
    for map in coarse.iter_mut() {
        let mut f: Vec<[f32; 3]> = map.iter().map(|p| p.map(|c| c as f32 / 255.0)).collect();
        let mut d = f.clone();
        degrade(&mut d, u as usize, &mut rng);
        for i in 0..un {
            if degraded_region[i] {
                f[i] = d[i];
            }
            if holes[i] && rng.unit() < 0.9 {
                f[i] = [0.0; 3];
            }
        }
        *map = f.iter().map(|p| p.map(to_u8)).collect();
    }
    let confidence: Vec<u8> = (0..un).map(|i| if holes[i] || degraded_region[i] { 0 } else { 255 }).collect();
    ObjectSamples { caption, views, uv: UvSample { coarse, truth, ccm, confidence, chart } }
}

fn planes(data: &[Vec<[u8; 3]>], size: u32) -> Result<Tensor, candle_core::Error> {
    let n = data.len();
    let s = size as usize;
    let mut flat = Vec::with_capacity(n * 3 * s * s);
    for img in data {
        for c in 0..3 {
            flat.extend(img.iter().map(|p| p[c]));
        }
    }
    Tensor::from_vec(flat, (n, 3, s, s), &Device::Cpu)
}

fn plane1(data: &[Vec<u8>], size: u32) -> Result<Tensor, candle_core::Error> {
    let s = size as usize;
    let flat: Vec<u8> = data.iter().flatten().copied().collect();
    Tensor::from_vec(flat, (data.len(), 1, s, s), &Device::Cpu)
}

/// Shard file names in a dataset folder, in order.
pub fn shard_paths(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    shards_named(dir, "views-")
}

/// The `PREFIX*.safetensors` shards of a dataset folder, sorted.
pub fn shards_named(dir: &Path, prefix: &str) -> Result<Vec<PathBuf>, DatasetError> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|source| DatasetError::Io { path: dir.to_path_buf(), source })?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with(prefix) && n.ends_with(".safetensors")))
        .collect();
    v.sort();
    Ok(v)
}

/// Writes the dataset to `dir`: `views-NNNNN.safetensors` (estimator), `uv-NNNNN.safetensors`
/// (refiner), `captions-NNNNN.json`, and `dataset.json`. `progress(done, total)` may return
/// false to cancel.
pub fn write_dataset(dir: &Path, opts: &DatasetOptions, progress: &(dyn Fn(usize, usize) -> bool + Sync)) -> Result<(), DatasetError> {
    std::fs::create_dir_all(dir).map_err(|source| DatasetError::Io { path: dir.to_path_buf(), source })?;
    // Without maps, the three built-in environments: the data never depends on the folder
    // the command runs in.
    let envs: Vec<Arc<Environment>> = if opts.environments.is_empty() {
        matany_render::preview::builtin_environments().map_err(|e| DatasetError::Runtime(e.to_string()))?.into_iter().map(|e| Arc::new(e.environment)).collect()
    } else {
        opts.environments.iter().map(|p| EquirectMap::open(p, 1 << 24).map(|m| Arc::new(Environment::from_map(m, 1.0)))).collect::<Result<_, _>>()?
    };
    let vocab = Vocabulary::default();
    let assets = load_assets(&opts.assets)?;
    let total = opts.objects + assets.len() * opts.asset_repeats;
    let done = std::sync::atomic::AtomicUsize::new(0);
    let shards = total.div_ceil(opts.shard_objects.max(1));
    for shard in 0..shards {
        let range = shard * opts.shard_objects..((shard + 1) * opts.shard_objects).min(total);
        let objects: Vec<ObjectSamples> = range
            .clone()
            .into_par_iter()
            .map(|i| {
                let o = object_samples(opts, i as u64, &envs, &assets);
                let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress(d, total);
                o
            })
            .collect();
        if !progress(done.load(std::sync::atomic::Ordering::Relaxed), total) {
            return Err(DatasetError::Cancelled);
        }
        let views: Vec<&ViewSample> = objects.iter().flat_map(|o| o.views.iter()).collect();
        let s = opts.view_size;
        let mut t: HashMap<String, Tensor> = HashMap::new();
        t.insert("image".into(), planes(&views.iter().map(|v| v.image.clone()).collect::<Vec<_>>(), s)?);
        t.insert("normal".into(), planes(&views.iter().map(|v| v.normal.clone()).collect::<Vec<_>>(), s)?);
        t.insert("albedo".into(), planes(&views.iter().map(|v| v.albedo.clone()).collect::<Vec<_>>(), s)?);
        t.insert("rm".into(), planes(&views.iter().map(|v| v.rm.clone()).collect::<Vec<_>>(), s)?);
        t.insert("bump".into(), planes(&views.iter().map(|v| v.bump.clone()).collect::<Vec<_>>(), s)?);
        t.insert("confidence".into(), plane1(&views.iter().map(|v| v.confidence.clone()).collect::<Vec<_>>(), s)?);
        t.insert("mask".into(), plane1(&views.iter().map(|v| v.mask.clone()).collect::<Vec<_>>(), s)?);
        t.insert("kind".into(), Tensor::from_vec(views.iter().map(|v| v.kind as u8).collect::<Vec<u8>>(), views.len(), &Device::Cpu)?);
        let tokens: Vec<u32> = objects.iter().flat_map(|o| std::iter::repeat_n(vocab.encode(&o.caption), o.views.len()).flatten()).collect();
        t.insert("tokens".into(), Tensor::from_vec(tokens, (views.len(), matany_models::compact::MAX_WORDS), &Device::Cpu)?);
        let path = dir.join(format!("views-{shard:05}.safetensors"));
        save_atomic(&t, &path)?;
        let u = opts.uv_size;
        let mut t: HashMap<String, Tensor> = HashMap::new();
        for (k, name) in ["albedo", "rm", "bump"].iter().enumerate() {
            t.insert(format!("coarse_{name}"), planes(&objects.iter().map(|o| o.uv.coarse[k].clone()).collect::<Vec<_>>(), u)?);
            t.insert(format!("truth_{name}"), planes(&objects.iter().map(|o| o.uv.truth[k].clone()).collect::<Vec<_>>(), u)?);
        }
        t.insert("ccm".into(), planes(&objects.iter().map(|o| o.uv.ccm.clone()).collect::<Vec<_>>(), u)?);
        t.insert("confidence".into(), plane1(&objects.iter().map(|o| o.uv.confidence.clone()).collect::<Vec<_>>(), u)?);
        t.insert("chart".into(), plane1(&objects.iter().map(|o| o.uv.chart.clone()).collect::<Vec<_>>(), u)?);
        save_atomic(&t, &dir.join(format!("uv-{shard:05}.safetensors")))?;
        let captions: Vec<&str> = objects.iter().map(|o| o.caption.as_str()).collect();
        let cpath = dir.join(format!("captions-{shard:05}.json"));
        matany_mesh::files::write_atomic(&cpath, serde_json::to_string_pretty(&captions).unwrap_or_default().as_bytes())
            .map_err(|e| DatasetError::Runtime(e.to_string()))?;
    }
    let meta = serde_json::json!({
        "objects": opts.objects, "assets": opts.assets, "asset_repeats": opts.asset_repeats, "mix": opts.mix, "albedo_jitter": opts.albedo_jitter, "total_objects": total, "seed": opts.seed, "view_size": opts.view_size, "uv_size": opts.uv_size,
        "views_per_object": 10, "shards": shards, "environments": if opts.environments.is_empty() { serde_json::json!(["built-in: studio", "built-in: sky", "built-in: sunset"]) } else { serde_json::json!(opts.environments) },
        "vocabulary": vocab.words(),
    });
    matany_mesh::files::write_atomic(&dir.join("dataset.json"), serde_json::to_string_pretty(&meta).unwrap_or_default().as_bytes())
        .map_err(|e| DatasetError::Runtime(e.to_string()))?;
    Ok(())
}

fn save_atomic(t: &HashMap<String, Tensor>, path: &Path) -> Result<(), DatasetError> {
    let tmp = path.with_extension("partial");
    candle_core::safetensors::save(t, &tmp)?;
    std::fs::rename(&tmp, path).map_err(|source| DatasetError::Io { path: path.to_path_buf(), source })
}
