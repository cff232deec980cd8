//! glTF 2.0: `.gltf` with external or `data:` buffers and images, and `.glb`.
//!
//! The `gltf` crate parses and validates the JSON; buffers and images are resolved here rather
//! than with `gltf::import`, because every URI must pass [`super::resolve_resource`] (assets
//! come from strangers) and accessor byte ranges must be checked before the crate's reader
//! indexes into them.

mod material;

use std::collections::HashMap;
use std::path::Path;

use base64::Engine as _;
use gltf::Gltf;

use matany_mesh::Limits;
use matany_mesh::scene::{Node, Trs};
use matany_mesh::{Location, MeshError, Result};
use matany_mesh::{Material, Mesh};

use super::texture_transform::SlotTransform;

use matany_mesh::scene::{IDENTITY, Mat4, det3, mul, normal_matrix, transform_point, transform_vector};

fn json_loc(p: impl Into<String>) -> Location {
    Location::Json(p.into())
}

/// Decodes a `data:` URI's payload (base64 only, as glTF requires).
fn decode_data_uri(uri: &str, path: &Path, loc: &Location) -> Result<Vec<u8>> {
    let Some((header, payload)) = uri.split_once(',') else {
        return Err(MeshError::invalid(path, loc.clone(), "data URI has no ',' separator"));
    };
    if !header.ends_with(";base64") {
        return Err(MeshError::unsupported(path, loc.clone(), "data URI encoding (glTF data URIs must be base64)".to_string()));
    }
    base64::engine::general_purpose::STANDARD
        .decode(payload.trim())
        .map_err(|e| MeshError::invalid(path, loc.clone(), format!("data URI is not valid base64: {e}")))
}

/// Reads what a URI names: a data URI or a file inside the asset's folder.
fn read_uri(uri: &str, path: &Path, loc: &Location, limits: &Limits) -> Result<Option<Vec<u8>>> {
    if uri.starts_with("data:") {
        return decode_data_uri(uri, path, loc).map(Some);
    }
    let decoded = percent_encoding::percent_decode_str(uri).decode_utf8_lossy();
    let file = super::resolve_resource(path, &decoded, loc)?;
    if file.is_dir() {
        return Err(MeshError::invalid(path, loc.clone(), format!("{uri:?} is a folder, not a file")));
    }
    if !file.exists() {
        return Ok(None);
    }
    super::read_file(&file, limits).map(Some)
}

fn validation_error(path: &Path, err: gltf::Error) -> MeshError {
    match err {
        gltf::Error::Validation(errors) => {
            let (json_path, first) = &errors[0];
            let p = json_path.to_string();
            if matches!(first, gltf::json::validation::Error::Unsupported) {
                // The only unsupported-value check in the crate is a required extension.
                return MeshError::unsupported(
                    path,
                    json_loc(p),
                    "required extension (matany reads core glTF 2.0; decompress or re-export the asset without it)".to_string(),
                );
            }
            let more = if errors.len() > 1 { format!(" (and {} more problems)", errors.len() - 1) } else { String::new() };
            MeshError::invalid(path, json_loc(p), format!("{first}{more}"))
        }
        gltf::Error::Deserialize(e) => MeshError::invalid(path, Location::File, format!("not valid glTF JSON (line {}, column {}): {e}", e.line(), e.column())),
        gltf::Error::Binary(e) => MeshError::invalid(path, Location::File, format!("malformed GLB container: {e}")),
        gltf::Error::Io(e) => MeshError::io(path, e),
    }
}

/// Required extensions matany implements itself (the `gltf` crate refuses every required
/// extension it does not know).
const HANDLED_EXTENSIONS: &[&str] = &["EXT_meshopt_compression", super::draco::EXTENSION, "KHR_texture_basisu", QUANTIZATION];

/// Integer vertex attributes (gltfpack and gltf-transform's meshopt output use it nearly
/// always): read as floats by [`dequantized`].
const QUANTIZATION: &str = "KHR_mesh_quantization";

