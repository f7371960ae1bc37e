//! Margins and step metrics of both axes for the live gains, as the twin
//! analysed them, with and without the sensor delay.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Cell, Row, Table, Widget};
use twin::Analysis;
use twin::analysis::Margins;

use super::{Theme, num};
use crate::app::App;

/// The margins panel.
pub struct MarginsPanel<'a>(pub &'a App);

/// `14.05 dB @ 51.3 Hz`.
pub fn gm(m: &Margins) -> String {
    match m.gain_margin_db {
        Some(db) => format!("{db:.2}dB@{}", num(m.phase_crossover_hz, 1, "Hz")),
        None => "inf".to_owned(),
    }
}

/// `60.4°@14.7Hz` (`60.4d@14.7Hz` in ASCII).
pub fn pm(m: &Margins, t: Theme) -> String {
    match m.phase_margin_deg {
        Some(deg) => format!("{deg:.1}{}@{}", t.deg(), num(m.gain_crossover_hz, 1, "Hz")),
        None => "inf".to_owned(),
    }
}

fn ms(v: Option<f64>) -> String {
    num(v.map(|s| s * 1e3), 1, " ms")
}

fn column(a: Option<&Analysis>, t: Theme) -> [String; 8] {
    let Some(a) = a else {
        return std::array::from_fn(|_| "-".to_owned());
    };
    let c = &a.closed_loop;
    let step = c.step.as_ref();
    [
        if c.stable { "yes".into() } else { "NO".into() },
        gm(&c.margins),
        pm(&c.margins, t),
        ms(step.and_then(|s| s.rise_time_s)),
        ms(step.and_then(|s| s.settling_time_s)),
        num(step.map(|s| s.overshoot_pct), 1, " %"),
        gm(&a.margins_with_delay),
        pm(&a.margins_with_delay, t),
    ]
}

impl Widget for &MarginsPanel<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let t = Theme::of(app);
        let title = format!("live loop (delay {:.2} ms)", app.delay_ms());
        let yaw = column(app.analyses[0].as_ref(), t);
        let pitch = column(app.analyses[1].as_ref(), t);
        let labels = [
            "stable",
            "GM",
            "PM",
            "rise",
            "settling",
            "overshoot",
            "GM+delay",
            "PM+delay",
        ];
        let rows = labels.iter().enumerate().map(|(i, l)| {
            let style = |s: &str| {
                if s == "NO" || s.starts_with('-') && s.len() > 1 {
                    t.bad()
                } else {
                    ratatui::style::Style::new()
                }
            };
            Row::new(vec![
                Cell::from(*l).style(t.dim()),
                Cell::from(yaw[i].clone()).style(style(&yaw[i])),
                Cell::from(pitch[i].clone()).style(style(&pitch[i])),
            ])
        });
        let header = Row::new(vec![
            Cell::from(""),
            Cell::from(Line::from(Span::styled("yaw", t.yaw()))),
            Cell::from(Line::from(Span::styled("pitch", t.pitch()))),
        ]);
        Table::new(
            rows,
            [
                Constraint::Length(9),
                Constraint::Fill(1),
                Constraint::Fill(1),
            ],
        )
        .header(header)
        .column_spacing(1)
        .block(t.block(&title))
        .render(area, buf);
    }
}
