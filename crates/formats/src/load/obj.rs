//! Wavefront OBJ.
//!
//! Written by hand rather than with `tobj`: users need the line of a broken face or number in
//! every message (tobj reports only an error kind), positive indices may refer to vertices
//! defined later in the file, n-gons must be triangulated by ear clipping (a fan breaks concave
//! polygons), and the PBR MTL extensions need their own semantics (see `mtl.rs`).

use std::collections::HashMap;
use std::path::Path;

use super::mtl;
use matany_mesh::Limits;
use matany_mesh::math::{cross, dot, normalized, sub};
use matany_mesh::normals::compute_vertex_normals;
use matany_mesh::scene::Node;
use matany_mesh::{Location, MeshError, Result};
use matany_mesh::{Material, Mesh};

/// One corner of a face as written: 1-based position, texcoord and normal indices after
/// negative indices were made absolute (0 = absent).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
struct Corner {
    v: u64,
    vt: u64,
    vn: u64,
}

#[derive(Debug)]
struct Face {
    corners: std::ops::Range<usize>,
    material: u32,
    /// The object or group (into `Parsed::part_names`), None before the first `o`/`g`.
    part: Option<u32>,
    line: usize,
}

#[derive(Default, Debug)]
struct Parsed {
    positions: Vec<[f64; 3]>,
    colors: Vec<[f32; 4]>,
    texcoords: Vec<[f32; 2]>,
    normals: Vec<[f32; 3]>,
    corners: Vec<Corner>,
    faces: Vec<Face>,
    material_names: Vec<String>,
    /// Object and group names, in first-use order.
    part_names: Vec<String>,
    mtllibs: Vec<(String, usize)>,
}

/// Parses a number as f32 (what the mesh stores: parsing straight to f32 makes a written
/// shortest-form float come back bit for bit), widened for the triangulation's arithmetic.
fn parse_f64(tok: &str, path: &Path, line: usize, what: &str) -> Result<f64> {
    let v: f32 = tok.parse().map_err(|_| MeshError::invalid(path, Location::Line(line), format!("{what}: expected a number, found {tok:?}")))?;
    if !v.is_finite() {
        return Err(MeshError::invalid(path, Location::Line(line), format!("{what}: {tok} is not a finite number")));
    }
    Ok(v as f64)
}

/// Makes a 1-based or negative (relative) OBJ index absolute; 0 is not a valid index.
fn absolute_index(tok: &str, defined: usize, path: &Path, line: usize, what: &str) -> Result<u64> {
    let i: i64 = tok.parse().map_err(|_| MeshError::invalid(path, Location::Line(line), format!("face {what} index {tok:?} is not an integer")))?;
    if i > 0 {
        Ok(i as u64)
    } else if i < 0 && (i.unsigned_abs() as usize) <= defined {
        Ok(defined as u64 - i.unsigned_abs() + 1)
    } else if i == 0 {
        Err(MeshError::invalid(path, Location::Line(line), format!("face {what} index 0 (OBJ indices start at 1)")))
    } else {
        Err(MeshError::invalid(path, Location::Line(line), format!("relative face {what} index {i} reaches before the first of the {defined} defined so far")))
    }
}

fn parse(text: &str, path: &Path, limits: &Limits) -> Result<Parsed> {
    let mut parser = Parser {
        path,
        limits,
        parsed: Parsed::default(),
        current_material: None,
        material_index: HashMap::new(),
        current_part: None,
        part_index: HashMap::new(),
        triangles: 0,
    };
    let mut pending = String::new();
    let mut pending_line = 0;
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        // A trailing backslash continues the statement on the next line.
        if let Some(stripped) = raw.strip_suffix('\\') {
            if pending.is_empty() {
                pending_line = line_no;
            }
            pending.push_str(stripped);
            pending.push(' ');
            continue;
        }
        let (stmt, line) = if pending.is_empty() {
            (raw, line_no)
        } else {
            pending.push_str(raw);
            (pending.as_str(), pending_line)
        };
        parser.statement(stmt, line)?;
        pending.clear();
    }
    Ok(parser.parsed)
}

/// What the statements of a file build up, and what they need to know of those before them.
struct Parser<'a> {
    path: &'a Path,
    limits: &'a Limits,
    parsed: Parsed,
    /// The last `usemtl`; None until then (faces get "default").
    current_material: Option<u32>,
    material_index: HashMap<String, u32>,
    /// The last `o` or `g` name; None before the first.
    current_part: Option<u32>,
    part_index: HashMap<String, u32>,
    /// Triangles the faces so far make, for the limit.
    triangles: u64,
}

