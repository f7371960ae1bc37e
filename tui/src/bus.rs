//! The dashboard's side of the bus: subscriptions that turn samples into
//! events, and commands sent without blocking the screen.

use std::time::Duration;

use anyhow::Result;
use serde::de::DeserializeOwned;
use tokio::sync::mpsc::Sender;
use twin::Analysis;
use twin::bus::hw::{HwCamera, Residual};
use twin::bus::{Command, Keys, RunRequest, StateMsg, StepRequest, TwinInfo};
use zenoh::sample::{Sample, SampleKind};

use crate::app::{Action, Asked, BusEvent};

/// How long a command waits for the twin's reply.
const REPLY_TIMEOUT: Duration = Duration::from_secs(5);

/// The subscriptions, kept alive while the dashboard runs.
pub struct Bus {
    session: zenoh::Session,
    keys: Keys,
    events: Sender<BusEvent>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

fn decode<T: DeserializeOwned>(sample: &Sample) -> Result<T, String> {
    let bytes = sample.payload().to_bytes();
    serde_json::from_slice(&bytes).map_err(|e| e.to_string())
}

fn zerr(e: zenoh::Error) -> anyhow::Error {
    let text = e.to_string();
    anyhow::anyhow!("{}", text.split(" at /").next().unwrap_or(&text).trim_end())
}

/// A subscriber whose samples become events; unreadable ones are reported.
async fn subscribe<T: DeserializeOwned + 'static>(
    session: &zenoh::Session,
    key: String,
    events: &Sender<BusEvent>,
    wrap: fn(T) -> BusEvent,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let tx = events.clone();
    session
        .declare_subscriber(key)
        .callback(move |sample| {
            let event = match decode::<T>(&sample) {
                Ok(v) => wrap(v),
                Err(e) => BusEvent::BadPayload(sample.key_expr().to_string(), e),
            };
            // A full queue means the screen is behind: the newest states
            // will come; nothing here may block the session.
            let _ = tx.try_send(event);
        })
        .await
        .map_err(zerr)
}

impl Bus {
    /// Subscribes to the unit's state, info, analyses and liveliness.
    pub async fn start(
        session: zenoh::Session,
        keys: Keys,
        events: Sender<BusEvent>,
    ) -> Result<Self> {
        let mut subscribers = vec![
            subscribe::<StateMsg>(&session, keys.state(), &events, |s| {
                BusEvent::State(Box::new(s))
            })
            .await?,
            subscribe::<TwinInfo>(&session, keys.info(), &events, |i| {
                BusEvent::Info(Box::new(i))
            })
            .await?,
            subscribe::<Analysis>(&session, keys.analysis_all(), &events, |a| {
                BusEvent::Analysis(Box::new(a))
            })
            .await?,
            subscribe::<HwCamera>(&session, keys.hw_camera(), &events, BusEvent::Camera).await?,
            subscribe::<Residual>(
                &session,
                keys.bridge_residual(),
                &events,
                BusEvent::Residual,
            )
            .await?,
        ];
        let tx = events.clone();
        let tokens = session
            .liveliness()
            .declare_subscriber(keys.alive_all())
            .history(true)
            .callback(move |sample| {
                let present = sample.kind() == SampleKind::Put;
                let _ = tx.try_send(BusEvent::Token(sample.key_expr().to_string(), present));
            })
            .await
            .map_err(zerr)?;
        subscribers.push(tokens);
        let bus = Self {
            session,
            keys,
            events,
            _subscribers: subscribers,
        };
        bus.refresh();
        Ok(bus)
    }

    /// Asks the twin for its info and analyses (at start, and when it
    /// comes back).
    pub fn refresh(&self) {
        for key in [self.keys.info(), self.keys.analysis_all()] {
            let session = self.session.clone();
            let tx = self.events.clone();
            tokio::spawn(async move {
                let Ok(replies) = session.get(key).timeout(REPLY_TIMEOUT).await else {
                    return;
                };
                while let Ok(reply) = replies.recv_async().await {
                    let Ok(sample) = reply.result() else { continue };
                    let event = if sample.key_expr().as_str().ends_with("/twin/info") {
                        decode::<TwinInfo>(sample).map(|i| BusEvent::Info(Box::new(i)))
                    } else {
                        decode::<Analysis>(sample).map(|a| BusEvent::Analysis(Box::new(a)))
                    };
                    let event = event
                        .unwrap_or_else(|e| BusEvent::BadPayload(sample.key_expr().to_string(), e));
                    let _ = tx.send(event).await;
                }
            });
        }
    }

    /// The number of peers and routers the session sees.
    pub async fn peers(&self) -> usize {
        let info = self.session.info();
        info.peers_zid().await.count() + info.routers_zid().await.count()
    }

    /// Sends a command; its reply comes back as an event.
    pub fn send(&self, action: Action) {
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
            // Not for the twin.
            Action::ToggleRecording | Action::Replay(_) => return,
        };
        let key = self.keys.cmd(command);
        let session = self.session.clone();
        let tx = self.events.clone();
        tokio::spawn(async move {
            let outcome = ask(&session, &key, payload.to_string()).await;
            let _ = tx.send(BusEvent::Reply(asked, outcome)).await;
        });
    }
}

/// A get with a JSON payload: the reply if `ok`, else the reason.
async fn ask(
    session: &zenoh::Session,
    key: &str,
    payload: String,
) -> Result<serde_json::Value, String> {
    let replies = session
        .get(key)
        .payload(payload)
        .timeout(REPLY_TIMEOUT)
        .await
        .map_err(|e| format!("cannot send: {e}"))?;
    let Ok(reply) = replies.recv_async().await else {
        return Err("no twin answered".into());
    };
    let sample = reply.result().map_err(|e| {
        format!(
            "error reply: {}",
            e.payload().try_to_string().unwrap_or_default()
        )
    })?;
    let v: serde_json::Value = decode(sample)?;
    if v["ok"] == true {
        Ok(v)
    } else {
        Err(v["error"]
            .as_str()
            .unwrap_or("refused without a reason")
            .to_owned())
    }
}
