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

/// The same step as [`step`] with the base moving as `base` (the coupled
/// gimbal): the dot's displacement from the aim point's old place over
/// the step, every millisecond, in units of the step; drawn over the
/// still base's step.
///
/// # Errors
/// Gains, a delay or a base the simulation refuses.
pub fn step_on_base(
    config: &Config,
    axis: Axis,
    gains: &Gains,
    delay_ms: Option<f64>,
    duration_s: f64,
    base: twin::sim::BaseSource,
    name: &str,
) -> Result<Series> {
    let mut c = *config;
    c.axis_mut(axis).gains = *gains;
    if let Some(d) = delay_ms {
        c.sim.camera_latency_ms = Some(d);
    }
    c.sim.noise_px = Some(0.0);
    let mut sim = twin::sim::Sim::new(&c)?;
    sim.set_base(base)?;
    let center = c.screen.center_cm();
    sim.set_aim(axis, center + STEP_CM)?;
    let dt = sim.timing().plant_dt_s;
    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s / dt < 1e8) {
        anyhow::bail!(
            "--duration {duration_s}: must be a positive number of seconds (at most 1e8 plant steps)"
        );
    }
    let every = (1e-3 / dt).round().max(1.0) as u64;
    let steps = (duration_s / dt).round() as u64;
    let mut points = Vec::with_capacity((steps / every) as usize + 1);
    for k in 0..=steps {
        if k % every == 0 {
            let st = sim.state();
            let a = if axis == Axis::Yaw { st.yaw } else { st.pitch };
            points.push((
                st.t_s,
                a.dot_cm.map_or(f64::NAN, |d| (d - center) / STEP_CM),
            ));
        }
        sim.step();
    }
    Ok(Series {
        label: format!("on the moving base ({name})"),
        role: Role::Compare(0),
        points,
        dashed: true,
    })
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

/// The label of a gain set.
fn gains_label(gains: &Gains) -> String {
    format!(
        "Kp {} Ki {} Kd {} N {}",
        gains.kp, gains.ki, gains.kd, gains.n
    )
}

/// The open-loop plant's response to a unit step (`open-step`) or impulse
/// (`impulse`) of the command voltage: the motor's speed (the paper's
/// Figs. 13 and 14), its peak marked.
///
/// # Errors
/// A plant whose response cannot be computed.
pub fn open_loop(config: &Config, axis: Axis, impulse: bool) -> Result<Figure> {
    use twin::analysis::{ResponseKind, default_grid, impulse_response, step_response};
    let plant = config.axis(axis).plant;
    let tf = twin::model::velocity_plant(&plant);
    let kind = if impulse {
        ResponseKind::Impulse
    } else {
        ResponseKind::Step
    };
    let grid = default_grid(&tf, kind).context("cannot compute the response")?;
    let y = if impulse {
        impulse_response(&tf, &grid)
    } else {
        step_response(&tf, &grid)
    }
    .context("cannot compute the response")?;
    let points: Vec<(f64, f64)> = y
        .iter()
        .enumerate()
        .map(|(k, v)| (grid.time(k), *v))
        .collect();
    // The impulse's peak; the step's final value (the DC gain).
    let mark = if impulse {
        // Refined between the samples, as `laser analyze` gives it.
        let p = twin::analysis::impulse_peak(&tf).context("cannot find the impulse's peak")?;
        Mark {
            at: (p.peak_time_s, p.peak),
            label: format!(" peak {:.1} rad/s at {:.2} ms", p.peak, p.peak_time_s * 1e3),
            role: Role::Model,
        }
    } else {
        let dc = tf.freq_response(0.0).re;
        Mark {
            at: (grid.t_final_s, dc),
            label: format!("steady state {dc:.2} rad/s "),
            role: Role::Model,
        }
    };
    let what = if impulse { "impulse" } else { "step" };
    Ok(Figure {
        title: format!("{axis} axis: open-loop plant, v_c -> omega, unit {what}"),
        panels: vec![Panel {
            x_label: "time (s)".into(),
            y_label: if impulse {
                "omega per V s (rad/s)".into()
            } else {
                "omega per V (rad/s)".into()
            },
            series: vec![Series {
                label: "model".into(),
                role: Role::Model,
                points,
                dashed: false,
            }],
            marks: vec![mark],
            ..Panel::default()
        }],
    })
}

