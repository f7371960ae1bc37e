//! `laser tui --headless`: the dashboard with no terminal. It runs as
//! `laser tui` does (the same subscriptions, queues, redraws and
//! recovery when the twin or the router goes and comes), draws into a
//! screen in memory, and prints what it shows as a JSON line every
//! second on stdout: for soak tests, fault tests and monitoring.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::Result;
use crossterm::event::Event;
use futures::StreamExt;
use laser_bus::Keys;
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use serde::Serialize;

use crate::run::{Options, Screen};
pub use crate::shown::Shown;
use laser_kit::outln;

/// One line of the report.
#[derive(Serialize)]
struct Line<'a> {
    /// Wall time since the start, s.
    wall_s: f64,
    /// Frame ticks skipped so far: those the frame rate asked for since
    /// the first came, less those that came.
    ticks_skipped: u64,
    /// The last line, once the dashboard has stopped.
    last: bool,
    #[serde(flatten)]
    shown: &'a Shown,
}

fn lock(shown: &Mutex<Shown>) -> std::sync::MutexGuard<'_, Shown> {
    shown.lock().unwrap_or_else(PoisonError::into_inner)
}

fn say(shown: &Mutex<Shown>, started: Instant, fps: f64, last: bool) -> Result<()> {
    let s = lock(shown).clone();
    let asked = s
        .first_tick
        .map_or(0, |t| (t.elapsed().as_secs_f64() * fps).floor() as u64 + 1);
    let line = Line {
        wall_s: started.elapsed().as_secs_f64(),
        ticks_skipped: asked.saturating_sub(s.ticks),
        last,
        shown: &s,
    };
    outln!("{}", serde_json::to_string(&line)?)?;
    Ok(())
}

/// Runs the dashboard of `keys` on `session` with no terminal, on a
/// `cols` x `rows` screen in memory, until Ctrl-C or SIGTERM; a JSON
/// line a second on stdout, and a last one when it stops.
pub async fn run(
    session: zenoh::Session,
    keys: Keys,
    mut options: Options,
    (cols, rows): (u16, u16),
) -> Result<()> {
    let shown = Arc::new(Mutex::new(Shown {
        unit: keys.unit().to_owned(),
        ..Shown::default()
    }));
    options.shown = Some(shown.clone());
    let fps = options.fps;
    let mut terminal = Terminal::new(TestBackend::new(cols, rows))?;
    // No keys: the input ends when the process is told to stop, which
    // ends the dashboard as `q` would (the lock is given back).
    let input = futures::stream::once(laser_kit::connect::wait_for_stop(None))
        .filter_map(|_| async { None::<std::io::Result<Event>> })
        .boxed();
    let screen = Screen {
        terminal: &mut terminal,
        input,
        ready: &|| true,
        sized_by_events: true,
    };
    let started = Instant::now();
    let report = {
        let shown = shown.clone();
        tokio::spawn(async move {
            let mut every = tokio::time::interval(Duration::from_secs(1));
            every.tick().await;
            loop {
                every.tick().await;
                if say(&shown, started, fps, false).is_err() {
                    // The reader went: nothing more to say.
                    return;
                }
            }
        })
    };
    let result = crate::run::run_on(session, keys, options, None, screen).await;
    report.abort();
    say(&shown, started, fps, true)?;
    result
}
