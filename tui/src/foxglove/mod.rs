//! `laser foxglove`: the bus in Foxglove's WebSocket protocol, so that
//! Foxglove (and Lichtblick, and any client of the protocol) watches a
//! running unit and edits its gains.
//!
//! Every key of the watched units is a channel named after it with a
//! leading slash (`/laser/gm6/twin/state`), JSON with the schema the bus
//! publishes, its log time the sample's own timestamp. A channel nobody
//! subscribes to costs a map lookup. Each unit is also drawn in 3D, and its
//! camera's preview is an image with what the tracker saw (subscribed only
//! while a client watches it); the bus's time is the clients' clock. The
//! gains and the aim point are parameters (`params.rs`) and the twin's
//! commands services (`services.rs`), sent with their author so that the
//! twin's checks, the guard and the lock apply as for the dashboard.

pub mod bench;
mod params;
mod services;

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use foxglove::Channel;
use foxglove::messages::{FrameTransforms, ImageAnnotations, RawImage, SceneUpdate};
use foxglove::websocket::Capability;
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema, WebSocketServer};
use laser_bus::StateMsg;
use laser_bus::hw::HwCameraPreview;
use laser_kit::connect::{BusArgs, runtime, zerr};
use laser_kit::outln;
use recordings::camera_image as camera;
use recordings::scene;

use params::{Known, Params, parameters, read_info, take_aim, take_info};
use services::services;

/// Arguments of `laser foxglove`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// How to reach the bus, and the unit to watch.
    #[command(flatten)]
    pub bus: BusArgs,
    /// Where Foxglove clients connect (the bus's own `--listen` is Zenoh's).
    /// Anyone who reaches this port acts with this process's bus account.
    #[arg(long, value_name = "ADDR:PORT", default_value = "127.0.0.1:8765")]
    pub ws: String,
    /// Watch every unit on the bus, not only `--unit`.
    #[arg(long)]
    pub all_units: bool,
    /// Channels only: no parameters, nothing sent to the twin.
    #[arg(long)]
    pub read_only: bool,
    /// Messages queued for each client at most. A client that falls
    /// behind loses the oldest of its channels' messages; one that reads
    /// nothing at all is dropped once this many of the server's own
    /// (its clock, 50 a second; parameters; statuses) wait for it. At
    /// most 65536.
    #[arg(long, value_name = "N", default_value_t = 1024)]
    pub backlog: usize,
    /// Stop after this many seconds.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
}

/// How long a gain set waits for the twin's answer.
const REPLY_TIMEOUT: Duration = Duration::from_secs(5);

/// Shortest time between two updates of the aim point's parameters.
const AIM_EVERY: Duration = Duration::from_millis(100);

/// The author of what Foxglove client `client` sends: this process's bus
/// account when it has one (the twin then takes `zenoh:<account>` from
/// the account's own command key, and keeps where it came from), else
/// `foxglove:client N` as a claim.
fn author(bus: &BusArgs, client: foxglove::remote_common::ClientId) -> laser_bus::lock::Who {
    let n = u32::from(client);
    let mut who = bus.who(&format!("foxglove client {n}"));
    if who.account().is_none() {
        who.name = format!("foxglove:client {n}");
    }
    who
}

/// `request` on `key`: the first reply's bytes (accepted or refused), or
/// why there is none.
async fn request_reply(
    session: &zenoh::Session,
    key: &str,
    request: &serde_json::Value,
) -> Result<Vec<u8>, String> {
    let replies = session
        .get(key)
        .payload(request.to_string())
        .timeout(REPLY_TIMEOUT)
        .await
        .map_err(|e| format!("cannot send: {e}"))?;
    let reply = replies
        .recv_async()
        .await
        .map_err(|_| format!("no reply on {key}"))?;
    Ok(match reply.result() {
        Ok(s) => s.payload().to_bytes().into_owned(),
        Err(e) => e.payload().to_bytes().into_owned(),
    })
}

