//! `matany train`: the paper's recipe at laptop scale — v-prediction, an L2 loss on each
//! predicted map, and a rendering loss (predicted maps shaded by a differentiable GGX under a
//! random light, compared with the ground truth shaded the same way) — with AdamW,
//! checkpoints that resume exactly (weights, optimizer moments, step, RNG), a loss log, and a
//! PNG of sample predictions every N steps.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;

use crate::dataset::DatasetError;
use crate::noise::Rng;
use matany_models::compact::{CompactModel, Role};

/// Settings for [`train`].
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Which model.
    pub role: Role,
    /// Dataset folder (from `matany dataset`).
    pub data: PathBuf,
    /// Output folder: `model.safetensors`, `checkpoint.safetensors`, `state.json`, `loss.csv`,
    /// `samples-NNNNNN.png`.
    pub out: PathBuf,
    /// Total optimizer steps.
    pub steps: usize,
    /// Samples per step.
    pub batch: usize,
    /// AdamW learning rate.
    pub lr: f64,
    /// Seed of batch order, timesteps and noise.
    pub seed: u64,
    /// Steps between checkpoints.
    pub checkpoint_every: usize,
    /// Steps between sample images (0: never).
    pub sample_every: usize,
    /// Weight of the rendering loss.
    pub render_weight: f64,
    /// Weight of the x₀ L2 loss.
    pub x0_weight: f64,
    /// Train on random square crops of this size (0: whole images). The U-Net is fully
    /// convolutional apart from its low-resolution attention, so the refiner learns from
    /// 64² crops of its 128² maps at a quarter of the cost and still runs on whole maps.
    pub crop: usize,
    /// Which noise levels to train on.
    pub timesteps: Timesteps,
    /// Weights to start from when the output folder has no checkpoint (a model file such as
    /// models/compact/estimator.safetensors; the optimizer starts fresh).
    pub init: Option<PathBuf>,
    /// Draw the next step's batch on another thread while this step runs (the same bytes
    /// as drawing it in turn).
    pub prefetch: bool,
}

/// The noise levels a run trains on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Timesteps {
    /// Uniform over all 1,000 (a diffusion model that can sample in many steps).
    All,
    /// Only the last, pure noise: what one-step estimation runs (its x₀ prediction is then
    /// a plain regression of the maps on the condition).
    Final,
}

/// Seconds a step spent per phase.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Phases {
    /// Picking the batch: indexing, crops, noise, the noisy input (with prefetching, the
    /// wait for the thread that drew it, and the prompt encoding).
    pub data: f64,
    /// The network's forward pass and the L2 losses.
    pub forward: f64,
    /// The differentiable rendering loss (forward).
    pub render: f64,
    /// Back-propagation.
    pub backward: f64,
    /// Gradient clipping and AdamW.
    pub optimizer: f64,
    /// Reading the losses, the log line, checkpoints and sample sheets.
    pub log: f64,
}

impl Phases {
    /// Total seconds.
    pub fn total(&self) -> f64 {
        self.data + self.forward + self.render + self.backward + self.optimizer + self.log
    }
}

/// Crops each sample of every tensor in `ts` ([B, C, H, W]) at its own random offset.
fn random_crops(ts: &[&Tensor], size: usize, rng: &mut Rng) -> candle_core::Result<Vec<Tensor>> {
    let (b, h, w) = (ts[0].dim(0)?, ts[0].dim(2)?, ts[0].dim(3)?);
    if size == 0 || (size >= h && size >= w) {
        return Ok(ts.iter().map(|t| (*t).clone()).collect());
    }
    let offsets: Vec<(usize, usize)> = (0..b).map(|_| (rng.below(h - size + 1), rng.below(w - size + 1))).collect();
    ts.iter()
        .map(|t| {
            let parts = offsets
                .iter()
                .enumerate()
                .map(|(i, &(y, x))| t.narrow(0, i, 1)?.narrow(2, y, size)?.narrow(3, x, size))
                .collect::<candle_core::Result<Vec<_>>>()?;
            Tensor::cat(&parts, 0)
        })
        .collect()
}

