//! A small Levenberg-Marquardt least-squares solver on nalgebra: residuals
//! from a closure, a forward-difference Jacobian, Marquardt's diagonal
//! scaling and Nielsen's damping update.

use nalgebra::{DMatrix, DVector};
use thiserror::Error;

/// Stopping rules and step sizes of [`minimize`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmOptions {
    /// Most Jacobian evaluations (iterations). Default 100.
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the cost by less than this
    /// fraction of it. Default 1e-12.
    pub cost_tolerance: f64,
    /// Stop when the step is shorter than this fraction of the parameter
    /// vector's length (plus this, absolutely). Default 1e-10.
    pub step_tolerance: f64,
    /// Relative forward-difference step of the Jacobian, scaled by
    /// `max(|x_j|, 1)`. Default 1e-7.
    pub difference_step: f64,
    /// Damping of the first step, relative to the largest diagonal entry
    /// of `J^T J`. Default 1e-3.
    pub initial_damping: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            cost_tolerance: 1e-12,
            step_tolerance: 1e-10,
            difference_step: 1e-7,
            initial_damping: 1e-3,
        }
    }
}

impl LmOptions {
    /// The defaults.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Sets [`LmOptions::max_iterations`].
    #[must_use]
    pub fn max_iterations(mut self, n: usize) -> Self {
        self.max_iterations = n;
        self
    }
}

/// Why the solver stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// The relative cost decrease fell below the tolerance.
    Cost,
    /// The step fell below the tolerance.
    Step,
    /// The gradient vanished (the residuals are zero or orthogonal to the
    /// Jacobian).
    Gradient,
    /// No step lowered the cost however strongly damped.
    Stalled,
    /// [`LmOptions::max_iterations`] was reached.
    Iterations,
}

/// The minimum found.
#[derive(Debug, Clone, PartialEq)]
pub struct LmReport {
    /// The parameters at the minimum.
    pub x: DVector<f64>,
    /// The residuals there.
    pub residuals: DVector<f64>,
    /// The Jacobian of the residuals there (rows: residuals, columns:
    /// parameters).
    pub jacobian: DMatrix<f64>,
    /// The sum of squared residuals there.
    pub cost: f64,
    /// Iterations taken.
    pub iterations: usize,
    /// Why it stopped.
    pub stop: Stop,
}

/// A problem the solver cannot start on.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum LmError {
    /// The residual function gave no finite residuals at the start.
    #[error("the residuals are not finite at the starting point")]
    BadStart,
    /// The residuals are fewer than the parameters.
    #[error("{residuals} residuals cannot determine {parameters} parameters")]
    Underdetermined {
        /// Residuals at the start.
        residuals: usize,
        /// Parameters to fit.
        parameters: usize,
    },
}

/// Residuals at `x`, or `None` where they are not finite.
fn evaluate<F>(f: &mut F, x: &DVector<f64>, len: Option<usize>) -> Option<DVector<f64>>
where
    F: FnMut(&DVector<f64>) -> Option<DVector<f64>>,
{
    f(x).filter(|r| r.iter().all(|v| v.is_finite()) && len.is_none_or(|n| r.len() == n))
}

/// The forward-difference Jacobian at `x` with residuals `r`; a column
/// whose perturbed residuals are not finite is the backward difference.
fn jacobian<F>(f: &mut F, x: &DVector<f64>, r: &DVector<f64>, step: f64) -> DMatrix<f64>
where
    F: FnMut(&DVector<f64>) -> Option<DVector<f64>>,
{
    let mut jac = DMatrix::zeros(r.len(), x.len());
    for j in 0..x.len() {
        let h = step * x[j].abs().max(1.0);
        let mut xp = x.clone();
        xp[j] += h;
        let (rp, h) = match evaluate(f, &xp, Some(r.len())) {
            Some(rp) => (rp, h),
            None => {
                xp[j] = x[j] - h;
                match evaluate(f, &xp, Some(r.len())) {
                    Some(rm) => (rm, -h),
                    None => continue,
                }
            }
        };
        jac.set_column(j, &((rp - r) / h));
    }
    jac
}

