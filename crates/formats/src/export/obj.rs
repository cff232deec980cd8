//! OBJ + MTL + PNG writer, using the PBR MTL extensions the loader reads (Pr, Pm, Ke,
//! map_Pr, map_Pm, norm) so that a round trip keeps materials.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use image::DynamicImage;
use rayon::prelude::*;

use super::{ExportOptions, ExportReport, Staged, sanitize};
use matany_mesh::color::{linear_to_srgb, srgb_to_linear};
use matany_mesh::files::encode_png;
use matany_mesh::{AlphaMode, Material, Mesh, TextureRef};
use matany_mesh::{MeshError, Result};

/// One channel of a texture, scaled by a factor, as an 8- or 16-bit grey image (how MTL
/// stores roughness and metallic).
fn channel(img: &DynamicImage, c: usize, factor: f32) -> DynamicImage {
    let (w, h) = (img.width(), img.height());
    if matches!(img.color().bytes_per_pixel() / img.color().channel_count(), 2 | 4) {
        let rgba = img.to_rgba16();
        DynamicImage::ImageLuma16(image::ImageBuffer::from_fn(w, h, |x, y| {
            image::Luma([(rgba.get_pixel(x, y)[c] as f32 * factor).round().clamp(0.0, 65535.0) as u16])
        }))
    } else {
        let rgba = img.to_rgba8();
        DynamicImage::ImageLuma8(image::ImageBuffer::from_fn(w, h, |x, y| {
            image::Luma([(rgba.get_pixel(x, y)[c] as f32 * factor).round().clamp(0.0, 255.0) as u8])
        }))
    }
}

/// Multiplies a base-colour texture by its factor (in linear light, alpha linearly), since in
/// MTL a map replaces its scalar rather than being scaled by it.
fn with_factor(img: &DynamicImage, factor: [f32; 4], srgb: bool) -> DynamicImage {
    if factor == [1.0; 4] {
        return img.clone();
    }
    let mut rgba = img.to_rgba8();
    for p in rgba.pixels_mut() {
        for k in 0..4 {
            let v = p[k] as f32 / 255.0;
            let out = if srgb && k < 3 { linear_to_srgb(srgb_to_linear(v) * factor[k]) } else { v * factor[k] };
            p[k] = (out.clamp(0.0, 1.0) * 255.0).round() as u8;
        }
    }
    DynamicImage::ImageRgba8(rgba)
}

/// Writes `mesh` as `dest` (.obj) plus a .mtl and PNG textures beside it, all atomically.
pub fn write_obj(mesh: &Mesh, dest: &Path, options: &ExportOptions) -> Result<ExportReport> {
    mesh.check().map_err(|m| MeshError::Unusable { path: dest.to_path_buf(), message: m })?;
    let stem = sanitize(&dest.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default());
    let mtl_name = format!("{stem}.mtl");
    let warnings = lost_in_obj(mesh, options);
    let names = material_names(mesh);
    let (mtl, images) = mtl_library(mesh, &names, &stem);
    let obj = obj_text(mesh, options, &names, &mtl_name);
    let (files, bytes) = stage_files(dest, &images, &mtl_name, &mtl, &obj)?;
    Ok(ExportReport { files, bytes, warnings })
}

/// What the mesh holds that OBJ/MTL cannot, one warning each.
fn lost_in_obj(mesh: &Mesh, options: &ExportOptions) -> Vec<String> {
    let mut warnings = Vec::new();
    if mesh.uv_sets.len() > 1 {
        warnings.push("OBJ holds one UV set: TEXCOORD_1 and above were dropped".into());
    }
    if mesh.materials.iter().any(|m| m.texture_slots().any(|(_, t)| t.tex_coord != 0)) {
        warnings.push("textures sampled with a second UV set cannot be expressed in OBJ; they now use UV0".into());
    }
    if options.occlusion && mesh.materials.iter().any(|m| m.occlusion_texture.is_some()) {
        warnings.push("OBJ/MTL has no occlusion map; occlusion was not written".into());
    }
    warnings
}

