//! `laser record`: the bus to an MCAP file.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crate::{Incoming, RecordOptions, Recorder};
use anyhow::{Context, Result, bail};
use twin::bus::{Command, Keys, Mode, TwinInfo};
use zenoh::sample::Sample;

use twin::bus::connect::{self, BusArgs, wait_for_stop, zerr};

/// Arguments of `laser record`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// How to reach the bus.
    #[command(flatten)]
    pub bus: BusArgs,
    /// The MCAP file to write.
    #[arg(short, long, value_name = "FILE")]
    pub output: PathBuf,
    /// Key expression to record (default `laser/<unit>/**`).
    #[arg(long, value_name = "EXPR")]
    pub keys: Option<String>,
    /// Stop after this many seconds (default: until Ctrl-C or SIGTERM).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Run a twin of its own and record it through a script (12 s): a 1 cm
    /// step of yaw at 1 s and of pitch at 4 s, yaw kp 0.03 at 7 s, yaw
    /// back at 8 s. With `laser bridge` and its emulator beside it: the
    /// sample recording (recordings/make-sample.sh).
    #[arg(long)]
    pub demo: bool,
}

/// How long the file may go without a flush: at most this much is lost if
/// the recorder dies.
const FLUSH_EVERY: Duration = Duration::from_millis(500);

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// A sample as the recorder keeps it.
fn incoming(sample: &Sample) -> Incoming {
    let log_time_ns = now_ns();
    let publish_time_ns = sample
        .timestamp()
        .and_then(|t| {
            t.get_time()
                .to_system_time()
                .duration_since(UNIX_EPOCH)
                .ok()
        })
        .map_or(log_time_ns, |d| {
            u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
        });
    Incoming {
        key: sample.key_expr().to_string(),
        payload: sample.payload().to_bytes().into_owned(),
        log_time_ns,
        publish_time_ns,
    }
}

/// Messages dropped because the writer was behind, per key.
type Dropped = Arc<Mutex<BTreeMap<String, u64>>>;

/// A recording in progress: a subscriber feeding a writer thread.
pub struct Recording {
    stop: Arc<AtomicBool>,
    writer: Option<std::thread::JoinHandle<Result<Summary>>>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    _token: zenoh::liveliness::LivelinessToken,
    received: Arc<AtomicU64>,
}

/// What a finished recording holds.
#[derive(Debug, Clone, Default)]
pub struct Summary {
    /// Messages written, per key.
    pub counts: BTreeMap<String, u64>,
    /// Messages dropped, per key.
    pub dropped: BTreeMap<String, u64>,
}

impl Summary {
    /// One line for the user.
    pub fn line(&self, path: &std::path::Path) -> String {
        let n: u64 = self.counts.values().sum();
        let lost: u64 = self.dropped.values().sum();
        let mut s = format!(
            "{n} messages on {} keys in {}",
            self.counts.len(),
            path.display()
        );
        if lost > 0 {
            s.push_str(&format!(", {lost} dropped: {:?}", self.dropped));
        }
        s
    }
}

fn session_metadata(keys: &Keys, expr: &str, info: Option<&TwinInfo>) -> BTreeMap<String, String> {
    let mut m = BTreeMap::from([
        ("unit".to_owned(), keys.unit().to_owned()),
        ("keys".to_owned(), expr.to_owned()),
        (
            "program".to_owned(),
            format!("laser {}", env!("CARGO_PKG_VERSION")),
        ),
        ("started_unix_ns".to_owned(), now_ns().to_string()),
    ]);
    match info {
        Some(i) => {
            m.insert(
                "twin_info".into(),
                serde_json::to_string(i).unwrap_or_default(),
            );
            for axis in twin::Axis::ALL {
                let g = i.config.axis(axis).gains;
                m.insert(
                    format!("{axis}.gains"),
                    serde_json::to_string(&g).unwrap_or_default(),
                );
            }
        }
        None => {
            m.insert("twin_info".into(), "no twin answered at the start".into());
        }
    }
    m
}

/// Gains as metadata, when a `twin/info` says they changed.
fn gains_metadata(info: &TwinInfo, log_time_ns: u64) -> BTreeMap<String, String> {
    let mut m = BTreeMap::from([
        ("log_time_ns".to_owned(), log_time_ns.to_string()),
        ("t_s".to_owned(), info.t_s.to_string()),
    ]);
    for axis in twin::Axis::ALL {
        let g = info.config.axis(axis).gains;
        m.insert(
            format!("{axis}.gains"),
            serde_json::to_string(&g).unwrap_or_default(),
        );
    }
    m
}

