//! `laser serve`'s figures for `laser bench`: many SSH sessions at once on
//! one twin at 200 Hz, each a dashboard at 20 fps: the twin's loop with
//! and without them, and what each session costs on the wire.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use laser_bus::{Command, Keys, Mode};
use laser_kit::connect;
use russh::ChannelMsg;
use russh::keys::{Algorithm, PrivateKey};
use twin::bench::Figure;

use super::{Shared, Stop, client, serve};

/// Sessions served at once (the target of this machine).
pub const SESSIONS: usize = 20;

/// What one run measured.
struct Run {
    /// The twin loop's wake-up lateness, p50 and p99, us.
    late_p50_us: f64,
    late_p99_us: f64,
    /// Bytes each session received per second: the mean, and the least.
    bytes_per_s: f64,
    /// Frames per second, the slowest session's.
    min_fps: f64,
}

/// The figures: the twin alone, then with [`SESSIONS`] sessions, twice
/// each in turn (a machine's noise falls on both alike), for 10 s a run
/// (1 s with `divide` 10). The loop's p99 with sessions is held to the
/// worse of the two runs alone, with 50 % or 200 us of room.
pub fn figures(divide: usize) -> Result<Vec<Figure>> {
    let seconds = 10.0 / divide.max(1) as f64;
    let runtime = connect::runtime()?;
    let runs = runtime.block_on(async {
        let mut runs = Vec::new();
        for sessions in [0, SESSIONS, 0, SESSIONS] {
            runs.push(run(sessions, seconds).await?);
        }
        anyhow::Ok(runs)
    })?;
    let worst = |pick: &dyn Fn(&Run) -> f64, served: bool| {
        runs.iter()
            .skip(usize::from(served))
            .step_by(2)
            .map(pick)
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let alone_p99 = worst(&|r| r.late_p99_us, false);
    let served_p99 = worst(&|r| r.late_p99_us, true);
    let min_fps = -worst(&|r| -r.min_fps, true);
    let bytes = worst(&|r| r.bytes_per_s, true);
    Ok(vec![
        Figure::at_most(
            "ssh: twin loop lateness at 200 Hz, p99, no session (worse of 2)",
            alone_p99,
            "us",
            1000.0,
        ),
        Figure::at_most(
            "ssh: the same with 20 sessions at 20 fps (worse of 2)",
            served_p99,
            "us",
            (alone_p99 * 1.5).max(alone_p99 + 200.0),
        ),
        Figure::at_most(
            "ssh: the loop's p50, no session (worse of 2)",
            worst(&|r| r.late_p50_us, false),
            "us",
            200.0,
        ),
        Figure::at_most(
            "ssh: the loop's p50, 20 sessions (worse of 2)",
            worst(&|r| r.late_p50_us, true),
            "us",
            300.0,
        ),
        Figure::at_least(
            "ssh: 20 sessions at 80x24, the slowest one's frames per s",
            min_fps,
            "fps",
            18.0,
        ),
        Figure::at_most(
            "ssh: bytes per session per second (80x24, 20 fps)",
            bytes / 1000.0,
            "KB/s",
            100.0,
        ),
    ])
}

/// Per session: bytes and frames received.
#[derive(Default)]
struct Received {
    bytes: AtomicU64,
    frames: AtomicU64,
}

/// `sessions` dashboards over SSH on a twin at 200 Hz stepping its aim
/// point every half second, measured for `seconds` after a second.
async fn run(sessions: usize, seconds: f64) -> Result<Run> {
    let dir = std::env::temp_dir().join(format!("laser-bench-ssh-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let user_key = PrivateKey::random(&mut rand::rng(), Algorithm::Ed25519)?;
    let authorized = dir.join("authorized_keys");
    std::fs::write(
        &authorized,
        format!("{} bench\n", user_key.public_key().to_openssh()?),
    )?;
    let host = PrivateKey::random(&mut rand::rng(), Algorithm::Ed25519)?;
    let mut config = zenoh::Config::default();
    for (k, v) in [
        ("listen/endpoints", r#"["tcp/127.0.0.1:0"]"#),
        ("scouting/multicast/enabled", "false"),
        ("timestamping/enabled", "true"),
    ] {
        config.insert_json5(k, v).map_err(|e| connect::zerr(&e))?;
    }
    let session = connect::open_session(config).await?;
    let keys = Keys::new(&format!("benchssh{}", std::process::id()))?;
    let shared = Arc::new(Shared {
        log_logins: false,
        ..Shared::new(
            session.clone(),
            keys.clone(),
            crate::Options::default(),
            authorized,
        )
    });
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    let stop = Stop::default();
    let running = serve(shared.clone(), host, &listener, &stop);
    let measured = async {
        // The sessions first (logging in costs), then the twin.
        let mut received = Vec::new();
        let mut clients = Vec::new();
        for _ in 0..sessions {
            let c = client::connect(addr, user_key.clone(), "bench", 80, 24).await?;
            let r = Arc::new(Received::default());
            received.push(r.clone());
            let mut channel = c.channel;
            clients.push((
                c.handle,
                tokio::spawn(async move {
                    while let Some(msg) = channel.wait().await {
                        if let ChannelMsg::Data { data } = msg {
                            r.bytes.fetch_add(data.len() as u64, Ordering::Relaxed);
                            r.frames.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }),
            ));
        }
        let twin = twin_node::start(
            session.clone(),
            &keys,
            twin::Config::default(),
            200.0,
            Mode::Running,
        )?;
        let stepper = {
            let (session, key) = (session.clone(), keys.cmd(Command::Step));
            tokio::spawn(async move {
                for k in 0u64.. {
                    tokio::time::sleep(Duration::from_millis(500)).await;
                    let step = if k % 2 == 0 { 1.0 } else { -1.0 };
                    let payload = format!(r#"{{"axis": "yaw", "step_cm": {step}}}"#);
                    if let Ok(replies) = session.get(&key).payload(payload).await {
                        let _ = replies.recv_async().await;
                    }
                }
            })
        };
        tokio::time::sleep(Duration::from_secs(1)).await;
        let start: Vec<(u64, u64)> = received
            .iter()
            .map(|r| {
                (
                    r.bytes.load(Ordering::Relaxed),
                    r.frames.load(Ordering::Relaxed),
                )
            })
            .collect();
        tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
        let per: Vec<(f64, f64)> = received
            .iter()
            .zip(&start)
            .map(|(r, (b0, f0))| {
                (
                    (r.bytes.load(Ordering::Relaxed) - b0) as f64 / seconds,
                    (r.frames.load(Ordering::Relaxed) - f0) as f64 / seconds,
                )
            })
            .collect();
        stepper.abort();
        let counters = tokio::task::spawn_blocking(move || twin.stop_with_counters())
            .await
            .context("the twin")??;
        for (handle, reader) in clients {
            drop(handle);
            reader.abort();
        }
        let n = per.len().max(1) as f64;
        anyhow::Ok(Run {
            late_p50_us: counters.lateness.percentile_us(0.5).unwrap_or(f64::NAN),
            late_p99_us: counters.lateness.percentile_us(0.99).unwrap_or(f64::NAN),
            bytes_per_s: per.iter().map(|p| p.0).sum::<f64>() / n,
            min_fps: per.iter().map(|p| p.1).fold(f64::INFINITY, f64::min),
        })
    };
    let result = tokio::select! {
        done = running => Err(anyhow::anyhow!("the SSH server stopped: {done:?}")),
        r = measured => r,
    };
    stop.shutdown("bench done");
    let _ = std::fs::remove_dir_all(&dir);
    result
}
