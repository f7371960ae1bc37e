use crate::analysis::TransferFunction;

/// Servo amplifier: a first-order lag `A0/(tau_a s + 1)` from command
/// voltage `v_c` to output voltage `v_pwm`, optionally limited.
#[derive(Debug, Clone, PartialEq)]
pub struct ServoAmplifier {
    /// Gain A0, V/V.
    pub gain: f64,
    /// Time constant tau_a, s.
    pub tau_s: f64,
    /// Output limit, V (symmetric); `None` is unlimited.
    pub limit_v: Option<f64>,
    /// Output voltage, V.
    pub v_out: f64,
}

impl ServoAmplifier {
    /// An amplifier at rest.
    #[must_use]
    pub fn new(gain: f64, tau_s: f64, limit_v: Option<f64>) -> Self {
        Self {
            gain,
            tau_s,
            limit_v,
            v_out: 0.0,
        }
    }

    /// The linear model, `v_pwm / v_c`.
    #[must_use]
    pub fn transfer_function(&self) -> TransferFunction {
        TransferFunction::from_parts(&[self.gain], &[self.tau_s, 1.0])
    }

    /// The unlimited lag in state space, `dv_out/dt = a v_out + b v_c`:
    /// `(a, b)`, 1/s.
    #[must_use]
    pub fn state_space(&self) -> (f64, f64) {
        (-1.0 / self.tau_s, self.gain / self.tau_s)
    }

    /// Rate of change of the output for output `v_out` and command `v_c`,
    /// V/s (zero while pushing against the limit).
    #[must_use]
    pub fn rate(&self, v_out: f64, v_c: f64) -> f64 {
        let r = (self.gain * v_c - v_out) / self.tau_s;
        match self.limit_v {
            Some(l) if (v_out >= l && r > 0.0) || (v_out <= -l && r < 0.0) => 0.0,
            _ => r,
        }
    }

    /// Advances by `dt_s` with `v_c` held, exactly; returns `v_pwm`, V.
    pub fn step(&mut self, dt_s: f64, v_c: f64) -> f64 {
        let target = self.gain * v_c;
        let decay = (-dt_s / self.tau_s).exp();
        self.v_out = target + (self.v_out - target) * decay;
        if let Some(limit) = self.limit_v {
            self.v_out = self.v_out.clamp(-limit, limit);
        }
        self.v_out
    }

    /// Whether the output is at its limit.
    #[must_use]
    pub fn saturated(&self) -> bool {
        self.limit_v.is_some_and(|l| self.v_out.abs() >= l)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn step_follows_the_exponential() {
        let mut amp = ServoAmplifier::new(3.1, 0.05, None);
        let mut t = 0.0;
        for _ in 0..100 {
            amp.step(1e-3, 1.0);
            t += 1e-3;
        }
        assert_relative_eq!(
            amp.v_out,
            3.1 * (1.0 - (-t / 0.05f64).exp()),
            max_relative = 1e-12
        );
        assert!(!amp.saturated());
    }

    #[test]
    fn output_is_limited() {
        let mut amp = ServoAmplifier::new(3.1, 0.05, Some(2.0));
        for _ in 0..1000 {
            amp.step(1e-3, 10.0);
        }
        assert_eq!(amp.v_out, 2.0);
        assert!(amp.saturated());
        for _ in 0..1000 {
            amp.step(1e-3, -10.0);
        }
        assert_eq!(amp.v_out, -2.0);
    }

    #[test]
    fn transfer_function_has_dc_gain_a0() {
        let amp = ServoAmplifier::new(3.1, 0.05, None);
        assert_relative_eq!(amp.transfer_function().dc_gain().expect("finite"), 3.1);
        let pole = amp.transfer_function().poles().expect("poles")[0];
        assert_relative_eq!(pole.re, -20.0, max_relative = 1e-12);
    }
}