/// Unique, file-safe material names, one per material: they name the texture files too.
fn material_names(mesh: &Mesh) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for (i, m) in mesh.materials.iter().enumerate() {
        let base = sanitize(if m.name.is_empty() { "material" } else { &m.name });
        let name = if names.contains(&base) { format!("{base}_{i}") } else { base };
        names.push(name);
    }
    names
}

/// The MTL text, and the images it refers to as (file name, image).
fn mtl_library(mesh: &Mesh, names: &[String], stem: &str) -> (String, Vec<(String, Arc<DynamicImage>)>) {
    let mut images: Vec<(String, Arc<DynamicImage>)> = Vec::new();
    let mut mtl = String::from("# written by matany\n");
    for (mat, name) in mesh.materials.iter().zip(names) {
        write_material(&mut mtl, &mut images, mesh, mat, &format!("{stem}_{name}"), name);
    }
    (mtl, images)
}

/// Appends one `newmtl` block to `mtl`, and the texture files it names to `images` (named
/// `{prefix}_{role}.png`).
fn write_material(mtl: &mut String, images: &mut Vec<(String, Arc<DynamicImage>)>, mesh: &Mesh, mat: &Material, prefix: &str, name: &str) {
    let _ = writeln!(mtl, "\nnewmtl {name}");
    let mut tex = |role: &str, img: DynamicImage| -> String {
        let file = format!("{prefix}_{role}.png");
        images.push((file.clone(), Arc::new(img)));
        file
    };
    let tex_of = |r: TextureRef| &mesh.textures[r.texture].image;
    let f = mat.base_color_factor;
    match mat.base_color_texture {
        Some(r) => {
            let _ = writeln!(mtl, "Kd 1 1 1");
            let file = tex("baseColor", with_factor(tex_of(r), f, true));
            let _ = writeln!(mtl, "map_Kd {file}");
        }
        None => {
            let _ = writeln!(mtl, "Kd {} {} {}", f[0], f[1], f[2]);
        }
    }
    if f[3] < 1.0 || mat.alpha_mode == AlphaMode::Blend {
        let _ = writeln!(mtl, "d {}", f[3]);
    }
    match mat.metallic_roughness_texture {
        Some(r) => {
            let img = tex_of(r).clone();
            let file = tex("roughness", channel(&img, 1, mat.roughness_factor));
            let _ = writeln!(mtl, "Pr {}\nmap_Pr {file}", mat.roughness_factor);
            let file = tex("metallic", channel(&img, 2, mat.metallic_factor));
            let _ = writeln!(mtl, "Pm {}\nmap_Pm {file}", mat.metallic_factor);
        }
        None => {
            let _ = writeln!(mtl, "Pr {}\nPm {}", mat.roughness_factor, mat.metallic_factor);
        }
    }
    if let Some(r) = mat.normal_texture {
        let file = tex("normal", tex_of(r).as_ref().clone());
        let bm = if mat.normal_scale != 1.0 { format!("-bm {} ", mat.normal_scale) } else { String::new() };
        let _ = writeln!(mtl, "norm {bm}{file}\nmap_Bump {bm}{file}");
    }
    let e = mat.emissive_factor;
    if e.iter().any(|&c| c > 0.0) || mat.emissive_texture.is_some() {
        let _ = writeln!(mtl, "Ke {} {} {}", e[0], e[1], e[2]);
    }
    if let Some(r) = mat.emissive_texture {
        let file = tex("emissive", tex_of(r).as_ref().clone());
        let _ = writeln!(mtl, "map_Ke {file}");
    }
}

