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

use laser_bus::hw::{HwAmp, HwCamera};
use laser_bus::{Mode, StateMsg, TwinInfo};
use serde::Serialize;
use twin::analysis::{StepInfo, step_info_interpolated};
use twin::stats::percentile;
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
    /// Another model to compare with the real gimbal too (a parameter file
    /// fitted by `laser identify`): each step simulated with it and the
    /// gains in force.
    pub model: Option<Config>,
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
    /// changed`, `paused`, `excitation` or `end of data`.
    pub ended_by: &'static str,
    /// The gains in force (`null` when no `twin/info` came before).
    pub gains: Option<Gains>,
    /// Step metrics of the real response (camera capture times).
    pub real: Option<StepInfo>,
    /// Step metrics of the twin's response (its simulated time).
    pub twin: Option<StepInfo>,
    /// RMS of real minus twin over the window, as % of the step.
    pub nrmse_pct: Option<f64>,
    /// Step metrics of the other model's response (`--config`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<StepInfo>,
    /// RMS of real minus the other model over the window, as % of the
    /// step (`--config`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model_nrmse_pct: Option<f64>,
    /// Camera frames in the window.
    pub frames: usize,
    /// The responses compared, for a plot (not in the JSON).
    #[serde(skip)]
    pub curves: StepCurves,
}

/// Most points of each response [`StepCurves`] keeps.
pub const CURVE_POINTS: usize = 800;

/// The responses of one step test, each `(s after the step, cm from
/// where it was)`, over at most [`MODEL_WINDOW_S`] and every n-th sample
/// so that each has at most [`CURVE_POINTS`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepCurves {
    /// The real dot (camera frames).
    pub real: Vec<(f64, f64)>,
    /// The twin's dot (as its controller saw it).
    pub twin: Vec<(f64, f64)>,
    /// The other model's (`--config`), when there is one.
    pub model: Vec<(f64, f64)>,
}

/// The first [`MODEL_WINDOW_S`] of `t`, `y`, thinned to [`CURVE_POINTS`].
fn curve(t: &[f64], y: &[f64]) -> Vec<(f64, f64)> {
    let n = t.partition_point(|x| *x <= MODEL_WINDOW_S).min(y.len());
    let every = n.div_ceil(CURVE_POINTS).max(1);
    t[..n]
        .iter()
        .copied()
        .zip(y[..n].iter().copied())
        .step_by(every)
        .collect()
}

/// What validation keeps of one twin state: the twin's time and mode,
/// and per axis the aim point and the measured dot, cm.
#[derive(Debug, Clone, Copy)]
struct State {
    t_s: f64,
    mode: Mode,
    aim_cm: [f64; 2],
    measured_cm: [Option<f64>; 2],
    /// An excitation moves the aim point (its changes are not steps).
    excited: [bool; 2],
}

impl State {
    fn of(st: &StateMsg) -> Self {
        Self {
            t_s: st.t_s,
            mode: st.mode,
            aim_cm: [st.yaw.aim_cm, st.pitch.aim_cm],
            measured_cm: [st.yaw.measured_cm, st.pitch.measured_cm],
            excited: [st.yaw.excite.is_some(), st.pitch.excite.is_some()],
        }
    }
}

/// What validation keeps of one camera frame.
#[derive(Debug, Clone, Copy)]
struct Frame {
    t_s: f64,
    x_px: Option<f64>,
    y_px: Option<f64>,
}

/// The streams of one unit, each with its receive time (s since the
/// epoch) and its own stamp; of the amplifiers only their least delay.
#[derive(Default)]
struct Streams {
    states: Vec<(f64, State)>,
    amp_delay: Option<f64>,
    frames: Vec<(f64, Frame)>,
    infos: Vec<TwinInfo>,
}

/// `laser/<unit>/<rest>`, split.
fn unit_of(topic: &str) -> Option<(&str, &str)> {
    let rest = topic.strip_prefix("laser/")?;
    rest.split_once('/')
}

