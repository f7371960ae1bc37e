//! A radix-2 FFT and the averaged cross-spectra of Welch's method.

use std::f64::consts::PI;

use nalgebra::Complex;

/// In-place forward DFT `X[k] = sum x[n] e^{-j 2 pi k n / N}` of a
/// power-of-two length (iterative Cooley-Tukey).
pub(super) fn fft(x: &mut [Complex<f64>]) {
    let n = x.len();
    debug_assert!(n.is_power_of_two());
    if n < 2 {
        return;
    }
    let bits = n.trailing_zeros();
    for i in 0..n {
        let j = i.reverse_bits() >> (usize::BITS - bits);
        if j > i {
            x.swap(i, j);
        }
    }
    let mut size = 2;
    while size <= n {
        let half = size / 2;
        let step = Complex::from_polar(1.0, -2.0 * PI / size as f64);
        for start in (0..n).step_by(size) {
            let mut w = Complex::new(1.0, 0.0);
            for k in 0..half {
                let (a, b) = (x[start + k], x[start + k + half] * w);
                x[start + k] = a + b;
                x[start + k + half] = a - b;
                // Recompute now and then so the rotation does not drift.
                w = if (k + 1) % 64 == 0 {
                    Complex::from_polar(1.0, -2.0 * PI * (k + 1) as f64 / size as f64)
                } else {
                    w * step
                };
            }
        }
        size *= 2;
    }
}

/// Spectra summed over Welch segments, bins `0..=len/2`.
pub(super) struct CrossSpectra {
    /// `sum R* N`.
    pub rn: Vec<Complex<f64>>,
    /// `sum R* D`.
    pub rd: Vec<Complex<f64>>,
    /// `sum |R|^2`.
    pub rr: Vec<f64>,
    /// `sum |N|^2`.
    pub nn: Vec<f64>,
    /// `sum |D|^2`.
    pub dd: Vec<f64>,
    /// How many segments were summed.
    pub segments: usize,
}

impl CrossSpectra {
    /// Hann-windowed segments of `len` (a power of two) overlapping by at
    /// least half and covering the series, each one's mean removed; none
    /// when the series are shorter than `len`.
    pub(super) fn welch(r: &[f64], num: &[f64], den: &[f64], len: usize) -> Self {
        let bins = len / 2 + 1;
        let window: Vec<f64> = (0..len)
            .map(|i| 0.5 * (1.0 - (2.0 * PI * i as f64 / len as f64).cos()))
            .collect();
        let mut out = Self {
            rn: vec![Complex::default(); bins],
            rd: vec![Complex::default(); bins],
            rr: vec![0.0; bins],
            nn: vec![0.0; bins],
            dd: vec![0.0; bins],
            segments: 0,
        };
        let spectrum = |x: &[f64]| {
            let mean = x.iter().sum::<f64>() / x.len() as f64;
            let mut v: Vec<Complex<f64>> = x
                .iter()
                .zip(&window)
                .map(|(&s, &w)| Complex::new((s - mean) * w, 0.0))
                .collect();
            fft(&mut v);
            v
        };
        // Segments overlapping by half or a little more, spread evenly from
        // the first sample to the last so that the whole record is used.
        let n = r.len().min(num.len()).min(den.len());
        if len == 0 || len > n {
            return out;
        }
        let count = (n - len).div_ceil(len / 2) + 1;
        for i in 0..count {
            let start = if count > 1 {
                i * (n - len) / (count - 1)
            } else {
                0
            };
            let range = start..start + len;
            let rs = spectrum(&r[range.clone()]);
            let ns = spectrum(&num[range.clone()]);
            let ds = spectrum(&den[range]);
            for k in 0..bins {
                let rc = rs[k].conj();
                out.rn[k] += rc * ns[k];
                out.rd[k] += rc * ds[k];
                out.rr[k] += rs[k].norm_sqr();
                out.nn[k] += ns[k].norm_sqr();
                out.dd[k] += ds[k].norm_sqr();
            }
            out.segments += 1;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fft_matches_the_direct_transform() {
        let n = 256;
        let x: Vec<Complex<f64>> = (0..n)
            .map(|i| {
                let t = i as f64;
                Complex::new((0.3 * t).sin() + 0.01 * t, (1.7 * t).cos())
            })
            .collect();
        let mut y = x.clone();
        fft(&mut y);
        for (k, yk) in y.iter().enumerate() {
            let direct: Complex<f64> = x
                .iter()
                .enumerate()
                .map(|(i, v)| v * Complex::from_polar(1.0, -2.0 * PI * (k * i) as f64 / n as f64))
                .sum();
            assert!((yk - direct).norm() < 1e-9, "bin {k}: {yk} vs {direct}");
        }
    }
}
