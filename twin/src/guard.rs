//! The gain guard: what a gain change must keep on the model, with the
//! measurement delay in force, before it may reach a loop (the `[guard]`
//! table of the parameter file). A refusal names every rule it breaks,
//! with the numbers.

use std::collections::VecDeque;
use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::analysis::{Margins, Result, sensitivity_peak};
use crate::model::uncertainty::{self, Worst};
use crate::model::{LoopModel, check_delay};
pub use crate::params::guard::{AppliesTo, GuardParams};
use crate::params::plant::PlantStd;
use crate::params::{Gains, InvalidValue, PlantParams};

/// The most units one check draws.
pub const MAX_ROBUST_SAMPLES: usize = 5000;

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
        if !(self.robust_confidence > 0.0 && self.robust_confidence < 1.0) {
            return bad(
                "robust_confidence",
                self.robust_confidence,
                "must be between 0 and 1",
            );
        }
        if !(2..=MAX_ROBUST_SAMPLES).contains(&self.robust_samples) {
            return bad(
                "robust_samples",
                self.robust_samples as f64,
                "must be from 2 to 5000 units (each change analyses them all)",
            );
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
    /// With `robust = true` and an uncertain plant: the units checked.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub units: Option<UnitsChecked>,
}

/// The units a change was checked on (`robust = true`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct UnitsChecked {
    /// The fraction of them that must keep every rule.
    pub confidence: f64,
    /// Units drawn.
    pub samples: usize,
    /// The fraction unstable with their delay.
    pub p_unstable: f64,
    /// The unit with the lowest phase margin (an unstable one first).
    pub worst: Worst,
    /// The keys the draw varies.
    pub uncertain: Vec<String>,
}

/// What is uncertain about the plant a change is checked on.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Uncertain {
    /// The plant parameters' standard deviations.
    pub std: PlantStd,
    /// The delay's, ms.
    pub delay_std_ms: f64,
}

impl Uncertain {
    /// What `config` says is uncertain about `axis`.
    #[must_use]
    pub fn of(config: &crate::Config, axis: crate::Axis) -> Self {
        Self {
            std: config.axis(axis).known(),
            delay_std_ms: config.sim.camera_latency_std_ms.unwrap_or(0.0),
        }
    }

    /// Whether nothing is.
    #[must_use]
    pub fn is_exact(&self) -> bool {
        self.std.is_exact() && self.delay_std_ms == 0.0
    }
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
        units: None,
    })
}

/// One unit's figures against the rules (the worst values for an
/// unstable one).
#[derive(Debug, Clone, Copy)]
struct Figures {
    stable: bool,
    gm_db: f64,
    pm_deg: f64,
    delay_left_ms: f64,
    ms: f64,
}

fn figures(plant: &PlantParams, to: &Gains, delay_ms: f64) -> Figures {
    let unstable = Figures {
        stable: false,
        gm_db: f64::NEG_INFINITY,
        pm_deg: f64::NEG_INFINITY,
        delay_left_ms: f64::NEG_INFINITY,
        ms: f64::INFINITY,
    };
    let open = LoopModel::paper(plant, to).open_loop();
    let Ok(d) = crate::analysis::delayed_stability(&open, delay_ms * 1e-3) else {
        return unstable;
    };
    if !d.stable {
        return unstable;
    }
    let ms = sensitivity_peak(&open, delay_ms * 1e-3)
        .ok()
        .flatten()
        .map_or(1.0, |p| p.ms);
    // A figure the loop does not have (no crossover) breaks no rule.
    Figures {
        stable: true,
        gm_db: d.margins.gain_margin_db.unwrap_or(f64::INFINITY),
        pm_deg: d.margins.phase_margin_deg.unwrap_or(f64::INFINITY),
        delay_left_ms: d.delay_left_ms.unwrap_or(f64::INFINITY),
        ms,
    }
}

