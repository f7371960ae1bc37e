//! Gains and aim points for the real controller: `hw/cmd/gains` and
//! `hw/cmd/aim` checked (the gain guard on the bridge's model, the rate
//! rule), forwarded on the bus (`hw/controller/*`) and over UDP, the
//! controller's echo awaited, and each change watched on the telemetry
//! that follows it: rolled back to the last good gains when the watch
//! trips, kept as the new last good set when it does not.
//!
//! Only the controller's address is heard over UDP, every echoed set is
//! checked before it counts, and only the parameter file's gains or a set
//! that survived its watch become the last good set: a rollback never
//! sends what the bridge has not seen work.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, Result};
use laser_bus::hw::{
    AxisGains, ControllerDatagram, HwAimReply, HwControllerAim, HwControllerGains, HwEvent,
    HwEventKind, HwGains, HwGainsReply, HwTrip,
};
use laser_bus::lock::{Change, LockMsg, Origin, Who, split_by};
use laser_bus::messages::{AimRequest, GainsRequest, parse_request};
use laser_bus::{Keys, Refusal};
use laser_kit::connect::zerr;
use tokio::sync::mpsc;
use twin::Axis;
use twin::guard::{self, RateLimit, Target};
use zenoh::bytes::Encoding;
use zenoh::query::Query;

use crate::Sample;
use crate::watch::{Outcome, Watch, WatchParams};

/// What the queryables hand the serve loop: a command, and how it came
/// (on the plain key, its `by` is only claimed; on `by/<user>`, the
/// author is that account).
pub(super) enum ControlInput {
    /// A get on `hw/cmd/gains`.
    Gains(Query, Origin),
    /// A get on `hw/cmd/aim`.
    Aim(Query, Origin),
}

/// Where the serve loop takes what the bridge is told: the commands
/// (bounded, refused when full) and the controller's echoes, on a channel
/// of their own that no flood of commands can fill (never dropped).
pub(super) struct Inputs {
    /// `hw/cmd/*` requests.
    pub commands: mpsc::Receiver<ControlInput>,
    /// The controller's echoes, from the bus and from its UDP address.
    pub echoes: mpsc::UnboundedReceiver<HwGains>,
}

/// Inputs queued for the serve loop, at most (more are refused at once).
const QUEUE: usize = 256;

/// How gains reach the controller, checked.
#[derive(Debug, Clone, Copy)]
pub(super) struct ControlPlan {
    /// The controller's UDP address, if it takes datagrams.
    pub udp_out: Option<SocketAddr>,
    /// The loop delay configured for the guard, ms.
    pub delay_ms: f64,
    /// Whether the controller's loop is closed through the camera: then
    /// the camera's latency as measured here is a floor on the delay.
    pub camera_in_loop: bool,
    /// How the response to a change is judged.
    pub watch: WatchParams,
    /// Longest wait for the controller's echo.
    pub ack_timeout: Duration,
}

/// A forwarded gains request waiting for the controller's echo.
struct Pending {
    query: Query,
    seq: u64,
    axis: Axis,
    gains: twin::Gains,
    sent: Instant,
}

/// A change being watched.
struct Watching {
    watch: Watch,
    /// The axis whose gains changed.
    axis: Axis,
    /// The gains watched.
    gains: AxisGains,
}

/// Keeps the queryables and listeners alive.
pub(super) struct Listeners {
    _queryables: Vec<zenoh::query::Queryable<()>>,
    _echo: zenoh::pubsub::Subscriber<()>,
    _lock: zenoh::pubsub::Subscriber<()>,
}

/// The twin's gain lock, as it last said, and when that arrived (on the
/// bridge's monotonic clock: the twin's wall clock need not agree with
/// this host's).
type SharedLock = Arc<std::sync::Mutex<Option<(LockMsg, Instant)>>>;

pub(super) struct Control {
    session: zenoh::Session,
    keys: Keys,
    plan: ControlPlan,
    model: twin::Config,
    udp: Option<Arc<tokio::net::UdpSocket>>,
    start: Instant,
    seq: u64,
    rate: RateLimit,
    /// The gains in force at the controller, as last echoed (a set that
    /// passed the checks).
    in_force: Option<AxisGains>,
    /// What a trip goes back to: the parameter file's gains, or a watched
    /// set that survived its window; never an echo alone.
    last_good: AxisGains,
    pending: Option<Pending>,
    watching: Option<Watching>,
    /// The camera's latency as the bridge sees it.
    latency: crate::latency::CameraLatency,
    /// The twin's gain lock: hardware commands from anyone but its holder
    /// are refused too.
    lock: SharedLock,
    /// The last change published on `hw/changes`.
    changes: u64,
}

