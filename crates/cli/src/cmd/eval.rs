//! `matany eval`: per-map RMSE of the compact estimator (image space, split by input kind) and
//! refiner (UV space) on held-out data, beside the two baselines (the paper's Tables 2 and 3).

use std::path::PathBuf;

use anyhow::{Context, Result};
use matany_train::dataset::{DatasetOptions, write_dataset};
use matany_train::eval::{EvalOptions, evaluate_estimator, evaluate_refiner, markdown};

use crate::common::BadInput;

#[derive(clap::Args)]
pub struct Args {
    /// Held-out data written by `matany dataset` (objects and lighting kept out of training).
    #[arg(long, required_unless_present = "assets")]
    data: Option<PathBuf>,
    /// Evaluate on these meshes with ground-truth maps instead: they are rendered first, like
    /// `matany dataset --asset`, under --env.
    #[arg(long = "assets", num_args = 1..)]
    assets: Vec<PathBuf>,
    /// HDR environments for --assets (the built-in lighting set otherwise).
    #[arg(long = "env")]
    envs: Vec<PathBuf>,
    /// Training data, for the train-mean baseline (the held-out data's own means otherwise).
    #[arg(long)]
    train: Option<PathBuf>,
    /// "compact" or a folder with estimator.safetensors and refiner.safetensors.
    #[arg(long, default_value = "compact")]
    model: String,
    /// Denoising steps for every example; default as `paint`: 1 where a texture is estimated,
    /// 10 where materials come from the prompt (texture-less examples).
    #[arg(long)]
    steps: Option<usize>,
    /// Refiner denoising steps (as `paint`).
    #[arg(long, default_value_t = 4)]
    refine_steps: usize,
    /// At most this many views, spread evenly (0 = all).
    #[arg(long, default_value_t = 0)]
    views: usize,
    /// Examples per forward pass.
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// Seed of the sampling noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also write the rows as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[allow(clippy::print_stderr, clippy::print_stdout)]
pub fn run(args: Args) -> Result<()> {
    let models = crate::cmd::paint::compact_models(&args.model)?;
    let ((estimator, eid), (refiner, rid)) = (models.estimator, models.refiner);
    let prompt_model = models.prompt.map(|(m, id)| {
        eprintln!("texture-less examples: {id}");
        m
    });
    let staged;
    let data = match (&args.data, args.assets.is_empty()) {
        (Some(d), true) => d.clone(),
        (None, false) => {
            staged = tempfile::tempdir().context("creating a temporary folder")?;
            let envs = if args.envs.is_empty() { crate::common::default_environments() } else { args.envs.clone() };
            let opts = DatasetOptions { objects: 0, seed: args.seed, environments: envs, assets: args.assets.clone(), asset_repeats: 1, ..DatasetOptions::default() };
            eprintln!("rendering {} assets…", args.assets.len());
            write_dataset(staged.path(), &opts, &|_, _| true).map_err(|e| anyhow::Error::new(BadInput(e.to_string())))?;
            staged.path().to_path_buf()
        }
        _ => return Err(anyhow::Error::new(BadInput("give either --data or --assets".into()))),
    };
    let bad = |e: matany_train::dataset::DatasetError| anyhow::Error::new(BadInput(e.to_string()));
    use matany_models::compact::{ESTIMATION_STEPS, GENERATION_STEPS};
    let (steps, prompt_steps) = args.steps.map_or((ESTIMATION_STEPS, GENERATION_STEPS), |s| (s, s));
    let mut opts = EvalOptions { data, train: args.train.clone(), steps, prompt_steps, max_views: args.views, batch: args.batch, seed: args.seed };
    let bar = indicatif::ProgressBar::new(0).with_message("estimator views");
    let mut rows = evaluate_estimator(&estimator, prompt_model.as_ref(), &opts, &mut |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
        true
    })
    .map_err(bad)?;
    bar.finish_and_clear();
    opts.steps = args.refine_steps;
    opts.prompt_steps = args.refine_steps;
    let bar = indicatif::ProgressBar::new(0).with_message("refiner objects");
    rows.extend(
        evaluate_refiner(&refiner, &opts, &mut |done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
            true
        })
        .map_err(bad)?,
    );
    bar.finish_and_clear();
    println!("estimator: {eid}\nrefiner: {rid}\nRMSE on display-encoded values in [0, 1] (lower is better)\n");
    print!("{}", markdown(&rows));
    if let Some(path) = &args.json {
        let v = serde_json::json!({ "estimator": eid, "refiner": rid, "steps": steps, "prompt_steps": prompt_steps, "refine_steps": args.refine_steps, "seed": args.seed, "rows": rows });
        let tmp = path.with_extension("json.partial");
        std::fs::write(&tmp, serde_json::to_vec_pretty(&v)?).with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
