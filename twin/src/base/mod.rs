//! Base motion: how the platform under the gimbal turns. Profiles (still,
//! sines of the base's attitude about one of its axes, band-limited random
//! rates, a measured series), one spec syntax for the command line, the
//! `[base]` table and the bus, and the base's rate and angular
//! acceleration at any time. Pure: a series is given as samples, not read.

mod spec;

use std::f64::consts::TAU;
use std::fmt;

pub use crate::model::disturbance::{Disturbance, Jitter, MagnitudePoint, disturbance};
pub use crate::params::base::{BaseAxis, BaseMotion, BaseParams, MAX_SINES, RANDOM_LINES, Sine};
pub use spec::{BaseSpec, SpecError};

impl BaseAxis {
    /// Index into `[x, y, z]`.
    #[must_use]
    pub fn index(self) -> usize {
        match self {
            BaseAxis::X => 0,
            BaseAxis::Y => 1,
            BaseAxis::Z => 2,
        }
    }

    /// The gimbal axis whose loop this base axis disturbs (none for roll).
    #[must_use]
    pub fn disturbs(self) -> Option<crate::Axis> {
        match self {
            BaseAxis::X => None,
            BaseAxis::Y => Some(crate::Axis::Pitch),
            BaseAxis::Z => Some(crate::Axis::Yaw),
        }
    }

    fn name(self) -> &'static str {
        match self {
            BaseAxis::X => "x",
            BaseAxis::Y => "y",
            BaseAxis::Z => "z",
        }
    }
}

impl fmt::Display for BaseAxis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The base's angular rate and acceleration at an instant, in the base's
/// own frame, rad/s and rad/s^2.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaseRates {
    /// Angular rate `[p, q, r]`.
    pub w: [f64; 3],
    /// Its derivative.
    pub dw: [f64; 3],
}

/// One line of a profile's angle: frequency, amplitude (rad) and phase
/// (rad) of `amp sin(2 pi hz t + phase)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line {
    /// Frequency, Hz.
    pub hz: f64,
    /// Amplitude of the angle, rad.
    pub rad: f64,
    /// Phase, rad.
    pub phase: f64,
}

impl BaseMotion {
    /// One sine about `axis`.
    #[must_use]
    pub fn sine(axis: BaseAxis, hz: f64, deg: f64) -> Self {
        let mut parts = [Sine { hz: 0.0, deg: 0.0 }; MAX_SINES];
        parts[0] = Sine { hz, deg };
        BaseMotion::Sines {
            axis,
            count: 1,
            parts,
        }
    }

    /// The axis it turns about (`None` when still).
    #[must_use]
    pub fn axis(&self) -> Option<BaseAxis> {
        match self {
            BaseMotion::Still | BaseMotion::Imu => None,
            BaseMotion::Sines { axis, .. } | BaseMotion::Random { axis, .. } => Some(*axis),
        }
    }

    /// The angle about the axis as a sum of lines.
    #[must_use]
    pub fn lines(&self) -> Vec<Line> {
        match *self {
            BaseMotion::Still | BaseMotion::Imu => Vec::new(),
            BaseMotion::Sines { count, parts, .. } => parts[..count.min(MAX_SINES)]
                .iter()
                .map(|s| Line {
                    hz: s.hz,
                    rad: s.deg.to_radians(),
                    phase: 0.0,
                })
                .collect(),
            BaseMotion::Random {
                lo_hz,
                hi_hz,
                rms_dps,
                seed,
                ..
            } => {
                // Lines at the centres of equal bands; each carries an equal
                // share of the rate's power: rate amplitude a = rms sqrt(2/N),
                // angle amplitude a / (2 pi f).
                let n = RANDOM_LINES;
                let a = rms_dps.to_radians() * (2.0 / n as f64).sqrt();
                let mut rng = crate::rng::Rng::new(seed);
                (0..n)
                    .map(|k| {
                        let hz = lo_hz + (hi_hz - lo_hz) * (k as f64 + 0.5) / n as f64;
                        Line {
                            hz,
                            rad: a / (TAU * hz),
                            phase: TAU * rng.unit(),
                        }
                    })
                    .collect()
            }
        }
    }

    /// The base's angle about its axis at `t_s`, rad.
    #[must_use]
    pub fn angle(&self, t_s: f64) -> f64 {
        self.lines()
            .iter()
            .map(|l| l.rad * (TAU * l.hz * t_s + l.phase).sin())
            .sum()
    }

    /// The base's rate and acceleration at `t_s`. A rotation about one
    /// fixed base axis has its body rate along that axis.
    #[must_use]
    pub fn rates(&self, t_s: f64) -> BaseRates {
        let Some(axis) = self.axis() else {
            return BaseRates::default();
        };
        let (mut w, mut dw) = (0.0, 0.0);
        for l in self.lines() {
            let om = TAU * l.hz;
            let arg = om * t_s + l.phase;
            w += l.rad * om * arg.cos();
            dw -= l.rad * om * om * arg.sin();
        }
        let mut r = BaseRates::default();
        r.w[axis.index()] = w;
        r.dw[axis.index()] = dw;
        r
    }

