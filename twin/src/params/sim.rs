//! Simulation profiles: plant step, controller rate, camera rate and
//! latency, quantisation and noise.

use serde::{Deserialize, Serialize};

use crate::params::InvalidValue;

/// A named set of sampling choices.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// Controller and camera at the plant rate, no latency, sub-pixel
    /// centroids: the twin behaves like the paper's continuous model.
    #[default]
    Paper,
    /// Controller at 1 kHz (the dSPACE DS1104 board), ideal sensor.
    Dspace,
    /// Controller at 1 kHz, a 30 fps camera one frame late, whole pixels.
    Webcam,
}

impl Profile {
    /// All profiles, for help texts.
    pub const ALL: [Profile; 3] = [Profile::Paper, Profile::Dspace, Profile::Webcam];

    /// Their names, in the order of [`Profile::ALL`] (the command line's
    /// choices).
    pub const NAMES: [&'static str; 3] = ["paper", "dspace", "webcam"];

    /// The lowercase name used in files and on the command line.
    #[must_use]
    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }
}

impl std::str::FromStr for Profile {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Profile::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| format!("unknown profile `{s}` (expected paper, dspace or webcam)"))
    }
}

/// The `[sim]` table of the parameter file: a profile, and any of its
/// choices overridden one by one.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SimParams {
    /// The profile the other fields override. Default `paper`.
    #[serde(default)]
    pub profile: Profile,
    /// Plant integration rate, Hz. Default 10 000.
    pub plant_rate_hz: Option<f64>,
    /// Controller sampling rate, Hz (zero-order hold between samples).
    pub controller_rate_hz: Option<f64>,
    /// Camera frame rate, Hz.
    pub camera_rate_hz: Option<f64>,
    /// Camera and image-processing latency, ms.
    pub camera_latency_ms: Option<f64>,
    /// How well the camera latency is known: its standard deviation, ms
    /// (exact when left out; `laser analyze --uncertainty` samples it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_latency_std_ms: Option<f64>,
    /// Round the camera's positions to whole pixels.
    #[serde(rename = "quantise")]
    pub quantize: Option<bool>,
    /// Standard deviation of the camera's position noise, px. Default 0.
    pub noise_px: Option<f64>,
    /// Seed of the noise, so that runs are reproducible. Default 0.
    pub seed: Option<u64>,
}

/// Default plant integration rate, Hz.
pub const PLANT_RATE_HZ: f64 = 10_000.0;

/// Slowest plant rate accepted, Hz: a plant step of a second is already
/// twenty amplifier time constants (the exact discretisation stays right,
/// but the camera and the controller cannot be slower than the plant).
pub const MIN_PLANT_RATE_HZ: f64 = 1.0;

/// Fastest plant rate accepted, Hz: a 0.1 us step, a hundred times finer
/// than the armature's fastest pole needs; beyond it a second of simulated
/// time costs minutes of work.
pub const MAX_PLANT_RATE_HZ: f64 = 1e7;

/// Resolved sampling of a simulation, in plant steps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Timing {
    /// The profile these choices started from.
    pub profile: Profile,
    /// Plant step, s.
    pub plant_dt_s: f64,
    /// Plant steps per controller sample.
    pub controller_every: u32,
    /// Plant steps per camera frame.
    pub camera_every: u32,
    /// Plant steps from a frame to its measurement reaching the controller.
    pub camera_latency_steps: u32,
    /// Whether positions are rounded to whole pixels.
    #[serde(rename = "quantise")]
    pub quantize: bool,
    /// Position noise, px (standard deviation).
    pub noise_px: f64,
    /// Noise seed.
    pub seed: u64,
}

impl Timing {
    /// Whether the controller runs in continuous time with the plant: the
    /// `paper` profile with its controller and an ideal camera (no latency,
    /// quantisation or noise) at the plant rate. The other profiles sample
    /// their controller even at the plant rate.
    #[must_use]
    pub fn continuous(&self) -> bool {
        self.profile == Profile::Paper
            && self.controller_every == 1
            && self.camera_every == 1
            && self.camera_latency_steps == 0
            && !self.quantize
            && self.noise_px == 0.0
    }

    /// Controller sampling period, s.
    #[must_use]
    pub fn controller_dt_s(&self) -> f64 {
        self.plant_dt_s * f64::from(self.controller_every)
    }

