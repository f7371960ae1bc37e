//! `laser twin` on a real Zenoh bus: state stream, commands, analyses,
//! bad input, shutdown.

use std::time::Duration;

use laser_bus::{Command, StateMsg, TwinInfo};
use serde_json::{Value, json};
use zenoh::Wait;
use zenoh::sample::SampleKind;

use crate::bus::{Json, TIMEOUT, TwinProcess, connect, get_all, get_one};
use crate::support::{MARGIN_KEYS, laser, laser_json};

fn f(v: &Value, path: &str) -> f64 {
    v.pointer(path)
        .and_then(Value::as_f64)
        .unwrap_or_else(|| panic!("{path} is not a number in {v}"))
}

#[tokio::test(flavor = "multi_thread")]
async fn state_streams_at_its_rate_without_gaps_and_in_its_schema() {
    let twin = TwinProcess::start("stream", &["--rate-hz", "500"]);
    let s = connect(&twin).await;
    let sub = Json::new(&s, &twin.keys.state()).await;
    let mut msgs = Vec::new();
    for _ in 0..300 {
        let v = sub.next().await;
        // Every field the issue lists, with the types it says.
        let m: StateMsg = serde_json::from_value(v.clone()).expect("a StateMsg");
        for axis in ["yaw", "pitch"] {
            for key in [
                "aim_cm",
                "aim_px",
                "measured_cm",
                "measured_px",
                "error_cm",
                "error_px",
            ] {
                assert!(v[axis].get(key).is_some(), "{axis}.{key} missing");
            }
        }
        msgs.push(m);
    }
    for w in msgs.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1, "no gaps");
        // 500 Hz on the sim clock: 2 ms, 20 plant steps apart.
        assert_eq!(w[1].step, w[0].step + 20);
        assert!((w[1].t_s - w[0].t_s - 0.002).abs() < 1e-9);
    }
    // At rest, pointing at the centre.
    let last = msgs.last().expect("messages");
    assert_eq!(last.yaw.error_px, Some(0.0));
    assert!(last.pitch.on_screen);
    drop(sub);
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn gains_command_replies_with_the_analysis_and_publishes_it() {
    let twin = TwinProcess::start("gains", &[]);
    let s = connect(&twin).await;
    let published = Json::new(&s, &twin.keys.analysis(twin::Axis::Yaw)).await;
    let info_sub = Json::new(&s, &twin.keys.info()).await;

    let request = json!({"axis": "yaw", "kp": 0.0153, "ki": 0.00346, "kd": 1.1e-5, "n": 384.5});
    let reply = get_one(
        &s,
        &twin.keys.cmd(Command::Gains),
        Some(&request.to_string()),
    )
    .await;
    assert_eq!(reply["ok"], true, "{reply}");
    assert_eq!(reply["gains"]["kp"], 0.0153);

    // The same figures as `laser analyze` with those gains.
    let analyzed = laser_json(&[
        "analyze", "--json", "--kp", "0.0153", "--ki", "0.00346", "--kd", "1.1e-5", "--n", "384.5",
    ]);
    for key in MARGIN_KEYS {
        let path = format!("/closed_loop/margins/{key}");
        assert_eq!(
            reply["analysis"].pointer(&path),
            analyzed.pointer(&path),
            "{key}"
        );
    }
    assert_eq!(
        reply["analysis"]["closed_loop"]["step"],
        analyzed["closed_loop"]["step"]
    );

    // Published on the analysis key, and answered there on a get.
    let pushed = published.until(|v| v["gains"]["kp"] == 0.0153).await;
    assert_eq!(pushed["axis"], "yaw");
    let got = get_one(&s, &twin.keys.analysis(twin::Axis::Yaw), None).await;
    assert_eq!(got, reply["analysis"]);
    let both = get_all(&s, &twin.keys.analysis_all(), None).await;
    let mut axes: Vec<&str> = both
        .iter()
        .map(|(_, v)| v["axis"].as_str().unwrap_or("?"))
        .collect();
    axes.sort_unstable();
    assert_eq!(axes, ["pitch", "yaw"]);

    // The info follows, and leaves the other axis alone.
    let info = info_sub
        .until(|v| v["config"]["yaw"]["gains"]["kp"] == 0.0153)
        .await;
    let info: TwinInfo = serde_json::from_value(info).expect("a TwinInfo");
    assert_eq!(info.config.pitch.gains, twin::Gains::PAPER_TUNED);

    // Gains left out keep their value.
    let reply = get_one(
        &s,
        &twin.keys.cmd(Command::Gains),
        Some(r#"{"axis": "yaw", "kd": 2e-5}"#),
    )
    .await;
    assert_eq!(
        reply["gains"],
        json!({"kp": 0.0153, "ki": 0.00346, "kd": 2e-5, "n": 384.5})
    );
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn bad_requests_are_refused_with_a_reason_and_the_twin_runs_on() {
    let twin = TwinProcess::start("bad", &["--rate-hz", "1000"]);
    let s = connect(&twin).await;
    let sub = Json::new(&s, &twin.keys.state()).await;
    let first = sub.next().await;
    let (done, collector) = crate::bus::collect(sub);
    let cases: [(Command, &str, &str); 19] = [
        (Command::Gains, "{\"axis\": \"yaw\", \"kp\": ", "EOF"),
        (Command::Gains, "not json", "invalid request"),
        (
            Command::Gains,
            r#"{"axis": "yaw", "kq": 1}"#,
            "unknown field `kq`",
        ),
        (
            Command::Gains,
            r#"{"axis": "roll", "kp": 1}"#,
            "unknown variant `roll`",
        ),
        (
            Command::Gains,
            r#"{"axis": "yaw", "kp": NaN}"#,
            "expected value",
        ),
        (
            Command::Gains,
            r#"{"axis": "yaw", "kp": 1e999}"#,
            "out of range",
        ),
        (
            Command::Gains,
            r#"{"axis": "yaw", "kp": -0.01}"#,
            "kp = -0.01: must not be negative",
        ),
        (Command::Gains, r#"{"axis": "yaw", "n": 0}"#, "n = 0"),
        (Command::Gains, "", "empty payload"),
        (
            Command::Aim,
            r#"{"x_cm": 31}"#,
            "yaw.aim_cm = 31: must be on the screen",
        ),
        (
            Command::Aim,
            r#"{"x_cm": 16, "y_cm": -2}"#,
            "pitch.aim_cm = -2",
        ),
        (Command::Aim, "{}", "give x_cm, y_cm or both"),
        (
            Command::Step,
            r#"{"axis": "pitch", "step_cm": 20}"#,
            "must be on the screen",
        ),
        (
            Command::Run,
            r#"{"action": "stop"}"#,
            "unknown variant `stop`",
        ),
        (
            Command::Run,
            r#"{"action": "step_once", "steps": 0}"#,
            "steps = 0",
        ),
        // Bounded by what the loop does between two plant steps in 50 ms.
        (
            Command::Run,
            r#"{"action": "step_once", "steps": 10000000}"#,
            "steps = 10000000: must be 1 to 100000",
        ),
        (
            Command::Params,
            r#"{"toml": "[yaw.plant]\nra_ohm = -1"}"#,
            "cmd/params",
        ),
        (
            Command::Params,
            r#"{"toml": "", "config": null}"#,
            "missing field",
        ),
        (Command::Params, "[1, 2]", "invalid request"),
    ];
    for (command, payload, reason) in cases {
        let reply = get_one(&s, &twin.keys.cmd(command), Some(payload)).await;
        assert_eq!(reply["ok"], false, "{command} {payload}: {reply}");
        let error = reply["error"].as_str().expect("a reason");
        assert!(
            error.contains(reason),
            "{command} {payload}: `{error}` lacks `{reason}`"
        );
    }
    // Nothing changed: the aim point is still the centre (the refused aim
    // with a good x and a bad y moved neither) and the gains are the
    // paper's.
    let info: TwinInfo =
        serde_json::from_value(get_one(&s, &twin.keys.info(), None).await).expect("info");
    assert_eq!(info.config.yaw.gains, twin::Gains::PAPER_TUNED);
    tokio::time::sleep(Duration::from_millis(50)).await;
    let _ = done.send(());
    let mut seen = collector.await.expect("collector");
    seen.insert(0, first);
    let center = info.config.screen.size_cm / 2.0;
    assert!(
        seen.iter()
            .all(|v| f(v, "/yaw/aim_cm") == center && f(v, "/pitch/aim_cm") == center)
    );
    // The stream never stopped and lost nothing.
    assert!(seen.len() > 10, "{} states", seen.len());
    for w in seen.windows(2) {
        assert_eq!(
            f(&w[1], "/seq"),
            f(&w[0], "/seq") + 1.0,
            "a gap in the stream"
        );
    }
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn aim_and_step_commands_move_the_dot_there() {
    let twin = TwinProcess::start("aim", &[]);
    let s = connect(&twin).await;
    let sub = Json::new(&s, &twin.keys.state()).await;
    let reply = get_one(&s, &twin.keys.cmd(Command::Aim), Some(r#"{"x_cm": 16.0}"#)).await;
    assert_eq!(reply["ok"], true, "{reply}");
    assert_eq!(reply["aim"], json!({"x_cm": 16.0, "y_cm": 15.15}));
    let t0 = f(&reply, "/t_s");
    // The tuned loop settles in about 0.24 s (docs/paper.md): within 2 % of the
    // 0.85 cm step, half a second of sim time later.
    let settled = sub.until(|v| f(v, "/t_s") > t0 + 0.5).await;
    assert!(
        (f(&settled, "/yaw/measured_cm") - 16.0).abs() < 0.02 * 0.85,
        "{settled}"
    );
    assert!(f(&settled, "/yaw/error_px").abs() < 0.02 * 0.85 / (30.3 / 480.0));
    assert_eq!(f(&settled, "/pitch/theta_rad"), 0.0, "pitch did not move");

    let reply = get_one(
        &s,
        &twin.keys.cmd(Command::Step),
        Some(r#"{"axis": "pitch", "step_cm": -1.5}"#),
    )
    .await;
    assert_eq!(reply["aim"], json!({"x_cm": 16.0, "y_cm": 13.65}));
    let t1 = f(&reply, "/t_s");
    // Mid-step the error is large, and it overshoots (8 % for the tuned
    // gains) before settling.
    let early = sub.until(|v| f(v, "/t_s") > t1 + 0.005).await;
    assert!(f(&early, "/pitch/error_cm") < -0.5, "{early}");
    let mut lowest = f64::INFINITY;
    let done = sub
        .until(|v| {
            lowest = lowest.min(f(v, "/pitch/measured_cm"));
            f(v, "/t_s") > t1 + 0.6
        })
        .await;
    assert!(
        lowest < 13.65 - 0.05,
        "overshoot below the aim point, lowest {lowest}"
    );
    assert!((f(&done, "/pitch/measured_cm") - 13.65).abs() < 0.03);
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn run_commands_pause_single_step_resume_and_reset() {
    let twin = TwinProcess::start("run", &["--rate-hz", "100"]);
    let s = connect(&twin).await;
    let run = |payload: &'static str| {
        let s = &s;
        let key = twin.keys.cmd(Command::Run);
        async move { get_one(s, &key, Some(payload)).await }
    };
    let sub = Json::new(&s, &twin.keys.state()).await;
    get_one(&s, &twin.keys.cmd(Command::Aim), Some(r#"{"x_cm": 20}"#)).await;
    let paused = run(r#"{"action": "pause"}"#).await;
    assert_eq!(paused["mode"], "paused", "{paused}");
    let info = get_one(&s, &twin.keys.info(), None).await;
    assert_eq!(info["mode"], "paused");
    let t = f(&paused, "/t_s");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let stepped = run(r#"{"action": "step_once", "steps": 250}"#).await;
    assert_eq!(
        stepped["step"].as_u64(),
        paused["step"].as_u64().map(|k| k + 250),
        "{stepped}"
    );
    assert!(
        (f(&stepped, "/t_s") - t - 0.025).abs() < 1e-9,
        "paused: only the 250 steps"
    );
    // The state published for the single step says where it is.
    let shown = sub.until(|v| v["step"] == stepped["step"]).await;
    assert_eq!(shown["mode"], "paused");

    let resumed = run(r#"{"action": "resume"}"#).await;
    assert_eq!(resumed["mode"], "running");
    let moving = sub
        .until(|v| f(v, "/t_s") > f(&resumed, "/t_s") + 0.05)
        .await;
    assert_eq!(moving["mode"], "running");
    assert!(f(&moving, "/yaw/theta_rad") > 0.0);

    let reset = run(r#"{"action": "reset"}"#).await;
    assert!(
        f(&reset, "/t_s") >= f(&moving, "/t_s"),
        "time goes on through a reset"
    );
    let rest = sub.until(|v| f(v, "/t_s") > f(&reset, "/t_s")).await;
    assert!(
        f(&rest, "/yaw/aim_cm") - 15.15 < 1e-12 && f(&rest, "/yaw/theta_rad").abs() < 1e-6,
        "{rest}"
    );
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn params_command_loads_a_parameter_file_and_reanalyzes() {
    let twin = TwinProcess::start("params", &[]);
    let s = connect(&twin).await;
    let key = twin.keys.cmd(Command::Params);
    let current = get_one(&s, &key, None).await;
    assert_eq!(current["config"]["sim"]["profile"], "paper");
    let text = std::fs::read_to_string(crate::support::repo_root().join("config/paper.toml"))
        .expect("paper.toml")
        .replace("profile = \"paper\"", "profile = \"dspace\"");
    assert!(text.contains("dspace"), "the profile line was replaced");
    let analysis = Json::new(&s, &twin.keys.analysis(twin::Axis::Pitch)).await;
    let reply = get_one(&s, &key, Some(&json!({"toml": text}).to_string())).await;
    assert_eq!(reply["ok"], true, "{reply}");
    let info = get_one(&s, &twin.keys.info(), None).await;
    // dSPACE: a 1 kHz controller and a 10 kHz camera, each half a period.
    assert!((f(&info, "/delay_ms") - 0.55).abs() < 1e-9, "{info}");
    let pushed = analysis.until(|v| v["delay_ms"] != 0.0).await;
    assert!((f(&pushed, "/delay_ms") - 0.55).abs() < 1e-9);
    // The same parameters as JSON.
    let reply = get_one(
        &s,
        &key,
        Some(&json!({"config": reply["config"]}).to_string()),
    )
    .await;
    assert_eq!(reply["ok"], true, "{reply}");
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn sigterm_stops_the_twin_cleanly_and_its_token_goes() {
    let mut twin = TwinProcess::start("term", &[]);
    let s = connect(&twin).await;
    let alive = s
        .liveliness()
        .declare_subscriber(twin.keys.alive_twin())
        .history(true)
        .await
        .expect("liveliness subscriber");
    let first = tokio::time::timeout(TIMEOUT, alive.recv_async())
        .await
        .expect("token")
        .expect("open");
    assert_eq!(first.kind(), SampleKind::Put);
    let pid = twin.child().id().to_string();
    let killed = std::process::Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .expect("kill");
    assert!(killed.success());
    let gone = tokio::time::timeout(TIMEOUT, alive.recv_async())
        .await
        .expect("token loss")
        .expect("open");
    assert_eq!(gone.kind(), SampleKind::Delete);
    let child = twin.child();
    let status = tokio::task::block_in_place(|| child.wait()).expect("wait");
    assert!(status.success(), "exit status {status}");
    let _ = s.close().wait();
}

#[test]
fn bad_twin_flags_are_one_line_errors() {
    for (args, reason) in [
        (&["twin", "--rate-hz", "5000"][..], "--rate-hz 5000"),
        (&["twin", "--unit", "a/b"], "invalid unit name `a/b`"),
        (
            &["twin", "-e", "nonsense"],
            "invalid Zenoh setting connect/endpoints",
        ),
        (&["twin", "-m", "satellite"], "invalid value 'satellite'"),
        (&["twin", "--duration", "-1"], "--duration -1"),
        (
            &["twin", "--history", "-1"],
            "--history -1: must be 0 to 60 s",
        ),
        (&["twin", "--history", "NaN"], "--history NaN"),
        (
            &["twin", "-c", "/nonexistent/zenoh.json5"],
            "cannot read Zenoh configuration",
        ),
    ] {
        let out = laser(args);
        assert!(!out.status.success(), "{args:?} succeeded");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(reason), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
    }
}

#[test]
fn a_python_client_subscribes_and_commands_the_twin() {
    let twin = TwinProcess::start("python", &[]);
    let out = crate::support::output_within(
        std::process::Command::new(crate::support::python())
            .arg(crate::support::repo_root().join("tests/python/bus_client.py"))
            .args([&twin.endpoint, twin.keys.unit()])
            .arg(crate::support::repo_root().join("docs/schemas")),
        "the Python bus client",
        std::time::Duration::from_secs(120),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("JSON summary");
    assert_eq!(v["alive"], json!([twin.keys.alive_twin()]));
    let seq: Vec<u64> = v["seq"]
        .as_array()
        .expect("seq")
        .iter()
        .filter_map(Value::as_u64)
        .collect();
    assert_eq!(seq.len(), 50);
    assert!(seq.windows(2).all(|w| w[1] == w[0] + 1), "{seq:?}");
    assert_eq!(v["state_encoding"], "application/json");
    assert_eq!(v["last_state"]["pitch"]["on_screen"], true);
    let reply = &v["gains_reply"][0];
    assert_eq!(reply["ok"], true, "{reply}");
    assert_eq!(reply["gains"]["kp"], 0.03);
    assert_eq!(v["bad_reply"][0]["ok"], false);
    assert!(
        v["bad_reply"][0]["error"]
            .as_str()
            .is_some_and(|e| e.contains("kp = -1"))
    );
    // Each refusal says its kind, and the client acted on it: Bob waits
    // for the lock's holder, Ann fixes her value or her request.
    assert_eq!(v["bad_reply"][0]["kind"], "invalid_value");
    let refusals = &v["refusals"];
    assert_eq!(refusals[0]["kind"], "locked", "{refusals}");
    assert_eq!(refusals[0]["holder"]["id"], "python:ann", "{refusals}");
    assert!(
        refusals[0]["error"]
            .as_str()
            .is_some_and(|e| e.starts_with("locked by Ann since ")),
        "{refusals}"
    );
    assert_eq!(
        (&refusals[1]["kind"], &refusals[1]["field"]),
        (&json!("invalid_value"), &json!("kp")),
        "{refusals}"
    );
    assert_eq!(
        refusals[2]["kind"], "bad_request",
        "NaN is not JSON: {refusals}"
    );
    assert_eq!(
        v["next_steps"],
        json!(["wait for Ann", "fix kp", "fix the request"])
    );
    assert_eq!(v["bob_after_release"], "done");
    assert_eq!(
        v["analysis"][0]["gains"]["kp"], 0.03,
        "the get sees the new gains"
    );
    assert_eq!(v["analysis"][0], reply["analysis"]);
    // The excitation it started ran its 1 s on the twin's clock and
    // ended by itself.
    let started = &v["excite_reply"][0];
    assert_eq!(started["ok"], true, "{started}");
    let end = &v["excite_end"];
    assert_eq!(end["seq"], started["excite"]["seq"]);
    assert_eq!(end["ended_by"], "finished", "{end}");
    let length = end["end_s"].as_f64().expect("end") - end["start_s"].as_f64().expect("start");
    assert!(
        (length - 1.0).abs() < 1e-9,
        "one settling period and one measured at 2 Hz: {length}"
    );
    // Every payload it saw matched the published JSON Schema.
    let excite_msgs = v["validated"].as_u64().expect("count") - (50 + 1 + 1 + 3 + 1 + 1 + 1);
    assert!(excite_msgs >= 1, "its end at least: {v}");
}

#[test]
fn docs_schemas_are_the_generated_ones() {
    let dir = crate::support::scratch("schemas");
    let out = laser(&["schema", "--write", &dir.to_string_lossy()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let committed = crate::support::repo_root().join("docs/schemas");
    let mut names = Vec::new();
    for entry in std::fs::read_dir(&dir).expect("generated") {
        let name = entry.expect("entry").file_name();
        let fresh = std::fs::read_to_string(dir.join(&name)).expect("fresh");
        let kept = std::fs::read_to_string(committed.join(&name)).unwrap_or_default();
        assert!(
            fresh == kept,
            "docs/schemas/{name:?} is stale: run `laser schema --write docs/schemas`"
        );
        names.push(name);
    }
    assert_eq!(
        names.len(),
        std::fs::read_dir(&committed).expect("docs/schemas").count()
    );
    assert!(names.len() >= 13);
}

#[test]
fn a_reader_that_stops_after_one_line_ends_laser_schema_quietly() {
    use std::io::{BufRead, Read};
    use std::process::{Command, Stdio};
    // Ten times the largest schema: more than a pipe holds, so `laser` is
    // still writing when the reader goes (`laser schema .. | head -1`).
    let mut child = Command::new(env!("CARGO_BIN_EXE_laser"))
        .arg("schema")
        .args(["laser.TwinInfo"; 10])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("laser schema runs");
    let mut stderr = child.stderr.take().expect("stderr");
    let said = std::thread::spawn(move || {
        let mut text = String::new();
        let _ = stderr.read_to_string(&mut text);
        text
    });
    let mut stdout = std::io::BufReader::new(child.stdout.take().expect("stdout"));
    let mut first = String::new();
    stdout.read_line(&mut first).expect("a line");
    assert_eq!(first, "{\n");
    drop(stdout);
    let status = crate::support::wait_exit(&mut child, "laser schema");
    let said = said.join().expect("stderr read");
    assert!(!said.contains("panicked"), "{said}");
    assert!(said.is_empty(), "nothing to report: {said}");
    assert!(status.success(), "{status}: {said}");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_flood_of_requests_neither_stops_nor_gaps_the_stream() {
    let twin = TwinProcess::start("flood", &["--rate-hz", "1000"]);
    let s = connect(&twin).await;
    let sub = Json::new(&s, &twin.keys.state()).await;
    let (done, collector) = crate::bus::collect(sub);
    let key = twin.keys.cmd(Command::Gains);
    let mut asks = Vec::new();
    for i in 0..400 {
        let s = s.clone();
        let key = key.clone();
        // Half good, half bad.
        let payload = if i % 2 == 0 {
            format!(r#"{{"axis": "yaw", "kp": {}}}"#, 0.03 + 1e-5 * f64::from(i))
        } else {
            r#"{"axis": "yaw", "kp": -1}"#.to_owned()
        };
        asks.push(tokio::spawn(async move {
            get_all(&s, &key, Some(&payload)).await
        }));
    }
    let mut answered = 0;
    for a in asks {
        for (_, reply) in a.await.expect("task") {
            assert!(reply["ok"].is_boolean(), "{reply}");
            answered += 1;
        }
    }
    // Every request got an answer (accepted, refused or `busy`).
    assert_eq!(answered, 400);
    tokio::time::sleep(Duration::from_millis(100)).await;
    let _ = done.send(());
    let seen = collector.await.expect("collector");
    assert!(seen.len() > 50, "{} states", seen.len());
    for w in seen.windows(2) {
        assert_eq!(
            f(&w[1], "/seq"),
            f(&w[0], "/seq") + 1.0,
            "a gap in the stream during the flood"
        );
        assert!((f(&w[1], "/t_s") - f(&w[0], "/t_s") - 0.001).abs() < 1e-9);
    }
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn two_units_share_one_network_without_cross_talk() {
    let a = TwinProcess::start("unit-a", &["--rate-hz", "100"]);
    let b_args = ["--rate-hz", "500", "-e", a.endpoint.as_str()];
    let b = TwinProcess::start("unit-b", &b_args);
    let s = connect(&a).await;
    crate::bus::wait_alive(&s, &b.keys).await;
    let sub_a = Json::new(&s, &a.keys.state()).await;
    let sub_b = Json::new(&s, &b.keys.state()).await;
    for _ in 0..20 {
        let (va, vb) = (sub_a.next().await, sub_b.next().await);
        // 100 Hz and 500 Hz: every message of each is on its own grid.
        assert_eq!(va["step"].as_u64().map(|k| k % 100), Some(0), "{va}");
        assert_eq!(vb["step"].as_u64().map(|k| k % 20), Some(0), "{vb}");
    }
    let reply = get_one(&s, &b.keys.cmd(Command::Aim), Some(r#"{"x_cm": 10}"#)).await;
    assert_eq!(reply["ok"], true);
    let moved = sub_b.until(|v| f(v, "/yaw/aim_cm") == 10.0).await;
    assert_eq!(moved["yaw"]["aim_cm"], 10.0);
    let still = sub_a.next().await;
    assert_eq!(still["yaw"]["aim_cm"], 15.15, "unit a did not move");
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_new_plant_rate_keeps_real_time_and_time_goes_on() {
    let twin = TwinProcess::start("plant-rate", &[]);
    let s = connect(&twin).await;
    let sub = Json::new(&s, &twin.keys.state()).await;
    let text = std::fs::read_to_string(crate::support::repo_root().join("config/paper.toml"))
        .expect("paper.toml")
        .replace(
            "profile = \"paper\"",
            "profile = \"paper\"\nplant_rate_hz = 2500.0",
        );
    assert!(
        text.contains("plant_rate_hz = 2500.0"),
        "the line was added"
    );
    // A second in, so that a jump in time would show.
    let before = sub.until(|v| f(v, "/t_s") > 1.0).await;
    let reply = get_one(
        &s,
        &twin.keys.cmd(Command::Params),
        Some(&json!({"toml": text}).to_string()),
    )
    .await;
    assert_eq!(reply["ok"], true, "{reply}");
    let info: TwinInfo =
        serde_json::from_value(get_one(&s, &twin.keys.info(), None).await).expect("info");
    assert_eq!(info.timing.plant_dt_s, 4e-4);
    // 200 Hz is 12.5 plant steps at 2.5 kHz: every 13th, 192.3 Hz.
    assert!(
        (info.state_rate_hz - 2500.0 / 13.0).abs() < 1e-9,
        "{}",
        info.state_rate_hz
    );
    // The first message 13 plant steps after the one before it.
    let mut prev: Option<u64> = None;
    let first = sub
        .until(|v| {
            let k = v["step"].as_u64();
            let hit = matches!((prev, k), (Some(p), Some(k)) if k == p + 13);
            prev = k;
            hit
        })
        .await;
    // No jump in time: the new step goes on from where the old one was
    // (t_s = step x dt would have jumped by more than 3 s).
    assert!(
        f(&first, "/t_s") - f(&before, "/t_s") < 0.5,
        "t_s jumped from {} to {}",
        before["t_s"],
        first["t_s"]
    );
    let wall = std::time::Instant::now();
    let later = sub.until(|v| f(v, "/t_s") > f(&first, "/t_s") + 1.0).await;
    let wall_s = wall.elapsed().as_secs_f64();
    let sim_s = f(&later, "/t_s") - f(&first, "/t_s");
    // In real time, not 4x faster.
    assert!(
        (sim_s / wall_s - 1.0).abs() < 0.15,
        "{sim_s} s of sim time in {wall_s} s"
    );
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_diverging_twin_says_so_and_keeps_its_payloads_valid() {
    let twin = TwinProcess::start("diverge", &["--rate-hz", "1000"]);
    let s = connect(&twin).await;
    let sub = Json::new(&s, &twin.keys.state()).await;
    // Accepted by the checks and the analysis, beyond what the simulation
    // can hold in numbers.
    let reply = get_one(
        &s,
        &twin.keys.cmd(Command::Gains),
        Some(r#"{"axis": "pitch", "kp": 1e100, "ki": 0, "kd": 0}"#),
    )
    .await;
    assert_eq!(reply["ok"], true, "{reply}");
    get_one(&s, &twin.keys.cmd(Command::Aim), Some(r#"{"y_cm": 16}"#)).await;
    let diverged = sub.until(|v| v["diverged"] == true).await;
    // A typed reader reads it: every number is a number.
    let state: StateMsg = serde_json::from_value(diverged.clone()).expect("a StateMsg");
    assert!(state.is_finite(), "{diverged}");
    assert_eq!(diverged["mode"], "paused");
    let info: TwinInfo =
        serde_json::from_value(get_one(&s, &twin.keys.info(), None).await).expect("info");
    assert!(
        info.diverged && info.mode == laser_bus::Mode::Paused,
        "{info:?}"
    );
    let resume = get_one(
        &s,
        &twin.keys.cmd(Command::Run),
        Some(r#"{"action": "resume"}"#),
    )
    .await;
    assert!(
        resume["error"]
            .as_str()
            .is_some_and(|e| e.starts_with("the simulation diverged at t_s = ")),
        "{resume}"
    );
    // A reset and good gains bring it back.
    get_one(
        &s,
        &twin.keys.cmd(Command::Gains),
        Some(r#"{"axis": "pitch", "kp": 0.0375, "ki": 0.139, "kd": 0.0016}"#),
    )
    .await;
    let reset = get_one(
        &s,
        &twin.keys.cmd(Command::Run),
        Some(r#"{"action": "reset"}"#),
    )
    .await;
    assert_eq!(reset["ok"], true, "{reset}");
    let resumed = get_one(
        &s,
        &twin.keys.cmd(Command::Run),
        Some(r#"{"action": "resume"}"#),
    )
    .await;
    assert_eq!(resumed["mode"], "running", "{resumed}");
    let info: TwinInfo =
        serde_json::from_value(get_one(&s, &twin.keys.info(), None).await).expect("info");
    assert!(!info.diverged);
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn the_state_rate_in_the_info_is_the_one_sent() {
    let twin = TwinProcess::start("rate", &["--rate-hz", "300"]);
    let s = connect(&twin).await;
    let sub = Json::new(&s, &twin.keys.state()).await;
    let info: TwinInfo =
        serde_json::from_value(get_one(&s, &twin.keys.info(), None).await).expect("info");
    // 10 kHz / 300 Hz is 33.3 plant steps: every 34th, 294.1 Hz.
    assert!(
        (info.state_rate_hz - 10_000.0 / 34.0).abs() < 1e-9,
        "{}",
        info.state_rate_hz
    );
    let (a, b) = (sub.next().await, sub.next().await);
    let steps = b["step"]
        .as_u64()
        .zip(a["step"].as_u64())
        .map(|(b, a)| b - a);
    assert_eq!(steps, Some(34), "{a} {b}");
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_live_imu_on_the_bus_moves_the_twins_base() {
    let twin = TwinProcess::start("imu", &["--base", "imu", "--rate-hz", "100"]);
    let s = connect(&twin).await;
    let states = Json::new(&s, &twin.keys.state()).await;
    let first = states.next().await;
    assert!(
        first["base"].is_object(),
        "a live base from the start: {first}"
    );
    // Unreadable and non-finite samples are refused; the twin goes on.
    for bad in [
        r#"{"t_s": 1.0}"#,
        r#"{"t_s": 1.0, "p_rad_s": 0, "q_rad_s": 0, "r_rad_s": 1e999}"#,
    ] {
        s.put(twin.keys.hw_imu(), bad).await.expect("put");
    }
    // The platform turns at 0.1 rad/s about z: the state says so, and its
    // attitude grows.
    let publish = {
        let s = s.clone();
        let key = twin.keys.hw_imu();
        tokio::spawn(async move {
            for k in 0..2000u32 {
                let imu = serde_json::json!({
                    "t_s": 100.0 + f64::from(k) * 0.01,
                    "p_rad_s": 0.0, "q_rad_s": 0.0, "r_rad_s": 0.1,
                });
                if s.put(&key, imu.to_string()).await.is_err() {
                    break;
                }
                tokio::time::sleep(std::time::Duration::from_millis(10)).await;
            }
        })
    };
    let turning = states
        .until(|v| {
            v["base"]["rate_dps"][2]
                .as_f64()
                .is_some_and(|r| (r - 0.1f64.to_degrees()).abs() < 1e-9)
                && v["base"]["attitude_deg"][2]
                    .as_f64()
                    .is_some_and(|a| a > 0.5)
        })
        .await;
    assert!(turning["yaw"]["dot_cm"].is_number(), "{turning}");
    publish.abort();
    s.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_robust_guard_refuses_a_change_the_units_the_data_allows_cannot_keep() {
    // A 1 kHz controller and camera 2 ms late (3 ms of equivalent delay),
    // the latency known to 1 ms and J to 8 %; the guard covers the twin
    // and asks its rules of 95 % of 200 units.
    let dir = crate::support::scratch("robust-guard");
    let paper = std::fs::read_to_string(crate::support::repo_root().join("config/paper.toml"))
        .expect("paper");
    let text = paper
        .replace(
            "[pitch.plant]",
            "[yaw.plant_std]\nj_kg_m2 = 1.2e-6\n\n[pitch.plant]",
        )
        .replacen(
            "profile = \"paper\"",
            "profile = \"dspace\"\ncamera_rate_hz = 1000.0\ncamera_latency_ms = 2.0\n\
             camera_latency_std_ms = 1.0",
            1,
        )
        + "\n[guard]\napplies_to = \"all\"\nrobust = true\nrobust_samples = 200\n\
           max_changes_per_s = inf\n";
    let file = dir.join("robust.toml");
    std::fs::write(&file, &text).expect("write");
    let f_s = file.to_string_lossy().into_owned();
    let scaled = |k: f64| {
        json!({"axis": "yaw", "kp": 0.0375 * k, "ki": 0.139 * k, "kd": 0.0016 * k}).to_string()
    };
    // The paper's gains x0.85 keep PM 45 deg on the nominal plant (50.4)
    // but not on enough of the units.
    let nominal = laser_json(&[
        "analyze",
        "--config",
        &f_s,
        "--delay-ms",
        "3",
        "--kp",
        "0.031875",
        "--ki",
        "0.11815",
        "--kd",
        "0.00136",
        "--json",
    ]);
    let pm = f(&nominal, "/closed_loop_with_delay/margins/phase_margin_deg");
    assert!(pm > 45.0, "{pm}");
    let twin = TwinProcess::start("robust-guard", &["--config", &f_s]);
    let s = connect(&twin).await;
    let r = get_one(&s, &twin.keys.cmd(Command::Gains), Some(&scaled(0.85))).await;
    assert_eq!(r["ok"], false, "{r}");
    assert_eq!(r["kind"], "guard", "{r}");
    let error = r["error"].as_str().expect("error");
    assert!(
        error.contains("PM below 45 deg for") && error.contains("of 200 units the data allows"),
        "{error}"
    );
    assert!(
        error.contains("j_kg_m2") && error.contains("delay_ms"),
        "{error}"
    );
    // Gentler gains keep the rules for them, and are applied.
    let r = get_one(&s, &twin.keys.cmd(Command::Gains), Some(&scaled(0.6))).await;
    assert_eq!(r["ok"], true, "{r}");
}
