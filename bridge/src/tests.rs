//! The bridge's pure parts: decoders, sources, the follower, the emulator.

use std::time::Duration;

use laser_bus::hw::Presence;
use twin::{Axis, Gains};

use crate::decode::{self, json_line, to_bytes};
use crate::*;

fn paper() -> twin::Config {
    twin::Config::from_toml(twin::params::PAPER_TOML, "paper").expect("paper")
}

#[test]
fn json_lines_decode_and_bad_ones_are_refused_with_a_reason() {
    let amp = br#"{"type": "amp", "axis": "pitch", "t_s": 1.5, "v_cmd": 0.1, "v_out": 0.3, "current_a": 0.01, "omega_rad_s": 2.0}"#;
    match json_line(amp) {
        Ok(Sample::Amp(Axis::Pitch, a)) => assert_eq!((a.t_s, a.omega_rad_s), (1.5, 2.0)),
        other => panic!("{other:?}"),
    }
    let cam = br#"{"type": "camera", "t_s": 1.5, "frame": 7, "x_px": 240.5, "y_px": 239.0, "found": true}"#;
    assert!(
        matches!(json_line(cam), Ok(Sample::Camera(c)) if c.frame == 7 && c.x_px == Some(240.5))
    );
    for bad in [
        &b"\xff\xfe garbage"[..],
        br#"{"type": "amp", "axis": "roll", "t_s": 1, "v_cmd": 0, "v_out": 0, "current_a": 0, "omega_rad_s": 0}"#,
        br#"{"type": "amp", "axis": "yaw", "t_s": 1}"#,
        br#"{"type": "amp", "axis": "yaw", "t_s": 1e999, "v_cmd": 0, "v_out": 0, "current_a": 0, "omega_rad_s": 0}"#,
        br#"{"type": "camera", "t_s": 1, "frame": -1, "x_px": 0, "y_px": 0, "found": true}"#,
        br#"{"type": "gyro", "t_s": 1}"#,
    ] {
        assert!(matches!(json_line(bad), Err(DecodeError::Malformed(_))), "{}", String::from_utf8_lossy(bad));
    }
}

#[test]
fn binary_frames_follow_their_layout_and_nan_or_wrong_sizes_are_refused() {
    let layout = Layout::new(&FULL_LAYOUT).expect("layout");
    let values = [
        2.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 42.0, 100.0, 200.0, 1.0,
    ];
    let samples = layout.binary(&to_bytes(&values)).expect("frame");
    assert_eq!(samples.len(), 3);
    assert!(
        matches!(samples[1], Sample::Amp(Axis::Pitch, a) if a.v_cmd == 0.5 && a.omega_rad_s == 0.8)
    );
    assert!(matches!(samples[2], Sample::Camera(c) if c.frame == 42 && c.y_px == Some(200.0)));
    let mut nan = values;
    nan[4] = f64::NAN;
    assert!(matches!(
        layout.binary(&to_bytes(&nan)),
        Err(DecodeError::NonFinite {
            field: "omega_rad_s",
            ..
        })
    ));
    assert!(matches!(
        layout.binary(&[0u8; 17]),
        Err(DecodeError::WrongSize {
            got: 17,
            want: 104,
            ..
        })
    ));
    // A camera not found has no position.
    let mut lost = values;
    lost[12] = 0.0;
    let s = layout.binary(&to_bytes(&lost)).expect("frame");
    assert!(matches!(s[2], Sample::Camera(c) if !c.found && c.x_px.is_none()));
    // Layouts are checked.
    assert!(Layout::new(&["yaw.v_cmd"]).is_err(), "no t_s");
    assert!(
        Layout::new(&["t_s", "yaw.v_cmd"]).is_err(),
        "half an amplifier"
    );
    assert!(Layout::new(&["t_s", "roll.v_cmd"]).is_err());
    let short = Layout::new(&[
        "t_s",
        "ignore",
        "yaw.v_cmd",
        "yaw.v_out",
        "yaw.current_a",
        "yaw.omega_rad_s",
    ])
    .expect("yaw only");
    assert_eq!(
        short
            .binary(&to_bytes(&[1.0, 9.0, 0.1, 0.2, 0.3, 0.4]))
            .expect("frame")
            .len(),
        1
    );
}

