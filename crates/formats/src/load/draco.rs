//! KHR_draco_mesh_compression: a primitive whose vertex attributes and triangles are stored
//! as one Draco bitstream in a buffer view. The extension's `attributes` map each glTF
//! semantic to a Draco attribute id; the primitive's own accessors then only describe the
//! decoded data (counts, component types, `normalized`) and hold no bytes, so the decoded
//! values take their place.
//!
//! Decoding is `draco-oxide-decoder`, a pure-Rust port of Google's Draco decoder (bitstream
//! 2.2, written by Draco 1.3 and later: gltf-transform, gltf-pipeline, Blender). It is young,
//! so everything that decides an allocation before the decoder reads a byte (the stream
//! header, metadata and connectivity counts) is checked here against [`Limits`] first, and a
//! panic inside it is reported as a corrupt stream rather than taking the process down.

use std::path::Path;

use matany_mesh::Limits;
use matany_mesh::{Location, MeshError, Result};

/// The glTF extension's name.
pub(super) const EXTENSION: &str = "KHR_draco_mesh_compression";

/// A Draco primitive's decoded attributes and triangles (in its own vertex numbering).
pub(super) struct Decoded {
    pub positions: Vec<[f32; 3]>,
    pub normals: Option<Vec<[f32; 3]>>,
    pub tangents: Option<Vec<[f32; 4]>>,
    pub colors: Option<Vec<[f32; 4]>>,
    pub uv_sets: Vec<Vec<[f32; 2]>>,
    pub triangles: Vec<[u32; 3]>,
}

/// What converting a glTF file away from Draco takes, for messages.
const CONVERT: &str = "decompress the asset first, e.g. `npx @gltf-transform/cli copy in.glb out.glb` (which writes it without Draco)";

/// The JSON paths (`accessors[i].bufferView`) of the accessors Draco primitives use: they
/// describe the decoded data and hold none, which the `gltf` crate's validator reports as
/// missing data.
pub(super) fn dataless_accessors(root: &gltf::json::Root) -> Vec<String> {
    let mut paths = Vec::new();
    for prim in root.meshes.iter().flat_map(|m| &m.primitives) {
        if prim.extensions.as_ref().is_some_and(|e| e.others.contains_key(EXTENSION)) {
            for a in prim.attributes.values().chain(&prim.indices) {
                paths.push(format!("accessors[{}].bufferView", a.value()));
            }
        }
    }
    paths
}

