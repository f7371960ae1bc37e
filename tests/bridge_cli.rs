//! `laser bridge` and its emulator on a real bus: each input path, the
//! presence of a source, follow-mode residuals, bad input.

use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::time::Duration;

use laser_bus::Keys;
use serde_json::Value;

use crate::bus::{Json, TIMEOUT, free_port, hub, laser_bridge as bridge, unique_unit};
use crate::support::scratch;

/// An emulator whose plant is the twin's, without noise or drops, that
/// steps by itself after a second (waiting for no twin) and a second at
/// the centre: the bridge's subscriptions are up before the gimbal moves.
const EXACT: [&str; 9] = [
    "--emulate",
    "--inertia-scale",
    "1",
    "--noise-px",
    "0",
    "--drop",
    "0",
    "--wait-s",
    "1",
];

fn free_udp() -> String {
    let s = UdpSocket::bind("127.0.0.1:0").expect("udp");
    s.local_addr().expect("addr").to_string()
}

fn source<'a>(status: &'a Value, name: &str) -> &'a Value {
    status["sources"]
        .as_array()
        .and_then(|s| {
            s.iter()
                .find(|x| x["name"].as_str().is_some_and(|n| n.starts_with(name)))
        })
        .unwrap_or_else(|| panic!("no source {name} in {status}"))
}

/// Residuals until `n` with an omega residual once the gimbal moves (they
/// come at 200 Hz); the largest |residual| relative to the largest
/// |measured omega|.
async fn relative_residual(sub: &Json, n: usize) -> f64 {
    let (mut worst, mut scale, mut seen) = (0.0f64, 0.0f64, 0);
    while seen < n {
        let r = sub.next().await;
        if let (Some(res), Some(m)) = (
            r["yaw"]["omega_residual"].as_f64(),
            r["yaw"]["omega_measured"].as_f64(),
        ) {
            if scale == 0.0 && m == 0.0 {
                continue;
            }
            worst = worst.max(res.abs());
            scale = scale.max(m.abs());
            seen += 1;
        }
    }
    assert!(scale > 0.0, "the emulated gimbal moved");
    worst / scale
}

