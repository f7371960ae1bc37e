//! The Bode plot of the edited loop: magnitude and phase against a
//! log-frequency axis, crossovers marked.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::Widget;
use twin::Preview;

use super::Theme;
use super::margins::{gm, pm};
use super::plot::{Plot, Rule, Series};
use crate::app::{App, MeasuredLoop};

/// The Bode panel.
pub struct BodePanel<'a>(pub &'a App);

const F_LO: f64 = 0.1;
const F_HI: f64 = 1000.0;

/// Width of the y labels left of the plots, cells.
const LABEL_W: u16 = 6;

/// Decade labels under a log axis of `width` cells.
fn decade_ticks(width: u16) -> String {
    let mut line = vec![b' '; usize::from(width)];
    for (f, label) in [
        (0.1, "0.1"),
        (1.0, "1"),
        (10.0, "10"),
        (100.0, "100"),
        (1000.0, "1k Hz"),
    ] {
        let u = (f64::log10(f) - F_LO.log10()) / (F_HI.log10() - F_LO.log10());
        let c = (u * f64::from(width.saturating_sub(1))).round() as usize;
        let start = c.min(usize::from(width).saturating_sub(label.len()));
        for (i, b) in label.bytes().enumerate() {
            if let Some(slot) = line.get_mut(start + i) {
                *slot = b;
            }
        }
    }
    String::from_utf8_lossy(&line).into_owned()
}

impl Widget for &BodePanel<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let t = Theme::of(app);
        let axis = app.editor.axis;
        let block = t.block(&format!("Bode: {axis} loop"));
        let inner = block.inner(area);
        block.render(area, buf);
        if inner.height < 6 || inner.width < 16 {
            return;
        }
        let Some(Ok(p)) = &app.previews[axis as usize] else {
            return;
        };
        let [legend_area, mag_area, phase_area, ticks] = Layout::vertical([
            Constraint::Length(1),
            Constraint::Fill(1),
            Constraint::Fill(1),
            Constraint::Length(1),
        ])
        .areas(inner);
        let measured = app.measured[axis as usize].as_ref();
        // Measured with other gains than the curves show: drawn dim.
        let stale = measured.is_some_and(|m| m.gains.is_some_and(|g| g != p.gains));
        legend(p, measured, stale, t).render(legend_area, buf);
        let rules = crossovers(p, t);
        let mark_style = if stale { t.dim() } else { t.bad() };
        magnitude(p, measured, mark_style, rules.clone(), t, mag_area, buf);
        phase(p, measured, mark_style, rules, t, phase_area, buf);
        let [_, ticks_plot] = split(ticks);
        buf.set_string(
            ticks_plot.x,
            ticks_plot.y,
            decade_ticks(ticks_plot.width),
            t.dim(),
        );
    }
}

/// Marks the measured points over a plot drawn in `area`.
fn mark(
    plot: &Plot,
    area: Rect,
    points: impl Iterator<Item = (f64, f64)>,
    style: ratatui::style::Style,
    t: Theme,
    buf: &mut Buffer,
) {
    for (f, v) in points {
        if let Some(cell) = plot.cell_of(area, f, v) {
            buf[cell]
                .set_symbol(if t.ascii { "o" } else { "●" })
                .set_style(style);
        }
    }
}

/// The margins above the plots, the phase margin with the delay, and a
/// measured loop's.
fn legend(p: &Preview, measured: Option<&MeasuredLoop>, stale: bool, t: Theme) -> Line<'static> {
    let mut spans = vec![Span::raw(format!(
        "GM {}  PM {}",
        gm(&p.margins),
        pm(&p.margins, t)
    ))];
    if let Some(m) = measured {
        spans.push(Span::styled(
            format!(
                "  {} {} measured{}: PM {} at {}",
                if t.ascii { "o" } else { "●" },
                m.source,
                if stale { " (other gains)" } else { "" },
                crate::ui::num(m.phase_margin_deg, 1, t.deg()),
                crate::ui::num(m.crossover_hz, 2, " Hz"),
            ),
            if stale { t.dim() } else { t.bad() },
        ));
    }
    spans.push(Span::styled("  dim: |S|", t.dim()));
    if p.delay_ms > 0.0 {
        spans.push(Span::styled(
            format!(
                "  with {:.1} ms: PM {}",
                p.delay_ms,
                pm(&p.margins_with_delay, t)
            ),
            t.dim(),
        ));
    }
    Line::from(spans)
}

/// Vertical lines at the gain and phase crossovers, on both plots.
fn crossovers(p: &Preview, t: Theme) -> Vec<Rule> {
    let mut rules = Vec::new();
    if let Some(f) = p.margins.gain_crossover_hz {
        rules.push(Rule {
            vertical: true,
            at: f,
            style: t.good(),
        });
    }
    if let Some(f) = p.margins.phase_crossover_hz {
        rules.push(Rule {
            vertical: true,
            at: f,
            style: t.bad(),
        });
    }
    rules
}

