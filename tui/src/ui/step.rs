//! The predicted closed-loop step response of the edited gains, over the
//! live one.

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::Widget;
use twin::Preview;

use super::plot::{Plot, Rule, Series};
use super::{Theme, num};
use crate::app::App;

/// The step panel.
pub struct StepPanel<'a>(pub &'a App);

impl Widget for &StepPanel<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let t = Theme::of(app);
        let axis = app.editor.axis;
        let block = t.block(&format!("step response: {axis}"));
        let inner = block.inner(area);
        block.render(area, buf);
        if inner.height < 3 || inner.width < 10 {
            return;
        }
        let [legend_area, body, ticks] = Layout::vertical([
            Constraint::Length(1),
            Constraint::Min(0),
            Constraint::Length(1),
        ])
        .areas(inner);
        let preview = match &app.previews[axis as usize] {
            Some(Ok(p)) => p,
            Some(Err(why)) => {
                Line::from(Span::styled(format!("cannot analyse: {why}"), t.bad()))
                    .render(legend_area, buf);
                return;
            }
            None => return,
        };
        if !preview.stable {
            Line::from(Span::styled("unstable: no step response", t.bad()))
                .render(legend_area, buf);
            return;
        }
        legend(preview, t).render(legend_area, buf);
        let live = app.live_gains(axis);
        let live_preview: Option<Preview> = (preview.gains != live)
            .then(|| twin::preview(&app.config().axis(axis).plant, &live, app.delay_ms(), 120).ok())
            .flatten()
            .filter(|p| p.stable);
        let horizon = preview.step_curve.last().map_or(0.5, |p| p.0);
        let plot = curves(preview, live_preview.as_ref(), horizon, t);
        (&plot).render(body, buf);
        buf.set_string(ticks.x, ticks.y, "0", t.dim());
        let end = format!("{:.0} ms", horizon * 1e3);
        let x = ticks.x + ticks.width.saturating_sub(end.len() as u16);
        buf.set_string(x, ticks.y, end, t.dim());
    }
}

/// Rise time, settling time and overshoot of the edited gains.
fn legend(preview: &Preview, t: Theme) -> Line<'static> {
    let step = preview.step.as_ref();
    Line::from(vec![
        Span::styled("edit ", t.pending()),
        Span::raw(format!(
            "rise {}  settle {}  OS {}",
            num(step.and_then(|s| s.rise_time_s).map(|s| s * 1e3), 1, "ms"),
            num(
                step.and_then(|s| s.settling_time_s).map(|s| s * 1e3),
                0,
                "ms"
            ),
            num(step.map(|s| s.overshoot_pct), 1, "%"),
        )),
    ])
}

/// The edited step response over the live one (when they differ) up to
/// `horizon` s, with the target at 1.
fn curves<'a>(
    preview: &'a Preview,
    live_preview: Option<&'a Preview>,
    horizon: f64,
    t: Theme,
) -> Plot<'a> {
    let peak = preview
        .step_curve
        .iter()
        .chain(live_preview.iter().flat_map(|p| p.step_curve.iter()))
        .map(|p| p.1)
        .fold(1.0, f64::max);
    let mut series = Vec::new();
    if let Some(lp) = live_preview {
        series.push(Series {
            points: &lp.step_curve,
            style: t.dim(),
            ascii: '.',
        });
    }
    series.push(Series {
        points: &preview.step_curve,
        style: t.pending(),
        ascii: '*',
    });
    Plot {
        series,
        rules: vec![Rule {
            vertical: false,
            at: 1.0,
            style: t.dim(),
        }],
        x: (0.0, horizon),
        y: (0.0, peak * 1.05),
        log_x: false,
        ascii: t.ascii,
    }
}
