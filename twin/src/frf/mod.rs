//! Frequency responses measured from time series: per-line spectra of a
//! periodic multisine over whole periods, Welch estimates for broadband
//! signals, the loop recovered from closed-loop measurements, and its
//! margins and stability read off the measured points.
//!
//! Samples come as `(t_s, value)` pairs in time order, at any rate and not
//! necessarily uniform (twin states at 100-200 Hz, amplifier telemetry at
//! 1 kHz, a few dropped samples); they are interpolated linearly onto a
//! uniform grid first ([`resample`]). Samples with a non-finite time or
//! value are skipped, so they count as a gap. Nothing here panics on such
//! input: a series that cannot be used gives `None` or no points.

use std::f64::consts::PI;

use nalgebra::Complex;
use serde::{Deserialize, Serialize};

mod fft;
mod psd;
#[cfg(test)]
mod tests;

pub use psd::{Psd, Spectrum};

/// Widest gap between samples that [`resample`] interpolates across, in
/// grid steps.
pub const MAX_GAP_STEPS: f64 = 5.0;
/// Coherence below which [`margins`] ignores a point.
pub const MIN_COHERENCE: f64 = 0.8;
/// Fewest grid points per period in [`line_spectra`].
pub const MIN_POINTS_PER_PERIOD: usize = 256;
/// Most grid points [`line_spectra`] and [`welch_ratio`] resample a
/// series onto (they use fewer, coarser points beyond it).
pub const MAX_GRID_POINTS: usize = 1 << 24;
/// Welch segments hold at least this many bins up to the band's low end.
pub const MIN_BINS_TO_LOW_END: f64 = 4.0;

/// The usable samples of `series`: finite, and each later than the last
/// one kept.
fn clean(series: &[(f64, f64)]) -> impl Iterator<Item = (f64, f64)> + '_ {
    let mut last = f64::NEG_INFINITY;
    series.iter().copied().filter(move |&(t, x)| {
        let keep = t.is_finite() && x.is_finite() && t > last;
        if keep {
            last = t;
        }
        keep
    })
}

/// The median spacing of the usable samples, s; `None` with fewer than two.
fn median_spacing(series: &[(f64, f64)]) -> Option<f64> {
    let times: Vec<f64> = clean(series).map(|(t, _)| t).collect();
    let steps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    crate::stats::median(&steps)
}

/// `series` interpolated linearly at `t0_s + i dt_s`, `i = 0..n`. `None`
/// when the grid reaches outside the samples, a gap wider than
/// [`MAX_GAP_STEPS`] `dt_s` lies inside it, or `dt_s` or `n` is unusable.
#[must_use]
pub fn resample(series: &[(f64, f64)], t0_s: f64, dt_s: f64, n: usize) -> Option<Vec<f64>> {
    resample_within(series, t0_s, dt_s, n, MAX_GAP_STEPS * dt_s)
}

/// [`resample`] with gaps up to `max_gap` s bridged.
fn resample_within(
    series: &[(f64, f64)],
    t0_s: f64,
    dt_s: f64,
    n: usize,
    max_gap: f64,
) -> Option<Vec<f64>> {
    if n == 0 || !t0_s.is_finite() || !dt_s.is_finite() || dt_s <= 0.0 {
        return None;
    }
    // Grid times are allowed a rounding error past the first and last sample.
    let slack = 1e-9 * dt_s;
    let mut samples = clean(series).peekable();
    let (mut a, mut b) = (samples.next()?, samples.next());
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let t = t0_s + i as f64 * dt_s;
        if t < a.0 - slack {
            return None;
        }
        loop {
            match b {
                Some(next) if next.0 < t => {
                    a = next;
                    b = samples.next();
                }
                _ => break,
            }
        }
        let x = match b {
            Some(next) => {
                if next.0 - a.0 > max_gap {
                    return None;
                }
                let s = ((t - a.0) / (next.0 - a.0)).clamp(0.0, 1.0);
                a.1 + s * (next.1 - a.1)
            }
            None if t <= a.0 + slack => a.1,
            None => return None,
        };
        out.push(x);
    }
    Some(out)
}

