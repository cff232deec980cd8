//! One module per subcommand.

pub mod batch;
pub mod blender_addon;
pub mod convert;
pub mod dataset;
pub mod download;
pub mod eval;
pub mod example;
pub mod info;
pub mod paint;
pub mod preview;
pub mod render;
pub mod train;
