//! Stability and margins of a loop with a pure delay, `L(s) e^{-sT}`.
//!
//! The verdict is the Nyquist criterion. The phase of `L(jw) e^{-jwT}` is
//! followed continuously from `w = 0+`: it is the sum of the phases of L's
//! factors `(jw - r)`, each monotone in w, less `w T`. The curve can only
//! encircle -1 by crossing the negative real axis where `|L| > 1`, so the
//! clockwise encirclements are the net number of levels `-180 - 360 k` deg
//! the phase passes over each band of frequencies where `|L| > 1` (between
//! gain crossovers), twice for the mirror half at negative frequencies; the
//! indentation around poles at the origin (an arc at infinity, clockwise by
//! 180 deg per pole) joins the band that starts at `w = 0` to its mirror.
//! The unstable closed-loop poles are then `Z = N + P`, with P the open-loop
//! poles in the right half-plane.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use nalgebra::Complex;
use serde::{Deserialize, Serialize};

use super::freq::{
    Margins, delay_margin_s, gain_crossovers, magnitude_crossings, phase_crossovers,
    phase_margin_deg,
};
use super::tf::TransferFunction;
use super::{AnalysisError, Result};
use crate::params::InvalidValue;

/// The longest delay analysed, s. Longer ones are refused: the phase turns
/// once per `1/T` Hz, so the crossings to list grow with the delay (the
/// paper loop lists 165 at 1 s), and a second is already ninety times the
/// paper loop's delay margin (11.4 ms) and a camera at one frame a second.
pub const MAX_DELAY_S: f64 = 1.0;

/// Phase crossings are listed up to the frequency beyond which the loop gain
/// stays below this, dB (gain margins above 40 dB are not worth listing).
pub const LISTED_GAIN_FLOOR_DB: f64 = -40.0;

/// The gain margin read at one crossing of the phase through
/// -180 deg (or -540, ..., or +180, ...).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct GainMarginPoint {
    /// Frequency of the phase crossing, Hz.
    pub hz: f64,
    /// Gain margin there, dB: `-20 log10 |L|`, negative where `|L| > 1`.
    pub db: f64,
}

/// The phase margin at one gain crossover.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct PhaseMarginPoint {
    /// Frequency of the gain crossover (`|L| = 1`), Hz.
    pub hz: f64,
    /// Phase margin there, deg: `180 + phase`, with the phase (delay
    /// included) unwrapped continuously from 0 Hz, so it may be below -180.
    pub deg: f64,
}

/// Every crossing, as MATLAB's `allmargin` lists them, lowest frequency
/// first.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
pub struct AllMargins {
    /// Gain margins at the phase crossings (with a delay, those up to where
    /// the loop gain stays below [`LISTED_GAIN_FLOOR_DB`]).
    pub gain: Vec<GainMarginPoint>,
    /// Phase margins at the gain crossovers.
    pub phase: Vec<PhaseMarginPoint>,
}

/// Stability and margins of a loop with its delay, defined so that worse is
/// lower: a loop the verdict calls unstable shows no positive headline gain
/// margin, nor (if it is stable open loop) a positive phase margin. A
/// stable loop may still show negative ones: a conditionally stable loop's
/// gain margin (lowering the gain that much destabilises it), or a phase
/// margin past a stability switch at a longer delay.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct DelayedStability {
    /// Whether the closed loop with the delay is stable (Nyquist criterion).
    pub stable: bool,
    /// Closed-loop poles in the right half-plane, with the delay.
    pub unstable_poles: usize,
    /// Headline margins: the gain margin at the lowest-frequency phase
    /// crossing (for an unstable loop, at the lowest-frequency one where
    /// `|L| > 1`, and none if there is none) and the worst (lowest) phase
    /// margin over the gain crossovers, phase unwrapped with the delay.
    pub margins: Margins,
    /// Every crossing.
    pub all: AllMargins,
    /// Delay margin less the delay, ms: negative once the delay exceeds the
    /// delay margin. `None` when the loop is unstable without delay or has
    /// no gain crossover (then no delay destabilises it).
    pub delay_left_ms: Option<f64>,
    /// The delay assumed, ms.
    pub delay_ms: f64,
    /// The disk margin of the loop with the delay (set by the axis's
    /// analysis, [`crate::analyze`]; `None` elsewhere, and for a loop of
    /// zero gain).
    #[serde(default)]
    pub disk_margin: Option<super::DiskMargin>,
}

