//! The real-time loop: owns the simulation, paces it against the clock,
//! applies commands between steps and hands states to the publisher. It
//! never waits on the network.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, SyncSender, TrySendError};
use std::time::{Duration, Instant};

use crate::bus::{AimPoint, MAX_STEP_ONCE, Mode, RunAction, StateMsg};
use crate::sim::{Pacer, Sim};
use crate::{Axis, Config, Gains};

/// A clock the loop reads; tests drive their own.
pub trait Clock {
    /// Time since some fixed origin.
    fn now(&self) -> Duration;
}

/// The monotonic system clock.
pub struct SystemClock(Instant);

impl SystemClock {
    pub fn new() -> Self {
        Self(Instant::now())
    }
}

impl Clock for SystemClock {
    fn now(&self) -> Duration {
        self.0.elapsed()
    }
}

/// How far behind the clock the loop may fall before it gives up catching
/// up (after the process was stopped or starved) and restarts from now.
const MAX_LAG: Duration = Duration::from_millis(500);

/// What the twin looks like after a command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Snapshot {
    pub mode: Mode,
    pub t_s: f64,
    pub step: u64,
    pub aim: AimPoint,
}

pub type Outcome = Result<Snapshot, String>;

/// A command for the loop, with where to send its outcome.
#[derive(Debug)]
pub enum Control {
    Gains(Axis, Gains, Sender<Outcome>),
    Aim(Option<f64>, Option<f64>, Sender<Outcome>),
    Step(Axis, f64, Sender<Outcome>),
    Run(RunAction, Option<u64>, Sender<Outcome>),
    Restart(Box<Config>, Sender<Outcome>),
}

/// Counters the loop keeps about itself.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Counters {
    /// State messages not handed over because the publisher was behind.
    pub dropped: u64,
    /// Times the loop fell more than `MAX_LAG` behind and skipped ahead.
    pub slips: u64,
    /// How late the loop woke for each state message it slept for.
    pub lateness: Lateness,
}

/// Wake-up lateness, in 1 us bins up to 10 ms (later ones in the last).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Lateness {
    bins: Vec<u32>,
    count: u64,
}

impl Default for Lateness {
    fn default() -> Self {
        Self {
            bins: vec![0; 10_001],
            count: 0,
        }
    }
}

impl Lateness {
    /// Counts one wake-up `late` after it was due.
    pub fn record(&mut self, late: Duration) {
        let us = usize::try_from(late.as_micros()).unwrap_or(usize::MAX);
        let last = self.bins.len() - 1;
        self.bins[us.min(last)] += 1;
        self.count += 1;
    }

    /// Wake-ups counted.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// The `q` quantile (0 to 1), us; `None` before any wake-up.
    pub fn quantile_us(&self, q: f64) -> Option<f64> {
        if self.count == 0 {
            return None;
        }
        let rank = ((self.count - 1) as f64 * q.clamp(0.0, 1.0)).round() as u64;
        let mut seen = 0u64;
        for (us, n) in self.bins.iter().enumerate() {
            seen += u64::from(*n);
            if seen > rank {
                return Some(us as f64);
            }
        }
        Some((self.bins.len() - 1) as f64)
    }
}

pub struct Engine {
    sim: Sim,
    pacer: Pacer,
    mode: Mode,
    /// Plant steps between state messages.
    publish_every: u64,
    seq: u64,
    out: SyncSender<StateMsg>,
    pub counters: Counters,
}

impl Engine {
    pub fn new(
        sim: Sim,
        state_rate_hz: f64,
        mode: Mode,
        now: Duration,
        out: SyncSender<StateMsg>,
    ) -> Self {
        let dt = sim.timing().plant_dt_s;
        let publish_every = ((1.0 / (state_rate_hz * dt)).round() as u64).max(1);
        let pacer = Pacer::new(dt, now, sim.state().step);
        Self {
            sim,
            pacer,
            mode,
            publish_every,
            seq: 0,
            out,
            counters: Counters::default(),
        }
    }

    fn step(&self) -> u64 {
        self.sim.state().step
    }

