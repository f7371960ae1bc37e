//! The real-time engine of the twin: the complete plant, camera and
//! controller of both axes, advanced one plant step at a time.
//!
//! The plant (amplifier, armature, gimbal, gear) is linear and advanced by
//! its exact discretisation at the plant rate; the controller is sampled at
//! its own rate and holds its output in between; the camera takes frames at
//! its own rate and hands each to the controller after its latency. When
//! the camera loses the dot, the controller zeroes its command at its next
//! sample and holds its integrator, so that the gimbal comes to rest (a
//! held non-zero command would drive the integrating plant away for ever). The
//! controller acts on the angular pointing error reconstructed from pixel
//! positions, `atan((P_aim - c)/d) - atan((P_dot - c)/d)`, so that the
//! linearised loop is the paper's unity-feedback loop and its gains keep
//! their meaning. With an ideal camera at the plant rate (the `paper`
//! profile) that reconstruction undoes the sensor's tan() exactly, the loop
//! is linear while the dot is on the screen, and the whole loop with its
//! continuous controller is discretised exactly (see the `axis` module).

mod axis;
mod coupled;
mod pacer;
pub mod spread;

use serde::{Deserialize, Serialize};

pub use crate::params::sim::{
    MAX_PLANT_RATE_HZ, MIN_PLANT_RATE_HZ, PLANT_RATE_HZ, Profile, SimParams, Timing,
};
pub use pacer::Pacer;

use crate::blocks::Sensor;
use crate::params::{Axis, Config, Gains, InvalidValue};
use crate::rng::Noise;
use axis::AxisSim;
use coupled::Coupled;
pub use coupled::{BaseRun, BaseSource, BaseState, run_on_base};

/// What one axis looks like at an instant (published on the bus).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct AxisState {
    /// Aim point, cm from the screen's lower-left corner.
    pub aim_cm: f64,
    /// Aim point, camera px.
    pub aim_px: f64,
    /// Where the controller last saw the dot, cm (`None`: not seen).
    pub measured_cm: Option<f64>,
    /// Where the controller last saw the dot, px.
    pub measured_px: Option<f64>,
    /// Where the dot really is, cm (`None`: off the screen).
    pub dot_cm: Option<f64>,
    /// Pixel error as the controller sees it, aim - measured, cm.
    pub error_cm: Option<f64>,
    /// The same error, px.
    pub error_px: Option<f64>,
    /// Laser angle, rad (0 points at the centre).
    pub theta_rad: f64,
    /// Motor speed, rad/s.
    pub omega_rad_s: f64,
    /// Controller output (amplifier command), V.
    pub v_c: f64,
    /// Amplifier output, V.
    pub v_pwm: f64,
    /// Armature current, A.
    pub current_a: f64,
    /// Whether the amplifier is at its voltage limit.
    pub saturated: bool,
    /// Whether the camera sees the dot.
    pub on_screen: bool,
    /// The excitation added now: cm to the aim point, or V to the
    /// controller's output (see `twin/excite`); absent without one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub excite: Option<f64>,
}

/// An excitation added to one axis (see [`Sim::set_injection`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Injection {
    /// Nothing added.
    None,
    /// Added to the aim point, cm.
    Aim(f64),
    /// Added to the controller's output, V.
    Command(f64),
}

/// Where one axis's plant is: to start a model where real hardware is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    /// Amplifier output, V.
    pub v_pwm: f64,
    /// Armature current, A.
    pub current_a: f64,
    /// Motor speed, rad/s.
    pub omega_rad_s: f64,
    /// Laser angle, rad.
    pub theta_rad: f64,
}

/// The twin's state at an instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SimState {
    /// Simulated time, s.
    pub t_s: f64,
    /// Plant steps taken since the start or the last reset.
    pub step: u64,
    /// Horizontal axis.
    pub yaw: AxisState,
    /// Vertical axis.
    pub pitch: AxisState,
    /// The base, when it moves (the coupled gimbal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<BaseState>,
}