/// The .obj text: vertex data placed by `xf`, then faces grouped by material.
fn obj_text(mesh: &Mesh, options: &ExportOptions, names: &[String], mtl_name: &str) -> String {
    let xf = options.transform(mesh);
    // Geometry. Rust's float formatting is the shortest text that parses back to the same
    // f32, so positions and UVs survive a round trip exactly.
    let mut obj = String::with_capacity(mesh.positions.len() * 96 + mesh.triangles.len() * 40);
    let _ = writeln!(obj, "# written by matany\nmtllib {mtl_name}");
    for (i, p) in mesh.positions.iter().enumerate() {
        let p = xf.apply(*p);
        if mesh.colors.is_empty() {
            let _ = writeln!(obj, "v {} {} {}", p[0], p[1], p[2]);
        } else {
            let c = mesh.colors[i].map(|c| linear_to_srgb(c.clamp(0.0, 1.0)));
            let _ = writeln!(obj, "v {} {} {} {} {} {}", p[0], p[1], p[2], c[0], c[1], c[2]);
        }
    }
    let uv = mesh.uv0();
    if let Some(uv) = uv {
        for t in uv {
            let _ = writeln!(obj, "vt {} {}", t[0], 1.0 - t[1]);
        }
    }
    for n in &mesh.normals {
        let _ = writeln!(obj, "vn {} {} {}", n[0], n[1], n[2]);
    }
    write_faces(&mut obj, mesh, names, uv.is_some(), options.hierarchy);
    obj
}

/// Appends the `f` lines: grouped by the input's object (an `o` line each, when the mesh kept
/// its parts and `hierarchy` is set), then by material so that each `usemtl` appears once per
/// object.
fn write_faces(obj: &mut String, mesh: &Mesh, names: &[String], has_uv: bool, hierarchy: bool) {
    let has_n = !mesh.normals.is_empty();
    let parts = hierarchy && !mesh.nodes.is_empty();
    let part = |t: usize| if parts { mesh.node_ids[t] } else { 0 };
    let mut current = (u32::MAX, u32::MAX);
    let mut order: Vec<usize> = (0..mesh.triangles.len()).collect();
    order.sort_by_key(|&t| (part(t), mesh.material_ids[t]));
    for t in order {
        let (p, m) = (part(t), mesh.material_ids[t]);
        if parts && p != current.0 {
            let _ = writeln!(obj, "o {}", mesh.nodes[p as usize].display_name(p as usize));
        }
        if (p, m) != current {
            current = (p, m);
            let _ = writeln!(obj, "usemtl {}", names[m as usize]);
        }
        obj.push('f');
        for &v in &mesh.triangles[t] {
            let k = v + 1;
            let _ = match (has_uv, has_n) {
                (true, true) => write!(obj, " {k}/{k}/{k}"),
                (true, false) => write!(obj, " {k}/{k}"),
                (false, true) => write!(obj, " {k}//{k}"),
                (false, false) => write!(obj, " {k}"),
            };
        }
        obj.push('\n');
    }
}

/// Encodes the PNGs (in parallel) and writes every file beside `dest`, all or none; returns
/// the files written and their total size.
fn stage_files(dest: &Path, images: &[(String, Arc<DynamicImage>)], mtl_name: &str, mtl: &str, obj: &str) -> Result<(Vec<PathBuf>, u64)> {
    let dir = dest.parent().unwrap_or(Path::new("."));
    let pngs: Vec<Vec<u8>> = images.par_iter().map(|(_, img)| encode_png(img, dest)).collect::<Result<_>>()?;
    let mut staged = Staged::new();
    let mut bytes = 0u64;
    for ((file, _), png) in images.iter().zip(&pngs) {
        staged.add(&dir.join(file), png)?;
        bytes += png.len() as u64;
    }
    staged.add(&dir.join(mtl_name), mtl.as_bytes())?;
    staged.add(dest, obj.as_bytes())?;
    bytes += (mtl.len() + obj.len()) as u64;
    let files = staged.commit()?;
    Ok((files, bytes))
}
