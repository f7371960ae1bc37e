//! The dashboard's figures for `laser bench`: render time of a full frame
//! and the bytes it writes to the terminal per second.

use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use crate::{App, BusEvent, fixture};
use anyhow::Result;
use laser_bus::{Mode, StateMsg};
use ratatui::backend::{CrosstermBackend, TestBackend};
use ratatui::layout::Rect;
use ratatui::{Terminal, TerminalOptions, Viewport};
use twin::Axis;
use twin::sim::Sim;

use twin::bench::{Figure, time_it};

/// A writer that only counts.
#[derive(Default, Clone)]
struct Count(Arc<AtomicUsize>);

impl Write for Count {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.fetch_add(buf.len(), Ordering::Relaxed);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Bytes per second the dashboard writes at 120x40 while a twin publishes
/// 200 states a second and the screen redraws at 20 fps, over 10 s after
/// the first second; `step_every_s` moves the aim point back and forth.
fn terminal_rate(step_every_s: Option<f64>) -> Result<f64> {
    let config = fixture::paper();
    let mut sim = Sim::new(&config)?;
    let start = Instant::now();
    let mut app = fixture::app(start);
    app.history.clear();
    app.color = true;
    let area = Rect::new(0, 0, 120, 40);
    let count = Count::default();
    let mut terminal = Terminal::with_options(
        CrosstermBackend::new(count.clone()),
        TerminalOptions {
            viewport: Viewport::Fixed(area),
        },
    )?;
    let center = config.screen.center_cm();
    let mut counted_from = None;
    for k in 0..2200u64 {
        sim.run(50);
        let s = sim.state();
        if let Some(every) = step_every_s {
            let period = (every * 200.0) as u64;
            if k.is_multiple_of(period) {
                let side = if (k / period).is_multiple_of(2) {
                    1.0
                } else {
                    -1.0
                };
                sim.set_aim(Axis::Yaw, center + side)?;
            }
        }
        let msg = StateMsg::new(k, Mode::Running, &s);
        app.on_bus(
            BusEvent::State(Box::new(msg)),
            start + Duration::from_secs_f64(s.t_s),
        );
        if k.is_multiple_of(10) {
            terminal.draw(|f| crate::ui::draw(f, &app))?;
        }
        if k == 200 {
            counted_from = Some(count.0.load(Ordering::Relaxed));
        }
    }
    let total = count.0.load(Ordering::Relaxed);
    let bytes = total - counted_from.unwrap_or(0);
    Ok(bytes as f64 / 10.0 / 1000.0)
}

/// Bytes per second the camera view writes at `w`x`h` and 20 fps while
/// `hz` previews come a second, over all of `previews` after the first
/// second.
fn camera_rate(
    previews: &[laser_bus::hw::HwCameraPreview],
    hz: f64,
    w: u16,
    h: u16,
) -> Result<f64> {
    let start = Instant::now();
    let mut app = fixture::app(start);
    app.color = true;
    app.view = crate::app::View::Camera;
    let count = Count::default();
    let mut terminal = Terminal::with_options(
        CrosstermBackend::new(count.clone()),
        TerminalOptions {
            viewport: Viewport::Fixed(Rect::new(0, 0, w, h)),
        },
    )?;
    let frames_per_preview = (20.0 / hz).round().max(1.0) as usize;
    let mut counted_from = None;
    for (i, p) in previews.iter().enumerate() {
        let picture = crate::app::Picture::new(p.clone())
            .map_err(|e| anyhow::anyhow!("a bench preview: {e}"))?;
        app.on_bus(BusEvent::Preview(Box::new(picture)), start);
        for _ in 0..frames_per_preview {
            terminal.draw(|f| crate::ui::draw(f, &app))?;
        }
        if i as f64 + 1.0 >= hz && counted_from.is_none() {
            counted_from = Some((i, count.0.load(Ordering::Relaxed)));
        }
    }
    let Some((first, from)) = counted_from.filter(|(i, _)| i + 1 < previews.len()) else {
        anyhow::bail!("the camera view's bench needs more than a second of previews");
    };
    let seconds = (previews.len() - 1 - first) as f64 / hz;
    Ok((count.0.load(Ordering::Relaxed) - from) as f64 / seconds / 1000.0)
}

/// The camera view's figures: the bytes it writes a second at 80x24 and
/// 120x40 while 5 previews come a second, as `laser camera --preview`
/// sends them (an SSH session's budget is 100 KB/s).
///
/// # Errors
/// Fewer than a second and a preview, or a preview that cannot be read.
pub fn camera_figures(previews: &[laser_bus::hw::HwCameraPreview]) -> Result<Vec<Figure>> {
    let mut out = Vec::new();
    for (name, w, h) in [
        (
            "dashboard: terminal output of the camera view at 80x24, 5 previews/s",
            80,
            24,
        ),
        (
            "dashboard: terminal output of the camera view at 120x40, 5 previews/s",
            120,
            40,
        ),
    ] {
        let rate = camera_rate(previews, 5.0, w, h)?;
        out.push(Figure::at_most(name, rate, "KB/s", 100.0));
    }
    Ok(out)
}

/// The figures.
pub fn figures(rounds: usize) -> Result<Vec<Figure>> {
    let mut out = Vec::new();
    let start = Instant::now();
    let mut app: App = fixture::app(start);
    let mut terminal = Terminal::new(TestBackend::new(200, 60))?;
    let states = fixture::states(&fixture::paper(), 4.0);
    let mut k = 0;
    let timed = time_it(rounds, || {
        // A new state each frame, so that the plots move.
        let s = states[k % states.len()];
        k += 1;
        app.on_bus(BusEvent::State(Box::new(s)), start);
        let _ = terminal.draw(|f| crate::ui::draw(f, &app));
    });
    out.push(Figure::us(
        "dashboard: render a full frame at 200x60",
        timed,
        2000.0,
    ));
    for (name, every) in [
        ("dashboard: terminal output at 120x40, twin at rest", None),
        (
            "dashboard: terminal output at 120x40, a step every 2 s",
            Some(2.0),
        ),
    ] {
        let rate = terminal_rate(every)?;
        out.push(Figure::at_most(name, rate, "KB/s", 30.0));
    }
    Ok(out)
}
