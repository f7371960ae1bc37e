//! Who may change the twin: the gain lock (`cmd/lock`, `twin/lock`) and
//! the change log (`twin/changes`).
//!
//! Every changing command comes with its author (`by`, or anonymous).
//! One author at a time holds the lock: the first accepted change takes
//! it when it is free, `cmd/lock` takes or releases it, and it lapses
//! after `idle_timeout` without a change from its holder. Commands that
//! change something from anyone else are refused with who holds it and
//! since when.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use laser_bus::lock::{Change, LockAction, LockMsg, LockReply, LockRequest, Who};
use laser_bus::{Command, Refusal, parse_request};

use super::{Server, Sink, to_json};
use crate::inbox::Lane;

/// How long a lock lasts without a change from its holder by default.
pub(crate) const IDLE_TIMEOUT: Duration = Duration::from_secs(120);

/// How many changes the twin keeps for late askers.
pub(super) const KEPT_CHANGES: usize = 100;

fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The lock's holder.
#[derive(Debug, Clone)]
struct Held {
    who: Who,
    since_unix_s: f64,
    /// The holder's last change or take.
    last: Instant,
}

/// The lock and the change log.
#[derive(Debug)]
pub(crate) struct Editing {
    held: Option<Held>,
    /// How long a lock lasts without a change.
    pub idle_timeout: Duration,
    /// The last change's number.
    seq: u64,
}

impl Default for Editing {
    fn default() -> Self {
        Self {
            held: None,
            idle_timeout: IDLE_TIMEOUT,
            seq: 0,
        }
    }
}

impl Editing {
    /// The lock as published.
    pub(crate) fn msg(&self, unit: &str) -> LockMsg {
        // The time left, on the twin's monotonic clock: readers count it
        // on theirs (`expires_unix_s` is only as right as this host's
        // wall clock).
        let left = self
            .held
            .as_ref()
            .map(|h| self.idle_timeout.saturating_sub(h.last.elapsed()));
        LockMsg {
            unit: unit.to_owned(),
            holder: self.held.as_ref().map(|h| h.who.clone()),
            since_unix_s: self.held.as_ref().map(|h| h.since_unix_s),
            expires_unix_s: left.map(|left| unix_now() + left.as_secs_f64()),
            remaining_s: left.map(|left| left.as_secs_f64()),
            idle_timeout_s: self.idle_timeout.as_secs_f64(),
        }
    }

    /// Who holds the lock.
    pub(crate) fn holder(&self) -> Option<&Who> {
        self.held.as_ref().map(|h| &h.who)
    }

    /// The refusal for `who`, when someone else holds the lock (a claimed
    /// author with the holder's id is someone else when the holder's id
    /// was checked).
    fn refusal(&self, who: &Who) -> Option<Refusal> {
        let held = self.held.as_ref()?;
        (!who.passes(&held.who)).then(|| Refusal::Locked {
            holder: held.who.clone(),
            since_unix_s: Some(held.since_unix_s),
            asker: who.name.clone(),
        })
    }

    /// Whether the lock lapsed (and is now free).
    fn lapse(&mut self) -> Option<Held> {
        let idle = self
            .held
            .as_ref()
            .is_some_and(|h| h.last.elapsed() >= self.idle_timeout);
        if idle { self.held.take() } else { None }
    }
}

/// Whether a command changes the twin (and is logged). A parameter
/// request without a payload only reads them; `cmd/lock` logs itself.
pub(super) fn changes_the_twin(command: Command, payload: Option<&[u8]>) -> bool {
    match command {
        Command::Tune | Command::Lock => false,
        Command::Params => payload.is_some_and(|p| !p.iter().all(u8::is_ascii_whitespace)),
        _ => true,
    }
}

