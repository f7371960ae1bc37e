//! Frequency response, gain and phase margins (with and without a pure
//! delay in the loop).
//!
//! Without delay the crossings are found exactly, as python-control's
//! `stability_margins` finds them: phase crossovers are the real roots of
//! `Im L(jw) = 0` where `Re L(jw) <= 0`, gain crossovers the real roots of
//! `|L(jw)| = 1`, and of several crossings the one with the smallest margin
//! is reported ([`margins`]). With a delay `e^{-sT}` the margins are read
//! on the continuously unwrapped phase instead, so that worse is lower
//! ([`margins_with_delay`], and [`super::delayed_stability`] for the
//! verdict and every crossing).

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use super::Result;
use super::poly::Poly;
use super::tf::TransferFunction;

/// Gain and phase margins of a loop, with their crossover frequencies.
/// A field is `None` where the loop has no such crossing.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Margins {
    /// Gain margin, dB: how much the loop gain may grow before the phase
    /// crossover reaches -1 (negative when it already has). From
    /// [`margins_with_delay`], read at the lowest-frequency crossing.
    pub gain_margin_db: Option<f64>,
    /// Frequency where the phase crosses -180 deg, Hz.
    pub phase_crossover_hz: Option<f64>,
    /// Phase margin, deg: distance of the phase from -180 deg at the gain
    /// crossover; in [-180, 180) from [`margins`], unwrapped (any value,
    /// lower is worse) from [`margins_with_delay`].
    pub phase_margin_deg: Option<f64>,
    /// Frequency where the loop gain crosses 1 (0 dB), Hz.
    pub gain_crossover_hz: Option<f64>,
}

/// A point of a Bode plot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct BodePoint {
    /// Frequency, Hz.
    pub freq_hz: f64,
    /// Magnitude, dB.
    pub magnitude_db: f64,
    /// Phase, deg, unwrapped along the frequency axis.
    pub phase_deg: f64,
}

/// The frequency response of `l * e^{-s delay_s}` at `freqs_hz`, with the
/// phase unwrapped from the lowest frequency: L's own phase unwrapped point
/// to point, less `w delay_s` (which may turn any amount between points).
#[must_use]
pub fn bode(l: &TransferFunction, delay_s: f64, freqs_hz: &[f64]) -> Vec<BodePoint> {
    let mut out = Vec::with_capacity(freqs_hz.len());
    let mut prev: Option<f64> = None;
    for &f in freqs_hz {
        let w = 2.0 * PI * f;
        let g = l.freq_response(w);
        let raw = g.arg();
        let phase = match prev {
            None => raw,
            Some(p) => raw - 2.0 * PI * ((raw - p) / (2.0 * PI)).round(),
        };
        prev = Some(phase);
        out.push(BodePoint {
            freq_hz: f,
            magnitude_db: 20.0 * g.norm().log10(),
            phase_deg: (phase - w * delay_s).to_degrees(),
        });
    }
    out
}

/// `n` log-spaced frequencies from `lo_hz` to `hi_hz`.
#[must_use]
pub fn log_space(lo_hz: f64, hi_hz: f64, n: usize) -> Vec<f64> {
    let (a, b) = (lo_hz.log10(), hi_hz.log10());
    (0..n)
        .map(|i| 10f64.powf(a + (b - a) * i as f64 / (n.max(2) - 1) as f64))
        .collect()
}

/// Real, non-negative square roots of the real non-negative roots of `p(x)`
/// (`x = w^2`), sorted.
fn frequencies_from_squares(p: &Poly, include_zero: bool) -> Result<Vec<f64>> {
    let mut w: Vec<f64> = p
        .roots()?
        .into_iter()
        .filter(|x| x.im == 0.0 && (x.re > 0.0 || (include_zero && x.re == 0.0)))
        .map(|x| x.re.sqrt())
        .collect();
    w.sort_by(f64::total_cmp);
    Ok(w)
}

