//! The gain guard: what a gain change must keep on the model, with the
//! measurement delay in force, before it may reach a loop (the `[guard]`
//! table of the parameter file). A refusal names every rule it breaks,
//! with the numbers.

use std::collections::VecDeque;
use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::analysis::{Margins, Result, sensitivity_peak};
use crate::model::{LoopModel, check_delay};
pub use crate::params::guard::{AppliesTo, GuardParams};
use crate::params::{Gains, InvalidValue, PlantParams};

/// Where a gain change goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// The twin's controller.
    Twin,
    /// The real controller, through the bridge.
    Hardware,
}

impl GuardParams {
    /// Whether changes to `target` are checked.
    #[must_use]
    pub fn covers(&self, target: Target) -> bool {
        match self.applies_to {
            AppliesTo::All => true,
            AppliesTo::Hardware => target == Target::Hardware,
            AppliesTo::None => false,
        }
    }

    /// Checks every limit (margins finite; `max_ms` above 1, `max_ratio` at
    /// least 1 and the rate positive, either of those two may be `inf`).
    pub fn validate(&self) -> std::result::Result<(), InvalidValue> {
        let bad = |key: &str, value: f64, reason| {
            Err(InvalidValue {
                key: key.into(),
                value,
                reason,
            })
        };
        for (key, v) in [
            ("min_gm_db", self.min_gm_db),
            ("min_pm_deg", self.min_pm_deg),
            ("min_delay_margin_ms", self.min_delay_margin_ms),
            ("max_ms", self.max_ms),
        ] {
            if !v.is_finite() {
                return bad(key, v, "must be a finite number");
            }
        }
        if self.max_ms <= 1.0 {
            return bad(
                "max_ms",
                self.max_ms,
                "must be above 1 (|S| tends to 1 at high frequency for any loop)",
            );
        }
        if self.max_ratio.is_nan() || self.max_ratio < 1.0 {
            return bad("max_ratio", self.max_ratio, "must be at least 1 (or inf)");
        }
        if self.max_changes_per_s.is_nan() || self.max_changes_per_s <= 0.0 {
            return bad(
                "max_changes_per_s",
                self.max_changes_per_s,
                "must be positive (or inf)",
            );
        }
        Ok(())
    }
}

/// One broken rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Violation {
    /// The rule's key in `[guard]` (`min_gm_db`, ...), or `stable`.
    pub rule: String,
    /// The value found (`inf` for an unbounded ratio; JSON has no inf, so it
    /// is written as the largest finite number).
    pub value: f64,
    /// The limit it breaks.
    pub limit: f64,
    /// The rule in words, with the numbers.
    pub message: String,
}

impl Violation {
    fn new(rule: &str, value: f64, limit: f64, message: String) -> Self {
        Self {
            rule: rule.to_owned(),
            value: if value.is_finite() {
                value
            } else {
                f64::MAX.copysign(value)
            },
            limit: if limit.is_finite() { limit } else { f64::MAX },
            message,
        }
    }
}

/// The guard's verdict on a change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Verdict {
    /// No rule broken.
    pub ok: bool,
    /// The gains checked.
    pub gains: Gains,
    /// The delay the loop was checked with, ms.
    pub delay_ms: f64,
    /// Whether the loop with the delay is stable.
    pub stable: bool,
    /// Headline margins with the delay.
    pub margins: Margins,
    /// Sensitivity peak with the delay (`None` when unstable).
    pub ms: Option<f64>,
    /// Delay still in hand on top of `delay_ms`, ms (`None` without a gain
    /// crossover, or unstable without delay).
    pub delay_left_ms: Option<f64>,
    /// Every rule broken.
    pub violations: Vec<Violation>,
}

impl Verdict {
    /// `guard: PM 31.2 deg < 45; delay margin 2.1 ms < 5`, or `None` when
    /// the change passes.
    #[must_use]
    pub fn error(&self) -> Option<String> {
        if self.ok {
            return None;
        }
        let mut text = String::from("guard: ");
        for (i, v) in self.violations.iter().enumerate() {
            if i > 0 {
                text.push_str("; ");
            }
            let _ = write!(text, "{}", v.message);
        }
        Some(text)
    }
}

