//! `matany convert`: any supported mesh to GLB or OBJ, unwrapping UVs when they cannot carry
//! textures.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use matany_formats::export::{ExportOptions, Placement};
use matany_mesh::uv::{UnwrapOptions, UnwrapPolicy, UvPurpose, needs_unwrap, unwrap};

use crate::common::{LimitArgs, mesh_error, warn_all};

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Unwrap {
    /// Textured meshes: when UVs are missing or collapsed. Untextured meshes: also when they
    /// overlap or leave [0, 1], so the output can hold one baked atlas.
    Auto,
    /// Always make a new atlas (existing textures are re-baked into it).
    Always,
    /// Keep the UVs as they are.
    Never,
}

#[derive(clap::Args)]
pub struct Args {
    /// Input mesh (.obj, .gltf, .glb, .ply).
    input: PathBuf,
    /// Output file: .glb (textures embedded) or .obj (with .mtl and PNGs beside it).
    output: PathBuf,
    /// When to unwrap a new UV atlas.
    #[arg(long, value_enum, default_value = "auto")]
    unwrap: Unwrap,
    /// Atlas size in texels when unwrapping (textures are re-baked at this size).
    #[arg(long, default_value_t = 1024, value_parser = clap::value_parser!(u32).range(16..=16384))]
    texture_size: u32,
    /// Write the normalized mesh (centred, longest side 1) instead of the original placement.
    #[arg(long)]
    normalized: bool,
    /// Leave occlusion textures out of the GLB.
    #[arg(long)]
    no_occlusion: bool,
    /// Write one node holding one mesh instead of the input's node hierarchy (GLB) or
    /// objects (OBJ).
    #[arg(long)]
    single_mesh: bool,
    #[command(flatten)]
    limits: LimitArgs,
}

#[allow(clippy::print_stderr)]
pub fn run(args: Args) -> Result<()> {
    let ext = args.output.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    if !matches!(ext.as_deref(), Some("glb") | Some("obj")) {
        return Err(anyhow::Error::new(crate::common::BadInput(format!("{}: output must end in .glb or .obj", args.output.display()))));
    }
    // Writing over the input would lose it if anything failed halfway (and an OBJ's textures
    // are written beside it): a different path is asked for.
    if let (Ok(a), Ok(b)) = (args.input.canonicalize(), args.output.canonicalize())
        && a == b
    {
        return Err(anyhow::Error::new(crate::common::BadInput(format!("{}: the output is the input; choose another output path", args.output.display()))));
    }
    let start = Instant::now();
    let mut mesh = crate::common::load_mesh(&args.input, &args.limits, crate::common::Prepare::Turned)?;
    let policy = match args.unwrap {
        Unwrap::Auto => UnwrapPolicy::Auto,
        Unwrap::Always => UnwrapPolicy::Always,
        Unwrap::Never => UnwrapPolicy::Never,
    };
    // A textured mesh keeps the layout its textures were painted for; an untextured one is
    // being prepared to receive baked materials and needs a unique atlas.
    let purpose = if mesh.has_textures() { UvPurpose::KeepTextures } else { UvPurpose::Bake };
    if let Some(reason) = needs_unwrap(&mesh, policy, purpose) {
        eprintln!("unwrapping UVs: {reason}");
        let bar = indicatif::ProgressBar::new(0);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} {msg} {pos}/{len} [{elapsed}]").unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        let t = Instant::now();
        let (unwrapped, stats) = unwrap(&mesh, &UnwrapOptions::for_size(args.texture_size), &|stage, done, total| {
            bar.set_message(stage.to_string());
            bar.set_length(total.unwrap_or(0) as u64);
            bar.set_position(done as u64);
            true
        })
        .map_err(mesh_error)?;
        bar.finish_and_clear();
        eprintln!(
            "  {} charts, {:.1} % of the atlas used, {} textures re-baked, {:.2} s",
            stats.charts,
            100.0 * stats.utilization,
            stats.textures_rebaked,
            t.elapsed().as_secs_f64()
        );
        mesh = unwrapped;
    }
    if let Some(parent) = args.output.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    let options = ExportOptions {
        placement: if args.normalized { Placement::Normalized } else { Placement::Original },
        occlusion: !args.no_occlusion,
        hierarchy: !args.single_mesh,
        ..ExportOptions::default()
    };
    let report = matany_formats::export::write(&mesh, &args.output, &options).map_err(mesh_error)?;
    warn_all(&report.warnings);
    eprintln!(
        "wrote {} ({} triangles, {} file(s), {:.1} MB) in {:.2} s",
        args.output.display(),
        mesh.triangle_count(),
        report.files.len(),
        report.bytes as f64 / 1e6,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
