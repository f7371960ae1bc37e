//! Pixel error of yaw (x) and pitch (y) over a sliding window.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::Widget;

use super::plot::{Plot, Rule, Series};
use super::{Theme, num};
use crate::app::App;
use crate::history::ErrorSample;

/// The error panel.
pub struct ErrorPanel<'a>(pub &'a App);

impl Widget for &ErrorPanel<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let t = Theme::of(app);
        let scale = if app.in_px {
            1.0 / app.config().screen.cm_per_px()
        } else {
            1.0
        };
        let unit = if app.in_px { "px" } else { "cm" };
        let window = app.history.window_s();
        let mut title = format!("pixel error ({unit}), last {window:.0} s");
        // On a moving base: the profile and each axis's jitter over the
        // last second.
        if app.state.is_some_and(|s| s.base.is_some()) {
            let [x, y] = app
                .history
                .rms_cm(1.0)
                .map(|v| num(v.map(|v| v * scale), 2, ""));
            title = format!(
                "base {}: jitter RMS x {x} y {y} {unit}",
                app.config().base.profile
            );
        }
        // Zenoh's miss detection: states the twin sent that never came.
        if app.missed_states > 0 {
            title.push_str(&format!(", {} missed", app.missed_states));
        }
        let block = t.block(&title);
        let inner = block.inner(area);
        block.render(area, buf);
        if inner.height < 3 || inner.width < 12 {
            return;
        }
        let [legend_area, body] =
            Layout::vertical([Constraint::Length(1), Constraint::Min(0)]).areas(inner);
        legend(app, t, scale).render(legend_area, buf);

        let series = [0, 1].map(|i| trace(app.history.errors(), i, scale));
        let real = [0, 1].map(|i| trace(app.history.real(), i, scale));
        let peak = series
            .iter()
            .chain(real.iter())
            .flatten()
            .map(|p| p.1.abs())
            .fold(0.0, f64::max);
        let floor = if app.in_px { 1.0 } else { 0.05 };
        let y_max = (peak * 1.1).max(floor);
        let t1 = app.history.latest_t_s().unwrap_or(window);
        let plot_area = y_axis(y_max, body, t, buf);
        let plot = Plot {
            series: vec![
                Series {
                    points: &real[0],
                    style: t.dim(),
                    ascii: '+',
                },
                Series {
                    points: &real[1],
                    style: t.dim(),
                    ascii: '+',
                },
                Series {
                    points: &series[0],
                    style: t.yaw(),
                    ascii: 'x',
                },
                Series {
                    points: &series[1],
                    style: t.pitch(),
                    ascii: 'y',
                },
            ],
            rules: vec![Rule {
                vertical: false,
                at: 0.0,
                style: t.dim(),
            }],
            x: (t1 - window, t1),
            y: (-y_max, y_max),
            log_x: false,
            ascii: t.ascii,
        };
        (&plot).render(plot_area, buf);
    }
}

/// The newest error of each axis, and a note when the real gimbal's is
/// drawn too.
fn legend(app: &App, t: Theme, scale: f64) -> Line<'static> {
    let now = app.state.as_ref();
    let digits = if app.in_px { 2 } else { 4 };
    let mut spans = vec![
        Span::styled("x (yaw) ", t.yaw()),
        Span::raw(num(
            now.and_then(|s| s.yaw.error_cm).map(|e| e * scale),
            digits,
            "",
        )),
        Span::raw("   "),
        Span::styled("y (pitch) ", t.pitch()),
        Span::raw(num(
            now.and_then(|s| s.pitch.error_cm).map(|e| e * scale),
            digits,
            "",
        )),
    ];
    if app.history.real().next().is_some() {
        spans.push(Span::styled("   real: dim", t.dim()));
    }
    Line::from(spans)
}

/// The error of axis `i` (0 yaw, 1 pitch) over time, times `scale`.
fn trace<'a>(
    samples: impl Iterator<Item = &'a ErrorSample>,
    i: usize,
    scale: f64,
) -> Vec<(f64, f64)> {
    samples
        .filter_map(|e| Some((e.t_s, e.error_cm[i]? * scale)))
        .collect()
}

/// Labels `+y_max`, 0 and `-y_max` left of the plot; returns the plot's
/// area.
fn y_axis(y_max: f64, body: Rect, t: Theme, buf: &mut Buffer) -> Rect {
    let labels = [
        format!("{y_max:+.3}"),
        "0".to_owned(),
        format!("{:+.3}", -y_max),
    ];
    let label_w = labels.iter().map(String::len).max().unwrap_or(1) as u16 + 1;
    let [axis, plot_area] =
        Layout::horizontal([Constraint::Length(label_w), Constraint::Min(0)]).areas(body);
    if body.height >= 3 {
        let mid = axis.y + axis.height / 2;
        buf.set_string(axis.x, axis.y, &labels[0], t.dim());
        buf.set_string(axis.x, mid, &labels[1], t.dim());
        buf.set_string(axis.x, axis.y + axis.height - 1, &labels[2], t.dim());
    }
    plot_area
}
