//! `laser foxglove` with Foxglove's own client library for its protocol
//! (`@foxglove/ws-protocol`, run with Node: tests/node/foxglove_client.mjs):
//! the subprotocol it negotiates, the state at the twin's rate as valid
//! JSON with its schema, the gains as parameters, a set applied and
//! attributed (seen by a second client and on the bus), an unsafe one
//! refused by the guard with its reason and the value unchanged, bad names
//! and types answered. Skipped, saying why, without Node or the library
//! (tests/setup.sh installs it).

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;

use crate::bus::{Json, TwinProcess, connect, get_one};
use crate::support::{Killed, repo_root, scratch};

/// The Node client's folder, when its library is installed; else the
/// test is skipped, saying why.
fn client_dir() -> Option<std::path::PathBuf> {
    let dir = repo_root().join("tests/node");
    let installed = dir.join("node_modules/@foxglove/ws-protocol").is_dir();
    let node = Command::new("node").arg("--version").output().is_ok();
    if !(installed && node) {
        eprintln!(
            "skipped: no Node, or no @foxglove/ws-protocol in tests/node (tests/setup.sh installs it)"
        );
    }
    (installed && node).then_some(dir)
}

/// `tests/node/SCRIPT` with `args`, which must succeed within `limit`:
/// the JSON object it prints.
async fn node_script(
    dir: &std::path::Path,
    script: &str,
    args: Vec<String>,
    limit_s: u64,
) -> Value {
    let (dir, script) = (dir.to_owned(), script.to_owned());
    let out = tokio::task::spawn_blocking(move || {
        crate::support::output_within(
            Command::new("node")
                .arg(dir.join(&script))
                .args(args)
                .current_dir(&dir),
            &script,
            Duration::from_secs(limit_s),
        )
    })
    .await
    .expect("the client");
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the client's JSON")
}

/// `laser foxglove` on `twin`'s unit, on a free port: the process and
/// the URL its first line gives (beside the link that opens it in
/// Foxglove).
async fn foxglove_process(twin: &TwinProcess, unit: &str) -> (Killed, String) {
    foxglove_with(&twin.endpoint, &["--unit", unit]).await
}

/// `laser foxglove` joining `endpoint` with `extra` flags, on a free port:
/// the process and its URL.
async fn foxglove_with(endpoint: &str, extra: &[&str]) -> (Killed, String) {
    let mut fox = Killed(
        Command::new(env!("CARGO_BIN_EXE_laser"))
            .args([
                "foxglove",
                "-e",
                endpoint,
                "--no-multicast-scouting",
                "--ws",
                "127.0.0.1:0",
            ])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("laser foxglove starts"),
    );
    // Its first line: the URL, and the link that opens it in Foxglove.
    let stdout = fox.0.stdout.take().expect("stdout");
    let line = tokio::task::spawn_blocking(move || {
        let mut line = String::new();
        BufReader::new(stdout).read_line(&mut line).map(|_| line)
    })
    .await
    .expect("read")
    .expect("a line");
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("ws://127.0.0.1:"))
        .unwrap_or_else(|| panic!("no URL in {line:?}"))
        .to_owned();
    assert!(line.contains("app.foxglove.dev"), "{line}");
    (fox, url)
}

