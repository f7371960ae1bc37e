//! Bridge figures for `laser bench`: UDP datagrams decoded and published
//! per second with none lost, and the latency they add (p99), measured
//! against a `laser bridge` process on TCP loopback.

use std::net::UdpSocket;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use twin::bus::Keys;
use twin::bus::hw::HwAmp;

use twin::bench::Figure;
use twin::bus::connect::{self, zerr};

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

/// Sends `n` JSON datagrams at `rate_hz`; `t_s` is the send time.
fn offer(
    socket: &UdpSocket,
    to: &str,
    n: usize,
    rate_hz: f64,
    start: Instant,
    t_base: f64,
) -> Result<()> {
    let begun = Instant::now();
    for k in 0..n {
        let due = begun + Duration::from_secs_f64(k as f64 / rate_hz);
        while Instant::now() < due {
            std::hint::spin_loop();
        }
        let t = t_base + start.elapsed().as_secs_f64();
        let msg = format!(
            r#"{{"type": "amp", "axis": "yaw", "t_s": {t}, "v_cmd": 0.001, "v_out": 0.003, "current_a": 0.0001, "omega_rad_s": 0.5}}"#
        );
        socket.send_to(msg.as_bytes(), to)?;
    }
    Ok(())
}

/// The figures: the highest rate with nothing lost, and p99 latency at
/// 10 000 datagrams a second. `divide` shortens each run.
pub fn figures(divide: usize) -> Result<Vec<Figure>> {
    let port = free_port()?;
    let udp = UdpSocket::bind("127.0.0.1:0")?.local_addr()?.to_string();
    let unit = format!("bench{}", std::process::id());
    let keys = Keys::new(&unit)?;
    let exe = std::env::current_exe().context("the laser binary")?;
    let _bridge = Bridge(
        std::process::Command::new(exe)
            .args([
                "bridge",
                "--unit",
                &unit,
                "-l",
                &format!("tcp/127.0.0.1:{port}"),
            ])
            .args([
                "--no-multicast-scouting",
                "--udp-json",
                &udp,
                "--max-rate-hz",
                "1e9",
            ])
            .stdin(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .context("cannot start laser bridge")?,
    );
    let runtime = connect::runtime()?;
    runtime.block_on(async {
        let mut c = zenoh::Config::default();
        c.insert_json5("mode", "\"client\"").map_err(|e| zerr(&e))?;
        c.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
            .map_err(|e| zerr(&e))?;
        c.insert_json5("scouting/multicast/enabled", "false")
            .map_err(|e| zerr(&e))?;
        let session = {
            let deadline = Instant::now() + Duration::from_secs(20);
            loop {
                match zenoh::open(c.clone()).await {
                    Ok(s) => break s,
                    Err(e) if Instant::now() > deadline => return Err(zerr(&e)),
                    Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
                }
            }
        };
        let start = Instant::now();
        let seen: Seen = Arc::default();
        let s2 = seen.clone();
        let _sub = session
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
        let socket = UdpSocket::bind("127.0.0.1:0")?;
        // Warm up until the bridge republishes.
        let t_base = 0.0;
        let ready = Instant::now();
        while seen.lock().map(|v| v.is_empty()).unwrap_or(true) {
            anyhow::ensure!(
                ready.elapsed() < Duration::from_secs(20),
                "the bridge never answered"
            );
            offer(&socket, &udp, 1, 1000.0, start, t_base)?;
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
        let run = |n: usize, rate: f64| -> Result<(usize, Vec<f64>)> {
            if let Ok(mut v) = seen.lock() {
                v.clear();
            }
            // The send times go on increasing from run to run (the bridge
            // checks the order).
            let first = start.elapsed().as_secs_f64();
            tokio::task::block_in_place(|| offer(&socket, &udp, n, rate, start, t_base))?;
            std::thread::sleep(Duration::from_millis(500));
            let v = seen.lock().map(|v| v.clone()).unwrap_or_default();
            let got: Vec<&(f64, f64)> = v.iter().filter(|(t, _)| *t >= first).collect();
            let lat: Vec<f64> = got.iter().map(|(t, at)| at - t).collect();
            Ok((got.len(), lat))
        };
        let n10k = 10_000 / divide.max(1);
        let (_, mut lat) = run(n10k, 10_000.0)?;
        lat.sort_by(f64::total_cmp);
        let p99 = lat
            .get(lat.len().saturating_sub(1) * 99 / 100)
            .copied()
            .unwrap_or(f64::NAN)
            * 1e6;
        let mut best = 0.0;
        for rate in [5_000.0, 25_000.0, 50_000.0, 100_000.0, 200_000.0] {
            let n = (rate as usize) / divide.max(1);
            let (got, _) = run(n, rate)?;
            if got < n {
                break;
            }
            best = rate;
        }
        drop(_sub);
        session.close().await.map_err(|e| zerr(&e))?;
        Ok(vec![
            Figure::at_least(
                "bridge: UDP datagrams decoded and published, none lost",
                best,
                "msg/s",
                100_000.0,
            ),
            Figure {
                batch: lat.len(),
                ..Figure::at_most(
                    "bridge: latency datagram to bus at 10 kHz, p99",
                    p99,
                    "us",
                    1_000.0,
                )
            },
        ])
    })
}
