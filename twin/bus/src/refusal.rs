//! Why a command was refused: [`Refusal`], the one error type of the
//! command servers (the twin's `cmd/*`, the bridge's `hw/cmd/*`), and its
//! [`RefusalKind`], the `kind` a client branches on.
//!
//! A refusal's message is its `Display`; on the bus it travels as an
//! [`ErrorReply`] with the kind beside it, and the field, the lock's
//! holder or the guard's rules when they explain it.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use twin::analysis::AnalysisError;
use twin::guard::Violation;
use twin::params::{Axis, ConfigError, Gains, InvalidValue};

use crate::lock::{ByError, Who, locked_by};

/// What kind of refusal an error reply is: what a client can act on
/// without reading the message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RefusalKind {
    /// Too many requests wait, the loop did not take this one in time, an
    /// earlier change is still being analysed, or a hardware change still
    /// waits for its echo: nothing was applied, and the same request may
    /// succeed a moment later.
    Busy,
    /// The twin is stopping: nothing was applied.
    ShuttingDown,
    /// Someone else holds the gain lock (`holder`).
    Locked,
    /// Taking the lock needs an author: the request has no `by`.
    Anonymous,
    /// The simulation diverged: refused until `cmd/run` `reset` or
    /// `cmd/params`.
    Diverged,
    /// The payload cannot be read: empty, not JSON, an unknown or missing
    /// field, an invalid `by`, a parameter file that does not parse.
    BadRequest,
    /// A readable request with a value out of its range (`field`).
    InvalidValue,
    /// The gain guard's rules (`violations`).
    Guard,
    /// The loop these values give cannot be analysed.
    AnalysisFailed,
    /// A stop with no excitation running.
    NotRunning,
    /// Hardware: the controller did not echo the gains in time; they may
    /// or may not be in force.
    NoEcho,
    /// Hardware: the controller echoed other gains than were sent.
    EchoDiffers,
    /// A fault of the server itself.
    Internal,
}

impl RefusalKind {
    /// The kind as on the bus (`invalid_value`).
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Busy => "busy",
            Self::ShuttingDown => "shutting_down",
            Self::Locked => "locked",
            Self::Anonymous => "anonymous",
            Self::Diverged => "diverged",
            Self::BadRequest => "bad_request",
            Self::InvalidValue => "invalid_value",
            Self::Guard => "guard",
            Self::AnalysisFailed => "analysis_failed",
            Self::NotRunning => "not_running",
            Self::NoEcho => "no_echo",
            Self::EchoDiffers => "echo_differs",
            Self::Internal => "internal",
        }
    }
}

impl std::fmt::Display for RefusalKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a command was refused (or, for a forwarded hardware command, not
/// confirmed), with the data that explains it.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Refusal {
    /// A server's queue of requests is full.
    #[error("the {server} is busy: too many requests waiting")]
    QueueFull {
        /// `twin` or `bridge`.
        server: &'static str,
    },
    /// The twin's loop has too many commands waiting for it.
    #[error("the twin's loop is behind: too many commands wait for it; this one was not applied")]
    LoopBehind,
    /// The twin's loop did not take the command in time (it never will).
    #[error("the twin's loop did not take the command within {after_s} s: it was not applied")]
    LoopTimeout {
        /// How long the server waited, s.
        after_s: f64,
    },
    /// A hardware gain change still waits for the controller's echo.
    #[error("a gain change (seq {seq}) is waiting for the controller's echo: nothing was sent")]
    EchoPending {
        /// The waiting change's number.
        seq: u64,
    },
    /// A change is still being analysed: another waits until it is
    /// answered.
    #[error(
        "an earlier change is still being analysed: this one was not applied (try again when \
         that one is answered)"
    )]
    ChangePending,
    /// The twin's analyses have too many requests waiting for them.
    #[error(
        "the twin's analyses are behind: too many requests wait for them; this one was not applied"
    )]
    AnalysesBehind,
    /// The twin is stopping.
    #[error("the twin is shutting down")]
    ShuttingDown,
    /// Someone else holds the twin's gain lock.
    #[error(
        "{}; {asker} changes nothing until it is released or lapses",
        locked_by(holder, *since_unix_s)
    )]
    Locked {
        /// Who holds it.
        holder: Who,
        /// Since when, s since 1970 (UTC).
        since_unix_s: Option<f64>,
        /// The name of who asked.
        asker: String,
    },
    /// Someone else holds the twin's gain lock, and the bridge follows it.
    #[error(
        "{}; the hardware takes commands from the holder only",
        locked_by(holder, *since_unix_s)
    )]
    HardwareLocked {
        /// Who holds it.
        holder: Who,
        /// Since when, s since 1970 (UTC).
        since_unix_s: Option<f64>,
    },
    /// A lock taken by a request that says nothing of its author.
    #[error(
        "say who you are to take the lock: add \"by\": {{\"name\": .., \"id\": ..}} to the request"
    )]
    Anonymous,
    /// The simulation diverged.
    #[error(
        "the simulation diverged at t_s = {t_s} (a state became infinite or NaN): {what} is \
         refused until `cmd/run` `reset` or new parameters (`cmd/params`)"
    )]
    Diverged {
        /// The last finite state's time, s.
        t_s: f64,
        /// What was refused (`an aim point`, `stepping`).
        what: &'static str,
    },
    /// A payload that cannot be read.
    #[error(transparent)]
    Request(#[from] RequestError),
    /// A `by` that is not an author.
    #[error("invalid `by` (expected {{\"name\": .., \"id\": .., \"from\": ..}}): {0}")]
    InvalidBy(String),
    /// A readable request that lacks what it needs (`give x_cm, y_cm or
    /// both`).
    #[error("{0}")]
    Incomplete(&'static str),
    /// A value out of range, as the model's checks say.
    #[error(transparent)]
    Value(#[from] InvalidValue),
    /// A parameter set that cannot be used.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A value out of range, as the server's own checks say.
    #[error("{message}")]
    OutOfRange {
        /// The request's field.
        field: &'static str,
        /// What is wrong, with the numbers.
        message: String,
    },
    /// The gain guard's rules broken.
    #[error("{message}")]
    Guard {
        /// The rules' messages, after `guard: `.
        message: String,
        /// Every rule broken.
        violations: Vec<Violation>,
    },
    /// An analysis that could not be carried out.
    #[error("{context}: {error}")]
    Analysis {
        /// What was being done (`cannot analyse the yaw axis`).
        context: String,
        /// Why it failed.
        error: AnalysisError,
    },
    /// A stop with nothing to stop.
    #[error("no excitation runs")]
    NotRunning,
    /// No echo of forwarded gains in time.
    #[error(
        "no echo of the {axis} gains (seq {seq}) from the controller within {after_s} s: they may \
         or may not be in force (see hw/gains)"
    )]
    NoEcho {
        /// The axis.
        axis: Axis,
        /// The forwarded change's number.
        seq: u64,
        /// How long the bridge waited, s.
        after_s: f64,
    },
    /// An echo with other gains than were sent.
    #[error("the controller echoed other {axis} gains than sent: {echoed:?} (sent {sent:?})")]
    EchoDiffers {
        /// The axis.
        axis: Axis,
        /// What came back.
        echoed: Gains,
        /// What was sent.
        sent: Gains,
    },
    /// A fault of the server.
    #[error("{0}")]
    Internal(String),
}

