//! `laser twin`: the twin of both axes in real time on the bus, and the
//! twin's subcommands ([`cli`]: `analyze`, `simulate`, `tune`, `schema`,
//! `router`, `excite`).
//!
//! Four threads: the real-time loop (owns the simulation), the publisher
//! (serialises and puts states), the command server (checks requests,
//! replies) and its worker (the analyses of a change, the tuner). Zenoh's
//! queryable callbacks only queue requests.

mod bench;
pub mod cli;
mod commands;
mod engine;
mod inbox;
pub mod plot;

pub use bench::figures;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, channel, sync_channel};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread;

use anyhow::{Context, Result, bail};
use laser_bus::{Command, Keys, Mode, ModelInfo, Refusal, StateMsg};
use twin::Axis;
use twin::sim::Sim;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::key_expr::KeyExpr;
use zenoh::qos::CongestionControl;

use commands::{Published, Queued, Server, send_reply, to_json};
use engine::{Clock, Engine, SystemClock};
pub use engine::{Counters, Lateness};
use inbox::Inbox;
use laser_bus::lock::Origin;
use laser_kit::ConfigArgs;
use laser_kit::connect::{self, BusArgs, wait_for_stop};

/// Highest state rate, Hz.
const MAX_STATE_RATE_HZ: f64 = 1000.0;

/// Arguments of `laser twin`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// How to reach the bus.
    #[command(flatten)]
    pub bus: BusArgs,
    /// The parameter file.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Rate of `twin/state` messages, Hz (at most 1000).
    #[arg(
        long,
        value_name = "HZ",
        default_value_t = 200.0,
        allow_negative_numbers = true
    )]
    pub rate_hz: f64,
    /// Start paused (resume with `cmd/run`).
    #[arg(long)]
    pub paused: bool,
    /// Stop after this many seconds (default: until Ctrl-C or SIGTERM).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Move the base (`sine:axis=z,f=2,deg=1`, `sines:..`, `random:..`) in
    /// place of the parameter file's `[base]` profile: the coupled gimbal
    /// on the moving base.
    #[arg(long, value_name = "SPEC")]
    pub base: Option<twin::base::BaseMotion>,
    /// How long the gain lock lasts without a change from its holder, s.
    #[arg(
        long,
        value_name = "S",
        default_value_t = commands::IDLE_TIMEOUT.as_secs_f64(),
        allow_negative_numbers = true
    )]
    pub lock_idle: f64,
    /// How much state history a late dashboard gets at once, s (the
    /// publisher's cache; 0 keeps none).
    #[arg(
        long,
        value_name = "S",
        default_value_t = HISTORY_S,
        allow_negative_numbers = true
    )]
    pub history: f64,
}

/// The state history kept for late joiners by default, s.
pub const HISTORY_S: f64 = 5.0;

/// The longest state history kept, s.
pub const MAX_HISTORY_S: f64 = 60.0;

/// The most states the history keeps, whatever its length and the rate:
/// every history query is answered with all of them (about 600 bytes
/// each), and every account may ask.
pub const MAX_HISTORY_STATES: usize = 5000;

/// The twin, running: drop or call [`Twin::stop`] to stop it.
pub struct Twin {
    /// The real rate of state messages, Hz.
    pub state_rate_hz: f64,
    session: zenoh::Session,
    threads: Vec<thread::JoinHandle<()>>,
    engine: Option<thread::JoinHandle<Counters>>,
    stop: Arc<AtomicBool>,
    _queryables: Vec<zenoh::query::Queryable<()>>,
    _imu: zenoh::pubsub::Subscriber<()>,
    _token: zenoh::liveliness::LivelinessToken,
}