/// One training example in [−1, 1] (channels first), for either model.
struct Examples {
    /// Targets [N, 9, H, W] (albedo | rm | bump).
    target: Tensor,
    /// Conditioning [N, C, H, W].
    cond: Tensor,
    /// Loss weights [N, 1, H, W] (object / chart coverage).
    weight: Tensor,
    /// Camera-space normals [N, 3, H, W] in [−1, 1] (estimator; zeros for the refiner).
    normal: Tensor,
    /// Prompt ids [N, 8].
    tokens: Tensor,
}

fn u8_to_unit(t: &Tensor) -> candle_core::Result<Tensor> {
    t.to_dtype(DType::F32)? / 255.0
}

/// u8 planes → [−1, 1].
pub fn to_signed(t: &Tensor) -> candle_core::Result<Tensor> {
    t.to_dtype(DType::F32)?.affine(2.0 / 255.0, -1.0)
}

fn load_examples(role: Role, data: &Path) -> Result<Examples, DatasetError> {
    let mut parts: Vec<Examples> = Vec::new();
    let prefix = match role {
        Role::Estimator => "views-",
        Role::Refiner => "uv-",
    };
    let files = crate::dataset::shards_named(data, prefix)?;
    if files.is_empty() {
        return Err(DatasetError::Invalid(format!("{}: no {prefix}*.safetensors shards (run `matany dataset` first)", data.display())));
    }
    for f in &files {
        let t = candle_core::safetensors::load(f, &Device::Cpu)?;
        let get = |k: &str| t.get(k).cloned().ok_or_else(|| DatasetError::Invalid(format!("{}: missing tensor {k}", f.display())));
        let ex = match role {
            Role::Estimator => {
                let target = Tensor::cat(&[to_signed(&get("albedo")?)?, to_signed(&get("rm")?)?, to_signed(&get("bump")?)?], 1)?;
                let cond = Tensor::cat(&[to_signed(&get("image")?)?, to_signed(&get("normal")?)?, to_signed(&get("confidence")?)?], 1)?;
                let weight = (u8_to_unit(&get("mask")?)? * 0.9)?.affine(1.0, 0.1)?;
                let n = get("tokens")?;
                Examples { target, cond, weight, normal: to_signed(&get("normal")?)?, tokens: n }
            }
            Role::Refiner => {
                let target = Tensor::cat(&[to_signed(&get("truth_albedo")?)?, to_signed(&get("truth_rm")?)?, to_signed(&get("truth_bump")?)?], 1)?;
                // Sample layout [noisy ×3 | ccm | albedo | rm | bump]: the condition is the last 4 groups.
                let cond = Tensor::cat(
                    &[to_signed(&get("ccm")?)?, to_signed(&get("coarse_albedo")?)?, to_signed(&get("coarse_rm")?)?, to_signed(&get("coarse_bump")?)?],
                    1,
                )?;
                let weight = (u8_to_unit(&get("chart")?)? * 0.9)?.affine(1.0, 0.1)?;
                let b = target.dim(0)?;
                let (h, w) = (target.dim(2)?, target.dim(3)?);
                Examples {
                    target,
                    cond,
                    weight,
                    normal: Tensor::zeros((b, 3, h, w), DType::F32, &Device::Cpu)?,
                    tokens: Tensor::zeros((b, matany_models::compact::MAX_WORDS), DType::U32, &Device::Cpu)?,
                }
            }
        };
        parts.push(ex);
    }
    let cat = |f: &dyn Fn(&Examples) -> &Tensor| -> candle_core::Result<Tensor> { Tensor::cat(&parts.iter().map(f).collect::<Vec<_>>(), 0) };
    Ok(Examples {
        target: cat(&|e| &e.target)?,
        cond: cat(&|e| &e.cond)?,
        weight: cat(&|e| &e.weight)?,
        normal: cat(&|e| &e.normal)?,
        tokens: cat(&|e| &e.tokens)?,
    })
}

/// Steps of linear learning-rate warm-up.
const WARMUP_STEPS: usize = 200;

/// AdamW (Loshchilov & Hutter 2019) with its moments kept as tensors that checkpoints save.
struct AdamW {
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: usize,
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    weight_decay: f64,
}

