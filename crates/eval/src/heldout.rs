//! Evaluation against ground truth, as the paper's Tables 2 and 3: per-map RMSE (albedo,
//! roughness, metallic, bump) of the estimator in image space, split by input kind, and of
//! the refiner in UV space, each beside two baselines — (a) constant maps at the
//! training-set mean, (b) the input taken as albedo (the coarse maps, for the refiner) with
//! mean roughness, metallic and bump.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use matany_mesh::rng::Rng;
use matany_models::compact::CompactModel;

use matany_train::dataset::{DatasetError, InputKind};
use matany_train::train::to_signed;

/// The maps compared, in report order.
pub const MAPS: [&str; 4] = ["albedo", "roughness", "metallic", "bump"];

/// Accumulated squared error per map over the pixels that count.
#[derive(Clone, Debug, Default)]
struct SquaredError {
    sum: [f64; 4],
    count: [u64; 4],
}

impl SquaredError {
    /// Adds predicted vs true values in [0, 1]: `pred` and `truth` are [9, N] planes
    /// (albedo RGB, rm RGB, bump RGB), `weight` marks the N pixels that count.
    fn add(&mut self, pred: &[Vec<f32>], truth: &[Vec<f32>], weight: &[bool]) {
        // Map → the planes it is measured on: albedo and bump on all three channels,
        // roughness on rm's G and metallic on rm's B.
        let planes: [&[usize]; 4] = [&[0, 1, 2], &[4], &[5], &[6, 7, 8]];
        for (m, ps) in planes.iter().enumerate() {
            for &p in *ps {
                for (i, &w) in weight.iter().enumerate() {
                    if w {
                        let d = (pred[p][i] - truth[p][i]) as f64;
                        self.sum[m] += d * d;
                        self.count[m] += 1;
                    }
                }
            }
        }
    }

    fn rmse(&self) -> [f64; 4] {
        std::array::from_fn(|m| if self.count[m] == 0 { f64::NAN } else { (self.sum[m] / self.count[m] as f64).sqrt() })
    }
}

/// One line of a results table.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Row {
    /// "image" (estimator, per view) or "uv" (refiner).
    pub space: String,
    /// The slice of the data: an input kind, "procedural", "assets" or "all".
    pub split: String,
    /// "matany", "train-mean" or "input-as-albedo".
    pub method: String,
    /// Views (image space) or objects (UV space) measured.
    pub samples: usize,
    /// RMSE per map in [`MAPS`] order, on display-encoded values in [0, 1].
    pub rmse: [f64; 4],
}

/// Settings for [`evaluate`].
pub struct EvalOptions {
    /// Held-out data written by `matany dataset`.
    pub data: PathBuf,
    /// Training data, for baseline (a)'s means (the held-out data's own means otherwise).
    pub train: Option<PathBuf>,
    /// Denoising steps.
    pub steps: usize,
    /// Denoising steps for texture-less examples (materials from the prompt), as `paint`
    /// chooses them.
    pub prompt_steps: usize,
    /// At most this many views (spread evenly over the data); 0 = all.
    pub max_views: usize,
    /// Examples per forward pass.
    pub batch: usize,
    /// Seed of the sampling noise.
    pub seed: u64,
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io { path: path.to_path_buf(), source }
}

fn shards(dir: &Path, prefix: &str) -> Result<Vec<PathBuf>, DatasetError> {
    let files = matany_train::dataset::shards_named(dir, prefix)?;
    if files.is_empty() {
        return Err(DatasetError::Invalid(format!("{}: no {prefix}*.safetensors shards (write them with `matany dataset`)", dir.display())));
    }
    Ok(files)
}

