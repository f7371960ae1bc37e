//! The dashboard's side of the bus: subscriptions that turn samples into
//! events, and commands sent without blocking the screen.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use anyhow::Result;
use laser_bus::hw::{HwCamera, HwCameraPreview, HwCameraStatus, HwEvent, HwGains, Residual};
use laser_bus::{Command, Keys, RunRequest, StateMsg, StepRequest, TwinInfo};
use serde::de::DeserializeOwned;
use tokio::sync::Notify;
use tokio::sync::mpsc::Sender;
use twin::Analysis;
use zenoh::sample::{Sample, SampleKind};

use crate::app::{Action, Asked, BusEvent, MeasuredLoop, Picture, Refused};
use laser_bus::excite::ExciteMsg;
use laser_bus::lock::{Change, LockAction, LockMsg, LockRequest, Who, with_by};

/// How long a command waits for the twin's reply.
const REPLY_TIMEOUT: Duration = Duration::from_secs(5);

/// The subscriptions, kept alive while the dashboard runs.
pub struct Bus {
    session: zenoh::Session,
    keys: Keys,
    latest: Arc<Latest>,
    /// Who the commands come from.
    by: Who,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    /// The camera's previews, while the camera view is open.
    preview: Mutex<Option<zenoh::pubsub::Subscriber<()>>>,
    _states: zenoh_ext::AdvancedSubscriber<()>,
    _missed: zenoh_ext::SampleMissListener<()>,
}

/// Most distinct liveliness keys held between two takes; a peer that
/// declares more at once loses the rest.
const MAX_TOKENS: usize = 1024;

/// Most other events (replies, unreadable info) held between two takes.
const MAX_OTHER: usize = 256;

#[derive(Debug, Default)]
struct Pending {
    tokens: BTreeMap<String, bool>,
    info: Option<BusEvent>,
    analyses: [Option<BusEvent>; 2],
    /// States the twin published that never came, since the last take.
    missed: u64,
    /// The newest camera preview.
    preview: Option<BusEvent>,
    other: VecDeque<BusEvent>,
}

/// The path of the events a flood of states must not push out: presence
/// (the newest of each token), info and analyses (the newest of each),
/// replies. Bounded by coalescing, so it never blocks a callback and
/// never grows with the rate of the bus.
#[derive(Debug, Default)]
pub struct Latest {
    pending: Mutex<Pending>,
    notify: Notify,
}

impl Latest {
    /// Holds `event` until the next [`Latest::take`]; a newer event of the
    /// same kind (the same token, info, an axis's analysis) replaces it.
    pub fn push(&self, event: BusEvent) {
        {
            let mut p = self.pending.lock().unwrap_or_else(PoisonError::into_inner);
            match event {
                BusEvent::Token(key, present) => {
                    if p.tokens.len() < MAX_TOKENS || p.tokens.contains_key(&key) {
                        p.tokens.insert(key, present);
                    }
                }
                e @ BusEvent::Info(_) => p.info = Some(e),
                BusEvent::Analysis(a) => {
                    let axis = a.axis as usize;
                    p.analyses[axis] = Some(BusEvent::Analysis(a));
                }
                BusEvent::Missed(n) => p.missed = p.missed.saturating_add(n),
                e @ BusEvent::Preview(_) => p.preview = Some(e),
                e => {
                    if p.other.len() >= MAX_OTHER {
                        p.other.pop_front();
                    }
                    p.other.push_back(e);
                }
            }
        }
        self.notify.notify_one();
    }

    /// Everything held, oldest kinds first: presence, info, analyses,
    /// the rest.
    pub fn take(&self) -> Vec<BusEvent> {
        let p = std::mem::take(&mut *self.pending.lock().unwrap_or_else(PoisonError::into_inner));
        let mut out: Vec<BusEvent> = p
            .tokens
            .into_iter()
            .map(|(k, present)| BusEvent::Token(k, present))
            .collect();
        out.extend(p.info);
        out.extend(p.analyses.into_iter().flatten());
        if p.missed > 0 {
            out.push(BusEvent::Missed(p.missed));
        }
        out.extend(p.preview);
        out.extend(p.other);
        out
    }

