//! The sampled loop analysed exactly, as the simulation runs it: the plant
//! discretised with a zero-order hold on the plant steps between events,
//! the controller's own discrete recursion ([`crate::blocks::Pidf::update`]),
//! and the camera taking a frame every `camera_every` plant steps that
//! reaches the controller `camera_latency_steps` later and is held until
//! the next one arrives.
//!
//! The loop is periodic with the common period `P = lcm(controller_every,
//! camera_every)` plant steps. It is lifted over that period: the state at
//! the start of one period maps linearly to the state at the start of the
//! next, and the loop is broken at the camera's measurements used in the
//! period (the frames some controller sample reads). The closed-loop
//! verdict is exact for any rates: every eigenvalue of the lifted
//! closed-loop state matrix inside the unit circle.
//!
//! When the period holds one measurement (the camera's period divides the
//! controller's, as in the `dspace` profile, or the controller's divides
//! the camera's), the lifted loop is a single-input single-output discrete
//! loop `L(z)` at the rate `1/P`, and its margins are read on the unit
//! circle up to the Nyquist frequency `1/(2P)` with the definitions of
//! [`crate::analysis::delayed_stability`]: phase unwrapped continuously from 0 Hz,
//! worse is lower, every crossing listed. Otherwise (the `webcam` profile:
//! 30 fps against a 1 kHz controller is a ten-frame period) the loop has no
//! single frequency response; the gain margins are then the exact factors
//! by which the measurement may be scaled before the lifted loop loses
//! stability (found on its eigenvalues), and no phase margin is given.

use std::collections::BTreeMap;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

use nalgebra::{Complex, DMatrix};
use serde::{Deserialize, Serialize};

use crate::analysis::{
    AllMargins, AnalysisError, DiskMargin, GainMarginPoint, Margins, PhaseMarginPoint, Result,
};
use crate::blocks::Zoh;
use crate::params::sim::Timing;
use crate::params::{Gains, InvalidValue, PlantParams};

/// Most states of the lifted loop (plant, controller and frames in flight)
/// analysed; a longer camera latency against the sampling is refused.
pub const MAX_SAMPLED_STATES: usize = 150;

/// Most work one analysis of a sampled loop may take, in multiply-adds
/// (about, as [`work_bound`] counts them before any is done): a loop that
/// could take more is refused with the reason. Some seconds on a debug
/// build, a tenth of one on a release build (docs/performance.md).
pub const MAX_SAMPLED_WORK: u64 = 100_000_000;

/// Most evaluations of a loop's frequency response in its margins.
const MAX_RESPONSES: usize = 15_000;

/// Most crossings of a periodic loop refined to full precision, the
/// nearest to 0 dB first (more are given to the search grid's 0.5 dB).
const MAX_REFINED_CROSSINGS: usize = 4;

/// Most controller samples in one common period of camera and controller.
pub const MAX_PERIOD_SAMPLES: u64 = 1_000_000;

/// Most measurements in one common period (a periodic loop's inputs).
const MAX_PERIOD_FRAMES: usize = 200;

/// Gain factors of the periodic loop's search, from 1e-3 to 1e3.
const GAIN_STEPS: usize = 240;

/// Stability and margins of the sampled loop, exactly as the simulation
/// samples it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SampledStability {
    /// Whether every closed-loop pole of the lifted discrete loop is inside
    /// the unit circle.
    pub stable: bool,
    /// Largest pole magnitude of the lifted closed loop over one period
    /// `period_s` (for the `dspace` profile the period is one 1 kHz
    /// controller sample).
    pub max_pole_magnitude: f64,
    /// The same per controller sample, `max_pole_magnitude^(1/samples)`.
    pub max_pole_magnitude_per_sample: f64,
    /// Closed-loop poles outside the unit circle.
    pub unstable_poles: usize,
    /// Headline margins (as [`crate::analysis::DelayedStability::margins`] defines
    /// them); for a periodic loop only the gain margin.
    pub margins: Margins,
    /// Every crossing (for a periodic loop: every gain factor, as dB, at
    /// which the lifted loop changes stability, with `hz` 0).
    pub all: AllMargins,
    /// Whether the margins come from a frequency response (one measurement
    /// per period); false for a periodic loop.
    pub frequency_response: bool,
    /// The balanced disk margin, read on the unit circle up to Nyquist
    /// (alpha 0 when unstable); `None` for a periodic loop, which has no
    /// frequency response.
    #[serde(default)]
    pub disk_margin: Option<DiskMargin>,
    /// Plant step of the simulation, Hz.
    pub plant_rate_hz: f64,
    /// Controller sampling rate, Hz.
    pub controller_rate_hz: f64,
    /// Camera frame rate, Hz.
    pub camera_rate_hz: f64,
    /// Camera latency, ms.
    pub camera_latency_ms: f64,
    /// Common period of camera and controller, s.
    pub period_s: f64,
    /// Controller samples per period.
    pub samples_per_period: u64,
    /// Camera measurements the controller uses per period.
    pub frames_per_period: usize,
    /// States of the lifted loop.
    pub states: usize,
}

/// The plant of one axis, `dx/dt = A x + B v_c`, `x = [v_pwm, i, omega,
/// shaft angle]` (the simulation's own matrices).
fn plant(p: &PlantParams) -> ([[f64; 4]; 4], [[f64; 1]; 4]) {
    super::plant_model(p)
}

/// The loop lifted over one period, broken at the measurements: `z+ = A z
/// + B u`, `y = C z + D u`, with `u` the measurements the controller reads
/// (instead of the angles the camera saw) and `y` those angles.
struct Lifted {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    c: DMatrix<f64>,
    d: DMatrix<f64>,
    period_steps: u64,
    samples: u64,
    /// States before the frames in flight (plant and controller).
    core: usize,
    /// Whether `d` is strictly lower triangular (frames in time order).
    d_lower: bool,
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 { a } else { gcd(b, a % b) }
}

fn refuse(key: &str, value: f64, reason: &'static str) -> AnalysisError {
    AnalysisError::Invalid(InvalidValue {
        key: key.to_owned(),
        value,
        reason,
    })
}

/// The frame schedule: which camera frames the controller reads.
struct Schedule {
    ek: i64,
    ec: i64,
    latency: i64,
}

impl Schedule {
    /// The frame (its plant step) the controller reads at step `j`: the
    /// newest one delivered, `latency` steps after it was taken.
    fn read_at(&self, j: i64) -> i64 {
        (j - self.latency).div_euclid(self.ec) * self.ec
    }

