//! Model of the two-axis gimbaled laser pointing system of Saleheen, Giorgi
//! and Won, "LASER Targeting System PID Control Simulation": its parameters,
//! its blocks, and the linear analysis that reproduces the paper's tables.
//!
//! The core is pure code: no I/O, no clock; callers pass time steps and
//! text in. With the `app` feature the crate also runs the twin as a
//! process on the bus ([`node`]), connects to the bus the same way for
//! every process ([`bus::connect`]) and holds the twin's subcommands
//! ([`cli`]).

pub mod analysis;
pub mod base;
pub mod bench;
pub mod blocks;
pub mod bus;
#[cfg(feature = "app")]
pub mod cli;
pub mod excite;
pub mod frf;
pub mod gimbal;
pub mod guard;
pub mod ident;
pub mod model;
#[cfg(feature = "app")]
pub mod node;
pub mod params;
pub mod sim;
pub mod tune;
pub mod utc;

pub use model::{
    Analysis, LoopAnalysis, LoopModel, PlantAnalysis, Preview, analyze, loop_margins, preview,
};
pub use params::{Axis, Config, Gains, PlantParams, ScreenParams};
