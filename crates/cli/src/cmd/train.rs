//! `matany train`: trains the compact estimator or refiner on a `matany dataset` folder.

use std::path::PathBuf;

use anyhow::Result;
use matany_models::compact::Role;
use matany_train::train::{Phases, Timesteps, TrainOptions, train};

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
    /// Noise levels trained on: "all" (a sampler of many steps) or "final" (pure noise
    /// only: what one-step estimation runs, a plain regression of the maps).
    #[arg(long, default_value = "all", value_parser = ["all", "final"])]
    timesteps: String,
    /// Start from these weights when the output folder has no checkpoint (e.g.
    /// models/compact/estimator.safetensors); the optimizer starts fresh.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Draw each batch in turn instead of on a second thread while the previous step runs
    /// (the same batches either way).
    #[arg(long)]
    no_prefetch: bool,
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
        timesteps: if args.timesteps == "final" { Timesteps::Final } else { Timesteps::All },
        init: args.init,
        prefetch: !args.no_prefetch,
    };
    let bar = indicatif::ProgressBar::new(opts.steps as u64).with_message("training");
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} loss {prefix} [{elapsed} / ~{duration}]")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut sum = Phases::default();
    let mut steps = 0usize;
    train(&opts, &mut |r| {
        bar.set_position(r.step as u64);
        bar.set_prefix(format!("{:.4} ({:.2} s/step)", r.loss, r.seconds));
        let p = &r.phases;
        for (a, b) in [
            (&mut sum.data, p.data),
            (&mut sum.forward, p.forward),
            (&mut sum.render, p.render),
            (&mut sum.backward, p.backward),
            (&mut sum.optimizer, p.optimizer),
            (&mut sum.log, p.log),
        ] {
            *a += b;
        }
        steps += 1;
        true
    })
    .map_err(crate::common::dataset_error)?;
    bar.finish_and_clear();
    eprintln!("trained {} steps into {}", opts.steps, opts.out.display());
    if steps > 0 {
        let n = steps as f64;
        let total = sum.total() / n;
        eprintln!(
            "per step {:.3} s ({:.1} samples/s): data {:.3}, forward {:.3}, rendering loss {:.3}, backward {:.3}, optimizer {:.3}, log and checkpoints {:.3}",
            total,
            opts.batch as f64 / total.max(1e-9),
            sum.data / n,
            sum.forward / n,
            sum.render / n,
            sum.backward / n,
            sum.optimizer / n,
            sum.log / n
        );
    }
    Ok(())
}
