//! The simulation on a moving base: both axes' drives and the two gimbals
//! as one coupled plant ([`crate::gimbal::CoupledPlant`]), the base moving
//! as its profile or a measured series says, the dot where the line of
//! sight from the moving base meets the screen; each axis's controller
//! and camera pipeline as on a still base.

use nalgebra::Vector3;

use crate::base::{BaseMotion, BaseRates, BaseSeries, Jitter};
use crate::blocks::Sensor;
use crate::gimbal::{BaseSample, CoupledPlant, feed_forward_rates};
use crate::model::velocity_plant;
use crate::params::{Axis, Config, InvalidValue};

/// Where the base's motion comes from.
#[derive(Debug, Clone)]
pub enum BaseSource {
    /// A profile.
    Motion(BaseMotion),
    /// A measured series.
    Series(BaseSeries),
    /// Live rates (an IMU on the bus): the newest, held.
    Live(BaseRates),
}

impl BaseSource {
    /// The base's rates at `t_s`.
    #[must_use]
    pub fn rates(&self, t_s: f64) -> BaseRates {
        match self {
            BaseSource::Motion(m) => m.rates(t_s),
            BaseSource::Series(s) => s.rates(t_s),
            BaseSource::Live(r) => *r,
        }
    }
}

/// What the base is doing, for the state.
#[derive(
    Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub struct BaseState {
    /// The base's rate `[p, q, r]`, deg/s.
    pub rate_dps: [f64; 3],
    /// The base's attitude as roll, pitch, yaw (x, y, z), deg.
    pub attitude_deg: [f64; 3],
    /// Whether the base rates are fed forward into the gimbal rates.
    pub feedforward: bool,
    /// Each axis's pointing jitter: the RMS of the dot's distance from the
    /// aim point over the last second of sim time, cm (`[yaw, pitch]`;
    /// `None` before any sample, or while the dot is off the screen).
    pub jitter_rms_cm: [Option<f64>; 2],
}

/// Blocks of the running jitter: 100 of 10 ms make its second.
const JITTER_BLOCKS: usize = 100;

/// The RMS of a signal over the last second, from sums of squares per
/// 10 ms block.
#[derive(Debug, Clone, Default)]
pub(super) struct RunningRms {
    blocks: std::collections::VecDeque<(f64, u32)>,
    current: (f64, u32),
    per_block: u32,
}

impl RunningRms {
    fn new(steps_per_s: f64) -> Self {
        Self {
            per_block: ((steps_per_s / JITTER_BLOCKS as f64).round() as u32).max(1),
            ..Self::default()
        }
    }

    fn push(&mut self, v: Option<f64>) {
        if let Some(v) = v.filter(|v| v.is_finite()) {
            self.current.0 += v * v;
        }
        self.current.1 += 1;
        if self.current.1 >= self.per_block {
            if self.blocks.len() == JITTER_BLOCKS {
                self.blocks.pop_front();
            }
            self.blocks.push_back(self.current);
            self.current = (0.0, 0);
        }
    }

    fn rms(&self) -> Option<f64> {
        let (sum, n) = self
            .blocks
            .iter()
            .fold((0.0, 0u32), |(s, n), b| (s + b.0, n + b.1));
        (n > 0).then(|| (sum / f64::from(n)).sqrt())
    }
}

/// The coupled plant and its base.
#[derive(Debug, Clone)]
pub(super) struct Coupled {
    pub(super) plant: CoupledPlant,
    pub(super) base: BaseSource,
    feedforward: bool,
    /// Command volts per rad/s of gimbal rate, per axis: the inverse of
    /// the drive's steady speed per volt, through the gear.
    volts_per_rate: [f64; 2],
    gear: [f64; 2],
    /// The running jitter of each axis.
    pub(super) jitter: [RunningRms; 2],
    /// The dot was off the screen within the last second, per axis.
    lost_for: [u32; 2],
    steps_per_s: u32,
}

impl Coupled {
    /// The coupled plant for `config`, the base moving as `base`.
    pub(super) fn new(config: &Config, base: BaseSource) -> Result<Self, InvalidValue> {
        let (yaw, pitch) = (&config.yaw.plant, &config.pitch.plant);
        let plant = CoupledPlant::new(yaw, pitch, &config.gimbal)?;
        let per_volt = |p: &crate::PlantParams| {
            // Motor speed per command volt at rest, times the gear: laser
            // rate per volt.
            velocity_plant(p).dc_gain().unwrap_or(f64::NAN) * p.gear_ratio
        };
        Ok(Self {
            plant,
            base,
            feedforward: config.base.feedforward,
            volts_per_rate: [1.0 / per_volt(yaw), 1.0 / per_volt(pitch)],
            gear: [yaw.gear_ratio, pitch.gear_ratio],
            jitter: [RunningRms::default(), RunningRms::default()],
            lost_for: [0; 2],
            steps_per_s: 0,
        })
    }

    /// Sets the plant rate the running jitter counts its second in.
    pub(super) fn with_rate(mut self, steps_per_s: f64) -> Self {
        self.jitter = [RunningRms::new(steps_per_s), RunningRms::new(steps_per_s)];
        self.steps_per_s = steps_per_s.round().max(1.0) as u32;
        self
    }