/// A command server's result.
pub type Result<T, E = Refusal> = std::result::Result<T, E>;

impl Refusal {
    /// What kind of refusal it is.
    #[must_use]
    pub fn kind(&self) -> RefusalKind {
        match self {
            Self::QueueFull { .. }
            | Self::LoopBehind
            | Self::LoopTimeout { .. }
            | Self::EchoPending { .. }
            | Self::ChangePending
            | Self::AnalysesBehind => RefusalKind::Busy,
            Self::ShuttingDown => RefusalKind::ShuttingDown,
            Self::Locked { .. } | Self::HardwareLocked { .. } => RefusalKind::Locked,
            Self::Anonymous => RefusalKind::Anonymous,
            Self::Diverged { .. } => RefusalKind::Diverged,
            Self::Request(_)
            | Self::InvalidBy(_)
            | Self::Incomplete(_)
            | Self::Config(ConfigError::Parse { .. }) => RefusalKind::BadRequest,
            Self::Value(_)
            | Self::Config(ConfigError::Invalid { .. })
            | Self::OutOfRange { .. } => RefusalKind::InvalidValue,
            Self::Analysis {
                error: AnalysisError::Invalid(_),
                ..
            } => RefusalKind::InvalidValue,
            Self::Analysis { .. } => RefusalKind::AnalysisFailed,
            Self::Guard { .. } => RefusalKind::Guard,
            Self::NotRunning => RefusalKind::NotRunning,
            Self::NoEcho { .. } => RefusalKind::NoEcho,
            Self::EchoDiffers { .. } => RefusalKind::EchoDiffers,
            Self::Internal(_) => RefusalKind::Internal,
        }
    }

    /// The field or parameter an invalid value is in (`kp`,
    /// `yaw.aim_cm`), when the kind is `invalid_value`.
    #[must_use]
    pub fn field(&self) -> Option<&str> {
        match self {
            Self::Value(v)
            | Self::Config(ConfigError::Invalid { error: v, .. })
            | Self::Analysis {
                error: AnalysisError::Invalid(v),
                ..
            } => Some(&v.key),
            Self::OutOfRange { field, .. } => Some(field),
            _ => None,
        }
    }

    /// Who holds the lock, when the kind is `locked`.
    #[must_use]
    pub fn holder(&self) -> Option<&Who> {
        match self {
            Self::Locked { holder, .. } | Self::HardwareLocked { holder, .. } => Some(holder),
            _ => None,
        }
    }

    /// The guard's rules broken, when the kind is `guard`.
    #[must_use]
    pub fn violations(&self) -> &[Violation] {
        match self {
            Self::Guard { violations, .. } => violations,
            _ => &[],
        }
    }

