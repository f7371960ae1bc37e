//! The watch of a hardware gain change: fed the telemetry that follows
//! the change, it says whether the real loop stays healthy for a window of
//! hardware time or trips on one of four rules:
//!
//! - `rms_growth`: the camera's pixel error (about its mean, per segment of
//!   the window) grows segment after segment: an oscillation that builds;
//! - `limit_cycle`: the error's rate of change has one spectral line well
//!   above the rest of its spectrum, and it does not die away: a sustained
//!   oscillation (the rate, not the position, so that a step's edge, whose
//!   spectrum falls as 1/f, is no peak);
//! - `amp_limit`: an amplifier's output stays at its voltage limit;
//! - `dot_lost`: the camera does not find the dot in several of its last
//!   frames (it left the screen, or sweeps across its edge).
//!
//! An aim change leaves the history in place: the step's transient (the
//! error for `settle_s` after it) is left out, and each stretch between
//! aim changes is measured about its own mean, so that a step is no
//! oscillation and an oscillation that builds while the aim moves is
//! still seen. When the aim moves so often that nothing can be judged,
//! the watch waits up to [`NOT_JUDGED_AFTER`] windows and then says so
//! ([`Outcome::NotJudged`]), never that the response was healthy.
//!
//! A spectrum covers the newest few seconds ([`MAX_SPECTRUM_S`], at most
//! [`MAX_SPECTRUM_POINTS`] frames), so a segment's close costs the same at
//! the end of an hour's window as at its start.
//!
//! Pure code: every time is the samples' own (hardware) time; there is no
//! clock here.

use laser_bus::hw::HwCamera;
use twin::Axis;

use crate::Sample;

/// How the watch judges a response.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WatchParams {
    /// Hardware time a change is watched for, s. Default 3.
    pub window_s: f64,
    /// Length of the segments whose RMS is compared, s. Default 0.5.
    pub segment_s: f64,
    /// Factor by which each segment's RMS must exceed the one before to
    /// count as growth. Default 1.25.
    pub growth: f64,
    /// Segments in a row that must grow to trip. Default 3.
    pub grow_segments: usize,
    /// RMS the last growing segment must reach, px (noise does not trip).
    /// Default 1.
    pub min_rms_px: f64,
    /// A spectral line's power over the median power of the spectrum that
    /// makes a limit cycle. Default 25.
    pub peak_ratio: f64,
    /// Amplitude a limit cycle must have, px. Default 1.
    pub min_cycle_px: f64,
    /// Lowest frequency searched for a limit cycle, Hz. Default 1.
    pub min_cycle_hz: f64,
    /// Data a spectrum needs before it is judged, s. Default 1.
    pub min_span_s: f64,
    /// The amplifiers' output limit, V (`None`: no `amp_limit` rule).
    pub amp_limit_v: Option<f64>,
    /// How long an amplifier may stay at its limit, s. Default 0.2.
    pub amp_limit_s: f64,
    /// Camera frames without the dot, of the last [`LOST_OF`], that trip.
    /// Default 3.
    pub lost_frames: u32,
    /// Hardware time after an aim change whose error is the step's
    /// transient, left out of the oscillation rules, s. Default 0.1.
    pub settle_s: f64,
}

impl Default for WatchParams {
    fn default() -> Self {
        Self {
            window_s: 3.0,
            segment_s: 0.5,
            growth: 1.25,
            grow_segments: 3,
            min_rms_px: 1.0,
            peak_ratio: 25.0,
            min_cycle_px: 1.0,
            min_cycle_hz: 1.0,
            min_span_s: 1.0,
            amp_limit_v: None,
            amp_limit_s: 0.2,
            lost_frames: 3,
            settle_s: 0.1,
        }
    }
}

impl WatchParams {
    /// The same with a window of `window_s`.
    #[must_use]
    pub fn window_s(mut self, window_s: f64) -> Self {
        self.window_s = window_s;
        self
    }

    /// The same with an amplifier limit of `limit_v`.
    #[must_use]
    pub fn amp_limit_v(mut self, limit_v: Option<f64>) -> Self {
        self.amp_limit_v = limit_v;
        self
    }
}

/// The frames over which lost ones are counted.
pub const LOST_OF: usize = 10;

/// Windows a watch waits, at most, while nothing can be judged (the aim
/// moving too often), before it says it could not judge.
pub const NOT_JUDGED_AFTER: f64 = 4.0;