/// `hw/imu` into the loop (used when the base is live, `[base] profile =
/// "imu"`). Unreadable or non-finite samples are refused and counted, and
/// logged as warnings (the first, then every thousandth); a full queue drops
/// the sample (the loop takes the newest anyway).
fn imu_subscriber(
    session: &zenoh::Session,
    keys: &Keys,
    tx: std::sync::mpsc::SyncSender<laser_bus::hw::HwImu>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let refused = Arc::new(std::sync::atomic::AtomicU64::new(0));
    session
        .declare_subscriber(keys.hw_imu())
        .callback(move |sample| {
            let bytes = sample.payload().to_bytes();
            match serde_json::from_slice::<laser_bus::hw::HwImu>(&bytes) {
                Ok(imu) if imu.is_finite() => {
                    let _ = tx.try_send(imu);
                }
                other => {
                    let n = refused.fetch_add(1, Ordering::Relaxed) + 1;
                    if n == 1 || n.is_multiple_of(1000) {
                        let why = other.map_or_else(|e| e.to_string(), |_| "not finite".into());
                        tracing::warn!(so_far = n, error = %why, "hw/imu sample refused");
                    }
                }
            }
        })
        .wait()
        .map_err(zerr)
}

fn zerr(e: zenoh::Error) -> anyhow::Error {
    connect::zerr(&e)
}

fn check_rate(state_rate_hz: f64) -> Result<()> {
    if !(state_rate_hz.is_finite() && state_rate_hz > 0.0 && state_rate_hz <= MAX_STATE_RATE_HZ) {
        bail!("--rate-hz {state_rate_hz}: must be above 0 and at most {MAX_STATE_RATE_HZ}");
    }
    Ok(())
}

fn check_history(history_s: f64) -> Result<()> {
    if !(history_s.is_finite() && (0.0..=MAX_HISTORY_S).contains(&history_s)) {
        bail!("--history {history_s}: must be 0 to {MAX_HISTORY_S} s");
    }
    Ok(())
}

/// Starts the twin of the paper's model (or any `config`) on `session`.
pub fn start(
    session: zenoh::Session,
    keys: &Keys,
    config: twin::Config,
    state_rate_hz: f64,
    mode: Mode,
) -> Result<Twin> {
    start_model(
        session,
        keys,
        config,
        Setup {
            state_rate_hz,
            mode,
            ..Setup::default()
        },
    )
}

/// How a twin starts, beside its parameters.
#[derive(Debug, Clone)]
pub struct Setup {
    /// Which model it runs (shown in `twin/info`).
    pub model: ModelInfo,
    /// Rate of `twin/state`, Hz.
    pub state_rate_hz: f64,
    /// Running or paused.
    pub mode: Mode,
    /// How long the gain lock lasts without a change from its holder.
    pub lock_idle: std::time::Duration,
    /// The state history the publisher keeps for late joiners, s (0:
    /// none).
    pub history_s: f64,
}

impl Default for Setup {
    fn default() -> Self {
        Self {
            model: ModelInfo::default(),
            state_rate_hz: 200.0,
            mode: Mode::Running,
            lock_idle: commands::IDLE_TIMEOUT,
            history_s: HISTORY_S,
        }
    }
}