/// The crate's validation, less its refusal of the required extensions in
/// [`HANDLED_EXTENSIONS`] and of the bufferView-less accessors of Draco primitives.
fn validate(doc: &gltf::Document) -> std::result::Result<(), gltf::Error> {
    use gltf::json::validation::Validate;
    let root = doc.as_json();
    let mut errors = Vec::new();
    root.validate(root, gltf::json::Path::new, &mut |p, e| errors.push((p(), e)));
    let handled: Vec<String> = root
        .extensions_required
        .iter()
        .enumerate()
        .filter(|(_, e)| HANDLED_EXTENSIONS.contains(&e.as_str()))
        .map(|(i, _)| format!("extensionsRequired[{i}]"))
        .collect();
    errors.retain(|(p, e)| {
        let p = p.to_string();
        !(matches!(e, gltf::json::validation::Error::Unsupported) && handled.iter().any(|h| p == *h || p.starts_with(&format!("{h} "))))
    });
    let draco = super::draco::dataless_accessors(root);
    errors.retain(|(p, e)| !(matches!(e, gltf::json::validation::Error::Missing) && draco.contains(&p.to_string())));
    if errors.is_empty() { Ok(()) } else { Err(gltf::Error::Validation(errors)) }
}

/// Checks that an accessor's bytes lie inside its buffer view and buffer, with overflow-safe
/// arithmetic, before the `gltf` reader slices them.
fn check_accessor(accessor: &gltf::Accessor<'_>, buffers: &[Vec<u8>]) -> std::result::Result<(), String> {
    let count = accessor.count();
    if count == 0 {
        return Err("accessor count is 0".into());
    }
    let elem = accessor.size();
    if let Some(view) = accessor.view() {
        let stride = view.stride().unwrap_or(elem);
        if stride < elem {
            return Err(format!("byteStride {stride} is smaller than the element size {elem}"));
        }
        let end = (count - 1)
            .checked_mul(stride)
            .and_then(|x| x.checked_add(elem))
            .and_then(|x| x.checked_add(accessor.offset()))
            .ok_or("accessor extent overflows")?;
        if end > view.length() {
            return Err(format!("accessor needs {end} bytes but its buffer view has {}", view.length()));
        }
        check_view(&view, buffers)?;
    }
    if let Some(sparse) = accessor.sparse() {
        if sparse.count() == 0 {
            return Err("sparse count is 0".into());
        }
        for (view, offset, size) in [
            (sparse.indices().view(), sparse.indices().offset(), sparse.indices().index_type().size()),
            (sparse.values().view(), sparse.values().offset(), elem),
        ] {
            let end = sparse.count().checked_mul(size).and_then(|x| x.checked_add(offset)).ok_or("sparse extent overflows")?;
            if end > view.length() {
                return Err(format!("sparse data needs {end} bytes but its buffer view has {}", view.length()));
            }
            check_view(&view, buffers)?;
        }
    }
    Ok(())
}

fn check_view(view: &gltf::buffer::View<'_>, buffers: &[Vec<u8>]) -> std::result::Result<(), String> {
    let end = view.offset().checked_add(view.length()).ok_or("buffer view extent overflows")?;
    let have = buffers.get(view.buffer().index()).map_or(0, Vec::len);
    if end > have {
        return Err(format!("buffer view {} ends at byte {end}, past the buffer's {have} bytes", view.index()));
    }
    Ok(())
}

struct Loader<'a> {
    path: &'a Path,
    limits: &'a Limits,
    doc: &'a gltf::Document,
    buffers: Vec<Vec<u8>>,
    /// glTF image index → matany texture index (None: missing, warned about once).
    image_textures: HashMap<usize, Option<usize>>,
    mesh: Mesh,
    /// glTF material index → matany material index, once read.
    materials: Vec<Option<u32>>,
    /// The material of primitives without one, once needed.
    default_material: Option<u32>,
    /// The texture transforms of the materials' slots, baked once the mesh is complete.
    slot_transforms: Vec<SlotTransform>,
}