/// Stability and margins of `l * e^{-s delay_s}` under unity negative
/// feedback. `delay_s` must be finite, not negative and at most
/// [`MAX_DELAY_S`].
pub fn delayed_stability(l: &TransferFunction, delay_s: f64) -> Result<DelayedStability> {
    check_delay_s(delay_s)?;
    if !l.is_proper() {
        return Err(AnalysisError::Improper);
    }
    let closed_poles = l.unity_feedback()?.poles()?;
    let stable_without_delay = closed_poles.iter().all(|p| p.re < 0.0);
    let delay_left_ms = if stable_without_delay {
        delay_margin_s(l)?.map(|dm| (dm - delay_s) * 1e3)
    } else {
        None
    };
    let delay_ms = delay_s * 1e3;
    let phase = LoopPhase::new(l, delay_s)?;
    let Some(phase) = phase else {
        // L = 0: the closed loop is the open loop.
        let unstable = l.poles()?.iter().filter(|p| p.re > 0.0).count();
        return Ok(DelayedStability {
            stable: unstable == 0,
            unstable_poles: unstable,
            margins: Margins::default(),
            all: AllMargins::default(),
            delay_left_ms,
            delay_ms,
            disk_margin: None,
        });
    };
    let crossovers = gain_crossovers(l)?;
    let open_unstable = phase.poles.iter().filter(|p| p.re > 0.0).count();
    let encircled = phase.encirclements(&crossovers)?;
    let unstable_poles = usize::try_from(encircled + open_unstable as i64).unwrap_or(0);

    let phase_points: Vec<PhaseMarginPoint> = crossovers
        .iter()
        .map(|&w| PhaseMarginPoint {
            hz: w / TAU,
            deg: phase.margin_deg(w),
        })
        .collect();
    let gain_points = phase.gain_margin_points(&crossovers)?;

    let stable = unstable_poles == 0;
    let mut margins = Margins::default();
    // An unstable loop has no room to grow its gain: read the margin where
    // it is already negative (a positive one below it would be the gain
    // increase that passes -1 again, which stabilises rather).
    let headline = if stable {
        gain_points.first()
    } else {
        gain_points.iter().find(|p| p.db < 0.0)
    };
    if let Some(first) = headline {
        margins.gain_margin_db = Some(first.db);
        margins.phase_crossover_hz = Some(first.hz);
    }
    if let Some(worst) = phase_points
        .iter()
        .filter(|p| p.deg.is_finite())
        .min_by(|a, b| a.deg.total_cmp(&b.deg))
    {
        margins.phase_margin_deg = Some(worst.deg);
        margins.gain_crossover_hz = Some(worst.hz);
    }
    Ok(DelayedStability {
        stable,
        unstable_poles,
        margins,
        all: AllMargins {
            gain: gain_points,
            phase: phase_points,
        },
        delay_left_ms,
        delay_ms,
        disk_margin: None,
    })
}

/// Refuses delays that are not finite, negative, or above [`MAX_DELAY_S`].
pub fn check_delay_s(delay_s: f64) -> std::result::Result<(), InvalidValue> {
    let reason = if !delay_s.is_finite() || delay_s < 0.0 {
        "must be a finite number, not negative"
    } else if delay_s > MAX_DELAY_S {
        "must be at most 1 s"
    } else {
        return Ok(());
    };
    Err(InvalidValue {
        key: "delay_s".into(),
        value: delay_s,
        reason,
    })
}

/// Largest total phase change (rad) over one step of the crossing search:
/// with at most one level within reach, no crossing hides inside a step.
const MAX_STEP_TURN: f64 = 0.3;

/// Bound on the steps of the crossing search (never reached below
/// [`MAX_DELAY_S`] for the paper's loops; a guard against odd inputs).
const MAX_STEPS: usize = 2_000_000;

/// A point of the crossing search: frequency, phase and each factor's phase.
#[derive(Debug, Clone)]
struct Sample {
    w: f64,
    phase: f64,
    factors: Vec<f64>,
}

/// The phase of `L(jw) e^{-jwT}`, unwrapped continuously over `w >= 0`.
#[derive(Debug)]
struct LoopPhase<'a> {
    l: &'a TransferFunction,
    delay_s: f64,
    zeros: Vec<Complex<f64>>,
    poles: Vec<Complex<f64>>,
    /// Added to the sum of the factors' phases (a whole number of half
    /// turns: the sign of the leading coefficients and the branch).
    offset: f64,
    /// Poles at the origin less zeros there.
    integrators: i64,
    /// Low-frequency gain `K0` of `L ~ K0 / s^k`.
    dc_gain: f64,
    /// The phase at `w = 0+`, rad: `-90 k` deg, less 180 when `K0 < 0`.
    start: f64,
}

impl<'a> LoopPhase<'a> {
    /// `None` for `L = 0`.
    fn new(l: &'a TransferFunction, delay_s: f64) -> Result<Option<Self>> {
        if l.num().is_zero() {
            return Ok(None);
        }
        let zeros = l.zeros()?;
        let poles = l.poles()?;
        let at_origin = |r: &[Complex<f64>]| r.iter().filter(|z| z.norm() == 0.0).count() as i64;
        let integrators = at_origin(&poles) - at_origin(&zeros);
        let lowest = |c: &[f64]| c.iter().copied().find(|&c| c != 0.0).unwrap_or(0.0);
        let dc_gain = lowest(l.num().coeffs()) / lowest(l.den().coeffs());
        let start = -(integrators as f64) * FRAC_PI_2 - if dc_gain > 0.0 { 0.0 } else { PI };
        let mut out = Self {
            l,
            delay_s,
            zeros,
            poles,
            offset: 0.0,
            integrators,
            dc_gain,
            start,
        };
        out.offset = PI * ((start - out.factor_sum(0.0)) / PI).round();
        Ok(Some(out))
    }

