//! What flags a fit, and whether the standard deviations hold: data the
//! model does not cover (input noise, a clip, friction, a latency beyond
//! the search, a camera on another clock), each from the twin's own loop.

use std::collections::BTreeMap;

use super::*;

/// The twin's closed loop with the truth plant, `seconds` long, with
/// `coulomb_nm` of friction the model lacks and the amplifier limit
/// `limit_v`.
fn record_with(seconds: f64, coulomb_nm: f64, limit_v: Option<f64>) -> (AmpSeries, CameraSeries) {
    let mut config = Config::default();
    config.sim.profile = Profile::Dspace;
    config.yaw.plant = PlantParams {
        amp_limit_v: limit_v,
        ..truth()
    };
    synthetic::closed_loop_yaw_with_friction(&config, seconds, 3, coulomb_nm).expect("valid config")
}

/// `amp` with noise of these fractions of each signal's spread: speed,
/// current, voltage.
fn with_noise(amp: &AmpSeries, [w, i, v]: [f64; 3], seed: u64) -> AmpSeries {
    let mut noise = Noise::new(seed);
    AmpSeries {
        omega_rad_s: noisy(&amp.omega_rad_s, w, &mut noise),
        current_a: noisy(&amp.current_a, i, &mut noise),
        v_out: noisy(&amp.v_out, v, &mut noise),
        ..amp.clone()
    }
}

/// The frames of `camera` with 0.3 px of noise.
fn noisy_frames(camera: &CameraSeries, seed: u64) -> CameraSeries {
    let mut noise = Noise::new(seed);
    CameraSeries {
        px: camera
            .px
            .iter()
            .map(|p| p + 0.3 * noise.gaussian())
            .collect(),
        ..camera.clone()
    }
}

/// Five seconds of the truth plant's loop with realistic noise on the
/// speed (0.5 %) and the current (1 %) and `v_noise` on the voltage.
fn five_seconds(v_noise: f64, coulomb_nm: f64, limit_v: Option<f64>) -> (AmpSeries, CameraSeries) {
    let (amp, camera) = record_with(5.0, coulomb_nm, limit_v);
    (
        with_noise(&amp, [0.005, 0.01, v_noise], 21),
        noisy_frames(&camera, 22),
    )
}

#[test]
fn standard_deviations_cover_the_truth_as_often_as_normal_errors_do() {
    // Twenty fits of one 2 s record, each with noise of its own (speed
    // 0.5 %, current 1 %, voltage 5 % of their spreads, camera 0.3 px).
    // Normal errors lie within one standard deviation 68 % of the time
    // and within two 95 %; the mean of each parameter's normalised error
    // over the fits is within 1/sqrt(20) = 0.22 of zero (one std of it).
    let (amp, camera) = record_with(2.0, 0.0, None);
    let fits = 20;
    let mut z: BTreeMap<Param, Vec<f64>> = BTreeMap::new();
    let mut latency = Vec::new();
    for seed in 0..fits {
        let a = with_noise(&amp, [0.005, 0.01, 0.05], 100 + seed);
        let c = noisy_frames(&camera, 500 + seed);
        let id = identify(&a, Some(&c), &PlantParams::PAPER, &IdentOptions::new()).expect("fits");
        assert!(id.trusted(), "seed {seed}: {:?}", id.problems);
        // Kt is tied to Kb: one estimate.
        for p in Param::ALL.into_iter().filter(|p| *p != Param::Kt) {
            let e = &id.params[&p];
            let std = e.std.expect("a standard deviation");
            z.entry(p)
                .or_default()
                .push((e.value - p.get(&truth())) / std);
        }
        // The frames are stamped when taken: a latency of 0.
        let l = id.camera_latency_ms.expect("a latency");
        if let (true, Some(std)) = (l.measured, l.std) {
            latency.push(l.value / std);
        }
    }
    let all: Vec<f64> = z.values().flatten().copied().collect();
    let within =
        |k: f64, v: &[f64]| v.iter().filter(|z| z.abs() < k).count() as f64 / v.len() as f64;
    let (one, two) = (within(1.0, &all), within(2.0, &all));
    assert!(
        (0.5..=0.85).contains(&one),
        "{:.0} % within one std: {z:?}",
        100.0 * one
    );
    assert!(two >= 0.85, "{:.0} % within two std: {z:?}", 100.0 * two);
    for (p, v) in &z {
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        assert!(
            mean.abs() < 1.0,
            "{p}: mean normalised error {mean:.2}: {v:?}"
        );
    }
    assert!(latency.len() >= 18, "{latency:?}");
    let one = within(1.0, &latency);
    assert!((0.4..=0.95).contains(&one), "latency: {latency:?}");
}

