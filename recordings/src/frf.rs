//! The measured frequency response of a recorded excitation experiment
//! (`laser frf`): which excitation (`twin/excite`), the signals around the
//! loop in its window, and per excited line the closed loop `T = y/r`, the
//! loop `L` derived from it (or `L = -c/u` for a command excitation), the
//! plant, each through the excitation, and beside them the model's loop for
//! the same gains and delay; the margins and the stability read off the
//! measured loop and the model's.
//!
//! `twin`: the twin's own states, on its clock. `hw`: the amplifier's
//! telemetry (`v_cmd -> omega_rad_s`, the plant measured on the
//! hardware's clock through the twin's aim point moved onto it; the loop
//! is that plant with the twin's controller, gear and delay) and, where
//! the camera is fast enough, `T` from the twin's aim point to the
//! camera's dot.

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

/// The part of the recording an excitation is measured on (twin time).
#[derive(Debug, Clone, Copy)]
struct Span {
    t0_s: f64,
    t1_s: f64,
    /// Whole periods in it (a multisine's).
    periods: u32,
    /// How far before and after it a broadband estimate may reach, s: the
    /// response outlasts the excitation, and Welch's Hann segments weigh a
    /// record's ends (where a sweep has its lowest and highest
    /// frequencies) little. Half a segment, less where another excitation
    /// or other gains begin.
    around_s: [f64; 2],
}

/// Spectra of a series over the excitation's measured periods, or Welch
/// responses for a broadband signal.
struct Window<'a> {
    exc: &'a Excitation,
    t0_s: f64,
    t1_s: f64,
    /// Whole periods in the window (a multisine's).
    periods: u32,
    /// See [`Span::around_s`].
    around_s: [f64; 2],
    /// Periods left out of the last ratio: a gap in the data (a telemetry
    /// stream that stopped, or a host that fell behind).
    skipped: std::cell::Cell<u32>,
}

impl<'a> Window<'a> {
    /// The window of `span` moved by `shift_s` (onto another clock).
    fn new(exc: &'a Excitation, span: Span, shift_s: f64) -> Self {
        Self {
            exc,
            t0_s: span.t0_s + shift_s,
            t1_s: span.t1_s + shift_s,
            periods: span.periods,
            around_s: span.around_s,
            skipped: std::cell::Cell::new(0),
        }
    }

    /// The window a broadband estimate of `series` uses: reaching out by
    /// [`Span::around_s`] as far as all of them have samples.
    fn reach(&self, series: &[&[(f64, f64)]]) -> (f64, f64) {
        let first = series
            .iter()
            .filter_map(|s| s.first().map(|p| p.0))
            .fold(f64::NEG_INFINITY, f64::max);
        let last = series
            .iter()
            .filter_map(|s| s.last().map(|p| p.0))
            .fold(f64::INFINITY, f64::min);
        let [before, after] = self.around_s;
        (
            (self.t0_s - before).max(first).min(self.t0_s),
            (self.t1_s + after).min(last).max(self.t1_s),
        )
    }

    /// The line spectra of each series over the periods all of them cover
    /// without a gap.
    fn lines<const N: usize>(&self, series: [&[(f64, f64)]; N]) -> Option<[LineSpectra; N]> {
        let period = self.exc.period_s()?;
        let lines = self.exc.lines_hz();
        let mut out: [LineSpectra; N] = std::array::from_fn(|_| LineSpectra {
            lines_hz: lines.to_vec(),
            periods: Vec::new(),
        });
        for p in 0..self.periods {
            let t0 = self.t0_s + f64::from(p) * period;
            // Only the samples about this period: the cost stays that of
            // the window, not of the whole recording.
            let one = |s: &[(f64, f64)]| {
                let a = s.partition_point(|q| q.0 < t0 - 1.0);
                let b = s.partition_point(|q| q.0 <= t0 + period + 1.0);
                frf::line_spectra(&s[a..b.max(a)], t0, period, 1, lines)
            };
            let spectra: Option<Vec<LineSpectra>> = series.iter().map(|s| one(s)).collect();
            if let Some(spectra) = spectra {
                for (o, mut x) in out.iter_mut().zip(spectra) {
                    o.periods.append(&mut x.periods);
                }
            }
        }
        let got = out[0].periods.len() as u32;
        self.skipped.set(self.periods - got);
        (got > 0).then_some(out)
    }

