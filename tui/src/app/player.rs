//! What the dashboard knows of a recording it replays, and what the user
//! asks of the player (the player itself is [`crate::replay`]).

/// What the user asks of the player.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReplayCmd {
    /// Play or pause.
    Toggle,
    /// Jump by this many seconds (negative: back).
    Seek(f64),
    /// Multiply the speed by this.
    Speed(f64),
}

/// Where the player is.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayStatus {
    /// The file's name.
    pub name: String,
    /// Position in the recording, s.
    pub position_s: f64,
    /// Length of the recording, s.
    pub duration_s: f64,
    /// Playing (else paused).
    pub playing: bool,
    /// Speed factor.
    pub speed: f64,
}
