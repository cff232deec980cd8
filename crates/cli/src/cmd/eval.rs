//! `matany eval`: per-map RMSE of the compact estimator (image space, split by input kind) and
//! refiner (UV space) on held-out data, beside the two baselines (the paper's Tables 2 and 3).

use std::path::PathBuf;

use anyhow::{Context, Result};
use matany_eval::heldout::{EvalOptions, evaluate_estimator, evaluate_refiner, markdown};
use matany_train::dataset::{DatasetOptions, write_dataset};

use crate::common::BadInput;

#[derive(clap::Args)]
pub struct Args {
    /// Held-out data written by `matany dataset` (objects and lighting kept out of training).
    #[arg(long, required_unless_present_any = ["assets", "paint"])]
    data: Option<PathBuf>,
    /// Evaluate on these meshes with ground-truth maps instead: they are rendered first, like
    /// `matany dataset --asset`, under --env.
    #[arg(long = "assets", num_args = 1..)]
    assets: Vec<PathBuf>,
    /// End to end on real meshes with ground-truth maps: each is turned into the inputs
    /// users have (--variants), painted as `matany paint` paints, and compared with its
    /// truth from the 10 reference views beside the constants baseline (the input as it is).
    #[arg(long = "paint", num_args = 1.., conflicts_with_all = ["data", "assets"])]
    paint: Vec<PathBuf>,
    /// Inputs made of each --paint asset: albedo-only (also albedo-prompt: the same, painted
    /// with the asset's prompt from --prompts), scan (light baked into the base
    /// colour on the asset's UVs), scan-traced (light the de-lighter does not model: every
    /// direction of the environment ray-cast, a sun with shadows, a colour cast, exposure
    /// ×0.5 to ×2; vertex-scan-traced: the same in vertex colours), vertex-scan and vertex-albedo (that scan's or the true
    /// base colour in vertex colours, no texture, as scanners export), texture-less (painted
    /// from the asset's prompt).
    #[arg(long, value_delimiter = ',', default_value = "albedo-only,scan")]
    variants: Vec<String>,
    /// Prompts for texture-less and albedo-prompt variants: a file of lines "NAME<TAB>PROMPT", NAME being the
    /// asset's folder name (default prompt: the folder name in words).
    #[arg(long)]
    prompts: Option<PathBuf>,
    /// Also write input / painted / ground-truth previews, one PNG per asset and variant.
    #[arg(long)]
    previews: Option<PathBuf>,
    /// Paint without the estimator's shrinkage toward its prior (its maps as they come).
    #[arg(long)]
    raw: bool,
    /// Fit the shrinkage toward a prior that minimises the error over the --paint assets
    /// (run with --raw) and write it here as JSON (the shrinkage.json of a model folder).
    #[arg(long)]
    fit_shrinkage: Option<PathBuf>,
    /// Output map size for --paint (as `paint --uv-size`).
    #[arg(long, default_value_t = 1024)]
    uv_size: u32,
    /// HDR environments for --assets, and the scans' light for --paint (the built-in
    /// lighting set otherwise).
    #[arg(long = "env")]
    envs: Vec<PathBuf>,
    /// The HDR environment the relit error of --paint is measured under (image-based light
    /// alone, the standard view transform); one the models and the scans' light never saw.
    /// Default: a built-in overcast sky with a low sun, used for nothing else.
    #[arg(long = "relit-env")]
    relit_env: Option<PathBuf>,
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
    #[command(flatten)]
    limits: crate::common::LimitArgs,
}

#[allow(clippy::print_stderr, clippy::print_stdout)]
pub fn run(args: Args) -> Result<()> {
    if !args.paint.is_empty() {
        return run_paint(&args);
    }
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
            let envs = args.envs.clone();
            let opts =
                DatasetOptions { objects: 0, seed: args.seed, environments: envs, assets: args.assets.clone(), asset_repeats: 1, ..DatasetOptions::default() };
            eprintln!("rendering {} assets…", args.assets.len());
            write_dataset(staged.path(), &opts, &|_, _| true).map_err(crate::common::dataset_error)?;
            staged.path().to_path_buf()
        }
        _ => return Err(anyhow::Error::new(BadInput("give either --data or --assets".into()))),
    };
    let bad = crate::common::dataset_error;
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

/// An asset's name in tables: its folder's name (assets ship one per folder), or the file
/// stem when it sits at the top of a path.
fn asset_name(path: &std::path::Path) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    path.parent().and_then(|p| p.file_name()).map(|s| s.to_string_lossy().into_owned()).filter(|s| !s.is_empty() && s != ".").unwrap_or(stem)
}

/// The --prompts file as (name, prompt) pairs.
fn read_prompts(path: &std::path::Path) -> Result<std::collections::HashMap<String, String>> {
    let text = std::fs::read_to_string(path).map_err(|e| anyhow::Error::new(BadInput(format!("{}: {e}", path.display()))))?;
    let mut out = std::collections::HashMap::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() || line.starts_with('#') {
            continue;
        }
        let (name, prompt) =
            line.split_once('\t').ok_or_else(|| anyhow::Error::new(BadInput(format!("{}:{}: expected NAME<TAB>PROMPT", path.display(), i + 1))))?;
        out.insert(name.trim().to_string(), prompt.trim().to_string());
    }
    Ok(out)
}

