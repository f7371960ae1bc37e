//! The dashboard's processes: `laser tui` (the dashboard, for a twin
//! anywhere on the bus) and plain `laser` (a twin and its dashboard in one
//! process).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use laser_bus::Keys;

use laser_kit::ConfigArgs;
use laser_kit::connect::{self, BusArgs, zerr};

/// How the dashboard looks.
#[derive(Debug, Clone, clap::Args)]
pub struct LookArgs {
    /// Draw with ASCII only, for terminals without Unicode (Braille, boxes).
    #[arg(long)]
    pub ascii: bool,
    /// Highest redraw rate, frames per second.
    #[arg(
        long,
        value_name = "FPS",
        default_value_t = 20.0,
        allow_negative_numbers = true
    )]
    pub fps: f64,
    /// Width of the pixel error window, s.
    #[arg(
        long,
        value_name = "S",
        default_value_t = 5.0,
        allow_negative_numbers = true
    )]
    pub window: f64,
    /// Where `R` puts recordings (named by date and unit).
    #[arg(long, value_name = "DIR", default_value = "recordings")]
    pub record_dir: PathBuf,
}

/// Arguments of `laser tui`.
#[derive(Debug, Clone, clap::Args)]
pub struct TuiArgs {
    /// How to reach the bus.
    #[command(flatten)]
    pub bus: BusArgs,
    /// How the dashboard looks.
    #[command(flatten)]
    pub look: LookArgs,
    /// Show a recording instead of a live twin (play, pause, seek, speed).
    #[arg(long, value_name = "FILE")]
    pub replay: Option<PathBuf>,
    /// No terminal: the dashboard draws into a 120x40 screen in memory
    /// and prints what it shows (twin, states, missed, frames, lock) as a
    /// JSON line every second on stdout, until Ctrl-C or SIGTERM (for
    /// soak and fault tests, and monitoring).
    #[arg(long, conflicts_with = "replay")]
    pub headless: bool,
    /// Where the log goes.
    #[command(flatten)]
    pub log: laser_kit::log::FileArgs,
}

/// The screen of `laser tui --headless`: columns, rows.
const HEADLESS_SIZE: (u16, u16) = (120, 40);

/// Arguments of plain `laser`.
#[derive(Debug, Clone, clap::Args)]
pub struct MainArgs {
    /// How to reach the bus.
    #[command(flatten)]
    pub bus: BusArgs,
    /// The embedded twin's parameter file.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Move the embedded twin's base (`sine:axis=z,f=2,deg=1`, `sines:..`,
    /// `random:..`, `imu`) in place of the parameter file's `[base]`.
    #[arg(long, value_name = "SPEC")]
    pub base: Option<twin::base::BaseMotion>,
    /// How the dashboard looks.
    #[command(flatten)]
    pub look: LookArgs,
    /// Where the log goes.
    #[command(flatten)]
    pub log: laser_kit::log::FileArgs,
}

impl LookArgs {
    /// The dashboard's options from these flags, checked.
    pub fn options(&self, bus: &BusArgs) -> Result<crate::Options> {
        if !(self.window.is_finite() && (0.5..=60.0).contains(&self.window)) {
            bail!("--window {}: must be 0.5 to 60 s", self.window);
        }
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 240.0) {
            bail!("--fps {}: must be above 0 and at most 240", self.fps);
        }
        Ok(crate::Options {
            ascii: self.ascii,
            fps: self.fps,
            window_s: self.window,
            // The role the session will have: the flags', or the file's.
            role: zenoh::Config::try_from(bus)
                .ok()
                .and_then(|c| c.get_json("mode").ok())
                .and_then(|m| serde_json::from_str::<String>(&m).ok())
                .unwrap_or_else(|| "peer".to_owned()),
            who: Some(bus.who("laser tui")),
            switch_units: true,
            log: None,
            shown: None,
        })
    }
}

fn need_terminal() -> Result<()> {
    if !(std::io::stdout().is_terminal() && std::io::stdin().is_terminal()) {
        bail!(
            "the dashboard needs a terminal; without one, run the twin alone with `laser twin` \
             (and watch it with `laser tui` from a terminal)"
        );
    }
    Ok(())
}

/// `YYYYMMDD-HHMMSS` in UTC.
fn utc_stamp(t: SystemTime) -> String {
    twin::utc::stamp(t.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs()))
}

