//! The keys.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::Line;
use ratatui::widgets::{Clear, Paragraph, Widget};

use super::Theme;
use crate::app::App;

/// The help overlay.
pub struct HelpPanel<'a>(pub &'a App);

/// The keys and what they do.
pub(super) const KEYS: &[(&str, &str)] = &[
    ("a / y / p", "edit the other axis / yaw / pitch"),
    ("Up Down j k", "pick a gain"),
    ("+ - / ] [", "nudge the gain by 1 % / 10 %"),
    ("e", "type a value (Enter sends, Esc cancels)"),
    ("t", "tune the axis: a preview, Enter sends"),
    (
        "P",
        "pictures: step and Bode of the live and edited gains to SVG",
    ),
    ("Enter / Esc", "send / drop the pending gains"),
    ("h", "edits go to the twin / the hardware"),
    ("Left Right", "move the aim point in x (0.5 cm)"),
    ("K J / PgUp PgDn", "move the aim point in y"),
    ("c / g", "aim at the centre / type x y in cm"),
    ("s / S", "step the aim point +1 / -1 cm on the axis"),
    ("Space / n", "pause, resume / advance paused by 10 ms"),
    ("r", "reset the twin to rest"),
    ("x / X", "excite the axis (multisine on its aim) / stop"),
    ("l / w", "take or release the gain lock / who changed what"),
    ("R", "start / stop recording the bus (to recordings/)"),
    (
        "replay: Space",
        "play / pause; Left Right 1 s, PgUp PgDn 10 s",
    ),
    ("replay: < >", "slower / faster"),
    (
        "u / Tab 1 2 3",
        "cm or px / overview, loop (step, Bode), camera",
    ),
    ("f / ?", "every unit (Enter watches one) / this help"),
    ("q Ctrl-C", "quit"),
];

/// Width of the keys' column, characters.
const KEY_WIDTH: usize = 16;

/// Where the overlay goes in `area`: wide enough for its longest line
/// (68 columns with the frame: the whole help fits 80x24).
#[must_use]
pub(super) fn area(area: Rect) -> Rect {
    let longest = KEYS
        .iter()
        .map(|(_, what)| KEY_WIDTH + 2 + what.chars().count())
        .max()
        .unwrap_or(0);
    let w = area
        .width
        .min(u16::try_from(longest + 2).unwrap_or(u16::MAX));
    let h = area.height.min(KEYS.len() as u16 + 2);
    Rect::new(
        area.x + (area.width - w) / 2,
        area.y + (area.height - h) / 2,
        w,
        h,
    )
}

impl Widget for &HelpPanel<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let t = Theme::of(self.0);
        Clear.render(area, buf);
        let lines: Vec<Line> = KEYS
            .iter()
            .map(|(k, what)| Line::from(format!("{k:>KEY_WIDTH$}  {what}")))
            .collect();
        Paragraph::new(lines)
            .block(t.block("keys"))
            .render(area, buf);
    }
}
