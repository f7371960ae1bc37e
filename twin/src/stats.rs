//! Order statistics of samples: the one definition of a percentile that
//! the analyses, the benches and the validation reports quote.
//!
//! A percentile here is a sample, not an interpolation between two: the
//! value at rank `round(q (n - 1))` of the `n` samples in ascending order
//! (ranks from 0, halves rounded up). The median is the 0.5 percentile, so
//! of an even count it is the upper of the two middle samples.

/// The rank (from 0, in ascending order) of the `q` percentile among `n`
/// samples: `round(q (n - 1))`, with `q` clamped to 0..=1. `None` when there
/// are no samples or `q` is NaN.
#[must_use]
pub fn rank(n: usize, q: f64) -> Option<usize> {
    if n == 0 || q.is_nan() {
        return None;
    }
    let k = ((n - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    Some(k.min(n - 1))
}

/// The `q` percentile (0 to 1) of `values`, in any order: the sample at
/// [`rank`]. NaNs are left out; infinities count as the largest and the
/// smallest values. `None` when no value is left or `q` is NaN.
#[must_use]
pub fn percentile(values: &[f64], q: f64) -> Option<f64> {
    let mut kept: Vec<f64> = values.iter().copied().filter(|v| !v.is_nan()).collect();
    let k = rank(kept.len(), q)?;
    let (_, v, _) = kept.select_nth_unstable_by(k, f64::total_cmp);
    Some(*v)
}

/// The median of `values`: [`percentile`] at 0.5 (the upper middle sample
/// of an even count). `None` when no value is left.
#[must_use]
pub fn median(values: &[f64]) -> Option<f64> {
    percentile(values, 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_samples_have_no_percentile() {
        assert_eq!(percentile(&[], 0.5), None);
        assert_eq!(percentile(&[f64::NAN, f64::NAN], 0.5), None);
        assert_eq!(median(&[]), None);
        assert_eq!(rank(0, 0.0), None);
    }

    #[test]
    fn a_percentile_is_the_sample_at_the_rounded_rank() {
        // Ranks round(q (n - 1)) of 10, 20, ..., 100 (n = 10): 0.5 -> 4.5
        // -> 5, 0.99 -> 8.91 -> 9, 0.25 -> 2.25 -> 2.
        let v: Vec<f64> = [70, 10, 100, 40, 20, 90, 30, 60, 80, 50]
            .iter()
            .map(|&x| f64::from(x))
            .collect();
        assert_eq!(percentile(&v, 0.5), Some(60.0));
        assert_eq!(percentile(&v, 0.99), Some(100.0));
        assert_eq!(percentile(&v, 0.25), Some(30.0));
        assert_eq!(percentile(&v, 0.0), Some(10.0));
        assert_eq!(percentile(&v, 1.0), Some(100.0));
    }

    #[test]
    fn the_median_of_an_even_count_is_the_upper_middle_sample() {
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(3.0));
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[-7.5]), Some(-7.5));
        // The same as the middle of the sorted samples, `sorted[n / 2]`,
        // for every count.
        for n in 1..40usize {
            let v: Vec<f64> = (0..n).rev().map(|i| i as f64).collect();
            assert_eq!(median(&v), Some((n / 2) as f64), "n = {n}");
        }
    }

    #[test]
    fn nans_are_left_out_and_infinities_count() {
        let v = [
            f64::NAN,
            2.0,
            f64::INFINITY,
            1.0,
            f64::NAN,
            f64::NEG_INFINITY,
        ];
        // Four values left: -inf, 1, 2, inf.
        assert_eq!(percentile(&v, 0.0), Some(f64::NEG_INFINITY));
        assert_eq!(median(&v), Some(2.0));
        assert_eq!(percentile(&v, 1.0), Some(f64::INFINITY));
    }

    #[test]
    fn q_outside_zero_to_one_is_clamped_and_nan_has_no_rank() {
        let v = [3.0, 1.0, 2.0];
        assert_eq!(percentile(&v, -0.5), Some(1.0));
        assert_eq!(percentile(&v, 7.0), Some(3.0));
        assert_eq!(percentile(&v, f64::NAN), None);
        assert_eq!(rank(5, f64::NAN), None);
    }
}
