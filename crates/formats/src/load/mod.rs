//! Loading meshes from OBJ/MTL, glTF/GLB, PLY and binary FBX files into [`Mesh`].
//!
//! Every loader treats its input as untrusted: counts are checked against [`Limits`] before
//! allocation, every index is range-checked, and references to other files are resolved by
//! [`resolve_resource`], which refuses anything outside the asset's folder.

mod draco;
mod fbx;
mod gltf;
pub(crate) mod ktx2;
mod meshopt;
mod mtl;
mod obj;
mod ply;
mod polygon;
mod texture_transform;

use std::path::{Component, Path, PathBuf};

use matany_mesh::Limits;
use matany_mesh::{Location, MeshError, Result};
use matany_mesh::{Material, Mesh};

/// A file format matany reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// Wavefront OBJ (with MTL).
    Obj,
    /// glTF 2.0 JSON with external or embedded buffers.
    Gltf,
    /// Binary glTF 2.0.
    Glb,
    /// Stanford PLY, ASCII or binary.
    Ply,
    /// Autodesk FBX 7.x, binary.
    Fbx,
}

impl Format {
    /// The format of `path`, from its extension, or from its first bytes when the extension is
    /// missing or unknown.
    pub fn detect(path: &Path) -> Result<Format> {
        let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("obj") => return Ok(Format::Obj),
            Some("gltf") => return Ok(Format::Gltf),
            Some("glb") => return Ok(Format::Glb),
            Some("ply") => return Ok(Format::Ply),
            Some("fbx") => return Ok(Format::Fbx),
            _ => {}
        }
        let mut head = Vec::with_capacity(fbx::MAGIC.len());
        use std::io::Read;
        std::fs::File::open(path).and_then(|f| f.take(fbx::MAGIC.len() as u64).read_to_end(&mut head)).map_err(|e| MeshError::io(path, e))?;
        match head.as_slice() {
            h if h.starts_with(b"glTF") => Ok(Format::Glb),
            [b'p', b'l', b'y', _, ..] => Ok(Format::Ply),
            h if h.starts_with(fbx::MAGIC) => Ok(Format::Fbx),
            _ => Err(MeshError::unsupported(path, Location::File, "mesh format (expected .obj, .gltf, .glb, .ply or binary .fbx)".to_string())),
        }
    }
}

/// Options for [`load`].
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// Resource limits for this input.
    pub limits: Limits,
}

/// A loaded mesh with what the loader noticed but could work around.
#[derive(Clone, Debug)]
pub struct Loaded {
    /// The mesh.
    pub mesh: Mesh,
    /// The file's format.
    pub format: Format,
    /// Problems that did not stop loading (missing textures, ignored extensions, …), each
    /// naming the file.
    pub warnings: Vec<String>,
}

/// Loads any supported mesh file.
///
/// The result passes [`Mesh::check`], has unit normals (computed when absent) and at least one
/// material; bad input is an error naming the file and the line or JSON path.
pub fn load(path: &Path, options: &LoadOptions) -> Result<Loaded> {
    let format = Format::detect(path)?;
    let mut warnings = Vec::new();
    let mut mesh = match format {
        Format::Obj => obj::load(path, &options.limits, &mut warnings)?,
        Format::Gltf | Format::Glb => gltf::load(path, &options.limits, &mut warnings)?,
        Format::Ply => ply::load(path, &options.limits, &mut warnings)?,
        Format::Fbx => fbx::load(path, &options.limits, &mut warnings)?,
    };
    finish(&mut mesh, path, &mut warnings)?;
    Ok(Loaded { mesh, format, warnings })
}

/// The steps every loader shares: at least one material, unit normals, sane tangents, and the
/// invariant check.
fn finish(mesh: &mut Mesh, path: &Path, warnings: &mut Vec<String>) -> Result<()> {
    if mesh.materials.is_empty() {
        mesh.materials.push(Material { name: "default".into(), ..Material::default() });
        mesh.material_ids.iter_mut().for_each(|m| *m = 0);
    }
    if mesh.triangles.is_empty() {
        return Err(MeshError::Unusable { path: path.to_path_buf(), message: "the file contains no triangles".into() });
    }
    // A texture sampled through a UV set the geometry lacks cannot be applied.
    let sets = mesh.uv_sets.len() as u32;
    for mat in &mut mesh.materials {
        for slot in
            [&mut mat.base_color_texture, &mut mat.metallic_roughness_texture, &mut mat.normal_texture, &mut mat.occlusion_texture, &mut mat.emissive_texture]
        {
            if let Some(t) = *slot
                && t.tex_coord >= sets
            {
                warnings.push(format!(
                    "{}: material {:?} samples a texture with TEXCOORD_{}, which the mesh lacks; texture ignored",
                    path.display(),
                    mat.name,
                    t.tex_coord
                ));
                *slot = None;
            }
        }
    }
    mesh.check().map_err(|m| MeshError::invalid(path, Location::File, m))?;
    // Normals that follow the winding (none in the file, or computed by its loader) point in
    // on a closed piece wound inside out: such pieces are turned first.
    if mesh.normals.is_empty() || mesh.normals_computed {
        let turned = mesh.orient_closed_pieces_outward();
        if turned > 0 {
            warnings.push(format!(
                "{}: {turned} closed piece(s) wound inside out (faces toward the inside); their triangles were reversed so that normals face out",
                path.display()
            ));
            mesh.normals.clear();
        }
    }
    if mesh.normals.is_empty() {
        mesh.recompute_normals();
    } else {
        let repaired = mesh.repair_normals();
        if repaired > 0 {
            warnings.push(format!("{}: {repaired} zero-length normals were recomputed", path.display()));
        }
    }
    if !mesh.tangents.is_empty() && !mesh.repair_tangents() {
        warnings.push(format!("{}: unusable tangents were dropped", path.display()));
    }
    Ok(())
}

