//! Payloads of an excitation experiment: `cmd/excite` (start or stop one)
//! and `twin/excite` (what is injected, when, on which grid), so that a
//! recording explains itself.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use twin::excite::{ExciteSpec, Signal};
use twin::params::Axis;

/// The axes an excitation drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum AxisChoice {
    /// The horizontal axis.
    #[default]
    Yaw,
    /// The vertical axis.
    Pitch,
    /// Both, with the same signal.
    Both,
}

impl AxisChoice {
    /// Whether `axis` is driven.
    #[must_use]
    pub fn covers(self, axis: Axis) -> bool {
        matches!(
            (self, axis),
            (AxisChoice::Both, _) | (AxisChoice::Yaw, Axis::Yaw) | (AxisChoice::Pitch, Axis::Pitch)
        )
    }

    /// `yaw`, `pitch` or `both`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            AxisChoice::Yaw => "yaw",
            AxisChoice::Pitch => "pitch",
            AxisChoice::Both => "both",
        }
    }

    /// The axes driven.
    #[must_use]
    pub fn axes(self) -> Vec<Axis> {
        Axis::ALL.into_iter().filter(|a| self.covers(*a)).collect()
    }
}

impl std::str::FromStr for AxisChoice {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "yaw" => Ok(Self::Yaw),
            "pitch" => Ok(Self::Pitch),
            "both" => Ok(Self::Both),
            _ => Err(format!("unknown axis `{s}`: expected yaw, pitch or both")),
        }
    }
}

/// Where the signal goes in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Inject {
    /// Added to the aim point (the loop's reference, in cm): what follows
    /// the twin's aim point (an emulated or real gimbal) gets it too. The
    /// closed loop `T = y/r` is measured.
    #[default]
    Aim,
    /// Added to the controller's output (in V), at its samples: the plant
    /// and the loop `L = -c/u` are measured inside the loop.
    Command,
}

impl Inject {
    /// `aim` or `command`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Inject::Aim => "aim",
            Inject::Command => "command",
        }
    }
}

impl std::str::FromStr for Inject {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "aim" => Ok(Self::Aim),
            "command" => Ok(Self::Command),
            _ => Err(format!("unknown injection `{s}`: expected aim or command")),
        }
    }
}

/// `cmd/excite` request: start an excitation (every field may be left
/// out: a multisine of 1 cm from 0.5 to 20 Hz on yaw's aim point), or end
/// the one running with `{"stop": true}`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ExciteRequest {
    /// End the excitation running (the other fields are then ignored).
    #[serde(default)]
    pub stop: bool,
    /// `yaw` (default), `pitch` or `both`.
    #[serde(default)]
    pub axis: AxisChoice,
    /// `aim` (default) or `command`.
    #[serde(default)]
    pub inject: Inject,
    /// `multisine` (default), `chirp`, `prbs` or `steps`.
    #[serde(default)]
    pub signal: Option<Signal>,
    /// Band, Hz, `[lo, hi]` (default `[0.5, 20]`).
    #[serde(default)]
    pub band_hz: Option<[f64; 2]>,
    /// Peak amplitude on the aim point, cm (default 1).
    #[serde(default)]
    pub amplitude_cm: Option<f64>,
    /// Peak amplitude of a command excitation, V (default: the command
    /// that an aim error of `amplitude_cm` gives through Kp).
    #[serde(default)]
    pub amplitude_v: Option<f64>,
    /// Multisine periods measured (default 6; one more is played first).
    #[serde(default)]
    pub periods: Option<u32>,
    /// Length of a chirp, PRBS or steps, s (default 20).
    #[serde(default)]
    pub duration_s: Option<f64>,
    /// Seed of a PRBS (default 1).
    #[serde(default)]
    pub seed: Option<u64>,
}

impl ExciteRequest {
    /// The signal asked for, the defaults filled in (not yet checked).
    #[must_use]
    pub fn spec(&self) -> ExciteSpec {
        let d = ExciteSpec::default();
        ExciteSpec {
            signal: self.signal.unwrap_or(d.signal),
            band_hz: self.band_hz.unwrap_or(d.band_hz),
            amplitude_cm: self.amplitude_cm.unwrap_or(d.amplitude_cm),
            periods: self.periods.unwrap_or(d.periods),
            duration_s: self.duration_s.or(d.duration_s),
            seed: self.seed.unwrap_or(d.seed),
        }
    }
}

/// `twin/excite`: an excitation, published when it starts, once a second
/// while it runs and when it ends; also the reply of `cmd/excite`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ExciteMsg {
    /// One more for each excitation the twin starts, from 1.
    pub seq: u64,
    /// Running now.
    pub active: bool,
    /// The axes driven.
    pub axis: AxisChoice,
    /// Where the signal goes in.
    pub inject: Inject,
    /// The signal.
    pub spec: ExciteSpec,
    /// A command excitation's peak, V (the signal's cm are scaled to it).
    pub amplitude_v: Option<f64>,
    /// When it started, s of twin time (`t_s` of `twin/state`).
    pub start_s: f64,
    /// When it ends (or ended), s of twin time.
    pub end_s: f64,
    /// A multisine's period, s.
    pub period_s: Option<f64>,
    /// Time from the start before the measured periods, s.
    pub settle_s: f64,
    /// A multisine's lines, Hz.
    pub lines_hz: Vec<f64>,
    /// Why it ended: `finished`, `stopped`, `replaced` (by another),
    /// `reset` or `parameters` (`null` while it runs).
    pub ended_by: Option<String>,
}

/// `cmd/excite` reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ExciteReply {
    /// Always true.
    pub ok: bool,
    /// The excitation started or stopped.
    pub excite: ExciteMsg,
}
