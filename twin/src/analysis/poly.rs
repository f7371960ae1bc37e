//! Real polynomials: arithmetic, evaluation and roots.

use nalgebra::{Complex, DMatrix, Schur};

use super::{AnalysisError, Result};

/// A polynomial with real coefficients, stored lowest power first.
///
/// `Poly::new(vec![1.0, 2.0, 3.0])` is `1 + 2 s + 3 s^2`. Leading zero
/// coefficients are trimmed, so the zero polynomial has no coefficients.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Poly {
    coeffs: Vec<f64>,
}

impl Poly {
    /// A polynomial from its coefficients, lowest power first.
    #[must_use]
    pub fn new(mut ascending: Vec<f64>) -> Self {
        while ascending.last() == Some(&0.0) {
            ascending.pop();
        }
        Self { coeffs: ascending }
    }

    /// A polynomial from its coefficients, highest power first (the order of
    /// MATLAB and numpy).
    #[must_use]
    pub fn from_descending(descending: &[f64]) -> Self {
        Self::new(descending.iter().rev().copied().collect())
    }

    /// The constant polynomial `c`.
    #[must_use]
    pub fn constant(c: f64) -> Self {
        Self::new(vec![c])
    }

    /// The coefficients, lowest power first.
    #[must_use]
    pub fn coeffs(&self) -> &[f64] {
        &self.coeffs
    }

    /// The degree, `None` for the zero polynomial.
    #[must_use]
    pub fn degree(&self) -> Option<usize> {
        self.coeffs.len().checked_sub(1)
    }

    /// Whether this is the zero polynomial.
    #[must_use]
    pub fn is_zero(&self) -> bool {
        self.coeffs.is_empty()
    }

    /// The coefficient of the highest power (0 for the zero polynomial).
    #[must_use]
    pub fn leading(&self) -> f64 {
        self.coeffs.last().copied().unwrap_or(0.0)
    }

    /// The value at a real point.
    #[must_use]
    pub fn eval(&self, x: f64) -> f64 {
        self.coeffs.iter().rev().fold(0.0, |acc, &c| acc * x + c)
    }

    /// The value at a complex point.
    #[must_use]
    pub fn eval_complex(&self, z: Complex<f64>) -> Complex<f64> {
        self.coeffs
            .iter()
            .rev()
            .fold(Complex::new(0.0, 0.0), |acc, &c| acc * z + c)
    }

    /// The product of two polynomials.
    #[must_use]
    pub fn mul(&self, other: &Self) -> Self {
        if self.is_zero() || other.is_zero() {
            return Self::default();
        }
        let mut out = vec![0.0; self.coeffs.len() + other.coeffs.len() - 1];
        for (i, &a) in self.coeffs.iter().enumerate() {
            for (j, &b) in other.coeffs.iter().enumerate() {
                out[i + j] += a * b;
            }
        }
        Self::new(out)
    }

    /// The sum of two polynomials.
    #[must_use]
    pub fn add(&self, other: &Self) -> Self {
        let n = self.coeffs.len().max(other.coeffs.len());
        let out = (0..n)
            .map(|i| self.coeff(i) + other.coeff(i))
            .collect::<Vec<_>>();
        Self::new(out)
    }

    /// The difference `self - other`.
    #[must_use]
    pub fn sub(&self, other: &Self) -> Self {
        self.add(&other.scale(-1.0))
    }

    /// Every coefficient multiplied by `k`.
    #[must_use]
    pub fn scale(&self, k: f64) -> Self {
        Self::new(self.coeffs.iter().map(|c| c * k).collect())
    }

    /// The derivative.
    #[must_use]
    pub fn derivative(&self) -> Self {
        Self::new(
            self.coeffs
                .iter()
                .enumerate()
                .skip(1)
                .map(|(i, &c)| c * i as f64)
                .collect(),
        )
    }

    /// The coefficient of `s^i` (0 beyond the degree).
    #[must_use]
    pub fn coeff(&self, i: usize) -> f64 {
        self.coeffs.get(i).copied().unwrap_or(0.0)
    }

    /// Splits `p(j w)` into real and imaginary parts written as polynomials
    /// in `x = w^2`: `p(j w) = re(x) + j w im(x)`.
    #[must_use]
    pub fn split_imaginary_axis(&self) -> (Self, Self) {
        let mut re = Vec::new();
        let mut im = Vec::new();
        for (k, &c) in self.coeffs.iter().enumerate() {
            // (j w)^k = j^k w^k; j^k cycles 1, j, -1, -j.
            let sign = if (k / 2) % 2 == 0 { 1.0 } else { -1.0 };
            if k % 2 == 0 {
                re.push(sign * c);
            } else {
                im.push(sign * c);
            }
        }
        (Self::new(re), Self::new(im))
    }

