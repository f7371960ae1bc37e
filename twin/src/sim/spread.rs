//! Step responses over the units the data allows (`laser simulate
//! --uncertainty`): each unit drawn from the parameter file's standard
//! deviations (its plant, and its camera latency from `[sim]
//! camera_latency_std_ms` about the profile's) simulated as the nominal one
//! is, on the machine's cores; the spread of the step metrics as central
//! intervals, the envelope of the responses (the dot's displacement at
//! evenly spaced times: the tails and the median over the units), and the
//! worst unit.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{StepSummary, run_step_streaming};
use crate::analysis::StepInfo;
use crate::model::uncertainty::{self, Interval, par_map};
use crate::params::plant::PlantStd;
use crate::params::{Axis, Config, InvalidValue, PlantParams};

/// Times the envelope is given at, over the run.
pub const ENVELOPE_POINTS: usize = 401;

/// The most plant steps one request runs over all its units.
pub const MAX_TOTAL_STEPS: f64 = 2e9;

/// The responses' envelope: at each time, the nominal unit's displacement
/// and the central interval and median over the units, cm (`None` where
/// fewer than two units have the dot on the screen).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Envelope {
    /// The times, s from the step.
    pub t_s: Vec<f64>,
    /// The nominal unit's displacement, cm.
    pub nominal: Vec<Option<f64>>,
    /// The interval's lower end, cm.
    pub lo: Vec<Option<f64>>,
    /// The median, cm.
    pub median: Vec<Option<f64>>,
    /// The interval's upper end, cm.
    pub hi: Vec<Option<f64>>,
}

/// The worst unit's step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct WorstStep {
    /// Its plant.
    pub params: PlantParams,
    /// Its camera latency, ms.
    pub delay_ms: f64,
    /// Its metrics (`None`: the dot left the screen, or the response never
    /// settled within the run).
    pub step: Option<StepInfo>,
    /// When its dot left the screen, s.
    pub left_screen_s: Option<f64>,
}

impl WorstStep {
    /// The unit's values of the `uncertain` keys.
    #[must_use]
    pub fn words(&self, uncertain: &[String]) -> String {
        uncertainty::Worst {
            params: self.params,
            delay_ms: self.delay_ms,
            stable: true,
            phase_margin_deg: None,
        }
        .words(uncertain)
    }
}

/// The step over the units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct StepSpread {
    /// The central intervals' probability.
    pub confidence: f64,
    /// Units drawn.
    pub samples: usize,
    /// Seed of the draw.
    pub seed: u64,
    /// Units whose response has its metrics (the dot stayed on the
    /// screen, and the response reached its final value).
    pub with_metrics: usize,
    /// `rise_time_s`, `settling_time_s`, `overshoot_pct`, `peak_time_s`
    /// over those units, with the nominal unit's.
    pub intervals: BTreeMap<String, Interval>,
    /// The responses' envelope.
    pub envelope: Envelope,
    /// The unit with the largest overshoot (one without metrics first).
    pub worst: WorstStep,
    /// The keys the draw varies (`delay_ms`: the camera latency).
    pub uncertain: Vec<String>,
}

fn refuse(key: &str, value: f64, reason: &'static str) -> InvalidValue {
    InvalidValue {
        key: key.into(),
        value,
        reason,
    }
}

/// A run of one unit: its summary and its displacement at the envelope's
/// times.
type Run = (StepSummary, Vec<Option<f64>>);

fn run(config: &Config, axis: Axis, step_cm: f64, duration_s: f64) -> Result<Run, InvalidValue> {
    let d_cm = 100.0 * config.screen.distance_m;
    let dt = duration_s / (ENVELOPE_POINTS - 1) as f64;
    let mut at = vec![None; ENVELOPE_POINTS];
    let mut next = 0usize;
    let summary = run_step_streaming(config, axis, step_cm, duration_s, |t, s| {
        // The first plant step at or after each of the envelope's times.
        while next < ENVELOPE_POINTS && t >= next as f64 * dt - 1e-12 {
            at[next] = s.dot_cm.map(|_| d_cm * s.theta_rad.tan());
            next += 1;
        }
    })?;
    Ok((summary, at))
}

