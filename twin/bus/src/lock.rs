//! Who changes the twin: the person a request comes from, the gain lock
//! (one editor per unit at a time) and the change log.
//!
//! The lock is the twin's own state: a dashboard that crashes leaves it
//! to expire after the idle timeout, and every client (an SSH session, a
//! local dashboard, a script) meets the same lock.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::refusal::Refusal;

/// Longest name, identity or origin kept from a request, in characters.
pub const MAX_WHO_LEN: usize = 96;

/// Who a request comes from, as the client says: an SSH key's comment
/// and fingerprint, a Zenoh user name, or `local`. The twin cannot check
/// it (a queryable is not told the session's account): on a secured bus
/// the router's policy decides who may send commands at all.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Who {
    /// The display name (an `authorized_keys` comment, a user name).
    pub name: String,
    /// The identity the lock compares: `SHA256:..` for an SSH key,
    /// `zenoh:<user>`, `local:<user>@<host>`, or `anonymous`.
    pub id: String,
    /// Where from: `ssh 10.0.0.5:51234`, `laser tui`, `python`, `bus`.
    #[serde(default)]
    pub from: String,
}

impl Who {
    /// A request that says nothing of its author.
    #[must_use]
    pub fn anonymous() -> Self {
        Self {
            name: "anonymous".into(),
            id: "anonymous".into(),
            from: "bus".into(),
        }
    }

    /// The person `user` on the machine `host` (empty when unknown); the
    /// process kit reads both from the environment.
    #[must_use]
    pub fn local(user: &str, host: &str, from: &str) -> Self {
        let id = if host.is_empty() {
            format!("local:{user}")
        } else {
            format!("local:{user}@{host}")
        };
        Self {
            name: user.into(),
            id,
            from: from.into(),
        }
        .cleaned()
    }

    /// A Zenoh account's user.
    #[must_use]
    pub fn zenoh_user(user: &str, from: &str) -> Self {
        Self {
            name: user.into(),
            id: format!("zenoh:{user}"),
            from: from.into(),
        }
        .cleaned()
    }

    /// The same, without the characters that do not show as themselves
    /// (control and format characters: escapes, zero widths, bidi
    /// overrides and isolates; [`crate::text`]) and each field cut to
    /// [`MAX_WHO_LEN`] characters (what a client sends ends up in logs
    /// and on other people's screens); an empty id is `anonymous`.
    #[must_use]
    pub fn cleaned(self) -> Self {
        fn clean(s: &str) -> String {
            s.chars()
                .filter(|&c| !crate::text::is_hidden(c))
                .take(MAX_WHO_LEN)
                .collect::<String>()
                .trim()
                .to_owned()
        }
        let id = clean(&self.id);
        let name = clean(&self.name);
        Self {
            name: if name.is_empty() { id.clone() } else { name },
            id: if id.is_empty() {
                "anonymous".into()
            } else {
                id
            },
            from: clean(&self.from),
        }
    }
}

impl std::fmt::Display for Who {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.name == self.id {
            f.write_str(&self.name)
        } else {
            write!(f, "{} ({})", self.name, self.id)
        }
    }
}

/// What `cmd/lock` is asked to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum LockAction {
    /// Take the lock (or keep it, renewed, when held already).
    Take,
    /// Give it back.
    Release,
    /// Only say who holds it.
    Show,
}

/// A `cmd/lock` request; who asks is in its `by`, as for every command.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LockRequest {
    /// Take, release or show.
    pub action: LockAction,
}

/// Who holds the lock: published on `twin/lock` at each change and every
/// two seconds, and the reply of `cmd/lock`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LockMsg {
    /// The unit.
    pub unit: String,
    /// The editor, or none: anyone may take it.
    pub holder: Option<Who>,
    /// Since when (seconds since 1970, UTC), with the holder.
    #[serde(default)]
    pub since_unix_s: Option<f64>,
    /// When it lapses unless the holder changes something or takes it
    /// again (seconds since 1970, UTC).
    #[serde(default)]
    pub expires_unix_s: Option<f64>,
    /// How long a lock lasts without a change, s.
    pub idle_timeout_s: f64,
}

impl LockMsg {
    /// `locked by <name> since HH:MM:SS UTC`, for refusals and status
    /// lines; `None` when free.
    #[must_use]
    pub fn describe(&self) -> Option<String> {
        let who = self.holder.as_ref()?;
        Some(locked_by(who, self.since_unix_s))
    }
}

/// `locked by <name> since HH:MM:SS UTC` (without `since` when unknown).
#[must_use]
pub fn locked_by(holder: &Who, since_unix_s: Option<f64>) -> String {
    let since = since_unix_s.map_or_else(String::new, |s| format!(" since {}", clock_utc(s)));
    format!("locked by {}{since}", holder.name)
}

/// `HH:MM:SS UTC` of seconds since 1970.
#[must_use]
pub fn clock_utc(unix_s: f64) -> String {
    let secs = if unix_s.is_finite() && unix_s > 0.0 {
        // Whole seconds of a date after 1970: fits.
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let s = unix_s as u64;
        s
    } else {
        0
    };
    let (_, _, _, h, m, s) = twin::utc::civil(secs);
    format!("{h:02}:{m:02}:{s:02} UTC")
}

/// The reply of `cmd/lock`: whether it did what was asked, and the lock.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LockReply {
    /// True when done.
    pub ok: bool,
    /// The lock now.
    pub lock: LockMsg,
}

