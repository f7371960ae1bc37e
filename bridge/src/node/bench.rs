//! Bridge figures for `laser bench`: UDP datagrams decoded and published
//! per second with none lost, and the latency they add (p50, p99),
//! measured against a `laser bridge` process on TCP loopback with a
//! sender paced by sleeping; and the time from a `hw/cmd/gains` request to
//! its reply, the emulated controller's echo come back (p99).

use std::net::UdpSocket;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use laser_bus::Keys;
use laser_bus::hw::HwAmp;

use laser_kit::connect::{self, zerr};
use twin::bench::Figure;

/// Received amplifier samples: (t_s as sent, receive time since start).
type Seen = Arc<Mutex<Vec<(f64, f64)>>>;

struct Bridge(std::process::Child);

impl Drop for Bridge {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// How the sender waits for a datagram's time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pacing {
    /// Sleeps until the next is due, then sends all that are due: it
    /// leaves the cores to the bridge.
    Sleep,
    /// Spins on a core until each is due, as a busy sender would.
    Spin,
}

/// Sends `n` JSON datagrams at `rate_hz`; `t_s` is each datagram's send
/// time.
fn offer(
    socket: &UdpSocket,
    to: &str,
    (n, rate_hz, pacing): (usize, f64, Pacing),
    start: Instant,
    t_base: f64,
) -> Result<()> {
    let begun = Instant::now();
    let mut k = 0;
    while k < n {
        let due = begun + Duration::from_secs_f64(k as f64 / rate_hz);
        match pacing {
            Pacing::Sleep => {
                let now = Instant::now();
                if due > now {
                    std::thread::sleep(due - now);
                }
            }
            Pacing::Spin => {
                while Instant::now() < due {
                    std::hint::spin_loop();
                }
            }
        }
        let sent_by = begun.elapsed().as_secs_f64();
        while k < n && k as f64 / rate_hz <= sent_by {
            let t = t_base + start.elapsed().as_secs_f64();
            let msg = format!(
                r#"{{"type": "amp", "axis": "yaw", "t_s": {t}, "v_cmd": 0.001, "v_out": 0.003, "current_a": 0.0001, "omega_rad_s": 0.5}}"#
            );
            socket.send_to(msg.as_bytes(), to)?;
            k += 1;
        }
    }
    Ok(())
}

/// Starts `laser bridge` (this executable) with a UDP JSON input on `udp`,
/// listening for Zenoh on `port`, and `extra` flags.
fn start_bridge(unit: &str, port: u16, udp: &str, extra: &[&str]) -> Result<Bridge> {
    let exe = std::env::current_exe().context("the laser binary")?;
    let child = std::process::Command::new(exe)
        .args(["bridge", "--unit", unit])
        .args([
            "-l",
            &format!("tcp/127.0.0.1:{port}"),
            "--no-multicast-scouting",
        ])
        .args(["--udp-json", udp, "--max-rate-hz", "1e9"])
        .args(extra)
        .stdin(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .context("cannot start laser bridge")?;
    Ok(Bridge(child))
}

/// A client session to the bridge on `port`, retried while it starts.
async fn client(port: u16) -> Result<zenoh::Session> {
    let args = connect::BusArgs {
        mode: Some(connect::Role::Client),
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        no_multicast_scouting: true,
        ..connect::BusArgs::default()
    };
    let config = zenoh::Config::try_from(&args)?;
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        match zenoh::open(config.clone()).await {
            Ok(s) => return Ok(s),
            Err(e) if Instant::now() > deadline => return Err(zerr(&e)),
            Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
        }
    }
}

/// The sender's side: a socket, the bridge's address, and what came back.
struct Probe {
    socket: UdpSocket,
    to: String,
    start: Instant,
    seen: Seen,
}

