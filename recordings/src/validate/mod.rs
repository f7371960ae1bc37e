//! The twin checked against the real gimbal from a recording that holds
//! both, in the manner of the paper's Tables III-IV.
//!
//! Each stream is measured on its own clock: the twin on its simulated
//! time (`t_s` of `twin/state`), the hardware on its own (`t_s` of
//! `hw/*`). The two clocks are aligned once, from the least delayed
//! messages of each (the smallest difference between receive time and
//! stamp), so how loaded the recording machine was does not enter the
//! metrics. The camera's delivery latency (receive time against capture
//! time, beyond the amplifiers' own) is reported as a figure of its own.
//!
//! The recording is cut into segments of one gain set (`twin/info`, on
//! the twin's clock); in each, every step of the aim point is a test whose
//! window ends at the next step, the next change of gains or parameters,
//! a pause, or the end of the data.

use serde::Serialize;
use twin::analysis::{StepInfo, step_info_interpolated};
use twin::bus::hw::{HwAmp, HwCamera};
use twin::bus::{Mode, StateMsg, TwinInfo};
use twin::{Axis, Config, Gains, ScreenParams};

use crate::Recording;

/// Why a recording cannot be validated.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ValidateError {
    /// The smallest step is not a positive number of cm.
    #[error("--min-step-cm {0}: must be a positive number of cm")]
    BadMinStep(String),
    /// No unit's twin in the file.
    #[error("no twin/state in the recording: nothing to compare with")]
    NoTwin,
    /// Several units, none chosen.
    #[error("the recording holds the units {0}: choose one with --unit")]
    SeveralUnits(String),
    /// The unit asked for is not in the file.
    #[error("no twin/state of unit {0} in the recording (it holds {1})")]
    NoSuchUnit(String, String),
    /// The twin is there, the camera is not.
    #[error("no hw/camera of unit {0} in the recording: no real response to compare")]
    NoCamera(String),
}

/// What to validate.
#[derive(Debug, Clone, Default)]
pub struct ValidateOptions {
    /// The unit; `None`: the only one in the file.
    pub unit: Option<String>,
    /// Smallest aim step taken as a test, cm.
    pub min_step_cm: f64,
}

/// The result for one unit.
#[derive(Debug, Clone, Serialize)]
pub struct Validation {
    /// The unit.
    pub unit: String,
    /// Hardware clock minus twin clock, s: a hardware stamp `t` is twin
    /// time `t - hw_clock_offset_s`.
    pub hw_clock_offset_s: f64,
    /// Which stream the hardware clock was aligned from: `hw/amp` (sent
    /// as sampled) or `hw/camera` (when there are no amplifier samples;
    /// the camera's latency then shifts the real response).
    pub aligned_from: &'static str,
    /// Camera delivery latency beyond the amplifiers', ms (when both were
    /// recorded).
    pub camera_latency_ms: Option<Latency>,
    /// The step tests, in time order.
    pub tests: Vec<StepTest>,
}

/// A latency's distribution.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Latency {
    /// Median, ms.
    pub median: f64,
    /// 99th percentile, ms.
    pub p99: f64,
    /// Samples it is taken over.
    pub frames: usize,
}

/// One step test.
#[derive(Debug, Clone, Serialize)]
pub struct StepTest {
    /// The axis.
    pub axis: Axis,
    /// When the aim point stepped, s of twin time: the last state with the
    /// old aim point (the step came within one state period after it).
    pub at_s: f64,
    /// The step, cm.
    pub step_cm: f64,
    /// Length of the response compared, s.
    pub window_s: f64,
    /// What ended the window: `next step`, `gains changed`, `parameters
    /// changed`, `paused` or `end of data`.
    pub ended_by: &'static str,
    /// The gains in force (`null` when no `twin/info` came before).
    pub gains: Option<Gains>,
    /// Step metrics of the real response (camera capture times).
    pub real: Option<StepInfo>,
    /// Step metrics of the twin's response (its simulated time).
    pub twin: Option<StepInfo>,
    /// RMS of real minus twin over the window, as % of the step.
    pub nrmse_pct: Option<f64>,
    /// Camera frames in the window.
    pub frames: usize,
}

