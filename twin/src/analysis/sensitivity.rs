//! The peak of the sensitivity function `S = 1/(1 + L e^{-sT})`: how close
//! the Nyquist curve comes to -1, the robustness figure a tuner bounds.
//!
//! The scan costs at most [`MAX_POINTS`] evaluations of `L` whatever the
//! loop: it is fine (against the delay's rotation) only where `|L|` is not
//! negligible, and beyond a budget it reads the envelope `1/(1 - |L|)`,
//! which bounds `|S|` and which the delay's rotation reaches once a turn.

use std::cell::Cell;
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

/// Most evaluations of the loop's frequency response one peak costs, for
/// any loop and delay.
pub const MAX_POINTS: usize = 1_000_000;

/// Delay turns scanned finely on each side of the envelope's peak.
const LOCAL_TURNS: f64 = 4.0;

/// The sensitivity peak of `l * e^{-s delay_s}` under unity negative
/// feedback, over `w > 0`. Meaningful for a stable closed loop only (an
/// unstable one has no finite sensitivity to speak of); `None` for a loop
/// of zero gain.
pub fn sensitivity_peak(l: &TransferFunction, delay_s: f64) -> Result<Option<SensitivityPeak>> {
    Ok(scan(l, delay_s)?.0)
}

/// The peak and how many times the scan evaluated `L(jw)`.
pub(crate) fn scan(l: &TransferFunction, delay_s: f64) -> Result<(Option<SensitivityPeak>, usize)> {
    scan_shifted(l, delay_s, 0.0)
}

/// The peak over `w > 0` of `|S(jw) - c|` (`c` 0: the sensitivity; the
/// disk margins' `(1 - skew) / 2` otherwise), and the evaluations of
/// `L(jw)` it cost. Beyond a point where `|L| = g < 1`, `|S - c| =
/// |1 - c - c L| / |1 + L|` is at most `(|1 - c| + |c| g) / (1 - g)`: the
/// envelope the scan stops on.
pub(crate) fn scan_shifted(
    l: &TransferFunction,
    delay_s: f64,
    c: f64,
) -> Result<(Option<SensitivityPeak>, usize)> {
    check_delay_s(delay_s)?;
    if !c.is_finite() {
        return Err(super::AnalysisError::NonFinite("the skew"));
    }
    if l.num().is_zero() {
        return Ok((None, 0));
    }
    let points = Cell::new(0usize);
    let at = |w: f64| -> Complex<f64> {
        points.set(points.get() + 1);
        l.freq_response(w)
    };
    let s_abs = |w: f64| -> f64 {
        let lw = at(w) * Complex::from_polar(1.0, -w * delay_s);
        (Complex::new(1.0, 0.0) / (Complex::new(1.0, 0.0) + lw) - c).norm()
    };
    let (w_lo, w_hi) = scan_range(l);
    let ratio = 10f64.powf(1.0 / PER_DECADE);
    // The loop's gain on a log grid: where it is negligible for good, and
    // the envelope of |S| beyond each point.
    let mut log_w = vec![w_lo];
    while let Some(&w) = log_w.last() {
        if w >= w_hi {
            break;
        }
        log_w.push(w * ratio);
    }
    let gains: Vec<f64> = log_w.iter().map(|&w| at(w).norm()).collect();
    let envelope = |g: f64| envelope(g, c);
    let mut beyond = vec![0.0f64; log_w.len() + 1];
    for k in (0..log_w.len()).rev() {
        beyond[k] = beyond[k + 1].max(envelope(gains[k]));
    }
    let w_end = match gains.iter().rposition(|&g| g >= NEGLIGIBLE_GAIN) {
        None => w_lo,
        Some(k) if k + 1 == log_w.len() => log_w[k],
        Some(k) => {
            // Bisection on the magnitude between the last point above the
            // negligible gain and the next.
            let (mut a, mut b) = (log_w[k], log_w[k + 1]);
            for _ in 0..60 {
                let mid = 0.5 * (a + b);
                if at(mid).norm() >= NEGLIGIBLE_GAIN {
                    a = mid;
                } else {
                    b = mid;
                }
                if b - a <= 1e-12 * b {
                    break;
                }
            }
            b
        }
    };
    let max_linear = if delay_s > 0.0 {
        PI / delay_s / PER_DELAY_TURN
    } else {
        f64::INFINITY
    };
    let budget = MAX_POINTS.saturating_sub(points.get() + 2_000);
    // March up in steps that are fine both on a log scale and against the
    // delay's rotation, as far as |L| matters (or the budget lasts), then
    // refine around the best point between its neighbours.
    let mut best = (w_lo, s_abs(w_lo));
    let mut around = (w_lo, w_lo);
    let (mut w, mut k_log, mut marched, mut open) = (w_lo, 0usize, 1usize, true);
    let mut budget_hit = false;
    while w < w_hi {
        let next = (w * ratio).min(w + max_linear);
        let value = s_abs(next);
        marched += 1;
        if open {
            around.1 = next;
            open = false;
        }
        if value >= best.1 {
            best = (next, value);
            around = (w, next);
            open = true;
        }
        w = next;
        while k_log < log_w.len() && log_w[k_log] < w {
            k_log += 1;
        }
        if marched > budget || (marched == budget && !open) {
            budget_hit = w < w_hi;
            break;
        }
        // Past the end of |L| nothing further can beat the best.
        if !open && w >= w_end && beyond[k_log] <= best.1 {
            break;
        }
    }
    let refined = super::golden_max(s_abs, around.0, around.1, 1e-12 * around.1.abs());
    let value = s_abs(refined);
    if value >= best.1 {
        best = (refined, value);
    }
    if budget_hit
        && let Some(peak) = far_peak(&at, &s_abs, (&log_w, &gains), k_log, w, (delay_s, c))
        && peak.1 > best.1
    {
        best = peak;
    }
    Ok((
        Some(SensitivityPeak {
            ms: best.1,
            hz: best.0 / TAU,
        }),
        points.get(),
    ))
}