/// `L(jw) e^{-jwT}` at `freqs` Hz.
fn loop_response(
    config: &Config,
    axis: Axis,
    gains: &Gains,
    delay_ms: f64,
    freqs: &[f64],
) -> Vec<nalgebra::Complex<f64>> {
    let open = LoopModel::paper(&config.axis(axis).plant, gains).open_loop();
    freqs
        .iter()
        .map(|f| {
            let w = std::f64::consts::TAU * f;
            open.freq_response(w) * nalgebra::Complex::from_polar(1.0, -w * delay_ms * 1e-3)
        })
        .collect()
}

/// Frequencies about the loop's crossover (see [`bode`]).
fn frequencies(config: &Config, axis: Axis, gains: &Gains, delay_ms: f64) -> Result<Vec<f64>> {
    let plant = config.axis(axis).plant;
    let a = twin::analyze(axis, &plant, gains, delay_ms).context("cannot analyse the loop")?;
    let centre = a
        .closed_loop_with_delay
        .margins
        .gain_crossover_hz
        .or(a.closed_loop.margins.gain_crossover_hz)
        .unwrap_or(10.0);
    let top = if delay_ms > 0.0 {
        (centre * 30.0).min(1.5 / (delay_ms * 1e-3))
    } else {
        centre * 30.0
    };
    Ok(log_space(centre / 30.0, top.max(centre * 2.0), 800))
}

fn db(z: nalgebra::Complex<f64>) -> f64 {
    20.0 * z.norm().log10()
}

/// The closed loop `T = L/(1 + L)` (magnitude and phase) with the delay,
/// its peak and bandwidth marked (the paper's Fig. 17).
///
/// # Errors
/// A loop that cannot be analysed.
pub fn closed_bode(config: &Config, axis: Axis, gains: &Gains, delay_ms: f64) -> Result<Figure> {
    let freqs = frequencies(config, axis, gains, delay_ms)?;
    let t: Vec<_> = loop_response(config, axis, gains, delay_ms, &freqs)
        .into_iter()
        .map(|l| l / (1.0 + l))
        .collect();
    let mut phase = Vec::with_capacity(t.len());
    let mut prev: Option<f64> = None;
    for z in &t {
        let raw = z.arg().to_degrees();
        let p = prev.map_or(raw, |p| raw - 360.0 * ((raw - p) / 360.0).round());
        prev = Some(p);
        phase.push(p);
    }
    let mag: Vec<(f64, f64)> = freqs.iter().zip(&t).map(|(f, z)| (*f, db(*z))).collect();
    let mut marks = Vec::new();
    if let Some(&(f, peak)) = mag.iter().max_by(|a, b| a.1.total_cmp(&b.1)) {
        marks.push(Mark {
            at: (f, peak),
            label: format!(" peak {peak:.2} dB at {f:.2} Hz"),
            role: Role::Model,
        });
    }
    if let Some(&(f, v)) = mag.iter().find(|(_, v)| *v < -3.0) {
        marks.push(Mark {
            at: (f, v),
            label: format!(" -3 dB at {f:.2} Hz"),
            role: Role::Model,
        });
    }
    let label = gains_label(gains);
    Ok(Figure {
        title: format!(
            "{axis} axis: closed loop T = L/(1 + L){}",
            delay_words(delay_ms)
        ),
        panels: vec![
            Panel {
                x_label: "frequency (Hz)".into(),
                y_label: "|T| (dB)".into(),
                log_x: true,
                levels: vec![(0.0, "0 dB".into())],
                series: vec![Series {
                    label: label.clone(),
                    role: Role::Model,
                    points: mag,
                    dashed: false,
                }],
                marks,
                ..Panel::default()
            },
            Panel {
                x_label: "frequency (Hz)".into(),
                y_label: "phase of T (deg)".into(),
                log_x: true,
                series: vec![Series {
                    label,
                    role: Role::Model,
                    points: freqs.iter().copied().zip(phase).collect(),
                    dashed: false,
                }],
                ..Panel::default()
            },
        ],
    })
}

