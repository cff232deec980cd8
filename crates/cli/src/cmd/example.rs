//! `matany example`: writes a mesh matany generates itself, for trying the tools with no
//! downloads.

use std::path::PathBuf;

use anyhow::Result;
use matany_formats::export::{ExportOptions, write};

use crate::common::mesh_error;

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Name {
    /// A wooden barrel with iron hoops: two materials, no UVs, no textures.
    Barrel,
}

#[derive(clap::Args)]
pub struct Args {
    /// Which example.
    #[arg(value_enum)]
    name: Name,
    /// Output file (.obj or .glb).
    output: PathBuf,
}

#[allow(clippy::print_stderr)]
pub fn run(args: Args) -> Result<()> {
    let mesh = match args.name {
        Name::Barrel => matany_mesh::procedural::barrel(),
    };
    if let Some(parent) = args.output.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)?;
    }
    write(&mesh, &args.output, &ExportOptions::default()).map_err(mesh_error)?;
    eprintln!("wrote {} ({} triangles)", args.output.display(), mesh.triangle_count());
    Ok(())
}