#[test]
fn csv_rows_decode_by_their_header() {
    let layout = Layout::new(&[
        "t_s",
        "yaw.v_cmd",
        "yaw.v_out",
        "yaw.current_a",
        "yaw.omega_rad_s",
    ])
    .expect("header");
    let s = layout
        .text(&["0.001", "0.1", "0.2", "0.3", "0.4"])
        .expect("row");
    assert!(matches!(s[0], Sample::Amp(Axis::Yaw, a) if a.t_s == 0.001));
    assert!(layout.text(&["0.001", "x", "0.2", "0.3", "0.4"]).is_err());
    assert!(layout.text(&["0.001", "0.1"]).is_err());
    assert!(matches!(
        layout.text(&["0.002", "NaN", "0", "0", "0"]),
        Err(DecodeError::NonFinite { .. })
    ));
}

#[test]
fn a_source_counts_each_kind_of_refusal_and_goes_absent_live_stale_live() {
    let mut src = Source::new("udp", Duration::from_millis(500), 100.0);
    let t = Duration::from_secs;
    assert_eq!(src.presence(t(0)), Presence::Absent);
    let amp = |ts: f64| {
        json_line(format!(r#"{{"type": "amp", "axis": "yaw", "t_s": {ts}, "v_cmd": 0, "v_out": 0, "current_a": 0, "omega_rad_s": 0}}"#).as_bytes())
            .map(|s| vec![s])
    };
    assert!(src.take(t(1), || amp(1.0)).is_ok());
    assert_eq!(src.presence(t(1)), Presence::Live);
    assert!(
        matches!(src.take(t(1), || amp(1.0)), Err(Refusal::OutOfOrder { .. })),
        "repeated"
    );
    assert!(
        matches!(src.take(t(1), || amp(0.5)), Err(Refusal::OutOfOrder { .. })),
        "backwards"
    );
    assert!(
        src.take(t(1), || json_line(b"nonsense").map(|s| vec![s]))
            .is_err()
    );
    assert_eq!(src.presence(t(3)), Presence::Stale);
    assert!(src.take(t(3), || amp(2.0)).is_ok());
    assert_eq!(src.presence(t(3)), Presence::Live);
    // A flood: 100 a second at most (a second's burst).
    let mut flooded = 0;
    for k in 0..500 {
        if matches!(
            src.take(t(4), || amp(3.0 + f64::from(k) * 1e-3)),
            Err(Refusal::Flood)
        ) {
            flooded += 1;
        }
    }
    assert!(flooded >= 390, "{flooded}");
    let st = src.status(t(4));
    assert_eq!((st.rejected.out_of_order, st.rejected.malformed), (2, 1));
    assert_eq!(st.rejected.flood, flooded);
    assert!(st.last_error.is_some());
    assert_eq!(st.accepted, 2 + (500 - flooded));
}

fn run_follow(inertia_scale: f64) -> (f64, f64, f64) {
    let config = paper();
    let options = EmulatorOptions {
        inertia_scale,
        noise_px: 0.0,
        drop_probability: 0.0,
        ..EmulatorOptions::default()
    };
    let mut emu = Emulator::new(&config, options).expect("emulator");
    let mut follow = Follower::new(&config).expect("follower");
    let center = config.screen.center_cm();
    let (mut sq_res, mut sq_meas, mut px_worst) = (0.0, 0.0, 0.0f64);
    for k in 0..10 {
        // A 1 cm step every 0.1 s, back and forth.
        let aim = if k % 2 == 0 { center + 1.0 } else { center };
        emu.set_aim(Axis::Yaw, aim).expect("aim");
        for s in emu.advance(1000) {
            let r = follow.take(&s);
            match s {
                Sample::Amp(Axis::Yaw, a) => {
                    let res = r.yaw.omega_residual.expect("residual");
                    sq_res += res * res;
                    sq_meas += a.omega_rad_s * a.omega_rad_s;
                }
                Sample::Camera(_) => {
                    px_worst = px_worst.max(r.yaw.px_residual.expect("px residual").abs())
                }
                Sample::Amp(..) => {}
            }
        }
    }
    (sq_res.sqrt(), sq_meas.sqrt(), px_worst)
}

#[test]
fn following_the_same_plant_leaves_no_residual_and_a_different_one_does() {
    let (same, scale, px) = run_follow(1.0);
    assert!(scale > 0.0);
    assert!(
        same / scale < 1e-9,
        "same plant: residual {same} against {scale}"
    );
    // Late frames are compared with the model at their capture time
    // (interpolated between 1 kHz points): a small fraction of a pixel.
    assert!(px < 0.1, "same plant, no noise: {px} px");
    let (heavier, scale, px) = run_follow(1.5);
    assert!(
        heavier / scale > 0.05,
        "50 % more inertia: residual {heavier} against {scale}"
    );
    assert!(px > 0.1, "50 % more inertia: {px} px");
}

#[test]
fn the_emulator_sends_1_khz_amplifiers_and_a_late_30_fps_camera_with_drops() {
    let options = EmulatorOptions {
        drop_probability: 0.2,
        ..EmulatorOptions::default()
    };
    let mut emu = Emulator::new(&paper(), options).expect("emulator");
    let out = emu.advance(10_000);
    let amps = out
        .iter()
        .filter(|s| matches!(s, Sample::Amp(Axis::Yaw, _)))
        .count();
    let frames: Vec<_> = out
        .iter()
        .filter_map(|s| {
            if let Sample::Camera(c) = s {
                Some(*c)
            } else {
                None
            }
        })
        .collect();
    assert_eq!(amps, 1000);
    assert!(
        (20..=29).contains(&frames.len()),
        "30 fps, a fifth lost: {}",
        frames.len()
    );
    assert!(
        frames
            .windows(2)
            .all(|w| w[1].frame > w[0].frame && w[1].t_s > w[0].t_s)
    );
    assert!(
        frames.windows(2).any(|w| w[1].frame > w[0].frame + 1),
        "some frames dropped"
    );
    assert!(
        frames
            .iter()
            .all(|c| c.found && c.x_px.is_some_and(|x| (x - 240.0).abs() < 3.0))
    );
}

fn amp_at(axis: Axis, t_s: f64) -> Sample {
    Sample::Amp(
        axis,
        laser_bus::hw::HwAmp {
            t_s,
            v_cmd: 0.01,
            v_out: 0.03,
            current_a: 1e-3,
            omega_rad_s: 0.5,
        },
    )
}

/// Yaw amplifier samples 1 ms apart from `t0_s`.
fn yaw_run(t0_s: f64, n: u32) -> impl Iterator<Item = f64> {
    (0..n).map(move |k| t0_s + f64::from(k) * 1e-3)
}

/// Feeds yaw samples at these times to a source (1 ms of the bridge's
/// time each); how many were accepted.
fn feed(src: &mut Source, times: impl Iterator<Item = f64>, clock: &mut Duration) -> usize {
    let mut accepted = 0;
    for t in times {
        *clock += Duration::from_millis(1);
        if src.take(*clock, || Ok(vec![amp_at(Axis::Yaw, t)])).is_ok() {
            accepted += 1;
        }
    }
    accepted
}

#[test]
fn one_sample_far_in_the_future_restarts_the_stream_instead_of_locking_it_out() {
    let mut src = Source::new("udp", Duration::from_secs(1), 1e6);
    let mut clock = Duration::ZERO;
    assert_eq!(feed(&mut src, yaw_run(1000.0, 100), &mut clock), 100);
    assert_eq!(feed(&mut src, [1e12].into_iter(), &mut clock), 1);
    // Before: all 500 refused as out of order, for good.
    assert_eq!(feed(&mut src, yaw_run(1000.1, 500), &mut clock), 500);
    let st = src.status(clock);
    assert_eq!((st.restarts, st.rejected.out_of_order), (1, 0));
    assert_eq!(st.presence, Presence::Live);
}

#[test]
fn a_target_restarting_its_clock_at_zero_restarts_the_stream() {
    let mut src = Source::new("udp", Duration::from_secs(1), 1e6);
    let mut clock = Duration::ZERO;
    assert_eq!(feed(&mut src, yaw_run(5000.0, 200), &mut clock), 200);
    let reply = src.take(clock, || Ok(vec![amp_at(Axis::Yaw, 0.001)]));
    assert!(
        matches!(
            reply,
            Ok(Accepted {
                restarted: true,
                ..
            })
        ),
        "{reply:?}"
    );
    assert_eq!(feed(&mut src, yaw_run(0.002, 499), &mut clock), 499);
    assert_eq!(src.status(clock).restarts, 1);
    // A clock that goes back by less than a second: refused until a run of
    // consistent times shows it restarted.
    let before = src.status(clock).rejected.out_of_order;
    let accepted = feed(&mut src, yaw_run(0.2, 100), &mut clock) as u32;
    let st = src.status(clock);
    assert_eq!(st.restarts, 2);
    assert_eq!(
        st.rejected.out_of_order - before,
        u64::from(source::RESTART_RUN - 1)
    );
    assert_eq!(accepted, 100 - (source::RESTART_RUN - 1));
    // Stray old samples (a repeat, one from just before) are still refused
    // and restart nothing.
    for t in [0.299, 0.25, 0.299, 0.1] {
        assert!(matches!(
            src.take(clock, || Ok(vec![amp_at(Axis::Yaw, t)])),
            Err(Refusal::OutOfOrder { .. })
        ));
    }
    assert_eq!(src.status(clock).restarts, 2);
}

#[test]
fn a_flood_is_refused_before_it_is_decoded() {
    let mut src = Source::new("udp", Duration::from_secs(1), 10.0);
    let mut decoded = 0;
    for k in 0..100 {
        let _ = src.take(Duration::ZERO, || {
            decoded += 1;
            Ok(vec![amp_at(Axis::Yaw, f64::from(k))])
        });
    }
    assert_eq!(decoded, 10, "a second's burst at 10 a second");
    assert_eq!(src.status(Duration::ZERO).rejected.flood, 90);
}

#[test]
fn a_gap_in_the_samples_starts_the_model_again_instead_of_simulating_it() {
    let mut f = Follower::new(&paper()).expect("follower");
    for t in yaw_run(1000.0, 50) {
        f.take(&amp_at(Axis::Yaw, t));
    }
    let before = f.model_time_s();
    assert!((before - 0.049).abs() < 1e-9, "{before}");
    // An hour's gap: before, 60 s of plant simulated for this one sample.
    let r = f.take(&amp_at(Axis::Yaw, 4600.0));
    assert!(f.model_time_s() < 1e-9, "{}", f.model_time_s());
    assert_eq!(f.restarts(), 1);
    assert!(r.yaw.omega_residual.is_some_and(f64::is_finite));
    // Far ahead, back, and a gap just inside the bound.
    for t in [1e300, -1e300, 0.0] {
        f.take(&amp_at(Axis::Yaw, t));
    }
    assert_eq!(f.restarts(), 4);
    f.take(&amp_at(Axis::Yaw, 0.9));
    assert_eq!(f.restarts(), 4, "0.9 s is simulated");
    assert!((f.model_time_s() - 0.9).abs() < 1e-6);
}

#[test]
fn after_a_gap_the_model_starts_where_the_hardware_was_measured() {
    let mut f = Follower::new(&paper()).expect("follower");
    let moving = |t_s: f64| {
        Sample::Amp(
            Axis::Yaw,
            laser_bus::hw::HwAmp {
                t_s,
                v_cmd: 0.5,
                v_out: 1.2,
                current_a: 0.2,
                omega_rad_s: 3.0,
            },
        )
    };
    for t in yaw_run(1000.0, 20) {
        f.take(&moving(t));
    }
    f.take(&Sample::Camera(camera_at(1000.02, 300.0)));
    // Two seconds of silence: the model starts again, from the last
    // measurement, not from rest at the centre.
    let r = f.take(&moving(1002.0));
    assert_eq!(f.restarts(), 1);
    let residual = r.yaw.omega_residual.expect("residual");
    assert!(
        residual.abs() < 1e-9,
        "the model's speed is the measured one: {residual}"
    );
    // A frame right after sees the model's dot where the camera last saw
    // the real one (1 ms of motion later).
    let r = f.take(&Sample::Camera(camera_at(1002.0, 300.0)));
    let px = r.yaw.px_predicted.expect("the model's dot");
    assert!((px - 300.0).abs() < 0.5, "{px}");
}

/// Each input path's decoder of one yaw sample at `t_s` (a CSV row, a JSON
/// line, a binary frame, a bus payload).
fn encoded(path: usize, t_s: f64) -> Result<Vec<Sample>, DecodeError> {
    let a = match amp_at(Axis::Yaw, t_s) {
        Sample::Amp(_, a) => a,
        Sample::Camera(_) => unreachable!(),
    };
    let yaw = [
        "t_s",
        "yaw.v_cmd",
        "yaw.v_out",
        "yaw.current_a",
        "yaw.omega_rad_s",
    ];
    let layout = Layout::new(&yaw).expect("layout");
    let values = [t_s, a.v_cmd, a.v_out, a.current_a, a.omega_rad_s];
    match path {
        0 => {
            let cells: Vec<String> = values.iter().map(f64::to_string).collect();
            layout.text(&cells.iter().map(String::as_str).collect::<Vec<_>>())
        }
        1 => json_line(
            format!(
                r#"{{"type": "amp", "axis": "yaw", "t_s": {t_s:e}, "v_cmd": {}, "v_out": {}, "current_a": {}, "omega_rad_s": {}}}"#,
                a.v_cmd, a.v_out, a.current_a, a.omega_rad_s
            )
            .as_bytes(),
        )
        .map(|s| vec![s]),
        2 => layout.binary(&to_bytes(&values)),
        _ => decode::bus_amp(Axis::Yaw, &serde_json::to_vec(&a).expect("json")).map(|s| vec![s]),
    }
}

#[test]
fn every_input_path_survives_clocks_that_jump_back_forward_and_far() {
    // Runs of 200 samples at 1 kHz, each after a jump: back to 0, an hour
    // ahead, 30 years ahead, back a little (found by the run), and a gap
    // of 0.8 s that is simulated.
    let starts = [1000.0, 0.001, 3600.5, 1e9, 1e9 - 0.1, 1e9 + 0.9];
    for path in 0..4 {
        let mut src = Source::new("any", Duration::from_secs(1), 1e6);
        let mut follower = Follower::new(&paper()).expect("follower");
        let mut clock = Duration::ZERO;
        let mut refused = 0;
        for t0 in starts {
            for t in yaw_run(t0, 200) {
                clock += Duration::from_millis(1);
                match src.take(clock, || encoded(path, t)) {
                    Ok(a) => {
                        if a.restarted {
                            follower = Follower::new(&paper()).expect("follower");
                        }
                        for s in &a.samples {
                            let r = follower.take(s);
                            assert!(r.yaw.omega_residual.is_some_and(f64::is_finite));
                        }
                        // Never more than a second of plant per sample.
                        assert!(follower.model_time_s() < 2.0, "path {path}: t {t}");
                    }
                    Err(Refusal::OutOfOrder { .. }) => refused += 1,
                    Err(e) => panic!("path {path}: t {t}: {e}"),
                }
            }
        }
        let st = src.status(clock);
        // Back to 0, and back a little (found by the run); the forward
        // jumps are in order (the model starts again on them).
        assert_eq!(st.restarts, 2, "path {path}: {st:?}");
        assert_eq!(refused, source::RESTART_RUN - 1, "path {path}");
        assert_eq!(
            st.accepted,
            (200 * starts.len()) as u64 - u64::from(refused),
            "path {path}"
        );
    }
}

#[test]
fn json_cameras_must_have_a_position_exactly_when_they_found_the_dot() {
    for (line, why) in [
        (
            r#"{"type": "camera", "t_s": 1, "frame": 3, "x_px": 12.5, "y_px": null, "found": false}"#,
            "found = false with x_px = 12.5",
        ),
        (
            r#"{"type": "camera", "t_s": 1, "frame": 3, "x_px": null, "y_px": 4, "found": false}"#,
            "found = false with y_px = 4",
        ),
        (
            r#"{"type": "camera", "t_s": 1, "frame": 3, "x_px": 1, "y_px": null, "found": true}"#,
            "found = true with y_px = null",
        ),
    ] {
        match json_line(line.as_bytes()) {
            Err(DecodeError::Malformed(m)) => assert!(m.starts_with(why), "{m}"),
            other => panic!("{line}: {other:?}"),
        }
    }
    let lost =
        br#"{"type": "camera", "t_s": 1, "frame": 3, "x_px": null, "y_px": null, "found": false}"#;
    assert!(matches!(json_line(lost), Ok(Sample::Camera(c)) if !c.found));
    // The bus payload is held to the same rule.
    assert!(
        decode::bus_camera(br#"{"t_s": 1, "frame": 3, "x_px": 2, "y_px": 2, "found": false}"#)
            .is_err()
    );
}

fn camera_at(t_s: f64, x_px: f64) -> laser_bus::hw::HwCamera {
    laser_bus::hw::HwCamera {
        t_s,
        frame: 1,
        x_px: Some(x_px),
        y_px: Some(240.0),
        found: true,
    }
}

#[test]
fn shadow_compares_at_the_capture_time_on_the_twins_clock_and_expires() {
    // The same dot, moving at 100 px/s, seen by the twin (its clock: 7 s
    // behind the hardware's, states 1 ms after their time) and by the
    // camera (frames 40 ms after capture). Aligned on the amplifiers'
    // clock, the residual is the half millisecond by which the two
    // latencies differ: 0.05 px.
    let dot = |hw_t: f64| 100.0 + 100.0 * (hw_t - 1000.0);
    let ms = |m: f64| Duration::from_secs_f64(m / 1000.0);
    let mut shadow = Shadow::new(1, Duration::from_millis(500));
    let mut worst = 0.0f64;
    for k in 0..2000u32 {
        // Bridge time k ms; hardware time 1000 s + k ms.
        let hw_t = 1000.0 + f64::from(k) * 1e-3;
        shadow.twin_state(
            ms(f64::from(k) + 1.0),
            hw_t - 7.0,
            Some(dot(hw_t)),
            Some(240.0),
        );
        // Amplifier samples arrive half a millisecond after they are taken.
        shadow.amp(0, ms(f64::from(k) + 0.5), hw_t);
        if k % 33 == 0 && k >= 40 {
            let captured = hw_t - 0.04;
            let r = shadow.camera(0, ms(f64::from(k)), &camera_at(captured, dot(captured)));
            let res = r.yaw.px_residual.expect("a prediction");
            worst = worst.max(res.abs());
        }
    }
    // Before: compared with the twin's newest dot, 40 ms later: 4 px.
    assert!(worst < 0.1, "{worst} px");
    // The twin stops: after the stale time no prediction.
    let t = |m: u32| ms(f64::from(2000 + m));
    let r = shadow.camera(0, t(100), &camera_at(1002.05, 300.0));
    assert!(r.yaw.px_predicted.is_some());
    assert!(shadow.twin_live(t(100)));
    let r = shadow.camera(0, t(600), &camera_at(1002.55, 300.0));
    assert_eq!((r.yaw.px_predicted, r.yaw.px_residual), (None, None));
    assert_eq!(r.yaw.px_measured, Some(300.0));
    assert!(!shadow.twin_live(t(600)));
}

/// Gains the guard passes on the paper's model (PM 49 deg, delay margin
/// 6.3 ms with no delay: `laser analyze --kp 0.05 --kd 0.0025`).
const BOLD: Gains = Gains {
    kp: 0.05,
    ki: 0.139,
    kd: 0.0025,
    n: 343.64,
};

/// The watch's outcome for an emulator with `delay_ms` of extra loop
/// delay after a change to `gains` at rest on the centre.
fn watched(delay_ms: f64, gains: Gains) -> crate::Outcome {
    let options = EmulatorOptions {
        inertia_scale: 1.0,
        delay_ms,
        ..EmulatorOptions::default()
    };
    let mut emu = Emulator::new(&paper(), options).expect("emulator");
    emu.advance(5_000);
    for axis in Axis::ALL {
        emu.set_gains(axis, gains).expect("gains");
    }
    let mut watch = crate::Watch::new(crate::WatchParams::default());
    for _ in 0..100 {
        for s in emu.advance(1000) {
            if let Some(o) = watch.take(&s) {
                return o;
            }
        }
    }
    panic!("the watch never ended")
}

#[test]
fn a_delay_the_paper_model_lacks_makes_guard_passing_gains_trip_the_watch() {
    let paper_plant = paper().yaw.plant;
    let verdict = twin::guard::check(
        &twin::guard::GuardParams::default(),
        &paper_plant,
        Some(&Gains::PAPER_TUNED),
        &BOLD,
        0.0,
    )
    .expect("guard");
    assert!(verdict.ok, "{:?}", verdict.error());
    // With 9 ms more (the paper's tuned gains keep 11.4 ms in hand, these
    // 6.3 ms) the emulated loop grows an oscillation.
    assert!(matches!(watched(9.0, BOLD), crate::Outcome::Tripped(_)));
    assert!(matches!(
        watched(9.0, Gains::PAPER_TUNED),
        crate::Outcome::Healthy { .. }
    ));
    assert!(matches!(watched(0.0, BOLD), crate::Outcome::Healthy { .. }));
}
