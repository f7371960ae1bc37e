//! The parameter file's types, one module per section of the file: the
//! bottom of the crate, which every other module reads. Parameters of the
//! gimbal, its screen and its controllers, with Table I of
//! the paper as the default, and their TOML form.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use thiserror::Error;

pub mod base;
pub mod gains;
pub mod gimbal;
pub mod guard;
pub mod plant;
pub mod screen;
pub mod sim;

pub use gains::{Gains, MAX_N};
pub use plant::PlantParams;
pub use screen::ScreenParams;

/// One of the two gimbal axes.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    /// Outer gimbal, moves the dot horizontally (x).
    Yaw,
    /// Inner gimbal, moves the dot vertically (y).
    Pitch,
}

impl Axis {
    /// Both axes, yaw first.
    pub const ALL: [Axis; 2] = [Axis::Yaw, Axis::Pitch];

    /// The lowercase name used on the command line and on the bus.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Axis::Yaw => "yaw",
            Axis::Pitch => "pitch",
        }
    }
}

impl fmt::Display for Axis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An axis name that is neither `yaw` nor `pitch`.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("unknown axis `{0}` (expected `yaw` or `pitch`)")]
pub struct UnknownAxis(pub String);

impl FromStr for Axis {
    type Err = UnknownAxis;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "yaw" => Ok(Axis::Yaw),
            "pitch" => Ok(Axis::Pitch),
            other => Err(UnknownAxis(other.to_owned())),
        }
    }
}

/// Everything the twin needs to know about one axis.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct AxisConfig {
    /// Plant parameters.
    pub plant: PlantParams,
    /// Controller gains; the paper's tuned set when left out.
    #[serde(default)]
    pub gains: Gains,
    /// How well the plant's parameters are known; exact when left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plant_std: Option<plant::PlantStd>,
    /// Correlations between the uncertain parameters; independent when
    /// left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plant_corr: Option<plant::PlantCorr>,
}

impl AxisConfig {
    /// How well the plant is known: `plant_std` with `plant_corr` in it
    /// (exact when neither is given).
    #[must_use]
    pub fn known(&self) -> plant::PlantStd {
        let mut std = self.plant_std.unwrap_or_default();
        std.corr = self.plant_corr.unwrap_or_default();
        std
    }
}

/// The whole parameter file: screen and both axes.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Screen and camera; the paper's when left out.
    #[serde(default)]
    pub screen: ScreenParams,
    /// Outer (horizontal) axis.
    pub yaw: AxisConfig,
    /// Inner (vertical) axis.
    pub pitch: AxisConfig,
    /// Simulation profile and sampling; the `paper` profile when left out.
    #[serde(default)]
    pub sim: sim::SimParams,
    /// What a gain change must keep before it reaches a loop; the defaults
    /// when left out.
    #[serde(default)]
    pub guard: guard::GuardParams,
    /// How the base moves; still when left out.
    #[serde(default)]
    pub base: base::BaseParams,
    /// The gimbals' bodies and the gear convention of the coupled model
    /// (used when the base moves); the paper's (no bodies) when left out.
    #[serde(default)]
    pub gimbal: gimbal::GimbalParams,
}

/// The parameter file shipped as `config/paper.toml`.
pub const PAPER_TOML: &str = include_str!("../../../config/paper.toml");

impl Config {
    /// The configuration of one axis.
    #[must_use]
    pub fn axis(&self, axis: Axis) -> &AxisConfig {
        match axis {
            Axis::Yaw => &self.yaw,
            Axis::Pitch => &self.pitch,
        }
    }

    /// The configuration of one axis, mutably.
    pub fn axis_mut(&mut self, axis: Axis) -> &mut AxisConfig {
        match axis {
            Axis::Yaw => &mut self.yaw,
            Axis::Pitch => &mut self.pitch,
        }
    }

