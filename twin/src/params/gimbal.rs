//! The `[gimbal]` table: the coupled gimbal's bodies and gear convention
//! (their behaviour is in `crate::gimbal`).

use serde::{Deserialize, Serialize};

/// How `gear_ratio` (kg) joins a motor to its gimbal axis.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum GearConvention {
    /// The paper's: the gimbal (laser) angle is kg times the motor angle,
    /// `q = kg * shaft`, a 1:kg step-up; `n = 1/kg` motor radians per
    /// gimbal radian. The paper's gains are tuned for this loop. Default.
    #[default]
    Paper,
    /// A physical kg:1 reduction: `q = shaft / kg`, `n = kg`. The loop gain
    /// from volts to gimbal angle is then kg^2 times smaller than the
    /// paper's, so its gains no longer fit.
    Reduction,
}

/// A body's inertia matrix about the pivot, in its own frame. Products of
/// inertia are the matrix's off-diagonal entries themselves, `jxy_kg_m2 =
/// J[(0, 1)] = -integral(x y dm)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct InertiaParams {
    /// Moment of inertia about x, kg m^2.
    pub jxx_kg_m2: f64,
    /// Moment of inertia about y, kg m^2.
    pub jyy_kg_m2: f64,
    /// Moment of inertia about z, kg m^2.
    pub jzz_kg_m2: f64,
    /// Matrix entry xy (`-integral(x y dm)`), kg m^2. Default 0.
    #[serde(default)]
    pub jxy_kg_m2: f64,
    /// Matrix entry xz (`-integral(x z dm)`), kg m^2. Default 0.
    #[serde(default)]
    pub jxz_kg_m2: f64,
    /// Matrix entry yz (`-integral(y z dm)`), kg m^2. Default 0.
    #[serde(default)]
    pub jyz_kg_m2: f64,
}

/// The coupled gimbal's own parameters: its bodies' inertias at the gimbal
/// side and the gear convention. The rotors keep what is left of each
/// axis's lumped `j_kg_m2` (see [`GimbalParams::bodies`]).
///
/// The defaults are small because the paper's convention multiplies the
/// motor angle by kg = 90: a body of inertia `J_L` at the gimbal weighs
/// `kg^2 J_L` at the motor, and the paper's 1.1e-5 kg m^2 then holds at most
/// 1.36e-9 kg m^2 at the gimbal. Of it the default bodies take 5e-10 on the
/// yaw axis (37 %) and 3e-10 on the pitch axis (22 %); the inner body is
/// round about the pitch axis (`jxx = jzz`) and no products of inertia, so
/// that on a still base the axes are today's decoupled ones.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct GimbalParams {
    /// How the gear ratio joins motor and gimbal. Default `paper`.
    pub gear: GearConvention,
    /// Outer (yaw) body A about the pivot, in A, kg m^2. Default diagonal
    /// (2e-10, 2e-10, 3e-10).
    pub outer: InertiaParams,
    /// Inner (pitch) body E with the laser, about the pivot, in E, kg m^2.
    /// Default diagonal (2e-10, 3e-10, 2e-10).
    pub inner: InertiaParams,
}

impl Default for GimbalParams {
    fn default() -> Self {
        Self::PAPER
    }
}
