//! One axis of the twin: plant, camera pipeline and controller.
//!
//! The plant (amplifier, armature, gimbal, gear) is linear, so it is
//! advanced by its exact zero-order-hold discretisation: right and stable
//! for any plant step, however fast the electrical pole. In the continuous
//! (`paper`) timing the PIDF controller is part of the same linear loop,
//! which is then discretised exactly as a whole. What is not linear (the
//! screen's edges, the amplifier's limit, the integrator's hold) is
//! decided at each plant step; with a limited amplifier the step is cut
//! into sub-steps short against the amplifier's lag, so that the limit is
//! reached and left on time at any plant rate.

use std::collections::VecDeque;

use crate::blocks::{Pidf, Sensor, Zoh};
use crate::model::plant_model;
use crate::params::{Gains, PlantParams};

/// Index of the amplifier output v_pwm (V) in the plant state.
const V_PWM: usize = 0;
/// Index of the armature current (A).
pub(super) const CURRENT: usize = 1;
/// Index of the motor speed (rad/s).
pub(super) const OMEGA: usize = 2;
/// Index of the motor shaft angle (rad; the laser turns `kg` times as far).
const SHAFT: usize = 3;

/// Sub-steps per amplifier time constant with a limited amplifier: at
/// Table I's 50 ms that is 0.1 ms, the default plant step, whose saturated
/// response agrees with a 100 kHz simulation to 2e-4 of the angle.
const LIMITED_SUBSTEPS_PER_TAU: f64 = 500.0;

/// The most sub-steps of one plant step, so that a very fast limited
/// amplifier costs at most this much more time (its limit's events are
/// then resolved less finely than [`LIMITED_SUBSTEPS_PER_TAU`]).
const MAX_SUBSTEPS: f64 = 1000.0;

/// Sub-steps of a plant step of `dt_s` for this plant: one for a linear
/// plant (its discretisation is exact), enough to resolve the amplifier's
/// limit otherwise.
fn substeps(p: &PlantParams, dt_s: f64) -> u32 {
    if p.amp_limit_v.is_none() {
        return 1;
    }
    // The allowance keeps a step of exactly tau/500 from needing two.
    let n = (dt_s * LIMITED_SUBSTEPS_PER_TAU / p.amp_tau_s * (1.0 - 1e-9)).ceil();
    n.clamp(1.0, MAX_SUBSTEPS) as u32
}

/// The PIDF output as a row on the loop state `[plant, integral_v,
/// filtered_error]` and a gain on `theta_ref`: with `e = theta_ref - kg
/// shaft`, `v_c = Kp e + integral + Kd N (e - filtered)`.
fn command_law(gear_ratio: f64, g: &Gains) -> ([f64; 6], f64) {
    let direct = g.kp + g.kd * g.n;
    (
        [0.0, 0.0, 0.0, -direct * gear_ratio, 1.0, -g.kd * g.n],
        direct,
    )
}

/// The paper's loop of one axis, `dx/dt = A x + B theta_ref` with `x =
/// [v_pwm, i, omega, shaft, integral_v, filtered_error]`: the plant driven
/// by the PIDF on the angular error. `pinned`: the amplifier holds its
/// output (at its limit); `integrating` false: the integrator holds.
fn loop_model(
    p: &PlantParams,
    g: &Gains,
    pinned: bool,
    integrating: bool,
) -> ([[f64; 6]; 6], [[f64; 1]; 6]) {
    let (ap, bp) = plant_model(p);
    let (row, direct) = command_law(p.gear_ratio, g);
    let mut a = [[0.0; 6]; 6];
    let mut b = [[0.0; 1]; 6];
    for (i, (plant_row, [gain])) in ap.iter().zip(bp).enumerate() {
        a[i][..4].copy_from_slice(plant_row);
        for (aij, r) in a[i].iter_mut().zip(row) {
            *aij += gain * r;
        }
        b[i][0] = gain * direct;
    }
    if pinned {
        a[V_PWM] = [0.0; 6];
        b[V_PWM] = [0.0];
    }
    let kg = p.gear_ratio;
    if integrating {
        // d integral/dt = Ki e
        a[4][SHAFT] = -g.ki * kg;
        b[4][0] = g.ki;
    }
    // d filtered/dt = N (e - filtered)
    a[5][SHAFT] = -g.n * kg;
    a[5][5] = -g.n;
    b[5][0] = g.n;
    (a, b)
}