/// Reads a whole file, refusing files above the size limit.
pub(crate) fn read_file(path: &Path, limits: &Limits) -> Result<Vec<u8>> {
    let meta = std::fs::metadata(path).map_err(|e| MeshError::io(path, e))?;
    if meta.is_dir() {
        return Err(MeshError::invalid(path, Location::File, "is a directory, not a file"));
    }
    // Devices, pipes and sockets (or a link to one): reading may never end, or never start.
    if !meta.is_file() {
        return Err(MeshError::invalid(path, Location::File, "is not a regular file (a device, a pipe or a socket)"));
    }
    let too_big = |actual: u64| MeshError::Limit { path: path.to_path_buf(), what: "file size in bytes", actual, limit: limits.max_file_bytes };
    if meta.len() > limits.max_file_bytes {
        return Err(too_big(meta.len()));
    }
    // The limit holds on what is read, not only on what the metadata says (a file that grows).
    use std::io::Read;
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    std::fs::File::open(path).and_then(|f| f.take(limits.max_file_bytes.saturating_add(1)).read_to_end(&mut bytes)).map_err(|e| MeshError::io(path, e))?;
    if bytes.len() as u64 > limits.max_file_bytes {
        return Err(too_big(bytes.len() as u64));
    }
    Ok(bytes)
}

/// Resolves a reference written inside `file` (an MTL name, a texture path, a glTF URI already
/// percent-decoded) against the folder holding `file`.
///
/// This is a security boundary: assets arrive from strangers, so a reference may not name the
/// network or another scheme, an absolute path, or — after `..` and symbolic links are
/// followed — anything outside that folder.
pub fn resolve_resource(file: &Path, reference: &str, location: &Location) -> Result<PathBuf> {
    let refuse = |reason: &'static str| MeshError::RefusedUri { path: file.to_path_buf(), location: location.clone(), uri: reference.to_string(), reason };
    if reference.is_empty() {
        return Err(MeshError::invalid(file, location.clone(), "empty file reference"));
    }
    if reference.contains('\0') {
        return Err(refuse("it contains a NUL byte"));
    }
    if let Some(colon) = reference.find(':') {
        let scheme = &reference[..colon];
        let is_scheme = !scheme.is_empty()
            && scheme.chars().all(|c| c.is_ascii_alphanumeric() || "+-.".contains(c))
            && scheme.chars().next().is_some_and(|c| c.is_ascii_alphabetic());
        if is_scheme && scheme.len() == 1 {
            return Err(refuse("absolute (drive-letter) paths are not followed"));
        }
        if is_scheme {
            return Err(refuse("only files inside the asset's folder are read (no network or other schemes)"));
        }
    }
    // Windows-style separators appear in many exported OBJ/MTL files.
    let normalized = reference.replace('\\', "/");
    let rel = Path::new(&normalized);
    if rel.is_absolute() || normalized.starts_with('/') {
        return Err(refuse("absolute paths are not followed"));
    }
    let mut depth: i64 = 0;
    let mut clean = PathBuf::new();
    for comp in rel.components() {
        match comp {
            Component::Normal(c) => {
                depth += 1;
                clean.push(c);
            }
            Component::CurDir => {}
            Component::ParentDir => {
                depth -= 1;
                if depth < 0 {
                    return Err(refuse("it points outside the asset's folder"));
                }
                clean.pop();
            }
            Component::RootDir | Component::Prefix(_) => return Err(refuse("absolute paths are not followed")),
        }
    }
    let base = file.parent().unwrap_or(Path::new("."));
    let base = if base.as_os_str().is_empty() { Path::new(".") } else { base };
    let candidate = base.join(&clean);
    // Symbolic links may still lead out; compare canonical forms when the target exists.
    if let (Ok(real_base), Ok(real)) = (base.canonicalize(), candidate.canonicalize())
        && !real.starts_with(&real_base)
    {
        return Err(refuse("it resolves (through a link) outside the asset's folder"));
    }
    Ok(candidate)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn references_outside_the_folder_are_refused() {
        let f = Path::new("/assets/car/car.gltf");
        let loc = Location::Json("images[0].uri".into());
        for bad in [
            "../secret.png",
            "a/../../b.png",
            "/etc/passwd",
            "http://example.com/x.png",
            "https://example.com/x.bin",
            "file:///etc/passwd",
            "C:\\Windows\\x.png",
            "..\\..\\x.png",
        ] {
            let err = resolve_resource(f, bad, &loc).unwrap_err();
            assert!(matches!(err, MeshError::RefusedUri { .. }), "{bad}: {err}");
            assert!(err.to_string().contains("car.gltf at images[0].uri"), "{err}");
        }
        assert_eq!(resolve_resource(f, "tex/a.png", &loc).unwrap(), Path::new("/assets/car/tex/a.png"));
        assert_eq!(resolve_resource(f, "tex/../b.png", &loc).unwrap(), Path::new("/assets/car/b.png"));
        assert_eq!(resolve_resource(f, "tex\\c.png", &loc).unwrap(), Path::new("/assets/car/tex/c.png"));
    }
}
