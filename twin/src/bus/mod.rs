//! The twin's bus, without the transport: key expressions, payload types
//! and their JSON Schemas. The Zenoh sessions live in the programs.

pub mod hw;
pub mod keys;
pub mod messages;
pub mod schema;

pub use keys::{BadUnit, Command, DEFAULT_UNIT, Keys};
pub use messages::*;
