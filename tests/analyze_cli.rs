//! `laser analyze` and `laser bench` from the command line.

use approx::assert_relative_eq;
use serde_json::Value;

use crate::support::{MARGIN_KEYS, STEP_KEYS, laser, laser_json, repo_root, scratch};

fn num(v: &Value, path: &str) -> f64 {
    let mut cur = v;
    for key in path.split('.') {
        cur = &cur[key];
    }
    cur.as_f64()
        .unwrap_or_else(|| panic!("{path} is not a number: {cur}"))
}

/// Asserts that a failed run printed exactly one line naming `needle`.
fn assert_one_line_error(args: &[&str], needle: &str) {
    let out = laser(args);
    assert!(!out.status.success(), "laser {args:?} should fail");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    assert!(err.contains(needle), "{err:?} does not name {needle:?}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn tuned_gains_reproduce_python_control_figures() {
    // Values of the "computed with python-control 0.10" table in docs/paper.md.
    let a = laser_json(&["analyze", "--json"]);
    assert_eq!(a["axis"], "yaw");
    assert_relative_eq!(
        num(&a, "plant.velocity_step.steady_state"),
        31.479,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "plant.velocity_step.rise_time_s"),
        0.1098,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "plant.velocity_step.settling_time_s"),
        0.1983,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "plant.velocity_impulse.peak"),
        580.2,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "plant.velocity_impulse.peak_time_s"),
        0.00664,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "plant.open_loop_margins.gain_margin_db"),
        -16.82,
        epsilon = 0.05
    );
    assert_relative_eq!(
        num(&a, "plant.open_loop_margins.phase_crossover_hz"),
        14.17,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "plant.open_loop_margins.phase_margin_deg"),
        -28.37,
        epsilon = 0.1
    );
    assert_relative_eq!(
        num(&a, "plant.open_loop_margins.gain_crossover_hz"),
        36.95,
        max_relative = 5e-3
    );
    assert_eq!(a["closed_loop"]["stable"], true);
    assert_relative_eq!(
        num(&a, "closed_loop.step.rise_time_s"),
        0.01206,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "closed_loop.step.settling_time_s"),
        0.2372,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "closed_loop.step.overshoot_pct"),
        8.226,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "closed_loop.step.peak"),
        1.0823,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "closed_loop.margins.gain_margin_db"),
        14.05,
        epsilon = 0.05
    );
    assert_relative_eq!(
        num(&a, "closed_loop.margins.phase_crossover_hz"),
        51.33,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "closed_loop.margins.phase_margin_deg"),
        60.36,
        epsilon = 0.1
    );
    assert_relative_eq!(
        num(&a, "closed_loop.margins.gain_crossover_hz"),
        14.73,
        max_relative = 5e-3
    );
    assert_eq!(a["closed_loop"]["poles"].as_array().map(Vec::len), Some(6));
    assert_eq!(a["delay_ms"], 0.0);
    assert_eq!(a["margins_with_delay"], a["closed_loop"]["margins"]);
}

#[test]
fn hardware_gains_reproduce_python_control_figures() {
    let a = laser_json(&[
        "analyze", "--json", "--kp", "0.033", "--ki", "0.0495", "--kd", "7.59e-4", "--n", "1",
    ]);
    assert_relative_eq!(
        num(&a, "closed_loop.step.rise_time_s"),
        0.02747,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "closed_loop.step.settling_time_s"),
        0.5454,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "closed_loop.step.overshoot_pct"),
        62.50,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "closed_loop.step.peak"),
        1.6250,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "closed_loop.margins.gain_margin_db"),
        11.95,
        epsilon = 0.05
    );
    assert_relative_eq!(
        num(&a, "closed_loop.margins.phase_crossover_hz"),
        13.63,
        max_relative = 5e-3
    );
    assert_relative_eq!(
        num(&a, "closed_loop.margins.phase_margin_deg"),
        17.85,
        epsilon = 0.1
    );
    assert_relative_eq!(
        num(&a, "closed_loop.margins.gain_crossover_hz"),
        6.60,
        max_relative = 5e-3
    );
}

#[test]
fn json_has_exactly_the_documented_shape() {
    let a = laser_json(&["analyze", "--json", "--axis", "pitch"]);
    assert_eq!(a["axis"], "pitch");
    for key in ["kp", "ki", "kd", "n"] {
        assert!(a["gains"][key].is_f64(), "gains.{key}");
    }
    for step in [&a["plant"]["velocity_step"], &a["closed_loop"]["step"]] {
        for key in STEP_KEYS {
            assert!(step[key].is_f64(), "{key} in {step}");
        }
    }
    for m in [
        &a["plant"]["open_loop_margins"],
        &a["closed_loop"]["margins"],
        &a["margins_with_delay"],
    ] {
        for key in MARGIN_KEYS {
            assert!(m[key].is_f64(), "{key} in {m}");
        }
    }
    assert!(a["plant"]["velocity_impulse"]["peak"].is_f64());
    assert!(a["plant"]["velocity_impulse"]["peak_time_s"].is_f64());
    for pole in a["closed_loop"]["poles"].as_array().expect("poles") {
        assert_eq!(pole.as_array().map(Vec::len), Some(2));
    }
}

