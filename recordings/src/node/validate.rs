//! `laser validate`: the twin checked against the real gimbal from a
//! recording that holds both, in the manner of the paper's Tables III-IV.
//!
//! The recording is cut into segments with one gain set (from the twin's
//! `twin/info`); in each, every step of an aim point (seen in `twin/state`)
//! is a test: the real response is the camera's dot (`hw/camera`), the
//! twin's is its measured dot, both as displacement from where they were at
//! the step, on the recorder's clock (log time: a camera frame counts when
//! it was delivered, so the camera's latency is part of the real response,
//! as the controller sees it).

use std::fmt::Write as _;
use std::path::PathBuf;

use crate::Recording;
use anyhow::{Result, bail};
use serde::Serialize;
use twin::analysis::{StepInfo, step_info_interpolated};
use twin::bus::hw::HwCamera;
use twin::bus::{StateMsg, TwinInfo};
use twin::{Axis, Gains};

/// Arguments of `laser validate`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// A recording with the twin and the hardware (or the emulator).
    pub file: PathBuf,
    /// Print as JSON.
    #[arg(long)]
    pub json: bool,
    /// Smallest aim step taken as a test, cm.
    #[arg(long, value_name = "CM", default_value_t = 0.2)]
    pub min_step_cm: f64,
}

/// One step test.
#[derive(Debug, Clone, Serialize)]
pub struct StepTest {
    /// The axis.
    pub axis: Axis,
    /// When the aim point stepped, s from the start of the recording.
    pub at_s: f64,
    /// The step, cm.
    pub step_cm: f64,
    /// Length of the response compared, s.
    pub window_s: f64,
    /// The gains in force.
    pub gains: Gains,
    /// Step metrics of the real response.
    pub real: Option<StepInfo>,
    /// Step metrics of the twin's response.
    pub twin: Option<StepInfo>,
    /// RMS of real minus twin over the window, as % of the step.
    pub nrmse_pct: Option<f64>,
    /// Camera frames in the window.
    pub frames: usize,
}

struct Series {
    t: Vec<f64>,
    v: Vec<f64>,
}

impl Series {
    fn at(&self, t: f64) -> Option<f64> {
        let i = self.t.partition_point(|x| *x < t);
        match (i.checked_sub(1), self.t.get(i)) {
            (Some(a), Some(&tb)) => {
                let ta = self.t[a];
                let u = if tb > ta { (t - ta) / (tb - ta) } else { 0.0 };
                Some(self.v[a] + u * (self.v[i] - self.v[a]))
            }
            (None, Some(_)) => None,
            (Some(a), None) => (t - self.t[a] < 0.05).then_some(self.v[a]),
            (None, None) => None,
        }
    }
}

/// Runs `laser validate`.
pub fn run(args: &Args) -> Result<()> {
    let rec = Recording::open(&args.file, true)?;
    let tests = validate(&rec, args.min_step_cm)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&tests)?);
    } else {
        print!("{}", report(&tests, &args.file.display().to_string()));
    }
    Ok(())
}

fn ms(s: Option<f64>) -> String {
    s.map_or_else(|| "-".to_owned(), |v| format!("{:.1}", v * 1e3))
}

fn report(tests: &[StepTest], name: &str) -> String {
    let mut s = format!("{name}: {} step tests\n\n", tests.len());
    let _ = writeln!(
        s,
        "{:<6} {:>8} {:>7}  {:>9} {:>9}  {:>9} {:>9}  {:>7} {:>7}  {:>7}  gains (kp ki kd n)",
        "axis",
        "at s",
        "step",
        "rise ms",
        "(twin)",
        "settle ms",
        "(twin)",
        "OS %",
        "(twin)",
        "NRMSE %"
    );
    for t in tests {
        let os = |i: &Option<StepInfo>| {
            i.as_ref()
                .map_or_else(|| "-".into(), |i| format!("{:.1}", i.overshoot_pct))
        };
        let _ = writeln!(
            s,
            "{:<6} {:>8.2} {:>7.2}  {:>9} {:>9}  {:>9} {:>9}  {:>7} {:>7}  {:>7}  {} {} {} {}",
            t.axis.name(),
            t.at_s,
            t.step_cm,
            ms(t.real.and_then(|i| i.rise_time_s)),
            ms(t.twin.and_then(|i| i.rise_time_s)),
            ms(t.real.and_then(|i| i.settling_time_s)),
            ms(t.twin.and_then(|i| i.settling_time_s)),
            os(&t.real),
            os(&t.twin),
            t.nrmse_pct
                .map_or_else(|| "-".into(), |v| format!("{v:.1}")),
            t.gains.kp,
            t.gains.ki,
            t.gains.kd,
            t.gains.n,
        );
    }
    if tests.is_empty() {
        s.push_str("no aim steps with both twin and camera data\n");
    }
    s
}

