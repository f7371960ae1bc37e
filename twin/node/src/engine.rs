//! The real-time loop: owns the simulation, paces it against the clock,
//! applies commands between steps and hands states to the publisher. It
//! never waits on the network.
//!
//! A command is applied only when the loop takes it before its asker gives
//! up on it (see [`Ticket`]), and every answer carries the loop's whole
//! view ([`Snapshot`]), so that the command server shows what the loop
//! runs. A state that is not finite pauses the twin at its last finite one.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, SyncSender, TrySendError, channel};
use std::time::{Duration, Instant};

use laser_bus::excite::{AxisChoice, Inject};
use laser_bus::{AimPoint, MAX_STEP_ONCE, Mode, Refusal, RunAction, StateMsg};
use twin::sim::{Injection, Pacer, Sim, SimState, Timing};
use twin::{Axis, Config, Gains};

/// A clock the loop reads; tests drive their own.
pub(crate) trait Clock {
    /// Time since some fixed origin.
    fn now(&self) -> Duration;
}

/// The monotonic system clock.
pub(crate) struct SystemClock(Instant);

impl SystemClock {
    pub(crate) fn new() -> Self {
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

/// What the twin looks like, as the loop sees it: sent with every answer,
/// and whenever it changes by itself (a divergence), so that the command
/// server's view is the loop's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Snapshot {
    /// One more for each snapshot the loop makes: the newest one wins.
    pub revision: u64,
    pub mode: Mode,
    /// The simulation diverged; the twin shows its last finite state.
    pub diverged: bool,
    /// Simulated time, s.
    pub t_s: f64,
    pub step: u64,
    pub aim: AimPoint,
    /// The parameters in force, with the gains in use.
    pub config: Config,
    pub timing: Timing,
    /// The real rate of state messages, Hz.
    pub state_rate_hz: f64,
    /// The excitation running.
    pub excite: Option<ExciteRun>,
    /// How the last excitation ended (`None` while none has ended).
    pub excite_ended: Option<(u64, &'static str)>,
}

/// An excitation to run: the signal, where it goes in and its scale.
#[derive(Debug, Clone)]
pub(crate) struct ExcitePlan {
    pub excitation: twin::excite::Excitation,
    pub axes: AxisChoice,
    pub inject: Inject,
    /// V of command per cm of signal (`Inject::Command`); 1 otherwise.
    pub scale: f64,
}

/// An excitation as the loop runs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ExciteRun {
    /// One more for each excitation started, from 1.
    pub seq: u64,
    /// Twin time it started, s.
    pub start_s: f64,
    /// Twin time it ends, s.
    pub end_s: f64,
}

pub(crate) type Outcome = Result<Snapshot, Refusal>;

/// A command for the loop.
#[derive(Debug, Clone)]
pub(crate) enum Request {
    Gains(Axis, Gains),
    Aim(Option<f64>, Option<f64>),
    Step(Axis, f64),
    Run(RunAction, Option<u64>),
    Restart(Box<Config>),
    Base(twin::base::BaseParams),
    /// Start an excitation (one running is replaced), or end it.
    Excite(Option<Box<ExcitePlan>>),
}

const PENDING: u8 = 0;
const TAKEN: u8 = 1;
const ABANDONED: u8 = 2;

/// Who decides a command's fate: the loop takes it (and then applies it
/// and answers) or its asker abandons it first (and then the loop drops
/// it unapplied); never both.
#[derive(Debug, Clone, Default)]
pub(crate) struct Ticket(Arc<AtomicU8>);

impl Ticket {
    /// The loop's side: true when the asker still waits, and the command
    /// is to be applied.
    pub(crate) fn take(&self) -> bool {
        self.0
            .compare_exchange(PENDING, TAKEN, Ordering::AcqRel, Ordering::Acquire)
            .is_ok()
    }

    /// The asker's side: true when the loop had not taken the command (it
    /// never will); false when the loop is applying it.
    pub(crate) fn abandon(&self) -> bool {
        self.0
            .compare_exchange(PENDING, ABANDONED, Ordering::AcqRel, Ordering::Acquire)
            .is_ok()
    }
}

/// A command with its ticket and where to send its outcome.
#[derive(Debug)]
pub(crate) struct Control {
    pub request: Request,
    pub ticket: Ticket,
    pub reply: Sender<Outcome>,
}

impl Control {
    /// A control for `request`, with the asker's copy of its ticket and the
    /// receiver of its outcome.
    pub(crate) fn new(request: Request) -> (Self, Ticket, Receiver<Outcome>) {
        let (reply, answer) = channel();
        let ticket = Ticket::default();
        let control = Self {
            request,
            ticket: ticket.clone(),
            reply,
        };
        (control, ticket, answer)
    }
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

