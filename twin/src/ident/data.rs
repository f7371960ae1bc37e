//! Checks on the telemetry, its segments, and which channels it measures.

use std::collections::BTreeMap;
use std::ops::Range;

use super::{AmpSeries, CameraSeries, IdentError};

/// Fewest telemetry samples [`super::identify`] works from.
pub const MIN_SAMPLES: usize = 50;

/// Fewest camera frames the latency is fitted from.
pub const MIN_FRAMES: usize = 10;

/// Shortest segment kept, samples.
const MIN_SEGMENT: usize = 3;

/// A gap is an interval longer than this many median intervals.
const GAP_FACTOR: f64 = 1.5;

/// The telemetry, checked and cut into segments without gaps.
#[derive(Debug)]
pub(super) struct Prepared<'a> {
    pub amp: &'a AmpSeries,
    /// Runs of samples without a gap, each at least [`MIN_SEGMENT`] long.
    pub segments: Vec<Range<usize>>,
    /// Whether `v_out` is measured (not constant).
    pub has_v: bool,
    /// Whether `current_a` is measured (not constant).
    pub has_i: bool,
    /// Median sampling interval, s.
    pub median_dt_s: f64,
    /// Samples left out with segments too short to use.
    pub dropped: usize,
}

fn check_finite(field: &'static str, values: &[f64]) -> Result<(), IdentError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(IdentError::NonFinite {
            field,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

fn check_length(field: &'static str, values: &[f64], expected: usize) -> Result<(), IdentError> {
    if values.len() == expected {
        Ok(())
    } else {
        Err(IdentError::LengthMismatch {
            field,
            len: values.len(),
            expected,
        })
    }
}

fn check_increasing(t_s: &[f64]) -> Result<(), IdentError> {
    match t_s.windows(2).position(|w| w[1] <= w[0]) {
        Some(i) => Err(IdentError::NotIncreasing {
            field: "t_s",
            index: i + 1,
            t_s: t_s[i + 1],
            previous: t_s[i],
        }),
        None => Ok(()),
    }
}

/// Whether a channel varies (a source that fills it with one value does
/// not measure it).
pub(super) fn varies(values: &[f64]) -> bool {
    values
        .first()
        .is_some_and(|a| values.iter().any(|v| v != a))
}

/// Standard deviation about the mean.
pub(super) fn std_dev(values: &[f64]) -> f64 {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt()
}

impl<'a> Prepared<'a> {
    /// Checks `amp` (lengths, finite values, increasing time, excitation)
    /// and cuts it at its gaps.
    pub(super) fn new(amp: &'a AmpSeries) -> Result<Self, IdentError> {
        let n = amp.t_s.len();
        let fields = [
            ("v_cmd", &amp.v_cmd),
            ("v_out", &amp.v_out),
            ("current_a", &amp.current_a),
            ("omega_rad_s", &amp.omega_rad_s),
        ];
        for (field, values) in fields {
            check_length(field, values, n)?;
        }
        if n < MIN_SAMPLES {
            return Err(IdentError::TooFewSamples {
                got: n,
                need: MIN_SAMPLES,
            });
        }
        check_finite("t_s", &amp.t_s)?;
        for (field, values) in fields {
            check_finite(field, values)?;
        }
        check_increasing(&amp.t_s)?;
        for (field, values) in [("v_cmd", &amp.v_cmd), ("omega_rad_s", &amp.omega_rad_s)] {
            if !varies(values) {
                return Err(IdentError::NoExcitation {
                    field,
                    value: values[0],
                });
            }
        }
        let steps: Vec<f64> = amp.t_s.windows(2).map(|w| w[1] - w[0]).collect();
        // At least MIN_SAMPLES samples, so there are steps.
        let median_dt_s = crate::stats::median(&steps).unwrap_or(f64::NAN);
        let mut segments = Vec::new();
        let mut dropped = 0;
        let mut start = 0;
        for k in 1..=n {
            if k == n || amp.t_s[k] - amp.t_s[k - 1] > GAP_FACTOR * median_dt_s {
                if k - start >= MIN_SEGMENT {
                    segments.push(start..k);
                } else {
                    dropped += k - start;
                }
                start = k;
            }
        }
        let usable = n - dropped;
        if usable < MIN_SAMPLES {
            return Err(IdentError::TooFewSamples {
                got: usable,
                need: MIN_SAMPLES,
            });
        }
        Ok(Self {
            amp,
            segments,
            has_v: varies(&amp.v_out),
            has_i: varies(&amp.current_a),
            median_dt_s,
            dropped,
        })
    }

    /// Sample pairs `(k, k + 1)` within segments, as the index `k`.
    pub(super) fn intervals(&self) -> impl Iterator<Item = usize> + '_ {
        self.segments.iter().flat_map(|s| s.start..s.end - 1)
    }

    /// Interval `k` to `k + 1`, s.
    pub(super) fn dt(&self, k: usize) -> f64 {
        self.amp.t_s[k + 1] - self.amp.t_s[k]
    }

    /// The segment that holds time `t_s`, if any.
    pub(super) fn segment_at(&self, t_s: f64) -> Option<usize> {
        let t = &self.amp.t_s;
        self.segments
            .iter()
            .position(|s| t[s.start] <= t_s && t_s <= t[s.end - 1])
    }
}

/// Checks the camera frames: lengths, finite values, increasing stamps.
pub(super) fn check_camera(camera: &CameraSeries) -> Result<(), IdentError> {
    check_length("camera.px", &camera.px, camera.t_s.len())?;
    check_finite("camera.t_s", &camera.t_s)?;
    check_finite("camera.px", &camera.px)?;
    if !camera.delivery_s.is_finite() {
        return Err(IdentError::NonFinite {
            field: "camera.delivery_s",
            index: 0,
            value: camera.delivery_s,
        });
    }
    match camera.t_s.windows(2).position(|w| w[1] <= w[0]) {
        Some(i) => Err(IdentError::NotIncreasing {
            field: "camera.t_s",
            index: i + 1,
            t_s: camera.t_s[i + 1],
            previous: camera.t_s[i],
        }),
        None => Ok(()),
    }
}

/// A measured channel the fit compares with the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(super) enum Channel {
    /// Amplifier output, V.
    V,
    /// Armature current, A.
    I,
    /// Motor speed, rad/s.
    W,
}

impl Channel {
    /// The key of the channel in reports.
    pub(super) fn key(self) -> &'static str {
        match self {
            Channel::V => "v_out",
            Channel::I => "current_a",
            Channel::W => "omega_rad_s",
        }
    }

    pub(super) fn measured<'a>(self, data: &Prepared<'a>) -> &'a [f64] {
        match self {
            Channel::V => &data.amp.v_out,
            Channel::I => &data.amp.current_a,
            Channel::W => &data.amp.omega_rad_s,
        }
    }
}

/// Each measured channel's noise level (or spread) the fit divides its
/// errors by, in the channel's unit.
pub(super) type Weights = BTreeMap<Channel, f64>;