/// The gain crossover frequencies (rad/s) of `l`, where `|L(jw)| = 1`.
pub fn gain_crossovers(l: &TransferFunction) -> Result<Vec<f64>> {
    let (nr, ni) = l.num().split_imaginary_axis();
    let (dr, di) = l.den().split_imaginary_axis();
    let x = Poly::new(vec![0.0, 1.0]);
    // |N|^2 - |D|^2 = nr^2 + x ni^2 - dr^2 - x di^2
    let test = nr
        .mul(&nr)
        .add(&x.mul(&ni.mul(&ni)))
        .sub(&dr.mul(&dr))
        .sub(&x.mul(&di.mul(&di)));
    frequencies_from_squares(&test, false)
}

/// The frequencies (rad/s) where `|L(jw)| = gain`.
pub(super) fn magnitude_crossings(l: &TransferFunction, gain: f64) -> Result<Vec<f64>> {
    let (nr, ni) = l.num().split_imaginary_axis();
    let (dr, di) = l.den().split_imaginary_axis();
    let x = Poly::new(vec![0.0, 1.0]);
    let test = nr
        .mul(&nr)
        .add(&x.mul(&ni.mul(&ni)))
        .sub(&dr.mul(&dr).add(&x.mul(&di.mul(&di))).scale(gain * gain));
    frequencies_from_squares(&test, false)
}

/// The phase crossover frequencies (rad/s) of `l`: where `L(jw)` is real
/// and not positive (w = 0 included when `L(0)` is finite).
pub fn phase_crossovers(l: &TransferFunction) -> Result<Vec<f64>> {
    let (nr, ni) = l.num().split_imaginary_axis();
    let (dr, di) = l.den().split_imaginary_axis();
    // Im(N conj(D)) = w (ni dr - nr di): w = 0 and the roots in x = w^2.
    let test = ni.mul(&dr).sub(&nr.mul(&di));
    let mut w = if test.is_zero() {
        Vec::new()
    } else {
        frequencies_from_squares(&test, false)?
    };
    if l.den().coeff(0) != 0.0 {
        w.insert(0, 0.0);
    }
    w.retain(|&w| l.freq_response(w).re <= 0.0);
    Ok(w)
}

/// Phase margin (deg, in [-180, 180)) of a loop whose phase is `arg_rad`.
pub(super) fn phase_margin_deg(arg_rad: f64) -> f64 {
    arg_rad.to_degrees().rem_euclid(360.0) - 180.0
}

/// Picks the crossing with the smallest margin, as python-control does.
fn select(
    phase_w: &[f64],
    gain_of: impl Fn(f64) -> f64,
    gain_w: &[f64],
    margin_of: impl Fn(f64) -> f64,
) -> Margins {
    let mut out = Margins::default();
    let mut best: Option<(f64, f64, f64)> = None; // (|ln gm|, gm, w)
    for &w in phase_w {
        let gm = 1.0 / gain_of(w);
        let size = gm.ln().abs();
        if size.is_finite() && best.is_none_or(|b| size < b.0) {
            best = Some((size, gm, w));
        }
    }
    if let Some((_, gm, w)) = best {
        out.gain_margin_db = Some(20.0 * gm.log10());
        out.phase_crossover_hz = Some(w / (2.0 * PI));
    }
    let mut best: Option<(f64, f64)> = None; // (pm, w)
    for &w in gain_w {
        let pm = margin_of(w);
        if pm.is_finite() && best.is_none_or(|b| pm.abs() < b.0.abs()) {
            best = Some((pm, w));
        }
    }
    if let Some((pm, w)) = best {
        out.phase_margin_deg = Some(pm);
        out.gain_crossover_hz = Some(w / (2.0 * PI));
    }
    out
}

/// Gain and phase margins of the loop `l` (python-control's `margin`).
pub fn margins(l: &TransferFunction) -> Result<Margins> {
    let phase_w = phase_crossovers(l)?;
    let gain_w = gain_crossovers(l)?;
    Ok(select(
        &phase_w,
        |w| l.freq_response(w).norm(),
        &gain_w,
        |w| phase_margin_deg(l.freq_response(w).arg()),
    ))
}

