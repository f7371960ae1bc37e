//! A twin of this unit: an emulated gimbal with a plant of its own
//! (`--plant`), an excitation from the twin, a real recording of both;
//! `laser identify` gives back the gimbal's plant and camera latency, and
//! `laser frf` measures the twin's loop and the gimbal's.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use laser_bus::Keys;
use serde_json::Value;
use twin::Axis;
use twin::ident::{AmpSeries, CameraSeries};

use crate::bus::{Json, TIMEOUT, free_port, hub, laser_bridge, unique_unit};
use crate::support::{Killed, laser, laser_json, scratch, wait_exit};

/// The gimbal on the bench: every plant parameter off the paper's, and a
/// camera 5 ms late.
const HW: [(&str, &str); 9] = [
    ("amp_gain = 3.1", "amp_gain = 3.6"),
    ("amp_tau_s = 0.05", "amp_tau_s = 0.04"),
    ("ra_ohm = 1.3", "ra_ohm = 1.6"),
    ("la_h = 1.4e-3", "la_h = 1.1e-3"),
    ("j_kg_m2 = 1.1e-5", "j_kg_m2 = 1.5e-5"),
    ("kb_v_s_per_rad = 0.0678", "kb_v_s_per_rad = 0.061"),
    ("kt_nm_per_a = 0.0678", "kt_nm_per_a = 0.061"),
    ("b_nm_s_per_rad = 0.0016", "b_nm_s_per_rad = 0.0021"),
    ("# camera_latency_ms = 33.3", "camera_latency_ms = 5.0"),
];

fn process(args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_laser"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("laser starts")
}

async fn ask(s: &zenoh::Session, key: &str, payload: &str) -> Value {
    let replies = s
        .get(key)
        .payload(payload.to_owned())
        .timeout(TIMEOUT)
        .await
        .expect("get");
    let r = replies.recv_async().await.expect("a reply");
    let text = r
        .result()
        .expect("not an error")
        .payload()
        .try_to_string()
        .expect("UTF-8")
        .into_owned();
    serde_json::from_str(&text).expect("JSON")
}

