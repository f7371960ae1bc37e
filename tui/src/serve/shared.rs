//! What every part of the SSH server shares: the bus, the unit, the
//! limits and the counts, and how the log says numbers and times.

use std::sync::atomic::{AtomicU64, AtomicUsize};
use std::time::Duration;

use laser_bus::Keys;

use crate::Options;

/// What one server allows.
#[derive(Debug, Clone)]
pub struct Limits {
    /// How long a connection has to log in, from its first byte to an
    /// accepted key [default: 30 s].
    pub login_grace: Duration,
    /// Connections not logged in yet, at most, in all [default: 100];
    /// more are closed at once.
    pub max_startups: usize,
    /// The same from one client address [default: 10].
    pub max_startups_per_ip: usize,
    /// Dashboards running at once, at most, in all [default: 64].
    pub max_dashboards: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            login_grace: Duration::from_secs(30),
            max_startups: 100,
            max_startups_per_ip: 10,
            max_dashboards: 64,
        }
    }
}

/// What every connection shares: the bus, the unit, how dashboards look,
/// where the keys are, the limits, and the counts `laser bench` reads.
pub struct Shared {
    /// The bus every dashboard uses.
    pub session: zenoh::Session,
    /// The unit they watch.
    pub keys: Keys,
    /// How they look (each gets its own author).
    pub options: Options,
    /// The OpenSSH `authorized_keys` file, read at each login.
    pub authorized_keys: std::path::PathBuf,
    /// What the server allows.
    pub limits: Limits,
    /// Dashboards running now (or about to).
    pub running: AtomicUsize,
    /// Bytes sent to every client so far.
    pub bytes_sent: AtomicU64,
    /// Frames sent so far.
    pub frames_sent: AtomicU64,
    /// Log each login and each key refused.
    pub log_logins: bool,
}

impl Shared {
    /// Dashboards of `keys`' unit on `session`, for the people of
    /// `authorized_keys`, with the default limits.
    #[must_use]
    pub fn new(
        session: zenoh::Session,
        keys: Keys,
        options: Options,
        authorized_keys: std::path::PathBuf,
    ) -> Self {
        Self {
            session,
            keys,
            options,
            authorized_keys,
            limits: Limits::default(),
            running: AtomicUsize::new(0),
            bytes_sent: AtomicU64::new(0),
            frames_sent: AtomicU64::new(0),
            log_logins: true,
        }
    }
}

/// `n thing` or `n things`.
pub(crate) fn plural(n: usize, thing: &str) -> String {
    if n == 1 {
        format!("1 {thing}")
    } else {
        format!("{n} {thing}s")
    }
}

/// A time for the log: `12 s`, `3 min 4 s`, `2 h 5 min`.
pub(crate) fn elapsed(d: Duration) -> String {
    let s = d.as_secs();
    match s {
        0..60 => format!("{s} s"),
        60..3600 => format!("{} min {} s", s / 60, s % 60),
        _ => format!("{} h {} min", s / 3600, s % 3600 / 60),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_and_counts_read_as_words() {
        assert_eq!(elapsed(Duration::from_secs(12)), "12 s");
        assert_eq!(elapsed(Duration::from_secs(184)), "3 min 4 s");
        assert_eq!(elapsed(Duration::from_secs(7500)), "2 h 5 min");
        assert_eq!(plural(1, "dashboard"), "1 dashboard");
        assert_eq!(plural(0, "dashboard"), "0 dashboards");
    }
}