/// Minimises the sum of squared residuals `f(x)` from `x0`. `f` returns
/// `None` (or non-finite values) where the model cannot be evaluated; such
/// steps are refused.
///
/// # Errors
///
/// Residuals that are not finite at `x0`, or fewer than the parameters.
pub fn minimize<F>(mut f: F, x0: DVector<f64>, options: &LmOptions) -> Result<LmReport, LmError>
where
    F: FnMut(&DVector<f64>) -> Option<DVector<f64>>,
{
    let mut x = x0;
    let mut r = evaluate(&mut f, &x, None).ok_or(LmError::BadStart)?;
    if r.len() < x.len() {
        return Err(LmError::Underdetermined {
            residuals: r.len(),
            parameters: x.len(),
        });
    }
    let m = r.len();
    let mut cost = r.norm_squared();
    let mut jac = jacobian(&mut f, &x, &r, options.difference_step);
    let mut lambda = None;
    let mut nu = 2.0;
    let mut stop = Stop::Iterations;
    let mut iterations = 0;
    while iterations < options.max_iterations {
        iterations += 1;
        let jtj = jac.tr_mul(&jac);
        let g = jac.tr_mul(&r);
        if g.amax() <= f64::EPSILON * cost.max(f64::MIN_POSITIVE) || cost == 0.0 {
            stop = Stop::Gradient;
            break;
        }
        let diag = jtj.diagonal().map(|d| d.max(1e-30 * jtj.diagonal().max()));
        let mu = *lambda.get_or_insert(options.initial_damping);
        let mut damped = jtj.clone();
        for j in 0..x.len() {
            damped[(j, j)] += mu * diag[j];
        }
        let Some(delta) = damped.cholesky().map(|c| c.solve(&(-&g))) else {
            lambda = Some(mu * nu);
            nu *= 2.0;
            continue;
        };
        let x_new = &x + &delta;
        let trial = evaluate(&mut f, &x_new, Some(m));
        let new_cost = trial.as_ref().map_or(f64::INFINITY, DVector::norm_squared);
        // Gain ratio: the actual decrease over the one the linear model
        // predicts, -2 delta^T g - delta^T J^T J delta.
        let predicted = -(2.0 * delta.dot(&g) + delta.dot(&(&jtj * &delta)));
        let rho = (cost - new_cost) / predicted.max(f64::MIN_POSITIVE);
        let small_step =
            delta.norm() <= options.step_tolerance * (x.norm() + options.step_tolerance);
        match trial {
            Some(r_new) if new_cost < cost => {
                let decrease = (cost - new_cost) / cost;
                x = x_new;
                r = r_new;
                cost = new_cost;
                jac = jacobian(&mut f, &x, &r, options.difference_step);
                lambda = Some(mu * (1.0 / 3.0_f64).max(1.0 - (2.0 * rho - 1.0).powi(3)));
                nu = 2.0;
                if decrease < options.cost_tolerance {
                    stop = Stop::Cost;
                    break;
                }
                if small_step {
                    stop = Stop::Step;
                    break;
                }
            }
            _ => {
                if small_step || mu > 1e16 {
                    stop = if small_step {
                        Stop::Step
                    } else {
                        Stop::Stalled
                    };
                    break;
                }
                lambda = Some(mu * nu);
                nu *= 2.0;
            }
        }
    }
    Ok(LmReport {
        x,
        residuals: r,
        jacobian: jac,
        cost,
        iterations,
        stop,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Noise;
    use approx::assert_relative_eq;

    #[test]
    fn rosenbrock_minimum_is_found_from_the_classic_start() {
        // r = (10 (y - x^2), 1 - x): the minimum is (1, 1) with zero cost.
        let f = |p: &DVector<f64>| {
            Some(DVector::from_vec(vec![
                10.0 * (p[1] - p[0] * p[0]),
                1.0 - p[0],
            ]))
        };
        let report =
            minimize(f, DVector::from_vec(vec![-1.2, 1.0]), &LmOptions::new()).expect("solves");
        assert_relative_eq!(report.x[0], 1.0, epsilon = 1e-6);
        assert_relative_eq!(report.x[1], 1.0, epsilon = 1e-6);
        assert!(report.cost < 1e-12, "cost {}", report.cost);
    }

    #[test]
    fn noisy_exponential_fit_recovers_its_parameters_within_their_errors() {
        // y = 2.5 exp(-1.3 t) + 0.4 + noise of 0.01 on 200 points in
        // [0, 4]: each estimate lies within 4 of its standard deviations
        // (sigma^2 (J^T J)^-1) of the truth, and those are near 0.01 scale.
        let truth = [2.5, 1.3, 0.4];
        let mut noise = Noise::new(7);
        let t: Vec<f64> = (0..200).map(|k| f64::from(k) * 0.02).collect();
        let y: Vec<f64> = t
            .iter()
            .map(|t| truth[0] * (-truth[1] * t).exp() + truth[2] + 0.01 * noise.gaussian())
            .collect();
        let f = |p: &DVector<f64>| {
            Some(DVector::from_iterator(
                t.len(),
                t.iter()
                    .zip(&y)
                    .map(|(t, y)| p[0] * (-p[1] * t).exp() + p[2] - y),
            ))
        };
        let report =
            minimize(f, DVector::from_vec(vec![1.0, 0.5, 0.0]), &LmOptions::new()).expect("solves");
        let sigma2 = report.cost / (200.0 - 3.0);
        assert_relative_eq!(sigma2.sqrt(), 0.01, max_relative = 0.2);
        let cov = report
            .jacobian
            .tr_mul(&report.jacobian)
            .try_inverse()
            .expect("regular")
            * sigma2;
        for (j, want) in truth.iter().enumerate() {
            let std = cov[(j, j)].sqrt();
            assert!(std > 1e-4 && std < 0.05, "std {std}");
            assert!(
                (report.x[j] - want).abs() < 4.0 * std,
                "{} vs {want}",
                report.x[j]
            );
        }
    }

    #[test]
    fn fewer_residuals_than_parameters_is_refused() {
        let f = |p: &DVector<f64>| Some(DVector::from_vec(vec![p[0] + p[1]]));
        let e = minimize(f, DVector::from_vec(vec![0.0, 0.0]), &LmOptions::new());
        assert_eq!(
            e.expect_err("underdetermined"),
            LmError::Underdetermined {
                residuals: 1,
                parameters: 2
            }
        );
    }
}
