//! The status line: twin alive, unit, mode, sim time and real-time factor,
//! the newest warning of the log, Zenoh role and peers, the gain lock's
//! holder, hardware, recording.

use laser_bus::Mode;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::Widget;

use super::Theme;
use crate::app::App;
use crate::editor::Note;

/// The status line.
pub struct StatusLine<'a>(pub &'a App);

impl Widget for &StatusLine<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let t = Theme::of(app);
        let sep = Span::styled(if t.ascii { " | " } else { " │ " }, t.dim());
        let mut spans = Vec::new();
        if let Some(r) = &app.replay {
            let state = if r.playing { "playing" } else { "paused" };
            spans.push(Span::styled(if t.ascii { "> " } else { "▶ " }, t.good()));
            spans.push(Span::raw(format!(
                "replay {} {:.1}/{:.1}s x{} {state}",
                r.name, r.position_s, r.duration_s, r.speed
            )));
        } else if app.twin_alive() {
            spans.push(Span::styled(if t.ascii { "* " } else { "● " }, t.good()));
            spans.push(Span::raw(format!("twin {}", app.unit)));
            let mode = match app.mode() {
                Some(Mode::Running) => "running",
                Some(Mode::Paused) => "PAUSED",
                None => "waiting",
            };
            spans.push(Span::raw(format!(" {mode}")));
            if let Some(s) = &app.state {
                spans.push(Span::raw(format!(" t={:.2}s", s.t_s)));
            }
            if let Some(r) = app.rtf {
                spans.push(Span::raw(format!(" x{r:.2}")));
            }
            if let Some(info) = &app.info {
                let m = &info.model;
                spans.push(Span::styled(format!(" model {}", m.name), t.dim()));
                if let Some(f) = &m.fitted {
                    // The fit figures, after `fit`.
                    let fit = f.split_once("; fit ").map_or(f.as_str(), |(_, fit)| fit);
                    spans.push(Span::styled(format!(" (fit {fit})"), t.dim()));
                }
            }
            if let Some(e) = app.exciting() {
                spans.push(Span::styled(
                    format!(" EXCITING {} until t={:.1}s", e.axis.name(), e.end_s),
                    t.bad(),
                ));
            }
        } else {
            spans.push(Span::styled(if t.ascii { "o " } else { "○ " }, t.bad()));
            spans.push(Span::styled(
                format!("no twin on laser/{}", app.unit),
                t.bad(),
            ));
        }
        spans.push(sep.clone());
        push_logged(app, t, &mut spans, area.width, &sep);
        if app.replay.is_some() {
            spans.push(Span::styled("from a recording", t.dim()));
            spans.push(sep);
            push_note(app, t, &mut spans);
            Line::from(spans).render(area, buf);
            return;
        }
        // The gain lock when someone holds it (a free lock takes no room;
        // since when is in the change log, `w`).
        if let Some(holder) = app.lock.as_ref().and_then(|l| l.holder.as_ref()) {
            if app.holds_lock() {
                spans.push(Span::styled("lock: you", t.good()));
            } else {
                spans.push(Span::styled(format!("lock: {}", holder.name), t.bad()));
            }
            spans.push(sep.clone());
        }
        let (role, peers) = &app.zenoh;
        let role = if role.is_empty() { "zenoh" } else { role };
        spans.push(Span::raw(format!(
            "{role} {peers} peer{}",
            if *peers == 1 { "" } else { "s" }
        )));
        spans.push(sep.clone());
        spans.push(if app.presence.bridge {
            Span::styled("hw live", t.good())
        } else {
            Span::styled("hw none", t.dim())
        });
        spans.push(sep.clone());
        spans.push(if app.recording {
            Span::styled("REC (R stops)", t.bad())
        } else if app.presence.recorder {
            Span::styled("REC", t.bad())
        } else {
            Span::styled("rec off", t.dim())
        });
        spans.push(sep);
        push_note(app, t, &mut spans);
        Line::from(spans).render(area, buf);
    }
}

/// The newest warning or error of the log, cut to what is left of the
/// line (what follows it shows if there is room).
fn push_logged(
    app: &App,
    t: Theme,
    spans: &mut Vec<Span<'static>>,
    width: u16,
    sep: &Span<'static>,
) {
    let Some(logged) = &app.logged else {
        return;
    };
    let (tag, style) = if logged.is_error() {
        ("error: ", t.bad())
    } else {
        ("warning: ", t.pending())
    };
    let used: usize = spans.iter().map(Span::width).sum();
    let left = usize::from(width).saturating_sub(used);
    let text = cut(&format!("{tag}{}", logged.event.text), left, t.ascii);
    spans.push(Span::styled(text, style));
    spans.push(sep.clone());
}

/// `text` in at most `width` columns, its end replaced by an ellipsis
/// when it is longer.
fn cut(text: &str, width: usize, ascii: bool) -> String {
    let columns = |s: &str| Span::raw(s).width();
    if columns(text) <= width {
        return text.to_owned();
    }
    let ellipsis = if ascii { "..." } else { "…" };
    let room = width.saturating_sub(columns(ellipsis));
    let mut out = String::new();
    let mut used = 0;
    for c in text.chars() {
        let mut b = [0; 4];
        let w = columns(c.encode_utf8(&mut b));
        if used + w > room {
            break;
        }
        used += w;
        out.push(c);
    }
    if width >= columns(ellipsis) {
        out.push_str(ellipsis);
    }
    out
}

fn push_note(app: &App, t: Theme, spans: &mut Vec<Span<'static>>) {
    match &app.status {
        Some(Note::Refused(why)) => spans.push(Span::styled(why.clone(), t.bad())),
        Some(Note::Info(what)) => spans.push(Span::raw(what.clone())),
        None => spans.push(Span::styled("? keys", t.dim())),
    }
}
