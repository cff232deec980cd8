//! Stanford PLY, ASCII and binary (both endiannesses), with per-vertex colours as scanners
//! write them, through `ply-rs-bw` parsing straight into typed structs.

use std::path::Path;

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{ElementDef, Header, PropertyAccess, PropertyAccessResult};

use matany_mesh::Limits;
use matany_mesh::Mesh;
use matany_mesh::color::srgb_to_linear;
use matany_mesh::{Location, MeshError, Result};

#[derive(Default, Clone, Copy)]
struct Vertex {
    p: [f64; 3],
    n: [f32; 3],
    uv: [f32; 2],
    /// RGBA in [0, 1] as stored (display-referred).
    c: [f32; 4],
}

impl Vertex {
    fn set(&mut self, name: &str, v: f64, integer_scale: Option<f64>) -> PropertyAccessResult {
        let colour = |v: f64| match integer_scale {
            Some(max) => (v / max) as f32,
            None => v as f32,
        };
        match name {
            "x" => self.p[0] = v,
            "y" => self.p[1] = v,
            "z" => self.p[2] = v,
            "nx" => self.n[0] = v as f32,
            "ny" => self.n[1] = v as f32,
            "nz" => self.n[2] = v as f32,
            "s" | "u" | "texture_u" | "texture_s" => self.uv[0] = v as f32,
            "t" | "v" | "texture_v" | "texture_t" => self.uv[1] = v as f32,
            "red" | "r" | "diffuse_red" => self.c[0] = colour(v),
            "green" | "g" | "diffuse_green" => self.c[1] = colour(v),
            "blue" | "b" | "diffuse_blue" => self.c[2] = colour(v),
            "alpha" | "a" => self.c[3] = colour(v),
            _ => return PropertyAccessResult::Ignored,
        }
        PropertyAccessResult::Set
    }
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Vertex { c: [1.0; 4], ..Default::default() }
    }
    fn set_char(&mut self, n: &str, v: i8) -> PropertyAccessResult {
        self.set(n, v as f64, Some(127.0))
    }
    fn set_uchar(&mut self, n: &str, v: u8) -> PropertyAccessResult {
        self.set(n, v as f64, Some(255.0))
    }
    fn set_short(&mut self, n: &str, v: i16) -> PropertyAccessResult {
        self.set(n, v as f64, Some(32767.0))
    }
    fn set_ushort(&mut self, n: &str, v: u16) -> PropertyAccessResult {
        self.set(n, v as f64, Some(65535.0))
    }
    fn set_int(&mut self, n: &str, v: i32) -> PropertyAccessResult {
        self.set(n, v as f64, Some(i32::MAX as f64))
    }
    fn set_uint(&mut self, n: &str, v: u32) -> PropertyAccessResult {
        self.set(n, v as f64, Some(u32::MAX as f64))
    }
    fn set_float(&mut self, n: &str, v: f32) -> PropertyAccessResult {
        self.set(n, v as f64, None)
    }
    fn set_double(&mut self, n: &str, v: f64) -> PropertyAccessResult {
        self.set(n, v, None)
    }
}

#[derive(Default)]
struct Face {
    indices: Vec<i64>,
    /// MeshLab's per-corner texture coordinates (u0 v0 u1 v1 …), if present.
    texcoord: Vec<f32>,
}

impl Face {
    fn set_indices(&mut self, name: &str, v: impl Iterator<Item = i64>) -> PropertyAccessResult {
        if name == "vertex_indices" || name == "vertex_index" {
            self.indices = v.collect();
            PropertyAccessResult::Set
        } else {
            PropertyAccessResult::Ignored
        }
    }
}

