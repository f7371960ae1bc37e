//! `laser record`: the bus to an MCAP file.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crate::{Incoming, RecordOptions, Recorder};
use anyhow::{Context, Result, bail};
use laser_bus::{Command, Keys, Mode, TwinInfo};
use zenoh::sample::Sample;

use laser_kit::connect::{self, BusArgs, wait_for_stop, zerr};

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
    /// Replace FILE if it exists (without this, an existing file is never
    /// touched).
    #[arg(long)]
    pub force: bool,
    /// Stop after this many seconds (default: until Ctrl-C or SIGTERM).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Start a new file every S seconds: FILE, then FILE's stem with
    /// `-part2`, `-part3`, ... Each file is complete on its own (the
    /// session and the twin's info first); the recorder's memory holds
    /// one file's index, which grows with the file.
    #[arg(
        long,
        value_name = "S",
        default_value_t = PART_S,
        allow_negative_numbers = true
    )]
    pub split_s: f64,
    /// Run a twin of its own and record it through a script (12 s): a 1 cm
    /// step of yaw at 1 s and of pitch at 4 s, yaw kp 0.03 at 7 s, yaw
    /// back at 8 s. With `laser bridge` and its emulator beside it: the
    /// sample recording (recordings/make-sample.sh).
    #[arg(long)]
    pub demo: bool,
    /// Also write each unit's 3D scene for Foxglove's 3D panel, 50 a
    /// second of its twin's clock, drawn from its states, and its camera's
    /// previews as images with what the tracker saw: what `laser foxglove`
    /// serves live, on the same topics (`/laser/<unit>/scene/tf`,
    /// `/laser/<unit>/scene`, `/laser/<unit>/camera/image`,
    /// `/laser/<unit>/camera/annotations`; not keys of the bus, which
    /// replay leaves out).
    #[arg(long)]
    pub scene: bool,
}

/// How long the file may go without a flush: at most this much is lost if
/// the recorder dies.
const FLUSH_EVERY: Duration = Duration::from_millis(500);

/// How long one file of a recording lasts by default, s: an MCAP
/// writer keeps every chunk's index (a few hundred bytes, two to five
/// chunks a second) until the file is finished.
pub const PART_S: f64 = 3600.0;

/// A recording cut into files of `every` each, so that no file's index
/// (kept in memory until the file is finished) grows without bound.
#[derive(Debug, Clone)]
pub struct Parts {
    /// How long each file records, by its messages' receive times.
    pub every: Duration,
    /// The first file: the next are its stem with `-part2`, `-part3`, ...
    pub first: PathBuf,
    /// Replace files of those names (else one there is never touched).
    pub force: bool,
}

/// The path of part `n` (1: the first file itself).
#[must_use]
pub fn part_path(first: &std::path::Path, n: u32) -> PathBuf {
    if n <= 1 {
        return first.to_owned();
    }
    let stem = first
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    let name = match first.extension() {
        Some(ext) => format!("{stem}-part{n}.{}", ext.to_string_lossy()),
        None => format!("{stem}-part{n}"),
    };
    first.with_file_name(name)
}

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

/// Where the samples of a recording went, shared by the subscriber's
/// callback and the writer thread: every sample received is written or
/// dropped, and each drop is counted under its reason.
#[derive(Debug, Default)]
struct Shared {
    /// Samples taken in: the twin's snapshot asked at the start, then
    /// every one the callback got.
    received: u64,
    /// Samples dropped, by reason (the key, for a writer behind).
    dropped: BTreeMap<String, u64>,
    /// The first error of the file, and how many there were.
    error: Option<(String, u64)>,
    /// The writer has finished: the callback takes nothing more.
    closed: bool,
}

/// Keys named one by one in the drop counts; past these, drops of a
/// writer behind go under one reason (the counts stay small).
const DROP_KEYS: usize = 256;

/// The reason of samples dropped on keys past [`DROP_KEYS`].
const BEHIND_OTHER: &str = "(writer behind, other keys)";

/// The reason of samples dropped on keys past the channel limit.
fn over_limit(max: usize) -> String {
    format!("(keys past the limit of {max})")
}

