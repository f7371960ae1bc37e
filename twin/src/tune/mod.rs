//! PIDF tuning that explains itself: gains for a target phase margin with
//! the sensor delay in the loop, the crossover chosen as the highest the
//! constraints allow, and with every answer the evidence (the achieved
//! figures, as `laser analyze` computes them) and which constraint bound
//! the crossover.
//!
//! - [`Method::Pidtune`]: a fixed controller shape ([`Shape`]); the
//!   crossover is the highest at which the shape can still supply the
//!   phase needed for the target margin, lowered until the gain margin,
//!   the sensitivity peak and stability with the delay hold.
//! - [`Method::MaxBandwidth`]: the same search over a family of shapes,
//!   keeping the one with the highest crossover.
//! - [`Method::Simc`]: Skogestad's SIMC rule on the plant reduced to an
//!   integrator with one lag and a dead time (half rule), one knob
//!   `tau_c`.

mod robust;
mod search;
mod shape;
mod simc;

use std::f64::consts::TAU;
use std::fmt;

use serde::{Deserialize, Serialize};

pub use robust::{Breaks, Nominal, Robust, tune_robust};
pub use shape::Shape;

use crate::analysis::{Margins, Result, StepInfo, sensitivity_peak};
use crate::model::{LoopModel, analyze, check_delay};
use crate::params::{Axis, Gains, InvalidValue, PlantParams};

/// How the gains are designed.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// A target phase margin at the highest crossover the shape and the
    /// constraints allow.
    #[default]
    Pidtune,
    /// Skogestad's SIMC rule (one time-constant knob, `tau_c`).
    Simc,
    /// The highest crossover over a family of shapes that keeps the phase
    /// margin, the gain margin and the sensitivity peak.
    MaxBandwidth,
}

impl Method {
    /// The names of the methods, as files and the command line spell them.
    pub const NAMES: [&'static str; 3] = ["pidtune", "simc", "max-bandwidth"];
}

impl std::str::FromStr for Method {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        match s {
            "pidtune" => Ok(Method::Pidtune),
            "simc" => Ok(Method::Simc),
            "max-bandwidth" => Ok(Method::MaxBandwidth),
            _ => Err(format!(
                "unknown method `{s}` (expected pidtune, simc or max-bandwidth)"
            )),
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Method::Pidtune => "pidtune",
            Method::Simc => "simc",
            Method::MaxBandwidth => "max-bandwidth",
        })
    }
}

/// What to tune for.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Request {
    /// The design method.
    pub method: Method,
    /// Target phase margin with the delay, deg (`pidtune`,
    /// `max-bandwidth`: reached exactly at the design crossover).
    pub pm_deg: f64,
    /// The crossover, Hz; chosen by the method when left out.
    pub wc_hz: Option<f64>,
    /// The sensor delay in the loop, ms.
    pub delay_ms: f64,
    /// Largest sensitivity peak `Ms`.
    pub ms_max: f64,
    /// Smallest gain margin with the delay, dB.
    pub min_gm_db: f64,
    /// The controller's shape (`pidtune`, and the derivative filter of
    /// `simc`).
    pub shape: Shape,
    /// SIMC's closed-loop time constant, ms (default: the plant's effective
    /// dead time, the "tight" setting).
    pub tau_c_ms: Option<f64>,
    /// The sampling rate of the controller the gains are for, Hz: its
    /// derivative filter's pole `N` stays below the controller's Nyquist
    /// frequency, `pi x rate` rad/s (default: no bound but the largest `N`
    /// accepted).
    pub controller_rate_hz: Option<f64>,
}

impl Default for Request {
    fn default() -> Self {
        Self {
            method: Method::Pidtune,
            pm_deg: 60.0,
            wc_hz: None,
            delay_ms: 0.0,
            ms_max: 1.7,
            min_gm_db: 6.0,
            shape: Shape::default(),
            tau_c_ms: None,
            controller_rate_hz: None,
        }
    }
}

