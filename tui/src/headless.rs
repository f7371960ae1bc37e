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

use crate::App;
use crate::run::{Options, Screen};
use laser_kit::outln;

/// What a dashboard shows and how it keeps up, updated as it runs.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Shown {
    /// The unit watched.
    pub unit: String,
    /// The twin's liveliness token is there.
    pub twin: bool,
    /// A bridge's source is live.
    pub bridge: bool,
    /// Recorders running.
    pub recorders: usize,
    /// The newest state's sequence number.
    pub seq: Option<u64>,
    /// The newest state's sim time, s.
    pub t_s: Option<f64>,
    /// States received.
    pub states: u64,
    /// States the twin published that never arrived (Zenoh's miss
    /// detection, and the dashboard's own queue when full).
    pub missed: u64,
    /// Frames drawn.
    pub frames: u64,
    /// Frame ticks that came (one per frame period while the loop keeps
    /// up; a tick the loop was too busy for is skipped).
    pub ticks: u64,
    /// Who holds the gain lock, as the twin last said.
    pub lock: Option<String>,
    /// When the first frame tick came.
    #[serde(skip)]
    first_tick: Option<Instant>,
}

impl Shown {
    /// A state arrived.
    pub fn state(&mut self) {
        self.states += 1;
    }

    /// A frame tick: what `app` shows now, and whether it was drawn.
    pub fn frame(&mut self, app: &App, drawn: bool) {
        self.first_tick.get_or_insert_with(Instant::now);
        self.ticks += 1;
        self.frames += u64::from(drawn);
        self.unit.clone_from(&app.unit);
        self.twin = app.presence.twin;
        self.bridge = app.presence.bridge;
        self.recorders = app.presence.recorders.len();
        self.seq = app.state.map(|s| s.seq);
        self.t_s = app.state.map(|s| s.t_s);
        self.missed = app.missed_states;
        self.lock = app
            .lock
            .as_ref()
            .and_then(|l| l.holder.as_ref())
            .map(|h| h.name.clone());
    }
}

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
