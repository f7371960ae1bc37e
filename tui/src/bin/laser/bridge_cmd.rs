//! `laser bridge`: hardware telemetry from Zenoh, UDP (JSON lines or
//! packed f64 frames) and CSV traces onto the bus, checked and counted per
//! source, with the model following the hardware; `laser bridge
//! --emulate`: an emulated gimbal that sends such telemetry.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use bridge::decode::{self, json_line};
use bridge::{Emulator, EmulatorOptions, Follower, Layout, Sample, Source};
use serde::Deserialize;
use tokio::sync::mpsc;
use twin::Axis;
use twin::bus::hw::{BridgeMode, BridgeStatus, HwAmp, HwCamera, Presence, Residual};
use twin::bus::{Keys, StateMsg};
use zenoh::Wait;
use zenoh::bytes::Encoding;

use crate::bus::{BusArgs, zerr};
use crate::config::ConfigArgs;

/// Arguments of `laser bridge`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub bus: BusArgs,
    #[command(flatten)]
    pub model: ConfigArgs,
    /// Inputs, mode and limits (TOML); the flags below add to it.
    #[arg(long = "bridge-config", value_name = "FILE")]
    pub bridge_config: Option<PathBuf>,
    /// How to compare hardware and model: follow (the model driven by the
    /// measured command) or shadow (the twin's own closed loop).
    #[arg(long, value_enum, value_name = "MODE")]
    pub compare: Option<ModeArg>,
    /// Receive JSON-line datagrams on this address (repeatable).
    #[arg(long, value_name = "ADDR")]
    pub udp_json: Vec<SocketAddr>,
    /// Receive packed little-endian f64 frames on this address (repeatable;
    /// the layout is `--layout`).
    #[arg(long, value_name = "ADDR")]
    pub udp_binary: Vec<SocketAddr>,
    /// Field layout of the binary frames, comma separated [default: t_s,
    /// yaw.v_cmd, yaw.v_out, yaw.current_a, yaw.omega_rad_s, pitch.*,
    /// camera.frame, camera.x_px, camera.y_px, camera.found].
    #[arg(long, value_name = "FIELDS", value_delimiter = ',')]
    pub layout: Vec<String>,
    /// Replay a CSV trace (header row of field names) by its time.
    #[arg(long, value_name = "FILE")]
    pub csv: Vec<PathBuf>,
    /// Replay CSV traces as fast as possible instead of by their time.
    #[arg(long)]
    pub csv_fast: bool,
    /// Seconds without data after which a source is stale.
    #[arg(long, value_name = "S")]
    pub stale_s: Option<f64>,
    /// Most messages a second taken from one source.
    #[arg(long, value_name = "HZ")]
    pub max_rate_hz: Option<f64>,
    /// Stop after this many seconds.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Be the hardware: run an emulated gimbal and send its telemetry.
    #[arg(long)]
    pub emulate: bool,
    /// Where the emulator sends: zenoh, udp-json:ADDR, udp-binary:ADDR or
    /// csv:FILE.
    #[arg(long, value_name = "TARGET", default_value = "zenoh")]
    pub to: String,
    /// Emulator: factor on the gimbal inertia (1: the twin's plant).
    #[arg(long, value_name = "X", default_value_t = 1.2)]
    pub inertia_scale: f64,
    /// Emulator: camera noise, px.
    #[arg(long, value_name = "PX", default_value_t = 0.3)]
    pub noise_px: f64,
    /// Emulator: probability that a camera frame is lost.
    #[arg(long, value_name = "P", default_value_t = 0.02)]
    pub drop: f64,
    /// Emulator: run as fast as possible (for `--to csv:FILE`).
    #[arg(long)]
    pub fast: bool,
}

/// `--mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModeArg {
    /// Drive the model with the measured command.
    Follow,
    /// Compare with the twin's own closed loop.
    Shadow,
}