/// One watched unit: its 3D channels, its camera's channels and what was
/// last told of it.
struct Unit {
    name: String,
    frames: Channel<FrameTransforms>,
    scene: Channel<SceneUpdate>,
    image: Channel<RawImage>,
    annotations: Channel<ImageAnnotations>,
    /// The camera's preview as it is (`/laser/<unit>/hw/camera/preview`).
    preview: Option<Arc<RawChannel>>,
    /// The preview's key, subscribed only while a client watches one of
    /// the camera's channels (the camera sends previews only while
    /// someone subscribes).
    preview_sub: Option<zenoh::pubsub::Subscriber<()>>,
    /// Why the last preview could not be drawn (said once per reason).
    bad_preview: Option<String>,
    screen: twin::ScreenParams,
    /// States since the last drawn (the scene is drawn at a quarter of
    /// the state rate).
    skipped: u32,
    /// When the aim point was last told, and whether a move is untold.
    aim_told: (tokio::time::Instant, bool),
}

impl Unit {
    fn new(name: &str, channels: &mut HashMap<String, Arc<RawChannel>>) -> Self {
        Self {
            name: name.to_owned(),
            frames: ChannelBuilder::new(scene::frames_topic(name)).build(),
            scene: ChannelBuilder::new(scene::scene_topic(name)).build(),
            image: ChannelBuilder::new(camera::image_topic(name)).build(),
            annotations: ChannelBuilder::new(camera::annotations_topic(name)).build(),
            preview: channel(channels, &format!("laser/{name}/hw/camera/preview")),
            preview_sub: None,
            bad_preview: None,
            screen: twin::ScreenParams::PAPER,
            skipped: 0,
            aim_told: (tokio::time::Instant::now(), false),
        }
    }

    /// Draws `state` when someone watches, at most every 4th state.
    fn take(&mut self, state: &StateMsg, log_time: Option<u64>) {
        self.skipped += 1;
        if self.skipped < 4 || !(self.frames.has_sinks() || self.scene.has_sinks()) {
            return;
        }
        self.skipped = 0;
        let ns = log_time.unwrap_or_else(now_ns);
        let t = scene::timestamp(ns);
        let meta = PartialMetadata { log_time: Some(ns) };
        self.frames
            .log_with_meta(&scene::frames(&self.name, state, t), meta);
        self.scene
            .log_with_meta(&scene::scene(&self.name, state, &self.screen, t), meta);
    }

    /// Draws a camera preview over which its annotations go.
    fn take_preview(&mut self, bytes: &[u8], log_time: Option<u64>) {
        if !(self.image.has_sinks() || self.annotations.has_sinks()) {
            return;
        }
        let ns = log_time.unwrap_or_else(now_ns);
        let t = scene::timestamp(ns);
        let meta = PartialMetadata { log_time: Some(ns) };
        let drawn = serde_json::from_slice::<HwCameraPreview>(bytes)
            .map_err(|e| format!("not a preview: {e}"))
            .and_then(|p| {
                let image = camera::image(&self.name, &p, t).map_err(|e| e.to_string())?;
                Ok((image, camera::annotations(&p, t)))
            });
        match drawn {
            Ok((image, annotations)) => {
                self.image.log_with_meta(&image, meta);
                self.annotations.log_with_meta(&annotations, meta);
                self.bad_preview = None;
            }
            Err(why) => {
                if self.bad_preview.as_ref() != Some(&why) {
                    tracing::warn!("laser/{}/hw/camera/preview: {why}", self.name);
                    self.bad_preview = Some(why);
                }
            }
        }
    }

    /// Whether a client watches the camera.
    fn camera_watched(&self) -> bool {
        self.image.has_sinks()
            || self.annotations.has_sinks()
            || self.preview.as_ref().is_some_and(|c| c.has_sinks())
    }
}

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .ok()
        .and_then(|d| u64::try_from(d.as_nanos()).ok())
        .unwrap_or(0)
}

