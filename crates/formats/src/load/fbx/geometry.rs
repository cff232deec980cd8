//! One `Geometry` (class "Mesh") decoded into an indexed triangle mesh in its own frame.
//!
//! Written by hand: fbxcel-dom's mesh helpers read normals only with `Direct` reference,
//! expose attributes one triangle corner at a time through a triangulator of the caller's,
//! and slice arrays without the checks untrusted input needs. Here every index is checked
//! and an error names the geometry and the array.
//!
//! FBX stores a mesh as control points (`Vertices`, xyz triples) and polygons
//! (`PolygonVertexIndex`: control point indices, the last corner of each polygon written as
//! `-(index + 1)`). Normals, UV sets and material ids live in layer elements, each with a
//! mapping (per polygon corner, control point, polygon, or one for all) and a reference mode
//! (`Direct`, or `IndexToDirect` through a second index array).

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::Path;

use fbxcel_dom::fbxcel::low::v7400::AttributeValue;
use fbxcel_dom::fbxcel::tree::v7400::NodeHandle;

use matany_mesh::Limits;
use matany_mesh::{Location, MeshError, Result};

/// UV sets beyond this many are dropped (with a warning).
pub(super) const MAX_UV_SETS: usize = 4;

/// Polygons with more corners than this are triangulated as a fan.
const MAX_EAR_CLIPPED: usize = 256;

/// A geometry's triangles in its own frame, vertices split where attributes differ.
#[derive(Debug, Default)]
pub(super) struct Piece {
    pub positions: Vec<[f64; 3]>,
    /// One per vertex, or empty when the geometry has no normals.
    pub normals: Vec<[f64; 3]>,
    /// `(name, one UV per vertex)`, v already flipped to matany's top-left origin.
    pub uv_sets: Vec<(String, Vec<[f32; 2]>)>,
    pub triangles: Vec<[u32; 3]>,
    /// Per triangle: the index into the owning model's materials (None: not given).
    pub materials: Vec<Option<u32>>,
}

/// How a layer element's values map onto the mesh.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mapping {
    PolygonVertex,
    ControlPoint,
    Polygon,
    AllSame,
}

/// A layer element's values with their mapping: `width` numbers per value.
struct Element<'a> {
    loc: String,
    mapping: Mapping,
    values: Cow<'a, [f64]>,
    index: Option<Cow<'a, [i32]>>,
    width: usize,
}

impl Element<'_> {
    fn count(&self) -> usize {
        self.values.len() / self.width
    }

    /// The value for polygon corner `corner` (control point `cp`, polygon `poly`), or None
    /// when the index array leaves it unset (a negative index, as some writers use).
    fn value(&self, path: &Path, corner: usize, cp: usize, poly: usize) -> Result<Option<&[f64]>> {
        let i = match self.mapping {
            Mapping::PolygonVertex => corner,
            Mapping::ControlPoint => cp,
            Mapping::Polygon => poly,
            Mapping::AllSame => 0,
        };
        let direct = match &self.index {
            Some(index) => {
                let Some(&d) = index.get(i) else {
                    return Err(MeshError::invalid(path, loc(&self.loc), format!("has {} indices, but the mesh needs index {i}", index.len())));
                };
                if d < 0 {
                    return Ok(None);
                }
                d as usize
            }
            None => i,
        };
        if direct >= self.count() {
            let what = if self.index.is_some() { "index" } else { "value" };
            return Err(MeshError::invalid(path, loc(&self.loc), format!("{what} {direct} is out of range for {} values", self.count())));
        }
        Ok(Some(&self.values[direct * self.width..(direct + 1) * self.width]))
    }
}

fn loc(s: &str) -> Location {
    Location::Json(s.to_string())
}

/// The first attribute of child `name`, if any.
fn child_value<'a>(node: &NodeHandle<'a>, name: &str) -> Option<&'a AttributeValue> {
    node.first_child_by_name(name)?.attributes().first()
}

fn child_string<'a>(node: &NodeHandle<'a>, name: &str) -> Option<&'a str> {
    child_value(node, name)?.get_string()
}