    /// Parses and checks a TOML parameter file; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| {
            let at = e.span().map(|s| s.start);
            ConfigError::Parse {
                origin: origin.to_owned(),
                line: at.map(|at| line_of(text, at)),
                table: at.and_then(|at| table_at(text, at)),
                message: e.message().trim().to_owned(),
            }
        })?;
        config.validate().map_err(|e| ConfigError::Invalid {
            origin: origin.to_owned(),
            error: e,
        })?;
        Ok(config)
    }

    /// Checks every value, naming the first bad one by its TOML path.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        self.screen.validate().map_err(|e| e.within("screen"))?;
        self.sim.resolve()?;
        self.guard.validate().map_err(|e| e.within("guard"))?;
        self.base
            .profile
            .validate()
            .map_err(|e| e.within("base.profile"))?;
        for axis in Axis::ALL {
            let a = self.axis(axis);
            a.plant
                .validate()
                .map_err(|e| e.within(&format!("{axis}.plant")))?;
            a.gains
                .validate()
                .map_err(|e| e.within(&format!("{axis}.gains")))?;
            if let Some(std) = &a.plant_std {
                std.validate()
                    .map_err(|e| e.within(&format!("{axis}.plant_std")))?;
            }
            if let Some(corr) = &a.plant_corr {
                let table = format!("{axis}.plant_corr");
                corr.validate(&a.plant_std.unwrap_or_default())
                    .map_err(|e| {
                        if e.key.is_empty() {
                            InvalidValue {
                                key: table.clone(),
                                ..e
                            }
                        } else {
                            e.within(&table)
                        }
                    })?;
            }
        }
        // The bodies against each drive's lumped inertia (keys `gimbal.*`).
        self.gimbal.bodies(&self.yaw.plant, &self.pitch.plant)?;
        Ok(())
    }
}

