//! `laser camera`: rendered frames with a known truth through a folder and
//! the virtual webcam, the bad inputs a lab meets, and the camera on the
//! bus following a twin's dot.

use std::path::Path;
use std::process::{Command, Stdio};

use serde_json::Value;

use crate::bus::{Json, TIMEOUT, TwinProcess, connect};
use crate::support::{laser, scratch};

/// The `--json` lines of a successful run.
fn lines(args: &[&str]) -> (Vec<Value>, String) {
    let out = laser(args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "laser {args:?}: {stderr}");
    let lines = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    (lines, stderr)
}

/// The truth of a saved rendered folder, by frame: columns `x` and `y`
/// of truth.csv (1, 2: the paper's screen px; 3, 4: image px).
fn truth(dir: &Path, (x, y): (usize, usize)) -> Vec<(f64, f64)> {
    std::fs::read_to_string(dir.join("truth.csv"))
        .expect("truth.csv")
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[x].parse().expect("x"), f[y].parse().expect("y"))
        })
        .collect()
}

#[test]
fn rendered_frames_saved_to_a_folder_are_tracked_back_to_their_truth() {
    let dir = scratch("camera-render").join("frames");
    let d = dir.to_str().expect("utf-8");
    // JPEG at quality 80, the dot moving over the screen.
    let (rendered, _) = lines(&[
        "camera",
        "--source",
        "render",
        "--offline",
        "--json",
        "--frames",
        "12",
        "--jpeg",
        "80",
        "--save",
        d,
    ]);
    assert_eq!(rendered.len(), 12);
    let calib = dir.join("calib.toml");
    let (tracked, stderr) = lines(&[
        "camera",
        "--source",
        &format!("file:{d}"),
        "--calib",
        calib.to_str().expect("utf-8"),
        "--offline",
        "--json",
    ]);
    assert!(stderr.contains("12 frames, 12 with the dot"), "{stderr}");
    let truth = truth(&dir, (1, 2));
    let mut sum2 = 0.0;
    for (i, (line, (x, y))) in tracked.iter().zip(&truth).enumerate() {
        assert_eq!(line["frame"], i as u64, "{line}");
        assert_eq!(line["found"], true, "{line}");
        // The folder's times are the rendered frames' (30 fps).
        let t = line["t_s"].as_f64().expect("t_s");
        assert!((t - i as f64 / 30.0).abs() < 1e-9, "{line}");
        assert_eq!(line["file"], format!("frame-{i:06}.png"));
        let (fx, fy) = (
            line["x_px"].as_f64().expect("x"),
            line["y_px"].as_f64().expect("y"),
        );
        sum2 += (fx - x).powi(2) + (fy - y).powi(2);
        // The same frames give the same answer from the folder as live.
        assert_eq!(line["x_px"], rendered[i]["x_px"], "{line}");
    }
    let rms = (sum2 / truth.len() as f64).sqrt();
    assert!(rms < 0.5, "RMS {rms} screen px");
    // The screen found in the folder's first frame, the dot on it: the
    // virtual webcam's corners within half a pixel, and its lens.
    let found = dir.join("found.toml");
    let f = found.to_str().expect("utf-8");
    let out = laser(&[
        "camera",
        "calibrate",
        "--source",
        &format!("file:{d}"),
        "-o",
        f,
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let want = [[142.0, 452.0], [515.0, 440.0], [498.0, 47.0], [165.0, 30.0]];
    for (g, w) in got["calibration"]["corners_px"]
        .as_array()
        .expect("corners")
        .iter()
        .zip(want)
    {
        let (x, y) = (g[0].as_f64().expect("x"), g[1].as_f64().expect("y"));
        assert!((x - w[0]).hypot(y - w[1]) < 0.5, "{g} for {w:?}");
    }
    let k1 = got["calibration"]["k1"].as_f64().expect("k1");
    assert!((k1 + 0.08).abs() < 0.02, "{got}");
    // It is not written over without --force.
    let again = laser(&[
        "camera",
        "calibrate",
        "--source",
        &format!("file:{d}"),
        "-o",
        f,
    ]);
    assert!(!again.status.success());
    assert!(
        String::from_utf8_lossy(&again.stderr).contains("exists: give --force"),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
}

#[test]
fn bad_frames_an_empty_folder_and_wrong_times_are_said_and_the_rest_is_read() {
    let root = scratch("camera-bad");
    let dir = root.join("frames");
    let d = dir.to_str().expect("utf-8");
    let (_, _) = lines(&[
        "camera",
        "--source",
        "render",
        "--offline",
        "--frames",
        "3",
        "--save",
        d,
    ]);
    // Frame 1 cut short, and a text file that says it is a PNG.
    let one = dir.join("frame-000001.png");
    let bytes = std::fs::read(&one).expect("frame");
    std::fs::write(&one, &bytes[..bytes.len() / 3]).expect("cut");
    std::fs::write(dir.join("frame-000001b.png"), b"not an image").expect("text");
    // Times that disagree with the frames: five frames, three rows.
    let calib = dir.join("calib.toml");
    let (out, stderr) = lines(&[
        "camera",
        "--source",
        &format!("file:{d}"),
        "--calib",
        calib.to_str().expect("utf-8"),
        "--offline",
        "--json",
        "--fps",
        "10",
    ]);
    assert!(
        stderr.contains(
            "timestamps.csv: frame 3 has no time (4 frames); the frames are taken at 10 fps instead"
        ),
        "{stderr}"
    );
    let reasons: Vec<&str> = out
        .iter()
        .map(|l| l["reason"].as_str().unwrap_or("found"))
        .collect();
    assert_eq!(reasons, ["found", "decode", "decode", "found"], "{out:?}");
    assert!(
        out[1]["why"]
            .as_str()
            .is_some_and(|w| w.contains("frame-000001.png: a damaged image")),
        "{}",
        out[1]
    );
    assert_eq!(
        out[2]["why"],
        format!(
            "{}: not a PNG or JPEG image",
            dir.join("frame-000001b.png").display()
        )
    );
    assert_eq!(out[3]["t_s"], 0.3);
    assert!(
        stderr.contains("4 frames, 2 with the dot, decode 2"),
        "{stderr}"
    );
    // A frame of another size than the calibration: said, not tracked.
    let mixed = root.join("mixed");
    std::fs::create_dir(&mixed).expect("dir");
    std::fs::copy(dir.join("frame-000000.png"), mixed.join("a.png")).expect("copy");
    let half = image_of_half_size(&dir.join("frame-000002.png"));
    std::fs::write(mixed.join("b.png"), half).expect("write");
    let (out, _) = lines(&[
        "camera",
        "--source",
        &format!("file:{}", mixed.display()),
        "--calib",
        calib.to_str().expect("utf-8"),
        "--offline",
        "--json",
    ]);
    assert_eq!(out[1]["reason"], "size", "{}", out[1]);
    assert_eq!(
        out[1]["why"],
        "a 320x240 px frame, but the calibration is for 640x480 px"
    );
    // An empty folder, a missing one, and no calibration: one line each.
    let empty = root.join("empty");
    std::fs::create_dir(&empty).expect("dir");
    for (source, flags, said) in [
        (
            format!("file:{}", empty.display()),
            vec!["--corners", "0,0;1,0;1,1;0,1"],
            "no PNG or JPEG frames in the folder",
        ),
        (
            format!("file:{}", root.join("nowhere").display()),
            vec!["--corners", "0,0;1,0;1,1;0,1"],
            "cannot read the folder",
        ),
        (
            format!("file:{d}"),
            vec![],
            "where is the screen? Give --corners",
        ),
        (
            "v4l:/dev/video9".to_owned(),
            vec!["--corners", "0,0;1,0;1,1;0,1"],
            "this build reads no V4L2 webcam",
        ),
    ] {
        let mut args = vec!["camera", "--offline", "--source", &source];
        args.extend(flags);
        let out = laser(&args);
        assert!(!out.status.success(), "{args:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(said), "{args:?}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    }
}

/// A PNG of half the size of `png` (every other pixel).
fn image_of_half_size(png: &Path) -> Vec<u8> {
    let frame = bridge::camera::decode::decode(&std::fs::read(png).expect("png")).expect("frame");
    let (w, h) = (frame.width() / 2, frame.height() / 2);
    let mut rgb = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            rgb.extend(frame.pixel(2 * x, 2 * y));
        }
    }
    let half = bridge::camera::Frame::new(w, h, rgb).expect("frame");
    bridge::camera::render::encode_png(&half).expect("png")
}

/// Waits until the camera's statuses say some previews were sent and
/// then none more: two statuses a second apart count the same.
pub(crate) async fn previews_stop(status: &Json) {
    let sent = status
        .until(|st| st["previews"].as_u64().is_some_and(|n| n > 0))
        .await;
    let mut last = sent["previews"].as_u64();
    status
        .until(|st| {
            let n = st["previews"].as_u64();
            std::mem::replace(&mut last, n) == n
        })
        .await;
}

#[tokio::test(flavor = "multi_thread")]
async fn the_virtual_webcam_sees_the_twins_dot_and_publishes_it() {
    let twin = TwinProcess::start("camera", &[]);
    let s = connect(&twin).await;
    let camera_key = twin.keys.hw_camera();
    let samples = Json::new(&s, &camera_key).await;
    let status = Json::new(&s, &twin.keys.hw_camera_status()).await;
    let truths = Json::new(&s, &twin.keys.hw_camera_truth()).await;
    let mut camera = Command::new(env!("CARGO_BIN_EXE_laser"))
        .args([
            "camera",
            "--source",
            "render",
            "--unit",
            twin.keys.unit(),
            "-e",
            &twin.endpoint,
            "--no-multicast-scouting",
            "--fps",
            "5",
            "--preview",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("laser camera starts");
    // The twin rests at the screen's centre: 240 px on each axis.
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    let mut seen = Vec::new();
    while seen.len() < 3 {
        assert!(tokio::time::Instant::now() < deadline, "{seen:?}");
        let v = samples.next().await;
        if v["found"] == true {
            seen.push(v);
        }
    }
    // Every second, what the camera made of its frames; no preview sent
    // while nobody subscribes to them.
    let st = status.next().await;
    assert_eq!(st["previews"], 0, "{st}");
    // Beside each frame, where the virtual webcam drew the dot.
    let truth = truths.next().await;
    assert!(
        truth["x_px"]
            .as_f64()
            .is_some_and(|x| (x - 240.0).abs() < 0.01),
        "{truth}"
    );
    assert_eq!(truth["on_screen"], true, "{truth}");
    // Someone looks: pictures of what the camera sees come.
    let previews = Json::new(&s, &twin.keys.hw_camera_preview()).await;
    let p: laser_bus::hw::HwCameraPreview =
        serde_json::from_value(previews.until(|p| p["found"] == true).await).expect("a preview");
    assert_eq!((p.width, p.height, p.scale), (160, 120, 4.0));
    assert_eq!(p.pixels().expect("its pixels").len(), 160 * 120);
    assert!(p.x_px.is_some_and(|x| (x - 240.0).abs() < 0.5), "{p:?}");
    assert_eq!(p.screen.len(), 49, "the outline, closed");
    // And stop when nobody looks any more.
    drop(previews);
    previews_stop(&status).await;
    let _ = camera.kill();
    let _ = camera.wait();
    assert_eq!(st["source"], "render", "{st}");
    assert!(st["frames"].as_u64().is_some_and(|n| n >= 1), "{st}");
    assert!(st["found"].as_u64() <= st["frames"].as_u64(), "{st}");
    // The virtual webcam's capture is on the twin's clock: no latency.
    assert!(st["latency_ms"].is_null(), "{st}");
    assert!(
        st["processing_ms"]["p50"]
            .as_f64()
            .is_some_and(|ms| ms > 0.0),
        "{st}"
    );
    for v in &seen {
        let (x, y) = (
            v["x_px"].as_f64().expect("x"),
            v["y_px"].as_f64().expect("y"),
        );
        assert!((x - 240.0).abs() < 0.5 && (y - 240.0).abs() < 0.5, "{v}");
        assert!(v["t_s"].as_f64().is_some_and(|t| t > 0.0), "{v}");
    }
    assert!(
        seen.windows(2)
            .all(|w| w[1]["frame"].as_u64() > w[0]["frame"].as_u64())
    );
}

/// The camera columns of an emulator's CSV trace: frame -> (x, y) for
/// the frames that found the dot, and how many frames there were.
fn camera_rows(path: &Path) -> (std::collections::BTreeMap<u64, (f64, f64)>, usize) {
    let text = std::fs::read_to_string(path).expect("trace");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).expect(name);
    let (f, x, y, found) = (
        col("camera.frame"),
        col("camera.x_px"),
        col("camera.y_px"),
        col("camera.found"),
    );
    let (mut seen, mut frames) = (std::collections::BTreeMap::new(), 0);
    for line in lines {
        let v: Vec<&str> = line.split(',').collect();
        let frame: u64 = v[f].parse::<f64>().map_or(0, |n| n as u64);
        if frame == 0 {
            continue;
        }
        frames += 1;
        if v[found] == "1" {
            seen.insert(frame, (v[x].parse().expect("x"), v[y].parse().expect("y")));
        }
    }
    (seen, frames)
}

#[test]
fn the_emulated_gimbal_sees_through_the_virtual_webcam() {
    let dir = scratch("camera-emulate");
    let run = |camera: &str| {
        let path = dir.join(format!("{camera}.csv"));
        let out = laser(&[
            "bridge",
            "--emulate",
            "--fast",
            "--duration",
            "6",
            "--camera",
            camera,
            "--to",
            &format!("csv:{}", path.display()),
            "--no-multicast-scouting",
            "-l",
            &format!("tcp/127.0.0.1:{}", crate::bus::free_port()),
            "--unit",
            &crate::bus::unique_unit("emucam"),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        camera_rows(&path)
    };
    // The same gimbal (same seed), its dot given with 0.3 px of noise or
    // found in rendered frames: the same frames, a fraction of a pixel
    // apart, while it steps on its own.
    let (model, n_model) = run("model");
    let (seen, n_seen) = run("render");
    assert_eq!(n_model, n_seen);
    // 6 s at 30 fps, 2 % dropped: every frame reaches the trace (a frame
    // that came after a step's last amplifier row was lost, 9 in 10).
    assert!(n_seen >= 165, "{n_seen} frames");
    assert_eq!(
        model.keys().collect::<Vec<_>>(),
        seen.keys().collect::<Vec<_>>()
    );
    let d2: Vec<f64> = model
        .iter()
        .map(|(k, a)| {
            let b = seen[k];
            (a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)
        })
        .collect();
    let rms = (d2.iter().sum::<f64>() / d2.len() as f64).sqrt();
    assert!(rms < 1.0, "RMS {rms} px");
    assert!(rms > 0.0, "the rendered camera has noise of its own");
    let xs: Vec<f64> = seen.values().map(|p| p.0).collect();
    let spread = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max)
        - xs.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(spread > 5.0, "the gimbal stepped: {spread} px");
}

#[test]
fn the_dot_is_found_no_worse_than_by_opencvs_threshold_and_moments() {
    let dir = scratch("camera-opencv").join("frames");
    let d = dir.to_str().expect("utf-8");
    let (_, _) = lines(&[
        "camera",
        "--source",
        "render",
        "--offline",
        "--frames",
        "30",
        "--jpeg",
        "80",
        "--seed",
        "21",
        "--save",
        d,
    ]);
    let calib = dir.join("calib.toml");
    let (ours, _) = lines(&[
        "camera",
        "--source",
        &format!("file:{d}"),
        "--calib",
        calib.to_str().expect("utf-8"),
        "--offline",
        "--json",
    ]);
    let script = crate::support::repo_root().join("bridge/src/node/camera/opencv_dot.py");
    let out = Command::new(crate::support::python())
        .arg(&script)
        .arg(&dir)
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let theirs: Vec<Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON"))
        .collect();
    // The image-pixel truth of each frame.
    let truth = truth(&dir, (3, 4));
    let rms = |found: Vec<(f64, f64)>| {
        assert_eq!(found.len(), truth.len(), "every frame has its dot");
        let s: f64 = found
            .iter()
            .zip(&truth)
            .map(|(a, t)| (a.0 - t.0).powi(2) + (a.1 - t.1).powi(2))
            .sum();
        (s / truth.len() as f64).sqrt()
    };
    let ours = rms(ours
        .iter()
        .filter(|l| l["found"] == true)
        .map(|l| {
            (
                l["blob"]["x_img"].as_f64().expect("x"),
                l["blob"]["y_img"].as_f64().expect("y"),
            )
        })
        .collect());
    let opencv = rms(theirs[..theirs.len() - 1]
        .iter()
        .filter(|l| l["found"] == true)
        .map(|l| {
            (
                l["x_img"].as_f64().expect("x"),
                l["y_img"].as_f64().expect("y"),
            )
        })
        .collect());
    assert!(ours < 0.35, "ours {ours} px RMS");
    assert!(
        ours <= opencv * 1.05,
        "ours {ours} px RMS, OpenCV's {opencv}"
    );
}

#[test]
fn a_motion_jpeg_video_is_read_frame_by_frame_at_its_rate() {
    use bridge::camera::render::{DEFAULT_CAMERA, Look, encode_jpeg, render};
    let dir = scratch("camera-avi");
    let cal = bridge::camera::Calibration::new(DEFAULT_CAMERA, &twin::ScreenParams::PAPER)
        .expect("calibration");
    let mut noise = twin::rng::Noise::new(8);
    let (mut jpegs, mut truth) = (Vec::new(), Vec::new());
    for i in 0..6 {
        let p = (8.0 + 2.0 * f64::from(i), 20.0 - f64::from(i));
        let (frame, t) = render(&Look::default(), &cal, &[p], &mut noise).expect("frame");
        jpegs.push(encode_jpeg(&frame, 85).expect("jpeg"));
        truth.push((t.x_px, t.y_px));
    }
    let video = dir.join("run.avi");
    std::fs::write(
        &video,
        bridge::camera::avi::write_mjpeg(&jpegs, 640, 480, 40_000),
    )
    .expect("avi");
    let calib = dir.join("calib.toml");
    std::fs::write(
        &calib,
        "width_px = 640\nheight_px = 480\n\
         corners_px = [[142.0, 452.0], [515.0, 440.0], [498.0, 47.0], [165.0, 30.0]]\n\
         k1 = -0.08\n",
    )
    .expect("calib");
    let (out, stderr) = lines(&[
        "camera",
        "--source",
        &format!("file:{}", video.display()),
        "--calib",
        calib.to_str().expect("utf-8"),
        "--offline",
        "--json",
    ]);
    assert!(stderr.contains("6 frames, 6 with the dot"), "{stderr}");
    for (i, (line, (x, y))) in out.iter().zip(&truth).enumerate() {
        // 25 fps from the file's header.
        assert!((line["t_s"].as_f64().expect("t") - 0.04 * i as f64).abs() < 1e-9);
        let (fx, fy) = (
            line["x_px"].as_f64().expect("x"),
            line["y_px"].as_f64().expect("y"),
        );
        assert!((fx - x).hypot(fy - y) < 0.5, "{line}");
    }
    // OpenCV's own reader takes the same file.
    let count = Command::new(crate::support::python())
        .args([
            "-c",
            "import sys, cv2; v = cv2.VideoCapture(sys.argv[1]); n = 0\nwhile v.read()[0]: n += 1\nprint(n)",
            video.to_str().expect("utf-8"),
        ])
        .output()
        .expect("python");
    assert_eq!(
        String::from_utf8_lossy(&count.stdout).trim(),
        "6",
        "{count:?}"
    );
    // Cut short, the whole frames before the cut are read and it is said.
    let bytes = std::fs::read(&video).expect("avi");
    let cut = dir.join("cut.avi");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 4]).expect("cut");
    let (out, stderr) = lines(&[
        "camera",
        "--source",
        &format!("file:{}", cut.display()),
        "--calib",
        calib.to_str().expect("utf-8"),
        "--offline",
        "--json",
    ]);
    assert!(stderr.contains("the file is cut short"), "{stderr}");
    assert!((3..6).contains(&out.len()), "{}", out.len());
}