/// All shards of one kind, concatenated along the first axis, by tensor name. Every tensor
/// must have one row per example: a shard whose tensors disagree is refused, naming them,
/// rather than indexed out of bounds.
fn load_all(dir: &Path, prefix: &str) -> Result<BTreeMap<String, Tensor>, DatasetError> {
    let mut parts: BTreeMap<String, Vec<Tensor>> = BTreeMap::new();
    for f in shards(dir, prefix)? {
        let loaded = candle_core::safetensors::load(&f, &Device::Cpu)?;
        let counts: BTreeMap<&String, usize> = loaded.iter().map(|(k, t)| (k, t.dims().first().copied().unwrap_or(0))).collect();
        if let (Some((ka, a)), Some((kb, b))) = (counts.iter().min_by_key(|c| c.1), counts.iter().max_by_key(|c| c.1))
            && a != b
        {
            return Err(DatasetError::Invalid(format!("{}: tensors disagree on the number of examples ({ka} has {a}, {kb} has {b})", f.display())));
        }
        for (k, t) in loaded {
            parts.entry(k).or_default().push(t);
        }
    }
    parts.into_iter().map(|(k, v)| Ok((k, Tensor::cat(&v, 0)?))).collect()
}

fn get<'a>(t: &'a BTreeMap<String, Tensor>, dir: &Path, k: &str) -> Result<&'a Tensor, DatasetError> {
    t.get(k).ok_or_else(|| DatasetError::Invalid(format!("{}: shards lack tensor {k}", dir.display())))
}

/// u8 [N, C, H, W] → per example, per channel, the H·W values in [0, 1].
fn unit_planes(t: &Tensor) -> Result<Vec<Vec<Vec<f32>>>, DatasetError> {
    let (n, c, h, w) = t.dims4()?;
    let v: Vec<u8> = t.flatten_all()?.to_vec1()?;
    Ok((0..n).map(|i| (0..c).map(|k| v[(i * c + k) * h * w..(i * c + k + 1) * h * w].iter().map(|&b| b as f32 / 255.0).collect()).collect()).collect())
}

/// The 9 target planes (albedo | rm | bump) of every example.
fn targets(t: &BTreeMap<String, Tensor>, dir: &Path, names: [&str; 3]) -> Result<Vec<Vec<Vec<f32>>>, DatasetError> {
    let parts = names.iter().map(|n| unit_planes(get(t, dir, n)?)).collect::<Result<Vec<_>, _>>()?;
    Ok((0..parts[0].len()).map(|i| parts.iter().flat_map(|p| p[i].clone()).collect()).collect())
}

/// Mean of each of the 9 planes over the covered pixels.
fn plane_means(examples: &[Vec<Vec<f32>>], cover: &[Vec<bool>]) -> [f32; 9] {
    let mut sum = [0.0f64; 9];
    let mut n = 0u64;
    for (ex, c) in examples.iter().zip(cover) {
        for (i, &w) in c.iter().enumerate() {
            if w {
                for p in 0..9 {
                    sum[p] += ex[p][i] as f64;
                }
                n += 1;
            }
        }
    }
    std::array::from_fn(|p| (sum[p] / n.max(1) as f64) as f32)
}

/// Training-set means of the view targets over object pixels.
fn view_means(dir: &Path) -> Result<[f32; 9], DatasetError> {
    let t = load_all(dir, "views-")?;
    let truth = targets(&t, dir, ["albedo", "rm", "bump"])?;
    let cover: Vec<Vec<bool>> = unit_planes(get(&t, dir, "mask")?)?.into_iter().map(|m| m[0].iter().map(|&v| v > 0.5).collect()).collect();
    Ok(plane_means(&truth, &cover))
}

fn kind_name(k: u8) -> &'static str {
    match k {
        x if x == InputKind::LightLess as u8 => "light-less",
        x if x == InputKind::Realistic as u8 => "realistic",
        x if x == InputKind::Unrealistic as u8 => "unrealistic",
        x if x == InputKind::DeLit as u8 => "de-lit",
        _ => "texture-less",
    }
}