/// The longest stretch of frames a spectrum covers, s.
pub const MAX_SPECTRUM_S: f64 = 8.0;

/// Most frames a spectrum takes (the newest).
pub const MAX_SPECTRUM_POINTS: usize = 1024;

/// Frames a segment needs to be judged.
const MIN_SEGMENT_POINTS: usize = 4;

/// Segments' RMS kept (the growth rule looks at the last few).
const KEPT_SEGMENTS: usize = 64;

/// Which rule tripped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rule {
    /// The pixel error's RMS grows.
    RmsGrowth,
    /// A sustained spectral line.
    LimitCycle,
    /// An amplifier at its limit.
    AmpLimit,
    /// The dot is off the screen.
    DotLost,
}

impl Rule {
    /// Its name in events: `rms_growth`, `limit_cycle`, `amp_limit`,
    /// `dot_lost`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Rule::RmsGrowth => "rms_growth",
            Rule::LimitCycle => "limit_cycle",
            Rule::AmpLimit => "amp_limit",
            Rule::DotLost => "dot_lost",
        }
    }
}

/// A rule that tripped, with its numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct Trip {
    /// The rule.
    pub rule: Rule,
    /// The axis (`None` for the dot as a whole).
    pub axis: Option<Axis>,
    /// The measured value: the last segment's RMS (px), the line's power
    /// ratio, seconds at the limit, frames without the dot.
    pub value: f64,
    /// The limit it passed, in the same unit.
    pub limit: f64,
    /// Hardware time of the sample that tripped it, s.
    pub t_s: f64,
    /// The rule and the numbers, in words.
    pub message: String,
}

/// The end of a watch.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// A rule tripped.
    Tripped(Trip),
    /// The window passed without a trip, from `from_s` to `to_s` (hardware
    /// time).
    Healthy {
        /// First sample's time, s.
        from_s: f64,
        /// The sample that ended the window, s.
        to_s: f64,
    },
    /// Nothing could be judged (every frame in a step's transient) for
    /// [`NOT_JUDGED_AFTER`] windows: neither kept nor tripped.
    NotJudged {
        /// First sample's time, s.
        from_s: f64,
        /// The sample that ended the watch, s.
        to_s: f64,
    },
}

/// A frame's pixel error on one axis: (t_s, px, the stretch between aim
/// changes it belongs to).
type Point = (f64, f64, u32);

/// The pixel error of one axis, in segments.
#[derive(Debug, Clone, Default)]
struct AxisTrace {
    /// The frames judged (outside a step's transient), the newest
    /// [`MAX_SPECTRUM_S`] and at most [`MAX_SPECTRUM_POINTS`].
    points: std::collections::VecDeque<Point>,
    /// RMS of the last completed segments, px (NaN: too few frames to
    /// judge).
    rms: std::collections::VecDeque<f64>,
    /// The present segment's frames judged.
    segment: Vec<Point>,
}

/// Watches one change. Feed it every sample that follows the change, in
/// the order they come; it answers once, with the first [`Outcome`].
#[derive(Debug, Clone)]
pub struct Watch {
    params: WatchParams,
    from_s: Option<f64>,
    /// Start of the present segment, hardware time.
    segment_t0: Option<f64>,
    axes: [AxisTrace; 2],
    /// Whether each of the last [`LOST_OF`] frames lost the dot.
    lost: std::collections::VecDeque<bool>,
    at_limit_since: [Option<f64>; 2],
    done: bool,
    restart: bool,
    /// The stretch between aim changes the frames belong to.
    piece: u32,
    /// The last aim change's transient ends, hardware time.
    settle_until: f64,
    /// Whether a rule of the error's history could be judged yet.
    judged: bool,
    /// Point-frequency products of the last spectrum (its cost).
    pub(crate) spectrum_work: usize,
}

impl Watch {
    /// A watch that begins at the first sample it is fed.
    #[must_use]
    pub fn new(params: WatchParams) -> Self {
        Self {
            params,
            from_s: None,
            segment_t0: None,
            axes: [AxisTrace::default(), AxisTrace::default()],
            lost: std::collections::VecDeque::with_capacity(LOST_OF + 1),
            at_limit_since: [None, None],
            done: false,
            restart: false,
            piece: 0,
            settle_until: f64::NEG_INFINITY,
            judged: false,
            spectrum_work: 0,
        }
    }