fn line_of(text: &str, at: usize) -> usize {
    text.as_bytes()
        .iter()
        .take(at)
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// The `[table]` header in force at byte `at` (the line holding `at`
/// included, since a table's own errors point at its header).
fn table_at(text: &str, at: usize) -> Option<String> {
    let end = text
        .get(at..)
        .and_then(|rest| rest.find('\n'))
        .map_or(text.len(), |i| at + i);
    text.get(..end)
        .unwrap_or(text)
        .lines()
        .rev()
        .map(str::trim_start)
        .find(|l| l.starts_with('['))
        .and_then(|l| l.split(']').next())
        .map(|l| l.trim_start_matches('[').trim().to_owned())
}

/// A value that is out of its allowed range.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{key} = {value}: {reason}")]
pub struct InvalidValue {
    /// Dotted path of the key, e.g. `yaw.plant.ra_ohm`.
    pub key: String,
    /// The offending value.
    pub value: f64,
    /// What is wrong with it.
    pub reason: &'static str,
}

impl InvalidValue {
    fn within(mut self, table: &str) -> Self {
        self.key = format!("{table}.{}", self.key);
        self
    }
}

fn positive(key: &str, v: f64) -> Result<(), InvalidValue> {
    let reason = if !v.is_finite() {
        "must be a finite number"
    } else if v <= 0.0 {
        "must be positive"
    } else {
        return Ok(());
    };
    Err(InvalidValue {
        key: key.to_owned(),
        value: v,
        reason,
    })
}

fn non_negative(key: &str, v: f64) -> Result<(), InvalidValue> {
    let reason = if !v.is_finite() {
        "must be a finite number"
    } else if v < 0.0 {
        "must not be negative"
    } else {
        return Ok(());
    };
    Err(InvalidValue {
        key: key.to_owned(),
        value: v,
        reason,
    })
}

/// A parameter file that cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    /// Not valid TOML, or keys missing, unknown or of the wrong type.
    #[error("{origin}{}{}: {message}", line.map(|l| format!(":{l}")).unwrap_or_default(), table.as_ref().map(|t| format!(" [{t}]")).unwrap_or_default())]
    Parse {
        /// The file (or other source) it came from.
        origin: String,
        /// Line of the problem, 1-based, when known.
        line: Option<usize>,
        /// Table the problem is in, when known.
        table: Option<String>,
        /// What the TOML reader said.
        message: String,
    },
    /// Well-formed, but a value is out of range.
    #[error("{origin}: {error}")]
    Invalid {
        /// The file (or other source) it came from.
        origin: String,
        /// The bad value.
        error: InvalidValue,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_file_is_table_one() {
        let c = Config::from_toml(PAPER_TOML, "paper.toml").expect("paper.toml parses");
        assert_eq!(c, Config::default());
        assert_eq!(c.yaw.plant, PlantParams::PAPER);
        assert_eq!(c.pitch.gains, Gains::PAPER_TUNED);
    }

    #[test]
    fn derived_time_constants_match_table_one() {
        // Table I: tau_e = 1.1 ms, tau_m = 3.1 ms (rounded in the paper).
        let p = PlantParams::PAPER;
        assert!((p.tau_e_s() - 1.1e-3).abs() < 0.05e-3);
        assert!((p.tau_m_s() - 3.1e-3).abs() < 0.05e-3);
    }

    #[test]
    fn unknown_key_is_named_with_file_and_line() {
        let text = PAPER_TOML.replacen("ra_ohm", "ra_ohms", 1);
        let e = Config::from_toml(&text, "x.toml").expect_err("unknown key");
        let msg = e.to_string();
        assert!(msg.starts_with("x.toml:"), "{msg}");
        assert!(msg.contains("ra_ohms"), "{msg}");
        assert!(msg.contains("[yaw.plant]"), "{msg}");
    }

    #[test]
    fn missing_key_is_named() {
        let text: String = PAPER_TOML
            .lines()
            .filter(|l| !l.starts_with("kb_v_s_per_rad"))
            .map(|l| format!("{l}\n"))
            .collect();
        let msg = Config::from_toml(&text, "x.toml")
            .expect_err("missing")
            .to_string();
        assert!(msg.contains("kb_v_s_per_rad"), "{msg}");
        assert!(msg.contains("x.toml"), "{msg}");
    }

    #[test]
    fn non_positive_and_non_finite_values_are_refused() {
        for (from, to) in [
            ("ra_ohm = 1.3", "ra_ohm = -1.3"),
            ("ra_ohm = 1.3", "ra_ohm = nan"),
            ("ra_ohm = 1.3", "ra_ohm = 0.0"),
        ] {
            let text = PAPER_TOML.replacen(from, to, 1);
            let msg = Config::from_toml(&text, "x.toml")
                .expect_err("bad value")
                .to_string();
            assert!(msg.contains("x.toml: yaw.plant.ra_ohm"), "{msg}");
        }
        let text = PAPER_TOML.replacen("distance_m = 3.6", "distance_m = inf", 1);
        let msg = Config::from_toml(&text, "x.toml")
            .expect_err("inf")
            .to_string();
        assert!(msg.contains("screen.distance_m"), "{msg}");
    }

    #[test]
    fn missing_key_names_its_own_table() {
        let text = "[sim]   # comment\nprofile = \"paper\"\n[yaw.plant]\n";
        let msg = Config::from_toml(text, "x.toml")
            .expect_err("missing")
            .to_string();
        assert!(msg.contains("[yaw.plant]"), "{msg}");
        let text = PAPER_TOML.replacen("profile = \"paper\"", "profile = \"fast\"", 1);
        let msg = Config::from_toml(&text, "x.toml")
            .expect_err("variant")
            .to_string();
        assert!(msg.contains("[sim]: unknown variant `fast`"), "{msg}");
    }

    #[test]
    fn wrong_type_is_refused() {
        let text = PAPER_TOML.replacen("gear_ratio = 90.0", "gear_ratio = \"ninety\"", 1);
        let msg = Config::from_toml(&text, "x.toml")
            .expect_err("type")
            .to_string();
        assert!(msg.contains("[yaw.plant]"), "{msg}");
    }

    #[test]
    fn gains_must_be_usable() {
        assert!(Gains::PAPER_TUNED.validate().is_ok());
        assert!(Gains::PAPER_HARDWARE.validate().is_ok());
        let bad = [
            Gains {
                kp: f64::NAN,
                ..Gains::PAPER_TUNED
            },
            Gains {
                ki: -1.0,
                ..Gains::PAPER_TUNED
            },
            Gains {
                n: 0.0,
                ..Gains::PAPER_TUNED
            },
            Gains {
                kd: f64::INFINITY,
                ..Gains::PAPER_TUNED
            },
            Gains {
                kp: 0.0,
                ki: 0.0,
                kd: 0.0,
                n: 1.0,
            },
            // A spurious gain crossover at 0.56 Hz in the analysis.
            Gains {
                n: 1e12,
                ..Gains::PAPER_TUNED
            },
        ];
        for g in bad {
            assert!(g.validate().is_err(), "{g:?} accepted");
        }
        let fastest = Gains {
            n: MAX_N,
            ..Gains::PAPER_TUNED
        };
        assert!(fastest.validate().is_ok());
    }

    #[test]
    fn axis_names_round_trip() {
        for a in Axis::ALL {
            assert_eq!(a.name().parse::<Axis>(), Ok(a));
        }
        assert_eq!("roll".parse::<Axis>(), Err(UnknownAxis("roll".into())));
    }
}
