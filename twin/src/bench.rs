//! Performance figures of the pure core for `laser bench`, and the
//! [`Figure`] every part reports its own in.

use std::hint::black_box;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::{Axis, Gains, PlantParams};

/// Errors of a bench run (the analysis or the simulation refused).
pub type BenchError = Box<dyn std::error::Error + Send + Sync>;

/// One measured figure.
#[derive(Debug, Clone, Serialize)]
pub struct Figure {
    /// What was measured.
    pub name: &'static str,
    /// Median over the rounds (time of one run, or the measured rate).
    pub median: f64,
    /// Best round: the fastest time, or the lowest rate.
    pub min: f64,
    /// Unit of `median`, `min` and `target`: `us`, `ms`, `KB/s`, `msg/s`,
    /// `steps/s`, `msg` (a count), `units` (a count of units), `points`
    /// (evaluations of a frequency response), `madd` (multiply-adds),
    /// `% core` (CPU) or `x` (a multiple of real time).
    pub unit: &'static str,
    /// Runs per round (1 for rates and one-run figures).
    pub batch: usize,
    /// The target, a bound on `median`: upper or lower as `better` says.
    pub target: f64,
    /// Which way is better: `lower` (times, byte rates, losses) or
    /// `higher` (message and step rates).
    pub better: Better,
}

/// Which way a figure is better.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Better {
    /// Lower is better: the target is an upper bound.
    Lower,
    /// Higher is better: the target is a lower bound.
    Higher,
}

impl Figure {
    /// Whether the figure meets its target.
    pub fn ok(&self) -> bool {
        match self.better {
            Better::Higher => self.median >= self.target,
            Better::Lower => self.median <= self.target,
        }
    }

    /// A timing, in microseconds, from [`time_it`].
    pub fn us(name: &'static str, (median, min, batch): (f64, f64, usize), target: f64) -> Self {
        Self {
            name,
            median,
            min,
            unit: "us",
            batch,
            target,
            better: Better::Lower,
        }
    }

    /// One measured value where lower is better (`min` is the value too).
    pub fn at_most(name: &'static str, value: f64, unit: &'static str, target: f64) -> Self {
        Self {
            name,
            median: value,
            min: value,
            unit,
            batch: 1,
            target,
            better: Better::Lower,
        }
    }

    /// One measured rate where higher is better (`min` is the rate too).
    pub fn at_least(name: &'static str, value: f64, unit: &'static str, target: f64) -> Self {
        Self {
            better: Better::Higher,
            ..Self::at_most(name, value, unit, target)
        }
    }
}

/// Times `f`: a batch size that makes a round last about 20 ms, then
/// `rounds` rounds; returns (median, min) per run.
pub fn time_it(rounds: usize, mut f: impl FnMut()) -> (f64, f64, usize) {
    let start = Instant::now();
    let mut calib = 0usize;
    while start.elapsed() < Duration::from_millis(20) || calib < 3 {
        f();
        calib += 1;
    }
    let batch = calib.max(1);
    let mut per_run: Vec<f64> = (0..rounds.max(1))
        .map(|_| {
            let t = Instant::now();
            for _ in 0..batch {
                f();
            }
            t.elapsed().as_secs_f64() * 1e6 / batch as f64
        })
        .collect();
    per_run.sort_by(f64::total_cmp);
    (per_run[per_run.len() / 2], per_run[0], batch)
}