/// The recording taken in one message at a time (from a file streamed, or
/// from memory), keeping only what validation needs of each unit: a few
/// numbers per state and frame, not the messages.
#[derive(Default)]
pub struct Gathered {
    units: std::collections::BTreeMap<String, Streams>,
}

impl Gathered {
    /// Nothing taken yet.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Takes one message on `topic`, received at `log_time_ns`; what is
    /// not ours or cannot be read is left out.
    pub fn take(&mut self, topic: &str, log_time_ns: u64, data: &[u8]) {
        let Some((unit, rest)) = unit_of(topic) else {
            return;
        };
        let log_s = log_time_ns as f64 * 1e-9;
        let known = self.units.contains_key(unit);
        // A unit exists once its twin has spoken; before that, keep only
        // what may belong to a twin to come.
        let s = if known {
            self.units.get_mut(unit)
        } else {
            match rest {
                "twin/state" | "hw/camera" | "twin/info" => {
                    Some(self.units.entry(unit.to_owned()).or_default())
                }
                r if r.starts_with("hw/amp/") => {
                    Some(self.units.entry(unit.to_owned()).or_default())
                }
                _ => None,
            }
        };
        let Some(s) = s else { return };
        match rest {
            "twin/state" => {
                if let Ok(st) = serde_json::from_slice::<StateMsg>(data) {
                    s.states.push((log_s, State::of(&st)));
                }
            }
            "hw/camera" => {
                if let Ok(c) = serde_json::from_slice::<HwCamera>(data) {
                    let f = Frame {
                        t_s: c.t_s,
                        x_px: c.x_px,
                        y_px: c.y_px,
                    };
                    s.frames.push((log_s, f));
                }
            }
            "twin/info" => {
                if let Ok(i) = serde_json::from_slice::<TwinInfo>(data) {
                    s.infos.push(i);
                }
            }
            r if r.starts_with("hw/amp/") => {
                if let Ok(a) = serde_json::from_slice::<HwAmp>(data) {
                    let d = log_s - a.t_s;
                    if d.is_finite() && s.amp_delay.is_none_or(|m| d < m) {
                        s.amp_delay = Some(d);
                    }
                }
            }
            _ => {}
        }
    }

    /// The units whose twin was recorded.
    fn units(&self) -> Vec<String> {
        self.units
            .iter()
            .filter(|(_, s)| !s.states.is_empty())
            .map(|(u, _)| u.clone())
            .collect()
    }
}

/// A recording in memory, gathered.
fn gather(rec: &Recording) -> Gathered {
    let mut g = Gathered::new();
    for m in &rec.messages {
        if let Some(c) = rec.channels.get(&m.channel) {
            g.take(&c.topic, m.log_time_ns, &m.data);
        }
    }
    g
}

/// The smallest receive-minus-stamp difference: the clock's offset from
/// the receiver's, plus the least latency seen.
fn least_delay(pairs: impl Iterator<Item = (f64, f64)>) -> Option<f64> {
    pairs
        .map(|(log_s, t_s)| log_s - t_s)
        .filter(|d| d.is_finite())
        .min_by(f64::total_cmp)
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
    validate_gathered(gather(rec), options)
}

/// Validates one unit of a recording taken in with [`Gathered::take`].
///
/// # Errors
/// A bad option, no twin, several units and none chosen, or no camera.
pub fn validate_gathered(
    mut gathered: Gathered,
    options: &ValidateOptions,
) -> Result<Validation, ValidateError> {
    validate_unit(&mut gathered, options)
}