impl AdamW {
    fn new(vars: Vec<(String, Var)>, lr: f64) -> candle_core::Result<Self> {
        let m = vars.iter().map(|(_, v)| v.zeros_like()).collect::<candle_core::Result<Vec<_>>>()?;
        let v = vars.iter().map(|(_, v)| v.zeros_like()).collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Self { vars, m, v, step: 0, lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.01 })
    }

    /// One update with the gradients clipped to a global L2 norm of `max_norm` (a single
    /// glossy highlight in the rendering loss can otherwise throw a small-batch run off).
    /// Returns the norm before clipping.
    fn step(&mut self, grads: &candle_core::backprop::GradStore, lr: f64, max_norm: f64) -> candle_core::Result<f64> {
        let mut sq = 0.0f64;
        for (_, var) in &self.vars {
            if let Some(g) = grads.get(var.as_tensor()) {
                sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
            }
        }
        let norm = sq.sqrt();
        let clip = if norm.is_finite() && norm > max_norm { max_norm / norm } else { 1.0 };
        if !norm.is_finite() {
            // A non-finite gradient would poison the moments: skip the update.
            return Ok(norm);
        }
        self.lr = lr;
        self.step += 1;
        let update = matany_kernels::optim::AdamWStep {
            lr: self.lr,
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
            weight_decay: self.weight_decay,
            step: self.step,
            grad_scale: clip,
        };
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            update.update(var, &mut self.m[i], &mut self.v[i], g)?;
        }
        Ok(norm)
    }
}

/// A simplified differentiable GGX shading of maps [B, 9, H, W] (in [−1, 1]) with
/// camera-space normals [B, 3, H, W] under one directional light `l` (camera space) seen
/// from +z: Lambert diffuse plus D·V·F specular, times n·l. Returns [B, 3, H, W].
fn shade(maps: &Tensor, normal: &Tensor, l: [f32; 3]) -> candle_core::Result<Tensor> {
    let unit = |t: Tensor| t.affine(0.5, 0.5);
    let albedo = unit(maps.narrow(1, 0, 3)?)?;
    let rough = unit(maps.narrow(1, 4, 1)?)?.clamp(0.05, 1.0)?;
    let metal = unit(maps.narrow(1, 5, 1)?)?.clamp(0.0, 1.0)?;
    let n = normal.clone();
    let dev = maps.device();
    let lt = Tensor::new(&l, dev)?.reshape((1, 3, 1, 1))?;
    let h = {
        let hv = [l[0], l[1], l[2] + 1.0];
        let len = (hv[0] * hv[0] + hv[1] * hv[1] + hv[2] * hv[2]).sqrt();
        Tensor::new(&hv.map(|c| c / len), dev)?.reshape((1, 3, 1, 1))?
    };
    let n_dot_l = n.broadcast_mul(&lt)?.sum_keepdim(1)?.clamp(0.0, 1.0)?;
    let n_dot_h = n.broadcast_mul(&h)?.sum_keepdim(1)?.clamp(0.0, 1.0)?;
    let n_dot_v = n.narrow(1, 2, 1)?.clamp(1e-3, 1.0)?;
    let a = rough.sqr()?;
    let a2 = a.sqr()?;
    let denom = ((n_dot_h.sqr()? * (&a2 - 1.0)?)? + 1.0)?;
    let d = (&a2 / (denom.sqr()? * std::f64::consts::PI)?)?;
    let k = (&a / 2.0)?;
    let g1 = |x: &Tensor| -> candle_core::Result<Tensor> { x / ((x * (1.0 - &k)?)? + &k)? };
    let vis = ((g1(&n_dot_l.clamp(1e-3, 1.0)?)? * g1(&n_dot_v)?)? / ((&n_dot_l.clamp(1e-3, 1.0)? * &n_dot_v)? * 4.0)?)?;
    let f0 = ((albedo.broadcast_mul(&metal)?) + (metal.affine(-0.04, 0.04)?).broadcast_as(albedo.shape())?)?;
    let diffuse = (albedo.broadcast_mul(&metal.affine(-1.0, 1.0)?)? / std::f64::consts::PI)?;
    let spec = f0.broadcast_mul(&(d * vis)?)?;
    (diffuse + spec)?.broadcast_mul(&n_dot_l)? * std::f64::consts::PI
}

