//! Disk margins (Seiler, Packard and Gahinet, "An introduction to disk
//! margins", 2020; MATLAB's `diskmargin`, python-control's
//! `disk_margins`): the largest disk of simultaneous gain and phase change
//! `f` in the loop, `L -> f L`, that keeps the closed loop stable.
//!
//! With skew `s`, the disk is the set of
//! `f = (1 + (1 - s)/2 d) / (1 - (1 + s)/2 d)` for `|d| < alpha`, and
//! `alpha = 1 / max_w |S(jw) + (s - 1)/2|` with `S = 1 / (1 + L)`. Skew 0
//! is the balanced disk (`|S - T| / 2`), 1 the sensitivity's (`alpha =
//! 1/Ms`), and the complementary sensitivity's is skew -1. The peak is
//! found by the sensitivity's scan (fine where the loop gain matters,
//! refined by golden section): exact to the refinement, not to a grid.

use serde::{Deserialize, Serialize};

use super::delay::check_delay_s;
use super::{Result, TransferFunction};

/// A loop's disk margin.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct DiskMargin {
    /// The disk's size: the largest `|d|` the loop survives (0 for an
    /// unstable closed loop).
    pub alpha: f64,
    /// The gain interval the loop survives with no phase change, dB: the
    /// disk's real-axis points, `[lo, hi]` (`null` for an unbounded side:
    /// no gain decrease, or increase, destabilises it).
    pub gain_margin_db: [Option<f64>; 2],
    /// The phase change it survives at unit gain, deg (90 and above: the
    /// disk reaches infinity).
    pub phase_margin_deg: f64,
    /// Where the disk is smallest (the peak of `|S + (skew - 1)/2|`), Hz.
    pub hz: f64,
    /// The skew of the disk.
    pub skew: f64,
}

impl DiskMargin {
    /// The margins of a disk of size `alpha` and `skew` found at `hz`
    /// (python-control's `disk_margins` formulas, the gain as an interval).
    #[must_use]
    pub fn of(alpha: f64, skew: f64, hz: f64) -> Self {
        let a = 0.5 * alpha * (1.0 - skew);
        let b = 0.5 * alpha * (1.0 + skew);
        // Within rounding of the disk reaching 0 or infinity, it does (an
        // integrator loop's alpha is 2 to the last bit, not 1.9999...).
        const EDGE: f64 = 1e-9;
        let gamma_min = if 1.0 - a > EDGE {
            (1.0 - a) / (1.0 + b)
        } else {
            0.0
        };
        let gamma_max = if 1.0 - b > EDGE {
            (1.0 + a) / (1.0 - b)
        } else {
            f64::INFINITY
        };
        let db = |g: f64| (g > 0.0 && g.is_finite()).then(|| 20.0 * g.log10());
        let phase_margin_deg = if gamma_max.is_infinite() {
            90.0
        } else {
            let x = (1.0 + gamma_min * gamma_max) / (gamma_min + gamma_max);
            if x.abs() >= 1.0 {
                f64::INFINITY
            } else {
                x.acos().to_degrees()
            }
        };
        Self {
            alpha,
            gain_margin_db: [db(gamma_min), db(gamma_max)],
            phase_margin_deg,
            hz,
            skew,
        }
    }

    /// The margin of a loop whose closed loop is unstable: no disk.
    #[must_use]
    pub fn unstable(skew: f64) -> Self {
        Self {
            alpha: 0.0,
            gain_margin_db: [Some(0.0), Some(0.0)],
            phase_margin_deg: 0.0,
            hz: 0.0,
            skew,
        }
    }

    /// The gain margin as python-control gives it: the nearer of the
    /// interval's two ends, dB (`None`: unbounded both ways).
    #[must_use]
    pub fn symmetric_gain_margin_db(&self) -> Option<f64> {
        match self.gain_margin_db {
            [Some(lo), Some(hi)] => Some((-lo).min(hi)),
            [Some(lo), None] => Some(-lo),
            [None, Some(hi)] => Some(hi),
            [None, None] => None,
        }
    }
}

/// The most skew taken either way.
pub const MAX_SKEW: f64 = 1e3;