impl<'a> Loader<'a> {
    /// Walks the scene from `roots` with world transforms, keeping every node and adding the
    /// primitives of its mesh.
    fn walk(&mut self, roots: Vec<gltf::Node<'a>>, warnings: &mut Vec<String>) -> Result<()> {
        let path = self.path;
        let mut visited = vec![false; self.doc.nodes().len()];
        // Each entry: the node, its parent's world transform, and its parent's index in the kept
        // node list (nodes are kept in the order visited, so parents come first).
        let mut stack: Vec<(gltf::Node<'_>, Mat4, Option<u32>)> = roots.into_iter().rev().map(|n| (n, IDENTITY, None)).collect();
        while let Some((node, parent, parent_index)) = stack.pop() {
            if std::mem::replace(&mut visited[node.index()], true) {
                return Err(MeshError::invalid(
                    path,
                    json_loc(format!("nodes[{}]", node.index())),
                    "node is reached twice: the node graph has a cycle or a shared child",
                ));
            }
            let world = mul(&parent, &node.transform().matrix());
            if world.iter().flatten().any(|v| !v.is_finite()) {
                return Err(MeshError::invalid(path, json_loc(format!("nodes[{}]", node.index())), "node transform is not finite"));
            }
            let index = self.mesh.nodes.len() as u32;
            self.mesh.nodes.push(kept_node(&node, parent_index));
            if let Some(mesh) = node.mesh() {
                // Skinned meshes are taken in bind pose: glTF ignores the skinned node's own
                // transform, and with joints at rest the skin matrices cancel out.
                let transform = if node.skin().is_some() { IDENTITY } else { world };
                for prim in mesh.primitives() {
                    let material = self.material_id(prim.material(), warnings)?;
                    self.read_primitive(mesh.index(), prim, &transform, material, warnings)?;
                    let triangles = self.mesh.triangles.len();
                    self.mesh.node_ids.resize(triangles, index);
                }
            }
            for child in node.children().collect::<Vec<_>>().into_iter().rev() {
                stack.push((child, world, Some(index)));
            }
        }
        Ok(())
    }

    /// The mesh material of a primitive's material: read at its first use, with its slots'
    /// texture transforms; primitives without one share a default material.
    fn material_id(&mut self, material: gltf::Material<'_>, warnings: &mut Vec<String>) -> Result<u32> {
        Ok(match material.index() {
            Some(i) => match self.materials[i] {
                Some(m) => m,
                None => {
                    let (m, transforms) = self.material(material, warnings)?;
                    let id = self.mesh.materials.len() as u32;
                    self.mesh.materials.push(m);
                    self.slot_transforms.extend(transforms.into_iter().map(|(role, set, transform)| SlotTransform { material: id, role, set, transform }));
                    self.materials[i] = Some(id);
                    id
                }
            },
            None => *self.default_material.get_or_insert_with(|| {
                self.mesh.materials.push(Material { name: "default".into(), ..Material::default() });
                self.mesh.materials.len() as u32 - 1
            }),
        })
    }

    fn read_primitive(&mut self, mesh_index: usize, prim: gltf::Primitive<'_>, world: &Mat4, material: u32, warnings: &mut Vec<String>) -> Result<()> {
        let loc = format!("meshes[{mesh_index}].primitives[{}]", prim.index());
        use gltf::mesh::Mode;
        let mode = prim.mode();
        if matches!(mode, Mode::Points | Mode::Lines | Mode::LineLoop | Mode::LineStrip) {
            warnings.push(format!("{} at {loc}: {mode:?} primitive skipped (only triangles carry surfaces)", self.path.display()));
            return Ok(());
        }
        // KHR_draco_mesh_compression: the Draco stream replaces the accessors' data.
        let have = (self.mesh.positions.len() as u64, self.mesh.triangles.len() as u64);
        if let Some(d) = super::draco::decode_primitive(self.path, self.doc, &prim, &loc, &self.buffers, self.limits, have)? {
            let attributes = Attributes { positions: d.positions, normals: d.normals, tangents: d.tangents, colors: d.colors, uv_sets: d.uv_sets };
            append_primitive(&mut self.mesh, world, attributes, &d.triangles, material);
            return Ok(());
        }
        self.check_primitive_accessors(&prim, &loc)?;
        let Some(attributes) = self.read_attributes(&prim, &loc)? else {
            warnings.push(format!("{} at {loc}: primitive without POSITION skipped", self.path.display()));
            return Ok(());
        };
        let tris = self.read_triangles(&prim, &loc, attributes.positions.len())?;
        append_primitive(&mut self.mesh, world, attributes, &tris, material);
        Ok(())
    }

    /// Checks the primitive's accessors before the `gltf` reader touches them: it indexes
    /// buffers unchecked and treats layouts glTF does not allow as unreachable.
    fn check_primitive_accessors(&self, prim: &gltf::Primitive<'_>, loc: &str) -> Result<()> {
        for (semantic, accessor) in prim.attributes() {
            check_accessor(&accessor, &self.buffers)
                .map_err(|m| MeshError::invalid(self.path, json_loc(format!("{loc}.attributes.{}", semantic.to_string())), m))?;
        }
        let quantized = self.doc.extensions_used().any(|e| e == QUANTIZATION);
        for (semantic, accessor) in prim.attributes() {
            allowed_layout(&semantic, &accessor, quantized)
                .map_err(|m| MeshError::invalid(self.path, json_loc(format!("{loc}.attributes.{}", semantic.to_string())), m))?;
        }
        if let Some(acc) = prim.indices() {
            check_accessor(&acc, &self.buffers).map_err(|m| MeshError::invalid(self.path, json_loc(format!("{loc}.indices")), m))?;
            use gltf::accessor::{DataType as D, Dimensions};
            if !matches!(acc.data_type(), D::U8 | D::U16 | D::U32) || acc.dimensions() != Dimensions::Scalar {
                return Err(MeshError::invalid(
                    self.path,
                    json_loc(format!("{loc}.indices")),
                    format!("indices must be unsigned scalars, not {:?} {:?}", acc.data_type(), acc.dimensions()),
                ));
            }
        }
        Ok(())
    }

    /// The vertex attributes matany keeps, each checked to have one entry per position;
    /// None when the primitive has no POSITION.
    fn read_attributes(&self, prim: &gltf::Primitive<'_>, loc: &str) -> Result<Option<Attributes>> {
        let buffers = &self.buffers;
        let reader = prim.reader(|b| buffers.get(b.index()).map(Vec::as_slice));
        let attribute = |semantic: gltf::Semantic| prim.get(&semantic);
        let Some(positions) = attribute(gltf::Semantic::Positions).and_then(|a| dequantized::<3>(&a, buffers)) else { return Ok(None) };
        let n = positions.len();
        let base = self.mesh.positions.len() as u64;
        if base + n as u64 > self.limits.max_vertices {
            return Err(MeshError::Limit { path: self.path.to_path_buf(), what: "vertex count", actual: base + n as u64, limit: self.limits.max_vertices });
        }
        let bad_len = |attr: &str, len: usize| {
            MeshError::invalid(self.path, json_loc(format!("{loc}.attributes.{attr}")), format!("has {len} elements but POSITION has {n}"))
        };
        let normals: Option<Vec<[f32; 3]>> = attribute(gltf::Semantic::Normals).and_then(|a| dequantized(&a, buffers));
        let tangents: Option<Vec<[f32; 4]>> = attribute(gltf::Semantic::Tangents).and_then(|a| dequantized(&a, buffers));
        let colors: Option<Vec<[f32; 4]>> = reader.read_colors(0).map(|c| c.into_rgba_f32().collect());
        let mut uv_sets: Vec<Vec<[f32; 2]>> = Vec::new();
        while let Some(set) = attribute(gltf::Semantic::TexCoords(uv_sets.len() as u32)).and_then(|a| dequantized(&a, buffers)) {
            uv_sets.push(set);
        }
        for (name, len) in
            [("NORMAL", normals.as_ref().map(Vec::len)), ("TANGENT", tangents.as_ref().map(Vec::len)), ("COLOR_0", colors.as_ref().map(Vec::len))]
        {
            if let Some(len) = len
                && len != n
            {
                return Err(bad_len(name, len));
            }
        }
        for (i, set) in uv_sets.iter().enumerate() {
            if set.len() != n {
                return Err(bad_len(&format!("TEXCOORD_{i}"), set.len()));
            }
        }
        Ok(Some(Attributes { positions, normals, tangents, colors, uv_sets }))
    }

    /// The primitive's triangles, in its own vertex numbering, from its indices (or, without
    /// them, its vertices in order) as its mode strings them.
    fn read_triangles(&self, prim: &gltf::Primitive<'_>, loc: &str, n: usize) -> Result<Vec<[u32; 3]>> {
        use gltf::mesh::Mode;
        let buffers = &self.buffers;
        let reader = prim.reader(|b| buffers.get(b.index()).map(Vec::as_slice));
        let indices: Vec<u32> = match reader.read_indices() {
            Some(ix) => ix.into_u32().collect(),
            None => (0..n as u32).collect(),
        };
        if let Some(bad) = indices.iter().find(|&&i| i as usize >= n) {
            return Err(MeshError::invalid(self.path, json_loc(format!("{loc}.indices")), format!("index {bad} is out of range for {n} vertices")));
        }
        let mut tris: Vec<[u32; 3]> = match prim.mode() {
            Mode::Triangles => indices.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            // Strips alternate winding so that every triangle keeps the first one's orientation.
            Mode::TriangleStrip => (0..indices.len().saturating_sub(2))
                .map(|i| if i % 2 == 0 { [indices[i], indices[i + 1], indices[i + 2]] } else { [indices[i + 1], indices[i], indices[i + 2]] })
                .collect(),
            Mode::TriangleFan => (1..indices.len().saturating_sub(1)).map(|i| [indices[0], indices[i], indices[i + 1]]).collect(),
            _ => Vec::new(),
        };
        // Degenerate index triples (repeated vertices, common in strips) carry no surface.
        tris.retain(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2]);
        let total = self.mesh.triangles.len() as u64 + tris.len() as u64;
        if total > self.limits.max_triangles {
            return Err(MeshError::Limit { path: self.path.to_path_buf(), what: "triangle count", actual: total, limit: self.limits.max_triangles });
        }
        Ok(tris)
    }
}

