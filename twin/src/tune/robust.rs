//! Tuning for the units the data allows: the targets must hold for a
//! fraction (the confidence) of the units the parameters' uncertainty
//! allows, not only for the nominal one. The knob is the phase margin the
//! nominal unit is designed for: raised from the target until enough of
//! the units keep every target (stability, the phase margin at every
//! crossover, the gain margin and the sensitivity peak, each with its own
//! delay), then closed in on by bisection; the crossover that costs is
//! reported against the nominal design's.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::search::broken;
use super::{Bound, Method, Request, Tuned, tune};
use crate::analysis::Result;
use crate::model::uncertainty::{self, Interval, Unit, Worst, par_map};
use crate::params::plant::PlantStd;
use crate::params::{Axis, Gains, PlantParams};

/// Steps of the design margin above the target, deg, before bisection.
const STEP_DEG: f64 = 2.0;
/// The highest design margin tried, deg (a PIDF on an integrating plant
/// leads less than 90).
const HIGHEST_DEG: f64 = 89.0;
/// Halvings of the last step (2 deg / 64: 0.03 deg).
const BISECTIONS: usize = 6;

/// The nominal design, for the cost.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Nominal {
    /// Its gains.
    pub gains: Gains,
    /// Its gain crossover with the delay, Hz.
    pub crossover_hz: Option<f64>,
    /// The fraction of the units that keep every target with them.
    pub met: f64,
}

/// A target the units break.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Breaks {
    /// The target.
    pub bound: Bound,
    /// The fraction of the units that break it first.
    pub share: f64,
}

/// What the design gives over the units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Robust {
    /// The fraction of the units the targets must hold for.
    pub confidence: f64,
    /// Units drawn.
    pub samples: usize,
    /// Seed of the draw.
    pub seed: u64,
    /// The fraction of the units that keep every target with the gains.
    pub met: f64,
    /// The targets the other units break, the most often broken first.
    pub breaks: Vec<Breaks>,
    /// The phase margin the nominal unit is designed for, deg.
    pub design_pm_deg: f64,
    /// The design for the nominal unit alone.
    pub nominal: Nominal,
    /// Crossover given up for the units, % of the nominal design's.
    pub crossover_cost_pct: Option<f64>,
    /// The fraction of the units unstable with their delay.
    pub p_unstable: f64,
    /// The achieved figures over the units, as `laser analyze
    /// --uncertainty` gives them.
    pub intervals: BTreeMap<String, Interval>,
    /// The unit with the lowest phase margin (an unstable one first).
    pub worst: Worst,
    /// The keys the draw varies.
    pub uncertain: Vec<String>,
}

/// How the units fare with one set of gains.
struct Score {
    met: f64,
    breaks: Vec<Breaks>,
}

fn score(units: &[Unit], req: &Request, g: &Gains) -> Score {
    let verdicts = par_map(units, |u| {
        // A unit the analysis cannot take is not stable.
        broken(&u.params, u.delay_ms, req, g).unwrap_or(Some((Bound::Stability, String::new())))
    });
    let mut counts: Vec<(Bound, usize)> = Vec::new();
    let mut met = 0usize;
    for v in &verdicts {
        match v {
            None => met += 1,
            Some((bound, _)) => match counts.iter_mut().find(|(b, _)| b == bound) {
                Some((_, c)) => *c += 1,
                None => counts.push((*bound, 1)),
            },
        }
    }
    let n = units.len().max(1) as f64;
    let mut breaks: Vec<Breaks> = counts
        .into_iter()
        .map(|(bound, c)| Breaks {
            bound,
            share: c as f64 / n,
        })
        .collect();
    breaks.sort_by(|a, b| b.share.total_cmp(&a.share));
    Score {
        met: met as f64 / n,
        breaks,
    }
}

/// A design met for the nominal unit at a design margin, and its score.
struct Candidate {
    pm_deg: f64,
    tuned: Tuned,
    score: Score,
}

