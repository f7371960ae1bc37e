//! Terminal dashboard of the laser twin, used over SSH: pixel error,
//! stability margins, step and Bode plots, and live gain editing that goes
//! to the twin over the bus.
//!
//! The state ([`app::App`]) is plain data changed by keys and bus events;
//! panels borrow it to draw ([`ui`]); [`run`] ties a terminal and a Zenoh
//! session to it; [`dashboard`] is the process (`laser tui`, plain
//! `laser`).

pub mod app;
pub mod bench;
pub mod bus;
pub mod dashboard;
pub mod editor;
pub mod fixture;
pub mod fleet;
pub mod format;
pub mod foxglove;
pub mod headless;
pub mod history;
pub mod replay;
pub mod run;
pub mod serve;
pub mod shown;
pub mod ui;

pub use app::{Action, App, BusEvent};
pub use run::{Options, RecordControl, Screen, run, run_replay};
