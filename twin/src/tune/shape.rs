//! The shape of a PIDF, `C(s) = Kp [1 + 1/(Ti s) + Td s/(1 + s Td/alpha)]`
//! with `r = Ti/Td` and `alpha = Td/Tf` fixed: its phase at a frequency
//! depends only on `x = w Td`.

use std::f64::consts::FRAC_PI_2;

use nalgebra::Complex;
use serde::{Deserialize, Serialize};

use crate::params::{Gains, InvalidValue};

/// The ratios that fix a PIDF's shape.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Shape {
    /// Integral time over derivative time, `Ti/Td`.
    pub ti_td: f64,
    /// Derivative time over the filter's time constant, `Td/Tf = N Td`.
    pub td_tf: f64,
}

impl Default for Shape {
    fn default() -> Self {
        Self::PIDTUNE_PAPER
    }
}

impl Shape {
    /// The shape of MATLAB `pidtune`'s answer on the paper's plant (the
    /// paper's tuned gains: `Ti/Td` 6.32, `Td/Tf` 14.66, at most 61.35 deg
    /// of lead).
    pub const PIDTUNE_PAPER: Self = Self {
        ti_td: 6.32,
        td_tf: 14.66,
    };

    /// The shape of a set of gains with all three terms (`None` otherwise).
    #[must_use]
    pub fn of(g: &Gains) -> Option<Self> {
        (g.kp > 0.0 && g.ki > 0.0 && g.kd > 0.0).then(|| {
            let td = g.kd / g.kp;
            Self {
                ti_td: g.kp / g.ki / td,
                td_tf: g.n * td,
            }
        })
    }

    /// Checks that both ratios are finite and positive (and not absurd).
    pub fn validate(&self) -> Result<(), InvalidValue> {
        for (key, v) in [("ti_td", self.ti_td), ("td_tf", self.td_tf)] {
            if !(v.is_finite() && (1e-3..=1e6).contains(&v)) {
                return Err(InvalidValue {
                    key: key.into(),
                    value: v,
                    reason: "must be a finite ratio between 0.001 and 1e6",
                });
            }
        }
        Ok(())
    }

    /// `C(j w)/Kp` at `x = w Td`.
    #[must_use]
    pub fn response(&self, x: f64) -> Complex<f64> {
        let j = Complex::new(0.0, 1.0);
        Complex::new(1.0, 0.0)
            + 1.0 / (j * (self.ti_td * x))
            + j * x / (Complex::new(1.0, 0.0) + j * (x / self.td_tf))
    }

    /// The controller's phase at `x`, rad, in (-pi/2, pi/2): its real part
    /// is always positive.
    #[must_use]
    pub fn lead(&self, x: f64) -> f64 {
        self.response(x).arg()
    }

    /// Where the lead is largest, and how large: `(x, rad)`. The lead rises
    /// from -pi/2 (integral action) to one maximum and falls to 0 (the
    /// filtered derivative is a gain at high frequency).
    #[must_use]
    pub fn max_lead(&self) -> (f64, f64) {
        // Golden section on ln x.
        let u = crate::analysis::golden_max(
            |u: f64| self.lead(u.exp()),
            (1e-6f64).ln(),
            (1e6f64).ln(),
            1e-12,
        );
        let x = u.exp();
        (x, self.lead(x))
    }

    /// The `x` below the maximum where the lead is `phi` rad (the side
    /// with less derivative action); `None` when the shape cannot supply
    /// it (more than its maximum, or not above -pi/2).
    #[must_use]
    pub fn solve_lead(&self, phi: f64) -> Option<f64> {
        let (x_max, top) = self.max_lead();
        if !(phi > -FRAC_PI_2 && phi <= top) {
            return None;
        }
        let (mut lo, mut hi) = ((1e-12f64).ln(), x_max.ln());
        if self.lead(lo.exp()) >= phi {
            return Some(lo.exp());
        }
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if self.lead(mid.exp()) < phi {
                lo = mid;
            } else {
                hi = mid;
            }
            if hi - lo < 1e-14 {
                break;
            }
        }
        Some((0.5 * (lo + hi)).exp())
    }

    /// The gains of this shape with derivative time `td_s` and
    /// proportional gain `kp`.
    #[must_use]
    pub fn gains(&self, kp: f64, td_s: f64) -> Gains {
        let ti = self.ti_td * td_s;
        Gains {
            kp,
            ki: kp / ti,
            kd: kp * td_s,
            n: self.td_tf / td_s,
        }
    }
}