/// The bound on `|S - c|` where `|L| = g`: `(|1 - c| + |c| g) / (1 - g)`.
fn envelope(g: f64, c: f64) -> f64 {
    if g < 1.0 {
        ((1.0 - c).abs() + c.abs() * g) / (1.0 - g)
    } else {
        f64::INFINITY
    }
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

/// Where the fine march stopped for its budget (at `w_from`, the log grid's
/// point `k_from` on): the largest `|S|` near the largest envelope
/// `1/(1 - |L|)` of the log points from there, when the envelope can win.
/// Up there a delay turn is a sliver of a log step, so the envelope is what
/// the rotation reaches, once a turn.
fn far_peak(
    at: &impl Fn(f64) -> Complex<f64>,
    s_abs: &impl Fn(f64) -> f64,
    (log_w, gains): (&[f64], &[f64]),
    k_from: usize,
    w_from: f64,
    (delay_s, c): (f64, f64),
) -> Option<(f64, f64)> {
    let envelope = |g: f64| envelope(g, c);
    let k = (k_from..log_w.len()).max_by(|&a, &b| gains[a].total_cmp(&gains[b]))?;
    let (a, b) = (
        log_w[k.saturating_sub(1).max(k_from)],
        log_w[(k + 1).min(log_w.len() - 1)],
    );
    let w_env = if envelope(gains[k]).is_finite() && b > a {
        super::golden_max(|w| at(w).norm(), a, b, 1e-9 * b)
    } else {
        log_w[k]
    };
    // A few turns each side, 2 x PER_DELAY_TURN points a turn.
    let turn = TAU / delay_s;
    let lo = (w_env - LOCAL_TURNS * turn).max(w_from);
    let hi = w_env + LOCAL_TURNS * turn;
    let n = (2.0 * LOCAL_TURNS * 2.0 * PER_DELAY_TURN) as usize;
    let step = (hi - lo) / n as f64;
    let (i, v) = (0..=n)
        .map(|i| (i, s_abs(lo + step * i as f64)))
        .max_by(|a, b| a.1.total_cmp(&b.1))?;
    let center = lo + step * i as f64;
    let refined = super::golden_max(s_abs, center - step, center + step, 1e-12 * hi);
    let value = s_abs(refined);
    Some(if value >= v {
        (refined, value)
    } else {
        (center, v)
    })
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

    /// The paper's plant under a PIDF with a derivative filter pole far
    /// above anything the loop does.
    fn fast_filter(kd: f64, n: f64) -> TransferFunction {
        use crate::model::LoopModel;
        use crate::params::{Gains, PlantParams};
        let g = Gains {
            kd,
            n,
            ..Gains::PAPER_TUNED
        };
        LoopModel::paper(&PlantParams::PAPER, &g).open_loop()
    }

    #[test]
    fn a_filter_pole_far_up_costs_no_more_than_where_the_loop_gain_matters() {
        // N = 1e7 rad/s and 20 ms: the filter's corner is 1e7, but |L| is
        // negligible from a few hundred rad/s on. A scan to ten times the
        // fastest corner in steps of pi/(16 T) would be 1e7 points.
        let l = fast_filter(1e-6, 1e7);
        let delay_s = 0.02;
        let (peak, points) = scan(&l, delay_s).expect("ms");
        let peak = peak.expect("peak");
        assert!(points < 20_000, "{points} points");
        // The same peak as a dense scan of the range where |L| matters.
        let mut best = 0.0f64;
        for i in 0..400_000 {
            let w = 10f64.powf(-3.0 + 7.0 * f64::from(i) / 400_000.0);
            let lw = l.freq_response(w) * Complex::from_polar(1.0, -w * delay_s);
            best = best.max(1.0 / (1.0 + lw).norm());
        }
        assert_relative_eq!(peak.ms, best, max_relative = 1e-6);
        // N = 1e9 with 5 ms: 2.5e8 points once, and GBs.
        let (_, points) = scan(&fast_filter(1e-6, 1e9), 0.005).expect("ms");
        assert!(points < 20_000, "{points} points");
    }

    #[test]
    fn a_loop_gain_that_never_falls_off_is_scanned_within_the_budget_and_found() {
        // L = 0.1 + 0.3 w0^2/(s^2 + s w0 + w0^2) with w0 = 1e8 rad/s: |L|
        // stays above 0.1 for ever and peaks near w0, where a 10 ms delay
        // turns a billion times a decade. There |S| peaks at the envelope
        // 1/(1 - |L|), which the rotation meets once a turn.
        let w0 = 1e8;
        let l = tf(&[0.1, 0.1 * w0, 0.4 * w0 * w0], &[1.0, w0, w0 * w0]);
        let delay_s = 0.01;
        let (peak, points) = scan(&l, delay_s).expect("ms");
        let peak = peak.expect("peak");
        assert!(points <= MAX_POINTS, "{points} points");
        let envelope = |u: f64| 1.0 / (1.0 - l.freq_response(u.exp()).norm());
        let u = crate::analysis::golden_max(envelope, (1e7f64).ln(), (1e9f64).ln(), 1e-12);
        assert_relative_eq!(peak.ms, envelope(u), max_relative = 1e-6);
        assert_relative_eq!(peak.hz, u.exp() / TAU, max_relative = 1e-3);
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