/// The streams of one unit, each with its receive time (s since the
/// epoch) and its own stamp.
#[derive(Default)]
struct Streams {
    states: Vec<(f64, StateMsg)>,
    amps: Vec<(f64, f64)>,
    frames: Vec<(f64, HwCamera)>,
    infos: Vec<TwinInfo>,
}

/// `laser/<unit>/<rest>`, split.
fn unit_of(topic: &str) -> Option<(&str, &str)> {
    let rest = topic.strip_prefix("laser/")?;
    rest.split_once('/')
}

fn units(rec: &Recording) -> Vec<String> {
    let mut units: Vec<String> = rec
        .channels
        .values()
        .filter_map(|c| unit_of(&c.topic))
        .filter(|(_, rest)| *rest == "twin/state")
        .map(|(u, _)| u.to_owned())
        .collect();
    units.sort();
    units.dedup();
    units
}

fn gather(rec: &Recording, unit: &str) -> Streams {
    let mut s = Streams::default();
    for m in &rec.messages {
        let Some((u, rest)) = rec.channels.get(&m.channel).and_then(|c| unit_of(&c.topic)) else {
            continue;
        };
        if u != unit {
            continue;
        }
        let log_s = m.log_time_ns as f64 * 1e-9;
        match rest {
            "twin/state" => {
                if let Ok(st) = serde_json::from_slice::<StateMsg>(&m.data) {
                    s.states.push((log_s, st));
                }
            }
            "hw/camera" => {
                if let Ok(c) = serde_json::from_slice::<HwCamera>(&m.data) {
                    s.frames.push((log_s, c));
                }
            }
            "twin/info" => {
                if let Ok(i) = serde_json::from_slice::<TwinInfo>(&m.data) {
                    s.infos.push(i);
                }
            }
            r if r.starts_with("hw/amp/") => {
                if let Ok(a) = serde_json::from_slice::<HwAmp>(&m.data) {
                    s.amps.push((log_s, a.t_s));
                }
            }
            _ => {}
        }
    }
    s.states.sort_by(|a, b| a.1.t_s.total_cmp(&b.1.t_s));
    s.frames.sort_by(|a, b| a.1.t_s.total_cmp(&b.1.t_s));
    s.infos.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    s
}

/// The smallest receive-minus-stamp difference: the clock's offset from
/// the receiver's, plus the least latency seen.
fn least_delay(pairs: impl Iterator<Item = (f64, f64)>) -> Option<f64> {
    pairs
        .map(|(log_s, t_s)| log_s - t_s)
        .filter(|d| d.is_finite())
        .min_by(f64::total_cmp)
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    let k = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[k.min(sorted.len() - 1)]
}

/// A time series, interpolated linearly between its samples.
struct Series {
    t: Vec<f64>,
    v: Vec<f64>,
}

impl Series {
    fn new(points: impl Iterator<Item = (f64, f64)>) -> Self {
        let (t, v) = points
            .filter(|(t, v)| t.is_finite() && v.is_finite())
            .unzip();
        Self { t, v }
    }

    fn at(&self, t: f64) -> Option<f64> {
        let i = self.t.partition_point(|x| *x < t);
        match (i.checked_sub(1), self.t.get(i)) {
            (Some(a), Some(&tb)) => {
                let ta = self.t[a];
                let u = if tb > ta { (t - ta) / (tb - ta) } else { 0.0 };
                Some(self.v[a] + u * (self.v[i] - self.v[a]))
            }
            (None, Some(&tb)) => (tb - t < 1e-9).then_some(self.v[0]),
            (Some(a), None) => (t - self.t[a] < 0.05).then_some(self.v[a]),
            (None, None) => None,
        }
    }

