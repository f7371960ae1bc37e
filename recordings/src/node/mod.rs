//! The recordings' processes and subcommands: `laser record` (the bus
//! into an MCAP file), `laser replay` (a file back onto the bus), `laser
//! info` and `laser validate` (what a file holds, and the twin against the
//! gimbal in it), `laser report` (a session as one HTML page), and their
//! bench figures.

mod bench;
pub mod frf;
pub mod identify;
pub mod info;
pub mod record;
pub mod replay;
pub mod report;
pub mod validate;

pub use bench::{figures, write_session};
