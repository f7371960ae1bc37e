//! How well a loop rejects base motion, from the linear model: the base's
//! angle about the axis enters each axis's loop as an output disturbance
//! (the geared gimbal is carried with the base), so the line-of-sight
//! error is `S = 1/(1 + L e^{-sT})` times the base angle.

use std::f64::consts::TAU;

use nalgebra::Complex;
use serde::{Deserialize, Serialize};

use super::{LoopModel, check_delay};
use crate::analysis::{Result, log_space, sensitivity_peak};
use crate::params::base::{BaseAxis, BaseMotion};
use crate::params::{Axis, Gains, PlantParams, ScreenParams};

/// A point of a magnitude curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct MagnitudePoint {
    /// Frequency, Hz.
    pub hz: f64,
    /// Magnitude, dB.
    pub db: f64,
}

/// The pointing jitter a profile causes: the line-of-sight error, on the
/// screen and as an angle.
// One type for the jitter the linear model predicts (here) and the one a
// simulation measures (`sim::BaseRun`); its doc comments are the schema's
// descriptions of the analysis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Jitter {
    /// RMS, camera px.
    pub rms_px: f64,
    /// Largest, camera px.
    pub peak_px: f64,
    /// RMS, cm on the screen.
    pub rms_cm: f64,
    /// Largest, cm.
    pub peak_cm: f64,
    /// RMS of the line-of-sight angle, urad.
    pub rms_urad: f64,
    /// Largest, urad.
    pub peak_urad: f64,
}

/// The `disturbance` section of an analysis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Disturbance {
    /// The base profile.
    pub profile: BaseMotion,
    /// The loop whose error it is: the axis analysed.
    pub axis: Axis,
    /// The loop the profile's base axis disturbs (`None` for roll, which
    /// does not move the dot at the centre).
    pub acts_on: Option<Axis>,
    /// The delay in the loop, ms.
    pub delay_ms: f64,
    /// Sensitivity peak `max |S|` (`None` when the loop is unstable).
    pub ms: Option<f64>,
    /// Where it is, Hz.
    pub ms_hz: Option<f64>,
    /// The lowest frequency where `|S|` reaches -3 dB: below it base motion
    /// is rejected (`None` above 1 kHz).
    pub rejection_bandwidth_hz: Option<f64>,
    /// `|S|`, line-of-sight error over base angle, 0.1 Hz to 100 Hz.
    pub rejection: Vec<MagnitudePoint>,
    /// `|T| = |1 - S|`, on the same frequencies.
    pub complementary: Vec<MagnitudePoint>,
    /// The jitter the profile causes on this axis (`None` when it acts on
    /// the other, or when the loop is unstable).
    pub jitter: Option<Jitter>,
}

/// Points of the rejection curves.
const CURVE_POINTS: usize = 31;

/// The error's largest value is searched over this many samples at most
/// (16 a period of the fastest line over two of the slowest, within the
/// profiles' bound on how far apart their lines are).
const PEAK_SAMPLES: usize = 1_000_000;

/// The disturbance section for `axis` with `gains` on `plant`, a delay of
/// `delay_ms` and the base moving as `motion`.
pub fn disturbance(
    axis: Axis,
    plant: &PlantParams,
    gains: &Gains,
    delay_ms: f64,
    screen: &ScreenParams,
    motion: &BaseMotion,
) -> Result<Disturbance> {
    plant.validate()?;
    gains.validate()?;
    check_delay(delay_ms)?;
    motion.validate()?;
    let open = LoopModel::paper(plant, gains).open_loop();
    let delay_s = delay_ms * 1e-3;
    let stable = crate::analysis::delayed_stability(&open, delay_s)?.stable;
    let s_of = |hz: f64| -> Complex<f64> {
        let w = TAU * hz;
        let l = open.freq_response(w) * Complex::from_polar(1.0, -w * delay_s);
        1.0 / (Complex::new(1.0, 0.0) + l)
    };
    let db = |c: Complex<f64>| 20.0 * c.norm().log10();
    let grid = log_space(0.1, 100.0, CURVE_POINTS);
    let rejection = grid
        .iter()
        .map(|&hz| MagnitudePoint {
            hz,
            db: db(s_of(hz)),
        })
        .collect();
    let complementary = grid
        .iter()
        .map(|&hz| MagnitudePoint {
            hz,
            db: db(Complex::new(1.0, 0.0) - s_of(hz)),
        })
        .collect();
    let peak = if stable {
        sensitivity_peak(&open, delay_s)?
    } else {
        None
    };
    let acts_on = motion.axis().and_then(BaseAxis::disturbs);
    let jitter = (stable && acts_on == Some(axis)).then(|| jitter(motion, screen, &s_of));
    Ok(Disturbance {
        profile: *motion,
        axis,
        acts_on,
        delay_ms,
        ms: peak.map(|p| p.ms),
        ms_hz: peak.map(|p| p.hz),
        rejection_bandwidth_hz: bandwidth(&s_of),
        rejection,
        complementary,
        jitter,
    })
}