fn delay_words(delay_ms: f64) -> String {
    if delay_ms > 0.0 {
        format!(" with {delay_ms} ms of delay")
    } else {
        String::new()
    }
}

/// `|S|` and `|T|` with the delay, the sensitivity peak `Ms` marked.
///
/// # Errors
/// A loop that cannot be analysed.
pub fn sensitivity(config: &Config, axis: Axis, gains: &Gains, delay_ms: f64) -> Result<Figure> {
    let freqs = frequencies(config, axis, gains, delay_ms)?;
    let l = loop_response(config, axis, gains, delay_ms, &freqs);
    let s: Vec<(f64, f64)> = freqs
        .iter()
        .zip(&l)
        .map(|(f, l)| (*f, db(1.0 / (1.0 + l))))
        .collect();
    let t: Vec<(f64, f64)> = freqs
        .iter()
        .zip(&l)
        .map(|(f, l)| (*f, db(l / (1.0 + l))))
        .collect();
    let open = LoopModel::paper(&config.axis(axis).plant, gains).open_loop();
    let mut marks = Vec::new();
    if let Some(p) = twin::analysis::sensitivity_peak(&open, delay_ms * 1e-3)
        .context("cannot find the sensitivity peak")?
    {
        marks.push(Mark {
            at: (p.hz, 20.0 * p.ms.log10()),
            label: format!(" Ms {:.3} at {:.2} Hz", p.ms, p.hz),
            role: Role::Model,
        });
    }
    Ok(Figure {
        title: format!(
            "{axis} axis: sensitivity S and complementary T{}",
            delay_words(delay_ms)
        ),
        panels: vec![Panel {
            x_label: "frequency (Hz)".into(),
            y_label: "magnitude (dB)".into(),
            log_x: true,
            levels: vec![(0.0, "0 dB".into())],
            series: vec![
                Series {
                    label: "|S| = |1/(1 + L)|".into(),
                    role: Role::Model,
                    points: s,
                    dashed: false,
                },
                Series {
                    label: "|T| = |L/(1 + L)|".into(),
                    role: Role::Compare(0),
                    points: t,
                    dashed: true,
                },
            ],
            marks,
            ..Panel::default()
        }],
    })
}

/// The Nyquist curve of the loop with the delay, where `|L| < 4` (and its
/// mirror for negative frequencies, dashed), -1 and the unit circle
/// marked.
///
/// # Errors
/// A loop that cannot be analysed.
pub fn nyquist(config: &Config, axis: Axis, gains: &Gains, delay_ms: f64) -> Result<Figure> {
    let freqs = frequencies(config, axis, gains, delay_ms)?;
    let near: Vec<(f64, f64)> = loop_response(config, axis, gains, delay_ms, &freqs)
        .into_iter()
        .map(|z| {
            if z.norm() < 4.0 {
                (z.re, z.im)
            } else {
                (f64::NAN, f64::NAN)
            }
        })
        .collect();
    let mirror: Vec<(f64, f64)> = near.iter().map(|(x, y)| (*x, -y)).collect();
    let circle: Vec<(f64, f64)> = (0..=200)
        .map(|k| {
            let a = std::f64::consts::TAU * f64::from(k) / 200.0;
            (a.cos(), a.sin())
        })
        .collect();
    Ok(Figure {
        title: format!("{axis} axis: Nyquist curve of L{}", delay_words(delay_ms)),
        panels: vec![Panel {
            x_label: "Re L".into(),
            y_label: "Im L".into(),
            series: vec![
                Series {
                    label: gains_label(gains),
                    role: Role::Model,
                    points: near,
                    dashed: false,
                },
                Series {
                    label: "negative frequencies".into(),
                    role: Role::Model,
                    points: mirror,
                    dashed: true,
                },
                Series {
                    label: "unit circle".into(),
                    role: Role::Paper,
                    points: circle,
                    dashed: true,
                },
            ],
            marks: vec![Mark {
                at: (-1.0, 0.0),
                label: " -1".into(),
                role: Role::Measured,
            }],
            ..Panel::default()
        }],
    })
}

