//! The gain editor: live and pending gains of one axis, and the predicted
//! loop of the pending ones.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Paragraph, Widget};
use twin::{Gains, Preview};

use super::{Theme, gain, num};
use crate::app::{App, Target};
use crate::editor::{Editor, Field, Note};

/// The editor panel.
pub struct EditorPanel<'a>(pub &'a App);

impl Widget for &EditorPanel<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let t = Theme::of(app);
        let e = &app.editor;
        let axis = e.axis;
        let live = app.live_gains(axis);
        let pending = e.pending(axis, live);
        let title = match app.target {
            Target::Twin => format!("gains: {axis} -> twin  (a: axis)"),
            Target::Hardware => format!("gains: {axis} -> HARDWARE  (a, h)"),
        };
        let mut lines = match &app.hw_gains {
            Some(hw) => gain_rows_with_hardware(e, app, *hw.axis(axis), pending, t),
            None => gain_rows(e, live, pending, t),
        };
        match (&app.previews[axis as usize], pending.is_some()) {
            (Some(Ok(p)), true) => {
                lines.extend(prediction(p, t));
                lines.push(guard_line(app, axis, t));
            }
            (Some(Err(why)), true) => {
                lines.push(Line::from(Span::styled(
                    format!("edit: cannot analyse: {why}"),
                    t.bad(),
                )));
                lines.push(Line::from(""));
            }
            _ => {
                lines.push(Line::from(Span::styled(
                    "+ - 1%   ] [ 10%   e type",
                    t.dim(),
                )));
                lines.push(Line::from(Span::styled(
                    "t tune   Enter send   Esc cancel",
                    t.dim(),
                )));
            }
        }
        lines.push(match &e.note {
            Some(Note::Refused(why)) => Line::from(Span::styled(why.clone(), t.bad())),
            Some(Note::Info(what)) => Line::from(Span::styled(what.clone(), t.good())),
            None => Line::from(""),
        });
        // A long note (the pictures' names) wraps.
        Paragraph::new(lines)
            .block(t.block(&title))
            .wrap(ratatui::widgets::Wrap { trim: false })
            .render(area, buf);
    }
}

/// The guard's verdict on the edited gains: what it would refuse, and
/// whether it applies to the twin at all.
fn guard_line(app: &App, axis: twin::Axis, t: Theme) -> Line<'static> {
    let covers_twin = app.config().guard.covers(twin::guard::Target::Twin);
    let scope = if covers_twin { "guard" } else { "guard (hw)" };
    match &app.verdicts[axis as usize] {
        Some(Ok(v)) => match v.error() {
            None => Line::from(vec![
                Span::styled(format!("{scope}: "), t.dim()),
                Span::styled("passes", t.good()),
            ]),
            Some(e) => Line::from(vec![
                Span::styled(format!("{scope}: "), t.dim()),
                Span::styled(
                    e.trim_start_matches("guard: ").to_owned(),
                    if covers_twin { t.bad() } else { t.pending() },
                ),
            ]),
        },
        Some(Err(why)) => Line::from(Span::styled(format!("{scope}: {why}"), t.bad())),
        None => Line::from(""),
    }
}

/// A header and one row per gain: live, and edited where it differs (or
/// what is being typed).
fn gain_rows(e: &Editor, live: Gains, pending: Option<Gains>, t: Theme) -> Vec<Line<'static>> {
    let mut lines = vec![Line::from(Span::styled(
        format!("  {:<4}{:>10}  {:>10}", "", "live", "edit"),
        t.dim(),
    ))];
    for f in Field::ALL {
        let selected = f == e.field;
        let edit = match (&e.input, pending) {
            (Some(text), _) if selected => format!("{text}_"),
            (_, Some(p)) if Field::get(f, &p) != Field::get(f, &live) => gain(f.get(&p)),
            _ => String::new(),
        };
        let marker = if selected { "> " } else { "  " };
        let row = Line::from(vec![
            Span::raw(marker),
            Span::styled(
                format!("{:<4}", f.label()),
                if selected { t.selected() } else { t.dim() },
            ),
            Span::raw(format!("{:>10}  ", gain(f.get(&live)))),
            Span::styled(format!("{edit:>10}"), t.pending()),
        ]);
        lines.push(row);
    }
    lines
}

/// With the real controller's gains known: the twin's and the hardware's
/// in force side by side, and the edit (against the target's).
fn gain_rows_with_hardware(
    e: &Editor,
    app: &App,
    hw: Gains,
    pending: Option<Gains>,
    t: Theme,
) -> Vec<Line<'static>> {
    let axis = e.axis;
    let twin = app.twin_gains(axis);
    let live = app.live_gains(axis);
    let mut lines = vec![Line::from(Span::styled(
        format!("  {:<4}{:>9} {:>9} {:>9}", "", "twin", "hw", "edit"),
        t.dim(),
    ))];
    for f in Field::ALL {
        let selected = f == e.field;
        let edit = match (&e.input, pending) {
            (Some(text), _) if selected => format!("{text}_"),
            (_, Some(p)) if Field::get(f, &p) != Field::get(f, &live) => gain(f.get(&p)),
            _ => String::new(),
        };
        let differs = f.get(&hw) != f.get(&twin);
        lines.push(Line::from(vec![
            Span::raw(if selected { "> " } else { "  " }),
            Span::styled(
                format!("{:<4}", f.label()),
                if selected { t.selected() } else { t.dim() },
            ),
            Span::raw(format!("{:>9} ", gain(f.get(&twin)))),
            Span::styled(
                format!("{:>9} ", gain(f.get(&hw))),
                if differs { t.pending() } else { t.dim() },
            ),
            Span::styled(format!("{edit:>9}"), t.pending()),
        ]));
    }
    lines
}

/// The predicted loop of the edited gains: the verdict with the delay in
/// force first, margins, rise and overshoot.
fn prediction(p: &Preview, t: Theme) -> [Line<'static>; 2] {
    let d = &p.closed_loop_with_delay;
    let stable = match (p.stable, p.delay_ms > 0.0 && !d.stable) {
        (false, _) => "UNSTABLE ".to_owned(),
        (true, true) => format!("UNSTABLE with {:.1} ms ", p.delay_ms),
        (true, false) => String::new(),
    };
    let margins = Line::from(vec![
        Span::styled("edit ", t.pending()),
        Span::styled(stable, t.bad()),
        Span::raw(format!(
            "PM {}  GM {}",
            num(p.margins.phase_margin_deg, 1, t.deg()),
            num(p.margins.gain_margin_db, 2, "dB")
        )),
    ]);
    let step = p.step.as_ref();
    let delayed = if p.delay_ms > 0.0 {
        format!("  PMd {}", num(d.margins.phase_margin_deg, 1, t.deg()))
    } else {
        String::new()
    };
    let response = Line::from(format!(
        "     rise {}  OS {}{delayed}",
        num(step.and_then(|s| s.rise_time_s).map(|s| s * 1e3), 1, "ms"),
        num(step.map(|s| s.overshoot_pct), 1, "%"),
    ));
    [margins, response]
}
