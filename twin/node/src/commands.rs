//! The command server: reads and checks requests from the bus, asks the
//! real-time loop to apply them and replies. Analyses and tuning are done
//! off the loop and off this thread ([`work`]): a reply that waits for
//! them goes out when they are done, and other commands are served
//! meanwhile.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use anyhow::Result;
use laser_bus::{
    AimReply, AimRequest, BaseReply, BaseRequest, Command, GainsReply, GainsRequest, Keys,
    ParamsReply, ParamsRequest, Refusal, RunReply, RunRequest, StepRequest, TuneRequest, TwinInfo,
    parse_request,
};
use serde::Serialize;
use twin::sim::Sim;
use twin::{Analysis, Axis, Config};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::query::Query;

use super::engine::{Control, Request, Snapshot};
use crate::inbox::Inbox;
use laser_bus::lock::Origin;
use work::{Done, Job, Then, Waiting, Worker};

/// How often the info is put again when nothing changed.
const INFO_AGAIN: Duration = Duration::from_secs(2);

/// How long a command may wait for the loop to take it.
pub(crate) const LOOP_TIMEOUT: Duration = Duration::from_secs(2);

/// What the twin tells askers without asking the loop: the info and the
/// analyses, as JSON, kept up to date by the command server.
#[derive(Debug, Default)]
pub(crate) struct Published {
    pub info: String,
    pub analyses: [String; 2],
    /// The gain lock (`twin/lock`).
    pub lock: String,
    /// The newest changes, oldest first (`twin/changes`).
    pub changes: Vec<String>,
    /// Who holds the gain lock: their requests wait in a lane of their
    /// own.
    pub holder: Option<laser_bus::lock::Who>,
}

pub(crate) type SharedPublished = Arc<Mutex<Published>>;

/// Serialises a reply; our types always serialise, but a failure still
/// gets an answer.
pub(crate) fn to_json<T: Serialize>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_else(|e| {
        serde_json::to_string(&Refusal::Internal(format!("cannot encode the reply: {e}")).reply())
            .unwrap_or_default()
    })
}

/// Where the server puts what it publishes: the Zenoh session, or a
/// test's recorder.
pub(crate) trait Sink {
    /// Puts `json` on `key`; a failure is reported, not returned (the
    /// next change publishes again).
    fn put(&self, key: &str, json: &str);
}

impl Sink for zenoh::Session {
    fn put(&self, key: &str, json: &str) {
        // Rare (info, analyses, lock, changes, an excitation's start and
        // end), ahead of the states but never waiting for a full queue:
        // a subscriber that stops reading would hold the command thread
        // (and, through a router, every message of this session to
        // anyone) until Zenoh gives it up. What one of them loses comes
        // again: the info, the analyses and the lock every 2 s, an
        // excitation once a second and its end for some seconds after;
        // the change log answers a get.
        let sent = zenoh::Session::put(self, key, json)
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .priority(zenoh::qos::Priority::DataHigh)
            .timestamp(self.new_timestamp())
            .wait();
        if let Err(e) = sent {
            tracing::warn!(%key, error = %e, "cannot publish");
        }
    }
}

pub(crate) struct Server<S: Sink = zenoh::Session> {
    pub sink: S,
    pub keys: Keys,
    pub loop_tx: SyncSender<Control>,
    /// What the loop says when it changes by itself.
    pub events: Receiver<Snapshot>,
    pub published: SharedPublished,
    /// The loop's view, as of its newest answer or event.
    pub view: Snapshot,
    /// The view whose info was last published.
    pub shown: Option<Snapshot>,
    /// When the info was last put.
    shown_at: Option<std::time::Instant>,
    /// How long a command waits for the loop to take it.
    pub loop_timeout: Duration,
    /// The excitation last described on `twin/excite`.
    excite: Option<excite::Described>,
    /// Which model the twin runs.
    pub model: laser_bus::ModelInfo,
    /// The gain lock and the change log.
    pub editing: editing::Editing,
    /// The thread that does the work replies wait for (none: the work is
    /// done on the command thread, as for [`Server::handle_from`]).
    pub worker: Option<Worker>,
    /// Requests whose replies wait for the worker, by job.
    waiting: std::collections::BTreeMap<u64, Waiting>,
    /// The job that analyses a change, while it runs.
    changing: Option<u64>,
    /// The last job's number.
    jobs: u64,
}