/// The step tests of a recording.
pub fn validate(rec: &Recording, min_step_cm: f64) -> Result<Vec<StepTest>> {
    let Some((t0, _)) = rec.span_ns else {
        bail!("the recording has no messages");
    };
    let secs = |ns: u64| (ns.saturating_sub(t0)) as f64 * 1e-9;
    let topic = |m: &crate::read::Message| {
        rec.channels
            .get(&m.channel)
            .map(|c| c.topic.as_str())
            .unwrap_or("")
    };
    let mut states: Vec<(f64, StateMsg)> = Vec::new();
    let mut frames: Vec<(f64, HwCamera)> = Vec::new();
    let mut gains: Vec<(f64, [Gains; 2])> = Vec::new();
    for m in &rec.messages {
        let t = secs(m.log_time_ns);
        let key = topic(m);
        if key.ends_with("/twin/state") {
            if let Ok(s) = serde_json::from_slice::<StateMsg>(&m.data) {
                states.push((t, s));
            }
        } else if key.ends_with("/hw/camera") {
            if let Ok(c) = serde_json::from_slice::<HwCamera>(&m.data) {
                frames.push((t, c));
            }
        } else if key.ends_with("/twin/info")
            && let Ok(i) = serde_json::from_slice::<TwinInfo>(&m.data)
        {
            gains.push((t, [i.config.yaw.gains, i.config.pitch.gains]));
        }
    }
    if states.is_empty() {
        bail!("no twin/state in the recording: nothing to compare with");
    }
    if frames.is_empty() {
        bail!("no hw/camera in the recording: no real response to compare");
    }
    states.sort_by(|a, b| a.0.total_cmp(&b.0));
    frames.sort_by(|a, b| a.0.total_cmp(&b.0));
    gains.sort_by(|a, b| a.0.total_cmp(&b.0));
    let gains_at = |t: f64| {
        gains
            .iter()
            .rev()
            .find(|g| g.0 <= t)
            .or(gains.first())
            .map(|g| g.1)
    };
    let cm_per_px = rec
        .messages
        .iter()
        .filter(|m| topic(m).ends_with("/twin/info"))
        .find_map(|m| serde_json::from_slice::<TwinInfo>(&m.data).ok())
        .map_or(twin::ScreenParams::default().cm_per_px(), |i| {
            i.config.screen.cm_per_px()
        });
    let mut tests = Vec::new();
    for axis in Axis::ALL {
        let aim = |s: &StateMsg| s.axis(axis).aim_cm;
        let twin = Series {
            t: states
                .iter()
                .filter(|s| s.1.axis(axis).measured_cm.is_some())
                .map(|s| s.0)
                .collect(),
            v: states
                .iter()
                .filter_map(|s| s.1.axis(axis).measured_cm)
                .collect(),
        };
        let pick = |c: &HwCamera| if axis == Axis::Yaw { c.x_px } else { c.y_px };
        let real = Series {
            t: frames
                .iter()
                .filter(|f| pick(&f.1).is_some())
                .map(|f| f.0)
                .collect(),
            v: frames
                .iter()
                .filter_map(|f| pick(&f.1).map(|px| px * cm_per_px))
                .collect(),
        };
        // Steps: where the aim point changes.
        let mut steps: Vec<(f64, f64, f64)> = Vec::new(); // (t, from, to)
        for w in states.windows(2) {
            let (a, b) = (aim(&w[0].1), aim(&w[1].1));
            if (b - a).abs() >= min_step_cm {
                steps.push((w[1].0, a, b));
            }
        }
        for (k, &(at, from, to)) in steps.iter().enumerate() {
            let end = steps
                .get(k + 1)
                .map_or_else(|| states.last().map_or(at, |s| s.0), |n| n.0);
            let window = end - at;
            if window < 0.1 {
                continue;
            }
            // Displacement from where each was at the step.
            let (Some(real0), Some(twin0)) = (real.at(at), twin.at(at)) else {
                continue;
            };
            let step = to - from;
            let grid: Vec<f64> = twin
                .t
                .iter()
                .copied()
                .filter(|t| *t >= at && *t < end)
                .collect();
            let twin_y: Vec<f64> = grid
                .iter()
                .filter_map(|t| twin.at(*t))
                .map(|v| v - twin0)
                .collect();
            let real_t: Vec<f64> = real
                .t
                .iter()
                .copied()
                .filter(|t| *t >= at && *t < end)
                .collect();
            let real_y: Vec<f64> = real_t
                .iter()
                .filter_map(|t| real.at(*t))
                .map(|v| v - real0)
                .collect();
            let rel = |t: &[f64]| t.iter().map(|x| x - at).collect::<Vec<_>>();
            let both: Vec<(f64, f64)> = grid
                .iter()
                .filter_map(|t| Some((twin.at(*t)? - twin0, real.at(*t)? - real0)))
                .collect();
            let nrmse_pct = (!both.is_empty()).then(|| {
                let mse =
                    both.iter().map(|(a, b)| (a - b).powi(2)).sum::<f64>() / both.len() as f64;
                100.0 * mse.sqrt() / step.abs()
            });
            tests.push(StepTest {
                axis,
                at_s: at,
                step_cm: step,
                window_s: window,
                gains: gains_at(at).map_or(Gains::PAPER_TUNED, |g| g[axis as usize]),
                real: step_info_interpolated(&rel(&real_t), &real_y, step),
                twin: step_info_interpolated(&rel(&grid[..twin_y.len()]), &twin_y, step),
                nrmse_pct,
                frames: real_t.len(),
            });
        }
    }
    tests.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    Ok(tests)
}
