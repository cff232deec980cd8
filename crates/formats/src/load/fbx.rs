//! Autodesk FBX 7.x, binary, as Blender, Maya and 3ds Max write it.
//!
//! The crates do what they can: fbxcel parses the binary records into a tree (inflating the
//! zlib arrays), fbxcel-dom indexes its objects, connections and property templates. The rest
//! is here, each part saying why: a structural pass that checks record lengths against
//! [`Limits`] before fbxcel allocates what they declare (`scan`), node transforms and the
//! file's axes and unit (`transform`: no crate computes them), geometry decoding with every
//! index checked (`geometry`), and the Phong-to-metallic-roughness reading of materials with
//! texture files found through [`super::resolve_resource`] (`material`).
//!
//! The result is one mesh in matany's frame: every mesh node's geometry placed by its world
//! transform, then converted from the file's `GlobalSettings` axes (`UpAxis`, `FrontAxis`,
//! `CoordAxis` and their signs) to right-handed +Y up, +Z front, and from its unit
//! (`UnitScaleFactor` centimetres) to metres. UVs are flipped to the top-left origin.
//! ASCII FBX is refused with a message saying to re-export as binary.

mod geometry;
mod material;
mod scan;
mod transform;

use std::collections::{HashMap, HashSet};
use std::io::Cursor;
use std::path::Path;

use fbxcel_dom::fbxcel;
use fbxcel_dom::fbxcel::low::v7400::AttributeValue;
use fbxcel_dom::v7400::Document;
use fbxcel_dom::v7400::object::ObjectHandle;
use fbxcel_dom::v7400::object::property::{ObjectProperties, PropertiesHandle};

use matany_mesh::Limits;
use matany_mesh::scene::Node;
use matany_mesh::{Location, MeshError, Result};
use matany_mesh::{Material, Mesh};

use self::transform::{Axis, AxisSystem, Mat, NodeTransform};

/// The first 21 bytes of every binary FBX file.
pub(super) const MAGIC: &[u8] = b"Kaydara FBX Binary  \0";

/// A number from a property value.
fn number(v: &AttributeValue) -> Option<f64> {
    Some(match v {
        AttributeValue::F64(x) => *x,
        AttributeValue::F32(x) => f64::from(*x),
        AttributeValue::I32(x) => f64::from(*x),
        AttributeValue::I64(x) => *x as f64,
        AttributeValue::I16(x) => f64::from(*x),
        AttributeValue::Bool(b) => f64::from(u8::from(*b)),
        _ => return None,
    })
}

/// An object's properties: its own `Properties70`, then the defaults of the property
/// templates (`Definitions`) of the native types named.
pub(super) struct Props<'a> {
    direct: Option<PropertiesHandle<'a>>,
    templates: Vec<ObjectProperties<'a>>,
}

impl<'a> Props<'a> {
    pub(super) fn of(obj: &ObjectHandle<'a>, native_types: &[&str]) -> Self {
        Props { direct: obj.direct_properties(), templates: native_types.iter().map(|t| obj.properties_by_native_typename(t)).collect() }
    }

    /// The values of property `name` (after its name, type, label and flags).
    fn values(&self, name: &str) -> Option<&'a [AttributeValue]> {
        self.direct.and_then(|d| d.get_property(name)).or_else(|| self.templates.iter().find_map(|t| t.get_property(name))).map(|p| p.value_part())
    }

    pub(super) fn number(&self, name: &str) -> Option<f64> {
        number(self.values(name)?.first()?)
    }

    /// The property's number only when the object sets it (no template default).
    pub(super) fn direct_number(&self, name: &str) -> Option<f64> {
        number(self.direct?.get_property(name)?.value_part().first()?)
    }

    pub(super) fn integer(&self, name: &str) -> Option<i64> {
        match self.values(name)?.first()? {
            AttributeValue::I32(x) => Some(i64::from(*x)),
            AttributeValue::I64(x) => Some(*x),
            AttributeValue::I16(x) => Some(i64::from(*x)),
            AttributeValue::Bool(b) => Some(i64::from(*b)),
            v => number(v).filter(|x| x.fract() == 0.0 && x.abs() < 1e15).map(|x| x as i64),
        }
    }

    pub(super) fn vec3(&self, name: &str) -> Option<[f64; 3]> {
        let v = self.values(name)?;
        Some([number(v.first()?)?, number(v.get(1)?)?, number(v.get(2)?)?])
    }

    pub(super) fn string(&self, name: &str) -> Option<&'a str> {
        self.values(name)?.first()?.get_string()
    }
}

