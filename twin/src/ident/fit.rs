//! The output-error fit: which parameters are fitted, the weighted
//! residuals of the blocks, and the standard deviations at the optimum.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::DVector;

use super::clip::Clip;
use super::data::{Channel, Prepared, Weights, std_dev};
use super::lm::{self, LmError, LmOptions, LmReport};
use super::model::{simulate_amp, simulate_motor};
use super::{IdentOptions, Param};
use crate::params::PlantParams;

/// Which parameters are fitted, held or fixed.
#[derive(Debug, Clone)]
pub(super) struct Plan {
    /// Fitted over their logarithms; with the tie, Kt follows Kb and is
    /// not in this list.
    pub free: Vec<Param>,
    /// Not fixed, but kept at the start file's value because these data
    /// cannot determine them, with the reason.
    pub held: BTreeMap<Param, String>,
    /// Fixed by the caller (or tied to a fixed one).
    pub fixed: BTreeSet<Param>,
    /// Kt = Kb.
    pub tie: bool,
}

impl Plan {
    /// The plan for these options and channels.
    pub(super) fn new(options: &IdentOptions, has_v: bool, has_i: bool) -> Self {
        let tie = options.tie_kt_kb;
        let mut fixed = options.fixed.clone();
        if tie && (fixed.contains(&Param::Kt) || fixed.contains(&Param::Kb)) {
            fixed.extend([Param::Kt, Param::Kb]);
        }
        let mut held = BTreeMap::new();
        if !has_i {
            for p in [Param::Ra, Param::La] {
                if !fixed.contains(&p) {
                    held.insert(
                        p,
                        "no current telemetry: Ra and La are not separable; kept from the \
                         start file"
                            .to_owned(),
                    );
                }
            }
        }
        if !tie
            && [Param::Kt, Param::J, Param::B]
                .iter()
                .all(|p| !fixed.contains(p))
        {
            held.insert(
                Param::J,
                "without tie_kt_kb, Kt, J and b are separable only up to a common scale: J \
                 kept from the start file"
                    .to_owned(),
            );
        }
        // Without v_out the voltage's scale is free: A0, Ra, La, Kb (and,
        // tied, Kt, J, b) scale together unless one of them is known.
        let mut scale_group = vec![Param::AmpGain, Param::Ra, Param::La, Param::Kb];
        if tie {
            scale_group.extend([Param::Kt, Param::J, Param::B]);
        }
        if !has_v
            && scale_group
                .iter()
                .all(|p| !fixed.contains(p) && !held.contains_key(p))
        {
            held.insert(
                Param::AmpGain,
                "no amplifier output telemetry: the voltage's scale is not identifiable; \
                 amp_gain kept from the start file"
                    .to_owned(),
            );
        }
        let free = Param::ALL
            .into_iter()
            .filter(|p| !fixed.contains(p) && !held.contains_key(p))
            .filter(|p| !(tie && *p == Param::Kt))
            .collect();
        Self {
            free,
            held,
            fixed,
            tie,
        }
    }

    /// Whether the fit changes `p` (directly or through the tie).
    pub(super) fn is_free(&self, p: Param) -> bool {
        let p = if self.tie && p == Param::Kt {
            Param::Kb
        } else {
            p
        };
        self.free.contains(&p)
    }

    /// The start file with the tie applied to fixed values: a fixed Kt or
    /// Kb gives its value to the other.
    pub(super) fn base(&self, start: &PlantParams, options: &IdentOptions) -> PlantParams {
        let mut p = *start;
        if self.tie {
            if options.fixed.contains(&Param::Kt) {
                p.kb_v_s_per_rad = p.kt_nm_per_a;
            } else {
                p.kt_nm_per_a = p.kb_v_s_per_rad;
            }
        }
        p
    }

    /// `p` with `free` set from their log-parameters `x`, the tie applied.
    fn set(&self, free: &[Param], p: &PlantParams, x: &DVector<f64>) -> PlantParams {
        let mut p = *p;
        for (q, v) in free.iter().zip(x.iter()) {
            q.set(&mut p, v.exp());
        }
        if self.tie {
            p.kt_nm_per_a = p.kb_v_s_per_rad;
        }
        p
    }
}

/// Which part of the plant a fit compares with the data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Blocks {
    /// The amplifier from the measured command against the measured
    /// output.
    Amp,
    /// The motor from the measured output against the measured current
    /// and speed.
    Motor,
    /// The whole plant from the measured command against every measured
    /// channel.
    Chain,
}

