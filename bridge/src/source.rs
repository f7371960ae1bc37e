//! One input of the bridge: what it accepted and refused, whether it is
//! there. Time is passed in.

use std::time::Duration;

use twin::bus::hw::{Presence, Rejected, SourceStatus};

use crate::decode::{DecodeError, Sample};

/// Why a sample was not passed on.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// It could not be decoded.
    Decode(DecodeError),
    /// Its time is not after the previous one of its stream.
    OutOfOrder {
        /// The previous time, s.
        previous_s: f64,
        /// This one, s.
        t_s: f64,
    },
    /// Over the rate limit.
    Flood,
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refusal::Decode(e) => write!(f, "{e}"),
            Refusal::OutOfOrder { previous_s, t_s } => {
                write!(f, "t_s = {t_s} is not after the previous {previous_s}")
            }
            Refusal::Flood => f.write_str("over the rate limit"),
        }
    }
}

/// An input's bookkeeping.
#[derive(Debug, Clone)]
pub struct Source {
    name: String,
    timeout: Duration,
    max_rate_hz: f64,
    accepted: u64,
    rejected: Rejected,
    last_error: Option<String>,
    last_accepted: Option<Duration>,
    last_t: [Option<f64>; 3],
    /// Token bucket for the rate limit: tokens and when last filled.
    bucket: (f64, Duration),
}

impl Source {
    /// A source that is stale after `timeout` without data and refuses
    /// more than `max_rate_hz` messages a second (bursts of one second
    /// allowed).
    #[must_use]
    pub fn new(name: &str, timeout: Duration, max_rate_hz: f64) -> Self {
        Self {
            name: name.to_owned(),
            timeout,
            max_rate_hz,
            accepted: 0,
            rejected: Rejected::default(),
            last_error: None,
            last_accepted: None,
            last_t: [None; 3],
            bucket: (max_rate_hz, Duration::ZERO),
        }
    }

    /// Its name.
    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }

    fn refuse(&mut self, why: Refusal) -> Refusal {
        match &why {
            Refusal::Decode(DecodeError::NonFinite { .. }) => self.rejected.non_finite += 1,
            Refusal::Decode(_) => self.rejected.malformed += 1,
            Refusal::OutOfOrder { .. } => self.rejected.out_of_order += 1,
            Refusal::Flood => self.rejected.flood += 1,
        }
        self.last_error = Some(why.to_string());
        why
    }

    fn take_token(&mut self, now: Duration) -> bool {
        let (tokens, at) = self.bucket;
        let refill = now.saturating_sub(at).as_secs_f64() * self.max_rate_hz;
        let tokens = (tokens + refill).min(self.max_rate_hz);
        if tokens >= 1.0 {
            self.bucket = (tokens - 1.0, now);
            true
        } else {
            self.bucket = (tokens, now);
            false
        }
    }

    /// One message received at `now`: its decoded samples, checked, or why
    /// not. A message that decodes to several samples (a frame of both
    /// axes and the camera) is accepted or refused whole.
    pub fn take(
        &mut self,
        now: Duration,
        decoded: Result<Vec<Sample>, DecodeError>,
    ) -> Result<Vec<Sample>, Refusal> {
        if !self.take_token(now) {
            return Err(self.refuse(Refusal::Flood));
        }
        let samples = decoded.map_err(|e| self.refuse(Refusal::Decode(e)))?;
        for s in &samples {
            if let Some(prev) = self.last_t[s.stream()]
                && s.t_s() <= prev
            {
                return Err(self.refuse(Refusal::OutOfOrder {
                    previous_s: prev,
                    t_s: s.t_s(),
                }));
            }
        }
        for s in &samples {
            self.last_t[s.stream()] = Some(s.t_s());
        }
        self.accepted += 1;
        self.last_accepted = Some(now);
        Ok(samples)
    }

    /// Absent, live or stale at `now`.
    #[must_use]
    pub fn presence(&self, now: Duration) -> Presence {
        match self.last_accepted {
            None => Presence::Absent,
            Some(t) if now.saturating_sub(t) <= self.timeout => Presence::Live,
            Some(_) => Presence::Stale,
        }
    }

    /// Forgets the time order (a hardware clock that restarted).
    pub fn restart_clock(&mut self) {
        self.last_t = [None; 3];
    }

    /// The status published on `bridge/status`.
    #[must_use]
    pub fn status(&self, now: Duration) -> SourceStatus {
        SourceStatus {
            name: self.name.clone(),
            presence: self.presence(now),
            accepted: self.accepted,
            rejected: self.rejected,
            last_error: self.last_error.clone(),
            age_s: self
                .last_accepted
                .map(|t| now.saturating_sub(t).as_secs_f64()),
        }
    }
}