/// Complex amplitudes of a periodic signal at its lines, period by period.
#[derive(Debug, Clone, PartialEq)]
pub struct LineSpectra {
    /// The lines, Hz.
    pub lines_hz: Vec<f64>,
    /// `periods[p][k]`: amplitude of line `k` in period `p` (units of the
    /// signal; `x = Re(X e^{j 2 pi f t})` for a cosine `x`).
    pub periods: Vec<Vec<Complex<f64>>>,
}

/// The amplitudes `X(f_k) = (2/N) sum x[n] e^{-j 2 pi f_k n dt}` of each
/// of `periods` whole periods of `series` from `t0_s`, on a uniform grid
/// of `N` points a period (at least [`MIN_POINTS_PER_PERIOD`], at least 8
/// a period of the highest line, and as fine as the samples). Lines that
/// are whole harmonics of `1 / period_s` sit on bins: no leakage, no window.
/// `None` when the series does not cover the periods or the arguments are
/// unusable.
#[must_use]
pub fn line_spectra(
    series: &[(f64, f64)],
    t0_s: f64,
    period_s: f64,
    periods: u32,
    lines_hz: &[f64],
) -> Option<LineSpectra> {
    if !period_s.is_finite()
        || period_s <= 0.0
        || periods == 0
        || lines_hz.is_empty()
        || lines_hz.iter().any(|f| !f.is_finite() || *f < 0.0)
    {
        return None;
    }
    let f_max = lines_hz.iter().copied().fold(0.0, f64::max);
    let periods_n = periods as usize;
    let cap = (MAX_GRID_POINTS / periods_n).max(1);
    let needed = ((8.0 * f_max * period_s).ceil() as usize).max(MIN_POINTS_PER_PERIOD);
    let native = median_spacing(series).map_or(0, |dt| (period_s / dt).round() as usize);
    let n = needed.max(native.min(cap));
    let dt = period_s / n as f64;
    let x = resample(series, t0_s, dt, n * periods_n)?;
    // e^{-j 2 pi i / N}: the twiddles of the lines that sit on bins.
    let table: Vec<Complex<f64>> = (0..n)
        .map(|i| Complex::from_polar(1.0, -2.0 * PI * i as f64 / n as f64))
        .collect();
    let scale = 2.0 / n as f64;
    let spectra = x
        .chunks_exact(n)
        .map(|chunk| {
            lines_hz
                .iter()
                .map(|&f| {
                    let k = f * period_s;
                    let sum: Complex<f64> = if (k - k.round()).abs() < 1e-9 {
                        let k = k.round() as usize % n;
                        chunk
                            .iter()
                            .enumerate()
                            .map(|(i, &v)| table[(k * i) % n] * v)
                            .sum()
                    } else {
                        chunk
                            .iter()
                            .enumerate()
                            .map(|(i, &v)| Complex::from_polar(v, -2.0 * PI * f * i as f64 * dt))
                            .sum()
                    };
                    sum * scale
                })
                .collect()
        })
        .collect();
    Some(LineSpectra {
        lines_hz: lines_hz.to_vec(),
        periods: spectra,
    })
}

/// One point of a measured frequency response.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FrfPoint {
    /// Frequency, Hz.
    pub freq_hz: f64,
    /// Real part of the response.
    pub re: f64,
    /// Imaginary part of the response.
    pub im: f64,
    /// Magnitude, dB.
    pub mag_db: f64,
    /// Phase, deg, unwrapped along the points from the lowest frequency
    /// (which is in (-180, 180] unless the points came with a phase).
    pub phase_deg: f64,
    /// Coherence of the estimate, 0 to 1; `None` where there was a single
    /// period or segment to estimate it from.
    pub coherence: Option<f64>,
    /// Standard deviation of `mag_db` (of the averaged estimate), dB;
    /// `None` where it could not be estimated.
    pub std_mag_db: Option<f64>,
}

