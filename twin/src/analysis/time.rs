//! Time responses (step, impulse) and the step metrics of python-control's
//! `step_info`.
//!
//! The metrics are read off samples, as python-control reads them, so the
//! sample times matter: [`default_grid`] picks the time vector that
//! python-control's `step_response` picks when it is given none (horizon
//! from the slowest significant mode, spacing from the fastest, at most
//! 5000 points). The samples themselves are exact: the state-space model is
//! discretised with the matrix exponential, so there is no integration error.

use nalgebra::{Complex, DMatrix};
use serde::{Deserialize, Serialize};

use super::discrete::discretize;
use super::poly::balance;
use super::tf::TransferFunction;
use super::{AnalysisError, Result};

/// Which response a time vector is chosen for; python-control weighs the
/// modes differently for the two.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResponseKind {
    /// Response to a unit step.
    Step,
    /// Response to a unit impulse.
    Impulse,
}

/// Evenly spaced sample times `0, dt, .., t_final_s` (`len` points).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeGrid {
    /// Last sample time, s.
    pub t_final_s: f64,
    /// Number of samples, at least 2.
    pub len: usize,
}

impl TimeGrid {
    /// A grid of `len` points from 0 to `t_final_s`.
    #[must_use]
    pub fn new(t_final_s: f64, len: usize) -> Self {
        Self {
            t_final_s,
            len: len.max(2),
        }
    }

    /// The sample spacing, s.
    #[must_use]
    pub fn dt_s(&self) -> f64 {
        self.t_final_s / (self.len - 1) as f64
    }

    /// The time of sample `k`, s.
    #[must_use]
    pub fn time(&self, k: usize) -> f64 {
        if k + 1 == self.len {
            self.t_final_s
        } else {
            k as f64 * self.dt_s()
        }
    }
}

const MAX_POINTS: usize = 5000;
const MIN_POINTS: usize = 100;

/// The time vector python-control's `step_response`/`impulse_response` use
/// by default (`_ideal_tfinal_and_dt` and `_default_time_vector`).
///
/// Each simple mode is weighted by the size of its contribution (its
/// residue, divided by its natural frequency for a step); real modes below a
/// tenth of the largest are ignored. Oscillating modes always count:
/// python-control's eigenvalue-sensitivity estimate is unbounded for them.
pub fn default_grid(tf: &TransferFunction, kind: ResponseKind) -> Result<TimeGrid> {
    grid_for_poles(tf, &tf.poles()?, kind)
}

/// [`default_grid`] with the poles of `tf` already known.
fn grid_for_poles(
    tf: &TransferFunction,
    poles: &[Complex<f64>],
    kind: ResponseKind,
) -> Result<TimeGrid> {
    let (t_final_s, dt_s) = ideal_horizon_and_step(tf, poles.to_vec(), kind);
    let points = (t_final_s / dt_s).ceil() + 1.0;
    let len = if points.is_finite() {
        (points as usize).clamp(MIN_POINTS, MAX_POINTS)
    } else {
        MAX_POINTS
    };
    Ok(TimeGrid::new(t_final_s, len))
}

