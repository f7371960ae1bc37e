//! Every key expression of the bus, built in one place.
//!
//! All keys of one gimbal live under `laser/<unit>`, so that several gimbals
//! can share one Zenoh network.

use std::fmt;

use thiserror::Error;

use twin::params::Axis;

/// The unit name used when none is given.
pub const DEFAULT_UNIT: &str = "gm6";

/// The first chunk of every key.
pub const ROOT: &str = "laser";

/// A unit name that cannot be one chunk of a key expression.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error(
    "invalid unit name `{0}`: use letters, digits, `-`, `_` or `.` (no `/`, `*`, `$`, `?`, `#` or spaces)"
)]
pub struct BadUnit(pub String);

/// Whether `s` can be one plain chunk of a key: letters, digits, `-`,
/// `_`, `.` (no wildcard, no `/`, no `$`).
#[must_use]
pub fn is_plain_chunk(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}

/// A command's key for the Zenoh account `user`: `<key>/by/<user>`. The
/// router's policy lets only that account query it, so the server takes
/// the author from it (`zenoh:<user>`) rather than from the request.
/// `None` when `user` cannot be one chunk of a key.
#[must_use]
pub fn by_user(key: &str, user: &str) -> Option<String> {
    is_plain_chunk(user).then(|| format!("{key}/by/{user}"))
}

/// `<key>/by/*`: what a server declares to take a command from every
/// account on its own key.
#[must_use]
pub fn by_anyone(key: &str) -> String {
    format!("{key}/by/*")
}

/// The account a query on `<key>/by/<user>` comes from: its last chunk,
/// when that is a plain name (a wildcard names nobody).
#[must_use]
pub fn author_of(key: &str) -> Option<&str> {
    let (_, user) = key.rsplit_once("/by/")?;
    is_plain_chunk(user).then_some(user)
}

/// The queryables that take commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Command {
    /// `cmd/gains`: new controller gains for one axis.
    Gains,
    /// `cmd/aim`: move the aim point.
    Aim,
    /// `cmd/step`: a step of the aim point of one axis.
    Step,
    /// `cmd/run`: pause, resume, reset, single step.
    Run,
    /// `cmd/params`: load a whole parameter set.
    Params,
    /// `cmd/tune`: PIDF gains proposed for one axis (nothing changes).
    Tune,
    /// `cmd/base`: how the base moves.
    Base,
    /// `cmd/excite`: start or stop an excitation experiment.
    Excite,
    /// `cmd/lock`: take, release or show the gain lock.
    Lock,
}

impl Command {
    /// Every command.
    pub const ALL: [Command; 9] = [
        Command::Gains,
        Command::Aim,
        Command::Step,
        Command::Run,
        Command::Params,
        Command::Tune,
        Command::Base,
        Command::Excite,
        Command::Lock,
    ];

    /// The last chunk of the command's key.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Command::Gains => "gains",
            Command::Aim => "aim",
            Command::Step => "step",
            Command::Run => "run",
            Command::Params => "params",
            Command::Tune => "tune",
            Command::Base => "base",
            Command::Excite => "excite",
            Command::Lock => "lock",
        }
    }
}

impl fmt::Display for Command {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The keys of one unit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    unit: String,
    prefix: String,
}

impl Keys {
    /// The keys of `unit`, which must be a single plain chunk.
    pub fn new(unit: &str) -> Result<Self, BadUnit> {
        if !is_plain_chunk(unit) {
            return Err(BadUnit(unit.to_owned()));
        }
        Ok(Self {
            unit: unit.to_owned(),
            prefix: format!("{ROOT}/{unit}"),
        })
    }

    /// The unit name.
    #[must_use]
    pub fn unit(&self) -> &str {
        &self.unit
    }

    /// `laser/<unit>`.
    #[must_use]
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// `laser/<unit>/**`: everything of this unit.
    #[must_use]
    pub fn all(&self) -> String {
        format!("{}/**", self.prefix)
    }

    /// `laser/<unit>/twin/state`: the twin's state stream.
    #[must_use]
    pub fn state(&self) -> String {
        format!("{}/twin/state", self.prefix)
    }

    /// `laser/<unit>/twin/info`: the twin's parameters, gains and mode.
    #[must_use]
    pub fn info(&self) -> String {
        format!("{}/twin/info", self.prefix)
    }

    /// `laser/<unit>/twin/analysis/<axis>`.
    #[must_use]
    pub fn analysis(&self, axis: Axis) -> String {
        format!("{}/twin/analysis/{axis}", self.prefix)
    }

