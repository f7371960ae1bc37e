//! `laser foxglove`: the bus in Foxglove's WebSocket protocol, so that
//! Foxglove (and Lichtblick, and any client of the protocol) watches a
//! running unit and edits its gains.
//!
//! Every key of the watched units is a channel named after it with a
//! leading slash (`/laser/gm6/twin/state`), JSON with the schema the bus
//! publishes, its log time the sample's own timestamp. A channel nobody
//! subscribes to costs a map lookup. Each unit's gains are parameters
//! `laser/<unit>/<axis>/<gain>`: a set goes to the twin as `cmd/gains` with
//! its author (`foxglove:<client>`), so the twin's checks, the guard and
//! the lock apply as for the dashboard; a refused set is answered with the
//! unchanged value and a warning with the twin's reason. Changes made
//! elsewhere reach every client from the twin's `twin/info`.

pub mod bench;

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result};
use foxglove::Channel;
use foxglove::messages::{FrameTransforms, ImageAnnotations, RawImage, SceneUpdate};
use foxglove::remote_common::{
    AnyClient, GetParametersResponder, ParameterHandler, SetParametersResponder,
};
use foxglove::websocket::service::{Request as ServiceRequest, Service, ServiceSchema};
use foxglove::websocket::{Capability, Parameter, ParameterValue};
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema, WebSocketServer};
use laser_bus::hw::HwCameraPreview;
use laser_bus::{Command, Keys, StateMsg, TwinInfo};
use laser_kit::connect::{BusArgs, runtime, zerr};
use laser_kit::outln;
use recordings::camera_image as camera;
use recordings::scene;
use twin::{Axis, Gains};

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

/// The gains named by a parameter.
const GAINS: [&str; 4] = ["kp", "ki", "kd", "n"];

/// What a watched unit's parameters are now: its gains (from its
/// `twin/info`) and its aim point (from its states).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct UnitParams {
    gains: Option<[Gains; 2]>,
    aim_cm: Option<[f64; 2]>,
}

/// Each watched unit's parameters.
type Known = Arc<Mutex<BTreeMap<String, UnitParams>>>;

/// What a parameter names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Named<'a> {
    /// A gain of an axis.
    Gain(Axis, &'a str),
    /// The aim point along an axis (`x_cm` for yaw, `y_cm` for pitch).
    Aim(Axis),
}

/// `laser/<unit>/<axis>/<gain>` or `laser/<unit>/aim/<x_cm|y_cm>` split.
fn parse_name(name: &str) -> Option<(&str, Named<'_>)> {
    let mut it = name.split('/');
    let (root, unit, group, leaf) = (it.next()?, it.next()?, it.next()?, it.next()?);
    if root != "laser" || it.next().is_some() || unit.is_empty() {
        return None;
    }
    let named = match (group, leaf) {
        ("aim", "x_cm") => Named::Aim(Axis::Yaw),
        ("aim", "y_cm") => Named::Aim(Axis::Pitch),
        ("yaw", g) if GAINS.contains(&g) => Named::Gain(Axis::Yaw, g),
        ("pitch", g) if GAINS.contains(&g) => Named::Gain(Axis::Pitch, g),
        _ => return None,
    };
    Some((unit, named))
}

fn gain_of(g: &Gains, gain: &str) -> f64 {
    match gain {
        "kp" => g.kp,
        "ki" => g.ki,
        "kd" => g.kd,
        _ => g.n,
    }
}

impl UnitParams {
    /// The value of what `named` names, when known.
    fn value(&self, named: Named<'_>) -> Option<f64> {
        match named {
            Named::Gain(axis, gain) => self.gains.map(|g| gain_of(&g[axis as usize], gain)),
            Named::Aim(axis) => self.aim_cm.map(|a| a[axis as usize]),
        }
    }
}

/// The parameters of one unit: its gains and its aim point.
fn parameters(unit: &str, p: &UnitParams) -> Vec<Parameter> {
    let mut out = Vec::new();
    if let Some(gains) = &p.gains {
        for axis in Axis::ALL {
            for gain in GAINS {
                out.push(Parameter::float64(
                    format!("laser/{unit}/{axis}/{gain}"),
                    gain_of(&gains[axis as usize], gain),
                ));
            }
        }
    }
    if let Some([x, y]) = p.aim_cm {
        out.push(Parameter::float64(format!("laser/{unit}/aim/x_cm"), x));
        out.push(Parameter::float64(format!("laser/{unit}/aim/y_cm"), y));
    }
    out
}