    /// `num / den` through the excitation `reference` they both respond
    /// to: per line `(num / r) / (den / r)` averaged over periods for a
    /// multisine, `S_r,num / S_r,den` by Welch otherwise. What is not
    /// periodic with (or correlated with) the excitation averages out.
    fn ratio(
        &self,
        reference: &[(f64, f64)],
        num: &[(f64, f64)],
        den: &[(f64, f64)],
    ) -> Option<Vec<FrfPoint>> {
        if self.exc.spec().signal == Signal::Multisine {
            let [r, y, x] = self.lines([reference, num, den])?;
            Some(frf::ratio_through(&r, &y, &x))
        } else {
            let band = self.exc.spec().band_hz;
            let welch = |(a, b)| frf::welch_ratio(reference, num, den, a, b, band, 30);
            // The window itself if the data about it have a gap.
            let mut v = welch(self.reach(&[reference, num, den]));
            if v.is_empty() {
                v = welch((self.t0_s, self.t1_s));
            }
            (!v.is_empty()).then_some(v)
        }
    }

    /// `-c / u` through the injection `reference`.
    fn loop_from_input(
        &self,
        reference: &[(f64, f64)],
        c: &[(f64, f64)],
        u: &[(f64, f64)],
    ) -> Option<Vec<FrfPoint>> {
        let neg: Vec<(f64, f64)> = c.iter().map(|(t, v)| (*t, -v)).collect();
        self.ratio(reference, &neg, u)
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
    let span = Span {
        t0_s,
        t1_s,
        periods,
        around_s: around(u, msg, &exc, axis, (t0_s, t1_s)),
    };
    let i = axis as usize;
    // The delay of the loop measured: the twin's own, or for the hardware
    // the one it is given. The model beside it has the same.
    let delay_ms = match options.source {
        Source::Twin => info.delay_ms,
        Source::Hw => options.hw_delay_ms.unwrap_or(info.delay_ms),
    };
    let (closed, mut open, plant) = match options.source {
        Source::Twin => twin_response(u, &exc, i, msg.inject, span, &mut notes)?,
        Source::Hw => hw_response(g, u, &unit, &config, &exc, axis, span, delay_ms, &mut notes)?,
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
    // The measured phase on the model's branch (continuous from 0 Hz),
    // which the margins and the verdict read. The hardware's loop is
    // already there: its plant is, and the rest is exact.
    if options.source == Source::Twin {
        let near: Vec<f64> = bode.iter().map(|b| b.phase_deg).collect();
        frf::unwrap_on_branch(&mut open, &near);
    }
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
    let model = c
        .plant
        .validate()
        .and_then(|()| c.gains.validate())
        .map_err(twin::analysis::AnalysisError::from)
        .and_then(|()| twin::analysis::delayed_stability(&l, delay_ms * 1e-3))
        .map(|v| ModelMargins {
            phase_margin_deg: v.margins.phase_margin_deg,
            crossover_hz: v.margins.gain_crossover_hz,
            gain_margin_db: v.margins.gain_margin_db,
            phase_crossover_hz: v.margins.phase_crossover_hz,
            stable: Some(v.stable),
            unstable_poles: Some(v.unstable_poles),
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
    } else {
        notes.push(verdict(&measured, &model));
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

/// What the measured lines say of the closed loop's stability, beside the
/// model's word.
fn verdict(m: &frf::MeasuredMargins, model: &ModelMargins) -> String {
    let poles = |n: usize| {
        if n == 1 {
            "1 closed-loop pole".to_owned()
        } else {
            format!("{n} closed-loop poles")
        }
    };
    let measured = match (m.stable, m.unstable_poles) {
        (Some(true), _) => {
            "the measured loop is stable (Nyquist criterion on the lines)".to_owned()
        }
        (Some(false), Some(n)) => format!(
            "the measured loop is UNSTABLE: {} in the right half-plane by the Nyquist criterion \
             on the lines",
            poles(n)
        ),
        _ => "the lines do not tell whether the measured loop is stable (|L| must be above 1 \
              at the lowest line and below 1 at the highest)"
            .to_owned(),
    };
    let model = match (model.stable, model.unstable_poles) {
        (Some(true), _) => "the model's is stable".to_owned(),
        (Some(false), Some(n)) => format!("the model's is unstable ({})", poles(n)),
        _ => "the model's is unknown".to_owned(),
    };
    format!("{measured}; {model}")
}

/// [`Span::around_s`] of an excitation measured from `t0_s` to `t1_s`:
/// half a Welch segment each side for a broadband signal (none for a
/// multisine), up to the end of the excitation before and the start of
/// the one after, and to where the axis's gains change.
fn around(
    u: &UnitTwin,
    msg: &ExciteMsg,
    exc: &Excitation,
    axis: Axis,
    (t0_s, t1_s): (f64, f64),
) -> [f64; 2] {
    if exc.period_s().is_some() {
        return [0.0, 0.0];
    }
    let half = 0.5 * frf::MIN_BINS_TO_LOW_END / exc.spec().band_hz[0];
    let (mut from, mut to) = (t0_s - half, t1_s + half);
    for m in u.excites.values().filter(|m| m.seq != msg.seq) {
        if m.start_s < msg.start_s {
            from = from.max(m.end_s);
        } else {
            to = to.min(m.start_s);
        }
    }
    // The infos in the order they came: the gains in force at the start
    // since the first of the run of infos with them, until the next other.
    let gains = |i: &TwinInfo| i.config.axis(axis).gains;
    if let Some(k) = u.infos.iter().rposition(|i| i.t_s <= msg.start_s + 1e-9) {
        let here = gains(&u.infos[k]);
        let since = u.infos[..k]
            .iter()
            .rposition(|i| gains(i) != here)
            .map(|j| u.infos[j + 1].t_s);
        if let Some(t) = since {
            from = from.max(t);
        }
        if let Some(i) = u.infos[k + 1..].iter().find(|i| gains(i) != here) {
            to = to.min(i.t_s);
        }
    }
    [(t0_s - from).max(0.0), (to - t1_s).max(0.0)]
}

type Responses = (Option<Vec<FrfPoint>>, Vec<FrfPoint>, Option<Vec<FrfPoint>>);

fn twin_response(
    u: &UnitTwin,
    exc: &Excitation,
    i: usize,
    inject: Inject,
    span: Span,
    notes: &mut Vec<String>,
) -> Result<Responses, FrfError> {
    let states = &u.states;
    if states.is_empty() {
        return Err(missing("no twin/state in the recording"));
    }
    let Span { t0_s, t1_s, .. } = span;
    let w = Window::new(exc, span, 0.0);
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

/// The hardware's loop from its measured plant `gv` (v_cmd -> omega):
/// the plant with the twin's controller, the gear and the delay, and the
/// plant as used. The loop's phase is the plant's (unwrapped along its
/// coherent lines, on the model plant's branch) plus the others' exact
/// phases, so that a long delay, which turns the phase by more than half a
/// turn between lines, is not unwrapped by guess.
fn hw_loop(
    mut gv: Vec<FrfPoint>,
    c: &twin::params::AxisConfig,
    delay_ms: f64,
) -> (Vec<FrfPoint>, Vec<FrfPoint>) {
    let freqs: Vec<f64> = gv.iter().map(|p| p.freq_hz).collect();
    let near: Vec<f64> = twin::analysis::bode(&twin::model::velocity_plant(&c.plant), 0.0, &freqs)
        .iter()
        .map(|b| b.phase_deg)
        .collect();
    frf::unwrap_on_branch(&mut gv, &near);
    let controller = twin::blocks::Pidf::new(c.gains).transfer_function();
    let open = gv
        .iter()
        .map(|p| {
            let wr = 2.0 * std::f64::consts::PI * p.freq_hz;
            let s = nalgebra::Complex::new(0.0, wr);
            // The controller and the gear's integration together: a PIDF's
            // phase is within +-90 deg and k/s's is +-90, so the principal
            // value is the continuous one.
            let known = controller.freq_response(wr) * c.plant.gear_ratio / s;
            let delay_deg = 360.0 * p.freq_hz * delay_ms * 1e-3;
            let l = known * p.value();
            let phase = p.phase_deg + known.arg().to_degrees() - delay_deg;
            let mut q = FrfPoint::from_polar(p.freq_hz, 20.0 * l.norm().log10(), phase);
            q.coherence = p.coherence;
            q.std_mag_db = p.std_mag_db;
            q
        })
        .collect();
    (gv, open)
}

#[allow(clippy::too_many_arguments)]
fn hw_response(
    g: &Gathered,
    u: &UnitTwin,
    unit: &str,
    config: &Config,
    exc: &Excitation,
    axis: Axis,
    span: Span,
    delay_ms: f64,
    notes: &mut Vec<String>,
) -> Result<Responses, FrfError> {
    let Span { t0_s, t1_s, .. } = span;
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
    if log1 - log0 > (t1_s - t0_s + 2.0) * 1.5 {
        notes.push(
            "the twin paused or fell behind during the excitation: its window on the \
             hardware's clock is uncertain"
                .into(),
        );
    }
    let shift = twin_offset - hw_offset;
    let (a, b) = (t0_s + shift, t1_s + shift);
    let w = Window::new(exc, span, shift);
    let v: Vec<(f64, f64)> = amp.iter().map(|s| (s.t_s, s.v_cmd)).collect();
    let omega: Vec<(f64, f64)> = amp.iter().map(|s| (s.t_s, s.omega_rad_s)).collect();
    // The excitation: the twin's aim point, on the hardware's clock. The
    // plant is measured through it, so that what moves v_cmd and omega
    // together but not with the aim (a disturbance, noise fed back through
    // the controller) does not bias it toward the disturbance's path.
    let r: Vec<(f64, f64)> = u
        .states
        .iter()
        .map(|s| (s.t_s + shift, s.aim_cm[axis as usize]))
        .collect();
    let not_covered = || {
        missing(format!(
            "the amplifier's telemetry does not cover the excitation's window ({a:.3} to \
             {b:.3} s of hardware time) without a gap in every period"
        ))
    };
    let through_aim = w.ratio(&r, &omega, &v).ok_or_else(not_covered)?;
    w.note(notes, "the amplifier's telemetry");
    if through_aim.is_empty() {
        return Err(missing(
            "the amplifier's command and speed do not move at the excitation's lines in its \
             window: the gimbal did not follow the excitation (at rest, or the dot lost)",
        ));
    }
    let c = config.axis(axis);
    let (mut gv, mut open) = hw_loop(through_aim, c, delay_ms);
    let mut reference = "through the aim point";
    // Where no gain crossover can be read through the aim point (its
    // lines there not coherent with it: too little excitation against the
    // noise fed back into v_cmd, or a hardware clock that is not the
    // twin's plus a constant, as a host that falls behind and catches up
    // has), the command and the speed may still be coherent with each
    // other.
    if frf::margins(&open).gain_crossovers_hz.is_empty()
        && let Some(own) = w.ratio(&v, &omega, &v).filter(|g| !g.is_empty())
    {
        let (own, own_open) = hw_loop(own, c, delay_ms);
        if !frf::margins(&own_open).gain_crossovers_hz.is_empty() {
            notes.push(
                "no gain crossover can be read through the aim point (its lines there are not \
                 coherent with it on the hardware's clock): the plant is measured against \
                 v_cmd itself, which a disturbance at the plant's input biases (toward \
                 L = -1)"
                    .into(),
            );
            reference = "against v_cmd itself";
            (gv, open) = (own, own_open);
        }
    }
    notes.push(format!(
        "the loop is the measured plant (v_cmd -> omega {reference}, with the telemetry's own \
         sampling) with the twin's controller, the gear and a delay of {delay_ms:.2} ms \
         (--delay-ms); the model beside it has the same delay"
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
