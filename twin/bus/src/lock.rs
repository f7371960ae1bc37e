//! Who changes the twin: the person a request comes from, the gain lock
//! (one editor per unit at a time) and the change log.
//!
//! The lock is the twin's own state: a dashboard that crashes leaves it
//! to expire after the idle timeout, and every client (an SSH session, a
//! local dashboard, a script) meets the same lock.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use thiserror::Error;

/// Longest name, identity or origin kept from a request, in characters.
pub const MAX_WHO_LEN: usize = 96;

/// Who a request comes from: an SSH key's comment and fingerprint, a
/// Zenoh user name, or `local`. A queryable is not told the session's
/// account, so the server takes the author from what it can check (the
/// `by/<user>` chunk of the key, which the router's policy grants to that
/// account only, or its own process's SSH sessions) and otherwise marks
/// the request's own `by` as `claimed`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Who {
    /// The display name (an `authorized_keys` comment, a user name).
    pub name: String,
    /// The identity the lock compares: `SHA256:..` for an SSH key,
    /// `zenoh:<user>`, `local:<user>@<host>`, or `anonymous`.
    pub id: String,
    /// Where from: `ssh 10.0.0.5:51234` (only for the server's own SSH
    /// sessions), `laser tui`, `python`, `bus`.
    #[serde(default)]
    pub from: String,
    /// True when nothing but the request says so: its `by`, on the plain
    /// command key from the bus. A claimed author never passes the lock
    /// of a holder who was not claimed. Absent when false (set by the
    /// server: a client's value is not taken).
    #[serde(default, skip_serializing_if = "is_false")]
    pub claimed: bool,
}

#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_false(b: &bool) -> bool {
    !*b
}

/// Where a command reached its server, which decides how far its `by`
/// is believed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    /// From a session of the server's own process (`laser serve`'s SSH
    /// sessions beside its embedded twin): the `by` is what that process
    /// checked.
    InProcess,
    /// On the plain command key from the bus: the `by` is only claimed.
    Bus,
    /// On the command's `by/<user>` key: the router's policy lets only
    /// that Zenoh account query it, so the author is `zenoh:<user>`.
    Account(String),
}

impl Origin {
    /// The author of a request that came this way with `by` (`None`:
    /// anonymous).
    #[must_use]
    pub fn author(self, by: Option<Who>) -> Who {
        match self {
            Origin::InProcess => by.unwrap_or_else(Who::anonymous),
            Origin::Bus => by.map_or_else(Who::anonymous, Who::as_claimed),
            Origin::Account(user) => {
                let from = by.map_or_else(|| "bus".to_owned(), |w| unchecked_from(&w.from));
                Who::zenoh_user(&user, &from)
            }
        }
    }
}

/// A `from` the server did not see for itself: an SSH origin is only
/// what the client says (`claims ssh ..`).
fn unchecked_from(from: &str) -> String {
    if from.trim_start().to_ascii_lowercase().starts_with("ssh") {
        format!("claims {}", from.trim_start())
    } else {
        from.to_owned()
    }
}

impl Who {
    /// A request that says nothing of its author.
    #[must_use]
    pub fn anonymous() -> Self {
        Self {
            name: "anonymous".into(),
            id: "anonymous".into(),
            from: "bus".into(),
            claimed: false,
        }
    }

    /// The same, as only the request says it: marked claimed, and an
    /// SSH origin as claimed too.
    #[must_use]
    pub fn as_claimed(self) -> Self {
        Self {
            from: unchecked_from(&self.from),
            claimed: true,
            ..self
        }
        .cleaned()
    }

    /// The Zenoh account this author is logged in as (`zenoh:<user>`),
    /// when it can be one chunk of a key.
    #[must_use]
    pub fn account(&self) -> Option<&str> {
        self.id
            .strip_prefix("zenoh:")
            .filter(|user| crate::keys::is_plain_chunk(user))
    }

    /// The key a command from this author goes to: its account's own
    /// `<key>/by/<user>` when it has one (the server then knows the
    /// author from the router's policy), else `key` itself (its `by` is
    /// only claimed).
    #[must_use]
    pub fn command_key(&self, key: &str) -> String {
        self.account()
            .and_then(|user| crate::keys::by_user(key, user))
            .unwrap_or_else(|| key.to_owned())
    }