/// The twin of both axes.
#[derive(Debug, Clone)]
pub struct Sim {
    config: Config,
    timing: Timing,
    axes: [AxisSim; 2],
    noise: Noise,
    step: u64,
    /// Simulated time at `origin_step`, s: a new plant step starts from
    /// the time reached, so that time goes on.
    origin_s: f64,
    origin_step: u64,
    /// The coupled gimbal, when the base moves.
    coupled: Option<Coupled>,
}

impl Sim {
    /// A twin at rest, pointing at the centre, with these parameters.
    pub fn new(config: &Config) -> Result<Self, InvalidValue> {
        config.validate()?;
        let timing = config.sim.resolve()?;
        let sensor = Sensor {
            screen: config.screen,
            quantize: timing.quantize,
        };
        let axes = Axis::ALL.map(|a| {
            let c = config.axis(a);
            AxisSim::new(
                &c.plant,
                c.gains,
                sensor.clone(),
                timing.plant_dt_s,
                timing.continuous(),
            )
        });
        let mut sim = Self {
            config: *config,
            timing,
            axes,
            noise: Noise::new(timing.seed),
            step: 0,
            origin_s: 0.0,
            origin_step: 0,
            coupled: None,
        };
        match config.base.profile {
            crate::base::BaseMotion::Still => {}
            crate::base::BaseMotion::Imu => {
                sim.set_base(BaseSource::Live(crate::base::BaseRates::default()))?;
            }
            m => sim.set_base(BaseSource::Motion(m))?,
        }
        Ok(sim)
    }

    /// Moves the base as `base` says from now on: the two axes become one
    /// coupled plant (the gimbals on the moving base), started where the
    /// axes are. A still profile brings back the decoupled axes.
    pub fn set_base(&mut self, base: BaseSource) -> Result<(), InvalidValue> {
        if let BaseSource::Motion(m) = &base {
            m.validate()?;
            if *m == crate::base::BaseMotion::Still {
                self.coupled = None;
                for ax in &mut self.axes {
                    ax.external = false;
                    ax.seen_rad = None;
                }
                return Ok(());
            }
        }
        let mut c = Coupled::new(&self.config, base)?.with_rate(1.0 / self.timing.plant_dt_s);
        let angles = [self.axes[0].relative_rad(), self.axes[1].relative_rad()];
        let rates = [self.axes[0].relative_rate(), self.axes[1].relative_rate()];
        c.plant.set_gimbal(angles, rates);
        for ax in &mut self.axes {
            ax.external = true;
        }
        self.coupled = Some(c);
        Ok(())
    }

    /// The `[base]` table from now on: its profile (the coupled gimbal
    /// when the base moves) and the feed-forward.
    pub fn set_base_params(&mut self, params: crate::base::BaseParams) -> Result<(), InvalidValue> {
        params.profile.validate()?;
        let before = self.config.base;
        self.config.base = params;
        let source = match params.profile {
            crate::base::BaseMotion::Imu => BaseSource::Live(crate::base::BaseRates::default()),
            m => BaseSource::Motion(m),
        };
        self.set_base(source)
            .inspect_err(|_| self.config.base = before)
    }

    /// The newest rates of a live base (an IMU); ignored unless the base
    /// is live. Rates that are not finite are refused.
    pub fn set_live_base(&mut self, rates: crate::base::BaseRates) -> Result<(), InvalidValue> {
        if let Some(bad) = rates.w.iter().chain(&rates.dw).find(|v| !v.is_finite()) {
            return Err(InvalidValue {
                key: "hw/imu".into(),
                value: *bad,
                reason: "a base rate must be a finite number",
            });
        }
        if let Some(c) = &mut self.coupled
            && let BaseSource::Live(r) = &mut c.base
        {
            *r = rates;
        }
        Ok(())
    }

    /// The base's source, when it moves.
    #[must_use]
    pub fn base(&self) -> Option<&BaseSource> {
        self.coupled.as_ref().map(|c| &c.base)
    }

    /// The sampling in force.
    #[must_use]
    pub fn timing(&self) -> &Timing {
        &self.timing
    }

