//! The analysis against python-control, the reference implementation, on
//! gain sets and parameter files drawn at random (stable and unstable).
//!
//! Needs the virtual environment made by `tests/setup.sh` (or a Python with
//! `control` named by `LASER_TEST_PYTHON`).

use std::io::Write;
use std::process::{Command, Stdio};

use serde_json::{Value, json};
use twin::rng::Rng;
use twin::{Axis, Gains, PlantParams};

use crate::support::{STEP_KEYS, python, repo_root};

/// python-control's figures for each case.
fn reference(cases: &[(PlantParams, Gains)]) -> Vec<Value> {
    let input: Vec<Value> = cases
        .iter()
        .map(|(p, g)| json!({"plant": p, "gains": g}))
        .collect();
    let mut child = Command::new(python())
        .arg(repo_root().join("tests/python/reference.py"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("python starts");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(serde_json::to_string(&input).expect("json").as_bytes())
        .expect("write cases");
    let out = child.wait_with_output().expect("python runs");
    assert!(out.status.success(), "reference.py failed");
    serde_json::from_slice(&out.stdout).expect("reference JSON")
}

fn cases() -> Vec<(PlantParams, Gains)> {
    let mut out = vec![
        (PlantParams::PAPER, Gains::PAPER_TUNED),
        (PlantParams::PAPER, Gains::PAPER_HARDWARE),
    ];
    let mut d = Rng::new(0x1A5E_2026);
    while out.len() < 48 {
        let mut p = PlantParams::PAPER;
        if out.len() % 2 == 0 {
            // A different parameter file: every value within a factor 2.5.
            for v in [
                &mut p.amp_gain,
                &mut p.amp_tau_s,
                &mut p.ra_ohm,
                &mut p.la_h,
                &mut p.j_kg_m2,
                &mut p.kb_v_s_per_rad,
                &mut p.kt_nm_per_a,
                &mut p.b_nm_s_per_rad,
                &mut p.gear_ratio,
            ] {
                *v *= d.log_uniform(0.4, 2.5);
            }
        }
        let g = Gains {
            kp: d.log_uniform(1e-3, 0.5),
            ki: if d.unit() < 0.1 {
                0.0
            } else {
                d.log_uniform(1e-3, 5.0)
            },
            kd: d.log_uniform(1e-5, 2e-2),
            n: d.log_uniform(0.5, 5e3),
        };
        out.push((p, g));
    }
    out
}

struct Mismatches(Vec<String>);

impl Mismatches {
    /// A disk margin. python-control reads it on its grid
    /// (`reference.py`'s `DISK_OMEGA`), where ours is the exact peak of
    /// `|S + (skew - 1)/2|`: the same function on the same grid gives
    /// python-control's alpha (the definitions agree), ours is never
    /// above the grid's (the grid can only miss the peak), and the two are
    /// within the grid's resolution. The gain is python-control's single
    /// figure, the nearer end of our interval; a disk that reaches zero
    /// gain python-control calls an infinite gain margin (its minimum of
    /// `1/gamma_min < 0` and `gamma_max`), where ours is the finite upper
    /// end.
    fn disk(
        &mut self,
        what: &str,
        (l, skew): (&twin::analysis::TransferFunction, f64),
        ours: &twin::analysis::DiskMargin,
        theirs: &Value,
    ) {
        let Some(alpha) = theirs["alpha"].as_f64() else {
            self.0
                .push(format!("{what}: python-control gave no alpha: {theirs}"));
            return;
        };
        let c = 0.5 * (1.0 - skew);
        let on_grid = 1.0
            / (0..=10_000)
                .map(|i| {
                    let w = 10f64.powf(-4.0 + 10.0 * f64::from(i) / 10_000.0);
                    let s = 1.0 / (1.0 + l.freq_response(w));
                    (s - c).norm()
                })
                .fold(0.0, f64::max);
        if (on_grid - alpha).abs() > 1e-6 * alpha {
            self.0.push(format!(
                "{what}: alpha on python-control's grid ours {on_grid}, python-control {alpha}"
            ));
        }
        if ours.alpha > on_grid * (1.0 + 1e-9) || (ours.alpha - alpha).abs() > 1e-2 * alpha {
            self.0.push(format!(
                "{what}: alpha ours {}, python-control {alpha}",
                ours.alpha
            ));
        }
        // The margins of python-control's alpha by our formulas: theirs.
        let at_theirs = twin::analysis::DiskMargin::of(alpha, skew, 0.0);
        self.close(
            &format!("{what} phase"),
            &json!(at_theirs.phase_margin_deg),
            &theirs["phase_margin_deg"],
            1e-9,
            1e-9,
        );
        match (at_theirs.gain_margin_db, theirs["gain_margin_db"].as_f64()) {
            ([None, _], None) => {}
            _ => self.close(
                &format!("{what} gain"),
                &json!(at_theirs.symmetric_gain_margin_db()),
                &theirs["gain_margin_db"],
                1e-9,
                1e-9,
            ),
        }
    }

    fn close(&mut self, what: &str, ours: &Value, theirs: &Value, rel: f64, abs: f64) {
        match (ours.as_f64(), theirs.as_f64()) {
            (None, None) => {}
            (Some(a), Some(b)) if (a - b).abs() <= rel * b.abs() + abs => {}
            _ => self
                .0
                .push(format!("{what}: ours {ours}, python-control {theirs}")),
        }
    }

    fn step(&mut self, what: &str, ours: &Value, theirs: &Value) {
        if ours.is_null() || theirs.is_null() {
            if ours.is_null() != theirs.is_null() {
                self.0
                    .push(format!("{what}: ours {ours}, python-control {theirs}"));
            }
            return;
        }
        for key in STEP_KEYS {
            self.close(
                &format!("{what}.{key}"),
                &ours[key],
                &theirs[key],
                5e-3,
                1e-9,
            );
        }
    }

    fn margins(&mut self, what: &str, ours: &Value, theirs: &Value) {
        self.close(
            &format!("{what}.gain_margin_db"),
            &ours["gain_margin_db"],
            &theirs["gain_margin_db"],
            0.0,
            0.05,
        );
        self.close(
            &format!("{what}.phase_margin_deg"),
            &ours["phase_margin_deg"],
            &theirs["phase_margin_deg"],
            0.0,
            0.1,
        );
        for key in ["phase_crossover_hz", "gain_crossover_hz"] {
            self.close(
                &format!("{what}.{key}"),
                &ours[key],
                &theirs[key],
                5e-3,
                1e-9,
            );
        }
    }

    fn poles(&mut self, what: &str, ours: &Value, theirs: &Value) {
        let parse = |v: &Value| -> Vec<(f64, f64)> {
            v.as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|p| Some((p[0].as_f64()?, p[1].as_f64()?)))
                        .collect()
                })
                .unwrap_or_default()
        };
        let (ours, theirs) = (parse(ours), parse(theirs));
        if ours.len() != theirs.len() {
            self.0.push(format!(
                "{what}: {} poles, python-control {}",
                ours.len(),
                theirs.len()
            ));
            return;
        }
        for (re, im) in &theirs {
            let scale = re.hypot(*im).max(1e-9);
            let nearest = ours
                .iter()
                .map(|(a, b)| (a - re).hypot(b - im))
                .fold(f64::INFINITY, f64::min);
            if nearest > 1e-6 * scale {
                self.0.push(format!(
                    "{what}: python-control pole {re}{im:+}j not among ours"
                ));
            }
        }
    }
}

