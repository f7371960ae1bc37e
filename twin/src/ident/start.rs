//! Each segment's initial state, estimated: the simulation starts at the
//! measured state, whose noise would stay in the model for several time
//! constants (the amplifier's lag keeps a wrong start for tens of
//! milliseconds, and it drives the motor); the start that fits the first
//! samples best is found by linear least squares on the free responses
//! (variable projection), so that the fit's errors and its standard
//! deviations are those of a model with its initial states estimated.

use nalgebra::{DMatrix, DVector};

use super::data::Prepared;
use super::data::{Channel, Weights};
use super::model::free_response;
use crate::params::PlantParams;

/// The signal of a channel in [`super::model::FreeResponse::of`].
fn signal(c: Channel) -> usize {
    match c {
        Channel::V => 0,
        Channel::I => 1,
        Channel::W => 2,
    }
}

/// Moves each segment's start of `errors` (one vector per channel, every
/// sample of each segment in order, as [`super::fit::errors`] makes them)
/// to the start that minimises the weighted errors: the amplifier's output
/// when `simulated_v` (not driven by the measured one), the current and the
/// speed when a motor signal is among the channels.
pub(super) fn project(
    p: &PlantParams,
    data: &Prepared,
    simulated_v: bool,
    errors: &mut [(Channel, Vec<f64>)],
    weights: &Weights,
) {
    let motor = errors.iter().any(|(c, _)| *c != Channel::V);
    let states: Vec<usize> = [(0, simulated_v), (1, motor), (2, motor)]
        .into_iter()
        .filter_map(|(s, on)| on.then_some(s))
        .collect();
    if states.is_empty() {
        return;
    }
    let n = states.len();
    let mut offset = 0;
    for s in &data.segments {
        let free = free_response(p, data, s);
        let window = free.range.len();
        let mut normal = DMatrix::<f64>::zeros(n, n);
        let mut rhs = DVector::<f64>::zeros(n);
        for (c, e) in errors.iter() {
            let Some(sigma) = weights.get(c).filter(|w| **w > 0.0) else {
                continue;
            };
            let w2 = 1.0 / (sigma * sigma);
            for j in 0..window {
                let g: Vec<f64> = states
                    .iter()
                    .map(|st| free.of[*st][signal(*c)][j])
                    .collect();
                let r = e[offset + j];
                for a in 0..n {
                    rhs[a] += w2 * g[a] * r;
                    for b in 0..n {
                        normal[(a, b)] += w2 * g[a] * g[b];
                    }
                }
            }
        }
        if let Some(shift) = normal.cholesky().map(|ch| ch.solve(&rhs))
            && shift.iter().all(|v| v.is_finite())
        {
            for (c, e) in errors.iter_mut() {
                for j in 0..window {
                    let moved: f64 = states
                        .iter()
                        .enumerate()
                        .map(|(a, st)| shift[a] * free.of[*st][signal(*c)][j])
                        .sum();
                    e[offset + j] -= moved;
                }
            }
        }
        offset += s.len();
    }
}
