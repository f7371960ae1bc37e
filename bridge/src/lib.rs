//! The bridge between the real gimbal and the twin: telemetry decoded
//! from JSON lines, packed f64 frames and CSV traces, checked and counted
//! per source, the presence of each source, the model that follows the
//! hardware, and an emulated gimbal for tests and for users without one.
//! No networking here: the program feeds datagrams and samples in.

pub mod decode;
pub mod emulator;
pub mod follow;
pub mod source;

pub use decode::{DecodeError, FULL_LAYOUT, Layout, Sample};
pub use emulator::{Emulator, EmulatorOptions};
pub use follow::Follower;
pub use source::{Refusal, Source};

#[cfg(test)]
mod tests;
