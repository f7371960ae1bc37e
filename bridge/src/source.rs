//! One input of the bridge: what it accepted and refused, whether it is
//! there. Time is passed in.

use std::time::Duration;

use laser_bus::hw::{Presence, Rejected, SourceStatus};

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

/// A stream whose time jumps back by more than this has restarted its
/// clock (a real-time target started again, or the one sample before was
/// far in the future): the source starts again at once, s.
pub const RESTART_BACK_S: f64 = 1.0;

/// This many samples of one stream in a row that are in order among
/// themselves but not after the last accepted one are a restarted clock
/// too (one that went back by less than [`RESTART_BACK_S`]).
pub const RESTART_RUN: u32 = 32;

/// What a source passed on from one message.
#[derive(Debug, Clone, PartialEq)]
pub struct Accepted {
    /// The message's samples, checked.
    pub samples: Vec<Sample>,
    /// Whether its clock restarted with this message: every stream of the
    /// source starts again from it, and so must the model that follows it.
    pub restarted: bool,
}

/// The time order of one stream (yaw, pitch or camera).
#[derive(Debug, Clone, Copy, Default)]
struct Stream {
    /// The last accepted time, s.
    last_t: Option<f64>,
    /// Samples refused in a row as behind `last_t` but in order among
    /// themselves: the last one's time, s, and how many.
    behind: Option<(f64, u32)>,
}

/// An input's bookkeeping.
#[derive(Debug, Clone)]
pub struct Source {
    name: String,
    timeout: Duration,
    max_rate_hz: f64,
    accepted: u64,
    rejected: Rejected,
    restarts: u64,
    last_error: Option<String>,
    last_accepted: Option<Duration>,
    streams: [Stream; 3],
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
            restarts: 0,
            last_error: None,
            last_accepted: None,
            streams: [Stream::default(); 3],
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

    /// Counts `n` messages of this source that were dropped before they
    /// reached it (a full queue).
    pub fn count_queue_full(&mut self, n: u64) {
        if n > 0 {
            self.rejected.queue_full += n;
            self.last_error = Some(format!("{n} dropped: the bridge's input queue was full"));
        }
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

    /// One message received at `now`: its samples, decoded by `decode`
    /// only once it is within the rate limit (a flood costs no parsing),
    /// and checked; or why not. A message that decodes to several samples
    /// (a frame of both axes and the camera) is accepted or refused whole.
    /// A time not after the previous one of its stream is refused, unless
    /// the clock restarted (see [`RESTART_BACK_S`] and [`RESTART_RUN`]).
    pub fn take(
        &mut self,
        now: Duration,
        decode: impl FnOnce() -> Result<Vec<Sample>, DecodeError>,
    ) -> Result<Accepted, Refusal> {
        if !self.take_token(now) {
            return Err(self.refuse(Refusal::Flood));
        }
        let samples = decode().map_err(|e| self.refuse(Refusal::Decode(e)))?;
        let mut restarted = false;
        let mut behind = None;
        let mut runs = self.streams.map(|s| s.behind);
        for s in &samples {
            let (t, i) = (s.t_s(), s.stream());
            let Some(prev) = self.streams[i].last_t else {
                continue;
            };
            if t > prev {
                continue;
            }
            if prev - t > RESTART_BACK_S {
                restarted = true;
                continue;
            }
            let run = match runs[i] {
                Some((last, n)) if t > last => n + 1,
                _ => 1,
            };
            runs[i] = Some((t, run));
            if run >= RESTART_RUN {
                restarted = true;
            } else {
                behind.get_or_insert((prev, t));
            }
        }
        if restarted {
            self.restarts += 1;
            self.streams = [Stream::default(); 3];
        } else if let Some((previous_s, t_s)) = behind {
            for (s, run) in self.streams.iter_mut().zip(runs) {
                s.behind = run;
            }
            return Err(self.refuse(Refusal::OutOfOrder { previous_s, t_s }));
        }
        for s in &samples {
            self.streams[s.stream()] = Stream {
                last_t: Some(s.t_s()),
                behind: None,
            };
        }
        self.accepted += 1;
        self.last_accepted = Some(now);
        Ok(Accepted { samples, restarted })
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

    /// Forgets the time order (a trace read again from its top); not
    /// counted as a restart.
    pub fn restart_clock(&mut self) {
        self.streams = [Stream::default(); 3];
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
            restarts: self.restarts,
        }
    }
}