impl Probe {
    /// Offers `n` datagrams at `rate`; returns how many came back and
    /// their latencies, s.
    fn run(&self, n: usize, rate: f64, pacing: Pacing) -> Result<(usize, Vec<f64>)> {
        if let Ok(mut v) = self.seen.lock() {
            v.clear();
        }
        // The send times go on increasing from run to run (the bridge
        // checks the order).
        let first = self.start.elapsed().as_secs_f64();
        tokio::task::block_in_place(|| {
            offer(&self.socket, &self.to, (n, rate, pacing), self.start, 0.0)
        })?;
        std::thread::sleep(Duration::from_millis(500));
        let v = self.seen.lock().map(|v| v.clone()).unwrap_or_default();
        let got: Vec<&(f64, f64)> = v.iter().filter(|(t, _)| *t >= first).collect();
        let lat: Vec<f64> = got.iter().map(|(t, at)| at - t).collect();
        Ok((got.len(), lat))
    }

    /// Offers single datagrams until the bridge republishes one.
    async fn warm_up(&self) -> Result<()> {
        let ready = Instant::now();
        while self.seen.lock().map(|v| v.is_empty()).unwrap_or(true) {
            anyhow::ensure!(
                ready.elapsed() < Duration::from_secs(20),
                "the bridge never answered"
            );
            offer(
                &self.socket,
                &self.to,
                (1, 1000.0, Pacing::Sleep),
                self.start,
                0.0,
            )?;
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
        Ok(())
    }
}

/// The figures: the highest rate with nothing lost, and p50 and p99
/// latency at 10 000 datagrams a second. `divide` shortens each run.
pub fn figures(divide: usize) -> Result<Vec<Figure>> {
    let port = free_port()?;
    let udp = UdpSocket::bind("127.0.0.1:0")?.local_addr()?.to_string();
    let unit = format!("bench{}", std::process::id());
    let keys = Keys::new(&unit)?;
    // Gains go to an emulated controller over UDP (and the bus), with the
    // guard's rate rule lifted so that requests can follow each other.
    let gains_udp = UdpSocket::bind("127.0.0.1:0")?.local_addr()?.to_string();
    let dir = std::env::temp_dir().join(format!("laser-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let params = dir.join("params.toml");
    std::fs::write(
        &params,
        format!(
            "{}\n[guard]\nmax_changes_per_s = 1e9\n",
            twin::params::PAPER_TOML
        ),
    )?;
    let params = params.to_string_lossy().into_owned();
    let _bridge = start_bridge(
        &unit,
        port,
        &udp,
        &[
            "--config",
            &params,
            "--udp-out",
            &gains_udp,
            "--ack-timeout-s",
            "5",
            // The emulator closes its loop on its own sensor.
            "--camera-not-in-loop",
        ],
    )?;
    let _controller = start_emulator(&unit, port, &gains_udp, &params)?;
    let runtime = connect::runtime()?;
    runtime.block_on(async {
        let session = client(port).await?;
        let start = Instant::now();
        let seen: Seen = Arc::default();
        let s2 = seen.clone();
        let sub = session
            .declare_subscriber(keys.hw_amp(twin::Axis::Yaw))
            .callback(move |sample| {
                let at = start.elapsed().as_secs_f64();
                if let Ok(a) = serde_json::from_slice::<HwAmp>(&sample.payload().to_bytes())
                    && let Ok(mut v) = s2.lock()
                {
                    v.push((a.t_s, at));
                }
            })
            .await
            .map_err(|e| zerr(&e))?;
        let probe = Probe {
            socket: UdpSocket::bind("127.0.0.1:0")?,
            to: udp.clone(),
            start,
            seen,
        };
        probe.warm_up().await?;
        let n10k = 10_000 / divide.max(1);
        let (_, lat) = probe.run(n10k, 10_000.0, Pacing::Sleep)?;
        // The same with a sender that spins on one of the cores.
        let (_, spun) = probe.run(n10k, 10_000.0, Pacing::Spin)?;
        let mut best = 0.0;
        for rate in [5_000.0, 25_000.0, 50_000.0, 100_000.0, 200_000.0] {
            let n = (rate as usize) / divide.max(1);
            let (got, _) = probe.run(n, rate, Pacing::Spin)?;
            if got < n {
                break;
            }
            best = rate;
        }
        drop(sub);
        let acked = gains_round_trips(&session, &keys, (200 / divide.max(1)).max(20)).await?;
        session.close().await.map_err(|e| zerr(&e))?;
        let mut figures = report(best, &lat, &spun);
        figures.push(Figure {
            batch: acked.len(),
            ..Figure::at_most(
                "bridge: request to hardware echo through the bridge, p99",
                percentile(&acked, 0.99) * 1e3,
                "ms",
                20.0,
            )
        });
        let _ = std::fs::remove_dir_all(&dir);
        Ok(figures)
    })
}

/// `laser bridge --emulate` taking gains on `udp`, joining the bridge on
/// `port`.
fn start_emulator(unit: &str, port: u16, udp: &str, params: &str) -> Result<Bridge> {
    let exe = std::env::current_exe().context("the laser binary")?;
    let child = std::process::Command::new(exe)
        .args(["bridge", "--emulate", "--unit", unit, "--config", params])
        .args([
            "-e",
            &format!("tcp/127.0.0.1:{port}"),
            "-l",
            "tcp/127.0.0.1:0",
        ])
        .args([
            "--no-multicast-scouting",
            "--gains-udp",
            udp,
            "--wait-s",
            "3600",
        ])
        .stdin(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .context("cannot start the emulated controller")?;
    Ok(Bridge(child))
}

/// `n` gains requests one after another (kp between two close values),
/// each answered once the controller's echo is back; their times, s.
async fn gains_round_trips(session: &zenoh::Session, keys: &Keys, n: usize) -> Result<Vec<f64>> {
    let ask = |kp: f64| async move {
        let begun = Instant::now();
        let replies = session
            .get(keys.hw_cmd_gains())
            .payload(format!(r#"{{"axis": "yaw", "kp": {kp}}}"#))
            .timeout(Duration::from_secs(10))
            .await
            .map_err(|e| zerr(&e))?;
        let reply = replies.recv_async().await.ok();
        let elapsed = begun.elapsed().as_secs_f64();
        let ok = reply
            .and_then(|r| r.result().ok().map(|s| s.payload().to_bytes().into_owned()))
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
            .is_some_and(|v| v["ok"] == true);
        anyhow::Ok((ok, elapsed))
    };
    // The emulator and its route to the bridge may still be starting.
    let ready = Instant::now();
    while !ask(0.0375).await?.0 {
        anyhow::ensure!(
            ready.elapsed() < Duration::from_secs(20),
            "the bridge's hw/cmd/gains never got an echo from the emulated controller"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let mut times = Vec::with_capacity(n);
    for k in 0..n {
        let kp = if k % 2 == 0 { 0.038 } else { 0.0375 };
        let (ok, s) = ask(kp).await?;
        anyhow::ensure!(ok, "a gains request through the bridge was refused");
        times.push(s);
    }
    Ok(times)
}

/// The `q` percentile of `values` (NaN for none).
fn percentile(values: &[f64], q: f64) -> f64 {
    twin::stats::percentile(values, q).unwrap_or(f64::NAN)
}

fn report(best_rate: f64, paced_s: &[f64], spun_s: &[f64]) -> Vec<Figure> {
    let q = |lat: &[f64], p: f64| percentile(lat, p) * 1e6;
    let latency = |name, lat: &[f64], p| Figure {
        batch: lat.len(),
        ..Figure::at_most(name, q(lat, p), "us", 1_000.0)
    };
    vec![
        Figure::at_least(
            "bridge: UDP datagrams decoded and published, none lost",
            best_rate,
            "msg/s",
            100_000.0,
        ),
        latency(
            "bridge: latency datagram to bus at 10 kHz, p50",
            paced_s,
            0.5,
        ),
        latency(
            "bridge: latency datagram to bus at 10 kHz, p99",
            paced_s,
            0.99,
        ),
        Figure {
            // Not the bridge's own figure: what a sender spinning on one
            // of the two cores costs it (a loose bound).
            target: 10_000.0,
            ..latency(
                "bridge: the same, the sender spinning on a core, p99",
                spun_s,
                0.99,
            )
        },
    ]
}
