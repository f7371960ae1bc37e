//! The coupled two-axis gimbal on a moving base (docs/gimbal.md, after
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

pub use dynamics::{
    Bodies, Rotor, accelerations, bias_and_mass, body_rates, feed_forward_rates, inverse_dynamics,
    line_of_sight_rates, mass_matrix,
};
pub use params::{GearConvention, GimbalParams, InertiaParams};
pub use plant::{BaseSample, CoupledPlant, dot_on_plane_m, line_of_sight, screen_cm};
