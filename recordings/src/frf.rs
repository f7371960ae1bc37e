//! The measured frequency response of a recorded excitation experiment
//! (`laser frf`): which excitation (`twin/excite`), the signals around the
//! loop in its window, and per excited line the closed loop `T = y/r`, the
//! loop `L` derived from it (or `L = -c/u` for a command excitation), the
//! plant, and beside them the model's loop for the same gains and delay.
//!
//! `twin`: the twin's own states, on its clock. `hw`: the amplifier's
//! telemetry (`v_cmd -> omega_rad_s`, the plant measured on the
//! hardware's clock; the loop is that plant with the twin's controller,
//! gear and delay) and, where the camera is fast enough, `T` from the
//! twin's aim point to the camera's dot.

use std::collections::BTreeMap;

use laser_bus::excite::{ExciteMsg, Inject};
pub use laser_bus::frf::{FrfResult, Line, ModelMargins, ModelPoint, Source};
use laser_bus::{StateMsg, TwinInfo};
use twin::excite::{Excitation, Signal};
use twin::frf::{self, FrfPoint, LineSpectra};
use twin::model::LoopModel;
use twin::{Axis, Config};

use crate::telemetry::{Telemetry, split_topic};

/// What `laser frf` measures.
#[derive(Debug, Clone)]
pub struct FrfOptions {
    /// The unit; `None`: the only one with an excitation.
    pub unit: Option<String>,
    /// The axis.
    pub axis: Axis,
    /// Twin or hardware.
    pub source: Source,
    /// Which excitation (`seq` of `twin/excite`); `None`: the last one
    /// that drove the axis.
    pub excite: Option<u64>,
    /// `hw`: the delay in the hardware's loop beyond what the amplifier's
    /// telemetry shows (its camera's latency), ms; `None`: the twin's.
    pub hw_delay_ms: Option<f64>,
}

/// One twin state, what the response needs of it (per axis).
#[derive(Debug, Clone, Copy)]
struct State {
    log_s: f64,
    t_s: f64,
    aim_cm: [f64; 2],
    measured_cm: [Option<f64>; 2],
    theta_rad: [f64; 2],
    v_c: [f64; 2],
    excite: [Option<f64>; 2],
}

#[derive(Debug, Default)]
struct UnitTwin {
    excites: BTreeMap<u64, ExciteMsg>,
    states: Vec<State>,
    infos: Vec<TwinInfo>,
}

/// A recording taken in one message at a time.
#[derive(Debug, Default)]
pub struct Gathered {
    units: BTreeMap<String, UnitTwin>,
    /// The hardware's telemetry.
    pub telemetry: Telemetry,
}

impl Gathered {
    /// Takes one message.
    pub fn take(&mut self, topic: &str, log_time_ns: u64, data: &[u8]) {
        self.telemetry.take(topic, log_time_ns, data);
        let Some((unit, rest)) = split_topic(topic) else {
            return;
        };
        let log_s = log_time_ns as f64 * 1e-9;
        match rest {
            "twin/excite" => {
                if let Ok(m) = serde_json::from_slice::<ExciteMsg>(data) {
                    let u = self.units.entry(unit.to_owned()).or_default();
                    // The newest word on each excitation (its end, once
                    // it has ended).
                    let keep = u
                        .excites
                        .get(&m.seq)
                        .is_none_or(|old| old.active || !m.active);
                    if keep {
                        u.excites.insert(m.seq, m);
                    }
                }
            }
            "twin/state" => {
                if let Ok(s) = serde_json::from_slice::<StateMsg>(data) {
                    let u = self.units.entry(unit.to_owned()).or_default();
                    u.states.push(State {
                        log_s,
                        t_s: s.t_s,
                        aim_cm: [s.yaw.aim_cm, s.pitch.aim_cm],
                        measured_cm: [s.yaw.measured_cm, s.pitch.measured_cm],
                        theta_rad: [s.yaw.theta_rad, s.pitch.theta_rad],
                        v_c: [s.yaw.v_c, s.pitch.v_c],
                        excite: [s.yaw.excite, s.pitch.excite],
                    });
                }
            }
            "twin/info" => {
                if let Ok(i) = serde_json::from_slice::<TwinInfo>(data) {
                    self.units.entry(unit.to_owned()).or_default().infos.push(i);
                }
            }
            _ => {}
        }
    }
}