/// The reason of samples dropped because the file could not be written.
const WRITE_ERROR: &str = "(write error)";

impl Shared {
    fn drop_one(&mut self, reason: &str) {
        if let Some(n) = self.dropped.get_mut(reason) {
            *n += 1;
        } else {
            self.dropped.insert(reason.to_owned(), 1);
        }
    }

    fn behind(&mut self, key: &str) {
        if self.dropped.contains_key(key) || self.dropped.len() < DROP_KEYS {
            self.drop_one(key);
        } else {
            self.drop_one(BEHIND_OTHER);
        }
    }

    fn failed(&mut self, e: &crate::Error) {
        match &mut self.error {
            Some((_, n)) => *n += 1,
            None => self.error = Some((chain(e), 1)),
        }
    }
}

/// An error with its causes: `MCAP: I/O error ...: No space left on device`.
fn chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let text = c.to_string();
        if !s.ends_with(&text) {
            s.push_str(": ");
            s.push_str(&text);
        }
        cause = c.source();
    }
    s
}

fn lock(shared: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A recording in progress: subscribers feeding a writer thread.
pub struct Recording {
    stop: Arc<AtomicBool>,
    writer: Option<std::thread::JoinHandle<Summary>>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    /// Boxed: it is large, and a recording is moved about.
    _states: Option<Box<zenoh_ext::AdvancedSubscriber<()>>>,
    _token: zenoh::liveliness::LivelinessToken,
    shared: Arc<Mutex<Shared>>,
}

/// Where the subscribers' samples go: the writer's queue, each counted.
#[derive(Clone)]
struct Feed {
    tx: SyncSender<Incoming>,
    shared: Arc<Mutex<Shared>>,
}

impl Feed {
    fn take(&self, sample: &Sample) {
        let m = incoming(sample);
        let mut s = lock(&self.shared);
        if s.closed {
            return;
        }
        s.received += 1;
        match self.tx.try_send(m) {
            Ok(()) => {}
            Err(TrySendError::Full(m) | TrySendError::Disconnected(m)) => s.behind(&m.key),
        }
    }
}

/// How long the recorder waits for a twin's cache to answer for the
/// states it missed (the states after them wait as long).
const RECOVERY_TIMEOUT: Duration = Duration::from_secs(5);

/// The twins' states that `expr` records whole: every unit's when it
/// takes them all (`laser/**`), else the unit's own (`laser/<unit>/**`).
/// They come through Zenoh's advanced subscriber, which asks a twin's
/// cache again for the states it missed (a router that restarted, a
/// client that moved to another router).
fn states_of(expr: &str, keys: &Keys) -> Option<zenoh::key_expr::KeyExpr<'static>> {
    let expr = zenoh::key_expr::KeyExpr::try_from(expr.to_owned()).ok()?;
    let every = format!("{}/*/twin/state", laser_bus::keys::ROOT);
    [every, keys.state()]
        .into_iter()
        .filter_map(|k| zenoh::key_expr::KeyExpr::try_from(k).ok())
        .find(|k| expr.includes(k))
}

/// How a recording is doing, while it runs.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Status {
    /// Samples received so far.
    pub received: u64,
    /// Samples dropped so far, all reasons.
    pub dropped: u64,
    /// The first error writing the file, and how many there were.
    pub error: Option<(String, u64)>,
}

/// What a finished recording holds.
#[derive(Debug, Clone, Default)]
pub struct Summary {
    /// Samples received: written plus dropped.
    pub received: u64,
    /// Messages written, per key (once: the twin's info and analyses that
    /// open each further file are not counted again).
    pub counts: BTreeMap<String, u64>,
    /// Messages dropped, by reason: a key (the writer was behind), or a
    /// reason in brackets.
    pub dropped: BTreeMap<String, u64>,
    /// The first error writing the file, and how many there were.
    pub error: Option<(String, u64)>,
    /// The files written after the first (`--split-s`).
    pub more_files: Vec<PathBuf>,
}

impl Summary {
    /// Messages of the bus written.
    #[must_use]
    pub fn written(&self) -> u64 {
        self.counts
            .iter()
            .filter(|(k, _)| !crate::scene::is_topic(k))
            .map(|(_, n)| n)
            .sum()
    }

