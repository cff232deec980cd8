//! Binary glTF 2.0 writer: the input's node hierarchy (or one mesh node), one primitive per
//! material, textures embedded as PNG.
//!
//! Output is checked by the Khronos glTF validator in the test suite; the rules it enforces
//! (unit normals and tangents, exact POSITION bounds, 4-byte alignment, padded chunks) are
//! kept here by construction.

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::Path;

use rayon::prelude::*;
use serde_json::{Value, json};

use super::{ExportOptions, ExportReport, Staged};
use matany_mesh::files::encode_png;
use matany_mesh::math::normalized;
use matany_mesh::scene::{Mat4, Trs, det3, inverse_affine, mul, normal_matrix, transform_point, transform_vector, world_matrices};
use matany_mesh::{AlphaMode, Material, Mesh, TextureRef};
use matany_mesh::{MeshError, Result};

const FLOAT: u32 = 5126;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;

#[derive(Default)]
struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Builder {
    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        let mut v = json!({ "buffer": 0, "byteOffset": offset, "byteLength": bytes.len() });
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.views.push(v);
        self.views.len() - 1
    }

    fn floats<const N: usize>(&mut self, data: &[[f32; N]], kind: &str, bounds: bool) -> usize {
        let bytes: Vec<u8> = data.iter().flatten().flat_map(|f| f.to_le_bytes()).collect();
        let view = self.view(&bytes, Some(ARRAY_BUFFER));
        let mut a = json!({ "bufferView": view, "componentType": FLOAT, "count": data.len(), "type": kind });
        if bounds {
            let mut lo = [f32::INFINITY; N];
            let mut hi = [f32::NEG_INFINITY; N];
            for p in data {
                for k in 0..N {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
            a["min"] = json!(lo.to_vec());
            a["max"] = json!(hi.to_vec());
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    fn indices(&mut self, data: &[u32], vertex_count: usize) -> usize {
        let (bytes, ty): (Vec<u8>, u32) = if vertex_count <= u16::MAX as usize {
            (data.iter().flat_map(|&i| (i as u16).to_le_bytes()).collect(), UNSIGNED_SHORT)
        } else {
            (data.iter().flat_map(|i| i.to_le_bytes()).collect(), UNSIGNED_INT)
        };
        let view = self.view(&bytes, Some(ELEMENT_ARRAY_BUFFER));
        self.accessors.push(json!({ "bufferView": view, "componentType": ty, "count": data.len(), "type": "SCALAR" }));
        self.accessors.len() - 1
    }
}

/// Serializes `mesh` as GLB bytes.
pub fn glb_bytes(mesh: &Mesh, options: &ExportOptions, path_for_errors: &Path) -> Result<(Vec<u8>, Vec<String>)> {
    mesh.check().map_err(|m| MeshError::Unusable { path: path_for_errors.to_path_buf(), message: m })?;
    let mesh = &*with_tangents(mesh, options);
    let mut warnings = Vec::new();
    let mut b = Builder::default();
    let used_materials = used_materials(mesh);
    let embedded = embed_textures(&mut b, mesh, &used_textures(mesh, &used_materials, options), path_for_errors)?;
    let (materials, material_index) = materials_json(mesh, &used_materials, options, &embedded, &mut warnings);
    let scene = match options.hierarchy.then(|| node_frames(mesh)).flatten() {
        Some(frames) => hierarchy_json(&mut b, mesh, options, &frames, &material_index),
        None => {
            if options.hierarchy && !mesh.nodes.is_empty() {
                warnings.push("a node's transform cannot be inverted (zero scale): the geometry is written as one node".into());
            }
            single_node_json(&mut b, mesh, options, &used_materials, &material_index)
        }
    };
    let doc = document(scene, &options.generator, materials, &b, embedded);
    let out = glb_container(&doc, b.bin, path_for_errors)?;
    Ok((out, warnings))
}

/// `mesh`, with tangents generated when it is about to be written with a normal map and
/// none.
fn with_tangents<'m>(mesh: &'m Mesh, options: &ExportOptions) -> Cow<'m, Mesh> {
    // Normal maps need a tangent frame; shipping MikkTSpace tangents means every viewer
    // decodes them the same way instead of generating its own.
    match mesh.materials.iter().find_map(|m| m.normal_texture) {
        Some(r) if options.tangents && mesh.tangents.is_empty() => {
            let mut m = mesh.clone();
            m.generate_tangents(r.tex_coord as usize);
            Cow::Owned(m)
        }
        _ => Cow::Borrowed(mesh),
    }
}

/// The materials some triangle uses, in index order: only those are written.
fn used_materials(mesh: &Mesh) -> Vec<usize> {
    let mut seen = vec![false; mesh.materials.len()];
    for &m in &mesh.material_ids {
        seen[m as usize] = true;
    }
    (0..mesh.materials.len()).filter(|&m| seen[m]).collect()
}

/// The textures the written materials reference, each once, in first-use order.
fn used_textures(mesh: &Mesh, used_materials: &[usize], options: &ExportOptions) -> Vec<usize> {
    let mut used_textures: Vec<usize> = Vec::new();
    let mut slot = |r: Option<TextureRef>| {
        if let Some(r) = r
            && !used_textures.contains(&r.texture)
        {
            used_textures.push(r.texture);
        }
    };
    for &m in used_materials {
        let mat = &mesh.materials[m];
        slot(mat.base_color_texture);
        slot(mat.metallic_roughness_texture);
        slot(mat.normal_texture);
        if options.occlusion {
            slot(mat.occlusion_texture);
        }
        slot(mat.emissive_texture);
    }
    used_textures
}

/// The glTF `images` and `textures` arrays, and where each mesh texture landed in them.
struct Embedded {
    images: Vec<Value>,
    textures: Vec<Value>,
    /// Mesh texture index → glTF texture index.
    texture_index: HashMap<usize, usize>,
}

impl Embedded {
    /// A material's reference to a texture, as a glTF textureInfo.
    fn info(&self, r: TextureRef) -> Value {
        json!({ "index": self.texture_index[&r.texture], "texCoord": r.tex_coord })
    }
}

/// Stores the textures in `used` in the binary chunk as PNG (encoding is the slow part, so it
/// runs in parallel).
fn embed_textures(b: &mut Builder, mesh: &Mesh, used: &[usize], path_for_errors: &Path) -> Result<Embedded> {
    let pngs: Vec<Vec<u8>> = used.par_iter().map(|&t| encode_png(&mesh.textures[t].image, path_for_errors)).collect::<Result<_>>()?;
    let mut e = Embedded { images: Vec::new(), textures: Vec::new(), texture_index: HashMap::new() };
    for (k, (&t, png)) in used.iter().zip(&pngs).enumerate() {
        let view = b.view(png, None);
        e.images.push(json!({ "bufferView": view, "mimeType": "image/png", "name": mesh.textures[t].name }));
        e.textures.push(json!({ "source": k, "sampler": 0 }));
        e.texture_index.insert(t, k);
    }
    Ok(e)
}

/// The glTF `materials` array, and each mesh material's index in it.
fn materials_json(
    mesh: &Mesh,
    used_materials: &[usize],
    options: &ExportOptions,
    embedded: &Embedded,
    warnings: &mut Vec<String>,
) -> (Vec<Value>, HashMap<usize, usize>) {
    let mut materials = Vec::new();
    let mut material_index = HashMap::new();
    for &m in used_materials {
        material_index.insert(m, materials.len());
        materials.push(material_json(&mesh.materials[m], options, embedded, warnings));
    }
    (materials, material_index)
}

/// One material, with its factors clamped to the ranges glTF allows.
fn material_json(mat: &Material, options: &ExportOptions, embedded: &Embedded, warnings: &mut Vec<String>) -> Value {
    let info = |r: TextureRef| embedded.info(r);
    let mut pbr = json!({
        "baseColorFactor": mat.base_color_factor.map(|c| c.clamp(0.0, 1.0)),
        "metallicFactor": mat.metallic_factor.clamp(0.0, 1.0),
        "roughnessFactor": mat.roughness_factor.clamp(0.0, 1.0),
    });
    if let Some(r) = mat.base_color_texture {
        pbr["baseColorTexture"] = info(r);
    }
    if let Some(r) = mat.metallic_roughness_texture {
        pbr["metallicRoughnessTexture"] = info(r);
    }
    let mut j = json!({ "name": mat.name, "pbrMetallicRoughness": pbr, "doubleSided": mat.double_sided });
    if let Some(r) = mat.normal_texture {
        let mut n = info(r);
        n["scale"] = json!(mat.normal_scale);
        j["normalTexture"] = n;
    }
    if let (Some(r), true) = (mat.occlusion_texture, options.occlusion) {
        let mut o = info(r);
        o["strength"] = json!(mat.occlusion_strength.clamp(0.0, 1.0));
        j["occlusionTexture"] = o;
    }
    if mat.emissive_factor.iter().any(|&c| c > 0.0) {
        j["emissiveFactor"] = json!(mat.emissive_factor.map(|c| c.clamp(0.0, 1.0)));
    }
    if let Some(r) = mat.emissive_texture {
        j["emissiveTexture"] = info(r);
        if mat.emissive_factor.iter().all(|&c| c <= 0.0) {
            warnings.push(format!("material {:?} has an emissive texture with a zero factor", mat.name));
        }
    }
    match mat.alpha_mode {
        AlphaMode::Opaque => {}
        AlphaMode::Blend => j["alphaMode"] = json!("BLEND"),
        AlphaMode::Mask => {
            j["alphaMode"] = json!("MASK");
            j["alphaCutoff"] = json!(mat.alpha_cutoff.max(0.0));
        }
    }
    j
}

/// The glTF `nodes`, `meshes` and the scene's root nodes.
struct SceneJson {
    nodes: Vec<Value>,
    meshes: Vec<Value>,
    roots: Vec<usize>,
}

/// The single-mesh layout: one node holding every triangle, placed as `options` asks.
fn single_node_json(b: &mut Builder, mesh: &Mesh, options: &ExportOptions, used_materials: &[usize], material_index: &HashMap<usize, usize>) -> SceneJson {
    // One primitive per material, each with only the vertices it uses.
    let by_material = triangles_by(&mesh.material_ids, mesh.materials.len(), 0..mesh.triangles.len());
    let primitives: Vec<Value> = used_materials.iter().map(|&m| primitive_json(b, mesh, &by_material[m], material_index[&m], None)).collect();
    let placement = options.transform(mesh);
    let mut node = json!({ "mesh": 0, "name": "matany" });
    if !placement.is_identity() {
        node["scale"] = json!(vec![placement.scale; 3]);
        node["translation"] = json!(placement.translation);
    }
    SceneJson { nodes: vec![node], meshes: vec![json!({ "primitives": primitives })], roots: vec![0] }
}

/// The triangles among `tris` grouped by their id in `ids` (one list per id below `count`).
fn triangles_by(ids: &[u32], count: usize, tris: impl Iterator<Item = usize>) -> Vec<Vec<usize>> {
    let mut by: Vec<Vec<usize>> = vec![Vec::new(); count];
    for t in tris {
        by[ids[t] as usize].push(t);
    }
    by
}

/// How one node's triangles go from the mesh's frame into the node's own.
struct NodeFrame {
    /// inverse(node's world transform) · placement.
    to_local: Mat4,
    /// What carries normals the same way.
    normals: Mat4,
    /// Whether the node's transform mirrors: glTF then reverses the winding on display, so
    /// the written winding is reversed too.
    mirrored: bool,
}

/// Each node's frame, or None when the mesh has no nodes or a node holding triangles has a
/// transform that cannot be inverted.
fn node_frames(mesh: &Mesh) -> Option<Vec<Option<NodeFrame>>> {
    if mesh.nodes.is_empty() {
        return None;
    }
    let mut has_triangles = vec![false; mesh.nodes.len()];
    for &n in &mesh.node_ids {
        has_triangles[n as usize] = true;
    }
    // Node transforms work in the user's original frame, so the mesh's own coordinates are
    // taken back there first; a normalized export wraps the roots instead (`hierarchy_json`).
    let to_original = mesh.to_world.to_matrix();
    let to_original: Mat4 = std::array::from_fn(|c| std::array::from_fn(|r| to_original[4 * c + r]));
    world_matrices(&mesh.nodes)
        .iter()
        .zip(has_triangles)
        .map(|(world, used)| {
            if !used {
                return Some(None);
            }
            let to_local = mul(&inverse_affine(world)?, &to_original);
            Some(Some(NodeFrame { normals: normal_matrix(&to_local), mirrored: det3(&to_local) < 0.0, to_local }))
        })
        .collect()
}

/// The input's hierarchy: every node that holds triangles or has a descendant that does, with
/// its name and local transform, and one mesh per node (named after the input's mesh) holding
/// that node's triangles in its own frame, one primitive per material.
fn hierarchy_json(b: &mut Builder, mesh: &Mesh, options: &ExportOptions, frames: &[Option<NodeFrame>], material_index: &HashMap<usize, usize>) -> SceneJson {
    let nodes = &mesh.nodes;
    // Cameras, lights and skeleton joints are not written: a node stays if it or a
    // descendant holds triangles. Parents come first, so one backward pass decides.
    let mut keep: Vec<bool> = frames.iter().map(Option::is_some).collect();
    for i in (0..nodes.len()).rev() {
        if let (true, Some(p)) = (keep[i], nodes[i].parent) {
            keep[p as usize] = true;
        }
    }
    let kept: Vec<usize> = (0..nodes.len()).filter(|&i| keep[i]).collect();
    let by_node = triangles_by(&mesh.node_ids, nodes.len(), 0..mesh.triangles.len());
    // Each kept node's kept children, in order, from one pass over the parents.
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); nodes.len()];
    for (k, &c) in kept.iter().enumerate() {
        if let Some(p) = nodes[c].parent {
            children[p as usize].push(k);
        }
    }
    let mut out = SceneJson { nodes: Vec::new(), meshes: Vec::new(), roots: Vec::new() };
    for &i in &kept {
        let node = &nodes[i];
        let mut j = json!({});
        if !node.name.is_empty() {
            j["name"] = json!(node.name);
        }
        let Trs { translation, rotation, scale } = node.transform;
        if translation != [0.0; 3] {
            j["translation"] = json!(translation);
        }
        if rotation != [0.0, 0.0, 0.0, 1.0] {
            j["rotation"] = json!(rotation);
        }
        if scale != [1.0; 3] {
            j["scale"] = json!(scale);
        }
        if !children[i].is_empty() {
            j["children"] = json!(children[i]);
        }
        if let Some(frame) = &frames[i] {
            let by_material = triangles_by(&mesh.material_ids, mesh.materials.len(), by_node[i].iter().copied());
            let primitives: Vec<Value> = (0..mesh.materials.len())
                .filter(|&m| !by_material[m].is_empty())
                .map(|m| primitive_json(b, mesh, &by_material[m], material_index[&m], Some(frame)))
                .collect();
            let name = if node.mesh_name.is_empty() { node.display_name(i) } else { node.mesh_name.clone() };
            j["mesh"] = json!(out.meshes.len());
            out.meshes.push(json!({ "name": name, "primitives": primitives }));
        }
        if node.parent.is_none() {
            out.roots.push(out.nodes.len());
        }
        out.nodes.push(j);
    }
    // A normalized export puts the whole scene under one node that undoes the placement.
    if options.placement == super::Placement::Normalized && !mesh.to_world.is_identity() {
        let back = mesh.to_world.inverse();
        out.nodes.push(json!({ "name": "matany-normalized", "scale": vec![back.scale; 3], "translation": back.translation, "children": out.roots }));
        out.roots = vec![out.nodes.len() - 1];
    }
    out
}