/// The error for a file without the binary magic: ASCII FBX is named as such.
fn not_binary(path: &Path, bytes: &[u8]) -> MeshError {
    let head = String::from_utf8_lossy(&bytes[..bytes.len().min(4096)]);
    let ascii = head.trim_start().starts_with("; FBX") || head.contains("FBXHeaderExtension:");
    if ascii {
        MeshError::unsupported(
            path,
            Location::File,
            "ASCII FBX: matany reads binary FBX only; re-export the file as binary FBX (Blender's FBX exporter always writes binary; in Maya or 3ds Max choose the Binary file type, or convert it with Autodesk's FBX Converter)".to_string(),
        )
    } else {
        MeshError::invalid(path, Location::File, "not a binary FBX file: it does not start with \"Kaydara FBX Binary\"")
    }
}

/// Parses the records into fbxcel-dom's document.
///
/// fbxcel's warnings (booleans stored as 0/1 rather than `T`/`Y`, as Blender writes them,
/// footer padding, a missing end marker after a childless node) concern the encoding, not
/// the content, and are not passed on; an unreadable footer is ignored for the same reason.
fn parse(path: &Path, bytes: &[u8]) -> Result<Document> {
    let run = || -> std::result::Result<Document, String> {
        let fbxcel::pull_parser::any::AnyParser::V7400(mut parser) =
            fbxcel::pull_parser::any::AnyParser::from_seekable_reader(Cursor::new(bytes)).map_err(|e| e.to_string())?
        else {
            return Err("unsupported FBX version".into());
        };
        let (tree, _footer) = fbxcel::tree::v7400::Loader::new().load(&mut parser).map_err(|e| match &e {
            fbxcel::tree::v7400::LoadError::Parser(p) => match p.position() {
                Some(pos) => format!("{e} (at byte {})", pos.byte_pos()),
                None => e.to_string(),
            },
            _ => e.to_string(),
        })?;
        fbxcel_dom::v7400::Loader::new().load_from_tree(tree).map_err(|e| e.to_string())
    };
    // The crates index some things unchecked; a panic in them is a malformed file, not a crash.
    match std::panic::catch_unwind(run) {
        Ok(Ok(doc)) => Ok(doc),
        Ok(Err(message)) => Err(MeshError::invalid(path, Location::File, format!("malformed binary FBX: {message}"))),
        Err(_) => Err(MeshError::invalid(path, Location::File, "malformed binary FBX: its records are inconsistent")),
    }
}

/// The application that wrote the file (`Creator`), if recorded.
fn creator(doc: &Document) -> Option<&str> {
    let root = doc.tree().root();
    root.first_child_by_name("Creator")
        .or_else(|| root.first_child_by_name("FBXHeaderExtension").and_then(|h| h.first_child_by_name("Creator")))
        .and_then(|c| c.attributes().first())
        .and_then(|a| a.get_string())
}