/// A `.glb` must start with the GLB magic and a `.gltf` must be JSON: said plainly, not as a
/// JSON syntax error at line 1. Files of the other container under the wrong extension load.
fn check_container(path: &Path, bytes: &[u8]) -> Result<()> {
    let glb = bytes.starts_with(b"glTF");
    let text = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    let json = text.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{');
    if !glb && !json {
        let head: Vec<String> = bytes.iter().take(4).map(|b| format!("{b:02x}")).collect();
        return Err(MeshError::invalid(
            path,
            Location::File,
            format!("not a glTF file: it starts with bytes {} (a GLB starts with \"glTF\", a .gltf with a JSON object)", head.join(" ")),
        ));
    }
    Ok(())
}

/// Bytes the loaded mesh holds per vertex (position, normal, two UV sets, tangent, colour)
/// and per triangle (indices, material, node, part), for the estimate below.
const VERTEX_BYTES: u64 = 80;
const TRIANGLE_BYTES: u64 = 24;

/// Checks the triangles and vertices the scene will hold once every instance is expanded,
/// counted from the accessors' declared counts before anything is read or copied: a small
/// file that instances one mesh on 20,000 nodes, or reuses one mesh's accessors in 2,000
/// primitives, is refused here rather than after the copies are built.
fn check_planned_geometry(path: &Path, roots: &[gltf::Node<'_>], limits: &Limits) -> Result<()> {
    let (mut triangles, mut vertices) = (0u64, 0u64);
    let mut stack: Vec<gltf::Node<'_>> = roots.to_vec();
    let mut seen = std::collections::HashSet::new();
    while let Some(node) = stack.pop() {
        // A cycle is reported by the walk that follows; here it only must not loop.
        if !seen.insert(node.index()) {
            continue;
        }
        for prim in node.mesh().iter().flat_map(|m| m.primitives()) {
            use gltf::mesh::Mode;
            let Some(position) = prim.get(&gltf::Semantic::Positions) else { continue };
            let corners = prim.indices().map_or(position.count(), |a| a.count()) as u64;
            triangles = triangles.saturating_add(match prim.mode() {
                Mode::Triangles => corners / 3,
                Mode::TriangleStrip | Mode::TriangleFan => corners.saturating_sub(2),
                _ => 0,
            });
            vertices = vertices.saturating_add(position.count() as u64);
        }
        stack.extend(node.children());
    }
    let limit = |what, actual, limit| MeshError::Limit { path: path.to_path_buf(), what, actual, limit };
    if triangles > limits.max_triangles {
        return Err(limit("triangle count", triangles, limits.max_triangles));
    }
    if vertices > limits.max_vertices {
        return Err(limit("vertex count", vertices, limits.max_vertices));
    }
    let bytes = vertices.saturating_mul(VERTEX_BYTES).saturating_add(triangles.saturating_mul(TRIANGLE_BYTES));
    if bytes > limits.max_decoded_bytes() {
        return Err(limit("mesh bytes after instancing", bytes, limits.max_decoded_bytes()));
    }
    Ok(())
}

/// The node as kept for export: names and its transform as translation, rotation and scale
/// (a matrix node is decomposed, as engines do on import).
fn kept_node(node: &gltf::Node<'_>, parent: Option<u32>) -> Node {
    let (translation, rotation, scale) = node.transform().decomposed();
    Node {
        name: node.name().unwrap_or_default().to_string(),
        mesh_name: node.mesh().and_then(|m| m.name().map(str::to_string)).unwrap_or_default(),
        parent,
        transform: Trs { translation, rotation, scale },
    }
}

/// One primitive's vertex attributes, as read (before its node's transform).
struct Attributes {
    positions: Vec<[f32; 3]>,
    normals: Option<Vec<[f32; 3]>>,
    tangents: Option<Vec<[f32; 4]>>,
    colors: Option<Vec<[f32; 4]>>,
    uv_sets: Vec<Vec<[f32; 2]>>,
}

/// Adds a primitive to the merged mesh, in world space.
fn append_primitive(m: &mut Mesh, world: &Mat4, a: Attributes, tris: &[[u32; 3]], material: u32) {
    let Attributes { positions, normals, tangents, colors, uv_sets } = a;
    let n = positions.len();
    // Mirroring transforms flip winding; undo that so front faces stay counter-clockwise.
    let flip = det3(world) < 0.0;
    let nm = normal_matrix(world);
    let had_vertices = m.positions.len();
    m.positions.extend(positions.iter().map(|&p| transform_point(world, p)));
    // Attributes absent from this primitive but present in others are filled so that
    // every attribute keeps one entry per vertex (zeros mark missing normals for repair).
    match normals {
        Some(v) => {
            if m.normals.len() < had_vertices {
                m.normals.resize(had_vertices, [0.0; 3]);
            }
            m.normals.extend(v.iter().map(|&v| transform_vector(&nm, v)));
        }
        None => {
            if !m.normals.is_empty() {
                m.normals.resize(had_vertices + n, [0.0; 3]);
            }
        }
    }
    match tangents {
        Some(t) if m.tangents.len() == had_vertices => {
            m.tangents.extend(t.iter().map(|&t| {
                let v = transform_vector(world, [t[0], t[1], t[2]]);
                [v[0], v[1], v[2], if flip { -t[3] } else { t[3] }]
            }));
        }
        // Tangents on only some primitives are useless for a merged mesh: drop them all.
        _ => m.tangents.clear(),
    }
    match colors {
        Some(c) => {
            m.colors.resize(had_vertices, [1.0; 4]);
            m.colors.extend(c);
        }
        None if !m.colors.is_empty() => m.colors.resize(had_vertices + n, [1.0; 4]),
        None => {}
    }
    if m.uv_sets.len() < uv_sets.len() {
        m.uv_sets.resize(uv_sets.len(), vec![[0.0, 0.0]; had_vertices]);
    }
    for (i, set) in m.uv_sets.iter_mut().enumerate() {
        match uv_sets.get(i) {
            Some(uv) => set.extend_from_slice(uv),
            None => set.resize(had_vertices + n, [0.0, 0.0]),
        }
    }
    let b = had_vertices as u32;
    m.triangles.extend(tris.iter().map(|t| if flip { [t[0] + b, t[2] + b, t[1] + b] } else { t.map(|i| i + b) }));
    m.material_ids.extend(std::iter::repeat_n(material, tris.len()));
}

/// The component types and shapes glTF 2.0 allows for each vertex attribute (§3.7.2.1), and
/// with `quantized` (KHR_mesh_quantization) the integer ones it adds for positions, normals,
/// tangents and texture coordinates. The gltf crate's readers treat anything else as
/// unreachable (found by fuzzing), so it is refused here first.
fn allowed_layout(semantic: &gltf::Semantic, acc: &gltf::Accessor<'_>, quantized: bool) -> std::result::Result<(), String> {
    use gltf::Semantic as S;
    use gltf::accessor::{DataType as D, Dimensions as N};
    let (t, n, normalized) = (acc.data_type(), acc.dimensions(), acc.normalized());
    let integer = matches!(t, D::I8 | D::U8 | D::I16 | D::U16);
    let ok = match semantic {
        S::Positions => n == N::Vec3 && (t == D::F32 || (quantized && integer)),
        S::Normals => n == N::Vec3 && (t == D::F32 || (quantized && normalized && matches!(t, D::I8 | D::I16))),
        S::Tangents => n == N::Vec4 && (t == D::F32 || (quantized && normalized && matches!(t, D::I8 | D::I16))),
        S::TexCoords(_) => n == N::Vec2 && (t == D::F32 || (matches!(t, D::U8 | D::U16) && normalized) || (quantized && integer)),
        S::Colors(_) => matches!(t, D::F32 | D::U8 | D::U16) && matches!(n, N::Vec3 | N::Vec4),
        S::Joints(_) => matches!(t, D::U8 | D::U16) && n == N::Vec4,
        S::Weights(_) => matches!(t, D::F32 | D::U8 | D::U16) && n == N::Vec4,
        // Application-specific attributes ("_TEMPERATURE"): any layout, and never read.
        S::Extras(_) => true,
    };
    if ok {
        Ok(())
    } else if integer && !quantized && matches!(semantic, S::Positions | S::Normals | S::Tangents | S::TexCoords(_)) {
        Err(format!("{t:?} {n:?} needs KHR_mesh_quantization, which the file does not list in extensionsUsed"))
    } else {
        Err(format!("{t:?} {n:?} is not a layout glTF allows for this attribute"))
    }
}

/// An attribute's elements as floats: f32 as stored; integers (KHR_mesh_quantization, and
/// core glTF's normalized texture coordinates) by the spec's formulas — normalized signed
/// c / (2ⁿ⁻¹ − 1) clamped at −1, normalized unsigned c / (2ⁿ − 1), others their value.
/// None for a layout [`allowed_layout`] refuses or bytes outside their buffer.
fn dequantized<const N: usize>(acc: &gltf::Accessor<'_>, buffers: &[Vec<u8>]) -> Option<Vec<[f32; N]>>
where
    [f32; N]: gltf::accessor::Item,
    [i8; N]: gltf::accessor::Item,
    [u8; N]: gltf::accessor::Item,
    [i16; N]: gltf::accessor::Item,
    [u16; N]: gltf::accessor::Item,
{
    use gltf::accessor::DataType as D;
    fn read<'a, T: Copy, const N: usize>(acc: &gltf::Accessor<'a>, buffers: &'a [Vec<u8>], f: impl Fn(T) -> f32) -> Option<Vec<[f32; N]>>
    where
        [T; N]: gltf::accessor::Item,
    {
        let get = |b: gltf::Buffer<'a>| buffers.get(b.index()).map(Vec::as_slice);
        Some(gltf::accessor::Iter::<[T; N]>::new(acc.clone(), get)?.map(|v| v.map(&f)).collect())
    }
    let norm = acc.normalized();
    match acc.data_type() {
        D::F32 => read::<f32, N>(acc, buffers, |c| c),
        D::I8 => read::<i8, N>(acc, buffers, |c| if norm { (f32::from(c) / 127.0).max(-1.0) } else { f32::from(c) }),
        D::U8 => read::<u8, N>(acc, buffers, |c| if norm { f32::from(c) / 255.0 } else { f32::from(c) }),
        D::I16 => read::<i16, N>(acc, buffers, |c| if norm { (f32::from(c) / 32767.0).max(-1.0) } else { f32::from(c) }),
        D::U16 => read::<u16, N>(acc, buffers, |c| if norm { f32::from(c) / 65535.0 } else { f32::from(c) }),
        D::U32 => None,
    }
}

/// gltf-json 1.4's validator reads `accessors[POSITION]` unchecked; check those indices
/// first so the error names the JSON path.
fn precheck_positions(path: &Path, bytes: &[u8]) -> Result<()> {
    let Ok(Gltf { document, .. }) = Gltf::from_slice_without_validation(bytes) else { return Ok(()) };
    let root = document.as_json();
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            if let Some(a) = prim.attributes.get(&gltf::json::validation::Checked::Valid(gltf::Semantic::Positions))
                && a.value() >= root.accessors.len()
            {
                return Err(MeshError::invalid(
                    path,
                    json_loc(format!("meshes[{m}].primitives[{p}].attributes.POSITION")),
                    format!("accessor {} does not exist ({} accessors)", a.value(), root.accessors.len()),
                ));
            }
        }
    }
    Ok(())
}

pub(super) fn load(path: &Path, limits: &Limits, warnings: &mut Vec<String>) -> Result<Mesh> {
    let (doc, blob) = parse(path, limits)?;
    for ext in doc.extensions_used() {
        if ext.starts_with("KHR_materials_") && ext != "KHR_materials_emissive_strength" {
            warnings.push(format!("{}: material extension {ext} ignored (matany uses core metallic-roughness)", path.display()));
        }
    }
    let mut buffers = read_buffers(&doc, blob, path, limits)?;
    super::meshopt::decode_views(path, &doc, &mut buffers)?;
    let mut loader = Loader {
        path,
        limits,
        doc: &doc,
        buffers,
        image_textures: HashMap::new(),
        mesh: Mesh::default(),
        materials: vec![None; doc.materials().len()],
        default_material: None,
        slot_transforms: Vec::new(),
    };
    let roots = scene_roots(&doc);
    check_planned_geometry(path, &roots, limits)?;
    loader.walk(roots, warnings)?;
    let Loader { mut mesh, slot_transforms, .. } = loader;
    for w in super::texture_transform::bake(&mut mesh, &slot_transforms) {
        warnings.push(format!("{}: KHR_texture_transform: {w}", path.display()));
    }
    complete_attributes(&mut mesh);
    Ok(mesh)
}

/// The file's document and GLB binary chunk, parsed and validated, refused unless glTF 2.x.
fn parse(path: &Path, limits: &Limits) -> Result<(gltf::Document, Option<Vec<u8>>)> {
    let bytes = super::read_file(path, limits)?;
    check_container(path, &bytes)?;
    precheck_positions(path, &bytes)?;
    // The crate's validator indexes some references before checking them (found by fuzzing):
    // a panic in it is a malformed file, not a crash.
    let parsed = std::panic::catch_unwind(|| -> std::result::Result<Gltf, gltf::Error> {
        let gltf = Gltf::from_slice_without_validation(&bytes)?;
        validate(&gltf.document)?;
        Ok(gltf)
    })
    .map_err(|_| MeshError::invalid(path, Location::File, "malformed glTF: a reference points outside its array"))?;
    let Gltf { document: doc, blob } = parsed.map_err(|e| validation_error(path, e))?;
    drop(bytes);
    let version = &doc.as_json().asset.version;
    if !version.starts_with("2.") {
        return Err(MeshError::unsupported(
            path,
            json_loc("asset.version"),
            format!("glTF version {version:?} (matany reads glTF 2.0; re-export the asset as glTF 2.0)"),
        ));
    }
    Ok((doc, blob))
}

/// The buffers, in index order: the GLB binary chunk, files and data URIs, and zeroed space
/// for EXT_meshopt_compression's fallback buffers.
fn read_buffers(doc: &gltf::Document, blob: Option<Vec<u8>>, path: &Path, limits: &Limits) -> Result<Vec<Vec<u8>>> {
    let mut buffers = Vec::new();
    let mut decompressed = 0u64;
    for buffer in doc.buffers() {
        let loc = json_loc(format!("buffers[{}]", buffer.index()));
        // A meshopt file's fallback buffer holds nothing: its views are decoded into it.
        let fallback = doc.as_json().buffers[buffer.index()]
            .extensions
            .as_ref()
            .and_then(|e| e.others.get("EXT_meshopt_compression"))
            .and_then(|m| m.get("fallback"))
            .and_then(|f| f.as_bool())
            .unwrap_or(false);
        if fallback {
            decompressed = decompressed.saturating_add(buffer.length() as u64);
            let limit = limits.max_file_bytes.min(limits.max_decoded_bytes());
            if decompressed > limit {
                return Err(MeshError::Limit { path: path.to_path_buf(), what: "decompressed buffer bytes", actual: decompressed, limit });
            }
            buffers.push(vec![0u8; buffer.length()]);
            continue;
        }
        let data = match buffer.source() {
            gltf::buffer::Source::Bin => {
                blob.clone().ok_or_else(|| MeshError::invalid(path, loc.clone(), "refers to the GLB binary chunk, which is missing"))?
            }
            gltf::buffer::Source::Uri(uri) => {
                let uri_loc = json_loc(format!("buffers[{}].uri", buffer.index()));
                read_uri(uri, path, &uri_loc, limits)?.ok_or_else(|| MeshError::invalid(path, uri_loc.clone(), format!("buffer file {uri:?} not found")))?
            }
        };
        if data.len() < buffer.length() {
            return Err(MeshError::invalid(path, loc, format!("buffer has {} bytes but byteLength says {} (truncated file?)", data.len(), buffer.length())));
        }
        buffers.push(data);
    }
    Ok(buffers)
}

/// The nodes the walk starts from: the default scene's (or the first scene's), or, without
/// scenes, every root node.
fn scene_roots(doc: &gltf::Document) -> Vec<gltf::Node<'_>> {
    match doc.default_scene().or_else(|| doc.scenes().next()) {
        Some(scene) => scene.nodes().collect(),
        None => {
            let mut is_child = vec![false; doc.nodes().len()];
            for n in doc.nodes() {
                for c in n.children() {
                    is_child[c.index()] = true;
                }
            }
            doc.nodes().filter(|n| !is_child[n.index()]).collect()
        }
    }
}

