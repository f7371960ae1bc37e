//! The gain editor: pick an axis and a gain, nudge it or type it; the
//! pending value is previewed until it is sent (Enter) or dropped (Esc).

use twin::{Axis, Gains};

/// One of the four PIDF gains.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    /// Proportional gain Kp, V/rad.
    Kp,
    /// Integral gain Ki, V/(rad s).
    Ki,
    /// Derivative gain Kd, V s/rad.
    Kd,
    /// Derivative filter coefficient N, rad/s.
    N,
}

impl Field {
    /// The four, in the editor's order.
    pub const ALL: [Field; 4] = [Field::Kp, Field::Ki, Field::Kd, Field::N];

    /// The label shown.
    #[must_use]
    pub fn label(self) -> &'static str {
        match self {
            Field::Kp => "Kp",
            Field::Ki => "Ki",
            Field::Kd => "Kd",
            Field::N => "N",
        }
    }

    /// The value of this gain in `g`.
    #[must_use]
    pub fn get(self, g: &Gains) -> f64 {
        match self {
            Field::Kp => g.kp,
            Field::Ki => g.ki,
            Field::Kd => g.kd,
            Field::N => g.n,
        }
    }

    /// `g` with this gain set to `v`.
    #[must_use]
    pub fn set(self, mut g: Gains, v: f64) -> Gains {
        match self {
            Field::Kp => g.kp = v,
            Field::Ki => g.ki = v,
            Field::Kd => g.kd = v,
            Field::N => g.n = v,
        }
        g
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// What the editor tells the user about the last thing they did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Note {
    /// Something happened as asked.
    Info(String),
    /// Something was refused, and why.
    Refused(String),
}

/// The editor's state.
#[derive(Debug, Clone, PartialEq)]
pub struct Editor {
    /// The axis being edited.
    pub axis: Axis,
    /// The gain being edited.
    pub field: Field,
    /// Pending gains per axis (`None`: the live ones).
    pending: [Option<Gains>; 2],
    /// The text being typed, when typing.
    pub input: Option<String>,
    /// The last note for the user.
    pub note: Option<Note>,
}

impl Default for Editor {
    fn default() -> Self {
        Self {
            axis: Axis::Yaw,
            field: Field::Kp,
            pending: [None, None],
            input: None,
            note: None,
        }
    }
}

/// Reads a gain typed by the user, checked as the twin would check it.
pub fn parse_gain(field: Field, text: &str, base: Gains) -> Result<Gains, String> {
    let text = text.trim();
    let v: f64 = text
        .parse()
        .map_err(|_| format!("`{text}` is not a number"))?;
    let g = field.set(base, v);
    g.validate().map_err(|e| e.to_string())?;
    Ok(g)
}

impl Editor {
    /// The gains shown for `axis`: pending if any, else `live`.
    #[must_use]
    pub fn gains(&self, axis: Axis, live: Gains) -> Gains {
        self.pending[axis as usize].unwrap_or(live)
    }

    /// The pending gains of `axis`, if they differ from the live ones.
    #[must_use]
    pub fn pending(&self, axis: Axis, live: Gains) -> Option<Gains> {
        self.pending[axis as usize].filter(|g| *g != live)
    }

    /// Selects the next (`+1`) or previous (`-1`) gain.
    pub fn select(&mut self, delta: isize) {
        let n = Field::ALL.len() as isize;
        let i = (self.field.index() as isize + delta).rem_euclid(n);
        self.field = Field::ALL[i as usize];
        self.input = None;
    }

    /// Switches to the other axis.
    pub fn toggle_axis(&mut self) {
        self.axis = match self.axis {
            Axis::Yaw => Axis::Pitch,
            Axis::Pitch => Axis::Yaw,
        };
        self.input = None;
    }

    /// Multiplies the selected gain by `factor` (1.01 for +1 %).
    pub fn nudge(&mut self, live: Gains, factor: f64) {
        let g = self.gains(self.axis, live);
        let v = self.field.get(&g);
        if v == 0.0 {
            self.note = Some(Note::Refused(format!(
                "{} is 0: type a value (e) to change it",
                self.field.label()
            )));
            return;
        }
        let next = self.field.set(g, v * factor);
        match next.validate() {
            Ok(()) => {
                self.pending[self.axis as usize] = Some(next);
                self.note = None;
            }
            Err(e) => self.note = Some(Note::Refused(e.to_string())),
        }
    }

    /// Gains proposed for `axis` (by the tuner): pending, not sent.
    pub fn propose(&mut self, axis: Axis, gains: Gains) {
        self.axis = axis;
        self.input = None;
        self.pending[axis as usize] = Some(gains);
    }

    /// Starts typing a value for the selected gain.
    pub fn start_typing(&mut self) {
        self.input = Some(String::new());
        self.note = None;
    }

    /// A character typed; only what can make a number is taken.
    pub fn type_char(&mut self, c: char, live: Gains) {
        let Some(input) = &mut self.input else { return };
        if c.is_ascii_digit() || matches!(c, '.' | 'e' | 'E' | '-' | '+') {
            input.push(c);
            self.preview_input(live);
        } else {
            self.note = Some(Note::Refused(format!("`{c}` cannot be part of a number")));
        }
    }

    /// Deletes the last character typed.
    pub fn backspace(&mut self, live: Gains) {
        if let Some(input) = &mut self.input {
            input.pop();
            self.preview_input(live);
        }
    }