/// The analysis and simulation figures.
pub fn figures(rounds: usize) -> Result<Vec<Figure>, BenchError> {
    let plant = PlantParams::PAPER;
    let gains = Gains::PAPER_TUNED;
    // Fail early (and clearly) if the analysis itself fails.
    crate::analyze(Axis::Yaw, &plant, &gains, 33.0)?;
    let mut figures = Vec::new();
    let timed = time_it(rounds, || {
        let _ = black_box(crate::analyze(
            Axis::Yaw,
            black_box(&plant),
            black_box(&gains),
            33.0,
        ));
    });
    figures.push(Figure::us(
        "analyze: full analysis of one axis (33 ms delay)",
        timed,
        200.0,
    ));
    let timed = time_it(rounds, || {
        let _ = black_box(crate::loop_margins(
            black_box(&plant),
            black_box(&gains),
            0.0,
        ));
    });
    figures.push(Figure::us(
        "margins: gain and phase margins of one loop",
        timed,
        20.0,
    ));
    let timed = time_it(rounds, || {
        let _ = black_box(crate::loop_margins(
            black_box(&plant),
            black_box(&gains),
            33.0,
        ));
    });
    figures.push(Figure::us(
        "margins: with and without a 33 ms delay",
        timed,
        20.0,
    ));

    let mut sim = crate::sim::Sim::new(&crate::Config::default())?;
    sim.set_aim(Axis::Yaw, 16.0)?;
    let timed = time_it(rounds, || sim.step());
    // 20 M axis-steps/s on one core: 0.1 us per step of both axes.
    figures.push(Figure::us(
        "simulate: one 10 kHz plant step of both axes",
        timed,
        0.1,
    ));
    figures.push(Figure::at_least(
        "simulate: axis-steps per second on one core",
        2.0e6 / timed.0,
        "steps/s",
        20.0e6,
    ));

    figures.extend(tune_figures(rounds)?);
    figures.extend(cost_figures()?);
    figures.extend(gimbal_figures(rounds));
    figures.extend(base_figures(rounds)?);
    figures.extend(ident_figures()?);
    Ok(figures)
}

/// The median of three runs of `f`, ms (for work that takes long enough
/// that one run is a measurement).
fn three_runs_ms(mut f: impl FnMut()) -> f64 {
    let mut ms: Vec<f64> = (0..3)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    ms[1]
}

/// Identification and measured responses: what `laser identify`, `laser
/// frf` and `cmd/excite` cost on a recording's worth of data.
fn ident_figures() -> Result<Vec<Figure>, BenchError> {
    use crate::excite::{Excitation, ExciteSpec};
    use crate::ident::{IdentOptions, identify};
    let mut config = crate::Config::default();
    config.sim.profile = crate::sim::Profile::Dspace;
    let p = &mut config.yaw.plant;
    p.j_kg_m2 *= 1.3;
    p.ra_ohm *= 0.8;
    let (amp, camera) = crate::ident::synthetic::closed_loop_yaw(&config, 10.0, 7)?;
    let camera = crate::ident::CameraSeries {
        delivery_s: 0.0,
        ..camera
    };
    let options = IdentOptions::default();
    identify(&amp, Some(&camera), &PlantParams::PAPER, &options)?;
    let fit_ms = three_runs_ms(|| {
        let _ = black_box(identify(
            black_box(&amp),
            Some(&camera),
            &PlantParams::PAPER,
            &options,
        ));
    });
    let spec = ExciteSpec {
        band_hz: [0.5, 50.0],
        ..ExciteSpec::default()
    };
    let build_ms = three_runs_ms(|| {
        let _ = black_box(Excitation::new(black_box(&spec)));
    });
    let exc = Excitation::new(&spec)?;
    let period = exc.period_s().unwrap_or(2.0);
    let series: Vec<(f64, f64)> = (0..14_000)
        .map(|k| {
            let t = k as f64 * 1e-3;
            (t, exc.value(t))
        })
        .collect();
    let lines_ms = three_runs_ms(|| {
        let _ = black_box(crate::frf::line_spectra(
            black_box(&series),
            period,
            period,
            6,
            exc.lines_hz(),
        ));
    });
    Ok(vec![
        Figure::at_most(
            "identify: grey-box fit of 10 s of 1 kHz telemetry and 300 frames (LS start, output-error LM, camera latency)",
            fit_ms,
            "ms",
            2000.0,
        ),
        Figure::at_most(
            "excite: build a multisine of 0.5-50 Hz (crest factor lowered)",
            build_ms,
            "ms",
            500.0,
        ),
        Figure::at_most(
            "frf: line spectra of 6 periods of 1 kHz data",
            lines_ms,
            "ms",
            100.0,
        ),
    ])
}

