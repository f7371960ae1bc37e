//! A clipping amplifier seen in its telemetry: `v_out` flat at a level
//! where the fitted lag would go on, which the start file's limit does
//! not explain.

use nalgebra::DVector;

use super::data::Prepared;
use super::lm::{self, LmOptions};
use super::model::simulate_amp;
use crate::params::PlantParams;

/// The amplifier's limit found in `v_out`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Clip {
    /// The level `v_out` is held at, V (either sign).
    pub limit_v: f64,
    /// Samples the fitted amplifier holds at the limit, %.
    pub clipped_pct: f64,
    /// Amplifier gain fitted with that limit, V/V.
    pub amp_gain: f64,
    /// Amplifier time constant fitted with that limit, s.
    pub amp_tau_s: f64,
}

/// A limited amplifier must explain `v_out` at least this much better
/// (ratio of the sums of squared errors) than the fitted one without it.
const BETTER: f64 = 0.5;

/// Fewest samples at the limit, % of the record, for a clip to count.
const MIN_CLIPPED_PCT: f64 = 0.5;

/// The amplifier's errors on `v_out` at every sample after each
/// segment's first.
fn errors(p: &PlantParams, data: &Prepared) -> Vec<f64> {
    let v = simulate_amp(p, data);
    data.segments
        .iter()
        .flat_map(|s| s.start + 1..s.end)
        .map(|k| data.amp.v_out[k] - v[k])
        .collect()
}

/// Fits gain, lag and a symmetric limit to `v_out` from `p` (the
/// amplifier fitted with the start file's limit), the limit starting at
/// the 99th percentile of `|v_out|`. A clip when that explains `v_out`
/// much better than `p` does and holds at least
/// [`MIN_CLIPPED_PCT`] of the samples at the limit; `None` otherwise
/// (also when the start file's limit already explains it).
pub(super) fn detect(p: &PlantParams, data: &Prepared) -> Option<Clip> {
    let before: f64 = errors(p, data).iter().map(|e| e * e).sum();
    let magnitudes: Vec<f64> = data.amp.v_out.iter().map(|v| v.abs()).collect();
    let start = crate::stats::percentile(&magnitudes, 0.99)?;
    if !(before > 0.0 && start > 0.0) {
        return None;
    }
    let n = data.segments.iter().map(|s| s.len() - 1).sum::<usize>();
    let sigma = (before / n as f64).sqrt();
    let with = |x: &DVector<f64>| PlantParams {
        amp_gain: x[0].exp(),
        amp_tau_s: x[1].exp(),
        amp_limit_v: Some(x[2].exp()),
        ..*p
    };
    let residuals = |x: &DVector<f64>| {
        let e = errors(&with(x), data);
        Some(DVector::from_iterator(e.len(), e.iter().map(|v| v / sigma)))
    };
    let x0 = DVector::from_vec(vec![p.amp_gain.ln(), p.amp_tau_s.ln(), start.ln()]);
    let report = lm::minimize(residuals, x0, &LmOptions::new().max_iterations(60)).ok()?;
    let fitted = with(&report.x);
    let limit_v = fitted.amp_limit_v?;
    let after = report.cost * sigma * sigma;
    let v = simulate_amp(&fitted, data);
    let held = data
        .segments
        .iter()
        .flat_map(|s| s.start + 1..s.end)
        .filter(|&k| v[k].abs() >= limit_v * (1.0 - 1e-9))
        .count();
    let clipped_pct = 100.0 * held as f64 / n as f64;
    (after < BETTER * before && clipped_pct >= MIN_CLIPPED_PCT).then_some(Clip {
        limit_v,
        clipped_pct,
        amp_gain: fitted.amp_gain,
        amp_tau_s: fitted.amp_tau_s,
    })
}