/// One accepted change, on `twin/changes`: who, from where, when, and
/// what.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Change {
    /// The unit.
    pub unit: String,
    /// Counts the twin's changes from 1.
    pub seq: u64,
    /// When (seconds since 1970, UTC).
    pub unix_s: f64,
    /// The twin's clock then, s.
    pub t_s: f64,
    /// Who made it.
    pub by: Who,
    /// The command: `gains`, `aim`, `step`, `run`, `params`, `base`,
    /// `excite`, `lock`.
    pub command: String,
    /// What changed, in one line (`yaw Kp 0.0375 -> 0.05`).
    pub what: String,
}

impl Change {
    /// `HH:MM:SS UTC  name  command: what`.
    #[must_use]
    pub fn line(&self) -> String {
        format!(
            "{}  {}  {}: {}",
            clock_utc(self.unix_s),
            self.by.name,
            self.command,
            self.what
        )
    }
}

/// Takes the `by` member out of a request's JSON object, leaving the
/// rest for the command's own parser. A payload that is not a JSON
/// object is left as it is (its parser says what is wrong); a `by` that
/// is not a [`Who`] is refused.
pub fn split_by(payload: Option<&[u8]>) -> Result<(Option<Who>, Option<Vec<u8>>), Refusal> {
    let Some(bytes) = payload else {
        return Ok((None, None));
    };
    let Ok(serde_json::Value::Object(mut map)) = serde_json::from_slice::<serde_json::Value>(bytes)
    else {
        return Ok((None, Some(bytes.to_vec())));
    };
    let Some(by) = map.remove("by") else {
        return Ok((None, Some(bytes.to_vec())));
    };
    let who: Who = serde_json::from_value(by).map_err(|e| Refusal::InvalidBy(e.to_string()))?;
    let rest = if map.is_empty() {
        Vec::new()
    } else {
        serde_json::to_vec(&map).map_err(|e| Refusal::Internal(e.to_string()))?
    };
    Ok((Some(who.cleaned()), Some(rest)))
}

/// Adds `by` to a request's JSON object (what clients send).
#[must_use]
pub fn with_by(mut payload: serde_json::Value, by: Option<&Who>) -> serde_json::Value {
    if let (Some(by), serde_json::Value::Object(map)) = (by, &mut payload)
        && let Ok(v) = serde_json::to_value(by)
    {
        map.insert("by".into(), v);
    }
    payload
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn by_is_taken_out_and_the_rest_left_for_the_command() {
        let p = br#"{"axis": "yaw", "kp": 0.05, "by": {"name": "Ann", "id": "SHA256:x", "from": "ssh"}}"#;
        let (who, rest) = split_by(Some(p)).expect("valid");
        let who = who.expect("by");
        assert_eq!((who.name.as_str(), who.id.as_str()), ("Ann", "SHA256:x"));
        let rest: serde_json::Value = serde_json::from_slice(&rest.expect("rest")).expect("json");
        assert_eq!(rest, serde_json::json!({"axis": "yaw", "kp": 0.05}));
        // Nothing but `by`: an empty payload (a `show` of params, say).
        let (_, rest) = split_by(Some(br#"{"by": {"name": "a", "id": "a"}}"#)).expect("valid");
        assert_eq!(rest.as_deref(), Some(&b""[..]));
        // Not JSON, or no `by`: as it was.
        for p in [&b"kp=1"[..], br#"{"kp": 1}"#, b"[1]"] {
            assert_eq!(split_by(Some(p)).expect("kept"), (None, Some(p.to_vec())));
        }
        let bad = split_by(Some(br#"{"by": "me"}"#)).expect_err("not an author");
        assert_eq!(bad.kind(), crate::refusal::RefusalKind::BadRequest);
        assert!(
            bad.to_string()
                .starts_with("invalid `by` (expected {\"name\": .., \"id\": .., \"from\": ..}): "),
            "{bad}"
        );
    }

    #[test]
    fn names_from_outside_lose_control_characters_and_length() {
        let w = Who {
            name: "Ann\u{1b}[2J".into(),
            id: "x".repeat(500),
            from: "\n".into(),
        }
        .cleaned();
        assert_eq!(w.name, "Ann[2J");
        assert_eq!(w.id.chars().count(), MAX_WHO_LEN);
        assert_eq!(w.from, "");
        let nobody = Who {
            name: String::new(),
            id: " ".into(),
            from: String::new(),
        }
        .cleaned();
        assert_eq!(nobody.id, "anonymous");
    }

    #[test]
    fn names_lose_bidi_controls_and_invisible_characters() {
        // An override that turns what follows around, a zero-width space,
        // an isolate, a byte order mark and a line separator: the name
        // reads as it is.
        let w = Who::local(
            "Ann\u{202e}\u{200b}(admin)\u{2066}x\u{2069}\u{feff}",
            "lab\u{200f}pc",
            "laser\u{2028}tui",
        );
        assert_eq!(w.name, "Ann(admin)x");
        assert_eq!(w.id, "local:Ann(admin)x@labpc");
        assert_eq!(w.from, "lasertui");
        let z = Who::zenoh_user("\u{200d}ops\u{202c}", "bus");
        assert_eq!((z.name.as_str(), z.id.as_str()), ("ops", "zenoh:ops"));
    }

    #[test]
    fn the_lock_says_who_and_since_when() {
        let free = LockMsg {
            unit: "u".into(),
            holder: None,
            since_unix_s: None,
            expires_unix_s: None,
            idle_timeout_s: 120.0,
        };
        assert_eq!(free.describe(), None);
        let held = LockMsg {
            holder: Some(Who::zenoh_user("ann", "laser tui")),
            // `date -u -d @1797224400`: 05:00:00.
            since_unix_s: Some(1_797_224_400.0),
            ..free
        };
        assert_eq!(
            held.describe().as_deref(),
            Some("locked by ann since 05:00:00 UTC")
        );
    }
}
