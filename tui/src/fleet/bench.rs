//! The lab's figures for `laser bench`: how many units one router on this
//! machine carries. A `laser router` process; twins at 200 Hz state, each
//! on its own client session (as each gimbal's machine would be), added a
//! few at a time; one dashboard with the fleet view and one recorder,
//! both subscribed to every unit. At each count, for a few seconds: the
//! states lost end to end (sequence numbers, at the dashboard and in the
//! recording), the fleet view's frame time at 80x24, the router's CPU
//! (its process's, from `/proc`) and the messages delivered.

use std::collections::BTreeMap;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use laser_bus::{Keys, StateMsg};
use laser_kit::connect::{self, BusArgs, Role};
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use twin::bench::Figure;

use super::Fleet;
use crate::App;

/// The counts of units tried, in order; the run stops at the first that
/// loses a state (a slow frame alone does not stop it: the count with no
/// loss is a figure of its own).
const COUNTS: [usize; 11] = [1, 2, 4, 8, 12, 16, 24, 32, 48, 64, 96];

/// The longest fleet frame allowed, ms.
const FRAME_MS: f64 = 2.0;

/// Ticks per second of `/proc/<pid>/stat` times (`USER_HZ`, 100 on
/// Linux's every architecture's ABI).
const USER_HZ: f64 = 100.0;

/// What one count of units measured.
#[derive(Debug, Clone)]
pub struct Step {
    /// Units running.
    pub units: usize,
    /// States missing at the dashboard (gaps in each unit's sequence).
    pub lost_dashboard: u64,
    /// States missing in the recording.
    pub lost_recorder: u64,
    /// The fleet view's frame (rows, sort, draw at 80x24), p99, ms.
    pub frame_p99_ms: f64,
    /// The router process's CPU, % of one core.
    pub router_cpu_pct: f64,
    /// States delivered per second, to the dashboard and the recorder.
    pub delivered_per_s: f64,
    /// Mean size of a state, bytes.
    pub state_bytes: f64,
}

/// Per unit, as the dashboard saw it: (first seq, last seq, count).
type Seen = BTreeMap<String, (u64, u64, u64)>;

struct Dashboard {
    fleet: Arc<Mutex<Fleet>>,
    seen: Arc<Mutex<Seen>>,
    bytes: Arc<Mutex<(u64, u64)>>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Dashboard {
    /// Every unit's tokens and states, as the fleet view takes them, and
    /// each unit's sequence numbers.
    async fn start(session: &zenoh::Session) -> Result<Self> {
        let fleet = Arc::new(Mutex::new(Fleet::default()));
        let seen = Arc::new(Mutex::new(Seen::new()));
        let bytes = Arc::new(Mutex::new((0, 0)));
        let f = fleet.clone();
        let tokens = session
            .liveliness()
            .declare_subscriber("laser/*/alive/**")
            .history(true)
            .callback(move |s| {
                let present = s.kind() == zenoh::sample::SampleKind::Put;
                lock(&f).on_token(s.key_expr().as_str(), present);
            })
            .await
            .map_err(|e| connect::zerr(&e))?;
        let (f, sn, b) = (fleet.clone(), seen.clone(), bytes.clone());
        let states = session
            .declare_subscriber("laser/*/twin/state")
            .callback(move |sample| {
                let payload = sample.payload().to_bytes();
                {
                    let mut b = lock(&b);
                    b.0 += payload.len() as u64;
                    b.1 += 1;
                }
                let Ok(s) = serde_json::from_slice::<StateMsg>(&payload) else {
                    return;
                };
                let key = sample.key_expr().as_str();
                lock(&f).on_state(key, &s);
                let mut seen = lock(&sn);
                let e = seen.entry(key.to_owned()).or_insert((s.seq, s.seq, 0));
                e.0 = e.0.min(s.seq);
                e.1 = e.1.max(s.seq);
                e.2 += 1;
            })
            .await
            .map_err(|e| connect::zerr(&e))?;
        Ok(Self {
            fleet,
            seen,
            bytes,
            _subscribers: vec![tokens, states],
        })
    }

    /// Forgets what was seen (the start of a measurement).
    fn reset(&self) {
        lock(&self.seen).clear();
        *lock(&self.bytes) = (0, 0);
    }
}

/// The router process, killed when dropped.
struct Router(Child);

impl Drop for Router {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Router {
    /// `laser router` on `endpoint`, multicast off.
    fn start(endpoint: &str) -> Result<Self> {
        let exe = std::env::current_exe().context("cannot find the laser binary")?;
        let child = Command::new(exe)
            .args(["router", "-l", endpoint])
            .args(["--cfg", "scouting/multicast/enabled:false"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .context("cannot start laser router")?;
        Ok(Self(child))
    }

    /// CPU time used so far, s (user + system).
    fn cpu_s(&self) -> Result<f64> {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.0.id()))
            .context("cannot read the router's CPU time (/proc)")?;
        // After the command name in parentheses: state is field 3, utime
        // and stime are fields 14 and 15.
        let rest = stat
            .rsplit_once(')')
            .map(|(_, r)| r)
            .context("unreadable /proc stat")?;
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let ticks = |i: usize| -> Result<f64> {
            fields
                .get(i)
                .and_then(|v| v.parse::<f64>().ok())
                .context("unreadable /proc stat")
        };
        // `rest` starts at field 3.
        Ok((ticks(11)? + ticks(12)?) / USER_HZ)
    }
}

fn client_config(endpoint: &str) -> Result<zenoh::Config> {
    zenoh::Config::try_from(&BusArgs {
        mode: Some(Role::Client),
        connect: vec![endpoint.to_owned()],
        no_multicast_scouting: true,
        ..BusArgs::default()
    })
}

/// Waits for a session to the router (it may still be starting).
async fn open(endpoint: &str) -> Result<zenoh::Session> {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        match connect::open_session(client_config(endpoint)?).await {
            Ok(s) => return Ok(s),
            Err(e) if Instant::now() > deadline => return Err(e),
            Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
        }
    }
}

/// The bench's lab: a router, the dashboard and recorder sessions, and
/// the twins added so far.
struct Lab {
    endpoint: String,
    prefix: String,
    router: Router,
    watcher: zenoh::Session,
    dashboard: Dashboard,
    recorder: zenoh::Session,
    dir: std::path::PathBuf,
    twins: Vec<twin_node::Twin>,
}

impl Lab {
    async fn start() -> Result<Self> {
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let router = Router::start(&endpoint)?;
        let watcher = open(&endpoint).await?;
        let dashboard = Dashboard::start(&watcher).await?;
        let recorder = open(&endpoint).await?;
        let dir = std::env::temp_dir().join(format!("laser-fleet-bench-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        Ok(Self {
            prefix: format!("fleetbench{}", std::process::id()),
            endpoint,
            router,
            watcher,
            dashboard,
            recorder,
            dir,
            twins: Vec::new(),
        })
    }

