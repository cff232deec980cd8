//! Wavefront MTL with the common PBR extensions (Pr, Pm, Ke, map_Pr, map_Pm, map_Ke, norm).
//!
//! Semantics follow what Blender reads and writes, because most MTL files with PBR data come
//! from it: a map replaces its scalar (map_Kd ignores Kd), `map_Bump` holding an RGB image is a
//! tangent-space normal map, and roughness and metallic arrive as separate grey images that are
//! packed here into one glTF metallic-roughness texture (G = roughness, B = metallic).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use image::{DynamicImage, GenericImageView};

use crate::image_io::read_image_file;
use matany_mesh::Limits;
use matany_mesh::{AlphaMode, Material, Texture, TextureRef};
use matany_mesh::{Location, MeshError, Result};

/// A texture statement: the file and the options that matter here.
#[derive(Clone, Debug)]
pub(super) struct MapSpec {
    file: String,
    /// `-bm`: bump multiplier (normal-map strength).
    bump_multiplier: f32,
    mtl: PathBuf,
    line: usize,
}

/// One `newmtl` block as written.
#[derive(Clone, Debug, Default)]
pub(super) struct MaterialDef {
    name: String,
    kd: Option<[f32; 3]>,
    ke: Option<[f32; 3]>,
    dissolve: Option<f32>,
    pr: Option<f32>,
    pm: Option<f32>,
    ns: Option<f32>,
    map_kd: Option<MapSpec>,
    map_ke: Option<MapSpec>,
    map_pr: Option<MapSpec>,
    map_pm: Option<MapSpec>,
    normal: Option<MapSpec>,
}

/// Every material defined by the MTL files an OBJ references.
#[derive(Default)]
pub(super) struct Library {
    defs: HashMap<String, MaterialDef>,
}

/// Number of arguments each MTL texture option takes (ranges for -o, -s, -t).
fn option_arity(opt: &str) -> Option<(usize, usize)> {
    Some(match opt {
        "-blendu" | "-blendv" | "-bm" | "-boost" | "-cc" | "-clamp" | "-imfchan" | "-texres" | "-type" => (1, 1),
        "-mm" => (2, 2),
        "-o" | "-s" | "-t" => (1, 3),
        _ => return None,
    })
}

fn parse_map(rest: &str, mtl: &Path, line: usize) -> Result<MapSpec> {
    let toks: Vec<&str> = rest.split_ascii_whitespace().collect();
    let mut i = 0;
    let mut bump_multiplier = 1.0;
    while i < toks.len() {
        let Some((min, max)) = option_arity(toks[i]) else { break };
        let opt = toks[i];
        i += 1;
        let mut taken = 0;
        while taken < max && i < toks.len() && (taken < min || toks[i].parse::<f32>().is_ok()) {
            if opt == "-bm" {
                bump_multiplier =
                    toks[i].parse().map_err(|_| MeshError::invalid(mtl, Location::Line(line), format!("-bm expects a number, found {:?}", toks[i])))?;
            }
            i += 1;
            taken += 1;
        }
    }
    // File names may contain spaces: everything after the options is the name.
    let file = toks[i.min(toks.len())..].join(" ");
    if file.is_empty() {
        return Err(MeshError::invalid(mtl, Location::Line(line), "texture statement names no file"));
    }
    Ok(MapSpec { file, bump_multiplier, mtl: mtl.to_path_buf(), line })
}

fn parse_floats<const N: usize>(rest: &str, mtl: &Path, line: usize, key: &str) -> Result<[f32; N]> {
    let vals: Vec<&str> = rest.split_ascii_whitespace().collect();
    // `Kd 0.5` means grey: one value fills every channel.
    if vals.is_empty() || (vals.len() != 1 && vals.len() < N) {
        return Err(MeshError::invalid(mtl, Location::Line(line), format!("{key} needs {N} numbers")));
    }
    let mut out = [0.0; N];
    for (k, o) in out.iter_mut().enumerate() {
        let tok = if vals.len() == 1 { vals[0] } else { vals[k] };
        let v: f32 = tok.parse().map_err(|_| MeshError::invalid(mtl, Location::Line(line), format!("{key}: expected a number, found {tok:?}")))?;
        if !v.is_finite() {
            return Err(MeshError::invalid(mtl, Location::Line(line), format!("{key}: {tok} is not finite")));
        }
        *o = v;
    }
    Ok(out)
}

