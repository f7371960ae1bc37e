//! The twin process's figures for `laser bench`: the real-time loop's
//! work per millisecond.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use anyhow::Result;

use super::engine::{Counters, Engine};
use laser_bus::{Mode, StateMsg};
use laser_kit::connect;
use twin::Axis;
use twin::bench::{Figure, time_it};

/// The loop figures: its work per millisecond, then [`bus_figures`].
pub fn figures(rounds: usize, divide: usize) -> Result<Vec<Figure>> {
    let mut figures = Vec::new();
    let (tx, rx) = std::sync::mpsc::sync_channel(16);
    let mut sim = twin::sim::Sim::new(&twin::Config::default())?;
    sim.set_aim(Axis::Yaw, 16.0)?;
    let state = StateMsg::new(0, Mode::Running, &sim.state());
    let timed = time_it(rounds, || {
        let _ = std::hint::black_box(serde_json::to_vec(std::hint::black_box(&state)));
    });
    figures.push(Figure::us(
        "twin: encode one state message as JSON",
        timed,
        50.0,
    ));
    // One Bode plot of the paper's loop, computed and drawn to SVG.
    let paper = twin::Config::default();
    let gains = twin::Gains::PAPER_TUNED;
    let drawn = crate::plot::svg(
        &crate::plot::kinds::bode(&paper, Axis::Yaw, &gains, 0.0)?,
        900,
        600,
    )?;
    if !drawn.contains("<svg") {
        anyhow::bail!("the Bode plot is not an SVG");
    }
    let timed = time_it(rounds.min(11), || {
        let f = crate::plot::kinds::bode(&paper, Axis::Yaw, &gains, 0.0);
        let _ = std::hint::black_box(f.and_then(|f| crate::plot::svg(&f, 900, 600)));
    });
    figures.push(Figure {
        unit: "ms",
        median: timed.0 * 1e-3,
        min: timed.1 * 1e-3,
        ..Figure::us(
            "plot: one Bode plot of the loop to SVG (900 x 600)",
            timed,
            20.0,
        )
    });
    let mut engine = Engine::new(sim, 1000.0, Mode::Running, Duration::ZERO, tx);
    let mut now = Duration::ZERO;
    let timed = time_it(rounds, || {
        now += Duration::from_millis(1);
        engine.advance(now);
        while rx.try_recv().is_ok() {}
    });
    figures.push(Figure::us(
        "twin loop: 1 ms of both axes and a state message",
        timed,
        1000.0,
    ));
    figures.push(worst_change()?);
    figures.extend(bus_figures(divide)?);
    Ok(figures)
}