/// The file's axes and unit from `GlobalSettings` (FBX SDK defaults for what is missing).
fn axis_system(doc: &Document, path: &Path, warnings: &mut Vec<String>) -> AxisSystem {
    let d = AxisSystem::default();
    let Some(settings) = doc.global_settings() else {
        warnings.push(format!("{}: no GlobalSettings; assuming Y up and centimetres", path.display()));
        return d;
    };
    let props = settings.raw_properties();
    let int = |name: &str| props.get_property(name).and_then(|p| p.value_part().first().and_then(number));
    let axis = |index: &str, sign: &str, default: Axis| Axis {
        index: int(index).map_or(default.index, |i| if (0.0..3.0).contains(&i) { i as usize } else { usize::MAX }),
        sign: int(sign).map_or(default.sign, |s| {
            if s < 0.0 {
                -1.0
            } else if s > 0.0 {
                1.0
            } else {
                0.0
            }
        }),
    };
    let system = AxisSystem {
        up: axis("UpAxis", "UpAxisSign", d.up),
        front: axis("FrontAxis", "FrontAxisSign", d.front),
        right: axis("CoordAxis", "CoordAxisSign", d.right),
        unit_cm: int("UnitScaleFactor").unwrap_or(d.unit_cm),
    };
    if system.is_valid() {
        system
    } else {
        warnings.push(format!("{}: GlobalSettings axes or unit are inconsistent ({system:?}); assuming Y up and centimetres", path.display()));
        d
    }
}

/// The model a model is parented to, if any.
fn parent_model<'a>(model: &ObjectHandle<'a>) -> Option<ObjectHandle<'a>> {
    model.destination_objects().filter(|c| c.label().is_none()).filter_map(|c| c.object_handle()).find(|o| o.class() == "Model")
}

fn vec_or(props: &Props<'_>, name: &str, default: [f64; 3]) -> [f64; 3] {
    props.vec3(name).unwrap_or(default)
}

/// A model's transform properties.
fn node_transform(model: &ObjectHandle<'_>) -> (NodeTransform, Option<i64>) {
    let p = Props::of(model, &["FbxNode"]);
    let d = NodeTransform::default();
    let t = NodeTransform {
        translation: vec_or(&p, "Lcl Translation", d.translation),
        rotation: vec_or(&p, "Lcl Rotation", d.rotation),
        scaling: vec_or(&p, "Lcl Scaling", d.scaling),
        rotation_order: p.integer("RotationOrder").unwrap_or(0),
        pre_rotation: vec_or(&p, "PreRotation", d.pre_rotation),
        post_rotation: vec_or(&p, "PostRotation", d.post_rotation),
        rotation_offset: vec_or(&p, "RotationOffset", d.rotation_offset),
        rotation_pivot: vec_or(&p, "RotationPivot", d.rotation_pivot),
        scaling_offset: vec_or(&p, "ScalingOffset", d.scaling_offset),
        scaling_pivot: vec_or(&p, "ScalingPivot", d.scaling_pivot),
        geometric_translation: vec_or(&p, "GeometricTranslation", d.geometric_translation),
        geometric_rotation: vec_or(&p, "GeometricRotation", d.geometric_rotation),
        geometric_scaling: vec_or(&p, "GeometricScaling", d.geometric_scaling),
    };
    (t, p.integer("InheritType"))
}

/// How messages name a model.
fn model_name(model: &ObjectHandle<'_>) -> String {
    format!("Model {:?}", model.name().unwrap_or_default())
}

fn model_loc(model: &ObjectHandle<'_>) -> Location {
    Location::Json(model_name(model))
}

/// World transforms of models (without their geometric transforms), memoized by object id.
struct Worlds {
    by_id: HashMap<i64, Mat>,
    inherit_warned: bool,
}

