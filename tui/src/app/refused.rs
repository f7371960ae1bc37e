//! A command that came back without `ok`: the server's refusal, read by
//! its kind, or no answer at all.

use std::fmt;

use laser_bus::RefusalKind;
use laser_bus::lock::Who;

use super::App;

/// Why a command was not done.
#[derive(Debug, Clone, PartialEq)]
pub struct Refused {
    /// The refusal's kind; `None` when no server answered, or its reply
    /// said none.
    pub kind: Option<RefusalKind>,
    /// Why, in the server's words (or the bus's).
    pub message: String,
    /// Who holds the gain lock, for a `locked` refusal.
    pub holder: Option<Who>,
}

impl Refused {
    /// No server answered, or the bus failed: `message` says which.
    #[must_use]
    pub fn unanswered(message: impl Into<String>) -> Self {
        Self {
            kind: None,
            message: message.into(),
            holder: None,
        }
    }

    /// A reply without `ok: true`, as the twin or the bridge sent it.
    #[must_use]
    pub fn from_reply(reply: &serde_json::Value) -> Self {
        Self {
            kind: serde_json::from_value(reply["kind"].clone()).ok(),
            message: reply["error"]
                .as_str()
                .unwrap_or("refused without a reason")
                .to_owned(),
            holder: serde_json::from_value(reply["holder"].clone()).ok(),
        }
    }

    /// What the dashboard shows: the reason, and what to do about it when
    /// the kind says.
    #[must_use]
    pub fn advice(&self) -> String {
        match self.kind {
            // Nothing was applied: the same key again will do.
            Some(RefusalKind::Busy) => format!("{}; try again in a moment", self.message),
            Some(RefusalKind::Diverged) => format!("{} (r resets)", self.message),
            _ => self.message.clone(),
        }
    }
}

impl App {
    /// A `locked` refusal names the holder: the status line shows them at
    /// once, before the twin next publishes its lock.
    pub(super) fn learn_holder(&mut self, refused: &Refused) {
        if refused.kind != Some(RefusalKind::Locked) {
            return;
        }
        if let (Some(holder), Some(lock)) = (&refused.holder, &mut self.lock)
            && lock.holder.as_ref().is_none_or(|h| h.id != holder.id)
        {
            lock.holder = Some(holder.clone());
            // Since when and until when are the twin's to say.
            lock.since_unix_s = None;
            lock.expires_unix_s = None;
            lock.remaining_s = None;
        }
    }
}

impl fmt::Display for Refused {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reply_is_read_by_its_kind_and_an_unknown_kind_is_still_a_refusal() {
        let locked = Refused::from_reply(&serde_json::json!({
            "ok": false, "error": "locked by Ann since 10:41:07 UTC; Bob changes nothing",
            "kind": "locked", "holder": {"name": "Ann", "id": "SHA256:x", "from": "ssh"},
        }));
        assert_eq!(locked.kind, Some(RefusalKind::Locked));
        assert_eq!(locked.holder.map(|w| w.name).as_deref(), Some("Ann"));
        let newer = Refused::from_reply(&serde_json::json!({
            "ok": false, "error": "no", "kind": "something_new",
        }));
        assert_eq!((newer.kind, newer.message.as_str()), (None, "no"));
        let busy = Refused::from_reply(&serde_json::json!({
            "ok": false, "error": "the twin is busy: too many requests waiting", "kind": "busy",
        }));
        assert_eq!(
            busy.advice(),
            "the twin is busy: too many requests waiting; try again in a moment"
        );
    }
}