/// A float array child (f64, or f32 as some writers store it).
fn floats<'a>(node: &NodeHandle<'a>, name: &str, at: &str, path: &Path) -> Result<Option<Cow<'a, [f64]>>> {
    Ok(match child_value(node, name) {
        None => None,
        Some(AttributeValue::ArrF64(v)) => Some(Cow::Borrowed(v.as_slice())),
        Some(AttributeValue::ArrF32(v)) => Some(Cow::Owned(v.iter().map(|&x| f64::from(x)).collect())),
        Some(other) => return Err(MeshError::invalid(path, loc(&format!("{at}.{name}")), format!("expected an array of numbers, found {:?}", other.type_()))),
    })
}

/// An integer array child (i32, or i64 narrowed with a check).
fn ints<'a>(node: &NodeHandle<'a>, name: &str, at: &str, path: &Path) -> Result<Option<Cow<'a, [i32]>>> {
    Ok(match child_value(node, name) {
        None => None,
        Some(AttributeValue::ArrI32(v)) => Some(Cow::Borrowed(v.as_slice())),
        Some(AttributeValue::ArrI64(v)) => {
            let narrowed: Option<Vec<i32>> = v.iter().map(|&x| i32::try_from(x).ok()).collect();
            Some(Cow::Owned(narrowed.ok_or_else(|| MeshError::invalid(path, loc(&format!("{at}.{name}")), "index does not fit 32 bits"))?))
        }
        Some(other) => return Err(MeshError::invalid(path, loc(&format!("{at}.{name}")), format!("expected an array of integers, found {:?}", other.type_()))),
    })
}

/// Reads a layer element (`LayerElementNormal`, `LayerElementUV`) of `width`-number values
/// from its `values` and `index` arrays; None (with a warning) when its mapping is one matany
/// cannot use.
fn element<'a>(
    node: &NodeHandle<'a>,
    at: &str,
    values: &str,
    index: &str,
    width: usize,
    path: &Path,
    warnings: &mut Vec<String>,
) -> Result<Option<Element<'a>>> {
    let mapping = match child_string(node, "MappingInformationType").unwrap_or("ByPolygonVertex") {
        "ByPolygonVertex" => Mapping::PolygonVertex,
        "ByVertex" | "ByVertice" | "ByControlPoint" => Mapping::ControlPoint,
        "ByPolygon" => Mapping::Polygon,
        "AllSame" => Mapping::AllSame,
        other => {
            warnings.push(format!("{} at {at}: mapping {other:?} is not supported; {} ignored", path.display(), node.name()));
            return Ok(None);
        }
    };
    let indexed = match child_string(node, "ReferenceInformationType").unwrap_or("Direct") {
        "Direct" => false,
        "IndexToDirect" | "Index" => true,
        other => {
            warnings.push(format!("{} at {at}: reference mode {other:?} is not supported; {} ignored", path.display(), node.name()));
            return Ok(None);
        }
    };
    let Some(v) = floats(node, values, at, path)? else {
        return Err(MeshError::invalid(path, loc(at), format!("has no {values} array")));
    };
    if v.len() % width != 0 {
        return Err(MeshError::invalid(path, loc(&format!("{at}.{values}")), format!("has {} numbers, not a multiple of {width}", v.len())));
    }
    let element_loc = format!("{at}.{}", if indexed { index } else { values });
    let index = if indexed {
        Some(ints(node, index, at, path)?.ok_or_else(|| MeshError::invalid(path, loc(at), format!("is IndexToDirect but has no {index} array")))?)
    } else {
        None
    };
    Ok(Some(Element { loc: element_loc, mapping, values: v, index, width }))
}

/// The layer elements named `name`, ordered by their layer index (their first attribute).
fn elements_by_index<'a>(geometry: &NodeHandle<'a>, name: &str) -> Vec<NodeHandle<'a>> {
    let mut found: Vec<(i64, NodeHandle<'a>)> = geometry
        .children_by_name(name)
        .map(|n| {
            let i = match n.attributes().first() {
                Some(AttributeValue::I32(i)) => i64::from(*i),
                Some(AttributeValue::I64(i)) => *i,
                _ => i64::MAX,
            };
            (i, n)
        })
        .collect();
    found.sort_by_key(|(i, _)| *i);
    found.into_iter().map(|(_, n)| n).collect()
}

/// Counts against the whole mesh's limits: what the mesh already holds.
pub(super) struct Budget<'a> {
    pub limits: &'a Limits,
    pub vertices: u64,
    pub triangles: u64,
}