    /// Checks every number: frequencies from 1 mHz to 1 kHz (a sines
    /// profile's lines at most [`MAX_LINE_RATIO`] apart), amplitudes
    /// finite and at most 45 deg, bands ordered.
    pub fn validate(&self) -> Result<(), crate::params::InvalidValue> {
        let bad = |key: &str, value: f64, reason| {
            Err(crate::params::InvalidValue {
                key: key.into(),
                value,
                reason,
            })
        };
        match *self {
            BaseMotion::Still | BaseMotion::Imu => Ok(()),
            BaseMotion::Sines { count, parts, .. } => {
                if count == 0 || count > MAX_SINES {
                    return bad("f", count as f64, "give 1 to 8 sines");
                }
                for s in &parts[..count] {
                    if !(s.hz.is_finite() && (MIN_HZ..=1000.0).contains(&s.hz)) {
                        return bad(
                            "f",
                            s.hz,
                            "must be above 0 (at least 0.001 Hz: slower is a tilt, not a vibration) and at most \
                             1000 Hz",
                        );
                    }
                    if !(s.deg.is_finite() && s.deg.abs() <= 45.0) {
                        return bad("deg", s.deg, "must be a finite angle of at most 45 deg");
                    }
                }
                let hz = parts[..count].iter().map(|s| s.hz);
                let (lo, hi) = (
                    hz.clone().fold(f64::INFINITY, f64::min),
                    hz.fold(0.0, f64::max),
                );
                if hi / lo > MAX_LINE_RATIO {
                    return bad(
                        "f",
                        hi,
                        "is more than 31250 times the slowest line: lines this far apart are not \
                         analysed (the jitter's peak is sampled 16 times a period of the fastest \
                         over two of the slowest)",
                    );
                }
                Ok(())
            }
            BaseMotion::Random {
                lo_hz,
                hi_hz,
                rms_dps,
                ..
            } => {
                if !(lo_hz.is_finite() && (MIN_HZ..=1000.0).contains(&lo_hz)) {
                    return bad(
                        "lo",
                        lo_hz,
                        "must be above 0 (at least 0.001 Hz: slower is a tilt, not a vibration) and at most \
                             1000 Hz",
                    );
                }
                if !(hi_hz.is_finite() && hi_hz > lo_hz && hi_hz <= 1000.0) {
                    return bad("hi", hi_hz, "must be above lo and at most 1000 Hz");
                }
                if !(rms_dps.is_finite() && (0.0..=1000.0).contains(&rms_dps)) {
                    return bad("rms_dps", rms_dps, "must be 0 to 1000 deg/s");
                }
                Ok(())
            }
        }
    }
}

/// The slowest base line, Hz.
pub const MIN_HZ: f64 = 1e-3;

/// Most times the fastest line of a sines profile may be the slowest: its
/// jitter's peak takes 16 samples a period of the fastest over two periods
/// of the slowest, at most a million.
pub const MAX_LINE_RATIO: f64 = 31_250.0;

/// A measured series of base rates (an IMU on the platform, a CSV trace),
/// interpolated linearly; the acceleration from the neighbouring samples.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BaseSeries {
    t: Vec<f64>,
    w: Vec<[f64; 3]>,
}

impl BaseSeries {
    /// A series from samples `(t_s, [p, q, r] rad/s)`, times increasing
    /// and every value finite.
    pub fn new(samples: Vec<(f64, [f64; 3])>) -> Result<Self, SpecError> {
        if samples.len() < 2 {
            return Err(SpecError::Series("needs at least two samples".into()));
        }
        for (k, (t, w)) in samples.iter().enumerate() {
            if !t.is_finite() || w.iter().any(|v| !v.is_finite()) {
                return Err(SpecError::Series(format!(
                    "sample {k}: not a finite number"
                )));
            }
            if k > 0 && *t <= samples[k - 1].0 {
                return Err(SpecError::Series(format!(
                    "sample {k}: t_s = {t} is not after {}",
                    samples[k - 1].0
                )));
            }
        }
        let (t, w) = samples.into_iter().unzip();
        Ok(Self { t, w })
    }

    /// Reads `t_s,p,q,r` rows (rad/s; a header row of names first; `#`
    /// comments and blank lines skipped).
    pub fn from_csv(text: &str) -> Result<Self, SpecError> {
        let mut rows = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            let numbers: Result<Vec<f64>, _> = cells.iter().map(|c| c.parse::<f64>()).collect();
            match numbers {
                Ok(v) if v.len() == 4 => rows.push((v[0], [v[1], v[2], v[3]])),
                Ok(v) => {
                    return Err(SpecError::Series(format!(
                        "line {}: {} values, expected 4 (t_s,p,q,r)",
                        n + 1,
                        v.len()
                    )));
                }
                Err(_) if rows.is_empty() && cells.len() == 4 => {} // the header
                Err(_) => {
                    return Err(SpecError::Series(format!(
                        "line {}: `{line}` is not four numbers",
                        n + 1
                    )));
                }
            }
        }
        Self::new(rows)
    }

    /// The rates at `t_s` (held before the first and after the last
    /// sample).
    #[must_use]
    pub fn rates(&self, t_s: f64) -> BaseRates {
        let n = self.t.len();
        let i = self.t.partition_point(|&x| x <= t_s).clamp(1, n - 1);
        let (t0, t1) = (self.t[i - 1], self.t[i]);
        let u = ((t_s - t0) / (t1 - t0)).clamp(0.0, 1.0);
        let (a, b) = (self.w[i - 1], self.w[i]);
        let inside = (t0..=t1).contains(&t_s);
        let mut r = BaseRates::default();
        for k in 0..3 {
            r.w[k] = a[k] + u * (b[k] - a[k]);
            r.dw[k] = if inside {
                (b[k] - a[k]) / (t1 - t0)
            } else {
                0.0
            };
        }
        r
    }
}

#[cfg(test)]
mod tests;