/// Checks the change from `from` (the gains in force, when known) to `to`
/// on `plant` with a measurement delay of `delay_ms`: stability, gain and
/// phase margins, delay margin, sensitivity peak and the size of the step
/// in each gain. The rate rule is [`RateLimit`]'s.
pub fn check(
    params: &GuardParams,
    plant: &PlantParams,
    from: Option<&Gains>,
    to: &Gains,
    delay_ms: f64,
) -> Result<Verdict> {
    params.validate()?;
    plant.validate()?;
    to.validate()?;
    check_delay(delay_ms)?;
    let open = LoopModel::paper(plant, to).open_loop();
    let delayed = crate::analysis::delayed_stability(&open, delay_ms * 1e-3)?;
    let ms = if delayed.stable {
        sensitivity_peak(&open, delay_ms * 1e-3)?.map(|p| p.ms)
    } else {
        None
    };
    let mut violations = Vec::new();
    if !delayed.stable {
        violations.push(Violation::new(
            "stable",
            delayed.unstable_poles as f64,
            0.0,
            format!(
                "unstable with {delay_ms:.1} ms ({} closed-loop poles in the right half-plane)",
                delayed.unstable_poles
            ),
        ));
    }
    let m = delayed.margins;
    if let Some(gm) = m.gain_margin_db.filter(|&gm| gm < params.min_gm_db) {
        violations.push(Violation::new(
            "min_gm_db",
            gm,
            params.min_gm_db,
            format!("GM {gm:.1} dB < {}", params.min_gm_db),
        ));
    }
    if let Some(pm) = m.phase_margin_deg.filter(|&pm| pm < params.min_pm_deg) {
        violations.push(Violation::new(
            "min_pm_deg",
            pm,
            params.min_pm_deg,
            format!("PM {pm:.1} deg < {}", params.min_pm_deg),
        ));
    }
    if let Some(left) = delayed
        .delay_left_ms
        .filter(|&l| l < params.min_delay_margin_ms)
    {
        violations.push(Violation::new(
            "min_delay_margin_ms",
            left,
            params.min_delay_margin_ms,
            format!(
                "delay margin {left:.1} ms < {} (on top of {delay_ms:.1} ms)",
                params.min_delay_margin_ms
            ),
        ));
    }
    if let Some(peak) = ms.filter(|&ms| ms > params.max_ms) {
        violations.push(Violation::new(
            "max_ms",
            peak,
            params.max_ms,
            format!("Ms {peak:.2} > {}", params.max_ms),
        ));
    }
    if let Some(from) = from {
        violations.extend(ratio_violations(params.max_ratio, from, to));
    }
    Ok(Verdict {
        ok: violations.is_empty(),
        gains: *to,
        delay_ms,
        stable: delayed.stable,
        margins: m,
        ms,
        delay_left_ms: delayed.delay_left_ms,
        violations,
    })
}

/// How much each gain moves, against `max_ratio`.
fn ratio_violations(max_ratio: f64, from: &Gains, to: &Gains) -> Vec<Violation> {
    [
        ("kp", from.kp, to.kp),
        ("ki", from.ki, to.ki),
        ("kd", from.kd, to.kd),
        ("n", from.n, to.n),
    ]
    .into_iter()
    .filter_map(|(name, a, b)| {
        let ratio = if a == b {
            1.0
        } else if a == 0.0 || b == 0.0 {
            f64::INFINITY
        } else {
            (b / a).max(a / b)
        };
        (ratio > max_ratio).then(|| {
            let message = if ratio.is_finite() {
                format!("{name} {a} -> {b}: x{ratio:.2} > x{max_ratio}")
            } else {
                format!("{name} {a} -> {b}: a term switched on or off (x{max_ratio} at most)")
            };
            Violation::new("max_ratio", ratio, max_ratio, message)
        })
    })
    .collect()
}

/// The rate rule: at most `max_changes_per_s` accepted changes in any
/// window of one second, on the caller's clock; below one a second, one
/// change in any window of `1/max_changes_per_s` seconds.
#[derive(Debug, Clone, Default)]
pub struct RateLimit {
    accepted: VecDeque<f64>,
}

impl RateLimit {
    /// No change accepted yet.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Admits a change at `now_s` (s, not decreasing between calls) and
    /// counts it, or refuses it without counting. Call it only for a change
    /// that passed every other rule.
    pub fn admit(&mut self, now_s: f64, max_per_s: f64) -> std::result::Result<(), Violation> {
        self.check(now_s, max_per_s)?;
        self.accepted.push_back(now_s);
        // A bound whatever the limit: older entries are dropped in check.
        if self.accepted.len() > 100_000 {
            self.accepted.pop_front();
        }
        Ok(())
    }

    /// Whether a change at `now_s` would be admitted, counting nothing: a
    /// change the rule refuses can be refused before it is analysed.
    pub fn check(&mut self, now_s: f64, max_per_s: f64) -> std::result::Result<(), Violation> {
        // Below one a second the window is one period: 0.5 a second is
        // one change in any 2 s.
        let (window_s, allowed) = if max_per_s < 1.0 {
            (1.0 / max_per_s, 1.0)
        } else {
            (1.0, max_per_s)
        };
        while self
            .accepted
            .front()
            .is_some_and(|&t| now_s - t >= window_s)
        {
            self.accepted.pop_front();
        }
        let recent = self.accepted.len() as f64;
        if recent + 1.0 > allowed {
            return Err(Violation::new(
                "max_changes_per_s",
                recent + 1.0,
                max_per_s,
                format!("{} changes within {window_s} s > {allowed}", recent + 1.0),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
