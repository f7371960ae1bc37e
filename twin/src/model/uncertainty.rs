//! Margins with the plant's uncertainty: the units a parameter file's
//! standard deviations allow (`[yaw.plant_std]`, `[sim]
//! camera_latency_std_ms`), drawn jointly normal about the nominal values
//! (independent unless `[yaw.plant_corr]` correlates them) and truncated
//! to physical ones (positive parameters, a
//! delay not below 0; with only Kb given a std and Kt equal to it, Kt
//! follows Kb, the SI tie identification keeps), each analysed as the
//! nominal one is; every figure
//! reported as its nominal value with the central interval of the
//! confidence asked, the fraction of units unstable with the delay, and
//! the worst unit (the lowest phase margin with the delay; an unstable
//! one first).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{Analysis, analyze};
use crate::analysis::Result;
use crate::params::plant::{PlantStd, UNCERTAIN_KEYS};
use crate::params::{Axis, Gains, InvalidValue, PlantParams};
use crate::rng::Noise;

/// What to sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Request {
    /// The central interval's probability, in (0, 1).
    pub confidence: f64,
    /// Units drawn.
    pub samples: usize,
    /// Seed of the draw.
    pub seed: u64,
    /// The delay's standard deviation, ms (0: exact).
    pub delay_std_ms: f64,
}

impl Default for Request {
    fn default() -> Self {
        Self {
            confidence: 0.95,
            samples: 2000,
            seed: 1,
            delay_std_ms: 0.0,
        }
    }
}

/// The most units one request draws.
pub const MAX_SAMPLES: usize = 100_000;

/// A figure over the units: nominal, and the central interval (`null`
/// ends when fewer than two units have the figure).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Interval {
    /// The nominal unit's value.
    pub nominal: Option<f64>,
    /// The interval's lower end.
    pub lo: Option<f64>,
    /// Its upper end.
    pub hi: Option<f64>,
    /// Units that have the figure (stable ones, with a crossing).
    pub units: usize,
}

/// The worst unit drawn.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Worst {
    /// Its plant.
    pub params: PlantParams,
    /// Its delay, ms.
    pub delay_ms: f64,
    /// Whether it is stable with its delay.
    pub stable: bool,
    /// Its phase margin with its delay, deg.
    pub phase_margin_deg: Option<f64>,
}

/// The margins over the units the uncertainty allows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Uncertainty {
    /// The central intervals' probability.
    pub confidence: f64,
    /// Units drawn.
    pub samples: usize,
    /// The fraction of them unstable with their delay.
    pub p_unstable: f64,
    /// Each figure: `phase_margin_deg`, `gain_margin_db` (with the delay
    /// in force), `delay_margin_ms`, `disk_alpha` (with the delay),
    /// `rise_time_s`, `settling_time_s`, `overshoot_pct`.
    pub intervals: BTreeMap<String, Interval>,
    /// The worst unit.
    pub worst: Worst,
    /// The keys drawn: the plant's with a std (`kt_nm_per_a` too when it
    /// follows Kb), and `delay_ms` when the delay has one.
    pub uncertain: Vec<String>,
}

