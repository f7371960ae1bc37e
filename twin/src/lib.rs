//! Model of the two-axis gimbaled laser pointing system of Saleheen, Giorgi
//! and Won, "LASER Targeting System PID Control Simulation": its parameters,
//! its blocks, the linear analysis that reproduces the paper's tables, and a
//! simulation of both axes in time.
//!
//! Pure code: no I/O, no clock, no bus; callers pass time steps and text
//! in. Read it bottom up: [`params`] (the parameter file's types),
//! [`analysis`] (an LTI toolbox that knows no gimbal), [`blocks`],
//! [`model`] (the paper's loop of one axis, its exact sampled form, the
//! disturbance analysis), [`sim`], [`gimbal`] and [`base`], then
//! measurement and design ([`excite`], [`frf`], [`ident`], [`tune`],
//! [`guard`]) and [`bench`](mod@bench) on top. The bus contract is the `laser-bus`
//! crate, the twin process `twin-node` (docs/architecture.md).
//!
//! # Start here
//!
//! Analyse one axis: the paper's plant (Table I) with its tuned gains,
//! without a measurement delay and with the 33 ms of a webcam
//! (python-control gives PM 60.36 deg at 14.73 Hz and GM 14.05 dB for the
//! first, docs/paper.md):
//!
//! ```
//! use twin::{Axis, Gains, PlantParams, analyze};
//!
//! let a = analyze(Axis::Yaw, &PlantParams::PAPER, &Gains::PAPER_TUNED, 0.0)?;
//! let pm = a.closed_loop.margins.phase_margin_deg.expect("a gain crossover");
//! assert!((pm - 60.36).abs() < 0.01);
//! assert!(a.closed_loop.stable);
//!
//! let webcam = analyze(Axis::Yaw, &PlantParams::PAPER, &Gains::PAPER_TUNED, 33.0)?;
//! assert!(!webcam.closed_loop_with_delay.stable);
//! # Ok::<(), twin::analysis::AnalysisError>(())
//! ```
//!
//! Step the simulation: both axes at the plant rate (10 kHz by default),
//! the yaw aim moved 1 cm to the right of the centre; after half a second
//! of simulated time the dot has settled on it:
//!
//! ```
//! use twin::Axis;
//! use twin::sim::Sim;
//!
//! let config = twin::Config::default();
//! let mut sim = Sim::new(&config)?;
//! let aim_cm = config.screen.center_cm() + 1.0;
//! sim.set_aim(Axis::Yaw, aim_cm)?;
//! while sim.time_s() < 0.5 {
//!     sim.step();
//! }
//! let dot_cm = sim.state().yaw.dot_cm.expect("on the screen");
//! assert!((dot_cm - aim_cm).abs() < 0.01, "{dot_cm}");
//! # Ok::<(), twin::params::InvalidValue>(())
//! ```
//!
//! Read a parameter file (the shipped `config/paper.toml` is
//! [`params::PAPER_TOML`]); a table left out takes the paper's values, a
//! bad value is refused with its key and its line:
//!
//! ```
//! use twin::Config;
//!
//! let plant = "amp_gain = 3.1\namp_tau_s = 0.05\nra_ohm = 1.3\nla_h = 1.4e-3\n\
//!     j_kg_m2 = 1.1e-5\nkb_v_s_per_rad = 0.0678\nkt_nm_per_a = 0.0678\n\
//!     b_nm_s_per_rad = 0.0016\ngear_ratio = 90.0\n";
//! let text = format!(
//!     "[yaw.plant]\n{plant}[yaw.gains]\nkp = 0.05\nki = 0.139\nkd = 0.0016\nn = 343.64\n\
//!      [pitch.plant]\n{plant}"
//! );
//! let config = Config::from_toml(&text, "lab.toml")?;
//! assert_eq!(config.yaw.gains.kp, 0.05);
//! assert_eq!(config.pitch.gains, twin::Gains::PAPER_TUNED);
//!
//! let bad = text.replace("kp = 0.05", "kp = -1");
//! let e = Config::from_toml(&bad, "lab.toml").expect_err("a negative gain");
//! assert!(e.to_string().contains("kp"), "{e}");
//! # Ok::<(), twin::params::ConfigError>(())
//! ```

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
pub mod rng;
pub mod sim;
pub mod stats;
pub mod tune;
pub mod utc;

pub use model::{
    Analysis, LoopAnalysis, LoopModel, PlantAnalysis, Preview, analyze, loop_margins, preview,
};
pub use params::{Axis, Config, Gains, PlantParams, ScreenParams};