impl Request {
    /// Checks every field.
    pub fn validate(&self) -> std::result::Result<(), InvalidValue> {
        let bad = |key: &str, value: f64, reason| {
            Err(InvalidValue {
                key: key.into(),
                value,
                reason,
            })
        };
        if !(self.pm_deg.is_finite() && self.pm_deg > 0.0 && self.pm_deg < 90.0) {
            return bad(
                "pm_deg",
                self.pm_deg,
                "must be between 0 and 90 deg (a PIDF on an integrating plant)",
            );
        }
        if let Some(wc) = self.wc_hz
            && !(wc.is_finite() && wc > 0.0 && wc <= 1e5)
        {
            return bad("wc_hz", wc, "must be positive and at most 100 kHz");
        }
        check_delay(self.delay_ms)?;
        if !(self.ms_max.is_finite() && self.ms_max > 1.0) {
            return bad("ms_max", self.ms_max, "must be above 1");
        }
        if !self.min_gm_db.is_finite() {
            return bad("min_gm_db", self.min_gm_db, "must be a finite number");
        }
        if let Some(t) = self.tau_c_ms
            && !(t.is_finite() && t > 0.0 && t <= 1e6)
        {
            return bad("tau_c_ms", t, "must be positive and at most 1e6 ms");
        }
        if let Some(f) = self.controller_rate_hz
            && !(f.is_finite() && f > 0.0 && f <= 1e7)
        {
            return bad(
                "controller_rate_hz",
                f,
                "must be positive and at most 1e7 Hz",
            );
        }
        self.shape.validate()
    }
}

/// The targets an answer was designed for.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Targets {
    /// Phase margin with the delay, deg.
    pub pm_deg: f64,
    /// The crossover asked for, Hz (`None`: chosen).
    pub wc_hz: Option<f64>,
    /// Largest sensitivity peak.
    pub ms_max: f64,
    /// Smallest gain margin with the delay, dB.
    pub min_gm_db: f64,
    /// The delay in the loop, ms.
    pub delay_ms: f64,
}

/// What the gains achieve: the figures of `laser analyze --delay-ms` for
/// them, and the sensitivity peak.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Achieved {
    /// Margins without the delay.
    pub margins: Margins,
    /// Margins with the delay.
    pub margins_with_delay: Margins,
    /// Whether the loop with the delay is stable.
    pub stable_with_delay: bool,
    /// Sensitivity peak with the delay (`None` when unstable).
    pub ms: Option<f64>,
    /// The delay the loop tolerates (without the delay in force), ms.
    pub delay_margin_ms: Option<f64>,
    /// Closed-loop unit step (without the delay).
    pub step: Option<StepInfo>,
}

/// Which constraint set the crossover.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Bound {
    /// The shape's largest lead: above this crossover it cannot supply the
    /// phase the target margin needs.
    Phase,
    /// The gain margin with the delay.
    GainMargin,
    /// The sensitivity peak.
    Sensitivity,
    /// Stability with the delay.
    Stability,
    /// Another gain crossover with a smaller phase margin.
    PhaseMargin,
    /// The crossover was given.
    Given,
    /// The SIMC rule's time constant.
    TauC,
    /// The controller's sampling: the derivative filter's pole stays below
    /// its Nyquist frequency.
    Sampling,
}

impl fmt::Display for Bound {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.words())
    }
}

impl Bound {
    /// The constraint in words.
    #[must_use]
    pub fn words(self) -> &'static str {
        match self {
            Bound::Phase => "the shape's largest lead",
            Bound::GainMargin => "the gain margin",
            Bound::Sensitivity => "the sensitivity peak",
            Bound::Stability => "stability with the delay",
            Bound::PhaseMargin => "the phase margin at another crossover",
            Bound::Given => "the crossover asked for",
            Bound::TauC => "SIMC's tau_c",
            Bound::Sampling => {
                "the controller's sampling (the derivative filter below its Nyquist frequency)"
            }
        }
    }
}

/// A design: the gains and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Proposal {
    /// The axis tuned.
    pub axis: Axis,
    /// The method used.
    pub method: Method,
    /// The gains.
    pub gains: Gains,
    /// The targets.
    pub targets: Targets,
    /// The figures the gains achieve.
    pub achieved: Achieved,
    /// The crossover designed for, Hz (the achieved one is in
    /// `achieved.margins_with_delay`).
    pub design_wc_hz: f64,
    /// The shape of the gains.
    pub shape: Shape,
    /// The constraint that set the crossover.
    pub bound_by: Bound,
    /// Why this crossover, in words.
    pub why: String,
}

