use approx::assert_relative_eq;

use super::*;
use crate::analysis::{StepInfo, TimeGrid, step_metrics, step_response};
use crate::model::LoopModel;
use crate::params::PlantParams;

fn paper() -> Config {
    Config::default()
}

fn with_profile(profile: Profile) -> Config {
    Config {
        sim: SimParams {
            profile,
            ..SimParams::default()
        },
        ..Config::default()
    }
}

#[test]
fn paper_profile_reproduces_the_linear_analysis() {
    // A 0.5 cm step stays linear: the simulated metrics agree with the
    // analysis of the paper's loop (python-control definitions) within 1 %.
    let run = run_step(&paper(), Axis::Yaw, 0.5, 1.5).expect("run");
    let sim = run.metrics.expect("metrics");
    let cl = LoopModel::paper(&PlantParams::PAPER, &Gains::PAPER_TUNED)
        .closed_loop()
        .expect("cl");
    let lin = step_metrics(&cl).expect("step").expect("stable");
    assert_relative_eq!(
        sim.rise_time_s.expect("rise"),
        lin.rise_time_s.expect("rise"),
        max_relative = 0.01
    );
    assert_relative_eq!(
        sim.settling_time_s.expect("settle"),
        lin.settling_time_s.expect("settle"),
        max_relative = 0.01
    );
    assert_relative_eq!(sim.overshoot_pct, lin.overshoot_pct, max_relative = 0.01);
    assert_relative_eq!(sim.steady_state, 0.5, max_relative = 1e-3);
}

#[test]
fn hardware_gains_simulate_like_their_analysis() {
    let mut c = paper();
    c.yaw.gains = Gains::PAPER_HARDWARE;
    let run = run_step(&c, Axis::Yaw, 0.5, 3.0).expect("run");
    let sim = run.metrics.expect("metrics");
    let cl = LoopModel::paper(&PlantParams::PAPER, &Gains::PAPER_HARDWARE)
        .closed_loop()
        .expect("cl");
    let lin = step_metrics(&cl).expect("step").expect("stable");
    assert_relative_eq!(sim.overshoot_pct, lin.overshoot_pct, max_relative = 0.01);
    assert_relative_eq!(
        sim.settling_time_s.expect("settle"),
        lin.settling_time_s.expect("settle"),
        max_relative = 0.01
    );
}

#[test]
fn pitch_moves_independently_of_yaw() {
    let run = run_step(&paper(), Axis::Pitch, -0.5, 0.5).expect("run");
    assert_relative_eq!(
        run.samples.last().expect("samples").1.aim_cm,
        15.15 - 0.5,
        epsilon = 1e-12
    );
    let mut sim = Sim::new(&paper()).expect("sim");
    sim.set_aim(Axis::Pitch, 16.0).expect("aim");
    sim.run(2000);
    let s = sim.state();
    assert_eq!(s.yaw.theta_rad, 0.0);
    assert!(s.pitch.theta_rad > 0.0);
    assert_eq!(s.step, 2000);
    assert_relative_eq!(s.t_s, 0.2, epsilon = 1e-12);
}

#[test]
fn sampled_controller_and_late_camera_change_the_response() {
    let paper = run_step(&paper(), Axis::Yaw, 0.5, 1.5)
        .expect("paper")
        .metrics
        .expect("m");
    let dspace = run_step(&with_profile(Profile::Dspace), Axis::Yaw, 0.5, 1.5)
        .expect("dspace")
        .metrics
        .expect("m");
    // Sampling at 1 kHz with the held output adds lag: more overshoot
    // (11 % instead of 8 %), still a well-damped loop.
    assert!(
        dspace.overshoot_pct > paper.overshoot_pct + 2.0,
        "{dspace:?}"
    );
    assert!(dspace.overshoot_pct < 25.0, "{dspace:?}");
    // 30 fps and a frame of latency are beyond the loop's 11 ms delay
    // margin: the dot oscillates with growing amplitude off the screen.
    let webcam = run_step(&with_profile(Profile::Webcam), Axis::Yaw, 0.5, 2.0).expect("webcam");
    assert!(
        webcam.left_screen_s.is_some_and(|t| t > 0.05 && t < 2.0),
        "{:?}",
        webcam.left_screen_s
    );
    assert_eq!(webcam.metrics, None);
    // The same quantised camera at 1 kHz without latency keeps the dot on.
    let mut c = with_profile(Profile::Webcam);
    c.sim.camera_rate_hz = Some(1000.0);
    c.sim.camera_latency_ms = Some(0.0);
    let fast = run_step(&c, Axis::Yaw, 0.5, 2.0).expect("fast camera");
    assert_eq!(fast.left_screen_s, None);
}

