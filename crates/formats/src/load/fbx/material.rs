//! FBX materials (Phong/Lambert surfaces) as metallic-roughness materials, and their textures.
//!
//! FBX has no metallic-roughness model; what it carries is read the way Blender's FBX importer
//! reads it, which is also how Blender's exporter writes a Principled BSDF:
//!
//! - base colour: `DiffuseColor` (the legacy `Diffuse` as a fallback), linear, and a texture
//!   on `DiffuseColor`, which replaces the colour (FBX: a connected texture overrides its
//!   property); alpha from `TransparencyFactor`, `Opacity` and `TransparentColor` as Blender
//!   resolves them;
//! - roughness: `1 − √Shininess / 10` (Blender writes `Shininess = (10 · (1 − roughness))²`),
//!   1 when the file has no shininess; a texture on `ShininessExponent` is a roughness map;
//! - metallic: `ReflectionFactor` in files Blender wrote (in others it is a Phong mirror
//!   reflectivity, not metalness, and metallic is 0); a texture on `ReflectionFactor` is a
//!   metallic map. Separate roughness and metallic maps are packed into one glTF-style texture
//!   (G = roughness, B = metallic); one image on both slots is taken as already packed;
//! - normal map: a texture on `NormalMap` (or, without one, on `Bump`, as Blender does), with
//!   `BumpFactor` as its scale;
//! - emissive: `EmissiveColor · EmissiveFactor`, and a texture on `EmissiveColor`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use fbxcel_dom::v7400::object::ObjectHandle;
use image::DynamicImage;

use super::Props;
use crate::image_io::decode_image;
use matany_mesh::Limits;
use matany_mesh::{AlphaMode, Material, Texture, TextureRef};
use matany_mesh::{Location, MeshError, Result};

/// Property templates a material's defaults may come from.
const MATERIAL_TYPES: &[&str] = &["FbxSurfacePhong", "FbxSurfaceLambert"];

/// Where an image came from, so that each is decoded once.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
enum Source {
    File(PathBuf),
    /// A `Video` object's embedded `Content`, by object id.
    Embedded(i64),
}

/// Loads and caches the textures materials refer to.
pub(super) struct Textures<'a> {
    path: &'a Path,
    limits: &'a Limits,
    /// The decoded images, in the order first used.
    pub list: Vec<Texture>,
    by_source: HashMap<Source, Option<usize>>,
}

/// What materials need to know about the file.
pub(super) struct Context {
    /// Whether Blender wrote the file (its `ReflectionFactor` is metallic).
    pub blender: bool,
    /// UV set names (`LayerElementUV` `Name`) to matany UV set indices.
    pub uv_sets: HashMap<String, u32>,
}

/// The last component of a path written with either separator.
fn base_name(p: &str) -> &str {
    p.rsplit(['/', '\\']).next().unwrap_or(p)
}

impl<'a> Textures<'a> {
    pub(super) fn new(path: &'a Path, limits: &'a Limits) -> Self {
        Textures { path, limits, list: Vec::new(), by_source: HashMap::new() }
    }

    fn push(&mut self, texture: Texture) -> Result<usize> {
        if self.list.len() as u64 >= self.limits.max_textures {
            return Err(MeshError::Limit {
                path: self.path.to_path_buf(),
                what: "texture count",
                actual: self.list.len() as u64 + 1,
                limit: self.limits.max_textures,
            });
        }
        self.list.push(texture);
        Ok(self.list.len() - 1)
    }