    /// Frames taken in `[lo, hi)` that some controller sample reads,
    /// ascending.
    fn used_frames(&self, lo: i64, hi: i64) -> Vec<i64> {
        let mut out = Vec::new();
        if self.ec >= self.ek {
            let mut c = lo.div_euclid(self.ec) * self.ec;
            if c < lo {
                c += self.ec;
            }
            while c < hi {
                // Read by a controller sample in [c + L, c + L + ec).
                let first = (c + self.latency).div_euclid(self.ek) * self.ek;
                let first = if first < c + self.latency {
                    first + self.ek
                } else {
                    first
                };
                if first < c + self.latency + self.ec {
                    out.push(c);
                }
                c += self.ec;
            }
        } else {
            let mut j = (lo + self.latency).div_euclid(self.ek) * self.ek;
            while j < hi + self.latency + self.ec {
                let c = self.read_at(j);
                if (lo..hi).contains(&c) && out.last() != Some(&c) {
                    out.push(c);
                }
                j += self.ek;
            }
        }
        out
    }
}

/// The most work (multiply-adds, about) analysing a loop lifted over
/// `samples` controller samples, with `n` states and `m` measurements per
/// period, can take: the lift (each event combines a few rows of `n + m`),
/// the closed loop's eigenvalues, and the margins (on the frequency
/// response for one measurement, at most [`MAX_RESPONSES`] evaluations of
/// a 7-state solve fed by the frames in flight; on the eigenvalues of the
/// loop with its measurements scaled for more).
pub(crate) fn work_bound(samples: usize, n: usize, m: usize) -> u64 {
    let (s, n, m) = (samples as u64, n as u64, m as u64);
    let lift = (s + m) * 8 * (n + m);
    let solve = closed_work(n as usize, m as usize, true) + 10 * n * n * n;
    let margins = if m == 1 {
        MAX_RESPONSES as u64 * (7 * 7 * 7 + 8 * n)
    } else {
        // The grid, and each refined crossing's halvings (to 1e-9).
        (GAIN_STEPS as u64 + 1 + 27 * MAX_REFINED_CROSSINGS as u64) * solve
    };
    lift + solve + margins
}

/// The refusal of a loop whose analysis could take `work` multiply-adds,
/// `m` measurements a period.
fn too_much_work(work: u64, m: usize) -> AnalysisError {
    AnalysisError::Invalid(InvalidValue {
        key: "sim".to_owned(),
        value: work as f64,
        reason: if m > 1 {
            "is the work (multiply-adds) the margins of this periodic sampled loop could take, \
             with its frames in flight and its measurements per period: more than the 1e8 \
             analysed (a shorter camera latency, or camera and controller rates that divide \
             each other)"
        } else {
            "is the work (multiply-adds) this sampled loop's analysis could take, with its \
             frames in flight and its controller samples per period: more than the 1e8 analysed \
             (a shorter camera latency, or rates closer together)"
        },
    })
}

/// Multiply-adds of one closed-loop matrix with `n` states and `m`
/// measurements: `A + k B (I - kD)^{-1} C`, the solve triangular or not.
fn closed_work(n: usize, m: usize, lower: bool) -> u64 {
    let (n, m) = (n as u64, m as u64);
    let solve = if lower {
        m * m * n / 2
    } else {
        m * m * m + n * m * m
    };
    solve + n * n * m
}

/// Lifts the sampled loop over its period (see the module's docs).
fn lift(p: &PlantParams, g: &Gains, t: &Timing) -> Result<Lifted> {
    let ek = u64::from(t.controller_every.max(1));
    let ec = u64::from(t.camera_every.max(1));
    let latency = u64::from(t.camera_latency_steps);
    let period = ek / gcd(ek, ec) * ec;
    let samples = period / ek;
    if samples > MAX_PERIOD_SAMPLES {
        return Err(refuse(
            "sim.camera_rate_hz",
            1.0 / t.camera_dt_s(),
            "and the controller's rate have a common period of more than a million controller \
             samples: the sampled loop is not analysed (choose rates whose ratio is a simpler \
             fraction)",
        ));
    }
    // Frames in flight: about latency / max(ec, ek) of them.
    if latency / ec.max(ek) > MAX_SAMPLED_STATES as u64 {
        return Err(refuse(
            "sim.camera_latency_ms",
            t.camera_latency_s() * 1e3,
            "spans more than 150 controller samples or camera frames: the sampled loop would \
             have too many states to analyse",
        ));
    }
    let s = Schedule {
        ek: ek as i64,
        ec: ec as i64,
        latency: latency as i64,
    };
    let period_i = period as i64;
    // Frames taken before the period and read in it or later.
    // (The controller's sample at step 0 reads the oldest of them.)
    let pre: Vec<i64> = s.used_frames(s.read_at(0), 0);
    let inside = s.used_frames(0, period_i);
    if inside.len() > MAX_PERIOD_FRAMES || 7 + pre.len() > MAX_SAMPLED_STATES {
        return Err(refuse(
            "sim.camera_rate_hz",
            1.0 / t.camera_dt_s(),
            "gives the sampled loop too many measurements per common period with the \
             controller to analyse",
        ));
    }
    let n = 7 + pre.len();
    let m = inside.len();
    let work = work_bound(samples as usize, n, m);
    if work > MAX_SAMPLED_WORK {
        return Err(too_much_work(work, m));
    }
    let width = n + m;
    let unit = |i: usize| {
        let mut r = vec![0.0; width];
        r[i] = 1.0;
        r
    };
    let combine = |terms: &[(f64, &Vec<f64>)]| -> Vec<f64> {
        let mut r = vec![0.0; width];
        for (k, row) in terms {
            if *k != 0.0 {
                for (x, y) in r.iter_mut().zip(row.iter()) {
                    *x += k * y;
                }
            }
        }
        r
    };
    let mut x: [Vec<f64>; 4] = std::array::from_fn(unit);
    let (mut integral, mut high, mut last_e) = (unit(4), unit(5), unit(6));
    let mut v_c = vec![0.0; width];
    let mut frames: BTreeMap<i64, Vec<f64>> = pre
        .iter()
        .enumerate()
        .map(|(i, &c)| (c, unit(7 + i)))
        .collect();
    let mut outputs: Vec<Vec<f64>> = Vec::with_capacity(m);

    let (ap, bp) = plant(p);
    let kg = p.gear_ratio;
    let dt = t.plant_dt_s;
    let dt_c = t.controller_dt_s();
    let Gains { kp, ki, kd, n: nf } = *g;
    let xf = nf * dt_c;
    let decay = (-xf).exp();
    let pass = if xf > 0.0 { -(-xf).exp_m1() / xf } else { 1.0 };
    let mut zohs: BTreeMap<i64, Zoh<4, 1>> = BTreeMap::new();
    let mut advance = |x: &mut [Vec<f64>; 4], v_c: &Vec<f64>, steps: i64| {
        if steps <= 0 {
            return;
        }
        let z = zohs
            .entry(steps)
            .or_insert_with(|| Zoh::new(&ap, &bp, dt * steps as f64));
        let old = x.clone();
        for (i, row) in x.iter_mut().enumerate() {
            *row = combine(&[
                (z.phi[i][0], &old[0]),
                (z.phi[i][1], &old[1]),
                (z.phi[i][2], &old[2]),
                (z.phi[i][3], &old[3]),
                (z.gamma[i][0], v_c),
            ]);
        }
    };

    // Events in time order: a frame is taken before a controller sample
    // at the same step (the simulation's order).
    let mut events: Vec<(i64, bool)> = inside.iter().map(|&c| (c, true)).collect();
    events.extend((0..samples as i64).map(|i| (i * s.ek, false)));
    events.sort_by_key(|&(time, frame)| (time, !frame));
    let mut now = 0;
    for (time, is_frame) in events {
        advance(&mut x, &v_c, time - now);
        now = time;
        if is_frame {
            let k = outputs.len();
            outputs.push(combine(&[(kg, &x[3])]));
            frames.insert(time, unit(n + k));
        } else {
            let read = s.read_at(time);
            let measured = frames.get(&read).ok_or(AnalysisError::NonFinite(
                "the sampled loop's frame schedule (a frame read before it was taken)",
            ))?;
            let e = combine(&[(-1.0, measured)]);
            let new_high = combine(&[(decay, &high), (pass, &e), (-pass, &last_e)]);
            v_c = combine(&[(kp, &e), (1.0, &integral), (kd * nf, &new_high)]);
            high = new_high;
            integral = combine(&[(1.0, &integral), (ki * dt_c, &e)]);
            last_e = e;
            frames.retain(|&c, _| c >= read);
        }
    }
    advance(&mut x, &v_c, period_i - now);
    let mut rows: Vec<Vec<f64>> = x.to_vec();
    rows.extend([integral, high, last_e]);
    for &c in &pre {
        let row = frames.get(&(c + period_i)).ok_or(AnalysisError::NonFinite(
            "the sampled loop's frame schedule (not periodic)",
        ))?;
        rows.push(row.clone());
    }
    let a = DMatrix::from_fn(n, n, |i, j| rows[i][j]);
    let b = DMatrix::from_fn(n, m, |i, j| rows[i][n + j]);
    let c = DMatrix::from_fn(m, n, |i, j| outputs[i][j]);
    let d = DMatrix::from_fn(m, m, |i, j| outputs[i][n + j]);
    if a.iter().chain(b.iter()).any(|v| !v.is_finite()) {
        return Err(AnalysisError::NonFinite("the lifted sampled loop"));
    }
    let d_lower = (0..m).all(|i| (i..m).all(|j| d[(i, j)] == 0.0));
    Ok(Lifted {
        a,
        b,
        c,
        d,
        period_steps: period,
        samples,
        core: 7,
        d_lower,
    })
}