/// `bridge.toml`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeFile {
    /// `follow` (default) or `shadow`.
    #[serde(default)]
    pub compare: BridgeMode,
    /// Take hardware telemetry published on the bus (default true).
    pub zenoh: Option<bool>,
    /// Seconds without data before a source is stale (default 1).
    pub stale_s: Option<f64>,
    /// Most messages a second from one source (default 20000).
    pub max_rate_hz: Option<f64>,
    /// UDP inputs.
    #[serde(default)]
    pub udp: Vec<UdpInput>,
    /// CSV traces.
    #[serde(default)]
    pub csv: Vec<CsvInput>,
}

/// A `[[udp]]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UdpInput {
    /// Address to bind, `0.0.0.0:9870`.
    pub bind: SocketAddr,
    /// `json` or `binary`.
    pub format: UdpFormat,
    /// Field names of binary frames.
    pub layout: Option<Vec<String>>,
}

/// Datagram format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UdpFormat {
    /// One JSON object per datagram.
    Json,
    /// Packed little-endian f64 values.
    Binary,
}

/// A `[[csv]]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CsvInput {
    /// The trace.
    pub path: PathBuf,
    /// Replay by its time (default) or as fast as possible.
    pub realtime: Option<bool>,
}

/// What an input hands the core.
enum Raw {
    Json(Vec<u8>),
    Binary(Vec<u8>),
    Decoded(Result<Vec<Sample>, decode::DecodeError>),
    /// A CSV trace started again from its top.
    Restart,
}

struct Input {
    source: usize,
    raw: Raw,
}

fn layout_of(names: &[String]) -> Result<Layout> {
    if names.is_empty() {
        return Layout::new(&decode::FULL_LAYOUT).map_err(anyhow::Error::msg);
    }
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    Layout::new(&names).map_err(|e| anyhow::anyhow!("--layout: {e}"))
}

fn load_file(path: &Path) -> Result<BridgeFile> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.message()))
}

/// Reads a CSV trace: its layout from the header, its rows decoded.
fn read_csv(path: &Path) -> Result<Vec<Result<Vec<Sample>, decode::DecodeError>>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<&str> = lines
        .next()
        .context("an empty CSV trace")?
        .split(',')
        .collect();
    let layout =
        Layout::new(&header).map_err(|e| anyhow::anyhow!("{}: header: {e}", path.display()))?;
    Ok(lines
        .map(|l| layout.text(&l.split(',').collect::<Vec<_>>()))
        .collect())
}

/// The sources' names, for the start-up line.
struct Names(Vec<String>);

