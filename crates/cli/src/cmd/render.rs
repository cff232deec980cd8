//! `matany render`: material, geometry and lit passes of a mesh from the reference views.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use matany_render::bvh::Bvh;
use matany_render::{Background, Encoding, Materials, Pass, ToneMap, ViewOptions, render_view};

use crate::common::{BadInput, LimitArgs, render_error};
use crate::lighting::{LightArgs, parse_views};

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum LinearFormat {
    /// 8-bit PNG (as the reference writes its passes).
    Png8,
    /// 16-bit PNG.
    Png16,
    /// 32-bit float OpenEXR.
    Exr,
}

#[derive(clap::Args)]
pub struct Args {
    /// The mesh (.obj, .gltf, .glb, .ply); it is normalized as the reference does.
    mesh: PathBuf,
    /// Views: objaverse10, default6, shapenet10, rig (the training cameras), or AZ,EL;AZ,EL…
    #[arg(long, default_value = "objaverse10")]
    views: String,
    /// Passes, comma-separated: albedo, rm, bump, normal, position, depth, mask, similarity, uv, lit.
    #[arg(long, default_value = "albedo,rm,bump,normal,position,lit")]
    passes: String,
    /// Output folder.
    #[arg(short, long)]
    output: PathBuf,
    /// Image size in pixels (square).
    #[arg(long, default_value_t = 512, value_parser = clap::value_parser!(u32).range(8..=8192))]
    size: u32,
    /// Supersampling per axis (2 = 4 samples per pixel).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=8))]
    supersample: u32,
    /// How data passes (everything but albedo and lit) are written.
    #[arg(long, value_enum, default_value = "png8")]
    linear: LinearFormat,
    /// Exposure of the lit pass in stops.
    #[arg(long, default_value_t = 0.0)]
    exposure: f32,
    /// View transform of the lit pass: filmic or standard.
    #[arg(long, default_value = "filmic")]
    tonemap: String,
    #[command(flatten)]
    lights: LightArgs,
    #[command(flatten)]
    limits: LimitArgs,
}

#[allow(clippy::print_stderr)]
pub fn run(args: Args) -> Result<()> {
    let bad = |m: String| anyhow::Error::new(BadInput(m));
    let passes: Vec<Pass> = args.passes.split(',').map(|p| Pass::parse(p).ok_or_else(|| bad(format!("unknown pass {p:?}")))).collect::<Result<_>>()?;
    let cameras = parse_views(&args.views)?;
    let tone_map = ToneMap::parse(&args.tonemap).ok_or_else(|| bad(format!("unknown tone map {:?}", args.tonemap)))?;
    let lighting = if passes.contains(&Pass::Lit) { args.lights.lighting(args.limits.limits().max_texture_pixels)? } else { Default::default() };

    let mesh = crate::common::load_mesh(&args.mesh, &args.limits, crate::common::Prepare::Turned)?;
    std::fs::create_dir_all(&args.output).with_context(|| format!("creating {}", args.output.display()))?;

    let start = Instant::now();
    let materials = Materials::new(&mesh);
    let bvh = (passes.contains(&Pass::Lit) && lighting.shadows && !lighting.lights.is_empty()).then(|| Bvh::new(&mesh.positions, &mesh.triangles));
    let options = ViewOptions {
        size: args.size,
        supersample: args.supersample,
        exposure: args.exposure,
        tone_map,
        lit_background: Background::Transparent,
        ..ViewOptions::default()
    };
    let bar = indicatif::ProgressBar::new(cameras.len() as u64).with_message("rendering views");
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} [{elapsed}]").unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    for (i, cam) in cameras.iter().enumerate() {
        let images = render_view(&mesh, &materials, cam, &passes, &lighting, bvh.as_ref(), &ViewOptions { seed: i as u32, ..options.clone() });
        for (pass, img) in images {
            let (encoding, ext) = match (pass.png_encoding(), args.linear) {
                (Encoding::Srgb8, _) => (Encoding::Srgb8, "png"),
                (_, LinearFormat::Png8) => (Encoding::Linear8, "png"),
                (_, LinearFormat::Png16) => (Encoding::Linear16, "png"),
                (_, LinearFormat::Exr) => (Encoding::Exr, "exr"),
            };
            let path = args.output.join(format!("{i:02}_{}.{ext}", pass.name()));
            img.save(&path, encoding).map_err(render_error)?;
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    eprintln!(
        "rendered {} views × {} passes at {}² in {:.2} s into {}",
        cameras.len(),
        passes.len(),
        args.size,
        start.elapsed().as_secs_f64(),
        args.output.display()
    );
    Ok(())
}