fn save_png(path: &Path, rows: &[Vec<Tensor>]) -> Result<(), DatasetError> {
    // Each tensor [3, H, W] in [−1, 1]; rows of equal-size tiles.
    let (h, w) = (rows[0][0].dim(1)?, rows[0][0].dim(2)?);
    let cols = rows.iter().map(Vec::len).max().unwrap_or(1);
    let mut img = image::RgbImage::new((w * cols) as u32, (h * rows.len()) as u32);
    for (r, row) in rows.iter().enumerate() {
        for (c, t) in row.iter().enumerate() {
            let v = t.affine(0.5, 0.5)?.clamp(0.0, 1.0)?.to_vec3::<f32>()?;
            for y in 0..h {
                for x in 0..w {
                    let px = std::array::from_fn(|k| (v[k][y][x] * 255.0).round() as u8);
                    img.put_pixel((c * w + x) as u32, (r * h + y) as u32, image::Rgb(px));
                }
            }
        }
    }
    img.save(path).map_err(|e| DatasetError::Runtime(format!("{}: {e}", path.display())))
}

/// Saves every variable of `varmap`: with the optimizer moments in f32 for a checkpoint,
/// alone in f16 for the model file.
fn save_weights(varmap: &VarMap, opt: Option<&AdamW>, path: &Path) -> Result<(), DatasetError> {
    let mut t: HashMap<String, Tensor> = varmap
        .data()
        .lock()
        .map_err(|_| DatasetError::Runtime("the variable map's lock is poisoned".into()))?
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    if let Some(o) = opt {
        for (i, (name, _)) in o.vars.iter().enumerate() {
            t.insert(format!("adam.m.{name}"), o.m[i].clone());
            t.insert(format!("adam.v.{name}"), o.v[i].clone());
        }
    } else {
        // The shipped model: half precision halves the download; loading converts back to f32.
        for v in t.values_mut() {
            *v = v.to_dtype(DType::F16)?;
        }
    }
    let tmp = path.with_extension("partial");
    candle_core::safetensors::save(&t, &tmp)?;
    std::fs::rename(&tmp, path).map_err(|source| DatasetError::Io { path: path.to_path_buf(), source })
}

/// Training progress reported to the caller.
pub struct StepReport {
    /// Step just finished (1-based).
    pub step: usize,
    /// Total loss.
    pub loss: f32,
    /// Seconds per step (this step).
    pub seconds: f64,
    /// Where they went.
    pub phases: Phases,
}

/// Mean over channels and pixels, weighted by coverage.
fn weighted_mean(e: &Tensor, weight: &Tensor) -> candle_core::Result<Tensor> {
    e.broadcast_mul(weight)?.sum_all()? / (weight.sum_all()? * e.dim(1)? as f64)?
}

/// What every step of a run reads and updates, kept together so that the stages of a step
/// can be functions of their own.
struct Run<'a> {
    opts: &'a TrainOptions,
    dev: Device,
    /// Shared with the thread that draws the next step's batch.
    data: Arc<Examples>,
    /// Number of examples.
    n: usize,
    varmap: VarMap,
    model: CompactModel,
    opt: AdamW,
    /// ᾱ of every timestep.
    abar: Arc<Vec<f64>>,
    ckpt: PathBuf,
    state_path: PathBuf,
    /// Indices of the examples on every sample sheet.
    fixed: Vec<u32>,
}

/// One step's inputs.
struct Batch {
    x0: Tensor,
    weight: Tensor,
    normal: Tensor,
    xt: Tensor,
    v_target: Tensor,
    sa: Tensor,
    sb: Tensor,
    input: Tensor,
    tt: Tensor,
    context: Tensor,
}

/// One step's losses: the graph `total` is back-propagated from; the parts are logged.
struct Losses {
    v: Tensor,
    x0: Tensor,
    x0_pred: Tensor,
    total: Tensor,
    /// The rendering loss's value (0 when it is off).
    render: f32,
}

/// Restores weights, AdamW moments and the step count from a checkpoint; returns the step
/// it was written after (0 when state.json is missing or unreadable).
fn resume(opt: &mut AdamW, ckpt: &Path, state_path: &Path, dev: &Device) -> Result<usize, DatasetError> {
    let t = candle_core::safetensors::load(ckpt, dev)?;
    for (i, (name, var)) in opt.vars.iter().enumerate() {
        if let Some(w) = t.get(name) {
            var.set(w)?;
        }
        if let (Some(m), Some(v)) = (t.get(&format!("adam.m.{name}")), t.get(&format!("adam.v.{name}"))) {
            opt.m[i] = m.clone();
            opt.v[i] = v.clone();
        }
    }
    let state: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(state_path).unwrap_or_default()).unwrap_or_default();
    let start = state["step"].as_u64().unwrap_or(0) as usize;
    opt.step = start;
    Ok(start)
}