/// Starts the twin on `session` as `setup` says.
pub fn start_model(
    session: zenoh::Session,
    keys: &Keys,
    config: twin::Config,
    setup: Setup,
) -> Result<Twin> {
    let Setup {
        model,
        state_rate_hz,
        mode,
        lock_idle,
        history_s,
    } = setup;
    check_rate(state_rate_hz)?;
    check_history(history_s)?;
    let sim = Sim::new(&config).context("invalid parameters")?;
    let clock = SystemClock::new();

    // Loop -> publisher: about 4 s of states at the highest rate.
    let (state_tx, state_rx) = sync_channel::<StateMsg>(4096);
    let (loop_tx, loop_rx) = sync_channel(64);
    let requests = Arc::new(Inbox::<Queued>::default());
    let stop = Arc::new(AtomicBool::new(false));

    let (event_tx, event_rx) = channel();
    let (imu_tx, imu_rx) = sync_channel(256);
    let mut engine = Engine::new(sim, state_rate_hz, mode, clock.now(), state_tx)
        .with_events(event_tx)
        .with_imu(imu_rx);
    let imu = imu_subscriber(&session, keys, imu_tx)?;
    let mut server = Server::new(
        session.clone(),
        keys.clone(),
        loop_tx.clone(),
        event_rx,
        engine.view(),
    );
    server.model = model;
    server.editing.idle_timeout = lock_idle;
    let published = server.published.clone();
    server.publish_all()?;
    // From now on analyses and tuning are done off the command thread.
    server.worker = Some(commands::work::Worker::spawn()?);
    let real_rate_hz = server.view.state_rate_hz;

    // The states of the last `history_s` at the rate the loop really
    // publishes, at most MAX_HISTORY_STATES.
    let wanted = (history_s * real_rate_hz).ceil() as usize;
    let history = wanted.min(MAX_HISTORY_STATES);
    if history < wanted {
        tracing::warn!(
            "--history {history_s} s at {real_rate_hz:.1} Hz would keep {wanted} states; keeping \
             the last {MAX_HISTORY_STATES} ({:.1} s): every history query is answered with them \
             all",
            MAX_HISTORY_STATES as f64 / real_rate_hz
        );
    }
    let mut threads = vec![spawn_publisher(&session, keys, state_rx, history)?];
    let stop_loop = stop.clone();
    let stop_server = stop.clone();
    let engine = thread::Builder::new()
        .name("twin-loop".into())
        .spawn(move || {
            engine.run_loop(&clock, &loop_rx, &stop_loop);
            engine.counters
        })?;
    threads.push(thread::Builder::new().name("twin-commands".into()).spawn({
        let requests = requests.clone();
        move || server.serve(&requests, &stop_server)
    })?);

    let mut queryables = command_queryables(&session, keys, &requests, &published)?;
    drop(requests);
    queryables.extend(published_queryables(&session, keys, &published)?);

    let token = session
        .liveliness()
        .declare_token(keys.alive_twin())
        .wait()
        .map_err(zerr)?;
    drop(loop_tx);
    Ok(Twin {
        state_rate_hz: real_rate_hz,
        session,
        threads,
        engine: Some(engine),
        stop,
        _queryables: queryables,
        _imu: imu,
        _token: token,
    })
}

/// The publisher thread: serialises the loop's states and puts them,
/// dropping rather than blocking on congestion. Zenoh's advanced
/// publisher: each state carries its sequence number (a subscriber that
/// asks is told of the states it missed), the last `history` states are
/// kept for late joiners (a get on `twin/state/@adv/**` answers them),
/// and the publisher is announced by liveliness so that a subscriber
/// that was there first asks it too. States are stamped by the session's
/// clock when it has one (`timestamping/enabled`, set by every `laser`
/// process).
fn spawn_publisher(
    session: &zenoh::Session,
    keys: &Keys,
    states: Receiver<StateMsg>,
    history: usize,
) -> Result<thread::JoinHandle<()>> {
    use zenoh_ext::{AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig, RepliesConfig};
    let builder = session
        .declare_publisher(keys.state())
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Drop)
        .sample_miss_detection(MissDetectionConfig::default())
        .publisher_detection();
    // The cache's replies drop rather than block: zenoh-ext holds the
    // cache while it answers, and every put waits for it.
    let builder =
        if history > 0 {
            builder.cache(CacheConfig::default().max_samples(history).replies_config(
                RepliesConfig::default().congestion_control(CongestionControl::Drop),
            ))
        } else {
            builder
        };
    let publisher = builder.wait().map_err(zerr)?;
    Ok(thread::Builder::new()
        .name("twin-publish".into())
        .spawn(move || {
            let mut failed = 0u64;
            for msg in states {
                let json = to_json(&msg);
                if let Err(e) = publisher.put(json).wait() {
                    // The first, then every thousandth.
                    failed += 1;
                    if failed == 1 || failed.is_multiple_of(1000) {
                        tracing::warn!(so_far = failed, error = %e, "cannot publish a state");
                    }
                }
            }
        })?)
}