impl Blocks {
    /// The parameters of these blocks.
    fn holds(self, p: Param) -> bool {
        let amp = matches!(p, Param::AmpGain | Param::AmpTau);
        match self {
            Blocks::Amp => amp,
            Blocks::Motor => !amp,
            Blocks::Chain => true,
        }
    }
}

/// The model's errors (measured minus simulated) on the measured channels
/// of `blocks`, at every sample of each segment. With `weights`, each
/// segment's simulated start is the one that fits its first samples best
/// (see [`super::start`]), not the measured one, whose noise would stay
/// in the model for several time constants.
pub(super) fn errors(
    p: &PlantParams,
    data: &Prepared,
    blocks: Blocks,
    weights: Option<&Weights>,
) -> Vec<(Channel, Vec<f64>)> {
    let v_sim = (blocks != Blocks::Motor || !data.has_v).then(|| simulate_amp(p, data));
    let motor = match (&v_sim, blocks) {
        (_, Blocks::Amp) => None,
        (Some(v), Blocks::Chain) => Some(simulate_motor(p, data, v)),
        (Some(v), Blocks::Motor) if !data.has_v => Some(simulate_motor(p, data, v)),
        _ => Some(simulate_motor(p, data, &data.amp.v_out)),
    };
    let mut channels: Vec<(Channel, &Vec<f64>)> = Vec::new();
    if let (true, Some(v)) = (data.has_v && blocks != Blocks::Motor, &v_sim) {
        channels.push((Channel::V, v));
    }
    if let Some([i, w]) = &motor {
        if data.has_i {
            channels.push((Channel::I, i));
        }
        channels.push((Channel::W, w));
    }
    let mut e: Vec<(Channel, Vec<f64>)> = channels
        .into_iter()
        .map(|(channel, sim)| {
            let m = channel.measured(data);
            let e = data
                .segments
                .iter()
                .flat_map(Clone::clone)
                .map(|k| m[k] - sim[k])
                .collect();
            (channel, e)
        })
        .collect();
    if let Some(w) = weights {
        let simulated_v = blocks != Blocks::Motor || !data.has_v;
        super::start::project(p, data, simulated_v, &mut e, w);
    }
    e
}

fn rms(e: &[f64]) -> f64 {
    (e.iter().map(|v| v * v).sum::<f64>() / e.len() as f64).sqrt()
}

/// Standard deviations of fitted log-parameters (`None`: not determined).
type LogStds = Vec<(Param, Option<f64>)>;

/// Correlations of pairs of fitted log-parameters (both determined).
pub(super) type LogCorr = Vec<((Param, Param), f64)>;

/// One output-error fit of the free parameters of `blocks` from `p`,
/// twice: weighted first by each channel's spread, then by its noise
/// level at the first optimum (the RMS of its errors). Returns the plant
/// at the optimum, the standard deviations of the parameters fitted and
/// the weights of the second pass.
fn fit_blocks(
    plan: &Plan,
    p: &PlantParams,
    data: &Prepared,
    blocks: Blocks,
) -> Result<(PlantParams, LogStds, LogCorr, Weights), LmError> {
    let free: Vec<Param> = plan
        .free
        .iter()
        .copied()
        .filter(|q| blocks.holds(*q))
        .collect();
    let mut sigma: Weights = errors(p, data, blocks, None)
        .iter()
        .map(|(c, _)| (*c, std_dev(c.measured(data))))
        .collect();
    if free.is_empty() {
        return Ok((*p, Vec::new(), Vec::new(), sigma));
    }
    let spread = sigma.clone();
    let mut x = DVector::from_iterator(free.len(), free.iter().map(|q| q.get(p).ln()));
    for pass in 0..2 {
        let residuals = |x: &DVector<f64>| {
            let e = errors(&plan.set(&free, p, x), data, blocks, Some(&sigma));
            let n = e.iter().map(|(_, v)| v.len()).sum();
            Some(DVector::from_iterator(
                n,
                e.iter().flat_map(|(c, v)| {
                    let s = sigma[c];
                    v.iter().map(move |r| r / s)
                }),
            ))
        };
        let report = lm::minimize(residuals, x, &LmOptions::new().max_iterations(60))?;
        x = report.x.clone();
        if pass == 1 {
            let (std, corr) = log_spread(&report);
            let n = free.len();
            let pairs = (0..n)
                .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
                .filter_map(|(i, j)| Some(((free[i], free[j]), corr[i * n + j]?)))
                .collect();
            let std = free.iter().copied().zip(std).collect();
            return Ok((plan.set(&free, p, &x), std, pairs, sigma));
        }
        for (c, e) in errors(&plan.set(&free, p, &x), data, blocks, Some(&sigma)) {
            // A floor keeps noiseless data from dividing by zero.
            sigma.insert(c, rms(&e).max(1e-12 * spread[&c]).max(f64::MIN_POSITIVE));
        }
    }
    Ok((plan.set(&free, p, &x), Vec::new(), Vec::new(), sigma))
}

