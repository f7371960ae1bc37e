//! The twin's subcommands: `laser analyze`, `laser simulate`, `laser tune`
//! and `laser schema` need no bus; `laser router` hosts Zenoh's router and
//! `laser excite` asks the twin to excite its loop.

pub mod analyze;
pub mod excite;
pub mod plot;
pub mod router;
pub mod schema;
pub mod simulate;
pub mod tune;

pub use analyze::GainArgs;