fn ideal_horizon_and_step(
    tf: &TransferFunction,
    mut poles: Vec<Complex<f64>>,
    kind: ResponseKind,
) -> (f64, f64) {
    const DEFAULT_T_FINAL_S: f64 = 5.0;
    const DEFAULT_DT_S: f64 = 0.1;
    const TOTAL_CYCLES: f64 = 5.0;
    const POINTS_PER_CYCLE: f64 = 25.0;
    let log_decay = 1000f64.ln();
    let sqrt_eps = f64::EPSILON.sqrt();

    if tf.order() == 0 {
        return (DEFAULT_T_FINAL_S, DEFAULT_DT_S);
    }
    // python-control zeroes eigenvalues below the rounding level of the
    // balanced state matrix, eps(sensitivity * |A|_1). Its sensitivity
    // estimate is 1e12 for every oscillating mode, so slow oscillating
    // modes of a stiff loop count as integrators.
    let norm1 = balanced_companion_norm1(tf);
    for p in &mut poles {
        let sensitivity = if p.im == 0.0 { 1.0 } else { 1e12 };
        let floor = spacing(sensitivity * norm1);
        if p.norm() < floor {
            *p = Complex::new(0.0, 0.0);
        }
    }
    let origin = poles.iter().any(|p| p.norm() == 0.0);
    let den_prime = tf.den().derivative();

    // Size of each mode's contribution, None where it is ill-conditioned.
    let sizes: Vec<Option<f64>> = poles
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let wn = p.norm();
            if p.im != 0.0 {
                return None;
            }
            let repeated = poles
                .iter()
                .enumerate()
                .any(|(j, q)| j != i && (p - q).norm() <= 1e-6 * wn.max(1e-300));
            if repeated && wn != 0.0 {
                return None;
            }
            if wn == 0.0 {
                return Some(0.0);
            }
            let residue = (tf.num().eval_complex(*p) / den_prime.eval_complex(*p)).norm();
            Some(match kind {
                ResponseKind::Step => residue / wn,
                ResponseKind::Impulse => residue,
            })
        })
        .collect();
    let largest = sizes.iter().flatten().copied().fold(0.0, f64::max);

    let mut t_finals = Vec::new();
    let mut dts = Vec::new();
    for (p, size) in poles.iter().zip(&sizes) {
        let relevant = size.is_none_or(|s| s > 0.1 * largest);
        let wn = p.norm();
        if !relevant || wn == 0.0 {
            continue;
        }
        if p.im != 0.0 && p.re.abs() <= sqrt_eps {
            t_finals.push(TOTAL_CYCLES * 2.0 * std::f64::consts::PI / wn);
            dts.push(2.0 * std::f64::consts::PI / POINTS_PER_CYCLE / wn);
        } else {
            let t_mode = log_decay / p.re.abs();
            t_finals.push(t_mode);
            dts.push((t_mode / 50.0).min(2.0 * std::f64::consts::PI / POINTS_PER_CYCLE / wn));
        }
    }
    if t_finals.is_empty() {
        return (DEFAULT_T_FINAL_S * 5.0, DEFAULT_DT_S * 5.0);
    }
    let t_final = t_finals.iter().copied().fold(0.0, f64::max) * if origin { 5.0 } else { 1.0 };
    let dt = dts.iter().copied().fold(f64::INFINITY, f64::min);
    (t_final, dt)
}

/// Distance from `x > 0` to the next larger float (numpy's `spacing`).
fn spacing(x: f64) -> f64 {
    x.next_up() - x
}

