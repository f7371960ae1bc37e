//! The coupled two-axis gimbal on a moving base (GIMBAL.md, after
//! Ekstrand 2001): both gimbal bodies with full inertia matrices, both
//! drives (amplifier, armature, motor, gear) joined to them, and the
//! base's rotation, which enters through the bodies' inertial rates and
//! through each motor's stator.
//!
//! Frames: the room N (x from the laser to the screen, y right, z down),
//! the base B (`R_base` from B to N, integrated from the base rate), the
//! outer (yaw) body A with `R_BA = Rz(psi)`, the inner (pitch) body E with
//! `R_AE = Ry(theta)`; the laser points along E's x axis.
//!
//! Gear convention: the paper's by default, the gimbal angle kg times the
//! motor angle (`n = 1/kg` motor radians per gimbal radian), so that on a
//! still base, with no products of inertia and a round inner body, each
//! axis is today's decoupled axis (see [`GimbalParams`] and
//! docs/base-motion.md).
//!
//! Pure code: no I/O and no clock; the caller passes the step and the
//! base's motion.

mod dynamics;
mod params;
mod plant;
#[cfg(test)]
mod tests;

use std::hint::black_box;

pub use dynamics::{
    Bodies, Rotor, accelerations, bias_and_mass, body_rates, feed_forward_rates, inverse_dynamics,
    line_of_sight_rates, mass_matrix,
};
pub use params::{GearConvention, GimbalParams, InertiaParams};
pub use plant::{BaseSample, CoupledPlant, dot_on_plane_m, line_of_sight, screen_cm};

use crate::bench::{Figure, time_it};
use crate::params::PlantParams;
use nalgebra::Vector3;

/// Plant steps per timed run of the bench.
const BENCH_STEPS: usize = 1000;

/// The coupled plant's speed: 10 kHz plant steps of both axes on a base
/// turning about all three axes (1 deg/s-class rates at 2 Hz), with the
/// paper's drives and the default gimbal.
#[must_use]
pub fn bench_figures(rounds: usize) -> Vec<Figure> {
    let p = PlantParams::PAPER;
    let Ok(mut plant) = CoupledPlant::new(&p, &p, &GimbalParams::PAPER) else {
        return Vec::new();
    };
    let dt_s = 1e-4;
    let w = std::f64::consts::TAU * 2.0;
    let base: Vec<BaseSample> = (0..BENCH_STEPS)
        .map(|k| {
            let t = k as f64 * dt_s;
            let (s, c) = (w * t).sin_cos();
            BaseSample {
                w_b: Vector3::new(0.02 * s, 0.03 * c, 0.01 * s),
                dw_b: Vector3::new(0.02 * w * c, -0.03 * w * s, 0.01 * w * c),
            }
        })
        .collect();
    let timed = time_it(rounds, || {
        for (k, b) in base.iter().enumerate() {
            let v = if k < BENCH_STEPS / 2 { 0.1 } else { -0.1 };
            plant.step(black_box(dt_s), black_box([v, -v]), *b);
        }
        black_box(plant.angles_rad());
    });
    vec![Figure::at_least(
        "coupled: plant steps per second on one core",
        BENCH_STEPS as f64 / (timed.0 * 1e-6),
        "steps/s",
        2.0e6,
    )]
}
