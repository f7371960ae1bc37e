//! Margins and step metrics of both axes for the live gains, as the twin
//! analysed them, with and without the sensor delay, and the disk margin
//! with the delay in force (the gain and phase changes it survives
//! together). With a delay, the
//! verdict with it comes first: the title says when the loop is unstable
//! with the delay in force and what its delay margin is.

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
pub(super) fn gm(m: &Margins) -> String {
    match m.gain_margin_db {
        Some(db) => format!("{db:.2}dB@{}", num(m.phase_crossover_hz, 1, "Hz")),
        None => "inf".to_owned(),
    }
}

/// `60.4°@14.7Hz` (`60.4d@14.7Hz` in ASCII).
pub(super) fn pm(m: &Margins, t: Theme) -> String {
    match m.phase_margin_deg {
        Some(deg) => format!("{deg:.1}{}@{}", t.deg(), num(m.gain_crossover_hz, 1, "Hz")),
        None => "inf".to_owned(),
    }
}

fn ms(v: Option<f64>) -> String {
    num(v.map(|s| s * 1e3), 1, " ms")
}

/// The disk margin: alpha, the gains and the phase it survives together,
/// `0.96 ±9.1dB 51°` (its gain interval as `[lo,hi]`
/// when skewed), `0 unstable` without a disk.
fn disk(d: Option<&twin::analysis::DiskMargin>, t: Theme) -> String {
    let Some(d) = d else {
        return "-".to_owned();
    };
    if d.alpha <= 0.0 {
        return "0 unstable".to_owned();
    }
    let gain = match d.gain_margin_db {
        [Some(lo), Some(hi)] if (lo + hi).abs() < 1e-6 => {
            format!("{}{hi:.1}dB", if t.ascii { "+-" } else { "±" })
        }
        [lo, hi] => format!(
            "[{},{}]dB",
            lo.map_or("-inf".to_owned(), |v| format!("{v:.1}")),
            hi.map_or("inf".to_owned(), |v| format!("{v:.1}"))
        ),
    };
    format!("{:.2} {gain} {:.0}{}", d.alpha, d.phase_margin_deg, t.deg())
}

fn column(a: Option<&Analysis>, t: Theme) -> [String; 9] {
    let Some(a) = a else {
        return std::array::from_fn(|_| "-".to_owned());
    };
    let c = &a.closed_loop;
    let d = &a.closed_loop_with_delay;
    let step = c.step.as_ref();
    let stable = match (a.delay_ms > 0.0, c.stable, d.stable) {
        (false, true, _) | (true, true, true) => "yes".to_owned(),
        (true, true, false) => format!("NO ({} poles)", d.unstable_poles),
        (_, false, _) => "NO".to_owned(),
    };
    [
        stable,
        gm(&c.margins),
        pm(&c.margins, t),
        ms(step.and_then(|s| s.rise_time_s)),
        ms(step.and_then(|s| s.settling_time_s)),
        num(step.map(|s| s.overshoot_pct), 1, " %"),
        gm(&d.margins),
        pm(&d.margins, t),
        disk(d.disk_margin.as_ref(), t),
    ]
}

/// The panel's title: with a delay, the verdict with it (`UNSTABLE with
/// 50.5 ms: margin 11.4 ms`, the delay margin; `yaw UNSTABLE, 50.5 ms: ..`
/// when only one axis is) or the delay still in hand.
fn title(app: &App) -> (String, bool) {
    let delay = app.delay_ms();
    if delay <= 0.0 {
        return ("live loop".to_owned(), false);
    }
    let axes: Vec<(&str, &Analysis)> = ["yaw", "pitch"]
        .into_iter()
        .zip(&app.analyses)
        .filter_map(|(n, a)| Some((n, a.as_ref()?)))
        .collect();
    let margin = |a: &Analysis| {
        let d = &a.closed_loop_with_delay;
        d.delay_left_ms.map_or(String::new(), |left| {
            format!(": margin {:.1} ms", left + d.delay_ms)
        })
    };
    let unstable: Vec<&(&str, &Analysis)> = axes
        .iter()
        .filter(|(_, a)| !a.closed_loop_with_delay.stable)
        .collect();
    match unstable.as_slice() {
        [] => {
            let left = axes
                .iter()
                .filter_map(|(_, a)| a.closed_loop_with_delay.delay_left_ms)
                .min_by(f64::total_cmp);
            let left = left.map_or(String::new(), |l| format!(", {l:.1} ms in hand"));
            (format!("live loop (delay {delay:.2} ms{left})"), false)
        }
        [(name, a)] if axes.len() == 2 => {
            (format!("{name} UNSTABLE, {delay:.1} ms{}", margin(a)), true)
        }
        [(_, a), ..] => (format!("UNSTABLE with {delay:.1} ms{}", margin(a)), true),
    }
}

impl Widget for &MarginsPanel<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let t = Theme::of(app);
        let (title, alarm) = title(app);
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
            if t.ascii { "disk a" } else { "disk α" },
        ];
        let rows = labels.iter().enumerate().map(|(i, l)| {
            let style = |s: &str| {
                if s.starts_with("NO") || s.starts_with('-') && s.len() > 1 {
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
        .block(if alarm {
            t.block(&title).title_style(t.bad())
        } else {
            t.block(&title)
        })
        .render(area, buf);
    }
}
