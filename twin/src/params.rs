//! Parameters of the gimbal, its screen and its controllers, with Table I of
//! the paper as the default, and their TOML form.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// One of the two gimbal axes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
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

/// Physical parameters of one axis: servo amplifier, DC torque motor,
/// gimbal and gear. Defaults are Table I of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlantParams {
    /// Power amplifier gain A0, V/V. Default 3.1.
    pub amp_gain: f64,
    /// Amplifier time constant tau_a, s. Default 0.05.
    pub amp_tau_s: f64,
    /// Amplifier output voltage limit, V; `None` (the default) is unlimited.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub amp_limit_v: Option<f64>,
    /// Armature resistance Ra, ohm. Default 1.3.
    pub ra_ohm: f64,
    /// Armature inductance La, H. Default 1.4e-3.
    pub la_h: f64,
    /// Moment of inertia J of motor and gimbal, kg m^2. Default 1.1e-5.
    pub j_kg_m2: f64,
    /// Back-emf constant kb, V/(rad/s). Default 0.0678.
    pub kb_v_s_per_rad: f64,
    /// Torque constant kt, N m/A. Default 0.0678.
    pub kt_nm_per_a: f64,
    /// Viscous damping b, N m s/rad. Default 0.0016.
    pub b_nm_s_per_rad: f64,
    /// Gear ratio kg from motor speed to laser angle rate. Default 90.
    pub gear_ratio: f64,
}

impl Default for PlantParams {
    fn default() -> Self {
        Self::PAPER
    }
}

impl PlantParams {
    /// Table I of the paper.
    pub const PAPER: Self = Self {
        amp_gain: 3.1,
        amp_tau_s: 0.05,
        amp_limit_v: None,
        ra_ohm: 1.3,
        la_h: 1.4e-3,
        j_kg_m2: 1.1e-5,
        kb_v_s_per_rad: 0.0678,
        kt_nm_per_a: 0.0678,
        b_nm_s_per_rad: 0.0016,
        gear_ratio: 90.0,
    };

    /// Electrical time constant tau_e = La/Ra, s (1.08 ms for Table I).
    #[must_use]
    pub fn tau_e_s(&self) -> f64 {
        self.la_h / self.ra_ohm
    }

    /// Mechanical time constant tau_m = Ra J/(kt kb), s (3.11 ms for Table I).
    #[must_use]
    pub fn tau_m_s(&self) -> f64 {
        self.ra_ohm * self.j_kg_m2 / (self.kt_nm_per_a * self.kb_v_s_per_rad)
    }

    /// Each value with its key, for validation and reports.
    fn fields(&self) -> [(&'static str, Option<f64>); 10] {
        [
            ("amp_gain", Some(self.amp_gain)),
            ("amp_tau_s", Some(self.amp_tau_s)),
            ("amp_limit_v", self.amp_limit_v),
            ("ra_ohm", Some(self.ra_ohm)),
            ("la_h", Some(self.la_h)),
            ("j_kg_m2", Some(self.j_kg_m2)),
            ("kb_v_s_per_rad", Some(self.kb_v_s_per_rad)),
            ("kt_nm_per_a", Some(self.kt_nm_per_a)),
            ("b_nm_s_per_rad", Some(self.b_nm_s_per_rad)),
            ("gear_ratio", Some(self.gear_ratio)),
        ]
    }

    /// Checks that every value is finite and positive.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        for (key, value) in self.fields() {
            if let Some(v) = value {
                positive(key, v)?;
            }
        }
        Ok(())
    }
}

/// The screen the laser points at and the camera that watches it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ScreenParams {
    /// Side of the square screen, cm. Default 30.3.
    pub size_cm: f64,
    /// Camera resolution along each side, px. Default 480.
    pub resolution_px: f64,
    /// Distance from the laser to the screen d, m. Default 3.6.
    pub distance_m: f64,
}

impl Default for ScreenParams {
    fn default() -> Self {
        Self::PAPER
    }
}

impl ScreenParams {
    /// The paper's screen: 30.3 cm, 480 px, 3.6 m away.
    pub const PAPER: Self = Self {
        size_cm: 30.3,
        resolution_px: 480.0,
        distance_m: 3.6,
    };

    /// The centre of the screen (the default aim point), cm.
    #[must_use]
    pub fn centre_cm(&self) -> f64 {
        self.size_cm / 2.0
    }

    /// Centimetres per camera pixel.
    #[must_use]
    pub fn cm_per_px(&self) -> f64 {
        self.size_cm / self.resolution_px
    }

    /// Checks that every value is finite and positive.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        positive("size_cm", self.size_cm)?;
        positive("resolution_px", self.resolution_px)?;
        positive("distance_m", self.distance_m)
    }
}

/// Gains of the PIDF controller `Kp + Ki/s + Kd s/(s/N + 1)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// Proportional gain Kp, V/rad.
    pub kp: f64,
    /// Integral gain Ki, V/(rad s).
    pub ki: f64,
    /// Derivative gain Kd, V s/rad.
    pub kd: f64,
    /// Derivative filter coefficient N, rad/s (the filter pole).
    pub n: f64,
}

impl Default for Gains {
    fn default() -> Self {
        Self::PAPER_TUNED
    }
}

/// Highest derivative filter coefficient N accepted, rad/s: beyond it the
/// loop's polynomials lose the precision the crossings need (N = 1e12
/// gives a spurious gain crossover at 0.56 Hz), and a filter that fast is
/// an ideal derivative for this plant anyway (its poles are below 1e4 rad/s).
pub const MAX_N: f64 = 1e9;

impl Gains {
    /// The paper's tuned gains ("Simulation" column).
    pub const PAPER_TUNED: Self = Self {
        kp: 0.0375,
        ki: 0.139,
        kd: 0.0016,
        n: 343.64,
    };

    /// The gains the paper used on the hardware ("Experiment" column).
    pub const PAPER_HARDWARE: Self = Self {
        kp: 0.033,
        ki: 0.0495,
        kd: 7.59e-4,
        n: 1.0,
    };

    /// Checks that the gains are finite, not negative, N positive, and not
    /// all of Kp, Ki, Kd zero (which would be no controller at all).
    pub fn validate(&self) -> Result<(), InvalidValue> {
        non_negative("kp", self.kp)?;
        non_negative("ki", self.ki)?;
        non_negative("kd", self.kd)?;
        positive("n", self.n)?;
        if self.n > MAX_N {
            return Err(InvalidValue {
                key: "n".into(),
                value: self.n,
                reason: "is above 1e9 rad/s: a derivative filter that fast is an ideal \
                         derivative for this plant, and its analysis loses precision",
            });
        }
        if self.kp == 0.0 && self.ki == 0.0 && self.kd == 0.0 {
            return Err(InvalidValue {
                key: "kp".into(),
                value: 0.0,
                reason: "kp, ki and kd are all zero: at least one must be positive",
            });
        }
        Ok(())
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
    pub sim: crate::sim::SimParams,
    /// What a gain change must keep before it reaches a loop; the defaults
    /// when left out.
    #[serde(default)]
    pub guard: crate::guard::GuardParams,
    /// How the base moves; still when left out.
    #[serde(default)]
    pub base: crate::base::BaseParams,
    /// The gimbals' bodies and the gear convention of the coupled model
    /// (used when the base moves); the paper's (no bodies) when left out.
    #[serde(default)]
    pub gimbal: crate::gimbal::GimbalParams,
}

/// The parameter file shipped as `config/paper.toml`.
pub const PAPER_TOML: &str = include_str!("../../config/paper.toml");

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