/// The 1-norm (largest column sum) of the balanced companion matrix of the
/// denominator: the state matrix python-control balances.
fn balanced_companion_norm1(tf: &TransferFunction) -> f64 {
    let mut a = tf.den().companion();
    balance(&mut a);
    a.column_iter()
        .map(|c| c.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// A balanced controllable-canonical state-space realisation.
struct StateSpace {
    a: DMatrix<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    d: f64,
}

impl StateSpace {
    fn from_tf(tf: &TransferFunction) -> Result<Self> {
        if !tf.is_proper() {
            return Err(AnalysisError::Improper);
        }
        let n = tf.order();
        let lead = tf.den().leading();
        let a_coef: Vec<f64> = (0..=n).map(|i| tf.den().coeff(i) / lead).collect();
        let d = tf.num().coeff(n) / lead;
        // Strictly proper part of the numerator: b - d a.
        let b_coef: Vec<f64> = (0..n)
            .map(|i| tf.num().coeff(i) / lead - d * a_coef[i])
            .collect();
        let mut a = tf.den().companion();
        let mut b = vec![0.0; n];
        if n > 0 {
            b[0] = 1.0;
        }
        let mut c: Vec<f64> = (0..n).map(|j| b_coef[n - 1 - j]).collect();
        // a' = T^-1 a T with T = diag(t): b' = T^-1 b, c' = c T.
        let t = balance(&mut a);
        for i in 0..n {
            b[i] /= t[i];
            c[i] *= t[i];
        }
        Ok(Self { a, b, c, d })
    }

    fn n(&self) -> usize {
        self.b.len()
    }

    /// `(exp(A h), integral_0^h exp(A s) ds B)` ([`discretize`]),
    /// row-major.
    fn step_matrices(&self, h: f64) -> (Vec<f64>, Vec<f64>) {
        let n = self.n();
        let b = DMatrix::from_column_slice(n, 1, &self.b);
        let (phi, gamma) = discretize(&self.a, &b, h);
        let phi = (0..n * n).map(|k| phi[(k / n, k % n)]).collect();
        (phi, gamma.as_slice().to_vec())
    }

    /// Samples the response from `x0` on `grid`, with a unit step input
    /// (`step`) or none.
    fn sample(&self, grid: &TimeGrid, mut x: Vec<f64>, step: bool) -> Vec<f64> {
        let (phi, gamma) = self.step_matrices(grid.dt_s());
        let gamma: &[f64] = if step { &gamma } else { &[] };
        let d = if step { self.d } else { 0.0 };
        let mut scratch = vec![0.0; self.n()];
        (0..grid.len)
            .map(|_| {
                let y = self.output(&x) + d;
                advance(&phi, gamma, &mut x, &mut scratch);
                y
            })
            .collect()
    }

    fn output(&self, x: &[f64]) -> f64 {
        self.c.iter().zip(x).map(|(c, x)| c * x).sum()
    }
}

/// `x <- phi x + gamma` (gamma may be empty).
fn advance(phi: &[f64], gamma: &[f64], x: &mut [f64], scratch: &mut [f64]) {
    let n = x.len();
    for i in 0..n {
        let row = &phi[i * n..(i + 1) * n];
        let mut acc = gamma.get(i).copied().unwrap_or(0.0);
        for (p, xj) in row.iter().zip(x.iter()) {
            acc += p * xj;
        }
        scratch[i] = acc;
    }
    x.copy_from_slice(scratch);
}

/// A sum of simple modes: `G(s) = d + sum r_i / (s - p_i)`, with each
/// complex pair stored once (the pole with positive imaginary part, counted
/// twice). Responses are then sums of exponentials, evaluated exactly and
/// cheaply; used when the poles are distinct and non-zero.
struct Modal {
    d: f64,
    /// (pole, residue, weight 1 for a real pole or 2 for a pair).
    modes: Vec<(Complex<f64>, Complex<f64>, f64)>,
}

impl Modal {
    fn new(tf: &TransferFunction, poles: &[Complex<f64>]) -> Option<Self> {
        if !tf.is_proper() || poles.is_empty() {
            return None;
        }
        let scale = poles.iter().map(|p| p.norm()).fold(0.0, f64::max);
        let distinct = poles.iter().enumerate().all(|(i, p)| {
            p.norm() > 1e-9 * scale
                && poles
                    .iter()
                    .skip(i + 1)
                    .all(|q| (p - q).norm() > 1e-4 * p.norm().max(q.norm()))
        });
        let pairs_up = poles.iter().filter(|p| p.im > 0.0).count()
            == poles.iter().filter(|p| p.im < 0.0).count();
        if !distinct || !pairs_up {
            return None;
        }
        let n = tf.order();
        let d = tf.num().coeff(n) / tf.den().leading();
        let strictly_proper = tf.num().sub(&tf.den().scale(d));
        let den_prime = tf.den().derivative();
        let modes: Vec<_> = poles
            .iter()
            .filter(|p| p.im >= 0.0)
            .map(|&p| {
                let r = strictly_proper.eval_complex(p) / den_prime.eval_complex(p);
                (p, r, if p.im > 0.0 { 2.0 } else { 1.0 })
            })
            .collect();
        let finite = modes
            .iter()
            .all(|(_, r, _)| r.re.is_finite() && r.im.is_finite());
        finite.then_some(Self { d, modes })
    }

    /// `sum w Re(c_i e^{p_i t_k})` on the grid, for coefficients `c_i`.
    fn sample(
        &self,
        coef: impl Fn(Complex<f64>, Complex<f64>) -> Complex<f64>,
        grid: &TimeGrid,
        offset: f64,
    ) -> Vec<f64> {
        let h = grid.dt_s();
        let mut terms: Vec<(Complex<f64>, Complex<f64>, f64)> = self
            .modes
            .iter()
            .map(|&(p, r, w)| (coef(p, r), (p * h).exp(), w))
            .collect();
        (0..grid.len)
            .map(|_| {
                let mut y = offset;
                for (c, z, w) in &mut terms {
                    y += *w * c.re;
                    *c *= *z;
                    // A decayed mode would turn subnormal (and slow); it no
                    // longer contributes.
                    if c.re.abs() < 1e-200 && c.im.abs() < 1e-200 {
                        *c = Complex::new(0.0, 0.0);
                    }
                }
                y
            })
            .collect()
    }

    fn step(&self, grid: &TimeGrid) -> Vec<f64> {
        // y(t) = d + sum r/p (e^{pt} - 1)
        let offset = self.d
            - self
                .modes
                .iter()
                .map(|(p, r, w)| w * (r / p).re)
                .sum::<f64>();
        self.sample(|p, r| r / p, grid, offset)
    }

    fn impulse(&self, grid: &TimeGrid) -> Vec<f64> {
        self.sample(|_, r| r, grid, 0.0)
    }

    /// The impulse response (`k = 0`) or its `k`-th derivative at `t`.
    fn impulse_at(&self, t: f64, k: i32) -> f64 {
        self.modes
            .iter()
            .map(|&(p, r, w)| w * (r * p.powi(k) * (p * t).exp()).re)
            .sum()
    }
}

/// The unit step response sampled on `grid`.
pub fn step_response(tf: &TransferFunction, grid: &TimeGrid) -> Result<Vec<f64>> {
    step_response_with_poles(tf, &tf.poles()?, grid)
}

fn step_response_with_poles(
    tf: &TransferFunction,
    poles: &[Complex<f64>],
    grid: &TimeGrid,
) -> Result<Vec<f64>> {
    if let Some(m) = Modal::new(tf, poles) {
        return check_finite(m.step(grid));
    }
    let ss = StateSpace::from_tf(tf)?;
    check_finite(ss.sample(grid, vec![0.0; ss.n()], true))
}

/// The unit impulse response sampled on `grid` (a direct term's impulse at
/// `t = 0` is left out, as python-control leaves it out).
pub fn impulse_response(tf: &TransferFunction, grid: &TimeGrid) -> Result<Vec<f64>> {
    if let Some(m) = Modal::new(tf, &tf.poles()?) {
        return check_finite(m.impulse(grid));
    }
    let ss = StateSpace::from_tf(tf)?;
    // The impulse response is the free response from x(0) = B.
    check_finite(ss.sample(grid, ss.b.clone(), false))
}

fn check_finite(y: Vec<f64>) -> Result<Vec<f64>> {
    if y.iter().all(|v| v.is_finite()) {
        Ok(y)
    } else {
        Err(AnalysisError::NonFinite("time response"))
    }
}

/// The largest absolute value of a response and when it occurs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Peak {
    /// Peak absolute value, in the output's unit.
    pub peak: f64,
    /// Time of the peak, s.
    pub peak_time_s: f64,
}

/// The peak of the impulse response in continuous time: located on the
/// default grid, then refined between the neighbouring samples (where the
/// derivative vanishes).
pub fn impulse_peak(tf: &TransferFunction) -> Result<Peak> {
    let poles = tf.poles()?;
    let grid = grid_for_poles(tf, &poles, ResponseKind::Impulse)?;
    let y = impulse_response(tf, &grid)?;
    let (k, _) = y
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        .ok_or(AnalysisError::NonFinite("impulse response"))?;
    let sampled = Peak {
        peak: y[k].abs(),
        peak_time_s: grid.time(k),
    };
    let (Some(m), true) = (Modal::new(tf, &poles), k > 0 && k + 1 < grid.len) else {
        return Ok(sampled);
    };
    // d|y|/dt = sign(y) y' changes sign from + to - around an interior peak.
    let (a, b) = (grid.time(k - 1), grid.time(k + 1));
    let rate = |t: f64| m.impulse_at(t, 1);
    let (ra, rb) = (rate(a), rate(b));
    if ra.signum() == rb.signum() {
        return Ok(sampled);
    }
    let t = super::refine_root(rate, a, b, ra, rb);
    let peak = m.impulse_at(t, 0).abs();
    Ok(if peak >= sampled.peak {
        Peak {
            peak,
            peak_time_s: t,
        }
    } else {
        sampled
    })
}

/// Step metrics with python-control's `step_info` definitions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct StepInfo {
    /// Time from 10 % to 90 % of the final value, s (None if not reached).
    pub rise_time_s: Option<f64>,
    /// First time after which the response stays within 2 % of the final
    /// value, s (None if it has not settled by the end of the window).
    pub settling_time_s: Option<f64>,
    /// Overshoot above the final value, % of the final value.
    pub overshoot_pct: f64,
    /// Largest absolute value of the response.
    pub peak: f64,
    /// Time of the peak, s.
    pub peak_time_s: f64,
    /// Final value (the DC gain times the step size).
    pub steady_state: f64,
    /// Undershoot below zero, % of the final value.
    pub undershoot_pct: f64,
}

