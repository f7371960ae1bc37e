//! Telemetry of the twin itself, as the emulated hardware sends it: for
//! the tests and the bench of the identification.

use super::{AmpSeries, CameraSeries};
use crate::params::{Axis, Config, InvalidValue};
use crate::rng::Noise;
use crate::sim::{PlantState, Sim};

/// `seconds` of the closed loop of `config` with the yaw aim point
/// stepped every 0.3 s within 5 cm of the centre (from `seed`): the
/// amplifier's telemetry at each controller sample (the command applied
/// from then on, the rest measured then, as `bridge`'s emulator sends it)
/// and camera frames every 1/30 s stamped when taken, px.
///
/// # Errors
/// `config` is not a valid twin.
pub fn closed_loop_yaw(
    config: &Config,
    seconds: f64,
    seed: u64,
) -> Result<(AmpSeries, CameraSeries), InvalidValue> {
    closed_loop_yaw_with_friction(config, seconds, seed, 0.0)
}

/// [`closed_loop_yaw`] with Coulomb friction on the yaw motor, which the
/// twin (and the identification's model) lacks: after each plant step the
/// speed loses what a torque of `coulomb_nm` (N m) against it takes in
/// that step, never changing its sign.
///
/// # Errors
/// `config` is not a valid twin.
pub fn closed_loop_yaw_with_friction(
    config: &Config,
    seconds: f64,
    seed: u64,
    coulomb_nm: f64,
) -> Result<(AmpSeries, CameraSeries), InvalidValue> {
    let mut sim = Sim::new(config)?;
    let slowing = coulomb_nm / config.yaw.plant.j_kg_m2 * sim.timing().plant_dt_s;
    let every = u64::from(sim.timing().controller_every);
    let dt = sim.timing().plant_dt_s;
    let steps = (seconds / dt).round().max(0.0) as u64;
    let aim_every = ((0.3 / dt).round() as u64).max(1);
    let center = config.screen.center_cm();
    let cm_per_px = config.screen.cm_per_px();
    let mut noise = Noise::new(seed);
    let mut amp = AmpSeries::default();
    let mut camera = CameraSeries::default();
    let mut frame = -1.0;
    for k in 0..steps {
        if k % aim_every == 0 {
            let aim = center + 5.0 * (2.0 * noise.uniform() - 1.0);
            sim.set_aim(Axis::Yaw, aim)?;
        }
        let t = k as f64 * dt;
        let frame_due = (t * 30.0).floor() > frame;
        let sample_due = k % every == 0;
        let before = (frame_due || sample_due).then(|| sim.state());
        if let (true, Some(b)) = (frame_due, &before) {
            frame = (t * 30.0).floor();
            if let Some(d) = b.yaw.dot_cm {
                camera.t_s.push(b.t_s);
                camera.px.push(d / cm_per_px);
            }
        }
        sim.step();
        if slowing > 0.0 {
            let y = sim.state().yaw;
            let omega_rad_s = y.omega_rad_s.signum() * (y.omega_rad_s.abs() - slowing).max(0.0);
            sim.set_plant_state(
                Axis::Yaw,
                PlantState {
                    v_pwm: y.v_pwm,
                    current_a: y.current_a,
                    omega_rad_s,
                    theta_rad: y.theta_rad,
                },
            )?;
        }
        if let (true, Some(b)) = (sample_due, before) {
            let after = sim.state();
            amp.t_s.push(b.t_s);
            amp.v_cmd.push(after.yaw.v_c);
            amp.v_out.push(b.yaw.v_pwm);
            amp.current_a.push(b.yaw.current_a);
            amp.omega_rad_s.push(b.yaw.omega_rad_s);
        }
    }
    Ok((amp, camera))
}