#[test]
fn webcam_reports_whole_pixels_at_thirty_frames_per_second() {
    let mut sim = Sim::new(&with_profile(Profile::Webcam)).expect("sim");
    sim.set_aim(Axis::Yaw, 16.0).expect("aim");
    let mut changes = 0;
    let mut last = sim.state().yaw.measured_px;
    for _ in 0..10_000 {
        sim.step();
        let m = sim.state().yaw.measured_px;
        if m != last {
            changes += 1;
            if let Some(px) = m {
                assert_eq!(px, px.round());
            }
        }
        last = m;
    }
    // One second: at most 30 new frames.
    assert!(changes <= 30 && changes > 0, "{changes}");
}

#[test]
fn dot_off_the_screen_freezes_the_controller() {
    // Aim near the right edge: the overshoot carries the dot off the screen.
    let mut sim = Sim::new(&paper()).expect("sim");
    sim.set_aim(Axis::Yaw, 30.2).expect("aim");
    let mut seen_off = false;
    for _ in 0..5000 {
        sim.step();
        let s = sim.state().yaw;
        if !s.on_screen {
            seen_off = true;
            let held = (sim.axes[0].v_c, sim.axes[0].controller.integral_v);
            sim.step();
            if !sim.state().yaw.on_screen {
                assert_eq!(held, (sim.axes[0].v_c, sim.axes[0].controller.integral_v));
            }
            assert_eq!(s.error_cm, None);
        }
    }
    assert!(seen_off, "the dot never left the screen");
}

#[test]
fn amplifier_limit_saturates_without_winding_up() {
    let mut c = paper();
    // The plant's gain is large: a 10 cm step asks for about 0.1 mV.
    let limit = 2e-5;
    c.yaw.plant.amp_limit_v = Some(limit);
    let mut sim = Sim::new(&c).expect("sim");
    sim.set_aim(Axis::Yaw, 25.0).expect("aim");
    let mut saturated = false;
    for _ in 0..3000 {
        sim.step();
        let s = sim.state().yaw;
        assert!(s.v_pwm.abs() <= limit * (1.0 + 1e-12));
        saturated |= s.saturated;
    }
    assert!(saturated);
    // Held while saturated: the integrator stays well below what 0.3 s of
    // the 10 cm error (0.027 rad) would build up unchecked (Ki e t).
    let unchecked = 0.139 * 0.027 * 0.3;
    assert!(
        sim.axes[0].controller.integral_v.abs() < 0.5 * unchecked,
        "{}",
        sim.axes[0].controller.integral_v
    );
}

#[test]
fn noise_is_reproducible_from_the_seed() {
    let noisy = |seed| {
        let mut c = paper();
        c.sim.noise_px = Some(0.5);
        c.sim.seed = Some(seed);
        let mut sim = Sim::new(&c).expect("sim");
        sim.run(500);
        sim.state().yaw.measured_px
    };
    assert_eq!(noisy(1), noisy(1));
    assert_ne!(noisy(1), noisy(2));
}

#[test]
fn bad_commands_are_refused_and_change_nothing() {
    let mut sim = Sim::new(&paper()).expect("sim");
    assert!(sim.set_aim(Axis::Yaw, 31.0).is_err());
    assert!(sim.set_aim(Axis::Yaw, f64::NAN).is_err());
    assert!(
        sim.set_gains(
            Axis::Yaw,
            Gains {
                kp: -1.0,
                ..Gains::PAPER_TUNED
            }
        )
        .is_err()
    );
    assert_eq!(sim.aim_cm(Axis::Yaw), 15.15);
    assert_eq!(sim.config().yaw.gains, Gains::PAPER_TUNED);
    assert!(run_step(&paper(), Axis::Yaw, 0.5, f64::NAN).is_err());
}

