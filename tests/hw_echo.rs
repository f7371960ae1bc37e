//! What `laser bridge` believes about the real controller: echoes only
//! from the controller's own address and only sets that pass the checks,
//! a last good set only once it survived its watch, rollbacks that never
//! send what failed the checks, and the twin's lock judged on the
//! bridge's own clock. A fake controller (a UDP socket of the test)
//! stands in for the hardware, and a forger's socket beside it.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use laser_bus::Keys;
use serde_json::{Value, json};

use crate::bus::{Json, TIMEOUT, free_port, hub, laser_bridge, unique_unit};

const PAPER: [f64; 4] = [0.0375, 0.139, 0.0016, 343.64];

fn paper() -> Value {
    json!({"kp": PAPER[0], "ki": PAPER[1], "kd": PAPER[2], "n": PAPER[3]})
}

fn free_udp() -> SocketAddr {
    let s = UdpSocket::bind("127.0.0.1:0").expect("udp");
    s.local_addr().expect("addr")
}

/// A controller on a UDP socket: keeps every datagram it is sent, with
/// its sender, and (while `answering`) applies gains and echoes the set
/// in force to the sender, with the `seq` it applied.
struct FakeController {
    addr: SocketAddr,
    got: Arc<Mutex<Vec<(SocketAddr, Value)>>>,
    answering: Arc<AtomicBool>,
    socket: UdpSocket,
    stop: Arc<AtomicBool>,
}

impl FakeController {
    fn start() -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").expect("udp");
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .expect("timeout");
        let addr = socket.local_addr().expect("addr");
        let (got, answering, stop) = (
            Arc::new(Mutex::new(Vec::new())),
            Arc::new(AtomicBool::new(false)),
            Arc::new(AtomicBool::new(false)),
        );
        let rx = socket.try_clone().expect("clone");
        let (g, a, s) = (got.clone(), answering.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut in_force = json!({"yaw": paper(), "pitch": paper()});
            let mut buf = [0u8; 65_536];
            while !s.load(Ordering::Relaxed) {
                let Ok((n, from)) = rx.recv_from(&mut buf) else {
                    continue;
                };
                let Ok(v) = serde_json::from_slice::<Value>(&buf[..n]) else {
                    continue;
                };
                g.lock().expect("got").push((from, v.clone()));
                if v["type"] == "gains" && a.load(Ordering::Relaxed) {
                    let axis = v["axis"].as_str().expect("axis").to_owned();
                    in_force[axis] = v["gains"].clone();
                    let echo = json!({"seq": v["seq"], "t_s": 1000.0,
                        "yaw": in_force["yaw"], "pitch": in_force["pitch"]});
                    let _ = rx.send_to(echo.to_string().as_bytes(), from);
                }
            }
        });
        Self {
            addr,
            got,
            answering,
            socket,
            stop,
        }
    }

    fn gains_sent(&self) -> Vec<Value> {
        self.got
            .lock()
            .expect("got")
            .iter()
            .filter(|(_, v)| v["type"] == "gains")
            .map(|(_, v)| v.clone())
            .collect()
    }

    /// Where the bridge sends from: the sender of the first datagram.
    fn bridge(&self) -> Option<SocketAddr> {
        self.got.lock().expect("got").first().map(|(from, _)| *from)
    }
}