/// Decodes the geometry `node` (named `at` in messages).
pub(super) fn decode(node: &NodeHandle<'_>, at: &str, path: &Path, budget: &Budget<'_>, warnings: &mut Vec<String>) -> Result<Piece> {
    let Some(points) = floats(node, "Vertices", at, path)? else {
        warnings.push(format!("{} at {at}: geometry without Vertices skipped", path.display()));
        return Ok(Piece::default());
    };
    if points.len() % 3 != 0 {
        return Err(MeshError::invalid(path, loc(&format!("{at}.Vertices")), format!("has {} numbers, not a multiple of 3", points.len())));
    }
    let n_points = points.len() / 3;
    let Some(pvi) = ints(node, "PolygonVertexIndex", at, path)? else {
        warnings.push(format!("{} at {at}: geometry without PolygonVertexIndex skipped", path.display()));
        return Ok(Piece::default());
    };
    let point = |cp: usize| [points[3 * cp], points[3 * cp + 1], points[3 * cp + 2]];

    let normals = match elements_by_index(node, "LayerElementNormal").first() {
        Some(n) => element(n, &format!("{at}.LayerElementNormal"), "Normals", "NormalsIndex", 3, path, warnings)?,
        None => None,
    };
    let mut uvs = Vec::new();
    for (k, n) in elements_by_index(node, "LayerElementUV").into_iter().enumerate() {
        if k >= MAX_UV_SETS {
            warnings.push(format!("{} at {at}: more than {MAX_UV_SETS} UV sets; the rest are ignored", path.display()));
            break;
        }
        let name = child_string(&n, "Name").unwrap_or_default().to_string();
        if let Some(e) = element(&n, &format!("{at}.LayerElementUV[{k}]"), "UV", "UVIndex", 2, path, warnings)? {
            uvs.push((name, e));
        }
    }
    let materials = match elements_by_index(node, "LayerElementMaterial").first() {
        Some(m) => {
            let m_at = format!("{at}.LayerElementMaterial");
            let mapping = match child_string(m, "MappingInformationType").unwrap_or("AllSame") {
                "ByPolygon" => Some(Mapping::Polygon),
                "AllSame" => Some(Mapping::AllSame),
                other => {
                    warnings.push(format!("{} at {m_at}: material mapping {other:?} is not supported; the first material is used", path.display()));
                    None
                }
            };
            match (mapping, ints(m, "Materials", &m_at, path)?) {
                (Some(mapping), Some(ids)) => Some((mapping, ids, m_at)),
                _ => None,
            }
        }
        None => None,
    };

    let mut piece = Piece { uv_sets: uvs.iter().map(|(name, _)| (name.clone(), Vec::new())).collect(), ..Piece::default() };
    // Vertex key: control point, then the f32 bits of the normal and each UV.
    let mut vertex_of: HashMap<[u32; 1 + 3 + 2 * MAX_UV_SETS], u32> = HashMap::new();
    let mut corners: Vec<(usize, usize)> = Vec::new();
    let mut polygon = 0usize;
    let mut short_polygons = 0usize;
    let mut unterminated = false;
    for (k, &raw) in pvi.iter().enumerate() {
        let last = raw < 0;
        let cp = if last { !(raw as i64) } else { raw as i64 } as usize;
        if cp >= n_points {
            return Err(MeshError::invalid(
                path,
                loc(&format!("{at}.PolygonVertexIndex[{k}]")),
                format!("polygon corner {raw} names control point {cp}, but the geometry has {n_points}"),
            ));
        }
        corners.push((k, cp));
        let end = last || k + 1 == pvi.len();
        if !end {
            continue;
        }
        unterminated |= !last;
        if corners.len() < 3 {
            short_polygons += 1;
        } else {
            let material = match &materials {
                None => None,
                Some((mapping, ids, m_at)) => {
                    let i = if *mapping == Mapping::Polygon { polygon } else { 0 };
                    match ids.get(i) {
                        Some(&m) if m >= 0 => Some(m as u32),
                        Some(_) => None,
                        None => {
                            return Err(MeshError::invalid(
                                path,
                                loc(&format!("{m_at}.Materials")),
                                format!("has {} entries, but polygon {polygon} needs one", ids.len()),
                            ));
                        }
                    }
                }
            };
            add_polygon(&mut piece, &mut vertex_of, &corners, polygon, material, &point, normals.as_ref(), &uvs, path, budget)?;
        }
        corners.clear();
        polygon += 1;
    }
    if short_polygons > 0 {
        warnings.push(format!("{} at {at}: {short_polygons} polygons with fewer than 3 corners (edges or points) skipped", path.display()));
    }
    if unterminated {
        warnings.push(format!("{} at {at}.PolygonVertexIndex: the last polygon is not terminated by a negative index; taken as closed", path.display()));
    }
    Ok(piece)
}