#[test]
fn noise_on_the_amplifier_output_leaves_the_armature_unbiased() {
    // The motor's model is driven by the model's amplifier output, not by
    // the measured one: 10 % of noise on v_out (the noisiest of a PWM
    // amplifier's signals) leaves La, Ra and Kb within their errors and a
    // per cent, where a motor driven by the measured v_out puts La 8 %
    // (13 std) and Kb 1.5 % (6 std) too high on these data.
    let (amp, _) = five_seconds(0.1, 0.0, None);
    let id = identify(&amp, None, &PlantParams::PAPER, &IdentOptions::new()).expect("fits");
    assert!(id.trusted(), "{:?}", id.problems);
    for p in [Param::La, Param::Ra, Param::Kb] {
        let e = &id.params[&p];
        let want = p.get(&truth());
        let std = e.std.expect("a standard deviation");
        assert!(
            (e.value - want).abs() < 4.0 * std,
            "{p}: {} vs {want} +- {std}",
            e.value
        );
        assert_relative_eq!(e.value, want, max_relative = 0.01);
    }
}

#[test]
fn a_clipped_amplifier_output_is_found_and_its_limit_proposed() {
    // The amplifier clips at 1 mV (its output reaches 3.2 mV without the
    // limit); the start file knows no limit.
    let limit = 1e-3;
    let (amp, _) = five_seconds(0.005, 0.0, Some(limit));
    let id = identify(&amp, None, &PlantParams::PAPER, &IdentOptions::new()).expect("fits");
    let Some(FitProblem::Clipped {
        limit_v,
        clipped_pct,
        start_limit_v: None,
    }) = id.problems.first()
    else {
        panic!("{:?}", id.problems);
    };
    assert_relative_eq!(*limit_v, limit, max_relative = 0.02);
    assert!(*clipped_pct > 0.5, "{clipped_pct}");
    assert!(
        id.problems[0].to_string().contains("amp_limit_v = 1.0"),
        "{}",
        id.problems[0]
    );
    // Fitted with the clip, the estimates are the truth's.
    assert_relative_eq!(id.plant.amp_gain, truth().amp_gain, max_relative = 0.01);
    assert_relative_eq!(id.plant.j_kg_m2, truth().j_kg_m2, max_relative = 0.02);
    // With the proposed limit in the start file nothing is flagged.
    let start = PlantParams {
        amp_limit_v: Some(*limit_v),
        ..PlantParams::PAPER
    };
    let id = identify(&amp, None, &start, &IdentOptions::new()).expect("fits");
    assert!(id.trusted(), "{:?}", id.problems);
    assert_relative_eq!(id.plant.amp_gain, truth().amp_gain, max_relative = 0.01);
}

#[test]
fn coulomb_friction_the_model_lacks_flags_the_fit() {
    // 5e-6 N m against the speed: 6 % of the largest torque of the record.
    let (amp, _) = five_seconds(0.005, 5e-6, None);
    let id = identify(&amp, None, &PlantParams::PAPER, &IdentOptions::new()).expect("fits");
    assert!(
        id.problems
            .iter()
            .any(|p| matches!(p, FitProblem::Misfit { .. })),
        "{:?} {:?}",
        id.problems,
        id.fit_pct
    );
    let text = id
        .problems
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("\n");
    assert!(text.contains("friction"), "{text}");
}

