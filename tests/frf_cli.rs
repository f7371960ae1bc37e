//! `laser frf --source hw` on recordings of a simulated gimbal
//! (tests/python/frf_recording.py: the paper's plant and tuned gains at
//! 1 kHz, an aim excitation): margins unwrapped with a long delay and a
//! verdict, the plant measured through the excitation despite a torque
//! disturbance, and the model beside it with the same delay.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

use crate::support::{laser, laser_json, python, repo_root, scratch};

/// The measured PM of the recording without a disturbance and without a
/// delay, deg: the paper's 60.36 less the lag of the 1 kHz controller
/// (`laser frf` on it gives 57.61; docs/paper.md's loop at 1 kHz).
const PM_1KHZ_DEG: f64 = 57.6;

/// Writes a recording with frf_recording.py's `args`.
fn recording(dir: &Path, name: &str, args: &[&str]) -> PathBuf {
    let file = dir.join(name);
    let out = Command::new(python())
        .arg(repo_root().join("tests/python/frf_recording.py"))
        .arg("-o")
        .arg(&file)
        .args(args)
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    file
}

fn hw(file: &Path, extra: &[&str]) -> Value {
    let path = file.to_string_lossy();
    let mut args = vec!["frf", path.as_ref(), "--source", "hw", "--json"];
    args.extend(extra);
    laser_json(&args)
}

fn num(v: &Value, path: &[&str]) -> f64 {
    let x = path.iter().fold(v, |v, k| &v[*k]);
    x.as_f64().unwrap_or_else(|| panic!("{path:?} in {v}"))
}

#[test]
fn a_webcams_delay_makes_the_measured_loop_unstable_and_says_so() {
    let dir = scratch("frf-delay");
    let file = recording(&dir, "ms.mcap", &[]);
    // 50.45 ms (a webcam): 57.6 - 360 x 14.71 Hz x 0.05045 s = -209.6 deg
    // of phase margin, not the +149 deg it wraps to; two closed-loop poles
    // in the right half-plane (the model's count with the same delay).
    let r = hw(&file, &["--delay-ms", "50.45"]);
    let pm = num(&r, &["measured", "phase_margin_deg"]);
    assert!((pm - (-209.6)).abs() < 3.0, "measured PM {pm}");
    assert_eq!(r["measured"]["stable"], false, "{}", r["measured"]);
    assert_eq!(r["measured"]["unstable_poles"], 2, "{}", r["measured"]);
    assert!(num(&r, &["measured", "gain_margin_db"]) < 0.0);
    // The model beside it has that delay too: PM 60.36 - 267.45 deg.
    assert_eq!(num(&r, &["delay_ms"]), 50.45);
    let model_pm = num(&r, &["model", "phase_margin_deg"]);
    assert!((model_pm - (-207.09)).abs() < 0.1, "model PM {model_pm}");
    assert_eq!(r["model"]["stable"], false);
    assert_eq!(r["model"]["unstable_poles"], 2);
    assert!(num(&r, &["model", "gain_margin_db"]) < 0.0);
    // What the user reads.
    let path = file.to_string_lossy();
    let out = laser(&["frf", &path, "--source", "hw", "--delay-ms", "50.45"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(text.contains("delay 50.45 ms"), "{text}");
    assert!(text.contains("the measured loop is UNSTABLE"), "{text}");
    assert!(text.contains("the model's is unstable"), "{text}");

    // Without the delay both loops are stable and the PM is the 1 kHz
    // loop's.
    let r = hw(&file, &["--delay-ms", "0"]);
    let pm = num(&r, &["measured", "phase_margin_deg"]);
    assert!((pm - PM_1KHZ_DEG).abs() < 0.5, "measured PM {pm}");
    assert_eq!(r["measured"]["stable"], true);
    assert_eq!(num(&r, &["delay_ms"]), 0.0);
    // 11 ms: the model keeps 2.05 deg (docs/paper.md: delay margin 11.4 ms),
    // the 1 kHz loop has lost it; each column says so consistently.
    let r = hw(&file, &["--delay-ms", "11"]);
    let model_pm = num(&r, &["model", "phase_margin_deg"]);
    assert!((model_pm - 2.05).abs() < 0.1, "model PM {model_pm}");
    assert_eq!(r["model"]["stable"], true);
    let pm = num(&r, &["measured", "phase_margin_deg"]);
    assert!(pm < 0.0 && pm > -3.0, "measured PM {pm}");
    assert_eq!(r["measured"]["stable"], false);
    assert!(num(&r, &["measured", "gain_margin_db"]) < 0.0);
}

#[test]
fn a_torque_disturbance_does_not_bias_the_measured_plant() {
    // A 3.3 Hz torque and noise on the motor (a vibrating base): measured
    // against v_cmd itself the plant leaned toward the disturbance's path
    // and the PM read 2-4 deg; through the aim point it is the loop's.
    let dir = scratch("frf-disturbed");
    for (name, args) in [
        ("msd.mcap", &["--torque-dist", "1e-5"][..]),
        (
            "chd.mcap",
            &["--signal", "chirp", "--torque-dist", "1e-5"][..],
        ),
    ] {
        let file = recording(&dir, name, args);
        let r = hw(&file, &[]);
        let pm = num(&r, &["measured", "phase_margin_deg"]);
        assert!((pm - PM_1KHZ_DEG).abs() < 2.5, "{name}: measured PM {pm}");
        let fc = num(&r, &["measured", "crossover_hz"]);
        assert!((fc - 14.7).abs() < 0.5, "{name}: crossover {fc} Hz");
        assert_eq!(r["measured"]["stable"], true, "{name}: {}", r["measured"]);
        // The lines the disturbance swamps are shown, but not believed.
        let lines = r["lines"].as_array().expect("lines");
        let near_3_3 = lines
            .iter()
            .filter(|l| (num(l, &["freq_hz"]) - 3.3).abs() < 0.3)
            .collect::<Vec<_>>();
        assert!(!near_3_3.is_empty(), "{name}");
        for l in near_3_3 {
            let coherence = num(l, &["open", "coherence"]);
            assert!(coherence < twin::frf::MIN_COHERENCE, "{name}: {l}");
        }
    }
}

#[test]
fn a_gimbal_whose_clock_wanders_is_measured_against_its_command_and_says_so() {
    // The gimbal follows the aim point 0 to 20 ms late, the lag wandering
    // over 1.3 s: no line near the crossover is coherent with the aim as
    // placed on the hardware's clock, but the command and the speed are
    // with each other (nothing disturbs the plant here).
    let dir = scratch("frf-wander");
    let file = recording(&dir, "wander.mcap", &["--aim-wander-ms", "20"]);
    let r = hw(&file, &[]);
    let pm = num(&r, &["measured", "phase_margin_deg"]);
    assert!((pm - PM_1KHZ_DEG).abs() < 0.5, "measured PM {pm}");
    let notes = r["notes"].to_string();
    assert!(notes.contains("measured against v_cmd itself"), "{notes}");
    assert!(
        notes.contains("v_cmd -> omega against v_cmd itself"),
        "{notes}"
    );
}
