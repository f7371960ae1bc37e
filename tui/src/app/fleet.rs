//! The fleet view (`f`): every unit on the bus with its figures, in the
//! order asked; Enter watches the one selected.

use std::time::{Duration, Instant};

use crossterm::event::KeyCode;

use super::App;
use crate::fleet::{Row, SortBy};

/// The fleet view's state.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FleetView {
    /// The units, in `sort` order.
    pub rows: Vec<Row>,
    /// Their order.
    pub sort: SortBy,
    /// The unit selected (kept by name when the rows move).
    pub selected: Option<String>,
    /// Rows arrived, or the bus had a while to show some (else the view
    /// says it is listening).
    pub heard: bool,
    /// When the view opened.
    pub opened: Option<Instant>,
    /// The selected unit has been listed (until then, units arriving one
    /// by one do not take the selection from the watched unit).
    pub found: bool,
    /// The first row shown (the panel moves it to keep the selection in
    /// view).
    pub offset: std::cell::Cell<usize>,
}

impl FleetView {
    /// The index of the selected row, if it is listed.
    #[must_use]
    pub fn selected_index(&self) -> Option<usize> {
        let name = self.selected.as_deref()?;
        self.rows.iter().position(|r| r.unit == name)
    }

    /// Moves the selection by `by` rows (clamped to the list).
    fn step(&mut self, by: isize) {
        if self.rows.is_empty() {
            return;
        }
        self.found = true;
        let last = self.rows.len() - 1;
        let i = self
            .selected_index()
            .map_or(0, |i| i.saturating_add_signed(by).min(last));
        self.selected = Some(self.rows[i].unit.clone());
    }

    /// Selects row `i` (clamped).
    fn select(&mut self, i: usize) {
        if let Some(r) = self.rows.get(i.min(self.rows.len().saturating_sub(1))) {
            self.selected = Some(r.unit.clone());
        }
    }
}

/// Rows a page key moves.
const PAGE: isize = 10;

/// How long an empty list is "listening" rather than "no unit".
const LISTEN: Duration = Duration::from_millis(1500);

impl App {
    /// Opens the fleet view, the watched unit selected.
    pub fn open_fleet(&mut self, now: Instant) {
        self.fleet = Some(FleetView {
            sort: self.fleet_sort,
            selected: Some(self.unit.clone()),
            opened: Some(now),
            ..FleetView::default()
        });
    }

    /// New rows from the bus: sorted, the selection kept on its unit (or
    /// the first row when it went).
    pub fn on_fleet(&mut self, mut rows: Vec<Row>, now: Instant) {
        let Some(view) = &mut self.fleet else { return };
        view.sort.sort(&mut rows);
        let heard = !rows.is_empty()
            || view
                .opened
                .is_none_or(|t| now.saturating_duration_since(t) >= LISTEN);
        if view.rows != rows || view.heard != heard {
            view.rows = rows;
            view.heard = heard;
            if view.selected_index().is_some() {
                view.found = true;
            } else if view.found || view.selected.is_none() {
                // The selected unit went: the first row.
                view.select(0);
            }
            self.dirty = true;
        }
    }

    /// A key while the fleet view is open.
    pub(super) fn fleet_key(&mut self, code: KeyCode) {
        let Some(view) = &mut self.fleet else { return };
        // A word said under the list lasts until the next key.
        self.status = None;
        match code {
            KeyCode::Esc | KeyCode::Char('f') => self.fleet = None,
            KeyCode::Char('q') => self.quit = true,
            KeyCode::Up | KeyCode::Char('k') => view.step(-1),
            KeyCode::Down | KeyCode::Char('j') => view.step(1),
            KeyCode::PageUp => view.step(-PAGE),
            KeyCode::PageDown => view.step(PAGE),
            KeyCode::Home => view.select(0),
            KeyCode::End => view.select(usize::MAX),
            KeyCode::Char('s') => {
                view.sort = view.sort.next();
                self.fleet_sort = view.sort;
                let mut rows = std::mem::take(&mut view.rows);
                view.sort.sort(&mut rows);
                view.rows = rows;
            }
            KeyCode::Enter => {
                // Only a unit listed.
                let chosen = view.selected_index().map(|i| view.rows[i].unit.clone());
                match chosen {
                    Some(unit) if unit != self.unit && !self.may_switch => {
                        self.status = Some(crate::editor::Note::Refused(format!(
                            "this server shows {} only (laser serve --one-unit)",
                            self.unit
                        )));
                    }
                    Some(unit) if unit != self.unit => {
                        self.fleet = None;
                        self.switch_to = Some(unit);
                    }
                    _ => self.fleet = None,
                }
            }
            _ => {}
        }
    }
}
