//! The terminal loop: keys, bus events and a redraw tick in one `select!`.

use std::io::IsTerminal;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use crossterm::event::{Event, EventStream};
use futures::StreamExt;
use laser_bus::Keys;
use laser_bus::lock::Who;
use ratatui::Terminal;
use ratatui::backend::Backend;
use tokio::sync::mpsc;

use crate::app::{Action, App, BusEvent};
use crate::bus::{Bus, Latest};
use crate::editor::Note;
use crate::fleet::watch::Watch;
use crate::replay::{self, ReplayCmd};
use crate::ui;

/// Starts and stops a recording of the bus for the dashboard (`R`),
/// without making the screen wait: what takes time is told later by
/// [`RecordControl::poll`].
pub trait RecordControl: Send {
    /// Starts recording if not recording, else stops; says what it does
    /// (or why not) at once.
    fn toggle(&mut self) -> Result<String, String>;
    /// Whether a recording is running.
    fn active(&self) -> bool;
    /// What happened since the last call: a recording started, was
    /// finished, or cannot be written. Called on every frame.
    fn poll(&mut self) -> Option<Result<String, String>> {
        None
    }
    /// Finishes a recording that runs or is starting, waiting for the
    /// file (when the dashboard quits).
    fn finish(&mut self) -> Option<Result<String, String>> {
        self.active().then(|| self.toggle())
    }
    /// Records `keys`' unit from the next start on (the dashboard
    /// switched units; a recording running was finished before).
    fn retarget(&mut self, _keys: &Keys) {}
}

/// Where events come from and commands go: a unit's bus (with the
/// dashboard's recorder and, while the fleet view is open, every unit's
/// figures), or a recording's player.
enum Source<'a> {
    Bus(&'a Bus, Option<Box<dyn RecordControl>>, Option<Watch>),
    Replay(mpsc::Sender<ReplayCmd>),
}

/// How long the fleet's twins have to answer what the view asks.
const FLEET_ASK: Duration = Duration::from_secs(3);

impl Source<'_> {
    fn act(&mut self, app: &mut App, action: Action) {
        match (self, action) {
            (Source::Bus(_, recorder, _), Action::ToggleRecording) => {
                let note = match recorder {
                    Some(r) => match r.toggle() {
                        Ok(what) => Note::Info(what),
                        Err(why) => Note::Refused(why),
                    },
                    None => Note::Refused("this dashboard cannot record".into()),
                };
                app.recording = recorder.as_ref().is_some_and(|r| r.active());
                app.status = Some(note);
            }
            (Source::Bus(..), Action::Replay(_)) => {}
            (Source::Bus(bus, ..), action) => bus.send(action),
            (Source::Replay(cmds), Action::Replay(cmd)) => {
                let _ = cmds.try_send(cmd);
            }
            (Source::Replay(_), _) => {
                app.status = Some(Note::Refused(
                    "replaying a recording: there is no twin to command".into(),
                ));
            }
        }
    }

    /// The bus, when there is one (borrowed alone: the recorder is not
    /// shared across an await).
    fn bus(&self) -> Option<&Bus> {
        match self {
            Source::Bus(bus, ..) => Some(bus),
            Source::Replay(_) => None,
        }
    }

    fn refresh(&self) {
        if let Source::Bus(bus, ..) = self {
            bus.refresh();
        }
    }

    /// Starts listening to every unit when the fleet view opens, stops
    /// when it closes.
    async fn sync_fleet(&mut self, app: &mut App) {
        let Source::Bus(bus, _, watch) = self else {
            return;
        };
        match (app.fleet.is_some(), watch.is_some()) {
            (true, false) => match Watch::start(bus.session()).await {
                Ok(w) => {
                    w.ask_in_background(FLEET_ASK);
                    *watch = Some(w);
                }
                Err(e) => {
                    app.fleet = None;
                    app.status = Some(Note::Refused(format!("cannot list the units: {e:#}")));
                }
            },
            (false, true) => *watch = None,
            _ => {}
        }
    }

    /// The fleet's rows to the view; asks the twins again when one is
    /// listed without its figures (a unit that just came).
    fn fleet_tick(&self, app: &mut App, ask: bool) {
        if let Source::Bus(_, _, Some(w)) = self {
            let rows = w.rows();
            if ask
                && rows
                    .iter()
                    .any(|r| r.alive && (r.gains.is_none() || r.stable.iter().any(Option::is_none)))
            {
                w.ask_in_background(FLEET_ASK);
            }
            app.on_fleet(rows, Instant::now());
        }
    }

    /// What the recorder has to say since the last frame.
    fn poll(&mut self, app: &mut App) {
        if let Source::Bus(_, Some(r), _) = self
            && let Some(said) = r.poll()
        {
            app.status = Some(match said {
                Ok(what) => Note::Info(what),
                Err(why) => Note::Refused(why),
            });
            app.recording = r.active();
            app.dirty = true;
        }
    }
}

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
    /// Who this dashboard's commands come from (the local user when not
    /// given).
    pub who: Option<Who>,
    /// Whether Enter in the fleet view may switch to another unit (else
    /// the list is only shown).
    pub switch_units: bool,
    /// This process's warnings and errors, for the status line (its log
    /// goes elsewhere, not to the terminal drawn on).
    pub log: Option<laser_kit::log::Feed>,
    /// Where a dashboard with no terminal reports what it shows, each
    /// frame tick.
    pub shown: Option<Arc<std::sync::Mutex<crate::shown::Shown>>>,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            ascii: false,
            fps: 20.0,
            window_s: 5.0,
            role: "peer".into(),
            who: None,
            switch_units: true,
            log: None,
            shown: None,
        }
    }
}

