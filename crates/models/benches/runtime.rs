//! Neural-runtime benchmark: matany's networks against PyTorch + diffusers running the same
//! architectures (`bench/runtime_peer.py`, same threads and shapes), in one run. Rows: the
//! SD-2.1-size triple-head U-Net forward at 256² and 512² images (32² and 64² latents), the
//! shipped compact estimator's forward and full training step (forward, MSE, backward, AdamW),
//! and the SD VAE decoder at 512². Random weights, f32, batch as listed; each side takes the
//! best of a few runs after a warm-up. Prints a Markdown table for BENCHMARKS.md with the
//! speed ratio and the fraction of the CPU's peak FLOP/s each side reaches (operation counts
//! from the peer's FlopCounterMode). Every row runs in a process of its own, so its peak RSS
//! (weights + activations + allocator slack) is its own.
//!
//! Each row runs on matany's side, then on PyTorch's, before the next row starts.
//!
//! Run: `cargo bench -p matany-models --bench runtime`. MATANY_BENCH_NO_PEER=1 skips PyTorch;
//! MATANY_BENCH_ROWS="sd256 sd512 compact train vae" picks rows (all by default);
//! MATANY_BENCH_REPS=N times N runs of each row instead of its default (longer, for profiling);
//! MATANY_BENCH_ROUNDS=N alternates the two sides of each row N times and keeps each side's best
//! (this VM's speed drifts by tens of per cent within a minute).
#![allow(clippy::unwrap_used, clippy::print_stdout, clippy::print_stderr, missing_docs)]

use std::process::Command;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use matany_models::config::UNetConfig;
use matany_models::vae::{Vae, VaeConfig};
use matany_models::{TripleHeadUNet, compact};

/// The allocator and settings the `matany` binary runs with (see `crates/cli/src/main.rs`).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[allow(unsafe_code)]
fn configure_runtime() {
    // SAFETY: mimalloc's documented `purge_delay` option (15), set before other threads exist.
    unsafe { libmimalloc_sys::mi_option_set(15, -1) };
    // SAFETY: still single-threaded.
    unsafe { matany_kernels::pool::set_thread_defaults() };
    matany_kernels::pool::init_global_pool();
}

fn peak_rss_gb() -> f64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0 / 1024.0)
}

/// One row: what runs, on which network and shapes.
struct Job {
    id: &'static str,
    label: String,
    kind: &'static str,
    config: serde_json::Value,
    size: usize,
    batch: usize,
    reps: usize,
}

struct Measured {
    seconds: f64,
    params: usize,
    peak_gb: f64,
}

fn best_of(reps: usize, mut step: impl FnMut()) -> f64 {
    step();
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        step();
        best = best.min(t.elapsed().as_secs_f64());
    }
    best
}

fn unet_config(json: &serde_json::Value) -> UNetConfig {
    let c: UNetConfig = serde_json::from_value(json.clone()).unwrap();
    c.validate().unwrap();
    c
}

fn unet_inputs(model: &TripleHeadUNet, cfg: &UNetConfig, size: usize, batch: usize, dev: &Device) -> (Tensor, Tensor, Tensor) {
    let x = Tensor::randn(0f32, 1.0, (batch, model.sample_channels(), size, size), dev).unwrap();
    let t = Tensor::new(vec![981f32; batch], dev).unwrap();
    let ctx = Tensor::randn(0f32, 1.0, (batch, 77, cfg.cross_attention_dim), dev).unwrap();
    (x, t, ctx)
}