/// The channel of `key`, made when first seen.
fn channel(channels: &mut HashMap<String, Arc<RawChannel>>, key: &str) -> Option<Arc<RawChannel>> {
    if let Some(c) = channels.get(key) {
        return Some(c.clone());
    }
    let mut b = ChannelBuilder::new(format!("/{key}")).message_encoding("json");
    if let Some(s) = laser_bus::schema::for_key(key) {
        b = b.schema(Schema::new(s.name, "jsonschema", s.json.into_bytes()));
    }
    match b.build_raw() {
        Ok(c) => {
            channels.insert(key.to_owned(), c.clone());
            Some(c)
        }
        Err(e) => {
            tracing::warn!("{key}: no Foxglove channel: {e}");
            None
        }
    }
}

/// What is subscribed under a unit's `prefix` (`laser/gm6`, or `laser/*`
/// for every unit): every key but the camera's preview, which a
/// subscription would have the camera send all the time (it is
/// subscribed only while a client watches the camera).
fn watched(prefix: &str) -> Vec<String> {
    [
        "twin/**",
        "bridge/**",
        "hw/*",
        "hw/amp/**",
        "hw/cmd/**",
        "hw/controller/**",
        "hw/camera/status",
        "hw/camera/truth",
    ]
    .iter()
    .map(|k| format!("{prefix}/{k}"))
    .collect()
}

/// A sample as the loop takes it.
type Sample = zenoh::sample::Sample;

/// Where the subscriptions put their samples for the loop, and how many
/// they dropped because the loop was [`QUEUE`] behind (the bus never
/// waits for this process).
#[derive(Clone)]
struct Feed {
    tx: tokio::sync::mpsc::Sender<Sample>,
    dropped: Arc<std::sync::atomic::AtomicU64>,
}

