//! glTF materials as metallic-roughness materials, with their textures and the texture
//! transforms (KHR_texture_transform) of their slots.

use std::path::Path;
use std::sync::Arc;

use crate::image_io::decode_image;
use crate::load::texture_transform::UvTransform;
use matany_mesh::{AlphaMode, Material, Texture, TextureRef, TextureRole};
use matany_mesh::{MeshError, Result};

use super::{Loader, check_view, json_loc, read_uri};

/// A texture slot's transform and the UV set it reads.
type SlotUv = (TextureRole, u32, UvTransform);

impl Loader<'_> {
    /// The image a texture shows: as glTF asks of a loader that supports them, an
    /// extension's source (EXT_texture_webp, then KHR_texture_basisu's KTX2) before the core
    /// source, which such files keep as a fallback.
    fn texture_image(&self, texture: &gltf::Texture<'_>) -> Result<usize> {
        let loc = || json_loc(format!("textures[{}]", texture.index()));
        let ext_source = |name: &str| texture.extensions().and_then(|e| e.get(name)).and_then(|v| v.get("source")).and_then(|v| v.as_u64()).map(|v| v as usize);
        let index = match (ext_source("EXT_texture_webp"), ext_source("KHR_texture_basisu"), texture.source().map(|s| s.index())) {
            (Some(webp), _, _) => webp,
            (None, Some(ktx2), _) => ktx2,
            (None, None, Some(core)) => core,
            (None, None, None) => return Err(MeshError::invalid(self.path, loc(), "texture has no image source")),
        };
        if index >= self.doc.images().len() {
            return Err(MeshError::invalid(self.path, loc(), format!("image {index} does not exist ({} images)", self.doc.images().len())));
        }
        Ok(index)
    }

    fn texture(&mut self, texture: gltf::Texture<'_>, warnings: &mut Vec<String>) -> Result<Option<usize>> {
        let image_index = self.texture_image(&texture)?;
        if let Some(&t) = self.image_textures.get(&image_index) {
            return Ok(t);
        }
        if self.mesh.textures.len() as u64 >= self.limits.max_textures {
            return Err(MeshError::Limit {
                path: self.path.to_path_buf(),
                what: "texture count",
                actual: self.mesh.textures.len() as u64 + 1,
                limit: self.limits.max_textures,
            });
        }
        let json = &self.doc.as_json().images[image_index];
        let loc = json_loc(format!("images[{image_index}]"));
        let name = json
            .name
            .clone()
            .or_else(|| {
                let uri = json.uri.as_deref().filter(|u| !u.starts_with("data:"))?;
                let stem = Path::new(uri).file_stem()?.to_string_lossy();
                Some(percent_encoding::percent_decode_str(&stem).decode_utf8_lossy().into_owned())
            })
            .unwrap_or_else(|| format!("image{image_index}"));
        let (bytes, source) = if let Some(view) = json.buffer_view {
            let view = self.doc.views().nth(view.value()).ok_or_else(|| MeshError::invalid(self.path, loc.clone(), "bufferView does not exist"))?;
            check_view(&view, &self.buffers).map_err(|m| MeshError::invalid(self.path, loc.clone(), m))?;
            let data = &self.buffers[view.buffer().index()][view.offset()..view.offset() + view.length()];
            (Some(data.to_vec()), None)
        } else if let Some(uri) = &json.uri {
            let uri_loc = json_loc(format!("images[{image_index}].uri"));
            let bytes = read_uri(uri, self.path, &uri_loc, self.limits)?;
            if bytes.is_none() {
                warnings.push(format!("{} at images[{image_index}].uri: image {uri:?} not found; using the material's factors instead", self.path.display()));
            }
            let source = (!uri.starts_with("data:")).then(|| {
                let decoded = percent_encoding::percent_decode_str(uri).decode_utf8_lossy().into_owned();
                self.path.parent().unwrap_or(Path::new(".")).join(decoded)
            });
            (bytes, source)
        } else {
            return Err(MeshError::invalid(self.path, loc, "image has neither a uri nor a bufferView"));
        };
        let result = match bytes {
            Some(bytes) => {
                // KHR_texture_basisu's KTX2 too: decode_image tells it by its identifier.
                let image = decode_image(&bytes, self.path, &loc, self.limits)?;
                let i = self.mesh.textures.len();
                self.mesh.textures.push(Texture { name, image: Arc::new(image), source });
                Some(i)
            }
            None => None,
        };
        self.image_textures.insert(image_index, result);
        Ok(result)
    }

    /// The material, and the texture transforms (KHR_texture_transform) of its slots.
    pub(super) fn material(&mut self, m: gltf::Material<'_>, warnings: &mut Vec<String>) -> Result<(Material, Vec<SlotUv>)> {
        let pbr = m.pbr_metallic_roughness();
        let mut transforms = Vec::new();
        let mut of_info = |role: TextureRole, info: &gltf::texture::Info<'_>| {
            if let Some(t) = info.texture_transform() {
                let t = UvTransform::new(t.offset(), t.rotation(), t.scale(), t.tex_coord());
                transforms.push((role, t.set(info.tex_coord()), t));
            }
        };
        if let Some(i) = pbr.base_color_texture() {
            of_info(TextureRole::BaseColor, &i);
        }
        if let Some(i) = pbr.metallic_roughness_texture() {
            of_info(TextureRole::MetallicRoughness, &i);
        }
        if let Some(i) = m.emissive_texture() {
            of_info(TextureRole::Emissive, &i);
        }
        // The crate exposes the normal and occlusion textures' extensions only as JSON.
        let json = m.index().and_then(|i| self.doc.as_json().materials.get(i));
        let raw = |others: Option<&gltf::json::extensions::material::NormalTexture>| others.and_then(|e| e.others.get("KHR_texture_transform").cloned());
        let raw_occ = |others: Option<&gltf::json::extensions::material::OcclusionTexture>| others.and_then(|e| e.others.get("KHR_texture_transform").cloned());
        let parsed = |v: Option<serde_json::Value>| v.and_then(|v| serde_json::from_value::<gltf::json::extensions::texture::TextureTransform>(v).ok());
        if let Some((n, t)) = json.and_then(|j| j.normal_texture.as_ref()).and_then(|n| parsed(raw(n.extensions.as_ref())).map(|t| (n, t))) {
            let t = UvTransform::new(t.offset.0, t.rotation.0, t.scale.0, t.tex_coord);
            transforms.push((TextureRole::Normal, t.set(n.tex_coord), t));
        }
        if let Some((o, t)) = json.and_then(|j| j.occlusion_texture.as_ref()).and_then(|o| parsed(raw_occ(o.extensions.as_ref())).map(|t| (o, t))) {
            let t = UvTransform::new(t.offset.0, t.rotation.0, t.scale.0, t.tex_coord);
            transforms.push((TextureRole::Occlusion, t.set(o.tex_coord), t));
        }
        let mut out = Material {
            name: m.name().unwrap_or("").to_string(),
            base_color_factor: pbr.base_color_factor(),
            metallic_factor: pbr.metallic_factor(),
            roughness_factor: pbr.roughness_factor(),
            emissive_factor: m.emissive_factor().map(|c| c * m.emissive_strength().unwrap_or(1.0)),
            alpha_mode: match m.alpha_mode() {
                gltf::material::AlphaMode::Opaque => AlphaMode::Opaque,
                gltf::material::AlphaMode::Mask => AlphaMode::Mask,
                gltf::material::AlphaMode::Blend => AlphaMode::Blend,
            },
            alpha_cutoff: m.alpha_cutoff().unwrap_or(0.5),
            double_sided: m.double_sided(),
            ..Material::default()
        };
        let reference = |t: Option<usize>, tex_coord: u32| t.map(|texture| TextureRef { texture, tex_coord });
        if let Some(info) = pbr.base_color_texture() {
            out.base_color_texture = reference(self.texture(info.texture(), warnings)?, info.tex_coord());
        }
        if let Some(info) = pbr.metallic_roughness_texture() {
            out.metallic_roughness_texture = reference(self.texture(info.texture(), warnings)?, info.tex_coord());
        }
        if let Some(info) = m.normal_texture() {
            out.normal_texture = reference(self.texture(info.texture(), warnings)?, info.tex_coord());
            out.normal_scale = info.scale();
        }
        if let Some(info) = m.occlusion_texture() {
            out.occlusion_texture = reference(self.texture(info.texture(), warnings)?, info.tex_coord());
            out.occlusion_strength = info.strength();
        }
        if let Some(info) = m.emissive_texture() {
            out.emissive_texture = reference(self.texture(info.texture(), warnings)?, info.tex_coord());
        }
        Ok((out, transforms))
    }
}