/// Whether colours are wanted (<https://no-color.org>).
#[must_use]
pub fn color_wanted() -> bool {
    std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty())
}

fn check(options: &Options) -> Result<()> {
    if !std::io::stdout().is_terminal() || !std::io::stdin().is_terminal() {
        bail!("the dashboard needs a terminal (for the twin alone, run `laser twin`)");
    }
    if !(options.fps.is_finite() && options.fps > 0.0 && options.fps <= 240.0) {
        bail!("--fps {}: must be above 0 and at most 240", options.fps);
    }
    Ok(())
}

fn new_app(unit: &str, options: &Options) -> App {
    let mut app = App::new(unit, options.window_s);
    app.ascii = options.ascii;
    app.color = color_wanted();
    app.zenoh.0.clone_from(&options.role);
    app.may_switch = options.switch_units;
    app.refresh_previews();
    app
}

/// Runs the dashboard on `session` until the user quits; the terminal is
/// restored on every way out (quit, error, panic). `recorder`, if given,
/// records the bus on `R`.
pub async fn run(
    session: zenoh::Session,
    keys: Keys,
    options: Options,
    recorder: Option<Box<dyn RecordControl>>,
) -> Result<()> {
    check(&options)?;
    let mut terminal = ratatui::try_init().context("cannot set up the terminal")?;
    let screen = Screen {
        terminal: &mut terminal,
        input: EventStream::new(),
        ready: &|| true,
        sized_by_events: false,
    };
    let result = run_on(session, keys, options, recorder, screen).await;
    ratatui::try_restore().context("cannot restore the terminal")?;
    result
}

/// A terminal the dashboard draws on and reads keys from: the local one,
/// or an SSH session's.
pub struct Screen<'a, B: Backend, I> {
    /// The terminal.
    pub terminal: &'a mut Terminal<B>,
    /// Its keys and sizes.
    pub input: I,
    /// Whether the last frame is out (a frame is skipped while it is not).
    pub ready: &'a (dyn Fn() -> bool + Sync),
    /// Whether the terminal takes its size from the resize events (a
    /// fixed viewport) rather than asking the tty.
    pub sized_by_events: bool,
}