#[test]
fn reset_returns_to_rest_with_the_new_gains() {
    let mut sim = Sim::new(&paper()).expect("sim");
    sim.set_gains(Axis::Yaw, Gains::PAPER_HARDWARE)
        .expect("gains");
    sim.set_aim(Axis::Yaw, 16.0).expect("aim");
    sim.run(100);
    sim.reset();
    let s = sim.state();
    assert_eq!(s.step, 100, "time goes on through a reset");
    assert_eq!(s.yaw.theta_rad, 0.0);
    assert_eq!(sim.config().yaw.gains, Gains::PAPER_HARDWARE);
}

#[test]
fn a_command_override_drives_the_plant_open_loop() {
    let mut sim = Sim::new(&paper()).expect("sim");
    sim.set_command_override(Axis::Yaw, Some(1e-4));
    sim.run(1000);
    let s = sim.state();
    assert_eq!(s.yaw.v_c, 1e-4);
    assert!(s.yaw.omega_rad_s > 0.0, "the motor turns with the command");
    assert_eq!(s.pitch.omega_rad_s, 0.0, "pitch untouched");
    // The same command sequence gives the same response (deterministic).
    let mut again = Sim::new(&paper()).expect("sim");
    again.set_command_override(Axis::Yaw, Some(1e-4));
    again.run(1000);
    assert_eq!(again.state().yaw.theta_rad, s.yaw.theta_rad);
    sim.set_command_override(Axis::Yaw, None);
    sim.run(10);
    assert_ne!(sim.state().yaw.v_c, 1e-4, "the controller is back");
}

/// The step metrics of the yaw axis's linear loop, as `laser analyze`
/// computes them (python-control's definitions and time grid).
fn linear_metrics(c: &Config) -> StepInfo {
    let cl = LoopModel::paper(&c.yaw.plant, &c.yaw.gains)
        .closed_loop()
        .expect("closed loop");
    step_metrics(&cl).expect("step").expect("stable")
}

/// Steps the yaw aim by 0.5 cm and checks that the dot stays on the screen
/// and passes through the linear loop's step response (the analysis's
/// own, from its poles) at every plant step, to 1e-9 of the step: the
/// paper profile discretises that loop exactly. Returns the metrics.
fn assert_follows_linear_loop(c: &Config, duration_s: f64) -> StepInfo {
    let run = run_step(c, Axis::Yaw, 0.5, duration_s).expect("run");
    assert_eq!(run.left_screen_s, None, "the dot left the screen");
    let cl = LoopModel::paper(&c.yaw.plant, &c.yaw.gains)
        .closed_loop()
        .expect("closed loop");
    let n = run.samples.len();
    let grid = TimeGrid::new(run.samples[n - 1].0, n);
    let y = step_response(&cl, &grid).expect("response");
    let theta_ref = (0.5 / (100.0 * c.screen.distance_m)).atan();
    for ((t, s), y) in run.samples.iter().zip(&y) {
        let off = (s.theta_rad - theta_ref * y).abs() / theta_ref;
        assert!(
            off < 1e-9,
            "at {t} s the simulation is {off:e} of the step off"
        );
    }
    run.metrics.expect("metrics")
}

/// Simulated metrics against the analysis's. The responses agree to 1e-9
/// (above); the metrics differ by how each samples them: the analysis on
/// python-control's grid, the simulation interpolating its plant steps.
fn assert_metrics_near(sim: &StepInfo, lin: &StepInfo, max_relative: f64) {
    assert_relative_eq!(
        sim.rise_time_s.expect("rise"),
        lin.rise_time_s.expect("rise"),
        max_relative = max_relative
    );
    assert_relative_eq!(
        sim.overshoot_pct,
        lin.overshoot_pct,
        max_relative = max_relative
    );
    if let (Some(sim), Some(lin)) = (sim.settling_time_s, lin.settling_time_s) {
        assert_relative_eq!(sim, lin, max_relative = max_relative);
    }
}

#[test]
fn fast_derivative_filter_simulates_like_its_analysis() {
    // N = 3e4 rad/s: N dt = 3 at 10 kHz, beyond any explicit integrator's
    // stability at one step per plant step. The analysis finds a stable
    // loop with 75 degrees of phase margin and 3.8 % overshoot.
    let mut c = paper();
    c.yaw.gains.n = 3e4;
    let sim = assert_follows_linear_loop(&c, 1.5);
    assert_metrics_near(&sim, &linear_metrics(&c), 0.02);
    assert!(sim.settling_time_s.expect("settles") < 0.3, "{sim:?}");
}

