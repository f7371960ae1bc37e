//! What the identification reports: each parameter's estimate with its
//! uncertainty and what limits it, the camera's latency, the fit.

use std::collections::BTreeMap;

use serde::Serialize;

use super::Param;
use super::fit::Plan;
use crate::params::PlantParams;

/// One parameter's estimate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Estimate {
    /// The value, in the unit of its key.
    pub value: f64,
    /// Its standard deviation, same unit; `None` when fixed, held or not
    /// determined by the data.
    pub std: Option<f64>,
    /// Whether the data determine it (relative standard deviation at most
    /// 0.5, and not held at the start file's value).
    pub identifiable: bool,
    /// Kept at the start file's value on request.
    pub fixed: bool,
    /// What limits the estimate, if anything.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// The camera's latency.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LatencyEstimate {
    /// From the laser's angle to the frame's use (fitted latency plus the
    /// delivery delay), ms; where the search ended when not measured.
    pub value: f64,
    /// Its standard deviation, ms (the shift's and the delivery's);
    /// `None` when the fit has no curvature.
    pub std: Option<f64>,
    /// Whether the frames determine it. When not, `note` says why, and
    /// no parameter file should carry it.
    pub measured: bool,
    /// Why it is not measured, or what to know about the value.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// The camera's frames of the axis: what the twin's `[sim]` takes beside
/// the latency.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CameraFrames {
    /// Frames of this axis given.
    pub frames: usize,
    /// Frames the latency was fitted from (inside the telemetry by the
    /// search range); 0 when none could be.
    pub used: usize,
    /// Frame rate, Hz: the inverse of the median interval of the stamps.
    pub rate_hz: f64,
    /// Every position is a whole number of pixels (a camera that
    /// quantises).
    pub whole_px: bool,
    /// RMS of the positions about the fitted angle, px; `None` when the
    /// latency was not fitted.
    pub residual_px: Option<f64>,
}

/// Why a fit is not to be trusted (a parameter file should not be written
/// from it).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FitProblem {
    /// A fitted parameter went to 0 or infinity, or further than a factor
    /// of 1e4 from the start file's value: the fit failed.
    RanOff {
        /// The parameter.
        param: Param,
        /// Where it went, in the unit of its key.
        value: f64,
        /// The start file's value.
        start: f64,
    },
    /// A signal's residuals are mostly model error, not noise: what the
    /// model lacks (friction, a limit, a delay, a resonance) biases the
    /// estimates, and their standard deviations are too small.
    Misfit {
        /// The signal's key (`v_out`, `current_a`, `omega_rad_s`).
        channel: &'static str,
        /// Its normalised RMS error, %.
        nrmse_pct: f64,
        /// Lag-1 autocorrelation of its residuals (white noise: about 0).
        lag1: f64,
    },
    /// `v_out` is held flat at a level the start file's amplifier does not
    /// clip at.
    Clipped {
        /// The level, V (either sign).
        limit_v: f64,
        /// Samples the amplifier holds there, %.
        clipped_pct: f64,
        /// The start file's `amp_limit_v`, V.
        start_limit_v: Option<f64>,
    },
}

impl std::fmt::Display for FitProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FitProblem::RanOff {
                param,
                value,
                start,
            } => write!(
                f,
                "{param} ran off to {value:.3e} (start {start:.3e}): the fit failed; the data do \
                 not fit this model (see the other problems), or --fix {param} at a known value"
            ),
            FitProblem::Misfit {
                channel,
                nrmse_pct,
                lag1,
            } => write!(
                f,
                "the model does not explain {channel}: its residuals (NRMSE {nrmse_pct:.2} %) \
                 are model error, not noise (lag-1 autocorrelation {lag1:.2}; noise gives about \
                 0): friction, a limit, a delay or a resonance the model lacks biases the \
                 estimates, and their standard deviations are too small"
            ),
            FitProblem::Clipped {
                limit_v,
                clipped_pct,
                start_limit_v,
            } => {
                let had = start_limit_v.map_or_else(|| "none".to_owned(), |l| format!("{l:.4e} V"));
                write!(
                    f,
                    "v_out is clipped at +-{limit_v:.4e} V ({clipped_pct:.1} % of the samples) \
                     but the start file's amp_limit_v is {had}: the estimates are fitted with \
                     the clip; set amp_limit_v = {limit_v:.4e} in the axis's [plant] of the \
                     start file (--config) and run again"
                )
            }
        }
    }
}

