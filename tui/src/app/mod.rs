//! The dashboard's state: what the twin said, what the user is editing, and
//! what a key does.

mod camera;
mod fleet;
mod hardware;
mod keys;
mod logged;
mod measured;
mod pictures;
pub mod player;
mod presence;
mod refused;

use std::time::{Duration, Instant};

use laser_bus::hw::{AxisGains, HwCamera, HwEvent, HwGains, Residual};
use laser_bus::{AimPoint, Mode, RunAction, StateMsg, TwinInfo};
use twin::{Analysis, Axis, Config, Gains, Preview};

use crate::editor::{Editor, Note};
use crate::history::History;
use player::{ReplayCmd, ReplayStatus};

pub use camera::Picture;
pub use fleet::FleetView;
pub use hardware::Target;
pub use logged::{LOGGED_FOR, Logged};
pub use measured::MeasuredLoop;
pub use presence::Presence;
pub use refused::Refused;

/// Points per preview curve.
const PREVIEW_POINTS: usize = 160;

/// How far a key moves the aim point, cm.
pub const AIM_STEP_CM: f64 = 0.5;

/// The size of the step a key sends, cm.
pub const STEP_CM: f64 = 1.0;

/// What the dashboard asks the bus to do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// `cmd/gains` for one axis.
    SendGains(Axis, Gains),
    /// `hw/cmd/gains` for one axis: to the real controller, through the
    /// bridge and its guard.
    SendHwGains(Axis, Gains),
    /// `cmd/aim`.
    SendAim(AimPoint),
    /// `cmd/step`.
    SendStep(Axis, f64),
    /// `cmd/run`.
    Run(RunAction, Option<u64>),
    /// Start or stop recording the bus.
    ToggleRecording,
    /// Drive the replay of a recording.
    Replay(ReplayCmd),
    /// `cmd/excite`: the default multisine on one axis's aim point.
    Excite(Axis),
    /// `cmd/excite` `{"stop": true}`.
    StopExcite,
    /// `cmd/lock`: take or release the gain lock.
    Lock(laser_bus::lock::LockAction),
}

/// Which command a reply answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Asked {
    /// Gains for an axis.
    Gains(Axis),
    /// Gains for an axis of the real controller.
    HwGains(Axis),
    /// The aim point or a step.
    Aim,
    /// A run command.
    Run,
    /// An excitation started or stopped.
    Excite,
    /// The gain lock taken or released.
    Lock,
}

/// What the bus tells the dashboard.
#[derive(Debug, Clone, PartialEq)]
pub enum BusEvent {
    /// A `twin/state` message.
    State(Box<StateMsg>),
    /// A `twin/info` message.
    Info(Box<TwinInfo>),
    /// A `twin/analysis/<axis>` message.
    Analysis(Box<Analysis>),
    /// A liveliness token of the unit appeared (`true`) or went.
    Token(String, bool),
    /// A reply to a command: the accepted JSON or the refusal.
    Reply(Asked, Result<serde_json::Value, Refused>),
    /// A payload that could not be read.
    BadPayload(String, String),
    /// The Zenoh session: role and number of peers and routers.
    Zenoh(String, usize),
    /// Where the replay of a recording is.
    Replay(ReplayStatus),
    /// Something the user should read in the status line.
    Note(Note),
    /// A frame of the real gimbal's camera (`hw/camera`).
    Camera(HwCamera),
    /// What `laser camera` said of its frames (`hw/camera/status`).
    CameraStatus(Box<laser_bus::hw::HwCameraStatus>),
    /// A picture of what the camera sees (`hw/camera/preview`).
    Preview(Box<Picture>),
    /// The bridge's comparison of hardware and model.
    Residual(Residual),
    /// The real controller's gains in force (`hw/gains`).
    HwGains(HwGains),
    /// What the bridge's watch of a hardware gain change decided
    /// (`hw/events`).
    HwEvent(Box<HwEvent>),
    /// An excitation experiment (`twin/excite`).
    Excite(Box<laser_bus::excite::ExciteMsg>),
    /// A measured frequency response (`twin/frf/<axis>`).
    Frf(Box<MeasuredLoop>),
    /// Who holds the gain lock (`twin/lock`).
    Lock(Box<laser_bus::lock::LockMsg>),
    /// An accepted change (`twin/changes`).
    Change(Box<laser_bus::lock::Change>),
    /// States the twin published that this dashboard never got (Zenoh's
    /// sample miss detection), since the last word.
    Missed(u64),
}