    /// Whether a request from `self` may act under `holder`'s lock: the
    /// same identity, and not only claimed when the holder's was checked.
    #[must_use]
    pub fn passes(&self, holder: &Who) -> bool {
        self.id == holder.id && (holder.claimed || !self.claimed)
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
            claimed: false,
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
            claimed: false,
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
            claimed: self.claimed,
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
    /// again (seconds since 1970, UTC, on the twin's clock).
    #[serde(default)]
    pub expires_unix_s: Option<f64>,
    /// How long it lasts from this message unless the holder changes
    /// something or takes it again, s: what a reader counts on its own
    /// clock (the twin's wall clock and the reader's may differ).
    #[serde(default)]
    pub remaining_s: Option<f64>,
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

    /// How long the lock lasts at most from when this message arrived, s
    /// (0 when free): `remaining_s`, or the idle timeout from a twin that
    /// does not say (a lock lasts no longer without a change). Never the
    /// twin's wall clock, which the reader's need not agree with.
    #[must_use]
    pub fn lasts_s(&self) -> f64 {
        if self.holder.is_none() {
            return 0.0;
        }
        let s = self.remaining_s.unwrap_or(self.idle_timeout_s);
        if s.is_finite() { s.max(0.0) } else { 0.0 }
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

/// A request's `by` that cannot be taken out (the command server turns it
/// into a refusal: `From<ByError> for Refusal`).
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ByError {
    /// The `by` member is not a [`Who`].
    #[error("invalid `by` (expected {{\"name\": .., \"id\": .., \"from\": ..}}): {0}")]
    Invalid(String),
    /// The rest of the request could not be written back.
    #[error("{0}")]
    Internal(String),
}

/// Takes the `by` member out of a request's JSON object, leaving the
/// rest for the command's own parser. A payload that is not a JSON
/// object is left as it is (its parser says what is wrong); a `by` that
/// is not a [`Who`] is refused.
pub fn split_by(payload: Option<&[u8]>) -> Result<(Option<Who>, Option<Vec<u8>>), ByError> {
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
    let who: Who = serde_json::from_value(by).map_err(|e| ByError::Invalid(e.to_string()))?;
    let rest = if map.is_empty() {
        Vec::new()
    } else {
        serde_json::to_vec(&map).map_err(|e| ByError::Internal(e.to_string()))?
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
            claimed: false,
        }
        .cleaned();
        assert_eq!(w.name, "Ann[2J");
        assert_eq!(w.id.chars().count(), MAX_WHO_LEN);
        assert_eq!(w.from, "");
        let nobody = Who {
            name: String::new(),
            id: " ".into(),
            from: String::new(),
            claimed: false,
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
            remaining_s: None,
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

    #[test]
    fn the_author_is_what_the_server_can_check_and_the_rest_is_claimed() {
        let said = || {
            Some(Who {
                name: "Ann".into(),
                id: "SHA256:ann".into(),
                from: "ssh 10.0.0.5:5000".into(),
                claimed: false,
            })
        };
        // The server's own SSH session: as it says.
        let own = Origin::InProcess.author(said());
        assert_eq!(own, said().expect("by"));
        // The plain key from the bus: claimed, and no SSH origin.
        let bus = Origin::Bus.author(said());
        assert!(bus.claimed);
        assert_eq!(bus.id, "SHA256:ann");
        assert_eq!(bus.from, "claims ssh 10.0.0.5:5000");
        // The account's own key: the account, whatever the payload says.
        let account = Origin::Account("mallory".into()).author(said());
        assert_eq!(
            (account.name.as_str(), account.id.as_str(), account.claimed),
            ("mallory", "zenoh:mallory", false)
        );
        assert_eq!(account.from, "claims ssh 10.0.0.5:5000");
        assert_eq!(Origin::Account("ann".into()).author(None).from, "bus");
        // Nothing said: anonymous, never claimed.
        assert_eq!(Origin::Bus.author(None), Who::anonymous());
        // The claim is the server's to make: a client's is not taken.
        let json = serde_json::to_value(&bus).expect("json");
        assert_eq!(json["claimed"], true);
        assert!(
            serde_json::to_value(&own)
                .expect("json")
                .get("claimed")
                .is_none()
        );
    }

    #[test]
    fn a_logged_in_author_sends_on_its_accounts_key() {
        let key = "laser/gm6/twin/cmd/gains";
        assert_eq!(
            Who::zenoh_user("ann", "laser tui").command_key(key),
            "laser/gm6/twin/cmd/gains/by/ann"
        );
        assert_eq!(Who::local("ann", "lab", "x").command_key(key), key);
        assert_eq!(Who::zenoh_user("a b", "x").command_key(key), key);
        assert_eq!(Who::anonymous().command_key(key), key);
    }

    #[test]
    fn a_claimed_author_never_passes_a_checked_holders_lock() {
        let ann = Who::zenoh_user("ann", "laser tui");
        let forged = ann.clone().as_claimed();
        assert!(ann.passes(&ann));
        assert!(!forged.passes(&ann), "a copied id is not the holder");
        assert!(forged.passes(&forged), "claimed by claimed: as before");
        assert!(ann.passes(&forged), "the checked author passes a claim");
        assert!(!Who::zenoh_user("bob", "x").passes(&ann));
    }

    #[test]
    fn a_lock_lasts_what_it_says_is_left_never_the_twins_wall_clock() {
        let held = LockMsg {
            unit: "u".into(),
            holder: Some(Who::zenoh_user("ann", "laser tui")),
            since_unix_s: Some(1.0),
            // A twin whose clock is far behind.
            expires_unix_s: Some(2.0),
            remaining_s: Some(115.0),
            idle_timeout_s: 120.0,
        };
        assert_eq!(held.lasts_s(), 115.0);
        let older = LockMsg {
            remaining_s: None,
            ..held.clone()
        };
        assert_eq!(older.lasts_s(), 120.0, "at most the idle timeout");
        let free = LockMsg {
            holder: None,
            ..held
        };
        assert_eq!(free.lasts_s(), 0.0);
    }
}
