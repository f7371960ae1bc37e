use std::sync::OnceLock;

use approx::assert_relative_eq;

use super::*;
use crate::params::Config;
use crate::rng::Noise;
use crate::sim::Profile;

mod trust;

/// A plant off the paper's in every parameter (x0.7 to x1.6), Kt = Kb.
fn truth() -> PlantParams {
    let p = PlantParams::PAPER;
    PlantParams {
        amp_gain: p.amp_gain * 1.3,
        amp_tau_s: p.amp_tau_s * 0.7,
        ra_ohm: p.ra_ohm * 1.25,
        la_h: p.la_h * 1.6,
        j_kg_m2: p.j_kg_m2 * 0.75,
        kb_v_s_per_rad: p.kb_v_s_per_rad * 1.15,
        kt_nm_per_a: p.kt_nm_per_a * 1.15,
        b_nm_s_per_rad: p.b_nm_s_per_rad * 1.4,
        ..p
    }
}

/// Telemetry and frames of the yaw axis of the twin (1 kHz controller).
#[derive(Debug, Clone)]
struct Record {
    amp: AmpSeries,
    /// Stamped when taken.
    camera: CameraSeries,
    /// Camera px per laser angle (small angles), px/rad.
    scale_px_per_rad: f64,
}

/// `seconds` of the twin's closed loop with the aim stepped every 0.3 s
/// within 5 cm of the centre; telemetry as the emulated hardware sends it
/// (`bridge/src/emulator.rs`), frames every 1/30 s.
fn record(seconds: f64) -> Record {
    let mut config = Config::default();
    config.sim.profile = Profile::Dspace;
    config.yaw.plant = truth();
    let (amp, camera) = synthetic::closed_loop_yaw(&config, seconds, 3).expect("valid config");
    Record {
        amp,
        camera,
        scale_px_per_rad: 100.0 * config.screen.distance_m / config.screen.cm_per_px(),
    }
}

/// Five seconds of noiseless data, made once.
fn clean() -> &'static Record {
    static CLEAN: OnceLock<Record> = OnceLock::new();
    CLEAN.get_or_init(|| record(5.0))
}

/// Gaussian noise of `fraction` of the signal's spread.
fn noisy(values: &[f64], fraction: f64, noise: &mut Noise) -> Vec<f64> {
    let s = data::std_dev(values) * fraction;
    values.iter().map(|v| v + s * noise.gaussian()).collect()
}

/// The clean record with realistic noise: speed 0.5 %, current 1 %,
/// voltage 0.5 % of their spreads, camera 0.3 px.
fn realistic() -> &'static Record {
    static NOISY: OnceLock<Record> = OnceLock::new();
    NOISY.get_or_init(|| {
        let mut r = clean().clone();
        let mut noise = Noise::new(11);
        r.amp.omega_rad_s = noisy(&r.amp.omega_rad_s, 0.005, &mut noise);
        r.amp.current_a = noisy(&r.amp.current_a, 0.01, &mut noise);
        r.amp.v_out = noisy(&r.amp.v_out, 0.005, &mut noise);
        r.camera.px = r
            .camera
            .px
            .iter()
            .map(|p| p + 0.3 * noise.gaussian())
            .collect();
        r
    })
}

#[test]
fn noiseless_telemetry_recovers_every_parameter_within_one_percent() {
    // The model is the simulator's, so only the first-order hold of v_out
    // between samples separates them.
    let r = clean();
    let id = identify(&r.amp, None, &PlantParams::PAPER, &IdentOptions::new()).expect("fits");
    for p in Param::ALL {
        let e = &id.params[&p];
        assert!(e.identifiable && !e.fixed, "{p}: {e:?}");
        assert_relative_eq!(e.value, p.get(&truth()), max_relative = 0.01);
    }
    for (key, pct) in &id.fit_pct {
        assert!(*pct < 0.01, "{key}: {pct} %");
    }
    assert_eq!(id.samples, r.amp.t_s.len());
    assert_eq!(id.plant.gear_ratio, PlantParams::PAPER.gear_ratio);
}