/// How a command's queryable takes what it is asked.
#[derive(Clone, Copy)]
enum Door {
    /// The plain key, from other sessions: `by` is only claimed.
    Bus,
    /// The plain key, from this process's own sessions (`laser serve`'s
    /// SSH sessions beside its embedded twin): `by` is theirs.
    InProcess,
    /// `<key>/by/<user>`, from anyone: the author is the account.
    Account,
}

/// Three queryables per command: the plain key from the bus, the same
/// from this process, and `by/<user>`. Their callbacks only queue the
/// query for the server, in the lane its author and command give (and
/// refuse at once when that lane is full).
fn command_queryables(
    session: &zenoh::Session,
    keys: &Keys,
    requests: &Arc<Inbox<Queued>>,
    published: &Arc<Mutex<Published>>,
) -> Result<Vec<zenoh::query::Queryable<()>>> {
    use zenoh::sample::Locality;
    let mut queryables = Vec::new();
    for command in Command::ALL {
        let key = keys.cmd(command);
        for (door, key, origin) in [
            (Door::Bus, key.clone(), Locality::Remote),
            (Door::InProcess, key.clone(), Locality::SessionLocal),
            (
                Door::Account,
                laser_bus::keys::by_anyone(&key),
                Locality::Any,
            ),
        ] {
            let (inbox, published) = (requests.clone(), published.clone());
            let q = session
                .declare_queryable(key)
                .allowed_origin(origin)
                .callback(move |query| {
                    let origin = match door {
                        Door::Bus => Origin::Bus,
                        Door::InProcess => Origin::InProcess,
                        // A wildcard in place of the account names
                        // nobody: not answered.
                        Door::Account => match laser_bus::keys::author_of(query.key_expr()) {
                            Some(user) => Origin::Account(user.to_owned()),
                            None => return,
                        },
                    };
                    let payload = query.payload().map(|p| p.to_bytes());
                    let holder = published
                        .lock()
                        .unwrap_or_else(PoisonError::into_inner)
                        .holder
                        .clone();
                    let lane =
                        commands::lane(command, &origin, payload.as_deref(), holder.as_ref());
                    let queued = Queued {
                        command,
                        origin,
                        query,
                    };
                    if let Err(q) = inbox.push(lane, queued) {
                        send_reply(
                            &q.query,
                            to_json(&Refusal::QueueFull { server: "twin" }.reply()),
                        );
                    }
                })
                .wait()
                .map_err(zerr)?;
            queryables.push(q);
        }
    }
    Ok(queryables)
}

/// Queryables that answer with what was last published: `twin/info` and
/// `twin/analysis/<axis>`.
fn published_queryables(
    session: &zenoh::Session,
    keys: &Keys,
    published: &Arc<Mutex<Published>>,
) -> Result<Vec<zenoh::query::Queryable<()>>> {
    let info = published.clone();
    let info = session
        .declare_queryable(keys.info())
        .callback(move |query| {
            let json = info
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .info
                .clone();
            send_reply(&query, json);
        })
        .wait()
        .map_err(zerr)?;
    let analyses = published.clone();
    let keys_for_analysis = keys.clone();
    let analysis = session
        .declare_queryable(keys.analysis_all())
        .callback(move |query| {
            for axis in Axis::ALL {
                let key = keys_for_analysis.analysis(axis);
                let Ok(ke) = KeyExpr::try_from(key) else {
                    continue;
                };
                if query.key_expr().intersects(&ke) {
                    let json = analyses
                        .lock()
                        .unwrap_or_else(PoisonError::into_inner)
                        .analyses[axis as usize]
                        .clone();
                    let sent = query
                        .reply(ke, json)
                        .encoding(Encoding::APPLICATION_JSON)
                        .wait();
                    if let Err(e) = sent {
                        tracing::warn!(key = %query.key_expr(), error = %e, "cannot reply");
                    }
                }
            }
        })
        .wait()
        .map_err(zerr)?;
    let lock = published.clone();
    let lock = session
        .declare_queryable(keys.lock())
        .callback(move |query| {
            let json = lock
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .lock
                .clone();
            send_reply(&query, json);
        })
        .wait()
        .map_err(zerr)?;
    // The kept changes, one reply each, oldest first (ask without
    // consolidation to get them all).
    let changes = published.clone();
    let changes = session
        .declare_queryable(keys.changes())
        .callback(move |query| {
            let all = changes
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .changes
                .clone();
            for json in all {
                send_reply(&query, json);
            }
        })
        .wait()
        .map_err(zerr)?;
    Ok(vec![info, analysis, lock, changes])
}

