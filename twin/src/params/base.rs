//! The `[base]` table: how the platform under the gimbal moves (profiles
//! and their behaviour are in `crate::base`; the spec syntax and its serde
//! form in `crate::base::BaseSpec`).

use serde::{Deserialize, Serialize};

/// Most sine components of one profile.
pub const MAX_SINES: usize = 8;

/// Lines of a random profile (equal power each, phases from the seed).
pub const RANDOM_LINES: usize = 64;

/// An axis of the base: x (roll, along the line of sight at rest), y
/// (pitch), z (yaw).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum BaseAxis {
    /// Roll: about the line of sight at rest; it does not move the dot.
    X,
    /// Pitch: moves the dot vertically (the pitch axis's disturbance).
    Y,
    /// Yaw: moves the dot horizontally (the yaw axis's disturbance).
    #[default]
    Z,
}

/// One sine of the base's attitude: `deg sin(2 pi f t)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Sine {
    /// Frequency, Hz.
    pub hz: f64,
    /// Amplitude of the angle, deg.
    pub deg: f64,
}

/// How the base moves (a profile that needs no samples; a measured series
/// is [`BaseSeries`](crate::base::BaseSeries)).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum BaseMotion {
    /// The base does not move (the paper's case).
    #[default]
    Still,
    /// A sum of sines of the attitude about one base axis.
    Sines {
        /// The axis.
        axis: BaseAxis,
        /// How many of `parts` are used.
        count: usize,
        /// The sines.
        parts: [Sine; MAX_SINES],
    },
    /// The rates an IMU on the platform measures, live (`hw/imu` on the
    /// bus): the twin holds the newest sample.
    Imu,
    /// Band-limited random rates about one base axis: flat from `lo_hz` to
    /// `hi_hz` with `rms_dps` of rate, as [`RANDOM_LINES`] lines of equal
    /// power with phases drawn from `seed`.
    Random {
        /// The axis.
        axis: BaseAxis,
        /// Lowest frequency, Hz.
        lo_hz: f64,
        /// Highest frequency, Hz.
        hi_hz: f64,
        /// RMS of the rate, deg/s.
        rms_dps: f64,
        /// Seed of the phases.
        seed: u64,
    },
}

/// The `[base]` table: how the platform moves, and whether the measured
/// base rates are fed forward into the gimbal rates.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct BaseParams {
    /// The profile (in the syntax of `--base`: `still`,
    /// `sine:axis=z,f=2,deg=1`, `sines:..`, `random:..`); `still` when left
    /// out.
    pub profile: BaseMotion,
    /// Indirect stabilisation: the base rates, as an IMU on the platform
    /// measures them, fed forward into the gimbal rate commands.
    pub feedforward: bool,
}
