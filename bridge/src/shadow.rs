//! Shadow mode: the camera's dot against the twin's own, compared at the
//! frame's capture time on the twin's clock. The two clocks are aligned
//! by when their messages arrive: each clock's offset to the bridge's is
//! the smallest (arrival minus its time) seen lately, the message with the
//! least latency. The hardware's is measured on its amplifier samples,
//! which are sent as they are taken (camera frames come a frame late;
//! they are used only by a source without amplifiers, whose camera
//! latency then stays in the residual). Time is passed in.

use std::collections::VecDeque;
use std::time::Duration;

use laser_bus::hw::{AxisResidual, BridgeMode, HwCamera, Residual};

/// How much of the twin's dot is kept, s of its time.
const HISTORY_S: f64 = 2.0;

/// Most points of the twin's dot kept, whatever their times.
const HISTORY_MAX: usize = 4096;

/// A capture time before the oldest kept point by more than this has no
/// twin dot to compare with, s.
const EDGE_S: f64 = 0.05;

/// The clock offsets are the smallest over one to two windows of this,
/// so that they follow drift.
const WINDOW: Duration = Duration::from_secs(5);

/// The offset of a clock to the bridge's: the smallest arrival time minus
/// the message's time, over the last one to two [`WINDOW`]s.
#[derive(Debug, Clone, Copy, Default)]
struct ClockOffset {
    current: Option<f64>,
    previous: Option<f64>,
    since: Duration,
}

impl ClockOffset {
    fn see(&mut self, now: Duration, t_s: f64) {
        if now.saturating_sub(self.since) >= WINDOW {
            self.previous = self.current;
            self.current = None;
            self.since = now;
        }
        let off = now.as_secs_f64() - t_s;
        self.current = Some(self.current.map_or(off, |c| c.min(off)));
    }

    fn offset_s(&self) -> Option<f64> {
        match (self.current, self.previous) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }
}

/// The twin's dot over its last seconds, and the clocks of the sources
/// whose camera frames are compared with it.
#[derive(Debug, Clone)]
pub struct Shadow {
    stale: Duration,
    /// (the twin's time, s; its dot x, y, px).
    track: VecDeque<(f64, Option<f64>, Option<f64>)>,
    /// When the twin's newest state arrived.
    last_state: Option<Duration>,
    twin: ClockOffset,
    /// Per source: its clock, and whether it was measured on amplifier
    /// samples.
    hardware: Vec<(ClockOffset, bool)>,
}

impl Shadow {
    /// Comparisons for `sources` inputs; the twin's dot expires `stale`
    /// after its last state.
    #[must_use]
    pub fn new(sources: usize, stale: Duration) -> Self {
        Self {
            stale,
            track: VecDeque::new(),
            last_state: None,
            twin: ClockOffset::default(),
            hardware: vec![(ClockOffset::default(), false); sources],
        }
    }

    /// A state of the twin, arrived at `now`: its time, s, and its dot, px.
    /// A time that goes back (another twin, or one restarted) starts the
    /// history again.
    pub fn twin_state(&mut self, now: Duration, t_s: f64, x_px: Option<f64>, y_px: Option<f64>) {
        if !t_s.is_finite() {
            return;
        }
        let newest = self.track.back().map(|b| b.0);
        if newest.is_some_and(|n| t_s < n) {
            self.track.clear();
            self.twin = ClockOffset::default();
        }
        self.last_state = Some(now);
        self.twin.see(now, t_s);
        if newest.is_none_or(|n| t_s > n) || self.track.is_empty() {
            self.track.push_back((t_s, x_px, y_px));
        }
        while self.track.len() > HISTORY_MAX
            || self.track.front().is_some_and(|f| f.0 < t_s - HISTORY_S)
        {
            self.track.pop_front();
        }
    }

    /// Whether the twin's dot is fresh at `now` (a state within the stale
    /// time).
    #[must_use]
    pub fn twin_live(&self, now: Duration) -> bool {
        self.last_state
            .is_some_and(|t| now.saturating_sub(t) <= self.stale)
    }

    /// Source `source`'s clock restarted: its offset is measured again.
    pub fn restart_source(&mut self, source: usize) {
        if let Some(c) = self.hardware.get_mut(source) {
            *c = (ClockOffset::default(), false);
        }
    }

    /// An amplifier sample of `source` at hardware time `t_s`, arrived at
    /// `now`: it measures the source's clock.
    pub fn amp(&mut self, source: usize, now: Duration, t_s: f64) {
        if let Some((clock, from_amps)) = self.hardware.get_mut(source) {
            if !*from_amps {
                *clock = ClockOffset::default();
                *from_amps = true;
            }
            clock.see(now, t_s);
        }
    }

    /// The twin's time of hardware time `t_s` of `source`, s.
    fn twin_time(&self, source: usize, t_s: f64) -> Option<f64> {
        let hw = self.hardware.get(source)?.0.offset_s()?;
        Some(t_s + hw - self.twin.offset_s()?)
    }

    /// The twin's dot at its time `t_s`: linear between kept points, its
    /// newest dot after them (a state not yet arrived, or a paused twin),
    /// none before them.
    fn dot_at(&self, t_s: f64) -> (Option<f64>, Option<f64>) {
        let i = self.track.partition_point(|p| p.0 < t_s);
        match (
            i.checked_sub(1).and_then(|j| self.track.get(j)),
            self.track.get(i),
        ) {
            (Some(a), Some(b)) if b.0 > a.0 => crate::follow::between(a, b, t_s),
            (Some(a), _) => (a.1, a.2),
            (None, Some(b)) if b.0 - t_s <= EDGE_S => (b.1, b.2),
            _ => (None, None),
        }
    }

    /// A camera frame of `source`, arrived at `now`, against the twin's
    /// dot at its capture time; no prediction when the twin's dot has
    /// expired or does not reach back that far.
    pub fn camera(&mut self, source: usize, now: Duration, c: &HwCamera) -> Residual {
        if let Some((clock, false)) = self.hardware.get_mut(source) {
            clock.see(now, c.t_s);
        }
        let (x, y) = match self.twin_time(source, c.t_s) {
            Some(t) if self.twin_live(now) => self.dot_at(t),
            _ => (None, None),
        };
        let axis = |m: Option<f64>, p: Option<f64>| AxisResidual {
            px_measured: m,
            px_predicted: p,
            px_residual: m.zip(p).map(|(m, p)| m - p),
            ..Default::default()
        };
        Residual {
            t_s: c.t_s,
            mode: BridgeMode::Shadow,
            yaw: axis(c.x_px, x),
            pitch: axis(c.y_px, y),
        }
    }
}