impl Library {
    /// Loads the MTL file(s) named by an `mtllib` statement at `line` of `obj`. A missing
    /// library is a warning (the geometry is still useful); a malformed one is an error.
    pub(super) fn load_reference(&mut self, obj: &Path, names: &str, line: usize, limits: &Limits, warnings: &mut Vec<String>) -> Result<()> {
        let location = Location::Line(line);
        // A name with spaces is one file if it exists, otherwise a list of files.
        let whole = super::resolve_resource(obj, names, &location)?;
        let files: Vec<PathBuf> = if whole.is_file() || !names.contains(' ') {
            vec![whole]
        } else {
            names.split_ascii_whitespace().map(|n| super::resolve_resource(obj, n, &location)).collect::<Result<_>>()?
        };
        for file in files {
            if !file.is_file() {
                warnings.push(format!("{}:{line}: material library {} not found; materials fall back to grey", obj.display(), file.display()));
                continue;
            }
            let bytes = super::read_file(&file, limits)?;
            self.parse(&String::from_utf8_lossy(&bytes), &file, warnings)?;
        }
        Ok(())
    }

    fn parse(&mut self, text: &str, mtl: &Path, warnings: &mut Vec<String>) -> Result<()> {
        let mut current: Option<MaterialDef> = None;
        let mut unsupported: Vec<&str> = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let stmt = raw.split('#').next().unwrap_or("").trim();
            let Some(key) = stmt.split_ascii_whitespace().next() else { continue };
            let rest = stmt[key.len()..].trim();
            if key == "newmtl" {
                if let Some(def) = current.take() {
                    self.defs.insert(def.name.clone(), def);
                }
                current = Some(MaterialDef { name: rest.to_string(), ..MaterialDef::default() });
                continue;
            }
            let Some(def) = current.as_mut() else {
                if !key.is_empty() {
                    return Err(MeshError::invalid(mtl, Location::Line(line), format!("{key} before any newmtl")));
                }
                continue;
            };
            match key {
                "Kd" => def.kd = Some(parse_floats::<3>(rest, mtl, line, key)?),
                "Ke" => def.ke = Some(parse_floats::<3>(rest, mtl, line, key)?),
                "d" => def.dissolve = Some(parse_floats::<1>(rest, mtl, line, key)?[0].clamp(0.0, 1.0)),
                "Tr" => def.dissolve = Some(1.0 - parse_floats::<1>(rest, mtl, line, key)?[0].clamp(0.0, 1.0)),
                "Pr" => def.pr = Some(parse_floats::<1>(rest, mtl, line, key)?[0].clamp(0.0, 1.0)),
                "Pm" => def.pm = Some(parse_floats::<1>(rest, mtl, line, key)?[0].clamp(0.0, 1.0)),
                "Ns" => def.ns = Some(parse_floats::<1>(rest, mtl, line, key)?[0].max(0.0)),
                "map_Kd" => def.map_kd = Some(parse_map(rest, mtl, line)?),
                "map_Ke" => def.map_ke = Some(parse_map(rest, mtl, line)?),
                "map_Pr" => def.map_pr = Some(parse_map(rest, mtl, line)?),
                "map_Pm" => def.map_pm = Some(parse_map(rest, mtl, line)?),
                "norm" | "map_Bump" | "map_bump" | "bump"
                    // `norm` is explicit; keep it over a bump statement in the same block.
                    if (key == "norm" || def.normal.is_none()) => {
                        def.normal = Some(parse_map(rest, mtl, line)?);
                    }
                "map_d" | "map_Ns" | "map_Ks" | "map_Ka" | "disp" | "map_Ps" | "map_Pc" | "map_Pcr" | "refl" => {
                    unsupported.push(key)
                }
                _ => {}
            }
        }
        if let Some(def) = current.take() {
            self.defs.insert(def.name.clone(), def);
        }
        unsupported.sort_unstable();
        unsupported.dedup();
        if !unsupported.is_empty() {
            warnings.push(format!("{}: ignored texture statements with no metallic-roughness equivalent: {}", mtl.display(), unsupported.join(", ")));
        }
        Ok(())
    }

    pub(super) fn get(&self, name: &str) -> Option<&MaterialDef> {
        self.defs.get(name)
    }
}

/// Textures shared between materials, keyed by how they were made, so a file used by several
/// materials is decoded once.
#[derive(Default)]
pub(super) struct TextureCache {
    textures: Vec<Texture>,
    index: HashMap<String, usize>,
    /// Textures made from grey height maps: their strength is already baked in.
    from_height: std::collections::HashSet<usize>,
}

impl TextureCache {
    pub(super) fn into_textures(self) -> Vec<Texture> {
        self.textures
    }

    fn insert(&mut self, key: String, texture: Texture) -> usize {
        let i = self.textures.len();
        self.textures.push(texture);
        self.index.insert(key, i);
        i
    }
}

