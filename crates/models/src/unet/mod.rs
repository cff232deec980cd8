//! U-Nets.

pub mod triple_head;

pub use triple_head::{Head, InputLayout, TripleHeadUNet};
