//! `laser foxglove`'s figures for `laser bench`: a `laser twin` at 1 kHz
//! and a `laser foxglove` on it, as processes; Foxglove clients (plain
//! WebSocket clients speaking the protocol: the subprotocol, a subscribe,
//! the binary message frames counted) subscribed to the state. The states
//! each client receives per second, with one client and with ten, and the
//! twin's own state rate on the bus meanwhile, beside its rate with no
//! client.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use futures::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use twin::bench::Figure;

/// How long each count of clients is measured, s.
const MEASURE_S: f64 = 3.0;

/// A child process killed when dropped.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn laser(args: &[&str]) -> Result<Killed> {
    let exe = std::env::current_exe().context("cannot find the laser binary")?;
    Ok(Killed(
        Command::new(exe)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .context("cannot start laser")?,
    ))
}

/// One client: connects, subscribes to `topic`, and counts the message
/// frames of that subscription until `until`.
async fn client(url: String, topic: String, until: Instant) -> Result<u64> {
    let mut request = url.into_client_request()?;
    request.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.sdk.v1".parse().map_err(|e| anyhow!("{e:?}"))?,
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(request).await?;
    let mut counted = 0u64;
    let mut subscribed = false;
    loop {
        let left = until.saturating_duration_since(Instant::now());
        if left.is_zero() {
            break;
        }
        let Ok(Some(msg)) = tokio::time::timeout(left, ws.next()).await else {
            break;
        };
        match msg? {
            Message::Text(text) if !subscribed => {
                let v: serde_json::Value = serde_json::from_str(&text)?;
                if v["op"] == "advertise"
                    && let Some(ch) = v["channels"]
                        .as_array()
                        .and_then(|c| c.iter().find(|c| c["topic"] == topic.as_str()))
                {
                    let sub = serde_json::json!({
                        "op": "subscribe",
                        "subscriptions": [{"id": 1, "channelId": ch["id"]}],
                    });
                    ws.send(Message::Text(sub.to_string().into())).await?;
                    subscribed = true;
                }
            }
            // Opcode 1: message data of a subscription.
            Message::Binary(b) if b.first() == Some(&1) => counted += 1,
            _ => {}
        }
    }
    let _ = ws.close(None).await;
    Ok(counted)
}

/// States per second on the bus, counted by a subscriber for `seconds`.
async fn bus_rate(session: &zenoh::Session, key: &str, seconds: f64) -> Result<f64> {
    let sub = session
        .declare_subscriber(key)
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let until = tokio::time::Instant::now() + Duration::from_secs_f64(seconds);
    let mut n = 0u64;
    while let Ok(Ok(_)) = tokio::time::timeout_at(until, sub.recv_async()).await {
        n += 1;
    }
    Ok(n as f64 / seconds)
}

/// The figures.
///
/// # Errors
/// The processes cannot start or the clients cannot connect.
pub fn figures(divide: usize) -> Result<Vec<Figure>> {
    let measure_s = (MEASURE_S / divide.max(1) as f64).max(1.0);
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let unit = format!("fxbench{}", std::process::id());
    let _twin = laser(&[
        "twin",
        "--unit",
        &unit,
        "--rate-hz",
        "1000",
        "-l",
        &endpoint,
        "--no-multicast-scouting",
    ])?;
    std::thread::sleep(Duration::from_millis(500));
    let mut fox = laser(&[
        "foxglove",
        "--unit",
        &unit,
        "-e",
        &endpoint,
        "--no-multicast-scouting",
        "--ws",
        "127.0.0.1:0",
    ])?;
    let mut line = String::new();
    let stdout = fox
        .0
        .stdout
        .take()
        .context("no output from laser foxglove")?;
    std::io::BufRead::read_line(&mut std::io::BufReader::new(stdout), &mut line)?;
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("ws://"))
        .ok_or_else(|| anyhow!("laser foxglove said {line:?}"))?
        .to_owned();
    let topic = format!("/laser/{unit}/twin/state");
    let key = format!("laser/{unit}/twin/state");
    laser_kit::connect::runtime()?.block_on(async {
        let mut c = zenoh::Config::default();
        c.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]"))
            .map_err(|e| anyhow!("{e}"))?;
        c.insert_json5("scouting/multicast/enabled", "false")
            .map_err(|e| anyhow!("{e}"))?;
        let session = zenoh::open(c).await.map_err(|e| anyhow!("{e}"))?;
        let alone = bus_rate(&session, &key, measure_s).await?;
        if alone < 100.0 {
            bail!("the bench twin publishes {alone:.0} states/s, not 1000");
        }
        let mut out = vec![Figure::at_least(
            "foxglove: the twin's states on the bus, no client (1 kHz twin)",
            alone,
            "msg/s",
            950.0,
        )];
        for (clients, name) in [
            (1, "foxglove: states per second to one client (1 kHz twin)"),
            (
                10,
                "foxglove: states per second to each of ten clients, the slowest",
            ),
        ] {
            // Connecting and subscribing take a moment: a second more.
            let until = Instant::now() + Duration::from_secs_f64(measure_s + 1.0);
            let tasks: Vec<_> = (0..clients)
                .map(|_| tokio::spawn(client(url.clone(), topic.clone(), until)))
                .collect();
            let bus = bus_rate(&session, &key, measure_s).await?;
            let mut slowest = u64::MAX;
            for t in tasks {
                slowest = slowest.min(t.await??);
            }
            out.push(Figure {
                batch: clients,
                ..Figure::at_least(name, slowest as f64 / (measure_s + 1.0), "msg/s", 900.0)
            });
            if clients == 10 {
                out.push(Figure::at_least(
                    "foxglove: the twin's states on the bus with ten clients",
                    bus,
                    "msg/s",
                    950.0,
                ));
            }
        }
        session.close().await.map_err(|e| anyhow!("{e}"))?;
        anyhow::Ok(out)
    })
}