    /// Waits until something is held.
    pub async fn ready(&self) {
        self.notify.notified().await;
    }
}

fn decode<T: DeserializeOwned>(sample: &Sample) -> Result<T, String> {
    let bytes = sample.payload().to_bytes();
    serde_json::from_slice(&bytes).map_err(|e| e.to_string())
}

fn zerr(e: zenoh::Error) -> anyhow::Error {
    let text = e.to_string();
    anyhow::anyhow!("{}", text.split(" at /").next().unwrap_or(&text).trim_end())
}

/// Where a subscriber's events go.
#[derive(Clone)]
enum To {
    /// The queue of frequent samples: when full, the screen is behind and
    /// the newest will come (a state dropped there is counted as missed
    /// on the lossless path).
    Queue(Sender<BusEvent>, Arc<Latest>),
    /// The path that is never pushed out by them.
    Latest(Arc<Latest>),
}

impl To {
    fn send(&self, event: BusEvent) {
        match self {
            // Nothing here may block the session.
            To::Queue(tx, latest) => {
                if let Err(tokio::sync::mpsc::error::TrySendError::Full(BusEvent::State(_))) =
                    tx.try_send(event)
                {
                    latest.push(BusEvent::Missed(1));
                }
            }
            To::Latest(l) => l.push(event),
        }
    }
}

/// A subscriber whose samples become events; unreadable ones are reported.
async fn subscribe<T: DeserializeOwned + 'static>(
    session: &zenoh::Session,
    key: String,
    to: To,
    wrap: fn(T) -> BusEvent,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    session
        .declare_subscriber(key)
        .callback(move |sample| {
            let event = match decode::<T>(&sample) {
                Ok(v) => wrap(v),
                Err(e) => BusEvent::BadPayload(sample.key_expr().to_string(), e),
            };
            to.send(event);
        })
        .await
        .map_err(zerr)
}

/// The twin's states through Zenoh's advanced subscriber: the last
/// `history_s` of them from the twin's cache at once, then live; the
/// states it never got are counted.
async fn subscribe_states(
    session: &zenoh::Session,
    keys: &Keys,
    to: To,
    latest: Arc<Latest>,
    history_s: f64,
) -> Result<(
    zenoh_ext::AdvancedSubscriber<()>,
    zenoh_ext::SampleMissListener<()>,
)> {
    use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig};
    let key = keys.state();
    // Not `detect_late_publishers`: its query for a twin already there
    // races the first one, and the state delivered between them drops the
    // history as duplicates (zenoh-ext 1.10). A twin that comes later has
    // no past to give.
    let history = HistoryConfig::default();
    // Zenoh refuses an age of zero.
    let history = if history_s > 0.0 {
        history.max_age(history_s)
    } else {
        history.max_samples(1)
    };
    let states = session
        .declare_subscriber(key)
        .history(history)
        .callback(move |sample| {
            let event = match decode::<StateMsg>(&sample) {
                Ok(s) => BusEvent::State(Box::new(s)),
                Err(e) => BusEvent::BadPayload(sample.key_expr().to_string(), e),
            };
            to.send(event);
        })
        .await
        .map_err(zerr)?;
    let missed = states
        .sample_miss_listener()
        .callback(move |miss| latest.push(BusEvent::Missed(u64::from(miss.nb()))))
        .await
        .map_err(zerr)?;
    Ok((states, missed))
}