/// A recording in `dir` of a twin and the emulated gimbal of [`HW`]
/// (seeing through `camera`: `model` or `render`), the twin exciting
/// the yaw aim point from 2 to 20 Hz, then (with `steps`) two 1 cm steps
/// of it: the file and the gimbal's parameters.
async fn record_excited(
    dir: &Path,
    camera: &str,
    steps: bool,
    max_lag_s: &str,
) -> (String, twin::Config) {
    let paper = std::fs::read_to_string(crate::support::repo_root().join("config/paper.toml"))
        .expect("paper.toml");
    let hw_text = HW.iter().fold(paper, |t, (a, b)| t.replace(a, b));
    let hw_file = dir.join("hw.toml");
    std::fs::write(&hw_file, &hw_text).expect("write hw.toml");
    let hw = twin::Config::from_toml(&hw_text, "hw.toml").expect("a valid plant file");
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("ident");
    let keys = Keys::new(&unit).expect("unit");
    let hub_ep = format!("tcp/127.0.0.1:{port}");
    let bus = [
        "--unit",
        &unit,
        "-e",
        &hub_ep,
        "-l",
        "tcp/127.0.0.1:0",
        "--no-multicast-scouting",
    ];
    let mut twin_args = vec!["twin"];
    twin_args.extend(bus);
    let twin = Killed(process(&twin_args));
    // The recorder asks the twin for its info when it starts.
    crate::bus::wait_alive(&s, &keys).await;
    let hw_path = hw_file.to_string_lossy().into_owned();
    let _emu = laser_bridge(
        port,
        &unit,
        &[
            "--emulate",
            "--plant",
            &hw_path,
            "--drop",
            "0",
            "--wait-s",
            "1",
            "--camera",
            camera,
            "--max-lag-s",
            max_lag_s,
        ],
    );
    let file = dir.join("excited.mcap");
    let file_s = file.to_string_lossy().into_owned();
    let mut rec_args = vec!["record", "-o", &file_s];
    rec_args.extend(bus);
    let mut rec = Killed(process(&rec_args));

    // The gimbal's telemetry flows and the recorder is there.
    let amp = Json::new(&s, &keys.hw_amp(Axis::Yaw)).await;
    amp.next().await;
    let deadline = Instant::now() + TIMEOUT;
    loop {
        let replies = s
            .liveliness()
            .get(format!("{}/alive/recorder/**", keys.prefix()))
            .await
            .expect("liveliness");
        if replies.recv_async().await.is_ok() {
            break;
        }
        assert!(Instant::now() < deadline, "the recorder did not come alive");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    drop(amp);

    let described = Json::new(&s, &keys.excite()).await;
    let started = ask(
        &s,
        &keys.cmd(laser_bus::Command::Excite),
        r#"{"axis": "yaw", "band_hz": [2, 20], "amplitude_cm": 1, "periods": 8}"#,
    )
    .await;
    assert_eq!(started["ok"], true, "{started}");
    let seq = started["excite"]["seq"].clone();
    let ended = described
        .until(|m| m["seq"] == seq && m["active"] == false)
        .await;
    assert_eq!(ended["ended_by"], "finished", "{ended}");
    // Two steps of the aim point, for `laser validate`, once the gimbal
    // has come to rest.
    if steps {
        tokio::time::sleep(Duration::from_millis(1000)).await;
        for step in [1.0, -1.0] {
            let r = ask(
                &s,
                &keys.cmd(laser_bus::Command::Step),
                &format!(r#"{{"axis": "yaw", "step_cm": {step}}}"#),
            )
            .await;
            assert_eq!(r["ok"], true, "{r}");
            tokio::time::sleep(Duration::from_millis(1500)).await;
        }
    }
    let pid = rec.0.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .expect("kill")
            .success()
    );
    wait_exit(&mut rec.0, "laser record");
    drop(twin);
    (file_s, hw)
}

#[tokio::test(flavor = "multi_thread")]
async fn an_excited_recording_gives_back_the_gimbals_plant_and_both_loops() {
    let dir = scratch("identify");
    // The emulator on the wall clock (its steps are compared with the
    // twin's, stamped on theirs).
    let (file_s, hw) = record_excited(&dir, "model", true, "0.1").await;

    // The plant: the emulator's amplifier telemetry is exact, so every
    // parameter comes back; the camera's latency within a millisecond.
    // Started from the paper's plant on a 1 kHz twin.
    let start = dir.join("start.toml");
    let start_text =
        twin::params::PAPER_TOML.replace("profile = \"paper\"", "profile = \"dspace\"");
    assert!(start_text.contains("profile = \"dspace\""));
    std::fs::write(&start, start_text).expect("write start.toml");
    let fitted = dir.join("fitted.toml");
    let found = laser_json(&[
        "identify",
        &file_s,
        "--axis",
        "yaw",
        "--json",
        "--config",
        &start.to_string_lossy(),
        "-o",
        &fitted.to_string_lossy(),
    ]);
    let truth = hw.yaw.plant;
    for (key, value) in [
        ("amp_gain", truth.amp_gain),
        ("amp_tau_s", truth.amp_tau_s),
        ("ra_ohm", truth.ra_ohm),
        ("la_h", truth.la_h),
        ("j_kg_m2", truth.j_kg_m2),
        ("b_nm_s_per_rad", truth.b_nm_s_per_rad),
        ("kt_nm_per_a", truth.kt_nm_per_a),
        ("kb_v_s_per_rad", truth.kb_v_s_per_rad),
    ] {
        let e = &found["params"][key];
        let got = e["value"].as_f64().expect("a value");
        assert!(
            (got / value - 1.0).abs() < 0.01,
            "{key}: {got} for {value}: {found}"
        );
        assert_eq!(e["identifiable"], true, "{key}: {e}");
    }
    let latency = found["camera_latency_ms"]["value"]
        .as_f64()
        .expect("latency");
    // The emulator stamps frames when taken and sends them 5 ms later:
    // that part is seen in what arrives with them (the amplifier samples
    // sent just before), whatever the recorder's load; the samples go out
    // each millisecond.
    assert!(
        (3.5..=6.5).contains(&latency),
        "camera latency {latency} ms for 5"
    );
    assert!(
        found["fit_pct"]["omega_rad_s"].as_f64().expect("fit") < 1.0,
        "{found}"
    );
    // The fitted file is a parameter file the others take.
    let text = std::fs::read_to_string(&fitted).expect("fitted file");
    assert!(text.starts_with("# identified: yaw from"), "{text}");
    let analyzed = laser_json(&["analyze", "--config", &fitted.to_string_lossy(), "--json"]);
    assert!(analyzed.is_object(), "{analyzed}");
    let again = twin::Config::from_toml(&text, "fitted").expect("reads back");
    assert!((again.yaw.plant.j_kg_m2 / truth.j_kg_m2 - 1.0).abs() < 0.01);
    // With the fit's standard deviations: what `--uncertainty` samples
    // (Kt, tied to Kb, follows it).
    let std = again.yaw.plant_std.expect("[yaw.plant_std]");
    let j_std = std.j_kg_m2.expect("J's std");
    assert!(j_std > 0.0 && j_std < 0.01 * truth.j_kg_m2, "{std:?}");
    assert_eq!(std.kt_nm_per_a, None, "{std:?}");
    assert!(std.kb_v_s_per_rad.is_some(), "{std:?}");
    assert!(again.sim.camera_latency_std_ms.is_some_and(|s| s > 0.0));
    // And their correlations, as the fit found them (of keys with a std).
    let fit_corr = found["correlations"].as_object().expect("correlations");
    let corr = again.yaw.plant_corr.expect("[yaw.plant_corr]");
    assert!(!corr.pairs().is_empty(), "{text}");
    for (key, rho) in corr.pairs() {
        let (a, b) = key.split_once(',').expect("a pair");
        let found_rho = fit_corr
            .get(&key)
            .or_else(|| fit_corr.get(&format!("{b},{a}")))
            .and_then(Value::as_f64)
            .unwrap_or_else(|| panic!("{key} not in {fit_corr:?}"));
        assert!(
            (rho - found_rho).abs() <= 1e-4,
            "{key}: {rho} for {found_rho}"
        );
        assert!(!key.contains("kt_nm_per_a"), "{key}");
    }
    let spread = laser_json(&[
        "analyze",
        "--config",
        &fitted.to_string_lossy(),
        "--uncertainty",
        "--samples",
        "50",
        "--json",
    ]);
    assert_eq!(spread["uncertainty"]["samples"], 50, "{spread}");
    assert_eq!(
        again.pitch.plant,
        twin::Config::from_toml(twin::params::PAPER_TOML, "p")
            .expect("paper")
            .pitch
            .plant
    );

    // The twin's loop, measured from its states, is the model's.
    let twin_frf = laser_json(&["frf", &file_s, "--json"]);
    let model_pm = twin_frf["model"]["phase_margin_deg"]
        .as_f64()
        .expect("model PM");
    let pm = twin_frf["measured"]["phase_margin_deg"]
        .as_f64()
        .expect("measured PM");
    assert!(
        (pm - model_pm).abs() < 2.0,
        "twin PM {pm} against the model's {model_pm}"
    );
    // The gimbal's loop (its measured plant with the twin's controller)
    // is the loop of its own plant, not the paper's: with the camera's
    // latency in it, and the telemetry's 1 kHz sampling (half a period of
    // hold).
    let hw_frf = laser_json(&[
        "frf",
        &file_s,
        "--json",
        "--source",
        "hw",
        "--delay-ms",
        "5",
    ]);
    let hw_pm = hw_frf["measured"]["phase_margin_deg"]
        .as_f64()
        .expect("hw PM");
    let gains = twin::Gains::PAPER_TUNED;
    let (_, own) = twin::model::loop_margins(&truth, &gains, 5.5).expect("margins");
    let own_pm = own.phase_margin_deg.expect("a PM");
    // (An emulator whose host falls behind holds its gimbal and skips
    // ahead: those periods are left out, and what it followed of the aim
    // point is then a little less periodic.)
    assert!(
        (hw_pm - own_pm).abs() < 5.0,
        "gimbal PM {hw_pm} against its plant's {own_pm}"
    );
    assert!(
        (hw_pm - model_pm).abs() > 5.0,
        "the gimbal differs from the paper: {hw_pm} {model_pm}"
    );

    // The fitted model has the gimbal's underdamped loop (PM about 18 deg
    // with the camera's latency), which the paper's twin does not. (What
    // the camera's 30 fps frames see of a 27 ms peak, and so the NRMSE at
    // them, depends on where the frames fall.)
    let v = laser_json(&[
        "validate",
        &file_s,
        "--json",
        "--config",
        &fitted.to_string_lossy(),
    ]);
    let tests = v["tests"].as_array().expect("tests");
    let yaw: Vec<&Value> = tests.iter().filter(|t| t["axis"] == "yaw").collect();
    assert_eq!(yaw.len(), 2, "the two steps, not the excitation: {v}");
    for t in yaw {
        let os = |k: &str| t[k]["overshoot_pct"].as_f64().unwrap_or(f64::NAN);
        assert!(os("model") > 50.0 && os("twin") < 15.0, "{t}");
        assert!(
            t["model_nrmse_pct"].as_f64().is_some_and(f64::is_finite),
            "{t}"
        );
    }

    // The report of the session holds the same numbers: the steps beside
    // the fitted model as validate gives them, both loops as frf, the
    // identification as identify (from the paper's plant).
    let fitted_s = fitted.to_string_lossy().into_owned();
    let report = laser_json(&["report", &file_s, "--config", &fitted_s, "--json"]);
    let u = &report["reports"][0];
    assert_eq!(u["steps"], v);
    assert_eq!(u["frf"]["yaw"], twin_frf);
    assert_eq!(
        u["frf_hw"]["yaw"],
        laser_json(&["frf", &file_s, "--json", "--source", "hw"])
    );
    assert_eq!(
        u["identify"]["yaw"],
        laser_json(&["identify", &file_s, "--axis", "yaw", "--json"])
    );
    assert!(
        u["fitted"]["identified"]
            .as_str()
            .is_some_and(|l| l.starts_with("# identified: yaw from")),
        "{}",
        u["fitted"]
    );
    let page = dir.join("excited.html");
    let page_s = page.to_string_lossy().into_owned();
    let out = laser(&["report", &file_s, "--config", &fitted_s, "-o", &page_s]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let html = std::fs::read_to_string(&page).expect("the page");
    assert!(
        html.contains("fitted model") && html.contains("loop of") && html.contains("PM "),
        "the steps with the fitted model, the measured loop and its margins"
    );
    crate::report_cli::browser_opens(&page, &dir.join("excited.png"));

    // What the user reads.
    let out = laser(&["identify", &file_s]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("camera latency") && text.contains("kt_nm_per_a"),
        "{text}"
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn through_the_virtual_webcam_the_gimbals_plant_and_its_cameras_latency_come_back() {
    // The gimbal's camera renders each frame from its dot (perspective,
    // lens, noise, blur over half a frame, JPEG) and finds the dot by blob
    // analysis: positions with real detection noise.
    let dir = scratch("identify-render");
    // Its clock may run up to 5 s late on a busy host rather than skip:
    // the telemetry stays whole on its own clock, whatever the load.
    let (file, hw) = record_excited(&dir, "render", false, "5").await;
    let found = laser_json(&["identify", &file, "--axis", "yaw", "--json"]);
    // The amplifiers' telemetry is exact: the plant comes back.
    let truth = hw.yaw.plant;
    for (key, value) in [
        ("j_kg_m2", truth.j_kg_m2),
        ("b_nm_s_per_rad", truth.b_nm_s_per_rad),
        ("kt_nm_per_a", truth.kt_nm_per_a),
    ] {
        let got = found["params"][key]["value"].as_f64().expect("a value");
        assert!(
            (got / value - 1.0).abs() < 0.01,
            "{key}: {got} for {value}: {found}"
        );
    }
    let latency = &found["camera_latency_ms"];
    assert_eq!(latency["measured"], true, "{found}");
    let ms = latency["value"].as_f64().expect("a latency");
    // What the camera's positions lag by: the frame is sent 5 ms after
    // its stamp, and exposed over the half frame period before it (the
    // smear's middle is a quarter period, 8.3 ms, before the stamp):
    // within one frame of that, and inside the exposure.
    let period_ms = 1000.0 / found["camera"]["rate_hz"].as_f64().expect("rate");
    assert!((period_ms - 33.3).abs() < 0.5, "{found}");
    let rendered = 5.0 + period_ms / 4.0;
    assert!((ms - rendered).abs() < period_ms, "{ms} ms for {rendered}");
    assert!(
        (5.0..=5.0 + period_ms / 2.0).contains(&ms),
        "{ms} ms: not inside the exposure: {found}"
    );
    // Frames with real detection noise, most of them used (not those
    // that start a stretch of telemetry: an emulator whose host falls
    // behind skips ahead, and starts one).
    let camera = &found["camera"];
    let (used, frames) = (
        camera["used"].as_u64().expect("used"),
        camera["frames"].as_u64().expect("frames"),
    );
    assert!(frames >= 60 && used * 2 >= frames, "{camera}");
    let residual = camera["residual_px"].as_f64().expect("residual");
    assert!(residual > 0.0 && residual < 3.0, "{camera}");
    assert_eq!(found["trusted"], true, "{found}");
}

/// A recording of `amp` and `camera` as another lab's tool writes it
/// (`tests/python/write_foreign_mcap.py`: topics `/rig/hw/..`, unit
/// `rig`), 50 s after its clock's start, with the frames stamped
/// `camera_shift_s` after they were taken and received when stamped;
/// its path.
fn foreign_recording(
    dir: &Path,
    name: &str,
    amp: &AmpSeries,
    camera: &CameraSeries,
    camera_shift_s: f64,
) -> String {
    let mut lines = String::new();
    for k in 0..amp.t_s.len() {
        lines.push_str(
            &serde_json::json!({"topic": "hw/amp/yaw", "t_s": 50.0 + amp.t_s[k], "v_cmd": amp.v_cmd[k],
                "v_out": amp.v_out[k], "current_a": amp.current_a[k], "omega_rad_s": amp.omega_rad_s[k]})
            .to_string(),
        );
        lines.push('\n');
    }
    for (frame, (t, px)) in camera.t_s.iter().zip(&camera.px).enumerate() {
        lines.push_str(
            &serde_json::json!({"topic": "hw/camera", "t_s": 50.0 + t + camera_shift_s, "frame": frame,
                "x_px": px, "y_px": 240.0, "found": true})
            .to_string(),
        );
        lines.push('\n');
    }
    let jsonl = dir.join(format!("{name}.jsonl"));
    std::fs::write(&jsonl, lines).expect("write");
    let file = dir.join(format!("{name}.mcap"));
    let out = Command::new(crate::support::python())
        .arg(crate::support::repo_root().join("tests/python/write_foreign_mcap.py"))
        .args([&jsonl, &file])
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    file.to_string_lossy().into_owned()
}

/// Another lab's recording: written by Python's `mcap` with its own topic
/// names, no schemas, a camera that stamps frames when they arrive
/// (12 ms after capture).
#[test]
fn a_recording_from_another_tool_with_its_own_topics_is_identified() {
    let dir = scratch("identify-foreign");
    let mut config = twin::Config::from_toml(twin::params::PAPER_TOML, "paper").expect("paper");
    config.sim.profile = twin::sim::Profile::Dspace;
    let p = &mut config.yaw.plant;
    p.amp_gain *= 0.8;
    p.j_kg_m2 *= 1.4;
    p.b_nm_s_per_rad *= 1.2;
    p.la_h *= 0.7;
    let truth = config.yaw.plant;
    let (amp, camera) =
        twin::ident::synthetic::closed_loop_yaw(&config, 6.0, 5).expect("telemetry");
    let file_s = foreign_recording(&dir, "foreign", &amp, &camera, 0.012);
    let found = laser_json(&["identify", &file_s, "--unit", "rig", "--json"]);
    assert_eq!(found["unit"], "rig", "{found}");
    for (key, value) in [
        ("amp_gain", truth.amp_gain),
        ("j_kg_m2", truth.j_kg_m2),
        ("b_nm_s_per_rad", truth.b_nm_s_per_rad),
        ("la_h", truth.la_h),
    ] {
        let got = found["params"][key]["value"].as_f64().expect("a value");
        assert!((got / value - 1.0).abs() < 0.01, "{key}: {got} for {value}");
    }
    let latency = found["camera_latency_ms"]["value"]
        .as_f64()
        .expect("latency");
    assert!(
        (latency - 12.0).abs() < 1.0,
        "stamped on arrival 12 ms late: {latency}"
    );
    // Without --unit it is the only unit; a unit it does not hold is named.
    let out = laser(&["identify", &file_s, "--unit", "other"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("`rig`"), "{err}");
}

/// The twin's closed loop of a plant off the paper's (1 kHz controller),
/// with `coulomb_nm` of friction and the amplifier limit `limit_v`, and
/// noise on the speed (0.5 %), the current (1 %), the voltage (0.5 %)
/// and the frames (0.3 px).
fn bench_loop(coulomb_nm: f64, limit_v: Option<f64>) -> (AmpSeries, CameraSeries) {
    let mut config = twin::Config::from_toml(twin::params::PAPER_TOML, "paper").expect("paper");
    config.sim.profile = twin::sim::Profile::Dspace;
    let p = &mut config.yaw.plant;
    p.j_kg_m2 *= 1.3;
    p.ra_ohm *= 0.8;
    p.amp_limit_v = limit_v;
    let (mut amp, mut camera) =
        twin::ident::synthetic::closed_loop_yaw_with_friction(&config, 5.0, 9, coulomb_nm)
            .expect("telemetry");
    let mut noise = twin::rng::Noise::new(17);
    let mut add = |values: &mut Vec<f64>, fraction: f64| {
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        for v in values.iter_mut() {
            *v += fraction * sd * noise.gaussian();
        }
    };
    add(&mut amp.omega_rad_s, 0.005);
    add(&mut amp.current_a, 0.01);
    add(&mut amp.v_out, 0.005);
    for p in &mut camera.px {
        *p += 0.3 * noise.gaussian();
    }
    (amp, camera)
}

/// The body of a written parameter file: its lines without the comment
/// head.
fn body(text: &str) -> Vec<&str> {
    text.lines().filter(|l| !l.starts_with('#')).collect()
}

#[test]
fn a_latency_the_report_calls_not_measured_is_never_written() {
    let dir = scratch("identify-latency");
    let (amp, camera) = bench_loop(0.0, None);
    // Frames stamped on arrival 300 ms after capture, beyond the default
    // search of 200 ms.
    let late = foreign_recording(&dir, "late", &amp, &camera, 0.3);
    let fitted = dir.join("late.toml");
    let found = laser_json(&["identify", &late, "--json", "-o", &fitted.to_string_lossy()]);
    assert_eq!(found["trusted"], true, "{found}");
    assert_eq!(found["camera_latency_ms"]["measured"], false, "{found}");
    let text = std::fs::read_to_string(&fitted).expect("fitted file");
    assert!(
        !body(&text)
            .iter()
            .any(|l| l.starts_with("camera_latency_ms")),
        "{text}"
    );
    assert!(text.contains("not measured"), "{text}");
    // The frames' rate and quantisation are written all the same.
    let config = twin::Config::from_toml(&text, "fitted").expect("reads back");
    let rate = config.sim.camera_rate_hz.expect("camera_rate_hz");
    assert!((rate - 30.0).abs() < 0.3, "{rate}");
    assert_eq!(config.sim.quantize, Some(false));

    // A wider search measures it, and it is written.
    let wide = dir.join("wide.toml");
    let found = laser_json(&[
        "identify",
        &late,
        "--json",
        "--max-latency-ms",
        "400",
        "-o",
        &wide.to_string_lossy(),
    ]);
    let latency = &found["camera_latency_ms"];
    assert_eq!(latency["measured"], true, "{found}");
    let value = latency["value"].as_f64().expect("a latency");
    assert!((value - 300.0).abs() < 1.0, "{found}");
    let config = twin::Config::from_toml(&std::fs::read_to_string(&wide).expect("wide"), "wide")
        .expect("reads back");
    let written = config.sim.camera_latency_ms.expect("camera_latency_ms");
    assert!((written - value).abs() < 0.01, "{written} for {value}");

    // A camera clock 20 ms ahead: said, and not written as 0.
    let ahead = foreign_recording(&dir, "ahead", &amp, &camera, -0.02);
    let ahead_toml = dir.join("ahead.toml");
    let found = laser_json(&[
        "identify",
        &ahead,
        "--json",
        "-o",
        &ahead_toml.to_string_lossy(),
    ]);
    let latency = &found["camera_latency_ms"];
    assert_eq!(latency["measured"], false, "{found}");
    assert!(
        latency["note"]
            .as_str()
            .is_some_and(|n| n.contains("ahead")),
        "{found}"
    );
    let text = std::fs::read_to_string(&ahead_toml).expect("fitted file");
    assert!(
        !body(&text)
            .iter()
            .any(|l| l.starts_with("camera_latency_ms")),
        "{text}"
    );
}

#[test]
fn unusable_frames_warn_and_the_plant_is_identified_from_the_amplifier() {
    let dir = scratch("identify-no-camera");
    let (amp, camera) = bench_loop(0.0, None);
    // Frames on a clock of their own, 1.7e9 s away.
    let other = foreign_recording(&dir, "other-clock", &amp, &camera, 1.7e9);
    let found = laser_json(&["identify", &other, "--json"]);
    assert!(found["camera_latency_ms"].is_null(), "{found}");
    let warnings = found["warnings"].to_string();
    assert!(warnings.contains("not measured"), "{warnings}");
    let j = found["params"]["j_kg_m2"]["value"].as_f64().expect("J");
    let truth = twin::params::PlantParams::PAPER.j_kg_m2 * 1.3;
    assert!((j / truth - 1.0).abs() < 0.01, "{j} for {truth}");

    // --no-camera leaves the frames out and the start file's camera in.
    let fitted = dir.join("fitted.toml");
    let found = laser_json(&[
        "identify",
        &other,
        "--json",
        "--no-camera",
        "-o",
        &fitted.to_string_lossy(),
    ]);
    assert!(found["camera"].is_null(), "{found}");
    assert_eq!(found["warnings"], serde_json::json!([]), "{found}");
    let config = twin::Config::from_toml(&std::fs::read_to_string(&fitted).expect("fitted"), "f")
        .expect("reads back");
    assert_eq!(config.sim.camera_rate_hz, None);
    assert_eq!(config.sim.camera_latency_ms, None);
}

#[test]
fn a_flagged_fit_is_not_written_unless_forced_and_a_clip_names_its_limit() {
    let dir = scratch("identify-flagged");
    // The amplifier clips at 1 mV; the start file (the paper's) knows no
    // limit.
    let (amp, camera) = bench_loop(0.0, Some(1e-3));
    let clipped = foreign_recording(&dir, "clipped", &amp, &camera, 0.0);
    let fitted = dir.join("clipped.toml");
    let out = laser(&["identify", &clipped, "-o", &fitted.to_string_lossy()]);
    assert!(!out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stdout.contains("FLAGGED: v_out is clipped"), "{stdout}");
    assert!(
        stderr.contains("not written")
            && stderr.contains("amp_limit_v = 1.0")
            && stderr.contains("--force"),
        "{stderr}"
    );
    assert!(!fitted.exists());
    // --force writes it, with the flags in its head.
    let out = laser(&[
        "identify",
        &clipped,
        "--force",
        "-o",
        &fitted.to_string_lossy(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&fitted).expect("fitted file");
    assert!(
        text.contains("# FLAGGED (written with --force): v_out is clipped"),
        "{text}"
    );
    // With the proposed limit in the start file, the fit is trusted.
    let start = dir.join("limited.toml");
    let limited =
        twin::params::PAPER_TOML.replacen("[yaw.plant]", "[yaw.plant]\namp_limit_v = 1.0e-3", 1);
    assert!(limited.contains("amp_limit_v = 1.0e-3"));
    std::fs::write(&start, limited).expect("start file");
    let found = laser_json(&[
        "identify",
        &clipped,
        "--json",
        "--config",
        &start.to_string_lossy(),
    ]);
    assert_eq!(found["trusted"], true, "{found}");

    // Coulomb friction, which the model lacks: flagged, not written.
    let (amp, camera) = bench_loop(5e-6, None);
    let rubbing = foreign_recording(&dir, "friction", &amp, &camera, 0.0);
    let fitted = dir.join("friction.toml");
    let out = laser(&["identify", &rubbing, "-o", &fitted.to_string_lossy()]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("model does not explain"), "{stderr}");
    assert!(!fitted.exists());
}