/// Decodes `prim` when it carries KHR_draco_mesh_compression; None when it does not.
///
/// `loc` is the primitive's JSON path; `have` the vertices and triangles already loaded, so
/// that the limits bound the whole asset.
pub(super) fn decode_primitive(
    path: &Path,
    doc: &gltf::Document,
    prim: &gltf::Primitive<'_>,
    loc: &str,
    buffers: &[Vec<u8>],
    limits: &Limits,
    have: (u64, u64),
) -> Result<Option<Decoded>> {
    let Some(ext) = prim.extensions().and_then(|e| e.get(EXTENSION)) else { return Ok(None) };
    let ext_loc = format!("{loc}.extensions.{EXTENSION}");
    let invalid = |at: &str, m: String| MeshError::invalid(path, Location::Json(at.to_string()), m);
    let view_index = ext.get("bufferView").and_then(serde_json::Value::as_u64).ok_or_else(|| invalid(&ext_loc, "has no bufferView".into()))? as usize;
    let view_loc = format!("{ext_loc}.bufferView");
    let view =
        doc.views().nth(view_index).ok_or_else(|| invalid(&view_loc, format!("buffer view {view_index} does not exist ({} views)", doc.views().len())))?;
    let have_bytes = buffers.get(view.buffer().index()).map_or(0, Vec::len);
    let end = view
        .offset()
        .checked_add(view.length())
        .filter(|&e| e <= have_bytes)
        .ok_or_else(|| invalid(&view_loc, format!("buffer view {view_index} ends past its buffer's {have_bytes} bytes")))?;
    let bytes = &buffers[view.buffer().index()][view.offset()..end];

    // The semantics the extension carries, each with its Draco attribute id.
    let Some(map) = ext.get("attributes").and_then(serde_json::Value::as_object) else {
        return Err(invalid(&ext_loc, "has no attributes object".into()));
    };
    let mut ids: Vec<(String, usize)> = Vec::new();
    for (name, id) in map {
        let id = id.as_u64().ok_or_else(|| invalid(&format!("{ext_loc}.attributes.{name}"), "is not an attribute id".into()))?;
        ids.push((name.clone(), id as usize));
    }
    if !ids.iter().any(|(n, _)| n == "POSITION") {
        return Err(invalid(&format!("{ext_loc}.attributes"), "has no POSITION".into()));
    }

    let stream_loc = Location::Json(view_loc.clone());
    precheck(bytes, limits, have).map_err(|e| match e {
        Refusal::Unsupported(what) => MeshError::unsupported(path, stream_loc.clone(), format!("{what}; {CONVERT}")),
        Refusal::Invalid(m) => MeshError::invalid(path, stream_loc.clone(), format!("corrupt Draco stream: {m}")),
        Refusal::Limit(what, actual, limit) => MeshError::Limit { path: path.to_path_buf(), what, actual, limit },
    })?;
    // The decoder is new and checks as it goes; a panic on a malformed stream (an index or
    // arithmetic check) is that stream's fault, not a crash.
    let decoded = std::panic::catch_unwind(|| draco_oxide_decoder::decode_mesh(bytes))
        .map_err(|_| MeshError::invalid(path, stream_loc.clone(), "corrupt Draco stream: the decoder stopped on an inconsistency"))?
        .map_err(|e| match e {
            draco_oxide_decoder::Err::Unimplemented | draco_oxide_decoder::Err::UnsupportedVersion(..) | draco_oxide_decoder::Err::UnsupportedPointCloud => {
                MeshError::unsupported(path, stream_loc.clone(), format!("Draco encoding ({e}); {CONVERT}"))
            }
            e => MeshError::invalid(path, stream_loc.clone(), format!("corrupt Draco stream: {e}")),
        })?;

    let attrs = decoded.get_attributes();
    let n = attrs.first().map_or(0, |a| a.len());
    if n as u64 + have.0 > limits.max_vertices {
        return Err(MeshError::Limit { path: path.to_path_buf(), what: "vertex count", actual: n as u64 + have.0, limit: limits.max_vertices });
    }
    // The glTF accessor of each semantic says whether integer values are normalized.
    let normalized = |name: &str| prim.attributes().find(|(s, _)| s.to_string() == name).is_some_and(|(_, a)| a.normalized());
    let read = |name: &str, want: &[usize]| -> Result<Option<(usize, Vec<f32>)>> {
        let Some(&(_, id)) = ids.iter().find(|(s, _)| s == name) else { return Ok(None) };
        let at = format!("{ext_loc}.attributes.{name}");
        let attr = attrs.iter().find(|a| a.get_id().as_usize() == id).ok_or_else(|| invalid(&at, format!("Draco attribute {id} is not in the stream")))?;
        let comps = attr.get_num_components();
        if !want.contains(&comps) {
            return Err(invalid(&at, format!("Draco attribute {id} has {comps} components")));
        }
        if attr.len() != n {
            return Err(invalid(&at, format!("Draco attribute {id} has {} values but POSITION has {n}", attr.len())));
        }
        let values = values(attr, normalized(name)).map_err(|m| invalid(&at, m))?;
        Ok(Some((comps, values)))
    };
    let positions = match read("POSITION", &[3])? {
        Some((_, v)) => chunks::<3>(&v),
        None => Vec::new(),
    };
    if positions.iter().flatten().any(|c| !c.is_finite()) {
        return Err(invalid(&format!("{ext_loc}.attributes.POSITION"), "decoded positions are not finite".into()));
    }
    let normals = read("NORMAL", &[3])?.map(|(_, v)| chunks::<3>(&v));
    let tangents = read("TANGENT", &[4])?.map(|(_, v)| chunks::<4>(&v));
    let colors = read("COLOR_0", &[3, 4])?
        .map(|(comps, v)| if comps == 4 { chunks::<4>(&v) } else { chunks::<3>(&v).into_iter().map(|[r, g, b]| [r, g, b, 1.0]).collect() });
    let mut uv_sets = Vec::new();
    while let Some((_, v)) = read(&format!("TEXCOORD_{}", uv_sets.len()), &[2])? {
        uv_sets.push(chunks::<2>(&v));
    }

    let faces = decoded.get_faces();
    let mut triangles = Vec::with_capacity(faces.len());
    for f in faces {
        let t = f.map(usize::from);
        if let Some(bad) = t.iter().find(|&&i| i >= n) {
            return Err(invalid(&view_loc, format!("Draco face index {bad} is out of range for {n} vertices")));
        }
        // Degenerate triangles carry no surface (as for uncompressed primitives).
        if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
            triangles.push(t.map(|i| i as u32));
        }
    }
    let total = have.1 + triangles.len() as u64;
    if total > limits.max_triangles {
        return Err(MeshError::Limit { path: path.to_path_buf(), what: "triangle count", actual: total, limit: limits.max_triangles });
    }
    Ok(Some(Decoded { positions, normals, tangents, colors, uv_sets, triangles }))
}

fn chunks<const N: usize>(v: &[f32]) -> Vec<[f32; N]> {
    v.chunks_exact(N).map(|c| std::array::from_fn(|k| c[k])).collect()
}