impl Worst {
    /// The unit's values of the `uncertain` keys, `j_kg_m2 1.38e-5, delay_ms
    /// 6.1`.
    #[must_use]
    pub fn words(&self, uncertain: &[String]) -> String {
        let mut params = self.params;
        let values = PlantStd::default();
        let pairs = values.pairs(&mut params);
        uncertain
            .iter()
            .filter_map(|key| {
                let v = if key == "delay_ms" {
                    self.delay_ms
                } else {
                    *pairs.iter().find(|(k, ..)| k == key)?.2
                };
                Some(format!("{key} {}", significant(v)))
            })
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// `v` to four significant digits (`1.271e-5`, `7.850`).
fn significant(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 || !a.is_finite() {
        return format!("{v}");
    }
    if !(1e-3..1e5).contains(&a) {
        return format!("{v:.3e}");
    }
    let digits = (3 - a.log10().floor() as i32).max(0) as usize;
    format!("{v:.digits$}")
}

/// The keys a draw of `std` and `req` varies about `plant` (see
/// [`Uncertainty::uncertain`]).
pub fn uncertain_keys(plant: &PlantParams, std: &PlantStd, req: &Request) -> Vec<String> {
    let mut copy = *plant;
    let mut keys: Vec<String> = std
        .pairs(&mut copy)
        .iter()
        .filter(|(_, s, _)| s.is_some_and(|s| s > 0.0))
        .map(|(k, ..)| (*k).to_owned())
        .collect();
    if follows_kb(plant, std) {
        keys.push("kt_nm_per_a".to_owned());
    }
    if req.delay_std_ms > 0.0 {
        keys.push("delay_ms".to_owned());
    }
    keys
}

/// Kt = Kb in SI units: with only Kb uncertain, Kt follows it.
fn follows_kb(plant: &PlantParams, std: &PlantStd) -> bool {
    plant.kt_nm_per_a == plant.kb_v_s_per_rad
        && std.kt_nm_per_a.is_none()
        && std.kb_v_s_per_rad.is_some_and(|s| s > 0.0)
}

/// The figures of one unit's analysis, by name.
fn figures(a: &Analysis) -> [(&'static str, Option<f64>); 7] {
    let d = &a.closed_loop_with_delay;
    let step = a.closed_loop.step.as_ref();
    [
        ("phase_margin_deg", d.margins.phase_margin_deg),
        ("gain_margin_db", d.margins.gain_margin_db),
        ("delay_margin_ms", a.closed_loop.delay_margin_ms),
        ("disk_alpha", d.disk_margin.map(|m| m.alpha)),
        ("rise_time_s", step.and_then(|s| s.rise_time_s)),
        ("settling_time_s", step.and_then(|s| s.settling_time_s)),
        ("overshoot_pct", step.map(|s| s.overshoot_pct)),
    ]
}

fn refuse(key: &str, value: f64, reason: &'static str) -> InvalidValue {
    InvalidValue {
        key: key.into(),
        value,
        reason,
    }
}

/// `value` drawn normal with `std`, again until it is positive (at most
/// 64 times; then the nominal value: a std many times the value).
fn draw(noise: &mut Noise, value: f64, std: f64, floor_zero: bool) -> f64 {
    for _ in 0..64 {
        let v = value + std * noise.gaussian();
        if v > 0.0 || (floor_zero && v == 0.0) {
            return v;
        }
    }
    value
}

/// Correlated parameters: their draw as `x = mean + L z`, `L L' = Sigma`
/// (from the covariance's eigenvectors, so that a correlation of 1 is
/// drawn too), the whole vector drawn again until every parameter is
/// positive (at most 64 times; then the nominal values).
struct Correlated {
    /// The uncertain parameters' places in [`UNCERTAIN_KEYS`].
    keys: Vec<usize>,
    /// Their means.
    mean: Vec<f64>,
    /// The factor, row-major, `keys.len()` squared.
    factor: Vec<f64>,
}

impl Correlated {
    /// `None` when the uncertain parameters are independent.
    fn new(plant: &PlantParams, std: &PlantStd) -> Option<Self> {
        let stds = std.values();
        let keys: Vec<usize> = (0..UNCERTAIN_KEYS.len())
            .filter(|&i| stds[i].is_some_and(|s| s > 0.0))
            .collect();
        let any = keys
            .iter()
            .any(|&i| keys.iter().any(|&j| i != j && std.corr.get(i, j) != 0.0));
        if !any {
            return None;
        }
        let n = keys.len();
        let s = |i: usize| stds[keys[i]].unwrap_or(0.0);
        let cov =
            nalgebra::DMatrix::from_fn(n, n, |i, j| s(i) * s(j) * std.corr.get(keys[i], keys[j]));
        let eig = nalgebra::SymmetricEigen::new(cov);
        let root = eig.eigenvalues.map(|l| l.max(0.0).sqrt());
        let l = &eig.eigenvectors * nalgebra::DMatrix::from_diagonal(&root);
        let mut copy = *plant;
        let values: Vec<f64> = std.pairs(&mut copy).iter().map(|(_, _, v)| **v).collect();
        Some(Self {
            mean: keys.iter().map(|&k| values[k]).collect(),
            factor: (0..n)
                .flat_map(|i| (0..n).map(move |j| (i, j)))
                .map(|(i, j)| l[(i, j)])
                .collect(),
            keys,
        })
    }

    fn draw(&self, noise: &mut Noise, unit: &mut PlantParams) {
        let n = self.keys.len();
        let mut z = vec![0.0; n];
        for _ in 0..64 {
            for v in &mut z {
                *v = noise.gaussian();
            }
            let x: Vec<f64> = (0..n)
                .map(|i| self.mean[i] + (0..n).map(|j| self.factor[i * n + j] * z[j]).sum::<f64>())
                .collect();
            if x.iter().all(|&v| v > 0.0) {
                let none = PlantStd::default();
                let pairs = none.pairs(unit);
                for (&k, v) in self.keys.iter().zip(x) {
                    *pairs[k].2 = v;
                }
                return;
            }
        }
    }
}

/// One unit drawn: its plant and its delay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Unit {
    /// Its plant.
    pub params: PlantParams,
    /// Its delay, ms.
    pub delay_ms: f64,
}

/// Checks a request.
fn check(req: &Request) -> std::result::Result<(), InvalidValue> {
    if !(req.confidence > 0.0 && req.confidence < 1.0) {
        return Err(refuse(
            "confidence",
            req.confidence,
            "must be between 0 and 1",
        ));
    }
    if req.samples < 2 || req.samples > MAX_SAMPLES {
        return Err(refuse(
            "samples",
            req.samples as f64,
            "must be from 2 to 100000 units",
        ));
    }
    if !(req.delay_std_ms.is_finite() && req.delay_std_ms >= 0.0) {
        return Err(refuse(
            "camera_latency_std_ms",
            req.delay_std_ms,
            "must be a finite standard deviation, not negative",
        ));
    }
    Ok(())
}

/// The `req.samples` units `std` and the request's delay std allow about
/// `plant` and `delay_ms`, drawn from `req.seed` (the same request draws
/// the same units).
///
/// # Errors
/// A request or a std out of range.
pub fn units(
    plant: &PlantParams,
    std: &PlantStd,
    delay_ms: f64,
    req: &Request,
) -> std::result::Result<Vec<Unit>, InvalidValue> {
    check(req)?;
    std.validate()?;
    let mut noise = Noise::new(req.seed);
    let mut units = Vec::with_capacity(req.samples);
    let correlated = Correlated::new(plant, std);
    for _ in 0..req.samples {
        let mut unit = *plant;
        match &correlated {
            Some(c) => c.draw(&mut noise, &mut unit),
            None => {
                for (_, s, v) in std.pairs(&mut unit) {
                    if let Some(s) = s.filter(|&s| s > 0.0) {
                        *v = draw(&mut noise, *v, s, false);
                    }
                }
            }
        }
        if follows_kb(plant, std) {
            unit.kt_nm_per_a = unit.kb_v_s_per_rad;
        }
        let delay = if req.delay_std_ms > 0.0 {
            draw(&mut noise, delay_ms, req.delay_std_ms, true).min(super::MAX_DELAY_MS)
        } else {
            delay_ms
        };
        units.push(Unit {
            params: unit,
            delay_ms: delay,
        });
    }
    Ok(units)
}

/// `f` of each item, in their order, the items shared out over the
/// machine's cores.
pub fn par_map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let threads = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    if threads < 2 || items.len() < 2 {
        return items.iter().map(f).collect();
    }
    let chunk = items.len().div_ceil(threads);
    let f = &f;
    std::thread::scope(|scope| {
        let parts: Vec<_> = items
            .chunks(chunk)
            .map(|part| scope.spawn(move || part.iter().map(f).collect::<Vec<R>>()))
            .collect();
        parts
            .into_iter()
            .flat_map(|h| match h.join() {
                Ok(v) => v,
                Err(panic) => std::panic::resume_unwind(panic),
            })
            .collect()
    })
}

/// The central interval of `confidence` of `values` (the
/// [`crate::stats::percentile`]s at its two tails), `None` ends with fewer
/// than two.
#[must_use]
pub fn central(values: &[f64], confidence: f64) -> (Option<f64>, Option<f64>) {
    if values.len() < 2 {
        return (None, None);
    }
    let tail = 0.5 * (1.0 - confidence);
    (
        crate::stats::percentile(values, tail),
        crate::stats::percentile(values, 1.0 - tail),
    )
}

/// Each figure's interval: its `nominal` value, and the central interval
/// of `confidence` of its `values` over the units (taken out of them).
pub fn intervals(
    nominal: impl IntoIterator<Item = (&'static str, Option<f64>)>,
    values: &mut BTreeMap<&'static str, Vec<f64>>,
    confidence: f64,
) -> BTreeMap<String, Interval> {
    nominal
        .into_iter()
        .map(|(name, nominal)| {
            let v = values.remove(name).unwrap_or_default();
            let (lo, hi) = central(&v, confidence);
            (
                name.to_owned(),
                Interval {
                    nominal,
                    lo,
                    hi,
                    units: v.len(),
                },
            )
        })
        .collect()
}

/// The nominal analysis of `axis` (`plant` under `gains` with
/// `delay_ms`) and its figures over the units `std` and the request's
/// delay std allow.
///
/// # Errors
/// A request out of range, or a nominal loop that cannot be analysed.
pub fn uncertainty(
    axis: Axis,
    plant: &PlantParams,
    std: &PlantStd,
    gains: &Gains,
    delay_ms: f64,
    req: &Request,
) -> Result<Uncertainty> {
    let units = units(plant, std, delay_ms, req)?;
    let nominal = analyze(axis, plant, gains, delay_ms)?;
    // A unit the analysis cannot take counts as unstable.
    let analyses = par_map(&units, |u| analyze(axis, &u.params, gains, u.delay_ms).ok());
    let mut values: BTreeMap<&'static str, Vec<f64>> = BTreeMap::new();
    let mut unstable = 0usize;
    let mut worst: Option<(Worst, f64)> = None;
    for (u, a) in units.iter().zip(analyses) {
        let Some(a) = a else {
            unstable += 1;
            continue;
        };
        let stable = a.closed_loop_with_delay.stable;
        if !stable {
            unstable += 1;
        }
        let pm = a.closed_loop_with_delay.margins.phase_margin_deg;
        // Unstable first, then the lowest phase margin.
        let rank = if stable {
            pm.unwrap_or(f64::INFINITY)
        } else {
            f64::NEG_INFINITY
        };
        if worst.as_ref().is_none_or(|(_, r)| rank < *r) {
            worst = Some((
                Worst {
                    params: u.params,
                    delay_ms: u.delay_ms,
                    stable,
                    phase_margin_deg: pm,
                },
                rank,
            ));
        }
        if stable {
            for (name, v) in figures(&a) {
                if let Some(v) = v.filter(|v| v.is_finite()) {
                    values.entry(name).or_default().push(v);
                }
            }
        }
    }
    let intervals = intervals(figures(&nominal), &mut values, req.confidence);
    let worst = worst.map_or(
        Worst {
            params: *plant,
            delay_ms,
            stable: nominal.closed_loop_with_delay.stable,
            phase_margin_deg: nominal.closed_loop_with_delay.margins.phase_margin_deg,
        },
        |(w, _)| w,
    );
    Ok(Uncertainty {
        confidence: req.confidence,
        samples: req.samples,
        p_unstable: unstable as f64 / req.samples as f64,
        intervals,
        worst,
        uncertain: uncertain_keys(plant, std, req),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_parameters_give_the_nominal_figures_as_their_interval() {
        let (p, g) = (PlantParams::PAPER, Gains::PAPER_TUNED);
        let req = Request {
            samples: 5,
            ..Request::default()
        };
        let u = uncertainty(Axis::Yaw, &p, &PlantStd::default(), &g, 5.0, &req).expect("ok");
        assert_eq!(u.p_unstable, 0.0);
        for (name, i) in &u.intervals {
            assert_eq!(i.lo, i.nominal, "{name}");
            assert_eq!(i.hi, i.nominal, "{name}");
        }
        assert_eq!(u.worst.params, p);
    }

    #[test]
    fn an_uncertain_inertia_spreads_the_phase_margin_around_the_nominal_one() {
        let (p, g) = (PlantParams::PAPER, Gains::PAPER_TUNED);
        // J known to 8 %, the camera latency to 2 ms about 5 ms.
        let std = PlantStd {
            j_kg_m2: Some(0.08 * p.j_kg_m2),
            ..PlantStd::default()
        };
        let req = Request {
            samples: 300,
            delay_std_ms: 2.0,
            ..Request::default()
        };
        let u = uncertainty(Axis::Yaw, &p, &std, &g, 5.0, &req).expect("ok");
        let pm = u.intervals["phase_margin_deg"];
        let (lo, hi, nominal) = (
            pm.lo.expect("lo"),
            pm.hi.expect("hi"),
            pm.nominal.expect("pm"),
        );
        assert!(lo < nominal && nominal < hi, "{pm:?}");
        assert!(hi - lo > 2.0, "a spread of degrees: {pm:?}");
        // The worst unit is below the interval's lower end.
        let worst = u.worst.phase_margin_deg.expect("worst pm");
        assert!(worst <= lo, "{worst} {lo}");
        // The same seed draws the same units.
        let again = uncertainty(Axis::Yaw, &p, &std, &g, 5.0, &req).expect("ok");
        assert_eq!(again, u);
        // A wider confidence gives a wider interval.
        let wide = uncertainty(
            Axis::Yaw,
            &p,
            &std,
            &g,
            5.0,
            &Request {
                confidence: 0.99,
                ..req
            },
        )
        .expect("ok");
        let w = wide.intervals["phase_margin_deg"];
        assert!(w.lo.expect("lo") <= lo && w.hi.expect("hi") >= hi);
    }

    #[test]
    fn bad_requests_are_refused_with_their_key() {
        let (p, g) = (PlantParams::PAPER, Gains::PAPER_TUNED);
        let std = PlantStd::default();
        for (req, key) in [
            (
                Request {
                    confidence: 1.0,
                    ..Request::default()
                },
                "confidence",
            ),
            (
                Request {
                    samples: 1,
                    ..Request::default()
                },
                "samples",
            ),
            (
                Request {
                    delay_std_ms: f64::NAN,
                    ..Request::default()
                },
                "camera_latency_std_ms",
            ),
        ] {
            let e = uncertainty(Axis::Yaw, &p, &std, &g, 0.0, &req).expect_err(key);
            assert!(e.to_string().contains(key), "{e}");
        }
        let bad = PlantStd {
            j_kg_m2: Some(-1.0),
            ..PlantStd::default()
        };
        assert!(uncertainty(Axis::Yaw, &p, &bad, &g, 0.0, &Request::default()).is_err());
    }

    fn with_corr(extra: &str) -> std::result::Result<crate::Config, String> {
        let text = crate::params::PAPER_TOML.replace(
            "[pitch.plant]",
            &format!(
                "[yaw.plant_std]\nj_kg_m2 = 1.5e-6\nb_nm_s_per_rad = 2e-4\nla_h = 1e-4\n\n\
                 [yaw.plant_corr]\n{extra}\n\n[pitch.plant]"
            ),
        );
        crate::Config::from_toml(&text, "corr.toml").map_err(|e| e.to_string())
    }

    #[test]
    fn correlated_parameters_are_drawn_with_their_correlation() {
        let c = with_corr("\"j_kg_m2,b_nm_s_per_rad\" = 0.6\n\"la_h , j_kg_m2\" = -0.3")
            .expect("a valid file");
        let std = c.yaw.known();
        assert_eq!(std.corr.pairs().len(), 2);
        let req = Request {
            samples: 4000,
            ..Request::default()
        };
        let units = units(&c.yaw.plant, &std, 0.0, &req).expect("units");
        let col = |f: fn(&PlantParams) -> f64| -> Vec<f64> {
            units.iter().map(|u| f(&u.params)).collect()
        };
        let (j, b, l) = (
            col(|p| p.j_kg_m2),
            col(|p| p.b_nm_s_per_rad),
            col(|p| p.la_h),
        );
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let sd = |v: &[f64]| {
            let m = mean(v);
            (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
        };
        let r = |x: &[f64], y: &[f64]| {
            let (mx, my) = (mean(x), mean(y));
            let cov = x
                .iter()
                .zip(y)
                .map(|(a, b)| (a - mx) * (b - my))
                .sum::<f64>()
                / (x.len() - 1) as f64;
            cov / (sd(x) * sd(y))
        };
        assert!((r(&j, &b) - 0.6).abs() < 0.05, "{}", r(&j, &b));
        assert!((r(&l, &j) + 0.3).abs() < 0.05, "{}", r(&l, &j));
        assert!(r(&l, &b).abs() < 0.1, "{}", r(&l, &b));
        assert!((sd(&j) / 1.5e-6 - 1.0).abs() < 0.05, "{}", sd(&j));
        assert!((mean(&b) / c.yaw.plant.b_nm_s_per_rad - 1.0).abs() < 0.02);
        // The file keeps them: written and read again, the same.
        let text = toml::to_string(&c).expect("toml");
        assert!(text.contains("plant_corr"), "{text}");
        let again = crate::Config::from_toml(&text, "again").expect("again");
        assert_eq!(again.yaw.known(), std);
    }

    #[test]
    fn correlations_that_cannot_be_are_refused_with_their_key() {
        for (extra, needle) in [
            ("\"j_kg_m2,foo\" = 0.5", "`foo` is not a key"),
            ("\"j_kg_m2,j_kg_m2\" = 0.5", "with itself"),
            ("\"j_kg_m2,la_h\" = 1.5", "from -1 to 1"),
            ("j_kg_m2 = 0.5", "two plant keys with a comma"),
            (
                "\"j_kg_m2,la_h\" = 0.5\n\"la_h,j_kg_m2\" = 0.5",
                "given twice",
            ),
            (
                "\"j_kg_m2,ra_ohm\" = 0.5",
                "yaw.plant_corr.\"ra_ohm,j_kg_m2\" = 0.5: correlates a key without a standard \
                 deviation",
            ),
            (
                "\"j_kg_m2,la_h\" = 0.9\n\"la_h,b_nm_s_per_rad\" = 0.9\n\"j_kg_m2,b_nm_s_per_rad\" = -0.9",
                "not a correlation matrix",
            ),
        ] {
            let e = with_corr(extra).expect_err(extra);
            assert!(e.contains(needle), "{extra}: {e}");
        }
    }
}