/// `|S| = 1/|1 + L e^{-sT}|` in dB at the points of the delayed loop: how
/// much of a disturbance at the output (base motion) is left.
fn sensitivity_db(p: &Preview) -> Vec<(f64, f64)> {
    p.bode_with_delay
        .iter()
        .map(|b| {
            // |1 + m e^{j phi}|^2 = 1 + 2 m cos phi + m^2.
            let m = 10f64.powf(b.magnitude_db / 20.0);
            let sq = 1.0 + 2.0 * m * b.phase_deg.to_radians().cos() + m * m;
            (b.freq_hz, -10.0 * sq.log10())
        })
        .filter(|q| q.1.is_finite())
        .collect()
}

/// The magnitude plot, dB, with its 0 dB line: the loop, and dimmer the
/// sensitivity `|S|` with the delay.
fn magnitude(
    p: &Preview,
    measured: Option<&MeasuredLoop>,
    mark_style: ratatui::style::Style,
    mut rules: Vec<Rule>,
    t: Theme,
    area: Rect,
    buf: &mut Buffer,
) {
    let mag: Vec<(f64, f64)> = p.bode.iter().map(|b| (b.freq_hz, b.magnitude_db)).collect();
    let s = sensitivity_db(p);
    let (y, [labels, plot_area]) = (y_range(&mag, 0.0), split(area));
    rules.push(Rule {
        vertical: false,
        at: 0.0,
        style: t.dim(),
    });
    let plot = Plot {
        series: vec![
            Series {
                points: &s,
                style: t.dim(),
                ascii: '.',
            },
            Series {
                points: &mag,
                style: t.yaw(),
                ascii: '*',
            },
        ],
        rules,
        x: (F_LO, F_HI),
        y,
        log_x: true,
        ascii: t.ascii,
    };
    (&plot).render(plot_area, buf);
    if let Some(m) = measured {
        mark(
            &plot,
            plot_area,
            m.points.iter().map(|q| (q.0, q.1)),
            mark_style,
            t,
            buf,
        );
    }
    y_labels(
        labels,
        &format!("{:.0}dB", y.1),
        &format!("{:.0}", y.0),
        t,
        buf,
    );
}

/// The phase plot, degrees, without and with the delay, with its -180°
/// line.
fn phase(
    p: &Preview,
    measured: Option<&MeasuredLoop>,
    mark_style: ratatui::style::Style,
    mut rules: Vec<Rule>,
    t: Theme,
    area: Rect,
    buf: &mut Buffer,
) {
    let phase: Vec<(f64, f64)> = p.bode.iter().map(|b| (b.freq_hz, b.phase_deg)).collect();
    let phase_d: Vec<(f64, f64)> = p
        .bode_with_delay
        .iter()
        .map(|b| (b.freq_hz, b.phase_deg))
        .collect();
    let (y, [labels, plot_area]) = (y_range(&phase, -180.0), split(area));
    let y = (y.0.min(y_range(&phase_d, -180.0).0.max(-720.0)), y.1);
    rules.push(Rule {
        vertical: false,
        at: -180.0,
        style: t.dim(),
    });
    let plot = Plot {
        series: vec![
            Series {
                points: &phase_d,
                style: t.dim(),
                ascii: '.',
            },
            Series {
                points: &phase,
                style: t.pitch(),
                ascii: '*',
            },
        ],
        rules,
        x: (F_LO, F_HI),
        y,
        log_x: true,
        ascii: t.ascii,
    };
    (&plot).render(plot_area, buf);
    if let Some(m) = measured {
        // The measured phase, moved by whole turns next to the model's
        // delayed one (phases unwrapped from different starts).
        let model = |f: f64| {
            phase_d
                .iter()
                .min_by(|a, b| (a.0 / f).ln().abs().total_cmp(&(b.0 / f).ln().abs()))
                .map_or(-180.0, |q| q.1)
        };
        let pts = m.points.iter().map(|q| {
            let near = model(q.0);
            (q.0, q.2 - 360.0 * ((q.2 - near) / 360.0).round())
        });
        mark(&plot, plot_area, pts, mark_style, t, buf);
    }
    y_labels(
        labels,
        &format!("{:.0}{}", y.1, t.deg()),
        &format!("{:.0}", y.0),
        t,
        buf,
    );
}

/// The y range of `pts` that also holds `must`, with a margin.
fn y_range(pts: &[(f64, f64)], must: f64) -> (f64, f64) {
    let lo = pts.iter().map(|q| q.1).fold(must, f64::min);
    let hi = pts.iter().map(|q| q.1).fold(must, f64::max);
    let pad = 0.05 * (hi - lo).max(1.0);
    (lo - pad, hi + pad)
}

/// A row split into the y labels' column and the plot.
fn split(r: Rect) -> [Rect; 2] {
    Layout::horizontal([Constraint::Length(LABEL_W), Constraint::Min(0)]).areas(r)
}

/// The top and bottom of a plot's y range, in its labels' column.
fn y_labels(area: Rect, top: &str, bottom: &str, t: Theme, buf: &mut Buffer) {
    buf.set_string(area.x, area.y, top, t.dim());
    buf.set_string(
        area.x,
        area.y + area.height.saturating_sub(1),
        bottom,
        t.dim(),
    );
}