/// The exact steps of the closed loop, one for each state of the
/// amplifier's limit and the integrator's hold.
#[derive(Debug, Clone)]
struct LoopSteps {
    /// Amplifier free, integrator running: all a loop without a limit
    /// needs.
    free: Zoh<6, 1>,
    /// With a limited amplifier: free with the integrator held, pinned,
    /// and pinned with the integrator held.
    limited: Option<[Zoh<6, 1>; 3]>,
}

impl LoopSteps {
    fn new(p: &PlantParams, g: &Gains, dt_s: f64) -> Self {
        let zoh = |pinned, integrating| {
            let (a, b) = loop_model(p, g, pinned, integrating);
            Zoh::new(&a, &b, dt_s)
        };
        Self {
            free: zoh(false, true),
            limited: p
                .amp_limit_v
                .map(|_| [zoh(false, false), zoh(true, true), zoh(true, false)]),
        }
    }

    fn pick(&self, pinned: bool, integrating: bool) -> &Zoh<6, 1> {
        match (&self.limited, pinned, integrating) {
            (None, ..) | (_, false, true) => &self.free,
            (Some([holding, ..]), false, false) => holding,
            (Some([_, pinned, _]), true, true) => pinned,
            (Some([.., both]), true, false) => both,
        }
    }
}

/// One axis: plant, camera pipeline and controller.
#[derive(Debug, Clone)]
pub(super) struct AxisSim {
    params: PlantParams,
    pub(super) sensor: Sensor,
    /// Angles below this are surely on the screen, rad (a little inside
    /// the edge, so that no rounding decides).
    on_screen_rad: f64,
    /// Plant state `[v_pwm, i, omega, shaft angle]`.
    pub(super) x: [f64; 4],
    /// Sub-steps per plant step (one unless the amplifier is limited).
    substeps: u32,
    /// The plant over one sub-step with the command held.
    plant: Zoh<4, 1>,
    /// The closed loop over one sub-step, when the controller runs in
    /// continuous time with the plant.
    closed: Option<LoopSteps>,
    /// Sub-step, s.
    h_s: f64,
    pub(super) controller: Pidf,
    /// The command the plant is driven with, V.
    pub(super) v_c: f64,
    /// The aim point the loop follows (the one set, plus an excitation
    /// added to it), cm.
    pub(super) aim_cm: f64,
    /// The aim point set, cm.
    pub(super) aim_set_cm: f64,
    /// An excitation added to the aim point, cm.
    aim_offset_cm: f64,
    /// An excitation added to the controller's output at its samples, V.
    pub(super) command_offset_v: f64,
    /// The command excitation in the output held now: the offset taken at
    /// the last controller sample (none while the dot is lost), V.
    applied_offset_v: Option<f64>,
    /// The laser angle that puts the dot on the aim point, rad.
    aim_rad: f64,
    /// Frames taken and not yet delivered: (plant step when delivered, the
    /// angle reconstructed from the dot's position; `None`: not seen).
    frames: VecDeque<(u64, Option<f64>)>,
    /// The newest delivered frame: the laser angle reconstructed from the
    /// position the camera reported, rad (`None`: not seen). The reported
    /// position itself is [`Sensor::reading`] of it.
    pub(super) measured: Option<f64>,
    /// A command from outside that replaces the controller's, V.
    pub(super) command_override: Option<f64>,
    /// The plant is stepped outside (the coupled gimbal on a moving base):
    /// this axis only computes its command, with the controller sampled
    /// every plant step when it is continuous.
    pub(super) external: bool,
    /// The angle the dot is seen at when the plant is outside (the line of
    /// sight from the moving base), rad.
    pub(super) seen_rad: Option<f64>,
}