impl Twin {
    /// Stops the threads and closes the session; says what the loop
    /// counted when it dropped or slipped.
    pub fn stop(self) -> Result<()> {
        let counters = self.stop_with_counters()?;
        if counters.dropped > 0 || counters.slips > 0 {
            tracing::warn!(
                "{} state messages dropped (publisher behind), {} times fell behind the clock \
                 and skipped ahead",
                counters.dropped,
                counters.slips
            );
        }
        Ok(())
    }

    /// Stops the threads and closes the session; returns what the loop
    /// counted.
    pub fn stop_with_counters(mut self) -> Result<Counters> {
        // Queryables go first, so that no request waits on a stopped loop.
        self._queryables.clear();
        self.stop.store(true, Ordering::Relaxed);
        let counters = match self.engine.take().map(thread::JoinHandle::join) {
            Some(Ok(c)) => c,
            Some(Err(_)) => {
                tracing::error!("the loop panicked");
                Counters::default()
            }
            None => Counters::default(),
        };
        for t in std::mem::take(&mut self.threads) {
            if t.join().is_err() {
                tracing::error!("a thread panicked");
            }
        }
        self.session.close().wait().map_err(zerr)?;
        Ok(counters)
    }
}

/// The model, in a few words.
fn twin_model_line(m: &ModelInfo) -> String {
    match &m.fitted {
        Some(f) => format!("{} ({f})", m.name),
        None => m.name.clone(),
    }
}

/// Runs `laser twin` until Ctrl-C, SIGTERM or `--duration`.
pub fn run(args: &Args) -> Result<()> {
    let keys = args.bus.keys()?;
    let mut config = args.config.load()?;
    if let Some(base) = args.base {
        config.base.profile = base;
    }
    check_rate(args.rate_hz)?;
    check_history(args.history)?;
    let zenoh_config = zenoh::Config::try_from(&args.bus)?;
    let duration = args
        .duration
        .map(|d| connect::seconds("--duration", d, connect::MAX_SECONDS))
        .transpose()?;
    let runtime = connect::runtime()?;
    runtime.block_on(async {
        let session = connect::open_session(zenoh_config).await?;
        let mode = if args.paused {
            Mode::Paused
        } else {
            Mode::Running
        };
        let zid = session.zid();
        let twin = start_model(
            session,
            &keys,
            config,
            Setup {
                model: args.config.model(),
                state_rate_hz: args.rate_hz,
                mode,
                lock_idle: connect::seconds("--lock-idle", args.lock_idle, connect::MAX_SECONDS)?,
                history_s: args.history,
            },
        )?;
        tracing::info!(
            "unit {} on {}/** (zenoh id {zid}), model {}, state at {} Hz{}",
            keys.unit(),
            keys.prefix(),
            twin_model_line(&args.config.model()),
            (twin.state_rate_hz * 10.0).round() / 10.0,
            if args.paused { ", paused" } else { "" }
        );
        let reason = wait_for_stop(duration).await;
        tracing::info!("{reason}, stopping");
        tokio::task::spawn_blocking(move || twin.stop()).await?
    })
}