/// `laser bridge`'s example of a gains request.
const GAINS_EXAMPLE: &str =
    r#"{"axis": "yaw", "kp": 0.0375, "ki": 0.139, "kd": 0.0016, "n": 343.64}"#;

impl Control {
    /// Declares the queryables and the echo listeners; `rx` is where what
    /// they take arrives.
    pub(super) async fn new(
        session: &zenoh::Session,
        keys: &Keys,
        model: &twin::Config,
        plan: ControlPlan,
        start: Instant,
    ) -> Result<(Self, Listeners, Inputs)> {
        let (tx, rx) = mpsc::channel(QUEUE);
        let (echo_tx, echoes) = mpsc::unbounded_channel();
        let mut queryables = Vec::new();
        for (plain, gains) in [(keys.hw_cmd_gains(), true), (keys.hw_cmd_aim(), false)] {
            for key in [plain.clone(), laser_bus::keys::by_anyone(&plain)] {
                let tx = tx.clone();
                let account = key != plain;
                let q = session
                    .declare_queryable(key)
                    .callback(move |query| {
                        let origin = if account {
                            // A wildcard in place of the account names
                            // nobody: not answered.
                            match laser_bus::keys::author_of(query.key_expr()) {
                                Some(user) => Origin::Account(user.to_owned()),
                                None => return,
                            }
                        } else {
                            Origin::Bus
                        };
                        let input = if gains {
                            ControlInput::Gains(query, origin)
                        } else {
                            ControlInput::Aim(query, origin)
                        };
                        if let Err(mpsc::error::TrySendError::Full(
                            ControlInput::Gains(q, _) | ControlInput::Aim(q, _),
                        )) = tx.try_send(input)
                        {
                            reply_now(&q, &Refusal::QueueFull { server: "bridge" }.reply());
                        }
                    })
                    .await
                    .map_err(|e| zerr(&e))?;
                queryables.push(q);
            }
        }
        let bus_echo = echo_tx.clone();
        let echo = session
            .declare_subscriber(keys.hw_gains())
            .callback(move |s| {
                if let Ok(g) = serde_json::from_slice::<HwGains>(&s.payload().to_bytes()) {
                    let _ = bus_echo.send(g);
                }
            })
            .await
            .map_err(|e| zerr(&e))?;
        let lock = SharedLock::default();
        let held = lock.clone();
        let lock_sub = session
            .declare_subscriber(keys.lock())
            .callback(move |s| {
                if let Ok(l) = serde_json::from_slice::<LockMsg>(&s.payload().to_bytes()) {
                    *held
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner) =
                        Some((l, Instant::now()));
                }
            })
            .await
            .map_err(|e| zerr(&e))?;
        let udp = match plan.udp_out {
            Some(to) => {
                let any: SocketAddr = if to.is_ipv4() {
                    "0.0.0.0:0".parse()?
                } else {
                    "[::]:0".parse()?
                };
                let socket = tokio::net::UdpSocket::bind(any)
                    .await
                    .with_context(|| format!("a socket to send to {to}"))?;
                // Connected: the kernel hands this socket datagrams from
                // the controller's address only, so no other sender can
                // pass for its echo.
                socket
                    .connect(to)
                    .await
                    .with_context(|| format!("a socket to send to {to}"))?;
                let socket = Arc::new(socket);
                spawn_udp_echo(socket.clone(), to, echo_tx.clone());
                Some(socket)
            }
            None => None,
        };
        let gains = AxisGains {
            yaw: model.yaw.gains,
            pitch: model.pitch.gains,
        };
        let control = Self {
            session: session.clone(),
            keys: keys.clone(),
            plan,
            model: *model,
            udp,
            start,
            seq: 0,
            rate: RateLimit::new(),
            in_force: None,
            last_good: gains,
            pending: None,
            watching: None,
            latency: crate::latency::CameraLatency::new(),
            lock,
            changes: 0,
        };
        let listeners = Listeners {
            _queryables: queryables,
            _echo: echo,
            _lock: lock_sub,
        };
        Ok((
            control,
            listeners,
            Inputs {
                commands: rx,
                echoes,
            },
        ))
    }

    /// When the pending request times out, if one is pending.
    pub(super) fn deadline(&self) -> Option<tokio::time::Instant> {
        self.pending
            .as_ref()
            .map(|p| (p.sent + self.plan.ack_timeout).into())
    }

    /// The author of a command and the command without it, or why it is
    /// refused: someone else holds the twin's gain lock (unlapsed: the
    /// time it had left when its message came, counted on this bridge's
    /// clock). A claimed author is someone else to a holder whose
    /// identity was checked.
    fn author(&self, query: &Query, origin: Origin) -> Result<(Who, Option<Vec<u8>>), Refusal> {
        let payload = query.payload().map(|p| p.to_bytes().into_owned());
        let (by, rest) = split_by(payload.as_deref())?;
        let by = origin.author(by);
        let lock = self
            .lock
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone();
        if let Some((l, received)) = lock
            && let Some(holder) = &l.holder
            && !by.passes(holder)
            && received.elapsed().as_secs_f64() < l.lasts_s()
        {
            return Err(Refusal::HardwareLocked {
                holder: holder.clone(),
                since_unix_s: l.since_unix_s,
            });
        }
        Ok((by, rest))
    }

    /// An accepted hardware command on `hw/changes`, which every account
    /// reads: its author's `from` without network addresses (`ssh
    /// 10.0.0.5:51234` is `ssh`); the whole record goes to the bridge's log.
    async fn log(&mut self, by: Who, command: &str, what: String) {
        self.changes += 1;
        tracing::info!(
            "hw change {} by {} ({}) from {:?}: {command}: {what}",
            self.changes,
            by.name,
            by.id,
            by.from
        );
        let by = Who {
            from: laser_bus::text::without_addresses(&by.from),
            ..by
        };
        let change = Change {
            unit: self.keys.unit().to_owned(),
            seq: self.changes,
            unix_s: SystemTime::now()
                .duration_since(SystemTime::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
            t_s: self.start.elapsed().as_secs_f64(),
            by,
            command: command.to_owned(),
            what,
        };
        let key = self.keys.hw_changes();
        if let Ok(json) = serde_json::to_vec(&change)
            && let Err(e) = self
                .session
                .put(&key, json)
                .encoding(Encoding::APPLICATION_JSON)
                .await
        {
            tracing::warn!(%key, error = %e, "cannot publish");
        }
    }

    pub(super) async fn take(&mut self, input: ControlInput) {
        match input {
            ControlInput::Gains(query, origin) => {
                let (by, payload) = match self.author(&query, origin) {
                    Ok(a) => a,
                    Err(refusal) => return reply(&query, &refusal.reply()).await,
                };
                match self.gains(payload.as_deref()).await {
                    Ok((seq, axis, gains)) => {
                        let what = format!(
                            "{axis} Kp {} Ki {} Kd {} N {} sent to the controller (seq {seq})",
                            gains.kp, gains.ki, gains.kd, gains.n
                        );
                        self.log(by, "hw gains", what).await;
                        self.pending = Some(Pending {
                            query,
                            seq,
                            axis,
                            gains,
                            sent: Instant::now(),
                        });
                    }
                    Err(refusal) => reply(&query, &refusal.reply()).await,
                }
            }
            ControlInput::Aim(q, origin) => {
                let (by, payload) = match self.author(&q, origin) {
                    Ok(a) => a,
                    Err(refusal) => return reply(&q, &refusal.reply()).await,
                };
                match self.aim(payload.as_deref()).await {
                    Ok(r) => {
                        let what = format!(
                            "aim x {} y {} cm (seq {})",
                            r.sent.x_cm.map_or("-".into(), |v| v.to_string()),
                            r.sent.y_cm.map_or("-".into(), |v| v.to_string()),
                            r.sent.seq
                        );
                        self.log(by, "hw aim", what).await;
                        reply(&q, &r).await;
                    }
                    Err(refusal) => reply(&q, &refusal.reply()).await,
                }
            }
        }
    }

    /// Checks a gains request and forwards it (its seq, axis and gains),
    /// or refuses it and forwards nothing.
    async fn gains(&mut self, payload: Option<&[u8]>) -> Result<(u64, Axis, twin::Gains), Refusal> {
        if let Some(p) = &self.pending {
            return Err(Refusal::EchoPending { seq: p.seq });
        }
        let r: GainsRequest = parse_request(payload, GAINS_EXAMPLE)?;
        let from = *self.in_force.unwrap_or(self.last_good).axis(r.axis);
        let to = r.apply(from);
        to.validate()?;
        let guard = self.model.guard;
        if guard.covers(Target::Hardware) {
            let rate_refusal = |v: twin::guard::Violation| Refusal::Guard {
                message: format!("guard: {}", v.message),
                violations: vec![v],
            };
            // The rate first: a change it refuses costs no analysis.
            let now_s = self.start.elapsed().as_secs_f64();
            self.rate
                .check(now_s, guard.max_changes_per_s)
                .map_err(rate_refusal)?;
            let plant = self.model.axis(r.axis).plant;
            let uncertain = guard::Uncertain::of(&self.model, r.axis);
            let verdict = guard::check_units(
                &guard,
                &plant,
                &uncertain,
                Some(&from),
                &to,
                self.delay_ms(),
            )
            .map_err(|e| Refusal::analysis("guard: cannot analyse the loop", e))?;
            if let Some(message) = verdict.error() {
                return Err(Refusal::Guard {
                    message,
                    violations: verdict.violations,
                });
            }
            self.rate
                .admit(now_s, guard.max_changes_per_s)
                .map_err(rate_refusal)?;
        }
        // A new change ends the watch of the last: its set never becomes
        // the last good one.
        self.watching = None;
        let seq = self.send_gains(r.axis, to).await;
        Ok((seq, r.axis, to))
    }

    /// Forwards gains of one axis on every path; their `seq`.
    async fn send_gains(&mut self, axis: Axis, gains: twin::Gains) -> u64 {
        self.seq += 1;
        let msg = HwControllerGains {
            seq: self.seq,
            axis,
            gains,
        };
        self.forward(
            &self.keys.hw_controller_gains(),
            &ControllerDatagram::Gains(msg),
        )
        .await;
        self.seq
    }

    /// On the bus (the payload without its `type`) and over UDP (with it).
    async fn forward(&self, key: &str, msg: &ControllerDatagram) {
        let bus = match msg {
            ControllerDatagram::Gains(g) => serde_json::to_vec(g),
            ControllerDatagram::Aim(a) => serde_json::to_vec(a),
        };
        if let Ok(json) = bus
            && let Err(e) = self
                .session
                .put(key, json)
                .encoding(Encoding::APPLICATION_JSON)
                .timestamp(self.session.new_timestamp())
                .await
        {
            tracing::warn!(%key, error = %e, "cannot publish");
        }
        if let (Some(socket), Some(to), Ok(json)) =
            (&self.udp, self.plan.udp_out, serde_json::to_vec(msg))
            && let Err(e) = socket.send(&json).await
        {
            tracing::warn!(%to, error = %e, "cannot send to the controller");
        }
    }

    async fn aim(&mut self, payload: Option<&[u8]>) -> Result<HwAimReply, Refusal> {
        let r: AimRequest = parse_request(payload, r#"{"x_cm": 16.0, "y_cm": 15.15}"#)?;
        if r.x_cm.is_none() && r.y_cm.is_none() {
            return Err(Refusal::Incomplete("give x_cm, y_cm or both"));
        }
        let size = self.model.screen.size_cm;
        for (name, v) in [("x_cm", r.x_cm), ("y_cm", r.y_cm)] {
            if let Some(v) = v
                && !(v.is_finite() && (0.0..=size).contains(&v))
            {
                return Err(Refusal::OutOfRange {
                    field: name,
                    message: format!("{name} = {v}: must be on the screen (0 to {size} cm)"),
                });
            }
        }
        self.seq += 1;
        let sent = HwControllerAim {
            seq: self.seq,
            x_cm: r.x_cm,
            y_cm: r.y_cm,
        };
        self.forward(
            &self.keys.hw_controller_aim(),
            &ControllerDatagram::Aim(sent),
        )
        .await;
        if let Some(w) = &mut self.watching {
            w.watch.aim_changed();
        }
        Ok(HwAimReply { ok: true, sent })
    }

    /// The controller's echo: the gains in force, and the answer to the
    /// pending request when it answers it. An echoed set that fails the
    /// checks (negative, not finite, an `n` out of range) is no
    /// controller's: ignored, loudly.
    pub(super) async fn echo(&mut self, echo: HwGains) {
        let gains = echo.gains();
        if let Some(why) = Axis::ALL.iter().find_map(|&axis| {
            gains
                .axis(axis)
                .validate()
                .err()
                .map(|e| format!("{axis} {e}"))
        }) {
            tracing::error!(
                seq = ?echo.seq,
                "an echo of the controller's gains fails the checks ({why}): ignored, it is \
                 neither in force nor an answer"
            );
            return;
        }
        self.in_force = Some(gains);
        let answers = self.pending.as_ref().is_some_and(|p| match echo.seq {
            Some(seq) => seq == p.seq,
            None => *gains.axis(p.axis) == p.gains,
        });
        if answers && let Some(p) = self.pending.take() {
            if *gains.axis(p.axis) != p.gains {
                let refusal = Refusal::EchoDiffers {
                    axis: p.axis,
                    echoed: *gains.axis(p.axis),
                    sent: p.gains,
                };
                reply(&p.query, &refusal.reply()).await;
                return;
            }
            let ok = HwGainsReply {
                ok: true,
                axis: p.axis,
                applied: gains,
                acked_in_ms: p.sent.elapsed().as_secs_f64() * 1e3,
                delay_ms: self.delay_ms(),
                watch_s: self.plan.watch.window_s,
            };
            reply(&p.query, &ok).await;
            self.watching = Some(Watching {
                watch: Watch::new(self.plan.watch),
                axis: p.axis,
                gains,
            });
        }
        // An echo that answers nothing is the gains in force, not a good
        // set: only a watch makes one.
    }

    /// What a rollback of `axis` sends: the last good set when it passes
    /// the checks, else the parameter file's (said loudly); `None` when
    /// neither does. The guard judges it too: a set that breaks its rules
    /// is said loudly, and still sent (it is the last one seen to work,
    /// and the one in force has just tripped).
    fn rollback_target(&self, axis: Axis) -> Option<twin::Gains> {
        let good = *self.last_good.axis(axis);
        let target = match good.validate() {
            Ok(()) => good,
            Err(e) => {
                let file = self.model.axis(axis).gains;
                tracing::error!(
                    "the last good {axis} gains fail the checks ({e}): the parameter file's are \
                     sent back instead"
                );
                if let Err(e) = file.validate() {
                    tracing::error!(
                        "the parameter file's {axis} gains fail the checks too ({e}): nothing is \
                         sent back, the controller keeps the gains that tripped"
                    );
                    return None;
                }
                file
            }
        };
        let guard = self.model.guard;
        if guard.covers(Target::Hardware) {
            let plant = self.model.axis(axis).plant;
            match guard::check(&guard, &plant, None, &target, self.delay_ms()) {
                Ok(v) => {
                    if let Some(message) = v.error() {
                        tracing::error!(
                            "the {axis} gains sent back break the guard's rules ({message}): \
                             sent anyway, the last set seen to work"
                        );
                    }
                }
                Err(e) => tracing::error!(
                    "the {axis} gains sent back cannot be judged by the guard ({e}): sent \
                     anyway, the last set seen to work"
                ),
            }
        }
        Some(target)
    }

    /// The pending request had no echo in time.
    pub(super) async fn timeout(&mut self) {
        if let Some(p) = self.pending.take() {
            let refusal = Refusal::NoEcho {
                axis: p.axis,
                seq: p.seq,
                after_s: self.plan.ack_timeout.as_secs_f64(),
            };
            reply(&p.query, &refusal.reply()).await;
        }
    }

    /// Telemetry from the source the bridge follows, for the watch.
    /// The loop delay the guard assumes, ms: the configured one, or the
    /// camera's latency as measured here, whichever is larger.
    fn delay_ms(&self) -> f64 {
        let measured = self.latency.ms().filter(|_| self.plan.camera_in_loop);
        measured
            .map_or(self.plan.delay_ms, |m| m.max(self.plan.delay_ms))
            .min(twin::model::MAX_DELAY_MS)
    }

    /// Takes the followed source's samples, received at `received_s` (the
    /// bridge's clock): the camera's latency, and the watch of a change.
    pub(super) async fn samples(&mut self, samples: &[Sample], received_s: f64) {
        for s in samples {
            self.latency.take(received_s, s);
        }
        let Some(w) = &mut self.watching else {
            return;
        };
        let Some(outcome) = samples.iter().find_map(|s| w.watch.take(s)) else {
            return;
        };
        let from_s = w.watch.from_s().unwrap_or(f64::NAN);
        let (watched, changed) = (w.gains, w.axis);
        self.watching = None;
        let event = match outcome {
            Outcome::Healthy { to_s, .. } => {
                self.last_good = watched;
                HwEvent {
                    kind: HwEventKind::Kept,
                    t_s: to_s,
                    watched_from_t_s: from_s,
                    unix_time_s: unix_now(),
                    trip: None,
                    before: watched,
                    after: watched,
                }
            }
            Outcome::NotJudged { to_s, .. } => {
                // The aim moved too often for the watch to judge: the set
                // stays in force but does not become the last good one.
                tracing::warn!(
                    "the watch of the {changed} gains could not judge them (the aim moved too \
                     often): they stay in force, not as the last good set"
                );
                HwEvent {
                    kind: HwEventKind::NotJudged,
                    t_s: to_s,
                    watched_from_t_s: from_s,
                    unix_time_s: unix_now(),
                    trip: None,
                    before: watched,
                    after: watched,
                }
            }
            Outcome::Tripped(t) => {
                // The axis that changed goes back; the other stays as it
                // was in force.
                let mut after = watched;
                match self.rollback_target(changed) {
                    Some(target) => {
                        if *watched.axis(changed) != target {
                            self.send_gains(changed, target).await;
                        }
                        *after.axis_mut(changed) = target;
                        tracing::warn!(
                            "{}: the last good {changed} gains were sent back",
                            t.message
                        );
                    }
                    None => tracing::error!("{}: nothing could be sent back", t.message),
                }
                HwEvent {
                    kind: HwEventKind::RolledBack,
                    t_s: t.t_s,
                    watched_from_t_s: from_s,
                    unix_time_s: unix_now(),
                    trip: Some(HwTrip {
                        rule: t.rule.name().to_owned(),
                        axis: t.axis,
                        value: t.value,
                        limit: t.limit,
                        message: t.message,
                    }),
                    before: watched,
                    after,
                }
            }
        };
        if let Ok(json) = serde_json::to_vec(&event) {
            let key = self.keys.hw_events();
            if let Err(e) = self
                .session
                .put(&key, json)
                .encoding(Encoding::APPLICATION_JSON)
                .timestamp(self.session.new_timestamp())
                .await
            {
                tracing::warn!(%key, error = %e, "cannot publish");
            }
        }
    }
}

fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(f64::NAN, |d| d.as_secs_f64())
}

