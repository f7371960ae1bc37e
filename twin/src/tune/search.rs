//! The crossover search of `pidtune` and `max-bandwidth`.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use nalgebra::Complex;

use super::{Bound, Design, Request, Shape};
use crate::analysis::{Result, TransferFunction, delayed_stability, sensitivity_peak};
use crate::model::{LoopModel, position_plant};
use crate::params::{Gains, MAX_N, PlantParams};

/// Lowest and highest crossover searched, Hz.
const LOWEST_HZ: f64 = 1e-3;
const HIGHEST_HZ: f64 = 1e4;
/// Grid points per decade of the phase scan.
const PER_DECADE: f64 = 100.0;
/// Factor of each step down from the phase bound.
const STEP_DOWN: f64 = 0.93;
/// Halvings of the last step (0.93^(1/256): 0.03 % of the crossover).
const BISECTIONS: usize = 8;

/// The plant with its delay, its phase followed continuously.
pub(super) struct Model {
    pub(super) plant: PlantParams,
    tf: TransferFunction,
    poles: Vec<Complex<f64>>,
    zeros: Vec<Complex<f64>>,
    negative: bool,
    pub(super) delay_s: f64,
    /// Largest derivative filter pole, rad/s: the controller's Nyquist
    /// frequency, or `MAX_N`.
    pub(super) max_n: f64,
    /// The controller's rate it comes from, Hz.
    controller_rate_hz: Option<f64>,
}

impl Model {
    pub(super) fn new(
        plant: &PlantParams,
        delay_s: f64,
        controller_rate_hz: Option<f64>,
    ) -> Result<Self> {
        let tf = position_plant(plant);
        let poles = tf.poles()?;
        let zeros = tf.zeros()?;
        let negative = tf.num().leading() / tf.den().leading() < 0.0;
        Ok(Self {
            plant: *plant,
            tf,
            poles,
            zeros,
            negative,
            delay_s,
            max_n: controller_rate_hz.map_or(MAX_N, |f| (PI * f).min(MAX_N)),
            controller_rate_hz,
        })
    }

    pub(super) fn tf(&self) -> &TransferFunction {
        &self.tf
    }

    pub(super) fn poles(&self) -> &[Complex<f64>] {
        &self.poles
    }

    /// `arg P(jw) - w T`, rad, continuous in `w` (each factor's phase on its
    /// own continuous branch).
    pub(super) fn phase(&self, w: f64) -> f64 {
        let factor = |r: &Complex<f64>| {
            let a = (w - r.im).atan2(-r.re);
            // A right half-plane root turns through +pi/2..3pi/2.
            if r.re > 0.0 && a < 0.0 { a + TAU } else { a }
        };
        let zeros: f64 = self.zeros.iter().map(factor).sum();
        let poles: f64 = self.poles.iter().map(factor).sum();
        let sign = if self.negative { PI } else { 0.0 };
        sign + zeros - poles - w * self.delay_s
    }

    /// `|P(jw)|`.
    fn gain(&self, w: f64) -> f64 {
        self.tf.freq_response(w).norm()
    }

    /// The controller phase needed at `w` for a phase margin of `pm` rad.
    fn needed(&self, w: f64, pm: f64) -> f64 {
        -PI + pm - self.phase(w)
    }

    /// The gains of `shape` that put the gain crossover at `w` with the
    /// controller's lead `lead` (`x = w Td` found from it).
    fn gains_at(&self, shape: &Shape, w: f64, x: f64) -> Option<Gains> {
        self.gains_or_why(shape, w, x).ok()
    }

    /// The same, or why there are none: a filter pole the controller
    /// cannot sample (`Bound::Sampling`), or no valid gains.
    fn gains_or_why(&self, shape: &Shape, w: f64, x: f64) -> std::result::Result<Gains, Why> {
        let td = x / w;
        let kp = 1.0 / (self.gain(w) * shape.response(x).norm());
        let g = shape.gains(kp, td);
        if g.validate().is_err() || g.n > MAX_N {
            return Err((Bound::Phase, "no valid gains".to_owned()));
        }
        if g.n > self.max_n {
            return Err((Bound::Sampling, self.too_fast(g.n)));
        }
        Ok(g)
    }