impl Parser<'_> {
    /// One statement (continuation lines joined), starting on line `line`.
    fn statement(&mut self, stmt: &str, line: usize) -> Result<()> {
        let stmt = stmt.split('#').next().unwrap_or("").trim();
        let mut toks = stmt.split_ascii_whitespace();
        let Some(keyword) = toks.next() else { return Ok(()) };
        match keyword {
            "v" => self.vertex(&toks.collect::<Vec<_>>(), line),
            "vt" => self.texcoord(&toks.collect::<Vec<_>>(), line),
            "vn" => self.normal(&toks.collect::<Vec<_>>(), line),
            "f" | "fo" => self.face(toks, line),
            "usemtl" => {
                let name = stmt[keyword.len()..].trim();
                self.current_material = Some(intern(&mut self.material_index, &mut self.parsed.material_names, name));
                Ok(())
            }
            "mtllib" => {
                let rest = stmt[keyword.len()..].trim();
                if !rest.is_empty() {
                    self.parsed.mtllibs.push((rest.to_string(), line));
                }
                Ok(())
            }
            // Objects and groups name the parts engines and scripts look up: they become
            // nodes. A group statement naming several groups is one part, named as written.
            "o" | "g" => {
                let name = stmt[keyword.len()..].trim();
                if !name.is_empty() {
                    self.current_part = Some(intern(&mut self.part_index, &mut self.parsed.part_names, name));
                }
                Ok(())
            }
            // Smoothing groups, lines, points and free-form geometry carry nothing a surface
            // material needs.
            _ => Ok(()),
        }
    }

    /// A `v` statement: a position, and a colour when the file gives one.
    fn vertex(&mut self, vals: &[&str], line: usize) -> Result<()> {
        let (xyz, color) = vertex_values(vals, self.path, line)?;
        let p = &mut self.parsed;
        if p.positions.len() as u64 >= self.limits.max_vertices {
            return Err(MeshError::Limit {
                path: self.path.to_path_buf(),
                what: "vertex count",
                actual: p.positions.len() as u64 + 1,
                limit: self.limits.max_vertices,
            });
        }
        if let Some(c) = color {
            // Colours may start after some plain vertices; those are white.
            p.colors.resize(p.positions.len(), [1.0; 4]);
            p.colors.push(c);
        } else if !p.colors.is_empty() {
            p.colors.push([1.0; 4]);
        }
        p.positions.push(xyz);
        Ok(())
    }

    /// A `vt` statement; a missing v is 0, and w (for 3D textures) is not kept.
    fn texcoord(&mut self, vals: &[&str], line: usize) -> Result<()> {
        let path = self.path;
        if vals.is_empty() || vals.len() > 3 {
            return Err(MeshError::invalid(path, Location::Line(line), "texture coordinate needs 1 to 3 values"));
        }
        let u = parse_f64(vals[0], path, line, "texture coordinate")? as f32;
        let v = match vals.get(1) {
            Some(t) => parse_f64(t, path, line, "texture coordinate")? as f32,
            None => 0.0,
        };
        // OBJ's v points up; inside matany it points down (glTF).
        self.parsed.texcoords.push([u, 1.0 - v]);
        Ok(())
    }

    /// A `vn` statement.
    fn normal(&mut self, vals: &[&str], line: usize) -> Result<()> {
        let path = self.path;
        if vals.len() != 3 {
            return Err(MeshError::invalid(path, Location::Line(line), "normal needs 3 values"));
        }
        let n = [
            parse_f64(vals[0], path, line, "normal")? as f32,
            parse_f64(vals[1], path, line, "normal")? as f32,
            parse_f64(vals[2], path, line, "normal")? as f32,
        ];
        self.parsed.normals.push(n);
        Ok(())
    }

    /// An `f` (or old-style `fo`) statement. Its polygon is triangulated in [`load`], once
    /// every vertex a positive index may point forward to is known.
    fn face<'t>(&mut self, toks: impl Iterator<Item = &'t str>, line: usize) -> Result<()> {
        let start = self.parsed.corners.len();
        for tok in toks {
            let corner = self.corner(tok, line)?;
            self.parsed.corners.push(corner);
        }
        let n = self.parsed.corners.len() - start;
        if n < 3 {
            return Err(MeshError::invalid(self.path, Location::Line(line), format!("face has {n} corners; at least 3 are needed")));
        }
        self.triangles += n as u64 - 2;
        if self.triangles > self.limits.max_triangles {
            return Err(MeshError::Limit { path: self.path.to_path_buf(), what: "triangle count", actual: self.triangles, limit: self.limits.max_triangles });
        }
        let p = &mut self.parsed;
        let material = *self.current_material.get_or_insert_with(|| intern(&mut self.material_index, &mut p.material_names, "default"));
        p.faces.push(Face { corners: start..p.corners.len(), material, part: self.current_part, line });
        Ok(())
    }

    /// One `v/vt/vn` corner, its indices made absolute against what is defined so far.
    fn corner(&self, tok: &str, line: usize) -> Result<Corner> {
        let (path, p) = (self.path, &self.parsed);
        let mut parts = tok.split('/');
        let v = parts.next().unwrap_or("");
        let vt = parts.next().unwrap_or("");
        let vn = parts.next().unwrap_or("");
        if parts.next().is_some() {
            return Err(MeshError::invalid(path, Location::Line(line), format!("malformed face corner {tok:?}")));
        }
        Ok(Corner {
            v: absolute_index(v, p.positions.len(), path, line, "vertex")?,
            vt: if vt.is_empty() { 0 } else { absolute_index(vt, p.texcoords.len(), path, line, "texture coordinate")? },
            vn: if vn.is_empty() { 0 } else { absolute_index(vn, p.normals.len(), path, line, "normal")? },
        })
    }
}