    /// `laser/<unit>/twin/analysis/*`: the analyses of both axes.
    #[must_use]
    pub fn analysis_all(&self) -> String {
        format!("{}/twin/analysis/*", self.prefix)
    }

    /// `laser/<unit>/twin/excite`: the excitation running, or the last.
    #[must_use]
    pub fn excite(&self) -> String {
        format!("{}/twin/excite", self.prefix)
    }

    /// `laser/<unit>/twin/frf/<axis>`: a measured frequency response.
    #[must_use]
    pub fn frf(&self, axis: Axis) -> String {
        format!("{}/twin/frf/{axis}", self.prefix)
    }

    /// `laser/<unit>/twin/cmd/<command>`.
    #[must_use]
    pub fn cmd(&self, command: Command) -> String {
        format!("{}/twin/cmd/{command}", self.prefix)
    }

    /// `laser/<unit>/twin/lock`: who holds the gain lock.
    #[must_use]
    pub fn lock(&self) -> String {
        format!("{}/twin/lock", self.prefix)
    }

    /// `laser/<unit>/twin/changes`: the change log, one change a sample.
    #[must_use]
    pub fn changes(&self) -> String {
        format!("{}/twin/changes", self.prefix)
    }

    /// `laser/<unit>/hw/changes`: the hardware commands the bridge
    /// accepted, with their authors.
    #[must_use]
    pub fn hw_changes(&self) -> String {
        format!("{}/hw/changes", self.prefix)
    }

    /// `laser/<unit>/alive/twin`: the twin's liveliness token.
    #[must_use]
    pub fn alive_twin(&self) -> String {
        format!("{}/alive/twin", self.prefix)
    }

    /// `laser/<unit>/hw/amp/<axis>`: an amplifier's telemetry.
    #[must_use]
    pub fn hw_amp(&self, axis: Axis) -> String {
        format!("{}/hw/amp/{axis}", self.prefix)
    }

    /// `laser/<unit>/hw/imu`: an IMU on the platform (the base's rates).
    #[must_use]
    pub fn hw_imu(&self) -> String {
        format!("{}/hw/imu", self.prefix)
    }

    /// `laser/<unit>/hw/camera`: the camera's blob tracker.
    #[must_use]
    pub fn hw_camera(&self) -> String {
        format!("{}/hw/camera", self.prefix)
    }

    /// `laser/<unit>/hw/camera/status`: what `laser camera` says of its
    /// frames every second (counts by reason, latency).
    #[must_use]
    pub fn hw_camera_status(&self) -> String {
        format!("{}/hw/camera/status", self.prefix)
    }

    /// `laser/<unit>/hw/camera/preview`: a small grey picture of what the
    /// camera sees, with the tracker's dot and the screen's outline (only
    /// while something subscribes).
    #[must_use]
    pub fn hw_camera_preview(&self) -> String {
        format!("{}/hw/camera/preview", self.prefix)
    }

    /// `laser/<unit>/hw/camera/truth`: where the virtual webcam drew the
    /// dot in each frame.
    #[must_use]
    pub fn hw_camera_truth(&self) -> String {
        format!("{}/hw/camera/truth", self.prefix)
    }

    /// `laser/<unit>/hw/cmd/gains`: the bridge's queryable that takes new
    /// gains for the real controller, checks them with the guard and
    /// forwards them.
    #[must_use]
    pub fn hw_cmd_gains(&self) -> String {
        format!("{}/hw/cmd/gains", self.prefix)
    }

    /// `laser/<unit>/hw/cmd/aim`: the bridge's queryable that forwards a
    /// new aim point to the real controller.
    #[must_use]
    pub fn hw_cmd_aim(&self) -> String {
        format!("{}/hw/cmd/aim", self.prefix)
    }

    /// `laser/<unit>/hw/controller/gains`: gains the bridge sends to a
    /// controller that speaks Zenoh.
    #[must_use]
    pub fn hw_controller_gains(&self) -> String {
        format!("{}/hw/controller/gains", self.prefix)
    }

    /// `laser/<unit>/hw/controller/aim`: an aim point the bridge sends to a
    /// controller that speaks Zenoh.
    #[must_use]
    pub fn hw_controller_aim(&self) -> String {
        format!("{}/hw/controller/aim", self.prefix)
    }

    /// `laser/<unit>/hw/gains`: the gains in force at the real controller,
    /// as it echoes them.
    #[must_use]
    pub fn hw_gains(&self) -> String {
        format!("{}/hw/gains", self.prefix)
    }

