//! Transfer functions as ratios of real polynomials.

use nalgebra::Complex;

use super::poly::Poly;
use super::{AnalysisError, Result};

/// A continuous-time SISO transfer function `num(s) / den(s)`.
///
/// The algebra keeps every factor (no cancellation), as python-control and
/// MATLAB do, so the poles of a product are the poles of its parts.
#[derive(Debug, Clone, PartialEq)]
pub struct TransferFunction {
    num: Poly,
    den: Poly,
}

impl TransferFunction {
    /// `num / den`; the denominator must not be the zero polynomial.
    pub fn new(num: Poly, den: Poly) -> Result<Self> {
        if den.is_zero() {
            return Err(AnalysisError::ZeroDenominator);
        }
        Ok(Self { num, den })
    }

    /// From coefficients, highest power first (as `control.tf(num, den)`).
    pub fn from_descending(num: &[f64], den: &[f64]) -> Result<Self> {
        Self::new(Poly::from_descending(num), Poly::from_descending(den))
    }

    /// From coefficients, highest power first, for denominators known to be
    /// non-zero (the blocks' own models). A zero denominator evaluates to
    /// non-finite values rather than failing.
    #[must_use]
    pub(crate) fn from_parts(num: &[f64], den: &[f64]) -> Self {
        Self {
            num: Poly::from_descending(num),
            den: Poly::from_descending(den),
        }
    }

    /// The static gain `k`.
    #[must_use]
    pub fn gain(k: f64) -> Self {
        Self {
            num: Poly::constant(k),
            den: Poly::constant(1.0),
        }
    }

    /// The numerator.
    #[must_use]
    pub fn num(&self) -> &Poly {
        &self.num
    }

    /// The denominator.
    #[must_use]
    pub fn den(&self) -> &Poly {
        &self.den
    }

    /// `self` followed by `other` (product).
    #[must_use]
    pub fn series(&self, other: &Self) -> Self {
        Self {
            num: self.num.mul(&other.num),
            den: self.den.mul(&other.den),
        }
    }

    /// `self + other`.
    #[must_use]
    pub fn parallel(&self, other: &Self) -> Self {
        Self {
            num: self.num.mul(&other.den).add(&other.num.mul(&self.den)),
            den: self.den.mul(&other.den),
        }
    }

    /// Negative feedback of `self` through `feedback`: `G / (1 + G H)`.
    pub fn feedback(&self, feedback: &Self) -> Result<Self> {
        Self::new(
            self.num.mul(&feedback.den),
            self.den
                .mul(&feedback.den)
                .add(&self.num.mul(&feedback.num)),
        )
    }

    /// Unity negative feedback: `G / (1 + G)`.
    pub fn unity_feedback(&self) -> Result<Self> {
        self.feedback(&Self::gain(1.0))
    }

    /// The value at a complex point `s`.
    #[must_use]
    pub fn eval(&self, s: Complex<f64>) -> Complex<f64> {
        self.num.eval_complex(s) / self.den.eval_complex(s)
    }

    /// The frequency response at `w_rad_s` rad/s: `G(j w)`.
    #[must_use]
    pub fn freq_response(&self, w_rad_s: f64) -> Complex<f64> {
        self.eval(Complex::new(0.0, w_rad_s))
    }

    /// The steady-state gain `G(0)`, `None` when `s = 0` is a pole.
    #[must_use]
    pub fn dc_gain(&self) -> Option<f64> {
        let d = self.den.coeff(0);
        (d != 0.0).then(|| self.num.coeff(0) / d)
    }

    /// The poles (roots of the denominator).
    pub fn poles(&self) -> Result<Vec<Complex<f64>>> {
        self.den.roots()
    }

    /// The zeros (roots of the numerator).
    pub fn zeros(&self) -> Result<Vec<Complex<f64>>> {
        self.num.roots()
    }

    /// Whether the numerator degree does not exceed the denominator's.
    #[must_use]
    pub fn is_proper(&self) -> bool {
        self.num.degree().unwrap_or(0) <= self.den.degree().unwrap_or(0)
    }

    /// The order (denominator degree).
    #[must_use]
    pub fn order(&self) -> usize {
        self.den.degree().unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn lag(tau: f64) -> TransferFunction {
        TransferFunction::from_descending(&[1.0], &[tau, 1.0]).expect("tf")
    }

    #[test]
    fn series_multiplies_responses() {
        let g = lag(0.5).series(&lag(2.0));
        let s = Complex::new(0.3, 1.7);
        let want = lag(0.5).eval(s) * lag(2.0).eval(s);
        assert_relative_eq!((g.eval(s) - want).norm(), 0.0, epsilon = 1e-15);
        assert_eq!(g.order(), 2);
    }

    #[test]
    fn parallel_adds_responses() {
        let g = lag(0.5).parallel(&TransferFunction::gain(3.0));
        let s = Complex::new(-0.2, 4.0);
        let want = lag(0.5).eval(s) + 3.0;
        assert_relative_eq!((g.eval(s) - want).norm(), 0.0, epsilon = 1e-14);
    }

    #[test]
    fn feedback_algebra_matches_closed_form() {
        // K/s in unity feedback is K/(s + K).
        let k = 7.0;
        let g = TransferFunction::from_descending(&[k], &[1.0, 0.0]).expect("tf");
        let cl = g.unity_feedback().expect("cl");
        assert_eq!(cl.den().coeffs(), &[k, 1.0]);
        assert_eq!(cl.num().coeffs(), &[k]);
        // G/(1 + G H) at an arbitrary point, with H a lag.
        let h = lag(0.1);
        let s = Complex::new(0.5, 2.0);
        let want = g.eval(s) / (1.0 + g.eval(s) * h.eval(s));
        let got = g.feedback(&h).expect("fb").eval(s);
        assert_relative_eq!((got - want).norm(), 0.0, epsilon = 1e-13);
    }

    #[test]
    fn dc_gain_is_none_with_an_integrator() {
        assert_eq!(
            lag(3.0).series(&TransferFunction::gain(2.0)).dc_gain(),
            Some(2.0)
        );
        let int = TransferFunction::from_descending(&[1.0], &[1.0, 0.0]).expect("tf");
        assert_eq!(int.dc_gain(), None);
    }

    #[test]
    fn zero_denominator_is_an_error() {
        assert!(TransferFunction::from_descending(&[1.0], &[0.0]).is_err());
    }
}