impl Lifted {
    /// The closed-loop state matrix with the measurements scaled by `k`:
    /// `u = k y`.
    fn closed(&self, k: f64) -> Option<DMatrix<f64>> {
        let m = self.d.nrows();
        if !self.d_lower {
            let i_kd = DMatrix::<f64>::identity(m, m) - &self.d * k;
            let inv = i_kd.try_inverse()?;
            return Some(&self.a + &self.b * (inv * &self.c) * k);
        }
        // A frame's angle depends only on frames read before it was taken:
        // D is strictly lower triangular, and X = (I - kD)^{-1} C comes by
        // forward substitution, O(m^2 n).
        let mut x = self.c.clone();
        let cols = x.ncols();
        for i in 1..m {
            for j in 0..i {
                let f = k * self.d[(i, j)];
                if f != 0.0 {
                    for col in 0..cols {
                        let v = x[(j, col)];
                        x[(i, col)] += f * v;
                    }
                }
            }
        }
        Some(&self.a + &self.b * x * k)
    }

    /// `T(z) = C (zI - A)^{-1} B + D` for one measurement, at `z = e^{j theta}`.
    #[cfg(test)]
    fn response(&self, theta: f64) -> Complex<f64> {
        Response::new(self).at(theta)
    }
}

/// The frequency response of a loop with one measurement per period,
/// ready to evaluate: `T(z) = C (zI - A)^{-1} B + D`.
///
/// The frames in flight are a delay line: a frame enters from the input,
/// moves one place each period and leaves when read, so the state matrix
/// is block upper triangular, `[[A11, A12], [0, A22]]` with `A22`
/// nilpotent. Then `(zI - A22)^{-1} = sum_k A22^k z^{-k-1}` is finite and
/// `T` is the core's 7 x 7 solve fed by two polynomials in `1/z`: each
/// evaluation costs `O(7 p)` for `p` frames in flight, not a dense `n x n`
/// solve. A matrix without that shape is solved on its Hessenberg form,
/// `O(n^2)` an evaluation.
enum Response {
    Chain {
        a11: DMatrix<f64>,
        b1: Vec<f64>,
        c1: Vec<f64>,
        d: f64,
        /// `A12 A22^k b2`, k = 0, 1, ..
        g: Vec<Vec<f64>>,
        /// `c2 A22^k b2`.
        h: Vec<f64>,
    },
    Hessenberg {
        h: DMatrix<f64>,
        /// `Q^T b`.
        b: Vec<f64>,
        /// `c Q`.
        c: Vec<f64>,
        d: f64,
    },
}

impl Response {
    fn new(lifted: &Lifted) -> Self {
        Self::chain(lifted).unwrap_or_else(|| {
            let (q, h) = lifted.a.clone().hessenberg().unpack();
            let b = (q.transpose() * lifted.b.column(0))
                .iter()
                .copied()
                .collect();
            let c = (lifted.c.row(0) * &q).iter().copied().collect();
            Response::Hessenberg {
                h,
                b,
                c,
                d: lifted.d[(0, 0)],
            }
        })
    }