#[test]
fn noisy_estimates_lie_within_four_std_and_ten_percent() {
    let r = realistic();
    let id = identify(
        &r.amp,
        Some(&r.camera),
        &PlantParams::PAPER,
        &IdentOptions::new(),
    )
    .expect("fits");
    for p in Param::ALL {
        let e = &id.params[&p];
        let want = p.get(&truth());
        let std = e.std.expect("a standard deviation");
        // Not absurdly small: above 1e-5 of the value (the noise is 0.5 %
        // of the signals' spread on 6000 samples).
        assert!(
            std > 1e-5 * want && std < 0.05 * want,
            "{p}: std {std} of {want}"
        );
        assert!(
            (e.value - want).abs() < 4.0 * std,
            "{p}: {} vs {want} +- {std}",
            e.value
        );
        assert_relative_eq!(e.value, want, max_relative = 0.1);
    }
    assert!(id.fit_pct["omega_rad_s"] < 5.0, "{:?}", id.fit_pct);
    // The frames are stamped when taken: no latency.
    let latency = id.camera_latency_ms.expect("latency");
    assert!(latency.value.abs() < 1.0, "{latency:?}");
}

#[test]
fn without_current_ra_and_la_are_flagged_and_the_dc_gain_is_right() {
    let mut amp = clean().amp.clone();
    amp.current_a.fill(0.0);
    let id = identify(&amp, None, &PlantParams::PAPER, &IdentOptions::new()).expect("fits");
    for p in [Param::Ra, Param::La] {
        let e = &id.params[&p];
        assert!(!e.identifiable, "{p}: {e:?}");
        assert_eq!(e.value, p.get(&PlantParams::PAPER));
        assert!(
            e.note.as_deref().is_some_and(|n| n.contains("no current")),
            "{e:?}"
        );
    }
    assert!(
        id.params[&Param::J]
            .note
            .as_deref()
            .is_some_and(|n| n.contains("conditional"))
    );
    assert!(!id.fit_pct.contains_key("current_a"));
    assert!(
        id.warnings
            .iter()
            .any(|w| w.starts_with("current_a is constant"))
    );
    // Speed per volt at rest: Kt/(Ra b + Kt Kb).
    let dc = |p: &PlantParams| {
        p.kt_nm_per_a / (p.ra_ohm * p.b_nm_s_per_rad + p.kt_nm_per_a * p.kb_v_s_per_rad)
    };
    assert_relative_eq!(dc(&id.plant), dc(&truth()), max_relative = 0.01);
    assert_relative_eq!(id.plant.amp_gain, truth().amp_gain, max_relative = 0.01);
}

#[test]
fn without_amplifier_output_the_whole_plant_is_fitted_from_the_command() {
    let mut amp = clean().amp.clone();
    amp.v_out.fill(0.0);
    let id = identify(&amp, None, &PlantParams::PAPER, &IdentOptions::new()).expect("fits");
    // Only the voltage's scale is lost: A0 kept, the rest per volt right.
    let a0 = &id.params[&Param::AmpGain];
    assert!(
        !a0.identifiable && a0.value == PlantParams::PAPER.amp_gain,
        "{a0:?}"
    );
    let t = truth();
    for p in [
        Param::Ra,
        Param::La,
        Param::J,
        Param::B,
        Param::Kt,
        Param::Kb,
    ] {
        let per_volt = id.params[&p].value / a0.value;
        assert_relative_eq!(per_volt, p.get(&t) / t.amp_gain, max_relative = 0.01);
        assert!(
            id.params[&p]
                .note
                .as_deref()
                .is_some_and(|n| n.contains("amp_gain"))
        );
    }
    assert_relative_eq!(id.plant.amp_tau_s, t.amp_tau_s, max_relative = 0.01);
    assert!(!id.fit_pct.contains_key("v_out"));
}