/// The closed loop's poles (without the delay) in the complex plane.
///
/// # Errors
/// A loop that cannot be analysed.
pub fn poles(config: &Config, axis: Axis, gains: &Gains) -> Result<Figure> {
    let plant = config.axis(axis).plant;
    let a = twin::analyze(axis, &plant, gains, 0.0).context("cannot analyse the loop")?;
    let marks = a
        .closed_loop
        .poles
        .iter()
        .map(|[re, im]| Mark {
            at: (*re, *im),
            label: if *im == 0.0 {
                format!(" {re:.2}")
            } else {
                format!(" {re:.1}{im:+.1}j")
            },
            role: Role::Model,
        })
        .collect();
    let lo = a
        .closed_loop
        .poles
        .iter()
        .fold(0.0f64, |lo, [re, _]| lo.min(*re));
    Ok(Figure {
        title: format!(
            "{axis} axis: closed-loop poles ({})",
            if a.closed_loop.stable {
                "stable"
            } else {
                "UNSTABLE"
            }
        ),
        panels: vec![Panel {
            x_label: "real part (rad/s)".into(),
            y_label: "imaginary part (rad/s)".into(),
            series: vec![Series {
                label: "imaginary axis".into(),
                role: Role::Paper,
                points: vec![(0.0, lo.min(-1.0) * 0.5), (0.0, -lo.min(-1.0) * 0.5)],
                dashed: true,
            }],
            marks,
            levels: vec![(0.0, String::new())],
            ..Panel::default()
        }],
    })
}

/// `0.0119` or `none`.
fn or_none(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "none".to_owned(), |v| format!("{v:.digits$}"))
}