impl FrfPoint {
    /// The point of response `h` at `freq_hz`, its phase the principal one.
    #[must_use]
    pub fn from_complex(freq_hz: f64, h: Complex<f64>) -> Self {
        Self {
            freq_hz,
            re: h.re,
            im: h.im,
            mag_db: 20.0 * h.norm().log10(),
            phase_deg: h.arg().to_degrees(),
            coherence: None,
            std_mag_db: None,
        }
    }

    /// The point of magnitude `mag_db` and phase `phase_deg` (kept as
    /// given, unwrapped or not) at `freq_hz`: a computed Bode point.
    #[must_use]
    pub fn from_polar(freq_hz: f64, mag_db: f64, phase_deg: f64) -> Self {
        let h = Complex::from_polar(10f64.powf(mag_db / 20.0), phase_deg.to_radians());
        Self {
            freq_hz,
            re: h.re,
            im: h.im,
            mag_db,
            phase_deg,
            coherence: None,
            std_mag_db: None,
        }
    }

    /// The response as a complex number.
    #[must_use]
    pub fn value(&self) -> Complex<f64> {
        Complex::new(self.re, self.im)
    }
}

/// `phase_deg` moved by whole turns to within half a turn of `near_deg`.
fn unwrap_near(phase_deg: f64, near_deg: f64) -> f64 {
    phase_deg - 360.0 * ((phase_deg - near_deg) / 360.0).round()
}

/// Unwraps the phases of `points` in place, the first kept as it is.
fn unwrap_phases(points: &mut [FrfPoint]) {
    for i in 1..points.len() {
        points[i].phase_deg = unwrap_near(points[i].phase_deg, points[i - 1].phase_deg);
    }
}

/// Whether [`margins`] reads a point: finite, at a positive frequency,
/// and with no coherence known below [`MIN_COHERENCE`].
fn readable(p: &FrfPoint) -> bool {
    p.freq_hz.is_finite()
        && p.freq_hz > 0.0
        && p.mag_db.is_finite()
        && p.phase_deg.is_finite()
        && p.coherence.is_none_or(|c| c >= MIN_COHERENCE)
}

/// Puts the phases of `points` on the branch [`margins`] reads them on:
/// unwrapped along the points it reads, the first of them within half a
/// turn of `near_deg` at its index (another estimate of the same response,
/// continuous from 0 Hz: the model's). A point it skips (an incoherent
/// line, whose phase says little) is put near the last point read before
/// it, or near `near_deg` before the first, so that it cannot move the
/// branch of those after it. Points beyond `near_deg` take the last value
/// of `near_deg`.
pub fn unwrap_on_branch(points: &mut [FrfPoint], near_deg: &[f64]) {
    let mut last: Option<f64> = None;
    for (i, p) in points.iter_mut().enumerate() {
        if !p.phase_deg.is_finite() {
            continue;
        }
        let Some(near) = last.or_else(|| near_deg.get(i).or(near_deg.last()).copied()) else {
            return;
        };
        if !near.is_finite() {
            continue;
        }
        p.phase_deg = unwrap_near(p.phase_deg, near);
        if readable(p) {
            last = Some(p.phase_deg);
        }
    }
}