impl PropertyAccess for Face {
    fn new() -> Self {
        Face::default()
    }
    fn set_list_char(&mut self, n: &str, v: Vec<i8>) -> PropertyAccessResult {
        self.set_indices(n, v.into_iter().map(i64::from))
    }
    fn set_list_uchar(&mut self, n: &str, v: Vec<u8>) -> PropertyAccessResult {
        self.set_indices(n, v.into_iter().map(i64::from))
    }
    fn set_list_short(&mut self, n: &str, v: Vec<i16>) -> PropertyAccessResult {
        self.set_indices(n, v.into_iter().map(i64::from))
    }
    fn set_list_ushort(&mut self, n: &str, v: Vec<u16>) -> PropertyAccessResult {
        self.set_indices(n, v.into_iter().map(i64::from))
    }
    fn set_list_int(&mut self, n: &str, v: Vec<i32>) -> PropertyAccessResult {
        self.set_indices(n, v.into_iter().map(i64::from))
    }
    fn set_list_uint(&mut self, n: &str, v: Vec<u32>) -> PropertyAccessResult {
        self.set_indices(n, v.into_iter().map(i64::from))
    }
    fn set_list_float(&mut self, n: &str, v: Vec<f32>) -> PropertyAccessResult {
        if n == "texcoord" {
            self.texcoord = v;
            PropertyAccessResult::Set
        } else {
            PropertyAccessResult::Ignored
        }
    }
    fn set_list_double(&mut self, n: &str, v: Vec<f64>) -> PropertyAccessResult {
        self.set_list_float(n, v.into_iter().map(|x| x as f32).collect())
    }
}

fn has_property(def: &ElementDef, names: &[&str]) -> bool {
    names.iter().any(|n| def.properties.contains_key(*n))
}