    /// The aim point moved: from the next sample the error is the step's
    /// transient for `settle_s`, left out, and a new stretch begins (a
    /// step is not an oscillation). The history and the window go on.
    pub fn aim_changed(&mut self) {
        self.restart = true;
    }

    /// Hardware time the watch began, s (`None` before the first sample).
    #[must_use]
    pub fn from_s(&self) -> Option<f64> {
        self.from_s
    }

    /// Takes the next sample; `Some` once, when the watch ends.
    pub fn take(&mut self, sample: &Sample) -> Option<Outcome> {
        if self.done {
            return None;
        }
        let t = sample.t_s();
        let from = *self.from_s.get_or_insert(t);
        if self.restart {
            self.restart = false;
            self.piece += 1;
            self.settle_until = t + self.params.settle_s;
        }
        let out = match sample {
            Sample::Amp(axis, a) => self.amp(*axis, t, a.v_out),
            Sample::Camera(c) => self.camera(t, c),
        };
        let window = self.params.window_s;
        let out = out.map(Outcome::Tripped).or_else(|| {
            if t - from < window {
                None
            } else if self.judged {
                Some(Outcome::Healthy {
                    from_s: from,
                    to_s: t,
                })
            } else {
                (t - from >= NOT_JUDGED_AFTER * window).then_some(Outcome::NotJudged {
                    from_s: from,
                    to_s: t,
                })
            }
        });
        self.done = out.is_some();
        out
    }

    fn amp(&mut self, axis: Axis, t: f64, v_out: f64) -> Option<Trip> {
        let limit = self.params.amp_limit_v?;
        let since = &mut self.at_limit_since[axis as usize];
        if v_out.abs() < 0.98 * limit {
            *since = None;
            return None;
        }
        let held = t - *since.get_or_insert(t);
        (held >= self.params.amp_limit_s).then(|| Trip {
            rule: Rule::AmpLimit,
            axis: Some(axis),
            value: held,
            limit: self.params.amp_limit_s,
            t_s: t,
            message: format!(
                "{axis} amplifier at its limit ({:.3} V of {limit} V) for {held:.3} s \
                 (at most {} s)",
                v_out.abs(),
                self.params.amp_limit_s
            ),
        })
    }

    fn camera(&mut self, t: f64, c: &HwCamera) -> Option<Trip> {
        let found = (c.x_px, c.y_px, c.found);
        self.lost
            .push_back(!matches!(found, (Some(_), Some(_), true)));
        if self.lost.len() > LOST_OF {
            self.lost.pop_front();
        }
        let (Some(x), Some(y), true) = found else {
            let lost = self.lost.iter().filter(|l| **l).count() as u32;
            let n = self.params.lost_frames;
            return (lost >= n).then(|| Trip {
                rule: Rule::DotLost,
                axis: None,
                value: f64::from(lost),
                limit: f64::from(n),
                t_s: t,
                message: format!(
                    "the camera lost the dot in {lost} of its last {} frames (at most {})",
                    self.lost.len(),
                    n.saturating_sub(1)
                ),
            });
        };
        let t0 = *self.segment_t0.get_or_insert(t);
        let closes = t - t0 >= self.params.segment_s;
        let keep = t >= self.settle_until;
        for (a, px) in self.axes.iter_mut().zip([x, y]) {
            if closes {
                a.rms.push_back(segment_rms(&a.segment));
                if a.rms.len() > KEPT_SEGMENTS {
                    a.rms.pop_front();
                }
                a.segment.clear();
            }
            if keep {
                a.segment.push((t, px, self.piece));
                a.points.push_back((t, px, self.piece));
                while a.points.len() > MAX_SPECTRUM_POINTS
                    || a.points.front().is_some_and(|p| p.0 < t - MAX_SPECTRUM_S)
                {
                    a.points.pop_front();
                }
            }
        }
        if !closes {
            return None;
        }
        self.segment_t0 = Some(t);
        for axis in Axis::ALL {
            let trip = self.growth(axis, t).or_else(|| self.limit_cycle(axis, t));
            if trip.is_some() {
                return trip;
            }
        }
        None
    }

