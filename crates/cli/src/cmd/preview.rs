//! `matany preview`: a relit turntable of a mesh as a contact sheet and an animated GIF.

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use matany_render::image::contact_sheet;
use matany_render::preview::{Turntable, encode_gif, turntable};
use matany_render::{Background, Encoding, ViewOptions};

use crate::common::{BadInput, LimitArgs, mesh_error, render_error};
use crate::lighting::LightArgs;

#[derive(clap::Args)]
pub struct Args {
    /// The mesh or GLB to preview.
    mesh: PathBuf,
    /// Output contact sheet (.png); the GIF is written beside it with the same name.
    #[arg(short, long)]
    output: PathBuf,
    /// Frames in one turn.
    #[arg(long, default_value_t = 24, value_parser = clap::value_parser!(u32).range(1..=720))]
    frames: u32,
    /// Frame size in pixels.
    #[arg(long, default_value_t = 256, value_parser = clap::value_parser!(u32).range(16..=4096))]
    size: u32,
    /// Camera elevation in degrees.
    #[arg(long, default_value_t = 20.0)]
    elevation: f32,
    /// Exposure in stops.
    #[arg(long, default_value_t = 0.0)]
    exposure: f32,
    /// Show the environment map behind the object (otherwise a neutral grey).
    #[arg(long)]
    show_env: bool,
    #[command(flatten)]
    lights: LightArgs,
    #[command(flatten)]
    limits: LimitArgs,
}

#[allow(clippy::print_stderr)]
pub fn run(args: Args) -> Result<()> {
    if args.output.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() != Some("png") {
        return Err(anyhow::Error::new(BadInput(format!("{}: the contact sheet must be a .png", args.output.display()))));
    }
    let lighting = args.lights.lighting(args.limits.limits().max_texture_pixels)?;
    let mesh = crate::common::load_mesh(&args.mesh, &args.limits, crate::common::Prepare::Turned)?;
    let grey = [0.18, 0.18, 0.18, 1.0];
    let options = Turntable {
        frames: args.frames,
        elevation: args.elevation,
        view: ViewOptions {
            size: args.size,
            supersample: 2,
            exposure: args.exposure,
            lit_background: if args.show_env { Background::Environment } else { Background::Color(grey) },
            ..ViewOptions::default()
        },
        ..Turntable::default()
    };
    let start = Instant::now();
    let bar = indicatif::ProgressBar::new(args.frames as u64).with_message("turntable");
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} [{elapsed}]").unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let frames = turntable(&mesh, &lighting, &options, &mut |done, _| {
        bar.set_position(done as u64);
        ControlFlow::Continue(())
    })
    .map_err(render_error)?;
    bar.finish_and_clear();
    if let Some(parent) = args.output.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    let columns = (frames.len() as f32).sqrt().ceil() as u32;
    contact_sheet(&frames, columns, grey).save(&args.output, Encoding::Srgb8).map_err(render_error)?;
    let gif = args.output.with_extension("gif");
    let bytes = encode_gif(&frames, 1000 / 12, grey).map_err(render_error)?;
    matany_mesh::files::write_atomic(&gif, &bytes).map_err(mesh_error)?;
    eprintln!("wrote {} and {} ({} frames, {:.2} s)", args.output.display(), gif.display(), frames.len(), start.elapsed().as_secs_f64());
    Ok(())
}
