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
    /// See through the virtual webcam (its default camera, with this
    /// look): each frame is rendered from the gimbal's dot over half a
    /// frame period and the dot found in it by blob analysis, in place of
    /// the dot's position with `noise_px` added.
    pub render: Option<crate::camera::Look>,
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
            render: None,
        }
    }
}

/// The emulated gimbal's own camera: the virtual webcam and the tracker.
#[derive(Debug, Clone)]
struct Seeing {
    webcam: crate::camera::render::Webcam,
    table: crate::camera::render::NoiseTable,
    params: crate::camera::BlobParams,
    /// The dot over the newest half frame period, cm (None: off the
    /// screen), one a plant step.
    exposure: VecDeque<Option<(f64, f64)>>,
    exposure_steps: usize,
    /// Frames in which the dot was not found.
    misses: u64,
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
    seeing: Option<Box<Seeing>>,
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
        let seeing = match options.render {
            Some(look) => {
                let calibration = crate::camera::Calibration::new(
                    crate::camera::render::DEFAULT_CAMERA,
                    &c.screen,
                )
                .map_err(|_| twin::params::InvalidValue {
                    key: "screen".into(),
                    value: c.screen.size_cm,
                    reason: "the virtual webcam cannot see this screen",
                })?;
                Some(Box::new(Seeing {
                    webcam: crate::camera::render::Webcam::new(look, calibration),
                    table: crate::camera::render::NoiseTable::new(options.seed.wrapping_add(2)),
                    params: crate::camera::BlobParams::default(),
                    exposure: VecDeque::new(),
                    exposure_steps: (camera_every as usize / 2).max(1),
                    misses: 0,
                }))
            }
            None => None,
        };
        Ok(Self {
            seeing,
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
            if let Some(seeing) = self.seeing.as_deref_mut() {
                seeing
                    .exposure
                    .push_back(before.yaw.dot_cm.zip(before.pitch.dot_cm));
                while seeing.exposure.len() > seeing.exposure_steps {
                    seeing.exposure.pop_front();
                }
            }
            if k.is_multiple_of(self.camera_every) {
                self.frame += 1;
                let lost = self.noise.uniform() < self.options.drop_probability;
                if !lost {
                    let (x, y) = match self.seeing.as_deref_mut() {
                        Some(seeing) => seeing.look(&mut self.noise),
                        None => {
                            let mut pos = |cm: Option<f64>| {
                                cm.map(|c| c / px + self.options.noise_px * self.noise.gaussian())
                            };
                            (pos(before.yaw.dot_cm), pos(before.pitch.dot_cm))
                        }
                    };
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

impl Seeing {
    /// The dot as the camera finds it in a frame rendered from the
    /// exposure, the paper's screen px (None: not found).
    fn look(&mut self, noise: &mut Noise) -> (Option<f64>, Option<f64>) {
        // A dot off the screen for part of the exposure is drawn off it.
        let path: Option<Vec<(f64, f64)>> = {
            let n = self.exposure.len();
            let every = (n / 8).max(1);
            self.exposure.iter().step_by(every).copied().collect()
        };
        let path = path.unwrap_or_else(|| vec![(-100.0, -100.0)]);
        match self.webcam.frame(&path, noise, &self.table) {
            Ok((frame, _)) => {
                let t = crate::camera::track(&frame, self.webcam.calibration(), &self.params);
                if !t.found {
                    self.misses += 1;
                }
                (t.x_px, t.y_px)
            }
            Err(_) => {
                self.misses += 1;
                (None, None)
            }
        }
    }
}
