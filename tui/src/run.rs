//! The terminal loop: keys, bus events and a redraw tick in one `select!`.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use crossterm::event::{Event, EventStream};
use futures::StreamExt;
use ratatui::DefaultTerminal;
use tokio::sync::mpsc;
use twin::bus::Keys;

use crate::app::{App, BusEvent};
use crate::bus::Bus;
use crate::ui;

/// How the dashboard looks and behaves.
#[derive(Debug, Clone)]
pub struct Options {
    /// Draw with ASCII only (no Braille or box drawing).
    pub ascii: bool,
    /// Highest redraw rate, frames per second. Default 20.
    pub fps: f64,
    /// Width of the pixel error window, s. Default 5.
    pub window_s: f64,
    /// The Zenoh role shown in the status line.
    pub role: String,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            ascii: false,
            fps: 20.0,
            window_s: 5.0,
            role: "peer".into(),
        }
    }
}

/// Whether colours are wanted (<https://no-color.org>).
#[must_use]
pub fn color_wanted() -> bool {
    std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty())
}

/// Runs the dashboard on `session` until the user quits; the terminal is
/// restored on every way out (quit, error, panic).
pub async fn run(session: zenoh::Session, keys: Keys, options: Options) -> Result<()> {
    if !std::io::stdout().is_terminal() || !std::io::stdin().is_terminal() {
        bail!("the dashboard needs a terminal (for the twin alone, run `laser twin`)");
    }
    if !(options.fps.is_finite() && options.fps > 0.0 && options.fps <= 240.0) {
        bail!("--fps {}: must be above 0 and at most 240", options.fps);
    }
    let (tx, rx) = mpsc::channel(8192);
    let bus = Bus::start(session, keys.clone(), tx).await?;
    let mut app = App::new(keys.unit(), options.window_s);
    app.ascii = options.ascii;
    app.color = color_wanted();
    app.zenoh.0.clone_from(&options.role);
    app.refresh_previews();
    let mut terminal = ratatui::try_init().context("cannot set up the terminal")?;
    let result = event_loop(&mut terminal, &mut app, &bus, rx, &options).await;
    ratatui::try_restore().context("cannot restore the terminal")?;
    result
}

async fn event_loop(
    terminal: &mut DefaultTerminal,
    app: &mut App,
    bus: &Bus,
    mut rx: mpsc::Receiver<BusEvent>,
    options: &Options,
) -> Result<()> {
    let mut keys = EventStream::new();
    let mut frame = tokio::time::interval(Duration::from_secs_f64(1.0 / options.fps));
    frame.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut slow = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            _ = frame.tick() => {
                if app.dirty {
                    terminal.draw(|f| ui::draw(f, app)).context("cannot draw")?;
                    app.dirty = false;
                }
            }
            _ = slow.tick() => {
                let peers = bus.peers().await;
                if app.zenoh.1 != peers {
                    app.zenoh.1 = peers;
                    app.dirty = true;
                }
            }
            event = rx.recv() => {
                let Some(event) = event else { break };
                let back = matches!(&event, BusEvent::Token(k, true) if k.ends_with("/alive/twin"));
                app.on_bus(event, Instant::now());
                // Take everything waiting before the next draw.
                while let Ok(e) = rx.try_recv() {
                    app.on_bus(e, Instant::now());
                }
                if back {
                    bus.refresh();
                }
            }
            key = keys.next() => match key {
                Some(Ok(Event::Key(k))) => {
                    if let Some(action) = app.handle_key(k) {
                        bus.send(action);
                    }
                }
                Some(Ok(Event::Resize(..))) => app.dirty = true,
                Some(Ok(_)) => {}
                Some(Err(e)) => return Err(e).context("cannot read the terminal"),
                None => break,
            },
        }
        if app.quit {
            break;
        }
    }
    Ok(())
}
