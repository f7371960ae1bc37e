//! The bridge's hub: one task that decodes, checks and counts each
//! input per source, republishes it, keeps presence tokens and the
//! status, and compares the hardware with the model.

use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Result;
use laser_bus::hw::{BridgeMode, BridgeStatus, Presence, Residual};
use laser_bus::{Keys, StateMsg};
use laser_kit::connect::zerr;
use zenoh::Wait;
use zenoh::bytes::Encoding;

use super::inputs::{BRIDGED, BusKey, Drops, Input, Raw};
use crate::decode::{DecodeError, bus_amp, bus_camera, json_line};
use crate::{Follower, Layout, Sample, Shadow, Source};

/// Residuals go out at most this often (plus one per camera frame).
const RESIDUAL_EVERY_S: f64 = 0.005;

/// The twin's dot over its last seconds, from its state stream.
type TwinDot = Arc<Mutex<Shadow>>;

/// Decodes what an input handed over (after the rate limit).
fn decode(raw: Raw, layout: Option<&Layout>) -> Result<Vec<Sample>, DecodeError> {
    match raw {
        Raw::Json(bytes) => json_line(&bytes).map(|s| vec![s]),
        Raw::Binary(bytes) => match layout {
            Some(layout) => layout.binary(&bytes),
            None => Err(DecodeError::Malformed("no layout for binary frames".into())),
        },
        Raw::Bus(BusKey::Amp(axis), bytes) => bus_amp(axis, &bytes).map(|s| vec![s]),
        Raw::Bus(BusKey::Camera, bytes) => bus_camera(&bytes).map(|s| vec![s]),
        Raw::Decoded(d) => d,
        Raw::Restart => Ok(Vec::new()),
    }
}

pub(super) struct Hub {
    session: zenoh::Session,
    keys: Keys,
    mode: BridgeMode,
    sources: Vec<Source>,
    layouts: Vec<Option<Layout>>,
    follower: Follower,
    tokens: Vec<Option<zenoh::liveliness::LivelinessToken>>,
    last_residual_s: f64,
    twin_dot_px: TwinDot,
    cm_per_px: f64,
    /// The source whose telemetry the model follows: the first to be
    /// live, until it goes stale.
    primary: Option<usize>,
    model: twin::Config,
    last_status: Duration,
    publishers: HashMap<String, zenoh::pubsub::Publisher<'static>>,
    /// What the inputs dropped (a full queue), not yet counted.
    drops: Drops,
    /// Whether the twin's dot was fresh at the last shadow comparison.
    twin_live: bool,
}

impl Hub {
    pub(super) fn new(
        session: &zenoh::Session,
        keys: &Keys,
        mode: BridgeMode,
        model: &twin::Config,
        sources: Vec<Source>,
        layouts: Vec<Option<Layout>>,
        (stale, drops): (Duration, Drops),
    ) -> Result<Self> {
        Ok(Self {
            twin_dot_px: Arc::new(Mutex::new(Shadow::new(sources.len(), stale))),
            session: session.clone(),
            keys: keys.clone(),
            mode,
            tokens: sources.iter().map(|_| None).collect(),
            sources,
            layouts,
            follower: Follower::new(model)?,
            last_residual_s: f64::NEG_INFINITY,
            cm_per_px: model.screen.cm_per_px(),
            primary: None,
            model: *model,
            last_status: Duration::ZERO,
            publishers: HashMap::new(),
            drops,
            twin_live: true,
        })
    }

    /// Shadow mode: the twin's dot, from its state stream, with its time
    /// and when it arrived (`start` is the hub's time 0).
    pub(super) async fn shadow_input(
        &self,
        session: &zenoh::Session,
        keys: &Keys,
        start: Instant,
    ) -> Result<zenoh::pubsub::Subscriber<()>> {
        let shadow = self.twin_dot_px.clone();
        let px = self.cm_per_px;
        session
            .declare_subscriber(keys.state())
            .callback(move |s| {
                let now = start.elapsed();
                if let Ok(st) = serde_json::from_slice::<StateMsg>(&s.payload().to_bytes())
                    && let Ok(mut shadow) = shadow.lock()
                {
                    shadow.twin_state(
                        now,
                        st.t_s,
                        st.yaw.dot_cm.map(|c| c / px),
                        st.pitch.dot_cm.map(|c| c / px),
                    );
                }
            })
            .await
            .map_err(|e| zerr(&e))
    }

    /// Publishes on `key` through a publisher declared once; a put does
    /// not wait (congestion drops rather than blocks).
    async fn put(&mut self, key: &str, json: Vec<u8>, bridged: bool) {
        if !self.publishers.contains_key(key) {
            match self
                .session
                .declare_publisher(key.to_owned())
                .encoding(Encoding::APPLICATION_JSON)
                .await
            {
                Ok(p) => {
                    self.publishers.insert(key.to_owned(), p);
                }
                Err(e) => {
                    tracing::warn!(%key, error = %e, "cannot publish");
                    return;
                }
            }
        }
        let Some(publisher) = self.publishers.get(key) else {
            return;
        };
        let mut put = publisher.put(json).timestamp(self.session.new_timestamp());
        if bridged {
            put = put.attachment(BRIDGED);
        }
        if let Err(e) = put.wait() {
            tracing::warn!(%key, error = %e, "cannot publish");
        }
    }