/// Fills what primitives left out so that every attribute keeps one entry per vertex (or
/// none): missing normals as zeros, missing colours as white; tangents that not every
/// vertex has are dropped.
fn complete_attributes(mesh: &mut Mesh) {
    // Normals for primitives that had none are computed per missing vertex.
    if !mesh.normals.is_empty() && mesh.normals.len() < mesh.positions.len() {
        mesh.normals.resize(mesh.positions.len(), [0.0; 3]);
    }
    if !mesh.colors.is_empty() {
        mesh.colors.resize(mesh.positions.len(), [1.0; 4]);
    }
    if !mesh.tangents.is_empty() && mesh.tangents.len() != mesh.positions.len() {
        mesh.tangents.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_matrix_of_a_nonuniform_scale_is_its_inverse() {
        let mut m = IDENTITY;
        m[0][0] = 2.0;
        m[1][1] = 4.0;
        m[3] = [5.0, 6.0, 7.0, 1.0];
        let n = normal_matrix(&m);
        assert!((n[0][0] - 0.5).abs() < 1e-7 && (n[1][1] - 0.25).abs() < 1e-7 && (n[2][2] - 1.0).abs() < 1e-7);
        assert_eq!(transform_point(&m, [1.0, 1.0, 1.0]), [7.0, 10.0, 8.0]);
    }
}
