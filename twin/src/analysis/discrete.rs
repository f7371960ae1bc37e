//! The exact discretisation of a continuous linear system with its input
//! held over each step (zero-order hold): the one the simulation's blocks,
//! the sampled loop, the identification's model and the time responses
//! all use.

use nalgebra::DMatrix;

/// `(Phi, Gamma)` of `dx/dt = A x + B u` over a step of `dt_s` with `u`
/// held: `x+ = Phi x + Gamma u`, `Phi = exp(A dt)` and `Gamma = (integral
/// of exp(A s) ds from 0 to dt) B`, both read off the exponential of the
/// augmented matrix `[[A, B], [0, 0]] dt` (Van Loan, 1978). `a` is `n x n`,
/// `b` is `n x m`.
///
/// Exact for any step, so a stiff block stays stable (and right) however
/// long the step, unlike an explicit integrator.
///
/// # Panics
/// If `a` is not square or `b` has not as many rows as `a`.
#[must_use]
pub fn discretize(a: &DMatrix<f64>, b: &DMatrix<f64>, dt_s: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = a.nrows();
    let m = b.ncols();
    assert!(
        a.ncols() == n && b.nrows() == n,
        "A is {}x{}, B is {}x{}",
        a.nrows(),
        a.ncols(),
        b.nrows(),
        m
    );
    let mut aug = DMatrix::<f64>::zeros(n + m, n + m);
    for i in 0..n {
        for j in 0..n {
            aug[(i, j)] = a[(i, j)] * dt_s;
        }
        for j in 0..m {
            aug[(i, n + j)] = b[(i, j)] * dt_s;
        }
    }
    let e = aug.exp();
    (
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, m)).into_owned(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn an_oscillator_turns_by_the_step_angle() {
        // x'' = -w^2 x, u entering the velocity: Phi is a rotation by
        // w dt, Gamma = [(1 - cos w dt) / w^2, sin(w dt) / w].
        let (w, dt) = (3.0, 0.4);
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -w * w, 0.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let (phi, gamma) = discretize(&a, &b, dt);
        let (c, s) = ((w * dt).cos(), (w * dt).sin());
        let want = [[c, s / w], [-w * s, c]];
        for (i, row) in want.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                assert_relative_eq!(phi[(i, j)], *v, epsilon = 1e-14);
            }
        }
        assert_relative_eq!(gamma[(0, 0)], (1.0 - c) / (w * w), epsilon = 1e-14);
        assert_relative_eq!(gamma[(1, 0)], s / w, epsilon = 1e-14);
    }

    #[test]
    fn no_inputs_leave_the_matrix_exponential() {
        let a = DMatrix::from_row_slice(1, 1, &[-2.0]);
        let (phi, gamma) = discretize(&a, &DMatrix::zeros(1, 0), 0.5);
        assert_relative_eq!(phi[(0, 0)], (-1.0f64).exp(), max_relative = 1e-14);
        assert_eq!(gamma.shape(), (1, 0));
    }
}