/// The dashboard on `screen` for the twin of `keys`, until the user
/// quits or the input ends; gives the gain lock back if it holds it.
pub async fn run_on<B, I>(
    session: zenoh::Session,
    keys: Keys,
    options: Options,
    recorder: Option<Box<dyn RecordControl>>,
    mut screen: Screen<'_, B, I>,
) -> Result<()>
where
    B: Backend,
    B::Error: Send + Sync + 'static,
    I: futures::Stream<Item = std::io::Result<Event>> + Unpin,
{
    let who = options
        .who
        .clone()
        .unwrap_or_else(|| laser_kit::local_who("laser tui"));
    let (mut keys, mut recorder) = (keys, recorder);
    let (mut sort, mut said) = (crate::fleet::SortBy::default(), None);
    // The unit watched before a switch, to go back to if the new one
    // cannot be subscribed to.
    let mut previous: Option<Keys> = None;
    loop {
        // A unit's own subscriptions and queues: nothing of the last one
        // arrives after a switch.
        let (tx, rx) = mpsc::channel(8192);
        let latest = Arc::new(Latest::default());
        let started = Bus::start(
            session.clone(),
            keys.clone(),
            who.clone(),
            tx,
            latest.clone(),
            options.window_s,
        )
        .await;
        let bus = match (started, previous.take()) {
            (Ok(bus), _) => bus,
            (Err(e), Some(back)) => {
                said = Some(Note::Refused(format!(
                    "cannot watch {}: {e:#}",
                    keys.unit()
                )));
                keys = back;
                continue;
            }
            (Err(e), None) => return Err(e),
        };
        let mut app = new_app(keys.unit(), &options);
        app.me = Some(who.clone());
        app.fleet_sort = sort;
        app.status = said.take();
        let mut source = Source::Bus(&bus, recorder.take(), None);
        let result = event_loop(&mut screen, &mut app, &mut source, rx, &latest, &options).await;
        if let Source::Bus(_, r, _) = source {
            recorder = r;
        }
        let next = match (&result, app.switch_to.take().map(|u| Keys::new(&u))) {
            (Ok(()), Some(Ok(next))) => next,
            _ => {
                // Asked even when the last word says another holds it
                // (that word may be stale); the twin refuses a release
                // from anyone but the holder.
                bus.release_lock().await;
                // A recording still running (or starting) is finished
                // before leaving.
                if let Some(r) = &mut recorder {
                    let _ = r.finish();
                }
                return result;
            }
        };
        // Switching: the lock of the unit left is given back without
        // holding the screen.
        bus.release_lock_in_background();
        drop(bus);
        sort = app.fleet_sort;
        if let Some(r) = &mut recorder {
            said = r.finish().map(|done| match done {
                Ok(what) => Note::Info(what),
                Err(why) => Note::Refused(why),
            });
            r.retarget(&next);
        }
        previous = Some(std::mem::replace(&mut keys, next));
    }
}

/// Runs the dashboard on a recording's events of `unit`: play, pause,
/// seek, speed; no twin.
pub async fn run_replay(
    events: Vec<(f64, BusEvent)>,
    unit: &str,
    name: &str,
    options: Options,
) -> Result<()> {
    check(&options)?;
    if events.is_empty() {
        bail!("{name}: no twin messages to show");
    }
    // The player's length: up to the last event it shows.
    let duration_s = events.last().map_or(0.0, |e| e.0);
    let (tx, rx) = mpsc::channel(8192);
    let (cmd_tx, cmd_rx) = mpsc::channel(64);
    let player = tokio::spawn(replay::play(
        name.to_owned(),
        events,
        options.window_s,
        tx,
        cmd_rx,
    ));
    let mut app = new_app(unit, &options);
    app.replay = Some(replay::ReplayStatus {
        name: name.to_owned(),
        position_s: 0.0,
        duration_s,
        playing: true,
        speed: 1.0,
    });
    let mut source = Source::Replay(cmd_tx);
    let mut terminal = ratatui::try_init().context("cannot set up the terminal")?;
    let latest = Latest::default();
    let mut screen = Screen {
        terminal: &mut terminal,
        input: EventStream::new(),
        ready: &|| true,
        sized_by_events: false,
    };
    let result = event_loop(&mut screen, &mut app, &mut source, rx, &latest, &options).await;
    ratatui::try_restore().context("cannot restore the terminal")?;
    drop(source);
    player.abort();
    result
}

/// A state for the report of a dashboard with no terminal.
fn count_state(options: &Options, event: &BusEvent) {
    if let (Some(shown), BusEvent::State(_)) = (&options.shown, event) {
        shown
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .state();
    }
}