    /// The parameters in force (with the gains now in use).
    #[must_use]
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Simulated time, s.
    #[must_use]
    pub fn time_s(&self) -> f64 {
        self.origin_s + (self.step - self.origin_step) as f64 * self.timing.plant_dt_s
    }

    /// Sub-steps per plant step of the busier axis: 1 unless a limited
    /// amplifier cuts plant steps finer (the work of one plant step).
    #[must_use]
    pub fn substeps(&self) -> u32 {
        self.axes.iter().map(AxisSim::substeps).max().unwrap_or(1)
    }

    fn axis(&self, a: Axis) -> &AxisSim {
        &self.axes[a as usize]
    }

    /// New gains for one axis; the controller keeps its state (bumpless).
    pub fn set_gains(&mut self, axis: Axis, gains: Gains) -> Result<(), InvalidValue> {
        gains.validate()?;
        self.axes[axis as usize].set_gains(gains);
        self.config.axis_mut(axis).gains = gains;
        Ok(())
    }

    /// Moves the aim point of one axis, cm; it must be on the screen.
    pub fn set_aim(&mut self, axis: Axis, aim_cm: f64) -> Result<(), InvalidValue> {
        let size = self.config.screen.size_cm;
        if !(aim_cm.is_finite() && (0.0..=size).contains(&aim_cm)) {
            return Err(InvalidValue {
                key: format!("{axis}.aim_cm"),
                value: aim_cm,
                reason: "must be on the screen (0 to its size)",
            });
        }
        self.axes[axis as usize].set_aim(aim_cm);
        Ok(())
    }

    /// The aim point set on one axis, cm (without an excitation).
    #[must_use]
    pub fn aim_cm(&self, axis: Axis) -> f64 {
        self.axis(axis).aim_set_cm
    }

    /// Adds an excitation to one axis from now on (`Injection::None` ends
    /// it): to the aim point the loop follows (kept on the screen), or to
    /// the controller's output at its samples. A continuous controller
    /// (the paper's profile) has no samples to add to: a command
    /// excitation needs a sampled one.
    pub fn set_injection(&mut self, axis: Axis, injection: Injection) -> Result<(), InvalidValue> {
        let (aim_cm, command_v) = match injection {
            Injection::None => (0.0, 0.0),
            Injection::Aim(cm) => (cm, 0.0),
            Injection::Command(v) => (0.0, v),
        };
        for (key, v) in [("excite.aim_cm", aim_cm), ("excite.command_v", command_v)] {
            if !v.is_finite() {
                return Err(InvalidValue {
                    key: key.into(),
                    value: v,
                    reason: "an excitation must be a finite number",
                });
            }
        }
        if command_v != 0.0 && self.timing.continuous() {
            return Err(InvalidValue {
                key: "excite.inject".into(),
                value: command_v,
                reason: "a command excitation needs a sampled controller ([sim] profile dspace \
                         or webcam); the continuous one has no samples to add it to",
            });
        }
        let ax = &mut self.axes[axis as usize];
        ax.set_aim_offset(aim_cm);
        ax.command_offset_v = command_v;
        Ok(())
    }

    /// The laser angle that puts the dot at `position_cm` on `axis`, rad.
    #[must_use]
    pub fn sensor_angle(&self, axis: Axis, position_cm: f64) -> f64 {
        self.axis(axis).sensor.angle_of(position_cm)
    }

    /// Drives the plant of `axis` with this amplifier command instead of
    /// its controller's (`None`: the controller again). Used to follow real
    /// hardware: the measured command goes in, the model's response comes
    /// out.
    pub fn set_command_override(&mut self, axis: Axis, v_c: Option<f64>) {
        self.axes[axis as usize].command_override = v_c.filter(|v| v.is_finite());
    }