    /// The delay-line form, when the lifted matrices have it.
    fn chain(l: &Lifted) -> Option<Self> {
        let (n, k) = (l.a.nrows(), l.core);
        let p = n.checked_sub(k)?;
        // The frames never depend on the core's state, and move as a
        // delay line (each row of A22 a unit vector or zero).
        let lower_zero = (k..n).all(|i| (0..k).all(|j| l.a[(i, j)] == 0.0));
        let moves: Option<Vec<Option<usize>>> = (k..n)
            .map(|i| {
                let ones: Vec<usize> = (k..n).filter(|&j| l.a[(i, j)] != 0.0).collect();
                match ones.as_slice() {
                    [] => Some(None),
                    [j] if l.a[(i, *j)] == 1.0 => Some(Some(*j - k)),
                    _ => None,
                }
            })
            .collect();
        let moves = moves?;
        if !lower_zero {
            return None;
        }
        let b: Vec<f64> = l.b.column(0).iter().copied().collect();
        let c: Vec<f64> = l.c.row(0).iter().copied().collect();
        let mut v: Vec<f64> = b[k..].to_vec();
        let (mut g, mut h) = (Vec::new(), Vec::new());
        for _ in 0..p {
            if v.iter().all(|&x| x == 0.0) {
                break;
            }
            g.push(
                (0..k)
                    .map(|i| (0..p).map(|j| l.a[(i, k + j)] * v[j]).sum())
                    .collect(),
            );
            h.push((0..p).map(|j| c[k + j] * v[j]).sum());
            // v <- A22 v.
            v = moves.iter().map(|m| m.map_or(0.0, |j| v[j])).collect();
        }
        // Nilpotent: nothing is left after p periods.
        if v.iter().any(|&x| x != 0.0) {
            return None;
        }
        Some(Response::Chain {
            a11: l.a.view((0, 0), (k, k)).into_owned(),
            b1: b[..k].to_vec(),
            c1: c[..k].to_vec(),
            d: l.d[(0, 0)],
            g,
            h,
        })
    }

    /// Multiply-adds one evaluation takes, about.
    fn work(&self) -> u64 {
        match self {
            Response::Chain { a11, g, .. } => {
                let k = a11.nrows() as u64;
                k * k * k + (k + 1) * g.len() as u64
            }
            Response::Hessenberg { h, .. } => {
                let n = h.nrows() as u64;
                n * n
            }
        }
    }

    /// `T(e^{j theta})`.
    fn at(&self, theta: f64) -> Complex<f64> {
        let z = Complex::from_polar(1.0, theta);
        let zero = Complex::new(0.0, 0.0);
        match self {
            Response::Chain {
                a11,
                b1,
                c1,
                d,
                g,
                h,
            } => {
                let k = a11.nrows();
                let w = z.inv();
                // sum_k v_k w^{k+1} by Horner.
                let mut u = vec![zero; k];
                let mut y = zero;
                for (gk, hk) in g.iter().zip(h).rev() {
                    for (ui, gi) in u.iter_mut().zip(gk) {
                        *ui = (*ui + gi) * w;
                    }
                    y = (y + hk) * w;
                }
                let m = DMatrix::<Complex<f64>>::from_fn(k, k, |i, j| {
                    let diag = if i == j { z } else { zero };
                    diag - Complex::new(a11[(i, j)], 0.0)
                });
                let rhs =
                    DMatrix::<Complex<f64>>::from_fn(k, 1, |i, _| u[i] + Complex::new(b1[i], 0.0));
                let Some(x) = m.lu().solve(&rhs) else {
                    return Complex::new(f64::INFINITY, 0.0);
                };
                let mut out = y + Complex::new(*d, 0.0);
                for i in 0..k {
                    out += x[(i, 0)] * c1[i];
                }
                out
            }
            Response::Hessenberg { h, b, c, d } => {
                let Some(x) = hessenberg_solve(h, z, b) else {
                    return Complex::new(f64::INFINITY, 0.0);
                };
                x.iter()
                    .zip(c)
                    .fold(Complex::new(*d, 0.0), |acc, (xi, ci)| acc + xi * ci)
            }
        }
    }
}

/// Solves `(zI - H) x = b` for an upper Hessenberg `H`: Gaussian
/// elimination with the pivot chosen between the two rows that hold each
/// column's entries, then back substitution; `O(n^2)`. `None` when
/// singular.
fn hessenberg_solve(h: &DMatrix<f64>, z: Complex<f64>, b: &[f64]) -> Option<Vec<Complex<f64>>> {
    let n = h.nrows();
    let mut m: Vec<Vec<Complex<f64>>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| {
                    let diag = if i == j { z } else { Complex::new(0.0, 0.0) };
                    if j + 1 < i {
                        Complex::new(0.0, 0.0)
                    } else {
                        diag - Complex::new(h[(i, j)], 0.0)
                    }
                })
                .collect()
        })
        .collect();
    let mut r: Vec<Complex<f64>> = b.iter().map(|&v| Complex::new(v, 0.0)).collect();
    for k in 0..n.saturating_sub(1) {
        if m[k + 1][k].norm() > m[k][k].norm() {
            m.swap(k, k + 1);
            r.swap(k, k + 1);
        }
        if m[k][k].norm() == 0.0 {
            continue;
        }
        let f = m[k + 1][k] / m[k][k];
        if f != Complex::new(0.0, 0.0) {
            let (top, bottom) = m.split_at_mut(k + 1);
            for (x, y) in bottom[0][k..].iter_mut().zip(&top[k][k..]) {
                *x -= f * y;
            }
            let rk = r[k];
            r[k + 1] -= f * rk;
        }
    }
    let mut x = vec![Complex::new(0.0, 0.0); n];
    for i in (0..n).rev() {
        let mut s = r[i];
        for j in i + 1..n {
            s -= m[i][j] * x[j];
        }
        if m[i][i].norm() == 0.0 {
            return None;
        }
        x[i] = s / m[i][i];
    }
    x.iter()
        .all(|v| v.re.is_finite() && v.im.is_finite())
        .then_some(x)
}

fn eigen(m: &DMatrix<f64>) -> Vec<Complex<f64>> {
    m.complex_eigenvalues().iter().copied().collect()
}

fn spectral_radius(m: &DMatrix<f64>) -> f64 {
    eigen(m).iter().map(|z| z.norm()).fold(0.0, f64::max)
}

/// What analysing a sampled loop cost, in the units it is bounded in.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct SampledCost {
    /// States of the lifted loop.
    pub states: usize,
    /// Evaluations of the loop's frequency response.
    pub responses: usize,
    /// Multiply-adds those took, about.
    pub response_work: u64,
    /// Eigenvalue problems of the lifted loop's size (each with its
    /// closed-loop matrix).
    pub eigen_solves: usize,
    /// Measurements per period.
    pub frames: usize,
    /// Whether the closed loops were built by forward substitution.
    pub lower: bool,
}