/// Whether a change needs the lock: all but stopping an excitation and
/// pausing, which anyone may do at any time (they make the twin safer,
/// and a lock must never stand in their way).
pub(super) fn needs_the_lock(command: Command, payload: Option<&[u8]>) -> bool {
    if !changes_the_twin(command, payload) {
        return false;
    }
    let field = |name: &str| {
        payload
            .and_then(|p| serde_json::from_slice::<serde_json::Value>(p).ok())
            .and_then(|v| v.get(name).cloned())
    };
    match command {
        Command::Excite => field("stop") != Some(serde_json::Value::Bool(true)),
        Command::Run => field("action") != Some(serde_json::Value::from("pause")),
        _ => true,
    }
}

/// The lane a request waits in for the server: the holder's own (only a
/// request that passes the holder's lock gets there), safety (`cmd/lock`,
/// pausing, stopping an excitation: anyone, at any time), or the rest.
/// `payload` is the request's, `by` still in it; `holder` as last
/// published.
pub(crate) fn lane(
    command: Command,
    origin: &laser_bus::lock::Origin,
    payload: Option<&[u8]>,
    holder: Option<&Who>,
) -> Lane {
    let Ok((by, rest)) = laser_bus::lock::split_by(payload) else {
        return Lane::Other;
    };
    let who = origin.clone().author(by);
    let rest = rest.as_deref();
    if holder.is_some_and(|h| who.passes(h)) && changes_the_twin(command, rest) {
        Lane::Holder
    } else if command == Command::Lock
        || (changes_the_twin(command, rest) && !needs_the_lock(command, rest))
    {
        Lane::Safety
    } else {
        Lane::Other
    }
}

/// `who` as every account may read it (`twin/lock`, `twin/changes`): its
/// `from` without network addresses (`ssh 10.0.0.5:51234` is `ssh`). The
/// whole record stays in the twin's log and in the replies to the
/// command keys, which only those who may command receive.
fn public(who: &Who) -> Who {
    Who {
        from: laser_bus::text::without_addresses(&who.from),
        ..who.clone()
    }
}

/// Whether `who` may hold the lock: not a request that says nothing of
/// its author (anyone could be behind it).
fn may_hold(who: &Who) -> bool {
    who.id != Who::anonymous().id
}

impl<S: Sink> Server<S> {
    /// Refuses a change from `who` while someone else holds the lock.
    pub(super) fn admit(&mut self, who: &Who) -> Result<(), Refusal> {
        self.lapse();
        match self.editing.refusal(who) {
            Some(refusal) => Err(refusal),
            None => Ok(()),
        }
    }

    /// An accepted change from `who`: when it needed the lock, the lock
    /// is taken (when free, by a named author) or renewed; the change is
    /// logged and published.
    pub(super) fn accepted(&mut self, who: &Who, command: Command, what: String, locked: bool) {
        match &mut self.editing.held {
            Some(h) if who.passes(&h.who) => {
                h.last = Instant::now();
                // The holder, checked now where it was only claimed.
                if h.who.claimed && !who.claimed {
                    h.who = who.clone();
                    self.publish_lock();
                }
            }
            Some(_) => {}
            None if locked && may_hold(who) => {
                self.take(who);
                self.log(who, "lock", "taken by the first change".into());
            }
            None => {}
        }
        self.log(who, command.name(), what);
    }

    /// `who` holds the lock from now (since when it first took it, when
    /// it holds it already).
    fn take(&mut self, who: &Who) {
        let since_unix_s = match &self.editing.held {
            Some(h) if h.who.id == who.id => h.since_unix_s,
            _ => unix_now(),
        };
        self.editing.held = Some(Held {
            who: who.clone(),
            since_unix_s,
            last: Instant::now(),
        });
        self.publish_lock();
    }

    /// Frees a lock left idle too long; says so on the log.
    pub(super) fn lapse(&mut self) {
        if let Some(h) = self.editing.lapse() {
            let idle = self.editing.idle_timeout.as_secs_f64();
            self.publish_lock();
            self.log(
                &h.who,
                "lock",
                format!("lapsed after {idle} s without a change"),
            );
        }
    }