/// Per-line ratio `num / den` over the periods both have, `sign` times.
fn line_ratio(num: &LineSpectra, den: &LineSpectra, sign: f64) -> Vec<FrfPoint> {
    let periods = num.periods.len().min(den.periods.len());
    let lines = num.lines_hz.len().min(den.lines_hz.len());
    let mut out = Vec::with_capacity(lines);
    for k in 0..lines {
        let pairs: Vec<(Complex<f64>, Complex<f64>)> = (0..periods)
            .filter_map(|p| Some((*num.periods[p].get(k)?, *den.periods[p].get(k)?)))
            .filter(|(y, x)| y.is_finite() && x.is_finite() && x.norm_sqr() > 0.0)
            .collect();
        if pairs.is_empty() {
            continue;
        }
        let count = pairs.len() as f64;
        let h: Complex<f64> = pairs.iter().map(|(y, x)| y / x).sum::<Complex<f64>>() / count * sign;
        if !h.is_finite() || h.norm_sqr() == 0.0 {
            continue;
        }
        let mut point = FrfPoint::from_complex(num.lines_hz[k], h);
        if pairs.len() >= 2 {
            let cross: Complex<f64> = pairs.iter().map(|(y, x)| y * x.conj()).sum();
            let xx: f64 = pairs.iter().map(|(_, x)| x.norm_sqr()).sum();
            let yy: f64 = pairs.iter().map(|(y, _)| y.norm_sqr()).sum();
            let coherence = cross.norm_sqr() / (xx * yy);
            point.coherence = coherence.is_finite().then_some(coherence.min(1.0));
            let db: Vec<f64> = pairs
                .iter()
                .map(|(y, x)| 20.0 * (y / x).norm().log10())
                .collect();
            let mean = db.iter().sum::<f64>() / count;
            let var = db.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (count - 1.0);
            let std = (var / count).sqrt();
            point.std_mag_db = std.is_finite().then_some(std);
        }
        out.push(point);
    }
    unwrap_phases(&mut out);
    out
}

/// The response `H = num / den` at each line: the mean over periods of
/// the per-period ratios, the standard deviation of their magnitude (of
/// the mean, dB) and the coherence `|sum Y X*|^2 / (sum |X|^2 sum |Y|^2)`
/// over periods. Lines are paired by index and take `num`'s frequencies;
/// lines where `den` is zero are left out.
#[must_use]
pub fn ratio(num: &LineSpectra, den: &LineSpectra) -> Vec<FrfPoint> {
    line_ratio(num, den, 1.0)
}

/// The response `H = (num / ref) / (den / ref)` at each line, through the
/// reference `ref` both respond to: each of `num` and `den` is averaged
/// over periods as its ratio to the reference, and `H` is the ratio of the
/// two means. In closed loop with `ref` the excitation, `num` the plant's
/// output and `den` its input, this is the plant, and what is not periodic
/// with the excitation (a disturbance, noise that feeds back into the
/// input) averages out instead of biasing it toward the disturbance's own
/// path as `ratio(num, den)` does.
///
/// The coherence is the product of `num`'s and `den`'s with the reference
/// over periods (`|sum Y R*|^2 / (sum |R|^2 sum |Y|^2)`); the standard
/// deviation of the magnitude is `sqrt((1 - g^2) / (2 P g^2))` dB over the
/// `P` periods for each of the two coherences `g`, added under the root,
/// as [`welch_ratio`] gives it. Lines are paired by index and take `num`'s
/// frequencies; lines where the reference or `den` has no response are
/// left out.
#[must_use]
pub fn ratio_through(
    reference: &LineSpectra,
    num: &LineSpectra,
    den: &LineSpectra,
) -> Vec<FrfPoint> {
    let periods = reference
        .periods
        .len()
        .min(num.periods.len())
        .min(den.periods.len());
    let lines = reference
        .lines_hz
        .len()
        .min(num.lines_hz.len())
        .min(den.lines_hz.len());
    let mut out = Vec::with_capacity(lines);
    for k in 0..lines {
        let triples: Vec<[Complex<f64>; 3]> = (0..periods)
            .filter_map(|p| {
                Some([
                    *reference.periods[p].get(k)?,
                    *num.periods[p].get(k)?,
                    *den.periods[p].get(k)?,
                ])
            })
            .filter(|t| t.iter().all(|x| x.is_finite()) && t[0].norm_sqr() > 0.0)
            .collect();
        if triples.is_empty() {
            continue;
        }
        let count = triples.len() as f64;
        let mean = |j: usize| triples.iter().map(|t| t[j] / t[0]).sum::<Complex<f64>>() / count;
        let h = mean(1) / mean(2);
        if !h.is_finite() || h.norm_sqr() == 0.0 {
            continue;
        }
        let mut point = FrfPoint::from_complex(num.lines_hz[k], h);
        if triples.len() >= 2 {
            let rr: f64 = triples.iter().map(|t| t[0].norm_sqr()).sum();
            let coherence = |j: usize| {
                let cross: Complex<f64> = triples.iter().map(|t| t[j] * t[0].conj()).sum();
                let yy: f64 = triples.iter().map(|t| t[j].norm_sqr()).sum();
                (cross.norm_sqr() / (rr * yy)).min(1.0)
            };
            let (gn, gd) = (coherence(1), coherence(2));
            if gn.is_finite() && gd.is_finite() {
                point.coherence = Some(gn * gd);
                let var = |g2: f64| (1.0 - g2) / (2.0 * count * g2);
                let rel = (var(gn) + var(gd)).sqrt();
                point.std_mag_db = rel.is_finite().then_some(20.0 / 10f64.ln() * rel);
            }
        }
        out.push(point);
    }
    unwrap_phases(&mut out);
    out
}