/// [`check`], and with `params.robust` and something uncertain, every
/// rule again for the units `uncertain` allows: a rule the nominal plant
/// keeps must hold for `robust_confidence` of them (each with its own
/// plant and delay), and a refusal names the worst unit's parameters.
pub fn check_units(
    params: &GuardParams,
    plant: &PlantParams,
    uncertain: &Uncertain,
    from: Option<&Gains>,
    to: &Gains,
    delay_ms: f64,
) -> Result<Verdict> {
    let mut verdict = check(params, plant, from, to, delay_ms)?;
    if !params.robust || uncertain.is_exact() {
        return Ok(verdict);
    }
    let req = uncertainty::Request {
        confidence: params.robust_confidence,
        samples: params.robust_samples,
        seed: 1,
        delay_std_ms: uncertain.delay_std_ms,
    };
    let units = uncertainty::units(plant, &uncertain.std, delay_ms, &req)?;
    let keys = uncertainty::uncertain_keys(plant, &uncertain.std, &req);
    let all = uncertainty::par_map(&units, |u| figures(&u.params, to, u.delay_ms));
    let n = units.len();
    let share = |k: usize| format!("{:.1} %", 100.0 * k as f64 / n as f64);
    let allowed = ((1.0 - params.robust_confidence) * n as f64).floor() as usize;
    let words = |i: usize| -> String {
        let w = Worst {
            params: units[i].params,
            delay_ms: units[i].delay_ms,
            stable: all[i].stable,
            phase_margin_deg: all[i].pm_deg.is_finite().then_some(all[i].pm_deg),
        };
        w.words(&keys)
    };
    let broken = |rule: &str| verdict.violations.iter().any(|v| v.rule == rule);
    let mut found = Vec::new();
    let unstable = all.iter().filter(|f| !f.stable).count();
    if unstable > allowed && !broken("stable") {
        let i = all.iter().position(|f| !f.stable).unwrap_or(0);
        found.push(Violation::new(
            "stable",
            unstable as f64 / n as f64,
            1.0 - params.robust_confidence,
            format!(
                "unstable for {} of {n} units the data allows (at most {}; one: {})",
                share(unstable),
                share(allowed),
                words(i)
            ),
        ));
    }
    // Each rule at the unit below which at most `allowed` units fall.
    type Pick = fn(&Figures) -> f64;
    let lower: [(&str, f64, Pick, &str, &str); 3] = [
        ("min_gm_db", params.min_gm_db, |f| f.gm_db, "GM", "dB"),
        ("min_pm_deg", params.min_pm_deg, |f| f.pm_deg, "PM", "deg"),
        (
            "min_delay_margin_ms",
            params.min_delay_margin_ms,
            |f| f.delay_left_ms,
            "delay margin",
            "ms",
        ),
    ];
    for (rule, limit, pick, name, unit) in lower {
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| pick(&all[a]).total_cmp(&pick(&all[b])));
        let at = pick(&all[order[allowed.min(n - 1)]]);
        let below = order.iter().filter(|&&i| pick(&all[i]) < limit).count();
        if at < limit && !broken(rule) {
            let worst = order[0];
            found.push(Violation::new(
                rule,
                at,
                limit,
                format!(
                    "{name} below {limit} {unit} for {} of {n} units the data allows (at most {}; \
                     the worst: {name} {} {unit} with {})",
                    share(below),
                    share(allowed),
                    shown(pick(&all[worst])),
                    words(worst)
                ),
            ));
        }
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| all[b].ms.total_cmp(&all[a].ms));
    let at = all[order[allowed.min(n - 1)]].ms;
    if at > params.max_ms && !broken("max_ms") {
        let above = all.iter().filter(|f| f.ms > params.max_ms).count();
        let worst = order[0];
        found.push(Violation::new(
            "max_ms",
            at,
            params.max_ms,
            format!(
                "Ms above {} for {} of {n} units the data allows (at most {}; the worst: Ms {} \
                 with {})",
                params.max_ms,
                share(above),
                share(allowed),
                shown(all[worst].ms),
                words(worst)
            ),
        ));
    }
    let worst = (0..n)
        .min_by(|&a, &b| all[a].pm_deg.total_cmp(&all[b].pm_deg))
        .map(|i| Worst {
            params: units[i].params,
            delay_ms: units[i].delay_ms,
            stable: all[i].stable,
            phase_margin_deg: all[i].pm_deg.is_finite().then_some(all[i].pm_deg),
        });
    verdict.violations.extend(found);
    verdict.ok = verdict.violations.is_empty();
    verdict.units = worst.map(|worst| UnitsChecked {
        confidence: params.robust_confidence,
        samples: n,
        p_unstable: unstable as f64 / n as f64,
        worst,
        uncertain: keys,
    });
    Ok(verdict)
}

/// A figure in a message: `-inf` as "none (unstable)".
fn shown(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.1}")
    } else if v < 0.0 {
        "none (unstable)".to_owned()
    } else {
        "none".to_owned()
    }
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
