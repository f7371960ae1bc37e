use crate::analysis::TransferFunction;

/// Ideal gear and laser (no backlash): the laser angle rate is `kg` times
/// the motor speed, so `theta = kg omega / s`.
#[derive(Debug, Clone, PartialEq)]
pub struct Gear {
    /// Gear ratio kg.
    pub ratio: f64,
}

impl Gear {
    /// The linear model, `theta / omega`.
    #[must_use]
    pub fn transfer_function(&self) -> TransferFunction {
        TransferFunction::from_parts(&[self.ratio], &[1.0, 0.0])
    }

    /// The laser's angular rate for a motor speed, rad/s.
    #[must_use]
    pub fn angle_rate(&self, omega_rad_s: f64) -> f64 {
        self.ratio * omega_rad_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Complex;

    #[test]
    fn gear_integrates_and_scales() {
        let g = Gear { ratio: 90.0 };
        assert_eq!(g.angle_rate(2.0), 180.0);
        let at = g.transfer_function().eval(Complex::new(0.0, 3.0));
        assert!((at - Complex::new(0.0, -30.0)).norm() < 1e-12);
    }
}