/// How many changes the dashboard keeps.
pub const KEPT_CHANGES: usize = 50;

/// What the main view shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// Screen, pixel error, margins, editor.
    Overview,
    /// Predicted step response and Bode plot of the edited loop.
    Loop,
    /// What the camera sees and what its tracker made of it.
    Camera,
}

/// The dashboard's state.
#[derive(Debug, Clone)]
pub struct App {
    /// The unit watched.
    pub unit: String,
    /// The newest state.
    pub state: Option<StateMsg>,
    /// The newest info (gains, parameters, mode).
    pub info: Option<TwinInfo>,
    /// The twin's analyses of its live gains.
    pub analyses: [Option<Analysis>; 2],
    /// Pixel error and trail.
    pub history: History,
    /// The gain editor.
    pub editor: Editor,
    /// Preview of the edited gains, per axis.
    pub previews: [Option<Result<Preview, String>>; 2],
    /// The gain guard's verdict on the edited gains, per axis (checked
    /// against the live gains with the delay in force).
    pub verdicts: [Option<Result<twin::guard::Verdict, String>>; 2],
    /// The view.
    pub view: View,
    /// Show errors in px (else cm).
    pub in_px: bool,
    /// Show the keys.
    pub help: bool,
    /// Plain ASCII drawing.
    pub ascii: bool,
    /// Colours (off with NO_COLOR).
    pub color: bool,
    /// Who is on the bus.
    pub presence: Presence,
    /// Zenoh role and peer count.
    pub zenoh: (String, usize),
    /// Real-time factor: sim time over wall time, measured on arrivals.
    pub rtf: Option<f64>,
    rtf_mark: Option<(Instant, f64)>,
    /// When the last state arrived.
    pub last_state_at: Option<Instant>,
    /// The last thing the bus said that the user should see.
    pub status: Option<Note>,
    /// Where `P` writes its pictures (the dashboard's working folder).
    pub pictures_dir: std::path::PathBuf,
    /// The newest warning or error of this process's log, while it is
    /// shown.
    pub logged: Option<Logged>,
    /// The aim point being typed (`g`), as `x y` in cm.
    pub aim_input: Option<String>,
    /// Driven by a recording, not a twin: where the replay is.
    pub replay: Option<ReplayStatus>,
    /// This dashboard is recording the bus.
    pub recording: bool,
    /// The real dot, from the newest camera frame: (x cm, y cm).
    pub real_dot: Option<(f64, f64)>,
    /// The bridge's newest residual.
    pub residual: Option<Residual>,
    /// The newest camera preview and when it came.
    pub picture: Option<(Picture, Instant)>,
    /// What `laser camera` last said of its frames.
    pub camera_status: Option<laser_bus::hw::HwCameraStatus>,
    /// Liveliness tokens of the bridge's live sources.
    pub bridge_sources: std::collections::BTreeSet<String>,
    /// Where edited gains go.
    pub target: Target,
    /// The real controller's gains in force, as it last echoed them.
    pub hw_gains: Option<AxisGains>,
    /// The newest decision of the bridge's watch.
    pub hw_event: Option<HwEvent>,
    /// The newest word on an excitation.
    pub excite: Option<laser_bus::excite::ExciteMsg>,
    /// The newest measured loop of each axis.
    pub measured: [Option<MeasuredLoop>; 2],
    /// Who this dashboard's commands come from.
    pub me: Option<laser_bus::lock::Who>,
    /// Who holds the gain lock, as the twin last said.
    pub lock: Option<laser_bus::lock::LockMsg>,
    /// The newest changes, oldest first.
    pub changes: std::collections::VecDeque<laser_bus::lock::Change>,
    /// Show the change log.
    pub show_changes: bool,
    /// States the twin published that never arrived here.
    pub missed_states: u64,
    /// The fleet view, when open (`f`).
    pub fleet: Option<FleetView>,
    /// The order the fleet view lists units in (kept when it closes).
    pub fleet_sort: crate::fleet::SortBy,
    /// The unit the user chose in the fleet view: the dashboard switches
    /// to it.
    pub switch_to: Option<String>,
    /// Whether the fleet view may switch units (`laser serve --one-unit`
    /// keeps each session on its unit).
    pub may_switch: bool,
    /// Something changed since the last draw.
    pub dirty: bool,
    /// The user asked to quit.
    pub quit: bool,
}