impl SampledCost {
    /// The whole work, in multiply-adds, about (an eigenvalue problem of
    /// `n` states is some `10 n^3`).
    pub(crate) fn work(&self) -> u64 {
        let n = self.states as u64;
        let solve = 10 * n * n * n + closed_work(self.states, self.frames, self.lower);
        self.response_work + self.eigen_solves as u64 * solve
    }
}

/// Stability and margins of the sampled loop of one axis with `timing`
/// (see the module's docs). For a continuous timing (the `paper` profile)
/// the loop is sampled at the plant rate all the same.
pub fn sampled_stability(
    plant: &PlantParams,
    gains: &Gains,
    timing: &Timing,
) -> Result<SampledStability> {
    Ok(sampled_stability_costed(plant, gains, timing)?.0)
}

/// [`sampled_stability`] and what it cost.
pub(crate) fn sampled_stability_costed(
    plant: &PlantParams,
    gains: &Gains,
    timing: &Timing,
) -> Result<(SampledStability, SampledCost)> {
    plant.validate()?;
    gains.validate()?;
    let lifted = lift(plant, gains, timing)?;
    let frames = lifted.d.nrows();
    let mut cost = SampledCost {
        states: lifted.a.nrows(),
        frames,
        lower: lifted.d_lower,
        ..SampledCost::default()
    };
    if !lifted.d_lower {
        // The bound counted triangular solves; a general one costs more.
        let extra = (GAIN_STEPS + 2 + 27 * MAX_REFINED_CROSSINGS) as u64
            * (closed_work(cost.states, frames, false) - closed_work(cost.states, frames, true));
        let work = work_bound(lifted.samples as usize, cost.states, frames) + extra;
        if work > MAX_SAMPLED_WORK {
            return Err(too_much_work(work, frames));
        }
    }
    let closed = lifted
        .closed(1.0)
        .ok_or(AnalysisError::NonFinite("the closed sampled loop"))?;
    let poles = eigen(&closed);
    cost.eigen_solves += 1;
    let max_pole = poles.iter().map(|z| z.norm()).fold(0.0, f64::max);
    if !max_pole.is_finite() {
        return Err(AnalysisError::NonFinite("the sampled loop's poles"));
    }
    let unstable_poles = poles.iter().filter(|z| z.norm() >= 1.0).count();
    let stable = unstable_poles == 0;
    let period_s = timing.plant_dt_s * lifted.period_steps as f64;
    let (margins, all, frequency_response, disk_margin) = if frames == 1 {
        let (m, a, d) = frequency_margins(&lifted, gains, period_s, stable, &mut cost)?;
        (m, a, true, d)
    } else {
        let (m, a) = gain_factor_margins(&lifted, stable, &mut cost);
        (m, a, false, None)
    };
    Ok((
        SampledStability {
            stable,
            max_pole_magnitude: max_pole,
            max_pole_magnitude_per_sample: max_pole.powf(1.0 / lifted.samples as f64),
            unstable_poles,
            margins,
            all,
            frequency_response,
            disk_margin,
            plant_rate_hz: 1.0 / timing.plant_dt_s,
            controller_rate_hz: 1.0 / timing.controller_dt_s(),
            camera_rate_hz: 1.0 / timing.camera_dt_s(),
            camera_latency_ms: timing.camera_latency_s() * 1e3,
            period_s,
            samples_per_period: lifted.samples,
            frames_per_period: frames,
            states: lifted.a.nrows(),
        },
        cost,
    ))
}

/// Points of the search over `theta` in `(0, pi]`.
const GRID_POINTS: usize = 4000;

/// Steps of the regula falsi (Illinois) that finds a crossing between two
/// grid points: it converges in a handful; this bounds the rest.
const CROSSING_STEPS: usize = 40;

/// Most nested halvings of one grid step where the phase or the gain
/// turns fast.
const MAX_HALVINGS: usize = 40;