/// The primitive of triangles `tris`, drawn with glTF material `material`, in `frame` when
/// it belongs to a node.
fn primitive_json(b: &mut Builder, mesh: &Mesh, tris: &[usize], material: usize, frame: Option<&NodeFrame>) -> Value {
    // The vertices this primitive uses, in their original order (a single-material mesh
    // comes back vertex for vertex).
    let mut used = vec![false; mesh.positions.len()];
    for &t in tris {
        for &v in &mesh.triangles[t] {
            used[v as usize] = true;
        }
    }
    let order: Vec<usize> = (0..mesh.positions.len()).filter(|&v| used[v]).collect();
    let mut remap = vec![u32::MAX; mesh.positions.len()];
    for (new, &old) in order.iter().enumerate() {
        remap[old] = new as u32;
    }
    let mirrored = frame.is_some_and(|f| f.mirrored);
    let indices: Vec<u32> = tris
        .iter()
        .flat_map(|&t| {
            let [a, b, c] = mesh.triangles[t].map(|v| remap[v as usize]);
            if mirrored { [a, c, b] } else { [a, b, c] }
        })
        .collect();
    let attributes = attributes_json(b, mesh, &order, frame);
    let ix = b.indices(&indices, order.len());
    json!({ "attributes": attributes, "indices": ix, "material": material, "mode": 4 })
}

