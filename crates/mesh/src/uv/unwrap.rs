//! Automatic UV unwrapping with `uvunwrap` (pure Rust, xatlas-style segmentation, LSCM/ARAP,
//! shape packing, parallel), and carrying existing textures over to the new atlas.
//!
//! `uvunwrap` is used rather than xatlas because the `xatlas-rs` bindings do not link on Linux
//! (MSVC-mangled symbols) and because it is deterministic across thread counts.

use std::sync::Arc;

use image::DynamicImage;
use rayon::prelude::*;

use crate::color::{Srgb8Encoder, decode_linear, linear_to_srgb};
use crate::error::{MeshError, Result};
use crate::math::{dot, normalized, sub};
use crate::mesh::{Mesh, Texture, TextureRef, TextureRole};
use crate::uv::analysis::{UvProblem, UvPurpose, UvReport, UvThresholds};
use crate::uv::raster::{EMPTY, rasterize};

/// When to replace UV0 with a fresh atlas.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum UnwrapPolicy {
    /// When UV0 is unusable for its purpose (see [`UvPurpose`]).
    #[default]
    Auto,
    /// Always.
    Always,
    /// Never.
    Never,
}

/// Settings for [`unwrap`].
#[derive(Clone, Copy, Debug)]
pub struct UnwrapOptions {
    /// Atlas (and re-baked texture) size in texels, square.
    pub texture_size: u32,
    /// Empty texels around each chart; charts are at least twice this apart.
    pub padding: u32,
    /// uvunwrap's chart-flatness angle (degrees).
    pub max_chart_angle: f32,
    /// Pack charts in rows (several times faster, a less dense atlas) instead of nesting
    /// their shapes.
    pub fast: bool,
    /// Re-bake only the base colour (a caller that replaces every other map).
    pub base_color_only: bool,
}

impl Default for UnwrapOptions {
    fn default() -> Self {
        UnwrapOptions { texture_size: 1024, padding: 4, max_chart_angle: 70.0, fast: false, base_color_only: false }
    }
}

impl UnwrapOptions {
    /// Options for a `size`² atlas with padding scaled to it (4 texels at 1024²).
    pub fn for_size(size: u32) -> Self {
        UnwrapOptions { texture_size: size, padding: (size / 256).clamp(2, 16), ..Self::default() }
    }

    /// Options for a `size`² atlas of a mesh with `triangles` triangles: row packing past
    /// 20,000 triangles, where nesting shapes gets slow for little gain (the 94.7K-triangle
    /// FlightHelmet at 2048²: 11.2 s and 30.4 % of the atlas used, rows 1.3 s and 29.0 %).
    pub fn for_mesh(size: u32, triangles: usize) -> Self {
        UnwrapOptions { fast: triangles > 20_000, ..Self::for_size(size) }
    }
}

/// What [`unwrap`] did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct UnwrapStats {
    /// Charts in the atlas.
    pub charts: u32,
    /// Fraction of the atlas covered by charts.
    pub utilization: f32,
    /// Vertices before and after (seams duplicate vertices).
    pub vertices_before: usize,
    /// Vertices after unwrapping.
    pub vertices_after: usize,
    /// Textures re-baked into the new atlas.
    pub textures_rebaked: usize,
    /// For each vertex of the unwrapped mesh, the input vertex it copies (seams duplicate
    /// vertices): what carries any other per-vertex attribute of the input over.
    #[serde(skip)]
    pub vertex_sources: Vec<u32>,
}

/// Decides whether `mesh` needs a new atlas under `policy` for `purpose`; returns the reason
/// if so.
pub fn needs_unwrap(mesh: &Mesh, policy: UnwrapPolicy, purpose: UvPurpose) -> Option<String> {
    match policy {
        UnwrapPolicy::Never => None,
        UnwrapPolicy::Always => Some("unwrapping was requested".into()),
        UnwrapPolicy::Auto => {
            let report = UvReport::of(mesh);
            report.problem(purpose, &UvThresholds::default()).map(|p| match p {
                UvProblem::Overlapping => format!("{p} ({:.1} % of texels claimed twice)", 100.0 * report.overlap_fraction),
                UvProblem::Degenerate => format!("{p} ({} of {})", report.degenerate_triangles, report.triangles),
                p => p.to_string(),
            })
        }
    }
}