    /// `cmd/lock`: take, release or show.
    pub(super) fn lock(&mut self, who: &Who, payload: Option<&[u8]>) -> Result<String, Refusal> {
        let r: LockRequest = parse_request(payload, r#"{"action": "take"}"#)?;
        self.lapse();
        let unit = self.keys.unit().to_owned();
        match r.action {
            LockAction::Show => {}
            LockAction::Take => {
                if !may_hold(who) {
                    return Err(Refusal::Anonymous);
                }
                if let Some(refusal) = self.editing.refusal(who) {
                    return Err(refusal);
                }
                let renewed = self.editing.held.is_some();
                self.take(who);
                if !renewed {
                    self.log(who, "lock", "taken".into());
                }
            }
            LockAction::Release => match &self.editing.held {
                None => {}
                Some(h) if who.passes(&h.who) => {
                    self.editing.held = None;
                    self.publish_lock();
                    self.log(who, "lock", "released".into());
                }
                Some(h) => {
                    return Err(Refusal::Locked {
                        holder: h.who.clone(),
                        since_unix_s: Some(h.since_unix_s),
                        asker: who.name.clone(),
                    });
                }
            },
        }
        Ok(to_json(&LockReply {
            ok: true,
            lock: self.editing.msg(&unit),
        }))
    }

    /// Puts the lock on `twin/lock` (and keeps it for gets), as every
    /// account may read it: its holder without addresses.
    pub(super) fn publish_lock(&mut self) {
        let mut msg = self.editing.msg(self.keys.unit());
        msg.holder = msg.holder.as_ref().map(public);
        let json = to_json(&msg);
        {
            let mut p = self
                .published
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            p.lock.clone_from(&json);
            p.holder = self.editing.holder().cloned();
        }
        self.sink.put(&self.keys.lock(), &json);
    }

    /// One change on the log and on `twin/changes` (its author without
    /// addresses), and in full on the twin's own log.
    fn log(&mut self, who: &Who, command: &str, what: String) {
        self.editing.seq += 1;
        tracing::info!(
            "change {} by {who} from {:?}: {command}: {what}",
            self.editing.seq,
            who.from
        );
        let change = Change {
            unit: self.keys.unit().to_owned(),
            seq: self.editing.seq,
            unix_s: unix_now(),
            t_s: self.view.t_s,
            by: public(who),
            command: command.to_owned(),
            what,
        };
        let json = to_json(&change);
        {
            let mut p = self
                .published
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            if p.changes.len() == KEPT_CHANGES {
                p.changes.remove(0);
            }
            p.changes.push(json.clone());
        }
        self.sink.put(&self.keys.changes(), &json);
    }
}

/// What a change did, in one line: the gains that moved (old -> new),
/// or the request itself.
pub(super) fn describe(
    command: Command,
    request: &[u8],
    before: &twin::Config,
    after: &twin::Config,
) -> String {
    if command == Command::Gains {
        let moved: Vec<String> = twin::Axis::ALL
            .iter()
            .filter_map(|&axis| {
                let (a, b) = (before.axis(axis).gains, after.axis(axis).gains);
                let parts: Vec<String> = [
                    ("Kp", a.kp, b.kp),
                    ("Ki", a.ki, b.ki),
                    ("Kd", a.kd, b.kd),
                    ("N", a.n, b.n),
                ]
                .iter()
                .filter(|(_, x, y)| x != y)
                .map(|(name, x, y)| format!("{name} {x} -> {y}"))
                .collect();
                (!parts.is_empty()).then(|| format!("{axis} {}", parts.join(", ")))
            })
            .collect();
        if !moved.is_empty() {
            return moved.join("; ");
        }
        return "gains unchanged".into();
    }
    // Compact JSON, whatever its spacing was.
    let text = serde_json::from_slice::<serde_json::Value>(request).map_or_else(
        |_| String::from_utf8_lossy(request).into_owned(),
        |v| v.to_string(),
    );
    let text: String = text.split_whitespace().collect::<Vec<_>>().join(" ");
    if text.chars().count() > 160 {
        // A parameter file: its size, not its text.
        format!("{} bytes", request.len())
    } else {
        text
    }
}