/// The margins of a loop with one measurement per period, read on the
/// unit circle (`theta = 2 pi f period_s`, up to Nyquist).
fn frequency_margins(
    lifted: &Lifted,
    gains: &Gains,
    period_s: f64,
    stable: bool,
    cost: &mut SampledCost,
) -> Result<(Margins, AllMargins, Option<DiskMargin>)> {
    let response = Response::new(lifted);
    let evaluations = std::cell::Cell::new(0usize);
    // L = -T: the measurement enters the error with a minus sign.
    let l = |theta: f64| {
        evaluations.set(evaluations.get() + 1);
        -response.at(theta)
    };
    // Plant integrator, and the controller's when Ki > 0: the phase starts
    // at -90 deg per integrator.
    let start = -FRAC_PI_2 * if gains.ki > 0.0 { 2.0 } else { 1.0 };
    let hz = |theta: f64| theta / (TAU * period_s);
    let on_branch = |raw: f64, near: f64| raw + TAU * ((near - raw) / TAU).round();
    // A log grid refined where the phase or the gain turns fast.
    let lo = 1e-7f64;
    let eval = |theta: f64, prev_phase: f64| {
        let g = l(theta);
        (theta, g.norm().ln(), on_branch(g.arg(), prev_phase))
    };
    let mut pts: Vec<(f64, f64, f64)> = vec![eval(lo, start)];
    for k in 1..GRID_POINTS {
        if evaluations.get() >= MAX_RESPONSES {
            return Err(refuse(
                "sim",
                MAX_RESPONSES as f64,
                "evaluations of the sampled loop's frequency response do not follow it (its \
                 phase turns too fast): its margins are not analysed",
            ));
        }
        let theta = if k + 1 == GRID_POINTS {
            PI
        } else {
            lo * (PI / lo).powf(k as f64 / (GRID_POINTS - 1) as f64)
        };
        // Points between the last one and `theta`, halving the step while
        // the phase turns by more than 0.3 rad or the gain by 0.5 neper.
        let mut targets = vec![theta];
        while let Some(&target) = targets.last() {
            let prev = *pts.last().unwrap_or(&(lo, 0.0, start));
            let next = eval(target, prev.2);
            let fast = (next.2 - prev.2).abs() > 0.3 || (next.1 - prev.1).abs() > 0.5;
            if fast && target - prev.0 > 1e-9 * target && targets.len() < MAX_HALVINGS {
                targets.push(0.5 * (prev.0 + target));
            } else {
                pts.push(next);
                targets.pop();
            }
        }
    }
    // A sign change of `f` between two neighbouring points, closed in on
    // by the Illinois form of the regula falsi.
    let bisect =
        |mut a: (f64, f64, f64), mut b: (f64, f64, f64), f: &dyn Fn(&(f64, f64, f64)) -> f64| {
            let (mut fa, mut fb) = (f(&a), f(&b));
            let mut side = 0i8;
            for _ in 0..CROSSING_STEPS {
                if (b.0 - a.0).abs() <= 1e-13 * b.0.abs()
                    || fa == fb
                    || evaluations.get() >= MAX_RESPONSES
                {
                    break;
                }
                let t = (a.0 * fb - b.0 * fa) / (fb - fa);
                let t = if t > a.0.min(b.0) && t < a.0.max(b.0) {
                    t
                } else {
                    0.5 * (a.0 + b.0)
                };
                let mid = eval(t, a.2);
                let fm = f(&mid);
                if fm == 0.0 {
                    return mid;
                }
                if (fm > 0.0) == (fa > 0.0) {
                    a = mid;
                    fa = fm;
                    if side == -1 {
                        fb *= 0.5;
                    }
                    side = -1;
                } else {
                    b = mid;
                    fb = fm;
                    if side == 1 {
                        fa *= 0.5;
                    }
                    side = 1;
                }
            }
            if f(&a).abs() < f(&b).abs() { a } else { b }
        };
    let mut all = AllMargins::default();
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        if (a.1 > 0.0) != (b.1 > 0.0) {
            let r = bisect(a, b, &|p| p.1);
            all.phase.push(PhaseMarginPoint {
                hz: hz(r.0),
                deg: 180.0 + r.2.to_degrees(),
            });
        }
        // Levels -180 + 360 k between the two phases.
        let (plo, phi) = (a.2.min(b.2), a.2.max(b.2));
        let first = ((plo - PI) / TAU).ceil();
        let last = ((phi - PI) / TAU).floor();
        let mut k = first;
        while k <= last {
            let level = PI + TAU * k;
            if (a.2 > level) != (b.2 > level) {
                let r = bisect(a, b, &|p| p.2 - level);
                let gm = -20.0 * r.1 / std::f64::consts::LN_10;
                if gm.is_finite() {
                    all.gain.push(GainMarginPoint {
                        hz: hz(r.0),
                        db: gm,
                    });
                }
            }
            k += 1.0;
        }
    }
    // The curve ends on the real axis at Nyquist: a crossing there if the
    // phase is on a level.
    if let Some(end) = pts.last() {
        let kk = (end.2 - PI) / TAU;
        if (kk - kk.round()).abs() < 1e-6 && all.gain.last().is_none_or(|g| g.hz < hz(PI) * 0.999) {
            all.gain.push(GainMarginPoint {
                hz: hz(PI),
                db: -20.0 * end.1 / std::f64::consts::LN_10,
            });
        }
    }
    let mut margins = Margins::default();
    let headline = if stable {
        all.gain.first()
    } else {
        all.gain.iter().find(|p| p.db < 0.0)
    };
    if let Some(p) = headline {
        margins.gain_margin_db = Some(p.db);
        margins.phase_crossover_hz = Some(p.hz);
    }
    if let Some(p) = all.phase.iter().min_by(|a, b| a.deg.total_cmp(&b.deg)) {
        margins.phase_margin_deg = Some(p.deg);
        margins.gain_crossover_hz = Some(p.hz);
    }
    // The disk margin (balanced): the peak of |S - 1/2| over the points
    // (ln |L| and the unwrapped phase give L back), refined by golden
    // section around the best while evaluations are left.
    let disk = if stable {
        let value = |ln_g: f64, phase: f64| {
            let l = Complex::from_polar(ln_g.exp(), phase);
            (Complex::new(1.0, 0.0) / (1.0 + l) - 0.5).norm()
        };
        let best = (0..pts.len())
            .max_by(|&a, &b| value(pts[a].1, pts[a].2).total_cmp(&value(pts[b].1, pts[b].2)));
        best.map(|k| {
            let (mut theta, mut v) = (pts[k].0, value(pts[k].1, pts[k].2));
            if evaluations.get() + GOLDEN_STEPS <= MAX_RESPONSES {
                let (a, b) = (
                    pts[k.saturating_sub(1)].0,
                    pts[(k + 1).min(pts.len() - 1)].0,
                );
                let at = |t: f64| {
                    evaluations.set(evaluations.get() + 1);
                    (Complex::new(1.0, 0.0) / (1.0 - response.at(t)) - 0.5).norm()
                };
                let t = crate::analysis::golden_max(at, a, b, 1e-12 * b);
                let vt = {
                    evaluations.set(evaluations.get() + 1);
                    (Complex::new(1.0, 0.0) / (1.0 - response.at(t)) - 0.5).norm()
                };
                if vt > v {
                    (theta, v) = (t, vt);
                }
            }
            DiskMargin::of(1.0 / v, 0.0, hz(theta))
        })
    } else {
        Some(DiskMargin::unstable(0.0))
    };
    cost.responses += evaluations.get();
    cost.response_work += evaluations.get() as u64 * response.work();
    Ok((margins, all, disk))
}

/// Evaluations the golden-section refinement of the disk margin takes at
/// most (to a bracket of 1e-12 from one grid step).
const GOLDEN_STEPS: usize = 210;

