//! Follow mode: the model's plant driven by the measured amplifier
//! command; measured minus predicted is the residual (the paper's model
//! check, Figs. 19-21, live).

use std::collections::VecDeque;

use laser_bus::hw::{AxisResidual, BridgeMode, HwAmp, HwCamera, Residual};
use twin::sim::{PlantState, Sim};
use twin::{Axis, Config};

use crate::decode::Sample;

/// The model that follows the hardware.
#[derive(Debug, Clone)]
pub struct Follower {
    sim: Sim,
    config: Config,
    /// Hardware time of sim time 0, s.
    origin_s: Option<f64>,
    last: [AxisResidual; 2],
    /// The model's dot positions (hardware time, x px, y px) over the last
    /// second, for camera frames that arrive late.
    track: VecDeque<(f64, Option<f64>, Option<f64>)>,
    /// The last measured command of each axis, V (held).
    commands: [Option<f64>; 2],
    /// The last amplifier sample of each axis: where the model starts again.
    amps: [Option<HwAmp>; 2],
    /// The last position the camera saw the dot at, px per axis.
    seen_px: [Option<f64>; 2],
    /// Times the model started again.
    restarts: u64,
}

/// How much of the model's track is kept, s.
const TRACK_S: f64 = 1.0;

/// A silence longer than this between two samples is not simulated: the
/// model starts again at the next sample instead of catching up, s.
pub const MAX_GAP_S: f64 = 1.0;

/// Most plant steps one sample may cost (the gap in steps at high plant
/// rates); a longer gap starts the model again too.
pub const MAX_STEPS_PER_SAMPLE: f64 = 50_000.0;

impl Follower {
    /// A follower with the model's parameters (at rest, centred).
    pub fn new(config: &Config) -> Result<Self, twin::params::InvalidValue> {
        Ok(Self {
            sim: Sim::new(config)?,
            config: *config,
            origin_s: None,
            last: [AxisResidual::default(); 2],
            track: VecDeque::new(),
            commands: [None; 2],
            amps: [None; 2],
            seen_px: [None; 2],
            restarts: 0,
        })
    }

    /// Times the model started again: its clock went back, or a gap of
    /// more than [`MAX_GAP_S`] (or [`MAX_STEPS_PER_SAMPLE`] steps).
    #[must_use]
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// The model's simulated time since it last started, s.
    #[must_use]
    pub fn model_time_s(&self) -> f64 {
        self.sim.time_s()
    }

    /// Starts the model again from hardware time `t_s` where the hardware
    /// was last measured (amplifier output, current and speed from its
    /// telemetry, the angle from the camera's last dot, else the model's),
    /// driven by the last measured commands.
    fn start_again(&mut self, t_s: f64) {
        let before = self.sim.state();
        if let Ok(fresh) = Sim::new(&self.config) {
            self.sim = fresh;
        }
        let px = self.config.screen.cm_per_px();
        for axis in Axis::ALL {
            let i = axis as usize;
            self.sim.set_command_override(axis, self.commands[i]);
            let Some(a) = self.amps[i] else { continue };
            let theta_rad = match self.seen_px[i] {
                Some(p) => self.sim.sensor_angle(axis, p * px),
                None if axis == Axis::Yaw => before.yaw.theta_rad,
                None => before.pitch.theta_rad,
            };
            // A state the model refuses (not finite) leaves it at rest.
            let _ = self.sim.set_plant_state(
                axis,
                PlantState {
                    v_pwm: a.v_out,
                    current_a: a.current_a,
                    omega_rad_s: a.omega_rad_s,
                    theta_rad,
                },
            );
        }
        self.origin_s = Some(t_s);
        self.track.clear();
        self.restarts += 1;
    }