impl App {
    /// A dashboard for `unit`, before anything arrives.
    #[must_use]
    pub fn new(unit: &str, window_s: f64) -> Self {
        Self {
            unit: unit.to_owned(),
            state: None,
            info: None,
            analyses: [None, None],
            history: History::new(window_s),
            editor: Editor::default(),
            previews: [None, None],
            verdicts: [None, None],
            view: View::Overview,
            in_px: false,
            help: false,
            ascii: false,
            color: true,
            presence: Presence::default(),
            zenoh: (String::new(), 0),
            rtf: None,
            rtf_mark: None,
            last_state_at: None,
            status: None,
            pictures_dir: std::path::PathBuf::from("."),
            logged: None,
            aim_input: None,
            replay: None,
            recording: false,
            real_dot: None,
            residual: None,
            picture: None,
            camera_status: None,
            bridge_sources: std::collections::BTreeSet::new(),
            target: Target::Twin,
            hw_gains: None,
            hw_event: None,
            excite: None,
            measured: [None, None],
            me: None,
            lock: None,
            changes: std::collections::VecDeque::new(),
            show_changes: false,
            missed_states: 0,
            fleet: None,
            fleet_sort: crate::fleet::SortBy::Name,
            switch_to: None,
            may_switch: true,
            dirty: true,
            quit: false,
        }
    }

    /// The gains of `axis` in force where edits go: the twin's (the
    /// paper's before it says), or the real controller's.
    #[must_use]
    pub fn live_gains(&self, axis: Axis) -> Gains {
        match (self.target, &self.hw_gains) {
            (Target::Hardware, Some(hw)) => *hw.axis(axis),
            _ => self.twin_gains(axis),
        }
    }

    /// The twin's gains of `axis` (the paper's before it says).
    #[must_use]
    pub fn twin_gains(&self, axis: Axis) -> Gains {
        self.info
            .as_ref()
            .map_or(Gains::PAPER_TUNED, |i| i.config.axis(axis).gains)
    }

    /// The parameters the previews use.
    #[must_use]
    pub fn config(&self) -> Config {
        self.info
            .as_ref()
            .map_or_else(Config::default, |i| i.config)
    }

    /// The sensor delay the twin's analyses assume, ms.
    #[must_use]
    pub fn delay_ms(&self) -> f64 {
        self.info.as_ref().map_or(0.0, |i| i.delay_ms)
    }

    /// Whether the twin is there and talking.
    #[must_use]
    pub fn twin_alive(&self) -> bool {
        self.presence.twin
    }

    /// The mode the twin is in.
    #[must_use]
    pub fn mode(&self) -> Option<Mode> {
        self.state
            .map(|s| s.mode)
            .or(self.info.as_ref().map(|i| i.mode))
    }

    /// Recomputes the previews of the gains shown in the editor.
    pub fn refresh_previews(&mut self) {
        let config = self.config();
        let delay = self.delay_ms();
        for axis in Axis::ALL {
            let gains = self.editor.gains(axis, self.live_gains(axis));
            let fresh = match &self.previews[axis as usize] {
                Some(Ok(p)) => p.gains != gains || p.delay_ms != delay,
                _ => true,
            };
            if fresh {
                self.previews[axis as usize] = Some(
                    twin::preview(&config.axis(axis).plant, &gains, delay, PREVIEW_POINTS)
                        .map_err(|e| e.to_string()),
                );
            }
            let live = self.live_gains(axis);
            let fresh = match &self.verdicts[axis as usize] {
                Some(Ok(v)) => v.gains != gains || v.delay_ms != delay,
                _ => true,
            };
            if self.editor.pending(axis, live).is_none() {
                self.verdicts[axis as usize] = None;
            } else if fresh {
                let c = config.axis(axis);
                self.verdicts[axis as usize] = Some(
                    twin::guard::check(&config.guard, &c.plant, Some(&live), &gains, delay)
                        .map_err(|e| e.to_string()),
                );
            }
        }
    }