impl Bus {
    /// Subscribes to the unit's state, info, analyses and liveliness:
    /// states (the last `history_s` of them first), camera frames and
    /// residuals go to `events` (dropped when it is full), presence, info
    /// and analyses to `latest` (never dropped for them).
    pub async fn start(
        session: zenoh::Session,
        keys: Keys,
        by: Who,
        events: Sender<BusEvent>,
        latest: Arc<Latest>,
        history_s: f64,
    ) -> Result<Self> {
        let queue = To::Queue(events, latest.clone());
        let lossless = To::Latest(latest.clone());
        let (states, missed) =
            subscribe_states(&session, &keys, queue.clone(), latest.clone(), history_s).await?;
        let mut subscribers = vec![
            subscribe::<TwinInfo>(&session, keys.info(), lossless.clone(), |i| {
                BusEvent::Info(Box::new(i))
            })
            .await?,
            subscribe::<Analysis>(&session, keys.analysis_all(), lossless.clone(), |a| {
                BusEvent::Analysis(Box::new(a))
            })
            .await?,
            subscribe::<HwCamera>(&session, keys.hw_camera(), queue.clone(), BusEvent::Camera)
                .await?,
            subscribe::<Residual>(&session, keys.bridge_residual(), queue, BusEvent::Residual)
                .await?,
            subscribe::<HwCameraStatus>(&session, keys.hw_camera_status(), lossless.clone(), |s| {
                BusEvent::CameraStatus(Box::new(s))
            })
            .await?,
            subscribe::<HwGains>(
                &session,
                keys.hw_gains(),
                lossless.clone(),
                BusEvent::HwGains,
            )
            .await?,
            subscribe::<HwEvent>(&session, keys.hw_events(), lossless.clone(), |e| {
                BusEvent::HwEvent(Box::new(e))
            })
            .await?,
            subscribe::<ExciteMsg>(&session, keys.excite(), lossless.clone(), |m| {
                BusEvent::Excite(Box::new(m))
            })
            .await?,
            subscribe::<MeasuredLoop>(
                &session,
                format!("{}/twin/frf/*", keys.prefix()),
                lossless.clone(),
                |m| BusEvent::Frf(Box::new(m)),
            )
            .await?,
            subscribe::<LockMsg>(&session, keys.lock(), lossless.clone(), |l| {
                BusEvent::Lock(Box::new(l))
            })
            .await?,
            subscribe::<Change>(&session, keys.changes(), lossless.clone(), |c| {
                BusEvent::Change(Box::new(c))
            })
            .await?,
            subscribe::<Change>(&session, keys.hw_changes(), lossless.clone(), |c| {
                BusEvent::Change(Box::new(c))
            })
            .await?,
        ];
        let l = latest.clone();
        let tokens = session
            .liveliness()
            .declare_subscriber(keys.alive_all())
            .history(true)
            .callback(move |sample| {
                let present = sample.kind() == SampleKind::Put;
                l.push(BusEvent::Token(sample.key_expr().to_string(), present));
            })
            .await
            .map_err(zerr)?;
        subscribers.push(tokens);
        let bus = Self {
            session,
            keys,
            latest,
            by,
            _subscribers: subscribers,
            preview: Mutex::new(None),
            _states: states,
            _missed: missed,
        };
        bus.refresh();
        Ok(bus)
    }

    /// Asks the twin for its info and analyses (at start, and when it
    /// comes back).
    pub fn refresh(&self) {
        let keys = [
            self.keys.info(),
            self.keys.analysis_all(),
            self.keys.lock(),
            self.keys.changes(),
        ];
        for key in keys {
            let session = self.session.clone();
            let latest = self.latest.clone();
            tokio::spawn(async move {
                // Every reply: the change log comes as one per change.
                let replies = session
                    .get(key)
                    .consolidation(zenoh::query::ConsolidationMode::None)
                    .timeout(REPLY_TIMEOUT)
                    .await;
                let Ok(replies) = replies else {
                    return;
                };
                while let Ok(reply) = replies.recv_async().await {
                    let Ok(sample) = reply.result() else { continue };
                    let key = sample.key_expr().as_str();
                    let event = if key.ends_with("/twin/info") {
                        decode::<TwinInfo>(sample).map(|i| BusEvent::Info(Box::new(i)))
                    } else if key.ends_with("/twin/lock") {
                        decode::<LockMsg>(sample).map(|l| BusEvent::Lock(Box::new(l)))
                    } else if key.ends_with("/twin/changes") {
                        decode::<Change>(sample).map(|c| BusEvent::Change(Box::new(c)))
                    } else {
                        decode::<Analysis>(sample).map(|a| BusEvent::Analysis(Box::new(a)))
                    };
                    let event = event
                        .unwrap_or_else(|e| BusEvent::BadPayload(sample.key_expr().to_string(), e));
                    latest.push(event);
                }
            });
        }
    }