/// Relative band around the final value that counts as settled.
pub const SETTLING_BAND: f64 = 0.02;

/// Step metrics of samples `y` at times `t` with final value `y_final`
/// (python-control's `step_info`). `None` when the final value is zero or
/// not finite, or the samples are empty.
#[must_use]
pub fn step_info(t: &[f64], y: &[f64], y_final: f64) -> Option<StepInfo> {
    if !y_final.is_finite() || y_final == 0.0 || y.is_empty() || t.len() != y.len() {
        return None;
    }
    let sgn = y_final.signum();
    let first_at = |level: f64| y.iter().position(|&v| sgn * (v - level * y_final) >= 0.0);
    let rise_time_s = match (first_at(0.1), first_at(0.9)) {
        (Some(lo), Some(hi)) => Some(t[hi] - t[lo]),
        _ => None,
    };
    let settled = y
        .iter()
        .rposition(|&v| (v / y_final - 1.0).abs() >= SETTLING_BAND)
        .map_or(0, |k| k + 1);
    let settling_time_s = t.get(settled).copied();
    let y_os = y.iter().map(|v| sgn * v).fold(f64::NEG_INFINITY, f64::max);
    let dy = y_os.abs() - y_final.abs();
    let overshoot_pct = if dy > 0.0 {
        (100.0 * dy / y_final).abs()
    } else {
        0.0
    };
    let y_us = y
        .iter()
        .copied()
        .min_by(|a, b| (sgn * a).total_cmp(&(sgn * b)))
        .unwrap_or(0.0);
    let undershoot_pct = if sgn * y_us < 0.0 {
        -100.0 * y_us / y_final
    } else {
        0.0
    };
    let (peak_k, peak) =
        y.iter()
            .map(|v| v.abs())
            .enumerate()
            .fold((0, f64::NEG_INFINITY), |best, (k, v)| {
                if v > best.1 { (k, v) } else { best }
            });
    Some(StepInfo {
        rise_time_s,
        settling_time_s,
        overshoot_pct,
        peak,
        peak_time_s: t[peak_k],
        steady_state: y_final,
        undershoot_pct,
    })
}