/// Sets every variable from the model file `init`, refusing one of another architecture
/// (a silently partial load would train from a mix of two models).
fn load_init(opt: &AdamW, init: &Path, role: Role, dev: &Device) -> Result<(), DatasetError> {
    let t = candle_core::safetensors::load(init, dev)?;
    for (name, var) in &opt.vars {
        let w = t.get(name).ok_or_else(|| DatasetError::Invalid(format!("{}: no tensor {name} (not a {:?} of this architecture)", init.display(), role)))?;
        if w.dims() != var.dims() {
            return Err(DatasetError::Invalid(format!("{}: {name} has shape {:?}, the model {:?}", init.display(), w.dims(), var.dims())));
        }
        var.set(&w.to_dtype(DType::F32)?)?;
    }
    Ok(())
}

/// Opens loss.csv for appending from step `start`, with its header when the run is new.
fn open_log(log_path: &Path, start: usize) -> Result<std::fs::File, DatasetError> {
    let log_err = |source| DatasetError::Io { path: log_path.to_path_buf(), source };
    // Rows logged after the checkpoint were lost with the run that wrote them: drop them, so
    // a resumed log reads as one run.
    if start > 0
        && let Ok(text) = std::fs::read_to_string(log_path)
    {
        let kept: String =
            text.lines().filter(|l| l.split(',').next().and_then(|s| s.parse::<usize>().ok()).is_none_or(|s| s <= start)).map(|l| format!("{l}\n")).collect();
        std::fs::write(log_path, kept).map_err(log_err)?;
    }
    let mut log = std::fs::OpenOptions::new().create(true).append(true).open(log_path).map_err(log_err)?;
    if start == 0 {
        let _ = writeln!(log, "step,loss,v,x0,render,grad_norm,seconds");
    }
    Ok(log)
}

/// A random directional light from the upper hemisphere in front of the camera.
fn random_light(rng: &mut Rng) -> [f32; 3] {
    let v = [rng.range(-0.8, 0.8), rng.range(-0.8, 0.8), rng.range(0.4, 1.0)];
    let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    v.map(|c| c / len)
}

/// What a step draws from its (seed, step) stream before the model sees it: the examples,
/// their crops, timesteps and noise, and the prompt dropout. Nothing here depends on the
/// weights, so the next step's draws are made on another thread while this step runs.
struct Draws {
    x0: Tensor,
    weight: Tensor,
    normal: Tensor,
    xt: Tensor,
    v_target: Tensor,
    sa: Tensor,
    sb: Tensor,
    input: Tensor,
    tt: Tensor,
    /// Prompt ids, zeros where the prompt was dropped.
    tokens: Tensor,
    /// The step's stream after these draws (the rendering loss's light comes next).
    rng: Rng,
}