impl AxisSim {
    /// An axis at rest aiming at the centre, stepped by `dt_s`; with
    /// `continuous` the controller is integrated with the plant.
    pub(super) fn new(
        p: &PlantParams,
        gains: Gains,
        sensor: Sensor,
        dt_s: f64,
        continuous: bool,
    ) -> Self {
        let (a, b) = plant_model(p);
        let substeps = substeps(p, dt_s);
        let h_s = dt_s / f64::from(substeps);
        let aim_cm = sensor.screen.center_cm();
        let mut ax = Self {
            params: *p,
            on_screen_rad: sensor.edge_angle_rad() * (1.0 - 1e-9),
            x: [0.0; 4],
            substeps,
            plant: Zoh::new(&a, &b, h_s),
            closed: continuous.then(|| LoopSteps::new(p, &gains, h_s)),
            h_s,
            controller: Pidf::new(gains),
            v_c: 0.0,
            aim_rad: sensor.angle_of(aim_cm),
            aim_cm,
            aim_set_cm: aim_cm,
            aim_offset_cm: 0.0,
            command_offset_v: 0.0,
            applied_offset_v: None,
            frames: VecDeque::new(),
            measured: None,
            command_override: None,
            external: false,
            seen_rad: None,
            sensor,
        };
        ax.measured = ax.see(0.0);
        ax
    }

    /// New gains; the controller keeps its state.
    pub(super) fn set_gains(&mut self, gains: Gains) {
        self.controller.gains = gains;
        if self.closed.is_some() {
            self.closed = Some(LoopSteps::new(&self.params, &gains, self.h_s));
        }
    }

    /// Puts the plant where `s` says (checked by the caller).
    pub(super) fn set_plant(&mut self, s: &super::PlantState) {
        self.x = [
            s.v_pwm,
            s.current_a,
            s.omega_rad_s,
            s.theta_rad / self.params.gear_ratio,
        ];
    }

    /// Moves the aim point (checked by the caller), cm.
    pub(super) fn set_aim(&mut self, aim_cm: f64) {
        self.aim_set_cm = aim_cm;
        self.follow_aim();
    }

    /// Adds an excitation to the aim point (checked by the caller), cm.
    pub(super) fn set_aim_offset(&mut self, offset_cm: f64) {
        self.aim_offset_cm = offset_cm;
        self.follow_aim();
    }

    /// The excitation added now (cm to the aim point or V to the
    /// command), when there is one.
    pub(super) fn excite(&self) -> Option<f64> {
        if self.command_offset_v != 0.0 || self.applied_offset_v.is_some_and(|v| v != 0.0) {
            // What the held output holds, not what the next sample will.
            self.applied_offset_v
        } else {
            (self.aim_offset_cm != 0.0).then_some(self.aim_offset_cm)
        }
    }

    /// The aim point followed: the one set plus the excitation, kept on
    /// the screen.
    fn follow_aim(&mut self) {
        let size = self.sensor.screen.size_cm;
        self.aim_cm = (self.aim_set_cm + self.aim_offset_cm).clamp(0.0, size);
        self.aim_rad = self.sensor.angle_of(self.aim_cm);
    }

    /// Sub-steps per plant step.
    pub(super) fn substeps(&self) -> u32 {
        self.substeps
    }

    /// Laser angle, rad: where the dot is seen (on a moving base, the line
    /// of sight's, not the gimbal's relative angle).
    pub(super) fn theta_rad(&self) -> f64 {
        self.seen_rad
            .unwrap_or(self.params.gear_ratio * self.x[SHAFT])
    }

    /// The gimbal's angle relative to its carrier, rad.
    pub(super) fn relative_rad(&self) -> f64 {
        self.params.gear_ratio * self.x[SHAFT]
    }

    /// The gimbal's rate relative to its carrier, rad/s.
    pub(super) fn relative_rate(&self) -> f64 {
        self.params.gear_ratio * self.x[OMEGA]
    }

    /// The plant as stepped outside: its state, and the angle the dot is
    /// seen at.
    pub(super) fn set_outside(&mut self, x: [f64; 4], seen_rad: f64) {
        self.x = x;
        self.seen_rad = Some(seen_rad);
    }

    /// Amplifier output, V.
    pub(super) fn v_pwm(&self) -> f64 {
        self.x[V_PWM]
    }

