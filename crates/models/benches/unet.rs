//! U-Net benchmark: the SD-2.1-size triple-head U-Net (random weights) — parameters, build
//! time, peak memory, one forward step at 256² and 512² images (32² and 64² latents) — and a
//! compact pixel-space config, side by side with PyTorch + diffusers running the identical
//! architecture (`bench/unet_peer.py`, same thread count) when `python3 -c "import torch,
//! diffusers"` works. Prints a Markdown table for BENCHMARKS.md.
//!
//! Run: `cargo bench -p matany-models --bench unet` (MATANY_BENCH_SIZES="32 64" picks latent
//! sizes; MATANY_BENCH_NO_PEER=1 skips PyTorch).
#![allow(clippy::unwrap_used, clippy::print_stdout, clippy::print_stderr, missing_docs)]

/// The allocator and settings the `matany` binary runs with (see `crates/cli/src/main.rs`).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[allow(unsafe_code)]
fn configure_runtime() {
    // SAFETY: mimalloc's documented `purge_delay` option (15), set before other threads exist.
    unsafe { libmimalloc_sys::mi_option_set(15, -1) };
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        // SAFETY: still single-threaded.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", n.to_string()) };
    }
}

use std::process::Command;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use matany_models::TripleHeadUNet;
use matany_models::config::UNetConfig;

fn peak_rss_mb() -> f64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| l.split_whitespace().nth(1)).and_then(|v| v.parse::<f64>().ok()).map_or(0.0, |kb| kb / 1024.0)
}

fn config(json: &serde_json::Value) -> UNetConfig {
    let c: UNetConfig = serde_json::from_value(json.clone()).unwrap();
    c.validate().unwrap();
    c
}

struct Row {
    name: String,
    params: usize,
    size: usize,
    seconds: f64,
    peer: Option<f64>,
}

fn run_peer(cfg: &serde_json::Value, sizes: &[usize], threads: usize) -> Vec<Option<f64>> {
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench/unet_peer.py");
    let ok = std::env::var_os("MATANY_BENCH_NO_PEER").is_none() && Command::new("python3").args(["-c", "import torch, diffusers"]).output().is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!("PyTorch peer skipped (pip install torch==2.4.1 diffusers==0.28.2 to compare)");
        return sizes.iter().map(|_| None).collect();
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("config.json");
    std::fs::write(&path, cfg.to_string()).unwrap();
    let out = Command::new("python3").arg(&script).arg(threads.to_string()).arg(&path).args(sizes.iter().map(|s| s.to_string())).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        eprintln!("peer failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    sizes
        .iter()
        .map(|s| {
            text.lines()
                .filter_map(|l| l.strip_prefix("MATANY_PEER "))
                .filter_map(|j| serde_json::from_str::<serde_json::Value>(j).ok())
                .find(|v| v["size"].as_u64() == Some(*s as u64))
                .and_then(|v| v["seconds"].as_f64())
        })
        .collect()
}

fn bench(name: &str, json: serde_json::Value, sizes: &[usize], rows: &mut Vec<Row>) {
    let dev = Device::Cpu;
    let cfg = config(&json);
    let t = Instant::now();
    // Count parameters on a variable map, then build the model on plain (non-autograd) weights.
    let varmap = VarMap::new();
    drop(TripleHeadUNet::new(VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu), &cfg).unwrap());
    let params: usize = varmap.all_vars().iter().map(|v| v.elem_count()).sum();
    let tensors = varmap.all_vars().len();
    drop(varmap);
    let model = TripleHeadUNet::new(matany_models::weights::random_weights(DType::F32, &dev), &cfg).unwrap();
    eprintln!("{name}: {tensors} tensors, {:.1} M parameters, built in {:.1} s, RSS {:.0} MB", params as f64 / 1e6, t.elapsed().as_secs_f64(), peak_rss_mb());
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    for &s in sizes {
        let x = Tensor::randn(0f32, 1.0, (1, model.sample_channels(), s, s), &dev).unwrap();
        let ts = Tensor::new(&[981f32], &dev).unwrap();
        let ctx = Tensor::randn(0f32, 1.0, (1, 77, cfg.cross_attention_dim), &dev).unwrap();
        let _ = model.forward(&x, &ts, &ctx).unwrap();
        let mut best = f64::INFINITY;
        for _ in 0..2 {
            let t = Instant::now();
            let y = model.forward(&x, &ts, &ctx).unwrap();
            std::hint::black_box(y);
            best = best.min(t.elapsed().as_secs_f64());
        }
        eprintln!("  latent {s}²: {best:.2} s, peak RSS {:.0} MB", peak_rss_mb());
        rows.push(Row { name: name.into(), params, size: s, seconds: best, peer: None });
    }
    let peer = run_peer(&json, sizes, threads);
    let n = rows.len();
    for (row, p) in rows[n - sizes.len()..].iter_mut().zip(peer) {
        row.peer = p;
    }
}

