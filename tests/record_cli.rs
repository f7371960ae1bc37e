//! `laser record`, `laser info` and `laser replay` against real twins on a
//! real bus, and the recordings read by Python's `mcap`.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::bus::{Json, free_port, hub, unique_unit};
use crate::support::{laser, laser_json, python, repo_root, scratch, wait_exit};

fn laser_on(port: u16, unit: &str, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_laser"));
    c.args(args)
        .args(["--unit", unit, "-e", &format!("tcp/127.0.0.1:{port}")])
        .args(["--no-multicast-scouting", "-l", "tcp/127.0.0.1:0"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

/// The recorder's last line says `R received = W written + D dropped`,
/// and R = W + D.
fn assert_adds_up(stderr: &str) {
    let sum = stderr
        .split("; ")
        .find(|p| p.contains(" received = "))
        .unwrap_or_else(|| panic!("no summary: {stderr}"));
    let numbers: Vec<u64> = sum
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .collect();
    assert!(
        numbers.len() >= 3 && numbers[0] == numbers[1] + numbers[2],
        "the summary adds up: {sum}"
    );
}

/// Waits for the recorder to finish (successfully), stops the twin, and
/// returns what the recorder said, whose summary must add up.
fn finished(rec: &mut std::process::Child, twin: &mut std::process::Child) -> String {
    let status = tokio::task::block_in_place(|| wait_exit(rec, "laser record"));
    assert!(status.success(), "record failed");
    let _ = twin.kill();
    let _ = twin.wait();
    let mut said = String::new();
    std::io::Read::read_to_string(&mut rec.stderr.take().expect("stderr"), &mut said)
        .expect("stderr");
    assert_adds_up(&said);
    said
}

fn python_reads(path: &std::path::Path) -> Value {
    let out = Command::new(python())
        .arg(repo_root().join("tests/python/mcap_check.py"))
        .arg(path)
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON")
}

#[tokio::test(flavor = "multi_thread")]
async fn record_then_replay_gives_the_same_messages_in_order_with_their_spacing() {
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("rec");
    let dir = scratch("record-replay");
    let file = dir.join("run.mcap");
    let mut twin = laser_on(port, &unit, &["twin"]).spawn().expect("twin");
    let keys = laser_bus::Keys::new(&unit).expect("unit");
    crate::bus::wait_alive(&s, &keys).await;
    let mut rec = laser_on(
        port,
        &unit,
        &["record", "-o", &file.to_string_lossy(), "--duration", "2"],
    )
    .spawn()
    .expect("record");
    // A gains change while recording is noted in the metadata.
    tokio::time::sleep(Duration::from_millis(800)).await;
    let reply = crate::bus::get_one(
        &s,
        &keys.cmd(laser_bus::Command::Gains),
        Some(r#"{"axis": "yaw", "kp": 0.03}"#),
    )
    .await;
    assert_eq!(reply["ok"], true);
    // What the recorder said, with the twin's snapshot written first.
    finished(&mut rec, &mut twin);

    let info = laser_json(&["info", "--json", &file.to_string_lossy()]);
    assert_eq!(info["complete"], true, "{info}");
    let state_key = keys.state();
    let channel = |topic: &str| {
        info["channels"]
            .as_array()
            .expect("channels")
            .iter()
            .find(|c| c["topic"] == topic)
            .cloned()
    };
    let state = channel(&state_key).expect("a state channel");
    let n = state["messages"].as_u64().expect("count");
    assert!((300..=500).contains(&n), "about 2 s at 200 Hz: {n}");
    assert_eq!(state["schema"]["name"], "laser.TwinState");
    // The twin's publisher drops a state rather than wait when the
    // network stack is congested (a loaded machine): a few may be missing,
    // never a stretch.
    let missing = state["missing_seq"].as_u64().expect("missing");
    assert!(missing <= n / 50, "{missing} states missing of {n}");
    assert!(channel(&keys.info()).is_some() && channel(&keys.analysis(twin::Axis::Yaw)).is_some());
    let names: Vec<&str> = info["metadata"]
        .as_array()
        .expect("metadata")
        .iter()
        .filter_map(|m| m["name"].as_str())
        .collect();
    assert_eq!(names.first(), Some(&"laser.session"));
    assert!(names.contains(&"laser.gains"), "{names:?}");

    // Replay under another unit; a subscriber sees what was recorded.
    let new_unit = unique_unit("replayed");
    let new_keys = laser_bus::Keys::new(&new_unit).expect("unit");
    let sub = Json::new(&s, &new_keys.state()).await;
    let mut replay = laser_on(port, &new_unit, &["replay", &file.to_string_lossy()])
        .spawn()
        .expect("replay");
    let mut got = Vec::new();
    let mut arrivals = Vec::new();
    while got.len() < n as usize {
        got.push(sub.next().await);
        arrivals.push(Instant::now());
    }
    let status = tokio::task::block_in_place(|| wait_exit(&mut replay, "laser replay"));
    assert!(status.success());
    let rec = recordings::Recording::open(&file, true).expect("open");
    let id = rec.channel_id(&state_key).expect("state");
    let recorded: Vec<&recordings::read::Message> =
        rec.messages.iter().filter(|m| m.channel == id).collect();
    for (a, b) in got.iter().zip(&recorded) {
        let b: Value = serde_json::from_slice(&b.data).expect("json");
        assert_eq!(a, &b, "same messages, same order");
    }
    // Same spacing: arrival times against recorded log times.
    let t0 = (recorded[0].log_time_ns, arrivals[0]);
    let mut worst = 0.0f64;
    for (m, at) in recorded.iter().zip(&arrivals) {
        let want = (m.log_time_ns - t0.0) as f64 * 1e-9;
        let seen = at.duration_since(t0.1).as_secs_f64();
        worst = worst.max((want - seen).abs());
    }
    assert!(worst < 0.1, "replay timing off by {worst} s");
    s.close().await.expect("close");
}

#[test]
fn a_killed_recorder_leaves_a_file_readable_up_to_the_break() {
    let port = free_port();
    let unit = unique_unit("killed");
    let dir = scratch("killed");
    let file = dir.join("killed.mcap");
    // The recorder runs its own twin (the demo) so that it needs no hub.
    let mut rec = crate::bus::demo_recorder(&file, &unit, port);
    std::thread::sleep(Duration::from_secs(3));
    rec.kill().expect("SIGKILL");
    let _ = rec.wait();
    let out = laser(&["info", &file.to_string_lossy()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("INCOMPLETE"), "{text}");
    let info = laser_json(&["info", "--json", &file.to_string_lossy()]);
    let state = info["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .find(|c| {
            c["topic"]
                .as_str()
                .is_some_and(|t| t.ends_with("/twin/state"))
        })
        .cloned()
        .expect("state channel");
    // 3 s at 200 Hz, flushed every 0.5 s: at most about a second lost.
    let n = state["messages"].as_u64().expect("count");
    assert!(n >= 350, "{n} state messages survived");
    let py = python_reads(&file);
    assert_eq!(py["complete"], false);
    let topic = format!("laser/{unit}/twin/state");
    assert_eq!(
        py["topics"][&topic]["count"].as_u64(),
        Some(n),
        "Python reads as many: {py}"
    );
}

#[test]
fn python_mcap_finds_the_schemas_and_decodes_the_payloads() {
    let file = repo_root().join("recordings/sample.mcap");
    let py = python_reads(&file);
    assert_eq!(py["complete"], true, "{py}");
    let state = &py["topics"]["laser/gm6/twin/state"];
    assert_eq!(state["schema"], "laser.TwinState");
    assert_eq!(state["schema_encoding"], "jsonschema");
    assert_eq!(state["schema_has_properties"], true);
    assert_eq!(state["encoding"], "json");
    assert!(
        state["count"].as_u64().is_some_and(|n| n >= 1900),
        "{state}"
    );
    assert_eq!(
        py["topics"]["laser/gm6/twin/info"]["schema"],
        "laser.TwinInfo"
    );
    assert!(
        py["metadata"]
            .as_array()
            .is_some_and(|m| m.iter().any(|n| n == "laser.session"))
    );
    assert_eq!(
        py["decoded"].as_u64(),
        py["topics"]
            .as_object()
            .map(|t| t.values().filter_map(|v| v["count"].as_u64()).sum())
    );
}

#[test]
fn the_sample_recording_holds_the_demo_the_bridge_and_the_emulated_gimbal() {
    let file = repo_root().join("recordings/sample.mcap");
    let rec = recordings::Recording::open(&file, true).expect("sample");
    assert!(
        (11.0..=13.5).contains(&rec.duration_s()),
        "{} s",
        rec.duration_s()
    );
    let decoded = |topic: &str| -> Vec<serde_json::Value> {
        let id = rec.channel_id(topic).unwrap_or_else(|| panic!("{topic}"));
        rec.messages
            .iter()
            .filter(|m| m.channel == id)
            .map(|m| serde_json::from_slice(&m.data).expect("JSON"))
            .collect()
    };
    let states: Vec<laser_bus::StateMsg> = decoded("laser/gm6/twin/state")
        .into_iter()
        .map(|v| serde_json::from_value(v).expect("a TwinState"))
        .collect();
    let (first, last) = (
        states.first().expect("states"),
        states.last().expect("states"),
    );
    // Yaw out and back, pitch out.
    assert!((last.yaw.aim_cm - first.yaw.aim_cm).abs() < 1e-9);
    assert!((last.pitch.aim_cm - first.pitch.aim_cm - 1.0).abs() < 1e-9);
    let kp: Vec<f64> = decoded("laser/gm6/twin/info")
        .iter()
        .filter_map(|i| i["config"]["yaw"]["gains"]["kp"].as_f64())
        .collect();
    assert_eq!(kp.first(), Some(&twin::Gains::PAPER_TUNED.kp), "{kp:?}");
    assert_eq!(kp.last(), Some(&0.03), "one gain change: {kp:?}");
    // The emulated gimbal through the bridge.
    assert!(decoded("laser/gm6/hw/amp/yaw").len() > 5000);
    assert!(decoded("laser/gm6/hw/camera").len() > 250);
    let status = decoded("laser/gm6/bridge/status");
    let udp_live = |s: &&serde_json::Value| {
        s["sources"].as_array().is_some_and(|v| {
            v.iter()
                .any(|src| src["name"] == "udp-json:127.0.0.1:19870" && src["presence"] == "live")
        })
    };
    assert!(status.iter().any(|s| udp_live(&s)), "{status:?}");
    assert!(!decoded("laser/gm6/bridge/residual").is_empty());
    assert!(rec.bytes < 4_000_000, "a few MB at most: {}", rec.bytes);
    // validate finds the three steps, in their segments.
    let v = laser_json(&["validate", "--json", &file.to_string_lossy()]);
    let ended: Vec<&str> = v["tests"]
        .as_array()
        .expect("tests")
        .iter()
        .filter_map(|t| t["ended_by"].as_str())
        .collect();
    assert_eq!(
        ended,
        ["gains changed", "end of data", "end of data"],
        "{v}"
    );
}

#[test]
fn files_that_are_not_recordings_or_are_damaged_give_clear_errors() {
    let out = laser(&["info", &repo_root().join("README.md").to_string_lossy()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("README.md: not an MCAP file"), "{err}");
    let out = laser(&["replay", "/nonexistent/x.mcap"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/x.mcap"));
    // A damaged copy of the sample: the break is reported, what precedes
    // it is counted.
    let mut bytes = std::fs::read(repo_root().join("recordings/sample.mcap")).expect("sample");
    let mid = bytes.len() / 2;
    for b in &mut bytes[mid..mid + 64] {
        *b = !*b;
    }
    let dir = scratch("damaged");
    let file = dir.join("damaged.mcap");
    std::fs::write(&file, &bytes).expect("write");
    let info = laser_json(&["info", "--json", &file.to_string_lossy()]);
    assert_eq!(info["complete"], false, "{info}");
    assert!(info["problem"].as_str().is_some_and(|p| !p.is_empty()));
    assert!(info["messages"].as_u64().is_some_and(|n| n > 0));
}

#[test]
fn sigterm_finishes_the_recording_cleanly() {
    let port = free_port();
    let unit = unique_unit("term");
    let dir = scratch("term");
    let file = dir.join("term.mcap");
    let mut rec = crate::bus::demo_recorder(&file, &unit, port);
    std::thread::sleep(Duration::from_millis(1500));
    let pid = rec.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .expect("kill")
            .success()
    );
    let status = wait_exit(&mut rec, "laser record after SIGTERM");
    assert!(status.success(), "{status}");
    let info = laser_json(&["info", "--json", &file.to_string_lossy()]);
    assert_eq!(info["complete"], true, "{info}");
    let py = python_reads(&file);
    assert_eq!(py["complete"], true);
}

#[test]
fn replay_skips_topics_that_are_not_keys_and_refuses_silly_speeds() {
    let dir = scratch("foreign_topics");
    let file = dir.join("foreign.mcap");
    let mut r =
        recordings::Recorder::create(&file, &recordings::RecordOptions::default()).expect("create");
    let unit = unique_unit("foreign");
    for k in 0..20u64 {
        for key in [format!("laser/{unit}/twin/note"), "/imu".to_owned()] {
            r.write(&recordings::Incoming {
                key,
                payload: br#"{"k": 1}"#.to_vec(),
                log_time_ns: 1_800_000_000_000_000_000 + k * 1_000_000,
                publish_time_ns: 0,
            })
            .expect("write");
        }
    }
    r.finish().expect("finish");
    let f = file.to_string_lossy();
    let out = laser(&["replay", &f, "--speed", "max", "--no-multicast-scouting"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("skipping 20 messages on `/imu`: not a Zenoh key"),
        "{err}"
    );
    assert!(err.contains("laser replay: 20 messages"), "{err}");
    for speed in ["1e-30", "0", "nan", "1e300"] {
        let out = laser(&["replay", &f, "--speed", speed]);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("a factor from"), "{speed}: {err}");
    }
}

#[test]
fn record_never_overwrites_a_file_without_force() {
    let dir = scratch("no-overwrite");
    let file = dir.join("kept.mcap");
    std::fs::write(&file, "an earlier recording").expect("write");
    let f = file.to_string_lossy();
    let bus = ["--no-multicast-scouting", "-l", "tcp/127.0.0.1:0"];
    let mut args = vec!["record", "-o", &f, "--duration", "0.3"];
    args.extend(bus);
    let out = laser(&args);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!(
            "{f} exists: not overwriting it (--force replaces it)"
        )),
        "{err}"
    );
    assert_eq!(
        std::fs::read(&file).expect("read"),
        b"an earlier recording",
        "untouched"
    );
    args.push("--force");
    let out = laser(&args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert_adds_up(&err);
    let info = laser_json(&["info", "--json", &f]);
    assert_eq!(info["complete"], true, "{info}");
}

#[test]
fn info_on_an_endless_device_stops_at_once() {
    let start = Instant::now();
    let out = laser(&["info", "/dev/zero"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/dev/zero: not an MCAP file"), "{err}");
    assert!(start.elapsed() < Duration::from_secs(5));
}

#[tokio::test(flavor = "multi_thread")]
async fn record_with_the_scene_writes_the_3d_scene_and_the_camera_images_foxglove_draws() {
    use foxglove::Decode as _;
    use foxglove::messages::{FrameTransforms, ImageAnnotations, RawImage, SceneUpdate};
    let port = free_port();
    let s = hub(port).await;
    let unit = unique_unit("scene");
    let dir = scratch("record-scene");
    let file = dir.join("scene.mcap");
    let path = file.to_string_lossy().into_owned();
    let mut twin = laser_on(port, &unit, &["twin"]).spawn().expect("twin");
    let keys = laser_bus::Keys::new(&unit).expect("unit");
    crate::bus::wait_alive(&s, &keys).await;
    // A virtual webcam on the twin, whose previews the recorder's
    // subscription asks for.
    let mut camera = laser_on(
        port,
        &unit,
        &["camera", "--source", "render", "--fps", "5", "--preview"],
    )
    .spawn()
    .expect("camera");
    let mut rec = laser_on(
        port,
        &unit,
        &["record", "-o", &path, "--duration", "3", "--scene"],
    )
    .spawn()
    .expect("record");
    // The bus's messages add up as without the scene; the scene is told
    // apart.
    let said = finished(&mut rec, &mut twin);
    assert!(
        said.contains("messages drawn for Foxglove") && said.contains("on 4 topics"),
        "{said}"
    );

    // 50 a second of the twin's clock: every 4th of its 200 Hz states.
    let r = recordings::Recording::open(&file, true).expect("open");
    let of = |topic: &str| -> Vec<&recordings::read::Message> {
        let id = r.channel_id(topic).unwrap_or_else(|| panic!("no {topic}"));
        r.messages.iter().filter(|m| m.channel == id).collect()
    };
    let (tf_topic, scene_topic) = (
        format!("/laser/{unit}/scene/tf"),
        format!("/laser/{unit}/scene"),
    );
    let states = of(&keys.state());
    let (tfs, scenes) = (of(&tf_topic), of(&scene_topic));
    let seqs: Vec<u64> = states
        .iter()
        .map(|m| {
            let v: Value = serde_json::from_slice(&m.data).expect("a state");
            v["seq"].as_u64().expect("seq")
        })
        .collect();
    let missing = seqs.windows(2).map(|w| w[1] - w[0] - 1).sum::<u64>() as usize;
    assert_eq!(tfs.len(), scenes.len());
    assert!(
        (states.len() / 4).abs_diff(scenes.len()) <= 2 + missing,
        "{} scenes for {} states",
        scenes.len(),
        states.len()
    );
    for (topic, name) in [
        (&tf_topic, "foxglove.FrameTransforms"),
        (&scene_topic, "foxglove.SceneUpdate"),
    ] {
        let ch = r
            .channels
            .values()
            .find(|c| &c.topic == topic)
            .expect("channel");
        assert_eq!(ch.message_encoding, "protobuf");
        let schema = &r.schemas[&ch.schema_id];
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            (name, "protobuf")
        );
    }
    // Each is what `laser foxglove` serves live: the frames to the laser,
    // the screen and the dot.
    let frames = FrameTransforms::decode(tfs[0].data.as_slice()).expect("frames");
    assert_eq!(frames.transforms.len(), 4);
    assert_eq!(frames.transforms[0].parent_frame_id, "world");
    assert_eq!(frames.transforms[3].child_frame_id, format!("{unit}/laser"));
    let scene = SceneUpdate::decode(scenes[0].data.as_slice()).expect("a scene");
    assert_eq!(scene.entities[0].id, format!("{unit}/screen"));
    assert_eq!(
        scene.entities[0].spheres.len(),
        2,
        "the aim point and the dot"
    );
    // Beside its state in time.
    assert!(
        scenes
            .iter()
            .all(|m| states.iter().any(|s| s.log_time_ns == m.log_time_ns))
    );
    // One image with its annotations for each preview of the camera.
    let _ = camera.kill();
    let _ = camera.wait();
    let previews = of(&keys.hw_camera_preview());
    let (images, notes) = (
        of(&format!("/laser/{unit}/camera/image")),
        of(&format!("/laser/{unit}/camera/annotations")),
    );
    assert!(!previews.is_empty(), "no preview recorded");
    assert_eq!(
        (images.len(), notes.len()),
        (previews.len(), previews.len())
    );
    let image = RawImage::decode(images[0].data.as_slice()).expect("an image");
    assert_eq!(
        (image.width, image.height, image.encoding.as_str()),
        (160, 120, "mono8")
    );
    let notes = ImageAnnotations::decode(notes[0].data.as_slice()).expect("annotations");
    assert_eq!(notes.points[0].points.len(), 49, "the screen's outline");

    // Python's mcap decodes them with the schema in the file.
    let py = python_reads(&file);
    assert_eq!(py["complete"], true, "{py}");
    assert_eq!(
        py["decoded_protobuf"].as_u64(),
        Some((tfs.len() + scenes.len() + 2 * previews.len()) as u64),
        "{py}"
    );
    assert_eq!(
        py["topics"][&scene_topic]["first_entity"],
        format!("{unit}/screen")
    );
    // `laser info` counts them with their unit; replay leaves them out
    // without calling them foreign.
    let info = laser_json(&["info", "--json", &path]);
    let of_unit = info["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .filter(|c| c["topic"].as_str().is_some_and(|t| t.contains(&unit)))
        .count();
    assert_eq!(of_unit, r.channels.len(), "{info}");
    let listed = info["units"]
        .as_array()
        .expect("units")
        .iter()
        .find(|u| u["unit"] == unit.as_str())
        .cloned()
        .unwrap_or_default();
    assert_eq!(listed["channels"], of_unit, "{info}");
    let out = laser(&["replay", &path, "--speed", "max", "--no-multicast-scouting"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(!err.contains("not a Zenoh key"), "{err}");
    s.close().await.expect("close");
}