    /// One plant step's pointing error of each axis, cm (`None`: the dot
    /// is off the screen).
    pub(super) fn record_error(&mut self, errors: [Option<f64>; 2]) {
        for ((jitter, lost), e) in self.jitter.iter_mut().zip(&mut self.lost_for).zip(errors) {
            jitter.push(e);
            *lost = if e.is_none() {
                self.steps_per_s
            } else {
                lost.saturating_sub(1)
            };
        }
    }

    /// Advances by `dt_s` from sim time `t_s` with the controllers'
    /// commands `v_c` (and the feed-forward of the base rates, when on).
    pub(super) fn step(&mut self, t_s: f64, dt_s: f64, v_c: [f64; 2]) -> [f64; 2] {
        let r = self.base.rates(t_s);
        let w_b = Vector3::from(r.w);
        let mut v = v_c;
        if self.feedforward {
            let q = nalgebra::Vector2::from(self.plant.angles_rad());
            if let Some(ff) = feed_forward_rates(&q, &w_b) {
                for a in 0..2 {
                    let add = ff[a] * self.volts_per_rate[a];
                    if add.is_finite() {
                        v[a] += add;
                    }
                }
            }
        }
        self.plant.step(
            dt_s,
            v,
            BaseSample {
                w_b,
                dw_b: Vector3::from(r.dw),
            },
        );
        v
    }

    /// The angle that puts the dot where the line of sight from the moving
    /// base meets the screen, per axis, as each axis's sensor reads angles
    /// (an angle past the edge when the line of sight misses the screen's
    /// plane).
    pub(super) fn seen_angles(&self, sensors: [&Sensor; 2]) -> [f64; 2] {
        match self.plant.screen_cm(&sensors[0].screen) {
            Some([x, y]) => [sensors[0].angle_of(x), sensors[1].angle_of(y)],
            None => [std::f64::consts::FRAC_PI_2; 2],
        }
    }

    /// The plant of axis `a` as today's axis state: `[v_pwm, i, motor
    /// speed, shaft angle]`.
    pub(super) fn axis_state(&self, a: Axis) -> [f64; 4] {
        let i = a as usize;
        [
            self.plant.v_pwm()[i],
            self.plant.currents_a()[i],
            self.plant.motor_speeds_rad_s()[i],
            self.plant.angles_rad()[i] / self.gear[i],
        ]
    }

    /// What the base is doing now.
    pub(super) fn state(&self) -> BaseState {
        let w = self.plant.base_rate_rad_s();
        let (roll, pitch, yaw) = self.plant.base_attitude().euler_angles();
        BaseState {
            rate_dps: [w.x.to_degrees(), w.y.to_degrees(), w.z.to_degrees()],
            attitude_deg: [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()],
            feedforward: self.feedforward,
            jitter_rms_cm: std::array::from_fn(|i| {
                if self.lost_for[i] > 0 {
                    None
                } else {
                    self.jitter[i].rms()
                }
            }),
        }
    }
}

/// A run on a moving base.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BaseRun {
    /// Simulated time, s.
    pub duration_s: f64,
    /// The jitter is measured from this time on (the transient before it
    /// is left out), s.
    pub measured_from_s: f64,
    /// Jitter of yaw and pitch, measured: the dot's distance from the aim
    /// point (`None` when the dot was off the screen in the measured half).
    pub yaw: Option<Jitter>,
    /// Jitter of pitch.
    pub pitch: Option<Jitter>,
    /// The time the dot first left the screen (the transient included), if
    /// it did, s.
    pub left_screen_s: Option<f64>,
}

/// Runs `config` for `duration_s` with the base moving as `base` and the
/// aim point at the centre, and measures each axis's jitter over the
/// second half.
pub fn run_on_base(
    config: &Config,
    base: BaseSource,
    duration_s: f64,
) -> Result<BaseRun, InvalidValue> {
    let mut sim = super::Sim::new(config)?;
    sim.set_base(base)?;
    let dt = sim.timing().plant_dt_s;
    let steps = super::check_duration(duration_s, dt)?;
    let from = steps / 2;
    let (mut sums, mut peaks) = ([0.0f64; 2], [0.0f64; 2]);
    // When the dot first left (from the start, the transient too), and
    // whether it was off in the measured half.
    let (mut left, mut off_measured) = (None, false);
    for k in 0..steps {
        sim.step();
        let s = sim.state();
        for (i, a) in [s.yaw, s.pitch].iter().enumerate() {
            match a.dot_cm {
                Some(d) if k >= from => {
                    let e = d - a.aim_cm;
                    sums[i] += e * e;
                    peaks[i] = peaks[i].max(e.abs());
                }
                Some(_) => {}
                None => {
                    left.get_or_insert(s.t_s);
                    off_measured |= k >= from;
                }
            }
        }
    }
    let n = (steps - from).max(1) as f64;
    let screen = config.screen;
    let jitter = |i: usize| {
        let (rms, peak) = ((sums[i] / n).sqrt(), peaks[i]);
        let urad = |cm: f64| (cm / (100.0 * screen.distance_m)).atan() * 1e6;
        Jitter {
            rms_px: rms / screen.cm_per_px(),
            peak_px: peak / screen.cm_per_px(),
            rms_cm: rms,
            peak_cm: peak,
            rms_urad: urad(rms),
            peak_urad: urad(peak),
        }
    };
    let on = !off_measured;
    Ok(BaseRun {
        duration_s,
        measured_from_s: from as f64 * dt,
        yaw: on.then(|| jitter(0)),
        pitch: on.then(|| jitter(1)),
        left_screen_s: left,
    })
}