#[test]
fn small_armature_inductance_simulates_like_its_analysis() {
    // La = 20 uH: the electrical pole is at 65 000 1/s, 6.5 per plant step.
    let mut c = paper();
    c.yaw.plant.la_h = 2e-5;
    let sim = assert_follows_linear_loop(&c, 1.5);
    assert_metrics_near(&sim, &linear_metrics(&c), 0.02);
}

#[test]
fn slow_plant_rates_pass_through_the_linear_response() {
    // Exact at every plant step however long the step; the metrics then
    // carry only the interpolation between the samples.
    for rate_hz in [250.0, 100.0, 20.0] {
        let mut c = paper();
        c.sim.plant_rate_hz = Some(rate_hz);
        let sim = assert_follows_linear_loop(&c, 1.5);
        assert_relative_eq!(sim.steady_state, 0.5, max_relative = 1e-3);
        if rate_hz == 250.0 {
            // 4 ms samples of a 12 ms rise: within 6 % (python-control's
            // 0.01206 s, 0.2372 s and 8.226 %).
            assert_metrics_near(&sim, &linear_metrics(&c), 0.06);
        }
    }
}

#[test]
fn sampled_controller_with_a_fast_derivative_filter_converges_to_the_continuous_loop() {
    // N = 3e4 rad/s sampled at 1 to 5 kHz: N dt = 30 to 6, and the
    // controller's derivative is close to the backward difference. The
    // loop stays stable, as the analysis with the sampling's delay says
    // (72 degrees of phase margin at 1 kHz), and its response approaches
    // the continuous loop's as the sampling gets faster.
    let mut c = paper();
    c.yaw.gains.n = 3e4;
    let continuous = run_step(&c, Axis::Yaw, 0.5, 1.5)
        .expect("run")
        .metrics
        .expect("metrics");
    let rise = continuous.rise_time_s.expect("rise");
    let mut last_gap = f64::INFINITY;
    for rate_hz in [1000.0, 2000.0, 5000.0] {
        let mut c = with_profile(Profile::Dspace);
        c.yaw.gains.n = 3e4;
        c.sim.controller_rate_hz = Some(rate_hz);
        let run = run_step(&c, Axis::Yaw, 0.5, 1.5).expect("run");
        assert_eq!(run.left_screen_s, None, "{rate_hz} Hz");
        let sampled = run.metrics.expect("metrics");
        assert!(
            sampled.settling_time_s.expect("settles") < 0.3,
            "{sampled:?}"
        );
        assert!(
            (sampled.overshoot_pct - continuous.overshoot_pct).abs() < 0.5,
            "{rate_hz} Hz: {sampled:?} against {continuous:?}"
        );
        let gap = (sampled.rise_time_s.expect("rise") - rise).abs() / rise;
        assert!(gap < last_gap, "{rate_hz} Hz: rise time {gap} off");
        last_gap = gap;
    }
    assert!(last_gap < 0.03, "at 5 kHz the rise time is {last_gap} off");
}

#[test]
fn simulation_and_analysis_agree_on_stability_for_random_loops() {
    // Every plant value and gain scaled by a random factor over a decade
    // (0.32 to 3.2), and a plant rate from 100 Hz to 10 kHz, seeded: the
    // exact discretisation makes the rate irrelevant to stability. The
    // analysis decides stability from the
    // closed-loop poles; the simulation of a 0.1 cm step must either settle
    // on the aim (stable) or lose the dot (unstable) within a time the
    // slowest pole allows for. Loops too close to the stability boundary
    // to tell in seconds are skipped.
    let mut rng = Noise::new(20_240_611);
    let mut scale = |v: f64| v * 10f64.powf(rng.uniform() - 0.5);
    let (mut stable, mut unstable) = (0, 0);
    for case in 0..60 {
        let mut c = paper();
        let p = &mut c.yaw.plant;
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
            *v = scale(*v);
        }
        let g = &mut c.yaw.gains;
        for v in [&mut g.kp, &mut g.ki, &mut g.kd, &mut g.n] {
            *v = scale(*v);
        }
        let rate_hz = 1e3 * scale(1.0).powi(2);
        c.sim.plant_rate_hz = Some(rate_hz);
        let poles = LoopModel::paper(&c.yaw.plant, &c.yaw.gains)
            .closed_loop()
            .expect("closed loop")
            .poles()
            .expect("poles");
        let sigma = poles.iter().map(|p| p.re).fold(f64::NEG_INFINITY, f64::max);
        if sigma.abs() < 1.5 {
            continue;
        }
        let mut sim = Sim::new(&c).expect("the checks accept the loop");
        sim.set_aim(Axis::Yaw, 15.25).expect("aim");
        let theta_ref = sim.sensor_angle(Axis::Yaw, 15.25);
        let steps = (12.0 / sigma.abs()).min(4.0) / sim.timing().plant_dt_s;
        let mut lost = false;
        for _ in 0..steps as u64 {
            sim.step();
            lost |= sim.axes[0].measured.is_none();
        }
        let error = (sim.state().yaw.theta_rad - theta_ref).abs() / theta_ref;
        let settled = !lost && error < 0.01;
        assert!(
            settled != lost,
            "case {case}: neither settled nor lost (error {error:e})"
        );
        assert_eq!(
            settled,
            sigma < 0.0,
            "case {case}: slowest pole {sigma} 1/s, simulation at {rate_hz} Hz settled: {settled} ({c:?})"
        );
        if settled {
            stable += 1;
        } else {
            unstable += 1;
        }
    }
    assert!(
        stable >= 5 && unstable >= 5,
        "{stable} stable, {unstable} unstable"
    );
}