    /// Brings the model to hardware time `t_s`; a clock that jumps back,
    /// or forward by more than [`MAX_GAP_S`], starts it again (a bounded
    /// amount of work per sample, whatever the time says).
    fn advance_to(&mut self, t_s: f64) {
        let origin = *self.origin_s.get_or_insert(t_s);
        let dt = self.sim.timing().plant_dt_s;
        let target = ((t_s - origin) / dt).round();
        let now = self.sim.state().step as f64;
        let steps = target - now;
        if !(steps >= 0.0 && steps * dt <= MAX_GAP_S && steps <= MAX_STEPS_PER_SAMPLE) {
            self.start_again(t_s);
        } else {
            self.sim.run(steps as u64);
        }
        let s = self.sim.state();
        let px = self.config.screen.cm_per_px();
        if self.track.back().is_none_or(|b| b.0 < t_s) {
            self.track.push_back((
                t_s,
                s.yaw.dot_cm.map(|c| c / px),
                s.pitch.dot_cm.map(|c| c / px),
            ));
        }
        while self.track.front().is_some_and(|f| f.0 < t_s - TRACK_S) {
            self.track.pop_front();
        }
    }

    /// The model's dot at hardware time `t_s`, px (linear between the
    /// tracked points).
    fn dot_at(&self, t_s: f64) -> (Option<f64>, Option<f64>) {
        let i = self.track.partition_point(|p| p.0 < t_s);
        match (
            i.checked_sub(1).and_then(|j| self.track.get(j)),
            self.track.get(i),
        ) {
            (Some(a), Some(b)) if b.0 > a.0 => between(a, b, t_s),
            (_, Some(b)) => (b.1, b.2),
            (Some(a), None) => (a.1, a.2),
            (None, None) => (None, None),
        }
    }

    fn amp(&mut self, axis: Axis, a: &HwAmp) -> Residual {
        self.advance_to(a.t_s);
        let predicted = self.sim.state();
        let p = predicted.yaw;
        let p = if axis == Axis::Yaw {
            p
        } else {
            predicted.pitch
        };
        let r = &mut self.last[axis as usize];
        r.omega_measured = Some(a.omega_rad_s);
        r.omega_predicted = Some(p.omega_rad_s);
        r.omega_residual = Some(a.omega_rad_s - p.omega_rad_s);
        // The measured command drives the plant from here on (held).
        self.commands[axis as usize] = Some(a.v_cmd);
        self.amps[axis as usize] = Some(*a);
        self.sim.set_command_override(axis, Some(a.v_cmd));
        self.residual(a.t_s)
    }

    fn camera(&mut self, c: &HwCamera) -> Residual {
        // Frames arrive after their capture: compare with the model then.
        let (x, y) = self.dot_at(c.t_s);
        for (axis, measured) in [(Axis::Yaw, c.x_px), (Axis::Pitch, c.y_px)] {
            if measured.is_some() {
                self.seen_px[axis as usize] = measured;
            }
            let predicted = if axis == Axis::Yaw { x } else { y };
            let r = &mut self.last[axis as usize];
            r.px_measured = measured;
            r.px_predicted = predicted;
            r.px_residual = measured.zip(predicted).map(|(m, p)| m - p);
        }
        self.residual(c.t_s)
    }

    fn residual(&self, t_s: f64) -> Residual {
        Residual {
            t_s,
            mode: BridgeMode::Follow,
            yaw: self.last[0],
            pitch: self.last[1],
        }
    }

    /// Takes in one sample and returns the residual after it.
    pub fn take(&mut self, sample: &Sample) -> Residual {
        match sample {
            Sample::Amp(axis, a) => self.amp(*axis, a),
            Sample::Camera(c) => self.camera(c),
        }
    }
}

/// A dot `(t_s, x_px, y_px)` at `t_s` between two tracked ones `a` and `b`
/// (`a.0 < b.0`), linearly.
pub(crate) fn between(
    a: &(f64, Option<f64>, Option<f64>),
    b: &(f64, Option<f64>, Option<f64>),
    t_s: f64,
) -> (Option<f64>, Option<f64>) {
    let u = (t_s - a.0) / (b.0 - a.0);
    let lerp = |x: Option<f64>, y: Option<f64>| x.zip(y).map(|(x, y)| x + u * (y - x));
    (lerp(a.1, b.1), lerp(a.2, b.2))
}