/// The loop `L = T / (1 - T)` from a measured complementary sensitivity
/// `T` (reference to output in unity negative feedback). Coherence is kept;
/// the magnitude's standard deviation is scaled by `1 / |1 - T|` (to first
/// order in the magnitude).
#[must_use]
pub fn loop_from_closed(t: &[FrfPoint]) -> Vec<FrfPoint> {
    let mut out: Vec<FrfPoint> = t
        .iter()
        .filter_map(|p| {
            let h = p.value();
            let s = Complex::new(1.0, 0.0) - h;
            let l = h / s;
            if !l.is_finite() || l.norm_sqr() == 0.0 {
                return None;
            }
            let mut q = FrfPoint::from_complex(p.freq_hz, l);
            // arg L = arg T - arg (1 - T), near T's own (unwrapped) phase.
            q.phase_deg = unwrap_near(q.phase_deg, p.phase_deg - s.arg().to_degrees());
            q.coherence = p.coherence;
            q.std_mag_db = p.std_mag_db.map(|d| d / s.norm());
            Some(q)
        })
        .collect();
    unwrap_phases(&mut out);
    out
}

/// The loop `L = -C / U` per line, averaged over periods, from the
/// controller's output `c` and the plant input `u = c + d` with `d`
/// injected between them. Coherence is that of `c` with `u`.
#[must_use]
pub fn loop_from_input(c: &LineSpectra, u: &LineSpectra) -> Vec<FrfPoint> {
    line_ratio(c, u, -1.0)
}

/// `H1 = S_ry / S_rr`: the response from `reference` to `output` by
/// Welch's method (see [`welch_ratio`]).
#[must_use]
pub fn welch(
    reference: &[(f64, f64)],
    output: &[(f64, f64)],
    t0_s: f64,
    t1_s: f64,
    band_hz: [f64; 2],
    points: usize,
) -> Vec<FrfPoint> {
    welch_ratio(reference, output, reference, t0_s, t1_s, band_hz, points)
}

