//! The `[guard]` table: what a gain change must keep before it reaches a
//! loop (checked in `crate::guard`).

use serde::{Deserialize, Serialize};

/// Which loops the guard checks.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum AppliesTo {
    /// Only changes that go to the real controller (the default).
    #[default]
    Hardware,
    /// The twin's changes as well.
    All,
    /// None: every change goes through unchecked.
    None,
}

/// The `[guard]` table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct GuardParams {
    /// Smallest gain margin with the delay, dB.
    pub min_gm_db: f64,
    /// Smallest phase margin with the delay, deg.
    pub min_pm_deg: f64,
    /// Smallest delay still in hand on top of the delay in force, ms.
    pub min_delay_margin_ms: f64,
    /// Largest sensitivity peak `Ms = max |1/(1 + L)|` with the delay.
    pub max_ms: f64,
    /// Largest factor by which one gain may change in one request (up or
    /// down; `inf` for no limit). A term switched on or off is an unbounded
    /// change. (In JSON, which has no infinity, `inf` is `null`.)
    #[serde(deserialize_with = "null_is_inf")]
    #[schemars(with = "Option<f64>")]
    pub max_ratio: f64,
    /// Most accepted changes in any one second (`inf` for no limit; `null`
    /// in JSON).
    #[serde(deserialize_with = "null_is_inf")]
    #[schemars(with = "Option<f64>")]
    pub max_changes_per_s: f64,
    /// Which loops the guard checks.
    pub applies_to: AppliesTo,
    /// Whether a change must keep the rules for the units the parameter
    /// file's uncertainty allows (`[yaw.plant_std]`, `[sim]
    /// camera_latency_std_ms`), not only for the nominal plant.
    pub robust: bool,
    /// With `robust`, the fraction of those units that must keep every
    /// rule.
    pub robust_confidence: f64,
    /// With `robust`, the units drawn for each check (at most 5000).
    pub robust_samples: usize,
}

/// A limit that may be infinite: JSON writes infinity as `null` (the
/// twin's `twin/info` carries the `[guard]` table), which reads back as
/// infinity.
fn null_is_inf<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
}

impl Default for GuardParams {
    fn default() -> Self {
        Self {
            min_gm_db: 6.0,
            min_pm_deg: 45.0,
            min_delay_margin_ms: 5.0,
            max_ms: 2.0,
            max_ratio: 2.0,
            max_changes_per_s: 2.0,
            applies_to: AppliesTo::Hardware,
            robust: false,
            robust_confidence: 0.95,
            robust_samples: 500,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unlimited_guard_goes_through_json_and_back() {
        let g = GuardParams {
            max_ratio: f64::INFINITY,
            max_changes_per_s: f64::INFINITY,
            ..GuardParams::default()
        };
        let json = serde_json::to_string(&g).expect("JSON");
        assert!(json.contains("\"max_changes_per_s\":null"), "{json}");
        let back: GuardParams = serde_json::from_str(&json).expect("reads back");
        assert_eq!(back, g);
        let toml: GuardParams = toml::from_str("max_ratio = inf").expect("TOML");
        assert!(toml.max_ratio.is_infinite());
    }
}