    fn publish(&mut self) {
        let msg = StateMsg::new(self.seq, self.mode, &self.sim.state());
        self.seq += 1;
        match self.out.try_send(msg) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => self.counters.dropped += 1,
            // The publisher has stopped: so are we, shortly.
            Err(TrySendError::Disconnected(_)) => {}
        }
    }

    /// One plant step, and a state message when one is due.
    fn tick(&mut self) {
        self.sim.step();
        if self.step().is_multiple_of(self.publish_every) {
            self.publish();
        }
    }

    /// Brings simulated time up to the clock.
    pub fn advance(&mut self, now: Duration) {
        if self.mode == Mode::Paused {
            return;
        }
        let step = self.step();
        if self.pacer.lag_s(now, step) > MAX_LAG.as_secs_f64() {
            self.counters.slips += 1;
            self.pacer.rebase(now, step);
            return;
        }
        for _ in step..self.pacer.target_step(now) {
            self.tick();
        }
    }

    /// When the next state message is due (`None` while paused).
    fn next_due(&self) -> Option<Duration> {
        if self.mode == Mode::Paused {
            return None;
        }
        let next = (self.step() / self.publish_every + 1) * self.publish_every;
        Some(self.pacer.due_at(next))
    }

    /// How long until the next state message is due (while running).
    pub fn wait(&self, now: Duration) -> Duration {
        self.next_due()
            .map_or(Duration::from_millis(100), |due| due.saturating_sub(now))
    }

    fn snapshot(&self) -> Snapshot {
        let s = self.sim.state();
        Snapshot {
            mode: self.mode,
            t_s: s.t_s,
            step: s.step,
            aim: AimPoint {
                x_cm: s.yaw.aim_cm,
                y_cm: s.pitch.aim_cm,
            },
        }
    }

    /// Applies a command at the present step and returns what it did.
    pub fn apply(&mut self, control: Control, now: Duration) {
        let (outcome, reply) = match control {
            Control::Gains(axis, gains, reply) => (
                self.sim.set_gains(axis, gains).map_err(|e| e.to_string()),
                reply,
            ),
            Control::Aim(x, y, reply) => (self.aim(x, y), reply),
            Control::Step(axis, step_cm, reply) => {
                let aim = self.sim.aim_cm(axis) + step_cm;
                let (x, y) = match axis {
                    Axis::Yaw => (Some(aim), None),
                    Axis::Pitch => (None, Some(aim)),
                };
                (self.aim(x, y), reply)
            }
            Control::Run(action, steps, reply) => (self.run(action, steps, now), reply),
            Control::Restart(config, reply) => (
                self.sim.restart_with(&config).map_err(|e| e.to_string()),
                reply,
            ),
        };
        // A paused twin shows what a command did at once; a running one
        // shows it in its next message.
        if outcome.is_ok() && self.mode == Mode::Paused {
            self.publish();
        }
        // The asker may have given up waiting; nothing to do then.
        let _ = reply.send(outcome.map(|()| self.snapshot()));
    }

    /// Moves the aim point: both coordinates are checked before either
    /// changes.
    fn aim(&mut self, x_cm: Option<f64>, y_cm: Option<f64>) -> Result<(), String> {
        let mut trial = self.sim.clone();
        for (axis, v) in [(Axis::Yaw, x_cm), (Axis::Pitch, y_cm)] {
            if let Some(v) = v {
                trial.set_aim(axis, v).map_err(|e| e.to_string())?;
            }
        }
        for (axis, v) in [(Axis::Yaw, x_cm), (Axis::Pitch, y_cm)] {
            if let Some(v) = v {
                self.sim.set_aim(axis, v).map_err(|e| e.to_string())?;
            }
        }
        Ok(())
    }

    fn run(&mut self, action: RunAction, steps: Option<u64>, now: Duration) -> Result<(), String> {
        match action {
            RunAction::Pause => self.mode = Mode::Paused,
            RunAction::Resume => {
                if self.mode == Mode::Paused {
                    self.mode = Mode::Running;
                    self.pacer.rebase(now, self.step());
                }
            }
            RunAction::Reset => {
                self.sim.reset();
                self.pacer.rebase(now, self.step());
            }
            RunAction::StepOnce => {
                let n = steps.unwrap_or(1);
                if !(1..=MAX_STEP_ONCE).contains(&n) {
                    return Err(format!("steps = {n}: must be 1 to {MAX_STEP_ONCE}"));
                }
                self.mode = Mode::Paused;
                for _ in 0..n {
                    self.tick();
                }
            }
        }
        Ok(())
    }

    /// Runs until `stop` is set or the command channel closes.
    pub fn run_loop(
        mut self,
        clock: &impl Clock,
        commands: &Receiver<Control>,
        stop: &AtomicBool,
    ) -> Counters {
        while !stop.load(Ordering::Relaxed) {
            self.advance(clock.now());
            let now = clock.now();
            let due = self.next_due().filter(|due| *due > now);
            match commands.recv_timeout(self.wait(now)) {
                Ok(c) => {
                    let now = clock.now();
                    self.advance(now);
                    self.apply(c, now);
                    while let Ok(c) = commands.try_recv() {
                        self.apply(c, clock.now());
                    }
                }
                Err(RecvTimeoutError::Timeout) => {
                    if let Some(due) = due {
                        self.counters
                            .lateness
                            .record(clock.now().saturating_sub(due));
                    }
                }
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        self.counters
    }
}

#[cfg(test)]
mod tests {
    use std::sync::mpsc::{channel, sync_channel};

    use super::*;

    fn engine(rate_hz: f64, capacity: usize) -> (Engine, Receiver<StateMsg>) {
        let config = Config::from_toml(crate::params::PAPER_TOML, "paper").expect("paper");
        let sim = Sim::new(&config).expect("sim");
        let (tx, rx) = sync_channel(capacity);
        (
            Engine::new(sim, rate_hz, Mode::Running, Duration::ZERO, tx),
            rx,
        )
    }

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn states_are_published_on_the_sim_time_grid_without_gaps() {
        let (mut e, rx) = engine(200.0, 1000);
        for t in (0..1000).step_by(3).chain([1000]) {
            e.advance(ms(t));
        }
        let msgs: Vec<StateMsg> = rx.try_iter().collect();
        assert_eq!(msgs.len(), 200, "one second at 200 Hz");
        for (i, m) in msgs.iter().enumerate() {
            assert_eq!(m.seq, i as u64);
            assert!((m.t_s - 0.005 * (i + 1) as f64).abs() < 1e-9, "{}", m.t_s);
        }
    }

    #[test]
    fn pause_stops_the_clock_and_step_once_advances_by_hand() {
        let (mut e, rx) = engine(1000.0, 1000);
        e.advance(ms(10));
        let (tx, answers) = channel();
        e.apply(Control::Run(RunAction::Pause, None, tx.clone()), ms(10));
        e.advance(ms(500));
        let paused = answers.recv().expect("reply").expect("ok");
        assert_eq!((paused.mode, paused.step), (Mode::Paused, 100));
        assert_eq!(e.step(), 100, "no steps while paused");
        e.apply(
            Control::Run(RunAction::StepOnce, Some(25), tx.clone()),
            ms(600),
        );
        assert_eq!(answers.recv().expect("reply").expect("ok").step, 125);
        e.apply(Control::Run(RunAction::Resume, None, tx.clone()), ms(700));
        assert_eq!(
            answers.recv().expect("reply").expect("ok").mode,
            Mode::Running
        );
        e.advance(ms(701));
        assert_eq!(e.step(), 135, "resumes from where it was, in real time");
        e.apply(Control::Run(RunAction::StepOnce, Some(0), tx), ms(702));
        assert!(answers.recv().expect("reply").is_err());
        let seqs: Vec<u64> = rx.try_iter().map(|m| m.seq).collect();
        assert_eq!(seqs, (0..seqs.len() as u64).collect::<Vec<_>>());
    }

    #[test]
    fn an_aim_point_off_the_screen_changes_nothing() {
        let (mut e, _rx) = engine(200.0, 1000);
        let (tx, answers) = channel();
        e.apply(Control::Aim(Some(20.0), Some(-1.0), tx.clone()), ms(0));
        let err = answers.recv().expect("reply").expect_err("off screen");
        assert!(err.contains("pitch.aim_cm"), "{err}");
        assert_eq!(e.sim.aim_cm(Axis::Yaw), e.sim.config().screen.centre_cm());
        e.apply(Control::Step(Axis::Yaw, 1.0, tx), ms(0));
        let s = answers.recv().expect("reply").expect("ok");
        assert!((s.aim.x_cm - (e.sim.config().screen.centre_cm() + 1.0)).abs() < 1e-12);
    }

    #[test]
    fn a_stalled_loop_skips_ahead_instead_of_racing() {
        let (mut e, _rx) = engine(200.0, 1000);
        e.advance(ms(10));
        e.advance(ms(5000));
        assert_eq!(e.counters.slips, 1);
        assert_eq!(e.step(), 100, "no burst of 49 900 steps");
        e.advance(ms(5001));
        assert_eq!(e.step(), 110);
    }

    #[test]
    fn a_publisher_that_falls_behind_is_counted_not_waited_for() {
        let (mut e, rx) = engine(1000.0, 10);
        e.advance(ms(50));
        assert_eq!(rx.try_iter().count(), 10);
        assert_eq!(e.counters.dropped, 40);
    }
}