/// Base motion: the analysis's disturbance section, and the whole twin on
/// a moving base against real time.
fn base_figures(rounds: usize) -> Result<Vec<Figure>, BenchError> {
    use crate::base::{BaseAxis, BaseMotion, disturbance};
    let plant = PlantParams::PAPER;
    let gains = Gains::PAPER_TUNED;
    let screen = crate::ScreenParams::PAPER;
    let mut figures = Vec::new();
    for (name, m) in [
        (
            "base: disturbance section, 2 Hz sine (5 ms delay)",
            BaseMotion::sine(BaseAxis::Z, 2.0, 1.0),
        ),
        (
            "base: disturbance section, random 1-20 Hz (5 ms delay)",
            "random:axis=z,lo=1,hi=20,rms_dps=1,seed=3".parse::<BaseMotion>()?,
        ),
    ] {
        disturbance(Axis::Yaw, &plant, &gains, 5.0, &screen, &m)?;
        let timed = time_it(rounds, || {
            let _ = black_box(disturbance(
                Axis::Yaw,
                black_box(&plant),
                &gains,
                5.0,
                &screen,
                &m,
            ));
        });
        figures.push(Figure::us(name, timed, 1000.0));
    }
    let mut config = crate::Config::default();
    config.base.profile = BaseMotion::sine(BaseAxis::Z, 2.0, 1.0);
    let mut sim = crate::sim::Sim::new(&config)?;
    let timed = time_it(rounds, || sim.step());
    // Real time is one 10 kHz step per 100 us.
    figures.push(Figure::at_least(
        "base: the whole twin on a moving base, times real time",
        100.0 / timed.0,
        "x",
        200.0,
    ));
    Ok(figures)
}

/// The tuner and the guard: what a key press (`t`) and a gain request
/// cost.
fn tune_figures(rounds: usize) -> Result<Vec<Figure>, BenchError> {
    use crate::guard::{GuardParams, check};
    use crate::tune::{Request, tune};
    let plant = PlantParams::PAPER;
    let mut figures = Vec::new();
    for (name, delay_ms) in [
        ("tune: pidtune of one axis, no delay", 0.0),
        ("tune: pidtune of one axis, 5 ms delay", 5.0),
    ] {
        let req = Request {
            delay_ms,
            ..Request::default()
        };
        tune(Axis::Yaw, &plant, &req)?;
        let timed = time_it(rounds, || {
            let _ = black_box(tune(Axis::Yaw, black_box(&plant), black_box(&req)));
        });
        figures.push(Figure::us(name, timed, 5000.0));
    }
    let (from, to) = (Gains::PAPER_TUNED, Gains::PAPER_HARDWARE);
    let params = GuardParams::default();
    check(&params, &plant, Some(&from), &to, 5.0)?;
    let timed = time_it(rounds, || {
        let _ = black_box(check(
            &params,
            black_box(&plant),
            Some(&from),
            black_box(&to),
            5.0,
        ));
    });
    figures.push(Figure::us(
        "guard: check one gain change (5 ms delay)",
        timed,
        500.0,
    ));
    figures.extend(units_figures()?);
    Ok(figures)
}