/// The parameters: gets answered from what the twins said, sets sent to
/// them.
struct Params {
    known: Known,
    session: zenoh::Session,
    rt: tokio::runtime::Handle,
    bus: BusArgs,
}

impl ParameterHandler for Params {
    fn get(
        &self,
        _client: AnyClient,
        names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        let known = self.known.lock().map(|k| k.clone()).unwrap_or_default();
        let all: Vec<Parameter> = known
            .iter()
            .flat_map(|(unit, g)| parameters(unit, g))
            .filter(|p| names.is_empty() || names.contains(&p.name))
            .collect();
        responder.respond(all);
    }

    fn set(
        &self,
        client: AnyClient,
        parameters: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
        let known = self.known.clone();
        let session = self.session.clone();
        let who = author(&self.bus, client.id());
        self.rt.spawn(async move {
            let mut answered = Vec::new();
            for p in parameters {
                let value = match &p.value {
                    Some(ParameterValue::Float64(v)) => Some(*v),
                    Some(ParameterValue::Integer(v)) => Some(*v as f64),
                    _ => None,
                };
                let Some((unit, named)) = parse_name(&p.name) else {
                    client.send_warning(format!(
                        "{}: no such parameter (laser/<unit>/<yaw|pitch>/<kp|ki|kd|n>, \
                         laser/<unit>/aim/<x_cm|y_cm>)",
                        p.name
                    ));
                    continue;
                };
                let old = known
                    .lock()
                    .ok()
                    .and_then(|k| k.get(unit).and_then(|u| u.value(named)));
                let Some(old) = old else {
                    client.send_warning(format!("{}: no twin of unit {unit} seen", p.name));
                    continue;
                };
                let Some(value) = value else {
                    client.send_warning(format!("{}: must be a number", p.name));
                    answered.push(Parameter::float64(p.name.clone(), old));
                    continue;
                };
                match ask(&session, unit, named, value, &who).await {
                    Ok(now) => answered.push(Parameter::float64(p.name.clone(), now)),
                    Err(why) => {
                        client.send_warning(format!("{}: {why}", p.name));
                        answered.push(Parameter::float64(p.name.clone(), old));
                    }
                }
            }
            responder.respond(answered);
        });
    }
}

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

/// Sends one gain or one coordinate of the aim point to the twin of
/// `unit`; the value in force after, or the twin's reason.
async fn ask(
    session: &zenoh::Session,
    unit: &str,
    named: Named<'_>,
    value: f64,
    who: &laser_bus::lock::Who,
) -> Result<f64, String> {
    let keys = Keys::new(unit).map_err(|e| e.to_string())?;
    let (command, field, request) = match named {
        Named::Gain(axis, gain) => (
            Command::Gains,
            ("gains", gain),
            serde_json::json!({"axis": axis, gain: value, "by": who}),
        ),
        Named::Aim(axis) => {
            let field = if axis == Axis::Yaw { "x_cm" } else { "y_cm" };
            (
                Command::Aim,
                ("aim", field),
                serde_json::json!({field: value, "by": who}),
            )
        }
    };
    let key = who.command_key(&keys.cmd(command));
    // The request is the twin's: no reply means no twin of the unit.
    let bytes = request_reply(session, &key, &request).await.map_err(|e| {
        if e.starts_with("no reply") {
            format!("no twin of unit {unit} answered")
        } else {
            e
        }
    })?;
    let v: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|e| format!("an unreadable reply: {e}"))?;
    if v["ok"] != true {
        return Err(v["error"]
            .as_str()
            .map_or_else(|| v.to_string(), str::to_owned));
    }
    v[field.0][field.1]
        .as_f64()
        .ok_or_else(|| format!("a reply without the {}: {v}", field.0))
}

/// The twin's commands served as Foxglove services, with the schemas of
/// their request and reply: `laser/<unit>/cmd/<name>`.
const SERVICES: [(Command, &str, &str, &str); 6] = [
    (Command::Step, "step", "laser.StepRequest", "laser.AimReply"),
    (Command::Aim, "aim", "laser.AimRequest", "laser.AimReply"),
    (Command::Run, "run", "laser.RunRequest", "laser.RunReply"),
    (
        Command::Excite,
        "excite",
        "laser.ExciteRequest",
        "laser.ExciteReply",
    ),
    (
        Command::Tune,
        "tune",
        "laser.TuneRequest",
        "laser.TuneReply",
    ),
    (
        Command::Lock,
        "lock",
        "laser.LockRequest",
        "laser.LockReply",
    ),
];