    /// `t`: the tuner's proposal for the edited axis, with the delay in
    /// force, put in the editor as pending gains (sent only on Enter).
    pub fn tune(&mut self) {
        let axis = self.editor.axis;
        let config = self.config();
        let req = twin::tune::Request {
            delay_ms: self.delay_ms(),
            ..twin::tune::Request::default()
        };
        let note = match twin::tune::tune(axis, &config.axis(axis).plant, &req) {
            Err(e) => Note::Refused(format!("cannot tune {axis}: {e}")),
            Ok(t) => match (&t.proposal, &t.best) {
                (Some(p), _) => {
                    self.editor.propose(axis, p.gains);
                    Note::Info(format!(
                        "tuned {axis}: PM {} at {}, bound by {}; Enter sends, Esc drops",
                        crate::format::num(
                            p.achieved.margins_with_delay.phase_margin_deg,
                            1,
                            " deg"
                        ),
                        crate::format::num(
                            p.achieved.margins_with_delay.gain_crossover_hz,
                            2,
                            " Hz"
                        ),
                        p.bound_by
                    ))
                }
                (None, Some(b)) => {
                    self.editor.propose(axis, b.gains);
                    Note::Refused(format!(
                        "tune {axis}: {}; the best found is in the editor",
                        t.error.as_deref().unwrap_or("targets not met")
                    ))
                }
                (None, None) => Note::Refused(format!(
                    "tune {axis}: {}",
                    t.error.as_deref().unwrap_or("no design")
                )),
            },
        };
        self.editor.note = Some(note);
        self.refresh_previews();
    }

    /// Takes in what the bus said, received at `now`.
    pub fn on_bus(&mut self, event: BusEvent, now: Instant) {
        self.dirty = true;
        match event {
            BusEvent::State(s) => {
                self.history.push(&s);
                self.measure_rtf(s.t_s, now);
                self.state = Some(*s);
                self.last_state_at = Some(now);
            }
            BusEvent::Info(info) => {
                self.info = Some(*info);
                self.refresh_previews();
            }
            BusEvent::Analysis(a) => {
                let axis = a.axis;
                self.analyses[axis as usize] = Some(*a);
            }
            BusEvent::Token(key, present) => self.on_token(&key, present),
            BusEvent::Reply(asked, reply) => self.on_reply(asked, reply),
            BusEvent::BadPayload(key, error) => {
                self.status = Some(Note::Refused(format!(
                    "unreadable message on {key}: {error}"
                )));
            }
            BusEvent::Zenoh(mode, peers) => self.zenoh = (mode, peers),
            BusEvent::Replay(status) => self.replay = Some(status),
            BusEvent::Note(note) => self.status = Some(note),
            BusEvent::Camera(c) => self.on_camera(&c),
            BusEvent::CameraStatus(s) => self.camera_status = Some(*s),
            BusEvent::Preview(p) => self.on_preview(*p, now),
            BusEvent::Residual(r) => self.residual = Some(r),
            BusEvent::HwGains(g) => self.on_hw_gains(&g),
            BusEvent::HwEvent(e) => self.on_hw_event(*e),
            BusEvent::Excite(m) => self.excite = Some(*m),
            BusEvent::Frf(m) => {
                let axis = m.axis as usize;
                self.measured[axis] = Some(*m);
            }
            BusEvent::Lock(l) => self.lock = Some(*l),
            BusEvent::Change(c) => self.on_change(*c),
            BusEvent::Missed(n) => self.missed_states = self.missed_states.saturating_add(n),
        }
    }

    /// A change, in order of the twin's count (a change both received and
    /// asked for is kept once; a twin that restarted counts again).
    fn on_change(&mut self, c: laser_bus::lock::Change) {
        if self
            .changes
            .iter()
            .any(|k| k.seq == c.seq && k.unix_s == c.unix_s)
        {
            return;
        }
        let at = self
            .changes
            .iter()
            .rposition(|k| (k.unix_s, k.seq) < (c.unix_s, c.seq))
            .map_or(0, |i| i + 1);
        self.changes.insert(at, c);
        while self.changes.len() > KEPT_CHANGES {
            self.changes.pop_front();
        }
    }

    /// Whether this dashboard holds the gain lock.
    #[must_use]
    pub fn holds_lock(&self) -> bool {
        match (&self.me, self.lock.as_ref().and_then(|l| l.holder.as_ref())) {
            (Some(me), Some(holder)) => me.id == holder.id,
            _ => false,
        }
    }

    /// The excitation running, if any.
    #[must_use]
    pub fn exciting(&self) -> Option<&laser_bus::excite::ExciteMsg> {
        // Not past its end (a twin that stopped cannot say it ended).
        let now = self.state.map_or(f64::NEG_INFINITY, |s| s.t_s);
        self.excite
            .as_ref()
            .filter(|m| m.active && now <= m.end_s + 1.0)
    }