/// What the figures over the units the data allows cost: the paper's
/// plant with J known to 8 % and its 5 ms delay to 1 ms.
fn units_figures() -> Result<Vec<Figure>, BenchError> {
    use crate::guard::{GuardParams, Uncertain, check_units};
    use crate::model::uncertainty::{self, uncertainty};
    use crate::params::plant::PlantStd;
    use crate::tune::{Request, tune_robust};
    let plant = PlantParams::PAPER;
    let std = PlantStd {
        j_kg_m2: Some(0.08 * plant.j_kg_m2),
        ..PlantStd::default()
    };
    let draw = |samples| uncertainty::Request {
        samples,
        delay_std_ms: 1.0,
        ..uncertainty::Request::default()
    };
    let guard = GuardParams {
        robust: true,
        ..GuardParams::default()
    };
    let uncertain = Uncertain {
        std,
        delay_std_ms: 1.0,
    };
    let (from, to) = (Gains::PAPER_TUNED, Gains::PAPER_TUNED);
    let mut failed = None;
    let guard_ms = three_runs_ms(|| {
        if let Err(e) = check_units(&guard, &plant, &uncertain, Some(&from), &to, 5.0) {
            failed = Some(e);
        }
    });
    let analyze_ms = three_runs_ms(|| {
        if let Err(e) = uncertainty(Axis::Yaw, &plant, &std, &to, 5.0, &draw(2000)) {
            failed = Some(e);
        }
    });
    let req = Request {
        delay_ms: 5.0,
        pm_deg: 45.0,
        ..Request::default()
    };
    let tune_ms = three_runs_ms(|| {
        if let Err(e) = tune_robust(Axis::Yaw, &plant, &std, &req, &draw(1000)) {
            failed = Some(e);
        }
    });
    if let Some(e) = failed {
        return Err(e.into());
    }
    Ok(vec![
        Figure::at_most(
            "guard: check one gain change over 500 units (robust = true; J 8 %, 5 +- 1 ms)",
            guard_ms,
            "ms",
            500.0,
        ),
        Figure::at_most(
            "analyze: --uncertainty, 2000 units (J 8 %, 5 +- 1 ms)",
            analyze_ms,
            "ms",
            5000.0,
        ),
        Figure::at_most(
            "tune: --robust for PM 45 deg, 1000 units (J 8 %, 5 +- 1 ms)",
            tune_ms,
            "ms",
            10000.0,
        ),
    ])
}

/// The bounded costs: the worst accepted inputs of the analyses a gain
/// request, a tune or a `[sim]` change start, counted and timed.
fn cost_figures() -> Result<Vec<Figure>, BenchError> {
    use crate::analysis::{MAX_SENSITIVITY_POINTS as MAX_POINTS, sensitivity_scan as scan};
    use crate::model::{LoopModel, MAX_SAMPLED_WORK, sampled_stability, sampled_stability_costed};
    use crate::params::sim::{Profile, SimParams};
    use crate::tune::{Request, Shape, tune};
    let plant = PlantParams::PAPER;
    let mut figures = Vec::new();
    // A filter pole at 1e9 rad/s with 5 ms of delay (once 2.5e8 points).
    let fast = Gains {
        kd: 1e-6,
        n: 1e9,
        ..Gains::PAPER_TUNED
    };
    let open = LoopModel::paper(&plant, &fast).open_loop();
    let (_, points) = scan(&open, 0.005)?;
    figures.push(Figure::at_most(
        "cost: sensitivity peak of a loop with N 1e9 and 5 ms of delay, points",
        points as f64,
        "points",
        MAX_POINTS as f64,
    ));
    // |L| that never falls off, with a delay: the budget itself.
    let w0 = 1e8;
    let flat = crate::analysis::TransferFunction::from_descending(
        &[0.1, 0.1 * w0, 0.4 * w0 * w0],
        &[1.0, w0, w0 * w0],
    )?;
    let (_, points) = scan(&flat, 0.01)?;
    let ms = three_runs_ms(|| {
        let _ = black_box(scan(black_box(&flat), 0.01));
    });
    figures.push(Figure::at_most(
        "cost: sensitivity peak, worst case (|L| never negligible, 10 ms delay), points",
        points as f64,
        "points",
        MAX_POINTS as f64,
    ));
    figures.push(Figure::at_most(
        "cost: sensitivity peak, worst case, time",
        ms,
        "ms",
        500.0,
    ));
    let ms = three_runs_ms(|| {
        let _ = black_box(crate::analyze(Axis::Yaw, &plant, black_box(&fast), 5.0));
    });
    figures.push(Figure::at_most(
        "cost: analyze a loop with N 1e9 and 5 ms of delay",
        ms,
        "ms",
        100.0,
    ));
    let req = Request {
        delay_ms: 100.0,
        shape: Shape {
            td_tf: 1e6,
            ..Shape::default()
        },
        controller_rate_hz: Some(1e4),
        ..Request::default()
    };
    let ms = three_runs_ms(|| {
        let _ = black_box(tune(Axis::Yaw, &plant, black_box(&req)));
    });
    figures.push(Figure::at_most(
        "cost: tune with Td/Tf 1e6 and 100 ms of delay (10 kHz controller)",
        ms,
        "ms",
        500.0,
    ));
    // The largest sampled loops accepted: a 1 kHz camera 140 ms late (147
    // states, one frame a period), and 300 fps against a 1 kHz
    // controller, 40 ms late (ten frames a period).
    for (name, rate_hz, latency_ms) in [
        (
            "cost: exact sampled analysis, 1 kHz camera 140 ms late (147 states)",
            1000.0,
            140.0,
        ),
        (
            "cost: exact sampled analysis, 300 fps 40 ms late against 1 kHz (periodic)",
            300.0,
            40.0,
        ),
    ] {
        let timing = SimParams {
            profile: Profile::Webcam,
            camera_rate_hz: Some(rate_hz),
            camera_latency_ms: Some(latency_ms),
            quantize: Some(false),
            ..SimParams::default()
        }
        .resolve()?;
        let (_, cost) = sampled_stability_costed(&plant, &Gains::PAPER_TUNED, &timing)?;
        let ms = three_runs_ms(|| {
            let _ = black_box(sampled_stability(
                &plant,
                &Gains::PAPER_TUNED,
                black_box(&timing),
            ));
        });
        figures.push(Figure::at_most(name, ms, "ms", 100.0));
        figures.push(Figure::at_most(
            "cost: the same, work (multiply-adds, as bounded)",
            cost.work() as f64,
            "madd",
            MAX_SAMPLED_WORK as f64,
        ));
    }
    Ok(figures)
}