/// Validates one unit of a recording taken in with [`Gathered::take`],
/// taking that unit's streams out of `gathered` (the others stay for
/// their own validation).
///
/// # Errors
/// A bad option, no twin, several units and none chosen, or no camera.
pub fn validate_unit(
    gathered: &mut Gathered,
    options: &ValidateOptions,
) -> Result<Validation, ValidateError> {
    let min_step = options.min_step_cm;
    if !(min_step.is_finite() && min_step > 0.0) {
        return Err(ValidateError::BadMinStep(min_step.to_string()));
    }
    let all = gathered.units();
    let unit = match (&options.unit, all.as_slice()) {
        (_, []) => return Err(ValidateError::NoTwin),
        (Some(u), _) if all.contains(u) => u.clone(),
        (Some(u), _) => return Err(ValidateError::NoSuchUnit(u.clone(), all.join(", "))),
        (None, [one]) => one.clone(),
        (None, _) => return Err(ValidateError::SeveralUnits(all.join(", "))),
    };
    let mut s = gathered.units.remove(&unit).unwrap_or_default();
    s.states.sort_by(|a, b| a.1.t_s.total_cmp(&b.1.t_s));
    s.frames.sort_by(|a, b| a.1.t_s.total_cmp(&b.1.t_s));
    s.infos.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    if s.frames.is_empty() {
        return Err(ValidateError::NoCamera(unit));
    }
    let twin_delay = least_delay(s.states.iter().map(|(l, st)| (*l, st.t_s))).unwrap_or(0.0);
    let amp_delay = s.amp_delay;
    let camera_delay = least_delay(s.frames.iter().map(|(l, c)| (*l, c.t_s)));
    let (hw_delay, aligned_from) = match amp_delay {
        Some(d) => (d, "hw/amp"),
        None => (camera_delay.unwrap_or(twin_delay), "hw/camera"),
    };
    let hw_clock_offset_s = twin_delay - hw_delay;
    let camera_latency_ms = amp_delay.and_then(|amp| {
        let lat: Vec<f64> = s
            .frames
            .iter()
            .map(|(l, c)| (l - c.t_s - amp) * 1e3)
            .filter(|d| d.is_finite())
            .collect();
        Some(Latency {
            median: percentile(&lat, 0.5)?,
            p99: percentile(&lat, 0.99)?,
            frames: lat.len(),
        })
    });
    let mut tests = Vec::new();
    for axis in Axis::ALL {
        tests.extend(axis_tests(
            &s,
            axis,
            hw_clock_offset_s,
            min_step,
            options.model.as_ref(),
        ));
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
    if let Some(p) = s
        .states
        .iter()
        .find(|st| st.1.t_s > at && st.1.excited[axis as usize])
        && p.1.t_s < end.0
    {
        end = (p.1.t_s, "excitation");
    }
    end
}

/// Longest stretch of a step simulated with another model, s.
const MODEL_WINDOW_S: f64 = 10.0;

/// How long before a step the real dot's starting point is taken, s.
const REAL_BEFORE_S: f64 = 0.1;

/// The response of `model` with `gains` to a step of `step_cm` on `axis`
/// over `window_s`: the dot's displacement, cm, every 1 ms (where it is,
/// as the camera's capture stamps say, not where its controller last saw
/// it).
fn model_response(
    model: &Config,
    gains: Gains,
    axis: Axis,
    step_cm: f64,
    window_s: f64,
) -> Option<Series> {
    let mut c = *model;
    c.axis_mut(axis).gains = gains;
    let center = c.screen.center_cm();
    let mut points = Vec::new();
    let mut next_s = 0.0;
    twin::sim::run_step_streaming(&c, axis, step_cm, window_s, |t, st| {
        if t >= next_s {
            next_s = t + 1e-3;
            if let Some(d) = st.dot_cm {
                points.push((t, d - center));
            }
        }
    })
    .ok()?;
    Some(Series::new(points.into_iter()))
}

/// RMS of `diffs` as % of `step`.
fn nrmse(diffs: &[f64], step: f64) -> Option<f64> {
    (!diffs.is_empty()).then(|| {
        let mse = diffs.iter().map(|d| d * d).sum::<f64>() / diffs.len() as f64;
        100.0 * mse.sqrt() / step.abs()
    })
}

fn axis_tests(
    s: &Streams,
    axis: Axis,
    hw_offset_s: f64,
    min_step: f64,
    model: Option<&Config>,
) -> Vec<StepTest> {
    let cm_per_px = s
        .infos
        .first()
        .map_or(ScreenParams::default().cm_per_px(), |i| {
            i.config.screen.cm_per_px()
        });
    let twin = Series::new(
        s.states
            .iter()
            .filter_map(|st| Some((st.1.t_s, st.1.measured_cm[axis as usize]?))),
    );
    let pick = |c: &Frame| if axis == Axis::Yaw { c.x_px } else { c.y_px };
    let real = Series::new(
        s.frames
            .iter()
            .filter_map(|f| Some((f.1.t_s - hw_offset_s, pick(&f.1)? * cm_per_px))),
    );
    // Steps: where the aim point changes between two states. The step
    // happened after the first of them (the last with the old aim point),
    // which is where both responses start: rise and overshoot are exact,
    // settling may count up to one state period more.
    let aim = |st: &State| st.aim_cm[axis as usize];
    let steps: Vec<(f64, f64)> = s
        .states
        .windows(2)
        .filter(|w| (aim(&w[1].1) - aim(&w[0].1)).abs() >= min_step)
        // An excitation moves the aim point by itself, and its last value
        // falls back to the set point as it ends.
        .filter(|w| !(w[0].1.excited[axis as usize] || w[1].1.excited[axis as usize]))
        .map(|w| (w[0].1.t_s, aim(&w[1].1) - aim(&w[0].1)))
        .collect();
    let mut tests = Vec::new();
    for (k, &(at, step)) in steps.iter().enumerate() {
        let (end, ended_by) = window_end(s, axis, at, steps.get(k + 1).map(|n| n.0));
        if end - at < 0.1 {
            continue;
        }
        // Displacement from where each was at the step: the twin has a state
        // there; the real dot is where the camera last saw it a little
        // before (the clocks are aligned from receive times, which a busy
        // recorder can put tens of ms off: a frame just before the step
        // may already show the real response).
        let before = steps
            .get(k.wrapping_sub(1))
            .map_or(REAL_BEFORE_S, |p| REAL_BEFORE_S.min(0.5 * (at - p.0)));
        let (Some(real0), Some(twin0)) = (real.last_at(at - before), twin.at(at)) else {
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
        let nrmse_pct = nrmse(&both, step);
        let gains = config_at(&s.infos, at).map(|c| c.axis(axis).gains);
        let other = model
            .zip(gains)
            // A step's response is over within seconds; the rest of a long
            // window costs simulation and adds nothing.
            .and_then(|(m, g)| model_response(m, g, axis, step, (end - at).min(MODEL_WINDOW_S)));
        let model_curve = other.as_ref().map_or_else(Vec::new, |m| curve(&m.t, &m.v));
        let (model_info, model_nrmse_pct) = other.map_or((None, None), |m| {
            let diffs: Vec<f64> = frames
                .iter()
                .filter_map(|(t, v)| Some(v - real0 - m.at(t - at)?))
                .collect();
            (
                step_info_interpolated(&m.t, &m.v, step),
                nrmse(&diffs, step),
            )
        });
        tests.push(StepTest {
            axis,
            at_s: at,
            step_cm: step,
            window_s: end - at,
            ended_by,
            gains,
            real: step_info_interpolated(&real_t, &real_y, step),
            twin: step_info_interpolated(&twin_t, &twin_y, step),
            nrmse_pct,
            model: model_info,
            model_nrmse_pct,
            frames: frames.len(),
            curves: StepCurves {
                real: curve(&real_t, &real_y),
                twin: curve(&twin_t, &twin_y),
                model: model_curve,
            },
        });
    }
    tests
}

#[cfg(test)]
mod tests;
