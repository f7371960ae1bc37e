//! Whether a fit can be trusted: residuals that are noise rather than
//! model error, and parameters that stayed within reach of the start.

use super::Param;
use super::fit::Plan;
use crate::params::PlantParams;

/// A model error below this normalised RMS error, %, is negligible
/// whatever its colour (noiseless data leave only the discretisation's
/// error, which is smooth).
pub(super) const NEGLIGIBLE_PCT: f64 = 0.1;

/// Residuals whose lag-1 autocorrelation exceeds this are mostly model
/// error: white noise gives about 0 (within `1/sqrt(n)`), an error that
/// changes slowly against the samples about 1, and half and half about
/// 0.5.
pub(super) const MAX_LAG1: f64 = 0.5;

/// A fitted value further than this factor from the start file's has run
/// off: no plant of this kind is that far from one of its kind.
const RUN_OFF_FACTOR: f64 = 1e4;

/// The lag-1 autocorrelation of `e`, `sum e_k e_(k+1) / sum e_k^2`; 0 for
/// fewer than two values or all zero.
pub(super) fn lag1(e: &[f64]) -> f64 {
    let power: f64 = e.iter().map(|v| v * v).sum();
    if e.len() < 2 || power == 0.0 {
        return 0.0;
    }
    e.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / power
}

/// Whether residuals with this normalised RMS error (%) and lag-1
/// autocorrelation are model error rather than noise.
pub(super) fn misfit(nrmse_pct: f64, lag1: f64) -> bool {
    nrmse_pct > NEGLIGIBLE_PCT && lag1 > MAX_LAG1
}

/// The fitted parameters whose value is not a positive normal number or
/// lies more than [`RUN_OFF_FACTOR`] from the start file's, with that
/// value.
pub(super) fn ran_off(plan: &Plan, start: &PlantParams, plant: &PlantParams) -> Vec<(Param, f64)> {
    Param::ALL
        .into_iter()
        .filter(|p| plan.is_free(*p))
        .filter_map(|p| {
            let (v, s) = (p.get(plant), p.get(start));
            let off = !(v.is_normal() && v > 0.0) || (v / s).ln().abs() > RUN_OFF_FACTOR.ln();
            off.then_some((p, v))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ident::IdentOptions;
    use crate::rng::Noise;

    #[test]
    fn a_parameter_at_zero_or_far_from_the_start_has_run_off_and_a_fixed_one_not() {
        let start = PlantParams::PAPER;
        let plan = Plan::new(&IdentOptions::new().fix(Param::La), true, true);
        let fitted = PlantParams {
            ra_ohm: 0.0,
            j_kg_m2: start.j_kg_m2 * 2e4,
            b_nm_s_per_rad: start.b_nm_s_per_rad * 50.0,
            la_h: 0.0,
            ..start
        };
        // La is fixed (the fit does not move it); b moved, but within
        // reach of a plant of this kind.
        assert_eq!(
            ran_off(&plan, &start, &fitted),
            vec![(Param::Ra, 0.0), (Param::J, start.j_kg_m2 * 2e4)]
        );
        assert!(ran_off(&plan, &start, &start).is_empty());
    }

    #[test]
    fn white_noise_has_a_lag1_autocorrelation_near_zero_and_a_slow_error_near_one() {
        let mut noise = Noise::new(5);
        let white: Vec<f64> = (0..10_000).map(|_| noise.gaussian()).collect();
        assert!(lag1(&white).abs() < 0.05, "{}", lag1(&white));
        let slow: Vec<f64> = (0..10_000).map(|k| (f64::from(k) * 1e-2).sin()).collect();
        assert!(lag1(&slow) > 0.99, "{}", lag1(&slow));
        // Equal parts: about a half.
        let both: Vec<f64> = white
            .iter()
            .zip(&slow)
            .map(|(w, s)| w / 2f64.sqrt() + s)
            .collect();
        assert!((lag1(&both) - 0.5).abs() < 0.05, "{}", lag1(&both));
        assert_eq!(lag1(&[]), 0.0);
        assert_eq!(lag1(&[0.0, 0.0]), 0.0);
    }
}
