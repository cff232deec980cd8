//! Synthetic training data like the paper's Material3D (`dataset`, from procedural `shapes`
//! and `materials` or real assets) and the training of matany's compact estimator and
//! refiner (`train`). Their evaluation is `matany-eval`.

pub mod dataset;
pub mod init;
pub mod materials;
pub mod noise;
pub mod shapes;
pub mod train;
