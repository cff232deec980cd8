//! One module per subcommand.

pub mod convert;
pub mod example;
pub mod info;
pub mod preview;
pub mod render;
