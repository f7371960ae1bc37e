//! The dashboard's state: what the twin said, what the user is editing, and
//! what a key does.

use std::time::{Duration, Instant};

use crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use twin::bus::hw::{HwCamera, Residual};
use twin::bus::{AimPoint, Mode, RunAction, StateMsg, TwinInfo};
use twin::{Analysis, Axis, Config, Gains, Preview};

use crate::editor::{Editor, Note};
use crate::history::History;
use crate::replay::{ReplayCmd, ReplayStatus};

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
}

/// Which command a reply answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Asked {
    /// Gains for an axis.
    Gains(Axis),
    /// The aim point or a step.
    Aim,
    /// A run command.
    Run,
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
    /// A reply to a command: the accepted JSON or the reason of a refusal.
    Reply(Asked, Result<serde_json::Value, String>),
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
    /// The bridge's comparison of hardware and model.
    Residual(Residual),
}

/// What the main view shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// Screen, pixel error, margins, editor.
    Overview,
    /// Predicted step response and Bode plot of the edited loop.
    Loop,
}

/// Who is on the bus besides us.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Presence {
    /// The twin's liveliness token is there.
    pub twin: bool,
    /// A bridge to the hardware is there.
    pub bridge: bool,
    /// A recorder is there.
    pub recorder: bool,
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
    /// Liveliness tokens of the bridge's live sources.
    pub bridge_sources: std::collections::BTreeSet<String>,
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
            aim_input: None,
            replay: None,
            recording: false,
            real_dot: None,
            residual: None,
            bridge_sources: std::collections::BTreeSet::new(),
            dirty: true,
            quit: false,
        }
    }

    /// The live gains of `axis` (the twin's, or the paper's before it
    /// says).
    #[must_use]
    pub fn live_gains(&self, axis: Axis) -> Gains {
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
        }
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
            BusEvent::Token(key, present) => {
                let rest = key.rsplit("/alive/").next().unwrap_or_default();
                if rest == "twin" {
                    self.presence.twin = present;
                    if !present {
                        self.rtf = None;
                        self.rtf_mark = None;
                    }
                } else if rest.starts_with("bridge") {
                    if present {
                        self.bridge_sources.insert(rest.to_owned());
                    } else {
                        self.bridge_sources.remove(rest);
                    }
                    self.presence.bridge = !self.bridge_sources.is_empty();
                    if !self.presence.bridge {
                        self.real_dot = None;
                        self.residual = None;
                    }
                } else if rest.starts_with("recorder") {
                    self.presence.recorder = present;
                }
            }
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
            BusEvent::Residual(r) => self.residual = Some(r),
        }
    }

    fn on_reply(&mut self, asked: Asked, reply: Result<serde_json::Value, String>) {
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
            (Asked::Gains(_), Err(why)) => self.editor.refused(why),
            (Asked::Aim | Asked::Run, Ok(_)) => self.status = None,
            (Asked::Aim, Err(why)) => {
                self.status = Some(Note::Refused(format!("aim refused: {why}")));
            }
            (Asked::Run, Err(why)) => {
                self.status = Some(Note::Refused(format!("run command refused: {why}")));
            }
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
            self.history.push_real(s.t_s, e);
        }
    }

    /// Sim time over wall time, over about a second of arrivals.
    fn measure_rtf(&mut self, t_s: f64, now: Instant) {
        match self.rtf_mark {
            Some((_, t0)) if t_s < t0 => self.rtf_mark = Some((now, t_s)),
            Some((at, t0)) => {
                let wall = now.duration_since(at);
                if wall >= Duration::from_secs(1) {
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
        let centre = self.config().screen.centre_cm();
        self.state.map_or(
            AimPoint {
                x_cm: centre,
                y_cm: centre,
            },
            |s| AimPoint {
                x_cm: s.yaw.aim_cm,
                y_cm: s.pitch.aim_cm,
            },
        )
    }

    fn move_aim(&self, dx: f64, dy: f64) -> Option<Action> {
        let size = self.config().screen.size_cm;
        let a = self.aim();
        Some(Action::SendAim(AimPoint {
            x_cm: (a.x_cm + dx).clamp(0.0, size),
            y_cm: (a.y_cm + dy).clamp(0.0, size),
        }))
    }

    /// Reads `x y` (or `x,y`) in cm, both on the screen.
    pub fn parse_aim(&self, text: &str) -> Result<AimPoint, String> {
        let size = self.config().screen.size_cm;
        let parts: Vec<&str> = text
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|p| !p.is_empty())
            .collect();
        let [x, y] = parts.as_slice() else {
            return Err(format!("`{text}`: type two numbers, x and y in cm"));
        };
        let read = |name: &str, v: &str| -> Result<f64, String> {
            let v: f64 = v
                .parse()
                .map_err(|_| format!("{name} = `{v}` is not a number"))?;
            if (0.0..=size).contains(&v) {
                Ok(v)
            } else {
                Err(format!(
                    "{name} = {v}: must be on the screen (0 to {size} cm)"
                ))
            }
        };
        Ok(AimPoint {
            x_cm: read("x", x)?,
            y_cm: read("y", y)?,
        })
    }

    fn aim_key(&mut self, key: KeyEvent) -> Option<Action> {
        let input = self.aim_input.get_or_insert_with(String::new);
        match key.code {
            KeyCode::Esc => {
                self.aim_input = None;
                self.status = None;
                return None;
            }
            KeyCode::Enter => {
                let text = input.clone();
                return match self.parse_aim(&text) {
                    Ok(p) => {
                        self.aim_input = None;
                        self.status = None;
                        Some(Action::SendAim(p))
                    }
                    Err(why) => {
                        self.status = Some(Note::Refused(why));
                        None
                    }
                };
            }
            KeyCode::Backspace => {
                input.pop();
            }
            KeyCode::Char(c) if c.is_ascii_digit() || matches!(c, '.' | ' ' | ',' | '-') => {
                input.push(c);
            }
            _ => {}
        }
        let shown = format!(
            "aim at x y (cm): {}_",
            self.aim_input.as_deref().unwrap_or("")
        );
        self.status = Some(Note::Info(shown));
        None
    }

    /// What a key does.
    pub fn handle_key(&mut self, key: KeyEvent) -> Option<Action> {
        if key.kind == KeyEventKind::Release {
            return None;
        }
        self.dirty = true;
        let ctrl = key.modifiers.contains(KeyModifiers::CONTROL);
        if ctrl && matches!(key.code, KeyCode::Char('c' | 'q')) {
            self.quit = true;
            return None;
        }
        let axis = self.editor.axis;
        let live = self.live_gains(axis);
        if self.aim_input.is_some() {
            return self.aim_key(key);
        }
        if self.editor.input.is_some() {
            let action = match key.code {
                KeyCode::Enter => self
                    .editor
                    .commit(live)
                    .map(|(a, g)| Action::SendGains(a, g)),
                KeyCode::Esc => {
                    self.editor.cancel();
                    None
                }
                KeyCode::Backspace => {
                    self.editor.backspace(live);
                    None
                }
                KeyCode::Char(c) => {
                    self.editor.type_char(c, live);
                    None
                }
                _ => None,
            };
            self.refresh_previews();
            return action;
        }
        if self.help {
            self.help = false;
            return None;
        }
        if self.replay.is_some() {
            let replay = match key.code {
                KeyCode::Char(' ') => Some(ReplayCmd::Toggle),
                KeyCode::Left => Some(ReplayCmd::Seek(-1.0)),
                KeyCode::Right => Some(ReplayCmd::Seek(1.0)),
                KeyCode::PageUp => Some(ReplayCmd::Seek(10.0)),
                KeyCode::PageDown => Some(ReplayCmd::Seek(-10.0)),
                KeyCode::Home => Some(ReplayCmd::Seek(-f64::INFINITY)),
                KeyCode::Char('>') => Some(ReplayCmd::Speed(2.0)),
                KeyCode::Char('<') => Some(ReplayCmd::Speed(0.5)),
                _ => None,
            };
            if let Some(r) = replay {
                return Some(Action::Replay(r));
            }
            if matches!(
                key.code,
                KeyCode::Enter
                    | KeyCode::Char(
                        's' | 'S' | 'c' | 'g' | 'n' | 'r' | 'R' | 'H' | 'L' | 'K' | 'J'
                    )
            ) && self.editor.input.is_none()
            {
                self.status = Some(Note::Refused(
                    "replaying a recording: there is no twin to command".into(),
                ));
                return None;
            }
        }
        let action = match key.code {
            KeyCode::Char('q') => {
                self.quit = true;
                None
            }
            KeyCode::Char('?') => {
                self.help = true;
                None
            }
            KeyCode::Tab => {
                self.view = match self.view {
                    View::Overview => View::Loop,
                    View::Loop => View::Overview,
                };
                None
            }
            KeyCode::Char('1') => {
                self.view = View::Overview;
                None
            }
            KeyCode::Char('2') => {
                self.view = View::Loop;
                None
            }
            KeyCode::Char('a') => {
                self.editor.toggle_axis();
                None
            }
            KeyCode::Char('y') => {
                self.editor.axis = Axis::Yaw;
                None
            }
            KeyCode::Char('p') => {
                self.editor.axis = Axis::Pitch;
                None
            }
            KeyCode::Up | KeyCode::Char('k') => {
                self.editor.select(-1);
                None
            }
            KeyCode::Down | KeyCode::Char('j') => {
                self.editor.select(1);
                None
            }
            KeyCode::Char('+' | '=') => {
                self.editor.nudge(live, 1.01);
                None
            }
            KeyCode::Char('-' | '_') => {
                self.editor.nudge(live, 1.0 / 1.01);
                None
            }
            KeyCode::Char(']') => {
                self.editor.nudge(live, 1.10);
                None
            }
            KeyCode::Char('[') => {
                self.editor.nudge(live, 1.0 / 1.10);
                None
            }
            KeyCode::Char('e') => {
                self.editor.start_typing();
                None
            }
            KeyCode::Enter => self
                .editor
                .commit(live)
                .map(|(a, g)| Action::SendGains(a, g)),
            KeyCode::Esc => {
                self.editor.cancel();
                None
            }
            KeyCode::Char('u') => {
                self.in_px = !self.in_px;
                None
            }
            KeyCode::Left | KeyCode::Char('H') => self.move_aim(-AIM_STEP_CM, 0.0),
            KeyCode::Right | KeyCode::Char('L') => self.move_aim(AIM_STEP_CM, 0.0),
            KeyCode::Char('K') | KeyCode::PageUp => self.move_aim(0.0, AIM_STEP_CM),
            KeyCode::Char('J') | KeyCode::PageDown => self.move_aim(0.0, -AIM_STEP_CM),
            KeyCode::Char('c') => {
                let centre = self.config().screen.centre_cm();
                Some(Action::SendAim(AimPoint {
                    x_cm: centre,
                    y_cm: centre,
                }))
            }
            KeyCode::Char('g') => {
                self.aim_input = Some(String::new());
                self.status = Some(Note::Info("aim at x y (cm): ".into()));
                None
            }
            KeyCode::Char('s') => Some(Action::SendStep(axis, STEP_CM)),
            KeyCode::Char('S') => Some(Action::SendStep(axis, -STEP_CM)),
            KeyCode::Char(' ') => Some(Action::Run(
                if self.mode() == Some(Mode::Paused) {
                    RunAction::Resume
                } else {
                    RunAction::Pause
                },
                None,
            )),
            KeyCode::Char('n') => Some(Action::Run(RunAction::StepOnce, Some(100))),
            KeyCode::Char('R') => Some(Action::ToggleRecording),
            KeyCode::Char('r') => Some(Action::Run(RunAction::Reset, None)),
            _ => {
                self.dirty = false;
                None
            }
        };
        self.refresh_previews();
        action
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixture;

    fn key(c: KeyCode) -> KeyEvent {
        KeyEvent::new(c, KeyModifiers::NONE)
    }

    fn type_keys(app: &mut App, text: &str) -> Vec<Action> {
        text.chars()
            .filter_map(|c| app.handle_key(key(KeyCode::Char(c))))
            .collect()
    }

    #[test]
    fn typing_a_gain_and_enter_sends_it_to_the_twin() {
        let mut app = fixture::app(Instant::now());
        assert!(
            type_keys(&mut app, "e0.05").is_empty(),
            "nothing sent while typing"
        );
        let sent = app.handle_key(key(KeyCode::Enter));
        let expected = Gains {
            kp: 0.05,
            ..Gains::PAPER_TUNED
        };
        assert_eq!(sent, Some(Action::SendGains(Axis::Yaw, expected)));
        // The preview follows what was typed.
        let p = app.previews[0]
            .as_ref()
            .and_then(|p| p.as_ref().ok())
            .expect("preview");
        assert_eq!(p.gains, expected);
    }

    #[test]
    fn nudging_pitch_kd_and_escape_sends_nothing() {
        let mut app = fixture::app(Instant::now());
        type_keys(&mut app, "p");
        app.handle_key(key(KeyCode::Down));
        app.handle_key(key(KeyCode::Down));
        assert_eq!(app.editor.field, crate::editor::Field::Kd);
        type_keys(&mut app, "]]-");
        let g = app.editor.gains(Axis::Pitch, app.live_gains(Axis::Pitch));
        assert!((g.kd - 0.0016 * 1.1 * 1.1 / 1.01).abs() < 1e-12, "{}", g.kd);
        app.handle_key(key(KeyCode::Esc));
        assert_eq!(app.handle_key(key(KeyCode::Enter)), None);
    }

    #[test]
    fn invalid_entries_are_refused_in_the_editor() {
        let mut app = fixture::app(Instant::now());
        type_keys(&mut app, "e-");
        assert_eq!(app.handle_key(key(KeyCode::Enter)), None);
        assert!(matches!(&app.editor.note, Some(Note::Refused(m)) if m.contains("not a number")));
        app.handle_key(key(KeyCode::Backspace));
        type_keys(&mut app, "1e9x");
        assert!(matches!(&app.editor.note, Some(Note::Refused(m)) if m.contains("`x`")));
    }

    #[test]
    fn a_rejected_command_is_shown_and_an_accepted_one_goes_live() {
        let mut app = fixture::app(Instant::now());
        type_keys(&mut app, "]");
        let Some(Action::SendGains(axis, g)) = app.handle_key(key(KeyCode::Enter)) else {
            panic!("gains sent");
        };
        app.on_bus(
            BusEvent::Reply(Asked::Gains(axis), Err("kp = 9: too much".into())),
            Instant::now(),
        );
        assert_eq!(
            app.editor.note,
            Some(Note::Refused(
                "refused by the twin: kp = 9: too much".into()
            ))
        );
        assert_eq!(app.live_gains(axis), Gains::PAPER_TUNED, "nothing changed");
        let reply = serde_json::json!({"ok": true, "axis": "yaw", "gains": g});
        app.on_bus(
            BusEvent::Reply(Asked::Gains(axis), Ok(reply)),
            Instant::now(),
        );
        assert_eq!(app.live_gains(axis), g);
        assert_eq!(app.editor.pending(axis, g), None);
    }

    #[test]
    fn gains_changed_by_someone_else_appear() {
        let mut app = fixture::app(Instant::now());
        let mut config = fixture::paper();
        config.pitch.gains.kp = 0.02;
        app.on_bus(
            BusEvent::Info(Box::new(fixture::info(&config, 2.0))),
            Instant::now(),
        );
        assert_eq!(app.live_gains(Axis::Pitch).kp, 0.02);
        let p = app.previews[1]
            .as_ref()
            .and_then(|p| p.as_ref().ok())
            .expect("preview");
        assert_eq!(p.gains.kp, 0.02, "the preview is of the new live gains");
    }

    #[test]
    fn aim_keys_move_the_aim_point_and_steps_go_to_the_edited_axis() {
        let mut app = fixture::app(Instant::now());
        let a = app.aim();
        assert_eq!(
            app.handle_key(key(KeyCode::Right)),
            Some(Action::SendAim(AimPoint {
                x_cm: a.x_cm + AIM_STEP_CM,
                y_cm: a.y_cm
            }))
        );
        type_keys(&mut app, "p");
        assert_eq!(
            type_keys(&mut app, "S"),
            vec![Action::SendStep(Axis::Pitch, -STEP_CM)]
        );
        assert_eq!(
            type_keys(&mut app, " "),
            vec![Action::Run(RunAction::Pause, None)]
        );
        // The aim point never leaves the screen.
        let mut far = app.clone();
        if let Some(s) = &mut far.state {
            s.yaw.aim_cm = 30.3;
        }
        assert_eq!(
            far.handle_key(key(KeyCode::Right)),
            Some(Action::SendAim(AimPoint {
                x_cm: 30.3,
                y_cm: a.y_cm
            }))
        );
    }

    #[test]
    fn typed_coordinates_move_the_aim_point_and_bad_ones_are_refused() {
        let mut app = fixture::app(Instant::now());
        assert!(type_keys(&mut app, "g20 10.5").is_empty());
        assert_eq!(
            app.handle_key(key(KeyCode::Enter)),
            Some(Action::SendAim(AimPoint {
                x_cm: 20.0,
                y_cm: 10.5
            }))
        );
        type_keys(&mut app, "g40 1");
        assert_eq!(app.handle_key(key(KeyCode::Enter)), None);
        assert!(
            matches!(&app.status, Some(Note::Refused(m)) if m.contains("x = 40")),
            "{:?}",
            app.status
        );
        app.handle_key(key(KeyCode::Esc));
        type_keys(&mut app, "g5");
        assert_eq!(
            app.handle_key(key(KeyCode::Enter)),
            None,
            "one number is not a point"
        );
    }

    #[test]
    fn in_a_replay_keys_drive_the_player_and_commands_are_refused() {
        let mut app = fixture::app(Instant::now());
        app.replay = Some(ReplayStatus {
            name: "sample.mcap".into(),
            position_s: 1.0,
            duration_s: 10.0,
            playing: true,
            speed: 1.0,
        });
        assert_eq!(
            type_keys(&mut app, " "),
            vec![Action::Replay(ReplayCmd::Toggle)]
        );
        assert_eq!(
            app.handle_key(key(KeyCode::Left)),
            Some(Action::Replay(ReplayCmd::Seek(-1.0)))
        );
        assert_eq!(
            type_keys(&mut app, ">"),
            vec![Action::Replay(ReplayCmd::Speed(2.0))]
        );
        assert!(type_keys(&mut app, "s").is_empty());
        assert!(matches!(&app.status, Some(Note::Refused(m)) if m.contains("no twin")));
        // The editor still previews.
        type_keys(&mut app, "]");
        assert!(
            app.editor
                .pending(Axis::Yaw, app.live_gains(Axis::Yaw))
                .is_some()
        );
    }

    #[test]
    fn r_asks_to_record() {
        let mut app = fixture::app(Instant::now());
        assert_eq!(type_keys(&mut app, "R"), vec![Action::ToggleRecording]);
    }

    #[test]
    fn ctrl_c_and_q_quit() {
        let mut app = fixture::app(Instant::now());
        app.handle_key(KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL));
        assert!(app.quit);
        let mut app = fixture::app(Instant::now());
        type_keys(&mut app, "q");
        assert!(app.quit);
    }

    #[test]
    fn the_real_time_factor_is_measured_on_arrivals() {
        // The fixture's states arrive exactly in real time.
        let app = fixture::app(Instant::now());
        let rtf = app.rtf.expect("measured");
        assert!((rtf - 1.0).abs() < 1e-6, "{rtf}");
    }
}
