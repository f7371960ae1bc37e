//! The power spectral density of a long signal taken in one sample at a
//! time, by Welch's method in bounded memory: Hann-windowed segments of a
//! fixed length overlapping by half, each one's mean removed, their
//! periodograms averaged. A gap in the samples (a pause, lost messages)
//! starts a new run: no segment spans it.

use std::f64::consts::PI;

use nalgebra::Complex;
use serde::Serialize;

use super::fft::fft;

/// A spectral density being accumulated.
#[derive(Debug, Clone)]
pub struct Psd {
    len: usize,
    dt_s: f64,
    window: Vec<f64>,
    /// The current run's last samples (at most `len`).
    buf: std::collections::VecDeque<f64>,
    /// Samples taken since the last segment was cut.
    fresh: usize,
    last_t: Option<f64>,
    sum: Vec<f64>,
    segments: usize,
}

/// The density of a signal: one-sided, in its unit squared per Hz.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Spectrum {
    /// The bins' frequencies, Hz (from 0 to Nyquist).
    pub freq_hz: Vec<f64>,
    /// The density at each, unit^2 / Hz.
    pub density: Vec<f64>,
    /// Segments averaged.
    pub segments: usize,
    /// Samples per segment.
    pub segment_len: usize,
}

impl Spectrum {
    /// The frequency of the largest density above `min_hz`, Hz.
    #[must_use]
    pub fn peak_hz(&self, min_hz: f64) -> Option<f64> {
        self.freq_hz
            .iter()
            .zip(&self.density)
            .filter(|(f, d)| **f >= min_hz && d.is_finite())
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(f, _)| *f)
    }
}

impl Psd {
    /// Segments of `len` samples (rounded up to a power of two, at least
    /// 16) of a signal sampled every `dt_s`.
    #[must_use]
    pub fn new(len: usize, dt_s: f64) -> Self {
        let len = len.max(16).next_power_of_two();
        let window = (0..len)
            .map(|i| 0.5 * (1.0 - (2.0 * PI * i as f64 / len as f64).cos()))
            .collect();
        Self {
            len,
            dt_s,
            window,
            buf: std::collections::VecDeque::with_capacity(len),
            fresh: 0,
            last_t: None,
            sum: vec![0.0; len / 2 + 1],
            segments: 0,
        }
    }

    /// Takes the sample `x` at time `t_s`. A sample more than 1.5 sample
    /// periods after the last (or not after it), or not finite, ends the
    /// run.
    pub fn push(&mut self, t_s: f64, x: f64) {
        let joined = self.last_t.is_some_and(|last| {
            let dt = t_s - last;
            dt > 0.5 * self.dt_s && dt < 1.5 * self.dt_s
        });
        if !(t_s.is_finite() && x.is_finite()) {
            self.break_run();
            return;
        }
        if !joined {
            self.break_run();
        }
        self.last_t = Some(t_s);
        if self.buf.len() == self.len {
            self.buf.pop_front();
        }
        self.buf.push_back(x);
        self.fresh += 1;
        if self.buf.len() == self.len && self.fresh >= self.len / 2 {
            self.segment();
            self.fresh = 0;
        }
    }

    fn break_run(&mut self) {
        self.buf.clear();
        self.fresh = 0;
        self.last_t = None;
    }

    fn segment(&mut self) {
        let mean = self.buf.iter().sum::<f64>() / self.len as f64;
        let mut v: Vec<Complex<f64>> = self
            .buf
            .iter()
            .zip(&self.window)
            .map(|(&s, &w)| Complex::new((s - mean) * w, 0.0))
            .collect();
        fft(&mut v);
        for (acc, x) in self.sum.iter_mut().zip(&v) {
            *acc += x.norm_sqr();
        }
        self.segments += 1;
    }

    /// The density averaged over the segments so far; `None` before the
    /// first whole segment.
    #[must_use]
    pub fn spectrum(&self) -> Option<Spectrum> {
        if self.segments == 0 {
            return None;
        }
        let fs = 1.0 / self.dt_s;
        let power: f64 = self.window.iter().map(|w| w * w).sum();
        let last = self.len / 2;
        let density = self
            .sum
            .iter()
            .enumerate()
            .map(|(k, s)| {
                let one_sided = if k == 0 || k == last { 1.0 } else { 2.0 };
                one_sided * s / (self.segments as f64 * fs * power)
            })
            .collect();
        Some(Spectrum {
            freq_hz: (0..=last)
                .map(|k| k as f64 * fs / self.len as f64)
                .collect(),
            density,
            segments: self.segments,
            segment_len: self.len,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sine_peaks_at_its_frequency_and_integrates_to_its_power() {
        let dt = 1e-3;
        let mut psd = Psd::new(1024, dt);
        for k in 0..20_000 {
            let t = k as f64 * dt;
            psd.push(t, 2.0 * (2.0 * PI * 37.0 * t).sin());
        }
        let s = psd.spectrum().expect("segments");
        let peak = s.peak_hz(1.0).expect("a peak");
        assert!((peak - 37.0).abs() <= 1.0, "peak at {peak} Hz");
        // Power of a sine of amplitude 2: 2; the Hann window spreads it
        // over a few bins, the sum keeps it.
        let df = s.freq_hz[1];
        let total: f64 = s.density.iter().sum::<f64>() * df;
        assert!((total - 2.0).abs() < 0.02, "power {total}");
        assert_eq!(s.segments, 20_000 / 512 - 1);
    }

    #[test]
    fn a_gap_starts_a_new_run_and_nothing_spans_it() {
        let dt = 0.01;
        let mut psd = Psd::new(16, dt);
        for k in 0..10 {
            psd.push(k as f64 * dt, 1.0);
        }
        // Ten samples, then a jump of a second: no segment yet.
        for k in 0..10 {
            psd.push(1.0 + k as f64 * dt, 1.0);
        }
        assert!(psd.spectrum().is_none());
        psd.push(f64::NAN, 1.0);
        for k in 0..16 {
            psd.push(5.0 + k as f64 * dt, k as f64);
        }
        assert_eq!(psd.spectrum().map(|s| s.segments), Some(1));
    }
}