    /// Makes what is typed pending when it is a valid gain.
    fn preview_input(&mut self, live: Gains) {
        let Some(input) = &self.input else { return };
        if input.is_empty() {
            self.note = None;
            return;
        }
        let base = self.gains(self.axis, live);
        match parse_gain(self.field, input, base) {
            Ok(g) => {
                self.pending[self.axis as usize] = Some(g);
                self.note = None;
            }
            Err(e) => self.note = Some(Note::Refused(e)),
        }
    }

    /// Enter: what to send, if anything. A typed value that is not valid is
    /// refused here and nothing is sent.
    pub fn commit(&mut self, live: Gains) -> Option<(Axis, Gains)> {
        if let Some(input) = self.input.take() {
            let base = self.gains(self.axis, live);
            match parse_gain(self.field, &input, base) {
                Ok(g) => self.pending[self.axis as usize] = Some(g),
                Err(e) => {
                    self.note = Some(Note::Refused(e));
                    self.input = Some(input);
                    return None;
                }
            }
        }
        let Some(g) = self.pending(self.axis, live) else {
            self.note = Some(Note::Info(
                "nothing to send: the gains are the live ones".into(),
            ));
            return None;
        };
        self.note = Some(Note::Info(format!("sending {} gains...", self.axis)));
        Some((self.axis, g))
    }

    /// Drops everything pending, on both axes.
    pub fn clear(&mut self) {
        self.input = None;
        self.pending = [None, None];
    }

    /// Esc: drops what is typed and pending for the axis.
    pub fn cancel(&mut self) {
        self.input = None;
        self.pending[self.axis as usize] = None;
        self.note = Some(Note::Info("cancelled".into()));
    }

    /// The twin accepted gains for `axis`: they are live now.
    pub fn accepted(&mut self, axis: Axis, gains: Gains) {
        if self.pending[axis as usize] == Some(gains) {
            self.pending[axis as usize] = None;
        }
        self.note = Some(Note::Info(format!("{axis} gains accepted")));
    }

    /// The twin refused what was sent.
    pub fn refused(&mut self, why: String) {
        self.note = Some(Note::Refused(format!("refused by the twin: {why}")));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIVE: Gains = Gains::PAPER_TUNED;

    #[test]
    fn nudges_change_the_pending_value_not_the_live_one() {
        let mut e = Editor::default();
        e.nudge(LIVE, 1.10);
        let g = e.gains(Axis::Yaw, LIVE);
        assert!((g.kp - LIVE.kp * 1.10).abs() < 1e-15);
        assert_eq!(
            e.gains(Axis::Pitch, LIVE),
            LIVE,
            "the other axis is untouched"
        );
        e.select(1);
        e.nudge(LIVE, 0.99);
        assert!((e.gains(Axis::Yaw, LIVE).ki - LIVE.ki * 0.99).abs() < 1e-15);
        assert_eq!(e.commit(LIVE).map(|(a, _)| a), Some(Axis::Yaw));
    }

    #[test]
    fn typed_values_become_pending_as_they_parse() {
        let mut e = Editor::default();
        e.start_typing();
        for c in "0.05".chars() {
            e.type_char(c, LIVE);
        }
        assert_eq!(e.gains(Axis::Yaw, LIVE).kp, 0.05);
        assert_eq!(
            e.commit(LIVE),
            Some((Axis::Yaw, Gains { kp: 0.05, ..LIVE }))
        );
        assert_eq!(e.input, None);
    }

    #[test]
    fn invalid_entries_are_refused_with_a_message_and_not_sent() {
        let mut e = Editor::default();
        e.start_typing();
        e.type_char('x', LIVE);
        assert_eq!(
            e.note,
            Some(Note::Refused("`x` cannot be part of a number".into()))
        );
        for c in "-1".chars() {
            e.type_char(c, LIVE);
        }
        assert_eq!(
            e.note,
            Some(Note::Refused("kp = -1: must not be negative".into()))
        );
        assert_eq!(e.commit(LIVE), None, "nothing sent");
        assert_eq!(
            e.input.as_deref(),
            Some("-1"),
            "the entry stays to be fixed"
        );
        e.backspace(LIVE);
        e.backspace(LIVE);
        for c in "1e-".chars() {
            e.type_char(c, LIVE);
        }
        assert_eq!(e.commit(LIVE), None);
        assert_eq!(e.note, Some(Note::Refused("`1e-` is not a number".into())));
        // N must be positive.
        let mut e = Editor {
            field: Field::N,
            ..Editor::default()
        };
        e.start_typing();
        e.type_char('0', LIVE);
        assert_eq!(e.commit(LIVE), None);
    }

    #[test]
    fn escape_drops_the_pending_value_and_a_reply_is_shown() {
        let mut e = Editor::default();
        e.nudge(LIVE, 1.01);
        e.cancel();
        assert_eq!(e.pending(Axis::Yaw, LIVE), None);
        assert_eq!(e.commit(LIVE), None, "nothing pending");
        e.nudge(LIVE, 1.01);
        let (axis, sent) = e.commit(LIVE).expect("pending");
        e.refused("kp = 1: too high".into());
        assert_eq!(
            e.note,
            Some(Note::Refused(
                "refused by the twin: kp = 1: too high".into()
            ))
        );
        e.accepted(axis, sent);
        assert_eq!(e.pending(Axis::Yaw, sent), None);
    }

    #[test]
    fn a_zero_gain_cannot_be_nudged() {
        let live = Gains { ki: 0.0, ..LIVE };
        let mut e = Editor {
            field: Field::Ki,
            ..Editor::default()
        };
        e.nudge(live, 1.1);
        assert!(matches!(e.note, Some(Note::Refused(_))));
        assert_eq!(e.pending(Axis::Yaw, live), None);
    }
}