    /// A filter pole above the controller's Nyquist frequency, in words.
    pub(super) fn too_fast(&self, n: f64) -> String {
        format!(
            "N {n:.4e} rad/s is above the Nyquist frequency of the {} Hz controller ({:.1} rad/s)",
            self.controller_rate_hz.unwrap_or(f64::NAN),
            self.max_n
        )
    }
}

/// A broken constraint and the reason, in words.
pub(super) type Why = (Bound, String);

/// What a candidate achieves against the constraints.
struct Assessment {
    fail: Option<(Bound, String)>,
}

fn assess(m: &Model, req: &Request, g: &Gains) -> Result<Assessment> {
    Ok(Assessment {
        fail: broken(&m.plant, m.delay_s * 1e3, req, g)?,
    })
}

/// The first constraint of `req` that `g` breaks on `plant` with a delay
/// of `delay_ms` (stability, GM, the phase margin at every crossover as a
/// floor, Ms), with the numbers; `None` when all hold.
pub(super) fn broken(
    plant: &PlantParams,
    delay_ms: f64,
    req: &Request,
    g: &Gains,
) -> Result<Option<Why>> {
    let open = LoopModel::paper(plant, g).open_loop();
    let d = delayed_stability(&open, delay_ms * 1e-3)?;
    Ok(if !d.stable {
        Some((
            Bound::Stability,
            format!(
                "unstable with {delay_ms:.1} ms ({} poles in the right half-plane)",
                d.unstable_poles
            ),
        ))
    } else if let Some(gm) = d.margins.gain_margin_db.filter(|&gm| gm < req.min_gm_db) {
        Some((
            Bound::GainMargin,
            format!("GM {gm:.2} dB < {}", req.min_gm_db),
        ))
    } else if let Some(p) = d.all.phase.iter().find(|p| p.deg < req.pm_deg - 0.05) {
        Some((
            Bound::PhaseMargin,
            format!("PM {:.2} deg at {:.3} Hz < {}", p.deg, p.hz, req.pm_deg),
        ))
    } else {
        let ms = sensitivity_peak(&open, delay_ms * 1e-3)?.map_or(1.0, |p| p.ms);
        (ms > req.ms_max).then(|| (Bound::Sensitivity, format!("Ms {ms:.3} > {}", req.ms_max)))
    })
}

/// Why `g` breaks a constraint (stability, GM, the phase margin at every
/// crossover as a floor, Ms), or `None`.
pub(super) fn check(m: &Model, req: &Request, g: &Gains) -> Result<Option<String>> {
    Ok(assess(m, req, g)?.fail.map(|(_, r)| r))
}

/// The candidate at `w` for the target margin.
fn candidate(m: &Model, req: &Request, shape: &Shape, w: f64) -> Option<Gains> {
    candidate_or_why(m, req, shape, w).ok()
}

/// The candidate at `w` for the target margin, or why there is none.
fn candidate_or_why(
    m: &Model,
    req: &Request,
    shape: &Shape,
    w: f64,
) -> std::result::Result<Gains, Why> {
    let x = shape
        .solve_lead(m.needed(w, req.pm_deg.to_radians()))
        .ok_or((Bound::Phase, "the shape cannot supply the phase".to_owned()))?;
    m.gains_or_why(shape, w, x)
}

/// Whether a shape whose largest lead is `top` can supply the phase the
/// margin needs at `w`.
fn feasible(m: &Model, req: &Request, top: f64, w: f64) -> bool {
    let need = m.needed(w, req.pm_deg.to_radians());
    need > -FRAC_PI_2 && need <= top
}

