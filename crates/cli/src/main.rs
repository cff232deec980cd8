//! The `matany` command line: physically based materials for any 3D mesh.

mod cmd;
mod common;
mod lighting;

use clap::{Parser, Subcommand};

/// Physically based materials (albedo, roughness, metallic, normal maps) for any 3D mesh.
#[derive(Parser)]
#[command(name = "matany", version, about, long_about = None, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Describe a mesh: geometry, UVs, materials, textures, bounds.
    Info(cmd::info::Args),
    /// Convert a mesh to GLB or OBJ, unwrapping UVs when needed.
    Convert(cmd::convert::Args),
    /// Render material, geometry and lit passes from the reference views.
    Render(cmd::render::Args),
    /// A relit turntable: contact sheet PNG and animated GIF.
    Preview(cmd::preview::Args),
    /// Write an example mesh that matany generates itself (no downloads needed).
    Example(cmd::example::Args),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info(args) => cmd::info::run(args),
        Command::Convert(args) => cmd::convert::run(args),
        Command::Example(args) => cmd::example::run(args),
        Command::Render(args) => cmd::render::run(args),
        Command::Preview(args) => cmd::preview::run(args),
    };
    common::exit(result)
}
