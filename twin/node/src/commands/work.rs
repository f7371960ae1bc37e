//! Work a reply waits for, done off the command thread: the analyses of a
//! change (gains, parameters, a base profile, with the guard's check) and
//! the tuner. The command server hands each job to a worker thread
//! (a change's analyses and the tuner each have their own, so that a full
//! tuning queue never keeps a change out) and serves the other commands
//! meanwhile (an aim point, a pause, the lock); the job's reply goes out
//! when it is done.
//! While a change is being analysed, another change is refused as busy:
//! each is analysed on the parameters it will be applied to.

use std::sync::mpsc::{Receiver, Sender, SyncSender, TrySendError, channel, sync_channel};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread;

use laser_bus::{Command, Refusal};
use twin::guard::{self, Target};
use twin::sim::Timing;
use twin::tune::{Request as TuneRequest, Tuned};
use twin::{Analysis, Axis, Config, Gains, PlantParams};

/// Tuning requests that may wait for the tuner; one more is refused as
/// busy.
pub(crate) const QUEUE: usize = 4;

/// Work a reply waits for.
#[derive(Debug, Clone)]
pub(crate) enum Job {
    /// The analyses of `axes` with `config`, after the guard's check of
    /// the change `guard` names (axis, from, to; when the guard covers the
    /// twin).
    Analyze {
        config: Box<Config>,
        timing: Timing,
        axes: Vec<Axis>,
        guard: Option<(Axis, Gains, Gains)>,
    },
    /// Gains from the tuner.
    Tune {
        axis: Axis,
        plant: PlantParams,
        request: TuneRequest,
    },
}

/// A job's result.
#[derive(Debug)]
pub(crate) enum Done {
    /// The analyses, in the order asked.
    Analyzed(Result<Vec<(Axis, Analysis)>, Refusal>),
    /// The tuner's answer.
    Tuned(Box<Result<Tuned, Refusal>>),
}

impl Job {
    /// Does the work (on whichever thread calls it).
    pub(crate) fn run(self) -> Done {
        match self {
            Job::Analyze {
                config,
                timing,
                axes,
                guard,
            } => Done::Analyzed((|| {
                if let Some((axis, from, to)) = guard {
                    check_guard(&config, &timing, axis, &from, &to)?;
                }
                axes.iter()
                    .map(|&axis| Ok((axis, analyze(axis, &config, &timing)?)))
                    .collect()
            })()),
            Job::Tune {
                axis,
                plant,
                request,
            } => Done::Tuned(Box::new(twin::tune::tune(axis, &plant, &request).map_err(
                |e| Refusal::analysis(format!("cannot tune the {axis} axis"), e),
            ))),
        }
    }

    /// Whether it analyses a change (only one at a time).
    pub(crate) fn is_change(&self) -> bool {
        matches!(self, Job::Analyze { .. })
    }
}

/// Units the twin's published analyses are spread over (a model with an
/// uncertainty): a tenth of a second of a core each in a release build.
pub(crate) const UNCERTAINTY_SAMPLES: usize = 500;

/// The analysis of one axis with `config`: the continuous loop with the
/// equivalent delay of its sampling and, for sampled profiles, the exact
/// sampled loop (left out, with a warning that says why, when its rates
/// cannot be lifted or its analysis would cost too much).
pub(crate) fn analyze(axis: Axis, config: &Config, timing: &Timing) -> Result<Analysis, Refusal> {
    let c = config.axis(axis);
    let mut a =
        twin::model::analyze_timed(axis, &c.plant, &c.gains, timing).or_else(|sampled| {
            let delay_ms = timing.equivalent_delay_ms().min(twin::model::MAX_DELAY_MS);
            let a = twin::analyze(axis, &c.plant, &c.gains, delay_ms)
                .map_err(|e| Refusal::analysis(format!("cannot analyse the {axis} axis"), e))?;
            tracing::warn!("no exact sampled analysis of the {axis} axis: {sampled}");
            Ok::<_, Refusal>(a)
        })?;
    // How sure: the figures over the units the file's uncertainty allows.
    let known = c.known();
    let delay_std_ms = config.sim.camera_latency_std_ms.unwrap_or(0.0);
    if !(known.is_exact() && delay_std_ms == 0.0) {
        let req = twin::model::uncertainty::Request {
            samples: UNCERTAINTY_SAMPLES,
            delay_std_ms,
            ..twin::model::uncertainty::Request::default()
        };
        match twin::model::uncertainty::uncertainty(
            axis, &c.plant, &known, &c.gains, a.delay_ms, &req,
        ) {
            Ok(u) => a.uncertainty = Some(u),
            Err(e) => tracing::warn!("no figures over the {axis} axis's units: {e}"),
        }
    }
    // A moving base: how this loop rejects it, and its jitter.
    if config.base.profile != twin::base::BaseMotion::Still {
        a.disturbance = Some(
            twin::base::disturbance(
                axis,
                &c.plant,
                &c.gains,
                a.delay_ms,
                &config.screen,
                &config.base.profile,
            )
            .map_err(|e| {
                Refusal::analysis(format!("cannot analyse base motion on the {axis} axis"), e)
            })?,
        );
    }
    Ok(a)
}