#[test]
fn fixed_parameters_are_reported_fixed_at_the_start_values() {
    let r = clean();
    let options = IdentOptions::new().fix(Param::La).fix(Param::AmpTau);
    let id = identify(&r.amp, None, &PlantParams::PAPER, &options).expect("fits");
    for p in [Param::La, Param::AmpTau] {
        let e = &id.params[&p];
        assert!(e.fixed && e.std.is_none(), "{p}: {e:?}");
        assert_eq!(e.value, p.get(&PlantParams::PAPER));
        assert_eq!(p.get(&id.plant), p.get(&PlantParams::PAPER));
    }
    assert!(!id.params[&Param::Ra].fixed);
}

#[test]
fn untied_constants_flag_the_common_scale_of_kt_j_and_b() {
    let r = clean();
    let options = IdentOptions::new().tie_kt_kb(false);
    let id = identify(&r.amp, None, &PlantParams::PAPER, &options).expect("fits");
    let j = &id.params[&Param::J];
    assert!(
        !j.identifiable && j.value == PlantParams::PAPER.j_kg_m2,
        "{j:?}"
    );
    // Kt/J and b/J are still right, and Kb is separate.
    let p = &id.plant;
    let t = truth();
    assert_relative_eq!(
        p.kt_nm_per_a / p.j_kg_m2,
        t.kt_nm_per_a / t.j_kg_m2,
        max_relative = 0.01
    );
    assert_relative_eq!(
        p.b_nm_s_per_rad / p.j_kg_m2,
        t.b_nm_s_per_rad / t.j_kg_m2,
        max_relative = 0.01
    );
    assert_relative_eq!(p.kb_v_s_per_rad, t.kb_v_s_per_rad, max_relative = 0.01);
    assert!(
        id.params[&Param::Kt]
            .note
            .as_deref()
            .is_some_and(|n| n.contains("j_kg_m2"))
    );
}

#[test]
fn late_stamps_give_the_camera_latency_within_a_millisecond() {
    // Frames stamped on arrival, 12.5 ms after they were taken, with
    // 0.3 px of noise; 4 ms more of delivery measured elsewhere.
    let r = realistic();
    let mut camera = r.camera.clone();
    for t in &mut camera.t_s {
        *t += 12.5e-3;
    }
    camera.delivery_s = 4e-3;
    let id = identify(
        &r.amp,
        Some(&camera),
        &PlantParams::PAPER,
        &IdentOptions::new(),
    )
    .expect("fits");
    let latency = id.camera_latency_ms.expect("latency");
    assert!((latency.value - 16.5).abs() < 1.0, "{latency:?}");
    let std = latency.std.expect("std");
    assert!(std > 0.0 && std < 1.0, "{latency:?}");
    // Small angles: the screen's 360 cm over 0.063 cm/px.
    let scale = id.camera_scale_px_per_rad.expect("scale");
    assert_relative_eq!(scale, r.scale_px_per_rad, max_relative = 0.01);
    assert!(id.fit_pct["camera_px"] < 2.0, "{:?}", id.fit_pct);
}

#[test]
fn a_gap_splits_the_telemetry_and_each_segment_restarts() {
    let r = clean();
    let mut amp = r.amp.clone();
    for v in [
        &mut amp.t_s,
        &mut amp.v_cmd,
        &mut amp.v_out,
        &mut amp.current_a,
        &mut amp.omega_rad_s,
    ] {
        v.drain(2000..2100);
    }
    let id = identify(&amp, None, &PlantParams::PAPER, &IdentOptions::new()).expect("fits");
    assert!(
        id.warnings.iter().any(|w| w.contains("1 gaps")),
        "{:?}",
        id.warnings
    );
    assert_relative_eq!(id.plant.j_kg_m2, truth().j_kg_m2, max_relative = 0.01);
}