/// Procedural objects come first in a dataset, then the assets (`dataset.json`'s "objects").
fn procedural_objects(dir: &Path) -> Result<usize, DatasetError> {
    let p = dir.join("dataset.json");
    let text = std::fs::read_to_string(&p).map_err(io(&p))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| DatasetError::Invalid(format!("{}: {e}", p.display())))?;
    v["objects"].as_u64().map(|n| n as usize).ok_or_else(|| DatasetError::Invalid(format!("{}: no \"objects\" count", p.display())))
}

fn noise(rng: &mut Rng, shape: (usize, usize, usize, usize)) -> candle_core::Result<Tensor> {
    let n = shape.0 * shape.1 * shape.2 * shape.3;
    Tensor::from_vec(rng.normals(n), shape, &Device::Cpu)
}

/// x₀ in [−1, 1] [B, 9, H, W] → per example the 9 planes in [0, 1].
fn prediction_planes(x0: &Tensor) -> Result<Vec<Vec<Vec<f32>>>, DatasetError> {
    let (b, c, h, w) = x0.dims4()?;
    let v: Vec<f32> = x0.affine(0.5, 0.5)?.clamp(0.0, 1.0)?.flatten_all()?.to_vec1()?;
    Ok((0..b).map(|i| (0..c).map(|k| v[(i * c + k) * h * w..(i * c + k + 1) * h * w].to_vec()).collect()).collect())
}

/// Accumulators keyed by (split, method).
type Table = BTreeMap<(String, String), (SquaredError, usize)>;

fn record(table: &mut Table, splits: &[&str], method: &str, pred: &[Vec<f32>], truth: &[Vec<f32>], weight: &[bool]) {
    for s in splits {
        let e = table.entry((s.to_string(), method.to_string())).or_default();
        e.0.add(pred, truth, weight);
        e.1 += 1;
    }
}

fn rows(space: &str, table: Table) -> Vec<Row> {
    table.into_iter().map(|((split, method), (e, n))| Row { space: space.into(), split, method, samples: n, rmse: e.rmse() }).collect()
}

fn constant(means: &[f32; 9], n: usize) -> Vec<Vec<f32>> {
    means.iter().map(|&m| vec![m; n]).collect()
}