#[test]
fn a_latency_beyond_the_search_is_not_measured_until_the_search_is_widened() {
    let (amp, camera) = five_seconds(0.005, 0.0, None);
    let late = CameraSeries {
        t_s: camera.t_s.iter().map(|t| t + 0.3).collect(),
        ..camera
    };
    let id = identify(&amp, Some(&late), &PlantParams::PAPER, &IdentOptions::new()).expect("fits");
    let l = id.camera_latency_ms.clone().expect("a latency");
    assert!(!l.measured, "{l:?}");
    assert!(
        id.warnings.iter().any(|w| w.contains("--max-latency-ms")),
        "{:?}",
        id.warnings
    );
    // The plant does not depend on the camera.
    assert!(id.trusted(), "{:?}", id.problems);
    let options = IdentOptions::new().max_latency_s(0.5);
    let id = identify(&amp, Some(&late), &PlantParams::PAPER, &options).expect("fits");
    let l = id.camera_latency_ms.expect("a latency");
    assert!(l.measured && (l.value - 300.0).abs() < 1.0, "{l:?}");
}

#[test]
fn frames_on_another_clock_leave_the_latency_not_measured_and_the_plant_identified() {
    let (amp, camera) = five_seconds(0.005, 0.0, None);
    let elsewhere = CameraSeries {
        t_s: camera.t_s.iter().map(|t| t + 1.7e9).collect(),
        ..camera
    };
    let id = identify(
        &amp,
        Some(&elsewhere),
        &PlantParams::PAPER,
        &IdentOptions::new(),
    )
    .expect("the plant without the camera");
    assert!(id.camera_latency_ms.is_none());
    assert!(
        id.warnings
            .iter()
            .any(|w| w.contains("camera frames lie") && w.contains("not measured")),
        "{:?}",
        id.warnings
    );
    assert_relative_eq!(id.plant.j_kg_m2, truth().j_kg_m2, max_relative = 0.01);
    // What the frames still say: their rate.
    let frames = id.camera.expect("frames");
    assert_eq!(frames.used, 0);
    assert_relative_eq!(frames.rate_hz, 30.0, max_relative = 0.01);
}

#[test]
fn a_camera_clock_ahead_of_the_telemetry_is_not_taken_for_no_latency() {
    // Frames stamped 20 ms before they were taken.
    let (amp, camera) = five_seconds(0.005, 0.0, None);
    let ahead = CameraSeries {
        t_s: camera.t_s.iter().map(|t| t - 0.02).collect(),
        ..camera
    };
    let id = identify(
        &amp,
        Some(&ahead),
        &PlantParams::PAPER,
        &IdentOptions::new(),
    )
    .expect("fits");
    let l = id.camera_latency_ms.expect("a latency");
    assert!(!l.measured, "{l:?}");
    assert!((l.value + 20.0).abs() < 1.0, "{l:?}");
    assert!(
        l.note
            .as_deref()
            .is_some_and(|n| n.contains("clock runs ahead")),
        "{l:?}"
    );
}

#[test]
fn the_latency_std_holds_the_delivery_std() {
    let (amp, camera) = five_seconds(0.005, 0.0, None);
    let delivered = CameraSeries {
        delivery_s: 5e-3,
        delivery_std_s: 0.3e-3,
        ..camera
    };
    let id = identify(
        &amp,
        Some(&delivered),
        &PlantParams::PAPER,
        &IdentOptions::new(),
    )
    .expect("fits");
    let l = id.camera_latency_ms.expect("a latency");
    let std = l.std.expect("a std");
    assert!(l.measured && (l.value - 5.0).abs() < 3.0 * std, "{l:?}");
    assert!(std >= 0.3, "{l:?}");
}

#[test]
fn the_frames_rate_and_quantization_are_reported() {
    let (amp, camera) = five_seconds(0.005, 0.0, None);
    let id = identify(
        &amp,
        Some(&camera),
        &PlantParams::PAPER,
        &IdentOptions::new(),
    )
    .expect("fits");
    let f = id.camera.expect("frames");
    assert_relative_eq!(f.rate_hz, 30.0, max_relative = 0.01);
    assert!(!f.whole_px && f.used > 100 && f.used <= f.frames, "{f:?}");
    // 0.3 px of noise.
    let residual = f.residual_px.expect("a residual");
    assert!((0.2..0.45).contains(&residual), "{f:?}");
    let whole = CameraSeries {
        px: camera.px.iter().map(|p| p.round()).collect(),
        ..camera
    };
    let id = identify(
        &amp,
        Some(&whole),
        &PlantParams::PAPER,
        &IdentOptions::new(),
    )
    .expect("fits");
    assert!(id.camera.expect("frames").whole_px);
}
