//! Who is on the bus: the liveliness tokens of the twin, the bridge's
//! sources and a recorder.

use super::App;

/// Who is on the bus besides us.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Presence {
    /// The twin's liveliness token is there.
    pub twin: bool,
    /// A bridge to the hardware is there.
    pub bridge: bool,
    /// A recorder is there.
    pub recorder: bool,
}

impl App {
    /// A liveliness token under `key` appeared (`present`) or went.
    pub(super) fn on_token(&mut self, key: &str, present: bool) {
        let rest = key.rsplit("/alive/").next().unwrap_or_default();
        if rest == "twin" {
            self.presence.twin = present;
            if !present {
                self.rtf = None;
                self.rtf_mark = None;
            }
        } else if rest.starts_with("bridge") {
            if present {
                self.bridge_sources.insert(rest.to_owned());
            } else {
                self.bridge_sources.remove(rest);
            }
            self.presence.bridge = !self.bridge_sources.is_empty();
            if !self.presence.bridge {
                self.real_dot = None;
                self.residual = None;
            }
        } else if rest.starts_with("recorder") {
            self.presence.recorder = present;
        }
    }
}