    fn growth(&mut self, axis: Axis, t: f64) -> Option<Trip> {
        let p = &self.params;
        let rms = &self.axes[axis as usize].rms;
        let k = p.grow_segments.max(1);
        if rms.len() < k + 1 {
            return None;
        }
        let tail: Vec<f64> = rms.iter().skip(rms.len() - k - 1).copied().collect();
        if tail.iter().any(|r| r.is_nan()) {
            return None;
        }
        self.judged = true;
        let growing = tail.windows(2).all(|w| w[1] >= p.growth * w[0]);
        let last = *tail.last()?;
        (growing && last >= p.min_rms_px).then(|| Trip {
            rule: Rule::RmsGrowth,
            axis: Some(axis),
            value: last,
            limit: p.min_rms_px,
            t_s: t,
            message: format!(
                "{axis} pixel error RMS grew in {k} segments of {} s in a row, each by at \
                 least x{}: {} px",
                p.segment_s,
                p.growth,
                tail.iter()
                    .map(|r| format!("{r:.2}"))
                    .collect::<Vec<_>>()
                    .join(" -> ")
            ),
        })
    }

    fn limit_cycle(&mut self, axis: Axis, t: f64) -> Option<Trip> {
        let p = self.params;
        let points = &self.axes[axis as usize].points;
        let (first, last) = (points.front()?.0, points.back()?.0);
        let span = last - first;
        if span < p.min_span_s || points.len() < 16 {
            return None;
        }
        self.judged = true;
        let rate = rates(points);
        let (line, work) = strongest_line(&rate, span, p.min_cycle_hz);
        self.spectrum_work = work;
        let line = line?;
        let amplitude_px = line.amplitude / (std::f64::consts::TAU * line.freq_hz);
        if line.ratio < p.peak_ratio || amplitude_px < p.min_cycle_px {
            return None;
        }
        // Sustained: the line's amplitude in the second half is at least
        // half of the first half's (a ringing step dies away).
        let mid = first + span / 2.0;
        let split = rate.partition_point(|(t, _)| *t < mid);
        let early = amplitude_at(&rate[..split], line.freq_hz);
        let late = amplitude_at(&rate[split..], line.freq_hz);
        (late >= 0.5 * early).then(|| Trip {
            rule: Rule::LimitCycle,
            axis: Some(axis),
            value: line.ratio,
            limit: p.peak_ratio,
            t_s: t,
            message: format!(
                "{axis} limit cycle: a line at {:.2} Hz (as sampled), {amplitude_px:.2} px, \
                 {:.0} times the median power (at most {}), not dying away",
                line.freq_hz, line.ratio, p.peak_ratio
            ),
        })
    }
}

/// RMS of a segment's values, each about the mean of its stretch between
/// aim changes, px (NaN with too few frames to judge).
fn segment_rms(points: &[Point]) -> f64 {
    if points.len() < MIN_SEGMENT_POINTS {
        return f64::NAN;
    }
    let mut sum = 0.0;
    for piece in points.chunk_by(|a, b| a.2 == b.2) {
        let n = piece.len() as f64;
        let mean = piece.iter().map(|p| p.1).sum::<f64>() / n;
        sum += piece.iter().map(|p| (p.1 - mean).powi(2)).sum::<f64>();
    }
    (sum / points.len() as f64).sqrt()
}

/// The rate of change between successive points of the same stretch,
/// px/s, at their midpoints.
fn rates(points: &std::collections::VecDeque<Point>) -> Vec<(f64, f64)> {
    points
        .iter()
        .zip(points.iter().skip(1))
        .filter(|(a, b)| b.0 > a.0 && a.2 == b.2)
        .map(|(a, b)| (0.5 * (a.0 + b.0), (b.1 - a.1) / (b.0 - a.0)))
        .collect()
}

/// A spectral line.
struct Line {
    freq_hz: f64,
    /// Amplitude of the sinusoid at that frequency, in the signal's unit.
    amplitude: f64,
    /// Its power over the median power.
    ratio: f64,
}

/// Amplitude of the sinusoid of `freq_hz` in `points` (mean removed): a
/// DFT on the points' own, possibly uneven, times.
fn amplitude_at(points: &[(f64, f64)], freq_hz: f64) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let n = points.len() as f64;
    let mean = points.iter().map(|p| p.1).sum::<f64>() / n;
    let w = std::f64::consts::TAU * freq_hz;
    let (re, im) = points.iter().fold((0.0, 0.0), |(re, im), (t, v)| {
        let (s, c) = (w * t).sin_cos();
        (re + (v - mean) * c, im + (v - mean) * s)
    });
    2.0 * re.hypot(im) / n
}

