//! The bridge between the real gimbal and the twin: telemetry decoded
//! from JSON lines, packed f64 frames and CSV traces, checked and counted
//! per source (clocks that restart included), the presence of each
//! source, the model that follows the hardware, the twin's dot for shadow
//! comparisons, and an emulated gimbal for tests and for users without
//! one.
//! The core does no networking: callers feed datagrams and samples in.
//! With the `app` feature, [`node`] runs the bridge and emulator
//! processes on the bus.

pub mod camera;
pub mod decode;
pub mod emulator;
pub mod follow;
pub mod latency;
#[cfg(feature = "app")]
pub mod node;
pub mod shadow;
pub mod source;
pub mod watch;

pub use decode::{DecodeError, FULL_LAYOUT, Layout, Sample};
pub use emulator::{Emulator, EmulatorOptions};
pub use follow::Follower;
pub use shadow::Shadow;
pub use source::{Accepted, Refusal, Source};
pub use watch::{Outcome, Watch, WatchParams};

#[cfg(test)]
mod proptests;
#[cfg(test)]
mod tests;
