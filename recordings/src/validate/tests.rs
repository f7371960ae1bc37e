//! Validation of synthetic sessions: a twin and a gimbal (a second
//! simulation of the same plant, following the twin's aim point a little
//! late), with their stamps, and receive times as a loaded machine would
//! give them.

use std::path::PathBuf;

use approx::assert_relative_eq;
use laser_bus::hw::{HwAmp, HwCamera};
use laser_bus::{Mode, StateMsg, TwinInfo};
use twin::rng::Rng;
use twin::sim::Sim;
use twin::{Axis, Config, Gains};

use super::{Gathered, ValidateError, ValidateOptions, Validation, validate, validate_gathered};
use crate::{Incoming, RecordOptions, Recorder, Recording};

/// Receive times start here, ns since the epoch.
const T0_NS: f64 = 1.8e18;
/// The hardware clock reads this much more than the twin's, s.
const HW_AHEAD_S: f64 = 1000.0;
/// The camera delivers a frame this long after capturing it, s.
const CAMERA_LATENCY_S: f64 = 0.033;

/// A session's messages. `delay(k)` is the extra receive delay of the k-th
/// message, s (the recording machine's load); the gimbal follows the
/// twin's aim point 5 ms late; `gains_at` changes the yaw gains then.
struct Session {
    unit: &'static str,
    delay: fn(u64) -> f64,
    steps: Vec<(f64, f64)>,
    gains_at: Option<(f64, Gains)>,
    info_at_start: bool,
    camera: bool,
    /// Every twin state reaches the recorder this much later (a busy
    /// publisher), s.
    twin_late_s: f64,
}

impl Session {
    fn new(delay: fn(u64) -> f64) -> Self {
        Self {
            unit: "gm6",
            delay,
            steps: vec![(1.0, 1.0)],
            gains_at: None,
            info_at_start: true,
            camera: true,
            twin_late_s: 0.0,
        }
    }

    fn messages(&self) -> Vec<Incoming> {
        let config = Config::default();
        let mut twin = Sim::new(&config).expect("twin");
        let mut gimbal = Sim::new(&config).expect("gimbal");
        let center = config.screen.center_cm();
        let (mut out, mut k) = (Vec::new(), 0u64);
        let mut push = |key: &str, json: Vec<u8>, stamp_s: f64, latency_s: f64| {
            let log_s = stamp_s + latency_s + (self.delay)(k);
            k += 1;
            out.push(Incoming {
                key: format!("laser/{}/{key}", self.unit),
                payload: json,
                log_time_ns: (T0_NS + log_s * 1e9) as u64,
                publish_time_ns: 0,
            });
        };
        let info = |t_s: f64, config: &Config| {
            let info = TwinInfo {
                unit: self.unit.into(),
                version: "test".into(),
                mode: Mode::Running,
                t_s,
                state_rate_hz: 200.0,
                diverged: false,
                delay_ms: 0.0,
                timing: config.sim.resolve().expect("timing"),
                config: *config,
                model: laser_bus::ModelInfo::default(),
            };
            serde_json::to_vec(&info).expect("json")
        };
        if self.info_at_start {
            push("twin/info", info(0.0, &config), 0.0, 0.001);
        }
        let mut aims = vec![center; 1];
        let mut frame = 0;
        for step in 0..30_000u64 {
            let t = step as f64 * 1e-4;
            for &(at, size) in &self.steps {
                if step == (at * 1e4).round() as u64 {
                    twin.set_aim(Axis::Yaw, center + size).expect("aim");
                }
            }
            if let Some((at, g)) = self.gains_at
                && step == (at * 1e4).round() as u64
            {
                twin.set_gains(Axis::Yaw, g).expect("gains");
                let mut c = config;
                c.yaw.gains = g;
                push("twin/info", info(t, &c), t, 0.001);
            }
            // The gimbal gets the twin's aim point 5 ms late.
            aims.push(twin.aim_cm(Axis::Yaw));
            let lagged = aims[aims.len().saturating_sub(51)];
            gimbal.set_aim(Axis::Yaw, lagged).expect("aim");
            if step % 50 == 0 {
                let msg = StateMsg::new(step / 50, Mode::Running, &twin.state());
                push(
                    "twin/state",
                    serde_json::to_vec(&msg).expect("json"),
                    t,
                    0.001 + self.twin_late_s,
                );
            }
            if step % 10 == 0 {
                let g = gimbal.state().yaw;
                let amp = HwAmp {
                    t_s: t + HW_AHEAD_S,
                    v_cmd: g.v_c,
                    v_out: g.v_pwm,
                    current_a: g.current_a,
                    omega_rad_s: g.omega_rad_s,
                };
                push(
                    "hw/amp/yaw",
                    serde_json::to_vec(&amp).expect("json"),
                    t,
                    0.0005,
                );
            }
            if self.camera && step % 333 == 0 {
                frame += 1;
                let s = gimbal.state();
                let cam = HwCamera {
                    t_s: t + HW_AHEAD_S,
                    frame,
                    x_px: s.yaw.measured_px,
                    y_px: s.pitch.measured_px,
                    found: true,
                };
                let json = serde_json::to_vec(&cam).expect("json");
                push("hw/camera", json, t, CAMERA_LATENCY_S + 0.0005);
            }
            twin.step();
            gimbal.step();
        }
        out
    }