/// [`step_info`] with the rise and settling instants interpolated linearly
/// between samples, for finely sampled records (simulations, measurements)
/// whose metrics should not carry the sampling period.
#[must_use]
pub fn step_info_interpolated(t: &[f64], y: &[f64], y_final: f64) -> Option<StepInfo> {
    let mut info = step_info(t, y, y_final)?;
    let sgn = y_final.signum();
    // First time y reaches `level` of the final value, between samples.
    let first_at = |level: f64| {
        let g = |k: usize| sgn * (y[k] - level * y_final);
        let k = (0..y.len()).find(|&k| g(k) >= 0.0)?;
        if k == 0 {
            return Some(t[0]);
        }
        let (a, b) = (g(k - 1), g(k));
        Some(t[k - 1] + (t[k] - t[k - 1]) * (-a) / (b - a))
    };
    info.rise_time_s = match (first_at(0.1), first_at(0.9)) {
        (Some(lo), Some(hi)) => Some(hi - lo),
        _ => None,
    };
    let outside = |k: usize| (y[k] / y_final - 1.0).abs() - SETTLING_BAND;
    info.settling_time_s = match y
        .iter()
        .rposition(|&v| (v / y_final - 1.0).abs() >= SETTLING_BAND)
    {
        None => Some(t[0]),
        Some(k) if k + 1 == y.len() => None,
        Some(k) => {
            let (a, b) = (outside(k), outside(k + 1));
            Some(t[k] + (t[k + 1] - t[k]) * a / (a - b))
        }
    };
    Some(info)
}

/// [`step_info_interpolated`] computed sample by sample, without keeping
/// the record: the same values for the same samples, in constant memory.
#[derive(Debug, Clone)]
pub struct StepTracker {
    y_final: f64,
    sgn: f64,
    first: Option<f64>,
    prev: Option<(f64, f64)>,
    rise_lo: Option<f64>,
    rise_hi: Option<f64>,
    /// The last sample was outside the settling band: its time and excess.
    outside: Option<(f64, f64)>,
    /// When the response last entered the band for good so far.
    settled_at: Option<f64>,
    ever_outside: bool,
    y_os: f64,
    y_us: Option<f64>,
    peak: (f64, f64),
}

impl StepTracker {
    /// A tracker for a step whose final value is `y_final`.
    #[must_use]
    pub fn new(y_final: f64) -> Self {
        Self {
            y_final,
            sgn: y_final.signum(),
            first: None,
            prev: None,
            rise_lo: None,
            rise_hi: None,
            outside: None,
            settled_at: None,
            ever_outside: false,
            y_os: f64::NEG_INFINITY,
            y_us: None,
            peak: (0.0, f64::NEG_INFINITY),
        }
    }

