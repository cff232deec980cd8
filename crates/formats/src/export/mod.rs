//! Writing meshes: binary glTF with embedded PNG textures, and OBJ + MTL + PNGs.
//!
//! Every file is written under a temporary name beside its destination and renamed into place
//! only once everything is written, so a failure or an interrupted run never leaves a partial
//! output behind.

mod glb;
mod obj;

use std::path::{Path, PathBuf};

use matany_mesh::files::Staged;
use matany_mesh::{Mesh, Similarity};
use matany_mesh::{MeshError, Result};

pub use glb::{glb_bytes, write_glb};
pub use obj::write_obj;

/// Where exported geometry is placed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Placement {
    /// Back in the user's original frame (undoing [`Mesh::normalize`]).
    #[default]
    Original,
    /// In the normalized unit box the pipeline works in.
    Normalized,
}

/// Settings for the exporters.
#[derive(Clone, Debug)]
pub struct ExportOptions {
    /// Where to put the geometry.
    pub placement: Placement,
    /// Whether to write occlusion textures (glTF only; OBJ has no standard slot).
    pub occlusion: bool,
    /// Whether to generate MikkTSpace tangents for normal-mapped meshes that have none.
    pub tangents: bool,
    /// Value of glTF's `asset.generator`.
    pub generator: String,
    /// Whether to write the input's node hierarchy, names and transforms (GLB) or object
    /// groups (OBJ) when the mesh kept them; otherwise one node holds everything.
    pub hierarchy: bool,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            placement: Placement::Original,
            occlusion: true,
            tangents: true,
            generator: format!("matany {}", env!("CARGO_PKG_VERSION")),
            hierarchy: true,
        }
    }
}

impl ExportOptions {
    /// The transform from the mesh's coordinates to the exported ones.
    pub(crate) fn transform(&self, mesh: &Mesh) -> Similarity {
        match self.placement {
            Placement::Original => mesh.to_world,
            Placement::Normalized => Similarity::IDENTITY,
        }
    }
}

/// What an export wrote and noticed.
#[derive(Clone, Debug, Default)]
pub struct ExportReport {
    /// Files written, final names.
    pub files: Vec<PathBuf>,
    /// Bytes written in total.
    pub bytes: u64,
    /// Things the format could not represent.
    pub warnings: Vec<String>,
}

/// Writes `mesh` in the format `dest`'s extension names (`.glb` or `.obj`).
pub fn write(mesh: &Mesh, dest: &Path, options: &ExportOptions) -> Result<ExportReport> {
    match dest.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("glb") => write_glb(mesh, dest, options),
        Some("obj") => write_obj(mesh, dest, options),
        _ => Err(MeshError::unsupported(dest, matany_mesh::Location::File, "output format (write .glb or .obj)".to_string())),
    }
}

/// A file-name-safe version of `s` (ASCII letters, digits, `-` and `_`).
pub(crate) fn sanitize(s: &str) -> String {
    let out: String = s.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect();
    if out.is_empty() { "material".into() } else { out }
}