    /// Puts the plant of `axis` in state `s` (every value finite; the angle
    /// within half a turn), as measured on real hardware; the controller
    /// and the camera pipeline are left as they are.
    pub fn set_plant_state(&mut self, axis: Axis, s: PlantState) -> Result<(), InvalidValue> {
        for (key, v) in [
            ("v_pwm", s.v_pwm),
            ("current_a", s.current_a),
            ("omega_rad_s", s.omega_rad_s),
            ("theta_rad", s.theta_rad),
        ] {
            if !v.is_finite() {
                return Err(InvalidValue {
                    key: key.into(),
                    value: v,
                    reason: "must be a finite number",
                });
            }
        }
        if s.theta_rad.abs() > std::f64::consts::FRAC_PI_2 {
            return Err(InvalidValue {
                key: "theta_rad".into(),
                value: s.theta_rad,
                reason: "must be within +-pi/2 (the laser points at the screen)",
            });
        }
        self.axes[axis as usize].set_plant(&s);
        Ok(())
    }

    /// Back to rest at the centre, with the present gains; time goes on,
    /// and so does the noise (a reset does not replay the same noise).
    pub fn reset(&mut self) {
        let config = self.config;
        if let Ok(fresh) = Self::new(&config) {
            let (step, origin_s, origin_step) = (self.step, self.origin_s, self.origin_step);
            let noise = std::mem::replace(&mut self.noise, Noise::new(0));
            let base = self.coupled.take().map(|c| c.base);
            *self = fresh;
            (self.step, self.origin_s, self.origin_step, self.noise) =
                (step, origin_s, origin_step, noise);
            if let Some(b) = base {
                let _ = self.set_base(b);
            }
        }
    }

    /// Replaces the parameters: rest at the centre with the new ones (the
    /// noise from their seed); time goes on from where it was, at the new
    /// plant step.
    pub fn restart_with(&mut self, config: &Config) -> Result<(), InvalidValue> {
        let (step, t_s) = (self.step, self.time_s());
        *self = Self::new(config)?;
        (self.step, self.origin_s, self.origin_step) = (step, t_s, step);
        Ok(())
    }

    /// Advances both axes by one plant step.
    pub fn step(&mut self) {
        let t = self.timing;
        let k = self.step;
        let due = |every: u32| every == 1 || k.is_multiple_of(u64::from(every));
        let camera_due = due(t.camera_every);
        let controller_due = due(t.controller_every);
        for i in 0..2 {
            if camera_due {
                let frame = self.frame(i);
                self.axes[i].receive(k, t.camera_latency_steps, frame);
            }
            self.axes[i].advance(k, controller_due, t.controller_dt_s());
        }
        if let Some(c) = &mut self.coupled {
            let t_s = self.origin_s + (k - self.origin_step) as f64 * t.plant_dt_s;
            let v = c.step(t_s, t.plant_dt_s, [self.axes[0].v_c, self.axes[1].v_c]);
            let seen = c.seen_angles([&self.axes[0].sensor, &self.axes[1].sensor]);
            for (i, axis) in Axis::ALL.into_iter().enumerate() {
                self.axes[i].set_outside(c.axis_state(axis), seen[i]);
                self.axes[i].v_c = v[i];
            }
            let errors = std::array::from_fn(|i| {
                let ax = &self.axes[i];
                ax.sensor
                    .dot_position_cm(ax.theta_rad())
                    .filter(|_| ax.sensor.measure(ax.theta_rad()).is_some())
                    .map(|d| d - ax.aim_cm)
            });
            c.record_error(errors);
        }
        self.step += 1;
    }

    /// Advances by `n` plant steps.
    pub fn run(&mut self, n: u64) {
        for _ in 0..n {
            self.step();
        }
    }

    /// What the camera reports for axis `i` now: the laser angle
    /// reconstructed from the dot's position (`None`: not seen).
    fn frame(&mut self, i: usize) -> Option<f64> {
        let ax = &self.axes[i];
        let theta = ax.theta_rad();
        if self.timing.noise_px == 0.0 {
            return ax.see(theta);
        }
        let sensor = &ax.sensor;
        let cm = sensor.dot_position_cm(theta)?;
        let noise_cm = self.noise.gaussian() * self.timing.noise_px * sensor.screen.cm_per_px();
        // Measure the noisy position through the sensor's own rules
        // (screen edges, quantisation).
        let m = sensor.measure(sensor.angle_of(cm + noise_cm))?;
        Some(sensor.angle_of(m.position_cm))
    }