/// Tunes one axis of `plant` for `req` so that the targets hold for
/// `units.confidence` of the units `std` and the delay's std allow.
/// Errors are bad inputs; targets that cannot be met for the nominal unit
/// or for enough of the units give a [`Tuned`] with `ok: false` (and the
/// best design found, with what it gives over the units).
pub fn tune_robust(
    axis: Axis,
    plant: &PlantParams,
    std: &PlantStd,
    req: &Request,
    units_req: &uncertainty::Request,
) -> Result<Tuned> {
    if req.method == Method::Simc {
        return Ok(Tuned::failed(
            "a design for the units raises the phase margin the nominal unit is designed for; \
             SIMC has no such target: use pidtune or max-bandwidth"
                .to_owned(),
            None,
        ));
    }
    let units = uncertainty::units(plant, std, req.delay_ms, units_req)?;
    let nominal = tune(axis, plant, req)?;
    let Some(nominal_gains) = nominal.proposal.as_ref().map(|p| p.gains) else {
        // Not even the nominal unit: its answer says why.
        return Ok(nominal);
    };
    let first = Candidate {
        pm_deg: req.pm_deg,
        score: score(&units, req, &nominal_gains),
        tuned: nominal.clone(),
    };
    let nominal_summary = Nominal {
        gains: nominal_gains,
        crossover_hz: crossover(&nominal),
        met: first.score.met,
    };
    let at = |pm_deg: f64| -> Result<Option<Candidate>> {
        let tuned = tune(axis, plant, &Request { pm_deg, ..*req })?;
        Ok(tuned.proposal.as_ref().map(|p| p.gains).map(|g| Candidate {
            pm_deg,
            score: score(&units, req, &g),
            tuned,
        }))
    };
    let enough = |c: &Candidate| c.score.met >= units_req.confidence;
    let (mut below, mut above) = (first, None);
    if enough(&below) {
        above = Some(below);
        below = Candidate {
            pm_deg: req.pm_deg,
            score: Score {
                met: 0.0,
                breaks: Vec::new(),
            },
            tuned: nominal,
        };
    } else {
        // Up in steps until enough units keep the targets, then close in.
        let mut pm = req.pm_deg;
        while pm + STEP_DEG <= HIGHEST_DEG {
            pm += STEP_DEG;
            let Some(c) = at(pm)? else {
                // The nominal unit cannot have that margin any more.
                break;
            };
            if enough(&c) {
                above = Some(c);
                break;
            }
            below = c;
        }
        if let Some(mut hi) = above.take() {
            for _ in 0..BISECTIONS {
                let mid = 0.5 * (below.pm_deg + hi.pm_deg);
                match at(mid)? {
                    Some(c) if enough(&c) => hi = c,
                    Some(c) => below = c,
                    None => break,
                }
            }
            above = Some(hi);
        }
    }
    let (chosen, failure) = match above {
        Some(c) => (c, None),
        None => {
            let why = format!(
                "no design keeps the targets for {:.1} % of the {} units: the best found, \
                 designed for PM {:.2} deg on the nominal unit, keeps them for {:.1} %{}",
                units_req.confidence * 100.0,
                units.len(),
                below.pm_deg,
                below.score.met * 100.0,
                below
                    .score
                    .breaks
                    .first()
                    .map(|b| format!(" ({} breaks first for {:.1} %)", b.bound, b.share * 100.0))
                    .unwrap_or_default()
            );
            (below, Some(why))
        }
    };
    finish(
        axis,
        plant,
        std,
        req,
        units_req,
        chosen,
        nominal_summary,
        failure,
    )
}

fn crossover(t: &Tuned) -> Option<f64> {
    t.proposal
        .as_ref()
        .or(t.best.as_deref())
        .and_then(|p| p.achieved.margins_with_delay.gain_crossover_hz)
}

#[allow(clippy::too_many_arguments)]
fn finish(
    axis: Axis,
    plant: &PlantParams,
    std: &PlantStd,
    req: &Request,
    units_req: &uncertainty::Request,
    chosen: Candidate,
    nominal: Nominal,
    failure: Option<String>,
) -> Result<Tuned> {
    let Candidate {
        pm_deg,
        mut tuned,
        score,
    } = chosen;
    let Some(mut proposal) = tuned.proposal.take() else {
        return Ok(tuned);
    };
    let spread =
        uncertainty::uncertainty(axis, plant, std, &proposal.gains, req.delay_ms, units_req)?;
    let wc = proposal.achieved.margins_with_delay.gain_crossover_hz;
    let cost = match (wc, nominal.crossover_hz) {
        (Some(w), Some(w0)) if w0 > 0.0 => Some(100.0 * (1.0 - w / w0)),
        _ => None,
    };
    // The targets are the units'; the nominal unit's design margin is in
    // the robust part.
    proposal.targets.pm_deg = req.pm_deg;
    let kept = format!(
        "PM >= {} deg, GM >= {} dB, Ms <= {} and stability with each unit's delay",
        req.pm_deg, req.min_gm_db, req.ms_max
    );
    proposal.why = if pm_deg == req.pm_deg {
        format!(
            "{}; the nominal design already keeps {kept} for {:.1} % of {} units",
            proposal.why,
            score.met * 100.0,
            units_req.samples
        )
    } else {
        format!(
            "designed for PM {pm_deg:.2} deg on the nominal unit so that {:.1} % of {} units \
             keep {kept} (the nominal design: {:.1} %); {}",
            score.met * 100.0,
            units_req.samples,
            nominal.met * 100.0,
            match (wc, nominal.crossover_hz, cost) {
                (Some(w), Some(w0), Some(c)) => format!(
                    "the crossover is {w:.3} Hz, {c:.1} % below the nominal design's {w0:.3} Hz"
                ),
                _ => "no crossover to compare".to_owned(),
            }
        )
    };
    let robust = Robust {
        confidence: units_req.confidence,
        samples: units_req.samples,
        seed: units_req.seed,
        met: score.met,
        breaks: score.breaks,
        design_pm_deg: pm_deg,
        nominal,
        crossover_cost_pct: cost,
        p_unstable: spread.p_unstable,
        intervals: spread.intervals,
        worst: spread.worst,
        uncertain: spread.uncertain,
    };
    let mut answer = match failure {
        None => Tuned::met(proposal),
        Some(e) => Tuned::failed(e, Some(proposal)),
    };
    answer.robust = Some(Box::new(robust));
    Ok(answer)
}