/// Plant steps per timed run of the bench.
const BENCH_STEPS: usize = 1000;

/// The coupled plant's speed: 10 kHz plant steps of both axes on a base
/// turning about all three axes (1 deg/s-class rates at 2 Hz), with the
/// paper's drives and the default gimbal.
fn gimbal_figures(rounds: usize) -> Vec<Figure> {
    let p = crate::PlantParams::PAPER;
    let Ok(mut plant) =
        crate::gimbal::CoupledPlant::new(&p, &p, &crate::gimbal::GimbalParams::PAPER)
    else {
        return Vec::new();
    };
    let dt_s = 1e-4;
    let w = std::f64::consts::TAU * 2.0;
    let base: Vec<crate::gimbal::BaseSample> = (0..BENCH_STEPS)
        .map(|k| {
            let t = k as f64 * dt_s;
            let (s, c) = (w * t).sin_cos();
            crate::gimbal::BaseSample {
                w_b: nalgebra::Vector3::new(0.02 * s, 0.03 * c, 0.01 * s),
                dw_b: nalgebra::Vector3::new(0.02 * w * c, -0.03 * w * s, 0.01 * w * c),
            }
        })
        .collect();
    let timed = time_it(rounds, || {
        for (k, b) in base.iter().enumerate() {
            let v = if k < BENCH_STEPS / 2 { 0.1 } else { -0.1 };
            plant.step(black_box(dt_s), black_box([v, -v]), *b);
        }
        black_box(plant.angles_rad());
    });
    vec![Figure::at_least(
        "coupled: plant steps per second on one core",
        BENCH_STEPS as f64 / (timed.0 * 1e-6),
        "steps/s",
        2.0e6,
    )]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bench_reports_the_coupled_step_rate() {
        let figures = gimbal_figures(1);
        assert_eq!(figures.len(), 1);
        assert_eq!(
            figures[0].name,
            "coupled: plant steps per second on one core"
        );
        assert!(figures[0].median > 0.0 && figures[0].median.is_finite());
    }
}
