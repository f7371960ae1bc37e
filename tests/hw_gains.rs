//! Gains to the real controller through `laser bridge`, with the emulator
//! as the controller: forwarded over UDP and the bus and echoed, refused
//! with a reason and never forwarded, limited in rate, and rolled back when
//! the response the watch sees goes bad.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use laser_bus::Keys;
use serde_json::{Value, json};

use crate::bus::{
    BridgeProcess as Proc, Json, TIMEOUT, collect, free_port, hub, laser_bridge, unique_unit,
};

fn free_udp() -> String {
    let s = UdpSocket::bind("127.0.0.1:0").expect("udp");
    s.local_addr().expect("addr").to_string()
}

/// An emulated controller taking gains on `udp` too, without drops, with
/// `extra` flags.
fn emulator(port: u16, unit: &str, udp: &str, extra: &[&str]) -> Proc {
    let mut args = vec![
        "--emulate",
        "--inertia-scale",
        "1",
        "--drop",
        "0",
        "--wait-s",
        "1",
        "--gains-udp",
        udp,
    ];
    args.extend(extra);
    laser_bridge(port, unit, &args)
}

/// The one reply to a get on `key` (`None`: nobody answered).
async fn ask(s: &zenoh::Session, key: &str, payload: Option<&str>) -> Option<Value> {
    let mut get = s.get(key).timeout(TIMEOUT);
    if let Some(p) = payload {
        get = get.payload(p.to_owned());
    }
    let replies = get.await.expect("get");
    let r = replies.recv_async().await.ok()?;
    let sample = r.result().expect("a reply, not an error");
    let text = sample.payload().try_to_string().expect("UTF-8");
    Some(serde_json::from_str(&text).expect("JSON reply"))
}

/// A gains request through the bridge.
async fn gains(s: &zenoh::Session, keys: &Keys, request: &str) -> Value {
    ask(s, &keys.hw_cmd_gains(), Some(request))
        .await
        .unwrap_or_else(|| panic!("no reply to {request}"))
}