/// The analyses of the costliest parameter change the twin accepts (both
/// axes; the largest exact sampled loop: a 1 kHz camera 140 ms late, 147
/// states), as its worker does them: the longest a `cmd/params` reply
/// waits, the other commands answered meanwhile.
fn worst_change() -> Result<Figure> {
    let mut config = twin::Config::default();
    config.sim.profile = twin::sim::Profile::Webcam;
    config.sim.camera_rate_hz = Some(1000.0);
    config.sim.camera_latency_ms = Some(140.0);
    let timing = config.sim.resolve()?;
    let job = crate::commands::work::Job::Analyze {
        config: Box::new(config),
        timing,
        axes: Axis::ALL.to_vec(),
        guard: None,
    };
    let mut ms: Vec<f64> = (0..3)
        .map(|_| {
            let t = Instant::now();
            let _ = std::hint::black_box(job.clone().run());
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    Ok(Figure::at_most(
        "twin: the analyses of the costliest change accepted (both axes, 147-state sampled loop), on the worker",
        ms[1],
        "ms",
        500.0,
    ))
}

/// The twin's bus figures: a twin publishing state at 1 kHz to a
/// subscriber in another session over TCP loopback for 10 s (1 s with
/// `divide` 10): messages lost (by `seq`), latency from each sample's
/// timestamp to its arrival, and the loop's wake-up lateness meanwhile.
pub(crate) fn bus_figures(divide: usize) -> Result<Vec<Figure>> {
    let (seen, counters) = measure_bus(10.0 / divide.max(1) as f64)?;
    Ok(bus_report(&seen, &counters))
}

/// Each state that arrived (its `seq`, its latency in us) and the loop's
/// counters, after `seconds` of the twin at 1 kHz.
fn measure_bus(seconds: f64) -> Result<(Vec<(u64, f64)>, Counters)> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let keys = laser_bus::Keys::new(&format!("bench{}", std::process::id()))?;
    let runtime = connect::runtime()?;
    runtime.block_on(async {
        let twin_side = connect::open_session(session_config(&endpoint, true)?).await?;
        let sub_side = connect::open_session(session_config(&endpoint, false)?).await?;
        let seen: Arc<Mutex<Vec<(u64, f64)>>> = Arc::default();
        let sink = seen.clone();
        let sub = sub_side
            .declare_subscriber(keys.state())
            .callback(move |s| {
                let Some(sent) = s.timestamp().map(|t| t.get_time().to_system_time()) else {
                    return;
                };
                let late_us = SystemTime::now()
                    .duration_since(sent)
                    .map_or(0.0, |d| d.as_secs_f64() * 1e6);
                if let Ok(msg) = serde_json::from_slice::<StateMsg>(&s.payload().to_bytes())
                    && let Ok(mut v) = sink.lock()
                {
                    v.push((msg.seq, late_us));
                }
            })
            .await
            .map_err(|e| connect::zerr(&e))?;
        let config = twin::Config::default();
        let twin = super::start(twin_side, &keys, config, 1000.0, Mode::Running)?;
        // Measure from the first message that arrives (the sessions have
        // met), for `seconds`.
        let ready = Instant::now();
        while seen.lock().map(|v| v.is_empty()).unwrap_or(true) {
            anyhow::ensure!(
                ready.elapsed() < Duration::from_secs(20),
                "no state reached the other session"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        if let Ok(mut v) = seen.lock() {
            v.clear();
        }
        tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
        let seen = seen.lock().map(|v| v.clone()).unwrap_or_default();
        let counters = tokio::task::spawn_blocking(move || twin.stop_with_counters()).await??;
        drop(sub);
        sub_side.close().await.map_err(|e| connect::zerr(&e))?;
        anyhow::Ok((seen, counters))
    })
}

fn bus_report(seen: &[(u64, f64)], counters: &Counters) -> Vec<Figure> {
    let first = seen.iter().map(|s| s.0).min().unwrap_or(0);
    let last = seen.iter().map(|s| s.0).max().unwrap_or(0);
    let lost = (last - first + 1).saturating_sub(seen.len() as u64);
    let mut latency: Vec<f64> = seen.iter().map(|s| s.1).collect();
    latency.sort_by(f64::total_cmp);
    let q = |p: f64| {
        latency
            .get(((latency.len().saturating_sub(1)) as f64 * p).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    let late = |p: f64| counters.lateness.percentile_us(p).unwrap_or(f64::NAN);
    let n = usize::try_from(counters.lateness.count()).unwrap_or(usize::MAX);
    vec![
        Figure {
            batch: n,
            ..Figure::at_most(
                "twin loop: wake-up lateness at 1 kHz, p50",
                late(0.5),
                "us",
                200.0,
            )
        },
        Figure {
            batch: n,
            ..Figure::at_most(
                "twin loop: wake-up lateness at 1 kHz, p99",
                late(0.99),
                "us",
                200.0,
            )
        },
        Figure {
            batch: seen.len(),
            ..Figure::at_most(
                "bus: states lost at 1 kHz to another session (TCP loopback)",
                lost as f64,
                "msg",
                0.0,
            )
        },
        Figure {
            batch: seen.len(),
            ..Figure::at_most(
                "bus: state latency from its timestamp, p50",
                q(0.5),
                "us",
                1000.0,
            )
        },
        Figure {
            batch: seen.len(),
            ..Figure::at_most(
                "bus: state latency from its timestamp, p99",
                q(0.99),
                "us",
                1000.0,
            )
        },
    ]
}

/// A peer on loopback only: listening (the twin) or connecting.
fn session_config(endpoint: &str, listen: bool) -> Result<zenoh::Config> {
    let args = connect::BusArgs {
        listen: if listen {
            vec![endpoint.to_owned()]
        } else {
            Vec::new()
        },
        connect: if listen {
            Vec::new()
        } else {
            vec![endpoint.to_owned()]
        },
        no_multicast_scouting: true,
        ..connect::BusArgs::default()
    };
    zenoh::Config::try_from(&args)
}