    /// Twins up to `n`, each on its own session; whether the dashboard
    /// lists them all within 20 s (then a second to settle).
    async fn grow(&mut self, n: usize) -> Result<bool> {
        while self.twins.len() < n {
            let keys = Keys::new(&format!("{}-{:02}", self.prefix, self.twins.len()))?;
            let session = open(&self.endpoint).await?;
            self.twins.push(twin_node::start_model(
                session,
                &keys,
                twin::Config::default(),
                twin_node::Setup::default(),
            )?);
        }
        let deadline = Instant::now() + Duration::from_secs(20);
        let alive = |d: &Dashboard| lock(&d.fleet).rows().iter().filter(|r| r.alive).count();
        while alive(&self.dashboard) < n {
            if Instant::now() > deadline {
                return Ok(false);
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
        Ok(true)
    }

    /// Stops every twin (a twin left running would publish into a
    /// closed session), then the rest.
    async fn stop(self) -> Result<()> {
        for twin in self.twins {
            tokio::task::spawn_blocking(move || twin.stop()).await??;
        }
        drop(self.dashboard);
        let _ = self.watcher.close().await;
        let _ = self.recorder.close().await;
        drop(self.router);
        let _ = std::fs::remove_dir_all(&self.dir);
        Ok(())
    }
}

/// Runs `counts` in turn, `seconds` of measurement each, until one loses
/// a state (or its twins are not all seen in time); every step measured.
pub async fn steps(counts: &[usize], seconds: f64) -> Result<Vec<Step>> {
    let mut lab = Lab::start().await?;
    let mut steps = Vec::new();
    let mut measured = Ok(());
    for &n in counts {
        match lab.grow(n).await {
            Ok(true) => {}
            Ok(false) => {
                // The machine is full: the counts so far are the answer.
                tracing::warn!(
                    "fleet: the dashboard did not see {n} twins in 20 s; stopping there"
                );
                break;
            }
            Err(e) => {
                measured = Err(e);
                break;
            }
        }
        match measure(&lab, n, seconds).await {
            Ok(step) => {
                let lost = step.lost_dashboard > 0 || step.lost_recorder > 0;
                steps.push(step);
                if lost {
                    break;
                }
            }
            Err(e) => {
                measured = Err(e);
                break;
            }
        }
    }
    lab.stop().await?;
    measured.map(|()| steps)
}

/// One measurement of `n` units for `seconds`.
async fn measure(lab: &Lab, n: usize, seconds: f64) -> Result<Step> {
    let (router, dashboard, session, dir) = (&lab.router, &lab.dashboard, &lab.recorder, &lab.dir);
    let path = dir.join(format!("{n}.mcap"));
    let file = recordings::Recorder::create(&path, &recordings::RecordOptions::default())?;
    let keys = Keys::new("fleetbench")?;
    let rec = recordings::node::record::start(session, &keys, "laser/**", file).await?;
    dashboard.reset();
    let cpu0 = router.cpu_s()?;
    let started = Instant::now();
    // The fleet view at 80x24, drawn 20 times a second.
    let mut app = App::new("-", 5.0);
    app.open_fleet(started);
    app.color = true;
    let mut terminal = Terminal::new(TestBackend::new(80, 24))?;
    let mut frames = Vec::new();
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    while started.elapsed().as_secs_f64() < seconds {
        tick.tick().await;
        let t = Instant::now();
        let rows = lock(&dashboard.fleet).rows();
        app.on_fleet(rows, t);
        terminal.draw(|f| crate::ui::draw(f, &app))?;
        frames.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let wall = started.elapsed().as_secs_f64();
    let cpu = router.cpu_s()? - cpu0;
    let summary = tokio::task::spawn_blocking(move || rec.stop()).await??;
    let recorded = recordings::Recording::open(&path, false)?;
    let lost_recorder: u64 = recorded
        .channels
        .values()
        .filter(|c| c.topic.ends_with("/twin/state"))
        .map(|c| c.missing_seq)
        .sum::<u64>()
        + summary.dropped.values().sum::<u64>();
    let recorded_states: u64 = recorded
        .channels
        .values()
        .filter(|c| c.topic.ends_with("/twin/state"))
        .map(|c| c.count)
        .sum();
    let seen = lock(&dashboard.seen).clone();
    let lost_dashboard = seen
        .values()
        .map(|(first, last, count)| (last - first + 1).saturating_sub(*count))
        .sum();
    let dashboard_states: u64 = seen.values().map(|v| v.2).sum();
    let (bytes, count) = *lock(&dashboard.bytes);
    let _ = std::fs::remove_file(&path);
    Ok(Step {
        units: n,
        lost_dashboard,
        lost_recorder,
        frame_p99_ms: twin::stats::percentile(&frames, 0.99).unwrap_or(f64::NAN),
        router_cpu_pct: 100.0 * cpu / wall,
        delivered_per_s: (dashboard_states + recorded_states) as f64 / wall,
        state_bytes: bytes as f64 / count.max(1) as f64,
    })
}

/// The figures: the largest count with no loss and frames under 2 ms, and
/// at that count the router's CPU per unit, the messages delivered and
/// the frame time; every step is logged as it is measured.
pub fn figures(divide: usize) -> Result<Vec<Figure>> {
    // `--quick`: up to 8 units, a second each.
    let (counts, seconds) = if divide > 1 {
        (&COUNTS[..4], 1.0)
    } else {
        (&COUNTS[..], 5.0)
    };
    let steps = connect::runtime()?.block_on(steps(counts, seconds))?;
    for s in &steps {
        tracing::info!(
            "fleet: {:>2} units: lost {} (dashboard) {} (recorder), frame p99 {:.2} ms, router {:.1} % CPU, {:.0} states/s delivered, {:.0} B/state",
            s.units,
            s.lost_dashboard,
            s.lost_recorder,
            s.frame_p99_ms,
            s.router_cpu_pct,
            s.delivered_per_s,
            s.state_bytes
        );
    }
    // Every count up to it passed (a noisy frame at one count is not
    // made up for by a lucky one above).
    let good = steps
        .iter()
        .take_while(|s| s.lost_dashboard == 0 && s.lost_recorder == 0 && s.frame_p99_ms < FRAME_MS)
        .last();
    // None: even one unit failed; its figures, and a count of 0.
    let (count, best) = match good {
        Some(s) => (s.units, s),
        None => (0, steps.first().context("no step measured")?),
    };
    let no_loss = steps
        .iter()
        .take_while(|s| s.lost_dashboard == 0 && s.lost_recorder == 0)
        .last()
        .map_or(0, |s| s.units);
    Ok(vec![
        Figure::at_least(
            "fleet: units at 200 Hz on one router, no loss, frames < 2 ms",
            count as f64,
            "units",
            8.0,
        ),
        Figure::at_least(
            "fleet: units with no state lost (frames aside; the last count tried)",
            no_loss as f64,
            "units",
            8.0,
        ),
        Figure::at_most(
            "fleet: router CPU per unit at that count",
            best.router_cpu_pct / best.units as f64,
            "% core",
            5.0,
        ),
        Figure::at_least(
            "fleet: states delivered per second there (dashboard + recorder)",
            best.delivered_per_s,
            "msg/s",
            best.units as f64 * 2.0 * 200.0 * 0.95,
        ),
        Figure::at_most(
            "fleet: the fleet view's frame at 80x24, p99, at that count",
            best.frame_p99_ms,
            "ms",
            FRAME_MS,
        ),
    ])
}