/// Why a response cannot be measured.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrfError {
    /// Nothing to measure from.
    #[error("{0}")]
    Missing(String),
}

fn missing(s: impl Into<String>) -> FrfError {
    FrfError::Missing(s.into())
}

/// A state's series of one signal: `(t_s, value)`.
fn series(states: &[State], f: impl Fn(&State) -> Option<f64>) -> Vec<(f64, f64)> {
    states.iter().filter_map(|s| Some((s.t_s, f(s)?))).collect()
}

/// The least receive-minus-stamp difference of a stream.
fn least(pairs: impl Iterator<Item = (f64, f64)>) -> Option<f64> {
    pairs
        .map(|(log_s, t_s)| log_s - t_s)
        .filter(|d| d.is_finite())
        .min_by(f64::total_cmp)
}

/// Spectra of a series over the excitation's measured periods, or Welch
/// responses for a broadband signal.
struct Window<'a> {
    exc: &'a Excitation,
    t0_s: f64,
    t1_s: f64,
    /// Whole periods in the window (a multisine's).
    periods: u32,
    /// Periods left out of the last ratio: a gap in the data (a telemetry
    /// stream that stopped, or a host that fell behind).
    skipped: std::cell::Cell<u32>,
}

impl Window<'_> {
    /// The line spectra of `num` and `den` over the periods both cover
    /// without a gap.
    fn lines(&self, num: &[(f64, f64)], den: &[(f64, f64)]) -> Option<(LineSpectra, LineSpectra)> {
        let period = self.exc.period_s()?;
        let lines = self.exc.lines_hz();
        let empty = || LineSpectra {
            lines_hz: lines.to_vec(),
            periods: Vec::new(),
        };
        let (mut a, mut b) = (empty(), empty());
        for p in 0..self.periods {
            let t0 = self.t0_s + f64::from(p) * period;
            // Only the samples about this period: the cost stays that of
            // the window, not of the whole recording.
            let one = |s: &[(f64, f64)]| {
                let a = s.partition_point(|q| q.0 < t0 - 1.0);
                let b = s.partition_point(|q| q.0 <= t0 + period + 1.0);
                frf::line_spectra(&s[a..b.max(a)], t0, period, 1, lines)
            };
            if let (Some(mut x), Some(mut y)) = (one(num), one(den)) {
                a.periods.append(&mut x.periods);
                b.periods.append(&mut y.periods);
            }
        }
        self.skipped.set(self.periods - a.periods.len() as u32);
        (!a.periods.is_empty()).then_some((a, b))
    }

    /// `num / den`: per line for a multisine, by Welch through `reference`
    /// otherwise.
    fn ratio(
        &self,
        reference: &[(f64, f64)],
        num: &[(f64, f64)],
        den: &[(f64, f64)],
    ) -> Option<Vec<FrfPoint>> {
        if self.exc.spec().signal == Signal::Multisine {
            let (y, x) = self.lines(num, den)?;
            Some(frf::ratio(&y, &x))
        } else {
            let band = self.exc.spec().band_hz;
            let v = frf::welch_ratio(reference, num, den, self.t0_s, self.t1_s, band, 30);
            (!v.is_empty()).then_some(v)
        }
    }

    /// `-c / u`.
    fn loop_from_input(
        &self,
        reference: &[(f64, f64)],
        c: &[(f64, f64)],
        u: &[(f64, f64)],
    ) -> Option<Vec<FrfPoint>> {
        if self.exc.spec().signal == Signal::Multisine {
            let (c, u) = self.lines(c, u)?;
            Some(frf::loop_from_input(&c, &u))
        } else {
            let neg: Vec<(f64, f64)> = c.iter().map(|(t, v)| (*t, -v)).collect();
            self.ratio(reference, &neg, u)
        }
    }

    /// What the user should know about the periods used.
    fn note(&self, notes: &mut Vec<String>, what: &str) {
        let skipped = self.skipped.get();
        if skipped > 0 {
            notes.push(format!(
                "{what}: {skipped} of {} periods left out for gaps in the data",
                self.periods
            ));
        }
    }
}