    /// Takes one input; the samples accepted from the source the model
    /// follows (the hardware's telemetry for the gain watch).
    pub(super) async fn take(&mut self, input: Input, now: Duration) -> Vec<Sample> {
        let id = input.source;
        if let Raw::Restart = input.raw {
            self.sources[id].restart_clock();
            return Vec::new();
        }
        let was = self.sources[id].presence(now);
        let layout = self.layouts[id].as_ref();
        let Ok(accepted) = self.sources[id].take(now, || decode(input.raw, layout)) else {
            return Vec::new();
        };
        let samples = accepted.samples;
        if accepted.restarted {
            // The hardware's clock started again: so does the model.
            if self.primary == Some(id)
                && let Ok(f) = Follower::new(&self.model)
            {
                self.follower = f;
            }
            if let Ok(mut shadow) = self.twin_dot_px.lock() {
                shadow.restart_source(id);
            }
        }
        if was != Presence::Live {
            self.presence_changed(id, Presence::Live).await;
            self.status(now).await;
        }
        let primary_live = self
            .primary
            .is_some_and(|p| self.sources[p].presence(now) == Presence::Live);
        if !primary_live && self.primary != Some(id) {
            // Another clock: the model starts again from rest.
            self.primary = Some(id);
            if let Ok(f) = Follower::new(&self.model) {
                self.follower = f;
            }
        }
        let follow = self.primary == Some(id);
        // Telemetry that did not come from the bus goes onto it.
        let republish = self.sources[id].name() != "zenoh";
        for s in &samples {
            if republish {
                let (key, json) = match s {
                    Sample::Amp(axis, a) => (self.keys.hw_amp(*axis), serde_json::to_vec(a)),
                    Sample::Camera(c) => (self.keys.hw_camera(), serde_json::to_vec(c)),
                };
                if let Ok(json) = json {
                    self.put(&key, json, true).await;
                }
            }
            let residual = match self.mode {
                BridgeMode::Follow if follow => Some(self.follower.take(s)),
                BridgeMode::Follow => None,
                BridgeMode::Shadow => self.shadow(id, now, s),
            };
            if let Some(r) = residual {
                let camera = matches!(s, Sample::Camera(_));
                if camera
                    || r.t_s - self.last_residual_s >= RESIDUAL_EVERY_S
                    || r.t_s < self.last_residual_s
                {
                    self.last_residual_s = r.t_s;
                    if let Ok(json) = serde_json::to_vec(&r) {
                        let key = self.keys.bridge_residual();
                        self.put(&key, json, false).await;
                    }
                }
            }
        }
        if follow { samples } else { Vec::new() }
    }

    /// Shadow mode: a camera frame against the twin's dot at its capture
    /// time (none once the twin's dot has expired, which is said once).
    fn shadow(&mut self, id: usize, now: Duration, s: &Sample) -> Option<Residual> {
        let mut shadow = self.twin_dot_px.lock().ok()?;
        let c = match s {
            Sample::Camera(c) => c,
            Sample::Amp(_, a) => {
                shadow.amp(id, now, a.t_s);
                return None;
            }
        };
        let live = shadow.twin_live(now);
        let residual = shadow.camera(id, now, c);
        drop(shadow);
        if live != self.twin_live {
            self.twin_live = live;
            if live {
                tracing::info!("the twin's state is back: shadow residuals resume");
            } else {
                tracing::warn!(
                    "no twin state within the stale time: shadow residuals have no prediction"
                );
            }
        }
        Some(residual)
    }

    async fn presence_changed(&mut self, id: usize, now: Presence) {
        match now {
            Presence::Live if self.tokens[id].is_none() => {
                let key = self.keys.alive_bridge(self.sources[id].name());
                match self.session.liveliness().declare_token(key).await {
                    Ok(t) => self.tokens[id] = Some(t),
                    Err(e) => tracing::warn!(error = %e, "cannot declare a liveliness token"),
                }
            }
            Presence::Live => {}
            Presence::Stale | Presence::Absent => self.tokens[id] = None,
        }
    }

    /// Sources that went stale lose their token; the status goes out when
    /// one did or when `every` has passed since the last.
    pub(super) async fn check(&mut self, now: Duration, every: Duration) {
        let mut changed = false;
        for id in 0..self.sources.len() {
            let p = self.sources[id].presence(now);
            if p != Presence::Live && self.tokens[id].is_some() {
                self.presence_changed(id, p).await;
                changed = true;
            }
        }
        if changed || now.saturating_sub(self.last_status) >= every {
            self.status(now).await;
        }
    }

    pub(super) async fn status(&mut self, now: Duration) {
        self.last_status = now;
        for (source, dropped) in self.sources.iter_mut().zip(self.drops.iter()) {
            source.count_queue_full(dropped.swap(0, Ordering::Relaxed));
        }
        let status = BridgeStatus {
            mode: self.mode,
            uptime_s: now.as_secs_f64(),
            sources: self.sources.iter().map(|s| s.status(now)).collect(),
        };
        if let Ok(json) = serde_json::to_vec(&status) {
            let key = self.keys.bridge_status();
            self.put(&key, json, false).await;
        }
    }
}