    /// Messages of the units' 3D scenes written (`--scene`), and on how
    /// many topics.
    #[must_use]
    pub fn drawn(&self) -> (u64, usize) {
        self.counts
            .iter()
            .filter(|(k, _)| crate::scene::is_topic(k))
            .fold((0, 0), |(n, t), (_, c)| (n + c, t + 1))
    }

    /// One line for the user.
    pub fn line(&self, path: &std::path::Path) -> String {
        let n = self.written();
        let (drawn, scene_topics) = self.drawn();
        let lost: u64 = self.dropped.values().sum();
        let more = match self.more_files.as_slice() {
            [] => String::new(),
            files => format!(
                " and {} more ({})",
                files.len(),
                files
                    .iter()
                    .map(|f| f.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        };
        let mut s = format!(
            "{n} messages on {} keys in {}{more}; {} received = {n} written + {lost} dropped",
            self.counts.len() - scene_topics,
            path.display(),
            self.received,
        );
        if drawn > 0 {
            s.push_str(&format!(
                "; and {drawn} messages drawn for Foxglove (the 3D scene, the camera's image) \
                 on {scene_topics} topics"
            ));
        }
        if lost > 0 {
            s.push_str(&format!(" {:?}", self.dropped));
        }
        if let Some((e, count)) = &self.error {
            s.push_str(&format!("; {count} write errors, the first: {e}"));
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

/// The writer thread's side: the file, and where its failures are told.
struct Writer<'a> {
    rec: Recorder,
    shared: &'a Mutex<Shared>,
    info_key: &'a str,
    gains: Option<[twin::Gains; 2]>,
    parts: Option<Cutting>,
    /// The units' views for Foxglove, when recorded.
    scene: Option<crate::scene::Recorded>,
}

/// Where a recording in parts is.
struct Cutting {
    parts: Parts,
    keys: Keys,
    expr: String,
    /// The part being written (1: the first file).
    n: u32,
    /// When its first message came, ns since the epoch.
    started_ns: Option<u64>,
    /// What the parts written so far hold, per key.
    counts: BTreeMap<String, u64>,
    /// The messages written again at the start of a part, per key.
    repeated: BTreeMap<String, u64>,
    files: Vec<PathBuf>,
    /// The newest of what a twin says about itself (info, analyses,
    /// lock), to open the next part with.
    snapshot: BTreeMap<String, Incoming>,
}

impl Cutting {
    fn keep(&mut self, m: &Incoming) {
        let about = ["/twin/info", "/twin/lock"]
            .iter()
            .any(|k| m.key.ends_with(k))
            || m.key.contains("/twin/analysis/");
        if about {
            self.snapshot.insert(m.key.clone(), m.clone());
        }
    }

    /// Whether `m` belongs in the next part.
    fn due(&mut self, m: &Incoming) -> bool {
        let started = *self.started_ns.get_or_insert(m.log_time_ns);
        let every = u64::try_from(self.parts.every.as_nanos()).unwrap_or(u64::MAX);
        m.log_time_ns.saturating_sub(started) >= every
    }
}

impl Writer<'_> {
    /// Finishes this part and goes on in the next, which opens with the
    /// session and what the twins last said of themselves; a next part
    /// that cannot be created is said, and this one goes on.
    fn next_part(&mut self, now_ns: u64) {
        let Some(c) = self.parts.as_mut() else {
            return;
        };
        let path = part_path(&c.parts.first, c.n + 1);
        let mut next = match create(&path, c.parts.force) {
            Ok(r) => r,
            Err(e) => {
                tracing::error!("cannot start the next file: {e:#}; going on in this one");
                c.started_ns = Some(now_ns);
                return;
            }
        };
        let info = c
            .snapshot
            .get(&c.keys.info())
            .and_then(|m| serde_json::from_slice::<TwinInfo>(&m.payload).ok());
        let mut session = session_metadata(&c.keys, &c.expr, info.as_ref());
        if info.is_none() {
            session.insert("twin_info".into(), "none seen before this file".into());
        }
        session.insert("part".into(), (c.n + 1).to_string());
        session.insert(
            "previous_part".into(),
            part_path(&c.parts.first, c.n).display().to_string(),
        );
        let opened = next.metadata("laser.session", session).and_then(|()| {
            c.snapshot.values().try_for_each(|m| next.write(m))?;
            next.flush()
        });
        // Written again, not received again: not counted twice.
        for m in c.snapshot.values() {
            *c.repeated.entry(m.key.clone()).or_default() += 1;
        }
        if let Err(e) = opened {
            lock(self.shared).failed(&e);
        }
        let done = std::mem::replace(&mut self.rec, next);
        for (k, n) in done.counts() {
            *c.counts.entry(k).or_default() += n;
        }
        if let Err(e) = done.finish() {
            lock(self.shared).failed(&e);
        }
        c.n += 1;
        c.started_ns = Some(now_ns);
        c.files.push(path);
    }

    /// Writes one sample, or counts it as dropped with its reason; a
    /// failure never stops the writer.
    fn take(&mut self, m: &Incoming) {
        if self.parts.as_mut().is_some_and(|c| c.due(m)) {
            self.next_part(m.log_time_ns);
        }
        if let Some(c) = self.parts.as_mut() {
            c.keep(m);
        }
        if m.key == self.info_key
            && let Ok(info) = serde_json::from_slice::<TwinInfo>(&m.payload)
        {
            let now = [info.config.yaw.gains, info.config.pitch.gains];
            if self.gains != Some(now) {
                match self
                    .rec
                    .metadata("laser.gains", gains_metadata(&info, m.log_time_ns))
                {
                    Ok(()) => self.gains = Some(now),
                    Err(e) => lock(self.shared).failed(&e),
                }
            }
        }
        let written = self.rec.write(m);
        self.count(written);
        let drawn = self
            .scene
            .as_mut()
            .map(|sc| sc.take(&m.key, &m.payload, m.log_time_ns))
            .unwrap_or_default();
        for e in drawn {
            let written = self.rec.write_derived(&crate::write::Derived {
                topic: &e.topic,
                schema_name: &e.schema.name,
                schema_encoding: &e.schema.encoding,
                schema: &e.schema.data,
                message_encoding: &e.message_encoding,
                payload: &e.payload,
                time_ns: m.log_time_ns,
            });
            self.count(written);
        }
    }

    /// Counts what a write did not write, with its reason.
    fn count(&self, written: crate::Result<()>) {
        match written {
            Ok(()) => {}
            Err(crate::Error::TooManyKeys(max)) => {
                lock(self.shared).drop_one(&over_limit(max));
            }
            Err(e) => {
                let mut s = lock(self.shared);
                s.failed(&e);
                s.drop_one(WRITE_ERROR);
            }
        }
    }

    fn flush(&mut self) {
        if let Err(e) = self.rec.flush() {
            lock(self.shared).failed(&e);
        }
    }
}

fn write_loop(
    rec: Recorder,
    rx: &Receiver<Incoming>,
    stop: &AtomicBool,
    shared: &Mutex<Shared>,
    (info_key, gains): (&str, Option<[twin::Gains; 2]>),
    parts: Option<Cutting>,
    scene: bool,
) -> Summary {
    let mut w = Writer {
        rec,
        shared,
        info_key,
        gains,
        parts,
        scene: scene.then(crate::scene::Recorded::default),
    };
    let mut last_flush = Instant::now();
    loop {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(m) => w.take(&m),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if last_flush.elapsed() >= FLUSH_EVERY {
            w.flush();
            last_flush = Instant::now();
        }
        if stop.load(Ordering::Relaxed) {
            break;
        }
    }
    // Close the door first (the callback checks it under the lock), then
    // everything that got in is written: nothing is lost uncounted.
    lock(shared).closed = true;
    while let Ok(m) = rx.try_recv() {
        w.take(&m);
    }
    let Writer { mut rec, parts, .. } = w;
    let dropped = lock(shared).dropped.clone();
    if !dropped.is_empty() {
        let m = dropped
            .iter()
            .map(|(k, n)| (k.clone(), n.to_string()))
            .collect();
        if let Err(e) = rec.metadata("laser.dropped", m) {
            lock(shared).failed(&e);
        }
    }
    let (mut counts, repeated, more_files) =
        parts.map_or_else(Default::default, |c| (c.counts, c.repeated, c.files));
    for (k, n) in rec.counts() {
        *counts.entry(k).or_default() += n;
    }
    for (k, n) in repeated {
        if let Some(c) = counts.get_mut(&k) {
            *c = c.saturating_sub(n);
        }
    }
    if let Err(e) = rec.finish() {
        lock(shared).failed(&e);
    }
    let s = lock(shared);
    Summary {
        received: s.received,
        counts,
        dropped: s.dropped.clone(),
        error: s.error.clone(),
        more_files,
    }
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

/// Creates the file of a recording: a new one, or with `force` one that
/// replaces what is there.
pub fn create(path: &std::path::Path, force: bool) -> Result<Recorder> {
    let options = RecordOptions::default();
    let made = if force {
        Recorder::create(path, &options)
    } else {
        Recorder::create_new(path, &options)
    };
    match made {
        Ok(r) => Ok(r),
        Err(crate::Error::Exists(p)) => {
            bail!("{p} exists: not overwriting it (--force replaces it)")
        }
        Err(e) => Err(e).with_context(|| format!("cannot record to {}", path.display())),
    }
}

/// Numbers the recorders of this process, for their liveliness tokens.
static RECORDERS: AtomicU64 = AtomicU64::new(0);

/// Starts recording `expr` into `rec` (a file just created), in one
/// file.
pub async fn start(
    session: &zenoh::Session,
    keys: &Keys,
    expr: &str,
    rec: Recorder,
) -> Result<Recording> {
    start_in_parts(session, keys, expr, rec, None, false).await
}

/// Starts recording `expr` into `rec` (the file just created at
/// `parts.first`), going on in a new file every `parts.every`; with
/// `scene`, each unit's 3D scene beside the bus ([`Args::scene`]).
pub async fn start_in_parts(
    session: &zenoh::Session,
    keys: &Keys,
    expr: &str,
    mut rec: Recorder,
    parts: Option<Parts>,
    scene: bool,
) -> Result<Recording> {
    let snapshot = twin_snapshot(session, keys).await;
    let info: Option<TwinInfo> = snapshot
        .iter()
        .find(|m| m.key == keys.info())
        .and_then(|m| serde_json::from_slice(&m.payload).ok());
    rec.metadata("laser.session", session_metadata(keys, expr, info.as_ref()))?;
    for m in &snapshot {
        rec.write(m)?;
    }
    rec.flush()?;
    let (tx, rx): (SyncSender<Incoming>, _) = sync_channel(1 << 16);
    // The snapshot asked of the twin counts as received: it is written.
    let shared = Arc::new(Mutex::new(Shared {
        received: snapshot.len() as u64,
        ..Shared::default()
    }));
    let feed = Feed {
        tx,
        shared: shared.clone(),
    };
    let states = states_of(expr, keys);
    let (f, taken) = (feed.clone(), states.clone());
    let subscriber = session
        .declare_subscriber(expr.to_owned())
        .callback(move |sample| {
            // The states come through the other subscriber.
            if taken
                .as_ref()
                .is_none_or(|k| !k.intersects(sample.key_expr()))
            {
                f.take(&sample);
            }
        })
        .await
        .map_err(|e| zerr(&e))?;
    let states = match states {
        Some(k) => {
            use zenoh_ext::{AdvancedSubscriberBuilderExt, RecoveryConfig};
            Some(Box::new(
                session
                    .declare_subscriber(k)
                    .recovery(RecoveryConfig::default().heartbeat())
                    // Later states wait for the answer: not long.
                    .query_timeout(RECOVERY_TIMEOUT)
                    .callback(move |sample| feed.take(&sample))
                    .await
                    .map_err(|e| zerr(&e))?,
            ))
        }
        None => None,
    };
    let cutting = parts.map(|parts| Cutting {
        parts,
        keys: keys.clone(),
        expr: expr.to_owned(),
        n: 1,
        started_ns: None,
        counts: BTreeMap::new(),
        repeated: BTreeMap::new(),
        files: Vec::new(),
        snapshot: snapshot
            .iter()
            .map(|m| (m.key.clone(), m.clone()))
            .collect(),
    });
    let stop = Arc::new(AtomicBool::new(false));
    let st = stop.clone();
    let sh = shared.clone();
    let info_key = keys.info();
    let gains = info.map(|i| [i.config.yaw.gains, i.config.pitch.gains]);
    let writer = std::thread::Builder::new()
        .name("record-writer".into())
        .spawn(move || write_loop(rec, &rx, &st, &sh, (&info_key, gains), cutting, scene))?;
    // One token per recorder, so that two recorders count as two.
    let n = RECORDERS.fetch_add(1, Ordering::Relaxed);
    let token = session
        .liveliness()
        .declare_token(keys.alive_recorder(&format!("{}-{n}", session.zid())))
        .await
        .map_err(|e| zerr(&e))?;
    Ok(Recording {
        stop,
        writer: Some(writer),
        _subscriber: subscriber,
        _states: states,
        _token: token,
        shared,
    })
}

impl Recording {
    /// Samples received so far (written or dropped).
    pub fn received(&self) -> u64 {
        lock(&self.shared).received
    }

    /// How the recording is doing: received, dropped, write errors.
    pub fn status(&self) -> Status {
        let s = lock(&self.shared);
        Status {
            received: s.received,
            dropped: s.dropped.values().sum(),
            error: s.error.clone(),
        }
    }

    /// Stops, writes everything received and finishes the file.
    pub fn stop(mut self) -> Result<Summary> {
        self.stop.store(true, Ordering::Relaxed);
        let writer = self.writer.take();
        drop(self);
        match writer.map(std::thread::JoinHandle::join) {
            Some(Ok(summary)) => Ok(summary),
            Some(Err(_)) => bail!("the recording thread panicked"),
            None => bail!("already stopped"),
        }
    }
}

/// Logs drops and write errors as they happen.
async fn watch(recording: &Recording) {
    let mut seen = Status::default();
    loop {
        tokio::time::sleep(FLUSH_EVERY).await;
        let now = recording.status();
        if now.dropped > seen.dropped {
            tracing::warn!(
                "{} messages dropped so far (of {} received)",
                now.dropped,
                now.received
            );
        }
        if let Some((e, n)) = &now.error
            && seen.error.as_ref().is_none_or(|(_, m)| m != n)
        {
            tracing::error!(so_far = n, error = %e, "cannot write the file");
        }
        seen = now;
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
    let parts = Parts {
        every: connect::seconds("--split-s", args.split_s, connect::MAX_SECONDS)?,
        first: args.output.clone(),
        force: args.force,
    };
    let zenoh_config = zenoh::Config::try_from(&args.bus)?;
    let runtime = connect::runtime()?;
    runtime.block_on(async {
        let session = connect::open_session(zenoh_config).await?;
        let file = create(&args.output, args.force)?;
        let twin = if args.demo {
            let config = twin::Config::from_toml(twin::params::PAPER_TOML, "paper")?;
            Some(twin_node::start(
                session.clone(),
                &keys,
                config,
                200.0,
                Mode::Running,
            )?)
        } else {
            None
        };
        let recording =
            match start_in_parts(&session, &keys, &expr, file, Some(parts), args.scene).await {
                Ok(r) => r,
                Err(e) => {
                    // The file was ours, and holds nothing worth keeping.
                    let _ = std::fs::remove_file(&args.output);
                    return Err(e);
                }
            };
        tracing::info!("recording {expr} to {}", args.output.display());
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
                () = watch(&recording) => "",
            }
        } else {
            tokio::select! {
                r = wait_for_stop(duration) => r,
                () = watch(&recording) => "",
            }
        };
        let summary = tokio::task::spawn_blocking(move || recording.stop()).await??;
        tracing::info!("{reason}; {}", summary.line(&args.output));
        let failed = summary.error.is_some();
        if let Some(t) = twin {
            tokio::task::spawn_blocking(move || t.stop()).await??;
        }
        session.close().await.map_err(|e| zerr(&e))?;
        if failed {
            bail!(
                "the recording in {} is incomplete: it could not be written",
                args.output.display()
            );
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(key: &str, k: u64) -> Incoming {
        Incoming {
            key: key.to_owned(),
            payload: format!(r#"{{"k": {k}}}"#).into_bytes(),
            log_time_ns: 1_000_000_000 + k,
            publish_time_ns: 1_000_000_000 + k,
        }
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("laser-record-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp dir");
        dir.join(name)
    }

    /// Runs the writer over `msgs`, sent as the callback would, with `stop`
    /// set from the start when `stopped`.
    fn record(rec: Recorder, msgs: Vec<Incoming>, stopped: bool) -> Summary {
        let (tx, rx) = sync_channel(1 << 16);
        let shared = Mutex::new(Shared::default());
        let stop = AtomicBool::new(stopped);
        let (stop, shared) = (&stop, &shared);
        std::thread::scope(|scope| {
            let writer = scope.spawn(move || {
                write_loop(rec, &rx, stop, shared, ("x/twin/info", None), None, false)
            });
            for m in msgs {
                lock(shared).received += 1;
                tx.send(m).expect("queued");
            }
            drop(tx);
            writer.join().expect("the writer ran")
        })
    }

    #[test]
    fn the_states_recorded_whole_come_through_the_advanced_subscriber() {
        let keys = Keys::new("u").expect("unit");
        let of = |expr: &str| states_of(expr, &keys).map(|k| k.to_string());
        assert_eq!(of("laser/**").as_deref(), Some("laser/*/twin/state"));
        assert_eq!(of("laser/u/**").as_deref(), Some("laser/u/twin/state"));
        assert_eq!(
            of("laser/u/twin/state").as_deref(),
            Some("laser/u/twin/state")
        );
        // Not the unit's states, or only some of them: the plain
        // subscriber takes what there is.
        assert_eq!(of("laser/u/hw/**"), None);
        assert_eq!(of("laser/v/**"), None);
        assert_eq!(of("laser/*/twin/info"), None);
    }

    #[test]
    fn a_long_recording_goes_on_in_files_each_complete_and_opening_with_the_twin() {
        let first = scratch("parts.mcap");
        for n in 1..=4 {
            let _ = std::fs::remove_file(part_path(&first, n));
        }
        let rec = Recorder::create(&first, &RecordOptions::default()).expect("create");
        let cutting = Cutting {
            parts: Parts {
                every: Duration::from_secs(1),
                first: first.clone(),
                force: false,
            },
            keys: Keys::new("u").expect("unit"),
            expr: "laser/u/**".into(),
            n: 1,
            started_ns: None,
            counts: BTreeMap::new(),
            repeated: BTreeMap::new(),
            files: Vec::new(),
            snapshot: BTreeMap::new(),
        };
        // The lock first, then 2.5 s of states (by their receive times).
        let mut msgs = vec![sample("laser/u/twin/lock", 0)];
        msgs.extend((0..250).map(|k| Incoming {
            log_time_ns: 1_000_000_000 + k * 10_000_000,
            ..sample("laser/u/twin/state", k)
        }));
        let (tx, rx) = sync_channel(1 << 16);
        for m in msgs {
            tx.send(m).expect("queued");
        }
        drop(tx);
        let shared = Mutex::new(Shared {
            received: 251,
            ..Shared::default()
        });
        let summary = write_loop(
            rec,
            &rx,
            &AtomicBool::new(false),
            &shared,
            ("laser/u/twin/info", None),
            Some(cutting),
            false,
        );
        let files = [part_path(&first, 2), part_path(&first, 3)];
        assert_eq!(summary.more_files, files);
        assert!(files[0].to_string_lossy().ends_with("parts-part2.mcap"));
        assert_eq!(summary.written(), 251, "each message once: {summary:?}");
        assert!(
            summary
                .line(&first)
                .contains("251 received = 251 written + 0 dropped"),
            "{}",
            summary.line(&first)
        );
        let mut states = 0;
        for (n, path) in std::iter::once(&first).chain(&files).enumerate() {
            let back = crate::Recording::open(path, true).expect("read back");
            assert_eq!(back.end, crate::read::End::Complete, "{}", path.display());
            let session = back
                .metadata
                .iter()
                .find(|(name, _)| name == "laser.session");
            if n > 0 {
                let (_, m) = session.expect("each file opens with the session");
                assert_eq!(m.get("part"), Some(&(n + 1).to_string()));
                // The twin's newest word on itself comes first.
                let lock = back.channel_id("laser/u/twin/lock").expect("the lock");
                assert_eq!(back.messages[0].channel, lock);
            }
            let id = back.channel_id("laser/u/twin/state").expect("states");
            states += back.messages.iter().filter(|m| m.channel == id).count();
        }
        assert_eq!(states, 250, "every state in one file or another");
    }

    #[test]
    fn stopping_writes_everything_still_queued() {
        let path = scratch("stop.mcap");
        let rec = Recorder::create(&path, &RecordOptions::default()).expect("create");
        let msgs: Vec<Incoming> = (0..20_000)
            .map(|k| sample("laser/u/twin/state", k))
            .collect();
        // Stopped before the writer takes the first: all 20 000 are queued.
        let (tx, rx) = sync_channel(1 << 16);
        for m in msgs {
            tx.send(m).expect("queued");
        }
        let shared = Mutex::new(Shared {
            received: 20_000,
            ..Shared::default()
        });
        let summary = write_loop(
            rec,
            &rx,
            &AtomicBool::new(true),
            &shared,
            ("i", None),
            None,
            false,
        );
        assert_eq!(summary.written(), 20_000, "{summary:?}");
        assert_eq!(summary.received, summary.written());
        assert!(lock(&shared).closed, "nothing more is taken in");
        let back = crate::Recording::open(&path, false).expect("read back");
        assert_eq!(back.message_count, 20_000);
        assert!(
            summary
                .line(&path)
                .contains("20000 received = 20000 written + 0 dropped")
        );
    }

    #[test]
    fn keys_past_the_limit_are_dropped_and_counted_while_the_rest_is_written() {
        let path = scratch("keys.mcap");
        let options = RecordOptions {
            max_channels: 64,
            ..RecordOptions::default()
        };
        let rec = Recorder::create(&path, &options).expect("create");
        let state = "laser/u/twin/state";
        let mut msgs: Vec<Incoming> = (0..100).map(|k| sample(state, k)).collect();
        // More distinct keys than MCAP can hold (65 535 channels).
        msgs.extend((0..70_000).map(|k| sample(&format!("laser/u/junk/{k}"), k)));
        msgs.extend((100..200).map(|k| sample(state, k)));
        let summary = record(rec, msgs, false);
        let limit = 64;
        assert_eq!(summary.error, None);
        assert_eq!(summary.counts[state], 200, "the known key is all there");
        assert_eq!(summary.counts.len() as u64, limit);
        assert_eq!(summary.written(), 200 + limit - 1);
        assert_eq!(
            summary.dropped.get(&over_limit(64)),
            Some(&(70_000 - (limit - 1)))
        );
        let lost: u64 = summary.dropped.values().sum();
        assert_eq!(summary.received, summary.written() + lost);
        let back = crate::Recording::open(&path, false).expect("read back");
        assert_eq!(back.end, crate::read::End::Complete);
        assert_eq!(back.message_count, summary.written());
    }

    #[test]
    fn a_full_disk_is_reported_and_the_writer_goes_on() {
        // /dev/full: every write fails with ENOSPC.
        let rec = Recorder::create(std::path::Path::new("/dev/full"), &RecordOptions::default())
            .expect("open /dev/full");
        let msgs: Vec<Incoming> = (0..5_000)
            .map(|k| sample("laser/u/twin/state", k))
            .collect();
        let summary = record(rec, msgs, false);
        let (error, n) = summary.error.clone().expect("the error is reported");
        assert!(n >= 1 && error.contains("space"), "{error}");
        let lost: u64 = summary.dropped.values().sum();
        assert_eq!(summary.received, summary.written() + lost, "{summary:?}");
        assert!(
            summary
                .line(std::path::Path::new("f"))
                .contains("write errors")
        );
    }
}
