//! An emulated gimbal that stands in for the hardware: its own plant
//! (parameters that may differ from the twin's), a PIDF on a 1 kHz
//! real-time target, amplifier telemetry at 1 kHz, and a 30 fps camera
//! with noise, one frame of latency and dropped frames. Its controller
//! takes new gains as the real one does, and its loop may have more delay
//! than the twin's (to make a plant that gains safe on paper destabilise).

use std::collections::VecDeque;

use laser_bus::hw::{HwAmp, HwCamera};
use twin::rng::Noise;
use twin::sim::{Profile, Sim};
use twin::{Axis, Config};

use crate::decode::Sample;

/// How the emulated hardware differs from the twin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmulatorOptions {
    /// Factor on the gimbal inertia of both axes (1: the twin's plant).
    pub inertia_scale: f64,
    /// Camera position noise, px (standard deviation).
    pub noise_px: f64,
    /// Camera frame rate, Hz.
    pub camera_fps: f64,
    /// Frames of latency before a frame is reported.
    pub latency_frames: u32,
    /// Probability that a frame is lost.
    pub drop_probability: f64,
    /// Seed of noise and drops.
    pub seed: u64,
    /// Hardware clock at the start, s.
    pub clock_origin_s: f64,
    /// Extra delay in the loop, ms: the controller sees the dot this late
    /// (0: the 1 kHz sampling only).
    pub delay_ms: f64,
    /// The plant of each axis (yaw, pitch), in place of the twin's with
    /// its inertia scaled (`--plant FILE`).
    pub plant: Option<[twin::PlantParams; 2]>,
    /// Time from capture until a frame is reported, ms, in place of
    /// `latency_frames` (a `--plant` file's `[sim] camera_latency_ms`).
    pub camera_latency_ms: Option<f64>,
}

impl Default for EmulatorOptions {
    fn default() -> Self {
        Self {
            inertia_scale: 1.2,
            noise_px: 0.3,
            camera_fps: 30.0,
            latency_frames: 1,
            drop_probability: 0.02,
            seed: 1,
            clock_origin_s: 1000.0,
            delay_ms: 0.0,
            plant: None,
            camera_latency_ms: None,
        }
    }
}

/// The emulated gimbal.
#[derive(Debug, Clone)]
pub struct Emulator {
    sim: Sim,
    options: EmulatorOptions,
    amp_every: u64,
    camera_every: u64,
    /// Plant steps from capture until a frame is reported.
    latency_steps: u64,
    frame: u64,
    pending: VecDeque<(u64, HwCamera)>,
    noise: Noise,
    /// Time the hardware's clock went on without the gimbal simulated (a
    /// host too busy to keep up), s.
    skipped_s: f64,
}

impl Emulator {
    /// An emulated gimbal from the twin's parameters, changed as `options`
    /// say; its controller runs at 1 kHz (the dSPACE profile).
    pub fn new(
        config: &Config,
        options: EmulatorOptions,
    ) -> Result<Self, twin::params::InvalidValue> {
        let mut c = *config;
        for axis in Axis::ALL {
            let plant = &mut c.axis_mut(axis).plant;
            match options.plant {
                Some(p) => *plant = p[axis as usize],
                None => plant.j_kg_m2 *= options.inertia_scale,
            }
        }
        c.sim = twin::sim::SimParams {
            profile: Profile::Dspace,
            camera_latency_ms: Some(options.delay_ms),
            // The controller sees the camera's noise too (a loop at rest
            // is never exactly at rest).
            noise_px: Some(options.noise_px),
            seed: Some(options.seed.wrapping_add(1)),
            ..twin::sim::SimParams::default()
        };
        let sim = Sim::new(&c)?;
        let rate = 1.0 / sim.timing().plant_dt_s;
        let camera_every = ((rate / options.camera_fps).round() as u64).max(1);
        let latency_steps = match options.camera_latency_ms {
            Some(ms) => (ms * 1e-3 * rate).round().max(0.0) as u64,
            None => camera_every * u64::from(options.latency_frames),
        };
        Ok(Self {
            latency_steps,
            amp_every: u64::from(sim.timing().controller_every),
            camera_every,
            sim,
            options,
            frame: 0,
            pending: VecDeque::new(),
            noise: Noise::new(options.seed),
            skipped_s: 0.0,
        })
    }

    /// Lets the hardware's clock go on by `s` seconds without simulating:
    /// what a real-time target that missed its deadlines reports (its
    /// stamps stay on the wall clock; the gimbal holds meanwhile).
    pub fn skip(&mut self, s: f64) {
        if s.is_finite() && s > 0.0 {
            self.skipped_s += s;
        }
    }

    /// Moves the emulated aim point.
    pub fn set_aim(&mut self, axis: Axis, aim_cm: f64) -> Result<(), twin::params::InvalidValue> {
        self.sim.set_aim(axis, aim_cm)
    }

    /// New gains for the controller of one axis (bumpless), as the real
    /// controller takes them.
    pub fn set_gains(
        &mut self,
        axis: Axis,
        gains: twin::Gains,
    ) -> Result<(), twin::params::InvalidValue> {
        self.sim.set_gains(axis, gains)
    }

    /// The extra delay in the emulated controller's loop, ms.
    #[must_use]
    pub fn delay_ms(&self) -> f64 {
        self.options.delay_ms
    }

    /// The gains in force on one axis.
    #[must_use]
    pub fn gains(&self, axis: Axis) -> twin::Gains {
        self.sim.config().axis(axis).gains
    }

    /// Hardware time now, s.
    #[must_use]
    pub fn t_s(&self) -> f64 {
        self.options.clock_origin_s + self.skipped_s + self.sim.time_s()
    }

    /// Runs `steps` plant steps and returns the telemetry they produce, in
    /// the order the hardware sends it.
    pub fn advance(&mut self, steps: u64) -> Vec<Sample> {
        let mut out = Vec::new();
        let px = self.sim.config().screen.cm_per_px();
        for _ in 0..steps {
            let k = self.sim.state().step;
            let before = self.sim.state();
            if k.is_multiple_of(self.camera_every) {
                self.frame += 1;
                let lost = self.noise.uniform() < self.options.drop_probability;
                if !lost {
                    let mut pos = |cm: Option<f64>| {
                        cm.map(|c| c / px + self.options.noise_px * self.noise.gaussian())
                    };
                    let (x, y) = (pos(before.yaw.dot_cm), pos(before.pitch.dot_cm));
                    let found = x.is_some() && y.is_some();
                    let frame = HwCamera {
                        t_s: self.t_s(),
                        frame: self.frame,
                        x_px: x.filter(|_| found),
                        y_px: y.filter(|_| found),
                        found,
                    };
                    let due = k + self.latency_steps;
                    self.pending.push_back((due, frame));
                }
            }
            while self.pending.front().is_some_and(|(due, _)| *due <= k) {
                if let Some((_, f)) = self.pending.pop_front() {
                    out.push(Sample::Camera(f));
                }
            }
            let t_s = self.t_s();
            self.sim.step();
            if k.is_multiple_of(self.amp_every) {
                // The command the target computed now, with the speed,
                // current and output measured now.
                let after = self.sim.state();
                for (axis, b, a) in [
                    (Axis::Yaw, before.yaw, after.yaw),
                    (Axis::Pitch, before.pitch, after.pitch),
                ] {
                    out.push(Sample::Amp(
                        axis,
                        HwAmp {
                            t_s,
                            v_cmd: a.v_c,
                            v_out: b.v_pwm,
                            current_a: b.current_a,
                            omega_rad_s: b.omega_rad_s,
                        },
                    ));
                }
            }
        }
        out
    }
}