#[test]
fn unstable_loop_reports_no_step() {
    // Ten times the tuned Kp and Kd destabilise the loop.
    let a = laser_json(&["analyze", "--json", "--kp", "0.375", "--kd", "0.016"]);
    assert_eq!(a["closed_loop"]["stable"], false);
    assert!(a["closed_loop"]["step"].is_null());
    assert!(num(&a, "closed_loop.margins.gain_margin_db") < 0.0);
    let poles = a["closed_loop"]["poles"].as_array().expect("poles");
    assert!(poles.iter().any(|p| p[0].as_f64().expect("re") > 0.0));
}

#[test]
fn sensor_delay_lowers_the_phase_margin_by_w_t() {
    let a = laser_json(&["analyze", "--json", "--delay-ms", "5"]);
    let pm = num(&a, "closed_loop.margins.phase_margin_deg");
    let wc = num(&a, "closed_loop.margins.gain_crossover_hz") * 2.0 * std::f64::consts::PI;
    let pm_delay = num(&a, "margins_with_delay.phase_margin_deg");
    assert_relative_eq!(pm_delay, pm - (wc * 5e-3).to_degrees(), epsilon = 1e-6);
    assert!(
        num(&a, "margins_with_delay.gain_margin_db")
            < num(&a, "closed_loop.margins.gain_margin_db")
    );
    assert!(
        num(&a, "margins_with_delay.phase_crossover_hz")
            < num(&a, "closed_loop.margins.phase_crossover_hz")
    );
    assert_eq!(a["delay_ms"], 5.0);
}

