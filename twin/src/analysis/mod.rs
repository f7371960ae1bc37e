//! Linear analysis, written once for any loop: transfer functions, poles,
//! time responses with python-control's step metrics, frequency responses
//! and stability margins, with and without a pure delay in the loop, and
//! the sampled loop exactly as the simulation samples it.

mod delay;
mod discrete;
mod disk;
mod freq;
mod poly;
mod sensitivity;
mod tf;
mod time;

pub use delay::{
    AllMargins, DelayedStability, GainMarginPoint, LISTED_GAIN_FLOOR_DB, MAX_DELAY_S,
    PhaseMarginPoint, check_delay_s, delayed_stability,
};
pub use discrete::discretize;
pub use disk::{DiskMargin, MAX_SKEW, disk_margin};
pub use freq::{
    BodePoint, Margins, bode, delay_margin_s, gain_crossovers, log_space, margins,
    margins_with_delay, phase_crossovers,
};
pub use poly::Poly;
pub(crate) use sensitivity::scan as sensitivity_scan;
pub use sensitivity::{MAX_POINTS as MAX_SENSITIVITY_POINTS, SensitivityPeak, sensitivity_peak};
pub use tf::TransferFunction;
pub use time::{
    Peak, ResponseKind, SETTLING_BAND, StepInfo, StepTracker, TimeGrid, default_grid, impulse_peak,
    impulse_response, step_info, step_info_interpolated, step_metrics, step_response,
};

use thiserror::Error;

/// Why an analysis could not be carried out.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AnalysisError {
    /// A transfer function with a zero denominator.
    #[error("transfer function has a zero denominator")]
    ZeroDenominator,
    /// More zeros than poles: no state-space model, no time response.
    #[error("transfer function is improper (more zeros than poles)")]
    Improper,
    /// A value that should be finite is not.
    #[error("{0} is not finite")]
    NonFinite(&'static str),
    /// The eigenvalue iteration did not converge.
    #[error("root finding did not converge for a polynomial of degree {degree}")]
    NoConvergence {
        /// Degree of the polynomial.
        degree: usize,
    },
    /// A proper loop whose gain does not fall below 1 at high frequency: with
    /// a delay its closed loop has infinitely many unstable poles.
    #[error(
        "the loop gain tends to {gain} (not below 1) at high frequency: with a delay the closed loop is unstable"
    )]
    NoRollOff {
        /// `|L(j w)|` as `w -> infinity`.
        gain: f64,
    },
    /// An input that is out of range (gains, parameters, delay).
    #[error(transparent)]
    Invalid(#[from] crate::params::InvalidValue),
}

/// Result of an analysis step.
pub type Result<T> = std::result::Result<T, AnalysisError>;

/// The maximum of a unimodal `f` on `[a, b]` by golden-section search, to
/// a bracket of `tol`.
pub(crate) fn golden_max(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64, tol: f64) -> f64 {
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..200 {
        if (b - a).abs() <= tol {
            break;
        }
        if fc > fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    0.5 * (a + b)
}

/// A root of `f` in `[a, b]`, where `f(a) = fa` and `f(b) = fb` differ in
/// sign: regula falsi with the Illinois modification (superlinear, and never
/// leaves the bracket).
pub(crate) fn refine_root(
    f: impl Fn(f64) -> f64,
    mut a: f64,
    mut b: f64,
    mut fa: f64,
    mut fb: f64,
) -> f64 {
    if fb == 0.0 {
        return b;
    }
    let mut side = 0i8;
    for _ in 0..100 {
        let m = (a * fb - b * fa) / (fb - fa);
        if !m.is_finite() || b - a <= 4.0 * f64::EPSILON * b {
            return 0.5 * (a + b);
        }
        let fm = f(m);
        if fm == 0.0 {
            return m;
        }
        if fm.signum() == fa.signum() {
            a = m;
            fa = fm;
            if side == -1 {
                fb *= 0.5;
            }
            side = -1;
        } else {
            b = m;
            fb = fm;
            if side == 1 {
                fa *= 0.5;
            }
            side = 1;
        }
        if (b - a).abs() <= 1e-14 * b.abs() {
            break;
        }
    }
    (a * fb - b * fa) / (fb - fa)
}
