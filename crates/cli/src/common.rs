//! What every subcommand shares: resource-limit flags, warnings, exit codes.

use std::process::ExitCode;

use matany_mesh::{Limits, MeshError};

/// Resource limits on untrusted input, as flags.
#[derive(clap::Args, Clone, Debug)]
pub struct LimitArgs {
    /// Refuse input files larger than this many MiB.
    #[arg(long, value_name = "MIB", default_value_t = Limits::default().max_file_bytes >> 20)]
    pub max_file_mib: u64,
    /// Refuse meshes with more triangles than this.
    #[arg(long, value_name = "N", default_value_t = Limits::default().max_triangles)]
    pub max_triangles: u64,
    /// Refuse textures with more pixels than this (checked before decoding).
    #[arg(long, value_name = "N", default_value_t = Limits::default().max_texture_pixels)]
    pub max_texture_pixels: u64,
}

impl LimitArgs {
    pub fn limits(&self) -> Limits {
        Limits {
            max_file_bytes: self.max_file_mib.saturating_mul(1 << 20),
            max_triangles: self.max_triangles,
            max_vertices: Limits::default().max_vertices.max(self.max_triangles.saturating_mul(3)),
            max_texture_pixels: self.max_texture_pixels,
            ..Limits::default()
        }
    }
}

/// An error that ends the command with exit code 2 (bad input) rather than 1.
#[derive(Debug)]
pub struct BadInput(pub String);

impl std::fmt::Display for BadInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

/// Converts a library error into the CLI's error, keeping the bad-input classification.
pub fn mesh_error(e: MeshError) -> anyhow::Error {
    if e.is_bad_input() { anyhow::Error::new(BadInput(e.to_string())) } else { anyhow::Error::new(e) }
}

/// Converts a renderer error, keeping the bad-input classification.
pub fn render_error(e: matany_render::RenderError) -> anyhow::Error {
    if e.is_bad_input() { anyhow::Error::new(BadInput(e.to_string())) } else { anyhow::Error::new(e) }
}

/// Prints warnings to stderr.
#[allow(clippy::print_stderr)]
pub fn warn_all(warnings: &[String]) {
    for w in warnings {
        eprintln!("warning: {w}");
    }
}

/// Ends the process: 0 on success, 2 for bad input, 1 for anything else.
#[allow(clippy::print_stderr)]
pub fn exit(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let bad = e.chain().any(|c| c.downcast_ref::<BadInput>().is_some());
            eprintln!("error: {e:#}");
            if bad { ExitCode::from(2) } else { ExitCode::from(1) }
        }
    }
}
