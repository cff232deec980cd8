//! Measuring matany against ground truth: the compact estimator and refiner on held-out
//! data written by `matany dataset` (`heldout`, the paper's Tables 2 and 3), and `paint`
//! end to end on real assets turned into the inputs users have (`fidelity`), each beside
//! the baselines a user would otherwise have.

pub mod fidelity;
pub mod heldout;
