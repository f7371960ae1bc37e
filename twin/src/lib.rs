//! Model of the two-axis gimbaled laser pointing system of Saleheen, Giorgi
//! and Won, "LASER Targeting System PID Control Simulation": its parameters,
//! its blocks, and the linear analysis that reproduces the paper's tables.
//!
//! Pure code: no I/O, no clock. Callers pass time steps and text in.

pub mod analysis;
pub mod blocks;
pub mod bus;
pub mod model;
pub mod params;
pub mod sim;

pub use model::{
    Analysis, LoopAnalysis, LoopModel, PlantAnalysis, Preview, analyze, loop_margins, preview,
};
pub use params::{Axis, Config, Gains, PlantParams, ScreenParams};