/// The paper's figures as computed for its plant (the yaw axis of
/// `config`), each named `figNN` and noted with what the paper printed
/// beside what is computed: Figs. 13 and 14 (the open-loop plant's step
/// and impulse), 15 (the plant's loop with `Gc = 1`), 16 and 17 (the
/// closed loop with the tuned gains: step and Bode), 22 and 23 (with the
/// gains used on the hardware).
///
/// # Errors
/// A loop that cannot be analysed or simulated.
pub fn paper(config: &Config) -> Result<Vec<(String, Figure)>> {
    let axis = Axis::Yaw;
    let plant = config.axis(axis).plant;
    let tuned = Gains::PAPER_TUNED;
    let hardware = Gains::PAPER_HARDWARE;
    let unity = Gains {
        kp: 1.0,
        ki: 0.0,
        kd: 0.0,
        n: tuned.n,
    };
    let a = twin::analyze(axis, &plant, &tuned, 0.0).context("cannot analyse the loop")?;
    let hw = twin::analyze(axis, &plant, &hardware, 0.0).context("cannot analyse the loop")?;
    let step_words = |s: Option<twin::analysis::StepInfo>| {
        format!(
            "computed: rise {} s, settling {} s, overshoot {} %, peak {}",
            or_none(s.and_then(|s| s.rise_time_s), 4),
            or_none(s.and_then(|s| s.settling_time_s), 4),
            or_none(s.map(|s| s.overshoot_pct), 2),
            or_none(s.map(|s| s.peak), 3)
        )
    };
    let margin_words = |m: &twin::analysis::Margins| {
        format!(
            "computed: GM {} dB at {} Hz, PM {} deg at {} Hz",
            or_none(m.gain_margin_db, 2),
            or_none(m.phase_crossover_hz, 2),
            or_none(m.phase_margin_deg, 2),
            or_none(m.gain_crossover_hz, 2)
        )
    };
    let v = a.plant.velocity_step;
    let p = a.plant.velocity_impulse;
    let mut paper_config = *config;
    paper_config.sim = twin::params::sim::SimParams::default();
    let f13 = open_loop(config, axis, false)?;
    let f13_title = format!("Fig. 13: {}", f13.title);
    let f14 = open_loop(config, axis, true)?;
    let f14_title = format!("Fig. 14: {}", f14.title);
    Ok(vec![
        noted(
            "13",
            f13,
            f13_title,
            "paper (Table II): rise 0.11 s, settling 0.198 s, overshoot 0, peak 31.65 rad/s",
            format!(
                "computed: rise {} s, settling {} s, overshoot {} %, steady state {} rad/s",
                or_none(v.and_then(|s| s.rise_time_s), 4),
                or_none(v.and_then(|s| s.settling_time_s), 4),
                or_none(v.map(|s| s.overshoot_pct), 2),
                or_none(v.map(|s| s.steady_state), 3)
            ),
        ),
        noted(
            "14",
            f14,
            f14_title,
            "paper (Table II): peak 585 rad/s at 0.0067 s, settling 0.202 s",
            format!(
                "computed: peak {:.1} rad/s at {:.5} s",
                p.peak, p.peak_time_s
            ),
        ),
        noted(
            "15",
            bode(config, axis, &unity, 0.0)?,
            "Fig. 15: the plant v_c -> theta closed with Gc = 1: Bode plot".into(),
            "paper: GM -16.9 dB at 14.7 Hz, PM -28.7 deg at 37.1 Hz: unstable closed with Gc = 1",
            margin_words(&a.plant.open_loop_margins),
        ),
        noted(
            "16",
            step(&paper_config, axis, &tuned, Some(0.0), 0.6, None)?.0,
            "Fig. 16: closed-loop step, the tuned PIDF".into(),
            "paper (Simulation): rise 0.0119 s, settling 0.2 s, overshoot 8.47 %, peak 1.08",
            step_words(a.closed_loop.step),
        ),
        noted(
            "17",
            closed_bode(config, axis, &tuned, 0.0)?,
            "Fig. 17: closed loop, the tuned PIDF: Bode plot".into(),
            "paper (Simulation): GM 11.8 dB, PM 120 deg, gain crossover 15 Hz",
            margin_words(&a.closed_loop.margins),
        ),
        noted(
            "22",
            step(&paper_config, axis, &hardware, Some(0.0), 1.0, None)?.0,
            "Fig. 22: closed-loop step, the gains used on the hardware".into(),
            "paper (Experiment): rise 0.027 s, settling 0.54 s, overshoot 62 %, peak 1.62",
            step_words(hw.closed_loop.step),
        ),
        noted(
            "23",
            bode(config, axis, &hardware, 0.0)?,
            "Fig. 23: the loop with the gains used on the hardware: Bode plot".into(),
            "paper (Experiment): GM 9.33 dB, PM 17 deg, gain crossover 9.55 Hz",
            margin_words(&hw.closed_loop.margins),
        ),
    ])
}

/// Figure `n` of the paper: `figure` under `title`, noted with what the
/// paper printed above what is computed.
fn noted(
    n: &str,
    mut figure: Figure,
    title: String,
    paper: &str,
    computed: String,
) -> (String, Figure) {
    if let Some(p) = figure.panels.first_mut() {
        p.notes = vec![paper.to_owned(), computed];
    }
    figure.title = title;
    (format!("fig{n}"), figure)
}