impl Worlds {
    fn world(&mut self, model: &ObjectHandle<'_>, path: &Path, warnings: &mut Vec<String>) -> Result<Mat> {
        // The chain up to the first model whose world is known (or the root).
        let mut chain = vec![*model];
        let mut seen = HashSet::from([model.object_id().raw()]);
        let mut base = transform::IDENTITY;
        loop {
            let top = chain[chain.len() - 1];
            if let Some(w) = self.by_id.get(&top.object_id().raw()) {
                base = *w;
                chain.pop();
                break;
            }
            let Some(parent) = parent_model(&top) else { break };
            if !seen.insert(parent.object_id().raw()) {
                return Err(MeshError::invalid(path, model_loc(model), "the model's parents form a cycle"));
            }
            chain.push(parent);
        }
        for m in chain.iter().rev() {
            let (t, inherit) = node_transform(m);
            // Only RSrs (1, plain matrix products) is implemented; the others differ from it
            // when the parent scales: RrSs (0) non-uniformly, Rrs (2) at all.
            if let (Some(kind), Some(parent)) = (inherit, parent_model(m))
                && kind != 1
                && !self.inherit_warned
            {
                let s = node_transform(&parent).0.scaling;
                let differs = if kind == 0 { !(s[0] == s[1] && s[1] == s[2]) } else { s != [1.0; 3] };
                if differs {
                    self.inherit_warned = true;
                    warnings.push(format!(
                        "{} at {}: InheritType {kind} (how a parent's scale reaches its children) is approximated as the usual RSrs",
                        path.display(),
                        model_name(m)
                    ));
                }
            }
            base = transform::mul(&base, &t.local());
            if base.iter().flatten().any(|v| !v.is_finite()) {
                return Err(MeshError::invalid(path, model_loc(m), "the model's transform is not finite"));
            }
            self.by_id.insert(m.object_id().raw(), base);
        }
        Ok(base)
    }
}

/// One placed geometry: which decoded piece, where, with which materials.
struct Instance<'a> {
    piece: i64,
    world: Mat,
    materials: Vec<ObjectHandle<'a>>,
    model: ObjectHandle<'a>,
}

pub(super) fn load(path: &Path, limits: &Limits, warnings: &mut Vec<String>) -> Result<Mesh> {
    let bytes = super::read_file(path, limits)?;
    if !bytes.starts_with(MAGIC) {
        return Err(not_binary(path, &bytes));
    }
    let version = scan::check(&bytes, path, limits)?;
    if version < 7100 {
        warnings.push(format!("{}: FBX {}.{} predates 7.1; read as 7.4", path.display(), version / 1000, version % 1000 / 100));
    }
    let doc = parse(path, &bytes)?;
    drop(bytes);
    let blender = creator(&doc).is_some_and(|c| c.starts_with("Blender"));
    let to_matany = axis_system(&doc, path, warnings).to_matany();
    let objects = objects_in_file_order(&doc);
    let (pieces, instances) = place_geometries(&objects, &to_matany, path, limits, warnings)?;
    let ctx = material::Context { blender, uv_sets: uv_set_indices(&pieces, &instances) };
    let mut textures = material::Textures::new(path, limits);
    let mut mesh = assemble(path, &pieces, &instances, &ctx, &mut textures, warnings)?;
    if !mesh.normals.is_empty() {
        mesh.normals.resize(mesh.positions.len(), [0.0; 3]);
    }
    mesh.textures = textures.list;
    Ok(mesh)
}

/// The document's objects in file order (fbxcel-dom keeps them in a hash map).
fn objects_in_file_order(doc: &Document) -> Vec<ObjectHandle<'_>> {
    let by_node: HashMap<_, ObjectHandle<'_>> = doc.objects().map(|o| (o.node().node_id(), o)).collect();
    doc.tree()
        .root()
        .first_child_by_name("Objects")
        .map(|objs| objs.children().filter_map(|n| by_node.get(&n.node_id()).copied()).collect())
        .unwrap_or_default()
}