fn main() {
    configure_runtime();
    let sizes: Vec<usize> = std::env::var("MATANY_BENCH_SIZES").ok().map(|s| s.split_whitespace().filter_map(|v| v.parse().ok()).collect()).unwrap_or_else(|| vec![32, 64]);
    let sd21 = serde_json::json!({
        "_class_name": "UNet2DConditionModelPBR", "in_channels": 13, "out_channels": 4,
        "block_out_channels": [320, 640, 1280, 1280], "layers_per_block": 2, "attention_head_dim": [5, 10, 20, 20],
        "cross_attention_dim": 1024, "use_linear_projection": true, "upcast_attention": true,
        "down_block_types": ["CrossAttnDownBlock2D", "CrossAttnDownBlock2D", "CrossAttnDownBlock2D", "DownBlock2D"],
        "up_block_types": ["UpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D"]
    });
    let compact = serde_json::json!({
        "_class_name": "UNet2DConditionModelPBR", "in_channels": 10, "out_channels": 3,
        "block_out_channels": [32, 64, 128, 128], "layers_per_block": 2, "attention_head_dim": [2, 4, 8, 8],
        "cross_attention_dim": 64, "use_linear_projection": true,
        "down_block_types": ["CrossAttnDownBlock2D", "CrossAttnDownBlock2D", "CrossAttnDownBlock2D", "DownBlock2D"],
        "up_block_types": ["UpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D"]
    });
    let mut rows = Vec::new();
    let compact_size: usize = std::env::var("MATANY_BENCH_COMPACT_SIZE").ok().and_then(|s| s.parse().ok()).unwrap_or(128);
    bench("compact pixel-space (3-channel heads)", compact, &[compact_size], &mut rows);
    if std::env::var_os("MATANY_BENCH_COMPACT_ONLY").is_some() {
        return;
    }
    bench("SD-2.1-size estimator", sd21, &sizes, &mut rows);
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!("Triple-head U-Net, one forward step, batch 1, f32 CPU, {threads} threads, random weights (best of 2)\n");
    println!("| model | parameters | input | matany s | PyTorch s | speed (PyTorch / matany) |");
    println!("|---|---:|---|---:|---:|---:|");
    for r in &rows {
        let (p, ratio) = match r.peer {
            Some(p) => (format!("{p:.2}"), format!("{:.2}×", p / r.seconds)),
            None => ("—".into(), "—".into()),
        };
        let input = if r.name.starts_with("compact") { format!("{0}² pixels", r.size) } else { format!("{0}² latents ({1}² image)", r.size, r.size * 8) };
        println!("| {} | {:.1} M | {input} | {:.2} | {p} | {ratio} |", r.name, r.params as f64 / 1e6, r.seconds);
    }
    println!("\nPeak RSS of the whole run: {:.0} MB.", peak_rss_mb());
}
