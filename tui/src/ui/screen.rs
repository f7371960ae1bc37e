//! The screen: the 30.3 cm square with the aim point, the laser dot and
//! its trail.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::Widget;

use super::Theme;
use super::plot::{Plot, Series};
use crate::app::App;

/// The screen panel.
pub struct ScreenPanel<'a>(pub &'a App);

impl Widget for &ScreenPanel<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let t = Theme::of(app);
        let size = app.config().screen.size_cm;
        let title = match (&app.real_dot, app.residual.as_ref()) {
            (Some(_), Some(r)) => format!(
                "screen  {} real  res x{} y{} px",
                if t.ascii { "R" } else { "◆" },
                super::num(r.yaw.px_residual, 1, ""),
                super::num(r.pitch.px_residual, 1, "")
            ),
            (Some(_), None) => format!("screen  {} real", if t.ascii { "R" } else { "◆" }),
            _ => "screen".to_owned(),
        };
        let block = t.block(&title);
        let inner = block.inner(area);
        block.render(area, buf);
        if inner.width < 2 || inner.height < 2 {
            return;
        }
        let trail: Vec<(f64, f64)> = app.history.trail().collect();
        let plot = Plot {
            series: vec![Series {
                points: &trail,
                style: t.dim(),
                ascii: '.',
            }],
            rules: vec![],
            x: (0.0, size),
            y: (0.0, size),
            log_x: false,
            ascii: t.ascii,
        };
        (&plot).render(inner, buf);
        let cell = |x_cm: f64, y_cm: f64| -> Option<(u16, u16)> {
            if !(0.0..=size).contains(&x_cm) || !(0.0..=size).contains(&y_cm) {
                return None;
            }
            let c = ((x_cm / size) * f64::from(inner.width - 1)).round() as u16;
            let r = ((1.0 - y_cm / size) * f64::from(inner.height - 1)).round() as u16;
            Some((inner.x + c, inner.y + r))
        };
        let aim = app.aim();
        if let Some(p) = cell(aim.x_cm, aim.y_cm) {
            buf[p].set_char('+').set_style(t.pending());
        }
        if let Some((x, y)) = app.real_dot
            && let Some(p) = cell(x, y)
        {
            buf[p]
                .set_char(if t.ascii { 'R' } else { '◆' })
                .set_style(t.good());
        }
        if let Some(s) = &app.state
            && let (Some(x), Some(y)) = (s.yaw.dot_cm, s.pitch.dot_cm)
            && let Some(p) = cell(x, y)
        {
            buf[p]
                .set_char(if t.ascii { 'O' } else { '●' })
                .set_style(t.bad());
        }
        if let Some(s) = &app.state
            && !(s.yaw.on_screen && s.pitch.on_screen)
        {
            let msg = "dot off screen";
            let x = inner.x + inner.width.saturating_sub(msg.len() as u16) / 2;
            buf.set_string(x, inner.y, msg, t.bad());
        }
    }
}