impl Drop for FakeController {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// The one reply to a get on `key` (`None`: nobody answered).
async fn ask(s: &zenoh::Session, key: &str, payload: &str) -> Option<Value> {
    let replies = s
        .get(key)
        .payload(payload.to_owned())
        .timeout(TIMEOUT)
        .await
        .expect("get");
    let r = replies.recv_async().await.ok()?;
    let sample = r.result().expect("a reply, not an error");
    let text = sample.payload().try_to_string().expect("UTF-8");
    Some(serde_json::from_str(&text).expect("JSON reply"))
}

/// Asks until the bridge answers an aim point, which it forwards.
async fn aim_until_answered(s: &zenoh::Session, keys: &Keys) {
    let deadline = Instant::now() + TIMEOUT;
    loop {
        let got = tokio::time::timeout(
            Duration::from_secs(1),
            ask(s, &keys.hw_cmd_aim(), r#"{"x_cm": 15.15}"#),
        )
        .await;
        if let Ok(Some(v)) = got {
            assert_eq!(v["ok"], true, "{v}");
            return;
        }
        assert!(Instant::now() < deadline, "the bridge never answered");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Whether a set is one a controller may take (`Gains::validate`).
fn valid(g: &Value) -> bool {
    let [kp, ki, kd, n] = ["kp", "ki", "kd", "n"].map(|k| g[k].as_f64().unwrap_or(f64::NAN));
    [kp, ki, kd].iter().all(|v| v.is_finite() && *v >= 0.0)
        && n.is_finite()
        && n > 0.0
        && n <= 1e9
        && kp + ki + kd > 0.0
}

/// A bridge sending to `controller`, its telemetry on `telemetry`,
/// answering: where it sends from.
async fn bridge_for(
    s: &zenoh::Session,
    port: u16,
    keys: &Keys,
    controller: &FakeController,
    telemetry: SocketAddr,
) -> (crate::bus::BridgeProcess, SocketAddr) {
    let b = laser_bridge(
        port,
        keys.unit(),
        &[
            "--udp-out",
            &controller.addr.to_string(),
            "--udp-json",
            &telemetry.to_string(),
            "--camera-not-in-loop",
            "--ack-timeout-s",
            "2",
            "--watch-s",
            "3",
        ],
    );
    aim_until_answered(s, keys).await;
    let from = controller
        .bridge()
        .expect("the aim point reached the controller");
    (b, from)
}

#[tokio::test(flavor = "multi_thread")]
async fn an_echo_forged_from_another_socket_acknowledges_nothing() {
    let port = free_port();
    let s = hub(port).await;
    let keys = Keys::new(&unique_unit("hwforge")).expect("unit");
    let controller = FakeController::start();
    let (_b, bridge) = bridge_for(&s, port, &keys, &controller, free_udp()).await;
    let forger = UdpSocket::bind("127.0.0.1:0").expect("udp");

    // The controller is silent; a forger echoes exactly what is asked,
    // under every seq a request can have by now.
    let asked = json!({"kp": 0.039, "ki": PAPER[1], "kd": PAPER[2], "n": PAPER[3]});
    let forging = Arc::new(AtomicBool::new(true));
    let forge = {
        let (f, forging, asked) = (
            forger.try_clone().expect("clone"),
            forging.clone(),
            asked.clone(),
        );
        std::thread::spawn(move || {
            while forging.load(Ordering::Relaxed) {
                for seq in 1..=10 {
                    let echo = json!({"seq": seq, "yaw": asked, "pitch": paper()});
                    let _ = f.send_to(echo.to_string().as_bytes(), bridge);
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        })
    };
    let r = ask(&s, &keys.hw_cmd_gains(), r#"{"axis": "yaw", "kp": 0.039}"#)
        .await
        .expect("a reply");
    forging.store(false, Ordering::Relaxed);
    forge.join().expect("forger");
    assert_eq!(r["ok"], false, "a forged echo acknowledged the change: {r}");
    assert_eq!(r["kind"], "no_echo", "{r}");
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_rollback_never_sends_a_set_that_fails_the_checks_nor_one_never_watched() {
    let port = free_port();
    let s = hub(port).await;
    let keys = Keys::new(&unique_unit("hwroll")).expect("unit");
    let controller = FakeController::start();
    let telemetry = free_udp();
    let events = Json::new(&s, &keys.hw_events()).await;
    let (_b, bridge) = bridge_for(&s, port, &keys, &controller, telemetry).await;
    let forger = UdpSocket::bind("127.0.0.1:0").expect("udp");

    // Nothing in flight: a forged set, from another socket and on the
    // bus, and one the controller's own address sends that fails the
    // checks.
    let bad = json!({"seq": null, "yaw": paper(), "pitch": {"kp": -0.5, "ki": -1.0, "kd": 0.0, "n": 1e9}});
    forger
        .send_to(bad.to_string().as_bytes(), bridge)
        .expect("send");
    controller
        .socket
        .send_to(bad.to_string().as_bytes(), bridge)
        .expect("send");
    s.put(keys.hw_gains(), bad.to_string()).await.expect("put");

    // The controller answers from now; a guarded change is acknowledged.
    controller.answering.store(true, Ordering::Relaxed);
    let r = ask(&s, &keys.hw_cmd_gains(), r#"{"axis": "yaw", "kp": 0.039}"#)
        .await
        .expect("a reply");
    assert_eq!(r["ok"], true, "{r}");
    assert_eq!(r["applied"]["pitch"], paper(), "{r}");
    let acked_seq = controller
        .gains_sent()
        .last()
        .and_then(|g| g["seq"].as_u64())
        .expect("a seq");

    // Within its watch the camera loses the dot: a trip, on the
    // telemetry's own clock.
    let camera = UdpSocket::bind("127.0.0.1:0").expect("udp");
    let deadline = Instant::now() + TIMEOUT;
    let mut frame = 0u32;
    let event = loop {
        frame += 1;
        let lost = json!({"type": "camera", "t_s": 2000.0 + f64::from(frame) * 0.033,
            "frame": frame, "x_px": null, "y_px": null, "found": false});
        camera
            .send_to(lost.to_string().as_bytes(), telemetry)
            .expect("send");
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(50), events.0.recv_async()).await
        {
            let text = sample.payload().try_to_string().expect("UTF-8");
            break serde_json::from_str::<Value>(&text).expect("JSON");
        }
        assert!(
            Instant::now() < deadline,
            "no event after {frame} lost frames"
        );
    };
    assert_eq!(event["kind"], "rolled_back", "{event}");
    assert_eq!(event["trip"]["rule"], "dot_lost", "{event}");
    assert_eq!(event["before"]["yaw"]["kp"], 0.039, "{event}");
    assert_eq!(event["after"]["yaw"], paper(), "{event}");
    assert_eq!(event["after"]["pitch"], paper(), "{event}");

    // The rollback reached the controller: the parameter file's yaw, and
    // nothing that fails the checks, ever.
    let deadline = Instant::now() + TIMEOUT;
    let back = loop {
        if let Some(g) = controller
            .gains_sent()
            .into_iter()
            .find(|g| g["seq"].as_u64() > Some(acked_seq))
        {
            break g;
        }
        assert!(
            Instant::now() < deadline,
            "no rollback reached the controller"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(
        (&back["axis"], &back["gains"]),
        (&json!("yaw"), &paper()),
        "{back}"
    );
    let sent = controller.gains_sent();
    for g in &sent {
        assert!(valid(&g["gains"]), "the controller was sent {g}");
    }
    assert!(
        sent.iter().all(|g| g["axis"] == "yaw"),
        "pitch never changed, yet was sent: {sent:?}"
    );
    s.close().await.expect("close");
}

/// Seconds since 1970 on this machine's clock.
fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .expect("after 1970")
        .as_secs_f64()
}

/// Publishes `lock` as the twin would, then asks `hw/cmd/aim` on `key`
/// with `payload`, until the reply satisfies `done` (the bridge has the
/// lock by then); the reply.
async fn until_lock_seen(
    s: &zenoh::Session,
    keys: &Keys,
    lock: &Value,
    key: &str,
    payload: &str,
    done: impl Fn(&Value) -> bool,
) -> Value {
    let deadline = Instant::now() + TIMEOUT;
    loop {
        s.put(keys.lock(), lock.to_string()).await.expect("put");
        let r = ask(s, key, payload).await.expect("a reply");
        if done(&r) {
            return r;
        }
        assert!(
            Instant::now() < deadline,
            "the bridge never acted on the lock {lock}; its last reply: {r}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn the_bridge_judges_the_twins_lock_on_its_own_clock() {
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("hwskew");
    let keys = Keys::new(&unit).expect("unit");
    let telemetry = free_udp();
    let _b = laser_bridge(port, &unit, &["--udp-json", &telemetry.to_string()]);
    aim_until_answered(&s, &keys).await;
    let ann = json!({"name": "Ann", "id": "zenoh:ann", "from": "bus"});
    let mallory = r#"{"x_cm": 11.0, "by": {"name": "Mallory", "id": "zenoh:mallory"}}"#;
    let locked = |r: &Value| r["kind"] == "locked";
    // Ann's lock as a twin whose clock is 3 minutes behind publishes it:
    // its expiry, on this machine's clock, passed a minute ago.
    let behind = unix_now() - 180.0;
    let skewed = json!({"unit": unit, "holder": ann, "since_unix_s": behind - 5.0,
        "expires_unix_s": behind + 115.0, "remaining_s": 115.0, "idle_timeout_s": 120.0});
    let r = until_lock_seen(&s, &keys, &skewed, &keys.hw_cmd_aim(), mallory, locked).await;
    assert_eq!(r["holder"]["name"], "Ann", "{r}");
    // Ann's account passes; her id copied into `by` does not.
    let own = format!("{}/by/ann", keys.hw_cmd_aim());
    let r = ask(&s, &own, r#"{"x_cm": 12.0}"#).await.expect("a reply");
    assert_eq!(r["ok"], true, "{r}");
    let copied = json!({"x_cm": 12.0, "by": ann}).to_string();
    let r = ask(&s, &keys.hw_cmd_aim(), &copied).await.expect("a reply");
    assert_eq!(r["kind"], "locked", "{r}");

    // Free again: Mallory passes.
    let free = json!({"unit": unit, "holder": null, "idle_timeout_s": 120.0});
    until_lock_seen(&s, &keys, &free, &keys.hw_cmd_aim(), mallory, |r| {
        r["ok"] == true
    })
    .await;
    // A twin that says no time left: skewed or not, it lasts that long
    // from now, on the bridge's clock.
    let older = json!({"unit": unit, "holder": ann, "since_unix_s": behind - 5.0,
        "expires_unix_s": behind + 115.0, "idle_timeout_s": 120.0});
    until_lock_seen(&s, &keys, &older, &keys.hw_cmd_aim(), mallory, locked).await;
    // A lock with no time left has lapsed, whatever the twin's clock.
    let lapsed = json!({"unit": unit, "holder": ann, "since_unix_s": unix_now() - 130.0,
        "expires_unix_s": unix_now() + 3600.0, "remaining_s": 0.0, "idle_timeout_s": 120.0});
    until_lock_seen(&s, &keys, &lapsed, &keys.hw_cmd_aim(), mallory, |r| {
        r["ok"] == true
    })
    .await;
    s.close().await.expect("close");
}