/// The estimator on held-out views (one view at a time, no known regions), beside the
/// baselines. `progress(done, total)` returns false to stop.
/// `prompt_model`, when given, generates the texture-less examples (as `paint` does).
pub fn evaluate_estimator(
    model: &CompactModel,
    prompt_model: Option<&CompactModel>,
    opts: &EvalOptions,
    progress: &mut dyn FnMut(usize, usize) -> bool,
) -> Result<Vec<Row>, DatasetError> {
    let dir = &opts.data;
    let t = load_all(dir, "views-")?;
    let truth = targets(&t, dir, ["albedo", "rm", "bump"])?;
    let masks = unit_planes(get(&t, dir, "mask")?)?;
    let cover: Vec<Vec<bool>> = masks.iter().map(|m| m[0].iter().map(|&v| v > 0.5).collect()).collect();
    let means = match &opts.train {
        Some(train) => view_means(train)?,
        None => plane_means(&truth, &cover),
    };
    let images = unit_planes(get(&t, dir, "image")?)?;
    let kinds: Vec<u8> = get(&t, dir, "kind")?.to_vec1()?;
    let procedural = procedural_objects(dir)?;
    let total = truth.len();
    let views_per_object = 10;
    let chosen: Vec<usize> = match opts.max_views {
        0 => (0..total).collect(),
        m if m >= total => (0..total).collect(),
        m => (0..m).map(|i| i * total / m).collect(),
    };
    let cond_all = Tensor::cat(&[to_signed(get(&t, dir, "image")?)?, to_signed(get(&t, dir, "normal")?)?, to_signed(get(&t, dir, "confidence")?)?], 1)?;
    let tokens = get(&t, dir, "tokens")?;
    let (_, _, h, w) = cond_all.dims4()?;
    let mut table = Table::new();
    let mut rng = Rng::new(opts.seed);
    let mut done = 0;
    for batch in chosen.chunks(opts.batch.max(1)) {
        let idx = Tensor::from_vec(batch.iter().map(|&i| i as u32).collect::<Vec<u32>>(), batch.len(), &Device::Cpu)?;
        let cond = cond_all.index_select(&idx, 0)?;
        let context = model.text.forward(&tokens.index_select(&idx, 0)?)?;
        let x0 = model.sample(&cond, &context, &noise(&mut rng, (batch.len(), 9, h, w))?, opts.steps, None)?;
        let mut preds = prediction_planes(&x0)?;
        // Texture-less examples are generated with paint's generation steps instead.
        let from_prompt: Vec<usize> = (0..batch.len()).filter(|&k| kinds[batch[k]] == InputKind::TextureLess as u8).collect();
        if (opts.prompt_steps != opts.steps || prompt_model.is_some()) && !from_prompt.is_empty() {
            let generator = prompt_model.unwrap_or(model);
            let sub = Tensor::from_vec(from_prompt.iter().map(|&k| batch[k] as u32).collect::<Vec<u32>>(), from_prompt.len(), &Device::Cpu)?;
            let context = generator.text.forward(&tokens.index_select(&sub, 0)?)?;
            let x0 = generator.sample(&cond_all.index_select(&sub, 0)?, &context, &noise(&mut rng, (from_prompt.len(), 9, h, w))?, opts.prompt_steps, None)?;
            for (k, p) in from_prompt.iter().zip(prediction_planes(&x0)?) {
                preds[*k] = p;
            }
        }
        for (pred, &i) in preds.iter().zip(batch) {
            let source = if i / views_per_object < procedural { "procedural" } else { "assets" };
            let splits = ["all", kind_name(kinds[i]), source];
            record(&mut table, &splits, "matany", pred, &truth[i], &cover[i]);
            record(&mut table, &splits, "train-mean", &constant(&means, h * w), &truth[i], &cover[i]);
            let mut as_albedo = constant(&means, h * w);
            as_albedo[..3].clone_from_slice(&images[i][..3]);
            record(&mut table, &splits, "input-as-albedo", &as_albedo, &truth[i], &cover[i]);
        }
        done += batch.len();
        if !progress(done, chosen.len()) {
            break;
        }
    }
    Ok(rows("image", table))
}