    /// A refusal because of an analysis that failed while doing `context`.
    #[must_use]
    pub fn analysis(context: impl Into<String>, error: AnalysisError) -> Self {
        Self::Analysis {
            context: context.into(),
            error,
        }
    }

    /// The reply that carries it.
    #[must_use]
    pub fn reply(&self) -> ErrorReply {
        ErrorReply {
            ok: false,
            error: self.to_string(),
            kind: self.kind(),
            field: self.field().map(str::to_owned),
            holder: self.holder().cloned(),
            violations: self.violations().to_vec(),
        }
    }
}

impl From<&Refusal> for ErrorReply {
    fn from(r: &Refusal) -> Self {
        r.reply()
    }
}

impl From<Refusal> for ErrorReply {
    fn from(r: Refusal) -> Self {
        r.reply()
    }
}

/// The reply to a refused request: a twin's `cmd/*`, or a bridge's
/// `hw/cmd/*` (then nothing was forwarded, or no good echo came).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ErrorReply {
    /// Always false.
    pub ok: bool,
    /// Why the request was refused, in words.
    pub error: String,
    /// What kind of refusal: what a client can act on.
    pub kind: RefusalKind,
    /// The field or parameter whose value is refused (`kp`,
    /// `yaw.aim_cm`); only with kind `invalid_value`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// Who holds the gain lock; only with kind `locked`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub holder: Option<Who>,
    /// The gain guard's rules that the request broke (left out when the
    /// guard was not the reason).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub violations: Vec<twin::guard::Violation>,
}

/// A request payload that cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum RequestError {
    /// No payload where one is needed.
    #[error("empty payload: expected a JSON object, for example {example}")]
    Empty {
        /// A valid request.
        example: &'static str,
    },
    /// The payload is not UTF-8 text.
    #[error("payload is not UTF-8 text")]
    NotText,
    /// The payload is not a valid request.
    #[error("invalid request: {0}")]
    Invalid(String),
}

impl From<ByError> for Refusal {
    fn from(e: ByError) -> Self {
        match e {
            ByError::Invalid(why) => Refusal::InvalidBy(why),
            ByError::Internal(why) => Refusal::Internal(why),
        }
    }
}

impl ByError {
    /// What the refusal it makes is.
    #[must_use]
    pub fn kind(&self) -> RefusalKind {
        Refusal::from(self.clone()).kind()
    }

    /// The reply of the refusal it makes.
    #[must_use]
    pub fn reply(&self) -> ErrorReply {
        Refusal::from(self.clone()).reply()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_are_snake_case_on_the_bus() {
        for kind in [
            RefusalKind::Busy,
            RefusalKind::ShuttingDown,
            RefusalKind::InvalidValue,
            RefusalKind::AnalysisFailed,
            RefusalKind::EchoDiffers,
        ] {
            let json = serde_json::to_string(&kind).expect("JSON");
            assert_eq!(json, format!("\"{}\"", kind.name()));
            assert_eq!(serde_json::from_str::<RefusalKind>(&json).ok(), Some(kind));
        }
    }

    #[test]
    fn a_refused_gain_carries_its_field_and_its_message() {
        let negative = Gains {
            kp: -1.0,
            ..Gains::PAPER_TUNED
        };
        let r = Refusal::from(negative.validate().expect_err("negative"));
        let v = serde_json::to_value(r.reply()).expect("JSON");
        assert_eq!(
            v,
            serde_json::json!({
                "ok": false,
                "error": "kp = -1: must not be negative",
                "kind": "invalid_value",
                "field": "kp",
            })
        );
    }

    #[test]
    fn a_locked_refusal_names_the_holder() {
        let r = Refusal::Locked {
            holder: Who::zenoh_user("ann", "laser tui"),
            // `date -u -d @1797224400`: 05:00:00.
            since_unix_s: Some(1_797_224_400.0),
            asker: "bob".into(),
        };
        assert_eq!(
            r.to_string(),
            "locked by ann since 05:00:00 UTC; bob changes nothing until it is released or lapses"
        );
        let reply = r.reply();
        assert_eq!(reply.kind, RefusalKind::Locked);
        assert_eq!(reply.holder.map(|w| w.id).as_deref(), Some("zenoh:ann"));
        assert_eq!(reply.field, None);
    }

    #[test]
    fn a_parameter_file_that_does_not_parse_is_a_bad_request_and_a_bad_value_is_not() {
        let parse = twin::Config::from_toml("[yaw", "x.toml").expect_err("not TOML");
        assert_eq!(Refusal::from(parse).kind(), RefusalKind::BadRequest);
        let text = twin::params::PAPER_TOML.replacen("ra_ohm = ", "ra_ohm = -", 1);
        let invalid = twin::Config::from_toml(&text, "x.toml").expect_err("negative");
        let r = Refusal::from(invalid);
        assert_eq!(
            (r.kind(), r.field()),
            (RefusalKind::InvalidValue, Some("yaw.plant.ra_ohm"))
        );
    }
}