    /// Subscribes to the camera's previews while `on` (the camera view is
    /// open), and not otherwise: `laser camera --preview` sends them only
    /// while someone subscribes.
    pub async fn watch_camera(&self, on: bool) {
        let watching = self
            .preview
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .is_some();
        if on == watching {
            return;
        }
        if !on {
            // Dropping it undeclares it.
            self.preview
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .take();
            return;
        }
        let latest = self.latest.clone();
        let sub = self
            .session
            .declare_subscriber(self.keys.hw_camera_preview())
            .callback(move |sample| {
                let event = decode::<HwCameraPreview>(&sample)
                    .and_then(|p| Picture::new(p).map_err(|e| e.to_string()))
                    .map_or_else(
                        |e| BusEvent::BadPayload(sample.key_expr().to_string(), e),
                        |p| BusEvent::Preview(Box::new(p)),
                    );
                latest.push(event);
            })
            .await;
        match sub {
            Ok(sub) => {
                *self.preview.lock().unwrap_or_else(PoisonError::into_inner) = Some(sub);
            }
            Err(e) => self
                .latest
                .push(BusEvent::Note(crate::editor::Note::Refused(format!(
                    "cannot watch the camera: {}",
                    zerr(e)
                )))),
        }
    }

    /// The session it runs on.
    #[must_use]
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// The number of peers and routers the session sees.
    pub async fn peers(&self) -> usize {
        let info = self.session.info();
        info.peers_zid().await.count() + info.routers_zid().await.count()
    }

    /// Sends a command; its reply comes back as an event.
    pub fn send(&self, action: Action) {
        if let Action::SendHwGains(axis, g) = action {
            let payload =
                serde_json::json!({"axis": axis, "kp": g.kp, "ki": g.ki, "kd": g.kd, "n": g.n});
            self.ask_in_background(
                self.keys.hw_cmd_gains(),
                Asked::HwGains(axis),
                payload,
                "no bridge answered",
            );
            return;
        }
        let (command, asked, payload) = match action {
            Action::SendGains(axis, g) => (
                Command::Gains,
                Asked::Gains(axis),
                serde_json::json!({"axis": axis, "kp": g.kp, "ki": g.ki, "kd": g.kd, "n": g.n}),
            ),
            Action::SendAim(p) => (Command::Aim, Asked::Aim, serde_json::json!(p)),
            Action::SendStep(axis, step_cm) => (
                Command::Step,
                Asked::Aim,
                serde_json::json!(StepRequest { axis, step_cm }),
            ),
            Action::Run(action, steps) => (
                Command::Run,
                Asked::Run,
                serde_json::json!(RunRequest { action, steps }),
            ),
            Action::Excite(axis) => (
                Command::Excite,
                Asked::Excite,
                serde_json::json!({"axis": axis}),
            ),
            Action::StopExcite => (
                Command::Excite,
                Asked::Excite,
                serde_json::json!({"stop": true}),
            ),
            Action::Lock(action) => (
                Command::Lock,
                Asked::Lock,
                serde_json::json!(LockRequest { action }),
            ),
            // Not for the twin.
            Action::ToggleRecording | Action::Replay(_) | Action::SendHwGains(..) => return,
        };
        self.ask_in_background(self.keys.cmd(command), asked, payload, "no twin answered");
    }

    /// Gives the gain lock back if this dashboard holds it (when it
    /// quits); waits for the twin's answer, at most the reply timeout.
    pub async fn release_lock(&self) {
        let (key, payload) = self.release_request();
        let _ = ask(&self.session, &key, payload, "no twin answered").await;
    }