    /// The image of a `Texture` object: its `Video`'s embedded content, or the file its
    /// `RelativeFilename` names, or a file of the same name beside the FBX (FBX files often
    /// hold absolute paths from the artist's machine, which are never followed). None, with a
    /// warning naming the file, when there is none.
    fn image(&mut self, texture: &ObjectHandle<'_>, material: &str, warnings: &mut Vec<String>) -> Result<Option<usize>> {
        let name = texture.name().unwrap_or_default();
        let loc = Location::Json(format!("Texture {name:?}"));
        let video = texture.source_objects().filter(|c| c.label().is_none()).filter_map(|c| c.object_handle()).find(|o| o.class() == "Video");
        if let Some(video) = &video
            && let Some(content) = video.node().first_child_by_name("Content").and_then(|c| c.attributes().first()).and_then(|a| a.get_binary())
            && !content.is_empty()
        {
            let key = Source::Embedded(video.object_id().raw());
            if let Some(&t) = self.by_source.get(&key) {
                return Ok(t);
            }
            let image = decode_image(content, self.path, &loc, self.limits)?;
            let t = self.push(Texture { name: name.to_string(), image: Arc::new(image), source: None })?;
            self.by_source.insert(key, Some(t));
            return Ok(Some(t));
        }
        let text = |node: fbxcel_dom::fbxcel::tree::v7400::NodeHandle<'_>, child: &str| -> Option<String> {
            node.first_child_by_name(child)?.attributes().first()?.get_string().filter(|s| !s.is_empty()).map(str::to_string)
        };
        let mut relative = Vec::new();
        let mut absolute = Vec::new();
        relative.extend(text(texture.node(), "RelativeFilename"));
        absolute.extend(text(texture.node(), "FileName"));
        if let Some(video) = &video {
            relative.extend(text(video.node(), "RelativeFilename"));
            absolute.extend(text(video.node(), "Filename"));
            absolute.extend(Props::of(video, &[]).string("Path").filter(|s| !s.is_empty()).map(str::to_string));
        }
        let Some(shown) = relative.first().or(absolute.first()).cloned() else {
            warnings.push(format!(
                "{} at Texture {name:?}: material {material:?} has a texture with no file name and no embedded image; using the material's factors instead",
                self.path.display()
            ));
            return Ok(None);
        };
        let mut tried = Vec::new();
        let mut found = None;
        let candidates = relative.iter().map(String::as_str).chain(relative.iter().chain(&absolute).map(|p| base_name(p)));
        for candidate in candidates {
            if candidate.is_empty() || tried.iter().any(|t: &String| t == candidate) {
                continue;
            }
            tried.push(candidate.to_string());
            match super::super::resolve_resource(self.path, candidate, &loc) {
                Ok(file) if file.is_file() => {
                    found = Some(file);
                    break;
                }
                // Not there, or a reference that leaves the asset's folder: try the next.
                Ok(_) | Err(MeshError::RefusedUri { .. }) | Err(MeshError::Invalid { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        let Some(file) = found else {
            warnings.push(format!(
                "{} at Texture {name:?}: texture file {shown:?} of material {material:?} not found (looked for {}); using the material's factors instead",
                self.path.display(),
                tried.iter().map(|t| format!("{t:?}")).collect::<Vec<_>>().join(", ")
            ));
            return Ok(None);
        };
        let key = Source::File(file.clone());
        if let Some(&t) = self.by_source.get(&key) {
            return Ok(t);
        }
        let bytes = super::super::read_file(&file, self.limits)?;
        let image = decode_image(&bytes, self.path, &Location::Json(format!("Texture {name:?} ({})", file.display())), self.limits)?;
        let stem = file.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| name.to_string());
        let t = self.push(Texture { name: stem, image: Arc::new(image), source: Some(file) })?;
        self.by_source.insert(key, Some(t));
        Ok(Some(t))
    }

    /// A texture reference for `texture`: its image and the UV set its `UVSet` names.
    fn reference(&mut self, texture: &ObjectHandle<'_>, material: &str, ctx: &Context, warnings: &mut Vec<String>) -> Result<Option<TextureRef>> {
        let Some(t) = self.image(texture, material, warnings)? else { return Ok(None) };
        let props = Props::of(texture, &["FbxFileTexture"]);
        let set = props.string("UVSet").filter(|s| !s.is_empty() && *s != "default").and_then(|s| ctx.uv_sets.get(s).copied()).unwrap_or(0);
        let name = texture.name().unwrap_or_default();
        let moved = props.vec3("Translation").is_some_and(|t| t.iter().any(|&v| v != 0.0))
            || props.vec3("Rotation").is_some_and(|t| t.iter().any(|&v| v != 0.0))
            || props.vec3("Scaling").is_some_and(|t| t.iter().any(|&v| v != 1.0))
            || props.vec3("ModelUVTranslation").is_some_and(|t| t.iter().take(2).any(|&v| v != 0.0))
            || props.vec3("ModelUVScaling").is_some_and(|t| t.iter().take(2).any(|&v| v != 1.0));
        if moved {
            warnings.push(format!("{} at Texture {name:?}: texture placement (translation, rotation, scaling) ignored", self.path.display()));
        }
        Ok(Some(TextureRef { texture: t, tex_coord: set }))
    }

    /// [`Self::reference`] for a slot that may have no texture.
    fn slot_reference(&mut self, slot: Option<ObjectHandle<'_>>, material: &str, ctx: &Context, warnings: &mut Vec<String>) -> Result<Option<TextureRef>> {
        match slot {
            Some(t) => self.reference(&t, material, ctx, warnings),
            None => Ok(None),
        }
    }
}

fn finite_or(v: Option<f64>, default: f64) -> f64 {
    v.filter(|v| v.is_finite()).unwrap_or(default)
}

/// The textures a material connects, by the metallic-roughness slot that reads them.
struct Slots<'a> {
    base: Option<ObjectHandle<'a>>,
    normal: Option<ObjectHandle<'a>>,
    rough: Option<ObjectHandle<'a>>,
    metal: Option<ObjectHandle<'a>>,
    emissive: Option<ObjectHandle<'a>>,
    alpha: Option<ObjectHandle<'a>>,
}

/// A material's textures by the property they are connected to; layered textures and
/// textures on properties without a metallic-roughness equivalent are warned about.
fn slots<'a>(obj: &ObjectHandle<'a>, name: &str, path: &Path, warnings: &mut Vec<String>) -> Slots<'a> {
    // Textures by the property they are connected to, in connection order.
    let mut slots: Vec<(String, ObjectHandle<'a>)> = Vec::new();
    for c in obj.source_objects() {
        let (Some(label), Some(o)) = (c.label(), c.object_handle()) else { continue };
        match o.class() {
            "Texture" => slots.push((label.to_string(), o)),
            "LayeredTexture" => {
                warnings.push(format!("{}: material {name:?}: layered texture on {label} ignored (re-export with single textures)", path.display()))
            }
            _ => {}
        }
    }
    let slot = |names: &[&str]| slots.iter().find(|(l, _)| names.contains(&l.as_str())).map(|(_, o)| *o);
    let mut used: Vec<&str> = Vec::new();
    let mut take = |names: &'static [&'static str]| {
        used.extend_from_slice(names);
        slot(names)
    };
    let found = Slots {
        base: take(&["DiffuseColor", "Diffuse", "3dsMax|maps|texmap_diffuse"]),
        normal: take(&["NormalMap", "3dsMax|maps|texmap_normal"]).or_else(|| take(&["Bump", "3dsMax|maps|texmap_bump"])),
        rough: take(&["ShininessExponent", "Shininess"]),
        metal: take(&["ReflectionFactor", "ReflectionColor", "3dsMax|maps|texmap_reflection"]),
        emissive: take(&["EmissiveColor"]),
        alpha: take(&["TransparentColor", "TransparencyFactor", "TransparentFactor"]),
    };
    for (label, _) in &slots {
        if !used.contains(&label.as_str()) {
            warnings.push(format!("{}: material {name:?}: texture on {label} ignored (no metallic-roughness equivalent)", path.display()));
        }
    }
    found
}

