//! Training-step timing probe.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;
fn main() {
    use candle_core::{DType, Device, Tensor};
    use candle_nn::Optimizer;
    let dev = Device::Cpu;
    let size: usize = std::env::args().nth(1).unwrap().parse().unwrap();
    let batch: usize = std::env::args().nth(2).unwrap().parse().unwrap();
    let json = serde_json::json!({
        "_class_name": "UNet2DConditionModelPBR", "in_channels": 10, "out_channels": 3,
        "block_out_channels": [32, 64, 96, 128], "layers_per_block": 1, "attention_head_dim": [1, 2, 4, 4],
        "cross_attention_dim": 64, "use_linear_projection": true,
        "down_block_types": ["DownBlock2D", "DownBlock2D", "CrossAttnDownBlock2D", "DownBlock2D"],
        "up_block_types": ["UpBlock2D", "CrossAttnUpBlock2D", "UpBlock2D", "UpBlock2D"]
    });
    let cfg: matany_models::config::UNetConfig = serde_json::from_value(json).unwrap();
    cfg.validate().unwrap();
    let vm = candle_nn::VarMap::new();
    let m = matany_models::TripleHeadUNet::new(candle_nn::VarBuilder::from_varmap(&vm, DType::F32, &dev), &cfg).unwrap();
    let params: usize = vm.all_vars().iter().map(|v| v.elem_count()).sum();
    println!("params {:.2} M", params as f64 / 1e6);
    let mut opt = candle_nn::AdamW::new(vm.all_vars(), candle_nn::ParamsAdamW { lr: 1e-4, ..Default::default() }).unwrap();
    let x = Tensor::randn(0f32, 1.0, (batch, m.sample_channels(), size, size), &dev).unwrap();
    let t = Tensor::new(vec![500f32; batch], &dev).unwrap();
    let c = Tensor::randn(0f32, 1.0, (batch, 8, 64), &dev).unwrap();
    let target = Tensor::randn(0f32, 1.0, (batch, 9, size, size), &dev).unwrap();
    for i in 0..6 {
        let t0 = std::time::Instant::now();
        let y = m.forward(&x, &t, &c).unwrap();
        let t1 = t0.elapsed().as_secs_f64();
        let loss = (y - &target).unwrap().sqr().unwrap().mean_all().unwrap();
        opt.backward_step(&loss).unwrap();
        println!("step {i}: forward {t1:.2} s, total {:.2} s", t0.elapsed().as_secs_f64());
    }
}
