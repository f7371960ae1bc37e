//! Model of the two-axis gimbaled laser pointing system of Saleheen, Giorgi
//! and Won, "LASER Targeting System PID Control Simulation": its parameters,
//! its blocks, and the linear analysis that reproduces the paper's tables.
//!
//! Pure code: no I/O, no clock, no bus; callers pass time steps and text
//! in. Read it bottom up: [`params`] (the parameter file's types),
//! [`analysis`] (an LTI toolbox that knows no gimbal), [`blocks`],
//! [`model`] (the paper's loop of one axis, its exact sampled form, the
//! disturbance analysis), [`sim`], [`gimbal`] and [`base`], then
//! measurement and design ([`excite`], [`frf`], [`ident`], [`tune`],
//! [`guard`]) and [`bench`] on top. The bus contract is the `laser-bus`
//! crate, the twin process `twin-node`.

pub mod analysis;
pub mod base;
pub mod bench;
pub mod blocks;
pub mod excite;
pub mod frf;
pub mod gimbal;
pub mod guard;
pub mod ident;
pub mod model;
pub mod params;
pub mod sim;
pub mod tune;
pub mod utc;

pub use model::{
    Analysis, LoopAnalysis, LoopModel, PlantAnalysis, Preview, analyze, loop_margins, preview,
};
pub use params::{Axis, Config, Gains, PlantParams, ScreenParams};