/// An FBX material as a metallic-roughness material.
pub(super) fn material(obj: &ObjectHandle<'_>, ctx: &Context, textures: &mut Textures<'_>, warnings: &mut Vec<String>) -> Result<Material> {
    let name = obj.name().unwrap_or_default().to_string();
    let props = Props::of(obj, MATERIAL_TYPES);
    let slots = slots(obj, &name, textures.path, warnings);
    let mut out = Material { name: name.clone(), ..Material::default() };
    base_color(&mut out, &props, &slots, ctx, textures, warnings)?;
    metallic_roughness(&mut out, &props, &slots, ctx, textures, warnings)?;

    if let Some(t) = slots.normal {
        out.normal_texture = textures.reference(&t, &name, ctx, warnings)?;
        out.normal_scale = finite_or(props.number("BumpFactor"), 1.0) as f32;
    }

    let emissive_strength = finite_or(props.number("EmissiveFactor"), 1.0).max(0.0);
    out.emissive_texture = textures.slot_reference(slots.emissive, &name, ctx, warnings)?;
    let emissive = if out.emissive_texture.is_some() { [1.0; 3] } else { props.vec3("EmissiveColor").unwrap_or([0.0; 3]) };
    out.emissive_factor = emissive.map(|c| if c.is_finite() { (c.max(0.0) * emissive_strength) as f32 } else { 0.0 });
    Ok(out)
}

/// The base colour, its texture and the alpha mode: `DiffuseColor` and the transparency
/// properties, and a transparency texture only when it is the base colour's own.
fn base_color(out: &mut Material, props: &Props<'_>, slots: &Slots<'_>, ctx: &Context, textures: &mut Textures<'_>, warnings: &mut Vec<String>) -> Result<()> {
    let name = &out.name;
    let diffuse = props.vec3("DiffuseColor").or_else(|| props.vec3("Diffuse")).unwrap_or([1.0; 3]);
    // Blender's reading of FBX transparency (see its import_fbx.py), which its exporter matches.
    let mut alpha = 1.0 - finite_or(props.number("TransparencyFactor"), 0.0);
    if alpha == 1.0 || alpha == 0.0 {
        alpha = match props.direct_number("Opacity") {
            Some(o) if o.is_finite() => o,
            _ => 1.0 - props.vec3("TransparentColor").map_or(0.0, |c| c[0]),
        };
    }
    let alpha = if alpha.is_finite() { alpha.clamp(0.0, 1.0) } else { 1.0 };
    out.base_color_texture = textures.slot_reference(slots.base, name, ctx, warnings)?;
    let rgb = if out.base_color_texture.is_some() { [1.0; 3] } else { diffuse.map(|c| if c.is_finite() { c.clamp(0.0, 1.0) } else { 1.0 }) };
    out.base_color_factor = [rgb[0] as f32, rgb[1] as f32, rgb[2] as f32, alpha as f32];
    if alpha < 1.0 {
        out.alpha_mode = AlphaMode::Blend;
    }
    if let Some(a) = slots.alpha {
        // The same texture object, or another one showing the same image file.
        let same = slots.base.is_some_and(|b| b.object_id() == a.object_id()) || {
            let r = textures.reference(&a, name, ctx, warnings)?;
            r.is_some() && r.map(|r| r.texture) == out.base_color_texture.map(|b| b.texture)
        };
        if same {
            out.alpha_mode = AlphaMode::Blend;
        } else {
            warnings.push(format!("{}: material {name:?}: a transparency texture other than the base colour's alpha is ignored", textures.path.display()));
        }
    }
    Ok(())
}

