//! What every laser process shares: the Zenoh session and its flags
//! ([`connect`]), the parameter-file flag ([`ConfigArgs`]), who this
//! process acts for ([`local_who`]), where its diagnostics go ([`log`])
//! and how its output goes to a pipe that may close ([`out`]).

mod config;
pub mod connect;
pub mod log;
pub mod out;

pub use config::ConfigArgs;

use laser_bus::lock::Who;

/// `--axis yaw|pitch`.
#[must_use]
pub fn axis() -> impl clap::builder::TypedValueParser<Value = twin::Axis> {
    one_of::<twin::Axis>(&["yaw", "pitch"])
}

/// A flag whose value is one of `names`, parsed by the type's `FromStr`:
/// clap lists the names in `--help` and refuses others with them.
#[must_use]
pub fn one_of<T>(names: &'static [&'static str]) -> impl clap::builder::TypedValueParser<Value = T>
where
    T: std::str::FromStr + Clone + Send + Sync + 'static,
    T::Err: Into<Box<dyn std::error::Error + Send + Sync>>,
{
    use clap::builder::TypedValueParser as _;
    clap::builder::PossibleValuesParser::new(names).try_map(|s: String| s.parse::<T>())
}

/// The person running this process on this machine (`$USER`, else
/// `$LOGNAME`, at `/etc/hostname`), for requests that carry an author.
#[must_use]
pub fn local_who(from: &str) -> Who {
    let user = std::env::var("USER")
        .or_else(|_| std::env::var("LOGNAME"))
        .unwrap_or_else(|_| "user".into());
    let host = std::fs::read_to_string("/etc/hostname")
        .map(|h| h.trim().to_owned())
        .unwrap_or_default();
    Who::local(&user, &host, from)
}
