//! Excitation signals for measuring the loop: a periodic multisine on
//! chosen lines, a logarithmic chirp, a maximum-length PRBS and a square
//! wave, each a pure function of the time since its start.
//!
//! The multisine is what [`crate::frf::line_spectra`] expects: whole
//! periods of `1 / band_hz[0]` on odd harmonics, about ten lines a decade,
//! Schroeder phases refined for a low crest factor (about 1.95 on 21
//! lines). The broadband signals go with [`crate::frf::welch`].

use std::f64::consts::PI;
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::params::InvalidValue;

#[cfg(test)]
mod tests;

/// The shape of an excitation.
#[derive(
    Serialize, Deserialize, schemars::JsonSchema, Clone, Copy, PartialEq, Eq, Debug, Default,
)]
#[serde(rename_all = "lowercase")]
pub enum Signal {
    /// A periodic sum of sines on odd harmonics of the band's low end.
    #[default]
    Multisine,
    /// A logarithmic sweep across the band.
    Chirp,
    /// A maximum-length pseudo-random binary sequence of levels `±A`.
    Prbs,
    /// A square wave `±A` of period `1 / band_hz[0]`.
    Steps,
}

impl Signal {
    /// Every signal, for help texts.
    pub const ALL: [Signal; 4] = [
        Signal::Multisine,
        Signal::Chirp,
        Signal::Prbs,
        Signal::Steps,
    ];

    /// The lowercase name used in files and on the command line.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Signal::Multisine => "multisine",
            Signal::Chirp => "chirp",
            Signal::Prbs => "prbs",
            Signal::Steps => "steps",
        }
    }
}

