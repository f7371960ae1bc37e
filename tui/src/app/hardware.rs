//! Gains to the real controller: the edit target, the gains in force at
//! the hardware, and what the bridge's watch decided.

use laser_bus::hw::{HwEvent, HwEventKind, HwGains};
use twin::Axis;

use super::{App, Refused};
use crate::editor::Note;

/// Where edited gains go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// The twin's controller.
    Twin,
    /// The real controller, through the bridge (and its guard).
    Hardware,
}

impl App {
    /// Whether gains can go to the hardware: a bridge is live and the real
    /// controller has said which gains it runs.
    #[must_use]
    pub fn hardware_available(&self) -> bool {
        self.presence.bridge && self.hw_gains.is_some() && self.replay.is_none()
    }

    /// `h`: edits go to the other target. Pending edits are dropped: they
    /// were made against the other target's gains.
    pub fn toggle_target(&mut self) {
        let next = match self.target {
            Target::Twin if !self.hardware_available() => {
                self.editor.note = Some(Note::Refused(
                    "no real controller: a bridge with a gains output must be live and the \
                     controller must have echoed its gains (hw/gains)"
                        .into(),
                ));
                return;
            }
            Target::Twin => Target::Hardware,
            Target::Hardware => Target::Twin,
        };
        self.target = next;
        self.editor.clear();
        self.editor.note = Some(Note::Info(match next {
            Target::Hardware => "edits go to the HARDWARE (through the bridge's guard)".into(),
            Target::Twin => "edits go to the twin".into(),
        }));
        self.refresh_previews();
    }

    /// The controller's echo of its gains.
    pub(super) fn on_hw_gains(&mut self, g: &HwGains) {
        self.hw_gains = Some(g.gains());
        if self.target == super::Target::Hardware {
            self.refresh_previews();
        }
    }

    /// The bridge's answer to gains sent to the hardware.
    pub(super) fn on_hw_reply(&mut self, axis: Axis, reply: Result<serde_json::Value, Refused>) {
        match reply {
            Ok(v) => {
                if let Ok(applied) =
                    serde_json::from_value::<laser_bus::hw::AxisGains>(v["applied"].clone())
                {
                    self.hw_gains = Some(applied);
                    self.editor.accepted(axis, *applied.axis(axis));
                }
                self.editor.note = Some(Note::Info(format!(
                    "hw took {axis} gains in {} ms; watching {} s",
                    v["acked_in_ms"]
                        .as_f64()
                        .map_or("?".into(), |ms| format!("{ms:.1}")),
                    v["watch_s"].as_f64().map_or("?".into(), |s| format!("{s}")),
                )));
                self.refresh_previews();
            }
            Err(why) => {
                let why = why.advice();
                self.editor.note = Some(Note::Refused(format!("refused by the bridge: {why}")));
            }
        }
    }

    /// A decision of the watch: a roll-back is shown at once, in the status
    /// line.
    pub(super) fn on_hw_event(&mut self, e: HwEvent) {
        self.hw_gains = Some(e.after);
        let note = match (e.kind, &e.trip) {
            (HwEventKind::RolledBack, Some(trip)) => {
                // The editor's line is short: the rule and its numbers.
                self.editor.note = Some(Note::Refused(format!(
                    "ROLLED BACK: {} {} (limit {})",
                    trip.rule,
                    crate::format::num(Some(trip.value), 2, ""),
                    crate::format::num(Some(trip.limit), 2, "")
                )));
                Note::Refused(format!(
                    "HARDWARE ROLLED BACK: {}; the last good gains are back",
                    trip.message
                ))
            }
            (HwEventKind::RolledBack, None) => {
                Note::Refused("HARDWARE ROLLED BACK to the last good gains".into())
            }
            (HwEventKind::Kept, _) => {
                self.editor.note = Some(Note::Info("hw: the new gains held; kept".into()));
                Note::Info("hardware: the new gains held through the watch; kept".into())
            }
            (HwEventKind::NotJudged, _) => {
                self.editor.note =
                    Some(Note::Refused("hw: not judged (aim moved too often)".into()));
                Note::Refused(
                    "hardware: the watch could not judge the new gains (the aim moved too often): \
                     in force, not the last good set"
                        .into(),
                )
            }
        };
        self.status = Some(note);
        self.hw_event = Some(e);
        self.refresh_previews();
    }
}