    /// What the camera reports for angle `theta_rad` without noise: the
    /// angle reconstructed from the reported position. The ideal camera's
    /// reconstruction is the angle itself, with no tan() or atan() needed.
    pub(super) fn see(&self, theta_rad: f64) -> Option<f64> {
        if !self.sensor.quantize && theta_rad.abs() < self.on_screen_rad {
            return Some(theta_rad);
        }
        let m = self.sensor.measure(theta_rad)?;
        Some(if self.sensor.quantize {
            self.sensor.angle_of(m.position_cm)
        } else {
            theta_rad
        })
    }

    /// Takes in a frame made at step `k`, delivered `latency_steps` later.
    pub(super) fn receive(&mut self, k: u64, latency_steps: u32, frame: Option<f64>) {
        if latency_steps == 0 {
            self.measured = frame;
        } else {
            self.frames.push_back((k + u64::from(latency_steps), frame));
        }
    }

    pub(super) fn saturated(&self) -> bool {
        self.params
            .amp_limit_v
            .is_some_and(|l| self.x[V_PWM].abs() >= l)
    }

    /// Whether the integrator should hold: saturated in the error's direction.
    fn winding(&self, error: f64) -> bool {
        self.saturated() && error.signum() == self.x[V_PWM].signum()
    }

    /// Advances by one plant step (step `k`); `controller_due` says whether
    /// a sampled controller takes a sample now, of period `controller_dt_s`.
    pub(super) fn advance(&mut self, k: u64, controller_due: bool, controller_dt_s: f64) {
        while self.frames.front().is_some_and(|(due, _)| *due <= k) {
            if let Some((_, m)) = self.frames.pop_front() {
                self.measured = m;
            }
        }
        if let Some(v) = self.command_override {
            self.v_c = v;
            self.plant_step();
            return;
        }
        // With the plant outside, a continuous controller is sampled every
        // plant step.
        let (controller_due, controller_dt_s) = if self.external && self.closed.is_some() {
            (true, self.h_s * f64::from(self.substeps))
        } else {
            (controller_due, controller_dt_s)
        };
        let closed = self.closed.is_some() && !self.external;
        match self.measured.map(|angle| self.aim_rad - angle) {
            // Ideal camera at the plant rate: the controller is part of the
            // continuous loop, as in the paper.
            Some(_) if closed => self.loop_step(),
            // Conditional integration: the integrator holds while the
            // amplifier is saturated in the direction of the error.
            Some(e) if controller_due => {
                let integrating = !self.winding(e);
                self.v_c =
                    self.controller.update(controller_dt_s, e, integrating) + self.command_offset_v;
                self.applied_offset_v = Some(self.command_offset_v);
                self.plant_step();
            }
            // Between samples: the output is held.
            Some(_) => self.plant_step(),
            // The dot is lost: at its next sample the controller zeroes its
            // command and its integrator holds. Holding a non-zero command
            // would drive the integrating plant (the gear) further away for
            // ever; with none the amplifier's lag brings the gimbal to rest
            // where it is, and the controller resumes from its held state
            // when the camera sees the dot again.
            None => {
                if controller_due || closed {
                    self.v_c = 0.0;
                    self.applied_offset_v = None;
                }
                self.plant_step();
            }
        }
    }

    /// The plant over one step with `v_c` held. An amplifier that would
    /// pass its limit during a sub-step instead ends it at the limit (the
    /// command is replaced by the one that takes its lag exactly there),
    /// and stays there while the command pushes beyond it.
    fn plant_step(&mut self) {
        if self.external {
            return;
        }
        let Some(l) = self.params.amp_limit_v else {
            self.x = self.plant.step(&self.x, &[self.v_c]);
            return;
        };
        let (decay, gain) = (self.plant.phi[V_PWM][V_PWM], self.plant.gamma[V_PWM][0]);
        for _ in 0..self.substeps {
            let mut u = self.v_c;
            let v_end = decay * self.x[V_PWM] + gain * u;
            let clipped = (v_end.abs() > l).then(|| l.copysign(v_end));
            if let Some(v) = clipped {
                u = (v - decay * self.x[V_PWM]) / gain;
            }
            self.x = self.plant.step(&self.x, &[u]);
            if let Some(v) = clipped {
                self.x[V_PWM] = v;
            }
        }
    }

