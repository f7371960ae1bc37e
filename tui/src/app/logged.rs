//! The newest important event of this process's log (a warning or an
//! error), which the status line shows for a while: the terminal is the
//! dashboard's, so the log itself goes to a file.

use std::time::{Duration, Instant};

use laser_kit::log::Logged as Event;

use super::App;

/// How long the status line shows an event of the log.
pub const LOGGED_FOR: Duration = Duration::from_secs(10);

/// An important event of the log, and when it came.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Logged {
    /// What was logged.
    pub event: Event,
    /// When the dashboard got it.
    pub at: Instant,
}

impl Logged {
    /// Whether it is an error (else a warning).
    #[must_use]
    pub fn is_error(&self) -> bool {
        self.event.level == tracing::Level::ERROR
    }
}

impl App {
    /// An important event of the log, got at `now`: the status line shows
    /// it for [`LOGGED_FOR`], or until a newer one.
    pub fn on_logged(&mut self, event: Event, now: Instant) {
        self.logged = Some(Logged { event, at: now });
        self.dirty = true;
    }

    /// Forgets the event of the log once it has been shown for
    /// [`LOGGED_FOR`].
    pub fn expire_logged(&mut self, now: Instant) {
        if self
            .logged
            .as_ref()
            .is_some_and(|l| now.saturating_duration_since(l.at) >= LOGGED_FOR)
        {
            self.logged = None;
            self.dirty = true;
        }
    }
}
