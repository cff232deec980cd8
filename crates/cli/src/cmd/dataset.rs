//! `matany dataset`: synthetic Material3D-style training data.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use matany_train::dataset::{DatasetOptions, write_dataset};

#[derive(clap::Args)]
pub struct Args {
    /// Output folder.
    #[arg(short, long)]
    output: PathBuf,
    /// Number of objects.
    #[arg(long, default_value_t = 100)]
    objects: usize,
    /// Seed of every random choice (same seed, same bytes).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// View image size.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(16..=1024))]
    view_size: u32,
    /// UV map size for the refiner samples.
    #[arg(long, default_value_t = 128, value_parser = clap::value_parser!(u32).range(16..=2048))]
    uv_size: u32,
    /// Objects per shard.
    #[arg(long, default_value_t = 25)]
    shard_objects: usize,
    /// HDR environment maps to light with (repeatable); default: three built-in ones (a
    /// studio, a sky with a sun, a sunset).
    #[arg(long = "env")]
    envs: Vec<PathBuf>,
    /// Real textured assets to include with their own maps as ground truth (repeatable).
    #[arg(long = "asset")]
    assets: Vec<PathBuf>,
    /// Random rotations per asset.
    #[arg(long, default_value_t = 4)]
    asset_repeats: usize,
    /// How often each input kind is drawn, e.g. "light-less=0.55,de-lit=0.15,realistic=0.15,
    /// unrealistic=0.1,texture-less=0.05" (kinds not named: never). Default: the paper's mix.
    #[arg(long)]
    mix: Option<String>,
    /// Hue (turns) and value jitter of the assets' albedo per repeat, e.g. 0.05.
    #[arg(long, default_value_t = 0.0)]
    albedo_jitter: f32,
}

pub fn run(args: Args) -> Result<()> {
    run_with(args, &std::sync::atomic::AtomicBool::new(false), false)
}

/// Writes the dataset as `run` does, stopping when `stop` is set; `quiet` drops the bar.
#[allow(clippy::print_stderr)]
pub fn run_with(args: Args, stop: &std::sync::atomic::AtomicBool, quiet: bool) -> Result<()> {
    let envs = args.envs;
    let mix = match &args.mix {
        Some(m) => matany_train::dataset::KindMix::parse(m).map_err(|e| anyhow::Error::new(crate::common::BadInput(format!("--mix: {e}"))))?,
        None => Default::default(),
    };
    let opts = DatasetOptions {
        objects: args.objects,
        seed: args.seed,
        view_size: args.view_size,
        uv_size: args.uv_size,
        shard_objects: args.shard_objects.max(1),
        environments: envs,
        assets: args.assets,
        asset_repeats: args.asset_repeats,
        mix,
        albedo_jitter: args.albedo_jitter.clamp(0.0, 0.5),
    };
    let bar = if quiet { indicatif::ProgressBar::hidden() } else { indicatif::ProgressBar::new(args.objects as u64).with_message("objects") };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} [{elapsed} / ~{duration}]")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let start = Instant::now();
    write_dataset(&args.output, &opts, &|done, _| {
        bar.set_position(done as u64);
        !stop.load(std::sync::atomic::Ordering::Relaxed)
    })
    .map_err(crate::common::dataset_error)?;
    bar.finish_and_clear();
    if !quiet {
        eprintln!("wrote {} objects × 10 views into {} in {:.1} s", args.objects, args.output.display(), start.elapsed().as_secs_f64());
    }
    Ok(())
}