fn short(n: usize) -> AmpSeries {
    let t: Vec<f64> = (0..n).map(|k| k as f64 * 1e-3).collect();
    AmpSeries {
        v_cmd: t.iter().map(|t| (t * 50.0).sin()).collect(),
        v_out: t.iter().map(|t| (t * 40.0).sin()).collect(),
        current_a: t.iter().map(|t| (t * 30.0).sin()).collect(),
        omega_rad_s: t.iter().map(|t| (t * 20.0).sin()).collect(),
        t_s: t,
    }
}

#[test]
fn nan_in_the_command_is_named_with_its_index() {
    let mut amp = short(200);
    amp.v_cmd[17] = f64::NAN;
    let e = identify(&amp, None, &PlantParams::PAPER, &IdentOptions::new()).expect_err("NaN");
    assert!(
        matches!(
            e,
            IdentError::NonFinite {
                field: "v_cmd",
                index: 17,
                ..
            }
        ),
        "{e:?}"
    );
    assert_eq!(
        e.to_string(),
        "v_cmd[17] is NaN: every value must be a finite number"
    );
}

#[test]
fn ten_samples_are_too_few() {
    let e =
        identify(&short(10), None, &PlantParams::PAPER, &IdentOptions::new()).expect_err("short");
    assert_eq!(
        e,
        IdentError::TooFewSamples {
            got: 10,
            need: MIN_SAMPLES
        }
    );
}

#[test]
fn a_zero_command_is_no_excitation() {
    let mut amp = short(200);
    amp.v_cmd.fill(0.0);
    let e = identify(&amp, None, &PlantParams::PAPER, &IdentOptions::new()).expect_err("zero");
    assert!(
        matches!(e, IdentError::NoExcitation { field: "v_cmd", .. }),
        "{e:?}"
    );
    assert!(e.to_string().contains("v_cmd is constant"), "{e}");
}

#[test]
fn unequal_lengths_and_repeated_stamps_are_refused() {
    let mut amp = short(200);
    amp.omega_rad_s.pop();
    let e = identify(&amp, None, &PlantParams::PAPER, &IdentOptions::new()).expect_err("len");
    assert_eq!(e.to_string(), "omega_rad_s has 199 values but t_s has 200");
    let mut amp = short(200);
    amp.t_s[50] = amp.t_s[49];
    let e = identify(&amp, None, &PlantParams::PAPER, &IdentOptions::new()).expect_err("time");
    assert!(
        matches!(e, IdentError::NotIncreasing { index: 50, .. }),
        "{e:?}"
    );
}

#[test]
fn parameter_keys_parse_and_unknown_ones_list_the_valid_keys() {
    for p in Param::ALL {
        assert_eq!(p.key().parse::<Param>(), Ok(p));
    }
    let e = "ra".parse::<Param>().expect_err("unknown");
    assert!(e.to_string().contains("ra_ohm") && e.to_string().contains("kb_v_s_per_rad"));
}

#[test]
fn report_serializes_with_parameters_keyed_by_their_file_keys() {
    let r = clean();
    let options = IdentOptions::new().fix(Param::AmpGain);
    let id = identify(&r.amp, Some(&r.camera), &PlantParams::PAPER, &options).expect("fits");
    let json = serde_json::to_value(&id).expect("serialises");
    assert_eq!(json["samples"], r.amp.t_s.len());
    assert_eq!(json["params"]["amp_gain"]["fixed"], true);
    assert!(json["params"]["amp_gain"]["std"].is_null());
    assert!(json["params"]["j_kg_m2"]["value"].is_f64());
    assert_eq!(json["params"]["j_kg_m2"]["identifiable"], true);
    assert!(json["camera_latency_ms"]["value"].is_f64());
    assert!(json["fit_pct"]["camera_px"].is_f64());
    assert_eq!(
        json["params"].as_object().map(serde_json::Map::len),
        Some(8)
    );
}