/// Runs `laser bridge`.
pub fn run(args: &Args) -> Result<()> {
    if args.emulate {
        return emulate(args);
    }
    let keys = args.bus.keys()?;
    let model = args.model.load()?;
    let file = match &args.bridge_config {
        Some(p) => load_file(p)?,
        None => BridgeFile::default(),
    };
    let mode = match args.compare {
        Some(ModeArg::Follow) => BridgeMode::Follow,
        Some(ModeArg::Shadow) => BridgeMode::Shadow,
        None => file.compare,
    };
    let stale = args.stale_s.or(file.stale_s).unwrap_or(1.0);
    let max_rate = args.max_rate_hz.or(file.max_rate_hz).unwrap_or(20_000.0);
    if !(stale.is_finite() && stale > 0.0) {
        bail!("stale_s = {stale}: must be a positive number of seconds");
    }
    if !(max_rate.is_finite() && max_rate >= 1.0) {
        bail!("max_rate_hz = {max_rate}: must be at least 1");
    }
    let cli_layout = layout_of(&args.layout)?;
    let mut udp: Vec<(SocketAddr, UdpFormat, Layout)> = Vec::new();
    for u in &file.udp {
        let layout = layout_of(u.layout.as_deref().unwrap_or_default())?;
        udp.push((u.bind, u.format, layout));
    }
    udp.extend(
        args.udp_json
            .iter()
            .map(|a| (*a, UdpFormat::Json, cli_layout.clone())),
    );
    udp.extend(
        args.udp_binary
            .iter()
            .map(|a| (*a, UdpFormat::Binary, cli_layout.clone())),
    );
    let mut csv: Vec<(PathBuf, bool)> = file
        .csv
        .iter()
        .map(|c| (c.path.clone(), c.realtime.unwrap_or(true)))
        .collect();
    csv.extend(args.csv.iter().map(|p| (p.clone(), !args.csv_fast)));
    let traces: Vec<(PathBuf, bool, Vec<_>)> = csv
        .into_iter()
        .map(|(p, rt)| Ok((p.clone(), rt, read_csv(&p)?)))
        .collect::<Result<_>>()?;
    let zenoh_in = file.zenoh.unwrap_or(true);
    let duration = args.duration;
    if let Some(d) = duration
        && !(d.is_finite() && d > 0.0)
    {
        bail!("--duration {d}: must be a positive number of seconds");
    }
    let zenoh_config = zenoh::Config::try_from(&args.bus)?;
    let runtime = crate::bus::runtime()?;
    runtime.block_on(async move {
        let session = crate::bus::open_session(zenoh_config).await?;
        let start = Instant::now();
        let timeout = Duration::from_secs_f64(stale);
        let mut names = Names(Vec::new());
        let mut sources = Vec::new();
        let (tx, mut rx) = mpsc::channel::<Input>(1 << 16);
        let mut keep = Vec::new();
        if zenoh_in {
            let id = sources.len();
            names.0.push("zenoh".into());
            sources.push(Source::new("zenoh", timeout, max_rate));
            keep.extend(zenoh_inputs(&session, &keys, id, &tx).await?);
        }
        let mut sockets = Vec::new();
        for (addr, format, layout) in udp {
            let id = sources.len();
            let kind = if format == UdpFormat::Json {
                "udp-json"
            } else {
                "udp-binary"
            };
            let name = format!("{kind}:{addr}");
            let socket = udp_socket(addr).with_context(|| format!("cannot listen on {addr}"))?;
            names.0.push(name.clone());
            sources.push(Source::new(&name, timeout, max_rate));
            let tx = tx.clone();
            sockets.push((layout, format));
            tokio::spawn(async move {
                let mut buf = vec![0u8; 65_536];
                loop {
                    let n = match socket.recv_from(&mut buf).await {
                        Ok((n, _)) => n,
                        // An ICMP error from an earlier send, or an
                        // interrupted call: the socket goes on.
                        Err(e) if e.kind() != std::io::ErrorKind::NotConnected => {
                            eprintln!("laser bridge: {addr}: {e}");
                            continue;
                        }
                        Err(_) => break,
                    };
                    let bytes = buf[..n].to_vec();
                    let raw = if format == UdpFormat::Json {
                        Raw::Json(bytes)
                    } else {
                        Raw::Binary(bytes)
                    };
                    if tx.send(Input { source: id, raw }).await.is_err() {
                        break;
                    }
                }
            });
        }
        let layouts: Vec<Option<Layout>> = {
            let mut v = vec![None; sources.len()];
            for (k, (layout, _)) in (usize::from(zenoh_in)..).zip(sockets) {
                v[k] = Some(layout);
            }
            v
        };
        let mut layouts = layouts;
        for (path, realtime, rows) in traces {
            let id = sources.len();
            let name = format!("csv:{}", path.display());
            names.0.push(name.clone());
            sources.push(Source::new(&name, timeout, f64::INFINITY));
            layouts.push(None);
            let tx = tx.clone();
            tokio::spawn(async move {
                let _ = tx
                    .send(Input {
                        source: id,
                        raw: Raw::Restart,
                    })
                    .await;
                let t0 = rows
                    .iter()
                    .find_map(|r| r.as_ref().ok().and_then(|s| s.first().map(Sample::t_s)));
                let begun = tokio::time::Instant::now();
                for row in rows {
                    if realtime
                        && let (Some(t0), Ok(s)) = (t0, &row)
                        && let Some(t) = s.first().map(Sample::t_s)
                    {
                        tokio::time::sleep_until(
                            begun + Duration::from_secs_f64((t - t0).max(0.0)),
                        )
                        .await;
                    }
                    if tx
                        .send(Input {
                            source: id,
                            raw: Raw::Decoded(row),
                        })
                        .await
                        .is_err()
                    {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut core = Core::new(&session, &keys, mode, &model, sources, layouts).await?;
        if mode == BridgeMode::Shadow {
            keep.push(core.shadow_input(&session, &keys).await?);
        }
        eprintln!(
            "laser bridge: {} mode on {}/**, sources: {}",
            if mode == BridgeMode::Follow {
                "follow"
            } else {
                "shadow"
            },
            keys.prefix(),
            names.0.join(", ")
        );
        // Presence is checked four times per timeout; the status goes out
        // once a second and at each change.
        let mut status = tokio::time::interval(
            (timeout / 4).clamp(Duration::from_millis(20), Duration::from_secs(1)),
        );
        let stop = crate::node::wait_for_stop(duration);
        tokio::pin!(stop);
        loop {
            tokio::select! {
                input = rx.recv() => match input {
                    Some(i) => core.take(i, start.elapsed()).await,
                    None => std::future::pending::<()>().await,
                },
                _ = status.tick() => core.check(start.elapsed(), Duration::from_secs(1)).await,
                why = &mut stop => {
                    eprintln!("laser bridge: {why}, stopping");
                    break;
                }
            }
        }
        core.status(start.elapsed()).await;
        drop(keep);
        drop(core);
        session.close().await.map_err(|e| zerr(&e))?;
        Ok(())
    })
}

/// A UDP socket with a receive buffer large enough for bursts (4 MiB, or
/// what the system allows).
fn udp_socket(addr: SocketAddr) -> Result<tokio::net::UdpSocket> {
    let domain = if addr.is_ipv4() {
        socket2::Domain::IPV4
    } else {
        socket2::Domain::IPV6
    };
    let s = socket2::Socket::new(domain, socket2::Type::DGRAM, Some(socket2::Protocol::UDP))?;
    let _ = s.set_recv_buffer_size(4 << 20);
    s.set_nonblocking(true)?;
    s.bind(&addr.into())?;
    Ok(tokio::net::UdpSocket::from_std(s.into())?)
}

/// Subscribers that take the hardware telemetry published on the bus
/// (but not what this bridge republishes itself).
async fn zenoh_inputs(
    session: &zenoh::Session,
    keys: &Keys,
    id: usize,
    tx: &mpsc::Sender<Input>,
) -> Result<Vec<zenoh::pubsub::Subscriber<()>>> {
    let mut subs = Vec::new();
    for axis in Axis::ALL {
        subs.push(
            hw_input(session, keys.hw_amp(axis), id, tx, move |a: HwAmp| {
                Sample::Amp(axis, a)
            })
            .await?,
        );
    }
    subs.push(hw_input(session, keys.hw_camera(), id, tx, Sample::Camera).await?);
    Ok(subs)
}

/// A subscriber on one hardware key: payloads decoded as `T`, checked, and
/// handed to the core (without waiting) as source `id`.
async fn hw_input<T: serde::de::DeserializeOwned + 'static>(
    session: &zenoh::Session,
    key: String,
    id: usize,
    tx: &mpsc::Sender<Input>,
    wrap: impl Fn(T) -> Sample + Send + Sync + 'static,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let tx = tx.clone();
    session
        .declare_subscriber(key)
        .callback(move |s| {
            if s.attachment()
                .is_some_and(|a| a.to_bytes().as_ref() == BRIDGED)
            {
                return;
            }
            let decoded = serde_json::from_slice::<T>(&s.payload().to_bytes())
                .map_err(|e| decode::DecodeError::Malformed(e.to_string()))
                .and_then(|v| {
                    let s = wrap(v);
                    s.check().map(|()| vec![s])
                });
            let _ = tx.try_send(Input {
                source: id,
                raw: Raw::Decoded(decoded),
            });
        })
        .await
        .map_err(|e| zerr(&e))
}

/// Marks samples this bridge republished, so that its own Zenoh input
/// does not take them again.
const BRIDGED: &[u8] = b"laser-bridge";

/// Residuals go out at most this often (plus one per camera frame).
const RESIDUAL_EVERY_S: f64 = 0.005;

/// The twin's dot (x px, y px), from its state stream.
type TwinDot = std::sync::Arc<std::sync::Mutex<Option<(Option<f64>, Option<f64>)>>>;

struct Core {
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
    publishers: std::collections::HashMap<String, zenoh::pubsub::Publisher<'static>>,
}

impl Core {
    async fn new(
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
            twin_dot_px: std::sync::Arc::default(),
            cm_per_px: model.screen.cm_per_px(),
            primary: None,
            model: *model,
            last_status: Duration::ZERO,
            publishers: std::collections::HashMap::new(),
        })
    }

    /// Shadow mode: the twin's dot, from its state stream.
    async fn shadow_input(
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

    async fn take(&mut self, input: Input, now: Duration) {
        let id = input.source;
        let decoded = match input.raw {
            Raw::Restart => {
                self.sources[id].restart_clock();
                return;
            }
            Raw::Json(bytes) => json_line(&bytes).map(|s| vec![s]),
            Raw::Binary(bytes) => match &self.layouts[id] {
                Some(layout) => layout.binary(&bytes),
                None => Err(decode::DecodeError::Malformed(
                    "no layout for binary frames".into(),
                )),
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
        let axis = |m: Option<f64>, p: Option<f64>| twin::bus::hw::AxisResidual {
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
    async fn check(&mut self, now: Duration, every: Duration) {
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

    async fn status(&mut self, now: Duration) {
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

/// Where the emulator sends.
enum Target {
    Zenoh(zenoh::Session, Keys),
    UdpJson(tokio::net::UdpSocket),
    UdpBinary(tokio::net::UdpSocket, Layout),
    Csv(std::io::BufWriter<std::fs::File>, Layout),
}

fn parse_target(to: &str) -> Result<(&str, Option<&str>)> {
    match to.split_once(':') {
        None if to == "zenoh" => Ok(("zenoh", None)),
        Some((kind @ ("udp-json" | "udp-binary" | "csv"), rest)) if !rest.is_empty() => {
            Ok((kind, Some(rest)))
        }
        _ => bail!("--to {to}: expected zenoh, udp-json:ADDR, udp-binary:ADDR or csv:FILE"),
    }
}

/// Runs `laser bridge --emulate`.
fn emulate(args: &Args) -> Result<()> {
    let keys = args.bus.keys()?;
    let model = args.model.load()?;
    let (kind, rest) = parse_target(&args.to)?;
    for (name, v, ok) in [
        (
            "--inertia-scale",
            args.inertia_scale,
            args.inertia_scale.is_finite() && args.inertia_scale > 0.0,
        ),
        (
            "--noise-px",
            args.noise_px,
            args.noise_px.is_finite() && args.noise_px >= 0.0,
        ),
        ("--drop", args.drop, (0.0..=1.0).contains(&args.drop)),
    ] {
        if !ok {
            bail!("{name} {v}: out of range");
        }
    }
    let options = EmulatorOptions {
        inertia_scale: args.inertia_scale,
        noise_px: args.noise_px,
        drop_probability: args.drop,
        ..EmulatorOptions::default()
    };
    let mut emu = Emulator::new(&model, options)?;
    let duration = args
        .duration
        .unwrap_or(if args.fast { 10.0 } else { f64::INFINITY });
    let zenoh_config = zenoh::Config::try_from(&args.bus)?;
    let layout = layout_of(&args.layout)?;
    let runtime = crate::bus::runtime()?;
    runtime.block_on(async move {
        let session = crate::bus::open_session(zenoh_config).await?;
        let mut target = match (kind, rest) {
            ("zenoh", _) => Target::Zenoh(session.clone(), keys.clone()),
            ("udp-json" | "udp-binary", Some(addr)) => {
                let addr: SocketAddr = addr
                    .parse()
                    .with_context(|| format!("--to {kind}:{addr}: not an address"))?;
                let socket = tokio::net::UdpSocket::bind("0.0.0.0:0").await?;
                socket.connect(addr).await?;
                if kind == "udp-json" {
                    Target::UdpJson(socket)
                } else {
                    Target::UdpBinary(socket, layout.clone())
                }
            }
            ("csv", Some(path)) => {
                use std::io::Write as _;
                let mut w = std::io::BufWriter::new(
                    std::fs::File::create(path).with_context(|| format!("cannot write {path}"))?,
                );
                writeln!(w, "{}", decode::FULL_LAYOUT.join(","))?;
                Target::Csv(
                    w,
                    Layout::new(&decode::FULL_LAYOUT).map_err(anyhow::Error::msg)?,
                )
            }
            _ => bail!("--to {}: not understood", args.to),
        };
        // Follow the twin's aim point when there is one, else step by
        // itself: 1 cm on yaw every 2 s, and on pitch in between.
        let aim = std::sync::Arc::new(std::sync::Mutex::new(None::<(Instant, f64, f64)>));
        let a = aim.clone();
        let _twin = session
            .declare_subscriber(keys.state())
            .callback(move |s| {
                if let Ok(st) = serde_json::from_slice::<StateMsg>(&s.payload().to_bytes())
                    && let Ok(mut l) = a.lock()
                {
                    *l = Some((Instant::now(), st.yaw.aim_cm, st.pitch.aim_cm));
                }
            })
            .await
            .map_err(|e| zerr(&e))?;
        let centre = model.screen.centre_cm();
        eprintln!(
            "laser bridge: emulating a gimbal (inertia x{}) to {}",
            args.inertia_scale, args.to
        );
        let begun = tokio::time::Instant::now();
        let mut tick = tokio::time::interval(Duration::from_millis(1));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
        let steps_per_ms = (1e-3 / emu_dt(&emu)).round() as u64;
        let stop = crate::node::wait_for_stop(None);
        tokio::pin!(stop);
        let mut ms = 0u64;
        while (ms as f64) * 1e-3 < duration {
            if !args.fast {
                tokio::select! {
                    _ = tick.tick() => {}
                    why = &mut stop => {
                        eprintln!("laser bridge: {why}, stopping");
                        break;
                    }
                }
            }
            let twin_aim = aim
                .lock()
                .ok()
                .and_then(|l| *l)
                .filter(|(at, ..)| at.elapsed() < Duration::from_secs(1));
            let (x, y) = match twin_aim {
                Some((_, x, y)) => (x, y),
                None => {
                    let phase = (ms / 1000) % 4;
                    (
                        centre + if phase == 1 || phase == 2 { 1.0 } else { 0.0 },
                        centre + if phase >= 2 { 1.0 } else { 0.0 },
                    )
                }
            };
            let _ = emu.set_aim(Axis::Yaw, x);
            let _ = emu.set_aim(Axis::Pitch, y);
            let samples = emu.advance(steps_per_ms);
            send(&mut target, &samples).await?;
            ms += 1;
            if args.fast && ms.is_multiple_of(1000) {
                tokio::task::yield_now().await;
            }
        }
        if let Target::Csv(w, _) = &mut target {
            use std::io::Write as _;
            w.flush()?;
        }
        let _ = begun;
        drop(_twin);
        session.close().await.map_err(|e| zerr(&e))?;
        Ok(())
    })
}

fn emu_dt(_emu: &Emulator) -> f64 {
    1.0 / twin::sim::PLANT_RATE_HZ
}

async fn send(target: &mut Target, samples: &[Sample]) -> Result<()> {
    match target {
        Target::Zenoh(session, keys) => {
            for s in samples {
                let (key, json) = match s {
                    Sample::Amp(axis, a) => (keys.hw_amp(*axis), serde_json::to_vec(a)?),
                    Sample::Camera(c) => (keys.hw_camera(), serde_json::to_vec(c)?),
                };
                session
                    .put(key, json)
                    .encoding(Encoding::APPLICATION_JSON)
                    .await
                    .map_err(|e| zerr(&e))?;
            }
        }
        Target::UdpJson(socket) => {
            for s in samples {
                let v = match s {
                    Sample::Amp(axis, a) => {
                        serde_json::json!({"type": "amp", "axis": axis, "t_s": a.t_s, "v_cmd": a.v_cmd, "v_out": a.v_out, "current_a": a.current_a, "omega_rad_s": a.omega_rad_s})
                    }
                    Sample::Camera(c) => {
                        serde_json::json!({"type": "camera", "t_s": c.t_s, "frame": c.frame, "x_px": c.x_px, "y_px": c.y_px, "found": c.found})
                    }
                };
                let _ = socket.send(v.to_string().as_bytes()).await;
            }
        }
        Target::UdpBinary(socket, layout) => {
            for frame in frames(samples) {
                let _ = socket
                    .send(&decode::to_bytes(&layout.pack(frame.0, frame.1, frame.2)))
                    .await;
            }
        }
        Target::Csv(w, layout) => {
            use std::io::Write as _;
            for frame in frames(samples) {
                let values = layout.pack(frame.0, frame.1, frame.2);
                let line: Vec<String> = values.iter().map(ToString::to_string).collect();
                writeln!(w, "{}", line.join(","))?;
            }
        }
    }
    Ok(())
}

/// Samples grouped into frames of one time: both amplifiers, and the
/// camera frame delivered with them (frame number 0: none).
fn frames(samples: &[Sample]) -> Vec<(f64, [Option<HwAmp>; 2], Option<HwCamera>)> {
    let mut out: Vec<(f64, [Option<HwAmp>; 2], Option<HwCamera>)> = Vec::new();
    let mut camera = None;
    for s in samples {
        match s {
            Sample::Camera(c) => camera = Some(*c),
            Sample::Amp(axis, a) => match out.last_mut() {
                Some(f) if f.0 == a.t_s => f.1[*axis as usize] = Some(*a),
                _ => {
                    let mut amps = [None, None];
                    amps[*axis as usize] = Some(*a);
                    out.push((a.t_s, amps, camera.take()));
                }
            },
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_readme_example_configuration_loads() {
        let readme = include_str!("../../../../README.md");
        let start = readme
            .find("compare = \"follow\"")
            .expect("example in README");
        let end = start + readme[start..].find("```").expect("end of example");
        let file: BridgeFile = toml::from_str(&readme[start..end]).expect("valid bridge.toml");
        assert_eq!(file.compare, BridgeMode::Follow);
        assert_eq!(file.udp.len(), 1);
        assert_eq!(file.udp[0].format, UdpFormat::Binary);
        let layout = file.udp[0].layout.clone().unwrap_or_default();
        assert!(layout_of(&layout).is_ok());
        assert_eq!(file.csv[0].path, PathBuf::from("amp-trace.csv"));
        assert!(
            toml::from_str::<BridgeFile>("comapre = \"follow\"").is_err(),
            "typos are refused"
        );
    }
}