/// The value of `points` at `freq_hz` (the nearest point within 0.5 %).
fn at(points: &[FrfPoint], freq_hz: f64) -> Option<FrfPoint> {
    points
        .iter()
        .find(|p| (p.freq_hz / freq_hz - 1.0).abs() < 5e-3)
        .copied()
}

/// Until when an excitation ran in the recording: its end, or for one
/// still running when the recording stopped, the last state.
fn ran_until(m: &ExciteMsg, last_state_s: f64) -> f64 {
    if m.active {
        m.end_s.min(last_state_s)
    } else {
        m.end_s
    }
}

/// Measures the response of one excitation.
///
/// # Errors
/// No excitation of the axis, no states or telemetry over its window, or
/// a window the signals do not cover.
pub fn measure(g: &Gathered, options: &FrfOptions) -> Result<FrfResult, FrfError> {
    let axis = options.axis;
    let with_excite: Vec<&String> = g
        .units
        .iter()
        .filter(|(_, u)| !u.excites.is_empty())
        .map(|(n, _)| n)
        .collect();
    let unit = match (&options.unit, with_excite.as_slice()) {
        (Some(u), _) => u.clone(),
        (None, [one]) => (*one).clone(),
        (None, []) => {
            return Err(missing(
                "no twin/excite in the recording: run an excitation (`laser excite`) while \
                 recording",
            ));
        }
        (None, many) => {
            return Err(missing(format!(
                "the recording holds excitations of the units {}: choose one with --unit",
                many.iter()
                    .map(|u| u.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
    };
    let u = g
        .units
        .get(&unit)
        .ok_or_else(|| missing(format!("no twin/excite of unit {unit} in the recording")))?;
    let last_t = u
        .states
        .iter()
        .map(|s| s.t_s)
        .fold(f64::NEG_INFINITY, f64::max);
    let msg = match options.excite {
        Some(seq) => u
            .excites
            .get(&seq)
            .ok_or_else(|| missing(format!("no excitation {seq} of unit {unit}")))?,
        // The last that ran a whole measured period (or its whole length).
        None => u
            .excites
            .values()
            .rev()
            .filter(|m| m.axis.covers(axis))
            .find(|m| match m.period_s {
                Some(p) => ran_until(m, last_t) - m.start_s - m.settle_s >= p * (1.0 - 1e-6),
                None => m.ended_by.as_deref().is_none_or(|w| w == "finished"),
            })
            .or_else(|| u.excites.values().rev().find(|m| m.axis.covers(axis)))
            .ok_or_else(|| missing(format!("no excitation of the {axis} axis of unit {unit}")))?,
    };
    if !msg.axis.covers(axis) {
        return Err(missing(format!(
            "excitation {} drove {}, not the {axis} axis",
            msg.seq,
            msg.axis.name()
        )));
    }
    let exc =
        Excitation::new(&msg.spec).map_err(|e| missing(format!("excitation {}: {e}", msg.seq)))?;
    let mut notes = Vec::new();
    let end_s = ran_until(msg, last_t);
    if msg.active {
        notes.push(
            "the recording ends before the excitation: only the whole periods it holds are \
             measured"
                .into(),
        );
    }
    if options.source == Source::Hw && msg.inject == Inject::Command {
        return Err(missing(format!(
            "excitation {} went into the twin's controller output (inject command): the \
             hardware follows only the twin's aim point, so it was not excited; measure it with \
             --source twin, or excite the aim point",
            msg.seq
        )));
    }
    if msg.ended_by.as_deref().is_some_and(|w| w != "finished") {
        notes.push(format!(
            "the excitation ended early ({}): only what it ran is measured",
            msg.ended_by.as_deref().unwrap_or_default()
        ));
    }
    let info = u
        .infos
        .iter()
        .rev()
        .find(|i| i.t_s <= msg.start_s + 1e-9)
        .or_else(|| u.infos.first())
        .ok_or_else(|| {
            missing(format!(
                "no twin/info of unit {unit}: the gains are unknown"
            ))
        })?;
    let config: Config = info.config;
    if u.infos.iter().any(|i| {
        i.t_s > msg.start_s
            && i.t_s < msg.end_s
            && i.config.axis(axis).gains != config.axis(axis).gains
    }) {
        notes.push("the gains changed during the excitation: the response mixes two loops".into());
    }
    let delay_ms = info.delay_ms;
    let c = config.axis(axis);
    // An excitation stopped early: the whole periods it ran.
    let (t0_s, t1_s, periods) = match exc.period_s() {
        Some(p) => {
            let t0 = msg.start_s + exc.settle_s();
            let ran = ((end_s - t0) / p + 1e-6).floor().max(0.0);
            let periods = (ran as u32).min(msg.spec.periods);
            if periods == 0 {
                return Err(missing(format!(
                    "excitation {} ended ({}) before a whole period after settling: nothing \
                     to measure",
                    msg.seq,
                    msg.ended_by.as_deref().unwrap_or("finished")
                )));
            }
            (t0, t0 + p * f64::from(periods), periods)
        }
        None => (msg.start_s + exc.settle_s(), end_s, 0),
    };
    let i = axis as usize;
    let (closed, open, plant) = match options.source {
        Source::Twin => twin_response(u, &exc, i, msg.inject, (t0_s, t1_s, periods), &mut notes)?,
        Source::Hw => {
            let d = options.hw_delay_ms.unwrap_or(delay_ms);
            hw_response(
                g,
                u,
                &unit,
                &config,
                &exc,
                axis,
                (t0_s, t1_s, periods),
                d,
                &mut notes,
            )?
        }
    };
    if open.is_empty() {
        return Err(missing(
            "no line could be measured in the excitation's window: the signals do not move at \
             its lines",
        ));
    }
    // The model's loop at the measured frequencies.
    let l = LoopModel::paper(&c.plant, &c.gains).open_loop();
    let freqs: Vec<f64> = open.iter().map(|p| p.freq_hz).collect();
    let bode = twin::analysis::bode(&l, delay_ms * 1e-3, &freqs);
    let lines = open
        .iter()
        .zip(&bode)
        .map(|(p, b)| Line {
            freq_hz: p.freq_hz,
            closed: closed.as_deref().and_then(|t| at(t, p.freq_hz)),
            open: *p,
            plant: plant.as_deref().and_then(|g| at(g, p.freq_hz)),
            model: ModelPoint {
                mag_db: b.magnitude_db,
                phase_deg: b.phase_deg,
            },
        })
        .collect();
    let measured = frf::margins(&open);
    let model = twin::model::loop_margins(&c.plant, &c.gains, delay_ms)
        .map(|(_, with)| ModelMargins {
            phase_margin_deg: with.phase_margin_deg,
            crossover_hz: with.gain_crossover_hz,
            gain_margin_db: with.gain_margin_db,
            phase_crossover_hz: with.phase_crossover_hz,
        })
        .map_err(|e| missing(format!("cannot analyse the model: {e}")))?;
    if let (Some(hi), Some(top)) = (measured.crossover_hz, freqs.last())
        && hi > *top
    {
        notes.push("the crossover is above the highest line".into());
    }
    if measured.gain_crossovers_hz.is_empty() {
        notes.push(format!(
            "|L| does not cross 1 between {:.3} and {:.3} Hz: widen the band for the margins",
            freqs[0],
            freqs[freqs.len() - 1]
        ));
    }
    Ok(FrfResult {
        unit,
        axis,
        source: options.source,
        excite: msg.clone(),
        gains: c.gains,
        delay_ms,
        lines,
        measured,
        model,
        notes,
    })
}

type Responses = (Option<Vec<FrfPoint>>, Vec<FrfPoint>, Option<Vec<FrfPoint>>);

fn twin_response(
    u: &UnitTwin,
    exc: &Excitation,
    i: usize,
    inject: Inject,
    (t0_s, t1_s, periods): (f64, f64, u32),
    notes: &mut Vec<String>,
) -> Result<Responses, FrfError> {
    let states = &u.states;
    if states.is_empty() {
        return Err(missing("no twin/state in the recording"));
    }
    let w = Window {
        exc,
        t0_s,
        t1_s,
        periods,
        skipped: std::cell::Cell::new(0),
    };
    let r = series(states, |s| Some(s.aim_cm[i]));
    let y = series(states, |s| s.measured_cm[i]);
    let v = series(states, |s| Some(s.v_c[i]));
    let theta = series(states, |s| Some(s.theta_rad[i]));
    let not_covered = || {
        missing(format!(
            "the twin's states do not cover the excitation's window ({t0_s:.3} to {t1_s:.3} s \
             of twin time): record the whole excitation"
        ))
    };
    match inject {
        Inject::Aim => {
            let t = w.ratio(&r, &y, &r).ok_or_else(not_covered)?;
            w.note(notes, "the twin's states");
            let l = frf::loop_from_closed(&t);
            let p = w.ratio(&r, &theta, &v);
            Ok((Some(t), l, p))
        }
        Inject::Command => {
            // While the dot is lost the controller's output is zeroed:
            // those states are gaps, not the loop.
            let seen = |s: &State| s.measured_cm[i].is_some();
            let c = series(states, |s| {
                seen(s).then(|| s.v_c[i] - s.excite[i].unwrap_or(0.0))
            });
            let v = series(states, |s| seen(s).then_some(s.v_c[i]));
            let theta = series(states, |s| seen(s).then_some(s.theta_rad[i]));
            let d = series(states, |s| seen(s).then(|| s.excite[i].unwrap_or(0.0)));
            let l = w.loop_from_input(&d, &c, &v).ok_or_else(not_covered)?;
            w.note(notes, "the twin's states");
            let p = w.ratio(&d, &theta, &v);
            Ok((None, l, p))
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn hw_response(
    g: &Gathered,
    u: &UnitTwin,
    unit: &str,
    config: &Config,
    exc: &Excitation,
    axis: Axis,
    (t0_s, t1_s, periods): (f64, f64, u32),
    delay_ms: f64,
    notes: &mut Vec<String>,
) -> Result<Responses, FrfError> {
    let (_, hw) = g
        .telemetry
        .unit(Some(unit))
        .map_err(|e| missing(format!("{e}: --source hw needs the amplifier's telemetry")))?;
    let amp = hw.amp_sorted(axis);
    // Twin time to hardware time, from the least delayed messages of each
    // about the window (twin time stops while the twin is paused, so an
    // offset from before a pause would be wrong after it).
    let near: Vec<&State> = u
        .states
        .iter()
        .filter(|s| s.t_s >= t0_s - 1.0 && s.t_s <= t1_s + 1.0)
        .collect();
    let twin_offset = least(near.iter().map(|s| (s.log_s, s.t_s))).ok_or_else(|| {
        missing("no twin/state about the excitation to place it on the hardware's clock")
    })?;
    let (log0, log1) = near
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), s| {
            (a.min(s.log_s), b.max(s.log_s))
        });
    let hw_offset = hw
        .amp_delay_between(axis, log0, log1)
        .ok_or_else(|| missing("no hw/amp telemetry received during the excitation"))?;
    let span = log1 - log0;
    if span > (t1_s - t0_s + 2.0) * 1.5 {
        notes.push(
            "the twin paused or fell behind during the excitation: its window on the \
             hardware's clock is uncertain"
                .into(),
        );
    }
    let shift = twin_offset - hw_offset;
    let (a, b) = (t0_s + shift, t1_s + shift);
    let w = Window {
        exc,
        t0_s: a,
        t1_s: b,
        periods,
        skipped: std::cell::Cell::new(0),
    };
    let v: Vec<(f64, f64)> = amp.iter().map(|s| (s.t_s, s.v_cmd)).collect();
    let omega: Vec<(f64, f64)> = amp.iter().map(|s| (s.t_s, s.omega_rad_s)).collect();
    let gv = w.ratio(&v, &omega, &v).ok_or_else(|| {
        missing(format!(
            "the amplifier's telemetry does not cover the excitation's window ({a:.3} to \
             {b:.3} s of hardware time) without a gap in every period"
        ))
    })?;
    w.note(notes, "the amplifier's telemetry");
    if gv.is_empty() {
        return Err(missing(
            "the amplifier's command and speed do not move at the excitation's lines in its \
             window: the gimbal did not follow the excitation (at rest, or the dot lost)",
        ));
    }
    // The loop: the measured plant with the twin's controller, gear and
    // delay.
    let c = config.axis(axis);
    let controller = twin::blocks::Pidf::new(c.gains).transfer_function();
    let mut open: Vec<FrfPoint> = gv
        .iter()
        .map(|p| {
            let wr = 2.0 * std::f64::consts::PI * p.freq_hz;
            let s = nalgebra::Complex::new(0.0, wr);
            let delay = nalgebra::Complex::from_polar(1.0, -wr * delay_ms * 1e-3);
            let l = controller.freq_response(wr) * p.value() * c.plant.gear_ratio / s * delay;
            let mut q = FrfPoint::from_complex(p.freq_hz, l);
            q.coherence = p.coherence;
            q.std_mag_db = p.std_mag_db;
            q
        })
        .collect();
    for k in 1..open.len() {
        let prev = open[k - 1].phase_deg;
        open[k].phase_deg -= 360.0 * ((open[k].phase_deg - prev) / 360.0).round();
    }
    notes.push(format!(
        "the loop is the measured plant (v_cmd -> omega, with the telemetry's own sampling) \
         with the twin's controller, the gear and a delay of {delay_ms:.2} ms (--delay-ms)"
    ));
    // The closed loop through the camera, on lines it samples well.
    let screen = config.screen;
    let px: Vec<(f64, f64)> = hw
        .camera_px(axis)
        .into_iter()
        .map(|(t, p)| (t, p * screen.cm_per_px()))
        .collect();
    let closed = if px.len() > 10 {
        let span = px[px.len() - 1].0 - px[0].0;
        let fps = (px.len() - 1) as f64 / span.max(1e-9);
        let r: Vec<(f64, f64)> = u
            .states
            .iter()
            .map(|s| (s.t_s + shift, s.aim_cm[axis as usize]))
            .collect();
        let t = w.ratio(&r, &px, &r).map(|t| {
            t.into_iter()
                .filter(|p| p.freq_hz < 0.4 * fps)
                .collect::<Vec<_>>()
        });
        if t.is_some() {
            notes.push(format!(
                "the closed loop through the camera ({fps:.0} fps) is given below {:.1} Hz",
                0.4 * fps
            ));
        }
        t
    } else {
        None
    };
    Ok((closed, open, Some(gv)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn excite(seq: u64, inject: &str, active: bool, start_s: f64, end_s: f64) -> Vec<u8> {
        serde_json::to_vec(&serde_json::json!({
            "seq": seq, "active": active, "axis": "yaw", "inject": inject,
            "spec": {"signal": "multisine", "band_hz": [1.0, 20.0], "amplitude_cm": 1.0, "periods": 4, "duration_s": null, "seed": 1},
            "amplitude_v": null, "start_s": start_s, "end_s": end_s, "period_s": 1.0, "settle_s": 1.0,
            "lines_hz": [1.0, 3.0], "ended_by": if active { None } else { Some("finished") }
        }))
        .expect("json")
    }

    fn options(source: Source) -> FrfOptions {
        FrfOptions {
            unit: None,
            axis: Axis::Yaw,
            source,
            excite: None,
            hw_delay_ms: None,
        }
    }

    #[test]
    fn the_hardware_is_not_measured_with_an_excitation_it_never_got() {
        let mut g = Gathered::default();
        g.take(
            "laser/u/twin/excite",
            0,
            &excite(1, "command", false, 1.0, 6.0),
        );
        let e = measure(&g, &options(Source::Hw)).expect_err("not excited");
        assert!(e.to_string().contains("inject command"), "{e}");
    }

    #[test]
    fn an_excitation_the_recording_cut_short_is_measured_on_its_whole_periods_only() {
        let mut g = Gathered::default();
        // Still running at the last state (t = 3.5 s): one whole period
        // after the settling one, not four.
        g.take("laser/u/twin/excite", 0, &excite(1, "aim", true, 1.0, 6.0));
        let e = measure(&g, &options(Source::Twin)).expect_err("no info");
        assert!(e.to_string().contains("no twin/info"), "{e}");
        let end = ran_until(
            &serde_json::from_slice(&excite(1, "aim", true, 1.0, 6.0)).expect("msg"),
            3.5,
        );
        assert_eq!(end, 3.5);
        let done: ExciteMsg =
            serde_json::from_slice(&excite(2, "aim", false, 1.0, 6.0)).expect("msg");
        assert_eq!(ran_until(&done, 3.5), 6.0);
        // Nothing of a unit without excitations.
        let e = measure(&Gathered::default(), &options(Source::Twin)).expect_err("empty");
        assert!(e.to_string().contains("no twin/excite"), "{e}");
    }
}