/// `pidtune` with a fixed shape: the crossover asked for, or the highest
/// the phase and the constraints allow.
pub(super) fn pidtune(m: &Model, req: &Request, shape: Shape) -> Result<Design> {
    let (x_top, top) = shape.max_lead();
    let lead_words = format!(
        "the shape (Ti/Td {:.3}, Td/Tf {:.3}: at most {:.2} deg of lead)",
        shape.ti_td,
        shape.td_tf,
        top.to_degrees()
    );
    if let Some(hz) = req.wc_hz {
        return given(m, req, shape, TAU * hz, (x_top, top), &lead_words);
    }
    let Some(w_phase) = phase_bound(m, req, top) else {
        let failure = format!(
            "{lead_words} cannot supply the phase for PM {} deg at any crossover \
             from {LOWEST_HZ} Hz to {HIGHEST_HZ} Hz with {} ms of delay",
            req.pm_deg, req.delay_ms
        );
        return Ok(design_failure(shape, TAU * LOWEST_HZ, &failure));
    };
    let design = |w: f64, bound_by, why: String| -> Option<Design> {
        Some(Design {
            gains: Some(candidate(m, req, &shape, w)?),
            wc: w,
            shape,
            bound_by,
            why,
            failure: None,
        })
    };
    let (at_phase, first) = match candidate_or_why(m, req, &shape, w_phase) {
        Ok(g) => (Some(g), assess(m, req, &g)?.fail),
        // A filter pole too fast for the controller: lower the crossover.
        Err(why @ (Bound::Sampling, _)) => (None, Some(why)),
        Err(_) => {
            return Ok(design_failure(
                shape,
                w_phase,
                "no gains at the phase bound",
            ));
        }
    };
    let Some((mut bound, mut reason)) = first else {
        let why = format!(
            "{:.4} Hz is the highest crossover at which {lead_words} can supply the {:.2} deg \
             needed for PM {} deg with {} ms of delay; GM, Ms and stability hold there",
            w_phase / TAU,
            m.needed(w_phase, req.pm_deg.to_radians()).to_degrees(),
            req.pm_deg,
            req.delay_ms
        );
        return Ok(design(w_phase, Bound::Phase, why).unwrap_or(Design {
            gains: at_phase,
            wc: w_phase,
            shape,
            bound_by: Bound::Phase,
            why: String::new(),
            failure: None,
        }));
    };
    // Walk down until the constraints hold, then close in on the edge.
    let (mut upper, mut lower) = (w_phase, None);
    let mut w = w_phase;
    while w > TAU * LOWEST_HZ {
        w *= STEP_DOWN;
        if !feasible(m, req, top, w) {
            continue;
        }
        let g = match candidate_or_why(m, req, &shape, w) {
            Ok(g) => g,
            Err(f @ (Bound::Sampling, _)) => {
                upper = w;
                (bound, reason) = f;
                continue;
            }
            Err(_) => continue,
        };
        match assess(m, req, &g)?.fail {
            None => {
                lower = Some(w);
                break;
            }
            Some(f) => {
                upper = w;
                (bound, reason) = f;
            }
        }
    }
    let Some(mut lower) = lower else {
        let failure = format!(
            "no crossover from {:.4} Hz down to {LOWEST_HZ} Hz meets the targets: {} fails \
             everywhere ({reason} at {:.4} Hz)",
            w_phase / TAU,
            bound.words(),
            upper / TAU
        );
        let best = candidate(m, req, &shape, w_phase).map(|g| Design {
            gains: Some(g),
            wc: w_phase,
            shape,
            bound_by: bound,
            why: String::new(),
            failure: Some(failure.clone()),
        });
        return Ok(best.unwrap_or_else(|| design_failure(shape, w_phase, &failure)));
    };
    for _ in 0..BISECTIONS {
        let mid = (lower * upper).sqrt();
        let fail = match candidate_or_why(m, req, &shape, mid) {
            Ok(g) if feasible(m, req, top, mid) => assess(m, req, &g)?.fail,
            Ok(_) => Some((Bound::Phase, "the shape cannot supply the phase".to_owned())),
            Err(why) => Some(why),
        };
        match fail {
            None => lower = mid,
            Some(f) => {
                upper = mid;
                (bound, reason) = f;
            }
        }
    }
    let why = format!(
        "lowered from {:.4} Hz (the highest crossover at which {lead_words} supplies the \
         phase for PM {} deg with {} ms of delay) to {:.4} Hz, the highest where {} holds \
         (just above: {reason})",
        w_phase / TAU,
        req.pm_deg,
        req.delay_ms,
        lower / TAU,
        bound.words()
    );
    match design(lower, bound, why) {
        Some(d) => Ok(d),
        None => Ok(design_failure(shape, lower, "no gains at the edge")),
    }
}