async fn path_reaches_the_bus(input: &[&str], to: String, republished: bool) {
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("path");
    let keys = Keys::new(&unit).expect("unit");
    let status = Json::new(&s, &keys.bridge_status()).await;
    let residual = Json::new(&s, &keys.bridge_residual()).await;
    let _b = bridge(port, &unit, input);
    // The bridge is up when it reports its status.
    status.next().await;
    let mut args = EXACT.to_vec();
    args.extend(["--to", &to, "--duration", "4"]);
    let _e = bridge(port, &unit, &args);
    // Values arrive intact: following the same plant, measured and
    // predicted speeds agree to rounding.
    let rel = relative_residual(&residual, 300).await;
    assert!(rel < 1e-9, "{to}: residual {rel} of the speed");
    drop(residual);
    // (A subscriber left unread would fill and hold up the session.)
    let amp = Json::new(&s, &keys.hw_amp(twin::Axis::Yaw)).await;
    let a = amp.next().await;
    drop(amp);
    for field in ["t_s", "v_cmd", "v_out", "current_a", "omega_rad_s"] {
        assert!(
            a[field].as_f64().is_some_and(f64::is_finite),
            "{field} in {a}"
        );
    }
    let st = status
        .until(|v| {
            v["sources"].as_array().is_some_and(|s| {
                s.iter().any(|x| {
                    x["presence"] == "live" && x["accepted"].as_u64().is_some_and(|n| n > 100)
                })
            })
        })
        .await;
    let live: Vec<&Value> = st["sources"]
        .as_array()
        .expect("sources")
        .iter()
        .filter(|x| x["presence"] == "live")
        .collect();
    assert_eq!(live.len(), 1, "{st}");
    assert!(live[0]["accepted"].as_u64().is_some_and(|n| n > 100));
    assert_eq!(
        live[0]["rejected"],
        serde_json::json!({"malformed": 0, "non_finite": 0, "out_of_order": 0, "flood": 0, "queue_full": 0})
    );
    assert_eq!(live[0]["restarts"], 0, "{st}");
    assert_eq!(
        live[0]["name"].as_str().is_some_and(|n| n != "zenoh"),
        republished,
        "{st}"
    );
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn the_emulator_reaches_the_bus_over_zenoh() {
    path_reaches_the_bus(&[], "zenoh".into(), false).await;
}

#[tokio::test(flavor = "multi_thread")]
async fn the_emulator_reaches_the_bus_over_udp_json() {
    let addr = free_udp();
    path_reaches_the_bus(&["--udp-json", &addr], format!("udp-json:{addr}"), true).await;
}

#[tokio::test(flavor = "multi_thread")]
async fn the_emulator_reaches_the_bus_over_udp_binary() {
    let addr = free_udp();
    path_reaches_the_bus(&["--udp-binary", &addr], format!("udp-binary:{addr}"), true).await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_csv_trace_is_replayed_onto_the_bus() {
    let dir = scratch("bridge-csv");
    let file = dir.join("trace.csv");
    let port = free_port();
    let unit = unique_unit("csv");
    let out = Command::new(env!("CARGO_BIN_EXE_laser"))
        .arg("bridge")
        .args(EXACT)
        .args([
            "--fast",
            "--duration",
            "4",
            "--to",
            &format!("csv:{}", file.display()),
        ])
        .args([
            "--unit",
            &unit,
            "--no-multicast-scouting",
            "-l",
            &format!("tcp/127.0.0.1:{port}"),
        ])
        .output()
        .expect("emulate to csv");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&file).expect("trace");
    let rows = text.lines().count() - 1;
    assert_eq!(rows, 4000, "a frame per millisecond");
    let hub_port = free_port();
    let s = hub(hub_port).await;
    let keys = Keys::new(&unit).expect("unit");
    let residual = Json::new(&s, &keys.bridge_residual()).await;
    let status = Json::new(&s, &keys.bridge_status()).await;
    let _b = bridge(hub_port, &unit, &["--csv", &file.to_string_lossy()]);
    let rel = relative_residual(&residual, 300).await;
    assert!(rel < 1e-9, "csv: residual {rel}");
    let st = status
        .until(|v| source(v, "csv:")["accepted"].as_u64() == Some(rows as u64))
        .await;
    assert_eq!(source(&st, "csv:")["rejected"]["malformed"], 0);
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_source_goes_absent_live_stale_live() {
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("presence");
    let keys = Keys::new(&unit).expect("unit");
    let addr = free_udp();
    let status = Json::new(&s, &keys.bridge_status()).await;
    let tokens = s
        .liveliness()
        .declare_subscriber(format!("{}/alive/bridge/**", keys.prefix()))
        .await
        .expect("tokens");
    let _b = bridge(port, &unit, &["--udp-json", &addr, "--stale-s", "0.5"]);
    let first = status.next().await;
    assert_eq!(source(&first, "udp-json")["presence"], "absent");
    let sock = UdpSocket::bind("127.0.0.1:0").expect("udp");
    let mut t = 0.0;
    let mut send = |n: usize| {
        for _ in 0..n {
            t += 0.001;
            let m = format!(
                r#"{{"type": "amp", "axis": "yaw", "t_s": {t}, "v_cmd": 0, "v_out": 0, "current_a": 0, "omega_rad_s": 0}}"#
            );
            sock.send_to(m.as_bytes(), &addr).expect("send");
        }
    };
    send(50);
    status
        .until(|v| source(v, "udp-json")["presence"] == "live")
        .await;
    let up = tokio::time::timeout(TIMEOUT, tokens.recv_async())
        .await
        .expect("token")
        .expect("open");
    assert_eq!(up.kind(), zenoh::sample::SampleKind::Put);
    assert!(
        up.key_expr().as_str().contains("udp-json"),
        "{}",
        up.key_expr()
    );
    // Silence: stale within its timeout (and the status tick).
    let stale = status
        .until(|v| source(v, "udp-json")["presence"] == "stale")
        .await;
    assert!(
        source(&stale, "udp-json")["age_s"]
            .as_f64()
            .is_some_and(|a| a > 0.5)
    );
    let down = tokio::time::timeout(TIMEOUT, tokens.recv_async())
        .await
        .expect("token")
        .expect("open");
    assert_eq!(down.kind(), zenoh::sample::SampleKind::Delete);
    send(10);
    // Back: accepted again (and live until its timeout).
    status
        .until(|v| source(v, "udp-json")["accepted"].as_u64() == Some(60))
        .await;
    let back = tokio::time::timeout(TIMEOUT, tokens.recv_async())
        .await
        .expect("token")
        .expect("open");
    assert_eq!(back.kind(), zenoh::sample::SampleKind::Put);
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn follow_residual_is_zero_for_the_same_plant_and_grows_for_another() {
    let port = free_port();
    let s = hub(port).await;
    let mut results = Vec::new();
    for scale in ["1", "1.5"] {
        let unit = unique_unit("follow");
        let keys = Keys::new(&unit).expect("unit");
        let status = Json::new(&s, &keys.bridge_status()).await;
        let residual = Json::new(&s, &keys.bridge_residual()).await;
        let _b = bridge(port, &unit, &[]);
        status.next().await;
        let _e = bridge(
            port,
            &unit,
            &[
                "--emulate",
                "--inertia-scale",
                scale,
                "--noise-px",
                "0",
                "--drop",
                "0",
                "--wait-s",
                "1",
                "--duration",
                "5",
            ],
        );
        results.push(relative_residual(&residual, 400).await);
    }
    assert!(results[0] < 1e-9, "same plant: {}", results[0]);
    assert!(results[1] > 0.02, "50 % more inertia: {}", results[1]);
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn bad_input_is_counted_per_source_and_never_passed_on() {
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("bad");
    let keys = Keys::new(&unit).expect("unit");
    let (json_addr, bin_addr) = (free_udp(), free_udp());
    let status = Json::new(&s, &keys.bridge_status()).await;
    let amp = Json::new(&s, &keys.hw_amp(twin::Axis::Yaw)).await;
    let (done, collected) = crate::bus::collect(amp);
    let _b = bridge(
        port,
        &unit,
        &[
            "--udp-json",
            &json_addr,
            "--udp-binary",
            &bin_addr,
            "--max-rate-hz",
            "200",
        ],
    );
    status.next().await;
    let sock = UdpSocket::bind("127.0.0.1:0").expect("udp");
    let good = |t: f64| {
        format!(
            r#"{{"type": "amp", "axis": "yaw", "t_s": {t}, "v_cmd": 0.5, "v_out": 0, "current_a": 0, "omega_rad_s": 1}}"#
        )
    };
    let json_bad: Vec<Vec<u8>> = vec![
        b"\x00\x01garbage".to_vec(),
        br#"{"type": "amp", "axis": "yaw"}"#.to_vec(),
        br#"{"type": "amp", "axis": "roll", "t_s": 1, "v_cmd": 0, "v_out": 0, "current_a": 0, "omega_rad_s": 0}"#.to_vec(),
        // Not found, yet with a position.
        br#"{"type": "camera", "t_s": 1, "frame": 1, "x_px": 3, "y_px": 3, "found": false}"#.to_vec(),
    ];
    for m in &json_bad {
        sock.send_to(m, &json_addr).expect("send");
    }
    sock.send_to(good(2.0).as_bytes(), &json_addr)
        .expect("send");
    sock.send_to(good(2.0).as_bytes(), &json_addr)
        .expect("send"); // repeated
    sock.send_to(good(1.5).as_bytes(), &json_addr)
        .expect("send"); // back in time (by less than a restart)
    let layout = bridge::Layout::new(&bridge::FULL_LAYOUT).expect("layout");
    let mut nan = layout.pack(1.0, [None, None], None);
    nan[4] = f64::NAN;
    sock.send_to(&bridge::decode::to_bytes(&nan), &bin_addr)
        .expect("send");
    sock.send_to(&[0u8; 12], &bin_addr).expect("send"); // wrong size
    std::thread::sleep(Duration::from_millis(300));
    // A flood: 2000 good messages at once against a limit of 200 a second.
    let flood_start = std::time::Instant::now();
    for k in 0..2000 {
        sock.send_to(good(3.0 + f64::from(k) * 1e-3).as_bytes(), &json_addr)
            .expect("send");
    }
    let st = status
        .until(|v| {
            source(v, "udp-json")["rejected"]["flood"]
                .as_u64()
                .is_some_and(|f| f > 0)
        })
        .await;
    // A status at least a second later, when the burst has been taken.
    let first = st["uptime_s"].as_f64().expect("uptime");
    let st = status
        .until(|v| v["uptime_s"].as_f64().is_some_and(|t| t > first + 1.0))
        .await;
    let j = source(&st, "udp-json");
    assert_eq!(j["rejected"]["malformed"], 4, "{j}");
    assert_eq!(j["rejected"]["out_of_order"], 2, "{j}");
    let accepted = j["accepted"].as_u64().expect("accepted");
    let flood = j["rejected"]["flood"].as_u64().expect("flood");
    // The kernel may drop part of such a burst before the bridge sees it;
    // of what arrives, all beyond the budget (a second's worth, refilled at
    // 200 a second while the burst lasts) is refused.
    let refill = (200.0 * flood_start.elapsed().as_secs_f64()).ceil() as u64;
    assert!(flood > 0 && accepted <= 1 + 200 + refill, "{j}");
    let b = source(&st, "udp-binary");
    assert_eq!(
        (
            b["rejected"]["non_finite"].as_u64(),
            b["rejected"]["malformed"].as_u64(),
            b["accepted"].as_u64()
        ),
        (Some(1), Some(1), Some(0)),
        "{b}"
    );
    assert!(j["last_error"].as_str().is_some_and(|e| !e.is_empty()));
    tokio::time::sleep(Duration::from_millis(300)).await;
    let _ = done.send(());
    let passed = collected.await.expect("collector");
    // Only accepted samples reached the bus, each once, in time order.
    assert_eq!(
        passed.len() as u64,
        accepted,
        "{} on the bus, {accepted} accepted",
        passed.len()
    );
    assert!(
        passed
            .windows(2)
            .all(|w| w[1]["t_s"].as_f64() > w[0]["t_s"].as_f64())
    );
    s.close().await.expect("close");
}

fn yaw_amp(t: f64) -> String {
    format!(
        r#"{{"type": "amp", "axis": "yaw", "t_s": {t:e}, "v_cmd": 0.001, "v_out": 0.003, "current_a": 0.0001, "omega_rad_s": 0.5}}"#
    )
}

#[tokio::test(flavor = "multi_thread")]
async fn clock_jumps_over_udp_restart_the_stream_and_the_model_without_a_stall() {
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("clock");
    let keys = Keys::new(&unit).expect("unit");
    let addr = free_udp();
    let status = Json::new(&s, &keys.bridge_status()).await;
    let residual = Json::new(&s, &keys.bridge_residual()).await;
    let _b = bridge(port, &unit, &["--udp-json", &addr, "--stale-s", "60"]);
    status.next().await;
    let sock = UdpSocket::bind("127.0.0.1:0").expect("udp");
    // 1 kHz runs, each after a jump: one sample a billion seconds ahead,
    // back to where it was (a restart), an hour's gap, back to 0 (a
    // target that restarted).
    let runs = [
        (1000.0, 100),
        (1e12, 1),
        (1000.2, 200),
        (4600.0, 200),
        (0.001, 200),
    ];
    for (t0, n) in runs {
        let sent = std::time::Instant::now();
        for k in 0..n {
            let t = t0 + f64::from(k) * 1e-3;
            sock.send_to(yaw_amp(t).as_bytes(), &addr).expect("send");
        }
        // The model follows at once: no catching up on the gap.
        let r = residual
            .until(|r| {
                r["t_s"].as_f64().is_some_and(|t| t >= t0 && t < t0 + 1.0)
                    && r["yaw"]["omega_residual"]
                        .as_f64()
                        .is_some_and(f64::is_finite)
            })
            .await;
        assert!(
            sent.elapsed() < Duration::from_secs(3),
            "run at {t0}: its residual after {:?}: {r}",
            sent.elapsed()
        );
    }
    let st = status
        .until(|v| source(v, "udp-json")["accepted"].as_u64() == Some(701))
        .await;
    let j = source(&st, "udp-json");
    assert_eq!(j["restarts"], 2, "{j}");
    assert_eq!(j["rejected"]["out_of_order"], 0, "{j}");
    assert_eq!(j["presence"], "live", "{j}");
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_csv_row_far_in_the_future_neither_stops_the_trace_nor_locks_it_out() {
    let dir = scratch("bridge-csv-far");
    let file = dir.join("trace.csv");
    let mut text = String::from("t_s,yaw.v_cmd,yaw.v_out,yaw.current_a,yaw.omega_rad_s\n");
    let row = |t: f64| format!("{t},0.001,0.003,0.0001,0.5\n");
    text.extend((1..=100).map(|k| row(f64::from(k) * 1e-3)));
    // One corrupt row (a time in ns, say): a timer of 1e20 s panicked.
    text.push_str("1e20,0,0,0,0\n");
    text.extend((101..=200).map(|k| row(f64::from(k) * 1e-3)));
    std::fs::write(&file, text).expect("trace");
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("csvfar");
    let keys = Keys::new(&unit).expect("unit");
    let status = Json::new(&s, &keys.bridge_status()).await;
    let _b = bridge(port, &unit, &["--csv", &file.to_string_lossy()]);
    let st = status
        .until(|v| source(v, "csv:")["accepted"].as_u64() == Some(201))
        .await;
    let c = source(&st, "csv:");
    assert_eq!(c["restarts"], 1, "{c}");
    assert_eq!(c["rejected"]["out_of_order"], 0, "{c}");
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn shadow_residuals_lose_their_prediction_when_the_twin_stops() {
    let port = free_port();
    let s = hub(port).await;
    let hub_endpoint = format!("tcp/127.0.0.1:{port}");
    let twin = crate::bus::TwinProcess::start("shadow", &["-e", &hub_endpoint]);
    let unit = twin.keys.unit().to_owned();
    let keys = twin.keys.clone();
    let addr = free_udp();
    let status = Json::new(&s, &keys.bridge_status()).await;
    let residual = Json::new(&s, &keys.bridge_residual()).await;
    let _b = bridge(
        port,
        &unit,
        &[
            "--compare",
            "shadow",
            "--udp-json",
            &addr,
            "--stale-s",
            "0.5",
        ],
    );
    status.next().await;
    // A gimbal at rest at the centre: 30 fps camera frames, each with an
    // amplifier sample of the same time (the clock the frames align on).
    let sender = tokio::spawn(async move {
        let sock = UdpSocket::bind("127.0.0.1:0").expect("udp");
        let begun = std::time::Instant::now();
        for frame in 1u64.. {
            let t = 100.0 + begun.elapsed().as_secs_f64();
            let cam = format!(
                r#"{{"type": "camera", "t_s": {t}, "frame": {frame}, "x_px": 240, "y_px": 240, "found": true}}"#
            );
            let _ = sock.send_to(yaw_amp(t).as_bytes(), &addr);
            let _ = sock.send_to(cam.as_bytes(), &addr);
            tokio::time::sleep(Duration::from_millis(33)).await;
        }
    });
    let predicted = |r: &Value| r["yaw"]["px_predicted"].as_f64();
    let r = residual
        .until(|r| r["mode"] == "shadow" && predicted(r).is_some())
        .await;
    assert!(predicted(&r).is_some_and(f64::is_finite), "{r}");
    drop(twin);
    // Before: compared with the twin's last dot for ever.
    residual
        .until(|r| predicted(r).is_none() && r["yaw"]["px_measured"].as_f64().is_some())
        .await;
    for _ in 0..5 {
        let r = residual.next().await;
        assert!(predicted(&r).is_none(), "the twin is gone: {r}");
        assert!(r["yaw"]["px_residual"].is_null(), "{r}");
    }
    sender.abort();
    s.close().await.expect("close");
}

#[test]
fn validate_reports_real_and_twin_step_metrics_from_a_recording() {
    let dir = scratch("validate");
    let file = dir.join("run.mcap");
    let port = free_port();
    let unit = unique_unit("validate");
    // A twin stepping both axes (the demo), recorded, with the emulated
    // gimbal following its aim point. The emulator listens first and waits
    // at the centre for the twin, which joins it; it runs until the
    // recording is done (however long the twin takes to start on a busy
    // machine), then it is stopped.
    let mut emu = Command::new(env!("CARGO_BIN_EXE_laser"))
        .args(["bridge", "--emulate", "--duration", "120", "--wait-s", "5"])
        .args(["--unit", &unit])
        .args([
            "-l",
            &format!("tcp/127.0.0.1:{port}"),
            "--no-multicast-scouting",
        ])
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("emulator");
    std::thread::sleep(Duration::from_millis(1000));
    let mut rec = crate::bus::demo_recorder_joining(&file, &unit, port);
    assert!(rec.wait().expect("record").success());
    let _ = emu.kill();
    let _ = emu.wait();
    let v = crate::support::laser_json(&["validate", "--json", &file.to_string_lossy()]);
    assert_eq!(v["unit"], unit.as_str());
    assert_eq!(v["aligned_from"], "hw/amp");
    // The emulator delivers each frame one frame (33 ms) late.
    let latency = v["camera_latency_ms"]["median"].as_f64().expect("latency");
    assert!(latency > 20.0, "{v}");
    let tests = v["tests"].as_array().expect("tests");
    // The demo: yaw +1 cm at 1 s, pitch +1 cm at 4 s, yaw kp 0.03 at 7 s,
    // yaw -1 cm at 8 s.
    let axes: Vec<&str> = tests.iter().filter_map(|t| t["axis"].as_str()).collect();
    assert_eq!(axes, ["yaw", "pitch", "yaw"], "{tests:?}");
    let steps: Vec<f64> = tests
        .iter()
        .filter_map(|t| t["step_cm"].as_f64())
        .map(|cm| (cm * 1e6).round() / 1e6)
        .collect();
    assert_eq!(steps, [1.0, 1.0, -1.0]);
    assert_eq!(tests[0]["ended_by"], "gains changed");
    assert_eq!(tests[2]["gains"]["kp"], 0.03);
    for t in tests {
        // The twin's response, on its own simulated time, is its loop's:
        // `laser analyze` with the same gains (states at 200 Hz: the 10 %
        // crossing falls inside the first 5 ms, interpolated linearly).
        let g = &t["gains"];
        let lin = crate::support::laser_json(&[
            "analyze",
            "--json",
            "--kp",
            &g["kp"].to_string(),
            "--ki",
            &g["ki"].to_string(),
            "--kd",
            &g["kd"].to_string(),
            "--n",
            &g["n"].to_string(),
        ]);
        let expected = lin["closed_loop"]["step"]["rise_time_s"]
            .as_f64()
            .expect("rise");
        let rise = t["twin"]["rise_time_s"].as_f64().expect("twin rise");
        assert!((rise - expected).abs() < 0.002, "{rise} vs {expected}: {t}");
        assert!(t["real"]["rise_time_s"].as_f64().is_some(), "{t}");
        assert!(
            t["frames"].as_u64().is_some_and(|n| n > 50),
            "30 fps over the window: {t}"
        );
        let fit = t["nrmse_pct"].as_f64().expect("fit");
        assert!(fit > 0.0 && fit < 50.0, "{t}");
    }
    let text = crate::support::laser(&["validate", &file.to_string_lossy()]);
    let text = String::from_utf8_lossy(&text.stdout);
    assert!(text.contains("3 step tests"), "{text}");
    let zero = crate::support::laser(&["validate", "--min-step-cm", "0", &file.to_string_lossy()]);
    assert!(!zero.status.success());
    assert!(String::from_utf8_lossy(&zero.stderr).contains("--min-step-cm 0: must be a positive"));
}
