//! The twin's subcommands that need no bus: `laser analyze`, `laser
//! simulate`, `laser tune`, `laser schema`, and the parameter file flag every process
//! shares.

pub mod analyze;
mod config;
pub mod excite;
pub mod router;
pub mod schema;
pub mod simulate;
pub mod tune;

pub use analyze::{GainArgs, parse_axis};
pub use config::ConfigArgs;
