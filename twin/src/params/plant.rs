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
/// (a key left out is exact), and the correlations between them
/// (`[yaw.plant_corr]`, kept in [`PlantStd::corr`]). The units sampled
/// from it are normal about the plant's values, independent unless
/// correlated, truncated to positive values.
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
    /// The correlations, from the file's `[yaw.plant_corr]` (written and
    /// read as that table: see [`super::AxisConfig::known`]).
    #[serde(skip)]
    #[schemars(skip)]
    pub corr: PlantCorr,
}

/// The keys of `[yaw.plant]` a std or a correlation may name, in the
/// order of [`PlantStd::pairs`].
pub const UNCERTAIN_KEYS: [&str; 9] = [
    "amp_gain",
    "amp_tau_s",
    "ra_ohm",
    "la_h",
    "j_kg_m2",
    "kb_v_s_per_rad",
    "kt_nm_per_a",
    "b_nm_s_per_rad",
    "gear_ratio",
];

/// Correlations between a plant's uncertain parameters
/// (`[yaw.plant_corr]`): `"j_kg_m2,b_nm_s_per_rad" = 0.6`, each pair of
/// keys of `[yaw.plant_std]` once, in either order; a pair left out is
/// independent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantCorr {
    rho: [[f64; 9]; 9],
}

impl Default for PlantCorr {
    fn default() -> Self {
        let mut rho = [[0.0; 9]; 9];
        for (i, row) in rho.iter_mut().enumerate() {
            row[i] = 1.0;
        }
        Self { rho }
    }
}

fn key_index(key: &str) -> Option<usize> {
    UNCERTAIN_KEYS.iter().position(|k| *k == key)
}

impl PlantCorr {
    /// The correlation of the parameters at `i` and `j` of
    /// [`UNCERTAIN_KEYS`].
    #[must_use]
    pub fn get(&self, i: usize, j: usize) -> f64 {
        self.rho[i][j]
    }

    /// Sets the correlation of `a` and `b`, keys of [`UNCERTAIN_KEYS`];
    /// refused for an unknown key, a key with itself, or a value that is
    /// not a correlation.
    pub fn set(&mut self, a: &str, b: &str, rho: f64) -> Result<(), String> {
        let (Some(i), Some(j)) = (key_index(a), key_index(b)) else {
            let bad = if key_index(a).is_none() { a } else { b };
            return Err(format!(
                "`{bad}` is not a key of the plant table (one of {})",
                UNCERTAIN_KEYS.join(", ")
            ));
        };
        if i == j {
            return Err(format!("`{a},{b}` pairs a key with itself"));
        }
        if !(rho.is_finite() && (-1.0..=1.0).contains(&rho)) {
            return Err(format!("`{a},{b}` = {rho}: a correlation is from -1 to 1"));
        }
        self.rho[i][j] = rho;
        self.rho[j][i] = rho;
        Ok(())
    }

    /// The pairs with a correlation, `("j_kg_m2,b_nm_s_per_rad", 0.6)`, in
    /// the keys' order.
    #[must_use]
    pub fn pairs(&self) -> Vec<(String, f64)> {
        let mut out = Vec::new();
        for (i, a) in UNCERTAIN_KEYS.iter().enumerate() {
            for (j, b) in UNCERTAIN_KEYS.iter().enumerate().skip(i + 1) {
                if self.rho[i][j] != 0.0 {
                    out.push((format!("{a},{b}"), self.rho[i][j]));
                }
            }
        }
        out
    }

    /// Whether every pair is independent.
    #[must_use]
    pub fn is_independent(&self) -> bool {
        self.pairs().is_empty()
    }

    /// Checks the correlations against the stds they go with: each pair
    /// names two keys with a std, and together they are a correlation
    /// matrix (positive semidefinite: no combination of the parameters
    /// with a negative variance).
    pub fn validate(&self, std: &PlantStd) -> Result<(), InvalidValue> {
        let stds = std.values();
        for (key, rho) in self.pairs() {
            let (a, b) = key.split_once(',').unwrap_or((&key, ""));
            let missing = [a, b]
                .into_iter()
                .any(|k| key_index(k).is_none_or(|i| stds[i].is_none_or(|s| s == 0.0)));
            if missing {
                return Err(InvalidValue {
                    key: format!("\"{key}\""),
                    value: rho,
                    reason: "correlates a key without a standard deviation in the plant_std table",
                });
            }
        }
        let lowest = self.lowest_eigenvalue();
        if lowest < -1e-9 {
            // The table as a whole (the caller names it).
            return Err(InvalidValue {
                key: String::new(),
                value: lowest,
                reason: "is not a correlation matrix: the correlations contradict each other \
                         (its lowest eigenvalue, this value, is below 0)",
            });
        }
        Ok(())
    }

    fn lowest_eigenvalue(&self) -> f64 {
        let m = nalgebra::SMatrix::<f64, 9, 9>::from_fn(|i, j| self.rho[i][j]);
        m.symmetric_eigenvalues().min()
    }
}

impl Serialize for PlantCorr {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let pairs = self.pairs();
        let mut map = s.serialize_map(Some(pairs.len()))?;
        for (k, v) in pairs {
            map.serialize_entry(&k, &v)?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for PlantCorr {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let map = std::collections::BTreeMap::<String, f64>::deserialize(d)?;
        let mut corr = PlantCorr::default();
        let mut seen = std::collections::BTreeSet::new();
        for (key, rho) in map {
            let Some((a, b)) = key.split_once(',') else {
                return Err(serde::de::Error::custom(format!(
                    "`{key}`: a correlation's key is two plant keys with a comma between, \
                     \"j_kg_m2,b_nm_s_per_rad\""
                )));
            };
            let (a, b) = (a.trim(), b.trim());
            let pair = if a < b { (a, b) } else { (b, a) };
            if !seen.insert((pair.0.to_owned(), pair.1.to_owned())) {
                return Err(serde::de::Error::custom(format!(
                    "`{a},{b}` is given twice (in either order)"
                )));
            }
            corr.set(a, b, rho).map_err(serde::de::Error::custom)?;
        }
        Ok(corr)
    }
}

impl schemars::JsonSchema for PlantCorr {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "PlantCorr".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": "object",
            "description": "Correlations between uncertain plant parameters: \
                \"j_kg_m2,b_nm_s_per_rad\" = 0.6 (-1 to 1); pairs left out are independent",
            "additionalProperties": {"type": "number", "minimum": -1, "maximum": 1}
        })
    }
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

    /// The stds in the order of [`UNCERTAIN_KEYS`].
    #[must_use]
    pub fn values(&self) -> [Option<f64>; 9] {
        let mut plant = PlantParams::PAPER;
        self.pairs(&mut plant).map(|(_, s, _)| s)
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