    /// The phase of each factor `jw - r`, zeros first.
    fn factors(&self, w: f64) -> Vec<f64> {
        self.zeros
            .iter()
            .chain(&self.poles)
            .map(|&r| factor_phase(r, w))
            .collect()
    }

    fn factor_sum(&self, w: f64) -> f64 {
        let z: f64 = self.zeros.iter().map(|&r| factor_phase(r, w)).sum();
        let p: f64 = self.poles.iter().map(|&r| factor_phase(r, w)).sum();
        z - p
    }

    /// The phase from the factors alone, rad (smooth, continuous).
    fn analytic(&self, w: f64) -> f64 {
        self.factor_sum(w) + self.offset - w * self.delay_s
    }

    /// The phase of `L(jw) e^{-jwT}`, rad: `arg` of the response put on the
    /// branch of the continuous phase.
    fn phase(&self, w: f64) -> f64 {
        if w == 0.0 {
            return self.start;
        }
        let g = self.l.freq_response(w);
        let smooth = self.analytic(w);
        if !g.re.is_finite() || !g.im.is_finite() || g.norm() == 0.0 {
            return smooth;
        }
        let raw = g.arg() - w * self.delay_s;
        raw + TAU * ((smooth - raw) / TAU).round()
    }

    /// `180 + phase` at `w`, deg. Computed as the delay-free analysis wraps
    /// it and then moved by whole turns, so that without a delay and on the
    /// principal branch it is bit for bit [`super::margins`]'s value.
    fn margin_deg(&self, w: f64) -> f64 {
        let wrapped = phase_margin_deg(self.l.freq_response(w).arg() - w * self.delay_s);
        let unwrapped = 180.0 + self.analytic(w).to_degrees();
        wrapped + 360.0 * ((unwrapped - wrapped) / 360.0).round()
    }

    /// The phase as `w -> infinity`, `None` with a delay (it falls without
    /// bound).
    fn at_infinity(&self) -> Option<f64> {
        (self.delay_s == 0.0).then_some(
            (self.zeros.len() as f64 - self.poles.len() as f64) * FRAC_PI_2 + self.offset,
        )
    }

    /// `|L|` as `w -> infinity` (the loop is proper).
    fn gain_at_infinity(&self) -> f64 {
        if self.l.num().degree() < self.l.den().degree() {
            0.0
        } else {
            (self.l.num().leading() / self.l.den().leading()).abs()
        }
    }

    /// Net clockwise encirclements of -1 by the Nyquist curve.
    fn encirclements(&self, crossovers: &[f64]) -> Result<i64> {
        let high_gain = self.gain_at_infinity();
        let end_phase = |w: Option<f64>| match w {
            Some(w) => Ok(self.phase(w)),
            None => self
                .at_infinity()
                .ok_or(AnalysisError::NoRollOff { gain: high_gain }),
        };
        // The mirror half is the conjugate; through the indentation it joins
        // at the same phase modulo a turn when K0 < 0.
        let mirror_shift = if self.dc_gain > 0.0 { 0.0 } else { -TAU };
        let mut n = 0;
        for i in 0..=crossovers.len() {
            let lo = i.checked_sub(1).map(|j| crossovers[j]);
            let hi = crossovers.get(i).copied();
            let above = match (lo, hi) {
                (None, _) => match self.integrators {
                    k if k > 0 => true,
                    0 => self.dc_gain.abs() > 1.0,
                    _ => false,
                },
                (Some(_), None) => high_gain > 1.0,
                (Some(a), Some(b)) => self.l.freq_response((a * b).sqrt()).norm() > 1.0,
            };
            if !above {
                continue;
            }
            let end = end_phase(hi)?;
            n += match lo {
                None => band(-end + mirror_shift) - band(end),
                Some(a) => 2 * (band(self.phase(a)) - band(end)),
            };
        }
        Ok(n)
    }

    /// The crossing at 0 Hz of a loop with a finite `L(0) < 0`, with a delay
    /// (without one the exact search finds it). Where integrators put the
    /// start at infinite gain the curve crosses the axis on the arc at
    /// infinity, which no gain change moves: not a gain margin.
    fn crossing_at_origin(&self) -> Option<GainMarginPoint> {
        (self.integrators == 0 && self.delay_s > 0.0 && on_level(self.start)).then(|| {
            GainMarginPoint {
                hz: 0.0,
                db: -20.0 * self.dc_gain.abs().log10(),
            }
        })
    }

