//! Times the compact models' 3×3 convolutions alone, forward and backward (∂x, ∂W, ∂b), at
//! the training step's shapes (batch 4, 64² views): the layers where a training step spends
//! most of its time. Best of many runs per layer, so that this VM's drift matters less than
//! in a whole step. Run: `cargo run --release -p matany-models --example conv_time`.
#![allow(clippy::unwrap_used, clippy::print_stdout, missing_docs)]

use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use matany_kernels::conv::{Conv2d, ConvConfig};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Best forward and best backward time over `reps` runs of forward then backward.
fn best(reps: usize, mut forward: impl FnMut() -> Tensor) -> (f64, f64) {
    let (mut f, mut b) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..=reps {
        let t = Instant::now();
        let y = forward();
        f = f.min(t.elapsed().as_secs_f64());
        let t = Instant::now();
        let _ = y.sum_all().unwrap().backward().unwrap();
        b = b.min(t.elapsed().as_secs_f64());
    }
    (f, b)
}

#[allow(unsafe_code)]
fn main() {
    // SAFETY: single-threaded still (the CLI's settings).
    unsafe { matany_kernels::pool::set_thread_defaults() };
    matany_kernels::pool::init_global_pool();
    let dev = Device::Cpu;
    println!("| layer (batch 4) | forward ms | backward ms |\n|---|---:|---:|");
    let (mut fwd_all, mut bwd_all) = (0.0, 0.0);
    for (c, co, size) in [(32, 32, 64), (64, 64, 32), (96, 96, 16), (128, 128, 8), (64, 32, 64), (160, 64, 32)] {
        let (f, b) = matany_kernels::pool::on_pool(|| {
            let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (4, c, size, size), &dev).unwrap()).unwrap();
            let w = Var::from_tensor(&Tensor::randn(0f32, 0.05, (co, c, 3, 3), &dev).unwrap()).unwrap();
            let bias = Var::from_tensor(&Tensor::zeros(co, DType::F32, &dev).unwrap()).unwrap();
            let conv = Conv2d::from_weights(w.as_tensor().clone(), Some(bias.as_tensor().clone()), ConvConfig { padding: 1, stride: 1 }).unwrap();
            best(40, || candle_core::Module::forward(&conv, x.as_tensor()).unwrap())
        });
        fwd_all += f;
        bwd_all += b;
        println!("| {c} → {co} at {size}² | {:.3} | {:.3} |", f * 1e3, b * 1e3);
    }
    println!("| all | {:.3} | {:.3} |", fwd_all * 1e3, bwd_all * 1e3);
}
