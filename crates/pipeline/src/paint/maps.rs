//! The maps on the atlas and the painted mesh: the user's albedo kept where it is theirs,
//! the maps as textures, and the input's material slots wired to them.

use super::*;

/// The input's albedo as the output's: when the mesh keeps its UVs and every triangle's
/// base colour is one texture on UV0 with a white factor and no vertex colours, that texture
/// itself (every texel exact, at its own resolution); otherwise the base colour sampled at
/// each chart texel of the atlas, padded and filled as the other maps. None when the mesh has
/// no base colour to keep.
pub(super) fn kept_albedo(mesh: &Mesh, same_uvs: bool, atlas: &UvAtlas, materials: &Materials<'_>, padding: u32) -> Option<Image> {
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

/// [`kept_albedo_source`]'s texture as an image (every texel exact).
pub(super) fn kept_albedo_texture(mesh: &Mesh) -> Option<Image> {
    let rgba = kept_albedo_source(mesh)?.image.to_rgba8();
    let mut img = Image::new(rgba.width(), rgba.height(), [0.0; 4]);
    img.pixels.par_iter_mut().zip(rgba.as_raw().par_chunks(4)).for_each(|(p, q)| *p = [q[0] as f32 / 255.0, q[1] as f32 / 255.0, q[2] as f32 / 255.0, 1.0]);
    Some(img)
}

/// The one base-colour texture every triangle uses on UV0 with a white factor and no vertex
/// colours; None when the base colour is anything else.
pub(super) fn kept_albedo_source(mesh: &Mesh) -> Option<&matany_mesh::Texture> {
    let first = mesh.materials.first()?.base_color_texture;
    let one_texture = mesh.colors.is_empty()
        && first.is_some_and(|r| r.tex_coord == 0)
        && mesh
            .material_ids
            .iter()
            .all(|&m| mesh.materials.get(m as usize).is_some_and(|mat| mat.base_color_texture == first && mat.base_color_factor[..3] == [1.0, 1.0, 1.0]));
    mesh.textures.get(first.filter(|_| one_texture)?.texture)
}

/// The base colour (factors, texture and vertex colours; linear) at every chart texel.
pub(super) fn base_colors(atlas: &UvAtlas, materials: &Materials<'_>) -> Vec<Option<[f32; 3]>> {
    (0..atlas.len())
        .into_par_iter()
        .map(|i| atlas.in_chart(i).then(|| materials.surface(atlas.triangle[i], atlas.bary[i], atlas.normal[i]).base_color))
        .collect()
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

/// Takes the maps a painter replaces — metallic-roughness, normal, occlusion, and the
/// tangents of the normal map — off `mesh`'s materials, and the textures no material uses
/// any more (a validator flags unused ones) out of it.
pub(super) fn without_replaced_maps(mesh: &mut Mesh) {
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
pub(super) fn map_textures(rm: &Image, bump: &Image) -> (matany_mesh::Texture, Option<matany_mesh::Texture>) {
    let mut gltf_mr = rm.clone();
    for p in &mut gltf_mr.pixels {
        p[0] = 0.0;
    }
    let flat = bump.pixels.iter().all(|p| (p[0] - 0.5).abs() < 1e-6 && (p[1] - 0.5).abs() < 1e-6 && (p[2] - 1.0).abs() < 1e-6);
    (rgb_texture("metallicRoughness", gltf_mr.to_rgba8(false)), (!flat).then(|| rgb_texture("normal", bump.to_rgba8(false))))
}

pub(super) fn rgb_texture(name: &str, img: image::RgbaImage) -> matany_mesh::Texture {
    matany_mesh::Texture {
        name: name.into(),
        image: std::sync::Arc::new(image::DynamicImage::ImageRgb8(image::DynamicImage::ImageRgba8(img).to_rgb8())),
        source: None,
    }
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