/// The disk margin of `l * e^{-s delay_s}` under unity negative feedback
/// with `skew`, given whether that closed loop is `stable` (its Nyquist
/// verdict: an unstable loop has none). `None` for a loop of zero gain
/// (no change of it matters).
///
/// # Errors
/// A delay or skew out of range, or a loop whose response cannot be had.
pub fn disk_margin(
    l: &TransferFunction,
    delay_s: f64,
    skew: f64,
    stable: bool,
) -> Result<Option<DiskMargin>> {
    check_delay_s(delay_s)?;
    if !(skew.is_finite() && skew.abs() <= MAX_SKEW) {
        return Err(super::AnalysisError::Invalid(crate::params::InvalidValue {
            key: "skew".into(),
            value: skew,
            reason: "must be a finite number from -1000 to 1000",
        }));
    }
    if l.num().is_zero() {
        return Ok(None);
    }
    if !stable {
        return Ok(Some(DiskMargin::unstable(skew)));
    }
    let c = 0.5 * (1.0 - skew);
    let (peak, _) = super::sensitivity::scan_shifted(l, delay_s, c)?;
    // The ends the scan approaches but does not reach: w -> 0 (S(0) is 0
    // with an integrator) and, for a strictly proper loop, w -> infinity
    // (S -> 1).
    let at_zero = (l.dc_gain().map_or(0.0, |g| 1.0 / (1.0 + g)) - c).abs();
    let at_infinity = (l.num().degree() < l.den().degree()).then(|| (1.0 - c).abs());
    Ok(peak.map(|p| {
        let (mut value, mut hz) = (p.ms, p.hz);
        if at_zero.is_finite() && at_zero > value {
            (value, hz) = (at_zero, 0.0);
        }
        if let Some(v) = at_infinity.filter(|&v| v > value) {
            value = v;
        }
        DiskMargin::of(1.0 / value, skew, hz)
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Complex;

    fn tf(num: &[f64], den: &[f64]) -> TransferFunction {
        TransferFunction::from_descending(num, den).expect("tf")
    }

    /// `max |S - c|` by a dense log grid.
    fn brute(l: &TransferFunction, delay_s: f64, c: f64) -> f64 {
        (0..400_000)
            .map(|i| {
                let w = 10f64.powf(-3.0 + 8.0 * f64::from(i) / 400_000.0);
                let lw = l.freq_response(w) * Complex::from_polar(1.0, -w * delay_s);
                (1.0 / (1.0 + lw) - c).norm()
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn an_integrator_loop_survives_any_gain_and_a_quarter_turn() {
        // L = k/s: S - 1/2 = (s - k) / (2 (s + k)), of modulus 1/2 at
        // every frequency: alpha 2, gains from 0 to infinity, 90 deg.
        let d = disk_margin(&tf(&[3.0], &[1.0, 0.0]), 0.0, 0.0, true)
            .expect("ok")
            .expect("margin");
        assert_relative_eq!(d.alpha, 2.0, max_relative = 1e-9);
        assert_eq!(d.gain_margin_db, [None, None]);
        assert_eq!(d.phase_margin_deg, 90.0);
    }

    #[test]
    fn the_disk_is_the_peak_of_the_skewed_sensitivity_and_its_margins_follow() {
        let l = tf(&[10.0], &[0.05, 1.0, 0.0]);
        for delay_s in [0.0, 0.01] {
            for skew in [0.0, 1.0, -1.0, 0.5] {
                let d = disk_margin(&l, delay_s, skew, true)
                    .expect("ok")
                    .expect("margin");
                let c = 0.5 * (1.0 - skew);
                assert_relative_eq!(d.alpha, 1.0 / brute(&l, delay_s, c), max_relative = 1e-6);
                assert!(
                    d.alpha <= 1.0 / brute(&l, delay_s, c) * (1.0 + 1e-12),
                    "{delay_s} {skew}: {} {}",
                    1.0 / d.alpha,
                    brute(&l, delay_s, c)
                );
            }
            // Skew 1: the sensitivity, alpha = 1/Ms, and the balanced
            // disk's interval is symmetric in dB (lo = -hi).
            let ms = super::super::sensitivity_peak(&l, delay_s)
                .expect("ms")
                .expect("peak")
                .ms;
            let d = disk_margin(&l, delay_s, 1.0, true).expect("ok").expect("m");
            assert_relative_eq!(d.alpha, 1.0 / ms, max_relative = 1e-9);
            let b = disk_margin(&l, delay_s, 0.0, true).expect("ok").expect("m");
            let [lo, hi] = b.gain_margin_db;
            assert_relative_eq!(lo.expect("lo"), -hi.expect("hi"), max_relative = 1e-9);
        }
    }

    #[test]
    fn a_balanced_disk_of_alpha_one_half_is_the_papers_example() {
        // Seiler et al.: alpha 0.5, skew 0: gains [0.6, 1.667] (-4.44 dB,
        // +4.44 dB), phase 28.07 deg.
        let d = DiskMargin::of(0.5, 0.0, 1.0);
        let [lo, hi] = d.gain_margin_db;
        assert_relative_eq!(lo.expect("lo"), 20.0 * 0.6f64.log10(), max_relative = 1e-12);
        assert_relative_eq!(
            hi.expect("hi"),
            20.0 * (1.0 / 0.6f64).log10(),
            max_relative = 1e-12
        );
        assert_relative_eq!(
            d.phase_margin_deg,
            28.072_486_935_852_96,
            max_relative = 1e-9
        );
        assert_relative_eq!(
            d.symmetric_gain_margin_db().expect("gm"),
            4.436_974_992_327_127,
            max_relative = 1e-9
        );
    }

    #[test]
    fn an_unstable_loop_has_no_disk_and_a_bad_skew_is_refused() {
        let l = tf(&[1.0], &[1.0, 1.0]);
        let d = disk_margin(&l, 0.0, 0.0, false).expect("ok").expect("m");
        assert_eq!(d.alpha, 0.0);
        assert!(disk_margin(&l, 0.0, f64::NAN, true).is_err());
        assert!(disk_margin(&l, 0.0, 1e4, true).is_err());
        assert_eq!(
            disk_margin(&tf(&[0.0], &[1.0, 1.0]), 0.0, 0.0, true).expect("ok"),
            None
        );
    }
}