/// Echoes that come back to the sending socket, from the controller's
/// address `to` only (the socket is connected to it; a datagram from
/// anywhere else is not taken either).
fn spawn_udp_echo(
    socket: Arc<tokio::net::UdpSocket>,
    to: SocketAddr,
    tx: mpsc::UnboundedSender<HwGains>,
) {
    tokio::spawn(async move {
        let mut buf = vec![0u8; 65_536];
        loop {
            let (n, from) = match socket.recv_from(&mut buf).await {
                Ok(r) => r,
                // An ICMP error from a send to a controller not listening.
                Err(_) => {
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                }
            };
            if from != to {
                tracing::warn!(%from, "a datagram from another address than the controller's: ignored");
                continue;
            }
            match serde_json::from_slice::<HwGains>(&buf[..n]) {
                Ok(g) => {
                    if tx.send(g).is_err() {
                        break;
                    }
                }
                Err(e) => tracing::warn!(%from, error = %e, "bad echo"),
            }
        }
    });
}

async fn reply<T: serde::Serialize>(query: &Query, body: &T) {
    let Ok(json) = serde_json::to_string(body) else {
        return;
    };
    if let Err(e) = query
        .reply(query.key_expr().clone(), json)
        .encoding(Encoding::APPLICATION_JSON)
        .await
    {
        tracing::warn!(key = %query.key_expr(), error = %e, "cannot reply");
    }
}

/// Replies from a callback, without waiting on a runtime.
fn reply_now<T: serde::Serialize>(query: &Query, body: &T) {
    use zenoh::Wait;
    if let Ok(json) = serde_json::to_string(body) {
        let _ = query
            .reply(query.key_expr().clone(), json)
            .encoding(Encoding::APPLICATION_JSON)
            .wait();
    }
}