    /// Camera frame period, s.
    #[must_use]
    pub fn camera_dt_s(&self) -> f64 {
        self.plant_dt_s * f64::from(self.camera_every)
    }

    /// Camera latency, s.
    #[must_use]
    pub fn camera_latency_s(&self) -> f64 {
        self.plant_dt_s * f64::from(self.camera_latency_steps)
    }

    /// The pure delay that stands for this sampling in the linear analysis,
    /// ms: the camera latency plus half of each zero-order hold (camera
    /// frame and controller sample); 0 when the loop is continuous. An
    /// approximation that misses sampled-loop instability: the exact
    /// verdict is [`crate::model::sampled_stability`] (and
    /// [`crate::model::analyze_timed`]).
    #[must_use]
    pub fn equivalent_delay_ms(&self) -> f64 {
        if self.continuous() {
            return 0.0;
        }
        1e3 * (self.camera_latency_s() + 0.5 * (self.camera_dt_s() + self.controller_dt_s()))
    }
}

fn rate(key: &str, v: f64) -> Result<f64, InvalidValue> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(InvalidValue {
            key: key.to_owned(),
            value: v,
            reason: "must be a positive rate",
        })
    }
}

/// Plant steps per period of `rate_hz`, which must not be faster than the
/// plant (the controller and the camera act on plant steps).
fn steps(plant_rate_hz: f64, rate_hz: f64, key: &str) -> Result<u32, InvalidValue> {
    let ratio = plant_rate_hz / rate(key, rate_hz)?;
    // The allowance keeps rates equal up to rounding from being refused.
    if ratio < 1.0 - 1e-9 {
        return Err(InvalidValue {
            key: key.to_owned(),
            value: rate_hz,
            reason: "is faster than sim.plant_rate_hz: the controller and the camera act on \
                     plant steps, so their rates must be at most the plant rate",
        });
    }
    let n = ratio.round();
    if n > f64::from(u32::MAX) {
        return Err(InvalidValue {
            key: key.to_owned(),
            value: rate_hz,
            reason: "is too slow for the plant rate",
        });
    }
    Ok((n as u32).max(1))
}

