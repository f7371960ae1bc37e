//! What a key does: typing an aim point or a gain, the replay's player,
//! and the commands of the main views.

use crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use laser_bus::{AimPoint, Mode, RunAction};
use twin::Axis;

use super::player::ReplayCmd;
use super::{AIM_STEP_CM, Action, App, STEP_CM, View};
use crate::editor::Note;

impl App {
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

    /// Gains sent where edits go.
    fn send_gains(&self, axis: Axis, gains: twin::Gains) -> Action {
        match self.target {
            super::Target::Twin => Action::SendGains(axis, gains),
            super::Target::Hardware => Action::SendHwGains(axis, gains),
        }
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
        if self.aim_input.is_some() {
            return self.aim_key(key);
        }
        if self.editor.input.is_some() {
            let action = self.typing_key(key.code);
            self.refresh_previews();
            return action;
        }
        if self.fleet.is_some() {
            self.fleet_key(key.code);
            return None;
        }
        if self.help || self.show_changes {
            self.help = false;
            self.show_changes = false;
            return None;
        }
        if self.replay.is_some() {
            if let Some(cmd) = replay_cmd(key.code) {
                return Some(Action::Replay(cmd));
            }
            if commands_the_twin(key.code) {
                self.status = Some(Note::Refused(
                    "replaying a recording: there is no twin to command".into(),
                ));
                return None;
            }
        }
        let action = if self.view_key(key.code) || self.edit_key(key.code) {
            None
        } else {
            self.twin_key(key.code)
        };
        self.refresh_previews();
        action
    }

    /// A key while a gain is being typed (`e`).
    fn typing_key(&mut self, code: KeyCode) -> Option<Action> {
        let live = self.live_gains(self.editor.axis);
        match code {
            KeyCode::Enter => self.editor.commit(live).map(|(a, g)| self.send_gains(a, g)),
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
        }
    }

    /// Keys that change what is shown; whether `code` was one.
    fn view_key(&mut self, code: KeyCode) -> bool {
        match code {
            KeyCode::Char('q') => self.quit = true,
            KeyCode::Char('?') => self.help = true,
            KeyCode::Char('w') => self.show_changes = true,
            KeyCode::Char('f') if self.replay.is_some() => {
                self.status = Some(Note::Refused(
                    "replaying a recording of one unit (--unit picks another)".into(),
                ));
            }
            KeyCode::Char('f') => self.open_fleet(std::time::Instant::now()),
            KeyCode::Tab => {
                self.view = match self.view {
                    View::Overview => View::Loop,
                    View::Loop => View::Camera,
                    View::Camera => View::Overview,
                };
            }
            KeyCode::Char('1') => self.view = View::Overview,
            KeyCode::Char('2') => self.view = View::Loop,
            KeyCode::Char('3') => self.view = View::Camera,
            KeyCode::Char('u') => self.in_px = !self.in_px,
            _ => return false,
        }
        true
    }

    /// Keys that edit gains without sending them; whether `code` was one.
    fn edit_key(&mut self, code: KeyCode) -> bool {
        let live = self.live_gains(self.editor.axis);
        match code {
            KeyCode::Char('a') => self.editor.toggle_axis(),
            KeyCode::Char('y') => self.editor.axis = Axis::Yaw,
            KeyCode::Char('p') => self.editor.axis = Axis::Pitch,
            KeyCode::Up | KeyCode::Char('k') => self.editor.select(-1),
            KeyCode::Down | KeyCode::Char('j') => self.editor.select(1),
            KeyCode::Char('+' | '=') => self.editor.nudge(live, 1.01),
            KeyCode::Char('-' | '_') => self.editor.nudge(live, 1.0 / 1.01),
            KeyCode::Char(']') => self.editor.nudge(live, 1.10),
            KeyCode::Char('[') => self.editor.nudge(live, 1.0 / 1.10),
            KeyCode::Char('e') => self.editor.start_typing(),
            KeyCode::Char('t') => self.tune(),
            KeyCode::Char('P') => self.save_pictures(),
            KeyCode::Esc => self.editor.cancel(),
            _ => return false,
        }
        true
    }

    /// Keys that command the twin: gains, aim point, steps, run. Any other
    /// key does nothing and needs no redraw.
    fn twin_key(&mut self, code: KeyCode) -> Option<Action> {
        let axis = self.editor.axis;
        match code {
            KeyCode::Enter => self
                .editor
                .commit(self.live_gains(axis))
                .map(|(a, g)| self.send_gains(a, g)),
            KeyCode::Char('h') => {
                self.toggle_target();
                None
            }
            KeyCode::Left | KeyCode::Char('H') => self.move_aim(-AIM_STEP_CM, 0.0),
            KeyCode::Right | KeyCode::Char('L') => self.move_aim(AIM_STEP_CM, 0.0),
            KeyCode::Char('K') | KeyCode::PageUp => self.move_aim(0.0, AIM_STEP_CM),
            KeyCode::Char('J') | KeyCode::PageDown => self.move_aim(0.0, -AIM_STEP_CM),
            KeyCode::Char('c') => {
                let center = self.config().screen.center_cm();
                Some(Action::SendAim(AimPoint {
                    x_cm: center,
                    y_cm: center,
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
            KeyCode::Char('x') => Some(Action::Excite(axis)),
            KeyCode::Char('X') => Some(Action::StopExcite),
            KeyCode::Char('l') => Some(Action::Lock(if self.holds_lock() {
                laser_bus::lock::LockAction::Release
            } else {
                laser_bus::lock::LockAction::Take
            })),
            KeyCode::Char('r') => Some(Action::Run(RunAction::Reset, None)),
            _ => {
                self.dirty = false;
                None
            }
        }
    }
}

/// What a key asks of the player of a recording.
fn replay_cmd(code: KeyCode) -> Option<ReplayCmd> {
    match code {
        KeyCode::Char(' ') => Some(ReplayCmd::Toggle),
        KeyCode::Left => Some(ReplayCmd::Seek(-1.0)),
        KeyCode::Right => Some(ReplayCmd::Seek(1.0)),
        KeyCode::PageUp => Some(ReplayCmd::Seek(10.0)),
        KeyCode::PageDown => Some(ReplayCmd::Seek(-10.0)),
        KeyCode::Home => Some(ReplayCmd::Seek(-f64::INFINITY)),
        KeyCode::Char('>') => Some(ReplayCmd::Speed(2.0)),
        KeyCode::Char('<') => Some(ReplayCmd::Speed(0.5)),
        _ => None,
    }
}

/// Whether a key commands the twin (refused in a replay).
fn commands_the_twin(code: KeyCode) -> bool {
    matches!(
        code,
        KeyCode::Enter
            | KeyCode::Char(
                's' | 'S'
                    | 'c'
                    | 'g'
                    | 'n'
                    | 'r'
                    | 'R'
                    | 'H'
                    | 'L'
                    | 'K'
                    | 'J'
                    | 'h'
                    | 'x'
                    | 'X'
                    | 'l'
            )
    )
}