/// Every model's mesh geometries, each decoded once (by object id) and placed by the
/// model's world and geometric transforms in matany's frame, within the vertex and triangle
/// limits counted over all placements.
fn place_geometries<'a>(
    objects: &[ObjectHandle<'a>],
    to_matany: &Mat,
    path: &Path,
    limits: &Limits,
    warnings: &mut Vec<String>,
) -> Result<(HashMap<i64, geometry::Piece>, Vec<Instance<'a>>)> {
    let mut worlds = Worlds { by_id: HashMap::new(), inherit_warned: false };
    let mut pieces: HashMap<i64, geometry::Piece> = HashMap::new();
    let mut instances: Vec<Instance<'_>> = Vec::new();
    let (mut vertices, mut triangles) = (0u64, 0u64);
    for model in objects.iter().filter(|o| o.class() == "Model") {
        let geometries: Vec<ObjectHandle<'_>> =
            model.source_objects().filter(|c| c.label().is_none()).filter_map(|c| c.object_handle()).filter(|o| o.class() == "Geometry").collect();
        if geometries.is_empty() {
            continue;
        }
        let (t, _) = node_transform(model);
        let world = transform::mul(to_matany, &transform::mul(&worlds.world(model, path, warnings)?, &t.geometric()));
        if world.iter().flatten().any(|v| !v.is_finite()) {
            return Err(MeshError::invalid(path, model_loc(model), "the model's geometric transform is not finite"));
        }
        let materials: Vec<ObjectHandle<'_>> =
            model.source_objects().filter(|c| c.label().is_none()).filter_map(|c| c.object_handle()).filter(|o| o.class() == "Material").collect();
        for g in geometries {
            let at = format!("Geometry {:?}", g.name().unwrap_or_default());
            if g.subclass() != "Mesh" {
                warnings.push(format!("{} at {at}: {} geometry skipped (only polygon meshes are read)", path.display(), g.subclass()));
                continue;
            }
            let id = g.object_id().raw();
            let piece = match pieces.entry(id) {
                std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
                std::collections::hash_map::Entry::Vacant(e) => {
                    let budget = geometry::Budget { limits, vertices, triangles };
                    e.insert(geometry::decode(&g.node(), &at, path, &budget, warnings)?)
                }
            };
            vertices += piece.positions.len() as u64;
            triangles += piece.triangles.len() as u64;
            if vertices > limits.max_vertices {
                return Err(MeshError::Limit { path: path.to_path_buf(), what: "vertex count", actual: vertices, limit: limits.max_vertices });
            }
            if triangles > limits.max_triangles {
                return Err(MeshError::Limit { path: path.to_path_buf(), what: "triangle count", actual: triangles, limit: limits.max_triangles });
            }
            instances.push(Instance { piece: id, world, materials: materials.clone(), model: *model });
        }
    }
    Ok((pieces, instances))
}