/// The schema the bus names `name`, for Foxglove.
fn named_schema(name: &str) -> Option<Schema> {
    laser_bus::schema::all()
        .into_iter()
        .find(|s| s.name == name)
        .map(|s| Schema::new(s.name, "jsonschema", s.json.into_bytes()))
}

/// The services of `unit`: each request, the bus's own payload, goes to
/// the twin's command with its author; the twin's reply (accepted or
/// refused) is the response; no reply is a failed call.
fn services(unit: &str, session: &zenoh::Session, bus: &BusArgs) -> Result<Vec<Service>> {
    let keys = Keys::new(unit)?;
    let mut out = Vec::new();
    for (command, name, request, reply) in SERVICES {
        let mut schema = ServiceSchema::new(format!("laser/{unit}/cmd/{name}"));
        if let Some(s) = named_schema(request) {
            schema = schema.with_request("json", s);
        }
        if let Some(s) = named_schema(reply) {
            schema = schema.with_response("json", s);
        }
        let session = session.clone();
        let key = keys.cmd(command);
        let bus = bus.clone();
        out.push(
            Service::builder(format!("laser/{unit}/cmd/{name}"), schema).async_handler_fn(
                move |req: ServiceRequest| {
                    let (session, key) = (session.clone(), key.clone());
                    let who = author(&bus, req.client_id());
                    async move { call(&session, &key, req.payload(), &who).await }
                },
            ),
        );
    }
    Ok(out)
}

/// One command to the twin: the request with its author, the reply's
/// bytes.
async fn call(
    session: &zenoh::Session,
    key: &str,
    payload: &[u8],
    who: &laser_bus::lock::Who,
) -> Result<Vec<u8>, String> {
    let text = if payload.iter().all(u8::is_ascii_whitespace) {
        "{}"
    } else {
        std::str::from_utf8(payload).map_err(|_| "the request is not UTF-8 JSON".to_owned())?
    };
    let mut request: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("the request is not JSON: {e}"))?;
    let Some(map) = request.as_object_mut() else {
        return Err("the request must be a JSON object".to_owned());
    };
    map.insert("by".into(), serde_json::json!(who));
    request_reply(session, &who.command_key(key), &request).await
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

/// A `twin/info`, read; an unreadable one is said.
fn read_info(bytes: &[u8]) -> Option<TwinInfo> {
    serde_json::from_slice::<TwinInfo>(bytes)
        .map_err(|e| tracing::warn!("an unreadable twin/info: {e}"))
        .ok()
}

/// Takes a twin's info: the unit's parameters when its gains changed.
fn take_info(known: &Known, info: &TwinInfo) -> Option<UnitParams> {
    let gains = [info.config.yaw.gains, info.config.pitch.gains];
    let mut k = known.lock().ok()?;
    let u = k.entry(info.unit.clone()).or_default();
    (u.gains != Some(gains)).then(|| {
        u.gains = Some(gains);
        *u
    })
}

/// Takes a state: the unit's parameters when its aim point moved.
fn take_aim(known: &Known, unit: &str, state: &StateMsg) -> Option<UnitParams> {
    let aim = [state.yaw.aim_cm, state.pitch.aim_cm];
    let mut k = known.lock().ok()?;
    let u = k.entry(unit.to_owned()).or_default();
    (u.aim_cm != Some(aim)).then(|| {
        u.aim_cm = Some(aim);
        *u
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

    #[test]
    fn only_gain_names_are_parameters() {
        assert_eq!(
            parse_name("laser/gm6/yaw/kp"),
            Some(("gm6", Named::Gain(Axis::Yaw, "kp")))
        );
        assert_eq!(
            parse_name("laser/gm6/aim/y_cm"),
            Some(("gm6", Named::Aim(Axis::Pitch)))
        );
        for bad in [
            "laser/gm6/yaw/kq",
            "laser/gm6/roll/kp",
            "laser/gm6/yaw/kp/x",
            "lasers/gm6/yaw/kp",
            "laser/gm6",
            "laser/gm6/aim/z_cm",
            "laser//yaw/kp",
        ] {
            assert_eq!(parse_name(bad), None, "{bad}");
        }
    }
}
