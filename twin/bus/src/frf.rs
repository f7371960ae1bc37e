//! `twin/frf/<axis>`: a measured frequency response (`laser frf`), line
//! by line beside the model's, with the margins read off the measured
//! loop.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::excite::ExciteMsg;
use twin::frf::{FrfPoint, MeasuredMargins};
use twin::params::{Axis, Gains};

/// Where the response is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// The twin's states.
    #[default]
    Twin,
    /// The hardware's telemetry.
    Hw,
}

impl std::str::FromStr for Source {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "twin" => Ok(Source::Twin),
            "hw" => Ok(Source::Hw),
            _ => Err(format!("unknown source `{s}` (expected twin or hw)")),
        }
    }
}

impl std::fmt::Display for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Source {
    /// The names of the sources, as the command line spells them.
    pub const NAMES: [&'static str; 2] = ["twin", "hw"];

    /// `twin` or `hw`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Source::Twin => "twin",
            Source::Hw => "hw",
        }
    }
}

/// The model's loop at one line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ModelPoint {
    /// Magnitude, dB.
    pub mag_db: f64,
    /// Phase, deg (unwrapped along the lines).
    pub phase_deg: f64,
}

/// One excited frequency.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Line {
    /// Frequency, Hz.
    pub freq_hz: f64,
    /// The closed loop from the aim point to the measured dot.
    pub closed: Option<FrfPoint>,
    /// The loop (with its delay).
    pub open: FrfPoint,
    /// The plant: command to laser angle (rad/V) for `twin`, command to
    /// motor speed (rad/s/V) for `hw`.
    pub plant: Option<FrfPoint>,
    /// The model's loop for the same gains and delay.
    pub model: ModelPoint,
}

/// The model's margins for the same gains and delay, as
/// [`twin::analysis::DelayedStability`] defines them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ModelMargins {
    /// Phase margin, deg.
    pub phase_margin_deg: Option<f64>,
    /// Gain crossover, Hz.
    pub crossover_hz: Option<f64>,
    /// Gain margin, dB.
    pub gain_margin_db: Option<f64>,
    /// Phase crossover, Hz.
    pub phase_crossover_hz: Option<f64>,
    /// Whether the model's closed loop with the delay is stable (Nyquist
    /// criterion).
    #[serde(default)]
    pub stable: Option<bool>,
    /// The model's closed-loop poles in the right half-plane, with the
    /// delay.
    #[serde(default)]
    pub unstable_poles: Option<usize>,
}

/// A measured frequency response, with the model's beside it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FrfResult {
    /// The unit.
    pub unit: String,
    /// The axis.
    pub axis: Axis,
    /// Twin or hardware.
    pub source: Source,
    /// The excitation.
    pub excite: ExciteMsg,
    /// The gains in force.
    pub gains: Gains,
    /// The loop delay of the measured loop and of the model beside it, ms:
    /// the twin's equivalent delay, or for `hw` the one given
    /// (`--delay-ms`, by default the twin's).
    pub delay_ms: f64,
    /// Per excited frequency.
    pub lines: Vec<Line>,
    /// Margins read off the measured loop.
    pub measured: MeasuredMargins,
    /// The model's margins (exact, with the delay).
    pub model: ModelMargins,
    /// What the user should know about this measurement.
    pub notes: Vec<String>,
}