/// `S_rn / S_rd` by Welch's method from `t0_s` to `t1_s`: the response
/// from `den` to `num` through the reference `r` they both respond to. In
/// closed loop with `r` the injection `d`, `y` the output and `u` the plant
/// input, `welch_ratio(d, y, u)` is the plant `G = S_dy / S_du`, unbiased by
/// the noise that feeds back into `u`.
///
/// The series are resampled at the finest of their median spacings (a
/// slower series is interpolated, a faster one not decimated without a
/// filter) or `1 / (8 hi)` if that is finer, each bridging gaps of up to
/// [`MAX_GAP_STEPS`] of its own median spacing, and cut into Hann-windowed
/// segments overlapping by half (a power of two long, with at least
/// [`MIN_BINS_TO_LOW_END`] bins up to `lo`), each segment's mean removed.
/// Each bin in the band goes to the nearest (in log) of `points`
/// log-spaced frequencies, whose spectra are summed; a point's frequency
/// is the geometric mean of its bins. Bins where the reference has no
/// energy are dropped, and so are points without bins. Coherence is the
/// product of `num`'s and `den`'s with the reference (`num`'s alone when
/// `den` is the reference); the standard deviation of the magnitude is
/// `sqrt((1 - g^2) / (2 n g^2))` (in dB) over the `n` bins and segments
/// averaged for `num`'s coherence `g`, with the same term for `den`'s
/// coherence `g_d` added under the root (0 when `den` is the reference).
/// Neighbouring bins and overlapping segments are not independent, so it
/// is a lower bound. Empty when the series do not cover `t0_s..t1_s`, the
/// span is shorter than one segment, or the arguments are unusable.
#[must_use]
pub fn welch_ratio(
    reference: &[(f64, f64)],
    num: &[(f64, f64)],
    den: &[(f64, f64)],
    t0_s: f64,
    t1_s: f64,
    band_hz: [f64; 2],
    points: usize,
) -> Vec<FrfPoint> {
    let [lo, hi] = band_hz;
    if !(t0_s.is_finite() && t1_s.is_finite() && t1_s > t0_s)
        || !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi > lo)
        || points == 0
    {
        return Vec::new();
    }
    let (Some(sr), Some(sn), Some(sd)) = (
        median_spacing(reference),
        median_spacing(num),
        median_spacing(den),
    ) else {
        return Vec::new();
    };
    let span = t1_s - t0_s;
    let dt = sr
        .min(sn)
        .min(sd)
        .min(1.0 / (8.0 * hi))
        .max(span / MAX_GRID_POINTS as f64);
    let n = (span / dt).floor() as usize + 1;
    // Each series bridges gaps of a few of its own samples.
    let on_grid =
        |s: &[(f64, f64)], own: f64| resample_within(s, t0_s, dt, n, MAX_GAP_STEPS * own.max(dt));
    let (Some(r), Some(y), Some(u)) = (on_grid(reference, sr), on_grid(num, sn), on_grid(den, sd))
    else {
        return Vec::new();
    };
    let len = ((MIN_BINS_TO_LOW_END / (lo * dt)).ceil() as usize).next_power_of_two();
    if len < 4 || len > n {
        return Vec::new();
    }
    let spectra = fft::CrossSpectra::welch(&r, &y, &u, len);
    let df = 1.0 / (len as f64 * dt);
    let targets = crate::analysis::log_space(lo, hi, points);
    let log_targets: Vec<f64> = targets.iter().map(|f| f.ln()).collect();
    let first = (lo / df).ceil() as usize;
    let last = ((hi / df).floor() as usize).min(len / 2);
    let floor = 1e-12 * (first..=last).map(|i| spectra.rr[i]).fold(0.0, f64::max);
    let mut groups: Vec<Vec<usize>> = vec![Vec::new(); targets.len()];
    for i in first.max(1)..=last {
        if spectra.rr[i] <= floor || spectra.rd[i].norm_sqr() == 0.0 {
            continue;
        }
        let lf = (i as f64 * df).ln();
        let nearest = log_targets
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1 - lf).abs().total_cmp(&(b.1 - lf).abs()))
            .map(|(j, _)| j);
        if let Some(j) = nearest {
            groups[j].push(i);
        }
    }
    let mut out: Vec<FrfPoint> = groups
        .iter()
        .filter(|g| !g.is_empty())
        .filter_map(|g| {
            let rn: Complex<f64> = g.iter().map(|&i| spectra.rn[i]).sum();
            let rd: Complex<f64> = g.iter().map(|&i| spectra.rd[i]).sum();
            let rr: f64 = g.iter().map(|&i| spectra.rr[i]).sum();
            let nn: f64 = g.iter().map(|&i| spectra.nn[i]).sum();
            let dd: f64 = g.iter().map(|&i| spectra.dd[i]).sum();
            let h = rn / rd;
            if !h.is_finite() || h.norm_sqr() == 0.0 {
                return None;
            }
            let log_f = g.iter().map(|&i| (i as f64 * df).ln()).sum::<f64>() / g.len() as f64;
            let mut p = FrfPoint::from_complex(log_f.exp(), h);
            let averages = (g.len() * spectra.segments) as f64;
            if averages >= 2.0 {
                let coh = (rn.norm_sqr() / (rr * nn)).min(1.0);
                let coh_den = (rd.norm_sqr() / (rr * dd)).min(1.0);
                if coh.is_finite() && coh_den.is_finite() {
                    p.coherence = Some(coh * coh_den);
                    let var = |g2: f64| (1.0 - g2) / (2.0 * averages * g2);
                    let rel = (var(coh) + var(coh_den)).sqrt();
                    p.std_mag_db = rel.is_finite().then_some(20.0 / 10f64.ln() * rel);
                }
            }
            Some(p)
        })
        .collect();
    unwrap_phases(&mut out);
    out
}

