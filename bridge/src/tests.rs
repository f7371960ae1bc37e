//! The bridge's pure parts: decoders, sources, the follower, the emulator.

use std::time::Duration;

use twin::Axis;
use twin::bus::hw::Presence;

use crate::decode::{json_line, to_bytes};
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
    assert!(src.take(t(1), amp(1.0)).is_ok());
    assert_eq!(src.presence(t(1)), Presence::Live);
    assert!(
        matches!(src.take(t(1), amp(1.0)), Err(Refusal::OutOfOrder { .. })),
        "repeated"
    );
    assert!(
        matches!(src.take(t(1), amp(0.5)), Err(Refusal::OutOfOrder { .. })),
        "backwards"
    );
    assert!(
        src.take(t(1), json_line(b"nonsense").map(|s| vec![s]))
            .is_err()
    );
    assert_eq!(src.presence(t(3)), Presence::Stale);
    assert!(src.take(t(3), amp(2.0)).is_ok());
    assert_eq!(src.presence(t(3)), Presence::Live);
    // A flood: 100 a second at most (a second's burst).
    let mut flooded = 0;
    for k in 0..500 {
        if matches!(
            src.take(t(4), amp(3.0 + f64::from(k) * 1e-3)),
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
    let centre = config.screen.centre_cm();
    let (mut sq_res, mut sq_meas, mut px_worst) = (0.0, 0.0, 0.0f64);
    for k in 0..10 {
        // A 1 cm step every 0.1 s, back and forth.
        let aim = if k % 2 == 0 { centre + 1.0 } else { centre };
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