fn run(job: &Job) -> Measured {
    let dev = Device::Cpu;
    match job.kind {
        "unet" => {
            let cfg = unet_config(&job.config);
            // Plain tensors: a model on `Var`s would record an autograd graph.
            let model = TripleHeadUNet::new(matany_models::weights::random_weights(DType::F32, &dev), &cfg).unwrap();
            let (x, t, ctx) = unet_inputs(&model, &cfg, job.size, job.batch, &dev);
            let seconds = best_of(job.reps, || drop(std::hint::black_box(model.forward(&x, &t, &ctx).unwrap())));
            let peak_gb = peak_rss_gb();
            drop(model);
            Measured { seconds, params: count_unet_params(&cfg), peak_gb }
        }
        "train" => {
            let cfg = unet_config(&job.config);
            let varmap = VarMap::new();
            let model = TripleHeadUNet::new(VarBuilder::from_varmap(&varmap, DType::F32, &dev), &cfg).unwrap();
            let params = varmap.all_vars().iter().map(|v| v.elem_count()).sum();
            let (x, t, ctx) = unet_inputs(&model, &cfg, job.size, job.batch, &dev);
            let target = Tensor::randn(0f32, 1.0, (job.batch, 3 * cfg.out_channels, job.size, job.size), &dev).unwrap();
            let mut opt = matany_kernels::optim::AdamW::new(varmap.all_vars(), 1e-4, (0.9, 0.999), 1e-8, 0.01).unwrap();
            let seconds = best_of(job.reps, || {
                let loss = (model.forward(&x, &t, &ctx).unwrap() - &target).unwrap().sqr().unwrap().mean_all().unwrap();
                opt.backward_step(&loss).unwrap();
            });
            Measured { seconds, params, peak_gb: peak_rss_gb() }
        }
        "vae" => {
            let cfg: VaeConfig = serde_json::from_value(job.config.clone()).unwrap();
            let vae = Vae::new(matany_models::weights::random_weights(DType::F32, &dev), &cfg).unwrap();
            let z = Tensor::randn(0f32, 1.0, (job.batch, cfg.latent_channels, job.size, job.size), &dev).unwrap();
            let seconds = best_of(job.reps, || drop(std::hint::black_box(vae.decode(&z).unwrap())));
            let peak_gb = peak_rss_gb();
            drop(vae);
            let varmap = VarMap::new();
            drop(Vae::new(VarBuilder::from_varmap(&varmap, DType::F32, &dev), &cfg).unwrap());
            let params = varmap.all_vars().iter().map(|v| v.elem_count()).sum();
            Measured { seconds, params, peak_gb }
        }
        other => panic!("unknown job kind {other}"),
    }
}

fn count_unet_params(cfg: &UNetConfig) -> usize {
    let varmap = VarMap::new();
    drop(TripleHeadUNet::new(VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu), cfg).unwrap());
    varmap.all_vars().iter().map(|v| v.elem_count()).sum()
}

/// (seconds, operations) per job from the PyTorch peer, when it runs.
fn run_peer(jobs: &[Job], threads: usize) -> Vec<Option<(f64, f64)>> {
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench/runtime_peer.py");
    let ok = std::env::var_os("MATANY_BENCH_NO_PEER").is_none()
        && Command::new("python3").args(["-c", "import torch, diffusers"]).output().is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!("PyTorch peer skipped (pip install torch==2.4.1 diffusers==0.28.2 to compare)");
        return jobs.iter().map(|_| None).collect();
    }
    let spec: Vec<serde_json::Value> =
        jobs.iter().map(|j| serde_json::json!({"kind": j.kind, "config": j.config, "size": j.size, "batch": j.batch, "reps": j.reps})).collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("jobs.json");
    std::fs::write(&path, serde_json::Value::from(spec).to_string()).unwrap();
    let out = Command::new("python3").arg(&script).arg(threads.to_string()).arg(&path).output().unwrap();
    if !out.status.success() {
        eprintln!("peer failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<serde_json::Value> = text.lines().filter_map(|l| l.strip_prefix("MATANY_PEER ")).filter_map(|j| serde_json::from_str(j).ok()).collect();
    (0..jobs.len())
        .map(|i| lines.iter().find(|v| v["job"].as_u64() == Some(i as u64)).and_then(|v| Some((v["seconds"].as_f64()?, v["flops"].as_f64()?))))
        .collect()
}

/// Peak f32 FLOP/s of the threads used: cores × clock × FLOPs per cycle, taking two FMA units
/// per core (16 lanes with AVX-512, 8 with AVX2, 4 with NEON) as on the Xeons this is measured
/// on.
fn peak_flops(threads: usize) -> (f64, String) {
    let mhz = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("cpu MHz")).and_then(|l| l.split(':').nth(1)).and_then(|v| v.trim().parse::<f64>().ok()))
        .unwrap_or(2000.0);
    #[cfg(target_arch = "x86_64")]
    let lanes = if std::arch::is_x86_feature_detected!("avx512f") { 16.0 } else { 8.0 };
    // 128-bit vectors elsewhere (NEON).
    #[cfg(not(target_arch = "x86_64"))]
    let lanes = 4.0;
    let per_cycle = 2.0 * 2.0 * lanes;
    (threads as f64 * mhz * 1e6 * per_cycle, format!("{threads} threads × {mhz:.0} MHz × {per_cycle:.0} FLOP/cycle"))
}