fn write_loop(
    mut rec: Recorder,
    rx: &Receiver<Incoming>,
    stop: &AtomicBool,
    dropped: &Dropped,
    info_key: &str,
    mut gains: Option<[twin::Gains; 2]>,
) -> Result<Summary> {
    let mut last_flush = Instant::now();
    let mut reported = 0;
    loop {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(m) => {
                if m.key == info_key
                    && let Ok(info) = serde_json::from_slice::<TwinInfo>(&m.payload)
                {
                    let now = [info.config.yaw.gains, info.config.pitch.gains];
                    if gains != Some(now) {
                        rec.metadata("laser.gains", gains_metadata(&info, m.log_time_ns))?;
                        gains = Some(now);
                    }
                }
                rec.write(&m)?;
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if last_flush.elapsed() >= FLUSH_EVERY {
            rec.flush()?;
            last_flush = Instant::now();
            let lost: u64 = dropped
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .values()
                .sum();
            if lost > reported {
                eprintln!("laser record: behind, {lost} messages dropped so far");
                reported = lost;
            }
        }
        if stop.load(Ordering::Relaxed) && rx.try_recv().is_err() {
            break;
        }
    }
    // What is still queued goes in too.
    while let Ok(m) = rx.try_recv() {
        rec.write(&m)?;
    }
    let dropped = dropped
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .clone();
    if !dropped.is_empty() {
        let m = dropped
            .iter()
            .map(|(k, n)| (k.clone(), n.to_string()))
            .collect();
        rec.metadata("laser.dropped", m)?;
    }
    let counts = rec.counts();
    rec.finish()?;
    Ok(Summary { counts, dropped })
}

/// What the twin says now about itself (info and analyses), as samples
/// to open the recording with, so that it explains itself from its start.
async fn twin_snapshot(session: &zenoh::Session, keys: &Keys) -> Vec<Incoming> {
    let mut out = Vec::new();
    for key in [keys.info(), keys.analysis_all()] {
        let Ok(replies) = session.get(key).timeout(Duration::from_secs(2)).await else {
            continue;
        };
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                out.push(incoming(sample));
            }
        }
    }
    out
}

/// Starts recording `expr` into `path`.
pub async fn start(
    session: &zenoh::Session,
    keys: &Keys,
    expr: &str,
    path: &std::path::Path,
) -> Result<Recording> {
    let rec = Recorder::create(path, &RecordOptions::default())
        .with_context(|| format!("cannot record to {}", path.display()))?;
    let snapshot = twin_snapshot(session, keys).await;
    let info: Option<TwinInfo> = snapshot
        .iter()
        .find(|m| m.key == keys.info())
        .and_then(|m| serde_json::from_slice(&m.payload).ok());
    let mut rec = rec;
    rec.metadata("laser.session", session_metadata(keys, expr, info.as_ref()))?;
    for m in &snapshot {
        rec.write(m)?;
    }
    rec.flush()?;
    let (tx, rx): (SyncSender<Incoming>, _) = sync_channel(1 << 16);
    let dropped: Dropped = Arc::default();
    let d = dropped.clone();
    let received = Arc::new(AtomicU64::new(0));
    let r = received.clone();
    let subscriber = session
        .declare_subscriber(expr.to_owned())
        .callback(move |sample| {
            r.fetch_add(1, Ordering::Relaxed);
            let m = incoming(&sample);
            match tx.try_send(m) {
                Ok(()) => {}
                Err(TrySendError::Full(m) | TrySendError::Disconnected(m)) => {
                    *d.lock()
                        .unwrap_or_else(PoisonError::into_inner)
                        .entry(m.key)
                        .or_default() += 1;
                }
            }
        })
        .await
        .map_err(|e| zerr(&e))?;
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let d = dropped;
    let info_key = keys.info();
    let gains = info.map(|i| [i.config.yaw.gains, i.config.pitch.gains]);
    let writer = std::thread::Builder::new()
        .name("record-writer".into())
        .spawn(move || write_loop(rec, &rx, &s, &d, &info_key, gains))?;
    let token = session
        .liveliness()
        .declare_token(format!("{}/alive/recorder", keys.prefix()))
        .await
        .map_err(|e| zerr(&e))?;
    Ok(Recording {
        stop,
        writer: Some(writer),
        _subscriber: subscriber,
        _token: token,
        received,
    })
}