    /// The value of the last sample at or before `t`: where the series
    /// was when something happened at `t`.
    fn last_at(&self, t: f64) -> Option<f64> {
        let i = self.t.partition_point(|x| *x <= t);
        i.checked_sub(1).map(|k| self.v[k])
    }

    /// The samples in `[from, to)`.
    fn window(&self, from: f64, to: f64) -> impl Iterator<Item = (f64, f64)> + '_ {
        let a = self.t.partition_point(|x| *x < from);
        let b = self.t.partition_point(|x| *x < to);
        self.t[a..b]
            .iter()
            .copied()
            .zip(self.v[a..b].iter().copied())
    }
}

/// Validates the recording of one unit.
///
/// # Errors
/// A bad option, no twin, several units and none chosen, or no camera.
pub fn validate(rec: &Recording, options: &ValidateOptions) -> Result<Validation, ValidateError> {
    let min_step = options.min_step_cm;
    if !(min_step.is_finite() && min_step > 0.0) {
        return Err(ValidateError::BadMinStep(min_step.to_string()));
    }
    let all = units(rec);
    let unit = match (&options.unit, all.as_slice()) {
        (_, []) => return Err(ValidateError::NoTwin),
        (Some(u), _) if all.contains(u) => u.clone(),
        (Some(u), _) => return Err(ValidateError::NoSuchUnit(u.clone(), all.join(", "))),
        (None, [one]) => one.clone(),
        (None, _) => return Err(ValidateError::SeveralUnits(all.join(", "))),
    };
    let s = gather(rec, &unit);
    if s.frames.is_empty() {
        return Err(ValidateError::NoCamera(unit));
    }
    let twin_delay = least_delay(s.states.iter().map(|(l, st)| (*l, st.t_s))).unwrap_or(0.0);
    let amp_delay = least_delay(s.amps.iter().copied());
    let camera_delay = least_delay(s.frames.iter().map(|(l, c)| (*l, c.t_s)));
    let (hw_delay, aligned_from) = match amp_delay {
        Some(d) => (d, "hw/amp"),
        None => (camera_delay.unwrap_or(twin_delay), "hw/camera"),
    };
    let hw_clock_offset_s = twin_delay - hw_delay;
    let camera_latency_ms = amp_delay.map(|amp| {
        let mut lat: Vec<f64> = s
            .frames
            .iter()
            .map(|(l, c)| (l - c.t_s - amp) * 1e3)
            .filter(|d| d.is_finite())
            .collect();
        lat.sort_by(f64::total_cmp);
        Latency {
            median: percentile(&lat, 0.5),
            p99: percentile(&lat, 0.99),
            frames: lat.len(),
        }
    });
    let mut tests = Vec::new();
    for axis in Axis::ALL {
        tests.extend(axis_tests(&s, axis, hw_clock_offset_s, min_step));
    }
    tests.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    Ok(Validation {
        unit,
        hw_clock_offset_s,
        aligned_from,
        camera_latency_ms,
        tests,
    })
}

/// The config in force at twin time `t` (the last info at or before it).
fn config_at(infos: &[TwinInfo], t: f64) -> Option<&Config> {
    infos.iter().rev().find(|i| i.t_s <= t).map(|i| &i.config)
}