/// Subscribes to `key`, each sample into `feed`.
async fn subscribe(
    session: &zenoh::Session,
    key: String,
    feed: &Feed,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let feed = feed.clone();
    session
        .declare_subscriber(key)
        .callback(move |s| {
            if feed.tx.try_send(s).is_err() {
                feed.dropped
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
        })
        .await
        .map_err(|e| zerr(&e))
}

/// The largest `--backlog`: a client that falls behind then holds some
/// hundred MB of states at most.
const MAX_BACKLOG: usize = 65_536;

/// Samples waiting for the loop, at most.
const QUEUE: usize = 4096;

/// Shortest time between two broadcasts of the bus's time.
const TIME_EVERY: Duration = Duration::from_millis(20);

/// Shortest time between two warnings of samples dropped.
const DROPS_EVERY: Duration = Duration::from_secs(10);

/// How often the loop looks at who watches the camera.
const WATCH_EVERY: Duration = Duration::from_millis(250);

/// Runs `laser foxglove`.
pub fn run(args: &Args) -> Result<()> {
    runtime()?.block_on(serve(args))
}

async fn serve(args: &Args) -> Result<()> {
    let (host, port) = args
        .ws
        .rsplit_once(':')
        .and_then(|(h, p)| {
            Some((
                h.trim_matches(['[', ']']).to_owned(),
                p.parse::<u16>().ok()?,
            ))
        })
        .with_context(|| format!("--ws {}: not ADDR:PORT", args.ws))?;
    if !(1..=MAX_BACKLOG).contains(&args.backlog) {
        anyhow::bail!(
            "--backlog {}: from 1 to {MAX_BACKLOG} messages (each client may hold that many \
             of each of its two queues)",
            args.backlog
        );
    }
    let local = host == "127.0.0.1" || host == "localhost" || host == "::1";
    if !local {
        tracing::warn!(
            "--ws {}: anyone who reaches this port acts with this process's bus account{}",
            args.ws,
            if args.read_only {
                " (read-only: channels only)"
            } else {
                "; --read-only serves channels only"
            }
        );
    }
    let keys = args.bus.keys()?;
    let session = args.bus.open().await?;
    let known: Known = Arc::default();
    let mut server = WebSocketServer::new()
        .name(format!("laser-twin {}", keys.unit()))
        .bind(host, port)
        .message_backlog_size(args.backlog)
        .supported_encodings(["json"]);
    if args.read_only {
        server = server.capabilities([Capability::Time]);
    } else {
        server = server
            .capabilities([
                Capability::Time,
                Capability::Parameters,
                Capability::Services,
            ])
            .services(services(keys.unit(), &session, &args.bus)?)
            .parameter_handler(Arc::new(Params {
                known: known.clone(),
                session: session.clone(),
                rt: tokio::runtime::Handle::current(),
                bus: args.bus.clone(),
            }));
    }
    let handle = server
        .start()
        .await
        .context("cannot start the Foxglove server")?;
    let url = format!(
        "ws://{}:{}",
        args.ws.rsplit_once(':').map_or("", |h| h.0),
        handle.port()
    );
    outln!(
        "laser foxglove: {url} (open {} in Foxglove)",
        handle.app_url().with_websocket(url.clone())
    )?;
    let prefix = if args.all_units {
        "laser/*".to_owned()
    } else {
        keys.prefix().to_owned()
    };
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Sample>(QUEUE);
    let feed = Feed {
        tx,
        dropped: Arc::default(),
    };
    let mut dropped_told = (0, tokio::time::Instant::now());
    let mut subs = Vec::new();
    for key in watched(&prefix) {
        subs.push(subscribe(&session, key, &feed).await?);
    }
    let mut channels: HashMap<String, Arc<RawChannel>> = HashMap::new();
    let mut units: HashMap<String, Unit> = HashMap::new();
    // The gains in force now: the twins' info, asked for (it is put
    // again only every 2 s).
    if let Ok(replies) = session
        .get(format!("{prefix}/twin/info"))
        .timeout(Duration::from_secs(2))
        .await
    {
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result()
                && let Some(info) = read_info(&sample.payload().to_bytes())
            {
                take_info(&known, &info);
                units
                    .entry(info.unit.clone())
                    .or_insert_with(|| Unit::new(&info.unit, &mut channels))
                    .screen = info.config.screen;
            }
        }
    }
    if !args.all_units {
        units
            .entry(keys.unit().to_owned())
            .or_insert_with(|| Unit::new(keys.unit(), &mut channels));
    }
    let until = args
        .duration
        .map(|s| tokio::time::Instant::now() + Duration::from_secs_f64(s.max(0.0)));
    let mut watch = tokio::time::interval(WATCH_EVERY);
    watch.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    // The bus's time as the clients' clock: it also reaches a client
    // that reads nothing, whose queue then fills and which is dropped.
    let mut time_told = (tokio::time::Instant::now(), 0_u64);
    loop {
        let ended = async {
            match until {
                Some(t) => tokio::time::sleep_until(t).await,
                None => std::future::pending().await,
            }
        };
        let sample = tokio::select! {
            () = ended => break,
            _ = watch.tick() => {
                let dropped = feed.dropped.load(std::sync::atomic::Ordering::Relaxed);
                if dropped > dropped_told.0 && dropped_told.1.elapsed() >= DROPS_EVERY {
                    tracing::warn!(
                        "{} samples of the bus dropped before reaching the clients: \
                         this process fell {QUEUE} behind",
                        dropped - dropped_told.0
                    );
                    dropped_told = (dropped, tokio::time::Instant::now());
                }
                for unit in units.values_mut() {
                    let wanted = unit.camera_watched();
                    if wanted == unit.preview_sub.is_some() {
                        continue;
                    }
                    unit.preview_sub = if wanted {
                        let key = format!("laser/{}/hw/camera/preview", unit.name);
                        match subscribe(&session, key, &feed).await {
                            Ok(s) => Some(s),
                            Err(e) => {
                                tracing::warn!("laser/{}: cannot watch the camera: {e:#}", unit.name);
                                None
                            }
                        }
                    } else {
                        None
                    };
                }
                continue;
            }
            s = rx.recv() => s,
        };
        let Some(sample) = sample else { break };
        let key = sample.key_expr().as_str().to_owned();
        let bytes = sample.payload().to_bytes();
        let log_time = sample
            .timestamp()
            .map(|t| t.get_time().to_system_time())
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .and_then(|d| u64::try_from(d.as_nanos()).ok());
        if let Some(ns) = log_time
            && ns > time_told.1
            && time_told.0.elapsed() >= TIME_EVERY
        {
            handle.broadcast_time(ns);
            time_told = (tokio::time::Instant::now(), ns);
        }
        let name = key.split('/').nth(1).unwrap_or_default().to_owned();
        let unit = units
            .entry(name.clone())
            .or_insert_with(|| Unit::new(&name, &mut channels));
        if key.ends_with("/twin/info")
            && let Some(info) = read_info(&bytes)
        {
            unit.screen = info.config.screen;
            if let Some(now) = take_info(&known, &info)
                && !args.read_only
            {
                handle.publish_parameter_values(parameters(&info.unit, &now));
            }
        }
        if key.ends_with("/twin/state")
            && let Ok(state) = serde_json::from_slice::<StateMsg>(&bytes)
        {
            // The aim point's moves reach the clients at most ten times a
            // second (an excitation moves it with every state); the last
            // one always does.
            let moved = take_aim(&known, &name, &state).is_some();
            let (last, pending) = &mut unit.aim_told;
            *pending |= moved;
            if *pending && last.elapsed() >= AIM_EVERY && !args.read_only {
                let now = known.lock().ok().and_then(|k| k.get(&name).copied());
                if let Some(now) = now {
                    handle.publish_parameter_values(parameters(&name, &now));
                }
                (*last, *pending) = (tokio::time::Instant::now(), false);
            }
            unit.take(&state, log_time);
        }
        if key.ends_with("/hw/camera/preview") {
            unit.take_preview(&bytes, log_time);
        }
        let Some(c) = channel(&mut channels, &key) else {
            continue;
        };
        if !c.has_sinks() {
            continue;
        }
        c.log_with_meta(&bytes, PartialMetadata { log_time });
    }
    drop(subs);
    handle.stop().wait().await;
    session.close().await.map_err(|e| zerr(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use laser_bus::Keys;

    #[test]
    fn every_key_of_a_unit_but_the_preview_is_watched() {
        use zenoh::key_expr::KeyExpr;
        let k = Keys::new("gm6").expect("unit");
        // Every key the bus publishes (with its schema), and the commands.
        let mut published: Vec<String> = laser_bus::schema::published()
            .into_iter()
            .filter(|(key, _)| *key != "hw/camera/preview")
            .flat_map(|(key, _)| {
                ["yaw", "pitch"].map(|axis| format!("laser/gm6/{}", key.replace("<axis>", axis)))
            })
            .collect();
        published.extend([k.cmd(laser_bus::Command::Gains), k.hw_cmd_aim()]);
        for prefix in ["laser/gm6", "laser/*"] {
            let subs: Vec<KeyExpr<'static>> = watched(prefix)
                .into_iter()
                .map(|w| KeyExpr::try_from(w).expect("a key expression"))
                .collect();
            let seen = |key: &str| {
                let key = KeyExpr::try_from(key.to_owned()).expect("a key");
                subs.iter().any(|s| s.intersects(&key))
            };
            for key in &published {
                assert!(seen(key), "{prefix}: {key} is not watched");
            }
            assert!(
                !seen(&k.hw_camera_preview()),
                "{prefix}: the preview is watched"
            );
        }
    }
}
