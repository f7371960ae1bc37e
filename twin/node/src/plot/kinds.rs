//! The figures `laser plot` draws, computed for any plant, gains and
//! delay: the closed-loop step (the twin's own simulation, with its
//! spread over the units the data allows when asked) and the loop's Bode
//! plot with its margins marked.

use anyhow::{Context, Result};
use twin::analysis::{bode as bode_points, log_space};
use twin::model::LoopModel;
use twin::params::plant::PlantStd;
use twin::sim::spread::{StepSpread, step_spread};
use twin::{Axis, Config, Gains};

use super::{Band, Figure, Mark, Panel, Role, Series};

/// The size of the step the figures take, cm (small: the dot's
/// displacement is then linear in the angle to 1e-4).
const STEP_CM: f64 = 0.5;

/// The closed-loop unit step of `axis` with `gains` (the camera
/// `delay_ms` late, else as the file's `[sim]` has it), over
/// `duration_s`; with `spread`, the band the units it draws span.
///
/// # Errors
/// Gains, a delay or a run the simulation refuses.
pub fn step(
    config: &Config,
    axis: Axis,
    gains: &Gains,
    delay_ms: Option<f64>,
    duration_s: f64,
    spread: Option<(&PlantStd, &twin::model::uncertainty::Request)>,
) -> Result<(Figure, Option<StepSpread>)> {
    let mut c = *config;
    c.axis_mut(axis).gains = *gains;
    if let Some(d) = delay_ms {
        c.sim.camera_latency_ms = Some(d);
    }
    c.sim.noise_px = Some(0.0);
    let delay_ms = c.sim.resolve()?.camera_latency_s() * 1e3;
    // The units' run gives the nominal curve too; without, two exact
    // units (the nominal one) stand for them.
    let none = PlantStd::default();
    let three = twin::model::uncertainty::Request {
        samples: 2,
        ..twin::model::uncertainty::Request::default()
    };
    let (std, req) = spread.unwrap_or((&none, &three));
    let s = step_spread(&c, axis, STEP_CM, duration_s, std, req).context("cannot simulate")?;
    let e = &s.envelope;
    let unit = |v: Option<f64>| v.map_or(f64::NAN, |v| v / STEP_CM);
    let nominal: Vec<(f64, f64)> = e
        .t_s
        .iter()
        .zip(&e.nominal)
        .map(|(t, v)| (*t, unit(*v)))
        .collect();
    let mut panel = Panel {
        x_label: "time (s)".into(),
        y_label: "dot displacement / step".into(),
        levels: vec![(1.0, "final value".into())],
        ..Panel::default()
    };
    if let Some(step) = s.intervals.get("overshoot_pct").and_then(|i| i.nominal) {
        let peak = s.intervals.get("peak_time_s").and_then(|i| i.nominal);
        if let Some(t) = peak {
            panel.marks.push(Mark {
                at: (t, 1.0 + step / 100.0),
                label: format!(" overshoot {step:.1} % at {:.1} ms", t * 1e3),
                role: Role::Model,
            });
        }
    }
    if spread.is_some() {
        panel.bands.push(Band {
            label: format!("{:.0} % of {} units", s.confidence * 100.0, s.samples),
            role: Role::Model,
            points: e
                .t_s
                .iter()
                .zip(e.lo.iter().zip(&e.hi))
                .map(|(t, (lo, hi))| (*t, unit(*lo), unit(*hi)))
                .collect(),
        });
    }
    panel.series.push(Series {
        label: format!(
            "Kp {} Ki {} Kd {} N {}",
            gains.kp, gains.ki, gains.kd, gains.n
        ),
        role: Role::Model,
        points: nominal,
        dashed: false,
    });
    let title = format!(
        "{axis} axis: closed-loop step{}",
        if delay_ms > 0.0 {
            format!(", camera {delay_ms} ms late")
        } else {
            String::new()
        }
    );
    Ok((
        Figure {
            title,
            panels: vec![panel],
        },
        spread.is_some().then_some(s),
    ))
}

/// The Bode plot of the loop `L(jw) e^{-jwT}` of `axis` with `gains`
/// and `delay_ms`, the crossovers and margins marked.
///
/// # Errors
/// A loop that cannot be analysed.
pub fn bode(config: &Config, axis: Axis, gains: &Gains, delay_ms: f64) -> Result<Figure> {
    let plant = config.axis(axis).plant;
    let a = twin::analyze(axis, &plant, gains, delay_ms).context("cannot analyse the loop")?;
    let m = if delay_ms > 0.0 {
        a.closed_loop_with_delay.margins
    } else {
        a.closed_loop.margins
    };
    // Three decades about the crossover; with a delay, not past where it
    // has turned the phase by 540 deg more.
    let centre = m.gain_crossover_hz.unwrap_or(10.0);
    let top = if delay_ms > 0.0 {
        (centre * 30.0).min(1.5 / (delay_ms * 1e-3))
    } else {
        centre * 30.0
    };
    let freqs = log_space(centre / 30.0, top.max(centre * 2.0), 800);
    let open = LoopModel::paper(&plant, gains).open_loop();
    let points = bode_points(&open, delay_ms * 1e-3, &freqs);
    let label = format!(
        "Kp {} Ki {} Kd {} N {}",
        gains.kp, gains.ki, gains.kd, gains.n
    );
    let mut magnitude = Panel {
        x_label: "frequency (Hz)".into(),
        y_label: "|L| (dB)".into(),
        log_x: true,
        levels: vec![(0.0, "0 dB".into())],
        series: vec![Series {
            label: label.clone(),
            role: Role::Model,
            points: points.iter().map(|p| (p.freq_hz, p.magnitude_db)).collect(),
            dashed: false,
        }],
        ..Panel::default()
    };
    // The phase on the branch where it starts above -360 deg.
    let shift = points.first().map_or(0.0, |p| {
        360.0 * ((p.phase_deg + 180.0) / 360.0).floor().min(0.0)
    });
    let mut phase = Panel {
        x_label: "frequency (Hz)".into(),
        y_label: "phase of L (deg)".into(),
        log_x: true,
        levels: vec![(-180.0, "-180 deg".into())],
        series: vec![Series {
            label,
            role: Role::Model,
            points: points
                .iter()
                .map(|p| (p.freq_hz, p.phase_deg - shift))
                .collect(),
            dashed: false,
        }],
        ..Panel::default()
    };
    if let (Some(gm), Some(f)) = (m.gain_margin_db, m.phase_crossover_hz) {
        magnitude.marks.push(Mark {
            at: (f, -gm),
            label: format!(" GM {gm:.2} dB at {f:.2} Hz"),
            role: Role::Model,
        });
    }
    if let (Some(pm), Some(f)) = (m.phase_margin_deg, m.gain_crossover_hz) {
        phase.marks.push(Mark {
            at: (f, -180.0 + pm),
            label: format!(" PM {pm:.1} deg at {f:.2} Hz"),
            role: Role::Model,
        });
    }
    Ok(Figure {
        title: format!(
            "{axis} axis: loop L = C P{}",
            if delay_ms > 0.0 {
                format!(" with {delay_ms} ms of delay")
            } else {
                String::new()
            }
        ),
        panels: vec![magnitude, phase],
    })
}