#[tokio::test(flavor = "multi_thread")]
async fn foxgloves_own_client_watches_the_state_and_edits_the_gains_through_the_guard() {
    let Some(node_dir) = client_dir() else {
        return;
    };
    let dir = scratch("foxglove");
    let paper = std::fs::read_to_string(repo_root().join("config/paper.toml")).expect("paper");
    let guarded = dir.join("guarded.toml");
    std::fs::write(
        &guarded,
        paper + "\n[guard]\napplies_to = \"all\"\nmax_changes_per_s = inf\n",
    )
    .expect("write");
    let twin = TwinProcess::start("foxglove", &["--config", &guarded.to_string_lossy()]);
    let s = connect(&twin).await;
    let unit = twin.keys.unit().to_owned();
    let changes = Json::new(&s, &twin.keys.changes()).await;

    let (fox, url) = foxglove_process(&twin, &unit).await;
    let seen = node_script(
        &node_dir,
        "foxglove_client.mjs",
        vec![url, unit.clone()],
        120,
    )
    .await;

    // The SDK's subprotocol, offered beside the library's older name.
    assert_eq!(seen["protocol"], "foxglove.sdk.v1", "{seen}");
    // The state: valid JSON with its schema, at the twin's 200 Hz on its
    // own clock, stamped with the sample's own time.
    assert_eq!(seen["bad_json"], 0);
    assert_eq!(seen["state_channel"]["encoding"], "json");
    assert_eq!(seen["state_channel"]["schemaName"], "laser.TwinState");
    assert_eq!(seen["state_channel"]["schemaEncoding"], "jsonschema");
    assert_eq!(seen["state_channel"]["schemaHasProperties"], true);
    let t: Vec<f64> = seen["t_s"]
        .as_array()
        .expect("t_s")
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    assert!(t.len() >= 40, "{} states", t.len());
    let steps: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    let mut sorted = steps.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    assert!(
        (median - 0.005).abs() < 1e-6,
        "state period {median} s, not 5 ms"
    );
    let log: Vec<u64> = seen["log_ns"]
        .as_array()
        .expect("log_ns")
        .iter()
        .filter_map(|v| v.as_str()?.parse().ok())
        .collect();
    assert!(log.windows(2).all(|w| w[1] >= w[0]) && log[0] > 1_700_000_000_000_000_000);
    let topics: Vec<&str> = seen["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .filter_map(Value::as_str)
        .collect();
    assert!(
        topics.contains(&format!("/laser/{unit}/twin/state").as_str()),
        "{topics:?}"
    );

    // The unit in 3D: its frames and its scene in Foxglove's own schemas,
    // drawn while someone watches.
    let scene = &seen["scene_channels"];
    assert_eq!(
        scene[0]["topic"],
        format!("/laser/{unit}/scene/tf"),
        "{scene}"
    );
    assert_eq!(
        scene[0]["schemaName"], "foxglove.FrameTransforms",
        "{scene}"
    );
    assert_eq!(scene[1]["schemaName"], "foxglove.SceneUpdate", "{scene}");
    assert_eq!(scene[0]["encoding"], "protobuf");
    assert!(seen["tf_bytes"].as_u64() > Some(50), "{}", seen["tf_bytes"]);

    // The gains as parameters.
    let kp = format!("laser/{unit}/yaw/kp");
    assert_eq!(seen["parameters"][&kp], 0.0375, "{}", seen["parameters"]);
    assert_eq!(seen["parameters"][format!("laser/{unit}/pitch/n")], 343.64);
    let center = twin::ScreenParams::PAPER.center_cm();
    assert_eq!(seen["parameters"][format!("laser/{unit}/aim/x_cm")], center);
    // The aim point moved from Foxglove.
    assert_eq!(seen["aim"][0]["value"], 16.0, "{}", seen["aim"]);
    // Set: applied, answered, seen by the second client.
    assert_eq!(seen["set"][0]["name"], kp.as_str());
    assert_eq!(seen["set"][0]["value"], 0.04);
    assert_eq!(seen["b_saw_change"], true);
    // The unsafe one: refused by the guard, the value unchanged, the reason
    // told.
    assert_eq!(seen["unsafe"][0]["value"], 0.04, "{}", seen["unsafe"]);
    let statuses: Vec<String> = seen["statuses"]
        .as_array()
        .expect("statuses")
        .iter()
        .filter_map(|s| s["message"].as_str().map(str::to_owned))
        .collect();
    assert!(
        statuses
            .iter()
            .any(|m| m.contains("guard:") && m.contains("kp 0.04 -> 50")),
        "{statuses:?}"
    );
    assert!(
        statuses.iter().any(|m| m.contains("kq: no such parameter")),
        "{statuses:?}"
    );
    assert!(
        statuses.iter().any(|m| m.contains("must be a number")),
        "{statuses:?}"
    );

    // The twin's commands as services: the step answered as the bus
    // answers it, a request that is not JSON refused with the reason.
    let services: Vec<&str> = seen["services"]
        .as_array()
        .expect("services")
        .iter()
        .filter_map(Value::as_str)
        .collect();
    for name in ["step", "aim", "run", "excite", "tune", "lock"] {
        assert!(
            services.contains(&format!("laser/{unit}/cmd/{name}").as_str()),
            "{name}: {services:?}"
        );
    }
    assert_eq!(seen["step_reply"]["ok"], true, "{}", seen["step_reply"]);
    assert!(
        seen["step_bad"]
            .as_str()
            .is_some_and(|m| m.contains("not JSON")),
        "{}",
        seen["step_bad"]
    );

    // On the bus: the twin runs the new gain, and its change log says who.
    let info = get_one(&s, &twin.keys.info(), None).await;
    assert_eq!(info["config"]["yaw"]["gains"]["kp"], 0.04, "{info}");
    let change = changes.until(|c| c["command"] == "gains").await;
    let stepped = changes.until(|c| c["command"] == "step").await;
    assert!(
        stepped["by"]["name"]
            .as_str()
            .is_some_and(|n| n.starts_with("foxglove:")),
        "{stepped}"
    );
    let by = change["by"]["name"].as_str().unwrap_or_default();
    assert!(by.starts_with("foxglove:"), "{change}");
    assert!(
        change["what"].as_str().is_some_and(|w| w.contains("0.04")),
        "{change}"
    );

    // The states came one period apart on the twin's clock: nothing lost
    // on the way (a loaded machine may hold the twin up once or twice).
    let gaps = steps.iter().filter(|d| **d > 0.0051).count();
    assert!(gaps <= 2, "{gaps} gaps in the states: {steps:?}");
    drop(fox);
}

#[tokio::test(flavor = "multi_thread")]
async fn junk_from_a_client_and_hundreds_of_reconnects_leave_the_server_and_the_twin_running() {
    let Some(node_dir) = client_dir() else {
        return;
    };
    let twin = TwinProcess::start("foxglove-junk", &[]);
    let s = connect(&twin).await;
    let unit = twin.keys.unit().to_owned();
    let (mut fox, url) = foxglove_process(&twin, &unit).await;
    let seen = node_script(
        &node_dir,
        "foxglove_abuse.mjs",
        vec![url, unit.clone()],
        150,
    )
    .await;
    assert_eq!(seen["alive"], true, "{seen}");
    assert_eq!(seen["reconnects"], 200, "{seen}");
    // Each bad message answered with a reason, not a crash.
    let statuses = seen["statuses"].as_array().map_or(0, Vec::len);
    assert!(statuses >= 3, "{seen}");
    assert!(
        fox.0.try_wait().expect("wait").is_none(),
        "laser foxglove exited"
    );
    // The twin is untouched: alive, and its gains are the file's.
    let info = get_one(&s, &twin.keys.info(), None).await;
    assert_eq!(info["config"]["yaw"]["gains"]["kp"], 0.0375, "{info}");
}

/// The schema node of `field` under `node`: in its properties, or in one
/// of the alternatives of an optional value.
fn field<'a>(node: &'a Value, field: &str) -> Option<&'a Value> {
    if let Some(f) = node["properties"].get(field) {
        return Some(f);
    }
    ["anyOf", "oneOf", "allOf"]
        .iter()
        .filter_map(|k| node[*k].as_array())
        .flatten()
        .find_map(|alt| self::field(alt, field))
}

