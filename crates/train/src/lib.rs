//! Synthetic training data like the paper's Material3D, training of matany's compact
//! estimator and refiner, and their evaluation against ground truth.

pub mod dataset;
pub mod eval;
pub mod materials;
pub mod noise;
pub mod train;
pub mod shapes;