/// A `v` statement's position (divided by w when given) and colour (when given).
fn vertex_values(vals: &[&str], path: &Path, line: usize) -> Result<([f64; 3], Option<[f32; 4]>)> {
    let num = |k: usize| parse_f64(vals[k], path, line, "vertex");
    Ok(match vals.len() {
        3 => ([num(0)?, num(1)?, num(2)?], None),
        4 => {
            let w = num(3)?;
            if w == 0.0 {
                return Err(MeshError::invalid(path, Location::Line(line), "vertex weight w is 0"));
            }
            ([num(0)? / w, num(1)? / w, num(2)? / w], None)
        }
        6 | 7 => {
            let a = if vals.len() == 7 { num(6)? as f32 } else { 1.0 };
            ([num(0)?, num(1)?, num(2)?], Some([num(3)? as f32, num(4)? as f32, num(5)? as f32, a]))
        }
        n => {
            return Err(MeshError::invalid(path, Location::Line(line), format!("vertex has {n} values; expected x y z, x y z w, or x y z r g b")));
        }
    })
}

fn intern(index: &mut HashMap<String, u32>, names: &mut Vec<String>, name: &str) -> u32 {
    if let Some(&i) = index.get(name) {
        return i;
    }
    let i = names.len() as u32;
    names.push(name.to_string());
    index.insert(name.to_string(), i);
    i
}

pub(super) fn load(path: &Path, limits: &Limits, warnings: &mut Vec<String>) -> Result<Mesh> {
    let bytes = super::read_file(path, limits)?;
    check_text(path, &bytes)?;
    let text = String::from_utf8_lossy(&bytes);
    let parsed = parse(&text, path, limits)?;
    let mut mesh = Mesh::default();
    read_materials(&mut mesh, &parsed, path, limits, warnings)?;
    let faces = add_faces(&mut mesh, &parsed, path)?;
    keep_parts(&mut mesh, &parsed.part_names, &faces.triangle_parts);
    if faces.any_uv {
        if faces.missing_uv > 0 {
            warnings.push(format!("{}: {} face corners have no texture coordinate", path.display(), faces.missing_uv));
        }
        mesh.uv_sets.push(faces.uv);
    }
    complete_normals(&mut mesh, faces.any_normal, &faces.has_normal);
    // Faces wound against their own normals would render inside out; OBJ's convention is
    // counter-clockwise, so only report it.
    if faces.any_normal && mostly_clockwise(&mesh) {
        warnings.push(format!("{}: most faces are wound clockwise relative to their normals", path.display()));
    }
    Ok(mesh)
}

/// OBJ is text: NUL bytes near the start mean another format under the wrong name (a GLB,
/// an FBX), which would otherwise parse to "no triangles".
fn check_text(path: &Path, bytes: &[u8]) -> Result<()> {
    if bytes.iter().take(4096).any(|&b| b == 0) {
        let kind = if bytes.starts_with(b"glTF") {
            " (it is a GLB; name it .glb)"
        } else if bytes.starts_with(b"Kaydara FBX Binary") {
            " (it is a binary FBX; name it .fbx)"
        } else {
            ""
        };
        return Err(MeshError::invalid(path, Location::File, format!("not an OBJ text file: it holds binary data{kind}")));
    }
    Ok(())
}

