//! Payloads of the hardware side: what amplifiers and the camera report,
//! and what the bridge makes of them.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// `hw/amp/<axis>`: one sample of a servo amplifier's telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HwAmp {
    /// Hardware time, s (any origin, increasing).
    pub t_s: f64,
    /// Command voltage into the amplifier, V.
    pub v_cmd: f64,
    /// Amplifier output voltage, V.
    pub v_out: f64,
    /// Armature current, A.
    pub current_a: f64,
    /// Motor speed, rad/s.
    pub omega_rad_s: f64,
}

/// `hw/camera`: one frame of the camera's blob tracker.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HwCamera {
    /// Capture time, s (the amplifiers' clock).
    pub t_s: f64,
    /// Frame number, increasing.
    pub frame: u64,
    /// Dot position, px from the left (`null` when not found).
    pub x_px: Option<f64>,
    /// Dot position, px from the bottom (`null` when not found).
    pub y_px: Option<f64>,
    /// Whether the tracker found the dot.
    pub found: bool,
}

/// Whether a source of telemetry is there.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Presence {
    /// Never heard from.
    Absent,
    /// Heard from within its timeout.
    Live,
    /// Heard from, but not within its timeout.
    Stale,
}

/// What was refused from a source, by reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub struct Rejected {
    /// Not a valid message at all (garbage, bad JSON, wrong size).
    pub malformed: u64,
    /// A field that is NaN or infinite.
    pub non_finite: u64,
    /// A timestamp not after the previous one of the same stream.
    pub out_of_order: u64,
    /// Over the source's rate limit.
    pub flood: u64,
    /// Dropped before the bridge's core looked at it: its queue was full
    /// (the core behind, or more queued bytes than the bridge holds).
    #[serde(default)]
    pub queue_full: u64,
}

impl Rejected {
    /// All refused messages.
    #[must_use]
    pub fn total(&self) -> u64 {
        self.malformed + self.non_finite + self.out_of_order + self.flood + self.queue_full
    }
}

/// One input of the bridge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SourceStatus {
    /// Its name (`zenoh`, `udp:0.0.0.0:9870`, `csv:trace.csv`).
    pub name: String,
    /// Live, stale or absent.
    pub presence: Presence,
    /// Messages accepted and passed on.
    pub accepted: u64,
    /// Messages refused, by reason.
    pub rejected: Rejected,
    /// The last reason a message was refused.
    pub last_error: Option<String>,
    /// Seconds since the last accepted message (`null`: never).
    pub age_s: Option<f64>,
    /// Times its clock restarted (jumped back far, or went on behind the
    /// last accepted time): its streams and the model started again.
    #[serde(default)]
    pub restarts: u64,
}

/// How the bridge compares the hardware with the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum BridgeMode {
    /// The model's plant is driven by the measured amplifier command; the
    /// residual is measured minus predicted (the paper's model check).
    #[default]
    Follow,
    /// The twin runs its own controller on the same aim point; the residual
    /// is between the two closed-loop pixel responses.
    Shadow,
}

/// `bridge/status`: the bridge and its sources, once a second.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BridgeStatus {
    /// Mode of comparison.
    pub mode: BridgeMode,
    /// Seconds since the bridge started.
    pub uptime_s: f64,
    /// Every input.
    pub sources: Vec<SourceStatus>,
}

/// The comparison for one axis.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct AxisResidual {
    /// Measured motor speed, rad/s.
    pub omega_measured: Option<f64>,
    /// The model's motor speed, rad/s.
    pub omega_predicted: Option<f64>,
    /// Measured minus predicted, rad/s.
    pub omega_residual: Option<f64>,
    /// Measured dot position, px.
    pub px_measured: Option<f64>,
    /// The model's dot position, px.
    pub px_predicted: Option<f64>,
    /// Measured minus predicted, px.
    pub px_residual: Option<f64>,
}

/// `bridge/residual`: hardware against model, at each amplifier sample or
/// camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Residual {
    /// Hardware time, s.
    pub t_s: f64,
    /// Mode of comparison.
    pub mode: BridgeMode,
    /// Horizontal axis.
    pub yaw: AxisResidual,
    /// Vertical axis.
    pub pitch: AxisResidual,
}