/// Margins read off a measured loop `L`, defined as the model's with a
/// delay ([`crate::analysis::DelayedStability`]): phase margins are
/// `180 + phase` with the phase unwrapped (any value, lower is worse), and
/// the headline gain margin is read where the verdict says it matters.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
pub struct MeasuredMargins {
    /// Every frequency where `|L|` crosses 1 between two points, Hz,
    /// ascending.
    pub gain_crossovers_hz: Vec<f64>,
    /// The phase margin at each gain crossover, deg: `180 + phase`, the
    /// phase unwrapped along the points from the lowest one, so it may be
    /// below -180 (as [`crate::analysis::PhaseMarginPoint`] defines it).
    pub phase_margins_deg: Vec<f64>,
    /// The worst (lowest) of `phase_margins_deg`, deg.
    pub phase_margin_deg: Option<f64>,
    /// The gain crossover of `phase_margin_deg`, Hz.
    pub crossover_hz: Option<f64>,
    /// Gain margin, dB: `-20 log10 |L|` where the phase crosses -180 deg
    /// (or -540, ..., or +180, ...): at the lowest-frequency crossing, or
    /// for a loop the verdict calls unstable at the lowest-frequency one
    /// where `|L| > 1` (none if there is none).
    pub gain_margin_db: Option<f64>,
    /// Frequency of that phase crossing, Hz.
    pub phase_crossover_hz: Option<f64>,
    /// Whether the closed loop is stable, by the Nyquist criterion on the
    /// points (see [`margins`]); none where they cannot tell: no gain
    /// crossover between them, `|L| < 1` at the lowest point or `|L| > 1`
    /// at the highest.
    #[serde(default)]
    pub stable: Option<bool>,
    /// Closed-loop poles in the right half-plane by the same count.
    #[serde(default)]
    pub unstable_poles: Option<usize>,
}

/// Which band between the levels `180 + 360 k` deg a phase (deg) is in.
fn band(phase_deg: f64) -> i64 {
    ((phase_deg - 180.0) / 360.0).floor() as i64
}

/// Closed-loop poles in the right half-plane from the phases (deg) at the
/// gain crossovers of a loop with `|L| > 1` below the first and `|L| < 1`
/// above the last: the count of [`crate::analysis::delayed_stability`],
/// for a loop with no open-loop poles in the right half-plane and a
/// positive gain (or integrators) at 0 Hz. `None` if it comes out
/// negative (points no such loop has).
fn nyquist_count(crossing_phases_deg: &[f64]) -> Option<usize> {
    let (&first, rest) = crossing_phases_deg.split_first()?;
    // From 0 Hz (through the indentation, its mirror) to the first crossover.
    let mut n = band(-first) - band(first);
    for pair in rest.chunks_exact(2) {
        n += 2 * (band(pair[0]) - band(pair[1]));
    }
    usize::try_from(n).ok()
}

