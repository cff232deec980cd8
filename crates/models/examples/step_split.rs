//! Splits the benchmark's training step (compact estimator, 64², batch 4, MSE, AdamW) into
//! forward, backward and update, best of many steps each, to see where a step's time goes;
//! then, where PyTorch and diffusers are installed, the same split of the peer's step
//! (`bench/step_split_peer.py`). Run: `cargo run --release -p matany-models --example
//! step_split [STEPS]`.
#![allow(clippy::unwrap_used, clippy::print_stdout, missing_docs)]

use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use matany_models::{TripleHeadUNet, compact};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[allow(unsafe_code)]
fn main() {
    // SAFETY: mimalloc's documented `purge_delay` option (15) and the CLI's thread settings,
    // set while single-threaded.
    unsafe { libmimalloc_sys::mi_option_set(15, -1) };
    unsafe { matany_kernels::pool::set_thread_defaults() };
    matany_kernels::pool::init_global_pool();
    let reps: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(12);
    let dev = Device::Cpu;
    matany_kernels::pool::on_pool(|| {
        let json = compact::unet_config(compact::Role::Estimator);
        let cfg: matany_models::config::UNetConfig = serde_json::from_value(json.clone()).unwrap();
        let varmap = VarMap::new();
        let model = TripleHeadUNet::new(VarBuilder::from_varmap(&varmap, DType::F32, &dev), &cfg).unwrap();
        let (b, s) = (4, 64);
        let x = Tensor::randn(0f32, 1.0, (b, model.sample_channels(), s, s), &dev).unwrap();
        let t = Tensor::new(vec![981f32; b], &dev).unwrap();
        let ctx = Tensor::randn(0f32, 1.0, (b, 77, cfg.cross_attention_dim), &dev).unwrap();
        let target = Tensor::randn(0f32, 1.0, (b, 3 * cfg.out_channels, s, s), &dev).unwrap();
        let mut opt = matany_kernels::optim::AdamW::new(varmap.all_vars(), 1e-4, (0.9, 0.999), 1e-8, 0.01).unwrap();
        let (mut f, mut bw, mut step) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        for i in 0..=reps {
            let t0 = Instant::now();
            let loss = (model.forward(&x, &t, &ctx).unwrap() - &target).unwrap().sqr().unwrap().mean_all().unwrap();
            let t1 = Instant::now();
            let grads = loss.backward().unwrap();
            let t2 = Instant::now();
            drop(grads);
            drop(loss);
            if i > 0 {
                f = f.min((t1 - t0).as_secs_f64());
                bw = bw.min((t2 - t1).as_secs_f64());
            }
            let t3 = Instant::now();
            let loss = (model.forward(&x, &t, &ctx).unwrap() - &target).unwrap().sqr().unwrap().mean_all().unwrap();
            opt.backward_step(&loss).unwrap();
            if i > 0 {
                step = step.min(t3.elapsed().as_secs_f64());
            }
        }
        // The update as the whole step less the best forward and backward: AdamW alone is too
        // short to time apart from them.
        println!("matany: forward {f:.4} s, backward {bw:.4} s, update {:.4} s, step {step:.4} s", (step - f - bw).max(0.0));
        let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench/step_split_peer.py");
        let peer = std::process::Command::new("python3")
            .arg(script)
            .arg(json.to_string())
            .arg(reps.to_string())
            .arg(rayon::current_num_threads().to_string())
            .output();
        match peer {
            Ok(o) if o.status.success() => print!("{}", String::from_utf8_lossy(&o.stdout)),
            _ => println!("PyTorch peer skipped (pip install torch==2.4.1 diffusers==0.28.2 to compare)"),
        }
    });
}