async fn event_loop<B, I>(
    screen: &mut Screen<'_, B, I>,
    app: &mut App,
    source: &mut Source<'_>,
    mut rx: mpsc::Receiver<BusEvent>,
    latest: &Latest,
    options: &Options,
) -> Result<()>
where
    B: Backend,
    B::Error: Send + Sync + 'static,
    I: futures::Stream<Item = std::io::Result<Event>> + Unpin,
{
    let mut frame = tokio::time::interval(Duration::from_secs_f64(1.0 / options.fps));
    frame.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut slow = tokio::time::interval(Duration::from_secs(1));
    let mut fleet = tokio::time::interval(Duration::from_millis(500));
    // Not polled while the view is closed: no burst of ticks on opening.
    fleet.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut fleet_ticks = 0u64;
    let mut log = options.log.as_ref().map(laser_kit::log::Feed::reader);
    // A size from the events, applied when the next frame is drawn: a
    // storm of window changes while a frame waits costs one redraw.
    let mut new_size: Option<(u16, u16)> = None;
    loop {
        tokio::select! {
            _ = fleet.tick(), if app.fleet.is_some() => {
                fleet_ticks += 1;
                // Half a second after opening (the tokens are in), then
                // every 2 s: the figures of units that came since.
                source.fleet_tick(app, fleet_ticks % 4 == 2);
            }
            _ = frame.tick() => {
                source.poll(app);
                let now = Instant::now();
                if let Some(logged) = log.as_mut().and_then(laser_kit::log::Reader::newest) {
                    app.on_logged(logged, now);
                }
                app.expire_logged(now);
                // A frame still on its way: this one waits for the next tick.
                let draw = app.dirty && (screen.ready)();
                if draw {
                    if let Some((w, h)) = new_size.take() {
                        screen
                            .terminal
                            .resize(ratatui::layout::Rect::new(0, 0, w, h))
                            .context("cannot resize")?;
                    }
                    screen.terminal.draw(|f| ui::draw(f, app)).context("cannot draw")?;
                    app.dirty = false;
                }
                if let Some(shown) = &options.shown {
                    shown.lock().unwrap_or_else(std::sync::PoisonError::into_inner).frame(app, draw);
                }
            }
            _ = slow.tick() => {
                let bus = source.bus();
                let peers = match bus {
                    Some(bus) => Some(bus.peers().await),
                    None => None,
                };
                if let Some(peers) = peers
                    && app.zenoh.1 != peers
                {
                    app.zenoh.1 = peers;
                    app.dirty = true;
                }
            }
            () = latest.ready() => {
                let mut back = false;
                for event in latest.take() {
                    back |= matches!(&event, BusEvent::Token(k, true) if k.ends_with("/alive/twin"));
                    app.on_bus(event, Instant::now());
                }
                if back {
                    source.refresh();
                }
            }
            event = rx.recv() => {
                let Some(event) = event else { break };
                let back = matches!(&event, BusEvent::Token(k, true) if k.ends_with("/alive/twin"));
                count_state(options, &event);
                app.on_bus(event, Instant::now());
                // Take everything waiting before the next draw.
                while let Ok(e) = rx.try_recv() {
                    count_state(options, &e);
                    app.on_bus(e, Instant::now());
                }
                if back {
                    source.refresh();
                }
            }
            key = screen.input.next() => match key {
                Some(Ok(Event::Key(k))) => {
                    if let Some(action) = app.handle_key(k) {
                        source.act(app, action);
                    }
                }
                Some(Ok(Event::Resize(w, h))) => {
                    if screen.sized_by_events {
                        new_size = Some((w, h));
                    }
                    app.dirty = true;
                }
                Some(Ok(_)) => {}
                Some(Err(e)) => return Err(e).context("cannot read the terminal"),
                None => break,
            },
        }
        if let Some(unit) = &app.switch_to
            && let Err(e) = Keys::new(unit)
        {
            app.status = Some(Note::Refused(format!("cannot watch {unit}: {e}")));
            app.switch_to = None;
        }
        if app.quit || app.switch_to.is_some() {
            break;
        }
        source.sync_fleet(app).await;
        if let Some(bus) = source.bus() {
            bus.watch_camera(app.watching_camera()).await;
        }
    }
    Ok(())
}