/// UV set names → matany set indices (a texture's `UVSet` names one).
fn uv_set_indices(pieces: &HashMap<i64, geometry::Piece>, instances: &[Instance<'_>]) -> HashMap<String, u32> {
    let mut uv_sets: HashMap<String, u32> = HashMap::new();
    for inst in instances {
        for (k, (name, _)) in pieces[&inst.piece].uv_sets.iter().enumerate() {
            uv_sets.entry(name.clone()).or_insert(k as u32);
        }
    }
    uv_sets
}

/// The merged mesh: every placed piece with its triangles' materials, each material read
/// once, and each model kept as a node.
fn assemble(
    path: &Path,
    pieces: &HashMap<i64, geometry::Piece>,
    instances: &[Instance<'_>],
    ctx: &material::Context,
    textures: &mut material::Textures<'_>,
    warnings: &mut Vec<String>,
) -> Result<Mesh> {
    let mut mesh = Mesh::default();
    let mut material_ids: HashMap<i64, u32> = HashMap::new();
    let mut default_material: Option<u32> = None;
    let mut nodes: HashMap<i64, u32> = HashMap::new();
    for inst in instances {
        let piece = &pieces[&inst.piece];
        if piece.triangles.is_empty() {
            continue;
        }
        let ids = model_materials(&inst.materials, &mut mesh, &mut material_ids, ctx, textures, warnings)?;
        let fallback = || match ids.first() {
            Some(&id) => id,
            None => *default_material.get_or_insert_with(|| {
                mesh.materials.push(Material { name: "default".into(), ..Material::default() });
                mesh.materials.len() as u32 - 1
            }),
        };
        let (per_triangle, out_of_range) = triangle_materials(piece, &ids, fallback);
        if out_of_range > 0 {
            warnings.push(format!(
                "{} at {}: {out_of_range} triangles use a material index beyond the model's {} materials; they get its first material (or a default one)",
                path.display(),
                model_name(&inst.model),
                ids.len()
            ));
        }
        append(&mut mesh, piece, &inst.world, &per_triangle);
        // Each model is kept as a node by name, its transform already applied to the
        // geometry (FBX pivots and pre-rotations have no glTF equivalent).
        let next = mesh.nodes.len() as u32;
        let node = *nodes.entry(inst.model.object_id().raw()).or_insert(next);
        if node == next {
            mesh.nodes.push(Node { name: inst.model.name().unwrap_or_default().to_string(), ..Node::default() });
        }
        mesh.node_ids.resize(mesh.triangles.len(), node);
    }
    Ok(mesh)
}

/// The model's materials, as mesh material indices; a material not yet in the mesh
/// (`material_ids`, by object id) is read and added.
fn model_materials(
    materials: &[ObjectHandle<'_>],
    mesh: &mut Mesh,
    material_ids: &mut HashMap<i64, u32>,
    ctx: &material::Context,
    textures: &mut material::Textures<'_>,
    warnings: &mut Vec<String>,
) -> Result<Vec<u32>> {
    let mut ids = Vec::with_capacity(materials.len());
    for m in materials {
        let raw = m.object_id().raw();
        let id = match material_ids.get(&raw) {
            Some(&id) => id,
            None => {
                let mat = material::material(m, ctx, textures, warnings)?;
                mesh.materials.push(mat);
                let id = mesh.materials.len() as u32 - 1;
                material_ids.insert(raw, id);
                id
            }
        };
        ids.push(id);
    }
    Ok(ids)
}

/// Each triangle's mesh material: the model's material its index names (`ids`), or
/// `fallback()` for none or one out of range; and how many were out of range.
fn triangle_materials(piece: &geometry::Piece, ids: &[u32], mut fallback: impl FnMut() -> u32) -> (Vec<u32>, usize) {
    let mut out_of_range = 0usize;
    let per_triangle: Vec<u32> = piece
        .materials
        .iter()
        .map(|m| match m.and_then(|i| ids.get(i as usize)) {
            Some(&id) => id,
            None => {
                if m.is_some() {
                    out_of_range += 1;
                }
                fallback()
            }
        })
        .collect();
    (per_triangle, out_of_range)
}

/// Adds a placed piece to the mesh, in matany's frame.
fn append(m: &mut Mesh, piece: &geometry::Piece, world: &Mat, material_ids: &[u32]) {
    let had = m.positions.len();
    let n = piece.positions.len();
    // Mirroring transforms flip winding; undo that so front faces stay counter-clockwise.
    let flip = transform::det3(world) < 0.0;
    m.positions.extend(piece.positions.iter().map(|&p| transform::transform_point(world, p).map(|c| c as f32)));
    if !piece.normals.is_empty() {
        let nm = transform::normal_matrix(world);
        m.normals.resize(had, [0.0; 3]);
        m.normals.extend(piece.normals.iter().map(|&v| transform::transform_normal(&nm, v).map(|c| c as f32)));
    } else if !m.normals.is_empty() {
        // Zero normals are recomputed when loading finishes.
        m.normals.resize(had + n, [0.0; 3]);
    }
    if m.uv_sets.len() < piece.uv_sets.len() {
        m.uv_sets.resize(piece.uv_sets.len(), vec![[0.0, 0.0]; had]);
    }
    for (i, set) in m.uv_sets.iter_mut().enumerate() {
        match piece.uv_sets.get(i) {
            Some((_, uv)) => set.extend_from_slice(uv),
            None => set.resize(had + n, [0.0, 0.0]),
        }
    }
    let b = had as u32;
    m.triangles.extend(piece.triangles.iter().map(|t| if flip { [t[0] + b, t[2] + b, t[1] + b] } else { t.map(|i| i + b) }));
    m.material_ids.extend_from_slice(material_ids);
}
