//! The Bode plot of the edited loop: magnitude and phase against a
//! log-frequency axis, crossovers marked.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::Widget;

use super::Theme;
use super::margins::{gm, pm};
use super::plot::{Plot, Rule, Series};
use crate::app::App;

/// The Bode panel.
pub struct BodePanel<'a>(pub &'a App);

const F_LO: f64 = 0.1;
const F_HI: f64 = 1000.0;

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
        let [legend, mag_area, phase_area, ticks] = Layout::vertical([
            Constraint::Length(1),
            Constraint::Fill(1),
            Constraint::Fill(1),
            Constraint::Length(1),
        ])
        .areas(inner);
        let mut spans = vec![Span::raw(format!(
            "GM {}  PM {}",
            gm(&p.margins),
            pm(&p.margins, t)
        ))];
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
        Line::from(spans).render(legend, buf);
        let mag: Vec<(f64, f64)> = p.bode.iter().map(|b| (b.freq_hz, b.magnitude_db)).collect();
        let phase: Vec<(f64, f64)> = p.bode.iter().map(|b| (b.freq_hz, b.phase_deg)).collect();
        let phase_d: Vec<(f64, f64)> = p
            .bode_with_delay
            .iter()
            .map(|b| (b.freq_hz, b.phase_deg))
            .collect();
        let range = |pts: &[(f64, f64)], must: f64| {
            let lo = pts.iter().map(|q| q.1).fold(must, f64::min);
            let hi = pts.iter().map(|q| q.1).fold(must, f64::max);
            let pad = 0.05 * (hi - lo).max(1.0);
            (lo - pad, hi + pad)
        };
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
        let label_w = 6;
        let split = |r: Rect| {
            Layout::horizontal([Constraint::Length(label_w), Constraint::Min(0)]).areas::<2>(r)
        };
        let (mag_y, [mag_lab, mag_plot]) = (range(&mag, 0.0), split(mag_area));
        let mut mag_rules = rules.clone();
        mag_rules.push(Rule {
            vertical: false,
            at: 0.0,
            style: t.dim(),
        });
        let plot = Plot {
            series: vec![Series {
                points: &mag,
                style: t.yaw(),
                ascii: '*',
            }],
            rules: mag_rules,
            x: (F_LO, F_HI),
            y: mag_y,
            log_x: true,
            ascii: t.ascii,
        };
        (&plot).render(mag_plot, buf);
        buf.set_string(mag_lab.x, mag_lab.y, format!("{:.0}dB", mag_y.1), t.dim());
        buf.set_string(
            mag_lab.x,
            mag_lab.y + mag_lab.height.saturating_sub(1),
            format!("{:.0}", mag_y.0),
            t.dim(),
        );

        let (ph_y, [ph_lab, ph_plot]) = (range(&phase, -180.0), split(phase_area));
        let ph_y = (ph_y.0.min(range(&phase_d, -180.0).0.max(-720.0)), ph_y.1);
        let mut ph_rules = rules;
        ph_rules.push(Rule {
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
            rules: ph_rules,
            x: (F_LO, F_HI),
            y: ph_y,
            log_x: true,
            ascii: t.ascii,
        };
        (&plot).render(ph_plot, buf);
        buf.set_string(
            ph_lab.x,
            ph_lab.y,
            format!("{:.0}{}", ph_y.1, t.deg()),
            t.dim(),
        );
        buf.set_string(
            ph_lab.x,
            ph_lab.y + ph_lab.height.saturating_sub(1),
            format!("{:.0}", ph_y.0),
            t.dim(),
        );
        let ticks_plot = split(ticks)[1];
        buf.set_string(
            ticks_plot.x,
            ticks_plot.y,
            decade_ticks(ticks_plot.width),
            t.dim(),
        );
    }
}
