//! Margins and step metrics of both axes for the live gains, as the twin
//! analysed them, with and without the sensor delay, and the disk margin
//! with the delay in force (the gain and phase changes it survives
//! together). When the model says how well its plant is known, each
//! figure with the delay (and the step's) has its central interval over
//! the units that allows beside it (`33.9°@14.7Hz [28.8,38.3]`). With a
//! delay, the verdict with it comes first: the title says when the loop is unstable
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

/// ` [53.4,61.9]`: the central interval of `name` over the units the
/// model's uncertainty allows, in the cell's unit (`scale` times the
/// figure, `digits` decimals); empty without one.
fn interval(a: &Analysis, name: &str, scale: f64, digits: usize) -> String {
    let Some(i) = a.uncertainty.as_ref().and_then(|u| u.intervals.get(name)) else {
        return String::new();
    };
    match (i.lo, i.hi) {
        (Some(lo), Some(hi)) => format!(" [{:.digits$},{:.digits$}]", lo * scale, hi * scale),
        _ => String::new(),
    }
}

/// The cells of one axis, at most `width` characters each where it can:
/// with the intervals over the units, the crossovers' frequencies are
/// left out first, then the intervals' decimals, then the intervals.
fn column(a: Option<&Analysis>, t: Theme, width: usize) -> [String; 9] {
    let Some(a) = a else {
        return std::array::from_fn(|_| "-".to_owned());
    };
    let mut cells = nominal_column(a, t);
    let Some(u) = &a.uncertainty else {
        return cells;
    };
    if u.p_unstable > 0.0 {
        cells[0].push_str(&format!(" ({:.1} % of units not)", u.p_unstable * 100.0));
    }
    let d = &a.closed_loop_with_delay;
    let step = a.closed_loop.step.as_ref();
    let plain = |v: Option<f64>, scale: f64, digits: usize, unit: &str| {
        v.map_or("-".to_owned(), |v| format!("{:.digits$}{unit}", v * scale))
    };
    let deg = t.deg();
    // Each row: the nominal cell, the same without its crossover, and the
    // figure's interval's name, scale and decimals.
    let rows: [(usize, String, &str, f64, usize); 6] = [
        (
            3,
            plain(step.and_then(|s| s.rise_time_s), 1e3, 1, " ms"),
            "rise_time_s",
            1e3,
            1,
        ),
        (
            4,
            plain(step.and_then(|s| s.settling_time_s), 1e3, 0, " ms"),
            "settling_time_s",
            1e3,
            0,
        ),
        (
            5,
            plain(step.map(|s| s.overshoot_pct), 1.0, 1, " %"),
            "overshoot_pct",
            1.0,
            1,
        ),
        (
            6,
            plain(d.margins.gain_margin_db, 1.0, 1, "dB"),
            "gain_margin_db",
            1.0,
            1,
        ),
        (
            7,
            plain(d.margins.phase_margin_deg, 1.0, 1, deg),
            "phase_margin_deg",
            1.0,
            1,
        ),
        (
            8,
            d.disk_margin
                .as_ref()
                .filter(|m| m.alpha > 0.0)
                .map_or(cells[8].clone(), |m| format!("{:.2}", m.alpha)),
            "disk_alpha",
            1.0,
            2,
        ),
    ];
    for (i, short, name, scale, digits) in rows {
        let full = if i == 8 {
            // Alpha's interval in place of its gain (alpha says it too).
            match d.disk_margin.as_ref().filter(|m| m.alpha > 0.0) {
                Some(m) => format!(
                    "{short}{} {:.0}{deg}",
                    interval(a, name, scale, digits),
                    m.phase_margin_deg
                ),
                None => cells[8].clone(),
            }
        } else {
            format!("{}{}", cells[i], interval(a, name, scale, digits))
        };
        let candidates = [
            full,
            format!("{short}{}", interval(a, name, scale, digits)),
            format!(
                "{short}{}",
                interval(a, name, scale, digits.saturating_sub(1))
            ),
            short,
        ];
        let last = candidates[3].clone();
        cells[i] = candidates
            .into_iter()
            .find(|c| c.chars().count() <= width)
            .unwrap_or(last);
    }
    cells
}

/// The nominal unit's cells.
fn nominal_column(a: &Analysis, t: Theme) -> [String; 9] {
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
        // Two columns beside the labels (9) and their spacing.
        let width = usize::from(area.width.saturating_sub(2 + 9 + 2) / 2);
        let yaw = column(app.analyses[0].as_ref(), t, width);
        let pitch = column(app.analyses[1].as_ref(), t, width);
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