/// The refiner on held-out UV samples, beside the baselines (b = the coarse maps with the
/// means where they are masked out).
pub fn evaluate_refiner(model: &CompactModel, opts: &EvalOptions, progress: &mut dyn FnMut(usize, usize) -> bool) -> Result<Vec<Row>, DatasetError> {
    let dir = &opts.data;
    let t = load_all(dir, "uv-")?;
    let truth = targets(&t, dir, ["truth_albedo", "truth_rm", "truth_bump"])?;
    let coarse = targets(&t, dir, ["coarse_albedo", "coarse_rm", "coarse_bump"])?;
    let charts: Vec<Vec<bool>> = unit_planes(get(&t, dir, "chart")?)?.into_iter().map(|m| m[0].iter().map(|&v| v > 0.5).collect()).collect();
    let confidence: Vec<Vec<bool>> = unit_planes(get(&t, dir, "confidence")?)?.into_iter().map(|m| m[0].iter().map(|&v| v > 0.5).collect()).collect();
    let means = match &opts.train {
        Some(train) => {
            let tt = load_all(train, "uv-")?;
            let tr = targets(&tt, train, ["truth_albedo", "truth_rm", "truth_bump"])?;
            let c: Vec<Vec<bool>> = unit_planes(get(&tt, train, "chart")?)?.into_iter().map(|m| m[0].iter().map(|&v| v > 0.5).collect()).collect();
            plane_means(&tr, &c)
        }
        None => plane_means(&truth, &charts),
    };
    let procedural = procedural_objects(dir)?;
    let cond_all = Tensor::cat(
        &[
            to_signed(get(&t, dir, "ccm")?)?,
            to_signed(get(&t, dir, "coarse_albedo")?)?,
            to_signed(get(&t, dir, "coarse_rm")?)?,
            to_signed(get(&t, dir, "coarse_bump")?)?,
        ],
        1,
    )?;
    let (n, _, h, w) = cond_all.dims4()?;
    let mut table = Table::new();
    let mut rng = Rng::new(opts.seed ^ 0x55);
    let all: Vec<usize> = (0..n).collect();
    let mut done = 0;
    for batch in all.chunks(opts.batch.max(1)) {
        let idx = Tensor::from_vec(batch.iter().map(|&i| i as u32).collect::<Vec<u32>>(), batch.len(), &Device::Cpu)?;
        let cond = cond_all.index_select(&idx, 0)?;
        let context = model.text.forward(&Tensor::zeros((batch.len(), matany_models::compact::MAX_WORDS), DType::U32, &Device::Cpu)?)?;
        let x0 = model.sample(&cond, &context, &noise(&mut rng, (batch.len(), 9, h, w))?, opts.steps, None)?;
        let preds = prediction_planes(&x0)?;
        for (pred, &i) in preds.iter().zip(batch) {
            let source = if i < procedural { "procedural" } else { "assets" };
            let splits = ["all", source];
            record(&mut table, &splits, "matany", pred, &truth[i], &charts[i]);
            record(&mut table, &splits, "train-mean", &constant(&means, h * w), &truth[i], &charts[i]);
            let mut kept = constant(&means, h * w);
            for p in 0..9 {
                for (j, &ok) in confidence[i].iter().enumerate() {
                    if ok {
                        kept[p][j] = coarse[i][p][j];
                    }
                }
            }
            record(&mut table, &splits, "input-as-albedo", &kept, &truth[i], &charts[i]);
        }
        done += batch.len();
        if !progress(done, n) {
            break;
        }
    }
    Ok(rows("uv", table))
}

/// The rows as a Markdown table.
pub fn markdown(rows: &[Row]) -> String {
    let mut s = String::from("| space | split | method | samples | albedo | roughness | metallic | bump |\n|---|---|---|---:|---:|---:|---:|---:|\n");
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {} | {:.4} | {:.4} | {:.4} | {:.4} |\n",
            r.space, r.split, r.method, r.samples, r.rmse[0], r.rmse[1], r.rmse[2], r.rmse[3]
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shard_whose_tensors_disagree_on_the_example_count_is_refused() {
        let dir = tempfile::tempdir().expect("temp dir");
        let t = std::collections::HashMap::from([
            ("albedo".to_string(), Tensor::zeros((4, 3, 2, 2), DType::U8, &Device::Cpu).expect("tensor")),
            ("mask".to_string(), Tensor::zeros((3, 1, 2, 2), DType::U8, &Device::Cpu).expect("tensor")),
        ]);
        candle_core::safetensors::save(&t, dir.path().join("views-00000.safetensors")).expect("save");
        let e = load_all(dir.path(), "views-").err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("views-00000.safetensors") && e.contains("mask has 3") && e.contains("albedo has 4"), "{e}");
    }

    #[test]
    fn rmse_is_measured_on_covered_pixels_and_the_right_channels() {
        let mut e = SquaredError::default();
        let truth: Vec<Vec<f32>> = (0..9).map(|_| vec![0.5, 0.5]).collect();
        let mut pred = truth.clone();
        pred[4][0] = 0.8; // roughness off by 0.3 on the covered pixel
        pred[5][1] = 0.0; // metallic off on the uncovered pixel: does not count
        pred[3][0] = 0.0; // rm's R channel carries nothing: does not count
        e.add(&pred, &truth, &[true, false]);
        let r = e.rmse();
        assert!((r[1] - 0.3).abs() < 1e-6);
        assert_eq!([r[0], r[2], r[3]], [0.0, 0.0, 0.0]);
    }
}