/// The highest crossover at which a shape leading `top` at most supplies
/// the phase, refined between grid points.
fn phase_bound(m: &Model, req: &Request, top: f64) -> Option<f64> {
    let decades = (HIGHEST_HZ / LOWEST_HZ).log10();
    let n = (decades * PER_DECADE).round() as usize;
    let at = |i: usize| TAU * LOWEST_HZ * 10f64.powf(decades * i as f64 / n as f64);
    let i = (0..=n).rev().find(|&i| feasible(m, req, top, at(i)))?;
    if i == n {
        return Some(at(n));
    }
    let (mut lo, mut hi) = (at(i), at(i + 1));
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if feasible(m, req, top, mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(lo)
}

/// The design at a crossover asked for.
fn given(
    m: &Model,
    req: &Request,
    shape: Shape,
    w: f64,
    (x_top, top): (f64, f64),
    lead_words: &str,
) -> Result<Design> {
    let need = m.needed(w, req.pm_deg.to_radians());
    let found = candidate_or_why(m, req, &shape, w);
    if let Err((Bound::Sampling, why)) = &found {
        let failure = format!(
            "at {:.4} Hz the shape's derivative filter cannot be sampled: {why}",
            w / TAU
        );
        return Ok(design_failure(shape, w, &failure));
    }
    if let Ok(g) = found {
        let fail = assess(m, req, &g)?.fail;
        return Ok(Design {
            gains: Some(g),
            wc: w,
            shape,
            bound_by: Bound::Given,
            why: format!(
                "the crossover was asked for: {:.4} Hz, where the controller supplies {:.2} deg",
                w / TAU,
                need.to_degrees()
            ),
            failure: fail.map(|(b, r)| format!("at {:.4} Hz {} fails: {r}", w / TAU, b.words())),
        });
    }
    // The most the shape can do there: its largest lead.
    let failure = format!(
        "at {:.4} Hz {lead_words} cannot supply the {:.2} deg needed for PM {} deg with {} ms \
         of delay",
        w / TAU,
        need.to_degrees(),
        req.pm_deg,
        req.delay_ms
    );
    Ok(match m.gains_at(&shape, w, x_top) {
        Some(g) => Design {
            gains: Some(g),
            wc: w,
            shape,
            bound_by: Bound::Given,
            why: format!(
                "the shape's largest lead ({:.2} deg) at the crossover asked for",
                top.to_degrees()
            ),
            failure: Some(failure),
        },
        None => design_failure(shape, w, &failure),
    })
}

/// A failure with no gains to show.
fn design_failure(shape: Shape, w: f64, failure: &str) -> Design {
    Design {
        gains: None,
        wc: w,
        shape,
        bound_by: Bound::Phase,
        why: String::new(),
        failure: Some(failure.to_owned()),
    }
}

/// Shapes tried by `max-bandwidth` (besides the request's own).
const SHAPES: [(f64, f64); 20] = [
    (2.5, 5.0),
    (2.5, 10.0),
    (2.5, 20.0),
    (2.5, 30.0),
    (4.0, 5.0),
    (4.0, 10.0),
    (4.0, 20.0),
    (4.0, 30.0),
    (6.32, 5.0),
    (6.32, 10.0),
    (6.32, 20.0),
    (6.32, 30.0),
    (10.0, 5.0),
    (10.0, 10.0),
    (10.0, 20.0),
    (10.0, 30.0),
    (16.0, 5.0),
    (16.0, 10.0),
    (16.0, 20.0),
    (16.0, 30.0),
];

/// `max-bandwidth`: `pidtune`'s search over a family of shapes, keeping
/// the highest crossover that meets every constraint.
pub(super) fn max_bandwidth(m: &Model, req: &Request) -> Result<Design> {
    let mut best: Option<Design> = None;
    let mut fallback: Option<Design> = None;
    let shapes =
        std::iter::once(req.shape).chain(SHAPES.iter().map(|&(r, a)| Shape { ti_td: r, td_tf: a }));
    for shape in shapes {
        let d = pidtune(m, req, shape)?;
        if d.failure.is_none() {
            if best.as_ref().is_none_or(|b| d.wc > b.wc) {
                best = Some(d);
            }
        } else if fallback.is_none() && d.gains.is_some() {
            fallback = Some(d);
        }
    }
    Ok(match best {
        Some(mut d) => {
            d.why = format!(
                "the highest crossover over {} shapes (Ti/Td 2.5..16, Td/Tf 5..30): {}",
                SHAPES.len() + 1,
                d.why
            );
            d
        }
        None => fallback.unwrap_or_else(|| {
            design_failure(
                req.shape,
                TAU * LOWEST_HZ,
                "no shape of the family meets the targets at any crossover",
            )
        }),
    })
}