/// Picks, crops and noises step `step`'s batch. The draws keep their order (indices, crops,
/// timesteps, noise, prompt dropout), so a resumed run replays the same stream.
fn draw(opts: &TrainOptions, data: &Examples, abar: &[f64], step: usize) -> Result<Draws, DatasetError> {
    let dev = data.target.device();
    let mut rng = Rng::child(opts.seed, step as u64);
    let n = data.target.dim(0)?;
    let idx: Vec<u32> = (0..opts.batch).map(|_| rng.below(n) as u32).collect();
    let it = Tensor::from_vec(idx.clone(), idx.len(), dev)?;
    let picked = [&data.target, &data.cond, &data.weight, &data.normal].map(|t| t.index_select(&it, 0));
    let [x0, cond, weight, normal] = picked;
    let mut cropped = random_crops(&[&x0?, &cond?, &weight?, &normal?], opts.crop, &mut rng)?.into_iter();
    let mut next = || cropped.next().ok_or_else(|| DatasetError::Runtime("random_crops returned fewer tensors than it was given".into()));
    let (x0, cond, weight, normal) = (next()?, next()?, next()?, next()?);
    let tokens = data.tokens.index_select(&it, 0)?;
    let b = idx.len();
    let ts: Vec<usize> = (0..b)
        .map(|_| match opts.timesteps {
            Timesteps::All => rng.below(1000),
            Timesteps::Final => abar.len() - 1,
        })
        .collect();
    let noise = Tensor::from_vec(rng.normals(x0.elem_count()), x0.shape(), dev)?;
    let sa: Vec<f32> = ts.iter().map(|&t| abar[t].sqrt() as f32).collect();
    let sb: Vec<f32> = ts.iter().map(|&t| (1.0 - abar[t]).sqrt() as f32).collect();
    let sa = Tensor::from_vec(sa, (b, 1, 1, 1), dev)?;
    let sb = Tensor::from_vec(sb, (b, 1, 1, 1), dev)?;
    let xt = (x0.broadcast_mul(&sa)? + noise.broadcast_mul(&sb)?)?;
    let v_target = (noise.broadcast_mul(&sa)? - x0.broadcast_mul(&sb)?)?;
    // Classifier-free-guidance-style prompt dropout keeps the unconditioned mode working.
    let tokens = if rng.unit() < 0.2 { tokens.zeros_like()? } else { tokens };
    let input = Tensor::cat(&[&xt, &cond], 1)?;
    let tt = Tensor::from_vec(ts.iter().map(|&t| t as f32).collect::<Vec<_>>(), b, dev)?;
    Ok(Draws { x0, weight, normal, xt, v_target, sa, sb, input, tt, tokens, rng })
}

impl<'a> Run<'a> {
    /// Loads the data and builds the model and its optimizer, resumed from the output
    /// folder's checkpoint or started from `opts.init`; returns the run and its first step.
    fn start(opts: &'a TrainOptions) -> Result<(Self, usize), DatasetError> {
        let dev = Device::Cpu;
        let data = load_examples(opts.role, &opts.data)?;
        let n = data.target.dim(0)?;
        let varmap = VarMap::new();
        // Initial weights from the run's seed: the same command is the same run.
        let model = CompactModel::new(opts.role, crate::init::SeededVarMap::new(&varmap, opts.seed ^ 0x1417).builder(DType::F32, &dev))?;
        let ckpt = opts.out.join("checkpoint.safetensors");
        let state_path = opts.out.join("state.json");
        let mut vars: Vec<(String, Var)> = varmap
            .data()
            .lock()
            .map_err(|_| DatasetError::Runtime("the variable map's lock is poisoned".into()))?
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let mut opt = AdamW::new(vars, opts.lr)?;
        let mut start = 0usize;
        if ckpt.is_file() {
            start = resume(&mut opt, &ckpt, &state_path, &dev)?;
        } else if let Some(init) = &opts.init {
            load_init(&opt, init, opts.role, &dev)?;
        }
        let abar = model.scheduler.alphas_cumprod().map_err(DatasetError::Runtime)?;
        // A fixed validation batch for sample images: the first examples.
        let fixed: Vec<u32> = (0..4.min(n) as u32).collect();
        Ok((Self { opts, dev, data: Arc::new(data), n, varmap, model, opt, abar: Arc::new(abar), ckpt, state_path, fixed }, start))
    }

    /// Encodes the prompts of `draws` with the model as it is now (the word encoder trains
    /// with the U-Net, so this part cannot be made ahead) and completes the step's batch.
    fn batch(&self, draws: Draws) -> Result<(Batch, Rng), DatasetError> {
        let Draws { x0, weight, normal, xt, v_target, sa, sb, input, tt, tokens, rng } = draws;
        let context = self.model.text.forward(&tokens)?;
        Ok((Batch { x0, weight, normal, xt, v_target, sa, sb, input, tt, context }, rng))
    }