#[test]
fn limited_amplifier_saturates_alike_at_any_plant_rate() {
    // A 10 cm step against a 20 uV limit: saturated for most of a second.
    // The limit's events are resolved in sub-steps of a 500th of the
    // amplifier's lag, so slow plant rates see the same response at their
    // samples as the default 10 kHz.
    let response = |rate_hz: f64| {
        let mut c = paper();
        c.yaw.plant.amp_limit_v = Some(2e-5);
        c.sim.plant_rate_hz = Some(rate_hz);
        let mut sim = Sim::new(&c).expect("sim");
        sim.set_aim(Axis::Yaw, 25.0).expect("aim");
        let every = (rate_hz / 50.0).round() as u64;
        (0..100)
            .map(|_| {
                sim.run(every);
                let s = sim.state().yaw;
                assert!(s.v_pwm.abs() <= 2e-5 * (1.0 + 1e-12));
                s.theta_rad
            })
            .collect::<Vec<_>>()
    };
    let fine = response(1e4);
    for rate_hz in [1000.0, 250.0, 50.0] {
        for (k, (a, b)) in response(rate_hz).iter().zip(&fine).enumerate() {
            assert!(
                (a - b).abs() < 1e-9,
                "{rate_hz} Hz at {} ms: {a} against {b}",
                20 * (k + 1)
            );
        }
    }
    // And it settles on the aim.
    let aim = (9.85f64 / 360.0).atan();
    assert_relative_eq!(fine[99], aim, max_relative = 0.01);
}

/// Whether a 3 cm step on yaw settles on the aim (true) or loses the dot
/// (false) within `duration_s`; `None` if neither.
fn settles(c: &Config, duration_s: f64) -> Option<bool> {
    let run = run_step(c, Axis::Yaw, 3.0, duration_s).expect("run");
    if run.left_screen_s.is_some() {
        return Some(false);
    }
    let last = run.samples.last().expect("samples").1;
    let aim = (3.0 / (100.0 * c.screen.distance_m)).atan();
    let error = (last.theta_rad - aim).abs() / aim;
    // Whole pixels (webcam) leave up to a pixel or two: 2 % of the step.
    (error < 0.05).then_some(true)
}

