//! What a dashboard shows and how it keeps up, as the headless dashboard
//! reports it: the event loop ([`crate::run`]) updates it, [`crate::headless`]
//! prints it.

use std::time::Instant;

use serde::Serialize;

use crate::App;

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
    pub(crate) first_tick: Option<Instant>,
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