    /// The network's forward pass and the L2 losses on v and on the x₀ it implies.
    fn forward(&self, batch: &Batch) -> Result<Losses, DatasetError> {
        let v = self.model.unet.forward(&batch.input, &batch.tt, &batch.context).map_err(|e| DatasetError::Runtime(e.to_string()))?;
        let loss_v = weighted_mean(&(&v - &batch.v_target)?.sqr()?, &batch.weight)?;
        let x0_pred = (batch.xt.broadcast_mul(&batch.sa)? - v.broadcast_mul(&batch.sb)?)?;
        let loss_x0 = weighted_mean(&(&x0_pred - &batch.x0)?.sqr()?, &batch.weight)?;
        let total = (&loss_v + (&loss_x0 * self.opts.x0_weight)?)?;
        Ok(Losses { v: loss_v, x0: loss_x0, x0_pred, total, render: 0.0 })
    }

    /// Adds the rendering loss (estimator only, and only with a weight): the predicted and
    /// the true maps shaded under one random light drawn from `rng`.
    fn add_rendering_loss(&self, batch: &Batch, losses: &mut Losses, rng: &mut Rng) -> Result<(), DatasetError> {
        let opts = self.opts;
        if opts.role == Role::Estimator && opts.render_weight > 0.0 {
            let l = random_light(rng);
            // Compared after a Reinhard curve x/(1+x): highlights of glossy pixels are
            // unbounded in radiance and would dominate the loss.
            let tm = |r: Tensor| -> candle_core::Result<Tensor> { &r / (&r + 1.0)? };
            let r_pred = tm(shade(&losses.x0_pred, &batch.normal, l)?)?;
            let r_true = tm(shade(&batch.x0, &batch.normal, l)?)?;
            let lr = weighted_mean(&(r_pred - r_true)?.abs()?, &batch.weight)?;
            losses.render = lr.to_scalar::<f32>()?;
            losses.total = (&losses.total + (lr * opts.render_weight)?)?;
        }
        Ok(())
    }

    /// Writes the checkpoint, the model file and state.json after `done` steps.
    fn save(&self, done: usize) -> Result<(), DatasetError> {
        let opts = self.opts;
        save_weights(&self.varmap, Some(&self.opt), &self.ckpt)?;
        save_weights(&self.varmap, None, &opts.out.join("model.safetensors"))?;
        let state = serde_json::json!({ "step": done, "seed": opts.seed, "batch": opts.batch, "lr": opts.lr, "role": opts.role, "examples": self.n, "timesteps": opts.timesteps });
        matany_mesh::files::write_atomic(&self.state_path, state.to_string().as_bytes()).map_err(|e| DatasetError::Runtime(e.to_string()))
    }

    /// Writes samples-NNNNNN.png after `done` steps: per fixed example the condition, then
    /// each map (albedo, rm, bump) as truth beside prediction.
    fn write_sample_sheet(&self, done: usize) -> Result<(), DatasetError> {
        let (opts, dev, fixed) = (self.opts, &self.dev, &self.fixed);
        let it = Tensor::from_vec(fixed.clone(), fixed.len(), dev)?;
        let c = self.data.cond.index_select(&it, 0)?;
        let tok = self.data.tokens.index_select(&it, 0)?;
        // Sample from a frozen copy: the training model's Vars would record an autograd
        // graph through every denoising step (gigabytes per sample sheet).
        let frozen: HashMap<String, Tensor> = self
            .varmap
            .data()
            .lock()
            .map_err(|_| DatasetError::Runtime("the variable map's lock is poisoned".into()))?
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
            .collect();
        let infer = CompactModel::new(opts.role, candle_nn::VarBuilder::from_tensors(frozen, DType::F32, dev))?;
        let ctx = infer.text.forward(&tok)?;
        let mut nrng = Rng::child(opts.seed ^ 0xFEED, 0);
        let nz = Tensor::from_vec(nrng.normals(fixed.len() * 9 * c.dim(2)? * c.dim(3)?), (fixed.len(), 9, c.dim(2)?, c.dim(3)?), dev)?;
        // A run on the final noise level trains a one-step estimator: sampled in one step, as
        // `paint` runs it (eight steps would ask it about noise levels it never saw, at eight
        // times the cost: 1.5 s a sheet, 1.5 % of a run's time at the default interval).
        let steps = match opts.timesteps {
            Timesteps::All => 8,
            Timesteps::Final => 1,
        };
        let pred = infer.sample(&c, &ctx, &nz, steps, None)?;
        let gt = self.data.target.index_select(&it, 0)?;
        let rows: Vec<Vec<Tensor>> = (0..fixed.len())
            .map(|i| -> candle_core::Result<Vec<Tensor>> {
                let first = c.get(i)?.narrow(0, if opts.role == Role::Refiner { 3 } else { 0 }, 3)?;
                Ok(vec![
                    first,
                    gt.get(i)?.narrow(0, 0, 3)?,
                    pred.get(i)?.narrow(0, 0, 3)?,
                    gt.get(i)?.narrow(0, 3, 3)?,
                    pred.get(i)?.narrow(0, 3, 3)?,
                    gt.get(i)?.narrow(0, 6, 3)?,
                    pred.get(i)?.narrow(0, 6, 3)?,
                ])
            })
            .collect::<candle_core::Result<_>>()?;
        save_png(&opts.out.join(format!("samples-{done:06}.png")), &rows)
    }
}