/// The accessors of the vertices `order` names, with normals and tangents made unit length
/// and colours clamped, as the validator requires.
fn attributes_json(b: &mut Builder, mesh: &Mesh, order: &[usize], frame: Option<&NodeFrame>) -> Value {
    let point = |p: [f32; 3]| frame.map_or(p, |f| transform_point(&f.to_local, p));
    let normal = |n: [f32; 3]| frame.map_or(n, |f| transform_vector(&f.normals, n));
    let tangent = |t: [f32; 3]| frame.map_or(t, |f| transform_vector(&f.to_local, t));
    let sign = if frame.is_some_and(|f| f.mirrored) { -1.0 } else { 1.0 };
    let positions: Vec<[f32; 3]> = order.iter().map(|&v| point(mesh.positions[v])).collect();
    let mut attributes = json!({ "POSITION": b.floats(&positions, "VEC3", true) });
    if !mesh.normals.is_empty() {
        let n: Vec<[f32; 3]> = order.iter().map(|&v| normalized(normal(mesh.normals[v])).unwrap_or([0.0, 1.0, 0.0])).collect();
        attributes["NORMAL"] = json!(b.floats(&n, "VEC3", false));
    }
    if !mesh.tangents.is_empty() {
        let t: Vec<[f32; 4]> = order
            .iter()
            .map(|&v| {
                let t = mesh.tangents[v];
                let xyz = normalized(tangent([t[0], t[1], t[2]])).unwrap_or([1.0, 0.0, 0.0]);
                [xyz[0], xyz[1], xyz[2], sign * if t[3] < 0.0 { -1.0 } else { 1.0 }]
            })
            .collect();
        attributes["TANGENT"] = json!(b.floats(&t, "VEC4", false));
    }
    for (i, set) in mesh.uv_sets.iter().enumerate() {
        let uv: Vec<[f32; 2]> = order.iter().map(|&v| set[v]).collect();
        attributes[format!("TEXCOORD_{i}")] = json!(b.floats(&uv, "VEC2", false));
    }
    if !mesh.colors.is_empty() {
        let c: Vec<[f32; 4]> = order.iter().map(|&v| mesh.colors[v].map(|x| x.clamp(0.0, 1.0))).collect();
        attributes["COLOR_0"] = json!(b.floats(&c, "VEC4", false));
    }
    attributes
}