/// Largest page charts are packed on (see [`unwrap`]).
const PACK_SIZE: u32 = 2048;

/// Replaces UV0 with a new non-overlapping atlas in [0, 1]², duplicating vertices along seams.
///
/// Textures the materials use are re-baked into the new atlas (one texture per role, shared by
/// all materials: charts of different materials never overlap), so the mesh looks the same.
/// Tangents are dropped (they belong to the old UVs). `progress` receives (stage, done, total)
/// and may return false to cancel.
pub fn unwrap(mesh: &Mesh, options: &UnwrapOptions, progress: &(dyn Fn(&str, usize, Option<usize>) -> bool + Sync)) -> Result<(Mesh, UnwrapStats)> {
    let size = options.texture_size.max(8);
    let indices: Vec<u32> = mesh.triangles.iter().flatten().copied().collect();
    let input = uvunwrap::MeshInput { face_materials: Some(&mesh.material_ids), ..uvunwrap::MeshInput::new(&mesh.positions, &indices) };
    // Charts are packed at most at 2048²: the layout is the same at any resolution (UVs are
    // in [0, 1]), packing time grows with the page, and the gutter scales up with the atlas.
    let pack = size.min(PACK_SIZE);
    let uv_options = uvunwrap::Options {
        padding: (options.padding * pack / size).max(1).min(pack / 4),
        density: uvunwrap::Density::Auto { page_size: pack },
        max_chart_angle: options.max_chart_angle,
        packing: if options.fast { uvunwrap::Packing::Fast } else { uvunwrap::Packing::Shape },
        ..uvunwrap::Options::default()
    };
    let atlas = uvunwrap::generate_with_progress(&[input], &uv_options, |p| {
        let stage = match p.stage {
            uvunwrap::Stage::Segmenting => "segmenting charts",
            uvunwrap::Stage::Parameterizing => "flattening charts",
            uvunwrap::Stage::Packing => "packing charts",
            _ => "building atlas",
        };
        progress(stage, p.done, p.total)
    })
    .map_err(|e| if matches!(e, uvunwrap::Error::Cancelled) { MeshError::Cancelled } else { MeshError::Unwrap(e) })?;
    let out = atlas.meshes.into_iter().next().ok_or(MeshError::Cancelled)?;

    // Pages (rare: only when charts cannot share one) are tiled side by side in one square;
    // a cropped single page keeps its texel density by scaling v to its height.
    let pages = atlas.page_count.max(1);
    let grid = (pages as f64).sqrt().ceil() as u32;
    let sy = atlas.height as f32 / atlas.width as f32;
    let place = |uv: [f32; 2], page: Option<u32>| -> [f32; 2] {
        let page = page.unwrap_or(0);
        let (gx, gy) = (page % grid, page / grid);
        let g = grid as f32;
        [(uv[0] + gx as f32) / g, (uv[1] * if pages == 1 { sy } else { 1.0 } + gy as f32) / g]
    };

    let mut new = Mesh {
        materials: mesh.materials.clone(),
        material_ids: mesh.material_ids.clone(),
        nodes: mesh.nodes.clone(),
        node_ids: mesh.node_ids.clone(),
        to_world: mesh.to_world,
        normals_computed: mesh.normals_computed,
        ..Mesh::default()
    };
    let xref: Vec<usize> = out.vertices.iter().map(|v| v.xref as usize).collect();
    new.positions = xref.iter().map(|&i| mesh.positions[i]).collect();
    if !mesh.normals.is_empty() {
        new.normals = xref.iter().map(|&i| mesh.normals[i]).collect();
    }
    if !mesh.colors.is_empty() {
        new.colors = xref.iter().map(|&i| mesh.colors[i]).collect();
    }
    let atlas_uv: Vec<[f32; 2]> = out.vertices.iter().map(|v| place(v.uv, v.page)).collect();
    new.triangles = out.indices.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();

    // Old UV sets, carried per new vertex, for re-baking.
    let old_sets: Vec<Vec<[f32; 2]>> = mesh.uv_sets.iter().map(|set| xref.iter().map(|&i| set[i]).collect()).collect();
    new.uv_sets = vec![atlas_uv];
    let textures_rebaked = rebake_textures(mesh, &mut new, &old_sets, size, options.padding, options.base_color_only)?;

    let stats = UnwrapStats {
        charts: atlas.chart_count,
        utilization: atlas.utilization,
        vertices_before: mesh.positions.len(),
        vertices_after: new.positions.len(),
        textures_rebaked,
        vertex_sources: xref.iter().map(|&i| i as u32).collect(),
    };
    new.check().map_err(|m| MeshError::Unusable { path: "unwrapped mesh".into(), message: m })?;
    Ok((new, stats))
}