#[test]
fn sampled_simulation_and_analysis_agree_on_stability_for_random_loops() {
    // For each profile, random plants and gains the checks accept (every
    // value scaled by 0.32 to 3.2, seeded): the simulation of a 3 cm step
    // settles exactly when the analysis says stable: the exact sampled
    // analysis for dspace and webcam, the continuous one for paper. Loops
    // whose slowest mode grows or decays slower than e-fold in 0.4 s are
    // too close to the boundary to tell in seconds and are skipped; each
    // profile must show both verdicts.
    let mut rng = Noise::new(0x5A3D_2026);
    let mut scale = |v: f64, decades: f64| v * 10f64.powf(decades * (rng.uniform() - 0.5));
    for profile in Profile::ALL {
        let (mut stable, mut unstable, mut tried) = (0, 0, 0);
        while (stable < 4 || unstable < 4) && tried < 300 {
            tried += 1;
            let mut c = with_profile(profile);
            let p = &mut c.yaw.plant;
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
                *v = scale(*v, 1.0);
            }
            // Webcam loops need much lower gains to be stable.
            let g_decades = if profile == Profile::Webcam { 2.0 } else { 1.0 };
            let shift = if profile == Profile::Webcam {
                0.05
            } else {
                1.0
            };
            let g = &mut c.yaw.gains;
            for v in [&mut g.kp, &mut g.ki, &mut g.kd] {
                *v = shift * scale(*v, g_decades);
            }
            g.n = scale(g.n, 1.0);
            // Every other loop with its own rates: a controller of 200 Hz
            // to 2 kHz; a webcam of 15 to 120 fps, its latency up to two
            // frames (any fraction of the controller's period).
            if tried % 2 == 0 && profile != Profile::Paper {
                c.sim.controller_rate_hz = Some(scale(632.0, 1.0));
                if profile == Profile::Webcam {
                    let fps = scale(42.4, 0.9);
                    c.sim.camera_rate_hz = Some(fps);
                    c.sim.camera_latency_ms = Some(2e3 / fps * scale(0.32, 1.0).min(1.0));
                }
            }
            if c.validate().is_err() {
                continue;
            }
            let timing = c.sim.resolve().expect("timing");
            let (plant, gains) = (c.yaw.plant, c.yaw.gains);
            // The analysis's verdict and its slowest mode's rate, 1/s.
            let (verdict, rate) = if timing.continuous() {
                let poles = LoopModel::paper(&plant, &gains)
                    .closed_loop()
                    .expect("closed loop")
                    .poles()
                    .expect("poles");
                let sigma = poles.iter().map(|p| p.re).fold(f64::NEG_INFINITY, f64::max);
                (sigma < 0.0, sigma)
            } else {
                let s = crate::model::sampled_stability(&plant, &gains, &timing)
                    .expect("sampled analysis");
                (s.stable, s.max_pole_magnitude.ln() / s.period_s)
            };
            if rate.abs() < 2.5 || (verdict && stable >= 4) || (!verdict && unstable >= 4) {
                continue;
            }
            let settled = settles(&c, 4.0);
            assert_eq!(
                settled,
                Some(verdict),
                "{profile:?}: analysis stable {verdict} (slowest mode {rate} 1/s), simulation \
                 settled {settled:?}: {c:?}"
            );
            if verdict {
                stable += 1;
            } else {
                unstable += 1;
            }
        }
        assert!(
            stable >= 4 && unstable >= 4,
            "{profile:?}: {stable} stable, {unstable} unstable in {tried} tries"
        );
    }
}

#[test]
fn dspace_with_a_fast_derivative_filter_is_stable_in_the_analysis_and_the_simulation() {
    // The case, N = 1e4 on the dspace profile: the exact sampled
    // analysis (python-control: |z| 0.99509, see analysis::sampled) says
    // stable, and the simulated step settles.
    let mut c = with_profile(Profile::Dspace);
    c.yaw.gains.n = 1e4;
    let timing = c.sim.resolve().expect("timing");
    let s = crate::model::sampled_stability(&c.yaw.plant, &c.yaw.gains, &timing).expect("analysis");
    assert!(s.stable && s.max_pole_magnitude < 0.996, "{s:?}");
    let run = run_step(&c, Axis::Yaw, 0.5, 1.5).expect("run");
    assert_eq!(run.left_screen_s, None);
    let m = run.metrics.expect("metrics");
    assert!(m.settling_time_s.is_some_and(|t| t < 0.5), "{m:?}");
    // The analysis published with the timing carries the verdict.
    let a = crate::model::analyze_timed(Axis::Yaw, &c.yaw.plant, &c.yaw.gains, &timing)
        .expect("analysis");
    assert_eq!(a.closed_loop_sampled.as_ref().map(|s| s.stable), Some(true));
}