/// One value per point and component, as f32: floats as they are, integers as glTF reads
/// them (scaled to [0, 1] or [-1, 1] when `normalized`).
fn values(attr: &draco_oxide_core::attribute::Attribute, normalized: bool) -> std::result::Result<Vec<f32>, String> {
    use draco_oxide_core::attribute::ComponentDataType as C;
    let ty = attr.get_component_type();
    let size = ty.size();
    let comps = attr.get_num_components();
    let stride = size * comps;
    let data = attr.get_data_as_bytes();
    let unique = attr.num_unique_values();
    if size == 0 || data.len() < unique.saturating_mul(stride) {
        return Err(format!("decoded {ty:?} data is shorter than its {unique} values"));
    }
    let map = attr.point_map_as_slice();
    let mut out = Vec::with_capacity(attr.len() * comps);
    for p in 0..attr.len() {
        let v = match map {
            Some(m) => m.get(p).map(|&v| usize::from(v)).ok_or("point map is shorter than the point count")?,
            None => p,
        };
        if v >= unique {
            return Err(format!("point {p} maps to value {v} of {unique}"));
        }
        for c in 0..comps {
            let b = &data[v * stride + c * size..v * stride + (c + 1) * size];
            let x = match ty {
                C::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
                C::U8 if normalized => b[0] as f32 / 255.0,
                C::U8 => b[0] as f32,
                C::I8 if normalized => (b[0] as i8 as f32 / 127.0).max(-1.0),
                C::I8 => b[0] as i8 as f32,
                C::U16 if normalized => u16::from_le_bytes([b[0], b[1]]) as f32 / 65535.0,
                C::U16 => u16::from_le_bytes([b[0], b[1]]) as f32,
                C::I16 if normalized => (i16::from_le_bytes([b[0], b[1]]) as f32 / 32767.0).max(-1.0),
                C::I16 => i16::from_le_bytes([b[0], b[1]]) as f32,
                C::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f32,
                C::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f32,
                other => return Err(format!("decoded component type {other:?} is not one glTF reads")),
            };
            out.push(x);
        }
    }
    Ok(out)
}

/// Why a stream is refused before decoding.
#[derive(Debug)]
enum Refusal {
    Unsupported(String),
    Invalid(String),
    Limit(&'static str, u64, u64),
}

/// A little-endian cursor with overflow-safe varints.
struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Cursor<'_> {
    fn u8(&mut self) -> std::result::Result<u8, Refusal> {
        let b = *self.bytes.get(self.at).ok_or_else(|| Refusal::Invalid("the stream ends inside its header".into()))?;
        self.at += 1;
        Ok(b)
    }

    fn skip(&mut self, n: u64) -> std::result::Result<(), Refusal> {
        let left = (self.bytes.len() - self.at) as u64;
        if n > left {
            return Err(Refusal::Invalid(format!("a {n}-byte field runs past the stream's end")));
        }
        self.at += n as usize;
        Ok(())
    }

    /// Draco's varint (LEB128), refused past 64 bits.
    fn varint(&mut self) -> std::result::Result<u64, Refusal> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = self.u8()?;
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(Refusal::Invalid("a varint is longer than 64 bits".into()))
    }
}

/// Draco's nesting limit for metadata is 1000; real files nest a level or two, and this
/// bound keeps both our walk and the decoder's recursion shallow.
const MAX_METADATA_DEPTH: usize = 32;

fn skip_metadata(c: &mut Cursor<'_>, depth: usize) -> std::result::Result<(), Refusal> {
    if depth > MAX_METADATA_DEPTH {
        return Err(Refusal::Invalid("metadata nested too deeply".into()));
    }
    let entries = c.varint()?;
    for _ in 0..entries {
        let name = c.u8()?;
        c.skip(u64::from(name))?;
        let size = c.varint()?;
        c.skip(size)?;
    }
    let subs = c.varint()?;
    for _ in 0..subs {
        let name = c.u8()?;
        c.skip(u64::from(name))?;
        skip_metadata(c, depth + 1)?;
    }
    Ok(())
}

