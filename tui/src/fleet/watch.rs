//! The fleet's side of the bus: every unit's tokens, infos, analyses,
//! locks and states feed one [`Fleet`]; `laser fleet` and the dashboard's
//! fleet view read its rows.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use anyhow::Result;
use laser_bus::lock::LockMsg;
use laser_bus::{StateMsg, TwinInfo};
use laser_kit::connect::zerr;
use serde::de::DeserializeOwned;
use twin::Analysis;
use zenoh::sample::{Sample, SampleKind};

use super::{Fleet, Row};

/// What twins publish now and then, asked of them all.
const ASKED: [&str; 3] = [
    "laser/*/twin/info",
    "laser/*/twin/analysis/*",
    "laser/*/twin/lock",
];

type Shared = Arc<Mutex<Fleet>>;

/// Every unit on the bus, as long as it is kept.
pub struct Watch {
    session: zenoh::Session,
    fleet: Shared,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

fn decode<T: DeserializeOwned>(sample: &Sample) -> Option<T> {
    serde_json::from_slice(&sample.payload().to_bytes()).ok()
}

/// Feeds `fleet` with what `sample` says; what cannot be read is left out
/// (the unit's own dashboard says why).
fn take(fleet: &Shared, sample: &Sample) {
    let key = sample.key_expr().as_str();
    // Decoded before the lock: the screen reads the rows under it.
    if key.ends_with("/twin/state") {
        if let Some(s) = decode::<StateMsg>(sample) {
            lock(fleet).on_state(key, &s);
        }
    } else if key.ends_with("/twin/info") {
        if let Some(i) = decode::<TwinInfo>(sample) {
            lock(fleet).on_info(i);
        }
    } else if key.ends_with("/twin/lock") {
        if let Some(l) = decode::<LockMsg>(sample) {
            lock(fleet).on_lock(l);
        }
    } else if key.contains("/twin/analysis/")
        && let Some(a) = decode::<Analysis>(sample)
    {
        lock(fleet).on_analysis(key, a);
    }
}

fn lock(fleet: &Shared) -> std::sync::MutexGuard<'_, Fleet> {
    fleet.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Watch {
    /// Subscribes to every unit: tokens (with history), states, infos,
    /// analyses, locks.
    pub async fn start(session: &zenoh::Session) -> Result<Self> {
        let fleet = Shared::default();
        let f = fleet.clone();
        let tokens = session
            .liveliness()
            .declare_subscriber("laser/*/alive/**")
            .history(true)
            .callback(move |s| {
                let present = s.kind() == SampleKind::Put;
                f.lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .on_token(s.key_expr().as_str(), present);
            })
            .await
            .map_err(|e| zerr(&e))?;
        let mut subscribers = vec![tokens];
        for key in std::iter::once("laser/*/twin/state").chain(ASKED) {
            let f = fleet.clone();
            subscribers.push(
                session
                    .declare_subscriber(key)
                    .callback(move |s| take(&f, &s))
                    .await
                    .map_err(|e| zerr(&e))?,
            );
        }
        Ok(Self {
            session: session.clone(),
            fleet,
            _subscribers: subscribers,
        })
    }

    /// One row per unit, by name.
    #[must_use]
    pub fn rows(&self) -> Vec<Row> {
        self.fleet
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .rows()
    }

    /// How many units are left out of the rows (beyond
    /// [`super::MAX_UNITS`]).
    #[must_use]
    pub fn left_out(&self) -> usize {
        self.fleet
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .left_out()
    }

    /// Asks every twin for its info, analyses and lock (the answers find
    /// the units whose tokens have arrived); returns once all answered or
    /// `timeout` passed.
    pub async fn ask(&self, timeout: Duration) {
        ask(&self.session, &self.fleet, timeout).await;
    }

    /// [`Watch::ask`] on a task of its own, for a screen that must not
    /// wait.
    pub fn ask_in_background(&self, timeout: Duration) {
        let (session, fleet) = (self.session.clone(), self.fleet.clone());
        tokio::spawn(async move { ask(&session, &fleet, timeout).await });
    }
}

async fn ask(session: &zenoh::Session, fleet: &Shared, timeout: Duration) {
    for key in ASKED {
        let Ok(replies) = session
            .get(key)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(timeout)
            .await
        else {
            continue;
        };
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                take(fleet, s);
            }
        }
    }
}