/// The answer to a tuning request: `{"ok": true, ..the proposal..}` or
/// `{"ok": false, "error": .., "best": ..}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Tuned {
    /// Whether the targets were met.
    pub ok: bool,
    /// The design (when `ok`).
    #[serde(flatten, default, skip_serializing_if = "Option::is_none")]
    pub proposal: Option<Proposal>,
    /// Which constraint cannot be met (when not `ok`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The best design found (when not `ok`), with its figures.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best: Option<Box<Proposal>>,
    /// What the design gives over the units the data allows (a design
    /// for them, `laser tune --robust`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robust: Option<Box<Robust>>,
}

impl Tuned {
    fn met(p: Proposal) -> Self {
        Self {
            ok: true,
            proposal: Some(p),
            error: None,
            best: None,
            robust: None,
        }
    }

    fn failed(error: String, best: Option<Proposal>) -> Self {
        Self {
            ok: false,
            proposal: None,
            error: Some(error),
            best: best.map(Box::new),
            robust: None,
        }
    }

    /// The proposal, met or best.
    #[must_use]
    pub fn gains(&self) -> Option<Gains> {
        self.proposal
            .as_ref()
            .or(self.best.as_deref())
            .map(|p| p.gains)
    }
}

/// Tunes one axis of `plant` for `req`. Errors are bad inputs; a design
/// that cannot meet the targets is a [`Tuned`] with `ok: false`.
pub fn tune(axis: Axis, plant: &PlantParams, req: &Request) -> Result<Tuned> {
    plant.validate()?;
    req.validate()?;
    let model = search::Model::new(plant, req.delay_ms * 1e-3, req.controller_rate_hz)?;
    let design = match req.method {
        Method::Pidtune => search::pidtune(&model, req, req.shape),
        Method::MaxBandwidth => search::max_bandwidth(&model, req),
        Method::Simc => simc::design(&model, req),
    }?;
    finish(axis, plant, req, design)
}

/// A design before its figures: gains, crossover, bound, and the failure
/// when the targets were not met.
#[derive(Debug, Clone)]
struct Design {
    gains: Option<Gains>,
    wc: f64,
    shape: Shape,
    bound_by: Bound,
    why: String,
    failure: Option<String>,
}

/// The figures of a design, as `laser analyze` computes them.
fn finish(axis: Axis, plant: &PlantParams, req: &Request, d: Design) -> Result<Tuned> {
    let Some(gains) = d.gains else {
        let error = d.failure.unwrap_or_else(|| "no design".to_owned());
        return Ok(Tuned::failed(error, None));
    };
    let a = analyze(axis, plant, &gains, req.delay_ms)?;
    let open = LoopModel::paper(plant, &gains).open_loop();
    let stable = a.closed_loop_with_delay.stable;
    let ms = if stable {
        sensitivity_peak(&open, req.delay_ms * 1e-3)?.map(|p| p.ms)
    } else {
        None
    };
    let proposal = Proposal {
        axis,
        method: req.method,
        gains,
        targets: Targets {
            pm_deg: req.pm_deg,
            wc_hz: req.wc_hz,
            ms_max: req.ms_max,
            min_gm_db: req.min_gm_db,
            delay_ms: req.delay_ms,
        },
        achieved: Achieved {
            margins: a.closed_loop.margins,
            margins_with_delay: a.margins_with_delay,
            stable_with_delay: stable,
            ms,
            delay_margin_ms: a.closed_loop.delay_margin_ms,
            step: a.closed_loop.step,
        },
        design_wc_hz: d.wc / TAU,
        shape: Shape::of(&gains).unwrap_or(d.shape),
        bound_by: d.bound_by,
        why: d.why,
    };
    Ok(match d.failure {
        None => Tuned::met(proposal),
        Some(e) => Tuned::failed(e, Some(proposal)),
    })
}

#[cfg(test)]
mod tests;