#[test]
fn losing_the_dot_leaves_the_gimbal_at_rest() {
    // A 15 cm step (aim 30.15 cm, 0.15 cm inside the edge): the overshoot
    // carries the dot off the screen at about 21 ms. A held command drove
    // theta to 0.71 rad by 3 s, growing; with the command zeroed the
    // gimbal coasts to rest within the amplifier's lag and stays there.
    let run = run_step(&paper(), Axis::Yaw, 15.0, 3.0).expect("run");
    let lost = run.left_screen_s.expect("the dot leaves the screen");
    assert!(lost < 0.1, "{lost}");
    let theta_at = |t: f64| {
        run.samples
            .iter()
            .find(|(ts, _)| *ts >= t)
            .expect("sample")
            .1
            .theta_rad
    };
    let end = run.samples.last().expect("samples").1;
    // Bounded: within a few degrees of the edge (0.042 rad), and still.
    assert!(end.theta_rad.abs() < 0.1, "{}", end.theta_rad);
    assert!((theta_at(1.5) - end.theta_rad).abs() < 1e-6);
    assert!(end.omega_rad_s.abs() < 1e-6 && end.v_c == 0.0);
    let peak = run
        .samples
        .iter()
        .map(|(_, s)| s.theta_rad.abs())
        .fold(0.0, f64::max);
    assert!(peak < 0.1, "{peak}");
    // The same on a sampled controller.
    let run = run_step(&with_profile(Profile::Dspace), Axis::Yaw, 15.0, 3.0).expect("run");
    assert!(run.left_screen_s.is_some());
    let end = run.samples.last().expect("samples").1;
    assert!(end.theta_rad.abs() < 0.1 && end.omega_rad_s.abs() < 1e-6);
}

#[test]
fn long_runs_keep_a_bounded_record_and_stream_every_step() {
    // 12 s at 10 kHz: 120 001 samples, kept every second one.
    let c = paper();
    let run = run_step(&c, Axis::Yaw, 0.5, 12.0).expect("run");
    assert_eq!(run.stride, 2);
    assert!(run.samples.len() <= MAX_KEPT_SAMPLES);
    assert_relative_eq!(run.samples.last().expect("last").0, 12.0, epsilon = 1e-9);
    let mut count = 0u64;
    let mut t = Vec::new();
    let mut y = Vec::new();
    let summary = run_step_streaming(&c, Axis::Yaw, 0.5, 1.0, |ts, s| {
        count += 1;
        t.push(ts);
        y.push(360.0 * s.theta_rad.tan());
    })
    .expect("run");
    assert_eq!(count, 10_001);
    assert_eq!(summary.steps, 10_000);
    // The streamed metrics are those of the whole record.
    let y_final = 360.0 * (0.5f64 / 360.0).atan().tan();
    assert_eq!(
        summary.metrics,
        crate::analysis::step_info_interpolated(&t, &y, y_final)
    );
}

#[test]
fn runs_out_of_bounds_are_refused_with_a_reason() {
    let c = paper();
    for d in [1e30, 0.0, -1.0, f64::NAN, 3600.5] {
        assert!(run_step(&c, Axis::Yaw, 0.5, d).is_err(), "{d}");
    }
    let mut slow = paper();
    slow.sim.plant_rate_hz = Some(1.0);
    let e = run_step(&slow, Axis::Yaw, 0.5, 0.2).expect_err("below one step");
    assert!(e.to_string().contains("one plant step"), "{e}");
    let mut fast = paper();
    fast.sim.plant_rate_hz = Some(1e7);
    let e = run_step(&fast, Axis::Yaw, 0.5, 3600.0).expect_err("too many steps");
    assert!(e.to_string().contains("2e8 plant steps"), "{e}");
    for rate in [1e-30, 0.5, 1e12] {
        let mut c = paper();
        c.sim.plant_rate_hz = Some(rate);
        let e = c.sim.resolve().expect_err("rate");
        assert_eq!(e.key, "sim.plant_rate_hz", "{rate}");
    }
}

mod base_motion {
    use super::*;
    use crate::base::{BaseAxis, BaseMotion, disturbance};

    fn on_base(profile: BaseMotion) -> Config {
        let mut c = paper();
        c.base.profile = profile;
        c
    }

    #[test]
    fn a_base_run_says_when_the_dot_left_even_before_the_measured_half() {
        // The base turns at 5 rad/s about z for 0.2 s from t = 0.2 s: the
        // dot leaves the screen at about 0.21 s and stays off. The run
        // says so whether its measured half starts at 2 s or at 0.3 s.
        let pulse = |t: f64| if (0.2..0.4).contains(&t) { 5.0 } else { 0.0 };
        let samples: Vec<(f64, [f64; 3])> = (0..=4000)
            .map(|k| {
                let t = f64::from(k) * 1e-3;
                (t, [0.0, 0.0, pulse(t)])
            })
            .collect();
        let series = crate::base::BaseSeries::new(samples).expect("series");
        for duration_s in [4.0, 0.6] {
            let run =
                run_on_base(&paper(), BaseSource::Series(series.clone()), duration_s).expect("run");
            let left = run.left_screen_s.expect("the dot leaves");
            assert!(
                (0.2..0.25).contains(&left),
                "{duration_s} s: left at {left}"
            );
            assert_eq!((run.yaw, run.pitch), (None, None));
        }
    }