/// The gain factors (as dB, `hz` 0) at which a periodic loop changes
/// stability, from the eigenvalues of the lifted loop with its
/// measurements scaled: the headline is the nearest one above 1 for a
/// stable loop (how much the gain may grow), the nearest below 1 for an
/// unstable one (negative dB).
fn gain_factor_margins(
    lifted: &Lifted,
    stable: bool,
    cost: &mut SampledCost,
) -> (Margins, AllMargins) {
    let solves = std::cell::Cell::new(0usize);
    let radius = |k: f64| {
        solves.set(solves.get() + 1);
        lifted
            .closed(k)
            .map_or(f64::INFINITY, |m| spectral_radius(&m))
    };
    // Factors from 1e-3 to 1e3 (-60 to +60 dB).
    let steps = GAIN_STEPS;
    let factor = |i: usize| 10f64.powf(-3.0 + 6.0 * i as f64 / steps as f64);
    // The grid first: where the loop changes stability.
    let mut brackets = Vec::new();
    let mut prev = (factor(0), radius(factor(0)) < 1.0);
    for i in 1..=steps {
        let k = factor(i);
        let now = (k, radius(k) < 1.0);
        if now.1 != prev.1 {
            brackets.push((prev.0, now.0, prev.1));
        }
        prev = now;
    }
    // Then the crossings nearest to 0 dB, to 1e-9 in the factor (1e-8
    // dB); the rest at the grid's midpoint.
    let mut order: Vec<usize> = (0..brackets.len()).collect();
    order.sort_by(|&a, &b| {
        let near = |i: usize| (brackets[i].0 * brackets[i].1).ln().abs();
        near(a).total_cmp(&near(b))
    });
    let mut all = AllMargins::default();
    let mut found = vec![0.0; brackets.len()];
    for (rank, &i) in order.iter().enumerate() {
        let (mut a, mut b, was_stable) = brackets[i];
        while rank < MAX_REFINED_CROSSINGS && b / a > 1.0 + 1e-9 {
            let m = (a * b).sqrt();
            if (radius(m) < 1.0) == was_stable {
                a = m;
            } else {
                b = m;
            }
        }
        found[i] = 20.0 * (a * b).sqrt().log10();
    }
    all.gain = found
        .into_iter()
        .map(|db| GainMarginPoint { hz: 0.0, db })
        .collect();
    cost.eigen_solves += solves.get();
    let mut margins = Margins::default();
    let pick = if stable {
        all.gain.iter().find(|p| p.db > 0.0)
    } else {
        all.gain.iter().rev().find(|p| p.db < 0.0)
    };
    if let Some(p) = pick {
        margins.gain_margin_db = Some(p.db);
        margins.phase_crossover_hz = None;
    }
    (margins, all)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::sim::{Profile, SimParams};
    use approx::assert_relative_eq;

    fn timing(profile: Profile) -> Timing {
        SimParams {
            profile,
            ..SimParams::default()
        }
        .resolve()
        .expect("timing")
    }

    fn with_n(n: f64) -> Gains {
        Gains {
            n,
            ..Gains::PAPER_TUNED
        }
    }

    #[test]
    fn dspace_loop_matches_python_control_c2d() {
        // python-control 0.10: c2d(P, 1 ms, 'zoh') in series with the
        // z-domain form of Pidf::update, C(z) = Kp + Ki T z^-1/(1 - z^-1)
        // + Kd N p (1 - z^-1)/(1 - a z^-1), a = e^{-N T}, p = (1 - a)/(N T);
        // feedback(L, 1).poles() and margin(L). (N = 1e4 was unstable, |z|
        // 1.07, with the step-invariant derivative the simulation used
        // before; the ramp-invariant one is stable at any N T.)
        let cases = [
            (
                343.64,
                0.995_066_68,
                4.156_196,
                286.152_6,
                57.599_59,
                92.527_01,
            ),
            (
                1e4,
                0.995_091_25,
                6.103_060,
                446.959_7,
                69.842_03,
                90.886_64,
            ),
        ];
        for (n, pole, gm, wpc, pm, wgc) in cases {
            let s = sampled_stability(&PlantParams::PAPER, &with_n(n), &timing(Profile::Dspace))
                .expect("analysis");
            assert!(s.stable, "N = {n}");
            assert!(s.frequency_response);
            assert_eq!((s.samples_per_period, s.frames_per_period), (1, 1));
            assert_relative_eq!(s.controller_rate_hz, 1000.0, max_relative = 1e-12);
            assert_relative_eq!(s.max_pole_magnitude, pole, max_relative = 1e-7);
            let m = s.margins;
            assert_relative_eq!(
                m.gain_margin_db.expect("gm"),
                20.0 * f64::log10(gm),
                epsilon = 1e-3
            );
            assert_relative_eq!(
                m.phase_crossover_hz.expect("wpc"),
                wpc / TAU,
                max_relative = 1e-4
            );
            assert_relative_eq!(m.phase_margin_deg.expect("pm"), pm, epsilon = 1e-3);
            assert_relative_eq!(
                m.gain_crossover_hz.expect("wgc"),
                wgc / TAU,
                max_relative = 1e-4
            );
        }
    }

    #[test]
    fn dspace_loop_response_approaches_the_continuous_one_at_low_frequency() {
        let (p, g) = (PlantParams::PAPER, Gains::PAPER_TUNED);
        let lifted = lift(&p, &g, &timing(Profile::Dspace)).expect("lift");
        let continuous = crate::model::LoopModel::paper(&p, &g).open_loop();
        // 1 Hz at 1 kHz: the gain within 0.5 %, and the sampling lags by
        // less than one sample (the hold's half sample, the controller's
        // integrator's half sample).
        let w = TAU;
        let l = -lifted.response(w * 1e-3);
        let c = continuous.freq_response(w);
        assert_relative_eq!(l.norm(), c.norm(), max_relative = 5e-3);
        let lag = (c.arg() - l.arg()).to_degrees();
        assert!(lag > 0.0 && lag < 360.0 * 1e-3, "{lag}");
    }

    #[test]
    fn webcam_loop_is_periodic_and_unstable_with_the_tuned_gains() {
        let t = timing(Profile::Webcam);
        let s = sampled_stability(&PlantParams::PAPER, &Gains::PAPER_TUNED, &t).expect("analysis");
        // 30 fps = 333 plant steps against 10: a period of 3330 steps, ten
        // frames and 333 controller samples.
        assert_eq!((s.samples_per_period, s.frames_per_period), (333, 10));
        assert!(!s.frequency_response);
        assert!(!s.stable && s.max_pole_magnitude > 1.0);
        // Worse is lower: the measurement must be scaled down to stabilise.
        assert!(
            s.margins.gain_margin_db.expect("gm") < 0.0,
            "{:?}",
            s.margins
        );
        let low = Gains {
            kp: 0.1 * Gains::PAPER_TUNED.kp,
            ki: 0.1 * Gains::PAPER_TUNED.ki,
            kd: 0.0,
            ..Gains::PAPER_TUNED
        };
        let s = sampled_stability(&PlantParams::PAPER, &low, &t).expect("analysis");
        assert!(s.stable && s.margins.gain_margin_db.expect("gm") > 0.0);
    }

    #[test]
    fn frame_latency_adds_whole_samples_of_delay() {
        // dspace with a 3 ms camera latency (30 plant steps): three samples
        // of delay at 1 kHz, each -360 f T deg of phase at the crossover.
        let base = timing(Profile::Dspace);
        let late = SimParams {
            profile: Profile::Dspace,
            camera_latency_ms: Some(3.0),
            ..SimParams::default()
        }
        .resolve()
        .expect("timing");
        let (p, g) = (PlantParams::PAPER, Gains::PAPER_TUNED);
        let a = sampled_stability(&p, &g, &base).expect("base");
        let b = sampled_stability(&p, &g, &late).expect("late");
        assert_eq!(b.states, a.states + 3);
        let (fa, fb) = (
            a.margins.gain_crossover_hz.expect("wgc"),
            b.margins.gain_crossover_hz.expect("wgc"),
        );
        assert_relative_eq!(fa, fb, max_relative = 1e-9);
        assert_relative_eq!(
            b.margins.phase_margin_deg.expect("pm"),
            a.margins.phase_margin_deg.expect("pm") - 360.0 * fa * 3e-3,
            epsilon = 1e-6
        );
    }

    fn camera(rate_hz: f64, latency_ms: f64) -> Timing {
        SimParams {
            profile: Profile::Webcam,
            camera_rate_hz: Some(rate_hz),
            camera_latency_ms: Some(latency_ms),
            quantize: Some(false),
            ..SimParams::default()
        }
        .resolve()
        .expect("timing")
    }

    /// `C (zI - A)^{-1} B + D` by a dense LU, for comparison.
    fn dense(l: &Lifted, theta: f64) -> Complex<f64> {
        let n = l.a.nrows();
        let z = Complex::from_polar(1.0, theta);
        let m = DMatrix::<Complex<f64>>::from_fn(n, n, |i, j| {
            let diag = if i == j { z } else { Complex::new(0.0, 0.0) };
            diag - Complex::new(l.a[(i, j)], 0.0)
        });
        let rhs = DMatrix::<Complex<f64>>::from_fn(n, 1, |i, _| Complex::new(l.b[(i, 0)], 0.0));
        let x = m.lu().solve(&rhs).expect("regular");
        (0..n).fold(Complex::new(l.d[(0, 0)], 0.0), |acc, i| {
            acc + x[(i, 0)] * l.c[(0, i)]
        })
    }

    #[test]
    fn the_frames_in_flight_are_a_delay_line_solved_in_closed_form() {
        // A 1 kHz camera 100 ms late: 100 frames in flight, 107 states.
        let l = lift(
            &PlantParams::PAPER,
            &Gains::PAPER_TUNED,
            &camera(1000.0, 100.0),
        )
        .expect("lift");
        assert_eq!(l.a.nrows(), 107);
        let chain = Response::new(&l);
        assert!(matches!(chain, Response::Chain { .. }));
        let (q, h) = l.a.clone().hessenberg().unpack();
        let hessenberg = Response::Hessenberg {
            h,
            b: (q.transpose() * l.b.column(0)).iter().copied().collect(),
            c: (l.c.row(0) * &q).iter().copied().collect(),
            d: l.d[(0, 0)],
        };
        for theta in [1e-6, 1e-3, 0.1, 0.5, 1.0, 2.0, 3.0, PI] {
            let want = dense(&l, theta);
            for got in [chain.at(theta), hessenberg.at(theta)] {
                assert_relative_eq!(got.re, want.re, epsilon = 1e-9 * want.norm());
                assert_relative_eq!(got.im, want.im, epsilon = 1e-9 * want.norm());
            }
        }
        // An evaluation is a 7-state solve and the line, not 107^3.
        assert!(chain.work() < 2_000, "{}", chain.work());
    }

    #[test]
    fn the_sampled_loops_disk_margin_is_the_peak_of_its_balanced_sensitivity() {
        let (p, g) = (PlantParams::PAPER, Gains::PAPER_TUNED);
        let t = timing(Profile::Dspace);
        let s = sampled_stability(&p, &g, &t).expect("analysis");
        let d = s.disk_margin.expect("a disk margin");
        // A dense scan of the same response on the unit circle.
        let lifted = lift(&p, &g, &t).expect("lift");
        let response = Response::new(&lifted);
        let peak = (1..=200_000)
            .map(|i| {
                let theta = PI * f64::from(i) / 200_000.0;
                (Complex::new(1.0, 0.0) / (1.0 - response.at(theta)) - 0.5).norm()
            })
            .fold(0.0, f64::max);
        assert_relative_eq!(d.alpha, 1.0 / peak, max_relative = 1e-6);
        assert!(d.alpha <= 1.0 / peak * (1.0 + 1e-12));
        // Sampling costs margin: below the continuous loop's 0.9606.
        let continuous = crate::analyze(crate::Axis::Yaw, &p, &g, 0.0).expect("analysis");
        let c = continuous.closed_loop.disk_margin.expect("disk").alpha;
        assert!(d.alpha < c && d.alpha > 0.8 * c, "{} {c}", d.alpha);
        // A periodic loop has none; an unstable one alpha 0.
        let webcam = sampled_stability(&p, &g, &timing(Profile::Webcam)).expect("analysis");
        assert_eq!(webcam.disk_margin, None);
    }

    #[test]
    fn every_analysed_loop_costs_at_most_its_bounded_work() {
        let (p, g) = (PlantParams::PAPER, Gains::PAPER_TUNED);
        for t in [
            timing(Profile::Dspace),
            timing(Profile::Webcam),
            camera(1000.0, 100.0),
            camera(1000.0, 120.0),
            // 300 fps against 1 kHz: ten frames a period, 12 in flight.
            camera(300.0, 40.0),
        ] {
            let (s, cost) = sampled_stability_costed(&p, &g, &t).expect("analysis");
            assert_eq!(cost.states, s.states);
            let bound = work_bound(s.samples_per_period as usize, s.states, s.frames_per_period);
            assert!(cost.work() <= bound, "{cost:?} > {bound}");
            assert!(bound <= MAX_SAMPLED_WORK, "{bound}");
            if s.frequency_response {
                assert_eq!(cost.eigen_solves, 1, "{cost:?}");
                assert!(cost.responses <= MAX_RESPONSES, "{cost:?}");
            } else {
                assert!(cost.lower, "frames in time order: {cost:?}");
            }
        }
    }

    #[test]
    fn loops_that_would_cost_more_are_refused_before_the_work_with_a_reason() {
        let (p, g) = (PlantParams::PAPER, Gains::PAPER_TUNED);
        // 300 fps, 100 ms: a periodic loop of 38 states, whose gain margins
        // are hundreds of eigenvalue problems.
        let e = sampled_stability(&p, &g, &camera(300.0, 100.0)).expect_err("too much work");
        assert!(e.to_string().contains("periodic sampled loop"), "{e}");
        assert!(e.to_string().contains("1e8"), "{e}");
        // 290 frames in flight: minutes of dense solves once.
        let e = sampled_stability(&p, &g, &camera(1000.0, 290.0)).expect_err("too many states");
        assert!(e.to_string().contains("too many states"), "{e}");
    }

    #[test]
    fn latencies_too_long_to_lift_are_refused_with_a_reason() {
        let t = SimParams {
            profile: Profile::Dspace,
            camera_latency_ms: Some(900.0),
            ..SimParams::default()
        }
        .resolve()
        .expect("timing");
        let e = sampled_stability(&PlantParams::PAPER, &Gains::PAPER_TUNED, &t)
            .expect_err("too many states");
        assert!(e.to_string().contains("too many states"), "{e}");
    }
}
