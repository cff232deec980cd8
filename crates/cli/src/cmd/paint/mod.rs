//! `matany paint`: the full pipeline — PBR maps for a mesh, written as a folder with a GLB,
//! the maps, a relit preview and a report.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result};
use candle_core::DType;
use matany_models::compact::{CompactModel, Role};
use matany_pipeline::output::{OutputLock, check_output_dir, write_outputs};
use matany_pipeline::{
    CoarseTexturer, CompactEstimator, CompactRefiner, DepthControlTexturer, InputKind, LatentEstimator, LatentRefiner, MaterialEstimator, PaintOptions,
    Painted, PipelineError, Preset, Progress, UvRefiner, paint,
};
use matany_render::ViewSet;
use matany_render::camera::View;
use matany_render::preview::{PreviewEnvironment, builtin_environments, preview_sheet};

use crate::common::{BadInput, LimitArgs, pipeline_error};

mod models;

use models::*;
pub use models::{compact_models, released_estimate};

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum KindArg {
    /// Detect from the textures.
    Auto,
    /// No texture: materials from the prompt.
    Textureless,
    /// An albedo texture without lighting.
    Albedo,
    /// Real baked lighting (scans).
    Scanned,
    /// Generated, possibly inconsistent lighting.
    Generated,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum DTypeArg {
    F32,
    F16,
    Bf16,
}

impl DTypeArg {
    fn dtype(self) -> DType {
        match self {
            DTypeArg::F32 => DType::F32,
            DTypeArg::F16 => DType::F16,
            DTypeArg::Bf16 => DType::BF16,
        }
    }
}

/// `--device`: cpu, cuda, cuda:N or metal.
fn parse_device(s: &str) -> Result<candle_core::Device> {
    let bad = |m: String| anyhow::Error::new(BadInput(format!("--device {s}: {m}")));
    let ordinal = |rest: Option<&str>| -> Result<usize> { rest.map_or(Ok(0), |n| n.parse().map_err(|_| bad("the device number is not an integer".into()))) };
    let (name, rest) = s.split_once(':').map_or((s, None), |(a, b)| (a, Some(b)));
    match name {
        "cpu" if rest.is_none() => Ok(candle_core::Device::Cpu),
        "cuda" => candle_core::Device::new_cuda(ordinal(rest)?).map_err(|e| bad(e.to_string())),
        "metal" => candle_core::Device::new_metal(ordinal(rest)?).map_err(|e| bad(e.to_string())),
        _ => Err(bad("expected cpu, cuda, cuda:N or metal".into())),
    }
}

#[derive(clap::Args)]
pub struct Args {
    /// The mesh (.obj, .gltf, .glb, .ply).
    mesh: PathBuf,
    /// Output folder (model.glb, albedo/roughness/metallic/bump/rm PNGs, preview.png, report.json).
    #[arg(short, long)]
    output: PathBuf,
    /// What the object is made of, e.g. "a wooden barrel with rusty iron bands".
    #[arg(long, default_value = "")]
    prompt: String,
    /// What the input carries.
    #[arg(long, value_enum, default_value = "auto")]
    input_kind: KindArg,
    /// "compact" (built in); a folder holding estimator.safetensors and refiner.safetensors
    /// from `matany train`; or the released estimator: a diffusers folder or a Hugging Face
    /// id such as xanderhuang/material_estimator, read offline from the local cache.
    #[arg(long, default_value = "compact")]
    model: String,
    /// The UV refiner: "auto" (the compact one with compact models; for the released
    /// estimator, the matching material_refiner when it is downloaded), "none", "compact",
    /// or a diffusers folder / Hugging Face id.
    #[arg(long, default_value = "auto")]
    refiner: String,
    /// The coarse texture of texture-less meshes (the reference's Text2Tex stage): an SD-1.5
    /// diffusers folder or Hugging Face id; "auto" uses stable-diffusion-v1-5 from the local
    /// cache when the estimator is the released one and it is downloaded, "none" never.
    #[arg(long, default_value = "auto")]
    texture_model: String,
    /// The depth ControlNet for --texture-model (a diffusers ControlNetModel folder or id).
    #[arg(long, default_value = "lllyasviel/sd-controlnet-depth")]
    controlnet: String,
    /// Where the released weights and the coarse texture run: "cpu", "cuda", "cuda:N" or
    /// "metal" (accelerators need a build with `--features cuda` or `metal`).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Precision of the released weights: f32, f16 (half the memory: the SD-2.1-size
    /// estimator at 768² fits 12 GB of accelerator memory, BENCHMARKS.md) or bf16.
    #[arg(long, value_enum, default_value = "f32")]
    dtype: DTypeArg,
    /// View size for the released estimator (the reference renders 768²; smaller is faster).
    #[arg(long, value_parser = clap::value_parser!(u32).range(16..=2048))]
    view_size: Option<u32>,
    /// How the released weights run: "reference" (the default with them: the reference
    /// implementation's settings — 10 views, 50 estimator steps, the refiner at 1024² with
    /// 50 steps, docs/models.md → Released weights) or "fast" (6 views, 10 steps, the refiner at 256²
    /// with 4 steps, filling only unseen texels). The compact models keep their own settings.
    #[arg(long, value_parser = ["reference", "fast"])]
    preset: Option<String>,
    /// Views: 6, 10 (the reference's sets) or a list of azimuth:elevation pairs in degrees,
    /// e.g. "0:0,90:0,180:0,270:0,0:90,0:-90". Default: the preset's with the released
    /// weights, 6 with the compact models.
    #[arg(long)]
    views: Option<String>,
    /// Size of the output maps in texels.
    #[arg(long, default_value_t = 1024, value_parser = clap::value_parser!(u32).range(64..=8192))]
    uv_size: u32,
    /// Denoising steps per view. Default: for the compact estimator 1 when a texture is
    /// estimated (its x₀ prediction, the least-error estimate) and 10 when materials come
    /// from the prompt; for the released estimator and the coarse texture the preset's (50
    /// and 50 for reference, 10 and 20 for fast).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1000))]
    steps: Option<u64>,
    /// Size the UV refiner works at (0 turns refinement off). Default: the preset's with the
    /// released weights (1024 reference, 256 fast), 256 with the compact models.
    #[arg(long)]
    refine_size: Option<u32>,
    /// Denoising steps of the refiner. Default: the preset's with the released weights (50
    /// reference, 4 fast), 4 with the compact models.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1000))]
    refine_steps: Option<u64>,
    /// Seed of every random choice (same seed, same files).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// How texture-less meshes are painted when no --texture-model is used: "procedural"
    /// (materials from the built-in library by the prompt and the mesh's parts) or
    /// "estimator" (the compact estimator's prompt mode, view by view).
    #[arg(long, default_value = "procedural", value_parser = ["procedural", "estimator"])]
    texture_less: String,
    /// Give part PART (a material slot's name, or part1, part2, … as the report lists them)
    /// the library material MATERIAL, overriding the prompt's rules (repeatable).
    #[arg(long = "part-material", value_name = "PART=MATERIAL")]
    part_materials: Vec<String>,
    /// HDR environments for the preview (repeatable); default: three built-in ones.
    #[arg(long = "env")]
    envs: Vec<PathBuf>,
    /// Fetch hub models (--model, its refiner, --texture-model, --controlnet) that the local
    /// cache lacks, as `matany download` does (their configs and safetensors weights only);
    /// without it nothing touches the network.
    #[arg(long)]
    download: bool,
    /// Write model.glb as one node holding one mesh, instead of the input's node hierarchy,
    /// node and mesh names and transforms.
    #[arg(long)]
    single_mesh: bool,
    /// How progress is shown: bars on the terminal, or `json`: one JSON object per line on
    /// standard output (stage, done, total, elapsed seconds; a last line on success or
    /// failure), for programs that run matany, such as the Blender add-on (docs/usage.md).
    #[arg(long, value_enum, default_value_t = ProgressArg::Bars)]
    progress: ProgressArg,
    #[command(flatten)]
    limits: LimitArgs,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum ProgressArg {
    /// Bars on the terminal (standard error).
    Bars,
    /// One JSON object per line on standard output.
    Json,
}

fn parse_views(s: &str) -> Result<Vec<View>> {
    if let Some(set) = ViewSet::parse(s) {
        return Ok(set.views());
    }
    s.split(',')
        .map(|pair| {
            let (a, e) = pair.split_once(':').ok_or_else(|| anyhow::Error::new(BadInput(format!("--views: '{pair}' is not azimuth:elevation"))))?;
            let parse = |v: &str| v.trim().parse::<f32>().ok().filter(|x| x.is_finite());
            match (parse(a), parse(e)) {
                (Some(azim), Some(elev)) if (-90.0..=90.0).contains(&elev) => Ok(View { azim, elev }),
                _ => Err(anyhow::Error::new(BadInput(format!("--views: '{pair}' needs numbers, elevation within ±90°")))),
            }
        })
        .collect()
}

/// Progress bars per stage (none when quiet), or JSON lines; a signal sets the flag the
/// pipeline polls.
struct Bars {
    bar: Option<indicatif::ProgressBar>,
    stop: Arc<AtomicBool>,
    quiet: bool,
    /// JSON lines on standard output instead of bars, timed from this instant.
    json: Option<Instant>,
    /// The stage being run and its steps, for the JSON lines.
    stage: (String, usize),
}

impl Bars {
    fn new(stop: Arc<AtomicBool>, quiet: bool, json: bool) -> Bars {
        Bars { bar: None, stop, quiet, json: json.then(Instant::now), stage: (String::new(), 0) }
    }

    fn emit(&self, line: serde_json::Value) {
        if let Some(t0) = self.json {
            emit_json(t0, line);
        }
    }
}

/// One line of the JSON progress stream, timed from `t0` (a reader that has gone is not an
/// error here: the run goes on and its outputs are written).
fn emit_json(t0: Instant, mut line: serde_json::Value) {
    line["elapsed"] = serde_json::json!((t0.elapsed().as_secs_f64() * 1000.0).round() / 1000.0);
    let _ = crate::common::print_out(&format!("{line}\n"));
}

impl Progress for Bars {
    fn stage(&mut self, name: &str, total: usize) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
        self.stage = (name.to_string(), total);
        if self.json.is_some() {
            self.emit(serde_json::json!({ "event": "stage", "stage": name, "done": 0, "total": total }));
            return;
        }
        if self.quiet {
            return;
        }
        let bar = if total > 0 {
            let b = indicatif::ProgressBar::new(total as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template("{msg:14} {bar:30} {pos}/{len} [{elapsed}]")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b
        } else {
            let b = indicatif::ProgressBar::new_spinner();
            b.enable_steady_tick(std::time::Duration::from_millis(120));
            b
        };
        bar.set_message(name.to_string());
        self.bar = Some(bar);
    }

    fn advance(&mut self, done: usize) {
        if let Some(b) = &self.bar {
            b.set_position(done as u64);
        }
        self.emit(serde_json::json!({ "event": "progress", "stage": self.stage.0, "done": done, "total": self.stage.1 }));
    }

    fn cancelled(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
}

#[allow(clippy::print_stderr)]
pub fn run(args: Args) -> Result<()> {
    let json = (args.progress == ProgressArg::Json).then(Instant::now);
    let result = run_with(args, crate::common::stop_on_signals(), false);
    // The stream's last line on failure: the exit code and the message the terminal gets.
    if let (Some(t0), Err(e)) = (json, &result) {
        let (code, message) = crate::common::outcome(e);
        emit_json(t0, serde_json::json!({ "event": "error", "exit_code": code, "message": message }));
    }
    result
}

/// What a run paints with, set up from its arguments (the report records all of it).
struct Setup {
    mesh: matany_mesh::Mesh,
    environments: Vec<PreviewEnvironment>,
    models: Models,
    /// The coarse texturer, for a texture-less mesh.
    texturer: Option<DepthControlTexturer>,
    options: PaintOptions,
    /// The released weights' preset (none with the compact models).
    preset: Option<Preset>,
}

/// The mesh, normalized as the pipeline expects, after its load warnings.
fn load_mesh(args: &Args) -> Result<matany_mesh::Mesh> {
    crate::common::load_mesh(&args.mesh, &args.limits, crate::common::Prepare::Normalized)
}

/// The preview's environments: the `--env` files, else the built-in ones.
fn preview_environments(args: &Args) -> Result<Vec<PreviewEnvironment>> {
    if args.envs.is_empty() {
        return builtin_environments().map_err(crate::common::render_error);
    }
    args.envs
        .iter()
        .map(|p| -> Result<PreviewEnvironment> {
            let map = matany_render::env::EquirectMap::open(p, args.limits.limits().max_texture_pixels).map_err(crate::common::render_error)?;
            Ok(PreviewEnvironment { name: p.display().to_string(), environment: matany_render::env::Environment::from_map(map, 1.0) })
        })
        .collect()
}

/// `--part-material PART=MATERIAL` pairs, trimmed.
fn part_materials(specs: &[String]) -> Result<Vec<(String, String)>> {
    specs
        .iter()
        .map(|pm| {
            pm.split_once('=')
                .map(|(a, b)| (a.trim().to_string(), b.trim().to_string()))
                .filter(|(a, b)| !a.is_empty() && !b.is_empty())
                .ok_or_else(|| anyhow::Error::new(BadInput(format!("--part-material {pm}: expected PART=MATERIAL"))))
        })
        .collect()
}

/// The paint settings: the preset's (released weights only), then whatever the arguments
/// set explicitly on top. Returns them with the preset.
fn paint_options(args: &Args, views: Option<Vec<View>>, released: bool) -> Result<(PaintOptions, Option<Preset>)> {
    let options = PaintOptions {
        prompt: args.prompt.clone(),
        kind: match args.input_kind {
            KindArg::Auto => None,
            KindArg::Textureless => Some(InputKind::TextureLess),
            KindArg::Albedo => Some(InputKind::Albedo),
            KindArg::Scanned => Some(InputKind::Scanned),
            KindArg::Generated => Some(InputKind::Generated),
        },
        uv_size: args.uv_size,
        steps: args.steps.map(|s| s as usize),
        seed: args.seed,
        texture_less: if args.texture_less == "estimator" { matany_pipeline::TextureLess::Estimator } else { matany_pipeline::TextureLess::Procedural },
        part_materials: part_materials(&args.part_materials)?,
        ..PaintOptions::default()
    };
    let preset = match (args.preset.as_deref().and_then(Preset::parse), released) {
        (Some(_), false) => {
            return Err(anyhow::Error::new(BadInput("--preset sets how the released weights run; the compact models keep their own measured settings".into())));
        }
        (p, true) => Some(p.unwrap_or(Preset::Reference)),
        (None, false) => None,
    };
    let mut options = match preset {
        Some(p) => options.released(p),
        None => options,
    };
    if let Some(v) = views {
        options.views = v;
    }
    if let Some(r) = args.refine_size {
        options.refine_size = r;
    }
    if let Some(r) = args.refine_steps {
        options.refine_steps = r as usize;
    }
    Ok((options, preset))
}

/// Loads the mesh, the preview environments and the models, and settles the options; the
/// order is that of the errors a user sees first.
fn set_up(args: &Args, quiet: bool) -> Result<Setup> {
    let views = args.views.as_deref().map(parse_views).transpose()?;
    let mesh = load_mesh(args)?;
    let environments = preview_environments(args)?;
    let device = parse_device(&args.device)?;
    let finder = Finder { download: args.download, quiet };
    let released = !(args.model == "compact" || Path::new(&args.model).join("estimator.safetensors").is_file());
    let (options, preset) = paint_options(args, views, released)?;
    check_memory(args, &mesh, &options)?;
    let models = load_models(&args.model, &args.refiner, args.view_size, args.dtype.dtype(), &device, finder)?;
    // The coarse texturer is large: loaded only when the mesh will be painted as texture-less.
    let textureless = options.kind.map_or_else(|| matany_pipeline::is_texture_less(&mesh), |k| k == InputKind::TextureLess);
    let texturer = if textureless { load_texturer(&args.texture_model, &args.controlnet, released, quiet, args.dtype.dtype(), &device, finder)? } else { None };
    let setup = Setup { mesh, environments, models, texturer, options, preset };
    if released && !quiet {
        note_released_estimate(args, &setup);
    }
    Ok(setup)
}

/// Refuses a run whose estimated memory is above `--max-memory` before any of it starts.
fn check_memory(args: &Args, mesh: &matany_mesh::Mesh, options: &PaintOptions) -> Result<()> {
    let estimate = matany_pipeline::budget::paint_memory(mesh, options);
    let limit = args.limits.limits().max_memory_bytes;
    if estimate.total() > limit {
        return Err(anyhow::Error::new(BadInput(format!(
            "{}: painting it needs {estimate}, above the memory limit of {:.1} GiB (raise it with --max-memory, or paint smaller textures or a smaller --uv-size)",
            args.mesh.display(),
            limit as f64 / (1u64 << 30) as f64
        ))));
    }
    Ok(())
}

/// The released weights take minutes to hours on a CPU: say roughly how long first.
#[allow(clippy::print_stderr)]
fn note_released_estimate(args: &Args, setup: &Setup) {
    let (options, preset) = (&setup.options, setup.preset);
    let steps = options.steps.unwrap_or(preset.map_or(10, |p| p.estimator_steps()));
    let coarse = setup.texturer.as_ref().map(|_| options.coarse_steps());
    let update = coarse.is_some() && preset == Some(Preset::Reference);
    let e = released_estimate(
        setup.models.estimator.view_size(),
        options.views.len(),
        steps,
        setup.models.refiner.as_ref().map(|_| (options.refine_size, options.refine_steps)),
        coarse,
        update,
    );
    if args.device == "cpu" {
        eprintln!("{e}");
    }
}

/// Runs the pipeline; its complaints about the input are the user's (exit 2).
fn paint_mesh(args: &Args, setup: &Setup, bars: &mut Bars) -> Result<Painted> {
    let models = &setup.models;
    paint(&setup.mesh, models.estimator.as_ref(), models.refiner.as_deref(), setup.texturer.as_ref().map(|t| t as &dyn CoarseTexturer), &setup.options, bars)
        .map_err(|e| match e {
            PipelineError::Invalid(m) => anyhow::Error::new(BadInput(format!("{}: {m}", args.mesh.display()))),
            other => pipeline_error(other),
        })
}

/// What the pipeline found and chose, for the person at the terminal.
#[allow(clippy::print_stderr)]
fn print_findings(painted: &Painted) {
    eprintln!("input kind: {} — {}", painted.detection.kind.name(), painted.detection.reason);
    if let Some(f) = &painted.delit {
        let key = f.toward_key.map_or("no key light".to_string(), |l| {
            format!("key light toward ({:.2}, {:.2}, {:.2}), {:.0} % of the light", l[0], l[1], l[2], 100.0 * f.key_share)
        });
        eprintln!("de-lit the scan: {key}; the fitted light explains {:.0} % of its brightness variance", 100.0 * f.r2);
    }
    if let Some(p) = &painted.procedural {
        for n in &p.notes {
            eprintln!("note: {n}");
        }
        eprintln!("parts ({}):", p.segmentation);
        for a in &p.assignments {
            eprintln!("  {:<12} {:>6} triangles, {:>4.1} % of the surface → {} ({})", a.part, a.triangles, 100.0 * a.area_share, a.material, a.reason);
        }
    }
    if let Some(m) = &painted.materials {
        eprintln!("parts ({}):", m.segmentation);
        for p in &m.parts {
            let class = p.material.as_deref().unwrap_or("constants");
            let bare = p.bare_metal_share.map_or(String::new(), |s| format!(" on the {:.0} % whose albedo can be bare metal", 100.0 * s));
            eprintln!(
                "  {:<12} {:>6} triangles, {:>4.1} % of the surface → {class}: roughness {:.2}, metallic {:.2}{bare} ({})",
                p.part,
                p.triangles,
                100.0 * p.area_share,
                p.roughness,
                p.metallic,
                p.reason
            );
        }
    }
    if painted.turned_inside_out > 0 {
        eprintln!("turned {} open piece(s) wound inside out (their normals faced the object's inside)", painted.turned_inside_out);
    }
    if let Some(r) = &painted.unwrapped {
        eprintln!("unwrapped UVs: {r}");
    }
    if let Some(r) = &painted.retiled {
        eprintln!("UVs kept: {} of {} charts moved by whole tiles into [0, 1]", r.moved, r.charts);
    }
}

/// The relit preview sheet, with the seconds it took.
fn render_preview(painted: &Painted, environments: &[PreviewEnvironment], bars: &mut Bars) -> Result<(matany_render::Image, f64)> {
    bars.stage("preview", 0);
    let t = Instant::now();
    let preview = preview_sheet(&painted.mesh, environments, 4, 192).map_err(crate::common::render_error)?;
    let preview_s = t.elapsed().as_secs_f64();
    if let Some(b) = bars.bar.take() {
        b.finish_and_clear();
    }
    Ok((preview, preview_s))
}

/// report.json: what went in, what the pipeline decided, and where the time went.
fn report_json(args: &Args, setup: &Setup, painted: &Painted, timings: serde_json::Map<String, serde_json::Value>) -> serde_json::Value {
    let Setup { mesh, environments, models, texturer, options, .. } = setup;
    let (estimator, refiner) = (&models.estimator, &models.refiner);
    serde_json::json!({
        "matany": env!("CARGO_PKG_VERSION"),
        "input": args.mesh.display().to_string(),
        "triangles": mesh.triangle_count(),
        "nodes": if args.single_mesh { 1 } else { painted.mesh.nodes.len() },
        "input_kind": painted.detection.kind,
        "input_kind_reason": painted.detection.reason,
        "lighting_r2": painted.detection.lighting_r2,
        "directional_r2": painted.detection.directional_r2,
        "delit": painted.delit,
        "shrinkage": painted.shrinkage,
        "procedural": painted.procedural,
        "part_materials": painted.materials,
        "unwrapped": painted.unwrapped,
        "retiled_charts": painted.retiled.map(|r| r.moved),
        "prompt": args.prompt,
        "model": models.name,
        "estimator": estimator.id(),
        "refiner": refiner.as_ref().map(|r| r.id()),
        "coarse_texture": texturer.as_ref().map(|t| t.id()),
        "device": args.device,
        "dtype": format!("{:?}", args.dtype).to_lowercase(),
        "seed": args.seed,
        "preset": options.preset,
        "estimator_sampler": estimator.sampler(),
        "refiner_sampler": refiner.as_ref().and_then(|r| r.sampler()),
        "fallbacks": painted.fallbacks,
        "turned_inside_out": painted.turned_inside_out,
        "steps": painted.steps,
        "coarse_steps": texturer.as_ref().map(|_| options.coarse_steps()),
        "refine_steps": options.refine_steps,
        "refine_size": options.refine_size,
        "uv_size": args.uv_size,
        "view_size": estimator.view_size(),
        "views": painted.views,
        "unseen_texels": painted.unseen_texels,
        "preview_environments": environments.iter().map(|e| e.name.clone()).collect::<Vec<_>>(),
        "seconds": timings,
        "peak_memory_bytes": matany_pipeline::peak_memory(),
    })
}

/// Paints as `run` does, stopping when `stop` is set; `quiet` drops bars and notes (batch
/// runs many at once).
#[allow(clippy::print_stderr)]
pub fn run_with(args: Args, stop: Arc<AtomicBool>, quiet: bool) -> Result<()> {
    let start = Instant::now();
    // A -o that cannot be an output folder is known before any work.
    check_output_dir(&args.output).map_err(pipeline_error)?;
    // One run per output folder: a second one into the same -o is refused, not raced.
    let _claim = OutputLock::claim(&args.output).map_err(pipeline_error)?;
    let mut bars = Bars::new(stop.clone(), quiet, args.progress == ProgressArg::Json);
    bars.emit(serde_json::json!({ "event": "stage", "stage": "load", "done": 0, "total": 0 }));
    let setup = set_up(&args, quiet)?;
    let painted = paint_mesh(&args, &setup, &mut bars)?;
    if !quiet {
        print_findings(&painted);
    }
    let (preview, preview_s) = render_preview(&painted, &setup.environments, &mut bars)?;
    if stop.load(Ordering::Relaxed) {
        return Err(crate::common::interrupted());
    }
    let mut timings: serde_json::Map<String, serde_json::Value> = painted.timings.iter().map(|(k, v)| (k.clone(), serde_json::json!(v))).collect();
    timings.insert("preview".into(), serde_json::json!(preview_s));
    timings.insert("total".into(), serde_json::json!(start.elapsed().as_secs_f64()));
    let report = report_json(&args, &setup, &painted, timings);
    if stop.load(Ordering::Relaxed) {
        return Err(crate::common::interrupted());
    }
    let export = matany_formats::export::ExportOptions { hierarchy: !args.single_mesh, ..Default::default() };
    bars.stage("write", 0);
    let files = write_outputs(&painted, &args.output, &preview, &report, &export).map_err(pipeline_error)?;
    bars.emit(serde_json::json!({ "event": "done", "output": args.output, "files": files, "report": args.output.join("report.json") }));
    if !quiet {
        eprintln!("wrote {} files into {} in {:.1} s", files.len(), args.output.display(), start.elapsed().as_secs_f64());
    }
    Ok(())
}