    /// The gain margins at the phase crossings, lowest frequency first.
    fn gain_margin_points(&self, crossovers: &[f64]) -> Result<Vec<GainMarginPoint>> {
        let mut out: Vec<GainMarginPoint> = self.crossing_at_origin().into_iter().collect();
        if self.delay_s == 0.0 {
            // Exactly, as the delay-free margins find them.
            for w in phase_crossovers(self.l)? {
                let gm = 1.0 / self.l.freq_response(w).norm();
                if gm.ln().is_finite() {
                    out.push(GainMarginPoint {
                        hz: w / TAU,
                        db: 20.0 * gm.log10(),
                    });
                }
            }
            return Ok(out);
        }
        let floor = 10f64.powf(LISTED_GAIN_FLOOR_DB / 20.0);
        let w_end = magnitude_crossings(self.l, floor)?
            .into_iter()
            .chain(crossovers.iter().copied())
            .fold(0.0, f64::max);
        for w in self.delayed_crossings(w_end, !out.is_empty()) {
            let gm = 1.0 / self.l.freq_response(w).norm();
            if gm.ln().is_finite() {
                out.push(GainMarginPoint {
                    hz: w / TAU,
                    db: 20.0 * gm.log10(),
                });
            }
        }
        Ok(out)
    }

    /// Frequencies (rad/s, ascending) where the delayed phase crosses
    /// `180 + 360 k` deg, up to `w_end` and at least to the first crossing.
    fn delayed_crossings(&self, w_end: f64, have_one: bool) -> Vec<f64> {
        let corners = self
            .zeros
            .iter()
            .chain(&self.poles)
            .map(|r| r.norm())
            .filter(|&w| w > 0.0 && w.is_finite());
        let slowest = corners.clone().fold(1.0 / self.delay_s, f64::min);
        let fastest = corners.fold(w_end.max(1.0 / self.delay_s), f64::max);
        // Past this the loop gain is negligible: give up looking for a first
        // crossing (a tiny delay turns the phase only at huge frequencies).
        let w_cap = 1e6 * fastest;
        let first = if w_end > 0.0 {
            1e-3 * slowest.min(w_end)
        } else {
            1e-3 * slowest
        };
        let mut out = Vec::new();
        let w0 = if on_level(self.start) { first } else { 0.0 };
        let mut a = self.sample(w0);
        let mut dw = first;
        for _ in 0..MAX_STEPS {
            if (a.w >= w_end && (have_one || !out.is_empty())) || a.w >= w_cap {
                break;
            }
            let mut b = self.sample(a.w + dw);
            let mut turn = self.variation(&a, &b);
            while turn > MAX_STEP_TURN && b.w - a.w > 1e-12 * a.w {
                dw *= 0.5;
                b = self.sample(a.w + dw);
                turn = self.variation(&a, &b);
            }
            self.crossings_between(&a, &b, 0, &mut out);
            if turn < MAX_STEP_TURN / 3.0 {
                dw *= 2.0;
            }
            a = b;
        }
        out
    }

    fn sample(&self, w: f64) -> Sample {
        Sample {
            w,
            phase: self.phase(w),
            factors: self.factors(w),
        }
    }

    /// A bound on the total change of the phase between two samples: every
    /// factor's phase is monotone in w, and so is the delay's.
    fn variation(&self, a: &Sample, b: &Sample) -> f64 {
        a.factors
            .iter()
            .zip(&b.factors)
            .map(|(x, y)| (y - x).abs())
            .sum::<f64>()
            + self.delay_s * (b.w - a.w)
    }

    /// Pushes the crossings in `(a.w, b.w]`, bisecting while a level is
    /// within reach of the phase but the ends do not bracket it.
    fn crossings_between(&self, a: &Sample, b: &Sample, depth: u32, out: &mut Vec<f64>) {
        let (lo, hi) = (a.phase.min(b.phase), a.phase.max(b.phase));
        let slack = ((self.variation(a, b) - (hi - lo)) / 2.0).max(0.0);
        let first = ((lo - slack - PI) / TAU).ceil();
        let last = ((hi + slack - PI) / TAU).floor();
        if first > last {
            return;
        }
        let single = first == last && slack < 1e-6;
        if single || depth >= 60 || b.w - a.w <= 1e-12 * b.w {
            let mut k = first;
            while k <= last {
                let level = PI + TAU * k;
                if (a.phase > level) != (b.phase > level) {
                    let w = super::refine_root(
                        |w| self.phase(w) - level,
                        a.w,
                        b.w,
                        a.phase - level,
                        b.phase - level,
                    );
                    out.push(w);
                }
                k += 1.0;
            }
            return;
        }
        let m = self.sample(0.5 * (a.w + b.w));
        self.crossings_between(a, &m, depth + 1, out);
        self.crossings_between(&m, b, depth + 1, out);
    }
}

/// The phase of `jw - r`, continuous in `w`; a root on the imaginary axis
/// counts as just left of it (the Nyquist contour passes it on the right),
/// and one at the origin has phase 90 deg from `w = 0+`.
fn factor_phase(r: Complex<f64>, w: f64) -> f64 {
    let im = w - r.im;
    if r.re < 0.0 {
        (im / -r.re).atan()
    } else if r.re > 0.0 {
        PI - (im / r.re).atan()
    } else if im > 0.0 || (im == 0.0 && r.im == 0.0) {
        FRAC_PI_2
    } else if im < 0.0 {
        -FRAC_PI_2
    } else {
        0.0
    }
}