fn main() {
    configure_runtime();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let rows: Option<Vec<String>> = std::env::var("MATANY_BENCH_ROWS").ok().map(|s| s.split_whitespace().map(String::from).collect());
    let jobs: Vec<Job> = all_jobs().into_iter().filter(|j| rows.as_ref().is_none_or(|r| r.iter().any(|id| id == j.id))).collect();
    // A job given by MATANY_BENCH_JOB runs in this process and reports one line; otherwise
    // every job runs in a child process of its own, so each peak RSS is that job's alone.
    if let Ok(id) = std::env::var("MATANY_BENCH_JOB") {
        run_here(jobs, &id);
        return;
    }
    // Each row on both sides before the next: this VM's speed drifts over minutes, and a ratio
    // is only meaningful between runs made close together.
    let exe = std::env::current_exe().unwrap();
    let mut measured = Vec::new();
    let mut peer = Vec::new();
    // Each side's best over `rounds` alternations (A B A B …), so that a slow minute of the VM
    // falls on both sides rather than on one.
    let rounds: usize = std::env::var("MATANY_BENCH_ROUNDS").ok().and_then(|r| r.parse().ok()).unwrap_or(1).max(1);
    for job in &jobs {
        let (m, p) = measure_row(&exe, job, rounds, threads);
        measured.push(m);
        peer.push(p);
    }
    print_table(&jobs, &measured, &peer, threads);
}

/// Every row the benchmark has, in the table's order.
fn all_jobs() -> Vec<Job> {
    let sd21 = serde_json::json!({
        "_class_name": "UNet2DConditionModelPBR", "in_channels": 13, "out_channels": 4,
        "block_out_channels": [320, 640, 1280, 1280], "layers_per_block": 2, "attention_head_dim": [5, 10, 20, 20],
        "cross_attention_dim": 1024, "use_linear_projection": true, "upcast_attention": true,
        "down_block_types": ["CrossAttnDownBlock2D", "CrossAttnDownBlock2D", "CrossAttnDownBlock2D", "DownBlock2D"],
        "up_block_types": ["UpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D"]
    });
    let estimator = compact::unet_config(compact::Role::Estimator);
    let vae = serde_json::json!({ "block_out_channels": [128, 256, 512, 512], "layers_per_block": 2, "latent_channels": 4, "norm_num_groups": 32 });
    vec![
        Job {
            id: "sd256",
            label: "SD-2.1-size U-Net forward, 256² image (32² latents), batch 1".into(),
            kind: "unet",
            config: sd21.clone(),
            size: 32,
            batch: 1,
            reps: 3,
        },
        Job {
            id: "sd512",
            label: "SD-2.1-size U-Net forward, 512² image (64² latents), batch 1".into(),
            kind: "unet",
            config: sd21,
            size: 64,
            batch: 1,
            reps: 2,
        },
        Job {
            id: "compact",
            label: "compact estimator forward, 64² view, batch 1".into(),
            kind: "unet",
            config: estimator.clone(),
            size: 64,
            batch: 1,
            reps: 20,
        },
        Job {
            id: "train",
            label: "compact estimator training step (forward, MSE, backward, AdamW), 64², batch 4".into(),
            kind: "train",
            config: estimator,
            size: 64,
            batch: 4,
            reps: 8,
        },
        Job { id: "vae", label: "SD VAE decode, 512² image (64² latents), batch 1".into(), kind: "vae", config: vae, size: 64, batch: 1, reps: 2 },
    ]
}