/// Whether two views give different infos (time aside).
fn info_differs(a: &Snapshot, b: &Snapshot) -> bool {
    (a.mode, a.diverged, a.config, a.timing, a.state_rate_hz)
        != (b.mode, b.diverged, b.config, b.timing, b.state_rate_hz)
}

impl<S: Sink> Server<S> {
    /// A server for a loop whose view is `view` now.
    pub(crate) fn new(
        sink: S,
        keys: Keys,
        loop_tx: SyncSender<Control>,
        events: Receiver<Snapshot>,
        view: Snapshot,
    ) -> Self {
        Self {
            sink,
            keys,
            loop_tx,
            events,
            published: SharedPublished::default(),
            view,
            shown: None,
            shown_at: None,
            loop_timeout: LOOP_TIMEOUT,
            excite: None,
            model: laser_bus::ModelInfo::default(),
            editing: editing::Editing::default(),
            worker: None,
            waiting: std::collections::BTreeMap::new(),
            changing: None,
            jobs: 0,
        }
    }

    fn info(&self) -> TwinInfo {
        let v = &self.view;
        TwinInfo {
            unit: self.keys.unit().to_owned(),
            version: env!("CARGO_PKG_VERSION").to_owned(),
            mode: v.mode,
            t_s: v.t_s,
            state_rate_hz: v.state_rate_hz,
            diverged: v.diverged,
            delay_ms: v.timing.equivalent_delay_ms(),
            timing: v.timing,
            config: v.config,
            model: self.model.clone(),
        }
    }

    /// The analysis of one axis with `config` ([`work::analyze`]).
    fn analyze(
        axis: Axis,
        config: &Config,
        timing: &twin::sim::Timing,
    ) -> Result<Analysis, Refusal> {
        work::analyze(axis, config, timing)
    }

    /// Publishes the info and, when `axes` is not empty, the analyses of
    /// those axes: what a get answers is updated first, then they are put.
    pub(crate) fn publish(&mut self, axes: &[(Axis, &Analysis)]) {
        let info = to_json(&self.info());
        let analyses: Vec<(Axis, String)> =
            axes.iter().map(|(axis, a)| (*axis, to_json(a))).collect();
        {
            let mut p = self
                .published
                .lock()
                .unwrap_or_else(PoisonError::into_inner);
            p.info.clone_from(&info);
            for (axis, json) in &analyses {
                p.analyses[*axis as usize].clone_from(json);
            }
        }
        self.shown = Some(self.view);
        self.shown_at = Some(std::time::Instant::now());
        self.sink.put(&self.keys.info(), &info);
        for (axis, json) in &analyses {
            self.sink.put(&self.keys.analysis(*axis), json);
        }
        if axes.is_empty() {
            // With the info, now and then: the analyses in force (for a
            // subscriber that lost the last) and who holds the lock.
            let kept = self
                .published
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .analyses
                .clone();
            for axis in Axis::ALL {
                let json = &kept[axis as usize];
                if !json.is_empty() {
                    self.sink.put(&self.keys.analysis(axis), json);
                }
            }
            self.publish_lock();
        }
    }

    /// The analyses of both axes for the present config, published.
    pub(crate) fn publish_all(&mut self) -> Result<()> {
        let (config, timing) = (self.view.config, self.view.timing);
        let yaw = Self::analyze(Axis::Yaw, &config, &timing)?;
        let pitch = Self::analyze(Axis::Pitch, &config, &timing)?;
        self.publish(&[(Axis::Yaw, &yaw), (Axis::Pitch, &pitch)]);
        Ok(())
    }

    /// Takes a newer view of the loop.
    fn update(&mut self, s: Snapshot) {
        if s.revision > self.view.revision {
            self.view = s;
        }
    }

