//! Who changed what: the twin's change log, newest last, with the gain
//! lock's holder on top.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Clear, Paragraph, Widget};

use super::Theme;
use crate::app::App;

/// The change log overlay (`w`).
pub struct ChangesPanel<'a>(pub &'a App);

/// Where the overlay goes in `area`: most of it.
#[must_use]
pub(super) fn area(area: Rect) -> Rect {
    let w = area.width.min(100);
    let h = area.height.saturating_sub(2).max(3).min(area.height);
    Rect::new(
        area.x + (area.width - w) / 2,
        area.y + (area.height - h) / 2,
        w,
        h,
    )
}

impl Widget for &ChangesPanel<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let t = Theme::of(app);
        Clear.render(area, buf);
        // An author the twin could not check says so.
        let claimed = |who: &laser_bus::lock::Who| if who.claimed { " (claimed)" } else { "" };
        let holder = app.lock.as_ref().and_then(|l| l.holder.as_ref());
        let mut lines = vec![match app.lock.as_ref().and_then(|l| l.describe()) {
            Some(held) if app.holds_lock() => {
                Line::from(Span::styled(format!("{held} (you)"), t.good()))
            }
            Some(held) => Line::from(Span::styled(
                format!("{held}{}", holder.map_or("", claimed)),
                t.bad(),
            )),
            None => Line::from(Span::styled("the gain lock is free", t.dim())),
        }];
        // The newest that fit, oldest of them first.
        let room = usize::from(area.height.saturating_sub(3));
        let skip = app.changes.len().saturating_sub(room);
        if app.changes.is_empty() {
            lines.push(Line::from(Span::styled("no change yet", t.dim())));
        }
        lines.extend(app.changes.iter().skip(skip).map(|c| {
            Line::from(vec![
                Span::raw(format!("{} ", laser_bus::lock::clock_utc(c.unix_s))),
                Span::styled(format!("{} ", c.by.name), t.good()),
                Span::styled(if c.by.claimed { "(claimed) " } else { "" }, t.dim()),
                Span::raw(format!("{}: {}", c.command, c.what)),
            ])
        }));
        Paragraph::new(lines)
            .block(t.block("changes (any key closes)"))
            .render(area, buf);
    }
}
