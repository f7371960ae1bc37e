use crate::params::ScreenParams;

/// Where the camera sees the dot, along one screen axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Position from the screen's lower-left corner, cm.
    pub position_cm: f64,
    /// The same position in camera pixels.
    pub position_px: f64,
}

/// The screen and camera along one axis: the dot lands at
/// `centre + d tan(theta)`; the camera reports it in pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Sensor {
    /// Screen geometry and camera resolution.
    pub screen: ScreenParams,
    /// Round positions to whole pixels, as a blob tracker without
    /// sub-pixel centroids does.
    pub quantize: bool,
}

impl Sensor {
    /// A sensor for this screen, not quantising.
    #[must_use]
    pub fn new(screen: ScreenParams) -> Self {
        Self {
            screen,
            quantize: false,
        }
    }

    /// Where a laser at angle `theta_rad` (0 = screen centre) puts the dot,
    /// cm; `None` when it points away from the screen plane.
    #[must_use]
    pub fn dot_position_cm(&self, theta_rad: f64) -> Option<f64> {
        if !theta_rad.is_finite() || theta_rad.abs() >= std::f64::consts::FRAC_PI_2 {
            return None;
        }
        Some(self.position_cm(theta_rad))
    }

    fn position_cm(&self, theta_rad: f64) -> f64 {
        self.screen.center_cm() + 100.0 * self.screen.distance_m * theta_rad.tan()
    }

    /// What the camera reports for angle `theta_rad`; `None` when the dot is
    /// off the screen.
    #[must_use]
    pub fn measure(&self, theta_rad: f64) -> Option<Measurement> {
        let cm = self.dot_position_cm(theta_rad)?;
        if !(0.0..=self.screen.size_cm).contains(&cm) {
            return None;
        }
        Some(self.report(cm))
    }

    /// What the camera reports for angle `theta_rad` when the dot is known
    /// to be on the screen (the screen's edges are not checked).
    #[must_use]
    pub fn reading(&self, theta_rad: f64) -> Measurement {
        self.report(self.position_cm(theta_rad))
    }

    fn report(&self, cm: f64) -> Measurement {
        let mut px = cm / self.screen.cm_per_px();
        if self.quantize {
            px = px.round();
        }
        Measurement {
            position_cm: px * self.screen.cm_per_px(),
            position_px: px,
        }
    }

    /// The angle at which the dot reaches either edge of the screen, rad
    /// (the screen is centred on the laser's zero).
    #[must_use]
    pub fn edge_angle_rad(&self) -> f64 {
        self.angle_of(self.screen.size_cm)
    }

    /// The laser angle that puts the dot at `position_cm`, rad (the inverse
    /// of the sensor, used to turn pixel positions into pointing error).
    #[must_use]
    pub fn angle_of(&self, position_cm: f64) -> f64 {
        ((position_cm - self.screen.center_cm()) / (100.0 * self.screen.distance_m)).atan()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn zero_angle_is_the_center() {
        let s = Sensor::new(ScreenParams::PAPER);
        let m = s.measure(0.0).expect("on screen");
        assert_relative_eq!(m.position_cm, 15.15);
        assert_relative_eq!(m.position_px, 240.0);
    }

    #[test]
    fn position_is_d_tan_theta() {
        let s = Sensor::new(ScreenParams::PAPER);
        let theta = 0.01;
        let m = s.measure(theta).expect("on screen");
        assert_relative_eq!(
            m.position_cm,
            15.15 + 360.0 * theta.tan(),
            max_relative = 1e-12
        );
        assert_relative_eq!(s.angle_of(m.position_cm), theta, max_relative = 1e-12);
    }

    #[test]
    fn quantization_rounds_to_whole_pixels() {
        let mut s = Sensor::new(ScreenParams::PAPER);
        s.quantize = true;
        let m = s.measure(0.001).expect("on screen");
        assert_eq!(m.position_px, m.position_px.round());
        // 0.001 rad is 0.36 cm = 5.7 px right of centre.
        assert_eq!(m.position_px, 246.0);
    }

    #[test]
    fn dot_off_the_screen_gives_no_measurement() {
        let s = Sensor::new(ScreenParams::PAPER);
        // The edge is 15.15 cm from the centre: atan(15.15/360) = 0.0421 rad.
        assert!(s.measure(0.041).is_some());
        assert!(s.measure(0.043).is_none());
        assert!(s.measure(-0.043).is_none());
        assert!(s.measure(2.0).is_none());
        assert!(s.measure(f64::NAN).is_none());
        let edge = s.edge_angle_rad();
        assert_relative_eq!(edge, (15.15f64 / 360.0).atan(), max_relative = 1e-15);
        assert!(s.measure(edge * (1.0 - 1e-9)).is_some());
        assert!(s.measure(-edge * (1.0 + 1e-9)).is_none());
    }
}
