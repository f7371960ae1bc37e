//! Drawing: one function lays the panels out; each panel is a widget that
//! borrows the app.

mod bode;
mod camera;
mod changes;
mod editor;
mod errors;
mod fleet;
mod help;
mod margins;
pub mod plot;
mod screen;
mod status;
mod step;

use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::border;
use ratatui::widgets::Block;

use crate::app::{App, View};

pub use bode::BodePanel;
pub use camera::CameraPanel;
pub use changes::ChangesPanel;
pub use editor::EditorPanel;
pub use errors::ErrorPanel;
pub use fleet::FleetPanel;
pub use help::HelpPanel;
pub use margins::MarginsPanel;
pub use screen::ScreenPanel;
pub use status::StatusLine;
pub use step::StepPanel;

/// Borders for terminals without box drawing characters.
const ASCII_BORDER: border::Set = border::Set {
    top_left: "+",
    top_right: "+",
    bottom_left: "+",
    bottom_right: "+",
    vertical_left: "|",
    vertical_right: "|",
    horizontal_top: "-",
    horizontal_bottom: "-",
};

/// Styles, with or without colour.
#[derive(Debug, Clone, Copy)]
pub struct Theme {
    /// Use colours.
    pub color: bool,
    /// Use ASCII only.
    pub ascii: bool,
}

impl Theme {
    /// The theme the app asks for.
    pub fn of(app: &App) -> Self {
        Self {
            color: app.color,
            ascii: app.ascii,
        }
    }

    fn fg(self, c: Color) -> Style {
        if self.color {
            Style::new().fg(c)
        } else {
            Style::new()
        }
    }

    /// The yaw (x) curve.
    pub fn yaw(self) -> Style {
        self.fg(Color::Cyan)
    }

    /// The pitch (y) curve.
    pub fn pitch(self) -> Style {
        self.fg(Color::Magenta)
    }

    /// Secondary text and rules.
    pub fn dim(self) -> Style {
        if self.color {
            Style::new().fg(Color::DarkGray)
        } else {
            Style::new()
        }
    }

    /// Good news.
    pub fn good(self) -> Style {
        self.fg(Color::Green)
    }

    /// Bad news.
    pub fn bad(self) -> Style {
        if self.color {
            Style::new().fg(Color::Red).add_modifier(Modifier::BOLD)
        } else {
            Style::new().add_modifier(Modifier::BOLD)
        }
    }

    /// Something pending, not yet sent.
    pub fn pending(self) -> Style {
        self.fg(Color::Yellow)
    }

    /// The selected row.
    pub fn selected(self) -> Style {
        Style::new().add_modifier(Modifier::REVERSED)
    }

    /// The degree sign, or `d` in ASCII.
    pub fn deg(self) -> &'static str {
        if self.ascii { "d" } else { "°" }
    }

    /// A bordered block with a title.
    pub fn block(self, title: &str) -> Block<'static> {
        let b = Block::bordered().title(format!(" {title} "));
        if self.ascii {
            b.border_set(ASCII_BORDER)
        } else {
            b
        }
    }
}

pub use crate::format::{gain, num};

/// Whether the terminal is big enough to show everything in one view.
fn large(area: Rect) -> bool {
    area.width >= 150 && area.height >= 44
}

/// Draws the whole dashboard.
pub fn draw(frame: &mut Frame, app: &App) {
    let area = frame.area();
    let [status, body] = Layout::vertical([Constraint::Length(1), Constraint::Min(0)]).areas(area);
    frame.render_widget(&StatusLine(app), status);
    if app.fleet.is_some() {
        frame.render_widget(&FleetPanel(app), body);
    } else if large(area) {
        let [top, middle, bottom] = Layout::vertical([
            Constraint::Percentage(40),
            Constraint::Percentage(32),
            Constraint::Min(12),
        ])
        .areas(body);
        if app.view == View::Camera {
            camera_top(frame, app, top);
        } else {
            overview_top(frame, app, top);
        }
        let [st, bo] =
            Layout::horizontal([Constraint::Percentage(40), Constraint::Min(0)]).areas(middle);
        frame.render_widget(&StepPanel(app), st);
        frame.render_widget(&BodePanel(app), bo);
        overview_bottom(frame, app, bottom);
    } else {
        let [top, bottom] =
            Layout::vertical([Constraint::Min(6), Constraint::Length(12)]).areas(body);
        match app.view {
            View::Overview => overview_top(frame, app, top),
            View::Camera => frame.render_widget(&CameraPanel(app), top),
            View::Loop => {
                let [st, bo] =
                    Layout::horizontal([Constraint::Percentage(40), Constraint::Min(0)]).areas(top);
                frame.render_widget(&StepPanel(app), st);
                frame.render_widget(&BodePanel(app), bo);
            }
        }
        overview_bottom(frame, app, bottom);
    }
    if app.show_changes {
        frame.render_widget(&ChangesPanel(app), changes::area(area));
    }
    if app.help {
        frame.render_widget(&HelpPanel(app), help::area(area));
    }
}

fn overview_top(frame: &mut Frame, app: &App, area: Rect) {
    // A square screen: a cell is about twice as tall as it is wide.
    let side = (area.height.saturating_mul(2)).min(area.width / 2);
    let [screen, errors] =
        Layout::horizontal([Constraint::Length(side), Constraint::Min(0)]).areas(area);
    frame.render_widget(&ScreenPanel(app), screen);
    frame.render_widget(&ErrorPanel(app), errors);
}

/// The camera (a 4:3 picture and its figures) beside the pixel errors.
fn camera_top(frame: &mut Frame, app: &App, area: Rect) {
    let picture = area.height.saturating_sub(2).saturating_mul(2) * 4 / 3;
    let side = (picture + 2 + 30).min(area.width * 2 / 3);
    let [camera, errors] =
        Layout::horizontal([Constraint::Length(side), Constraint::Min(0)]).areas(area);
    frame.render_widget(&CameraPanel(app), camera);
    frame.render_widget(&ErrorPanel(app), errors);
}

fn overview_bottom(frame: &mut Frame, app: &App, area: Rect) {
    let [margins, editor] =
        Layout::horizontal([Constraint::Percentage(55), Constraint::Min(0)]).areas(area);
    frame.render_widget(&MarginsPanel(app), margins);
    frame.render_widget(&EditorPanel(app), editor);
}

#[cfg(test)]
mod tests;