/// A recording started or stopped off the UI thread: the answer, once.
type Pending<T> = tokio::sync::oneshot::Receiver<std::result::Result<T, String>>;

/// Where the dashboard's recording is.
enum RecState {
    Idle,
    /// Asking the twin for its info and opening the file.
    Starting(Pending<(PathBuf, recordings::node::record::Recording)>),
    Recording {
        path: PathBuf,
        rec: recordings::node::record::Recording,
        /// Write errors already told.
        errors_told: u64,
    },
    /// Writing what is queued and finishing the file.
    Stopping(Pending<String>),
}

/// `R` in the dashboard: a recording of the unit's keys into a directory,
/// started and stopped on tasks of their own so that the screen never
/// waits on the bus or the disk.
struct DashRecorder {
    session: zenoh::Session,
    keys: Keys,
    dir: PathBuf,
    state: RecState,
}

/// Starts a recording in `dir` named by the time and unit, never over
/// another file.
async fn start_recording(
    session: zenoh::Session,
    keys: Keys,
    dir: PathBuf,
) -> Result<(PathBuf, recordings::node::record::Recording)> {
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let stem = format!("{}-{}", utc_stamp(SystemTime::now()), keys.unit());
    let (path, file) =
        recordings::Recorder::create_unique(&dir, &stem, &recordings::RecordOptions::default())?;
    // A new file every hour, as `laser record`: the writer's index of a
    // file stays in memory until the file is finished.
    let parts = recordings::node::record::Parts {
        every: std::time::Duration::from_secs_f64(recordings::node::record::PART_S),
        first: path.clone(),
        force: false,
    };
    let rec = recordings::node::record::start_in_parts(
        &session,
        &keys,
        &keys.all(),
        file,
        Some(parts),
        false,
    )
    .await?;
    Ok((path, rec))
}

fn stopped(
    path: &Path,
    rec: recordings::node::record::Recording,
) -> std::result::Result<String, String> {
    let summary = rec.stop().map_err(|e| format!("{e:#}"))?;
    let line = format!("recorded {}", summary.line(path));
    if summary.error.is_some() {
        Err(line)
    } else {
        Ok(line)
    }
}

impl DashRecorder {
    fn begin_stop(&mut self, path: PathBuf, rec: recordings::node::record::Recording) -> String {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let what = format!("finishing {}", path.display());
        tokio::task::spawn_blocking(move || {
            let _ = tx.send(stopped(&path, rec));
        });
        self.state = RecState::Stopping(rx);
        what
    }
}

impl crate::RecordControl for DashRecorder {
    fn toggle(&mut self) -> std::result::Result<String, String> {
        match std::mem::replace(&mut self.state, RecState::Idle) {
            RecState::Idle => {
                let (tx, rx) = tokio::sync::oneshot::channel();
                let (session, keys, dir) =
                    (self.session.clone(), self.keys.clone(), self.dir.clone());
                tokio::spawn(async move {
                    let started = start_recording(session, keys, dir)
                        .await
                        .map_err(|e| format!("{e:#}"));
                    let _ = tx.send(started);
                });
                self.state = RecState::Starting(rx);
                Ok(format!("starting a recording in {}", self.dir.display()))
            }
            RecState::Recording { path, rec, .. } => Ok(self.begin_stop(path, rec)),
            s @ RecState::Starting(_) => {
                self.state = s;
                Err("a recording is starting: R again once it runs".into())
            }
            s @ RecState::Stopping(_) => {
                self.state = s;
                Err("the last recording is still being finished".into())
            }
        }
    }

    fn active(&self) -> bool {
        matches!(self.state, RecState::Recording { .. })
    }

    fn poll(&mut self) -> Option<std::result::Result<String, String>> {
        use tokio::sync::oneshot::error::TryRecvError;
        match &mut self.state {
            RecState::Idle => None,
            RecState::Starting(rx) => match rx.try_recv() {
                Err(TryRecvError::Empty) => None,
                Ok(Ok((path, rec))) => {
                    let what = format!("recording to {}", path.display());
                    self.state = RecState::Recording {
                        path,
                        rec,
                        errors_told: 0,
                    };
                    Some(Ok(what))
                }
                Ok(Err(why)) => {
                    self.state = RecState::Idle;
                    Some(Err(format!("cannot record: {why}")))
                }
                Err(TryRecvError::Closed) => {
                    self.state = RecState::Idle;
                    Some(Err("the recording did not start".into()))
                }
            },
            RecState::Recording {
                path,
                rec,
                errors_told,
            } => {
                let (e, n) = rec.status().error?;
                (n > *errors_told).then(|| {
                    *errors_told = n;
                    Err(format!("cannot write {} ({n} errors): {e}", path.display()))
                })
            }
            RecState::Stopping(rx) => match rx.try_recv() {
                Err(TryRecvError::Empty) => None,
                Ok(done) => {
                    self.state = RecState::Idle;
                    Some(done)
                }
                Err(TryRecvError::Closed) => {
                    self.state = RecState::Idle;
                    Some(Err("the recording was not finished".into()))
                }
            },
        }
    }