/// The tangent-space basis of a triangle for normal maps: T along +u and B along −v in
/// glTF's v-down UVs (the OpenGL "+Y up" convention glTF normal maps use), both made
/// orthogonal to the surface normal `n`. None for a triangle with degenerate UVs.
fn tangent_frame(p: [[f32; 3]; 3], uv: [[f32; 2]; 3], n: Option<[f32; 3]>) -> Option<([f32; 3], [f32; 3])> {
    let n = n?;
    let (e1, e2) = (sub(p[1], p[0]), sub(p[2], p[0]));
    let (du1, dv1, du2, dv2) = (uv[1][0] - uv[0][0], uv[1][1] - uv[0][1], uv[2][0] - uv[0][0], uv[2][1] - uv[0][1]);
    let det = du1 * dv2 - du2 * dv1;
    if det.abs() < 1e-20 {
        return None;
    }
    let r = 1.0 / det;
    let dp_du: [f32; 3] = std::array::from_fn(|k| (e1[k] * dv2 - e2[k] * dv1) * r);
    let dp_dv: [f32; 3] = std::array::from_fn(|k| (e2[k] * du1 - e1[k] * du2) * r);
    let ortho = |v: [f32; 3]| {
        let d = dot(v, n);
        normalized(std::array::from_fn(|k| v[k] - d * n[k]))
    };
    Some((ortho(dp_du)?, ortho(dp_dv.map(|c| -c))?))
}

