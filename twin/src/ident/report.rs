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
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatencyEstimate {
    /// From the laser's angle to the frame's use (fitted latency plus the
    /// delivery delay), ms.
    pub value: f64,
    /// Its standard deviation, ms; `None` when the fit has no curvature.
    pub std: Option<f64>,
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
    /// Dot position per laser angle, px/rad, when frames were given.
    pub camera_scale_px_per_rad: Option<f64>,
    /// Normalised RMS error of each measured signal, %: `100 rms(measured -
    /// model) / std(measured)`, the whole plant simulated from `v_cmd`
    /// (keys `v_out`, `current_a`, `omega_rad_s`, `camera_px`).
    pub fit_pct: BTreeMap<&'static str, f64>,
    /// The start file's plant with the fitted values put in.
    pub plant: PlantParams,
    /// What the caller should know about the data or the fit.
    pub warnings: Vec<String>,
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