impl SimParams {
    /// The sampling these parameters ask for, checked.
    pub fn resolve(&self) -> Result<Timing, InvalidValue> {
        let plant = rate(
            "sim.plant_rate_hz",
            self.plant_rate_hz.unwrap_or(PLANT_RATE_HZ),
        )?;
        if !(MIN_PLANT_RATE_HZ..=MAX_PLANT_RATE_HZ).contains(&plant) {
            return Err(InvalidValue {
                key: "sim.plant_rate_hz".into(),
                value: plant,
                reason: "must be between 1 Hz and 1e7 Hz (10 MHz)",
            });
        }
        let (controller, camera, latency_ms, quantize) = match self.profile {
            Profile::Paper => (plant, plant, 0.0, false),
            Profile::Dspace => (1000.0, plant, 0.0, false),
            Profile::Webcam => (1000.0, 30.0, 1000.0 / 30.0, true),
        };
        let latency_ms = self.camera_latency_ms.unwrap_or(latency_ms);
        if !latency_ms.is_finite() || latency_ms < 0.0 {
            return Err(InvalidValue {
                key: "sim.camera_latency_ms".into(),
                value: latency_ms,
                reason: "must be a finite number, not negative",
            });
        }
        if let Some(std) = self.camera_latency_std_ms
            && !(std.is_finite() && std >= 0.0)
        {
            return Err(InvalidValue {
                key: "sim.camera_latency_std_ms".into(),
                value: std,
                reason: "must be a finite standard deviation, not negative",
            });
        }
        let noise_px = self.noise_px.unwrap_or(0.0);
        if !noise_px.is_finite() || noise_px < 0.0 {
            return Err(InvalidValue {
                key: "sim.noise_px".into(),
                value: noise_px,
                reason: "must be a finite number, not negative",
            });
        }
        let latency_steps = (latency_ms * 1e-3 * plant).round();
        if latency_ms > 0.0 && latency_steps == 0.0 {
            return Err(InvalidValue {
                key: "sim.camera_latency_ms".into(),
                value: latency_ms,
                reason: "is shorter than half a plant step and would be lost: must be 0 or \
                         at least half of 1/sim.plant_rate_hz",
            });
        }
        if latency_steps > 1e9 {
            return Err(InvalidValue {
                key: "sim.camera_latency_ms".into(),
                value: latency_ms,
                reason: "is too long",
            });
        }
        Ok(Timing {
            profile: self.profile,
            plant_dt_s: 1.0 / plant,
            controller_every: steps(
                plant,
                self.controller_rate_hz.unwrap_or(controller),
                "sim.controller_rate_hz",
            )?,
            camera_every: steps(
                plant,
                self.camera_rate_hz.unwrap_or(camera),
                "sim.camera_rate_hz",
            )?,
            camera_latency_steps: latency_steps as u32,
            quantize: self.quantize.unwrap_or(quantize),
            noise_px,
            seed: self.seed.unwrap_or(0),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profiles_set_rates_and_latency() {
        let paper = SimParams::default().resolve().expect("paper");
        assert_eq!(
            (
                paper.controller_every,
                paper.camera_every,
                paper.camera_latency_steps
            ),
            (1, 1, 0)
        );
        assert!(!paper.quantize);
        let dspace = SimParams {
            profile: Profile::Dspace,
            ..SimParams::default()
        }
        .resolve()
        .expect("dspace");
        assert_eq!(dspace.controller_every, 10);
        assert_eq!(dspace.camera_every, 1);
        let webcam = SimParams {
            profile: Profile::Webcam,
            ..SimParams::default()
        }
        .resolve()
        .expect("webcam");
        assert_eq!(webcam.camera_every, 333);
        assert_eq!(webcam.camera_latency_steps, 333);
        assert!(webcam.quantize);
    }

    #[test]
    fn each_choice_can_be_overridden() {
        let t = SimParams {
            profile: Profile::Webcam,
            camera_latency_ms: Some(5.0),
            quantize: Some(false),
            controller_rate_hz: Some(2000.0),
            ..SimParams::default()
        }
        .resolve()
        .expect("timing");
        assert_eq!(t.camera_latency_steps, 50);
        assert_eq!(t.controller_every, 5);
        assert!(!t.quantize);
    }

    #[test]
    fn bad_rates_are_refused() {
        for p in [
            SimParams {
                plant_rate_hz: Some(0.0),
                ..SimParams::default()
            },
            SimParams {
                controller_rate_hz: Some(f64::NAN),
                ..SimParams::default()
            },
            SimParams {
                camera_latency_ms: Some(-1.0),
                ..SimParams::default()
            },
            SimParams {
                noise_px: Some(f64::INFINITY),
                ..SimParams::default()
            },
        ] {
            assert!(p.resolve().is_err(), "{p:?}");
        }
        assert!("fast".parse::<Profile>().is_err());
    }

    #[test]
    fn sampling_faster_than_the_plant_is_refused() {
        // dSPACE's 1 kHz controller on a 250 Hz plant would silently run at
        // 250 Hz (and then as the paper's continuous controller).
        let slow_plant = SimParams {
            profile: Profile::Dspace,
            plant_rate_hz: Some(250.0),
            ..SimParams::default()
        };
        let e = slow_plant
            .resolve()
            .expect_err("controller faster than the plant");
        assert_eq!(e.key, "sim.controller_rate_hz");
        assert_eq!(e.value, 1000.0);
        assert!(e.to_string().contains("at most the plant rate"), "{e}");
        let fast_camera = SimParams {
            camera_rate_hz: Some(20_000.0),
            ..SimParams::default()
        };
        let e = fast_camera
            .resolve()
            .expect_err("camera faster than the plant");
        assert_eq!(e.key, "sim.camera_rate_hz");
        let lost_latency = SimParams {
            camera_latency_ms: Some(0.04),
            ..SimParams::default()
        };
        let e = lost_latency
            .resolve()
            .expect_err("latency below half a step");
        assert_eq!(e.key, "sim.camera_latency_ms");
        // At the plant rate, and the paper profile at any plant rate, is
        // fine; only the paper profile runs its controller continuously.
        for p in [
            SimParams {
                profile: Profile::Dspace,
                plant_rate_hz: Some(1000.0),
                ..SimParams::default()
            },
            SimParams {
                plant_rate_hz: Some(20.0),
                ..SimParams::default()
            },
        ] {
            let t = p.resolve().expect("accepted");
            assert_eq!(t.controller_every, 1);
            assert_eq!(t.continuous(), p.profile == Profile::Paper);
        }
    }
}
