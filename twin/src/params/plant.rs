//! The `[yaw.plant]` and `[pitch.plant]` tables: one axis's servo amplifier,
//! DC torque motor, gimbal and gear (Table I of the paper by default).

use serde::{Deserialize, Serialize};

use super::{InvalidValue, positive};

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

/// How well a plant's parameters are known (`[yaw.plant_std]`): a
/// standard deviation for each key of `[yaw.plant]` that is not exact
/// (a key left out is exact). The units sampled from it are normal
/// about the plant's values, independent, truncated to positive values.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlantStd {
    /// Std of `amp_gain`, V/V.
    pub amp_gain: Option<f64>,
    /// Std of `amp_tau_s`, s.
    pub amp_tau_s: Option<f64>,
    /// Std of `ra_ohm`, ohm.
    pub ra_ohm: Option<f64>,
    /// Std of `la_h`, H.
    pub la_h: Option<f64>,
    /// Std of `j_kg_m2`, kg m^2.
    pub j_kg_m2: Option<f64>,
    /// Std of `kb_v_s_per_rad`, V/(rad/s).
    pub kb_v_s_per_rad: Option<f64>,
    /// Std of `kt_nm_per_a`, N m/A.
    pub kt_nm_per_a: Option<f64>,
    /// Std of `b_nm_s_per_rad`, N m s/rad.
    pub b_nm_s_per_rad: Option<f64>,
    /// Std of `gear_ratio`.
    pub gear_ratio: Option<f64>,
}

impl PlantStd {
    /// Each key with its std and the plant value it belongs to, mutable.
    pub fn pairs<'a>(
        &self,
        plant: &'a mut PlantParams,
    ) -> [(&'static str, Option<f64>, &'a mut f64); 9] {
        [
            ("amp_gain", self.amp_gain, &mut plant.amp_gain),
            ("amp_tau_s", self.amp_tau_s, &mut plant.amp_tau_s),
            ("ra_ohm", self.ra_ohm, &mut plant.ra_ohm),
            ("la_h", self.la_h, &mut plant.la_h),
            ("j_kg_m2", self.j_kg_m2, &mut plant.j_kg_m2),
            (
                "kb_v_s_per_rad",
                self.kb_v_s_per_rad,
                &mut plant.kb_v_s_per_rad,
            ),
            ("kt_nm_per_a", self.kt_nm_per_a, &mut plant.kt_nm_per_a),
            (
                "b_nm_s_per_rad",
                self.b_nm_s_per_rad,
                &mut plant.b_nm_s_per_rad,
            ),
            ("gear_ratio", self.gear_ratio, &mut plant.gear_ratio),
        ]
    }

    /// Sets the std of the parameter `key` (a key of `[yaw.plant]`);
    /// whether there is such a key.
    pub fn set(&mut self, key: &str, std: f64) -> bool {
        let slot = match key {
            "amp_gain" => &mut self.amp_gain,
            "amp_tau_s" => &mut self.amp_tau_s,
            "ra_ohm" => &mut self.ra_ohm,
            "la_h" => &mut self.la_h,
            "j_kg_m2" => &mut self.j_kg_m2,
            "kb_v_s_per_rad" => &mut self.kb_v_s_per_rad,
            "kt_nm_per_a" => &mut self.kt_nm_per_a,
            "b_nm_s_per_rad" => &mut self.b_nm_s_per_rad,
            "gear_ratio" => &mut self.gear_ratio,
            _ => return false,
        };
        *slot = Some(std);
        true
    }

    /// Checks that every std given is finite and not negative.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        let mut plant = PlantParams::PAPER;
        for (key, std, _) in self.pairs(&mut plant) {
            if let Some(v) = std
                && !(v.is_finite() && v >= 0.0)
            {
                return Err(InvalidValue {
                    key: key.into(),
                    value: v,
                    reason: "must be a finite standard deviation, not negative",
                });
            }
        }
        Ok(())
    }

    /// Whether no parameter is uncertain.
    #[must_use]
    pub fn is_exact(&self) -> bool {
        let mut plant = PlantParams::PAPER;
        self.pairs(&mut plant)
            .iter()
            .all(|(_, std, _)| std.is_none_or(|v| v == 0.0))
    }
}