/// The margins of a measured loop: the crossings of `|L| = 1` and of
/// -180 deg (mod 360) between neighbouring points, with `log |L|` and the
/// phase interpolated linearly in `log f`. Points with a known coherence
/// below [`MIN_COHERENCE`], and non-finite ones, are skipped.
///
/// The phases are taken as the points carry them: unwrapped along the
/// points by their maker (as [`ratio`], [`welch_ratio`] and the loops
/// built from them give them), the lowest on the branch that is continuous
/// from 0 Hz ([`unwrap_on_branch`] puts them there). The verdict counts
/// the net crossings of -180 deg (mod 360) where `|L| > 1` as
/// [`crate::analysis::delayed_stability`] does, assuming what points
/// cannot show: no unstable open-loop poles, `|L| > 1` below the lowest
/// point and `|L| < 1` above the highest (so it is given only when the
/// points start above 1 and end below it).
#[must_use]
pub fn margins(points: &[FrfPoint]) -> MeasuredMargins {
    let mut kept: Vec<FrfPoint> = points.iter().filter(|p| readable(p)).copied().collect();
    kept.sort_by(|a, b| a.freq_hz.total_cmp(&b.freq_hz));
    let mut out = MeasuredMargins::default();
    let mut crossing_phases = Vec::new();
    // (gain margin dB, frequency Hz) at each phase crossing, ascending.
    let mut gains: Vec<(f64, f64)> = Vec::new();
    for w in kept.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        let (la, lb) = (a.freq_hz.ln(), b.freq_hz.ln());
        let at = |s: f64| ((la + s * (lb - la)).exp(), s);
        if (a.mag_db >= 0.0) != (b.mag_db >= 0.0) {
            let (f, s) = at(a.mag_db / (a.mag_db - b.mag_db));
            let phase = a.phase_deg + s * (b.phase_deg - a.phase_deg);
            out.gain_crossovers_hz.push(f);
            out.phase_margins_deg.push(180.0 + phase);
            crossing_phases.push(phase);
        }
        // Turns above -180 deg: a crossing wherever its floor changes.
        let (qa, qb) = (
            ((a.phase_deg + 180.0) / 360.0).floor(),
            ((b.phase_deg + 180.0) / 360.0).floor(),
        );
        let (from, to) = if qb > qa {
            (qa + 1.0, qb)
        } else {
            (qb + 1.0, qa)
        };
        let mut turn = from;
        while turn <= to {
            let target = 360.0 * turn - 180.0;
            let (f, s) = at((target - a.phase_deg) / (b.phase_deg - a.phase_deg));
            let gm = -(a.mag_db + s * (b.mag_db - a.mag_db));
            if gm.is_finite() {
                gains.push((gm, f));
            }
            turn += 1.0;
        }
    }
    gains.sort_by(|a, b| a.1.total_cmp(&b.1));
    let (first, last) = (kept.first(), kept.last());
    if let (Some(first), Some(last)) = (first, last)
        && !out.gain_crossovers_hz.is_empty()
        && first.mag_db > 0.0
        && last.mag_db < 0.0
    {
        out.unstable_poles = nyquist_count(&crossing_phases);
        out.stable = out.unstable_poles.map(|n| n == 0);
    }
    if let Some((i, &pm)) = out
        .phase_margins_deg
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
    {
        out.phase_margin_deg = Some(pm);
        out.crossover_hz = Some(out.gain_crossovers_hz[i]);
    }
    // An unstable loop has no room to grow its gain: its margin is where
    // it is already negative.
    let headline = if out.stable == Some(false) {
        gains.iter().find(|(gm, _)| *gm < 0.0)
    } else {
        gains.first()
    };
    if let Some(&(gm, f)) = headline {
        out.gain_margin_db = Some(gm);
        out.phase_crossover_hz = Some(f);
    }
    out
}
