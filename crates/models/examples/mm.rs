#![allow(missing_docs, clippy::unwrap_used, clippy::print_stdout)]
use candle_core::{Device, Tensor};
fn main() {
    let d = Device::Cpu;
    for &(m, k, n) in &[(1024usize, 1024usize, 1024usize), (2048, 2048, 2048), (320, 2880, 1024), (1280, 11520, 16), (1024, 320, 320), (4096, 40, 4096)] {
        let a = Tensor::randn(0f32, 1.0, (m, k), &d).unwrap();
        let b = Tensor::randn(0f32, 1.0, (k, n), &d).unwrap();
        let _ = a.matmul(&b).unwrap();
        let t = std::time::Instant::now();
        let r = 5;
        for _ in 0..r { std::hint::black_box(a.matmul(&b).unwrap()); }
        let dt = t.elapsed().as_secs_f64() / r as f64;
        println!("{m}x{k}x{n}: {:.1} GFLOP/s", 2.0 * (m * k * n) as f64 / dt / 1e9);
    }
}