    /// The state of both axes now.
    #[must_use]
    pub fn state(&self) -> SimState {
        let axis = |a: Axis| {
            let ax = self.axis(a);
            let px = ax.sensor.screen.cm_per_px();
            let theta = ax.theta_rad();
            let measured = ax.measured.map(|angle| ax.sensor.reading(angle));
            let dot = ax
                .sensor
                .measure(theta)
                .map(|_| ())
                .and(ax.sensor.dot_position_cm(theta));
            AxisState {
                aim_cm: ax.aim_cm,
                aim_px: ax.aim_cm / px,
                measured_cm: measured.map(|m| m.position_cm),
                measured_px: measured.map(|m| m.position_px),
                dot_cm: dot,
                error_cm: measured.map(|m| ax.aim_cm - m.position_cm),
                error_px: measured.map(|m| (ax.aim_cm - m.position_cm) / px),
                theta_rad: theta,
                omega_rad_s: ax.x[axis::OMEGA],
                v_c: ax.v_c,
                v_pwm: ax.v_pwm(),
                current_a: ax.x[axis::CURRENT],
                saturated: ax.saturated(),
                on_screen: ax.measured.is_some(),
                excite: ax.excite(),
            }
        };
        SimState {
            t_s: self.time_s(),
            step: self.step,
            yaw: axis(Axis::Yaw),
            pitch: axis(Axis::Pitch),
            base: self.coupled.as_ref().map(Coupled::state),
        }
    }
}

#[cfg(test)]
mod tests;

/// Most samples a [`StepRun`] keeps: longer runs keep every `stride`-th
/// plant step (and the last), so that a run's memory stays bounded.
pub const MAX_KEPT_SAMPLES: usize = 100_001;

/// Most plant steps of one headless run (about a minute and a half of
/// work at the default plant rate in a release build).
pub const MAX_RUN_STEPS: f64 = 2e8;

/// Longest headless run, s.
pub const MAX_RUN_S: f64 = 3600.0;

/// A headless run of a step of the aim point on one axis.
#[derive(Debug, Clone)]
pub struct StepRun {
    /// The axis stepped.
    pub axis: Axis,
    /// Size of the aim step, cm.
    pub step_cm: f64,
    /// Simulated time (s) and the stepped axis's state: every plant step
    /// for runs of up to [`MAX_KEPT_SAMPLES`] steps, else every
    /// `stride`-th one and the last (use [`run_step_streaming`] to see
    /// every step).
    pub samples: Vec<(f64, AxisState)>,
    /// Plant steps between kept samples (1: every step kept).
    pub stride: u64,
    /// Step metrics of the dot's displacement, cm (final value: the step),
    /// computed on every plant step while the run streams; `None` if the
    /// dot left the screen.
    pub metrics: Option<crate::analysis::StepInfo>,
    /// When the dot first left the screen, s (`None`: it never did).
    pub left_screen_s: Option<f64>,
}

/// What a streamed run reports at its end (the samples went to the
/// caller).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepSummary {
    /// Plant steps simulated.
    pub steps: u64,
    /// Step metrics of the dot's displacement, cm; `None` if the dot left
    /// the screen.
    pub metrics: Option<crate::analysis::StepInfo>,
    /// When the dot first left the screen, s (`None`: it never did).
    pub left_screen_s: Option<f64>,
}

/// The plant steps of a run of `duration_s` at steps of `dt_s`, checked
/// as `laser simulate` checks them.
pub(crate) fn check_duration(duration_s: f64, dt_s: f64) -> Result<u64, InvalidValue> {
    let bad = |reason| InvalidValue {
        key: "duration_s".into(),
        value: duration_s,
        reason,
    };
    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= MAX_RUN_S) {
        return Err(bad("must be positive and at most an hour"));
    }
    let steps = (duration_s / dt_s).round();
    if steps < 1.0 {
        return Err(bad("is shorter than one plant step (1/sim.plant_rate_hz)"));
    }
    if steps > MAX_RUN_STEPS {
        return Err(bad(
            "needs more than 2e8 plant steps: shorten it or lower sim.plant_rate_hz",
        ));
    }
    Ok(steps as u64)
}