/// What the output-error fit found.
#[derive(Debug, Clone)]
pub(super) struct Fitted {
    /// The plant at the optimum (with the detected limit, if any).
    pub plant: PlantParams,
    /// Standard deviations of the free log-parameters.
    pub log_std: BTreeMap<Param, Option<f64>>,
    /// Their correlations, by pair (both known).
    pub log_corr: LogCorr,
    /// The last fit's weights: each channel's noise level.
    pub weights: Weights,
    /// Where `v_out` is flat at a level the start's amplifier does not
    /// clip at.
    pub clip: Option<Clip>,
}

/// The output-error fit from `start`. With `v_out` measured, the
/// amplifier is fitted first (and a clip in `v_out` looked for), then the
/// motor driven by the measured `v_out`: both only start the last fit,
/// the whole plant simulated from the command against every measured
/// channel. The motor's input is then the model's amplifier output, not
/// the measured one, whose noise would bias the armature's parameters;
/// and the standard deviations are those of all the parameters together.
pub(super) fn output_error(
    plan: &Plan,
    start: &PlantParams,
    data: &Prepared,
) -> Result<Fitted, LmError> {
    let mut p = *start;
    let mut clip = None;
    if data.has_v {
        p = fit_blocks(plan, &p, data, Blocks::Amp)?.0;
        if plan.is_free(Param::AmpGain) && plan.is_free(Param::AmpTau) {
            clip = super::clip::detect(&p, data);
        }
        if let Some(c) = &clip {
            p.amp_gain = c.amp_gain;
            p.amp_tau_s = c.amp_tau_s;
            p.amp_limit_v = Some(c.limit_v);
        }
        p = fit_blocks(plan, &p, data, Blocks::Motor)?.0;
    }
    let (plant, log_std, log_corr, weights) = fit_blocks(plan, &p, data, Blocks::Chain)?;
    Ok(Fitted {
        plant,
        log_std: log_std.into_iter().collect(),
        log_corr,
        weights,
        clip,
    })
}

/// Standard deviations of the log-parameters, `sigma^2 (J^T J)^-1` with
/// `sigma^2` the residual variance; `None` for a parameter along a
/// direction the residuals do not depend on. The Jacobian's columns are
/// scaled to unit length first, so that the test for such directions
/// does not depend on the parameters' sensitivities. With them, the
/// correlation of each pair (row-major, `n` squared; `None` where either
/// is not known) from the same covariance.
pub(super) fn log_spread(report: &LmReport) -> (Vec<Option<f64>>, Vec<Option<f64>>) {
    let (m, n) = report.jacobian.shape();
    if n == 0 {
        return (Vec::new(), Vec::new());
    }
    let sigma2 = report.cost / (m.saturating_sub(n).max(1)) as f64;
    let norms: Vec<f64> = report.jacobian.column_iter().map(|c| c.norm()).collect();
    let mut scaled = report.jacobian.clone();
    for (j, norm) in norms.iter().enumerate() {
        if *norm > 0.0 {
            scaled.column_mut(j).scale_mut(1.0 / norm);
        }
    }
    let svd = scaled.svd(false, true);
    let Some(vt) = svd.v_t else {
        return (vec![None; n], vec![None; n * n]);
    };
    // The scaled covariance, V S^-2 V' over the directions the residuals
    // depend on.
    let mut cov = vec![0.0; n * n];
    let mut unknown: Vec<bool> = norms.iter().map(|n| *n == 0.0).collect();
    for (k, s) in svd.singular_values.iter().enumerate() {
        for j in 0..n {
            let v = vt[(k, j)];
            if *s <= 1e-8 {
                unknown[j] |= v.abs() > 1e-3;
            } else {
                for i in 0..n {
                    cov[i * n + j] += vt[(k, i)] * v / (s * s);
                }
            }
        }
    }
    let std: Vec<Option<f64>> = (0..n)
        .map(|j| (!unknown[j]).then(|| (cov[j * n + j] * sigma2).sqrt() / norms[j]))
        .collect();
    let corr = (0..n * n)
        .map(|ij| {
            let (i, j) = (ij / n, ij % n);
            if unknown[i] || unknown[j] {
                return None;
            }
            let d = (cov[i * n + i] * cov[j * n + j]).sqrt();
            (d > 0.0).then(|| (cov[ij] / d).clamp(-1.0, 1.0))
        })
        .collect();
    (std, corr)
}
