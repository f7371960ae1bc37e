//! The `[yaw.gains]` and `[pitch.gains]` tables: the PIDF controller's gains.

use serde::{Deserialize, Serialize};

use super::{InvalidValue, non_negative, positive};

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