    /// `laser/<unit>/hw/events`: what the bridge's watch of a hardware gain
    /// change decided (kept, or rolled back and why).
    #[must_use]
    pub fn hw_events(&self) -> String {
        format!("{}/hw/events", self.prefix)
    }

    /// `laser/<unit>/hw/**`: all hardware telemetry, with the commands,
    /// gains and events of the real controller.
    #[must_use]
    pub fn hw_all(&self) -> String {
        format!("{}/hw/**", self.prefix)
    }

    /// `laser/<unit>/bridge/status`.
    #[must_use]
    pub fn bridge_status(&self) -> String {
        format!("{}/bridge/status", self.prefix)
    }

    /// `laser/<unit>/bridge/residual`.
    #[must_use]
    pub fn bridge_residual(&self) -> String {
        format!("{}/bridge/residual", self.prefix)
    }

    /// `laser/<unit>/alive/recorder/<id>`: a running recorder (`id`: its
    /// Zenoh id and a number, so that two recorders count as two).
    #[must_use]
    pub fn alive_recorder(&self, id: &str) -> String {
        format!("{}/alive/recorder/{id}", self.prefix)
    }

    /// `laser/<unit>/alive/bridge/<source>`: a live source of the bridge
    /// (`source` is made key-safe).
    #[must_use]
    pub fn alive_bridge(&self, source: &str) -> String {
        let safe: String = source
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        format!("{}/alive/bridge/{safe}", self.prefix)
    }

    /// `laser/<unit>/alive/**`: every liveliness token of the unit.
    #[must_use]
    pub fn alive_all(&self) -> String {
        format!("{}/alive/**", self.prefix)
    }

    /// The axis named by the last chunk of an analysis key.
    #[must_use]
    pub fn analysis_axis(&self, key: &str) -> Option<Axis> {
        let rest = key
            .strip_prefix(&self.prefix)?
            .strip_prefix("/twin/analysis/")?;
        rest.parse().ok()
    }
}

impl Default for Keys {
    fn default() -> Self {
        Self {
            unit: DEFAULT_UNIT.to_owned(),
            prefix: format!("{ROOT}/{DEFAULT_UNIT}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_live_under_the_unit_prefix() {
        let k = Keys::default();
        assert_eq!(k.state(), "laser/gm6/twin/state");
        assert_eq!(k.analysis(Axis::Pitch), "laser/gm6/twin/analysis/pitch");
        assert_eq!(k.cmd(Command::Gains), "laser/gm6/twin/cmd/gains");
        assert_eq!(k.alive_twin(), "laser/gm6/alive/twin");
        assert_eq!(k.hw_cmd_gains(), "laser/gm6/hw/cmd/gains");
        assert_eq!(k.hw_controller_gains(), "laser/gm6/hw/controller/gains");
        assert_eq!(k.hw_gains(), "laser/gm6/hw/gains");
        assert_eq!(k.hw_events(), "laser/gm6/hw/events");
        assert_eq!(
            Keys::new("lab-2").map(|k| k.all()),
            Ok("laser/lab-2/**".into())
        );
    }

    #[test]
    fn an_accounts_command_key_names_it_and_wildcards_name_nobody() {
        let k = Keys::default();
        let key = by_user(&k.cmd(Command::Gains), "ann").expect("a plain name");
        assert_eq!(key, "laser/gm6/twin/cmd/gains/by/ann");
        assert_eq!(author_of(&key), Some("ann"));
        assert_eq!(by_anyone(&k.hw_cmd_aim()), "laser/gm6/hw/cmd/aim/by/*");
        for nobody in [
            "laser/gm6/twin/cmd/gains/by/*",
            "laser/gm6/twin/cmd/gains/by/$*a",
            "laser/gm6/twin/cmd/gains/by/**",
            "laser/gm6/twin/cmd/gains",
        ] {
            assert_eq!(author_of(nobody), None, "{nobody}");
        }
        assert_eq!(by_user("k", "ann smith"), None);
    }

    #[test]
    fn unit_names_that_would_break_keys_are_refused() {
        for bad in ["", "a/b", "*", "gm$6", "x y", "**", "a?b", "a#b"] {
            assert_eq!(Keys::new(bad), Err(BadUnit(bad.into())), "{bad:?}");
        }
    }

    #[test]
    fn analysis_keys_name_their_axis() {
        let k = Keys::default();
        assert_eq!(k.analysis_axis(&k.analysis(Axis::Yaw)), Some(Axis::Yaw));
        assert_eq!(k.analysis_axis("laser/gm6/twin/analysis/roll"), None);
        assert_eq!(k.analysis_axis("laser/other/twin/analysis/yaw"), None);
    }
}
