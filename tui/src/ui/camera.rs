//! The camera view: the newest preview of what the camera sees, in grey
//! half-blocks (two picture rows a cell), with the calibrated screen's
//! outline and the dot the tracker took over it, and beside it the blob's
//! figures and the camera's status. Without colours, grey levels are
//! shade characters.

use std::time::Instant;

use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Style};
use ratatui::text::Line;
use ratatui::widgets::{Paragraph, Widget, Wrap};

use super::{Theme, num};
use crate::app::{App, Picture};

/// The camera panel.
pub struct CameraPanel<'a>(pub &'a App);

/// Width of the figures' column, characters.
const FIGURES: u16 = 30;

/// A preview older than this is said to be stale, s.
const STALE_S: f64 = 2.0;

/// Grey levels as characters, darkest first (no colours).
const ASCII_RAMP: &[char] = &[' ', '.', ':', '-', '=', '+', '*', '#', '%', '@'];
const SHADE_RAMP: &[char] = &[' ', '░', '▒', '▓', '█'];

impl Widget for &CameraPanel<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let t = Theme::of(app);
        let title = match &app.picture {
            Some((p, _)) => format!(
                "camera  frame {}  {}",
                p.preview.frame,
                num(Some(p.preview.t_s), 2, " s")
            ),
            None => "camera".to_owned(),
        };
        let block = t.block(&title);
        let inner = block.inner(area);
        block.render(area, buf);
        if inner.width < 4 || inner.height < 2 {
            return;
        }
        let (picture, figures) = if inner.width >= FIGURES * 2 {
            let [p, f] =
                Layout::horizontal([Constraint::Min(0), Constraint::Length(FIGURES)]).areas(inner);
            (p, f)
        } else {
            let [p, f] = Layout::vertical([Constraint::Min(0), Constraint::Length(4)]).areas(inner);
            (p, f)
        };
        match &app.picture {
            Some((p, _)) => draw_picture(p, picture, buf, t),
            None => Paragraph::new(vec![
                Line::from("No picture from the camera."),
                Line::from(""),
                Line::from("laser camera --preview sends one to"),
                Line::from("whoever watches this view."),
            ])
            .style(t.dim())
            .wrap(Wrap { trim: true })
            .render(picture, buf),
        }
        Paragraph::new(lines(app, t))
            .wrap(Wrap { trim: true })
            .render(figures, buf);
    }
}

/// The figures beside the picture.
fn lines(app: &App, t: Theme) -> Vec<Line<'static>> {
    let mut out = Vec::new();
    if let Some((p, at)) = &app.picture {
        let q = &p.preview;
        if q.found {
            out.push(Line::styled(
                format!("dot x {} y {} px", num(q.x_px, 1, ""), num(q.y_px, 1, "")),
                t.good(),
            ));
        } else {
            out.push(Line::styled(
                format!("no dot: {}", q.reason.as_deref().unwrap_or("?")),
                t.bad(),
            ));
        }
        if let Some(b) = &q.blob {
            out.push(Line::from(format!(
                "blob {} px, peak {:.0} DN",
                b.area_px, b.peak_dn
            )));
            out.push(Line::from(format!(
                "elong {:.2}, red {:.0} %",
                b.elongation,
                b.red_share * 100.0
            )));
        }
        let age = Instant::now().saturating_duration_since(*at).as_secs_f64();
        let stale = if age > STALE_S {
            format!(", {age:.0} s old")
        } else {
            String::new()
        };
        out.push(Line::styled(
            format!(
                "{}x{} of {:.0}x{:.0} px{stale}",
                q.width,
                q.height,
                f64::from(q.width) * q.scale,
                f64::from(q.height) * q.scale
            ),
            if stale.is_empty() { t.dim() } else { t.bad() },
        ));
    }
    if let Some(s) = &app.camera_status {
        out.push(Line::from(""));
        out.push(Line::from(format!(
            "{} frames, {} with the dot",
            s.frames, s.found
        )));
        if !s.missed.is_empty() {
            let missed: Vec<String> = s.missed.iter().map(|(r, n)| format!("{r} {n}")).collect();
            out.push(Line::styled(
                format!("without: {}", missed.join(", ")),
                t.pending(),
            ));
        }
        if let Some(l) = &s.latency_ms {
            out.push(Line::from(format!(
                "latency {:.1} ms, p99 {:.1}",
                l.p50, l.p99
            )));
        }
        if let Some(p) = &s.processing_ms {
            out.push(Line::from(format!(
                "tracking {:.1} ms, p99 {:.1}",
                p.p50, p.p99
            )));
        }
        out.push(Line::styled(s.source.clone(), t.dim()));
    }
    out
}