/// Decodes the file a map names; a missing file is a warning (None), anything else wrong
/// with it is an error.
fn read_map(spec: &MapSpec, role: &str, limits: &Limits, warnings: &mut Vec<String>) -> Result<Option<(PathBuf, DynamicImage)>> {
    let path = super::resolve_resource(&spec.mtl, &spec.file, &Location::Line(spec.line))?;
    if !path.is_file() {
        warnings.push(format!("{}:{}: {role} texture {} not found; using the material's factor instead", spec.mtl.display(), spec.line, path.display()));
        return Ok(None);
    }
    Ok(Some((path.clone(), read_image_file(&path, limits)?)))
}

fn texture_name(path: &Path) -> String {
    path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

/// Builds a tangent-space normal map (OpenGL +Y) from a grey height map by central
/// differences; `strength` scales the slopes (height 0..1 per texel).
fn height_to_normal_map(height: &DynamicImage, strength: f32) -> DynamicImage {
    let h = height.to_luma32f();
    let (w, hgt) = h.dimensions();
    let at = |x: i64, y: i64| h.get_pixel(x.rem_euclid(w as i64) as u32, y.rem_euclid(hgt as i64) as u32)[0];
    let out = image::RgbImage::from_fn(w, hgt, |x, y| {
        let (x, y) = (x as i64, y as i64);
        let du = (at(x + 1, y) - at(x - 1, y)) * 0.5;
        // Image rows grow downward while tangent-space +Y (v up in OBJ) points up.
        let dv = (at(x, y - 1) - at(x, y + 1)) * 0.5;
        let n = [-du * strength, -dv * strength, 1.0];
        let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        image::Rgb(n.map(|c| ((c / l * 0.5 + 0.5) * 255.0).round().clamp(0.0, 255.0) as u8))
    });
    DynamicImage::ImageRgb8(out)
}

/// First channel of an image as 8-bit grey (what a roughness or metallic map means).
fn first_channel(img: &DynamicImage, w: u32, h: u32) -> image::GrayImage {
    let img = if img.dimensions() != (w, h) { img.resize_exact(w, h, image::imageops::FilterType::Triangle) } else { img.clone() };
    let rgba = img.to_rgba8();
    image::GrayImage::from_fn(w, h, |x, y| image::Luma([rgba.get_pixel(x, y)[0]]))
}

impl MaterialDef {
    pub(super) fn to_material(&self, cache: &mut TextureCache, limits: &Limits, warnings: &mut Vec<String>) -> Result<Material> {
        let alpha = self.dissolve.unwrap_or(1.0);
        let mut m = Material {
            name: self.name.clone(),
            base_color_factor: {
                let kd = self.kd.unwrap_or([0.8; 3]);
                [kd[0], kd[1], kd[2], alpha]
            },
            metallic_factor: self.pm.unwrap_or(0.0),
            // No Pr: derive roughness from the Phong exponent as 1 − √(Ns/1000) (Ns 1000 is a
            // mirror, 0 fully rough); with neither, a fairly rough dielectric.
            roughness_factor: self.pr.or(self.ns.map(|ns| 1.0 - (ns / 1000.0).min(1.0).sqrt())).unwrap_or(0.9),
            emissive_factor: self.ke.unwrap_or([0.0; 3]),
            alpha_mode: if alpha < 1.0 { AlphaMode::Blend } else { AlphaMode::Opaque },
            ..Material::default()
        };
        if let Some(spec) = &self.map_kd
            && let Some(i) = self.simple_texture(spec, "map_Kd", cache, limits, warnings)?
        {
            m.base_color_texture = Some(TextureRef::uv0(i));
            m.base_color_factor = [1.0, 1.0, 1.0, alpha];
        }
        if let Some(spec) = &self.map_ke
            && let Some(i) = self.simple_texture(spec, "map_Ke", cache, limits, warnings)?
        {
            m.emissive_texture = Some(TextureRef::uv0(i));
            if self.ke.is_none() {
                m.emissive_factor = [1.0; 3];
            }
        }
        if let Some(spec) = &self.normal {
            let key = format!("normal:{}:{}:{}", spec.mtl.display(), spec.file, spec.bump_multiplier);
            let index = match cache.index.get(&key) {
                Some(&i) => Some(i),
                None => match read_map(spec, "normal", limits, warnings)? {
                    Some((path, img)) => {
                        // A grey image under map_Bump is a height map in the classic MTL sense.
                        let is_height = matches!(img.color(), image::ColorType::L8 | image::ColorType::L16 | image::ColorType::La8 | image::ColorType::La16);
                        let image = if is_height {
                            warnings.push(format!("{}:{}: {} is a grey height map; converted to a normal map", spec.mtl.display(), spec.line, path.display()));
                            height_to_normal_map(&img, 4.0 * spec.bump_multiplier)
                        } else {
                            img
                        };
                        let i = cache.insert(key, Texture { name: texture_name(&path), image: Arc::new(image), source: Some(path) });
                        if is_height {
                            cache.from_height.insert(i);
                        }
                        Some(i)
                    }
                    None => None,
                },
            };
            if let Some(i) = index {
                m.normal_texture = Some(TextureRef::uv0(i));
                if !cache.from_height.contains(&i) {
                    m.normal_scale = spec.bump_multiplier;
                }
            }
        }
        if self.map_pr.is_some() || self.map_pm.is_some() {
            let key = format!("mr:{:?}:{:?}", self.map_pr.as_ref().map(|s| (&s.mtl, &s.file)), self.map_pm.as_ref().map(|s| (&s.mtl, &s.file)));
            let index = match cache.index.get(&key) {
                Some(&i) => Some(i),
                None => {
                    let rough = match &self.map_pr {
                        Some(s) => read_map(s, "map_Pr", limits, warnings)?,
                        None => None,
                    };
                    let metal = match &self.map_pm {
                        Some(s) => read_map(s, "map_Pm", limits, warnings)?,
                        None => None,
                    };
                    let (w, h) =
                        [&rough, &metal].iter().filter_map(|t| t.as_ref().map(|(_, img)| img.dimensions())).fold((0, 0), |a, b| (a.0.max(b.0), a.1.max(b.1)));
                    if w == 0 {
                        None
                    } else {
                        let g = rough.as_ref().map(|(_, img)| first_channel(img, w, h));
                        let b = metal.as_ref().map(|(_, img)| first_channel(img, w, h));
                        // A map replaces its scalar; a channel without a map holds 255 so that
                        // the factor alone decides it.
                        let packed = image::RgbImage::from_fn(w, h, |x, y| {
                            image::Rgb([255, g.as_ref().map_or(255, |g| g.get_pixel(x, y)[0]), b.as_ref().map_or(255, |b| b.get_pixel(x, y)[0])])
                        });
                        let name = rough.as_ref().or(metal.as_ref()).map(|(p, _)| texture_name(p)).unwrap_or_default();
                        let source = rough.as_ref().or(metal.as_ref()).map(|(p, _)| p.clone());
                        Some(cache.insert(key, Texture { name: format!("{name}_mr"), image: Arc::new(DynamicImage::ImageRgb8(packed)), source }))
                    }
                }
            };
            if let Some(i) = index {
                m.metallic_roughness_texture = Some(TextureRef::uv0(i));
                if self.map_pr.is_some() {
                    m.roughness_factor = 1.0;
                }
                if self.map_pm.is_some() {
                    m.metallic_factor = 1.0;
                }
            }
        }
        Ok(m)
    }

    fn simple_texture(&self, spec: &MapSpec, role: &str, cache: &mut TextureCache, limits: &Limits, warnings: &mut Vec<String>) -> Result<Option<usize>> {
        let key = format!("file:{}:{}", spec.mtl.display(), spec.file);
        if let Some(&i) = cache.index.get(&key) {
            return Ok(Some(i));
        }
        Ok(read_map(spec, role, limits, warnings)?
            .map(|(path, img)| cache.insert(key, Texture { name: texture_name(&path), image: Arc::new(img), source: Some(path) })))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_options_are_skipped_and_names_keep_spaces() {
        let s = parse_map("-bm 0.5 -s 1 1 1 -clamp on my texture.png", Path::new("a.mtl"), 3).unwrap();
        assert_eq!(s.file, "my texture.png");
        assert_eq!(s.bump_multiplier, 0.5);
        let s = parse_map("-o 0.1 0.2 tex.png", Path::new("a.mtl"), 3).unwrap();
        assert_eq!(s.file, "tex.png");
    }

    #[test]
    fn height_map_slopes_become_tilted_normals() {
        // Height rising to the right: the normal must lean left (−X), stay level in Y.
        let h = image::GrayImage::from_fn(8, 8, |x, _| image::Luma([(x * 20) as u8]));
        let n = height_to_normal_map(&DynamicImage::ImageLuma8(h), 4.0).to_rgb8();
        let p = n.get_pixel(4, 4);
        assert!(p[0] < 128 && (p[1] as i32 - 128).abs() <= 1 && p[2] > 128, "{p:?}");
    }
}