/// The lowest frequency where `|S|` rises to -3 dB, on a fine log grid
/// refined by bisection.
fn bandwidth(s_of: &impl Fn(f64) -> Complex<f64>) -> Option<f64> {
    let level = 10f64.powf(-3.0 / 20.0);
    let grid = log_space(1e-3, 1e3, 600);
    let k = grid.iter().position(|&hz| s_of(hz).norm() >= level)?;
    if k == 0 {
        return Some(grid[0]);
    }
    let (mut lo, mut hi) = (grid[k - 1], grid[k]);
    for _ in 0..60 {
        let mid = (lo * hi).sqrt();
        if s_of(mid).norm() >= level {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Some(hi)
}

/// The line-of-sight error of each line of the profile through `S`: its RMS
/// exactly (lines of distinct frequencies), its largest value from the
/// summed series (exact for one line): sampled 16 times a period of the
/// fastest line over whole periods of the slowest (at least two, at least
/// 2 s), never below the RMS (which the sum's peak cannot be below) nor
/// above the sum of the amplitudes.
fn jitter(
    motion: &BaseMotion,
    screen: &ScreenParams,
    s_of: &impl Fn(f64) -> Complex<f64>,
) -> Jitter {
    let lines: Vec<(f64, f64, f64)> = motion
        .lines()
        .iter()
        .map(|l| {
            let s = s_of(l.hz);
            (l.hz, l.rad * s.norm(), l.phase + s.arg())
        })
        .collect();
    let rms = (lines.iter().map(|(_, a, _)| a * a).sum::<f64>() / 2.0).sqrt();
    let peak = match lines.as_slice() {
        [] => 0.0,
        [(_, a, _)] => *a,
        _ => {
            let lo = lines.iter().map(|l| l.0).fold(f64::INFINITY, f64::min);
            let hi = lines.iter().map(|l| l.0).fold(0.0, f64::max);
            let periods = (2.0 * lo).ceil().max(2.0);
            let window = periods / lo;
            let n = ((window * hi * 16.0).ceil() as usize).clamp(64, PEAK_SAMPLES);
            // Each line as a phasor turned by its own step: no sin() per
            // sample.
            let dt = window / n as f64;
            let mut phasors: Vec<(Complex<f64>, Complex<f64>)> = lines
                .iter()
                .map(|(hz, a, ph)| {
                    (
                        Complex::from_polar(*a, *ph),
                        Complex::from_polar(1.0, TAU * hz * dt),
                    )
                })
                .collect();
            let mut peak = 0.0f64;
            for k in 0..n {
                // Again from the exact phase now and then: the rounding of
                // a million turns adds up.
                if k % 4096 == 0 && k > 0 {
                    let t = k as f64 * dt;
                    for ((z, _), (hz, a, ph)) in phasors.iter_mut().zip(&lines) {
                        *z = Complex::from_polar(*a, ph + TAU * hz * t);
                    }
                }
                let v: f64 = phasors.iter().map(|(z, _)| z.im).sum();
                peak = peak.max(v.abs());
                for (z, turn) in &mut phasors {
                    *z *= *turn;
                }
            }
            let sum: f64 = lines.iter().map(|(_, a, _)| a.abs()).sum();
            peak.max(rms).min(sum)
        }
    };
    // A small angle at the centre moves the dot by d times the angle.
    let cm = |rad: f64| rad * screen.distance_m * 100.0;
    let px = |rad: f64| cm(rad) / screen.cm_per_px();
    Jitter {
        rms_px: px(rms),
        peak_px: px(peak),
        rms_cm: cm(rms),
        peak_cm: cm(peak),
        rms_urad: rms * 1e6,
        peak_urad: peak * 1e6,
    }
}