/// The job `id` of `jobs` run in this process (MATANY_BENCH_REPS times, when given), its
/// measurement printed as one line for the parent.
fn run_here(jobs: Vec<Job>, id: &str) {
    let mut job = jobs.into_iter().find(|j| j.id == id).unwrap();
    if let Some(reps) = std::env::var("MATANY_BENCH_REPS").ok().and_then(|r| r.parse().ok()) {
        job.reps = reps;
    }
    // On a pool worker, as the `matany` binary runs its commands.
    let m = matany_kernels::pool::on_pool(|| run(&job));
    println!("MATANY_JOB {}", serde_json::json!({"seconds": m.seconds, "params": m.params, "peak_gb": m.peak_gb}));
}

/// One row on both sides, `rounds` times alternated: matany's best time with the highest peak
/// RSS of any round, and the peer's best (seconds, operations), when it runs.
fn measure_row(exe: &std::path::Path, job: &Job, rounds: usize, threads: usize) -> (Measured, Option<(f64, f64)>) {
    let (mut best, mut peak_gb): (Option<Measured>, f64) = (None, 0.0);
    let mut p: Option<(f64, f64)> = None;
    for _ in 0..rounds {
        let this = run_in_child(exe, job);
        peak_gb = peak_gb.max(this.peak_gb);
        if best.as_ref().is_none_or(|b| this.seconds < b.seconds) {
            best = Some(this);
        }
        if let Some(q) = run_peer(std::slice::from_ref(job), threads).pop().flatten() {
            p = Some(p.map_or(q, |b| if q.0 < b.0 { q } else { b }));
        }
    }
    // The best time, and the highest peak RSS of any round.
    let m = Measured { peak_gb, ..best.unwrap() };
    eprintln!(
        "{}: {:.3} s ({:.1} M parameters, peak RSS {:.2} GB); PyTorch {}",
        job.label,
        m.seconds,
        m.params as f64 / 1e6,
        m.peak_gb,
        p.map_or("—".into(), |(s, _)| format!("{s:.3} s"))
    );
    (m, p)
}

/// `job` run once by this benchmark (`exe`) in a child process of its own.
fn run_in_child(exe: &std::path::Path, job: &Job) -> Measured {
    let out = Command::new(exe).env("MATANY_BENCH_JOB", job.id).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = text
        .lines()
        .find_map(|l| l.strip_prefix("MATANY_JOB "))
        .and_then(|j| serde_json::from_str(j).ok())
        .unwrap_or_else(|| panic!("job {} failed: {}", job.id, String::from_utf8_lossy(&out.stderr)));
    Measured { seconds: v["seconds"].as_f64().unwrap(), params: v["params"].as_u64().unwrap() as usize, peak_gb: v["peak_gb"].as_f64().unwrap() }
}

/// The Markdown table for BENCHMARKS.md, with the note on the peak under it.
fn print_table(jobs: &[Job], measured: &[Measured], peer: &[Option<(f64, f64)>], threads: usize) {
    let (peak, peak_how) = peak_flops(threads);
    println!("Neural runtime on the CPU, f32, random weights, {threads} threads, best of several runs each side\n");
    println!("| row | parameters | GFLOP | matany s | PyTorch s | speed (PyTorch / matany) | matany % of peak | PyTorch % of peak | matany peak RSS |");
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for ((job, m), p) in jobs.iter().zip(measured).zip(peer) {
        let (ps, ratio, gflop, ours_pct, peer_pct) = match p {
            Some((s, f)) => (
                format!("{s:.3}"),
                format!("{:.2}×", s / m.seconds),
                format!("{:.1}", f / 1e9),
                format!("{:.0} %", 100.0 * f / m.seconds / peak),
                format!("{:.0} %", 100.0 * f / s / peak),
            ),
            None => ("—".into(), "—".into(), "—".into(), "—".into(), "—".into()),
        };
        println!(
            "| {} | {:.1} M | {gflop} | {:.3} | {ps} | {ratio} | {ours_pct} | {peer_pct} | {:.2} GB |",
            job.label,
            m.params as f64 / 1e6,
            m.seconds,
            m.peak_gb
        );
    }
    println!("\nPeak: {:.0} GFLOP/s ({peak_how}). Operations counted by PyTorch's FlopCounterMode (a multiply-add is 2), attention included.", peak / 1e9);
}