#[test]
fn analysis_agrees_with_python_control_on_random_loops() {
    let cases = cases();
    let refs = reference(&cases);
    let mut bad = Mismatches(Vec::new());
    let mut unstable = 0;
    let mut disks = 0;
    for (i, ((p, g), theirs)) in cases.iter().zip(&refs).enumerate() {
        let ours = serde_json::to_value(twin::analyze(Axis::Yaw, p, g, 0.0).expect("analysis"))
            .expect("json");
        let at = |s: &str| format!("case {i} ({g:?}) {s}");
        bad.step(
            &at("velocity_step"),
            &ours["plant"]["velocity_step"],
            &theirs["plant"]["velocity_step"],
        );
        for key in ["peak", "peak_time_s"] {
            bad.close(
                &at(&format!("velocity_impulse.{key}")),
                &ours["plant"]["velocity_impulse"][key],
                &theirs["plant"]["velocity_impulse"][key],
                5e-3,
                0.0,
            );
        }
        bad.margins(
            &at("open_loop_margins"),
            &ours["plant"]["open_loop_margins"],
            &theirs["plant"]["open_loop_margins"],
        );
        bad.margins(
            &at("closed_loop.margins"),
            &ours["closed_loop"]["margins"],
            &theirs["closed_loop"]["margins"],
        );
        bad.poles(
            &at("closed_loop.poles"),
            &ours["closed_loop"]["poles"],
            &theirs["closed_loop"]["poles"],
        );
        if ours["closed_loop"]["stable"] != theirs["closed_loop"]["stable"] {
            bad.0.push(at("closed_loop.stable differs"));
        }
        if theirs["closed_loop"]["stable"] == false {
            unstable += 1;
        }
        bad.step(
            &at("closed_loop.step"),
            &ours["closed_loop"]["step"],
            &theirs["closed_loop"]["step"],
        );
        if theirs["closed_loop"]["stable"] == true {
            for skew in [0.0, 1.0, -1.0] {
                disks += 1;
                let a = twin::model::with_skew(
                    twin::analyze(Axis::Yaw, p, g, 0.0).expect("analysis"),
                    p,
                    skew,
                )
                .expect("skew");
                let d = a.closed_loop.disk_margin.expect("a disk margin");
                let t = &theirs["closed_loop"]["disk_margin"][format!("{skew:?}")];
                let l = twin::LoopModel::paper(p, g).open_loop();
                bad.disk(&at(&format!("disk_margin skew {skew}")), (&l, skew), &d, t);
            }
        }
    }
    assert!(disks > 40, "{disks} disk margins compared");
    assert!(
        bad.0.is_empty(),
        "{} mismatches:\n{}",
        bad.0.len(),
        bad.0.join("\n")
    );
    // The draw covers both kinds of loop.
    assert!(
        unstable > 5 && unstable < cases.len() - 5,
        "{unstable} unstable of {}",
        cases.len()
    );
}
