//! Who is on the bus: the liveliness tokens of the twin, the bridge's
//! sources and the recorders.

use std::collections::BTreeSet;

use super::App;

/// Who is on the bus besides us.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Presence {
    /// The twin's liveliness token is there.
    pub twin: bool,
    /// A bridge to the hardware is there.
    pub bridge: bool,
    /// At least one recorder is there.
    pub recorder: bool,
    /// The recorders' tokens (`recorder/<id>`): two recorders count as two.
    pub recorders: BTreeSet<String>,
}

/// Whether `rest` (what follows `alive/`) is `name` or under `name/`:
/// `bridgeX` is not a bridge.
fn is(rest: &str, name: &str) -> bool {
    rest.strip_prefix(name)
        .is_some_and(|tail| tail.is_empty() || tail.starts_with('/'))
}

impl App {
    /// A liveliness token under `key` appeared (`present`) or went.
    pub(super) fn on_token(&mut self, key: &str, present: bool) {
        let Some((_, rest)) = key.rsplit_once("/alive/") else {
            return;
        };
        if rest == "twin" {
            self.presence.twin = present;
            if !present {
                self.rtf = None;
                self.rtf_mark = None;
            }
        } else if is(rest, "bridge") {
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
        } else if is(rest, "recorder") {
            if present {
                self.presence.recorders.insert(rest.to_owned());
            } else {
                self.presence.recorders.remove(rest);
            }
            self.presence.recorder = !self.presence.recorders.is_empty();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_recorders_count_as_two_and_bridge_x_is_no_bridge() {
        let mut app = App::new("gm6", 5.0);
        app.on_token("laser/gm6/alive/recorder/a-0", true);
        app.on_token("laser/gm6/alive/recorder/b-0", true);
        app.on_token("laser/gm6/alive/recorder/a-0", false);
        assert!(app.presence.recorder, "one recorder still runs");
        assert_eq!(app.presence.recorders.len(), 1);
        app.on_token("laser/gm6/alive/recorder/b-0", false);
        assert!(!app.presence.recorder);
        app.on_token("laser/gm6/alive/bridgeX", true);
        assert!(!app.presence.bridge, "bridgeX is not a bridge");
        app.on_token("laser/gm6/alive/bridge/udp-json", true);
        assert!(app.presence.bridge);
        app.on_token("laser/gm6/alive/recorderish", true);
        assert!(!app.presence.recorder);
    }
}
