use crate::analysis::TransferFunction;
use crate::params::Gains;

/// PIDF controller `Kp + Ki/s + Kd s/(s/N + 1)` acting on the pointing
/// error, in the form used by MATLAB's `pidtune` and the paper (eq. 65).
#[derive(Debug, Clone, PartialEq)]
pub struct Pidf {
    /// The gains.
    pub gains: Gains,
    /// Integrator state (the integral term's output), V.
    pub integral_v: f64,
    /// Derivative filter state: the error low-passed at N rad/s, rad.
    pub filtered_error: f64,
    /// The error at the previous sample, rad (the sampled form
    /// interpolates between samples).
    pub last_error: f64,
}

impl Pidf {
    /// A controller at rest.
    #[must_use]
    pub fn new(gains: Gains) -> Self {
        Self {
            gains,
            integral_v: 0.0,
            filtered_error: 0.0,
            last_error: 0.0,
        }
    }

    /// The linear model, `v_c / e`, over the common denominator
    /// `s (s/N + 1)` (the integrator is left out when Ki is zero).
    #[must_use]
    pub fn transfer_function(&self) -> TransferFunction {
        let Gains { kp, ki, kd, n } = self.gains;
        if ki == 0.0 {
            // (Kp (s/N + 1) + Kd s) / (s/N + 1)
            return TransferFunction::from_parts(&[kp / n + kd, kp], &[1.0 / n, 1.0]);
        }
        // (Kp s (s/N + 1) + Ki (s/N + 1) + Kd s^2) / (s (s/N + 1))
        TransferFunction::from_parts(&[kp / n + kd, kp + ki / n, ki], &[1.0 / n, 1.0, 0.0])
    }

    /// The output for the error `error` (rad) sampled now, `dt_s` after
    /// the previous sample; with `integrate` false the integrator holds
    /// (anti-windup, or no measurement).
    ///
    /// The derivative term is exact for an error that changes linearly
    /// between samples (the ramp-invariant form of `Kd s/(s/N + 1)`): its
    /// pole is the exact `e^{-N dt}`, it is stable for any `N dt`, and for a
    /// filter much faster than the sampling it becomes the backward
    /// difference `Kd (e_k - e_{k-1})/dt`. (The step-invariant form would
    /// weigh the derivative `N dt/(1 - e^{-N dt})` times too much, 30 times
    /// at `N dt = 30`.) The integral adds `Ki e dt` after the output.
    pub fn update(&mut self, dt_s: f64, error: f64, integrate: bool) -> f64 {
        let Gains { kp, ki, kd, n } = self.gains;
        let x = n * dt_s;
        // The high-passed error `e - filtered`: its old value decays, and a
        // ramp's change passes in the share `(1 - e^{-x})/x`.
        let pass = if x > 0.0 { -(-x).exp_m1() / x } else { 1.0 };
        let high =
            (-x).exp() * (self.last_error - self.filtered_error) + pass * (error - self.last_error);
        self.filtered_error = error - high;
        self.last_error = error;
        let u = kp * error + self.integral_v + kd * n * high;
        if integrate {
            self.integral_v += ki * error * dt_s;
        }
        u
    }

    /// Clears the integrator and the derivative filter.
    pub fn reset(&mut self) {
        self.integral_v = 0.0;
        self.filtered_error = 0.0;
        self.last_error = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Complex;

    #[test]
    fn transfer_function_is_the_sum_of_the_terms() {
        let g = Gains::PAPER_TUNED;
        let tf = Pidf::new(g).transfer_function();
        let s = Complex::new(0.7, 31.0);
        let want = g.kp + g.ki / s + g.kd * s / (s / g.n + 1.0);
        assert_relative_eq!((tf.eval(s) - want).norm(), 0.0, epsilon = 1e-12);
        let pd = Gains { ki: 0.0, ..g };
        let want = pd.kp + pd.kd * s / (s / pd.n + 1.0);
        assert_relative_eq!(
            (Pidf::new(pd).transfer_function().eval(s) - want).norm(),
            0.0,
            epsilon = 1e-12
        );
    }

    #[test]
    fn constant_error_ramps_the_integrator() {
        let g = Gains {
            kp: 2.0,
            ki: 3.0,
            kd: 0.0,
            n: 100.0,
        };
        let mut c = Pidf::new(g);
        let mut u = 0.0;
        for _ in 0..1000 {
            u = c.update(1e-3, 0.5, true);
        }
        // After 999 updates of 1 ms the integral is Ki e t.
        assert_relative_eq!(u, 2.0 * 0.5 + 3.0 * 0.5 * 0.999, max_relative = 1e-12);
    }

    #[test]
    fn derivative_of_a_ramp_is_exact_at_any_filter_speed() {
        // Kd s/(s/N + 1) on the ramp e = r t: Kd r (1 - e^{-N t}) (closed
        // form), sampled at 1 ms, for a filter slower and much faster than
        // the sampling.
        for n in [50.0, 3e4] {
            let g = Gains {
                kp: 0.0,
                ki: 0.0,
                kd: 0.01,
                n,
            };
            let mut c = Pidf::new(g);
            let (dt, r) = (1e-3, 2.0);
            for k in 0..100 {
                let t = dt * f64::from(k);
                let u = c.update(dt, r * t, true);
                assert_relative_eq!(
                    u,
                    0.01 * r * -(-n * t).exp_m1(),
                    max_relative = 1e-12,
                    epsilon = 1e-15
                );
            }
        }
    }

    #[test]
    fn derivative_of_a_step_decays_at_rate_n() {
        // A unit step seen first at sample 0 (a ramp over the sample before
        // it): Kd (1 - e^{-N dt})/dt, then decaying as e^{-N t}.
        let g = Gains {
            kp: 0.0,
            ki: 0.0,
            kd: 0.01,
            n: 50.0,
        };
        let mut c = Pidf::new(g);
        let dt: f64 = 1e-3;
        let first = 0.01 * -(-50.0 * dt).exp_m1() / dt;
        for k in 0..100 {
            let u = c.update(dt, 1.0, true);
            assert_relative_eq!(
                u,
                first * (-50.0 * dt * f64::from(k)).exp(),
                max_relative = 1e-12
            );
        }
    }

    #[test]
    fn frozen_integrator_holds() {
        let mut c = Pidf::new(Gains::PAPER_TUNED);
        c.update(1e-3, 1.0, true);
        let held = c.integral_v;
        c.update(1e-3, 1.0, false);
        assert_eq!(c.integral_v, held);
        c.reset();
        assert_eq!(c.integral_v, 0.0);
    }
}