/// The glTF JSON: one scene of `scene`'s nodes and meshes, the materials and the data.
fn document(scene: SceneJson, generator: &str, materials: Vec<Value>, b: &Builder, embedded: Embedded) -> Value {
    let mut doc = json!({
        "asset": { "version": "2.0", "generator": generator },
        "scene": 0,
        "scenes": [{ "nodes": scene.roots }],
        "nodes": scene.nodes,
        "meshes": scene.meshes,
        "materials": materials,
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{ "byteLength": b.bin.len() }],
    });
    if !embedded.textures.is_empty() {
        doc["textures"] = json!(embedded.textures);
        doc["images"] = json!(embedded.images);
        // Trilinear filtering with repeat: what engines default to.
        doc["samplers"] = json!([{ "magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497 }]);
    }
    doc
}

/// The GLB container: header, JSON chunk and BIN chunk, each padded to 4 bytes.
fn glb_container(doc: &Value, mut bin: Vec<u8>, path_for_errors: &Path) -> Result<Vec<u8>> {
    let mut json_bytes = serde_json::to_vec(doc).map_err(|e| MeshError::Unusable { path: path_for_errors.to_path_buf(), message: e.to_string() })?;
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let total = 12 + 8 + json_bytes.len() + 8 + bin.len();
    if total > u32::MAX as usize {
        return Err(MeshError::Unusable { path: path_for_errors.to_path_buf(), message: format!("GLB would be {total} bytes, over the format's 4 GiB limit") });
    }
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json_bytes);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    Ok(out)
}

/// Writes `mesh` as a GLB file at `dest`, atomically.
pub fn write_glb(mesh: &Mesh, dest: &Path, options: &ExportOptions) -> Result<ExportReport> {
    let (bytes, warnings) = glb_bytes(mesh, options, dest)?;
    let mut staged = Staged::new();
    staged.add(dest, &bytes)?;
    let files = staged.commit()?;
    Ok(ExportReport { files, bytes: bytes.len() as u64, warnings })
}