/// The mesh's materials (one per `usemtl` name, in first-use order) and their textures.
///
/// Every MTL library is read in order; later definitions of a name win. A library named
/// again changes only which of its definitions win, so each is read once, at its last
/// mention (20,000 `mtllib` lines naming one file read it once, not 20,000 times).
fn read_materials(mesh: &mut Mesh, parsed: &Parsed, path: &Path, limits: &Limits, warnings: &mut Vec<String>) -> Result<()> {
    let mut library = mtl::Library::default();
    let last_mention: HashMap<&str, usize> = parsed.mtllibs.iter().enumerate().map(|(i, (name, _))| (name.as_str(), i)).collect();
    for (i, (name, line)) in parsed.mtllibs.iter().enumerate() {
        if last_mention.get(name.as_str()) == Some(&i) {
            library.load_reference(path, name, *line, limits, warnings)?;
        }
    }
    let mut textures = mtl::TextureCache::default();
    for name in &parsed.material_names {
        let material = match library.get(name) {
            Some(def) => def.to_material(&mut textures, limits, warnings)?,
            None => {
                if name != "default" || !parsed.mtllibs.is_empty() {
                    warnings.push(format!("{}: material {name:?} is not defined in any MTL library; using a plain grey material", path.display()));
                }
                Material { name: name.clone(), base_color_factor: [0.8, 0.8, 0.8, 1.0], metallic_factor: 0.0, roughness_factor: 0.8, ..Material::default() }
            }
        };
        mesh.materials.push(material);
    }
    mesh.textures = textures.into_textures();
    Ok(())
}

/// What [`add_faces`] gathers besides the mesh's positions, colours, normals and triangles.
struct FaceExtras {
    /// Whether any corner has a texture coordinate, or a normal.
    any_uv: bool,
    any_normal: bool,
    /// Each vertex's texture coordinate (when `any_uv`; [0, 0] where its corner has none).
    uv: Vec<[f32; 2]>,
    /// Corners without a texture coordinate (when `any_uv`).
    missing_uv: usize,
    /// Whether each vertex's normal came from the file (when `any_normal`).
    has_normal: Vec<bool>,
    /// Each triangle's object or group.
    triangle_parts: Vec<Option<u32>>,
}

/// Checks a corner's indices against what the whole file defines.
fn check_corner(parsed: &Parsed, c: &Corner, path: &Path, line: usize) -> Result<()> {
    let bad = |what: &str, i: u64, n: usize| MeshError::invalid(path, Location::Line(line), format!("face refers to {what} {i}, but the file defines {n}"));
    if c.v as usize > parsed.positions.len() {
        return Err(bad("vertex", c.v, parsed.positions.len()));
    }
    if c.vt as usize > parsed.texcoords.len() {
        return Err(bad("texture coordinate", c.vt, parsed.texcoords.len()));
    }
    if c.vn as usize > parsed.normals.len() {
        return Err(bad("normal", c.vn, parsed.normals.len()));
    }
    Ok(())
}