    /// The `q` percentile (0 to 1, the wake-up at [`twin::stats::rank`]),
    /// us; `None` before any wake-up.
    pub fn percentile_us(&self, q: f64) -> Option<f64> {
        let rank = twin::stats::rank(usize::try_from(self.count).ok()?, q)? as u64;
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

/// Plant steps between two state messages: the fewest that keep the rate
/// at most `state_rate_hz`.
fn publish_every(state_rate_hz: f64, plant_dt_s: f64) -> u64 {
    let ratio = 1.0 / (state_rate_hz * plant_dt_s);
    // The allowance keeps a whole ratio (10 kHz / 500 Hz) from needing one
    // more step.
    ((ratio * (1.0 - 1e-9)).ceil() as u64).max(1)
}

pub(crate) struct Engine {
    sim: Sim,
    pacer: Pacer,
    mode: Mode,
    /// The state rate asked for, Hz.
    state_rate_hz: f64,
    /// Plant steps between state messages.
    publish_every: u64,
    seq: u64,
    out: SyncSender<StateMsg>,
    /// Where the loop says that it changed by itself.
    events: Option<Sender<Snapshot>>,
    revision: u64,
    /// The newest state with every number finite: what a diverged twin
    /// shows.
    last_finite: SimState,
    diverged: bool,
    pub counters: Counters,
    /// An IMU on the platform (`hw/imu`), for a live base.
    imu: Option<Receiver<laser_bus::hw::HwImu>>,
    last_imu: Option<laser_bus::hw::HwImu>,
    /// The excitation running.
    excite: Option<(ExcitePlan, ExciteRun)>,
    excite_seq: u64,
    excite_ended: Option<(u64, &'static str)>,
}

impl Engine {
    pub(crate) fn new(
        sim: Sim,
        state_rate_hz: f64,
        mode: Mode,
        now: Duration,
        out: SyncSender<StateMsg>,
    ) -> Self {
        let dt = sim.timing().plant_dt_s;
        let pacer = Pacer::new(dt, now, sim.state().step);
        Self {
            publish_every: publish_every(state_rate_hz, dt),
            last_finite: sim.state(),
            sim,
            pacer,
            mode,
            state_rate_hz,
            seq: 0,
            out,
            events: None,
            revision: 0,
            diverged: false,
            counters: Counters::default(),
            imu: None,
            last_imu: None,
            excite: None,
            excite_seq: 0,
            excite_ended: None,
        }
    }

    /// Says on `events` when the twin changes by itself.
    #[must_use]
    pub(crate) fn with_events(mut self, events: Sender<Snapshot>) -> Self {
        self.events = Some(events);
        self
    }

    /// Takes the base's rates from an IMU's samples (`[base] profile =
    /// "imu"`).
    pub(crate) fn with_imu(mut self, imu: Receiver<laser_bus::hw::HwImu>) -> Self {
        self.imu = Some(imu);
        self
    }

    /// The newest IMU sample to the simulation: its rates, and their
    /// derivative from the sample before (on the IMU's own clock).
    fn take_imu(&mut self) {
        let Some(rx) = &self.imu else { return };
        let Some(newest) = rx.try_iter().last() else {
            return;
        };
        let w = [newest.p_rad_s, newest.q_rad_s, newest.r_rad_s];
        let dw = match self.last_imu {
            Some(prev) if newest.t_s > prev.t_s => {
                let dt = newest.t_s - prev.t_s;
                [
                    (w[0] - prev.p_rad_s) / dt,
                    (w[1] - prev.q_rad_s) / dt,
                    (w[2] - prev.r_rad_s) / dt,
                ]
            }
            _ => [0.0; 3],
        };
        self.last_imu = Some(newest);
        let _ = self.sim.set_live_base(twin::base::BaseRates { w, dw });
    }

    fn step(&self) -> u64 {
        self.sim.state().step
    }

    /// The real state rate, Hz.
    fn real_state_rate_hz(&self) -> f64 {
        1.0 / (self.publish_every as f64 * self.sim.timing().plant_dt_s)
    }

    fn publish(&mut self) {
        if !self.diverged {
            let state = self.sim.state();
            if StateMsg::new(0, self.mode, &state).is_finite() {
                self.last_finite = state;
            } else {
                self.diverge();
            }
        }
        let mut msg = StateMsg::new(self.seq, self.mode, &self.last_finite);
        msg.diverged = self.diverged;
        self.seq += 1;
        match self.out.try_send(msg) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => self.counters.dropped += 1,
            // The publisher has stopped: so are we, shortly.
            Err(TrySendError::Disconnected(_)) => {}
        }
    }

    /// The simulation gave a number that is not finite: pause at the last
    /// finite state and say so.
    fn diverge(&mut self) {
        self.diverged = true;
        self.mode = Mode::Paused;
        let snapshot = self.snapshot();
        if let Some(events) = &self.events {
            // A server that has stopped has nothing to update.
            let _ = events.send(snapshot);
        }
    }

    /// The excitation's value for the step to come on the axes it drives;
    /// at its end, the axes are let go and the server is told.
    fn excite(&mut self) {
        let Some((plan, run)) = &self.excite else {
            return;
        };
        let t = self.sim.time_s();
        if t >= run.end_s {
            let seq = run.seq;
            self.end_excite("finished");
            self.excite_ended = Some((seq, "finished"));
            let snapshot = self.snapshot();
            if let Some(events) = &self.events {
                let _ = events.send(snapshot);
            }
            return;
        }
        let x = plan.excitation.value(t - run.start_s);
        let injection = match plan.inject {
            Inject::Aim => Injection::Aim(x),
            Inject::Command => Injection::Command(x * plan.scale),
        };
        for axis in plan.axes.axes() {
            // Checked when it started: a finite signal on a sampled
            // controller.
            let _ = self.sim.set_injection(axis, injection);
        }
    }

    /// Lets the axes go: no excitation from now on.
    fn end_excite(&mut self, why: &'static str) {
        if let Some((_, run)) = self.excite.take() {
            self.excite_ended = Some((run.seq, why));
            for axis in Axis::ALL {
                let _ = self.sim.set_injection(axis, Injection::None);
            }
        }
    }

    /// Starts an excitation now (ending one that runs), after checking
    /// that the twin takes its first value.
    fn start_excite(&mut self, plan: ExcitePlan) -> Result<(), Refusal> {
        self.refuse_if_diverged("an excitation")?;
        let probe = match plan.inject {
            Inject::Aim => Injection::Aim(0.0),
            Inject::Command => Injection::Command(plan.scale),
        };
        self.sim.clone().set_injection(Axis::Yaw, probe)?;
        self.end_excite("stopped");
        self.excite_seq += 1;
        let start_s = self.sim.time_s();
        let run = ExciteRun {
            seq: self.excite_seq,
            start_s,
            end_s: start_s + plan.excitation.duration_s(),
        };
        self.excite = Some((plan, run));
        Ok(())
    }

    /// One plant step, and a state message when one is due.
    fn tick(&mut self) {
        self.excite();
        self.sim.step();
        if self.step().is_multiple_of(self.publish_every) {
            self.publish();
        }
    }

    /// Brings simulated time up to the clock.
    pub(crate) fn advance(&mut self, now: Duration) {
        self.take_imu();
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
            // Diverged.
            if self.mode == Mode::Paused {
                break;
            }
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

    /// How long until the next state message is due, at most 100 ms (so
    /// that a slow plant rate still lets the loop see `stop`).
    pub(crate) fn wait(&self, now: Duration) -> Duration {
        let most = Duration::from_millis(100);
        self.next_due()
            .map_or(most, |due| due.saturating_sub(now).min(most))
    }

    /// The twin as the loop sees it now (with the last revision made).
    pub(crate) fn view(&self) -> Snapshot {
        let (t_s, step, aim) = if self.diverged {
            let s = &self.last_finite;
            (s.t_s, s.step, (s.yaw.aim_cm, s.pitch.aim_cm))
        } else {
            let aim = (self.sim.aim_cm(Axis::Yaw), self.sim.aim_cm(Axis::Pitch));
            (self.sim.time_s(), self.sim.state().step, aim)
        };
        Snapshot {
            revision: self.revision,
            mode: self.mode,
            diverged: self.diverged,
            t_s,
            step,
            aim: AimPoint {
                x_cm: aim.0,
                y_cm: aim.1,
            },
            config: *self.sim.config(),
            timing: *self.sim.timing(),
            state_rate_hz: self.real_state_rate_hz(),
            excite: self.excite.as_ref().map(|(_, run)| *run),
            excite_ended: self.excite_ended,
        }
    }

    /// A new revision of the view.
    fn snapshot(&mut self) -> Snapshot {
        self.revision += 1;
        self.view()
    }

    /// Applies a command at the present step and answers what it did;
    /// drops it unapplied when its asker has given up on it.
    pub(crate) fn apply(&mut self, control: Control, now: Duration) {
        let Control {
            request,
            ticket,
            reply,
        } = control;
        if !ticket.take() {
            return;
        }
        let outcome = self.carry_out(request, now);
        // A paused twin shows what a command did at once; a running one
        // shows it in its next message.
        if outcome.is_ok() && self.mode == Mode::Paused {
            self.publish();
        }
        let outcome = outcome.map(|()| self.snapshot());
        // The asker waits for a command the loop took; if it is gone, so
        // is the twin.
        let _ = reply.send(outcome);
    }

    fn carry_out(&mut self, request: Request, now: Duration) -> Result<(), Refusal> {
        match request {
            Request::Gains(axis, gains) => Ok(self.sim.set_gains(axis, gains)?),
            Request::Aim(x, y) => {
                self.refuse_if_diverged("an aim point")?;
                self.aim(x, y)
            }
            Request::Step(axis, step_cm) => {
                self.refuse_if_diverged("a step")?;
                let aim = self.sim.aim_cm(axis) + step_cm;
                let (x, y) = match axis {
                    Axis::Yaw => (Some(aim), None),
                    Axis::Pitch => (None, Some(aim)),
                };
                self.aim(x, y)
            }
            Request::Run(action, steps) => self.run(action, steps, now),
            Request::Restart(config) => {
                self.sim.restart_with(&config)?;
                self.end_excite("parameters");
                self.restarted(now);
                Ok(())
            }
            Request::Base(params) => Ok(self.sim.set_base_params(params)?),
            Request::Excite(Some(plan)) => self.start_excite(*plan),
            Request::Excite(None) => {
                self.end_excite("stopped");
                Ok(())
            }
        }
    }

    /// After a reset or new parameters: no divergence, and the pacing and
    /// the state messages on the (possibly new) plant step from now.
    fn restarted(&mut self, now: Duration) {
        self.diverged = false;
        self.last_finite = self.sim.state();
        let dt = self.sim.timing().plant_dt_s;
        self.publish_every = publish_every(self.state_rate_hz, dt);
        self.pacer = Pacer::new(dt, now, self.step());
    }

    fn refuse_if_diverged(&self, what: &'static str) -> Result<(), Refusal> {
        if self.diverged {
            return Err(Refusal::Diverged {
                t_s: self.last_finite.t_s,
                what,
            });
        }
        Ok(())
    }

    /// Moves the aim point: both coordinates are checked before either
    /// changes.
    fn aim(&mut self, x_cm: Option<f64>, y_cm: Option<f64>) -> Result<(), Refusal> {
        let mut trial = self.sim.clone();
        for (axis, v) in [(Axis::Yaw, x_cm), (Axis::Pitch, y_cm)] {
            if let Some(v) = v {
                trial.set_aim(axis, v)?;
            }
        }
        for (axis, v) in [(Axis::Yaw, x_cm), (Axis::Pitch, y_cm)] {
            if let Some(v) = v {
                self.sim.set_aim(axis, v)?;
            }
        }
        Ok(())
    }

    fn run(&mut self, action: RunAction, steps: Option<u64>, now: Duration) -> Result<(), Refusal> {
        match action {
            RunAction::Pause => self.mode = Mode::Paused,
            RunAction::Resume => {
                self.refuse_if_diverged("resuming")?;
                if self.mode == Mode::Paused {
                    self.mode = Mode::Running;
                    self.pacer.rebase(now, self.step());
                }
            }
            RunAction::Reset => {
                self.end_excite("reset");
                self.sim.reset();
                self.restarted(now);
            }
            RunAction::StepOnce => {
                let n = steps.unwrap_or(1);
                let most = self.most_steps_at_once();
                if !(1..=most).contains(&n) {
                    return Err(self.steps_refusal(n, most));
                }
                self.refuse_if_diverged("stepping")?;
                self.mode = Mode::Paused;
                for _ in 0..n {
                    self.tick();
                    if self.diverged {
                        break;
                    }
                }
            }
        }
        Ok(())
    }

    /// Most plant steps one `step_once` may take with these parameters:
    /// [`MAX_STEP_ONCE`] sub-steps.
    fn most_steps_at_once(&self) -> u64 {
        (MAX_STEP_ONCE / u64::from(self.sim.substeps().max(1))).max(1)
    }

    fn steps_refusal(&self, n: u64, most: u64) -> Refusal {
        let substeps = self.sim.substeps();
        let message = if substeps <= 1 {
            format!(
                "steps = {n}: must be 1 to {most} (the plant steps the loop surely does \
                 within 50 ms)"
            )
        } else {
            format!(
                "steps = {n}: must be 1 to {most} with these parameters (the loop surely \
                 does {MAX_STEP_ONCE} sub-steps within 50 ms, and a limited amplifier cuts \
                 each plant step into {substeps})"
            )
        };
        Refusal::OutOfRange {
            field: "steps",
            message,
        }
    }

    /// Runs until `stop` is set or the command channel closes.
    pub(crate) fn run_loop(
        &mut self,
        clock: &impl Clock,
        commands: &Receiver<Control>,
        stop: &AtomicBool,
    ) {
        // Simulated time starts with the loop.
        self.pacer.rebase(clock.now(), self.step());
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
    }
}

#[cfg(test)]
mod tests;