    fn retarget(&mut self, keys: &Keys) {
        self.keys = keys.clone();
    }

    fn finish(&mut self) -> Option<std::result::Result<String, String>> {
        let handle = tokio::runtime::Handle::current();
        let wait = |rx| tokio::task::block_in_place(|| handle.block_on(rx));
        let running = match std::mem::replace(&mut self.state, RecState::Idle) {
            RecState::Idle => return None,
            RecState::Starting(rx) => match wait(rx) {
                Ok(Ok(running)) => running,
                Ok(Err(why)) => return Some(Err(why)),
                Err(_) => return None,
            },
            RecState::Recording { path, rec, .. } => (path, rec),
            RecState::Stopping(rx) => {
                return Some(
                    tokio::task::block_in_place(|| handle.block_on(rx))
                        .unwrap_or_else(|_| Err("the recording was not finished".into())),
                );
            }
        };
        let (path, rec) = running;
        Some(tokio::task::block_in_place(|| stopped(&path, rec)))
    }
}

fn recorder(
    session: &zenoh::Session,
    keys: &Keys,
    dir: &Path,
) -> Option<Box<dyn crate::RecordControl>> {
    Some(Box::new(DashRecorder {
        session: session.clone(),
        keys: keys.clone(),
        dir: dir.to_owned(),
        state: RecState::Idle,
    }))
}