    /// Takes in what the loop said by itself, and publishes the info if it
    /// changed.
    pub(crate) fn sync(&mut self) {
        while let Ok(s) = self.events.try_recv() {
            self.update(s);
        }
        let view = self.view;
        self.describe_end(&view);
        self.describe_again();
        self.lapse();
        if self
            .shown
            .is_none_or(|shown| info_differs(&shown, &self.view))
            // Again now and then, for a recorder or a dashboard that came
            // after the last change.
            || self.shown_at.is_none_or(|at| at.elapsed() >= INFO_AGAIN)
        {
            self.publish(&[]);
        }
    }

    /// Asks the loop and waits for its answer. A command the loop has not
    /// taken within `loop_timeout` is abandoned: refused, and never
    /// applied; one it took is waited for, since it is being applied.
    fn ask(&mut self, request: Request) -> Result<Snapshot, Refusal> {
        let (control, ticket, answer) = Control::new(request);
        self.loop_tx.try_send(control).map_err(|e| match e {
            TrySendError::Full(_) => Refusal::LoopBehind,
            TrySendError::Disconnected(_) => Refusal::ShuttingDown,
        })?;
        let outcome = match answer.recv_timeout(self.loop_timeout) {
            Ok(outcome) => outcome,
            Err(RecvTimeoutError::Timeout) if ticket.abandon() => {
                return Err(Refusal::LoopTimeout {
                    after_s: self.loop_timeout.as_secs_f64(),
                });
            }
            Err(RecvTimeoutError::Timeout) => answer.recv().map_err(|_| Refusal::ShuttingDown)?,
            Err(RecvTimeoutError::Disconnected) => return Err(Refusal::ShuttingDown),
        };
        let s = outcome?;
        self.update(s);
        Ok(s)
    }

    /// Handles one request from this process and returns the JSON
    /// reply. Its author is the request's `by` (anonymous without one); a
    /// change is refused while someone else holds the lock, and logged
    /// when accepted.
    #[cfg(test)]
    pub(crate) fn handle(&mut self, command: Command, payload: Option<&[u8]>) -> String {
        self.handle_from(command, Origin::InProcess, payload)
    }

    /// Handles one request that came from `origin`: its author is what
    /// the origin lets the twin check (the account of a `by/<user>` key,
    /// the `by` of a request from this process), else the request's `by`
    /// marked claimed. The work its reply waits for is done here, on the
    /// calling thread.
    #[cfg(test)]
    pub(crate) fn handle_from(
        &mut self,
        command: Command,
        origin: Origin,
        payload: Option<&[u8]>,
    ) -> String {
        let slot = Arc::new(Mutex::new(String::new()));
        let to = slot.clone();
        self.dispatch_with(
            command,
            origin,
            payload,
            Box::new(move |json| *to.lock().unwrap_or_else(PoisonError::into_inner) = json),
            true,
        );
        std::mem::take(&mut *slot.lock().unwrap_or_else(PoisonError::into_inner))
    }

    /// Handles one request and sends its reply through `reply`: at once,
    /// or, when it waits for an analysis or the tuner, once the worker has
    /// done it ([`Server::finish_done`]); the other commands are served
    /// meanwhile.
    pub(crate) fn dispatch(
        &mut self,
        command: Command,
        origin: Origin,
        payload: Option<&[u8]>,
        reply: Box<dyn FnOnce(String) + Send>,
    ) {
        self.dispatch_with(command, origin, payload, reply, false);
    }