    /// [`Bus::release_lock`] on a task of its own (a dashboard that
    /// switches units does not wait for the twin it leaves).
    pub fn release_lock_in_background(&self) {
        let (key, payload) = self.release_request();
        let session = self.session.clone();
        tokio::spawn(async move {
            let _ = ask(&session, &key, payload, "no twin answered").await;
        });
    }

    /// The key and payload of a release of the gain lock by this
    /// dashboard.
    fn release_request(&self) -> (String, String) {
        let payload = with_by(
            serde_json::json!(LockRequest {
                action: LockAction::Release
            }),
            Some(&self.by),
        );
        (
            self.by.command_key(&self.keys.cmd(Command::Lock)),
            payload.to_string(),
        )
    }

    /// A get whose reply comes back as an event.
    fn ask_in_background(
        &self,
        key: String,
        asked: Asked,
        payload: serde_json::Value,
        nobody: &'static str,
    ) {
        let session = self.session.clone();
        let latest = self.latest.clone();
        let payload = with_by(payload, Some(&self.by));
        // Logged in to an account: on its own key, where the server takes
        // the author from the router's policy rather than from `by`.
        let key = self.by.command_key(&key);
        // On a secured bus a denied command gets no reply at all: say so.
        let nobody = match self.by.id.strip_prefix("zenoh:") {
            Some(account) => format!("no reply: `{account}` may not command here, or {nobody}"),
            None => nobody.to_owned(),
        };
        tokio::spawn(async move {
            let outcome = ask(&session, &key, payload.to_string(), &nobody).await;
            latest.push(BusEvent::Reply(asked, outcome));
        });
    }
}

/// A get with a JSON payload: the reply if `ok`, else the refusal.
async fn ask(
    session: &zenoh::Session,
    key: &str,
    payload: String,
    nobody: &str,
) -> Result<serde_json::Value, Refused> {
    let replies = session
        .get(key)
        .payload(payload)
        .timeout(REPLY_TIMEOUT)
        .await
        .map_err(|e| Refused::unanswered(format!("cannot send: {e}")))?;
    let Ok(reply) = replies.recv_async().await else {
        return Err(Refused::unanswered(nobody));
    };
    let sample = reply.result().map_err(|e| {
        Refused::unanswered(format!(
            "error reply: {}",
            e.payload().try_to_string().unwrap_or_default()
        ))
    })?;
    let v: serde_json::Value = decode(sample).map_err(Refused::unanswered)?;
    if v["ok"] == true {
        Ok(v)
    } else {
        Err(Refused::from_reply(&v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixture;

    #[test]
    fn the_lossless_path_keeps_the_newest_of_each_kind_and_stays_small() {
        let latest = Latest::default();
        let config = fixture::paper();
        for t in 0..1000 {
            latest.push(BusEvent::Info(Box::new(fixture::info(
                &config,
                f64::from(t),
            ))));
            latest.push(BusEvent::Token("laser/u/alive/twin".into(), t % 2 == 0));
        }
        // A peer declaring tokens in a flood cannot grow it without bound.
        for k in 0..10_000 {
            latest.push(BusEvent::Token(format!("laser/u/alive/bridge/{k}"), true));
        }
        let events = latest.take();
        assert!(events.len() <= MAX_TOKENS + 1, "{}", events.len());
        // The twin's last word (gone) and the newest info are there.
        assert!(events.contains(&BusEvent::Token("laser/u/alive/twin".into(), false)));
        let infos: Vec<f64> = events
            .iter()
            .filter_map(|e| match e {
                BusEvent::Info(i) => Some(i.t_s),
                _ => None,
            })
            .collect();
        assert_eq!(infos, [999.0]);
        assert!(latest.take().is_empty(), "taken once");
        // Misses add up to one event.
        for n in [2, 5, 1] {
            latest.push(BusEvent::Missed(n));
        }
        assert_eq!(latest.take(), [BusEvent::Missed(8)]);
    }
}