impl fmt::Display for Signal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A signal name that is none of [`Signal::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown signal `{0}` (expected multisine, chirp, prbs or steps)")]
pub struct UnknownSignal(pub String);

impl FromStr for Signal {
    type Err = UnknownSignal;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Signal::ALL
            .into_iter()
            .find(|x| x.name() == s)
            .ok_or_else(|| UnknownSignal(s.to_owned()))
    }
}

/// Highest band frequency accepted, Hz.
pub const MAX_BAND_HZ: f64 = 500.0;
/// Widest band accepted, as `hi / lo`: three decades (a multisine's period
/// is `1 / lo`, and its lines are odd harmonics up to `hi`).
pub const MAX_BAND_RATIO: f64 = 1000.0;
/// Longest excitation accepted, s.
pub const MAX_DURATION_S: f64 = 3600.0;
/// Most multisine periods accepted.
pub const MAX_PERIODS: u32 = 1000;
/// Length of a chirp when the spec gives none, s.
pub const DEFAULT_DURATION_S: f64 = 20.0;
/// Length of the cosine tapers at both ends of a chirp, s (at most a
/// quarter of the chirp).
pub const CHIRP_TAPER_S: f64 = 0.1;
/// Multisine lines per decade of the band (about; the odd harmonics are
/// sparser than this in the first decade).
pub const LINES_PER_DECADE: f64 = 10.0;
/// PRBS bit rate relative to the band's high end: the bit spectrum
/// `sinc^2` is down 3 dB at about `1.1 hi` and has its first null at
/// `2.5 hi`.
pub const PRBS_BIT_RATE_PER_HZ: f64 = 2.5;
/// Bits of the PRBS shift register (a sequence of 2047 bits).
const PRBS_BITS: u32 = 11;

/// What to play into the loop. Every field has a default, so `{}` is a
/// valid spec: a 0.5-20 Hz multisine of 1 cm, six measured periods.
#[derive(Serialize, Deserialize, schemars::JsonSchema, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ExciteSpec {
    /// The shape of the signal. Default `multisine`.
    pub signal: Signal,
    /// Band `[lo, hi]`, Hz, `0 < lo < hi <= 500`, `hi / lo <= 1000`. For
    /// the multisine `lo` is also the frequency resolution (period `1/lo`).
    /// Default `[0.5, 20.0]`.
    pub band_hz: [f64; 2],
    /// Peak amplitude, cm (the multisine is scaled so its peak is this).
    /// Default 1.0.
    pub amplitude_cm: f64,
    /// Multisine: whole periods measured, 1 to 1000; one more is played
    /// first to settle. Default 6.
    pub periods: u32,
    /// Length of a chirp, PRBS or step signal, s, at most 3600; `None` is
    /// 20 s. Ignored by the multisine.
    pub duration_s: Option<f64>,
    /// Seed of the PRBS shift register. Default 1.
    pub seed: u64,
}

impl Default for ExciteSpec {
    fn default() -> Self {
        Self {
            signal: Signal::Multisine,
            band_hz: [0.5, 20.0],
            amplitude_cm: 1.0,
            periods: 6,
            duration_s: None,
            seed: 1,
        }
    }
}

fn invalid(key: &str, value: f64, reason: &'static str) -> InvalidValue {
    InvalidValue {
        key: key.to_owned(),
        value,
        reason,
    }
}

impl ExciteSpec {
    /// Checks every field against its range (see the field docs).
    ///
    /// # Errors
    /// The first field out of range, with its key, value and the reason.
    pub fn check(&self) -> Result<(), InvalidValue> {
        let [lo, hi] = self.band_hz;
        if !lo.is_finite() || lo <= 0.0 {
            return Err(invalid("band_hz", lo, "the low end must be positive"));
        }
        if !hi.is_finite() || hi <= lo {
            return Err(invalid(
                "band_hz",
                hi,
                "the high end must be above the low end",
            ));
        }
        if hi > MAX_BAND_HZ {
            return Err(invalid(
                "band_hz",
                hi,
                "the high end must be at most 500 Hz",
            ));
        }
        if hi / lo > MAX_BAND_RATIO {
            return Err(invalid(
                "band_hz",
                hi / lo,
                "the band must span at most three decades (hi/lo <= 1000)",
            ));
        }
        if !self.amplitude_cm.is_finite() || self.amplitude_cm <= 0.0 {
            return Err(invalid(
                "amplitude_cm",
                self.amplitude_cm,
                "must be a finite positive number",
            ));
        }
        if self.periods == 0 || self.periods > MAX_PERIODS {
            return Err(invalid(
                "periods",
                f64::from(self.periods),
                "must be from 1 to 1000",
            ));
        }
        if let Some(d) = self.duration_s
            && (!d.is_finite() || d <= 0.0 || d > MAX_DURATION_S)
        {
            return Err(invalid(
                "duration_s",
                d,
                "must be positive and at most 3600 s",
            ));
        }
        if self.signal == Signal::Multisine {
            let total = f64::from(self.periods + 1) / lo;
            if total > MAX_DURATION_S {
                return Err(invalid(
                    "periods",
                    f64::from(self.periods),
                    "the multisine (periods + 1 settling period, of 1/band_hz[0] each) must last at most 3600 s",
                ));
            }
        }
        Ok(())
    }
}

/// A multisine: equal cosines on `k f0`, one period `1 / f0`.
#[derive(Debug, Clone, PartialEq)]
struct Multisine {
    f0_hz: f64,
    harmonics: Vec<u32>,
    lines_hz: Vec<f64>,
    phases_rad: Vec<f64>,
    /// Amplitude of each line, cm.
    line_amplitude_cm: f64,
}

impl Multisine {
    /// Lines `k f0` for `harmonics`, with `phases_rad`, scaled so the peak
    /// over one period is `peak_cm`.
    fn new(f0_hz: f64, harmonics: Vec<u32>, phases_rad: Vec<f64>, peak_cm: f64) -> Self {
        let lines_hz = harmonics.iter().map(|&k| f64::from(k) * f0_hz).collect();
        let mut m = Self {
            f0_hz,
            harmonics,
            lines_hz,
            phases_rad,
            line_amplitude_cm: 1.0,
        };
        let peak = m.peak_of_unit();
        m.line_amplitude_cm = if peak > 0.0 { peak_cm / peak } else { 0.0 };
        m
    }

    /// The sum of unit cosines at phase `theta = 2 pi f0 t`.
    fn unit(&self, theta: f64) -> f64 {
        self.harmonics
            .iter()
            .zip(&self.phases_rad)
            .map(|(&k, &p)| (f64::from(k) * theta + p).cos())
            .sum()
    }

    /// `max |unit|` over a period: a grid of 32 points per period of the
    /// highest line, the best few local maxima refined by golden section.
    fn peak_of_unit(&self) -> f64 {
        let k_max = self.harmonics.last().copied().unwrap_or(1);
        let n = (32 * k_max as usize).max(256);
        let step = 2.0 * PI / n as f64;
        let values: Vec<f64> = (0..n).map(|i| self.unit(i as f64 * step).abs()).collect();
        let mut peaks: Vec<usize> = (0..n)
            .filter(|&i| {
                let (a, b) = (values[(i + n - 1) % n], values[(i + 1) % n]);
                values[i] >= a && values[i] >= b
            })
            .collect();
        peaks.sort_by(|&a, &b| values[b].total_cmp(&values[a]));
        peaks
            .iter()
            .take(8)
            .map(|&i| {
                let c = i as f64 * step;
                let at = crate::analysis::golden_max(
                    |t| self.unit(t).abs(),
                    c - step,
                    c + step,
                    1e-9 * step,
                );
                self.unit(at).abs().max(values[i])
            })
            .fold(0.0, f64::max)
    }

    fn value(&self, t_s: f64) -> f64 {
        let theta = 2.0 * PI * self.f0_hz * t_s.rem_euclid(1.0 / self.f0_hz);
        self.line_amplitude_cm * self.unit(theta)
    }

    fn crest_factor(&self) -> f64 {
        let rms = self.line_amplitude_cm * (self.harmonics.len() as f64 / 2.0).sqrt();
        let peak = self.line_amplitude_cm * self.peak_of_unit();
        peak / rms
    }
}

/// The odd harmonics of `f0` in `[lo, hi]`, thinned to about
/// [`LINES_PER_DECADE`] log-spaced ones (the first and last always kept).
fn odd_harmonics(lo_hz: f64, hi_hz: f64) -> Vec<u32> {
    // The band is at most three decades, so k fits easily.
    let top = (hi_hz / lo_hz * (1.0 + 1e-12)).floor() as u32;
    let k_max = if top.is_multiple_of(2) { top - 1 } else { top };
    if k_max <= 1 {
        return vec![1];
    }
    let decades = f64::from(k_max).log10();
    let targets = (LINES_PER_DECADE * decades).round().max(1.0) as u32 + 1;
    let mut ks: Vec<u32> = (0..targets)
        .map(|i| {
            let x = f64::from(k_max).powf(f64::from(i) / f64::from(targets - 1));
            let k = 2.0 * ((x - 1.0) / 2.0).round() + 1.0;
            (k as u32).clamp(1, k_max)
        })
        .collect();
    ks.dedup();
    ks
}

/// Schroeder's phases `-pi m (m - 1) / M`, `m = 1..M`.
fn schroeder_phases(m: usize) -> Vec<f64> {
    (1..=m)
        .map(|i| -PI * (i * (i - 1)) as f64 / m as f64)
        .collect()
}

/// The exponents `p` of the norms [`lower_crest`] minimises in turn, and
/// the steps it takes on each.
const CREST_NORMS: [i32; 6] = [4, 8, 16, 32, 64, 128];
const CREST_STEPS: usize = 100;

/// Phases of equal lines on the harmonics `ks` with a lower crest factor
/// than `start`: gradient descent on `sum |x|^p` over a period for growing
/// `p` (Guillaume et al., 1991), keeping the best phases seen. Schroeder's
/// phases assume consecutive harmonics; on log-spaced odd lines (0.5 to
/// 200 Hz, 21 lines) they leave a crest factor of 3.5, which this brings
/// to about 1.95.
fn lower_crest(ks: &[u32], start: Vec<f64>) -> Vec<f64> {
    let k_max = ks.iter().copied().max().unwrap_or(1) as usize;
    let n = (8 * k_max).max(256);
    let table: Vec<(f64, f64)> = (0..n)
        .map(|i| (2.0 * PI * i as f64 / n as f64).sin_cos())
        .collect();
    let rms = (ks.len() as f64 / 2.0).sqrt();
    let mut phases = start;
    let mut best = (f64::INFINITY, phases.clone());
    let mut x = vec![0.0; n];
    let mut grad = vec![0.0; ks.len()];
    let mut active = Vec::with_capacity(n);
    for p in CREST_NORMS {
        let mut step = 0.05;
        for _ in 0..CREST_STEPS {
            // x_i = sum_m cos(k_m theta_i + phi_m), stepping each line's
            // angle through the table.
            x.fill(0.0);
            for (&k, &ph) in ks.iter().zip(&phases) {
                let (sp, cp) = ph.sin_cos();
                let k = k as usize % n;
                let mut at = 0;
                for xi in &mut x {
                    let (s, c) = table[at];
                    *xi += c * cp - s * sp;
                    at += k;
                    if at >= n {
                        at -= n;
                    }
                }
            }
            let peak = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if peak / rms < best.0 {
                best = (peak / rms, phases.clone());
            }
            // d/dphi_m of sum |x/peak|^p / p is -sum w_i sin(k_m theta_i +
            // phi_m), w_i = (x_i/peak)^(p-1): only samples near the peak count.
            active.clear();
            active.extend(
                x.iter()
                    .enumerate()
                    .map(|(i, &xi)| (i, (xi / peak).powi(p - 1)))
                    .filter(|(_, w)| w.abs() >= 1e-9),
            );
            for ((g, &k), &ph) in grad.iter_mut().zip(ks).zip(&phases) {
                let (sp, cp) = ph.sin_cos();
                let k = k as usize;
                *g = -active
                    .iter()
                    .map(|&(i, w)| {
                        let (s, c) = table[(k * i) % n];
                        w * (s * cp + c * sp)
                    })
                    .sum::<f64>();
            }
            let scale = grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
            if scale == 0.0 {
                break;
            }
            for (ph, g) in phases.iter_mut().zip(&grad) {
                *ph -= step * g / scale;
            }
            step *= 0.99;
        }
    }
    best.1
}

#[derive(Debug, Clone, PartialEq)]
enum Kind {
    Multisine(Multisine),
    Chirp,
    Prbs { bits: Vec<bool>, bit_s: f64 },
    Steps,
}

/// An excitation built from a checked [`ExciteSpec`]: its value at any
/// time since its start.
#[derive(Debug, Clone, PartialEq)]
pub struct Excitation {
    spec: ExciteSpec,
    duration_s: f64,
    kind: Kind,
}

/// The 2047-bit maximum-length sequence of `x^11 + x^9 + 1`, started from
/// a non-zero state derived from `seed`.
fn prbs_bits(seed: u64) -> Vec<bool> {
    let len = (1u32 << PRBS_BITS) - 1;
    let mut state = u32::try_from(seed % u64::from(len)).unwrap_or(0) + 1;
    (0..len)
        .map(|_| {
            let bit = ((state >> 10) ^ (state >> 8)) & 1;
            state = ((state << 1) | bit) & len;
            bit == 1
        })
        .collect()
}

impl Excitation {
    /// Checks `spec` and builds the signal.
    ///
    /// # Errors
    /// The first field of `spec` out of range ([`ExciteSpec::check`]).
    pub fn new(spec: &ExciteSpec) -> Result<Self, InvalidValue> {
        spec.check()?;
        let [lo, hi] = spec.band_hz;
        let a = spec.amplitude_cm;
        let length = spec.duration_s.unwrap_or(DEFAULT_DURATION_S);
        let (kind, duration_s) = match spec.signal {
            Signal::Multisine => {
                let ks = odd_harmonics(lo, hi);
                let phases = lower_crest(&ks, schroeder_phases(ks.len()));
                let m = Multisine::new(lo, ks, phases, a);
                (Kind::Multisine(m), f64::from(spec.periods + 1) / lo)
            }
            Signal::Chirp => (Kind::Chirp, length),
            Signal::Prbs => (
                Kind::Prbs {
                    bits: prbs_bits(spec.seed),
                    bit_s: 1.0 / (PRBS_BIT_RATE_PER_HZ * hi),
                },
                length,
            ),
            Signal::Steps => (Kind::Steps, length),
        };
        Ok(Self {
            spec: spec.clone(),
            duration_s,
            kind,
        })
    }

    /// The signal `t_s` after its start, cm; 0 before the start and from
    /// the end on.
    #[must_use]
    pub fn value(&self, t_s: f64) -> f64 {
        if !(0.0..self.duration_s).contains(&t_s) {
            return 0.0;
        }
        let [lo, hi] = self.spec.band_hz;
        let a = self.spec.amplitude_cm;
        match &self.kind {
            Kind::Multisine(m) => m.value(t_s),
            Kind::Chirp => {
                let d = self.duration_s;
                let rate = (hi / lo).ln() / d;
                let phase = 2.0 * PI * lo * ((rate * t_s).exp() - 1.0) / rate;
                let taper_s = CHIRP_TAPER_S.min(d / 4.0);
                let edge = t_s.min(d - t_s);
                let w = if edge < taper_s {
                    0.5 * (1.0 - (PI * edge / taper_s).cos())
                } else {
                    1.0
                };
                a * w * phase.sin()
            }
            Kind::Prbs { bits, bit_s } => {
                let i = (t_s / bit_s).floor() as usize % bits.len();
                if bits[i] { a } else { -a }
            }
            Kind::Steps => {
                if (t_s * lo).fract() < 0.5 {
                    a
                } else {
                    -a
                }
            }
        }
    }

    /// How long the signal lasts, s (the multisine's settling period
    /// included).
    #[must_use]
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// The multisine's period, s; `None` for the other signals.
    #[must_use]
    pub fn period_s(&self) -> Option<f64> {
        match &self.kind {
            Kind::Multisine(m) => Some(1.0 / m.f0_hz),
            _ => None,
        }
    }

    /// Time from the start to the measured part, s: one period for the
    /// multisine, 0 for the others.
    #[must_use]
    pub fn settle_s(&self) -> f64 {
        self.period_s().unwrap_or(0.0)
    }

    /// The multisine's lines, Hz, ascending; empty for the other signals.
    #[must_use]
    pub fn lines_hz(&self) -> &[f64] {
        match &self.kind {
            Kind::Multisine(m) => &m.lines_hz,
            _ => &[],
        }
    }

    /// The multisine's peak over rms (`sqrt 2` for a single sine); `None`
    /// for the other signals.
    #[must_use]
    pub fn crest_factor(&self) -> Option<f64> {
        match &self.kind {
            Kind::Multisine(m) => Some(m.crest_factor()),
            _ => None,
        }
    }

    /// The spec it was built from.
    #[must_use]
    pub fn spec(&self) -> &ExciteSpec {
        &self.spec
    }
}
