use nalgebra::DMatrix;

use crate::analysis::discretize;

/// A linear block `dx/dt = A x + B u` advanced exactly over a fixed step
/// with its input `u` held (zero-order hold): `x+ = Phi x + Gamma u`.
///
/// Exact for any step, so it stays stable (and right) however stiff the
/// block and however long the step, unlike an explicit integrator.
#[derive(Debug, Clone, PartialEq)]
pub struct Zoh<const N: usize, const M: usize> {
    /// State transition over one step, `Phi = exp(A dt)`.
    pub phi: [[f64; N]; N],
    /// Input over one step, `Gamma = (integral of exp(A s) ds from 0 to dt) B`.
    pub gamma: [[f64; M]; N],
}

impl<const N: usize, const M: usize> Zoh<N, M> {
    /// The exact discretisation of `(A, B)` for a step of `dt_s`
    /// ([`discretize`]).
    #[must_use]
    pub fn new(a: &[[f64; N]; N], b: &[[f64; M]; N], dt_s: f64) -> Self {
        let a = DMatrix::from_fn(N, N, |i, j| a[i][j]);
        let b = DMatrix::from_fn(N, M, |i, j| b[i][j]);
        let (phi, gamma) = discretize(&a, &b, dt_s);
        Self {
            phi: std::array::from_fn(|i| std::array::from_fn(|j| phi[(i, j)])),
            gamma: std::array::from_fn(|i| std::array::from_fn(|j| gamma[(i, j)])),
        }
    }

    /// The state one step after `x` with input `u` held.
    #[must_use]
    #[inline]
    pub fn step(&self, x: &[f64; N], u: &[f64; M]) -> [f64; N] {
        std::array::from_fn(|i| {
            let free: f64 = (0..N).map(|j| self.phi[i][j] * x[j]).sum();
            free + (0..M).map(|j| self.gamma[i][j] * u[j]).sum::<f64>()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn first_order_lag_is_the_exponential() {
        // dx/dt = (u - x)/tau: x+ = u + (x - u) e^{-dt/tau}, for any step.
        for dt in [1e-4, 0.05, 3.0] {
            let z = Zoh::new(&[[-20.0]], &[[20.0]], dt);
            let decay = (-20.0 * dt).exp();
            assert_relative_eq!(z.phi[0][0], decay, max_relative = 1e-13);
            assert_relative_eq!(z.gamma[0][0], 1.0 - decay, max_relative = 1e-13);
            let x = z.step(&[0.5], &[2.0]);
            assert_relative_eq!(x[0], 2.0 + (0.5 - 2.0) * decay, max_relative = 1e-13);
        }
    }

    #[test]
    fn double_integrator_moves_by_the_closed_form() {
        // x'' = u from rest: x = u t^2/2, v = u t.
        let z = Zoh::new(&[[0.0, 1.0], [0.0, 0.0]], &[[0.0], [1.0]], 0.3);
        let [x, v] = z.step(&[0.0, 0.0], &[2.0]);
        assert_relative_eq!(x, 2.0 * 0.09 / 2.0, max_relative = 1e-14);
        assert_relative_eq!(v, 0.6, max_relative = 1e-14);
    }

    #[test]
    fn stiff_block_decays_at_a_long_step() {
        // A pole at -1e6 1/s over a 0.1 s step: an explicit method would
        // blow up; the exact step lands on the steady state.
        let z = Zoh::new(&[[-1e6]], &[[1e6]], 0.1);
        let x = z.step(&[5.0], &[1.0]);
        assert_relative_eq!(x[0], 1.0, max_relative = 1e-12);
    }
}
