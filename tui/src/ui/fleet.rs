//! The fleet view: a line per unit (margins with the delay in force,
//! pixel error, gains, trouble), the selected one reversed, the units in
//! trouble in red, the watched one starred; scrolls to keep the selection
//! in view. Under it, everything the table has no room for about the
//! selected unit.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Cell, Paragraph, Row, StatefulWidget, Table, TableState, Widget};

use super::{Theme, num};
use crate::app::{App, FleetView};
use crate::editor::Note;
use crate::fleet;

/// The fleet view.
pub struct FleetPanel<'a>(pub &'a App);

/// Whether the table has room for the wide columns.
fn wide(area: Rect) -> bool {
    area.width >= 120
}

fn pair(v: [Option<f64>; 2], digits: usize) -> String {
    format!("{}/{}", num(v[0], digits, ""), num(v[1], digits, ""))
}

fn kp(r: &fleet::Row) -> String {
    r.gains.map_or_else(
        || "-".to_owned(),
        |g| format!("{}/{}", super::gain(g[0].kp), super::gain(g[1].kp)),
    )
}

fn mode(r: &fleet::Row) -> &'static str {
    match r.mode {
        Some(laser_bus::Mode::Running) => "running",
        Some(laser_bus::Mode::Paused) => "PAUSED",
        None => "-",
    }
}

/// What the table leaves out, about the selected unit.
fn detail(r: &fleet::Row) -> String {
    format!(
        "{}: {} t={}s, delay {} ms, hw {}, rec {}, lock {}",
        r.unit,
        mode(r),
        num(r.t_s, 1, ""),
        num(r.delay_ms, 1, ""),
        if r.hardware { "live" } else { "none" },
        r.recorders,
        r.lock.as_deref().unwrap_or("free"),
    )
}

/// The first row shown so that `selected` is in a window of `height`
/// rows, moving the window as little as possible from `offset`.
fn scrolled(offset: usize, selected: usize, height: usize) -> usize {
    if height == 0 {
        return selected;
    }
    if selected < offset {
        selected
    } else if selected >= offset + height {
        selected + 1 - height
    } else {
        offset
    }
}

impl FleetPanel<'_> {
    fn table(&self, view: &FleetView, t: Theme, wide: bool) -> Table<'static> {
        let app = self.0;
        let mut header = vec![
            "",
            "unit",
            "PM y/p",
            "GM y/p dB",
            "err px",
            "Kp y/p",
            "trouble",
        ];
        let mut widths = vec![
            Constraint::Length(1),
            Constraint::Min(10),
            Constraint::Length(11),
            Constraint::Length(11),
            Constraint::Length(6),
            Constraint::Length(15),
            Constraint::Min(16),
        ];
        if wide {
            header.splice(6..6, ["mode", "delay", "hw", "rec", "lock"]);
            widths.splice(
                6..6,
                [
                    Constraint::Length(7),
                    Constraint::Length(6),
                    Constraint::Length(4),
                    Constraint::Length(3),
                    Constraint::Length(14),
                ],
            );
        }
        let rows = view.rows.iter().map(|r| {
            let mut cells = vec![
                Cell::from(if r.unit == app.unit { "*" } else { " " }),
                Cell::from(r.unit.clone()),
                Cell::from(pair(r.pm_deg, 1)),
                Cell::from(pair(r.gm_db, 1)),
                Cell::from(num(r.error_rms_px, 1, "")),
                Cell::from(kp(r)),
                Cell::from(r.trouble.clone().unwrap_or_default()),
            ];
            if wide {
                cells.splice(
                    6..6,
                    [
                        Cell::from(mode(r)),
                        Cell::from(num(r.delay_ms, 1, "")),
                        Cell::from(if r.hardware { "live" } else { "-" }),
                        Cell::from(r.recorders.to_string()),
                        Cell::from(r.lock.clone().unwrap_or_else(|| "-".into())),
                    ],
                );
            }
            let row = Row::new(cells);
            if r.trouble.is_some() {
                row.style(t.bad())
            } else {
                row
            }
        });
        Table::new(rows, widths)
            .header(Row::new(header).style(t.dim()))
            .row_highlight_style(t.selected())
            .column_spacing(1)
    }
}

impl Widget for &FleetPanel<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let t = Theme::of(app);
        let Some(view) = &app.fleet else { return };
        let trouble = view.rows.iter().filter(|r| r.trouble.is_some()).count();
        let title = format!(
            "fleet: {} unit{}, {trouble} in trouble, {}",
            view.rows.len(),
            if view.rows.len() == 1 { "" } else { "s" },
            view.sort.describe()
        );
        // What the last key got, in place of the keys (the status line is
        // full at 80 columns).
        let bottom = match &app.status {
            Some(Note::Refused(why)) => Line::from(Span::styled(format!(" {why} "), t.bad())),
            Some(Note::Info(what)) => Line::from(format!(" {what} ")),
            None => Line::from(" Enter watch | s sort | Up Down PgUp PgDn | Esc back "),
        };
        let block = t.block(&title).title_bottom(bottom);
        let inner = block.inner(area);
        block.render(area, buf);
        let [table_area, detail_area] =
            Layout::vertical([Constraint::Min(1), Constraint::Length(1)]).areas(inner);
        if view.rows.is_empty() {
            let text = if view.heard {
                "no unit on the bus"
            } else {
                "listening for units..."
            };
            Paragraph::new(Span::styled(text, t.dim())).render(table_area, buf);
            return;
        }
        let selected = view.selected_index();
        // The header takes a line.
        let height = usize::from(table_area.height.saturating_sub(1));
        let offset = selected.map_or(view.offset.get(), |s| {
            scrolled(view.offset.get(), s, height)
        });
        view.offset.set(offset);
        let mut state = TableState::default()
            .with_offset(offset)
            .with_selected(selected);
        StatefulWidget::render(self.table(view, t, wide(area)), table_area, buf, &mut state);
        if let Some((i, r)) = selected.and_then(|i| Some((i, view.rows.get(i)?))) {
            // Where the selection is, when the list scrolls.
            let at = if view.rows.len() > height {
                format!("[{}/{}] ", i + 1, view.rows.len())
            } else {
                String::new()
            };
            Line::from(vec![Span::styled(at, t.dim()), Span::raw(detail(r))])
                .render(detail_area, buf);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::scrolled;

    #[test]
    fn the_window_moves_only_to_keep_the_selection_in_view() {
        assert_eq!(scrolled(0, 5, 10), 0);
        assert_eq!(scrolled(0, 10, 10), 1);
        assert_eq!(scrolled(20, 25, 10), 20);
        assert_eq!(scrolled(20, 19, 10), 19);
        assert_eq!(scrolled(3, 0, 10), 0);
    }
}