/// Reads the stream's header, metadata and connectivity counts, which size the decoder's
/// first allocations, and refuses what they would make it allocate beyond the limits.
fn precheck(bytes: &[u8], limits: &Limits, have: (u64, u64)) -> std::result::Result<(), Refusal> {
    let mut c = Cursor { bytes, at: 0 };
    if bytes.len() < 11 || &bytes[..5] != b"DRACO" {
        return Err(Refusal::Invalid("it does not start with DRACO".into()));
    }
    c.at = 5;
    let (major, minor, geometry, method) = (c.u8()?, c.u8()?, c.u8()?, c.u8()?);
    if geometry == 0 {
        return Err(Refusal::Unsupported("Draco point cloud in a triangle primitive".into()));
    }
    if (major, minor) != (2, 2) {
        return Err(Refusal::Unsupported(format!("Draco bitstream version {major}.{minor} (matany decodes 2.2, written by Draco 1.3 and later)")));
    }
    if geometry != 1 {
        return Err(Refusal::Invalid(format!("unknown geometry type {geometry}")));
    }
    let flags = u16::from_le_bytes([c.u8()?, c.u8()?]);
    if flags & 0x8000 != 0 {
        let attribute_metadata = c.varint()?;
        for _ in 0..attribute_metadata {
            c.varint()?;
            skip_metadata(&mut c, 0)?;
        }
        skip_metadata(&mut c, 0)?;
    }
    let max_faces = limits.max_triangles.saturating_sub(have.1);
    let max_points = limits.max_vertices.saturating_sub(have.0);
    let check = |what: &'static str, n: u64, limit: u64, base: u64| {
        if n > limit { Err(Refusal::Limit(what, n.saturating_add(base), limit.saturating_add(base))) } else { Ok(()) }
    };
    match method {
        // Sequential: face and point counts.
        0 => {
            let faces = c.varint()?;
            let points = c.varint()?;
            check("triangle count", faces, max_faces, have.1)?;
            check("vertex count", points, max_points, have.0)?;
        }
        // Edgebreaker: traversal type, then vertex, face, attribute-data, symbol and split
        // counts, then the topology splits.
        1 => {
            c.u8()?;
            let vertices = c.varint()?;
            let faces = c.varint()?;
            c.u8()?;
            let symbols = c.varint()?;
            let split_symbols = c.varint()?;
            check("triangle count", faces, max_faces, have.1)?;
            check("vertex count", vertices, max_points, have.0)?;
            if symbols > faces || split_symbols > faces {
                return Err(Refusal::Invalid(format!("{symbols} symbols and {split_symbols} split symbols for {faces} faces")));
            }
            let splits = c.varint()?;
            if splits > faces {
                return Err(Refusal::Invalid(format!("{splits} topology splits for {faces} faces")));
            }
        }
        m => return Err(Refusal::Invalid(format!("unknown encoder method {m}"))),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(method: u8, flags: u16) -> Vec<u8> {
        let mut b = b"DRACO".to_vec();
        b.extend([2, 2, 1, method]);
        b.extend(flags.to_le_bytes());
        b
    }

    #[test]
    fn counts_beyond_the_limits_are_refused_before_decoding() {
        let limits = Limits { max_triangles: 100, max_vertices: 100, ..Limits::default() };
        // Sequential, 2^40 faces: the decoder would reserve terabytes.
        let mut b = header(0, 0);
        b.extend([0x80, 0x80, 0x80, 0x80, 0x80, 0x20, 3]);
        assert!(matches!(precheck(&b, &limits, (0, 0)), Err(Refusal::Limit("triangle count", ..))));
        // Edgebreaker, 50 faces but 10^9 vertices.
        let mut b = header(1, 0);
        b.extend([0, 0x80, 0x94, 0xeb, 0xdc, 0x03, 50, 0, 0, 0, 0]);
        assert!(matches!(precheck(&b, &limits, (0, 0)), Err(Refusal::Limit("vertex count", ..))));
        // Already-loaded geometry counts against the same limits.
        let mut b = header(0, 0);
        b.extend([60, 60]);
        assert!(precheck(&b, &limits, (0, 0)).is_ok());
        assert!(matches!(precheck(&b, &limits, (50, 0)), Err(Refusal::Limit("vertex count", 110, 100))));
    }

    #[test]
    fn headers_are_checked() {
        let limits = Limits::default();
        assert!(matches!(precheck(b"DRACX\x02\x02\x01\x00\x00\x00", &limits, (0, 0)), Err(Refusal::Invalid(_))));
        assert!(matches!(precheck(b"DRACO\x02\x02\x00\x00\x00\x00", &limits, (0, 0)), Err(Refusal::Unsupported(_))));
        assert!(matches!(precheck(b"DRACO\x01\x02\x01\x00\x00\x00", &limits, (0, 0)), Err(Refusal::Unsupported(_))));
        // An overlong varint and a truncated metadata block.
        let mut b = header(0, 0);
        b.extend([0xff; 12]);
        assert!(matches!(precheck(&b, &limits, (0, 0)), Err(Refusal::Invalid(_))));
        let mut b = header(0, 0x8000);
        b.extend([1, 7, 1, 3, b'k']);
        assert!(matches!(precheck(&b, &limits, (0, 0)), Err(Refusal::Invalid(_))));
        // Metadata nested past the bound.
        let mut b = header(0, 0x8000);
        b.push(0);
        for _ in 0..40 {
            b.extend([0, 1, 1, b'n']);
        }
        assert!(matches!(precheck(&b, &limits, (0, 0)), Err(Refusal::Invalid(_))));
    }
}
