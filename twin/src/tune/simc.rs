//! Skogestad's SIMC rule (2003) for an integrating plant with a lag and a
//! dead time, `k' e^{-theta s} / (s (tau2 s + 1))`.

use super::{Bound, Design, Request, Shape};
use crate::analysis::Result;
use crate::params::{Gains, MAX_N};

use super::search::Model;

/// Derivative filter: its time constant is this fraction of theta (much
/// faster than the dead time, as the rule asks).
const FILTER_OF_THETA: f64 = 0.1;

/// The plant reduced by the half rule: the velocity gain `k'` (rad/s per
/// V), the dominant lag `tau2` and the effective dead time `theta`, s.
pub(super) struct Reduced {
    pub(super) k: f64,
    pub(super) tau2: f64,
    pub(super) theta: f64,
}

/// Reduces the plant: one integrator kept, the largest time constant plus
/// half the next as the lag, the other half and the rest (and the delay)
/// as dead time. A complex pair counts as two time constants of `1/|p|`.
pub(super) fn reduce(m: &Model) -> Option<Reduced> {
    let den = m.tf().den();
    let num = m.tf().num();
    // P = num / (s D(s)): k' = num(0) / D(0).
    if den.coeff(0) != 0.0 || den.coeff(1) == 0.0 {
        return None;
    }
    let k = num.coeff(0) / den.coeff(1);
    let mut taus: Vec<f64> = m
        .poles()
        .iter()
        .map(|p| p.norm())
        .filter(|&r| r > 1e-12 * den.coeff(1).abs().max(1.0) && r.is_finite())
        .map(|r| 1.0 / r)
        .collect();
    taus.sort_by(|a, b| b.total_cmp(a));
    let first = taus.first().copied().unwrap_or(0.0);
    let second = taus.get(1).copied().unwrap_or(0.0);
    let rest: f64 = taus.iter().skip(2).sum();
    Some(Reduced {
        k,
        tau2: first + second / 2.0,
        theta: second / 2.0 + rest + m.delay_s,
    })
}

/// The SIMC PID, in the parallel form with the derivative filter.
pub(super) fn design(m: &Model, req: &Request) -> Result<Design> {
    let Some(r) = reduce(m).filter(|r| r.k > 0.0 && r.theta > 0.0) else {
        return Ok(Design {
            gains: None,
            wc: 0.0,
            shape: req.shape,
            bound_by: Bound::TauC,
            why: String::new(),
            failure: Some(
                "SIMC's integrating rule needs a plant with one integrator, a positive \
                 velocity gain and some lag"
                    .to_owned(),
            ),
        });
    };
    let tight = req.tau_c_ms.is_none();
    let tau_c = req.tau_c_ms.map_or(r.theta, |t| t * 1e-3);
    let kc = 1.0 / (r.k * (tau_c + r.theta));
    let tau_i = 4.0 * (tau_c + r.theta);
    let tau_d = r.tau2;
    // Series Kc (1 + 1/(tau_I s)) (1 + tau_D s) in the parallel form.
    let kp = kc * (1.0 + tau_d / tau_i);
    let wanted_n = 1.0 / (FILTER_OF_THETA * r.theta);
    let n = wanted_n.min(MAX_N).min(m.max_n);
    let gains = Gains {
        kp,
        ki: kc / tau_i,
        kd: kc * tau_d,
        n,
    };
    let (mut fail, design_wc) = (None, 1.0 / (tau_c + r.theta));
    // SIMC has no phase-margin knob: the target is a floor it meets or
    // not (`tau_c` raises the margin).
    let check = super::search::check(m, req, &gains)?;
    if let Some(reason) = check {
        fail = Some(format!("the SIMC gains break a constraint: {reason}"));
    }
    Ok(Design {
        gains: Some(gains),
        wc: design_wc,
        shape: Shape::of(&gains).unwrap_or(req.shape),
        bound_by: Bound::TauC,
        why: format!(
            "SIMC on k' = {:.4} rad/s/V, tau2 = {:.2} ms, theta = {:.3} ms (half rule, {} ms of \
             delay): tau_c = {:.3} ms{}, Kc = {kc:.5}, tau_I = {:.2} ms, tau_D = {:.2} ms, the \
             filter at {}",
            r.k,
            r.tau2 * 1e3,
            r.theta * 1e3,
            req.delay_ms,
            tau_c * 1e3,
            if tight { " (tight: tau_c = theta)" } else { "" },
            tau_i * 1e3,
            tau_d * 1e3,
            if n < wanted_n.min(MAX_N) {
                format!(
                    "the controller's Nyquist frequency ({n:.1} rad/s; theta/10 would be {wanted_n:.1})"
                )
            } else {
                "theta/10".to_owned()
            },
        ),
        failure: fail,
    })
}