/// The strongest line of `points` from `min_hz` to half their mean sample
/// rate, on a grid of 1/span, against the median of the grid; and the
/// point-frequency products it took (at most `n^2 / 2` for `n` points).
fn strongest_line(points: &[(f64, f64)], span_s: f64, min_hz: f64) -> (Option<Line>, usize) {
    let df = 1.0 / span_s;
    let nyquist = 0.5 * (points.len() as f64 - 1.0) / span_s;
    let mut spectrum = Vec::new();
    let mut f = (min_hz / df).ceil().max(1.0) * df;
    while f < nyquist {
        spectrum.push((f, amplitude_at(points, f)));
        f += df;
    }
    let work = spectrum.len() * points.len();
    (line_of(&spectrum), work)
}

/// The largest of a spectrum's lines against its median.
fn line_of(spectrum: &[(f64, f64)]) -> Option<Line> {
    if spectrum.len() < 5 {
        return None;
    }
    let mut powers: Vec<f64> = spectrum.iter().map(|(_, a)| a * a).collect();
    powers.sort_by(f64::total_cmp);
    let median = powers[powers.len() / 2];
    let (freq_hz, amplitude) = spectrum
        .iter()
        .copied()
        .max_by(|a, b| a.1.total_cmp(&b.1))?;
    Some(Line {
        freq_hz,
        amplitude,
        ratio: amplitude * amplitude / median.max(f64::MIN_POSITIVE),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use laser_bus::hw::HwAmp;
    use twin::rng::Noise;

    const FPS: f64 = 30.0;

    fn frame(k: u64, x: Option<f64>, y: f64) -> Sample {
        Sample::Camera(HwCamera {
            t_s: 1000.0 + k as f64 / FPS,
            frame: k,
            x_px: x,
            y_px: x.map(|_| y),
            found: x.is_some(),
        })
    }

    /// Feeds 30 fps frames of `x(t)` (t from 0) for up to `s` seconds, with
    /// 0.3 px of noise; the outcome.
    fn run(params: WatchParams, s: f64, x: impl Fn(f64) -> f64) -> Option<Outcome> {
        let mut w = Watch::new(params);
        let mut noise = Noise::new(7);
        for k in 0..(s * FPS) as u64 {
            let t = k as f64 / FPS;
            let n = 0.3 * noise.gaussian();
            if let Some(o) = w.take(&frame(k, Some(x(t) + n), 240.0 + n)) {
                return Some(o);
            }
        }
        None
    }

    fn tripped(o: Option<Outcome>) -> Trip {
        match o {
            Some(Outcome::Tripped(t)) => t,
            other => panic!("no trip: {other:?}"),
        }
    }

    #[test]
    fn a_healthy_step_response_with_noise_is_kept_after_the_window() {
        // A 16 px step (1 cm) at 0.4 s, settling with 8 % overshoot in
        // about 0.25 s (the paper's tuned loop), then a step back at 2 s.
        let step = |t: f64, at: f64| {
            if t < at {
                0.0
            } else {
                let u = t - at;
                16.0 * (1.0 - (-u / 0.03).exp() * (1.0 + 0.3 * (u * 60.0).sin()))
            }
        };
        let o = run(WatchParams::default(), 4.0, |t| {
            240.0 + step(t, 0.4) - step(t, 2.0)
        });
        match o {
            Some(Outcome::Healthy { from_s, to_s }) => {
                assert_eq!(from_s, 1000.0);
                assert!(to_s - from_s >= 3.0 && to_s - from_s < 3.0 + 1.5 / FPS);
            }
            other => panic!("a healthy response tripped: {other:?}"),
        }
        // Noise alone, at the centre, is healthy too.
        assert!(matches!(
            run(WatchParams::default(), 4.0, |_| 240.0),
            Some(Outcome::Healthy { .. })
        ));
    }

    #[test]
    fn a_growing_oscillation_trips_rms_growth() {
        // 0.5 px at 3 Hz, doubling every 0.5 s.
        // (The limit-cycle rule, which would see it too, is off here.)
        let params = WatchParams {
            peak_ratio: f64::INFINITY,
            ..WatchParams::default()
        };
        let t = tripped(run(params, 3.0, |t| {
            240.0 + 0.5 * (2f64).powf(t / 0.5) * (t * 3.0 * std::f64::consts::TAU).sin()
        }));
        assert_eq!(
            (t.rule, t.axis),
            (Rule::RmsGrowth, Some(Axis::Yaw)),
            "{t:?}"
        );
        assert!(t.value >= 1.0, "{t:?}");
        assert!(
            t.message.contains("yaw pixel error RMS grew"),
            "{}",
            t.message
        );
    }

    #[test]
    fn a_sustained_limit_cycle_trips_and_a_ringing_step_does_not() {
        // 3 px at 7 Hz, steady: no growth, one line.
        let t = tripped(run(WatchParams::default(), 3.0, |t| {
            240.0 + 3.0 * (t * 7.0 * std::f64::consts::TAU).sin()
        }));
        assert_eq!(t.rule, Rule::LimitCycle, "{t:?}");
        assert!(t.value >= 25.0 && t.message.contains("7.0"), "{t:?}");
        // The same line dying away within half a second: healthy.
        let o = run(WatchParams::default(), 4.0, |t| {
            240.0 + 3.0 * (-t / 0.15).exp() * (t * 7.0 * std::f64::consts::TAU).sin()
        });
        assert!(matches!(o, Some(Outcome::Healthy { .. })), "{o:?}");
    }

    #[test]
    fn an_amplifier_held_at_its_limit_trips_and_a_short_touch_does_not() {
        let amp = |k: u64, v_out: f64| {
            Sample::Amp(
                Axis::Pitch,
                HwAmp {
                    t_s: 1000.0 + k as f64 * 1e-3,
                    v_cmd: 0.0,
                    v_out,
                    current_a: 0.0,
                    omega_rad_s: 0.0,
                },
            )
        };
        let params = WatchParams::default().amp_limit_v(Some(10.0));
        let mut w = Watch::new(params);
        // 100 ms at the limit, then off it: fine.
        for k in 0..100 {
            assert_eq!(w.take(&amp(k, -10.0)), None);
        }
        assert_eq!(w.take(&amp(100, 3.0)), None);
        let mut trip = None;
        for k in 101..1000 {
            if let Some(o) = w.take(&amp(k, 9.9)) {
                trip = Some(o);
                break;
            }
        }
        let t = tripped(trip);
        assert_eq!((t.rule, t.axis), (Rule::AmpLimit, Some(Axis::Pitch)));
        // Tripped 0.2 s after it reached the limit again (at 101 ms).
        assert!((t.t_s - 1000.301).abs() < 1.5e-3, "{t:?}");
        // Without a known limit there is no such rule.
        let mut w = Watch::new(WatchParams::default());
        assert!((0..1000).all(|k| w.take(&amp(k, 1e6)).is_none()));
    }

    #[test]
    fn the_dot_lost_in_three_of_ten_frames_trips_and_rare_misses_do_not() {
        let mut w = Watch::new(WatchParams::default());
        // One miss in each ten frames, then none.
        for k in 0..60 {
            let x = (k % 10 != 3 || k >= 50).then_some(240.0);
            assert_eq!(w.take(&frame(k, x, 240.0)), None, "frame {k}");
        }
        // Then lost every other frame: the dot sweeps across an edge.
        assert_eq!(w.take(&frame(60, None, 0.0)), None);
        assert_eq!(w.take(&frame(61, Some(240.0), 240.0)), None);
        assert_eq!(w.take(&frame(62, None, 0.0)), None);
        assert_eq!(w.take(&frame(63, Some(240.0), 240.0)), None);
        let t = tripped(w.take(&frame(64, None, 0.0)));
        assert_eq!((t.rule, t.axis, t.value), (Rule::DotLost, None, 3.0));
        assert!(
            t.message.contains("3 of its last 10 frames"),
            "{}",
            t.message
        );
        // It answers once.
        assert_eq!(w.take(&frame(65, None, 0.0)), None);
    }

    #[test]
    fn an_aim_change_starts_the_error_history_again() {
        // Aim steps in the middle of each segment, each twice the last:
        // each segment's RMS doubles. Announced as aim changes they are no
        // oscillation; unannounced, they trip.
        let feed = |announce: bool| {
            let mut w = Watch::new(WatchParams::default());
            let mut noise = Noise::new(3);
            let mut level = 240.0;
            for k in 0..(3.5 * FPS) as u64 {
                let t = k as f64 / FPS;
                if k % 15 == 7 {
                    level += 2f64.powf((t / 0.5).floor());
                    if announce {
                        w.aim_changed();
                    }
                }
                if let Some(o) = w.take(&frame(k, Some(level + 0.3 * noise.gaussian()), 240.0)) {
                    return Some(o);
                }
            }
            None
        };
        let o = feed(true);
        assert!(matches!(o, Some(Outcome::Healthy { .. })), "{o:?}");
        assert_eq!(tripped(feed(false)).rule, Rule::RmsGrowth);
    }

    /// 30 fps frames of `x(t)` with the aim moved every `every_s` (announced,
    /// and the error stepping by 8 px each time), for up to `s` seconds.
    fn tracking(
        params: WatchParams,
        s: f64,
        every_s: f64,
        x: impl Fn(f64) -> f64,
    ) -> Option<Outcome> {
        let mut w = Watch::new(params);
        let mut noise = Noise::new(5);
        let mut next_aim = every_s;
        let mut level = 240.0;
        for k in 0..(s * FPS) as u64 {
            let t = k as f64 / FPS;
            if t >= next_aim {
                next_aim += every_s;
                level += 8.0;
                w.aim_changed();
            }
            let n = 0.3 * noise.gaussian();
            if let Some(o) = w.take(&frame(k, Some(level + x(t) + n), 240.0 + n)) {
                return Some(o);
            }
        }
        None
    }

    #[test]
    fn aim_points_every_third_of_a_second_leave_the_oscillation_rules_running() {
        // A growing oscillation (0.5 px at 3 Hz, doubling every 0.5 s)
        // while the aim moves every 0.33 s: the error's history is kept
        // across the aim changes, so the growth is seen.
        let params = WatchParams {
            peak_ratio: f64::INFINITY,
            ..WatchParams::default()
        };
        let t = tripped(tracking(params, 3.0, 0.33, |t| {
            0.5 * (2f64).powf(t / 0.5) * (t * 3.0 * std::f64::consts::TAU).sin()
        }));
        assert_eq!(t.rule, Rule::RmsGrowth, "{t:?}");
        // A sustained limit cycle while tracking trips too.
        let t = tripped(tracking(WatchParams::default(), 3.0, 0.4, |t| {
            3.0 * (t * 7.0 * std::f64::consts::TAU).sin()
        }));
        assert_eq!(t.rule, Rule::LimitCycle, "{t:?}");
        // And plain tracking, the steps settled, is healthy.
        let o = tracking(WatchParams::default(), 4.0, 0.33, |_| 0.0);
        assert!(matches!(o, Some(Outcome::Healthy { .. })), "{o:?}");
    }

    #[test]
    fn aim_points_too_frequent_to_judge_extend_the_window_then_say_so() {
        // A new aim point every frame: every frame is a step's transient,
        // nothing can be judged; the watch waits longer, then says it
        // could not judge (not "healthy").
        let params = WatchParams::default();
        let mut w = Watch::new(params);
        let mut out = None;
        for k in 0..(20.0 * FPS) as u64 {
            w.aim_changed();
            if let Some(o) = w.take(&frame(k, Some(240.0 + k as f64), 240.0)) {
                out = Some(o);
                break;
            }
        }
        match out {
            Some(Outcome::NotJudged { from_s, to_s }) => {
                let waited = to_s - from_s;
                assert!(
                    waited >= NOT_JUDGED_AFTER * params.window_s - 1.0 / FPS,
                    "{waited}"
                );
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_long_window_costs_the_same_at_its_end_as_at_its_start() {
        // An hour's window at 30 fps: the spectrum of each segment's close
        // covers at most the last few seconds, and the points kept stay
        // bounded, however long the watch has run.
        let mut w = Watch::new(WatchParams::default().window_s(3600.0));
        let mut noise = Noise::new(9);
        let mut early = 0;
        for k in 0..(600.0 * FPS) as u64 {
            let n = 0.3 * noise.gaussian();
            assert_eq!(w.take(&frame(k, Some(240.0 + n), 240.0 + n)), None);
            if k == (10.0 * FPS) as u64 {
                early = w.spectrum_work;
            }
        }
        assert!(early > 0);
        assert!(w.spectrum_work <= early, "{} > {early}", w.spectrum_work);
        assert!(w.spectrum_work <= MAX_SPECTRUM_POINTS * MAX_SPECTRUM_POINTS / 2);
        assert!(
            w.axes[0].points.len() <= MAX_SPECTRUM_POINTS + 64,
            "{}",
            w.axes[0].points.len()
        );
    }
}
