//! The bridge's core: one task that decodes, checks and counts each
//! input per source, republishes it, keeps presence tokens and the
//! status, and compares the hardware with the model.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Result;
use twin::bus::connect::zerr;
use twin::bus::hw::{AxisResidual, BridgeMode, BridgeStatus, Presence, Residual};
use twin::bus::{Keys, StateMsg};
use zenoh::Wait;
use zenoh::bytes::Encoding;

use super::inputs::{BRIDGED, Input, Raw};
use crate::decode::{DecodeError, json_line};
use crate::{Follower, Layout, Sample, Source};

/// Residuals go out at most this often (plus one per camera frame).
const RESIDUAL_EVERY_S: f64 = 0.005;

/// The twin's dot (x px, y px), from its state stream.
type TwinDot = Arc<Mutex<Option<(Option<f64>, Option<f64>)>>>;

pub struct Core {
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
}

impl Core {
    pub fn new(
        session: &zenoh::Session,
        keys: &Keys,
        mode: BridgeMode,
        model: &twin::Config,
        sources: Vec<Source>,
        layouts: Vec<Option<Layout>>,
    ) -> Result<Self> {
        Ok(Self {
            session: session.clone(),
            keys: keys.clone(),
            mode,
            tokens: sources.iter().map(|_| None).collect(),
            sources,
            layouts,
            follower: Follower::new(model)?,
            last_residual_s: f64::NEG_INFINITY,
            twin_dot_px: Arc::default(),
            cm_per_px: model.screen.cm_per_px(),
            primary: None,
            model: *model,
            last_status: Duration::ZERO,
            publishers: HashMap::new(),
        })
    }

    /// Shadow mode: the twin's dot, from its state stream.
    pub async fn shadow_input(
        &self,
        session: &zenoh::Session,
        keys: &Keys,
    ) -> Result<zenoh::pubsub::Subscriber<()>> {
        let latest = self.twin_dot_px.clone();
        let px = self.cm_per_px;
        session
            .declare_subscriber(keys.state())
            .callback(move |s| {
                if let Ok(st) = serde_json::from_slice::<StateMsg>(&s.payload().to_bytes())
                    && let Ok(mut l) = latest.lock()
                {
                    *l = Some((
                        st.yaw.dot_cm.map(|c| c / px),
                        st.pitch.dot_cm.map(|c| c / px),
                    ));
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
                    eprintln!("laser bridge: cannot publish {key}: {e}");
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
            eprintln!("laser bridge: cannot publish {key}: {e}");
        }
    }

    pub async fn take(&mut self, input: Input, now: Duration) {
        let id = input.source;
        let decoded = match input.raw {
            Raw::Restart => {
                self.sources[id].restart_clock();
                return;
            }
            Raw::Json(bytes) => json_line(&bytes).map(|s| vec![s]),
            Raw::Binary(bytes) => match &self.layouts[id] {
                Some(layout) => layout.binary(&bytes),
                None => Err(DecodeError::Malformed("no layout for binary frames".into())),
            },
            Raw::Decoded(d) => d,
        };
        let was = self.sources[id].presence(now);
        let Ok(samples) = self.sources[id].take(now, decoded) else {
            return;
        };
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
                BridgeMode::Shadow => self.shadow(s),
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
    }

    fn shadow(&self, s: &Sample) -> Option<Residual> {
        let Sample::Camera(c) = s else { return None };
        let (x, y) = (*self.twin_dot_px.lock().ok()?)?;
        let axis = |m: Option<f64>, p: Option<f64>| AxisResidual {
            px_measured: m,
            px_predicted: p,
            px_residual: m.zip(p).map(|(m, p)| m - p),
            ..Default::default()
        };
        Some(Residual {
            t_s: c.t_s,
            mode: BridgeMode::Shadow,
            yaw: axis(c.x_px, x),
            pitch: axis(c.y_px, y),
        })
    }

    async fn presence_changed(&mut self, id: usize, now: Presence) {
        match now {
            Presence::Live if self.tokens[id].is_none() => {
                let key = self.keys.alive_bridge(self.sources[id].name());
                match self.session.liveliness().declare_token(key).await {
                    Ok(t) => self.tokens[id] = Some(t),
                    Err(e) => eprintln!("laser bridge: cannot declare a liveliness token: {e}"),
                }
            }
            Presence::Live => {}
            Presence::Stale | Presence::Absent => self.tokens[id] = None,
        }
    }

    /// Sources that went stale lose their token; the status goes out when
    /// one did or when `every` has passed since the last.
    pub async fn check(&mut self, now: Duration, every: Duration) {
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

    pub async fn status(&mut self, now: Duration) {
        self.last_status = now;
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