/// Trains `opts.role`; resumes from `out/checkpoint.safetensors` when present (else starts
/// from `opts.init` or a fresh initialization). `progress` sees every step and may return
/// false to stop (a checkpoint of that step is written first).
pub fn train(opts: &TrainOptions, progress: &mut dyn FnMut(&StepReport) -> bool) -> Result<(), DatasetError> {
    std::fs::create_dir_all(&opts.out).map_err(|source| DatasetError::Io { path: opts.out.clone(), source })?;
    let (mut run, start) = Run::start(opts)?;
    let mut log = open_log(&opts.out.join("loss.csv"), start)?;
    let mut ahead: Option<std::thread::JoinHandle<Result<Draws, DatasetError>>> = None;
    for step in start..opts.steps {
        let t0 = std::time::Instant::now();
        let mut phases = Phases::default();
        let mut clock = std::time::Instant::now();
        let mut lap = |slot: &mut f64| {
            *slot += clock.elapsed().as_secs_f64();
            clock = std::time::Instant::now();
        };
        // Every choice of this step comes from (seed, step): resuming replays the same stream,
        // and draws made ahead are the ones this step would have made.
        let draws = match ahead.take() {
            Some(thread) => thread.join().map_err(|_| DatasetError::Runtime("the thread drawing the next batch panicked".into()))??,
            None => draw(opts, &run.data, &run.abar, step)?,
        };
        if opts.prefetch && step + 1 < opts.steps {
            let (o, data, abar) = (opts.clone(), Arc::clone(&run.data), Arc::clone(&run.abar));
            ahead = Some(std::thread::spawn(move || draw(&o, &data, &abar, step + 1)));
        }
        let (batch, mut rng) = run.batch(draws)?;
        lap(&mut phases.data);
        let mut losses = run.forward(&batch)?;
        lap(&mut phases.forward);
        run.add_rendering_loss(&batch, &mut losses, &mut rng)?;
        lap(&mut phases.render);
        let grads = losses.total.backward()?;
        lap(&mut phases.backward);
        // Linear warm-up over the first steps: Adam's early moments are unreliable.
        let lr = opts.lr * ((step + 1) as f64 / WARMUP_STEPS as f64).min(1.0);
        let grad_norm = run.opt.step(&grads, lr, 1.0)?;
        std::mem::drop(grads);
        lap(&mut phases.optimizer);
        let (lv, lx, loss_r) = (losses.v.to_scalar::<f32>()?, losses.x0.to_scalar::<f32>()?, losses.render);
        let total = losses.total.to_scalar::<f32>()?;
        let secs = t0.elapsed().as_secs_f64();
        let _ = writeln!(log, "{},{total:.5},{lv:.5},{lx:.5},{loss_r:.5},{grad_norm:.4},{secs:.2}", step + 1);
        let last = step + 1 == opts.steps;
        let saved = (step + 1) % opts.checkpoint_every.max(1) == 0 || last;
        if saved {
            run.save(step + 1)?;
        }
        if opts.sample_every > 0 && ((step + 1) % opts.sample_every == 0 || last) {
            run.write_sample_sheet(step + 1)?;
        }
        lap(&mut phases.log);
        let report = StepReport { step: step + 1, loss: total, seconds: t0.elapsed().as_secs_f64(), phases };
        if !progress(&report) {
            // Stopping keeps everything up to this step.
            if !saved {
                run.save(step + 1)?;
            }
            return Err(DatasetError::Cancelled);
        }
    }
    Ok(())
}