    fn on_reply(&mut self, asked: Asked, reply: Result<serde_json::Value, Refused>) {
        if let Err(refused) = &reply {
            self.learn_holder(refused);
        }
        match (asked, reply) {
            (Asked::Gains(axis), Ok(v)) => {
                let gains = serde_json::from_value::<Gains>(v["gains"].clone());
                match gains {
                    Ok(g) => {
                        if let Some(info) = &mut self.info {
                            info.config.axis_mut(axis).gains = g;
                        }
                        self.editor.accepted(axis, g);
                        self.refresh_previews();
                    }
                    Err(e) => self.editor.refused(format!("unreadable reply: {e}")),
                }
            }
            (Asked::Gains(_), Err(why)) => self.editor.refused(why.advice()),
            (Asked::HwGains(axis), reply) => self.on_hw_reply(axis, reply),
            (Asked::Aim | Asked::Run, Ok(_)) => self.status = None,
            (Asked::Aim, Err(why)) => {
                self.status = Some(Note::Refused(format!("aim refused: {}", why.advice())));
            }
            (Asked::Run, Err(why)) => {
                let why = why.advice();
                self.status = Some(Note::Refused(format!("run command refused: {why}")));
            }
            (Asked::Excite, Ok(v)) => {
                if let Ok(m) =
                    serde_json::from_value::<laser_bus::excite::ExciteMsg>(v["excite"].clone())
                {
                    self.status = Some(Note::Info(if m.active {
                        format!(
                            "exciting {}: {} lines {}-{} Hz for {:.1} s (X stops)",
                            m.axis.name(),
                            m.lines_hz.len(),
                            m.spec.band_hz[0],
                            m.spec.band_hz[1],
                            m.end_s - m.start_s
                        )
                    } else {
                        "excitation stopped".to_owned()
                    }));
                    self.excite = Some(m);
                }
            }
            (Asked::Excite, Err(why)) => {
                let why = why.advice();
                self.status = Some(Note::Refused(format!("excitation refused: {why}")));
            }
            (Asked::Lock, Ok(v)) => {
                if let Ok(l) = serde_json::from_value::<laser_bus::lock::LockMsg>(v["lock"].clone())
                {
                    self.lock = Some(l);
                }
                self.status = Some(Note::Info(if self.holds_lock() {
                    "you hold the gain lock (l releases it)".to_owned()
                } else {
                    "the gain lock is free".to_owned()
                }));
            }
            (Asked::Lock, Err(why)) => self.status = Some(Note::Refused(why.advice())),
        }
    }

    /// A real camera frame: the real dot, and its pixel error against the
    /// twin's aim point at the twin's newest time.
    fn on_camera(&mut self, c: &HwCamera) {
        let px = self.config().screen.cm_per_px();
        let (x, y) = (c.x_px.map(|v| v * px), c.y_px.map(|v| v * px));
        self.real_dot = x.zip(y);
        if let Some(s) = &self.state {
            let e = [x.map(|x| s.yaw.aim_cm - x), y.map(|y| s.pitch.aim_cm - y)];
            self.history.push_real(s.t_s, c.t_s, e);
        }
    }

    /// Sim time over wall time, over about a second of arrivals.
    fn measure_rtf(&mut self, t_s: f64, now: Instant) {
        match self.rtf_mark {
            Some((_, t0)) if t_s < t0 => self.rtf_mark = Some((now, t_s)),
            Some((at, t0)) => {
                let wall = now.duration_since(at);
                // A burst (a late joiner's history): the clock starts
                // after it.
                if t_s - t0 > 10.0 * wall.as_secs_f64() + 0.1 {
                    self.rtf_mark = Some((now, t_s));
                } else if wall >= Duration::from_secs(1) {
                    self.rtf = Some((t_s - t0) / wall.as_secs_f64());
                    self.rtf_mark = Some((now, t_s));
                }
            }
            None => self.rtf_mark = Some((now, t_s)),
        }
    }

    /// The aim point now.
    #[must_use]
    pub fn aim(&self) -> AimPoint {
        let center = self.config().screen.center_cm();
        self.state.map_or(
            AimPoint {
                x_cm: center,
                y_cm: center,
            },
            |s| AimPoint {
                x_cm: s.yaw.aim_cm,
                y_cm: s.pitch.aim_cm,
            },
        )
    }
}

#[cfg(test)]
mod tests;
