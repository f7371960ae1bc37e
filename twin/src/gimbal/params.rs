//! The gimbal's bodies and gear convention as parameters, and how they
//! share the paper's lumped inertia with the motor rotors.

use nalgebra::{Matrix3, SymmetricEigen};

use super::dynamics::{Bodies, Rotor};
pub use crate::params::gimbal::{GearConvention, GimbalParams, InertiaParams};
use crate::params::{InvalidValue, PlantParams};

impl GearConvention {
    /// Motor radians per gimbal radian, `n`, for a gear ratio kg.
    #[must_use]
    pub fn motor_per_gimbal(self, gear_ratio: f64) -> f64 {
        match self {
            GearConvention::Paper => 1.0 / gear_ratio,
            GearConvention::Reduction => gear_ratio,
        }
    }
}

impl InertiaParams {
    /// Principal axes along the frame's: a diagonal matrix, kg m^2.
    #[must_use]
    pub const fn diagonal(jxx_kg_m2: f64, jyy_kg_m2: f64, jzz_kg_m2: f64) -> Self {
        Self {
            jxx_kg_m2,
            jyy_kg_m2,
            jzz_kg_m2,
            jxy_kg_m2: 0.0,
            jxz_kg_m2: 0.0,
            jyz_kg_m2: 0.0,
        }
    }

    /// The symmetric inertia matrix, kg m^2.
    #[must_use]
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.jxx_kg_m2,
            self.jxy_kg_m2,
            self.jxz_kg_m2,
            self.jxy_kg_m2,
            self.jyy_kg_m2,
            self.jyz_kg_m2,
            self.jxz_kg_m2,
            self.jyz_kg_m2,
            self.jzz_kg_m2,
        )
    }

    /// Checks that the values are finite and make a physical inertia:
    /// positive semi-definite with principal moments that satisfy the
    /// triangle inequality. `body` prefixes the keys.
    pub fn validate(&self, body: &str) -> Result<(), InvalidValue> {
        let fields = [
            ("jxx_kg_m2", self.jxx_kg_m2),
            ("jyy_kg_m2", self.jyy_kg_m2),
            ("jzz_kg_m2", self.jzz_kg_m2),
            ("jxy_kg_m2", self.jxy_kg_m2),
            ("jxz_kg_m2", self.jxz_kg_m2),
            ("jyz_kg_m2", self.jyz_kg_m2),
        ];
        for (i, (key, value)) in fields.into_iter().enumerate() {
            let reason = if !value.is_finite() {
                "must be a finite number"
            } else if i < 3 && value < 0.0 {
                "must not be negative"
            } else {
                continue;
            };
            return Err(invalid(format!("{body}.{key}"), value, reason));
        }
        let m = self.matrix();
        let tol = 1e-12 * m.trace().abs();
        let moments = SymmetricEigen::new(m).eigenvalues;
        let smallest = moments.min();
        if smallest < -tol {
            return Err(invalid(
                body.to_owned(),
                smallest,
                "is not a physical inertia: the matrix has a negative principal moment \
                 (products of inertia too large for the moments)",
            ));
        }
        let sum = moments.sum();
        let largest = moments.max();
        if largest > sum - largest + tol {
            return Err(invalid(
                body.to_owned(),
                largest,
                "is not a physical inertia: its largest principal moment exceeds the sum \
                 of the other two",
            ));
        }
        Ok(())
    }
}

impl GimbalParams {
    /// The paper's gear convention; the paper gives no body inertias, so
    /// none: the whole lumped drive is the paper's, carried with the base
    /// (the linear analysis's assumption, which the coupled model then
    /// keeps exactly but for the geometry of the line of sight).
    pub const PAPER: Self = Self {
        gear: GearConvention::Paper,
        outer: InertiaParams::diagonal(0.0, 0.0, 0.0),
        inner: InertiaParams::diagonal(0.0, 0.0, 0.0),
    };

    /// Checks both bodies (keys `outer.*`, `inner.*`).
    pub fn validate(&self) -> Result<(), InvalidValue> {
        self.outer.validate("outer")?;
        self.inner.validate("inner")
    }

    /// The moving parts for these drives. Each axis's lumped `j_kg_m2`
    /// (motor and gimbal, at the motor shaft) is the rotor's inertia plus
    /// the body's reflected through the gear, `J = J_m + J_body / n^2`,
    /// with the body's inertia about the axis at the laser's zero: `J_Az +
    /// J_Ez` for yaw, `J_Ey` for pitch. Refused when the rotor would be
    /// left with none or less (keys `outer.jzz_kg_m2`, `inner.jyy_kg_m2`).
    pub fn bodies(&self, yaw: &PlantParams, pitch: &PlantParams) -> Result<Bodies, InvalidValue> {
        self.validate()?;
        let n_yaw = self.gear.motor_per_gimbal(yaw.gear_ratio);
        let n_pitch = self.gear.motor_per_gimbal(pitch.gear_ratio);
        let yaw_body = self.outer.jzz_kg_m2 + self.inner.jzz_kg_m2;
        let yaw_rotor = yaw.j_kg_m2 - yaw_body / (n_yaw * n_yaw);
        if yaw_rotor <= 0.0 || !yaw_rotor.is_finite() {
            return Err(invalid(
                "outer.jzz_kg_m2".into(),
                self.outer.jzz_kg_m2,
                "with inner.jzz_kg_m2, reflects as much inertia to the yaw motor as its \
                 lumped j_kg_m2 or more: the rotor would have none or a negative one",
            ));
        }
        let pitch_rotor = pitch.j_kg_m2 - self.inner.jyy_kg_m2 / (n_pitch * n_pitch);
        if pitch_rotor <= 0.0 || !pitch_rotor.is_finite() {
            return Err(invalid(
                "inner.jyy_kg_m2".into(),
                self.inner.jyy_kg_m2,
                "reflects as much inertia to the pitch motor as its lumped j_kg_m2 or \
                 more: the rotor would have none or a negative one",
            ));
        }
        Ok(Bodies {
            outer: self.outer.matrix(),
            inner: self.inner.matrix(),
            yaw_rotor: Rotor {
                j_kg_m2: yaw_rotor,
                n: n_yaw,
                on_carrier: self.gear == GearConvention::Reduction,
            },
            pitch_rotor: Rotor {
                j_kg_m2: pitch_rotor,
                n: n_pitch,
                on_carrier: self.gear == GearConvention::Reduction,
            },
        })
    }
}

pub(super) fn invalid(key: String, value: f64, reason: &'static str) -> InvalidValue {
    InvalidValue { key, value, reason }
}
