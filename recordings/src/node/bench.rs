//! Recording figures for `laser bench`: messages per second written to
//! MCAP (alone, and received through Zenoh with nothing dropped) and read
//! back from a file.

use std::time::{Duration, Instant};

use crate::{Incoming, RecordOptions, Recorder};
use anyhow::{Context, Result, bail};
use laser_bus::{Keys, Mode, StateMsg};
use twin::sim::Sim;
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use laser_kit::connect::{self, zerr};
use twin::bench::Figure;

/// State messages as the twin publishes them (a 1 cm step in the middle).
fn state_payloads(n: usize) -> Result<Vec<Vec<u8>>> {
    let mut sim = Sim::new(&twin::Config::default())?;
    let center = sim.config().screen.center_cm();
    (0..n)
        .map(|k| {
            if k == n / 2 {
                sim.set_aim(twin::Axis::Yaw, center + 1.0)?;
            }
            sim.run(50);
            Ok(serde_json::to_vec(&StateMsg::new(
                k as u64,
                Mode::Running,
                &sim.state(),
            ))?)
        })
        .collect()
}

fn rate(name: &'static str, n: usize, elapsed: Duration, target: f64) -> Figure {
    let r = n as f64 / elapsed.as_secs_f64();
    Figure {
        batch: n,
        ..Figure::at_least(name, r, "msg/s", target)
    }
}

fn scratch_file(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("laser-bench-{}-{name}", std::process::id()))
}

/// Writes `payloads` to a new MCAP file, flushing every 100 000 (about
/// every half second at full speed); returns the elapsed time.
fn write_file(path: &std::path::Path, payloads: &[Vec<u8>]) -> Result<Duration> {
    let start = Instant::now();
    let mut rec = Recorder::create(path, &RecordOptions::default())?;
    for (k, p) in payloads.iter().enumerate() {
        let t = 1_000_000_000 + k as u64 * 5_000_000;
        rec.write(&Incoming {
            key: "laser/bench/twin/state".into(),
            payload: p.clone(),
            log_time_ns: t,
            publish_time_ns: t,
        })?;
        if (k + 1) % 100_000 == 0 {
            rec.flush()?;
        }
    }
    rec.finish()?;
    Ok(start.elapsed())
}

/// Publishes `payloads` from one session to a recorder on another (TCP
/// loopback) at `rate_hz`, paced in batches every millisecond; returns the
/// time, the number of messages recorded and the number the recorder
/// dropped.
fn through_zenoh(payloads: &[Vec<u8>], rate_hz: f64) -> Result<(Duration, u64, u64)> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let config = |listen: bool| -> Result<zenoh::Config> {
        let mut c = zenoh::Config::default();
        c.insert_json5("scouting/multicast/enabled", "false")
            .map_err(|e| zerr(&e))?;
        let key = if listen {
            "listen/endpoints"
        } else {
            "connect/endpoints"
        };
        c.insert_json5(key, &format!("[\"{endpoint}\"]"))
            .map_err(|e| zerr(&e))?;
        if !listen {
            c.insert_json5("listen/endpoints", "[]")
                .map_err(|e| zerr(&e))?;
        }
        Ok(c)
    };
    let runtime = connect::runtime()?;
    runtime.block_on(async {
        let rx = zenoh::open(config(true)?).await.map_err(|e| zerr(&e))?;
        let tx = zenoh::open(config(false)?).await.map_err(|e| zerr(&e))?;
        let keys = Keys::new("bench")?;
        let path = scratch_file("zenoh.mcap");
        let recording = super::record::start(
            &rx,
            &keys,
            &keys.all(),
            Recorder::create(&path, &RecordOptions::default())?,
        )
        .await?;
        let publisher = tx
            .declare_publisher(keys.state())
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| zerr(&e))?;
        // Until the subscription has reached the publisher.
        let ready = Instant::now();
        while !publisher
            .matching_status()
            .await
            .map_err(|e| zerr(&e))?
            .matching()
        {
            if ready.elapsed() > Duration::from_secs(10) {
                bail!("the recorder's subscription never reached the publisher");
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
        let start = Instant::now();
        let sent = tokio::task::block_in_place(|| -> Result<()> {
            for (k, p) in payloads.iter().enumerate() {
                let due = start + Duration::from_secs_f64(k as f64 / rate_hz);
                if let Some(wait) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
                publisher.put(p.clone()).wait().map_err(|e| zerr(&e))?;
            }
            Ok(())
        });
        sent?;
        // Until the last one has arrived (or nothing more comes).
        let mut last = (recording.received(), Instant::now());
        while recording.received() < payloads.len() as u64 {
            tokio::time::sleep(Duration::from_millis(1)).await;
            let now = recording.received();
            if now != last.0 {
                last = (now, Instant::now());
            } else if last.1.elapsed() > Duration::from_secs(2) {
                break;
            }
        }
        let summary = tokio::task::spawn_blocking(move || recording.stop()).await??;
        let elapsed = start.elapsed();
        let got = summary.counts.get(&keys.state()).copied().unwrap_or(0);
        let dropped: u64 = summary.dropped.values().sum();
        if std::env::var_os("LASER_BENCH_KEEP").is_none() {
            let _ = std::fs::remove_file(&path);
        } else {
            tracing::info!("kept {}", path.display());
        }
        drop(publisher);
        tx.close().await.map_err(|e| zerr(&e))?;
        rx.close().await.map_err(|e| zerr(&e))?;
        Ok((elapsed, got, dropped))
    })
}

/// The figures, with `1/divide` of the messages.
pub fn figures(divide: usize) -> Result<Vec<Figure>> {
    let payloads = state_payloads(200_000 / divide.max(1))?;
    let path = scratch_file("write.mcap");
    let elapsed = write_file(&path, &payloads)?;
    let mut out = vec![rate(
        "record: state messages written to MCAP (zstd)",
        payloads.len(),
        elapsed,
        50_000.0,
    )];

    let bytes = std::fs::read(&path).context("the bench recording")?;
    let start = Instant::now();
    let n = crate::read::count_messages(&bytes)?;
    let read = start.elapsed();
    let _ = std::fs::remove_file(&path);
    if n != payloads.len() as u64 {
        bail!("read back {n} of {} messages", payloads.len());
    }
    out.push(rate(
        "read: messages per second from an MCAP file",
        payloads.len(),
        read,
        1_000_000.0,
    ));

    // The highest offered rate recorded whole, one second at each.
    let mut best: Option<Figure> = None;
    for offered in [5_000.0, 25_000.0, 50_000.0, 100_000.0, 200_000.0] {
        let n = (offered as usize / divide.max(1)).min(payloads.len());
        let (elapsed, got, dropped) = through_zenoh(&payloads[..n], offered)?;
        let elapsed = elapsed.max(Duration::from_nanos(1));
        if dropped > 0 || got < n as u64 {
            break;
        }
        best = Some(rate(
            "record: through Zenoh (loopback) to MCAP, none lost",
            n,
            elapsed,
            50_000.0,
        ));
    }
    out.push(best.unwrap_or(Figure::at_least(
        "record: through Zenoh (loopback) to MCAP, none lost",
        0.0,
        "msg/s",
        50_000.0,
    )));
    Ok(out)
}