    /// Takes the sample `y` at time `t_s` (times ascending).
    pub fn push(&mut self, t_s: f64, y: f64) {
        let (yf, sgn) = (self.y_final, self.sgn);
        if self.first.is_none() {
            self.first = Some(t_s);
            self.peak.0 = t_s;
        }
        let crossing = |level: f64, prev: Option<(f64, f64)>| {
            let g = |v: f64| sgn * (v - level * yf);
            match prev {
                None => t_s,
                Some((tp, yp)) => {
                    let (a, b) = (g(yp), g(y));
                    tp + (t_s - tp) * (-a) / (b - a)
                }
            }
        };
        if self.rise_lo.is_none() && sgn * (y - 0.1 * yf) >= 0.0 {
            self.rise_lo = Some(crossing(0.1, self.prev));
        }
        if self.rise_hi.is_none() && sgn * (y - 0.9 * yf) >= 0.0 {
            self.rise_hi = Some(crossing(0.9, self.prev));
        }
        let excess = (y / yf - 1.0).abs() - SETTLING_BAND;
        if let Some((tp, a)) = self.outside.take() {
            self.settled_at = Some(tp + (t_s - tp) * a / (a - excess));
        }
        if (y / yf - 1.0).abs() >= SETTLING_BAND {
            self.outside = Some((t_s, excess));
            self.ever_outside = true;
        }
        self.y_os = self.y_os.max(sgn * y);
        if self
            .y_us
            .is_none_or(|u| (sgn * y).total_cmp(&(sgn * u)).is_lt())
        {
            self.y_us = Some(y);
        }
        if y.abs() > self.peak.1 {
            self.peak = (t_s, y.abs());
        }
        self.prev = Some((t_s, y));
    }

    /// The metrics of the samples taken, as [`step_info_interpolated`]
    /// gives them; `None` for no samples or a zero or non-finite final
    /// value.
    #[must_use]
    pub fn finish(&self) -> Option<StepInfo> {
        let yf = self.y_final;
        let t0 = self.first?;
        if !yf.is_finite() || yf == 0.0 {
            return None;
        }
        let dy = self.y_os.abs() - yf.abs();
        let y_us = self.y_us.unwrap_or(0.0);
        Some(StepInfo {
            rise_time_s: match (self.rise_lo, self.rise_hi) {
                (Some(lo), Some(hi)) => Some(hi - lo),
                _ => None,
            },
            settling_time_s: if self.outside.is_some() {
                None
            } else if self.ever_outside {
                self.settled_at
            } else {
                Some(t0)
            },
            overshoot_pct: if dy > 0.0 {
                (100.0 * dy / yf).abs()
            } else {
                0.0
            },
            peak: self.peak.1,
            peak_time_s: self.peak.0,
            steady_state: yf,
            undershoot_pct: if self.sgn * y_us < 0.0 {
                -100.0 * y_us / yf
            } else {
                0.0
            },
        })
    }
}

