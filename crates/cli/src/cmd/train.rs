//! `matany train`: trains the compact estimator or refiner on a `matany dataset` folder.

use std::path::PathBuf;

use anyhow::Result;
use matany_models::compact::Role;
use matany_train::train::{TrainOptions, train};

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Which {
    /// The per-view material estimator.
    Estimator,
    /// The UV-space refiner.
    Refiner,
}

#[derive(clap::Args)]
pub struct Args {
    /// Which model.
    #[arg(value_enum)]
    which: Which,
    /// Dataset folder.
    #[arg(long)]
    data: PathBuf,
    /// Output folder (resumes from its checkpoint when present).
    #[arg(short, long)]
    output: PathBuf,
    /// Total steps.
    #[arg(long, default_value_t = 2000)]
    steps: usize,
    /// Batch size.
    #[arg(long, default_value_t = 6)]
    batch: usize,
    /// Learning rate.
    #[arg(long, default_value_t = 3e-4)]
    lr: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 50)]
    checkpoint_every: usize,
    /// Steps between sample images.
    #[arg(long, default_value_t = 200)]
    sample_every: usize,
    /// Train on random square crops of this size (0: whole images); default 64 for the
    /// refiner, whole images for the estimator.
    #[arg(long)]
    crop: Option<usize>,
}

#[allow(clippy::print_stderr)]
pub fn run(args: Args) -> Result<()> {
    let opts = TrainOptions {
        role: match args.which {
            Which::Estimator => Role::Estimator,
            Which::Refiner => Role::Refiner,
        },
        data: args.data,
        out: args.output,
        steps: args.steps,
        batch: args.batch.max(1),
        lr: args.lr,
        seed: args.seed,
        checkpoint_every: args.checkpoint_every,
        sample_every: args.sample_every,
        render_weight: 0.5,
        x0_weight: 1.0,
        crop: args.crop.unwrap_or(match args.which {
            Which::Estimator => 0,
            Which::Refiner => 64,
        }),
    };
    let bar = indicatif::ProgressBar::new(opts.steps as u64).with_message("training");
    bar.set_style(indicatif::ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} loss {prefix} [{elapsed} / ~{duration}]").unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()));
    train(&opts, &mut |r| {
        bar.set_position(r.step as u64);
        bar.set_prefix(format!("{:.4} ({:.1} s/step)", r.loss, r.seconds));
        true
    })
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    bar.finish_and_clear();
    eprintln!("trained {} steps into {}", opts.steps, opts.out.display());
    Ok(())
}