/// What [`identify`](super::identify) found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Identified {
    /// Telemetry samples used.
    pub samples: usize,
    /// Every fitted parameter, keyed by its parameter-file key.
    pub params: BTreeMap<Param, Estimate>,
    /// Camera latency, when frames were given.
    pub camera_latency_ms: Option<LatencyEstimate>,
    /// Dot position per laser angle, px/rad, when the latency was
    /// fitted.
    pub camera_scale_px_per_rad: Option<f64>,
    /// The camera's frame rate and quantisation, when frames of the axis
    /// were given.
    pub camera: Option<CameraFrames>,
    /// Normalised RMS error of each measured signal, %: `100 rms(measured -
    /// model) / std(measured)`, the whole plant simulated from `v_cmd`
    /// (keys `v_out`, `current_a`, `omega_rad_s`, `camera_px`).
    pub fit_pct: BTreeMap<&'static str, f64>,
    /// The start file's plant with the fitted values put in.
    pub plant: PlantParams,
    /// What the caller should know about the data or the fit.
    pub warnings: Vec<String>,
    /// Why the fit is not to be trusted; empty for a fit whose residuals
    /// are noise.
    pub problems: Vec<FitProblem>,
    /// The correlations of the fitted parameters' errors, by pair
    /// (`"j_kg_m2,b_nm_s_per_rad"`), of those with a standard deviation
    /// (from the same covariance, of their logarithms).
    pub correlations: BTreeMap<String, f64>,
    /// The residuals behind `fit_pct` (measured minus model), `(t_s,
    /// residual)` in the signal's unit, every n-th sample so that each
    /// has at most [`RESIDUAL_POINTS`]: what a plot of the fit draws.
    /// Not in the JSON.
    #[serde(skip)]
    pub residuals: BTreeMap<&'static str, Vec<(f64, f64)>>,
}

/// Most residuals [`Identified::residuals`] keeps of a signal.
pub const RESIDUAL_POINTS: usize = 2000;

impl Identified {
    /// Whether nothing flags the fit: no [`FitProblem`].
    #[must_use]
    pub fn trusted(&self) -> bool {
        self.problems.is_empty()
    }
}
/// A relative standard deviation above this flags a parameter as not
/// identifiable.
const MAX_RELATIVE_STD: f64 = 0.5;

/// The estimates of every parameter from the fitted plant and the
/// standard deviations of the free log-parameters.
pub(super) fn estimates(
    plan: &Plan,
    plant: &PlantParams,
    log_std: &BTreeMap<Param, Option<f64>>,
    has_i: bool,
) -> BTreeMap<Param, Estimate> {
    let scale_held = plan.held.contains_key(&Param::AmpGain);
    let mut out = BTreeMap::new();
    for p in Param::ALL {
        let value = p.get(plant);
        let mut notes = Vec::new();
        let (std, mut identifiable) = if plan.fixed.contains(&p) {
            (None, true)
        } else if let Some(note) = plan.held.get(&p) {
            notes.push(note.clone());
            (None, false)
        } else {
            let q = if plan.tie && p == Param::Kt {
                notes.push("tied to kb_v_s_per_rad (Kt = Kb in SI units)".to_owned());
                Param::Kb
            } else {
                p
            };
            let std = log_std.get(&q).copied().flatten();
            match std {
                Some(s) => (Some(value * s), true),
                None => {
                    notes
                        .push("the fit does not depend on it: not determined by these data".into());
                    (None, false)
                }
            }
        };
        if let Some(s) = std
            && s > MAX_RELATIVE_STD * value
        {
            identifiable = false;
            notes.push(format!(
                "relative standard deviation {:.0} % is above {:.0} %",
                100.0 * s / value,
                100.0 * MAX_RELATIVE_STD
            ));
        }
        let conditional = |on: &str| format!("conditional on {on} kept from the start file");
        if !plan.fixed.contains(&p) && !plan.held.contains_key(&p) {
            if !has_i && matches!(p, Param::J | Param::B | Param::Kt | Param::Kb) {
                notes.push(conditional("ra_ohm and la_h (no current telemetry)"));
            }
            if scale_held && !matches!(p, Param::AmpTau) {
                notes.push(conditional("amp_gain (no amplifier output telemetry)"));
            }
            if plan.held.contains_key(&Param::J) && matches!(p, Param::Kt | Param::B) {
                notes.push(conditional("j_kg_m2 (Kt, J and b scale together)"));
            }
        }
        out.insert(
            p,
            Estimate {
                value,
                std,
                identifiable,
                fixed: plan.fixed.contains(&p),
                note: (!notes.is_empty()).then(|| notes.join("; ")),
            },
        );
    }
    out
}