    /// The companion matrix (numpy's and scipy's `tf2ss` layout): first row
    /// `-a_(n-1)/a_n .. -a_0/a_n`, ones below the diagonal. Its eigenvalues
    /// are the roots; it is also the state matrix of the controllable
    /// canonical form.
    #[must_use]
    pub fn companion(&self) -> DMatrix<f64> {
        let n = self.degree().unwrap_or(0);
        let lead = self.leading();
        let mut m = DMatrix::<f64>::zeros(n, n);
        for j in 0..n {
            m[(0, j)] = -self.coeff(n - 1 - j) / lead;
        }
        for i in 1..n {
            m[(i, i - 1)] = 1.0;
        }
        m
    }

    /// The roots, from the eigenvalues of the balanced companion matrix.
    ///
    /// Zero roots (trailing zero coefficients) come out exactly zero, as in
    /// numpy's `roots`. The zero polynomial and constants have no roots.
    pub fn roots(&self) -> Result<Vec<Complex<f64>>> {
        if self.coeffs.iter().any(|c| !c.is_finite()) {
            return Err(AnalysisError::NonFinite("polynomial coefficient"));
        }
        let zeros = self.coeffs.iter().take_while(|&&c| c == 0.0).count();
        let core = &self.coeffs[zeros..];
        let mut roots = vec![Complex::new(0.0, 0.0); zeros.min(self.coeffs.len())];
        let n = core.len().saturating_sub(1);
        if n == 0 {
            return Ok(roots);
        }
        if n == 1 {
            roots.push(Complex::new(-core[0] / core[1], 0.0));
            return Ok(roots);
        }
        let mut m = Self::new(core.to_vec()).companion();
        balance(&mut m);
        let schur = Schur::try_new(m, f64::EPSILON, 100 * n)
            .ok_or(AnalysisError::NoConvergence { degree: n })?;
        roots.extend(schur.complex_eigenvalues().iter().copied());
        Ok(roots)
    }
}