#[test]
fn report_puts_paper_values_beside_computed_ones() {
    let out = laser(&["analyze"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    let line = |label: &str, section: &str| {
        let start = text
            .find(section)
            .unwrap_or_else(|| panic!("no {section} in\n{text}"));
        text[start..]
            .lines()
            .find(|l| l.trim_start().starts_with(label))
            .unwrap_or_else(|| panic!("no {label} in\n{text}"))
            .to_owned()
    };
    let pm = line("phase margin (deg)", "Closed loop");
    assert!(pm.contains("60.36") && pm.contains("120"), "{pm}");
    let rise = line("rise time", "Closed loop");
    assert!(
        rise.contains("0.01206") && rise.contains("0.0119"),
        "{rise}"
    );
    let gm = line("gain margin (dB)", "Open-loop");
    assert!(gm.contains("-16.82") && gm.contains("-16.9"), "{gm}");
    let hw = laser(&[
        "analyze", "--kp", "0.033", "--ki", "0.0495", "--kd", "7.59e-4", "--n", "1",
    ]);
    let hw = String::from_utf8_lossy(&hw.stdout);
    assert!(hw.contains("Experiment"), "{hw}");
    assert!(hw.contains("62.5") && hw.contains("62"), "{hw}");
}

#[test]
fn another_parameter_file_changes_the_result() {
    let dir = scratch("other_params");
    let text = std::fs::read_to_string(repo_root().join("config/paper.toml")).expect("paper.toml");
    let path = dir.join("heavy.toml");
    std::fs::write(
        &path,
        text.replacen("j_kg_m2 = 1.1e-5", "j_kg_m2 = 2.2e-5", 1),
    )
    .expect("write");
    let path = path.to_str().expect("utf-8 path");
    let heavy = laser_json(&["analyze", "--json", "--config", path]);
    let paper = laser_json(&["analyze", "--json"]);
    // Doubling J lowers the mechanical corner: slower speed step.
    assert!(
        num(&heavy, "plant.velocity_step.rise_time_s")
            > num(&paper, "plant.velocity_step.rise_time_s")
    );
    // Pitch still has the paper's parameters.
    let pitch = laser_json(&["analyze", "--json", "--config", path, "--axis", "pitch"]);
    assert_eq!(pitch["plant"], paper["plant"]);
    let report = laser(&["analyze", "--config", path]);
    assert!(String::from_utf8_lossy(&report.stdout).contains("differ from the paper"));
}

#[test]
fn bad_config_files_are_named_in_one_line() {
    let dir = scratch("bad_configs");
    let text = std::fs::read_to_string(repo_root().join("config/paper.toml")).expect("paper.toml");
    let cases = [
        (
            "unknown.toml",
            text.replacen("la_h", "la_henry", 1),
            "la_henry",
        ),
        (
            "missing.toml",
            text.replacen("kt_nm_per_a = 0.0678", "", 1),
            "kt_nm_per_a",
        ),
        (
            "negative.toml",
            text.replacen("ra_ohm = 1.3", "ra_ohm = -1.3", 1),
            "yaw.plant.ra_ohm",
        ),
        (
            "nan.toml",
            text.replacen("amp_gain = 3.1", "amp_gain = nan", 1),
            "yaw.plant.amp_gain",
        ),
        (
            "syntax.toml",
            text.replacen("[yaw.plant]", "[yaw.plant", 1),
            "syntax.toml",
        ),
        (
            "badgain.toml",
            text.replacen("ki = 0.139", "ki = -0.139", 1),
            "yaw.gains.ki",
        ),
    ];
    for (name, body, needle) in cases {
        let path = dir.join(name);
        std::fs::write(&path, body).expect("write");
        let path = path.to_str().expect("utf-8 path");
        assert_one_line_error(&["analyze", "--config", path], needle);
        assert_one_line_error(&["analyze", "--config", path], name);
    }
    assert_one_line_error(
        &["analyze", "--config", "/nonexistent/params.toml"],
        "/nonexistent/params.toml",
    );
}

#[test]
fn bad_gains_and_axes_are_refused_in_one_line() {
    assert_one_line_error(&["analyze", "--kp", "nan"], "kp");
    assert_one_line_error(&["analyze", "--ki", "-0.5"], "ki");
    assert_one_line_error(&["analyze", "--kd", "abc"], "--kd");
    assert_one_line_error(&["analyze", "--n", "0"], "n = 0");
    assert_one_line_error(&["analyze", "--kp", "inf"], "kp");
    assert_one_line_error(&["analyze", "--axis", "roll"], "roll");
    assert_one_line_error(&["analyze", "--delay-ms", "-3"], "delay_ms");
    assert_one_line_error(
        &["analyze", "--kp", "0", "--ki", "0", "--kd", "0"],
        "all zero",
    );
}

#[test]
fn bad_choices_are_refused_in_one_line_that_names_the_choices() {
    assert_one_line_error(
        &["analyze", "--axis", "roll"],
        "[possible values: yaw, pitch]",
    );
    assert_one_line_error(
        &["analyze", "--profile", "fast"],
        "[possible values: paper, dspace, webcam]",
    );
    assert_one_line_error(
        &["analyze", "--base", "csv:imu.csv"],
        "a measured series is for laser simulate --base csv:FILE",
    );
    assert_one_line_error(&["analyze", "--base", "wobble"], "a base profile is still");
}

#[test]
fn bench_reports_each_figure() {
    // OpenCV's camera figures beside ours, with the tests' Python.
    let python = crate::support::python();
    let figures = laser_json(&[
        "bench", "--json", "--rounds", "3", "--quick", "--python", &python,
    ]);
    let figures = figures.as_array().expect("a list of figures");
    let names: Vec<&str> = figures.iter().filter_map(|f| f["name"].as_str()).collect();
    for wanted in [
        "simulate: axis-steps per second on one core",
        "twin loop: wake-up lateness at 1 kHz, p99",
        "bus: states lost at 1 kHz to another session (TCP loopback)",
        "bus: state latency from its timestamp, p99",
        "bridge: latency datagram to bus at 10 kHz, p99",
        "bridge: request to hardware echo through the bridge, p99",
        "tune: pidtune of one axis, 5 ms delay",
        "guard: check one gain change (5 ms delay)",
        "ssh: the same with 20 sessions at 20 fps (worse of 2)",
        "ssh: bytes per session per second (80x24, 20 fps)",
        "fleet: units at 200 Hz on one router, no loss, frames < 2 ms",
        "camera: find the dot in a 640x480 frame",
        "camera: the same, JPEG quality 80, RMS",
        "dashboard: terminal output of the camera view at 80x24, 5 previews/s",
        "camera, OpenCV in Python: decode a 640x480 JPEG (q80) and find the dot",
        "camera: OpenCV's time over ours, decode and find, 1280x720 JPEG",
        "camera: our centre's RMS error over OpenCV's, JPEG quality 80",
        "fleet: router CPU per unit at that count",
        "foxglove: states per second to each of ten clients, the slowest",
        "report: a 60 s session at 1 kHz (24 steps, both axes identified) to HTML",
        "plot: one Bode plot of the loop to SVG (900 x 600)",
    ] {
        assert!(names.contains(&wanted), "{wanted} missing from {names:?}");
    }
    // Bytes counted, not timed: the camera view fits an SSH session.
    for f in figures.iter().filter(|f| {
        f["name"]
            .as_str()
            .is_some_and(|n| n.contains("of the camera view"))
    }) {
        assert!(f["median"].as_f64().is_some_and(|v| v < 100.0), "{f}");
    }
    for f in figures {
        let unit = f["unit"].as_str().unwrap_or("");
        assert!(
            [
                "us", "ms", "KB/s", "msg/s", "steps/s", "msg", "x", "fps", "units", "% core",
                "points", "madd", "px"
            ]
            .contains(&unit),
            "{f}"
        );
        let better = f["better"].as_str().unwrap_or("");
        assert!(["lower", "higher"].contains(&better), "{f}");
        // Counts (lost messages, units that passed in a debug build) may
        // be 0; everything else was measured.
        let floor = if unit == "msg" || unit == "units" {
            0.0
        } else {
            f64::MIN_POSITIVE
        };
        assert!(f["median"].as_f64().is_some_and(|v| v >= floor), "{f}");
        assert!(f["target"].as_f64().is_some_and(|t| t >= 0.0), "{f}");
        assert!(f["name"].as_str().is_some_and(|n| !n.is_empty()), "{f}");
    }
}

#[test]
fn simulate_agrees_with_analyze_on_the_paper_profile() {
    let sim = laser_json(&[
        "simulate",
        "--json",
        "--step-cm",
        "0.5",
        "--duration",
        "1.5",
    ]);
    let lin = laser_json(&["analyze", "--json"]);
    for key in ["rise_time_s", "settling_time_s", "overshoot_pct"] {
        let (s, l) = (
            num(&sim, &format!("step.{key}")),
            num(&lin, &format!("closed_loop.step.{key}")),
        );
        assert_relative_eq!(s, l, max_relative = 0.01);
    }
    assert_relative_eq!(num(&sim, "step.steady_state"), 0.5, max_relative = 1e-9);
    assert_eq!(sim["timing"]["profile"], "paper");
}

#[test]
fn simulate_writes_every_plant_step_to_csv() {
    let dir = scratch("simulate_csv");
    let path = dir.join("run.csv");
    let p = path.to_str().expect("utf-8 path");
    let out = laser(&[
        "simulate",
        "--axis",
        "pitch",
        "--duration",
        "0.1",
        "--csv",
        p,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&path).expect("csv");
    let mut lines = text.lines();
    assert!(
        lines
            .next()
            .expect("header")
            .starts_with("t_s,aim_cm,dot_cm")
    );
    // 0.1 s at 10 kHz, both ends included.
    assert_eq!(lines.clone().count(), 1001);
    let last: Vec<&str> = lines.last().expect("rows").split(',').collect();
    assert_relative_eq!(last[0].parse::<f64>().expect("t"), 0.1, epsilon = 1e-9);
    assert_relative_eq!(last[1].parse::<f64>().expect("aim"), 15.65, epsilon = 1e-9);
}

#[test]
fn simulate_says_when_the_dot_leaves_the_screen() {
    let out = laser(&["simulate", "--profile", "webcam"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("left the screen"), "{text}");
    let j = laser_json(&["simulate", "--profile", "webcam", "--json"]);
    assert!(j["step"].is_null());
    assert!(j["left_screen_s"].as_f64().is_some_and(|t| t > 0.0));
}

#[test]
fn simulate_refuses_bad_input_in_one_line() {
    assert_one_line_error(&["simulate", "--profile", "fast"], "fast");
    assert_one_line_error(&["simulate", "--duration", "-1"], "duration_s");
    assert_one_line_error(&["simulate", "--step-cm", "40"], "aim_cm");
    assert_one_line_error(&["simulate", "--kd", "nan"], "kd");
}

#[test]
fn a_delay_beyond_the_delay_margin_is_reported_unstable_with_negative_margins() {
    // The webcam profile's delay (camera latency plus half the frame and
    // controller periods) against the tuned loop's 11.39 ms delay margin.
    let j = laser_json(&["analyze", "--json", "--delay-ms", "50.45"]);
    let d = &j["closed_loop_with_delay"];
    assert_eq!(d["stable"], false, "{d}");
    assert_eq!(d["unstable_poles"], 2, "{d}");
    let left = d["delay_left_ms"].as_f64().expect("delay left");
    assert_relative_eq!(left, 11.386 - 50.45, epsilon = 0.01);
    // PM at 14.73 Hz falls by 360 f T: 60.36 - 267.4 deg.
    let pm = d["margins"]["phase_margin_deg"].as_f64().expect("pm");
    assert_relative_eq!(pm, 60.363 - 360.0 * 14.726 * 0.05045, epsilon = 0.1);
    // The first phase crossing, where |L| > 1 (python-control on a Pade(14)
    // approximation: -11.107 dB at 4.1535 Hz).
    let gm = d["margins"]["gain_margin_db"].as_f64().expect("gm");
    assert_relative_eq!(gm, -11.107, epsilon = 0.01);
    assert_eq!(j["margins_with_delay"], d["margins"]);
    assert!(
        d["all"]["gain"].as_array().is_some_and(|g| g.len() >= 2),
        "{d}"
    );
    let out = laser(&["analyze", "--delay-ms", "50.45"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("UNSTABLE: the delay exceeds the delay margin (11.39 ms) by 39.06 ms"),
        "{text}"
    );
    // Inside the margin: stable, with the delay still in hand.
    let j = laser_json(&["analyze", "--json", "--delay-ms", "5"]);
    let d = &j["closed_loop_with_delay"];
    assert_eq!(d["stable"], true);
    assert_relative_eq!(
        d["delay_left_ms"].as_f64().expect("left"),
        6.386,
        epsilon = 0.01
    );
    assert_one_line_error(&["analyze", "--delay-ms", "1e12"], "delay");
}

#[test]
fn sampled_profiles_are_analyzed_exactly_beside_the_equivalent_delay() {
    // dspace with N = 1e4: python-control's c2d of the loop at 1 kHz with
    // the controller's recursion (twin/src/analysis/sampled.rs): stable,
    // |z| 0.99509, GM 15.71 dB at 71.14 Hz, PM 69.84 deg at 14.47 Hz.
    let a = laser_json(&["analyze", "--json", "--profile", "dspace", "--n", "1e4"]);
    let s = &a["closed_loop_sampled"];
    assert_eq!(s["stable"], true, "{s}");
    assert_relative_eq!(num(s, "max_pole_magnitude"), 0.995_091, epsilon = 1e-5);
    assert_relative_eq!(num(s, "margins.gain_margin_db"), 15.711, epsilon = 0.01);
    assert_relative_eq!(num(s, "margins.phase_margin_deg"), 69.842, epsilon = 0.01);
    assert_relative_eq!(num(s, "controller_rate_hz"), 1000.0, epsilon = 1e-9);
    // The webcam loop is periodic (ten frames per 333 controller samples)
    // and unstable with the tuned gains.
    let a = laser_json(&["analyze", "--json", "--profile", "webcam"]);
    let s = &a["closed_loop_sampled"];
    assert_eq!(s["stable"], false, "{s}");
    assert_eq!(s["frames_per_period"], 10);
    assert!(num(s, "margins.gain_margin_db") < 0.0, "{s}");
    let out = laser(&["analyze", "--profile", "webcam"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("Sampled loop, exact"), "{text}");
    assert!(text.contains("UNSTABLE"), "{text}");
    // The paper profile's loop is continuous: no sampled section.
    let a = laser_json(&["analyze", "--json", "--profile", "paper"]);
    assert!(a.get("closed_loop_sampled").is_none());
}

#[test]
fn simulate_bounds_every_value_from_outside() {
    assert_one_line_error(&["simulate", "--duration", "1e30"], "duration_s");
    assert_one_line_error(&["simulate", "--n", "1e12"], "n = 1000000000000");
    // A long run no longer keeps every step: 200 s of the paper profile
    // (2e6 steps) runs in bounded memory.
    let j = laser_json(&["simulate", "--json", "--duration", "200"]);
    assert!(j["step"]["settling_time_s"].as_f64().is_some(), "{j}");
}

#[test]
fn the_margins_over_the_units_the_uncertainty_allows_bracket_the_nominal_ones() {
    let dir = scratch("analyze-uncertainty");
    let paper = std::fs::read_to_string(repo_root().join("config/paper.toml")).expect("paper");
    // J known to 8 %, b to 10 %, the camera latency to 2 ms.
    let text = paper
        .replace(
            "[pitch.plant]",
            "[yaw.plant_std]\nj_kg_m2 = 8.8e-7\nb_nm_s_per_rad = 1.6e-4\n\n[pitch.plant]",
        )
        .replacen("[sim]", "[sim]\ncamera_latency_std_ms = 2.0", 1);
    let file = dir.join("uncertain.toml");
    std::fs::write(&file, &text).expect("write");
    let f = file.to_string_lossy();
    let args = [
        "analyze",
        "--config",
        &f,
        "--delay-ms",
        "5",
        "--uncertainty",
        "--samples",
        "200",
        "--json",
    ];
    let a = laser_json(&args);
    let u = &a["uncertainty"];
    assert_eq!(u["samples"], 200, "{u}");
    assert_eq!(u["confidence"], 0.95, "{u}");
    let p = u["p_unstable"].as_f64().expect("p_unstable");
    assert!((0.0..=1.0).contains(&p), "{u}");
    for name in [
        "phase_margin_deg",
        "gain_margin_db",
        "delay_margin_ms",
        "disk_alpha",
        "rise_time_s",
        "overshoot_pct",
    ] {
        let i = &u["intervals"][name];
        let (lo, hi) = (i["lo"].as_f64().expect("lo"), i["hi"].as_f64().expect("hi"));
        let nominal = i["nominal"].as_f64().expect("nominal");
        assert!(lo <= nominal && nominal <= hi && lo < hi, "{name}: {i}");
    }
    // The nominal phase margin is the analysis's with the delay.
    assert_eq!(
        u["intervals"]["phase_margin_deg"]["nominal"],
        a["closed_loop_with_delay"]["margins"]["phase_margin_deg"]
    );
    let worst = u["worst"]["phase_margin_deg"]
        .as_f64()
        .unwrap_or(f64::NEG_INFINITY);
    let lo = u["intervals"]["phase_margin_deg"]["lo"]
        .as_f64()
        .expect("lo");
    assert!(worst <= lo, "{u}");
    assert!(u["worst"]["params"]["j_kg_m2"].as_f64().is_some(), "{u}");
    // The same seed, the same units.
    assert_eq!(laser_json(&args)["uncertainty"], *u);
    // Nothing uncertain, or a std that is none: said, and nothing printed.
    assert_one_line_error(
        &["analyze", "--uncertainty"],
        "the parameter file says nothing is uncertain",
    );
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, text.replace("j_kg_m2 = 8.8e-7", "j_kg_m2 = -1")).expect("write");
    assert_one_line_error(
        &[
            "analyze",
            "--config",
            &bad.to_string_lossy(),
            "--uncertainty",
        ],
        "yaw.plant_std.j_kg_m2",
    );
}

#[test]
fn a_design_for_the_units_keeps_its_targets_for_them_and_analyze_agrees() {
    let dir = scratch("tune-robust");
    let paper = std::fs::read_to_string(repo_root().join("config/paper.toml")).expect("paper");
    let text = paper
        .replace(
            "[pitch.plant]",
            "[yaw.plant_std]\nj_kg_m2 = 1.2e-6\n\n[pitch.plant]",
        )
        .replacen("[sim]", "[sim]\ncamera_latency_std_ms = 1.0", 1);
    let file = dir.join("uncertain.toml");
    std::fs::write(&file, &text).expect("write");
    let f = file.to_string_lossy();
    let tune = [
        "tune",
        "--config",
        &f,
        "--delay-ms",
        "5",
        "--pm",
        "45",
        "--robust",
        "--samples",
        "150",
        "--json",
    ];
    let t = laser_json(&tune);
    assert_eq!(t["ok"], true, "{t}");
    let r = &t["robust"];
    assert!(r["met"].as_f64().expect("met") >= 0.95, "{r}");
    assert!(
        r["nominal"]["met"].as_f64().expect("nominal met") < 0.95,
        "{r}"
    );
    assert!(r["crossover_cost_pct"].as_f64().expect("cost") > 0.0, "{r}");
    assert_eq!(t["targets"]["pm_deg"], 45.0, "{t}");
    // `laser analyze --uncertainty` on the same units with these gains
    // gives the same intervals.
    let g = &t["gains"];
    let num = |k: &str| g[k].as_f64().expect(k).to_string();
    let (kp, ki, kd, n) = (num("kp"), num("ki"), num("kd"), num("n"));
    let a = laser_json(&[
        "analyze",
        "--config",
        &f,
        "--delay-ms",
        "5",
        "--kp",
        &kp,
        "--ki",
        &ki,
        "--kd",
        &kd,
        "--n",
        &n,
        "--uncertainty",
        "--samples",
        "150",
        "--json",
    ]);
    assert_eq!(a["uncertainty"]["intervals"], r["intervals"], "{a}");
    // In words: what it keeps, for how many, and what it costs.
    let out = laser(&tune[..tune.len() - 1]);
    let words = String::from_utf8_lossy(&out.stdout);
    assert!(
        words.contains("of its crossover") && words.contains("worst unit"),
        "{words}"
    );
    assert!(
        words.contains("j_kg_m2") && words.contains("delay_ms"),
        "{words}"
    );
    // Nothing uncertain; SIMC; a confidence without --robust: said.
    assert_one_line_error(
        &["tune", "--robust"],
        "the parameter file says nothing is uncertain",
    );
    assert_one_line_error(
        &["tune", "--config", &f, "--robust", "--method", "simc"],
        "use --method pidtune or max-bandwidth",
    );
    assert_one_line_error(
        &["tune", "--config", &f, "--robust", "--confidence", "1.5"],
        "confidence",
    );
    let out = laser(&["tune", "--confidence", "0.9"]);
    assert!(!out.status.success());
}

#[test]
fn the_step_over_the_units_spreads_about_the_nominal_one_with_its_envelope() {
    let dir = scratch("simulate-uncertainty");
    let paper = std::fs::read_to_string(repo_root().join("config/paper.toml")).expect("paper");
    // A 1 kHz controller and a camera 5 ms late, J known to 10 %, the
    // latency to 1 ms.
    let text = paper
        .replace(
            "[pitch.plant]",
            "[yaw.plant_std]\nj_kg_m2 = 1.5e-6\n\n[pitch.plant]",
        )
        .replacen(
            "profile = \"paper\"",
            "profile = \"dspace\"\ncamera_latency_ms = 5.0\ncamera_latency_std_ms = 1.0",
            1,
        );
    let file = dir.join("uncertain.toml");
    std::fs::write(&file, &text).expect("write");
    let f = file.to_string_lossy();
    let args = [
        "simulate",
        "--config",
        &f,
        "--duration",
        "1",
        "--uncertainty",
        "--samples",
        "30",
        "--json",
    ];
    let s = laser_json(&args);
    let u = &s["uncertainty"];
    assert_eq!(u["samples"], 30, "{u}");
    assert_eq!(u["with_metrics"], 30, "{u}");
    for name in [
        "rise_time_s",
        "settling_time_s",
        "overshoot_pct",
        "peak_time_s",
    ] {
        let i = &u["intervals"][name];
        let (lo, hi) = (i["lo"].as_f64().expect("lo"), i["hi"].as_f64().expect("hi"));
        let nominal = i["nominal"].as_f64().expect("nominal");
        assert!(lo <= nominal && nominal <= hi && lo < hi, "{name}: {i}");
        // The nominal unit's metrics are the run's own.
        assert_eq!(i["nominal"], s["step"][name], "{name}");
    }
    let e = &u["envelope"];
    let n = e["t_s"].as_array().expect("t_s").len();
    assert_eq!(n, 401);
    for key in ["nominal", "lo", "median", "hi"] {
        assert_eq!(e[key].as_array().expect(key).len(), n, "{key}");
    }
    // It ends at the step for every unit, spread on the way.
    let end = e["hi"][n - 1].as_f64().expect("end");
    assert!((end - 0.5).abs() < 0.01, "{end}");
    let widest = (0..n)
        .map(|k| e["hi"][k].as_f64().unwrap_or(0.0) - e["lo"][k].as_f64().unwrap_or(0.0))
        .fold(0.0, f64::max);
    assert!(widest > 0.001, "{widest}");
    assert_eq!(
        u["uncertain"],
        serde_json::json!(["j_kg_m2", "delay_ms"]),
        "{u}"
    );
    // The same seed, the same units; in words too.
    assert_eq!(laser_json(&args)["uncertainty"], *u);
    let out = laser(&args[..args.len() - 1]);
    let words = String::from_utf8_lossy(&out.stdout);
    assert!(
        words.contains("worst unit") && words.contains("envelope"),
        "{words}"
    );
    // Nothing uncertain, a base beside it, a budget past its bound: said.
    assert_one_line_error(
        &["simulate", "--uncertainty"],
        "the parameter file says nothing is uncertain",
    );
    let out = laser(&[
        "simulate",
        "--config",
        &f,
        "--uncertainty",
        "--base",
        "sine:axis=z,f=2,deg=1",
    ]);
    assert!(!out.status.success());
    assert_one_line_error(
        &[
            "simulate",
            "--config",
            &f,
            "--uncertainty",
            "--samples",
            "100000",
            "--duration",
            "100",
        ],
        "more than 2e9",
    );
}

/// Whether `file` is well-formed XML, by Python's own parser.
fn xml_ok(file: &std::path::Path) -> Result<(), String> {
    let out = std::process::Command::new(crate::support::python())
        .args([
            "-c",
            "import sys, xml.etree.ElementTree as E; E.parse(sys.argv[1])",
        ])
        .arg(file)
        .output()
        .map_err(|e| e.to_string())?;
    if out.status.success() {
        Ok(())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).into_owned())
    }
}

#[test]
fn the_loops_pictures_say_the_figures_analyze_gives() {
    let dir = scratch("plot");
    let bode = dir.join("bode.svg");
    let b = bode.to_string_lossy().into_owned();
    let _ = std::fs::remove_file(&bode);
    let out = laser(&["plot", "bode", "--delay-ms", "5", "-o", &b]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    xml_ok(&bode).expect("an SVG a parser reads");
    let text = std::fs::read_to_string(&bode).expect("svg");
    let a = laser_json(&["analyze", "--delay-ms", "5", "--json"]);
    let m = &a["closed_loop_with_delay"]["margins"];
    let pm = format!(
        "PM {:.1} deg at {:.2} Hz",
        m["phase_margin_deg"].as_f64().expect("pm"),
        m["gain_crossover_hz"].as_f64().expect("wc")
    );
    let gm = format!("GM {:.2} dB", m["gain_margin_db"].as_f64().expect("gm"));
    assert!(
        text.contains(&pm) && text.contains(&gm),
        "{pm} / {gm} not in the picture"
    );
    for words in [
        "frequency (Hz)",
        "|L| (dB)",
        "phase of L (deg)",
        "5 ms of delay",
    ] {
        assert!(text.contains(words), "{words}");
    }
    // The step, with its spread over the units the file allows.
    let paper = std::fs::read_to_string(repo_root().join("config/paper.toml")).expect("paper");
    let uncertain = dir.join("uncertain.toml");
    std::fs::write(
        &uncertain,
        paper.replace(
            "[pitch.plant]",
            "[yaw.plant_std]\nj_kg_m2 = 1.5e-6\n\n[pitch.plant]",
        ),
    )
    .expect("write");
    let step = dir.join("step.svg");
    let s = step.to_string_lossy().into_owned();
    let _ = std::fs::remove_file(&step);
    let u = uncertain.to_string_lossy().into_owned();
    let out = laser(&[
        "plot",
        "step",
        "--config",
        &u,
        "--uncertainty",
        "--samples",
        "20",
        "-o",
        &s,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    xml_ok(&step).expect("an SVG a parser reads");
    let text = std::fs::read_to_string(&step).expect("svg");
    assert!(
        text.contains("95 % of 20 units") && text.contains("time (s)"),
        "no band"
    );
    assert!(
        text.contains("overshoot 8.2 %"),
        "the paper's 8.2 % overshoot"
    );
    // A real browser draws it.
    if std::process::Command::new("chromium")
        .arg("--version")
        .output()
        .is_ok()
    {
        let png = dir.join("step.png");
        let _ = std::fs::remove_file(&png);
        let shot = std::process::Command::new("chromium")
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--window-size=900,600",
            ])
            .arg(format!("--screenshot={}", png.display()))
            .arg(format!("file://{}", step.display()))
            .output()
            .expect("chromium runs");
        assert!(
            shot.status.success(),
            "{}",
            String::from_utf8_lossy(&shot.stderr)
        );
        let size = std::fs::metadata(&png).map(|m| m.len()).unwrap_or(0);
        assert!(size > 10_000, "a screenshot of {size} bytes");
    } else {
        eprintln!("no chromium here: the picture was not opened in a browser");
    }
    // Every other kind, with the words that say what it shows.
    for (kind, words) in [
        // python-control: DC gain 31.479 rad/s, impulse peak 580.2 at 6.64 ms.
        ("open-step", "steady state 31.48 rad/s"),
        ("impulse", "peak 580.2 rad/s at 6.64 ms"),
        ("closed-bode", "-3 dB at"),
        ("sensitivity", "Ms 1.469"),
        ("nyquist", "unit circle"),
        ("poles", "-594.3+385.5j"),
    ] {
        let f = dir.join(format!("{kind}.svg"));
        let out = laser(&["plot", kind, "-o", &f.to_string_lossy(), "--force"]);
        assert!(
            out.status.success(),
            "{kind}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        xml_ok(&f).unwrap_or_else(|e| panic!("{kind}: {e}"));
        let text = std::fs::read_to_string(&f).expect("svg");
        assert!(text.contains(words), "{kind}: {words} not in the picture");
    }
    // Another gain set drawn over the first, in its own colour.
    let hardware = dir.join("hardware.toml");
    std::fs::write(
        &hardware,
        paper.replacen(
            "kp = 0.0375\nki = 0.139\nkd = 0.0016\nn = 343.64",
            "kp = 0.033\nki = 0.0495\nkd = 0.000759\nn = 1.0",
            1,
        ),
    )
    .expect("write");
    let text = std::fs::read_to_string(&hardware).expect("read");
    assert!(
        text.contains("kp = 0.033"),
        "the paper file has a [yaw.gains] table"
    );
    let both = dir.join("both.svg");
    let out = laser(&[
        "plot",
        "step",
        "--compare",
        &hardware.to_string_lossy(),
        "--duration",
        "1",
        "-o",
        &both.to_string_lossy(),
        "--force",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&both).expect("svg");
    assert!(
        text.contains("hardware: Kp 0.033 Ki 0.0495"),
        "the second set's legend"
    );
    assert!(
        text.contains("Kp 0.0375 Ki 0.139"),
        "the first set's legend"
    );
    assert!(
        text.contains("overshoot 62.5 %") && text.contains("overshoot 8.2 %"),
        "both marked"
    );
    assert!(
        text.to_uppercase().contains("#D62728"),
        "the second set's red"
    );
    // The paper's figures, each with what the paper printed beside what
    // is computed (python-control's figures: docs/paper.md).
    let figs = dir.join("figs");
    let _ = std::fs::remove_dir_all(&figs);
    let f = figs.to_string_lossy().into_owned();
    let out = laser(&["plot", "--paper", "-o", &f]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for (n, paper, computed) in [
        ("13", "peak 31.65 rad/s", "rise 0.1098 s, settling 0.1983 s"),
        ("14", "peak 585 rad/s", "peak 580.2 rad/s at 0.00664 s"),
        (
            "15",
            "GM -16.9 dB",
            "GM -16.82 dB at 14.17 Hz, PM -28.37 deg at 36.95 Hz",
        ),
        (
            "16",
            "overshoot 8.47 %",
            "rise 0.0121 s, settling 0.2372 s, overshoot 8.23 %",
        ),
        (
            "17",
            "PM 120 deg",
            "GM 14.05 dB at 51.33 Hz, PM 60.36 deg at 14.73 Hz",
        ),
        ("22", "overshoot 62 %", "overshoot 62.50 %, peak 1.625"),
        (
            "23",
            "PM 17 deg",
            "GM 11.95 dB at 13.63 Hz, PM 17.85 deg at 6.60 Hz",
        ),
    ] {
        let file = figs.join(format!("fig{n}.svg"));
        xml_ok(&file).unwrap_or_else(|e| panic!("fig{n}: {e}"));
        let text = std::fs::read_to_string(&file).expect("svg");
        // docs/report.md shows these: they are what the tool draws now
        // (`laser plot --paper -o docs/figures --force` brings them up to
        // date).
        let shown = std::fs::read_to_string(repo_root().join(format!("docs/figures/fig{n}.svg")))
            .expect("docs/figures");
        assert!(shown == text, "docs/figures/fig{n}.svg is out of date");
        assert!(text.contains(paper), "fig{n}: {paper}");
        assert!(text.contains(computed), "fig{n}: {computed}");
    }
    assert_one_line_error(&["plot", "--paper", "-o", &f], "exists: give --force");
    // A file that is there, a name that is not SVG, a silly size: said.
    assert_one_line_error(&["plot", "step", "-o", &s], "exists: give --force");
    assert_one_line_error(&["plot", "step", "-o", "x.jpg"], "writes SVG or PNG");
    // On a moving base, the step drawn over the still base's: the dot
    // shakes about the aim point.
    let moving = dir.join("moving.svg");
    let out = laser(&[
        "plot",
        "step",
        "--base",
        "sine:axis=z,f=2,deg=1",
        "--duration",
        "1",
        "-o",
        &moving.to_string_lossy(),
        "--force",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    xml_ok(&moving).expect("an SVG a parser reads");
    let text = std::fs::read_to_string(&moving).expect("svg");
    assert!(
        text.contains("on the moving base (sine:axis=z,f=2,deg=1)") && text.contains("Kp 0.0375"),
        "both steps in the legend"
    );
    assert_one_line_error(
        &[
            "plot",
            "bode",
            "--base",
            "sine:axis=z,f=2,deg=1",
            "-o",
            "b.svg",
        ],
        "only the step is drawn on a moving base",
    );
    // As PNG: images of the size asked with the curves and words on them
    // (read back with OpenCV).
    let pngs = dir.join("pngs");
    let _ = std::fs::remove_dir_all(&pngs);
    let out = laser(&["plot", "--paper", "--png", "-o", &pngs.to_string_lossy()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bode_png = dir.join("bode.png");
    let out = laser(&[
        "plot",
        "bode",
        "-o",
        &bode_png.to_string_lossy(),
        "--force",
        "--width",
        "640",
        "--height",
        "480",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let look = std::process::Command::new(crate::support::python())
        .args([
            "-c",
            "import sys, cv2, numpy as np\n\
             for f in sys.argv[1:]:\n    \
             i = cv2.imread(f)\n    \
             print(f, i.shape[1], i.shape[0], float(np.mean(np.any(i < 200, axis=2))))",
        ])
        .arg(&bode_png)
        .args(
            (["13", "14", "15", "16", "17", "22", "23"]).map(|n| pngs.join(format!("fig{n}.png"))),
        )
        .output()
        .expect("python runs");
    assert!(
        look.status.success(),
        "{}",
        String::from_utf8_lossy(&look.stderr)
    );
    let seen = String::from_utf8_lossy(&look.stdout);
    assert_eq!(seen.lines().count(), 8, "{seen}");
    for line in seen.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        let size = if line.contains("bode.png") {
            ["640", "480"]
        } else {
            ["900", "600"]
        };
        assert_eq!(&w[1..3], &size, "{line}");
        let inked: f64 = w[3].parse().expect("a share");
        assert!((0.01..0.5).contains(&inked), "{line}: not a drawn picture");
    }
    assert_one_line_error(
        &["plot", "bode", "-o", &b, "--force", "--width", "5"],
        "must be from 100 to 20000",
    );
}
