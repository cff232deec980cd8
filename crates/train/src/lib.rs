//! Synthetic training data like the paper's Material3D, training of matany's compact
//! estimator and refiner, and their evaluation against ground truth: on held-out data, and
//! end to end on real assets (`fidelity`).

pub mod dataset;
pub mod eval;
pub mod fidelity;
pub mod init;
pub mod materials;
pub mod noise;
pub mod shapes;
pub mod train;