/// Runs `laser tui`; `log` is the process's warnings and errors, for the
/// status line.
pub fn run_tui(args: &TuiArgs, log: Option<laser_kit::log::Feed>) -> Result<()> {
    let keys = args.bus.keys()?;
    let mut options = args.look.options(&args.bus)?;
    options.log = log;
    if let Some(path) = &args.replay {
        // Streamed: the payloads are not kept, only what is shown.
        let unit = args.bus.unit.as_deref();
        let (events, rec) =
            crate::replay::events_of_unit(recordings::read::Stream::open(path)?, unit);
        // A fleet's recording: one unit at a time, picked with --unit.
        let units = crate::replay::units(&rec);
        match unit {
            None if units.len() > 1 => bail!(
                "{} holds {} units ({}): pick one with --unit",
                path.display(),
                units.len(),
                units.join(", ")
            ),
            Some(u) if !units.iter().any(|x| x == u) => bail!(
                "{} holds no unit {u} (it holds {})",
                path.display(),
                if units.is_empty() {
                    "none".to_owned()
                } else {
                    units.join(", ")
                }
            ),
            _ => {}
        }
        need_terminal()?;
        let name = path.file_name().map_or_else(
            || path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        let unit = unit
            .map(str::to_owned)
            .or_else(|| units.first().cloned())
            .unwrap_or_default();
        return connect::runtime()?.block_on(crate::run_replay(events, &unit, &name, options));
    }
    if args.headless {
        return connect::runtime()?.block_on(async {
            let session = args.bus.open().await?;
            let shown = crate::headless::run(session.clone(), keys, options, HEADLESS_SIZE).await;
            session.close().await.map_err(|e| zerr(&e))?;
            shown
        });
    }
    need_terminal()?;
    connect::runtime()?.block_on(async {
        let session = args.bus.open().await?;
        let rec = recorder(&session, &keys, &args.look.record_dir);
        crate::run(session.clone(), keys, options, rec).await?;
        session.close().await.map_err(|e| zerr(&e))?;
        Ok(())
    })
}

/// Runs plain `laser`: an embedded twin and the dashboard; `log` is the
/// process's warnings and errors (the twin's too), for the status line.
pub fn run_main(args: &MainArgs, log: Option<laser_kit::log::Feed>) -> Result<()> {
    let keys = args.bus.keys()?;
    let mut config = args.config.load()?;
    if let Some(base) = args.base {
        config.base.profile = base;
    }
    let mut options = args.look.options(&args.bus)?;
    options.log = log;
    need_terminal()?;
    connect::runtime()?.block_on(async {
        let session = args.bus.open().await?;
        let twin = twin_node::start_model(
            session.clone(),
            &keys,
            config,
            twin_node::Setup {
                model: args.config.model(),
                ..twin_node::Setup::default()
            },
        )?;
        let rec = recorder(&session, &keys, &args.look.record_dir);
        let shown = crate::run(session, keys, options, rec).await;
        tokio::task::spawn_blocking(move || twin.stop()).await??;
        shown
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RecordControl;

    async fn session(listen: &str, connect: &str) -> zenoh::Session {
        let mut c = zenoh::Config::default();
        c.insert_json5("scouting/multicast/enabled", "false")
            .expect("config");
        c.insert_json5("listen/endpoints", &format!(r#"["{listen}"]"#))
            .expect("config");
        c.insert_json5("connect/endpoints", connect)
            .expect("config");
        zenoh::open(c).await.expect("session")
    }

    /// A session on a port of its own, and a peer of it with a twin that
    /// never answers (its queries are held, not replied to).
    async fn with_a_silent_twin(
        keys: &Keys,
    ) -> (zenoh::Session, zenoh::Session, zenoh::query::Queryable<()>) {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let ours = session(&endpoint, "[]").await;
        let theirs = session("tcp/127.0.0.1:0", &format!(r#"["{endpoint}"]"#)).await;
        let held = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let silent = theirs
            .declare_queryable(format!("{}/twin/**", keys.prefix()))
            .callback(move |q| {
                held.lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .push(q)
            })
            .await
            .expect("queryable");
        // Until our session sees it.
        for _ in 0..200 {
            if ours.info().peers_zid().await.count() > 0 {
                break;
            }
            tokio::time::sleep(std::time::Duration::from_millis(10)).await;
        }
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
        (ours, theirs, silent)
    }

    /// Polls `r` until it says something, at most 15 s.
    async fn told(r: &mut DashRecorder) -> std::result::Result<String, String> {
        for _ in 0..1500 {
            if let Some(said) = r.poll() {
                return said;
            }
            tokio::time::sleep(std::time::Duration::from_millis(10)).await;
        }
        panic!("the recorder said nothing");
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn r_never_waits_on_a_twin_that_does_not_answer() {
        let dir = std::env::temp_dir().join(format!("laser-dash-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let keys = Keys::new("dash").expect("unit");
        let (session, other, _silent) = with_a_silent_twin(&keys).await;
        let mut r = DashRecorder {
            session: session.clone(),
            keys,
            dir: dir.clone(),
            state: RecState::Idle,
        };
        let mut paths = Vec::new();
        for _ in 0..2 {
            let asked = std::time::Instant::now();
            let said = r.toggle().expect("starting");
            assert!(said.starts_with("starting a recording in"), "{said}");
            assert!(
                asked.elapsed() < std::time::Duration::from_millis(100),
                "R returns at once: {:?}",
                asked.elapsed()
            );
            assert!(r.toggle().is_err(), "R again while it starts is refused");
            let said = told(&mut r).await.expect("started");
            assert!(r.active(), "{said}");
            paths.push(said.trim_start_matches("recording to ").to_owned());
            r.toggle().expect("stopping");
            let said = told(&mut r).await.expect("finished");
            assert!(said.contains("received = "), "{said}");
            assert!(!r.active());
        }
        assert_ne!(paths[0], paths[1], "two files");
        for p in &paths {
            let rec = recordings::Recording::open(Path::new(p), false).expect("a recording");
            assert_eq!(rec.end, recordings::read::End::Complete, "{p}");
        }
        other.close().await.expect("close");
        session.close().await.expect("close");
    }

    #[test]
    fn recordings_are_named_by_utc_date_and_time() {
        let t = UNIX_EPOCH + std::time::Duration::from_secs(1_797_139_036);
        assert_eq!(utc_stamp(t), "20261213-051716"); // date -u -d @1797139036
        assert_eq!(utc_stamp(UNIX_EPOCH), "19700101-000000");
        let leap = UNIX_EPOCH + std::time::Duration::from_secs(951_782_400); // 2000-02-29
        assert_eq!(utc_stamp(leap), "20000229-000000");
    }
}