/// Steps the aim point of `axis` by `step_cm` from the centre at t = 0 and
/// runs for `duration_s` (at most [`MAX_RUN_S`] and [`MAX_RUN_STEPS`] plant
/// steps, at least one), as fast as possible, handing every plant step's
/// time and state of that axis to `each` as it goes: nothing is kept, and
/// the metrics are computed while streaming ([`crate::analysis::StepTracker`]).
pub fn run_step_streaming(
    config: &Config,
    axis: Axis,
    step_cm: f64,
    duration_s: f64,
    mut each: impl FnMut(f64, &AxisState),
) -> Result<StepSummary, InvalidValue> {
    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= MAX_RUN_S) {
        return Err(InvalidValue {
            key: "duration_s".into(),
            value: duration_s,
            reason: "must be positive and at most an hour",
        });
    }
    if !step_cm.is_finite() || step_cm == 0.0 {
        return Err(InvalidValue {
            key: "step_cm".into(),
            value: step_cm,
            reason: "must be a non-zero number",
        });
    }
    let mut sim = Sim::new(config)?;
    let start = sim.aim_cm(axis);
    sim.set_aim(axis, start + step_cm)?;
    let steps = (duration_s / sim.timing().plant_dt_s).round();
    if steps < 1.0 {
        return Err(InvalidValue {
            key: "duration_s".into(),
            value: duration_s,
            reason: "is shorter than one plant step (1/sim.plant_rate_hz)",
        });
    }
    if steps > MAX_RUN_STEPS {
        return Err(InvalidValue {
            key: "duration_s".into(),
            value: duration_s,
            reason: "needs more than 2e8 plant steps: shorten it or lower sim.plant_rate_hz",
        });
    }
    let n = steps as u64;
    let d_cm = 100.0 * config.screen.distance_m;
    // The loop has an integrator (the gear), so the dot ends where it is
    // aimed: the final value is the commanded displacement.
    let y_final = d_cm * sim.sensor_angle(axis, start + step_cm).tan();
    let mut tracker = crate::analysis::StepTracker::new(y_final);
    let mut left_screen_s = None;
    for k in 0..=n {
        let state = sim.state();
        let ax = match axis {
            Axis::Yaw => state.yaw,
            Axis::Pitch => state.pitch,
        };
        // The dot's displacement, on or off the screen.
        tracker.push(state.t_s, d_cm * ax.theta_rad.tan());
        if left_screen_s.is_none() && ax.dot_cm.is_none() {
            left_screen_s = Some(state.t_s);
        }
        each(state.t_s, &ax);
        if k < n {
            sim.step();
        }
    }
    Ok(StepSummary {
        steps: n,
        metrics: if left_screen_s.is_some() {
            None
        } else {
            tracker.finish()
        },
        left_screen_s,
    })
}

/// [`run_step_streaming`], keeping a bounded record of the samples (see
/// [`StepRun::samples`]).
pub fn run_step(
    config: &Config,
    axis: Axis,
    step_cm: f64,
    duration_s: f64,
) -> Result<StepRun, InvalidValue> {
    // The number of steps, to choose the stride; checked again below.
    let dt = config.sim.resolve()?.plant_dt_s;
    let n = (duration_s / dt).round();
    let stride = if n.is_finite() && n >= 1.0 {
        ((n + 1.0) / MAX_KEPT_SAMPLES as f64).ceil().max(1.0) as u64
    } else {
        1
    };
    let mut samples = Vec::new();
    let mut k = 0u64;
    let mut last = None;
    let summary = run_step_streaming(config, axis, step_cm, duration_s, |t, s| {
        if k.is_multiple_of(stride) {
            samples.push((t, *s));
            last = None;
        } else {
            last = Some((t, *s));
        }
        k += 1;
    })?;
    samples.extend(last);
    Ok(StepRun {
        axis,
        step_cm,
        samples,
        stride,
        metrics: summary.metrics,
        left_screen_s: summary.left_screen_s,
    })
}