    fn dispatch_with(
        &mut self,
        command: Command,
        origin: Origin,
        payload: Option<&[u8]>,
        reply: Box<dyn FnOnce(String) + Send>,
        inline: bool,
    ) {
        let (by, payload) = match laser_bus::lock::split_by(payload) {
            Ok((by, rest)) => (origin.author(by), rest),
            Err(refusal) => return reply(to_json(&refusal.reply())),
        };
        let payload = payload.as_deref();
        let changes = editing::changes_the_twin(command, payload);
        let locked = editing::needs_the_lock(command, payload);
        if locked && let Err(refusal) = self.admit(&by) {
            return reply(to_json(&refusal.reply()));
        }
        let before = self.view.config;
        let begun = match command {
            Command::Gains | Command::Base | Command::Params
                if changes && self.changing.is_some() =>
            {
                Err(Refusal::ChangePending)
            }
            Command::Gains => self.gains(payload),
            Command::Aim => self.aim(payload).map(Begun::Now),
            Command::Step => self.step(payload).map(Begun::Now),
            Command::Run => self.run(payload).map(Begun::Now),
            Command::Params => self.params(payload),
            Command::Tune => self.tune(payload),
            Command::Base => self.base(payload),
            Command::Excite => self.excite(payload).map(Begun::Now),
            Command::Lock => self.lock(&by, payload).map(Begun::Now),
        };
        let (job, then) = match begun {
            Ok(Begun::Later(job, then)) => (*job, then),
            Ok(Begun::Now(json)) => {
                if changes {
                    self.log_accepted(command, payload, &before, &by, locked);
                }
                self.sync();
                return reply(json);
            }
            Err(refusal) => {
                self.sync();
                return reply(to_json(&refusal.reply()));
            }
        };
        let waiting = Waiting {
            then,
            command,
            by,
            locked,
            payload: payload.unwrap_or_default().to_vec(),
            before,
            reply,
        };
        let Some(worker) = self.worker.as_ref().filter(|_| !inline) else {
            let done = job.run();
            return self.finish(waiting, done);
        };
        self.jobs += 1;
        let id = self.jobs;
        let change = job.is_change();
        match worker.submit(id, job) {
            Ok(()) => {
                if change {
                    self.changing = Some(id);
                }
                self.waiting.insert(id, waiting);
            }
            Err(refusal) => (waiting.reply)(to_json(&refusal.reply())),
        }
    }

    /// Replies to the requests whose work the worker has finished.
    pub(crate) fn finish_done(&mut self) {
        while let Some((id, done)) = self.worker.as_ref().and_then(Worker::finished) {
            if let Some(waiting) = self.waiting.remove(&id) {
                if self.changing == Some(id) {
                    self.changing = None;
                }
                self.finish(waiting, done);
            }
        }
    }

    /// Applies a change whose analyses are done (or refuses it), logs it
    /// when accepted, and replies.
    fn finish(&mut self, w: Waiting, done: Done) {
        let result = self.complete(w.then, done, &w.by, w.locked);
        let payload = (!w.payload.is_empty()).then_some(w.payload.as_slice());
        if result.is_ok() && editing::changes_the_twin(w.command, payload) {
            self.log_accepted(w.command, payload, &w.before, &w.by, w.locked);
        }
        self.sync();
        (w.reply)(result.unwrap_or_else(|refusal| to_json(&refusal.reply())));
    }

    /// An accepted change: logged with what it changed.
    fn log_accepted(
        &mut self,
        command: Command,
        payload: Option<&[u8]>,
        before: &Config,
        by: &laser_bus::lock::Who,
        locked: bool,
    ) {
        let what = editing::describe(
            command,
            payload.unwrap_or_default(),
            before,
            &self.view.config,
        );
        self.accepted(by, command, what, locked);
    }

    /// The reply of a request whose work is `done`: the change asked of
    /// the loop and the analyses published, or the tuner's answer.
    fn complete(
        &mut self,
        then: Then,
        done: Done,
        by: &laser_bus::lock::Who,
        locked: bool,
    ) -> Result<String, Refusal> {
        let analyses = match (then, done) {
            (Then::Tune, Done::Tuned(t)) => return Ok(to_json(&(*t)?)),
            (then, Done::Analyzed(a)) => (then, a?),
            _ => {
                return Err(Refusal::Internal(
                    "a job's result does not match its request".into(),
                ));
            }
        };
        // The lock may have changed hands while the analyses ran.
        if locked {
            self.admit(by)?;
        }
        let (then, analyses) = analyses;
        let published: Vec<(Axis, &Analysis)> = analyses.iter().map(|(x, a)| (*x, a)).collect();
        match then {
            Then::Gains { axis, gains } => {
                let s = self.ask(Request::Gains(axis, gains))?;
                self.publish(&published);
                let analysis = analyses
                    .into_iter()
                    .find(|(x, _)| *x == axis)
                    .map(|(_, a)| a)
                    .ok_or_else(|| Refusal::Internal("no analysis of the axis".into()))?;
                Ok(to_json(&GainsReply {
                    ok: true,
                    axis,
                    gains: s.config.axis(axis).gains,
                    analysis,
                }))
            }
            Then::Params { config, model } => {
                let s = self.ask(Request::Restart(config))?;
                self.model = model;
                self.publish(&published);
                Ok(to_json(&ParamsReply {
                    ok: true,
                    config: s.config,
                }))
            }
            Then::Base { base } => {
                let s = self.ask(Request::Base(base))?;
                self.publish(&published);
                Ok(to_json(&BaseReply {
                    ok: true,
                    base: s.config.base,
                }))
            }
            Then::Tune => Err(Refusal::Internal(
                "a job's result does not match its request".into(),
            )),
        }
    }

