use approx::assert_relative_eq;

use super::*;
use crate::analysis::step_metrics;
use crate::model::LoopModel;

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
    // (13 % instead of 8 %), still a well-damped loop.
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