/// Balances a square matrix in place by a diagonal similarity `D^-1 A D`
/// with power-of-two factors, as LAPACK's `dgebal` scales (without its
/// permutations): each row and column pair is scaled until their 2-norms
/// are within a factor two. Returns the diagonal of `D`.
///
/// numpy and scipy balance before every eigenvalue problem this way; doing
/// the same keeps roots and python-control's time-vector choice alike.
pub(super) fn balance(a: &mut DMatrix<f64>) -> Vec<f64> {
    const RADIX: f64 = 2.0;
    const FACTOR: f64 = 0.95;
    const MAX_SWEEPS: usize = 200;
    let n = a.nrows();
    let mut scale = vec![1.0; n];
    for _ in 0..MAX_SWEEPS {
        let mut changed = false;
        for (i, scale_i) in scale.iter_mut().enumerate() {
            let mut c = a.column(i).norm();
            let mut r = a.row(i).norm();
            if c == 0.0 || r == 0.0 || !c.is_finite() || !r.is_finite() {
                continue;
            }
            let s = c + r;
            let mut f = 1.0;
            let mut g = r / RADIX;
            while c < g && f < 1e150 {
                f *= RADIX;
                c *= RADIX;
                r /= RADIX;
                g /= RADIX;
            }
            g = c / RADIX;
            while g >= r && f > 1e-150 {
                f /= RADIX;
                c /= RADIX;
                g /= RADIX;
                r *= RADIX;
            }
            if c + r >= FACTOR * s {
                continue;
            }
            *scale_i *= f;
            changed = true;
            for v in a.row_mut(i).iter_mut() {
                *v /= f;
            }
            for v in a.column_mut(i).iter_mut() {
                *v *= f;
            }
        }
        if !changed {
            break;
        }
    }
    scale
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn sorted_real(roots: &[Complex<f64>]) -> Vec<f64> {
        let mut r: Vec<f64> = roots.iter().map(|z| z.re).collect();
        r.sort_by(f64::total_cmp);
        r
    }

    #[test]
    fn leading_zeros_are_trimmed() {
        let p = Poly::new(vec![1.0, 2.0, 0.0, 0.0]);
        assert_eq!(p.degree(), Some(1));
        assert_eq!(Poly::new(vec![0.0]).degree(), None);
    }

    #[test]
    fn product_and_sum_follow_algebra() {
        // (1 + s)(1 - s) = 1 - s^2
        let p = Poly::new(vec![1.0, 1.0]).mul(&Poly::new(vec![1.0, -1.0]));
        assert_eq!(p.coeffs(), &[1.0, 0.0, -1.0]);
        let q = p.add(&Poly::new(vec![0.0, 0.0, 1.0]));
        assert_eq!(q.coeffs(), &[1.0]);
        assert_eq!(p.sub(&p).degree(), None);
    }

    #[test]
    fn evaluation_uses_horner() {
        let p = Poly::from_descending(&[2.0, -3.0, 1.0]); // 2 s^2 - 3 s + 1
        assert_relative_eq!(p.eval(2.0), 3.0);
        let z = p.eval_complex(Complex::new(0.0, 1.0)); // -2 - 3j + 1
        assert_relative_eq!(z.re, -1.0);
        assert_relative_eq!(z.im, -3.0);
    }

    #[test]
    fn derivative_of_cubic() {
        let p = Poly::from_descending(&[1.0, 0.0, 2.0, 5.0]);
        assert_eq!(p.derivative().coeffs(), &[2.0, 0.0, 3.0]);
    }

    #[test]
    fn roots_of_known_polynomials() {
        // (s + 1)(s + 2)(s + 3)
        let p = Poly::from_descending(&[1.0, 6.0, 11.0, 6.0]);
        let r = sorted_real(&p.roots().expect("roots"));
        for (got, want) in r.iter().zip([-3.0, -2.0, -1.0]) {
            assert_relative_eq!(*got, want, epsilon = 1e-12);
        }
        // s^2 + 2 s + 5: -1 +/- 2j
        let r = Poly::from_descending(&[1.0, 2.0, 5.0])
            .roots()
            .expect("roots");
        assert!(
            r.iter()
                .all(|z| (z.re + 1.0).abs() < 1e-12 && (z.im.abs() - 2.0).abs() < 1e-12)
        );
    }

    #[test]
    fn zero_roots_are_exact() {
        let r = Poly::from_descending(&[1.0, 2.0, 0.0, 0.0])
            .roots()
            .expect("roots");
        assert_eq!(
            r.iter().filter(|z| **z == Complex::new(0.0, 0.0)).count(),
            2
        );
        assert_eq!(r.len(), 3);
    }

    #[test]
    fn roots_of_badly_scaled_polynomial() {
        // (1e-3 s + 1)(s + 1e-2): roots -1000 and -0.01
        let p = Poly::new(vec![1e-2, 1.0 + 1e-5, 1e-3]);
        let r = sorted_real(&p.roots().expect("roots"));
        assert_relative_eq!(r[0], -1000.0, max_relative = 1e-12);
        assert_relative_eq!(r[1], -0.01, max_relative = 1e-12);
    }

    #[test]
    fn imaginary_axis_split() {
        // p(s) = 1 + 2 s + 3 s^2 + 4 s^3: p(jw) = (1 - 3 w^2) + j w (2 - 4 w^2)
        let (re, im) = Poly::new(vec![1.0, 2.0, 3.0, 4.0]).split_imaginary_axis();
        assert_eq!(re.coeffs(), &[1.0, -3.0]);
        assert_eq!(im.coeffs(), &[2.0, -4.0]);
    }

    #[test]
    fn balancing_is_a_similarity_that_evens_norms() {
        let mut a =
            DMatrix::from_row_slice(3, 3, &[1.0, 1e4, 1e8, 1e-4, 2.0, 1e4, 1e-8, 1e-4, 3.0]);
        let before = a.clone();
        let d = balance(&mut a);
        for i in 0..3 {
            for j in 0..3 {
                let want = before[(i, j)] * d[j] / d[i];
                assert_relative_eq!(a[(i, j)], want, max_relative = 1e-15);
            }
            let (c, r) = (a.column(i).norm(), a.row(i).norm());
            assert!(c / r < 4.0 && r / c < 4.0, "row {i}: {c} vs {r}");
        }
    }

    #[test]
    fn non_finite_coefficients_are_refused() {
        assert!(Poly::new(vec![1.0, f64::NAN, 1.0]).roots().is_err());
    }
}
