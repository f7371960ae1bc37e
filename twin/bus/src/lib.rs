//! The laser twin's bus contract, without the transport: key expressions,
//! payload types (states, analyses, commands and their replies, hardware
//! telemetry, the lock and the change log) and their JSON Schemas. Data
//! only: no session, no clock, no environment; `laser-kit` opens the bus.

pub mod excite;
pub mod frf;
pub mod hw;
pub mod keys;
pub mod lock;
pub mod messages;
pub mod refusal;
pub mod schema;
pub mod text;

pub use keys::{BadUnit, Command, DEFAULT_UNIT, Keys};
pub use messages::*;
pub use refusal::{Refusal, RefusalKind};