pub(super) fn load(path: &Path, limits: &Limits, warnings: &mut Vec<String>) -> Result<Mesh> {
    let bytes = super::read_file(path, limits)?;
    let invalid = |m: String| MeshError::invalid(path, Location::File, m);
    let mut reader = Reader::new(bytes.as_slice());
    let vertex_parser = Parser::<Vertex>::new();
    let header: Header = vertex_parser.read_header(&mut reader).map_err(|e| invalid(format!("bad PLY header: {e}")))?;
    let vertex_def = header.elements.get("vertex").ok_or_else(|| invalid("PLY has no vertex element".into()))?.clone();
    if vertex_def.count as u64 > limits.max_vertices {
        return Err(MeshError::Limit { path: path.to_path_buf(), what: "vertex count", actual: vertex_def.count as u64, limit: limits.max_vertices });
    }
    for axis in ["x", "y", "z"] {
        if !vertex_def.properties.contains_key(axis) {
            return Err(invalid(format!("vertex element has no {axis} property")));
        }
    }
    // A PLY file can hold elements in any order; read them all, keeping the two we use.
    let mut vertices = Vec::new();
    let mut faces = Vec::new();
    let mut face_def = None;
    for (name, def) in &header.elements {
        // Every element, even one we skip, costs at least a byte per item: a count beyond the
        // file's size is a lie that would make the parser allocate or spin.
        if def.count as u64 > bytes.len() as u64 {
            return Err(invalid(format!("element {name:?} claims {} items in a {}-byte file", def.count, bytes.len())));
        }
        match name.as_str() {
            "vertex" => {
                vertices = vertex_parser.read_payload_for_element(&mut reader, def, &header).map_err(|e| invalid(format!("bad vertex data: {e}")))?;
            }
            "face" => {
                if def.count as u64 > limits.max_triangles {
                    return Err(MeshError::Limit { path: path.to_path_buf(), what: "face count", actual: def.count as u64, limit: limits.max_triangles });
                }
                faces = Parser::<Face>::new().read_payload_for_element(&mut reader, def, &header).map_err(|e| invalid(format!("bad face data: {e}")))?;
                face_def = Some(def.clone());
            }
            other => {
                // Skipping needs parsing too (ASCII and lists have no fixed size).
                Parser::<ply_rs_bw::ply::DefaultElement>::new()
                    .read_payload_for_element(&mut reader, def, &header)
                    .map_err(|e| invalid(format!("bad data in element {other:?}: {e}")))?;
            }
        }
    }
    let has_normals = has_property(&vertex_def, &["nx"]) && has_property(&vertex_def, &["ny"]) && has_property(&vertex_def, &["nz"]);
    let has_uv = has_property(&vertex_def, &["s", "u", "texture_u", "texture_s"]);
    let has_colors = has_property(&vertex_def, &["red", "r", "diffuse_red"]);
    let wedge_uv = face_def.as_ref().is_some_and(|d| d.properties.contains_key("texcoord"));

    let mut mesh = Mesh::default();
    if let Some(i) = vertices.iter().position(|v| !v.p.iter().all(|c| c.is_finite())) {
        return Err(invalid(format!("vertex {i} has a non-finite coordinate {:?}", vertices[i].p)));
    }
    let n = vertices.len();
    let mut triangles = Vec::with_capacity(faces.len());
    let mut corner_uv: Vec<[f32; 2]> = Vec::new();
    for (f, face) in faces.iter().enumerate() {
        if face.indices.len() < 3 {
            warnings.push(format!("{}: face {f} has {} vertices and was skipped", path.display(), face.indices.len()));
            continue;
        }
        if let Some(&bad) = face.indices.iter().find(|&&i| i < 0 || i as usize >= n) {
            return Err(invalid(format!("face {f} refers to vertex {bad}, but there are {n} vertices")));
        }
        let pts: Vec<[f64; 3]> = face.indices.iter().map(|&i| vertices[i as usize].p).collect();
        for [a, b, c] in super::polygon::triangulate(&pts) {
            triangles.push([face.indices[a] as u32, face.indices[b] as u32, face.indices[c] as u32]);
            if wedge_uv {
                for k in [a, b, c] {
                    let uv = [face.texcoord.get(2 * k).copied().unwrap_or(0.0), face.texcoord.get(2 * k + 1).copied().unwrap_or(0.0)];
                    corner_uv.push([uv[0], 1.0 - uv[1]]);
                }
            }
        }
        if triangles.len() as u64 > limits.max_triangles {
            return Err(MeshError::Limit { path: path.to_path_buf(), what: "triangle count", actual: triangles.len() as u64, limit: limits.max_triangles });
        }
    }

    if wedge_uv {
        // Per-corner UVs: split every corner into its own vertex, then the unwrapper or the
        // exporter sees ordinary per-vertex UVs.
        for (t, tri) in triangles.iter_mut().enumerate() {
            for k in 0..3 {
                let v = vertices[tri[k] as usize];
                tri[k] = mesh.positions.len() as u32;
                push_vertex(&mut mesh, &v, has_normals, has_colors);
                mesh.uv_sets.resize(1, Vec::new());
                mesh.uv_sets[0].push(corner_uv[3 * t + k]);
            }
        }
    } else {
        for v in &vertices {
            push_vertex(&mut mesh, v, has_normals, has_colors);
        }
        if has_uv {
            // PLY texture coordinates follow OBJ (v up).
            mesh.uv_sets.push(vertices.iter().map(|v| [v.uv[0], 1.0 - v.uv[1]]).collect());
        }
    }
    mesh.material_ids = vec![0; triangles.len()];
    mesh.triangles = triangles;
    Ok(mesh)
}

fn push_vertex(mesh: &mut Mesh, v: &Vertex, normals: bool, colors: bool) {
    mesh.positions.push([v.p[0] as f32, v.p[1] as f32, v.p[2] as f32]);
    if normals {
        mesh.normals.push(v.n);
    }
    if colors {
        // Scanner colours are display (sRGB) values; matany stores linear.
        mesh.colors.push([srgb_to_linear(v.c[0]), srgb_to_linear(v.c[1]), srgb_to_linear(v.c[2]), v.c[3]]);
    }
}
