//! The twin's bus, without the transport: key expressions, payload types
//! and their JSON Schemas; with the `app` feature, the connection flags
//! and the session every process opens ([`connect`]).

#[cfg(feature = "app")]
pub mod connect;
pub mod excite;
pub mod frf;
pub mod hw;
pub mod keys;
pub mod lock;
pub mod messages;
pub mod schema;

pub use keys::{BadUnit, Command, DEFAULT_UNIT, Keys};
pub use messages::*;
