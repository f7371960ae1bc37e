//! The blocks of one axis, in signal order: servo amplifier, armature and
//! gimbal, gear and laser, camera sensor, and the PIDF controller.
//!
//! Each block has its linear transfer function (used by the analysis) and a
//! time-domain form (used by the simulation): the linear blocks give their
//! state-space matrices, which [`Zoh`] advances exactly over a step. Time
//! steps are passed in.

mod amplifier;
mod controller;
mod gear;
mod motor;
mod rk4;
mod sensor;
mod zoh;

pub use amplifier::ServoAmplifier;
pub use controller::Pidf;
pub use gear::Gear;
pub use motor::{MotorGimbal, MotorState};
pub use rk4::rk4;
pub use sensor::{Measurement, Sensor};
pub use zoh::Zoh;
