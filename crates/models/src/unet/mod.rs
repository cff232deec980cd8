//! U-Nets.

pub(crate) mod layout;
pub mod plain;
pub mod triple_head;

pub use plain::ConditionUNet;
pub use triple_head::{Head, InputLayout, TripleHeadUNet};