/// The step of `step_cm` on `axis` of `config` for `duration_s`, for the
/// nominal unit and over the units `std` and `req` allow (the latency's std
/// is `req.delay_std_ms`, about the profile's camera latency).
///
/// # Errors
/// A request, a std or a run out of range, or more than
/// [`MAX_TOTAL_STEPS`] plant steps in all.
pub fn step_spread(
    config: &Config,
    axis: Axis,
    step_cm: f64,
    duration_s: f64,
    std: &PlantStd,
    req: &uncertainty::Request,
) -> Result<StepSpread, InvalidValue> {
    let timing = config.sim.resolve()?;
    let total = req.samples as f64 * (duration_s / timing.plant_dt_s).round();
    if total > MAX_TOTAL_STEPS {
        return Err(refuse(
            "samples",
            req.samples as f64,
            "times the run's plant steps is more than 2e9: fewer units, a shorter run or a \
             lower sim.plant_rate_hz",
        ));
    }
    let latency_ms = timing.camera_latency_s() * 1e3;
    let nominal_plant = config.axis(axis).plant;
    let units = uncertainty::units(&nominal_plant, std, latency_ms, req)?;
    let nominal = run(config, axis, step_cm, duration_s)?;
    // A latency shorter than half a plant step is none.
    let half_step_ms = 0.5e3 * timing.plant_dt_s;
    let runs: Vec<Option<Run>> = par_map(&units, |u| {
        let mut c = *config;
        c.axis_mut(axis).plant = u.params;
        c.sim.camera_latency_ms = Some(if u.delay_ms < half_step_ms {
            0.0
        } else {
            u.delay_ms
        });
        run(&c, axis, step_cm, duration_s).ok()
    });
    let mut values: BTreeMap<&'static str, Vec<f64>> = BTreeMap::new();
    let mut with_metrics = 0usize;
    let mut worst: Option<(usize, f64)> = None;
    for (i, r) in runs.iter().enumerate() {
        let step = r.as_ref().and_then(|(s, _)| s.metrics);
        // No metrics first, then the largest overshoot.
        let rank = step.map_or(f64::INFINITY, |s| s.overshoot_pct);
        if worst.is_none_or(|(_, w)| rank > w) {
            worst = Some((i, rank));
        }
        let Some(s) = step else { continue };
        with_metrics += 1;
        for (name, v) in figures(&s) {
            if let Some(v) = v.filter(|v| v.is_finite()) {
                values.entry(name).or_default().push(v);
            }
        }
    }
    let nominal_step = nominal.0.metrics;
    let intervals = uncertainty::intervals(
        figures_or_none(nominal_step.as_ref()),
        &mut values,
        req.confidence,
    );
    let dt = duration_s / (ENVELOPE_POINTS - 1) as f64;
    let mut envelope = Envelope {
        t_s: (0..ENVELOPE_POINTS).map(|k| k as f64 * dt).collect(),
        nominal: nominal.1,
        lo: Vec::with_capacity(ENVELOPE_POINTS),
        median: Vec::with_capacity(ENVELOPE_POINTS),
        hi: Vec::with_capacity(ENVELOPE_POINTS),
    };
    let mut column = Vec::with_capacity(runs.len());
    for k in 0..ENVELOPE_POINTS {
        column.clear();
        column.extend(runs.iter().flatten().filter_map(|(_, at)| at[k]));
        let (lo, hi) = uncertainty::central(&column, req.confidence);
        envelope.lo.push(lo);
        envelope.hi.push(hi);
        envelope.median.push(if column.len() >= 2 {
            crate::stats::median(&column)
        } else {
            None
        });
    }
    let worst = worst.map_or(
        WorstStep {
            params: nominal_plant,
            delay_ms: latency_ms,
            step: nominal_step,
            left_screen_s: nominal.0.left_screen_s,
        },
        |(i, _)| WorstStep {
            params: units[i].params,
            delay_ms: units[i].delay_ms,
            step: runs[i].as_ref().and_then(|(s, _)| s.metrics),
            left_screen_s: runs[i].as_ref().and_then(|(s, _)| s.left_screen_s),
        },
    );
    Ok(StepSpread {
        confidence: req.confidence,
        samples: req.samples,
        seed: req.seed,
        with_metrics,
        intervals,
        envelope,
        worst,
        uncertain: uncertainty::uncertain_keys(&nominal_plant, std, req),
    })
}