    /// The controller's output for loop state `z`.
    fn command(&self, z: &[f64; 6]) -> f64 {
        let (row, direct) = command_law(self.params.gear_ratio, &self.controller.gains);
        row.iter().zip(z).map(|(r, x)| r * x).sum::<f64>() + direct * self.aim_rad
    }

    /// The closed loop over one plant step, exactly while it is linear.
    /// With a limited amplifier, at each sub-step: the amplifier holds its
    /// output if it is at its limit and the command pushes it beyond; one
    /// that passes its limit is clipped; and the integrator holds while
    /// the amplifier is saturated in the direction of the error
    /// (conditional integration).
    fn loop_step(&mut self) {
        let Some(steps) = &self.closed else {
            return;
        };
        let c = &self.controller;
        let [v, i, w, s] = self.x;
        let mut z = [v, i, w, s, c.integral_v, c.filtered_error];
        let theta_ref = [self.aim_rad];
        match self.params.amp_limit_v {
            None => z = steps.free.step(&z, &theta_ref),
            Some(l) => {
                for _ in 0..self.substeps {
                    let v = z[V_PWM];
                    let error = theta_ref[0] - self.params.gear_ratio * z[SHAFT];
                    let saturated = v.abs() >= l;
                    let integrating = !(saturated && error.signum() == v.signum());
                    let pinned =
                        saturated && self.params.amp_gain * self.command(&z) * v.signum() >= l;
                    z = steps.pick(pinned, integrating).step(&z, &theta_ref);
                    z[V_PWM] = if pinned {
                        l.copysign(v)
                    } else {
                        z[V_PWM].clamp(-l, l)
                    };
                }
            }
        }
        let [v, i, w, s, integral_v, filtered_error] = z;
        self.x = [v, i, w, s];
        self.controller.integral_v = integral_v;
        self.controller.filtered_error = filtered_error;
        self.v_c = self.command(&z);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blocks::{MotorGimbal, ServoAmplifier, rk4};
    use approx::assert_relative_eq;

    #[test]
    fn loop_model_is_the_plant_driven_by_the_pidf() {
        // The matrices give the same rates as the blocks' own equations.
        let p = PlantParams::PAPER;
        let g = Gains::PAPER_TUNED;
        let (a, b) = loop_model(&p, &g, false, true);
        let z = [1e-3, 2e-3, 0.5, -1e-4, 3e-4, 1e-3];
        let theta_ref = 2e-3;
        let e = theta_ref - p.gear_ratio * z[3];
        let v_c = g.kp * e + z[4] + g.kd * g.n * (e - z[5]);
        let amp = ServoAmplifier::new(p.amp_gain, p.amp_tau_s, None);
        let motor = MotorGimbal::new(&p);
        let d = motor.derivative(
            crate::blocks::MotorState {
                current_a: z[1],
                omega_rad_s: z[2],
            },
            z[0],
            0.0,
        );
        let want = [
            amp.rate(z[0], v_c),
            d.current_a,
            d.omega_rad_s,
            z[2],
            g.ki * e,
            g.n * (e - z[5]),
        ];
        for (row, (ar, br)) in a.iter().zip(&b).enumerate() {
            let got: f64 = ar.iter().zip(&z).map(|(x, y)| x * y).sum::<f64>() + br[0] * theta_ref;
            assert_relative_eq!(got, want[row], max_relative = 1e-12, epsilon = 1e-15);
        }
    }

    #[test]
    fn exact_loop_step_matches_fine_rk4() {
        // One 4 ms exact step of the loop against 4000 RK4 steps of 1 us.
        let p = PlantParams::PAPER;
        let g = Gains::PAPER_TUNED;
        let (a, b) = loop_model(&p, &g, false, true);
        let rates = |x: &[f64; 6]| -> [f64; 6] {
            std::array::from_fn(|i| (0..6).map(|j| a[i][j] * x[j]).sum::<f64>() + b[i][0] * 1e-3)
        };
        let mut x = [0.0; 6];
        for _ in 0..4000 {
            x = rk4(x, 1e-6, rates);
        }
        let exact = Zoh::new(&a, &b, 4e-3).step(&[0.0; 6], &[1e-3]);
        for (got, want) in exact.iter().zip(&x) {
            assert_relative_eq!(got, want, max_relative = 1e-9);
        }
    }
}