/// The faces as triangles of the mesh, one vertex per distinct corner, each polygon
/// triangulated by ear clipping.
fn add_faces(mesh: &mut Mesh, parsed: &Parsed, path: &Path) -> Result<FaceExtras> {
    // Positive indices may point forward, so they are checked once everything is read.
    let any_uv = parsed.corners.iter().any(|c| c.vt != 0);
    let any_normal = parsed.corners.iter().any(|c| c.vn != 0);
    let mut faces = FaceExtras { any_uv, any_normal, uv: Vec::new(), missing_uv: 0, has_normal: Vec::new(), triangle_parts: Vec::new() };
    let mut vertex_of: HashMap<Corner, u32> = HashMap::with_capacity(parsed.positions.len());
    let mut polygon = Vec::new();
    for face in &parsed.faces {
        let corners = &parsed.corners[face.corners.clone()];
        polygon.clear();
        for c in corners {
            check_corner(parsed, c, path, face.line)?;
            let next = mesh.positions.len() as u32;
            let id = *vertex_of.entry(*c).or_insert_with(|| {
                let p = parsed.positions[c.v as usize - 1];
                mesh.positions.push([p[0] as f32, p[1] as f32, p[2] as f32]);
                if !parsed.colors.is_empty() {
                    mesh.colors.push(srgb_to_linear4(parsed.colors[c.v as usize - 1]));
                }
                if any_uv {
                    if c.vt == 0 {
                        faces.missing_uv += 1;
                    }
                    faces.uv.push(if c.vt == 0 { [0.0, 0.0] } else { parsed.texcoords[c.vt as usize - 1] });
                }
                if any_normal {
                    mesh.normals.push(if c.vn == 0 { [0.0; 3] } else { parsed.normals[c.vn as usize - 1] });
                    faces.has_normal.push(c.vn != 0);
                }
                next
            });
            polygon.push(id);
        }
        let pts: Vec<[f64; 3]> = corners.iter().map(|c| parsed.positions[c.v as usize - 1]).collect();
        for [a, b, c] in super::polygon::triangulate(&pts) {
            mesh.triangles.push([polygon[a], polygon[b], polygon[c]]);
            mesh.material_ids.push(face.material);
            faces.triangle_parts.push(face.part);
        }
    }
    Ok(faces)
}

/// Normals where the file gave none: computed for the vertices it left without one, or for
/// all when no corner has one.
fn complete_normals(mesh: &mut Mesh, any_normal: bool, has_normal: &[bool]) {
    if any_normal && has_normal.iter().any(|h| !h) {
        // Fill only the corners the file left without a normal.
        let computed = compute_vertex_normals(&mesh.positions, &mesh.triangles);
        for (i, h) in has_normal.iter().enumerate() {
            if !h {
                mesh.normals[i] = computed[i];
            }
        }
    }
    if !any_normal {
        mesh.recompute_normals();
    }
}

/// Whether most triangles are wound clockwise relative to their first vertex's normal.
fn mostly_clockwise(mesh: &Mesh) -> bool {
    let flipped = mesh
        .triangles
        .iter()
        .filter(|t| {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
            let n = cross(sub(b, a), sub(c, a));
            let vn = mesh.normals[t[0] as usize];
            normalized(n).is_some() && dot(n, vn) < 0.0
        })
        .count();
    flipped * 2 > mesh.triangles.len()
}

/// The file's objects and groups as root nodes (faces before the first are "default"), and
/// each triangle's node. A file without `o` or `g` has no nodes.
fn keep_parts(mesh: &mut Mesh, names: &[String], triangle_parts: &[Option<u32>]) {
    if names.is_empty() {
        return;
    }
    let unnamed = triangle_parts.iter().any(Option::is_none);
    if unnamed {
        mesh.nodes.push(Node { name: "default".into(), ..Node::default() });
    }
    mesh.nodes.extend(names.iter().map(|n| Node { name: n.clone(), ..Node::default() }));
    let first_named = u32::from(unnamed);
    mesh.node_ids = triangle_parts.iter().map(|p| p.map_or(0, |p| p + first_named)).collect();
}

/// OBJ vertex colours come from scanners and paint tools as display (sRGB) values.
fn srgb_to_linear4(c: [f32; 4]) -> [f32; 4] {
    [matany_mesh::color::srgb_to_linear(c[0]), matany_mesh::color::srgb_to_linear(c[1]), matany_mesh::color::srgb_to_linear(c[2]), c[3]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn negative_indices_are_relative() {
        let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 1 1 0\nf 2 4 -2\n";
        let p = parse(text, Path::new("a.obj"), &Limits::default()).unwrap();
        let vs: Vec<u64> = p.corners.iter().map(|c| c.v).collect();
        assert_eq!(vs, [1, 2, 3, 2, 4, 3]);
    }

    #[test]
    fn errors_name_the_line() {
        let err = parse("v 0 0 0\nv 1 0 x\n", Path::new("bad.obj"), &Limits::default()).unwrap_err();
        assert_eq!(err.to_string(), "bad.obj:2: vertex: expected a number, found \"x\"");
        let err = parse("v 0 0 nan\n", Path::new("bad.obj"), &Limits::default()).unwrap_err();
        assert!(err.to_string().contains("bad.obj:1") && err.to_string().contains("not a finite"), "{err}");
        let err = parse("v 0 0 0\nf 1 -5 1\n", Path::new("bad.obj"), &Limits::default()).unwrap_err();
        assert!(err.to_string().starts_with("bad.obj:2:"), "{err}");
    }
}
