//! Seeded random tensors for the kernel tests: each test thread draws one fixed stream, so a
//! failing case reproduces (candle's `Tensor::randn` is seeded from the clock).

use std::cell::RefCell;

use candle_core::{Device, Shape, Tensor};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};

thread_local! {
    static RNG: RefCell<StdRng> = RefCell::new(StdRng::seed_from_u64(0x6d61_7461_6e79));
}

/// Normal samples of mean `mean` and deviation `std`, in the calling test's stream.
#[allow(clippy::unwrap_used)]
pub fn randn<S: Into<Shape>>(mean: f32, std: f32, shape: S, device: &Device) -> candle_core::Result<Tensor> {
    let shape: Shape = shape.into();
    let normal = Normal::new(mean, std).unwrap();
    let v: Vec<f32> = RNG.with(|r| {
        let mut r = r.borrow_mut();
        (0..shape.elem_count()).map(|_| normal.sample(&mut *r)).collect()
    });
    Tensor::from_vec(v, shape, device)
}