    /// RMS and peak of the dot's distance from the aim point on `axis`, cm,
    /// over `measure_s` after `settle_s`.
    fn jitter_cm(config: &Config, axis: Axis, settle_s: f64, measure_s: f64) -> (f64, f64) {
        let mut sim = Sim::new(config).expect("sim");
        let dt = sim.timing().plant_dt_s;
        sim.run((settle_s / dt).round() as u64);
        let n = (measure_s / dt).round() as u64;
        let (mut sum, mut peak) = (0.0, 0.0f64);
        for _ in 0..n {
            sim.step();
            let s = sim.state();
            let a = if axis == Axis::Yaw { s.yaw } else { s.pitch };
            let e = a.dot_cm.expect("on the screen") - a.aim_cm;
            sum += e * e;
            peak = peak.max(e.abs());
        }
        ((sum / n as f64).sqrt(), peak)
    }

    #[test]
    fn a_2_hz_base_sine_shakes_the_dot_as_the_sensitivity_says() {
        for (axis, base_axis) in [(Axis::Yaw, BaseAxis::Z), (Axis::Pitch, BaseAxis::Y)] {
            let m = BaseMotion::sine(base_axis, 2.0, 1.0);
            let config = on_base(m);
            let want = disturbance(
                axis,
                &config.axis(axis).plant,
                &config.axis(axis).gains,
                0.0,
                &config.screen,
                &m,
            )
            .expect("analysis")
            .jitter
            .expect("jitter");
            // Whole periods after the transient.
            let (rms, peak) = jitter_cm(&config, axis, 2.0, 2.0);
            assert!(
                (rms / want.rms_cm - 1.0).abs() < 0.03,
                "{axis}: {rms} against {}",
                want.rms_cm
            );
            assert!(
                (peak / want.peak_cm - 1.0).abs() < 0.03,
                "{axis}: {peak} against {}",
                want.peak_cm
            );
        }
    }

    #[test]
    fn the_base_moves_only_its_own_axis_at_the_center_and_shows_in_the_state() {
        let config = on_base(BaseMotion::sine(BaseAxis::Z, 2.0, 1.0));
        let (cross, _) = jitter_cm(&config, Axis::Pitch, 1.0, 1.0);
        assert!(
            cross < 1e-6,
            "yaw base motion leaks {cross} cm into pitch at the centre"
        );
        let mut sim = Sim::new(&config).expect("sim");
        sim.run(1250);
        let b = sim.state().base.expect("base state");
        // 0.125 s into 1 deg at 2 Hz: the attitude is at its peak.
        assert!((b.attitude_deg[2] - 1.0).abs() < 1e-3, "{b:?}");
        assert!(b.rate_dps[2].abs() < 0.1, "{b:?}");
        // After 3 s the running jitter of the last second is the analysed
        // RMS (0.617 cm on yaw), none on pitch.
        sim.run(30_000 - 1250);
        let b = sim.state().base.expect("base state");
        let yaw = b.jitter_rms_cm[0].expect("yaw jitter");
        assert!((yaw / 0.6165 - 1.0).abs() < 0.03, "{b:?}");
        assert!(b.jitter_rms_cm[1].expect("pitch jitter") < 1e-6, "{b:?}");
        assert!(Sim::new(&paper()).expect("still").state().base.is_none());
    }

    #[test]
    fn feeding_the_base_rates_forward_cuts_the_jitter() {
        let m = BaseMotion::sine(BaseAxis::Z, 2.0, 1.0);
        let plain = on_base(m);
        let mut ff = plain;
        ff.base.feedforward = true;
        let (without, _) = jitter_cm(&plain, Axis::Yaw, 2.0, 1.0);
        let (with, _) = jitter_cm(&ff, Axis::Yaw, 2.0, 1.0);
        // Through the drive's steady gain, lagged by the amplifier (50 ms):
        // at 2 Hz about 44 % less.
        assert!(with < 0.7 * without, "{with} against {without}");
    }
}