/// Which band between the levels `180 + 360 k` deg a phase (rad) is in.
fn band(phase: f64) -> i64 {
    ((phase - PI) / TAU).floor() as i64
}

/// Whether a phase (rad) is on a level `180 + 360 k` deg.
fn on_level(phase: f64) -> bool {
    let k = (phase - PI) / TAU;
    (k - k.round()).abs() < 1e-9
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::Poly;
    use crate::model::LoopModel;
    use crate::params::{Gains, PlantParams};
    use crate::rng::Rng;
    use approx::assert_relative_eq;

    /// The paper plant with every parameter scaled by 0.4-2.5, and the tuned
    /// gains scaled by 0.1-10 (N by 0.1-10 too).
    fn random_loop(rng: &mut Rng) -> (PlantParams, Gains) {
        let p = PlantParams::PAPER;
        let mut s = |x: f64| x * rng.log_uniform(0.4, 2.5);
        let plant = PlantParams {
            amp_gain: s(p.amp_gain),
            amp_tau_s: s(p.amp_tau_s),
            amp_limit_v: None,
            ra_ohm: s(p.ra_ohm),
            la_h: s(p.la_h),
            j_kg_m2: s(p.j_kg_m2),
            kb_v_s_per_rad: s(p.kb_v_s_per_rad),
            kt_nm_per_a: s(p.kt_nm_per_a),
            b_nm_s_per_rad: s(p.b_nm_s_per_rad),
            gear_ratio: s(p.gear_ratio),
        };
        let g = Gains::PAPER_TUNED;
        let mut s = |x: f64| x * rng.log_uniform(0.1, 10.0);
        let gains = Gains {
            kp: s(g.kp),
            ki: s(g.ki),
            kd: s(g.kd),
            n: s(g.n),
        };
        (plant, gains)
    }

    /// Closed-loop poles in the right half-plane with the delay replaced by
    /// its `[n/n]` Pade approximant: `e^{-sT} ~ q(-s)/q(s)`.
    fn pade_unstable_poles(l: &TransferFunction, delay_s: f64, n: usize) -> usize {
        let mut q = vec![1.0];
        for k in 0..n {
            q.push(q[k] * delay_s * (n - k) as f64 / ((2 * n - k) * (k + 1)) as f64);
        }
        let q_minus: Vec<f64> = q
            .iter()
            .enumerate()
            .map(|(k, c)| if k % 2 == 0 { *c } else { -c })
            .collect();
        let char_poly = l
            .den()
            .mul(&Poly::new(q))
            .add(&l.num().mul(&Poly::new(q_minus)));
        char_poly
            .roots()
            .expect("roots")
            .iter()
            .filter(|r| r.re > 0.0)
            .count()
    }

    /// The brute-force count: two Pade orders, high enough for the delay's
    /// phase at the fastest gain crossover; `None` when they disagree (too
    /// near a stability switch to tell).
    fn pade_reference(l: &TransferFunction, delay_s: f64) -> Option<usize> {
        let w_max = gain_crossovers(l)
            .expect("crossovers")
            .into_iter()
            .fold(1.0, f64::max);
        let n = ((2.0 * w_max * delay_s).ceil() as usize + 6).clamp(8, 30);
        let z = pade_unstable_poles(l, delay_s, n);
        (z == pade_unstable_poles(l, delay_s, n + 4)).then_some(z)
    }

    fn tf(num: &[f64], den: &[f64]) -> TransferFunction {
        TransferFunction::from_descending(num, den).expect("tf")
    }

    fn paper_loop(gains: &Gains) -> TransferFunction {
        LoopModel::paper(&PlantParams::PAPER, gains).open_loop()
    }

    /// `k (s + 1)^2 / (s^3 (s/10 + 1)^2)`: stable only for k between about
    /// 0.85 and 12 (python-control: k = 0.5 and k = 20 are unstable).
    fn conditionally_stable(k: f64) -> TransferFunction {
        tf(&[k], &[1.0]).series(&tf(&[1.0, 2.0, 1.0], &[0.01, 0.2, 1.0, 0.0, 0.0, 0.0]))
    }

    /// `1/s` times a lightly damped zero pair at 9 rad/s and pole pair at
    /// 10 rad/s (a collocated flexible mode) and a lag at 1000 rad/s: the
    /// resonance lifts |L| above 1 again, three gain crossovers.
    fn flexible_mode() -> TransferFunction {
        tf(&[1.0 / 81.0, 0.02 / 9.0, 1.0], &[0.01, 0.002, 1.0, 0.0])
            .series(&tf(&[1.0], &[1e-3, 1.0]))
    }

    #[test]
    fn webcam_delay_makes_the_tuned_loop_unstable() {
        // The case: the webcam profile's 50.45 ms on the tuned loop.
        let t = 0.05045;
        let d = delayed_stability(&paper_loop(&Gains::PAPER_TUNED), t).expect("analysis");
        assert!(!d.stable);
        assert_eq!(d.unstable_poles, 2);
        // python-control's PM 60.36 deg at 14.726 Hz, less 360 f_c T.
        let m = d.margins;
        let fc = m.gain_crossover_hz.expect("crossover");
        assert_relative_eq!(fc, 14.726, max_relative = 1e-4);
        assert_relative_eq!(
            m.phase_margin_deg.expect("pm"),
            60.363 - 360.0 * fc * t,
            epsilon = 1e-2
        );
        // python-control's margins of L pade(T, 14): -11.1072 dB at
        // 4.1535 Hz, then +4.0721 dB at 22.3963 Hz (the one the old code
        // reported).
        assert_relative_eq!(m.gain_margin_db.expect("gm"), -11.1072, epsilon = 1e-3);
        assert_relative_eq!(
            m.phase_crossover_hz.expect("wpc"),
            4.1535,
            max_relative = 1e-4
        );
        let second = d.all.gain[1];
        assert_relative_eq!(second.db, 4.0721, epsilon = 1e-3);
        assert_relative_eq!(second.hz, 22.3963, max_relative = 1e-4);
        // Delay margin 60.363 deg / (360 deg x 14.726 Hz) = 11.386 ms.
        assert_relative_eq!(
            d.delay_left_ms.expect("left"),
            11.386 - 50.45,
            epsilon = 1e-2
        );
        assert_eq!(d.delay_ms, 50.45);
        assert_eq!(pade_reference(&paper_loop(&Gains::PAPER_TUNED), t), Some(2));
    }

    #[test]
    fn without_delay_the_margins_are_python_controls() {
        for gains in [Gains::PAPER_TUNED, Gains::PAPER_HARDWARE] {
            let l = paper_loop(&gains);
            let d = delayed_stability(&l, 0.0).expect("analysis");
            assert_eq!(d.margins, super::super::margins(&l).expect("margins"));
            assert!(d.stable);
            assert_eq!(d.all.phase.len(), 1);
        }
    }

    #[test]
    fn tiny_delay_agrees_with_no_delay() {
        let l = paper_loop(&Gains::PAPER_TUNED);
        let (a, b) = (
            delayed_stability(&l, 0.0).expect("t = 0").margins,
            delayed_stability(&l, 1e-9).expect("t = 1 ns").margins,
        );
        assert_relative_eq!(
            a.gain_margin_db.expect("gm"),
            b.gain_margin_db.expect("gm"),
            epsilon = 1e-5
        );
        assert_relative_eq!(
            a.phase_margin_deg.expect("pm"),
            b.phase_margin_deg.expect("pm"),
            epsilon = 1e-5
        );
    }

    #[test]
    fn verdict_flips_at_the_delay_margin() {
        let l = paper_loop(&Gains::PAPER_TUNED);
        let dm = delay_margin_s(&l).expect("dm").expect("some");
        let before = delayed_stability(&l, dm * 0.999).expect("before");
        let after = delayed_stability(&l, dm * 1.001).expect("after");
        assert!(before.stable && before.margins.phase_margin_deg.expect("pm") > 0.0);
        assert!(!after.stable && after.margins.phase_margin_deg.expect("pm") < 0.0);
        assert!(after.margins.gain_margin_db.expect("gm") < 0.0);
        assert!(before.delay_left_ms.expect("left") > 0.0);
        assert!(after.delay_left_ms.expect("left") < 0.0);
    }

    #[test]
    fn verdict_matches_pade_brute_force_for_random_loops() {
        let mut rng = Rng::new(7);
        let (mut loops, mut cases, mut unsure, mut unstable) = (0, 0, 0, 0);
        while loops < 40 {
            let (plant, gains) = random_loop(&mut rng);
            let l = LoopModel::paper(&plant, &gains).open_loop();
            let Some(dm) = delay_margin_s(&l).expect("dm") else {
                continue;
            };
            if !delayed_stability(&l, 0.0).expect("t = 0").stable {
                continue;
            }
            loops += 1;
            for f in [0.5, 0.9, 1.1, 1.5, 2.5, 5.0 * rng.unit()] {
                let t = (f * dm).min(MAX_DELAY_S);
                let d = delayed_stability(&l, t).expect("analysis");
                if f < 1.0 {
                    assert!(d.stable, "T = {f} DM should be stable: {plant:?} {gains:?}");
                }
                cases += 1;
                unstable += usize::from(!d.stable);
                match pade_reference(&l, t) {
                    Some(z) => assert_eq!(d.unstable_poles, z, "T = {t} s: {plant:?} {gains:?}"),
                    None => unsure += 1,
                }
            }
        }
        assert!(unsure * 20 < cases, "{unsure} of {cases} undecided");
        assert!(unstable * 3 > cases, "only {unstable} of {cases} unstable");
    }

    #[test]
    fn verdict_without_delay_matches_closed_loop_poles() {
        let mut rng = Rng::new(11);
        let mut unstable = 0;
        for _ in 0..100 {
            let (plant, gains) = random_loop(&mut rng);
            let l = LoopModel::paper(&plant, &gains).open_loop();
            let poles = l.unity_feedback().expect("cl").poles().expect("poles");
            let z = poles.iter().filter(|p| p.re > 0.0).count();
            let d = delayed_stability(&l, 0.0).expect("analysis");
            assert_eq!(d.unstable_poles, z, "{plant:?} {gains:?}");
            unstable += usize::from(z > 0);
        }
        assert!(unstable > 10, "{unstable}");
    }

    #[test]
    fn phase_margin_falls_by_360_f_t_at_every_crossover() {
        let mut rng = Rng::new(3);
        let mut loops: Vec<TransferFunction> = (0..40)
            .map(|_| {
                let (plant, gains) = random_loop(&mut rng);
                LoopModel::paper(&plant, &gains).open_loop()
            })
            .collect();
        loops.extend([flexible_mode(), conditionally_stable(3.0)]);
        for l in loops {
            let at_zero = delayed_stability(&l, 0.0).expect("t = 0").all.phase;
            let t = 0.3 * rng.unit();
            let with = delayed_stability(&l, t).expect("analysis").all.phase;
            assert_eq!(with.len(), at_zero.len());
            for (a, b) in at_zero.iter().zip(&with) {
                assert_eq!(a.hz, b.hz);
                // Closed form: the delay's phase is -360 f T deg.
                assert_relative_eq!(b.deg, a.deg - 360.0 * a.hz * t, epsilon = 1e-6);
            }
        }
    }

    /// A loop the verdict calls unstable shows no positive headline margin
    /// (for open-loop stable loops, as all of these are).
    fn assert_no_positive_margin_when_unstable(l: &TransferFunction, t: f64) {
        let d = delayed_stability(l, t).expect("analysis");
        if d.stable {
            return;
        }
        let m = d.margins;
        assert!(
            m.phase_margin_deg.is_none_or(|pm| pm <= 0.0),
            "T = {t}: {m:?}"
        );
        assert!(m.gain_margin_db.is_none_or(|gm| gm < 0.0), "T = {t}: {m:?}");
    }

    #[test]
    fn unstable_verdict_never_comes_with_a_positive_margin() {
        let mut rng = Rng::new(5);
        for _ in 0..80 {
            let (plant, gains) = random_loop(&mut rng);
            let l = LoopModel::paper(&plant, &gains).open_loop();
            for _ in 0..4 {
                assert_no_positive_margin_when_unstable(&l, 0.2 * rng.unit().powi(2));
            }
        }
        for k in [0.5, 3.0, 20.0] {
            for t in [0.0, 0.01, 0.05, 0.2, 1.0] {
                assert_no_positive_margin_when_unstable(&conditionally_stable(k), t);
            }
        }
        for t in [0.0, 0.1, 0.24, 0.5, 1.0] {
            assert_no_positive_margin_when_unstable(&flexible_mode(), t);
        }
    }

    #[test]
    fn loop_with_several_gain_crossovers() {
        let l = flexible_mode();
        let d = delayed_stability(&l, 0.0).expect("analysis");
        assert!(d.stable);
        // python-control's stability_margins(returnall=True): PM 89.956,
        // -158.871, 137.350 deg at 0.99764, 9.94832, 10.07570 rad/s; the
        // second unwrapped is -158.871 + 360.
        let want = [
            (0.99764, 89.956),
            (9.94832, -158.871 + 360.0),
            (10.07570, 137.350),
        ];
        assert_eq!(d.all.phase.len(), 3);
        for (got, (w, pm)) in d.all.phase.iter().zip(want) {
            assert_relative_eq!(got.hz * TAU, w, max_relative = 1e-5);
            assert_relative_eq!(got.deg, pm, epsilon = 1e-3);
        }
        // The headline is the worst.
        assert_relative_eq!(
            d.margins.phase_margin_deg.expect("pm"),
            89.956,
            epsilon = 1e-3
        );
        // The delay margin is set by the resonance: 137.350 deg at 10.0757.
        let dm = 137.350f64.to_radians() / 10.07570;
        assert_relative_eq!(d.delay_left_ms.expect("left"), dm * 1e3, epsilon = 1e-2);
        // Stable below the delay margin, unstable just above, and stable
        // again from a longer delay on (a stability switch, which the Pade
        // brute force confirms): there the worst phase margin is negative.
        for (t, stable) in [
            (0.1, true),
            (0.23, true),
            (0.25, false),
            (0.3, false),
            (0.4, true),
            (0.6, true),
            (1.0, true),
        ] {
            let d = delayed_stability(&l, t).expect("analysis");
            assert_eq!(d.stable, stable, "T = {t}");
            assert_eq!(Some(d.unstable_poles), pade_reference(&l, t), "T = {t}");
        }
        let switched = delayed_stability(&l, 0.4).expect("analysis").margins;
        assert!(
            switched.phase_margin_deg.expect("pm") < -90.0,
            "{switched:?}"
        );
    }

    #[test]
    fn conditionally_stable_loop_is_stable_with_a_negative_gain_margin() {
        let d = delayed_stability(&conditionally_stable(3.0), 0.0).expect("analysis");
        assert!(d.stable);
        // python-control: GM -11.174 dB at 1.29844 rad/s (lowering the gain
        // that much destabilises), +12.089 dB at 7.70156 rad/s; PM 19.766
        // deg at 3.04246 rad/s.
        let m = d.margins;
        assert_relative_eq!(m.gain_margin_db.expect("gm"), -11.174, epsilon = 1e-3);
        assert_relative_eq!(
            m.phase_crossover_hz.expect("wpc") * TAU,
            1.29844,
            max_relative = 1e-5
        );
        assert_relative_eq!(d.all.gain[1].db, 12.089, epsilon = 1e-3);
        assert_relative_eq!(m.phase_margin_deg.expect("pm"), 19.766, epsilon = 1e-3);
        for k in [0.5, 3.0, 20.0] {
            let l = conditionally_stable(k);
            for t in [0.0, 0.02, 0.05, 0.1, 0.3] {
                let d = delayed_stability(&l, t).expect("analysis");
                let want = if t == 0.0 {
                    let poles = l.unity_feedback().expect("cl").poles().expect("poles");
                    poles.iter().filter(|p| p.re > 0.0).count()
                } else {
                    pade_reference(&l, t).expect("pade")
                };
                assert_eq!(d.unstable_poles, want, "k = {k}, T = {t}");
            }
        }
    }

    #[test]
    fn type_two_loop_whose_phase_starts_downwards_is_unstable() {
        // (s + 1)/(s^2 (s/10 + 1)): the phase leaves -180 deg upwards at
        // 1 - 0.1 = 0.9 deg per deg/(rad/s); a delay over 0.9 s turns it
        // downwards, so the curve starts below the negative real axis.
        let l = tf(&[1.0, 1.0], &[0.1, 1.0, 0.0, 0.0]);
        assert!(delayed_stability(&l, 0.5).expect("before").stable);
        let d = delayed_stability(&l, 1.0).expect("analysis");
        assert!(!d.stable);
        // Every phase crossing is above the gain crossover (|L| < 1): no
        // headline gain margin rather than a positive one.
        assert!(d.all.gain.iter().all(|p| p.db > 0.0), "{:?}", d.all.gain);
        assert_eq!(d.margins.gain_margin_db, None);
        assert!(d.margins.phase_margin_deg.expect("pm") < 0.0);
        for t in [0.5, 0.8, 1.0] {
            let z = delayed_stability(&l, t).expect("analysis").unstable_poles;
            assert_eq!(Some(z), pade_reference(&l, t), "T = {t}");
        }
    }

    #[test]
    fn delays_beyond_the_bound_are_refused() {
        let l = paper_loop(&Gains::PAPER_TUNED);
        for t in [f64::NAN, f64::INFINITY, -1e-3, 1.0001, 1e9] {
            assert!(
                matches!(delayed_stability(&l, t), Err(AnalysisError::Invalid(_))),
                "{t}"
            );
        }
        // At the bound the paper loop lists every crossing below 40 dB.
        let d = delayed_stability(&l, MAX_DELAY_S).expect("at the bound");
        assert!(!d.stable && d.all.gain.len() > 100);
        assert!(d.all.gain.windows(2).all(|w| w[0].hz < w[1].hz));
    }

    #[test]
    fn loops_that_do_not_roll_off_have_no_delayed_verdict() {
        // 2 (s + 2)/(s + 1): |L| -> 2 at high frequency.
        let l = tf(&[2.0, 4.0], &[1.0, 1.0]);
        assert!(delayed_stability(&l, 0.0).expect("no delay").stable);
        assert!(matches!(
            delayed_stability(&l, 0.01),
            Err(AnalysisError::NoRollOff { .. })
        ));
        assert!(matches!(
            delayed_stability(&tf(&[1.0, 0.0, 0.0], &[1.0, 1.0]), 0.0),
            Err(AnalysisError::Improper)
        ));
    }

    #[test]
    fn open_loop_unstable_poles_count() {
        // 2/(s - 1): closed loop s + 1, stable; P = 1 and the curve
        // encircles -1 once counter-clockwise.
        let l = tf(&[2.0], &[1.0, -1.0]);
        let d = delayed_stability(&l, 0.0).expect("analysis");
        assert!(d.stable);
        // With a delay: 1 + 2 e^{-sT}/(s - 1) is stable while T < the delay
        // margin acos(1/2)/sqrt(3) = 0.6046 s (closed form).
        assert!(delayed_stability(&l, 0.5).expect("d").stable);
        assert!(!delayed_stability(&l, 0.7).expect("d").stable);
        assert_eq!(
            delayed_stability(&l, 0.7).expect("d").unstable_poles,
            pade_reference(&l, 0.7).expect("pade")
        );
        // 0.5/(s - 1): unstable, with the gain crossover-free curve.
        let d = delayed_stability(&tf(&[0.5], &[1.0, -1.0]), 0.1).expect("analysis");
        assert_eq!(d.unstable_poles, 1);
    }
}
