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

/// Writes a session of `seconds` to `path` as a twin with its gimbal at
/// 1 kHz would leave it: `twin/info` every 2 s, `twin/state` and both
/// axes' `hw/amp` every millisecond, `hw/camera` at 30 Hz (1 ms late),
/// a 1 cm step of each axis's aim point every 5 s, back and forth. The gimbal
/// is a second simulation of the same plant on its own clock (1000 s
/// ahead), with a little sensor noise, so that it can be identified.
///
/// # Errors
/// The file cannot be written.
pub fn write_session(path: &std::path::Path, seconds: f64) -> Result<u64> {
    use laser_bus::hw::{HwAmp, HwCamera};
    // The controller at 1 kHz, its command held in between (as a real
    // target computes it).
    let config = twin::Config::from_toml(
        &twin::params::PAPER_TOML.replace("profile = \"paper\"", "profile = \"dspace\""),
        "the bench session",
    )?;
    let mut twin = Sim::new(&config)?;
    let mut gimbal = Sim::new(&config)?;
    let center = config.screen.center_cm();
    let cm_per_px = config.screen.cm_per_px();
    let timing = *twin.timing();
    let mut rec = Recorder::create(path, &RecordOptions::default())?;
    let mut rng = twin::rng::Noise::new(7);
    let t0 = 1_700_000_000_000_000_000u64;
    let mut n = 0u64;
    let mut put = |rec: &mut Recorder, key: &str, payload: Vec<u8>, log_s: f64| -> Result<()> {
        let t = t0 + (log_s * 1e9) as u64;
        n += 1;
        rec.write(&Incoming {
            key: format!("laser/bench/{key}"),
            payload,
            log_time_ns: t,
            publish_time_ns: t,
        })?;
        Ok(())
    };
    let steps_per_ms = (1e-3 / timing.plant_dt_s).round().max(1.0) as u64;
    let ms = (seconds * 1000.0) as u64;
    let mut frame = 0u64;
    for k in 0..ms {
        let t = k as f64 * 1e-3;
        for (axis, at) in [(twin::Axis::Yaw, 2500), (twin::Axis::Pitch, 4000)] {
            if k % 5000 == at {
                let aim = if (k / 5000) % 2 == 0 {
                    center + 1.0
                } else {
                    center
                };
                twin.set_aim(axis, aim)?;
                gimbal.set_aim(axis, aim)?;
            }
        }
        if k % 2000 == 0 {
            let info = laser_bus::TwinInfo {
                unit: "bench".into(),
                version: "bench".into(),
                mode: Mode::Running,
                t_s: twin.state().t_s,
                state_rate_hz: 1000.0,
                diverged: false,
                delay_ms: timing.equivalent_delay_ms(),
                timing,
                config: *twin.config(),
                model: laser_bus::ModelInfo::default(),
            };
            put(&mut rec, "twin/info", serde_json::to_vec(&info)?, t)?;
        }
        twin.run(steps_per_ms);
        // Measured now, with the command its controller computes now.
        let g = gimbal.state();
        gimbal.run(1);
        let cmd = gimbal.state();
        gimbal.run(steps_per_ms - 1);
        let st = twin.state();
        put(
            &mut rec,
            "twin/state",
            serde_json::to_vec(&StateMsg::new(k, Mode::Running, &st))?,
            t + 1e-3,
        )?;
        let hw_t = 1000.0 + g.t_s;
        for (axis, a, c) in [
            (twin::Axis::Yaw, &g.yaw, &cmd.yaw),
            (twin::Axis::Pitch, &g.pitch, &cmd.pitch),
        ] {
            let amp = HwAmp {
                t_s: hw_t,
                v_cmd: c.v_c,
                v_out: a.v_pwm + 1e-6 * rng.gaussian(),
                current_a: a.current_a + 1e-7 * rng.gaussian(),
                omega_rad_s: a.omega_rad_s + 1e-6 * rng.gaussian(),
            };
            let topic = format!("hw/amp/{axis}");
            put(&mut rec, &topic, serde_json::to_vec(&amp)?, t + 1e-3)?;
        }
        if k % 33 == 0 {
            frame += 1;
            let px = |a: &twin::sim::AxisState| a.dot_cm.map(|d| d / cm_per_px);
            let c = HwCamera {
                t_s: hw_t,
                frame,
                x_px: px(&g.yaw),
                y_px: px(&g.pitch),
                found: px(&g.yaw).is_some(),
            };
            put(&mut rec, "hw/camera", serde_json::to_vec(&c)?, t + 2e-3)?;
        }
        if (k + 1) % 100_000 == 0 {
            rec.flush()?;
        }
    }
    rec.finish()?;
    Ok(n)
}

/// The report of a 60 s session at 1 kHz ([`write_session`]), median of
/// `rounds` (at least 3).
fn report_figure(rounds: usize) -> Result<Figure> {
    let path = scratch_file("session.mcap");
    write_session(&path, 60.0)?;
    let args = super::report::Args {
        file: path.clone(),
        unit: None,
        config: None,
        output: None,
        json: false,
        detail_s: super::report::DETAIL_S,
    };
    let mut times = Vec::new();
    for _ in 0..rounds.max(3) {
        let start = Instant::now();
        let r = super::report::make(&args)?;
        let page = super::report::page_of(&r)?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
        let tests = r.reports.first().and_then(|u| match &u.steps {
            super::report::Section::Found(v) => Some(v.tests.len()),
            super::report::Section::Missing { .. } => None,
        });
        let identified = r.reports.first().map_or(0, |u| {
            u.identify
                .values()
                .filter(|i| matches!(i, super::report::Section::Found(_)))
                .count()
        });
        if tests != Some(24) || identified != 2 || page.len() < 10_000 {
            bail!(
                "the bench session's report has {tests:?} step tests (not 24) and {identified} \
                 axes identified (not 2)"
            );
        }
    }
    let _ = std::fs::remove_file(&path);
    times.sort_by(f64::total_cmp);
    Ok(Figure {
        name: "report: a 60 s session at 1 kHz (24 steps, both axes identified) to HTML",
        median: times[times.len() / 2],
        min: times[0],
        unit: "ms",
        batch: 1,
        target: 2000.0,
        better: twin::bench::Better::Lower,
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
    out.push(report_figure(if divide > 1 { 3 } else { 5 })?);
    Ok(out)
}