#[test]
fn the_shipped_layouts_name_channels_and_fields_that_exist() {
    for (file, prefix) in [("live.json", "/"), ("recording.json", "")] {
        let path = repo_root().join("config/foxglove").join(file);
        let layout: Value = serde_json::from_str(&std::fs::read_to_string(&path).expect("layout"))
            .unwrap_or_else(|e| panic!("{file}: {e}"));
        let panels = layout["configById"].as_object().expect("configById");
        // Every panel the layout places is configured, and the reverse.
        let placed = layout["layout"].to_string();
        for id in panels.keys() {
            assert!(
                placed.contains(&format!("\"{id}\"")),
                "{file}: {id} not placed"
            );
        }
        let mut paths: Vec<String> = Vec::new();
        for config in panels.values() {
            if let Some(p) = config["topicPath"].as_str() {
                paths.push(p.to_owned());
            }
            for p in config["paths"].as_array().into_iter().flatten() {
                paths.push(p["value"].as_str().expect("a path").to_owned());
            }
        }
        assert!(paths.len() >= 4, "{file}: {paths:?}");
        for p in &paths {
            let rest = p
                .strip_prefix(prefix)
                .unwrap_or_else(|| panic!("{file}: {p}"));
            let (key, fields) = rest.split_once('.').unwrap_or((rest, ""));
            let schema = laser_bus::schema::for_key(key)
                .unwrap_or_else(|| panic!("{file}: {key} is no key of the bus"));
            let mut node: Value = serde_json::from_str(&schema.json).expect("schema");
            for f in fields.split('.').filter(|f| !f.is_empty()) {
                node = field(&node, f)
                    .unwrap_or_else(|| panic!("{file}: {p}: no field {f} in {}", schema.name))
                    .clone();
            }
        }
        // The 3D panel shows the scene `laser foxglove` serves, which
        // `laser record --scene` records on the same topic (not a key of
        // the bus: with its slash in both).
        let scene = panels["3D!scene"]["topics"]
            .as_object()
            .expect("the 3D panel's topics");
        assert!(
            scene.contains_key(&recordings::scene::scene_topic("gm6")),
            "{file}"
        );
        // The camera's panel: its image with the annotations over it, on
        // the topics `laser foxglove` serves (and `--scene` records).
        let image = &panels["Image!camera"]["imageMode"];
        assert_eq!(
            image["imageTopic"],
            recordings::camera_image::image_topic("gm6"),
            "{file}"
        );
        assert_eq!(
            image["annotations"][recordings::camera_image::annotations_topic("gm6")]["visible"],
            true,
            "{file}"
        );
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn read_only_serves_every_units_channels_and_no_way_to_change_them() {
    let Some(node_dir) = client_dir() else {
        return;
    };
    // Two twins; the second joins the first's endpoint.
    let one = TwinProcess::start("foxglove-ro-a", &[]);
    let two = TwinProcess::start("foxglove-ro-b", &["-e", &one.endpoint]);
    let s = connect(&one).await;
    crate::bus::wait_alive(&s, &two.keys).await;
    let (_fox, url) = foxglove_with(&one.endpoint, &["--all-units", "--read-only"]).await;
    let topics: Vec<String> = [&one, &two]
        .iter()
        .map(|t| format!("/laser/{}/twin/state", t.keys.unit()))
        .collect();
    let mut args = vec![url];
    args.extend(topics.iter().cloned());
    let seen = node_script(&node_dir, "foxglove_look.mjs", args, 60).await;
    // Both units' states, and nothing to set or call.
    for t in &topics {
        assert!(
            seen["topics"]
                .as_array()
                .is_some_and(|a| a.iter().any(|x| x == t.as_str())),
            "{t} not advertised: {seen}"
        );
    }
    let caps = seen["capabilities"].as_array().expect("capabilities");
    assert!(
        !caps.iter().any(|c| c == "parameters" || c == "services"),
        "{seen}"
    );
    assert_eq!(seen["services"], serde_json::json!([]), "{seen}");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_client_that_stops_reading_is_dropped_and_nobody_waits_for_it() {
    let Some(node_dir) = client_dir() else {
        return;
    };
    let twin = TwinProcess::start("foxglove-stall", &["--rate-hz", "1000"]);
    let unit = twin.keys.unit().to_owned();
    let (mut fox, url) =
        foxglove_with(&twin.endpoint, &["--unit", &unit, "--backlog", "256"]).await;
    let stall_s: u32 = 20;
    // The twin's own stream, beside the three clients.
    let s = connect(&twin).await;
    let (done, on_bus) = crate::bus::collect(Json::new(&s, &twin.keys.state()).await);
    let seen = node_script(
        &node_dir,
        "foxglove_stall.mjs",
        vec![url, unit, stall_s.to_string()],
        u64::from(stall_s) + 90,
    )
    .await;
    // The stalled client: once its queue was full, the server said why
    // and closed it; what it reads after the stall ends there.
    let stalled = &seen["stalled"];
    assert_eq!(stalled["closed"], true, "{seen}");
    assert!(
        stalled["statuses"]
            .as_array()
            .is_some_and(|s| s.iter().any(|m| m
                .as_str()
                .is_some_and(|m| m.contains("message backlog on the server is full")))),
        "{seen}"
    );
    // The reader meanwhile: the twin's states kept coming, on the twin's
    // clock over the whole stall, with no hole in them, and the server's
    // clock with them.
    let reader = &seen["reader"];
    assert_eq!(reader.get("error"), None, "{seen}");
    assert_eq!(reader.get("bad_json"), None, "{seen}");
    let span = reader["t_span_s"].as_f64().expect("span");
    let states = reader["states"].as_f64().expect("states");
    assert!(span >= 0.5 * f64::from(stall_s), "{seen}");
    assert!(states >= 0.5 * span * 1000.0, "{seen}");
    assert_eq!(reader["gaps_over_half_s"], 0, "{seen}");
    assert!(reader["states_after_drop"].as_u64() > Some(0), "{seen}");
    let second = seen["second"]["states"].as_f64().expect("states");
    assert!(second >= 0.5 * span * 1000.0, "{seen}");
    assert!(reader["times"].as_u64() > Some(0), "{seen}");
    assert_eq!(reader["time_went_back"], 0, "{seen}");
    assert!(
        fox.0.try_wait().expect("status").is_none(),
        "laser foxglove exited"
    );
    // The twin's stream on the bus over the same time, with three clients
    // of `laser foxglove` (one stalled): its states one millisecond apart
    // on its own clock, as good as none lost.
    let _ = done.send(());
    let states = on_bus.await.expect("the twin's states");
    assert!(
        states.len() as f64 >= 0.5 * span * 1000.0,
        "{} states",
        states.len()
    );
    let seqs: Vec<u64> = states.iter().filter_map(|v| v["seq"].as_u64()).collect();
    let missing: u64 = seqs.windows(2).map(|w| w[1].saturating_sub(w[0] + 1)).sum();
    assert!(
        missing <= seqs.len() as u64 / 50,
        "{missing} of {} missing",
        seqs.len()
    );
    let t: Vec<f64> = states.iter().filter_map(|v| v["t_s"].as_f64()).collect();
    let mut steps: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    steps.sort_by(f64::total_cmp);
    assert!(
        (steps[steps.len() / 2] - 0.001).abs() < 1e-6,
        "period {}",
        steps[steps.len() / 2]
    );
}

/// Bytes written as hex.
fn unhex(hex: &str) -> Vec<u8> {
    (0..hex.len() / 2)
        .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).expect("hex"))
        .collect()
}

#[tokio::test(flavor = "multi_thread")]
async fn the_camera_is_an_image_with_what_the_tracker_saw_and_costs_nothing_unwatched() {
    use foxglove::Decode as _;
    use foxglove::messages::{ImageAnnotations, RawImage};
    let Some(node_dir) = client_dir() else {
        return;
    };
    let twin = TwinProcess::start("foxglove-camera", &[]);
    let s = connect(&twin).await;
    let unit = twin.keys.unit().to_owned();
    let (_fox, url) = foxglove_process(&twin, &unit).await;
    let status = Json::new(&s, &twin.keys.hw_camera_status()).await;
    let _camera = Killed(
        Command::new(env!("CARGO_BIN_EXE_laser"))
            .args(["camera", "--source", "render", "--unit", &unit, "-e"])
            .args([&twin.endpoint, "--no-multicast-scouting", "--fps", "5"])
            .arg("--preview")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("laser camera starts"),
    );
    // `laser foxglove` watches every key of the unit, but no client
    // watches the camera: the camera sends no preview.
    let st = status
        .until(|st| st["frames"].as_u64().is_some_and(|n| n >= 5))
        .await;
    assert_eq!(st["previews"], 0, "{st}");
    let st = status.next().await;
    assert_eq!(st["previews"], 0, "{st}");

    // A client watches: the preview as an image, and what the tracker
    // made of it over it, both in Foxglove's own schemas.
    let seen = node_script(
        &node_dir,
        "foxglove_camera.mjs",
        vec![url, unit.clone()],
        90,
    )
    .await;
    let topic = |t: &str| format!("/laser/{unit}/camera/{t}");
    for (t, schema) in [
        ("image", "foxglove.RawImage"),
        ("annotations", "foxglove.ImageAnnotations"),
    ] {
        let ch = &seen["channels"][topic(t)];
        assert_eq!(ch["encoding"], "protobuf", "{seen}");
        assert_eq!(ch["schemaName"], schema, "{seen}");
    }
    let hex = |t: &str| {
        unhex(
            seen["messages"][topic(t)]
                .as_str()
                .unwrap_or_else(|| panic!("no {t}: {seen}")),
        )
    };
    let image = RawImage::decode(hex("image").as_slice()).expect("a RawImage");
    assert_eq!((image.width, image.height), (160, 120), "{image:?}");
    assert_eq!((image.encoding.as_str(), image.step), ("mono8", 160));
    assert_eq!(image.data.len(), 160 * 120);
    assert_eq!(image.frame_id, format!("{unit}/camera"));
    assert!(
        image.data.iter().any(|&b| b != image.data[0]),
        "a flat picture"
    );
    let notes =
        ImageAnnotations::decode(hex("annotations").as_slice()).expect("an ImageAnnotations");
    // The calibrated screen's outline, closed, and the dot on it.
    assert_eq!(notes.points.len(), 1, "{notes:?}");
    let outline = &notes.points[0].points;
    assert_eq!(outline.len(), 49, "{notes:?}");
    let (xs, ys): (Vec<f64>, Vec<f64>) = outline.iter().map(|p| (p.x, p.y)).unzip();
    let inside = |v: f64, of: &[f64]| {
        of.iter().copied().fold(f64::INFINITY, f64::min) < v
            && v < of.iter().copied().fold(f64::NEG_INFINITY, f64::max)
    };
    let dot = notes
        .circles
        .first()
        .and_then(|c| c.position)
        .expect("the dot");
    assert!(inside(dot.x, &xs) && inside(dot.y, &ys), "{notes:?}");
    // The twin rests at the screen's centre, 240 px on each axis.
    let text = &notes.texts.first().expect("a line of text").text;
    assert!(text.contains("dot at (240.0, 240.0) px"), "{text}");

    // Nobody watches any more: the previews stop.
    crate::camera_cli::previews_stop(&status).await;
}

#[tokio::test(flavor = "multi_thread")]
async fn on_the_secured_bus_it_logs_in_as_its_own_account_and_a_guest_server_commands_nothing() {
    let Some(node_dir) = client_dir() else {
        return;
    };
    let lab = crate::secure_bus::Secured::start("foxglove");
    let unit = crate::bus::unique_unit("foxglove-secured");
    let _twin = lab.twin(&unit, "twin");
    let keys = laser_bus::Keys::new(&unit).expect("unit");
    let operator = lab.open("operator").await;
    crate::bus::wait_alive(&operator, &keys).await;
    let changes = Json::new(&operator, &keys.changes()).await;
    let login = |user: &str| {
        vec![
            "--unit".to_owned(),
            unit.clone(),
            "--user".to_owned(),
            user.to_owned(),
            "--password-file".to_owned(),
            lab.password_file(user).to_string_lossy().into_owned(),
        ]
    };
    let kp = format!("laser/{unit}/yaw/kp");

    // Logged in as `foxglove`: a set from a Foxglove client is applied,
    // and the twin knows the author from the account's own key (not a
    // claim).
    let flags = login("foxglove");
    let flags: Vec<&str> = flags.iter().map(String::as_str).collect();
    let (_fox, url) = foxglove_with(&lab.endpoint, &flags).await;
    let set = node_script(
        &node_dir,
        "foxglove_set.mjs",
        vec![url, kp.clone(), "0.041".into()],
        90,
    )
    .await;
    assert_eq!(set["before"], 0.0375, "{set}");
    assert_eq!(set["answered"], 0.041, "{set}");
    let change = changes
        .until(|c| c["what"].as_str().is_some_and(|w| w.contains("0.041")))
        .await;
    assert_eq!(change["by"]["id"], "zenoh:foxglove", "{change}");
    assert_ne!(change["by"]["claimed"], true, "{change}");
    // Which of its clients, in where it came from.
    assert_eq!(change["by"]["name"], "foxglove", "{change}");
    assert!(
        change["by"]["from"]
            .as_str()
            .is_some_and(|n| n.starts_with("foxglove client ")),
        "{change}"
    );

    // Logged in as `guest`: the channels and the parameters are read, but
    // the router lets no command through, so a set is answered with the
    // value unchanged and the reason.
    let flags = login("guest");
    let flags: Vec<&str> = flags.iter().map(String::as_str).collect();
    let (_guest, url) = foxglove_with(&lab.endpoint, &flags).await;
    let set = node_script(
        &node_dir,
        "foxglove_set.mjs",
        vec![url, kp, "0.05".into()],
        90,
    )
    .await;
    assert_eq!(set["before"], 0.041, "{set}");
    assert_eq!(set["answered"], 0.041, "{set}");
    assert!(
        set["statuses"].as_array().is_some_and(|s| s
            .iter()
            .any(|m| m.as_str().is_some_and(|m| m.contains("no twin of unit")))),
        "{set}"
    );
    let info = get_one(&operator, &keys.info(), None).await;
    assert_eq!(info["config"]["yaw"]["gains"]["kp"], 0.041, "{info}");
}

#[test]
fn bad_arguments_and_a_port_in_use_are_refused_with_the_reason() {
    for (args, why) in [
        (&["--ws", "nonsense"][..], "--ws nonsense: not ADDR:PORT"),
        (&["--ws", "127.0.0.1:99999"][..], "not ADDR:PORT"),
        (&["--backlog", "0"][..], "--backlog 0: from 1 to 65536"),
        (
            &["--backlog", "1000000"][..],
            "--backlog 1000000: from 1 to 65536",
        ),
    ] {
        let mut all = vec!["foxglove", "--no-multicast-scouting"];
        all.extend_from_slice(args);
        let out = crate::support::laser(&all);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} started");
        assert!(err.contains(why), "{args:?}: {err}");
    }
    // A port another process holds.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("a port");
    let ws = taken.local_addr().expect("its address").to_string();
    let out = crate::support::laser(&[
        "foxglove",
        "--no-multicast-scouting",
        "-l",
        "tcp/127.0.0.1:0",
        "--ws",
        &ws,
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "started on a port in use");
    assert!(err.contains("cannot start the Foxglove server"), "{err}");
}