/// Triangulates one polygon (ear clipping, as for OBJ n-gons) and adds its corners as
/// vertices, sharing those whose control point and attributes are all equal.
#[allow(clippy::too_many_arguments)]
fn add_polygon(
    piece: &mut Piece,
    vertex_of: &mut HashMap<[u32; 1 + 3 + 2 * MAX_UV_SETS], u32>,
    corners: &[(usize, usize)],
    polygon: usize,
    material: Option<u32>,
    point: &dyn Fn(usize) -> [f64; 3],
    normals: Option<&Element<'_>>,
    uvs: &[(String, Element<'_>)],
    path: &Path,
    budget: &Budget<'_>,
) -> Result<()> {
    let mut ids = Vec::with_capacity(corners.len());
    for &(corner, cp) in corners {
        let mut key = [u32::MAX; 1 + 3 + 2 * MAX_UV_SETS];
        key[0] = cp as u32;
        let normal = match normals {
            Some(e) => e.value(path, corner, cp, polygon)?.map(|v| [v[0], v[1], v[2]]).unwrap_or([0.0; 3]),
            None => [0.0; 3],
        };
        if normals.is_some() {
            for i in 0..3 {
                key[1 + i] = (normal[i] as f32).to_bits();
            }
        }
        let mut uv = [[0.0f32; 2]; MAX_UV_SETS];
        for (s, (_, e)) in uvs.iter().enumerate() {
            if let Some(v) = e.value(path, corner, cp, polygon)? {
                // FBX puts the UV origin at the bottom left; matany (glTF) at the top left.
                uv[s] = [v[0] as f32, (1.0 - v[1]) as f32];
            }
            key[4 + 2 * s] = uv[s][0].to_bits();
            key[5 + 2 * s] = uv[s][1].to_bits();
        }
        let id = match vertex_of.get(&key) {
            Some(&id) => id,
            None => {
                let total = budget.vertices + piece.positions.len() as u64 + 1;
                if total > budget.limits.max_vertices {
                    return Err(MeshError::Limit { path: path.to_path_buf(), what: "vertex count", actual: total, limit: budget.limits.max_vertices });
                }
                let id = piece.positions.len() as u32;
                piece.positions.push(point(cp));
                if normals.is_some() {
                    piece.normals.push(normal);
                }
                for (s, (_, set)) in piece.uv_sets.iter_mut().enumerate() {
                    set.push(uv[s]);
                }
                vertex_of.insert(key, id);
                id
            }
        };
        ids.push(id);
    }
    let local: Vec<[usize; 3]> = if ids.len() == 3 {
        vec![[0, 1, 2]]
    } else if ids.len() > MAX_EAR_CLIPPED {
        // Ear clipping costs the cube of the corner count; polygons this large are caps of
        // round shapes (convex), which a fan triangulates as well.
        (1..ids.len() - 1).map(|i| [0, i, i + 1]).collect()
    } else {
        let pts: Vec<[f64; 3]> = corners.iter().map(|&(_, cp)| point(cp)).collect();
        crate::load::polygon::triangulate(&pts)
    };
    for t in local {
        let tri = t.map(|i| ids[i]);
        // Repeated corners carry no surface.
        if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] {
            continue;
        }
        let total = budget.triangles + piece.triangles.len() as u64 + 1;
        if total > budget.limits.max_triangles {
            return Err(MeshError::Limit { path: path.to_path_buf(), what: "triangle count", actual: total, limit: budget.limits.max_triangles });
        }
        piece.triangles.push(tri);
        piece.materials.push(material);
    }
    Ok(())
}