impl Recording {
    /// Samples received so far (written or dropped).
    pub fn received(&self) -> u64 {
        self.received.load(Ordering::Relaxed)
    }

    /// Stops, writes what is queued and finishes the file.
    pub fn stop(mut self) -> Result<Summary> {
        // Dropping the subscriber closes the queue once it is drained.
        self.stop.store(true, Ordering::Relaxed);
        let writer = self.writer.take();
        drop(self);
        match writer.map(std::thread::JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => bail!("the recording thread panicked"),
            None => bail!("already stopped"),
        }
    }
}

/// The demo's script, s after the start: a 1 cm step of yaw at 1 s and
/// of pitch at 4 s, a softer yaw gain at 7 s, and yaw back at 8 s.
const DEMO: [(f64, Command, &str); 4] = [
    (1.0, Command::Step, r#"{"axis": "yaw", "step_cm": 1.0}"#),
    (4.0, Command::Step, r#"{"axis": "pitch", "step_cm": 1.0}"#),
    (7.0, Command::Gains, r#"{"axis": "yaw", "kp": 0.03}"#),
    (8.0, Command::Step, r#"{"axis": "yaw", "step_cm": -1.0}"#),
];

/// How long the demo records by default, s.
const DEMO_S: u64 = 12;

/// Runs the demo's script against the twin.
async fn demo_script(
    session: &zenoh::Session,
    keys: &Keys,
    start: tokio::time::Instant,
) -> Result<()> {
    for (at_s, command, payload) in DEMO {
        tokio::time::sleep_until(start + Duration::from_secs_f64(at_s)).await;
        let replies = session
            .get(keys.cmd(command))
            .payload(payload)
            .timeout(Duration::from_secs(2))
            .await
            .map_err(|e| zerr(&e))?;
        let reply = replies
            .recv_async()
            .await
            .map_err(|_| anyhow::anyhow!("the demo twin did not answer"))?;
        let sample = reply
            .result()
            .map_err(|_| anyhow::anyhow!("the demo twin refused {payload}"))?;
        let answer: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes())?;
        if answer["ok"] != true {
            bail!("the demo twin refused {payload}: {answer}");
        }
    }
    Ok(())
}

/// Runs `laser record`.
pub fn run(args: &Args) -> Result<()> {
    let keys = args.bus.keys()?;
    let expr = args.keys.clone().unwrap_or_else(|| keys.all());
    zenoh::key_expr::KeyExpr::try_from(expr.clone())
        .map_err(|e| zerr(&e))
        .with_context(|| format!("--keys {expr}"))?;
    let duration = match (args.duration, args.demo) {
        (Some(d), _) => Some(connect::seconds("--duration", d, connect::MAX_SECONDS)?),
        (None, true) => Some(Duration::from_secs(DEMO_S)),
        (None, false) => None,
    };
    let zenoh_config = zenoh::Config::try_from(&args.bus)?;
    let runtime = connect::runtime()?;
    runtime.block_on(async {
        let session = connect::open_session(zenoh_config).await?;
        let twin = if args.demo {
            let config = twin::Config::from_toml(twin::params::PAPER_TOML, "paper")?;
            Some(twin::node::start(
                session.clone(),
                &keys,
                config,
                200.0,
                Mode::Running,
            )?)
        } else {
            None
        };
        let recording = start(&session, &keys, &expr, &args.output).await?;
        eprintln!(
            "laser record: recording {expr} to {}",
            args.output.display()
        );
        let reason = if args.demo {
            let start = tokio::time::Instant::now();
            let total = duration.unwrap_or(Duration::from_secs(DEMO_S));
            tokio::select! {
                r = async {
                    demo_script(&session, &keys, start).await?;
                    std::future::pending::<()>().await;
                    Ok::<_, anyhow::Error>("")
                } => r?,
                () = tokio::time::sleep_until(start + total) => "duration reached",
                r = wait_for_stop(None) => r,
            }
        } else {
            wait_for_stop(duration).await
        };
        let summary = tokio::task::spawn_blocking(move || recording.stop()).await??;
        eprintln!("laser record: {reason}; {}", summary.line(&args.output));
        if let Some(t) = twin {
            tokio::task::spawn_blocking(move || t.stop()).await??;
        }
        session.close().await.map_err(|e| zerr(&e))?;
        Ok(())
    })
}