fn figures(s: &StepInfo) -> [(&'static str, Option<f64>); 4] {
    [
        ("rise_time_s", s.rise_time_s),
        ("settling_time_s", s.settling_time_s),
        ("overshoot_pct", Some(s.overshoot_pct)),
        ("peak_time_s", Some(s.peak_time_s)),
    ]
}

fn figures_or_none(s: Option<&StepInfo>) -> [(&'static str, Option<f64>); 4] {
    match s {
        Some(s) => figures(s),
        None => [
            ("rise_time_s", None),
            ("settling_time_s", None),
            ("overshoot_pct", None),
            ("peak_time_s", None),
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Config {
        Config::from_toml(crate::params::PAPER_TOML, "paper").expect("paper")
    }

    #[test]
    fn exact_parameters_give_the_nominal_step_as_their_spread() {
        let c = paper();
        let req = uncertainty::Request {
            samples: 3,
            ..uncertainty::Request::default()
        };
        let s = step_spread(&c, Axis::Yaw, 0.5, 1.0, &PlantStd::default(), &req).expect("ok");
        assert_eq!(s.with_metrics, 3);
        for (name, i) in &s.intervals {
            assert_eq!((i.lo, i.hi), (i.nominal, i.nominal), "{name}");
        }
        assert_eq!(s.envelope.t_s.len(), ENVELOPE_POINTS);
        assert_eq!(s.envelope.lo, s.envelope.nominal);
        assert_eq!(s.envelope.hi, s.envelope.nominal);
        // The envelope ends at the step.
        let end = s.envelope.nominal.last().copied().flatten().expect("end");
        assert!((end - 0.5).abs() < 0.01, "{end}");
    }

    #[test]
    fn an_uncertain_inertia_spreads_the_step_around_the_nominal_one() {
        let c = paper();
        let p = c.yaw.plant;
        let std = PlantStd {
            j_kg_m2: Some(0.1 * p.j_kg_m2),
            ..PlantStd::default()
        };
        let req = uncertainty::Request {
            samples: 40,
            ..uncertainty::Request::default()
        };
        let s = step_spread(&c, Axis::Yaw, 0.5, 1.0, &std, &req).expect("ok");
        let o = s.intervals["overshoot_pct"];
        let (lo, hi, nominal) = (o.lo.expect("lo"), o.hi.expect("hi"), o.nominal.expect("o"));
        assert!(lo < nominal && nominal < hi, "{o:?}");
        // Each unit's own simulation: the worst overshoot is the top.
        let worst = s.worst.step.expect("metrics").overshoot_pct;
        assert!(worst >= hi, "{worst} {hi}");
        let mut unit = c;
        unit.yaw.plant = s.worst.params;
        let again = run_step_streaming(&unit, Axis::Yaw, 0.5, 1.0, |_, _| {})
            .expect("run")
            .metrics
            .expect("metrics");
        assert_eq!(again.overshoot_pct, worst);
        // The envelope holds the nominal response where they spread, and
        // the median within it.
        let k = s
            .envelope
            .t_s
            .iter()
            .position(|&t| t >= 0.02)
            .expect("a time");
        let (l, m, h) = (
            s.envelope.lo[k].expect("lo"),
            s.envelope.median[k].expect("median"),
            s.envelope.hi[k].expect("hi"),
        );
        assert!(l < h && l <= m && m <= h, "{l} {m} {h}");
        assert!(s.uncertain == ["j_kg_m2"], "{:?}", s.uncertain);
    }

    #[test]
    fn a_request_past_the_budget_is_refused_before_it_runs() {
        let c = paper();
        let req = uncertainty::Request {
            samples: 100_000,
            ..uncertainty::Request::default()
        };
        let std = PlantStd {
            j_kg_m2: Some(1e-6),
            ..PlantStd::default()
        };
        let e = step_spread(&c, Axis::Yaw, 0.5, 10.0, &std, &req).expect_err("too much");
        assert_eq!(e.key, "samples");
    }
}