#[allow(clippy::print_stderr, clippy::print_stdout)]
fn run_paint(args: &Args) -> Result<()> {
    use matany_eval::fidelity::{Asset, FidelityOptions, Variant, evaluate_asset, markdown, side_by_side};
    let variants = args
        .variants
        .iter()
        .map(|v| {
            Variant::parse(v).ok_or_else(|| {
                anyhow::Error::new(BadInput(format!(
                    "--variants: unknown variant '{v}' (albedo-only, albedo-prompt, scan, vertex-scan, vertex-albedo, texture-less)"
                )))
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let prompts = match &args.prompts {
        Some(p) => read_prompts(p)?,
        None => Default::default(),
    };
    let environments: Vec<matany_render::env::Environment> = if args.envs.is_empty() {
        matany_render::preview::builtin_environments().map_err(|e| anyhow::anyhow!("{e}"))?.into_iter().map(|e| e.environment).collect()
    } else {
        args.envs
            .iter()
            .map(|p| -> Result<_> {
                let map = matany_render::env::EquirectMap::open(p, matany_mesh::Limits::default().max_texture_pixels).map_err(crate::common::render_error)?;
                Ok(matany_render::env::Environment::from_map(map, 1.0))
            })
            .collect::<Result<_>>()?
    };
    let mut models = crate::cmd::paint::compact_models(&args.model)?;
    if args.raw {
        models.shrinkage = matany_pipeline::Shrinkage::NONE;
    }
    let (estimator, (r, rid)) = models.paint_estimator().map_err(crate::common::pipeline_error)?;
    let refiner = matany_pipeline::CompactRefiner::new(r, rid).map_err(crate::common::pipeline_error)?;
    let paint =
        matany_pipeline::PaintOptions { uv_size: args.uv_size, seed: args.seed, steps: args.steps, refine_steps: args.refine_steps, ..Default::default() };
    let relit = match &args.relit_env {
        Some(p) => {
            let map = matany_render::env::EquirectMap::open(p, matany_mesh::Limits::default().max_texture_pixels).map_err(crate::common::render_error)?;
            matany_render::env::Environment::from_map(map, 1.0)
        }
        None => matany_eval::fidelity::relit_environment().map_err(|e| anyhow::anyhow!("{e}"))?,
    };
    let opts = FidelityOptions {
        views: matany_render::ViewSet::Objaverse10.views(),
        size: 256,
        paint,
        environments: environments.clone(),
        variants,
        seed: args.seed,
        relit: Some(relit),
    };
    if let Some(dir) = &args.previews {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut outcomes = Vec::new();
    for path in &args.paint {
        let mesh = crate::common::load_mesh(path, &args.limits, crate::common::Prepare::Normalized)?;
        let name = asset_name(path);
        let prompt = prompts.get(&name).cloned().unwrap_or_else(|| name.replace(['_', '-'], " "));
        eprintln!("painting {name}…");
        let asset = Asset { name: name.clone(), mesh, prompt };
        let mut preview_err = None;
        let mut on_painted = |variant: Variant, meshes: &matany_eval::fidelity::Compared<'_>| {
            let Some(dir) = &args.previews else { return };
            let file = dir.join(format!("{name}-{}.png", variant.name()));
            let r = side_by_side(meshes, &environments[0], 3, 160)
                .map_err(|e| anyhow::anyhow!("{e}"))
                .and_then(|img| img.save(&file, matany_render::Encoding::Srgb8).map_err(|e| anyhow::anyhow!("{}: {e}", file.display())));
            if let Err(e) = r {
                preview_err = Some(e);
            }
        };
        let got = evaluate_asset(&asset, &estimator, Some(&refiner), &opts, &mut on_painted).map_err(crate::common::fidelity_error)?;
        if let Some(e) = preview_err {
            return Err(e);
        }
        outcomes.extend(got);
    }
    println!(
        "estimator: {}\nRMSE over covered pixels of the 10 reference views at 256², display-encoded values in [0, 1] (lower is better)\n",
        matany_pipeline::MaterialEstimator::id(&estimator)
    );
    print!("{}", markdown(&outcomes));
    let by_material = matany_eval::fidelity::material_markdown(&outcomes);
    if !by_material.is_empty() {
        print!("\nTexture-less: each library material against the truth under it\n\n{by_material}");
    }
    if let Some(path) = &args.fit_shrinkage {
        let fitted = matany_eval::fidelity::fit_shrinkage(&outcomes);
        let v = serde_json::to_vec_pretty(&fitted)?;
        matany_mesh::files::write_atomic(path, &v).with_context(|| format!("writing {}", path.display()))?;
        println!("\nfitted shrinkage: {fitted:?}");
    }
    if let Some(path) = &args.json {
        let v = serde_json::json!({ "estimator": matany_pipeline::MaterialEstimator::id(&estimator), "seed": args.seed, "outcomes": outcomes });
        matany_mesh::files::write_atomic(path, &serde_json::to_vec_pretty(&v)?).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