/// Roughness from `Shininess`, metallic from `ReflectionFactor` (files Blender wrote only),
/// and their maps packed into one texture.
fn metallic_roughness(
    out: &mut Material,
    props: &Props<'_>,
    slots: &Slots<'_>,
    ctx: &Context,
    textures: &mut Textures<'_>,
    warnings: &mut Vec<String>,
) -> Result<()> {
    let name = &out.name;
    let shininess = props.number("Shininess").or_else(|| props.number("ShininessExponent")).filter(|s| s.is_finite());
    let roughness = shininess.map_or(1.0, |s| (1.0 - s.max(0.0).sqrt() / 10.0).clamp(0.0, 1.0));
    let metallic = if ctx.blender { finite_or(props.number("ReflectionFactor"), 0.0).clamp(0.0, 1.0) } else { 0.0 };
    out.roughness_factor = roughness as f32;
    out.metallic_factor = metallic as f32;
    let rough = textures.slot_reference(slots.rough, name, ctx, warnings)?;
    let metal = textures.slot_reference(slots.metal, name, ctx, warnings)?;
    match (rough, metal) {
        (None, None) => {}
        (Some(r), Some(m)) if r == m => {
            // One image on both: taken as packed already (glTF's G = roughness, B = metallic).
            out.metallic_roughness_texture = Some(r);
            out.roughness_factor = 1.0;
            out.metallic_factor = 1.0;
        }
        (r, m) => {
            let image = |t: Option<TextureRef>| t.map(|t| Arc::clone(&textures.list[t.texture].image));
            let packed = pack_metallic_roughness(image(r).as_deref(), image(m).as_deref());
            let set = r.or(m).map_or(0, |t| t.tex_coord);
            if r.is_some() && m.is_some() && r.map(|t| t.tex_coord) != m.map(|t| t.tex_coord) {
                warnings.push(format!(
                    "{}: material {name:?}: roughness and metallic maps use different UV sets; both are sampled with TEXCOORD_{set}",
                    textures.path.display()
                ));
            }
            let t = textures.push(Texture { name: format!("{name}_metallicRoughness"), image: Arc::new(packed), source: None })?;
            out.metallic_roughness_texture = Some(TextureRef { texture: t, tex_coord: set });
            if r.is_some() {
                out.roughness_factor = 1.0;
            }
            if m.is_some() {
                out.metallic_factor = 1.0;
            }
        }
    }
    Ok(())
}

/// One glTF-packed texture from separate roughness and metallic maps (their first channel
/// or luminance): G = roughness, B = metallic, 1 where a map is missing (the factor then
/// carries the value). The metallic map is resized to the roughness map when they differ.
fn pack_metallic_roughness(rough: Option<&DynamicImage>, metal: Option<&DynamicImage>) -> DynamicImage {
    let (w, h) = match (rough, metal) {
        (Some(r), _) => (r.width(), r.height()),
        (None, Some(m)) => (m.width(), m.height()),
        (None, None) => (1, 1),
    };
    let channel = |img: Option<&DynamicImage>| {
        img.map(|i| {
            let luma = i.to_luma8();
            if luma.dimensions() == (w, h) { luma } else { image::imageops::resize(&luma, w, h, image::imageops::FilterType::Triangle) }
        })
    };
    let (r, m) = (channel(rough), channel(metal));
    DynamicImage::ImageRgb8(image::RgbImage::from_fn(w, h, |x, y| {
        let g = r.as_ref().map_or(255, |r| r.get_pixel(x, y)[0]);
        let b = m.as_ref().map_or(255, |m| m.get_pixel(x, y)[0]);
        image::Rgb([255, g, b])
    }))
}