/// Where the window of a step at `at` ends, and why.
fn window_end(s: &Streams, axis: Axis, at: f64, next_step: Option<f64>) -> (f64, &'static str) {
    let last = s.states.last().map_or(at, |st| st.1.t_s);
    let mut end = (
        next_step.unwrap_or(last),
        next_step.map_or("end of data", |_| "next step"),
    );
    // A change of this axis's gains or plant, or of what both share.
    let relevant = |c: &Config| (*c.axis(axis), c.screen, c.sim);
    let config = config_at(&s.infos, at).map(relevant);
    if let Some(i) = s
        .infos
        .iter()
        .find(|i| i.t_s > at && Some(relevant(&i.config)) != config)
    {
        let gains_changed = config.is_none_or(|c| c.0.gains != i.config.axis(axis).gains);
        let why = if gains_changed {
            "gains changed"
        } else {
            "parameters changed"
        };
        if i.t_s < end.0 {
            end = (i.t_s, why);
        }
    }
    if let Some(p) = s
        .states
        .iter()
        .find(|st| st.1.t_s > at && st.1.mode != Mode::Running)
        && p.1.t_s < end.0
    {
        end = (p.1.t_s, "paused");
    }
    end
}

fn axis_tests(s: &Streams, axis: Axis, hw_offset_s: f64, min_step: f64) -> Vec<StepTest> {
    let cm_per_px = s
        .infos
        .first()
        .map_or(ScreenParams::default().cm_per_px(), |i| {
            i.config.screen.cm_per_px()
        });
    let twin = Series::new(
        s.states
            .iter()
            .filter_map(|st| Some((st.1.t_s, st.1.axis(axis).measured_cm?))),
    );
    let pick = |c: &HwCamera| if axis == Axis::Yaw { c.x_px } else { c.y_px };
    let real = Series::new(
        s.frames
            .iter()
            .filter_map(|f| Some((f.1.t_s - hw_offset_s, pick(&f.1)? * cm_per_px))),
    );
    // Steps: where the aim point changes between two states. The step
    // happened after the first of them (the last with the old aim point),
    // which is where both responses start: rise and overshoot are exact,
    // settling may count up to one state period more.
    let aim = |st: &StateMsg| st.axis(axis).aim_cm;
    let steps: Vec<(f64, f64)> = s
        .states
        .windows(2)
        .filter(|w| (aim(&w[1].1) - aim(&w[0].1)).abs() >= min_step)
        .map(|w| (w[0].1.t_s, aim(&w[1].1) - aim(&w[0].1)))
        .collect();
    let mut tests = Vec::new();
    for (k, &(at, step)) in steps.iter().enumerate() {
        let (end, ended_by) = window_end(s, axis, at, steps.get(k + 1).map(|n| n.0));
        if end - at < 0.1 {
            continue;
        }
        // Displacement from where each was at the step: the twin has a state
        // there; the camera's last frame before it is where the real dot
        // was.
        let (Some(real0), Some(twin0)) = (real.last_at(at), twin.at(at)) else {
            continue;
        };
        let (twin_t, twin_y): (Vec<f64>, Vec<f64>) = twin
            .window(at, end)
            .map(|(t, v)| (t - at, v - twin0))
            .unzip();
        let frames: Vec<(f64, f64)> = real.window(at, end).collect();
        let (real_t, real_y): (Vec<f64>, Vec<f64>) = std::iter::once((0.0, 0.0))
            .chain(frames.iter().map(|(t, v)| (t - at, v - real0)))
            .unzip();
        // Compared at the camera's frames, the finely sampled twin
        // interpolated there.
        let both: Vec<f64> = frames
            .iter()
            .filter_map(|(t, v)| Some(v - real0 - (twin.at(*t)? - twin0)))
            .collect();
        let nrmse_pct = (!both.is_empty()).then(|| {
            let mse = both.iter().map(|d| d * d).sum::<f64>() / both.len() as f64;
            100.0 * mse.sqrt() / step.abs()
        });
        tests.push(StepTest {
            axis,
            at_s: at,
            step_cm: step,
            window_s: end - at,
            ended_by,
            gains: config_at(&s.infos, at).map(|c| c.axis(axis).gains),
            real: step_info_interpolated(&real_t, &real_y, step),
            twin: step_info_interpolated(&twin_t, &twin_y, step),
            nrmse_pct,
            frames: frames.len(),
        });
    }
    tests
}

#[cfg(test)]
mod tests;