    fn recording(&self, name: &str) -> Recording {
        let dir = std::env::temp_dir().join(format!("laser-validate-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp dir");
        let path: PathBuf = dir.join(name);
        let mut msgs = self.messages();
        msgs.sort_by_key(|m| m.log_time_ns);
        let mut r = Recorder::create(&path, &RecordOptions::default()).expect("create");
        for m in &msgs {
            r.write(m).expect("write");
        }
        r.finish().expect("finish");
        Recording::open(&path, true).expect("read back")
    }
}

fn options() -> ValidateOptions {
    ValidateOptions {
        unit: None,
        min_step_cm: 0.2,
        model: None,
    }
}

fn run(s: &Session, name: &str) -> Validation {
    validate(&s.recording(name), &options()).expect("validates")
}

/// Up to 40 ms more, scattered: a machine busy with other work.
fn loaded(k: u64) -> f64 {
    0.040 * Rng::new(k).unit()
}

#[test]
fn twin_metrics_come_from_sim_time_whatever_the_load() {
    let quiet = run(&Session::new(|_| 0.0), "quiet.mcap");
    let busy = run(&Session::new(loaded), "busy.mcap");
    assert_eq!(quiet.tests.len(), 1, "{quiet:?}");
    assert_eq!(busy.tests.len(), 1, "{busy:?}");
    let (q, b) = (&quiet.tests[0], &busy.tests[0]);
    assert_eq!(
        q.twin, b.twin,
        "the twin's metrics do not see the receive times"
    );
    let twin = q.twin.expect("twin metrics");
    // docs/paper.md (python-control): rise 0.01206 s, overshoot 8.226 % for the
    // tuned gains; the states come at 200 Hz (interpolated).
    assert_relative_eq!(twin.rise_time_s.expect("rise"), 0.01206, epsilon = 1e-3);
    assert_relative_eq!(twin.overshoot_pct, 8.226, epsilon = 0.5);
    assert_eq!(q.gains, Some(Gains::PAPER_TUNED));
    assert_eq!(q.ended_by, "end of data");
    // The real response: the same plant 5 ms late, seen at 30 fps.
    let (qr, br) = (q.real.expect("real"), b.real.expect("real"));
    assert_relative_eq!(qr.overshoot_pct, br.overshoot_pct, epsilon = 0.2);
    let (qf, bf) = (q.nrmse_pct.expect("fit"), b.nrmse_pct.expect("fit"));
    assert!(qf < 15.0, "same plant, 5 ms late: {qf} %");
    assert_relative_eq!(qf, bf, max_relative = 0.05);
}

#[test]
fn clocks_are_aligned_from_the_amplifiers_and_camera_latency_reported() {
    let v = run(&Session::new(|_| 0.0), "clocks.mcap");
    assert_eq!(v.aligned_from, "hw/amp");
    // The amplifiers' stamps lead by HW_AHEAD_S, their delivery 0.5 ms
    // less than the states' 1 ms.
    assert_relative_eq!(v.hw_clock_offset_s, HW_AHEAD_S + 0.0005, epsilon = 1e-6);
    let lat = v.camera_latency_ms.expect("camera latency");
    assert_relative_eq!(lat.median, CAMERA_LATENCY_S * 1e3, epsilon = 0.01);
    assert!(lat.frames > 80, "{lat:?}");
    let busy = run(&Session::new(loaded), "clocks-busy.mcap");
    assert_relative_eq!(busy.hw_clock_offset_s, v.hw_clock_offset_s, epsilon = 1e-3);
}

#[test]
fn a_gain_change_ends_the_window_and_later_steps_carry_the_new_gains() {
    let new = Gains {
        kp: 0.03,
        ..Gains::PAPER_TUNED
    };
    let s = Session {
        steps: vec![(0.5, 1.0), (2.0, -1.0)],
        gains_at: Some((1.2, new)),
        ..Session::new(|_| 0.0)
    };
    let v = run(&s, "gains.mcap");
    assert_eq!(v.tests.len(), 2, "{v:?}");
    assert_eq!(v.tests[0].ended_by, "gains changed");
    // From the last state before the step (0.495 s) to the change (1.2 s).
    assert_relative_eq!(v.tests[0].window_s, 0.705, epsilon = 1e-9);
    assert_eq!(v.tests[0].gains, Some(Gains::PAPER_TUNED));
    assert_eq!(v.tests[1].gains, Some(new));
    // From centre + 1 to centre - 1.
    assert_relative_eq!(v.tests[1].step_cm, -2.0, epsilon = 1e-9);
}

#[test]
fn steps_before_any_info_have_unknown_gains() {
    let s = Session {
        info_at_start: false,
        ..Session::new(|_| 0.0)
    };
    let v = run(&s, "noinfo.mcap");
    assert_eq!(v.tests.len(), 1);
    assert_eq!(v.tests[0].gains, None);
}

#[test]
fn bad_requests_and_missing_streams_are_refused_with_reasons() {
    let rec = Session::new(|_| 0.0).recording("refusals.mcap");
    for bad in [0.0, -1.0, f64::NAN] {
        let o = ValidateOptions {
            min_step_cm: bad,
            ..options()
        };
        assert!(matches!(
            validate(&rec, &o),
            Err(ValidateError::BadMinStep(_))
        ));
    }
    let o = ValidateOptions {
        unit: Some("other".into()),
        ..options()
    };
    let e = validate(&rec, &o).expect_err("no such unit");
    assert_eq!(
        e.to_string(),
        "no twin/state of unit other in the recording (it holds gm6)"
    );
    let no_camera = Session {
        camera: false,
        ..Session::new(|_| 0.0)
    };
    let e = validate(&no_camera.recording("nocam.mcap"), &options()).expect_err("no camera");
    assert!(e.to_string().contains("no hw/camera of unit gm6"), "{e}");
}

#[test]
fn units_are_not_mixed() {
    let a = Session::new(|_| 0.0).messages();
    let b = Session {
        unit: "gm7",
        steps: vec![(1.5, -2.0)],
        ..Session::new(|_| 0.0)
    }
    .messages();
    let dir = std::env::temp_dir().join(format!("laser-validate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let path = dir.join("two-units.mcap");
    let mut all: Vec<Incoming> = a.into_iter().chain(b).collect();
    all.sort_by_key(|m| m.log_time_ns);
    let mut r = Recorder::create(&path, &RecordOptions::default()).expect("create");
    for m in &all {
        r.write(m).expect("write");
    }
    r.finish().expect("finish");
    let rec = Recording::open(&path, true).expect("read");
    let e = validate(&rec, &options()).expect_err("two units");
    assert_eq!(
        e.to_string(),
        "the recording holds the units gm6, gm7: choose one with --unit"
    );
    let o = ValidateOptions {
        unit: Some("gm7".into()),
        ..options()
    };
    let v = validate(&rec, &o).expect("gm7");
    assert_eq!(v.tests.len(), 1);
    assert_relative_eq!(v.tests[0].step_cm, -2.0, epsilon = 1e-9);
}

#[test]
fn a_file_streamed_message_by_message_validates_as_the_whole_file_does() {
    let s = Session::new(|_| 0.0);
    let rec = s.recording("streamed.mcap");
    let whole = validate(&rec, &options()).expect("validates");
    let dir = std::env::temp_dir().join(format!("laser-validate-{}", std::process::id()));
    let mut stream = crate::read::Stream::open(&dir.join("streamed.mcap")).expect("open");
    let mut gathered = Gathered::new();
    while let Some(m) = stream.next_message() {
        let topic = stream.channel(m.channel).expect("channel").topic.clone();
        gathered.take(&topic, m.log_time_ns, &m.data);
    }
    let streamed = validate_gathered(gathered, &options()).expect("validates");
    assert_eq!(
        serde_json::to_string(&whole).expect("json"),
        serde_json::to_string(&streamed).expect("json")
    );
    assert!(!streamed.tests.is_empty());
}

#[test]
fn twin_states_that_always_arrive_late_still_give_the_real_response() {
    // The alignment then puts the real response 40 ms early: the frame
    // just before the step already shows it.
    let s = Session {
        twin_late_s: 0.040,
        ..Session::new(|_| 0.0)
    };
    let v = run(&s, "late.mcap");
    let t = &v.tests[0];
    let real = t.real.expect("real metrics");
    assert!(real.rise_time_s.is_some(), "{t:?}");
    assert!(t.nrmse_pct.expect("fit") < 50.0, "{t:?}");
}