/// Waits until the bridge answers (an empty aim request is refused and
/// forwards nothing) and the emulator's telemetry flows; then holds the
/// emulated gimbal at the centre (it would step by itself).
async fn ready(s: &zenoh::Session, keys: &Keys) {
    let deadline = Instant::now() + TIMEOUT;
    loop {
        if let Some(v) = ask(s, &keys.hw_cmd_aim(), None).await {
            assert_eq!(v["ok"], false, "{v}");
            break;
        }
        assert!(Instant::now() < deadline, "the bridge never answered");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let amp = Json::new(s, &keys.hw_amp(twin::Axis::Yaw)).await;
    amp.next().await;
    drop(amp);
    let aim = ask(
        s,
        &keys.hw_cmd_aim(),
        Some(r#"{"x_cm": 15.15, "y_cm": 15.15}"#),
    )
    .await
    .expect("aim reply");
    assert_eq!(aim["ok"], true, "{aim}");
}

const PAPER: [f64; 4] = [0.0375, 0.139, 0.0016, 343.64];

fn gains_of(v: &Value) -> [f64; 4] {
    ["kp", "ki", "kd", "n"].map(|k| v[k].as_f64().unwrap_or(f64::NAN))
}

#[tokio::test(flavor = "multi_thread")]
async fn the_emulator_takes_gains_over_udp_and_the_bus_and_echoes_those_in_force() {
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("emugains");
    let keys = Keys::new(&unit).expect("unit");
    let udp = free_udp();
    let echoes = Json::new(&s, &keys.hw_gains()).await;
    let amp = Json::new(&s, &keys.hw_amp(twin::Axis::Yaw)).await;
    let _e = emulator(port, &unit, &udp, &["--duration", "30"]);
    amp.next().await;
    drop(amp);
    // Over the bus.
    let g1 = json!({"kp": 0.03, "ki": 0.1, "kd": 0.001, "n": 300.0});
    let cmd = json!({"seq": 1, "axis": "yaw", "gains": g1}).to_string();
    let deadline = Instant::now() + TIMEOUT;
    let echo = loop {
        s.put(keys.hw_controller_gains(), cmd.clone())
            .await
            .expect("put");
        let got =
            tokio::time::timeout(Duration::from_millis(500), echoes.until(|v| v["seq"] == 1)).await;
        if let Ok(v) = got {
            break v;
        }
        assert!(Instant::now() < deadline, "no echo of the bus command");
    };
    assert_eq!(echo["yaw"], g1, "{echo}");
    assert_eq!(gains_of(&echo["pitch"]), PAPER, "{echo}");
    assert!(echo["t_s"].as_f64().is_some_and(|t| t >= 1000.0), "{echo}");
    // Over UDP: the echo comes back to the sender.
    let sock = UdpSocket::bind("127.0.0.1:0").expect("udp");
    sock.set_read_timeout(Some(TIMEOUT)).expect("timeout");
    let g2 = json!({"kp": 0.02, "ki": 0.05, "kd": 0.0012, "n": 250.0});
    let dgram = json!({"type": "gains", "seq": 2, "axis": "pitch", "gains": g2}).to_string();
    sock.send_to(dgram.as_bytes(), &udp).expect("send");
    let mut buf = [0u8; 4096];
    let (n, _) = sock.recv_from(&mut buf).expect("an echo datagram");
    let reply: Value = serde_json::from_slice(&buf[..n]).expect("JSON echo");
    assert_eq!(reply["seq"], 2, "{reply}");
    assert_eq!(reply["pitch"], g2, "{reply}");
    assert_eq!(reply["yaw"], g1, "the bus's gains stay in force: {reply}");
    let on_bus = echoes.until(|v| v["seq"] == 2).await;
    assert_eq!(on_bus, reply);
    // Gains a controller must refuse are not applied: the echo says so.
    let bad = json!({"type": "gains", "seq": 3, "axis": "pitch", "gains": {"kp": -1.0, "ki": 0.0, "kd": 0.0, "n": 1.0}});
    sock.send_to(bad.to_string().as_bytes(), &udp)
        .expect("send");
    let (n, _) = sock.recv_from(&mut buf).expect("an echo datagram");
    let kept: Value = serde_json::from_slice(&buf[..n]).expect("JSON echo");
    assert_eq!(kept["pitch"], g2, "{kept}");
    // The response follows the gains in force: at rest the yaw command is
    // the loop's answer to the camera's noise, mostly through kd N (0.3
    // V/rad with these gains); a bare integrator of 0.001 barely moves.
    let before = yaw_command_rms(&s, &keys).await;
    let quiet = json!({"kp": 0.0, "ki": 0.001, "kd": 0.0, "n": 1.0});
    let cmd = json!({"seq": 4, "axis": "yaw", "gains": quiet}).to_string();
    s.put(keys.hw_controller_gains(), cmd).await.expect("put");
    let echo = echoes.until(|v| v["seq"] == 4).await;
    assert_eq!(echo["yaw"], quiet, "{echo}");
    let after = yaw_command_rms(&s, &keys).await;
    assert!(
        after < before / 10.0,
        "yaw command RMS {before} V -> {after} V"
    );
    s.close().await.expect("close");
}

/// RMS of the yaw amplifier's command over 300 samples (0.3 s), V.
async fn yaw_command_rms(s: &zenoh::Session, keys: &Keys) -> f64 {
    let amp = Json::new(s, &keys.hw_amp(twin::Axis::Yaw)).await;
    let mut sum = 0.0;
    for _ in 0..300 {
        let v = amp.next().await["v_cmd"].as_f64().expect("v_cmd");
        sum += v * v;
    }
    (sum / 300.0).sqrt()
}

#[tokio::test(flavor = "multi_thread")]
async fn gains_through_the_bridge_are_echoed_applied_and_kept_after_the_window() {
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("hwgains");
    let keys = Keys::new(&unit).expect("unit");
    let udp = free_udp();
    let events = Json::new(&s, &keys.hw_events()).await;
    let _e = emulator(port, &unit, &udp, &["--duration", "60"]);
    let _b = laser_bridge(
        port,
        &unit,
        &[
            "--udp-out",
            &udp,
            "--watch-s",
            "1",
            "--ack-timeout-s",
            "10",
            "--camera-not-in-loop",
        ],
    );
    ready(&s, &keys).await;
    let changes = Json::new(&s, &keys.hw_changes()).await;
    let r = gains(
        &s,
        &keys,
        r#"{"axis": "yaw", "kp": 0.045, "by": {"name": "Ann", "id": "ann", "from": "ssh 10.0.0.5:51234"}}"#,
    )
    .await;
    assert_eq!(r["ok"], true, "{r}");
    assert_eq!(r["axis"], "yaw");
    // The change is on hw/changes, which every account reads, without
    // where Ann came from.
    let change = changes.next().await;
    assert_eq!(change["command"], "hw gains", "{change}");
    assert_eq!(change["by"]["name"], "Ann", "{change}");
    let from = change["by"]["from"].as_str().unwrap_or_default();
    assert!(
        from.ends_with("ssh") && !from.contains("10.0.0.5"),
        "{change}"
    );
    assert_eq!(
        gains_of(&r["applied"]["yaw"]),
        [0.045, PAPER[1], PAPER[2], PAPER[3]],
        "{r}"
    );
    assert_eq!(gains_of(&r["applied"]["pitch"]), PAPER, "{r}");
    assert!(r["acked_in_ms"].as_f64().is_some_and(|ms| ms >= 0.0), "{r}");
    assert_eq!(r["watch_s"], 1.0);
    // A healthy response for a second of the hardware's time: kept.
    let ev = events.next().await;
    assert_eq!(ev["kind"], "kept", "{ev}");
    assert!(ev["trip"].is_null(), "{ev}");
    let watched = ev["t_s"].as_f64().expect("t_s") - ev["watched_from_t_s"].as_f64().expect("from");
    assert!((1.0..1.1).contains(&watched), "{ev}");
    assert_eq!(ev["after"], r["applied"], "{ev}");
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn bad_and_unsafe_requests_are_refused_with_a_reason_and_nothing_is_forwarded() {
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("hwbad");
    let keys = Keys::new(&unit).expect("unit");
    let udp = free_udp();
    let _e = emulator(port, &unit, &udp, &["--duration", "60"]);
    let _b = laser_bridge(port, &unit, &["--udp-out", &udp, "--camera-not-in-loop"]);
    ready(&s, &keys).await;
    let (stop_fwd, forwarded) = collect(Json::new(&s, &keys.hw_controller_gains()).await);
    let (stop_echo, echoed) = collect(Json::new(&s, &keys.hw_gains()).await);
    let cases = [
        (r#"{"axis": "yaw", "kp": 0.04"#, "invalid request: EOF"),
        (r#"{"axis": "yaw", "kq": 0.04}"#, "unknown field `kq`"),
        (r#"{"axis": "roll", "kp": 0.04}"#, "unknown variant `roll`"),
        (r#"{"axis": "yaw", "kp": NaN}"#, "invalid request"),
        (r#"{"axis": "yaw", "kp": 1e999}"#, "invalid request"),
        (
            r#"{"axis": "yaw", "kp": -0.01}"#,
            "kp = -0.01: must not be negative",
        ),
        ("", "empty payload"),
    ];
    for (request, reason) in cases {
        let r = gains(&s, &keys, request).await;
        assert_eq!(r["ok"], false, "{request}: {r}");
        let error = r["error"].as_str().expect("error");
        assert!(error.contains(reason), "{request}: {error}");
        assert!(r.get("violations").is_none(), "{r}");
        if error.starts_with("kp = ") {
            assert_eq!(
                (&r["kind"], &r["field"]),
                (&json!("invalid_value"), &json!("kp"))
            );
        } else {
            assert_eq!(r["kind"], "bad_request", "{r}");
        }
    }
    // Ten times the gain: the guard refuses, with its rules.
    let r = gains(&s, &keys, r#"{"axis": "pitch", "kp": 0.375, "kd": 0.016}"#).await;
    assert_eq!(r["ok"], false, "{r}");
    let error = r["error"].as_str().expect("error");
    assert!(error.starts_with("guard: "), "{error}");
    assert_eq!(r["kind"], "guard", "{r}");
    let rules: Vec<&str> = r["violations"]
        .as_array()
        .expect("violations")
        .iter()
        .filter_map(|v| v["rule"].as_str())
        .collect();
    assert!(rules.contains(&"max_ratio"), "{r}");
    for v in r["violations"].as_array().expect("violations") {
        assert!(
            error.contains(v["message"].as_str().expect("message")),
            "{r}"
        );
    }
    // Off-screen aim points are refused too.
    let a = ask(&s, &keys.hw_cmd_aim(), Some(r#"{"x_cm": 40}"#))
        .await
        .expect("aim reply");
    assert_eq!(a["ok"], false, "{a}");
    assert!(
        a["error"].as_str().is_some_and(|e| e.contains("x_cm = 40")),
        "{a}"
    );
    assert_eq!(
        (&a["kind"], &a["field"]),
        (&json!("invalid_value"), &json!("x_cm"))
    );
    // Nothing went to the controller, and its gains stayed.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let _ = (stop_fwd.send(()), stop_echo.send(()));
    let forwarded = forwarded.await.expect("collector");
    let echoed = echoed.await.expect("collector");
    assert!(forwarded.is_empty(), "{forwarded:?}");
    assert!(echoed.is_empty(), "{echoed:?}");
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_flood_of_gain_requests_is_limited_by_the_rate_rule() {
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("hwflood");
    let keys = Keys::new(&unit).expect("unit");
    let udp = free_udp();
    let _e = emulator(port, &unit, &udp, &["--duration", "60"]);
    // The emulated controller closes its loop on a sensor of its own, not
    // on the 30 fps camera whose latency the bridge measures.
    let _b = laser_bridge(
        port,
        &unit,
        &[
            "--udp-out",
            &udp,
            "--ack-timeout-s",
            "10",
            "--camera-not-in-loop",
        ],
    );
    ready(&s, &keys).await;
    let forwarded = Json::new(&s, &keys.hw_controller_gains()).await;
    let (stop_fwd, forwarded) = collect(forwarded);
    let begun = Instant::now();
    // Each accepted request's window on the test's clock: the bridge
    // admitted it between its get and its reply.
    let (mut accepted, mut limited, mut last_ok) = (Vec::new(), 0u32, None);
    for k in 0..12 {
        let kp = 0.036 + 0.0005 * f64::from(k);
        let sent = Instant::now();
        let r = gains(&s, &keys, &format!(r#"{{"axis": "yaw", "kp": {kp}}}"#)).await;
        if r["ok"] == true {
            accepted.push((sent, Instant::now()));
            last_ok = Some(kp);
        } else {
            assert_eq!(r["violations"][0]["rule"], "max_changes_per_s", "{r}");
            assert!(
                r["error"]
                    .as_str()
                    .is_some_and(|e| e.starts_with("guard: ")),
                "{r}"
            );
            limited += 1;
        }
    }
    let elapsed = begun.elapsed();
    // Never three admitted within a second, however fast or slowly the
    // requests went.
    for w in accepted.windows(3) {
        assert!(
            w[2].1 - w[0].0 >= Duration::from_secs(1),
            "three changes within a second: {accepted:?}"
        );
    }
    assert!(!accepted.is_empty());
    if elapsed < Duration::from_secs(1) {
        assert_eq!(accepted.len(), 2, "12 requests in {elapsed:?}");
        assert_eq!(limited, 10);
    }
    let ok = accepted.len() as u32;
    // Exactly the accepted ones were forwarded (once each, on the bus).
    tokio::time::sleep(Duration::from_millis(500)).await;
    let _ = stop_fwd.send(());
    let forwarded = forwarded.await.expect("collector");
    assert_eq!(forwarded.len() as u32, ok, "{forwarded:?}");
    let last = forwarded.last().expect("one forwarded");
    assert_eq!(last["gains"]["kp"].as_f64(), last_ok, "{last}");
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn guard_passing_gains_that_destabilize_a_slower_loop_are_rolled_back_in_the_window() {
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("hwtrip");
    let keys = Keys::new(&unit).expect("unit");
    let udp = free_udp();
    let events = Json::new(&s, &keys.hw_events()).await;
    let echoes = Json::new(&s, &keys.hw_gains()).await;
    // A dashboard watches too.
    let (dashboard, mut dash_events) = crate::tui_bus::start(&s, &keys, 8192).await;
    let mut app = tui::app::App::new(&unit, 5.0);
    // 9 ms more loop delay than the paper's model has: its tuned gains keep
    // 11.4 ms in hand, these 6.3 ms (`laser analyze --kp 0.05 --kd 0.0025`).
    let _e = emulator(port, &unit, &udp, &["--duration", "60", "--delay-ms", "9"]);
    // The emulated controller closes its loop on a sensor of its own, not
    // on the 30 fps camera whose latency the bridge measures.
    let _b = laser_bridge(
        port,
        &unit,
        &[
            "--udp-out",
            &udp,
            "--ack-timeout-s",
            "10",
            "--camera-not-in-loop",
        ],
    );
    ready(&s, &keys).await;
    let r = gains(&s, &keys, r#"{"axis": "yaw", "kp": 0.05, "kd": 0.0025}"#).await;
    assert_eq!(r["ok"], true, "the guard passes them on paper: {r}");
    assert_eq!(r["delay_ms"], 0.0, "{r}");
    let ev = events.next().await;
    assert_eq!(ev["kind"], "rolled_back", "{ev}");
    let trip = &ev["trip"];
    assert!(
        ["rms_growth", "limit_cycle", "dot_lost", "amp_limit"]
            .contains(&trip["rule"].as_str().unwrap_or_default()),
        "{ev}"
    );
    assert!(
        trip["message"].as_str().is_some_and(|m| !m.is_empty()),
        "{ev}"
    );
    // Within the 3 s window, on the hardware's clock.
    let after_s = ev["t_s"].as_f64().expect("t_s") - ev["watched_from_t_s"].as_f64().expect("from");
    assert!((0.0..=3.0).contains(&after_s), "{ev}");
    assert_eq!(ev["before"]["yaw"]["kp"], 0.05, "{ev}");
    assert_eq!(gains_of(&ev["after"]["yaw"]), PAPER, "{ev}");
    assert!(
        ev["unix_time_s"].as_f64().is_some_and(|t| t > 1.7e9),
        "{ev}"
    );
    // The controller took the last good gains back.
    let back = echoes
        .until(|v| v["yaw"]["kp"].as_f64() == Some(PAPER[0]) && v["seq"].as_u64() > Some(1))
        .await;
    assert_eq!(gains_of(&back["yaw"]), PAPER, "{back}");
    // The dashboard says so at once, and shows the gains sent back.
    crate::tui_bus::until(&mut app, &mut dash_events, "the dashboard's notice", |a| {
        matches!(&a.status, Some(tui::editor::Note::Refused(m)) if m.starts_with("HARDWARE ROLLED BACK"))
    })
    .await;
    let shown = app.hw_gains.expect("the hardware's gains").yaw;
    assert_eq!([shown.kp, shown.ki, shown.kd, shown.n], PAPER);
    drop(dashboard);
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn the_cameras_latency_measured_by_the_bridge_enters_the_guards_delay() {
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("hwlat");
    let keys = Keys::new(&unit).expect("unit");
    let udp = free_udp();
    // The emulated camera reports each frame one frame (33 ms) late; the
    // parameter file says no delay at all.
    let _e = emulator(port, &unit, &udp, &["--duration", "60"]);
    let _b = laser_bridge(port, &unit, &["--udp-out", &udp, "--ack-timeout-s", "10"]);
    ready(&s, &keys).await;
    let camera = Json::new(&s, &keys.hw_camera()).await;
    for _ in 0..12 {
        camera.next().await;
    }
    drop(camera);
    // A small step of the paper's gains, safe without delay (11.4 ms in
    // hand), is refused: with the camera's 33 ms the loop is unstable.
    let r = gains(&s, &keys, r#"{"axis": "yaw", "kp": 0.038}"#).await;
    assert_eq!(r["ok"], false, "{r}");
    let error = r["error"].as_str().expect("error");
    assert!(error.starts_with("guard: unstable with 3"), "{error}");
    let delay: f64 = error
        .trim_start_matches("guard: unstable with ")
        .split(' ')
        .next()
        .and_then(|d| d.parse().ok())
        .expect("the delay in the message");
    assert!((25.0..45.0).contains(&delay), "{error}");
    s.close().await.expect("close");
}