/// Step metrics of a transfer function on python-control's default time
/// vector; `None` when it has no finite non-zero DC gain.
pub fn step_metrics(tf: &TransferFunction) -> Result<Option<StepInfo>> {
    let Some(y_final) = tf.dc_gain() else {
        return Ok(None);
    };
    let poles = tf.poles()?;
    let grid = grid_for_poles(tf, &poles, ResponseKind::Step)?;
    let y = step_response_with_poles(tf, &poles, &grid)?;
    let t: Vec<f64> = (0..grid.len).map(|k| grid.time(k)).collect();
    Ok(step_info(&t, &y, y_final))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn tf(num: &[f64], den: &[f64]) -> TransferFunction {
        TransferFunction::from_descending(num, den).expect("tf")
    }

    #[test]
    fn streamed_step_metrics_equal_the_whole_record_s() {
        // Records that settle, ring to the end, start settled, fall
        // negative, or hold a NaN: the tracker gives the same metrics as
        // step_info_interpolated on the kept record.
        let t: Vec<f64> = (0..2000).map(|k| f64::from(k) * 1e-3).collect();
        let records: Vec<(Vec<f64>, f64)> = vec![
            (
                t.iter()
                    .map(|&t| 1.0 - (-8.0 * t).exp() * (30.0 * t).cos())
                    .collect(),
                1.0,
            ),
            (
                t.iter().map(|&t| 1.0 + 0.5 * (40.0 * t).sin()).collect(),
                1.0,
            ),
            (t.iter().map(|_| -2.0).collect(), -2.0),
            (
                t.iter()
                    .map(|&t| -3.0 * (1.0 - (-5.0 * t).exp()) + 0.2 * (90.0 * t).sin())
                    .collect(),
                -3.0,
            ),
            (
                t.iter()
                    .map(|&t| if t == 0.5 { f64::NAN } else { t })
                    .collect(),
                1.0,
            ),
        ];
        for (y, y_final) in records {
            let mut tracker = StepTracker::new(y_final);
            for (&t, &y) in t.iter().zip(&y) {
                tracker.push(t, y);
            }
            let want = step_info_interpolated(&t, &y, y_final);
            let got = tracker.finish();
            assert_eq!(format!("{got:?}"), format!("{want:?}"));
        }
        assert_eq!(StepTracker::new(1.0).finish(), None);
        let mut zero = StepTracker::new(0.0);
        zero.push(0.0, 1.0);
        assert_eq!(zero.finish(), None);
    }

    #[test]
    fn first_order_lag_rises_in_ln9_tau() {
        // Closed form: 10-90 % rise of 1 - exp(-t/tau) takes ln(9) tau; it
        // enters the 2 % band at ln(50) tau. A fine grid removes sampling.
        let tau = 0.05;
        let g = tf(&[3.0], &[tau, 1.0]);
        let grid = TimeGrid::new(0.5, 200_001);
        let y = step_response(&g, &grid).expect("step");
        let t: Vec<f64> = (0..grid.len).map(|k| grid.time(k)).collect();
        let info = step_info(&t, &y, 3.0).expect("info");
        assert_relative_eq!(
            info.rise_time_s.expect("rise"),
            9f64.ln() * tau,
            max_relative = 1e-4
        );
        assert_relative_eq!(
            info.settling_time_s.expect("settle"),
            50f64.ln() * tau,
            max_relative = 1e-4
        );
        assert_eq!(info.overshoot_pct, 0.0);
        assert_relative_eq!(info.steady_state, 3.0);
    }

    #[test]
    fn interpolated_metrics_do_not_carry_the_sampling() {
        // A coarse record of 1 - exp(-t/tau): interpolation recovers
        // ln(9) tau to well within one sample.
        let tau = 0.05;
        let grid = TimeGrid::new(0.5, 501);
        let g = tf(&[1.0], &[tau, 1.0]);
        let y = step_response(&g, &grid).expect("step");
        let t: Vec<f64> = (0..grid.len).map(|k| grid.time(k)).collect();
        let info = step_info_interpolated(&t, &y, 1.0).expect("info");
        assert_relative_eq!(
            info.rise_time_s.expect("rise"),
            9f64.ln() * tau,
            max_relative = 1e-3
        );
        assert_relative_eq!(
            info.settling_time_s.expect("settle"),
            50f64.ln() * tau,
            max_relative = 1e-3
        );
    }

    #[test]
    fn second_order_overshoot_matches_closed_form() {
        // wn^2/(s^2 + 2 zeta wn s + wn^2): overshoot exp(-pi zeta/sqrt(1-zeta^2)),
        // peak time pi/(wn sqrt(1-zeta^2)).
        let (zeta, wn): (f64, f64) = (0.3, 12.0);
        let g = tf(&[wn * wn], &[1.0, 2.0 * zeta * wn, wn * wn]);
        let grid = TimeGrid::new(3.0, 300_001);
        let y = step_response(&g, &grid).expect("step");
        let t: Vec<f64> = (0..grid.len).map(|k| grid.time(k)).collect();
        let info = step_info(&t, &y, 1.0).expect("info");
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let os = 100.0 * (-std::f64::consts::PI * zeta / (1.0 - zeta * zeta).sqrt()).exp();
        assert_relative_eq!(info.overshoot_pct, os, max_relative = 1e-6);
        assert_relative_eq!(
            info.peak_time_s,
            std::f64::consts::PI / wd,
            max_relative = 1e-4
        );
        assert_relative_eq!(info.peak, 1.0 + os / 100.0, max_relative = 1e-8);
    }

    #[test]
    fn step_samples_are_exact_for_a_lag() {
        let g = tf(&[1.0], &[0.2, 1.0]);
        let grid = TimeGrid::new(1.0, 11);
        let y = step_response(&g, &grid).expect("step");
        for (k, v) in y.iter().enumerate() {
            assert_relative_eq!(*v, 1.0 - (-grid.time(k) / 0.2).exp(), epsilon = 1e-14);
        }
    }

    #[test]
    fn repeated_and_zero_poles_use_the_state_space_path() {
        // 1/(s+1)^2: step 1 - e^-t (1 + t). 1/(s (s+1)): step t - 1 + e^-t.
        let grid = TimeGrid::new(5.0, 51);
        let y = step_response(&tf(&[1.0], &[1.0, 2.0, 1.0]), &grid).expect("step");
        let z = step_response(&tf(&[1.0], &[1.0, 1.0, 0.0]), &grid).expect("step");
        for k in 0..grid.len {
            let t = grid.time(k);
            assert_relative_eq!(y[k], 1.0 - (-t).exp() * (1.0 + t), epsilon = 1e-12);
            assert_relative_eq!(z[k], t - 1.0 + (-t).exp(), epsilon = 1e-12);
        }
        // Impulse of 1/(s+1)^2 is t e^-t.
        let h = impulse_response(&tf(&[1.0], &[1.0, 2.0, 1.0]), &grid).expect("impulse");
        for (k, v) in h.iter().enumerate() {
            let t = grid.time(k);
            assert_relative_eq!(*v, t * (-t).exp(), epsilon = 1e-12);
        }
    }

    #[test]
    fn modal_and_state_space_paths_agree() {
        // A stiff fourth-order loop with a complex pair: both ways of
        // computing the step give the same samples.
        let g = tf(&[5.0, 300.0, 2000.0], &[1e-3, 1.5, 60.0, 900.0, 2000.0]);
        let poles = g.poles().expect("poles");
        let grid = default_grid(&g, ResponseKind::Step).expect("grid");
        let modal = Modal::new(&g, &poles).expect("distinct poles").step(&grid);
        let ss = StateSpace::from_tf(&g).expect("ss");
        let (phi, gamma) = ss.step_matrices(grid.dt_s());
        let mut x = vec![0.0; ss.n()];
        let mut scratch = x.clone();
        for (k, m) in modal.iter().enumerate() {
            let y = ss.output(&x) + ss.d;
            assert_relative_eq!(*m, y, epsilon = 1e-9, max_relative = 1e-9);
            advance(&phi, &gamma, &mut x, &mut scratch);
            let _ = k;
        }
    }

    #[test]
    fn impulse_of_two_lags_peaks_at_the_closed_form_time() {
        // 1/((s+1)(s+5)) has impulse (e^-t - e^-5t)/4, peak at ln(5)/4.
        let g = tf(&[1.0], &[1.0, 6.0, 5.0]);
        let p = impulse_peak(&g).expect("peak");
        let tp = 5f64.ln() / 4.0;
        assert_relative_eq!(p.peak_time_s, tp, max_relative = 1e-6);
        assert_relative_eq!(
            p.peak,
            ((-tp).exp() - (-5.0 * tp).exp()) / 4.0,
            max_relative = 1e-9
        );
    }

    #[test]
    fn default_grid_follows_the_slowest_relevant_mode() {
        // One pole at -2: horizon ln(1000)/2, spacing horizon/50, 100 points.
        let g = tf(&[2.0], &[1.0, 2.0]);
        let grid = default_grid(&g, ResponseKind::Step).expect("grid");
        assert_relative_eq!(grid.t_final_s, 1000f64.ln() / 2.0, max_relative = 1e-12);
        assert_eq!(grid.len, 100);
        // A fast mode that hardly contributes does not shorten the spacing:
        // 1/((s+1)(s+1000)) is the example in python-control's notes.
        let g = tf(&[1.0], &[1.0, 1001.0, 1000.0]);
        let grid = default_grid(&g, ResponseKind::Step).expect("grid");
        assert_relative_eq!(grid.t_final_s, 1000f64.ln(), max_relative = 1e-9);
        assert_eq!(grid.len, 100);
    }

    #[test]
    fn unsettled_response_has_no_settling_time() {
        let t = [0.0, 1.0, 2.0];
        let y = [0.0, 0.5, 0.9];
        let info = step_info(&t, &y, 1.0).expect("info");
        assert_eq!(info.settling_time_s, None);
        assert_eq!(info.rise_time_s, Some(2.0 - 1.0));
        assert!(step_info(&t, &y, 0.0).is_none());
    }

    #[test]
    fn negative_final_value_is_measured_by_magnitude() {
        let t = [0.0, 1.0, 2.0, 3.0];
        let y = [0.0, -0.5, -1.2, -1.0];
        let info = step_info(&t, &y, -1.0).expect("info");
        assert_relative_eq!(info.overshoot_pct, 20.0, max_relative = 1e-12);
        assert_relative_eq!(info.peak, 1.2);
        assert_eq!(info.peak_time_s, 2.0);
    }
}