/// Bilinear sample with repeat wrapping, in linear light for sRGB roles (as GPUs filter).
fn sample_bilinear(img: &image::Rgba32FImage, uv: [f32; 2]) -> [f32; 4] {
    let (w, h) = img.dimensions();
    let x = uv[0] * w as f32 - 0.5;
    let y = uv[1] * h as f32 - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let at = |xi: f32, yi: f32| {
        let xi = (xi as i64).rem_euclid(w as i64) as u32;
        let yi = (yi as i64).rem_euclid(h as i64) as u32;
        img.get_pixel(xi, yi).0
    };
    let (a, b, c, d) = (at(x0, y0), at(x0 + 1.0, y0), at(x0, y0 + 1.0), at(x0 + 1.0, y0 + 1.0));
    std::array::from_fn(|k| (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy)
}

/// Re-bakes every texture role into the atlas; returns how many atlas textures were made.
fn rebake_textures(old: &Mesh, new: &mut Mesh, old_sets: &[Vec<[f32; 2]>], size: u32, padding: u32, base_color_only: bool) -> Result<usize> {
    let roles = [TextureRole::BaseColor, TextureRole::MetallicRoughness, TextureRole::Normal, TextureRole::Occlusion, TextureRole::Emissive];
    let slot = |m: &crate::mesh::Material, role: TextureRole| m.texture_slots().find(|(r, _)| *r == role).map(|(_, t)| t);
    let used: Vec<TextureRole> =
        roles.into_iter().filter(|&r| (!base_color_only || r == TextureRole::BaseColor) && old.materials.iter().any(|m| slot(m, r).is_some())).collect();
    if base_color_only {
        // The other maps are replaced by the caller: drop them rather than point at textures
        // that belong to the old UVs.
        for m in &mut new.materials {
            m.metallic_roughness_texture = None;
            m.normal_texture = None;
            m.occlusion_texture = None;
            m.emissive_texture = None;
        }
        new.textures.clear();
    }
    if used.is_empty() {
        return Ok(0);
    }
    let raster = rasterize(&new.uv_sets[0], &new.triangles, None, size, size);
    let mut linear_cache: std::collections::HashMap<(usize, bool), Arc<image::Rgba32FImage>> = Default::default();
    let mut made = 0;
    for role in used {
        let srgb = role.is_srgb();
        // Per material: the source texture in linear float and the UV set it samples.
        let sources: Vec<Option<(Arc<image::Rgba32FImage>, usize)>> = old
            .materials
            .iter()
            .map(|m| {
                slot(m, role).map(|TextureRef { texture, tex_coord }| {
                    let img = linear_cache.entry((texture, srgb)).or_insert_with(|| Arc::new(decode_linear(&old.textures[texture].image, srgb))).clone();
                    (img, tex_coord as usize)
                })
            })
            .collect();
        let sixteen = old
            .materials
            .iter()
            .filter_map(|m| slot(m, role))
            .any(|t| matches!(old.textures[t.texture].image.color().bytes_per_pixel() / old.textures[t.texture].image.color().channel_count(), 2 | 4));
        let is_normal = role == TextureRole::Normal;
        let texels: Vec<Option<[f32; 4]>> = (0..(size * size) as usize)
            .into_par_iter()
            .map(|i| {
                let t = raster.triangle[i];
                if t == EMPTY {
                    return None;
                }
                let m = new.material_ids[t as usize] as usize;
                let (img, set) = sources[m].as_ref()?;
                let b = raster.bary[i];
                let tri = new.triangles[t as usize];
                let uvs = &old_sets[*set];
                let lerp2 = |v: &[[f32; 2]]| [0, 1].map(|k| b[0] * v[tri[0] as usize][k] + b[1] * v[tri[1] as usize][k] + b[2] * v[tri[2] as usize][k]);
                let texel = sample_bilinear(img, lerp2(uvs));
                if !is_normal {
                    return Some(texel);
                }
                Some(rebaked_normal(new, t as usize, b, uvs, texel, old.materials[m].normal_scale))
            })
            .collect();
        let filled = crate::uv::dilate::dilate_owned(texels, size, size, padding.max(2) * 2);
        let image = encode_atlas(&filled, size, srgb, sixteen)?;
        let index = new.textures.len();
        new.textures.push(Texture { name: format!("atlas_{}", role.name()), image: Arc::new(image), source: None });
        for (m, mat) in new.materials.iter_mut().enumerate() {
            if sources[m].is_some() {
                attach(mat, role, index);
            }
        }
        made += 1;
    }
    Ok(made)
}

/// A tangent-space normal-map texel sampled through the old UVs (`uvs`) of triangle `t`,
/// re-expressed in the frame of the new UVs: tangent-space normals are relative to their UV
/// layout, so they go to object space through the old frame and come back through the new
/// one, with the material's normal scale applied on the way.
fn rebaked_normal(new: &Mesh, t: usize, b: [f32; 3], uvs: &[[f32; 2]], texel: [f32; 4], scale: f32) -> [f32; 4] {
    let tri = new.triangles[t];
    let corners = tri.map(|v| new.positions[v as usize]);
    let n = if new.normals.is_empty() {
        normalized(crate::normals::area_weighted_face_normal(corners[0], corners[1], corners[2]))
    } else {
        normalized(std::array::from_fn(|k| (0..3).map(|c| b[c] * new.normals[tri[c] as usize][k]).sum()))
    };
    let old_frame = tangent_frame(corners, tri.map(|v| uvs[v as usize]), n);
    let new_frame = tangent_frame(corners, tri.map(|v| new.uv_sets[0][v as usize]), n);
    let (Some(n), Some((t0, b0)), Some((t1, b1))) = (n, old_frame, new_frame) else { return texel };
    let ts = [(2.0 * texel[0] - 1.0) * scale, (2.0 * texel[1] - 1.0) * scale, 2.0 * texel[2] - 1.0];
    let obj: [f32; 3] = std::array::from_fn(|k| ts[0] * t0[k] + ts[1] * b0[k] + ts[2] * n[k]);
    let back = normalized([dot(obj, t1), dot(obj, b1), dot(obj, n)]).unwrap_or([0.0, 0.0, 1.0]);
    [back[0] * 0.5 + 0.5, back[1] * 0.5 + 0.5, back[2] * 0.5 + 0.5, texel[3]]
}

/// Linear texels (None: outside every chart, white) → an RGBA atlas image, sRGB-encoded for
/// colour roles, 16 bits when a source was.
fn encode_atlas(filled: &[Option<[f32; 4]>], size: u32, srgb: bool, sixteen: bool) -> Result<DynamicImage> {
    let encode = |c: f32, k: usize| if srgb && k < 3 { linear_to_srgb(c.clamp(0.0, 1.0)) } else { c.clamp(0.0, 1.0) };
    let unusable = || MeshError::Unusable { path: "atlas".into(), message: "image size".into() };
    // Encoded in parallel: at 4096² the sRGB curve per channel is seconds on one core.
    fn quantized<T: Copy + Default + Send>(filled: &[Option<[f32; 4]>], channel: &(dyn Fn(f32, usize) -> T + Sync)) -> Vec<T> {
        let mut raw = vec![T::default(); 4 * filled.len()];
        raw.par_chunks_mut(4).zip(filled.par_iter()).for_each(|(out, p)| {
            let p = p.unwrap_or([1.0; 4]);
            for k in 0..4 {
                out[k] = channel(p[k], k);
            }
        });
        raw
    }
    Ok(if sixteen {
        let raw = quantized(filled, &|c, k| (encode(c, k) * 65535.0).round() as u16);
        DynamicImage::ImageRgba16(image::ImageBuffer::from_raw(size, size, raw).ok_or_else(unusable)?)
    } else if srgb {
        // The 8-bit sRGB codes from exact tables, not the curve per channel.
        let srgb8 = Srgb8Encoder::default();
        let raw = quantized(filled, &|c, k| if k < 3 { srgb8.encode(c) } else { (c.clamp(0.0, 1.0) * 255.0).round() as u8 });
        DynamicImage::ImageRgba8(image::ImageBuffer::from_raw(size, size, raw).ok_or_else(unusable)?)
    } else {
        let raw = quantized(filled, &|c, k| (encode(c, k) * 255.0).round() as u8);
        DynamicImage::ImageRgba8(image::ImageBuffer::from_raw(size, size, raw).ok_or_else(unusable)?)
    })
}

/// Points `mat`'s `role` slot at atlas texture `index` (on UV set 0).
fn attach(mat: &mut crate::mesh::Material, role: TextureRole, index: usize) {
    let r = Some(TextureRef::uv0(index));
    match role {
        TextureRole::BaseColor => mat.base_color_texture = r,
        TextureRole::MetallicRoughness => mat.metallic_roughness_texture = r,
        TextureRole::Normal => {
            mat.normal_texture = r;
            // The scale was applied while re-baking.
            mat.normal_scale = 1.0;
        }
        TextureRole::Occlusion => mat.occlusion_texture = r,
        TextureRole::Emissive => mat.emissive_texture = r,
    }
}