/// Gain and phase margins of `l * e^{-s delay_s}`, a loop with a pure
/// delay, defined so that worse is lower: the phase is unwrapped
/// continuously from 0 Hz (the delay included), the gain margin is read at
/// the lowest-frequency crossing of -180 deg (or -540, ...), the phase
/// margin is the worst over the gain crossovers. See
/// [`super::delayed_stability`].
pub fn margins_with_delay(l: &TransferFunction, delay_s: f64) -> Result<Margins> {
    Ok(super::delayed_stability(l, delay_s)?.margins)
}

/// How long a pure delay the loop tolerates before it loses stability, s:
/// the smallest `phase margin / crossover frequency` over the gain
/// crossovers. `None` without a gain crossover.
pub fn delay_margin_s(l: &TransferFunction) -> Result<Option<f64>> {
    Ok(gain_crossovers(l)?
        .into_iter()
        .filter(|&w| w > 0.0)
        .map(|w| (l.freq_response(w).arg() + PI).rem_euclid(2.0 * PI) / w)
        .min_by(f64::total_cmp))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn tf(num: &[f64], den: &[f64]) -> TransferFunction {
        TransferFunction::from_descending(num, den).expect("tf")
    }

    #[test]
    fn margins_of_a_known_loop() {
        // L = K / (s (s + 1)^2): the phase is -180 deg at w = 1 where
        // |L| = K/2, so GM = 2/K. With K = 0.5: GM = 4 (12.04 dB).
        let k = 0.5;
        let l = tf(&[k], &[1.0, 2.0, 1.0, 0.0]);
        let m = margins(&l).expect("margins");
        assert_relative_eq!(
            m.gain_margin_db.expect("gm"),
            20.0 * 4f64.log10(),
            epsilon = 1e-9
        );
        assert_relative_eq!(
            m.phase_crossover_hz.expect("wpc"),
            1.0 / (2.0 * PI),
            epsilon = 1e-9
        );
        // Gain crossover: w (1 + w^2) = K, phase margin 180 - 90 - 2 atan(w).
        let wc = m.gain_crossover_hz.expect("wgc") * 2.0 * PI;
        assert_relative_eq!(wc * (1.0 + wc * wc), k, epsilon = 1e-12);
        let pm = 90.0 - 2.0 * wc.atan().to_degrees();
        assert_relative_eq!(m.phase_margin_deg.expect("pm"), pm, epsilon = 1e-9);
    }

    #[test]
    fn first_order_loop_has_no_phase_crossover() {
        let m = margins(&tf(&[10.0], &[1.0, 1.0])).expect("margins");
        assert_eq!(m.gain_margin_db, None);
        assert_eq!(m.phase_crossover_hz, None);
        // |L| = 1 at w = sqrt(99); phase -atan(w).
        let wc = 99f64.sqrt();
        assert_relative_eq!(
            m.gain_crossover_hz.expect("wgc"),
            wc / (2.0 * PI),
            epsilon = 1e-12
        );
        assert_relative_eq!(
            m.phase_margin_deg.expect("pm"),
            180.0 - wc.atan().to_degrees(),
            epsilon = 1e-9
        );
    }

    #[test]
    fn loop_below_unity_has_no_gain_crossover() {
        let m = margins(&tf(&[0.5], &[1.0, 1.0])).expect("margins");
        assert_eq!(m.phase_margin_deg, None);
        assert_eq!(m.gain_crossover_hz, None);
    }

    #[test]
    fn delay_lowers_phase_margin_by_w_t() {
        // L = 10/(s+1): PM drops by wc T exactly, and the delayed loop now
        // has a phase crossover where atan(w) + w T = pi.
        let l = tf(&[10.0], &[1.0, 1.0]);
        let t = 0.05;
        let m0 = margins(&l).expect("m0");
        let m = margins_with_delay(&l, t).expect("m");
        let wc = m0.gain_crossover_hz.expect("wgc") * 2.0 * PI;
        assert_relative_eq!(
            m.phase_margin_deg.expect("pm"),
            m0.phase_margin_deg.expect("pm0") - (wc * t).to_degrees(),
            epsilon = 1e-9
        );
        let wp = m.phase_crossover_hz.expect("wpc") * 2.0 * PI;
        assert_relative_eq!(wp.atan() + wp * t, PI, epsilon = 1e-9);
        let gm = (1.0 + wp * wp).sqrt() / 10.0;
        assert_relative_eq!(
            m.gain_margin_db.expect("gm"),
            20.0 * gm.log10(),
            epsilon = 1e-9
        );
    }

    #[test]
    fn tiny_delay_agrees_with_the_exact_margins() {
        let l = tf(&[0.5], &[1.0, 2.0, 1.0, 0.0]);
        let m0 = margins(&l).expect("m0");
        let m = margins_with_delay(&l, 1e-9).expect("m");
        assert_relative_eq!(
            m.gain_margin_db.expect("gm"),
            m0.gain_margin_db.expect("gm0"),
            epsilon = 1e-6
        );
        assert_relative_eq!(
            m.phase_margin_deg.expect("pm"),
            m0.phase_margin_deg.expect("pm0"),
            epsilon = 1e-6
        );
    }

    #[test]
    fn delay_margin_is_phase_margin_over_crossover() {
        let l = tf(&[10.0], &[1.0, 1.0]);
        let m = margins(&l).expect("m");
        let wc = m.gain_crossover_hz.expect("wgc") * 2.0 * PI;
        let want = m.phase_margin_deg.expect("pm").to_radians() / wc;
        assert_relative_eq!(
            delay_margin_s(&l).expect("dm").expect("some"),
            want,
            epsilon = 1e-12
        );
        // At that delay the phase margin is zero.
        let at = margins_with_delay(&l, want).expect("m");
        assert_relative_eq!(at.phase_margin_deg.expect("pm").abs(), 0.0, epsilon = 1e-9);
    }

    #[test]
    fn delayed_bode_phase_is_the_loop_phase_less_w_t() {
        // The webcam's 50.45 ms turns the phase 18 times by 1 kHz, several
        // turns between neighbouring points of a 160-point plot.
        let l = tf(&[1.0], &[1.0, 3.0, 3.0, 1.0]);
        let freqs = log_space(0.1, 1000.0, 160);
        let t = 0.05045;
        let (plain, delayed) = (bode(&l, 0.0, &freqs), bode(&l, t, &freqs));
        for (a, b) in plain.iter().zip(&delayed) {
            assert_relative_eq!(
                b.phase_deg,
                a.phase_deg - 360.0 * a.freq_hz * t,
                max_relative = 1e-12
            );
            assert_eq!(a.magnitude_db, b.magnitude_db);
        }
        assert!(delayed.windows(2).all(|w| w[1].phase_deg < w[0].phase_deg));
    }

    #[test]
    fn bode_phase_is_unwrapped() {
        // Three lags: the phase runs continuously down towards -270 deg.
        let l = tf(&[1.0], &[1.0, 3.0, 3.0, 1.0]);
        let pts = bode(&l, 0.0, &log_space(0.01, 100.0, 200));
        assert!(pts.windows(2).all(|w| w[1].phase_deg < w[0].phase_deg));
        let last = pts.last().expect("points");
        assert!(last.phase_deg < -260.0 && last.phase_deg > -270.0);
        // |1/(jw + 1)^3| in dB is -30 log10(1 + w^2).
        let w0 = 2.0 * PI * 0.01;
        assert_relative_eq!(
            pts[0].magnitude_db,
            -30.0 * (1.0 + w0 * w0).log10(),
            epsilon = 1e-12
        );
    }
}
