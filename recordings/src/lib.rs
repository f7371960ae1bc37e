//! MCAP recordings of the laser twin's bus: writing them ([`Recorder`]),
//! reading them back, also when truncated ([`read`]), and the timing of a
//! replay ([`replay`]). The core does no networking: callers feed samples in
//! and publish what comes out. With the `app` feature, [`node`] runs the
//! recorder and the replay on the bus.

#[cfg(feature = "app")]
pub mod camera_image;
pub mod frf;
#[cfg(feature = "app")]
pub mod node;
pub mod read;
pub mod replay;
#[cfg(feature = "app")]
pub mod scene;
pub mod session;
pub mod telemetry;
pub mod validate;
pub mod write;

pub use read::{Recording, scan};
pub use write::{Incoming, RecordOptions, Recorder};

/// What can go wrong with a recording.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file cannot be read or written.
    #[error("{0}: {1}")]
    Io(String, std::io::Error),
    /// The file exists, and recordings never replace one.
    #[error("{0} exists: not overwriting it")]
    Exists(String),
    /// The recording has as many keys as it may hold.
    #[error("more than {0} keys: samples on further keys are not recorded")]
    TooManyKeys(usize),
    /// The file is not MCAP.
    #[error("{0}: not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap(String),
    /// The MCAP library refused something.
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A bug.
    #[error("internal error: {0}")]
    Internal(String),
}

/// Results of this crate.
pub type Result<T> = std::result::Result<T, Error>;

#[cfg(test)]
mod tests;