    /// A new base profile: the analyses with it first, then the loop.
    fn base(&mut self, payload: Option<&[u8]>) -> Result<Begun, Refusal> {
        let r: BaseRequest = parse_request(
            payload,
            r#"{"profile": "sine:axis=z,f=2,deg=1", "feedforward": false}"#,
        )?;
        let mut next = self.view.config;
        next.base.profile = r.profile;
        if let Some(ff) = r.feedforward {
            next.base.feedforward = ff;
        }
        Ok(Begun::Later(
            Box::new(Job::Analyze {
                config: Box::new(next),
                timing: self.view.timing,
                axes: Axis::ALL.to_vec(),
                guard: None,
            }),
            Then::Base { base: next.base },
        ))
    }

    /// Gains proposed by the tuner for the twin's plant and delay, with the
    /// derivative filter the twin's controller can sample; nothing changes.
    fn tune(&mut self, payload: Option<&[u8]>) -> Result<Begun, Refusal> {
        let r: TuneRequest = parse_request(payload, r#"{"axis": "yaw", "pm_deg": 60}"#)?;
        let delay_ms = self
            .view
            .timing
            .equivalent_delay_ms()
            .min(twin::model::MAX_DELAY_MS);
        let request = twin::tune::Request {
            controller_rate_hz: Some(1.0 / self.view.timing.controller_dt_s()),
            ..r.to_request(delay_ms)
        };
        Ok(Begun::Later(
            Box::new(Job::Tune {
                axis: r.axis,
                plant: self.view.config.axis(r.axis).plant,
                request,
            }),
            Then::Tune,
        ))
    }

    /// New gains for one axis: the guard's check and the analysis first,
    /// then the loop.
    fn gains(&mut self, payload: Option<&[u8]>) -> Result<Begun, Refusal> {
        let r: GainsRequest = parse_request(
            payload,
            r#"{"axis": "yaw", "kp": 0.0375, "ki": 0.139, "kd": 0.0016, "n": 343.64}"#,
        )?;
        let from = self.view.config.axis(r.axis).gains;
        let gains = r.apply(from);
        gains.validate()?;
        let mut next = self.view.config;
        next.axis_mut(r.axis).gains = gains;
        Ok(Begun::Later(
            Box::new(Job::Analyze {
                config: Box::new(next),
                timing: self.view.timing,
                axes: vec![r.axis],
                guard: Some((r.axis, from, gains)),
            }),
            Then::Gains {
                axis: r.axis,
                gains,
            },
        ))
    }

    fn aim(&mut self, payload: Option<&[u8]>) -> Result<String, Refusal> {
        let r: AimRequest = parse_request(payload, r#"{"x_cm": 16.0, "y_cm": 15.15}"#)?;
        if r.x_cm.is_none() && r.y_cm.is_none() {
            return Err(Refusal::Incomplete("give x_cm, y_cm or both"));
        }
        let s = self.ask(Request::Aim(r.x_cm, r.y_cm))?;
        Ok(to_json(&AimReply {
            ok: true,
            aim: s.aim,
            t_s: s.t_s,
        }))
    }

    fn step(&mut self, payload: Option<&[u8]>) -> Result<String, Refusal> {
        let r: StepRequest = parse_request(payload, r#"{"axis": "yaw", "step_cm": 1.0}"#)?;
        let s = self.ask(Request::Step(r.axis, r.step_cm))?;
        Ok(to_json(&AimReply {
            ok: true,
            aim: s.aim,
            t_s: s.t_s,
        }))
    }

    fn run(&mut self, payload: Option<&[u8]>) -> Result<String, Refusal> {
        let r: RunRequest = parse_request(payload, r#"{"action": "pause"}"#)?;
        let s = self.ask(Request::Run(r.action, r.steps))?;
        Ok(to_json(&RunReply {
            ok: true,
            mode: s.mode,
            t_s: s.t_s,
            step: s.step,
        }))
    }

    fn params(&mut self, payload: Option<&[u8]>) -> Result<Begun, Refusal> {
        let empty = payload.is_none_or(|p| p.iter().all(u8::is_ascii_whitespace));
        if empty {
            return Ok(Begun::Now(to_json(&ParamsReply {
                ok: true,
                config: self.view.config,
            })));
        }
        let r: ParamsRequest = parse_request(payload, r#"{"toml": "<parameter file>"}"#)?;
        let (config, model) = match (r.toml, r.config) {
            (Some(text), None) => (
                Config::from_toml(&text, "cmd/params")?,
                laser_bus::ModelInfo::of_file("cmd/params", &text),
            ),
            (None, Some(config)) => (config, laser_bus::ModelInfo::of_file("cmd/params", "")),
            _ => {
                return Err(Refusal::Incomplete(
                    "give exactly one of `toml` and `config`",
                ));
            }
        };
        // Building the simulation checks everything, including `[sim]`.
        let timing = *Sim::new(&config)?.timing();
        Ok(Begun::Later(
            Box::new(Job::Analyze {
                config: Box::new(config),
                timing,
                axes: Axis::ALL.to_vec(),
                guard: None,
            }),
            Then::Params {
                config: Box::new(config),
                model,
            },
        ))
    }

    /// Serves requests until `stop` is set or every queryable is gone
    /// (nothing but the server holds the inbox); the work replies wait for
    /// is done by the worker meanwhile.
    pub(crate) fn serve(mut self, requests: &Arc<Inbox<Queued>>, stop: &AtomicBool) {
        while !stop.load(Ordering::Relaxed) {
            self.sync();
            self.finish_done();
            let wait = if self.waiting.is_empty() { 20 } else { 2 };
            match requests.pop(Duration::from_millis(wait)) {
                Some(Queued {
                    command,
                    origin,
                    query,
                }) => {
                    let payload = query.payload().map(|p| p.to_bytes().into_owned());
                    self.dispatch(
                        command,
                        origin,
                        payload.as_deref(),
                        Box::new(move |json| send_reply(&query, json)),
                    );
                }
                None if Arc::strong_count(requests) == 1 => break,
                None => {}
            }
        }
        // Requests still waiting are told; nothing of theirs is applied.
        for (_, w) in std::mem::take(&mut self.waiting) {
            (w.reply)(to_json(&Refusal::ShuttingDown.reply()));
        }
    }
}

/// What handling a request gives: its reply, or the job its reply waits
/// for and what to do then.
enum Begun {
    Now(String),
    Later(Box<Job>, Then),
}

/// A request waiting for the server, with where it came from.
pub(crate) struct Queued {
    /// The command its key names.
    pub command: Command,
    /// How it reached the twin.
    pub origin: Origin,
    /// The query, to read and answer.
    pub query: Query,
}

/// Replies to a query on its own key.
pub(crate) fn send_reply(query: &Query, json: String) {
    // Nothing published yet (the lock, before the command server's first
    // put): no reply rather than an empty one, which is no JSON.
    if json.is_empty() {
        return;
    }
    let sent = query
        .reply(query.key_expr().clone(), json)
        .encoding(Encoding::APPLICATION_JSON)
        .wait();
    if let Err(e) = sent {
        tracing::warn!(key = %query.key_expr(), error = %e, "cannot reply");
    }
}

mod editing;
mod excite;
pub(crate) mod work;

pub(crate) use editing::IDLE_TIMEOUT;

pub(crate) use editing::lane;
#[cfg(test)]
mod tests;