/// The grey level of the picture over picture px [x0, x1) x [y0, y1).
fn mean(p: &Picture, x0: f64, x1: f64, y0: f64, y1: f64) -> Option<u8> {
    let (w, h) = (p.preview.width as usize, p.preview.height as usize);
    let a = (x0.floor().max(0.0) as usize).min(w);
    let b = (x1.ceil() as usize).clamp(a + 1, w.max(a + 1));
    let c = (y0.floor().max(0.0) as usize).min(h);
    let d = (y1.ceil() as usize).clamp(c + 1, h.max(c + 1));
    let (mut sum, mut n) = (0u32, 0u32);
    for y in c..d {
        for x in a..b {
            if let Some(v) = p.at(x, y) {
                sum += u32::from(v);
                n += 1;
            }
        }
    }
    (n > 0).then(|| ((sum + n / 2) / n) as u8)
}

/// The xterm grey ramp (24 levels) nearest to `v`.
fn grey(v: u8) -> Color {
    Color::Indexed(232 + (u16::from(v) * 23 / 255) as u8)
}

fn draw_picture(p: &Picture, area: Rect, buf: &mut Buffer, t: Theme) {
    let (w, h) = (f64::from(p.preview.width), f64::from(p.preview.height));
    if w < 1.0 || h < 1.0 || area.width == 0 || area.height == 0 {
        return;
    }
    // Cells are about twice as tall as wide: two picture rows a cell.
    let k = (f64::from(area.width) / w).min(f64::from(area.height) * 2.0 / h);
    let cols = ((w * k).floor() as u16).min(area.width);
    let rows = (((h * k) / 2.0).floor() as u16).min(area.height);
    let shades = t.color && !t.ascii;
    for r in 0..rows {
        for c in 0..cols {
            let (x0, x1) = (f64::from(c) / k, f64::from(c + 1) / k);
            let y = f64::from(r) * 2.0;
            let top = mean(p, x0, x1, y / k, (y + 1.0) / k).unwrap_or(0);
            let bottom = mean(p, x0, x1, (y + 1.0) / k, (y + 2.0) / k).unwrap_or(0);
            let cell = &mut buf[(area.x + c, area.y + r)];
            if shades {
                cell.set_char('▀')
                    .set_style(Style::new().fg(grey(top)).bg(grey(bottom)));
            } else {
                let ramp = if t.ascii { ASCII_RAMP } else { SHADE_RAMP };
                let v = (usize::from(top) + usize::from(bottom)) / 2;
                cell.set_char(ramp[v * ramp.len() / 256]);
            }
        }
    }
    // Picture px to the cell it falls in.
    let cell = |x: f64, y: f64| -> Option<(u16, u16)> {
        let (c, r) = ((x + 0.5) * k, (y + 0.5) * k / 2.0);
        (c >= 0.0 && r >= 0.0 && c < f64::from(cols) && r < f64::from(rows))
            .then(|| (area.x + c as u16, area.y + r as u16))
    };
    let outline = t.pending();
    for pair in p.preview.screen.windows(2) {
        let ([x0, y0], [x1, y1]) = (pair[0], pair[1]);
        let steps = (((x1 - x0).abs().max((y1 - y0).abs()) * k).ceil() as usize).clamp(1, 4096);
        for i in 0..=steps {
            let f = i as f64 / steps as f64;
            if let Some(at) = cell(x0 + (x1 - x0) * f, y0 + (y1 - y0) * f) {
                let c = &mut buf[at];
                c.set_char(if t.ascii { '.' } else { '·' });
                c.set_style(if shades { outline.bg(c.bg) } else { outline });
            }
        }
    }
    if let Some([x, y]) = p.preview.dot
        && let Some(at) = cell(x, y)
    {
        let (mark, style) = match (p.preview.found, t.ascii) {
            (true, false) => ('◉', t.bad()),
            (true, true) => ('X', t.bad()),
            (false, _) => ('?', t.pending()),
        };
        buf[at].set_char(mark).set_style(style);
    }
}
