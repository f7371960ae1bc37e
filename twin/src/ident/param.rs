//! The fitted parameters and their keys in the parameter file.

use std::fmt;
use std::str::FromStr;

use serde::Serialize;
use thiserror::Error;

use crate::params::PlantParams;

/// A fitted plant parameter, named by its key in the parameter file.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, serde::Deserialize,
)]
pub enum Param {
    /// Amplifier gain A0, V/V.
    #[serde(rename = "amp_gain")]
    AmpGain,
    /// Amplifier time constant, s.
    #[serde(rename = "amp_tau_s")]
    AmpTau,
    /// Armature resistance, ohm.
    #[serde(rename = "ra_ohm")]
    Ra,
    /// Armature inductance, H.
    #[serde(rename = "la_h")]
    La,
    /// Moment of inertia, kg m^2.
    #[serde(rename = "j_kg_m2")]
    J,
    /// Viscous damping, N m s/rad.
    #[serde(rename = "b_nm_s_per_rad")]
    B,
    /// Torque constant, N m/A.
    #[serde(rename = "kt_nm_per_a")]
    Kt,
    /// Back-emf constant, V s/rad.
    #[serde(rename = "kb_v_s_per_rad")]
    Kb,
}

impl Param {
    /// Every fitted parameter, in the order of reports.
    pub const ALL: [Param; 8] = [
        Param::AmpGain,
        Param::AmpTau,
        Param::Ra,
        Param::La,
        Param::J,
        Param::B,
        Param::Kt,
        Param::Kb,
    ];

    /// The key of the parameter in the parameter file (`[axis.plant]`).
    #[must_use]
    pub fn key(self) -> &'static str {
        match self {
            Param::AmpGain => "amp_gain",
            Param::AmpTau => "amp_tau_s",
            Param::Ra => "ra_ohm",
            Param::La => "la_h",
            Param::J => "j_kg_m2",
            Param::B => "b_nm_s_per_rad",
            Param::Kt => "kt_nm_per_a",
            Param::Kb => "kb_v_s_per_rad",
        }
    }

    /// Its value in `p`, in the unit of its key.
    #[must_use]
    pub fn get(self, p: &PlantParams) -> f64 {
        match self {
            Param::AmpGain => p.amp_gain,
            Param::AmpTau => p.amp_tau_s,
            Param::Ra => p.ra_ohm,
            Param::La => p.la_h,
            Param::J => p.j_kg_m2,
            Param::B => p.b_nm_s_per_rad,
            Param::Kt => p.kt_nm_per_a,
            Param::Kb => p.kb_v_s_per_rad,
        }
    }

    /// Sets its value in `p`, in the unit of its key.
    pub fn set(self, p: &mut PlantParams, value: f64) {
        let field = match self {
            Param::AmpGain => &mut p.amp_gain,
            Param::AmpTau => &mut p.amp_tau_s,
            Param::Ra => &mut p.ra_ohm,
            Param::La => &mut p.la_h,
            Param::J => &mut p.j_kg_m2,
            Param::B => &mut p.b_nm_s_per_rad,
            Param::Kt => &mut p.kt_nm_per_a,
            Param::Kb => &mut p.kb_v_s_per_rad,
        };
        *field = value;
    }
}

impl fmt::Display for Param {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.key())
    }
}

/// A parameter name that is not one of the fitted keys.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error(
    "unknown parameter `{0}` (expected one of amp_gain, amp_tau_s, ra_ohm, la_h, j_kg_m2, \
     b_nm_s_per_rad, kt_nm_per_a, kb_v_s_per_rad)"
)]
pub struct UnknownParam(pub String);

impl FromStr for Param {
    type Err = UnknownParam;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Param::ALL
            .into_iter()
            .find(|p| p.key() == s)
            .ok_or_else(|| UnknownParam(s.to_owned()))
    }
}
