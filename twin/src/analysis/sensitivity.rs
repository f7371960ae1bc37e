//! The peak of the sensitivity function `S = 1/(1 + L e^{-sT})`: how close
//! the Nyquist curve comes to -1, the robustness figure a tuner bounds.

use std::f64::consts::{PI, TAU};

use nalgebra::Complex;
use serde::{Deserialize, Serialize};

use super::delay::check_delay_s;
use super::{Result, TransferFunction};

/// The largest `|S(jw)|` and where it is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SensitivityPeak {
    /// `Ms = max |1/(1 + L(jw) e^{-jwT})|`; 1/Ms is the distance from the
    /// Nyquist curve to -1.
    pub ms: f64,
    /// Frequency of the peak, Hz.
    pub hz: f64,
}

/// Below this loop gain the sensitivity is under `1/(1 - 0.05)`: no peak
/// worth finding lies beyond the last frequency where `|L|` exceeds it.
const NEGLIGIBLE_GAIN: f64 = 0.05;

/// Points per decade of the scan.
const PER_DECADE: f64 = 200.0;

/// Points per half-turn of the delay's phase (`pi / T` rad/s).
const PER_DELAY_TURN: f64 = 16.0;

/// The sensitivity peak of `l * e^{-s delay_s}` under unity negative
/// feedback, over `w > 0`. Meaningful for a stable closed loop only (an
/// unstable one has no finite sensitivity to speak of); `None` for a loop
/// of zero gain.
pub fn sensitivity_peak(l: &TransferFunction, delay_s: f64) -> Result<Option<SensitivityPeak>> {
    check_delay_s(delay_s)?;
    if l.num().is_zero() {
        return Ok(None);
    }
    let s_abs = |w: f64| -> f64 {
        let lw = l.freq_response(w) * Complex::from_polar(1.0, -w * delay_s);
        1.0 / (Complex::new(1.0, 0.0) + lw).norm()
    };
    let (w_lo, w_hi) = scan_range(l);
    let ratio = 10f64.powf(1.0 / PER_DECADE);
    let max_linear = if delay_s > 0.0 {
        PI / delay_s / PER_DELAY_TURN
    } else {
        f64::INFINITY
    };
    // March up in steps that are fine both on a log scale and against the
    // delay's rotation, then refine around the best point.
    let mut ws = vec![w_lo];
    while let Some(&w) = ws.last() {
        if w >= w_hi {
            break;
        }
        ws.push((w * ratio).min(w + max_linear));
    }
    let values: Vec<f64> = ws.iter().map(|&w| s_abs(w)).collect();
    let i = (0..values.len())
        .max_by(|&a, &b| values[a].total_cmp(&values[b]))
        .unwrap_or(0);
    let lo = ws[i.saturating_sub(1)];
    let hi = ws[(i + 1).min(ws.len() - 1)];
    let refined = super::golden_max(s_abs, lo, hi, 1e-12 * hi.abs());
    let (ms, w_peak) = if s_abs(refined) >= values[i] {
        (s_abs(refined), refined)
    } else {
        (values[i], ws[i])
    };
    Ok(Some(SensitivityPeak {
        ms,
        hz: w_peak / TAU,
    }))
}

/// From well below the loop's slowest corner to where `|L|` has fallen
/// below [`NEGLIGIBLE_GAIN`] for good.
fn scan_range(l: &TransferFunction) -> (f64, f64) {
    let corners: Vec<f64> = l
        .poles()
        .unwrap_or_default()
        .into_iter()
        .chain(l.zeros().unwrap_or_default())
        .map(|p| p.norm())
        .filter(|&m| m > 0.0 && m.is_finite())
        .collect();
    let slowest = corners.iter().copied().fold(f64::INFINITY, f64::min);
    let fastest = corners.iter().copied().fold(0.0, f64::max);
    let w_lo = if slowest.is_finite() {
        slowest * 1e-3
    } else {
        1e-3
    };
    // Above the fastest corner |L| falls monotonically (a proper loop) or
    // tends to a constant (biproper): step up by decades until it is small.
    let mut w_hi = fastest.max(w_lo) * 10.0;
    for _ in 0..12 {
        if l.freq_response(w_hi).norm() < NEGLIGIBLE_GAIN {
            break;
        }
        w_hi *= 10.0;
    }
    (w_lo, w_hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn tf(num: &[f64], den: &[f64]) -> TransferFunction {
        TransferFunction::from_descending(num, den).expect("tf")
    }

    /// A dense brute-force maximum for comparison.
    fn brute(l: &TransferFunction, delay_s: f64) -> (f64, f64) {
        let mut best = (0.0, 0.0);
        let n = 400_000;
        for i in 0..n {
            let w = 10f64.powf(-2.0 + 7.0 * f64::from(i) / f64::from(n));
            let lw = l.freq_response(w) * Complex::from_polar(1.0, -w * delay_s);
            let s = 1.0 / (1.0 + lw).norm();
            if s > best.0 {
                best = (s, w / TAU);
            }
        }
        best
    }

    #[test]
    fn a_second_order_loop_has_its_known_peak() {
        // L = 1/(s (s + 1)): S = s(s+1)/(s^2 + s + 1); |S|^2 peaks at
        // w^2 = 2 + sqrt(3)... compared with a brute-force scan.
        let l = tf(&[1.0], &[1.0, 1.0, 0.0]);
        let p = sensitivity_peak(&l, 0.0).expect("ms").expect("peak");
        let (ms, hz) = brute(&l, 0.0);
        assert_relative_eq!(p.ms, ms, max_relative = 1e-9);
        assert_relative_eq!(p.hz, hz, max_relative = 1e-3);
        assert!(p.ms > 1.0 && p.ms < 2.0, "{p:?}");
    }

    #[test]
    fn the_peak_grows_with_the_delay_and_matches_a_brute_force_scan() {
        let l = tf(&[10.0], &[0.05, 1.0, 0.0]);
        let mut last = 0.0;
        for delay_s in [0.0, 0.005, 0.01, 0.02] {
            let p = sensitivity_peak(&l, delay_s).expect("ms").expect("peak");
            let (ms, _) = brute(&l, delay_s);
            assert_relative_eq!(p.ms, ms, max_relative = 1e-6);
            assert!(p.ms > last, "{delay_s}: {p:?}");
            last = p.ms;
        }
    }

    #[test]
    fn the_paper_loop_peaks_at_1_47() {
        use crate::model::LoopModel;
        use crate::params::{Gains, PlantParams};
        let l = LoopModel::paper(&PlantParams::PAPER, &Gains::PAPER_TUNED).open_loop();
        let p = sensitivity_peak(&l, 0.0).expect("ms").expect("peak");
        let (ms, _) = brute(&l, 0.0);
        assert_relative_eq!(p.ms, ms, max_relative = 1e-7);
        assert!((p.ms - 1.47).abs() < 0.01, "{p:?}");
    }

    #[test]
    fn zero_gain_has_no_peak_and_bad_delays_are_refused() {
        let l = tf(&[0.0], &[1.0, 1.0]);
        assert_eq!(sensitivity_peak(&l, 0.0).expect("ok"), None);
        let l = tf(&[1.0], &[1.0, 1.0]);
        assert!(sensitivity_peak(&l, f64::NAN).is_err());
        assert!(sensitivity_peak(&l, -1.0).is_err());
    }
}