/// The guard's refusal of the change of `axis` from `from` to `to` on
/// `config`'s plant, when its `[guard]` covers the twin (`applies_to =
/// "all"`).
pub(crate) fn check_guard(
    config: &Config,
    timing: &Timing,
    axis: Axis,
    from: &Gains,
    to: &Gains,
) -> Result<(), Refusal> {
    if !config.guard.covers(Target::Twin) {
        return Ok(());
    }
    let c = config.axis(axis);
    let delay_ms = timing.equivalent_delay_ms().min(twin::model::MAX_DELAY_MS);
    let uncertain = guard::Uncertain::of(config, axis);
    let v = guard::check_units(
        &config.guard,
        &c.plant,
        &uncertain,
        Some(from),
        to,
        delay_ms,
    )
    .map_err(|e| Refusal::analysis(format!("guard: cannot check the {axis} axis"), e))?;
    match v.error() {
        Some(message) => Err(Refusal::Guard {
            message,
            violations: v.violations,
        }),
        None => Ok(()),
    }
}

/// The worker: two threads, each taking its jobs in order. A change's
/// analyses have a lane of their own (one at a time: the command server
/// refuses a second change while one is analysed), so that the tuner's
/// queue, however full, never keeps a change out; tuning requests wait in
/// a queue of [`QUEUE`].
pub(crate) struct Worker {
    changes: Lane,
    tunes: Lane,
    done: Receiver<(u64, Done)>,
}

/// One of the worker's threads and its queue.
struct Lane {
    jobs: Option<SyncSender<(u64, Job)>>,
    thread: Option<thread::JoinHandle<()>>,
}

/// A test's hold on the worker: each job waits for a token.
type Gate = Option<Arc<Mutex<Receiver<()>>>>;

impl Lane {
    fn spawn(
        name: &str,
        queue: usize,
        done: Sender<(u64, Done)>,
        gate: Gate,
    ) -> std::io::Result<Self> {
        let (jobs, queue) = sync_channel::<(u64, Job)>(queue);
        let thread = thread::Builder::new().name(name.into()).spawn(move || {
            for (id, job) in queue {
                if let Some(gate) = &gate {
                    let token = gate.lock().unwrap_or_else(PoisonError::into_inner).recv();
                    if token.is_err() {
                        return;
                    }
                }
                if done.send((id, job.run())).is_err() {
                    return;
                }
            }
        })?;
        Ok(Self {
            jobs: Some(jobs),
            thread: Some(thread),
        })
    }

    fn submit(&self, id: u64, job: Job) -> Result<(), Refusal> {
        let Some(jobs) = &self.jobs else {
            return Err(Refusal::ShuttingDown);
        };
        jobs.try_send((id, job)).map_err(|e| match e {
            TrySendError::Full(_) => Refusal::AnalysesBehind,
            TrySendError::Disconnected(_) => Refusal::ShuttingDown,
        })
    }
}

impl Drop for Lane {
    fn drop(&mut self) {
        // The queue closes; the thread ends after the job in hand.
        self.jobs = None;
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("the analyses' thread panicked");
        }
    }
}

impl Worker {
    /// Starts the worker.
    pub(crate) fn spawn() -> std::io::Result<Self> {
        Self::spawn_with(None)
    }

    /// A worker that waits for a token on `gate` before each job (of
    /// either lane): a test holds a job for as long as it likes.
    #[cfg(test)]
    pub(crate) fn gated(gate: Receiver<()>) -> std::io::Result<Self> {
        Self::spawn_with(Some(Arc::new(Mutex::new(gate))))
    }

    fn spawn_with(gate: Gate) -> std::io::Result<Self> {
        let (done_tx, done) = channel();
        Ok(Self {
            changes: Lane::spawn("twin-analyses", 1, done_tx.clone(), gate.clone())?,
            tunes: Lane::spawn("twin-tuner", QUEUE, done_tx, gate)?,
            done,
        })
    }

    /// Queues `job` as `id` in its lane, or gives it back when that lane
    /// is full or the worker is gone.
    pub(crate) fn submit(&self, id: u64, job: Job) -> Result<(), Refusal> {
        if job.is_change() {
            self.changes.submit(id, job)
        } else {
            self.tunes.submit(id, job)
        }
    }

    /// A finished job, if one is.
    pub(crate) fn finished(&self) -> Option<(u64, Done)> {
        self.done.try_recv().ok()
    }
}

/// What a change's reply needs once its analyses are done.
#[derive(Debug)]
pub(crate) enum Then {
    /// `cmd/gains`.
    Gains { axis: Axis, gains: Gains },
    /// `cmd/params` with a new parameter set.
    Params {
        config: Box<Config>,
        model: laser_bus::ModelInfo,
    },
    /// `cmd/base`.
    Base { base: twin::base::BaseParams },
    /// `cmd/tune`.
    Tune,
}

/// A request whose reply waits for a job, and who asked.
pub(crate) struct Waiting {
    /// What to do when the job is done.
    pub then: Then,
    /// The command.
    pub command: Command,
    /// Its author.
    pub by: laser_bus::lock::Who,
    /// Whether it needed the lock.
    pub locked: bool,
    /// The request, without its author (for the change log).
    pub payload: Vec<u8>,
    /// The parameters when it came.
    pub before: Config,
    /// Where the reply goes.
    pub reply: Box<dyn FnOnce(String) + Send>,
}
