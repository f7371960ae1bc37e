use super::*;
use crate::analysis::{bode, log_space};
use crate::excite::{Excitation, ExciteSpec, Signal};
use crate::rng::Rng;
use crate::{Gains, LoopModel, PlantParams};
use approx::assert_relative_eq;

/// A time series of `(t_s, value)`.
type Samples = Vec<(f64, f64)>;

/// Time constant of the test lag, s: a pole at 5 Hz.
const TAU_S: f64 = 1.0 / (2.0 * PI * 5.0);
/// Sample rate of the simulated telemetry, Hz.
const FS_HZ: f64 = 1000.0;

/// `1 / (tau s + 1)` at `f_hz`.
fn lag(f_hz: f64) -> Complex<f64> {
    Complex::new(1.0, 0.0) / Complex::new(1.0, 2.0 * PI * f_hz * TAU_S)
}

/// Wrapped difference of two phases, deg.
fn phase_diff(a: f64, b: f64) -> f64 {
    (a - b + 180.0).rem_euclid(360.0) - 180.0
}

/// The excitation sampled at [`FS_HZ`] and the lag's exact response to its
/// linear interpolation (first-order hold: exact for a piecewise linear
/// input), from rest, to 0.1 s after the excitation's end.
fn simulate(e: &Excitation) -> (Samples, Samples) {
    let dt = 1.0 / FS_HZ;
    let n = ((e.duration_s() + 0.1) * FS_HZ).round() as usize;
    let x: Vec<(f64, f64)> = (0..n)
        .map(|i| (i as f64 * dt, e.value(i as f64 * dt)))
        .collect();
    let a = (-dt / TAU_S).exp();
    let ramp = 1.0 - TAU_S / dt * (1.0 - a);
    let mut y = vec![(0.0, 0.0)];
    for w in x.windows(2) {
        let (u0, u1) = (w[0].1, w[1].1);
        let prev = y.last().map_or(0.0, |p| p.1);
        y.push((w[1].0, a * prev + (1.0 - a) * u0 + ramp * (u1 - u0)));
    }
    (x, y)
}

fn multisine() -> Excitation {
    Excitation::new(&ExciteSpec::default()).expect("multisine")
}

fn spectra(e: &Excitation, s: &[(f64, f64)]) -> LineSpectra {
    let period = e.period_s().expect("period");
    line_spectra(s, e.settle_s(), period, e.spec().periods, e.lines_hz()).expect("spectra")
}

#[test]
fn multisine_lines_through_a_lag_match_its_response() {
    let e = multisine();
    let (x, y) = simulate(&e);
    let h = ratio(&spectra(&e, &y), &spectra(&e, &x));
    assert_eq!(h.len(), e.lines_hz().len());
    for p in &h {
        // The closed form 1/(j w tau + 1); the hold costs sinc^2(f/fs),
        // 0.011 dB at 20 Hz.
        let g = lag(p.freq_hz);
        let db = 20.0 * g.norm().log10();
        assert!((p.mag_db - db).abs() < 0.1, "{p:?} vs {db} dB");
        let deg = g.arg().to_degrees();
        assert!((p.phase_deg - deg).abs() < 0.5, "{p:?} vs {deg} deg");
        assert!(p.coherence.expect("coherence") > 0.999_999);
        assert!(p.std_mag_db.expect("std") < 1e-6);
    }
}

#[test]
fn line_amplitudes_are_the_lines_own() {
    // A cosine of 0.7 cm on the third harmonic of 0.5 Hz, phase 30 deg.
    let s: Vec<(f64, f64)> = (0..8000)
        .map(|i| {
            let t = f64::from(i) * 1e-3;
            (t, 0.7 * (2.0 * PI * 1.5 * t + 30f64.to_radians()).cos())
        })
        .collect();
    let l = line_spectra(&s, 0.0, 2.0, 3, &[0.5, 1.5, 2.5]).expect("spectra");
    assert_eq!(l.periods.len(), 3);
    for p in &l.periods {
        assert_relative_eq!(p[1].norm(), 0.7, max_relative = 1e-9);
        assert_relative_eq!(p[1].arg().to_degrees(), 30.0, epsilon = 1e-6);
        assert!(p[0].norm() < 1e-9 && p[2].norm() < 1e-9);
    }
    // Four periods are all the data holds.
    assert!(line_spectra(&s, 0.0, 2.0, 4, &[1.5]).is_some());
    assert!(line_spectra(&s, 0.0, 2.0, 5, &[1.5]).is_none());
}

#[test]
fn noise_lowers_the_coherence_and_widens_the_spread() {
    let e = multisine();
    let (x, y) = simulate(&e);
    let clean = ratio(&spectra(&e, &y), &spectra(&e, &x));
    let mut noise = Rng::new(7);
    let measured: Vec<(f64, f64)> = y
        .iter()
        .map(|&(t, v)| (t, v + 0.5 * noise.range(-1.0, 1.0)))
        .collect();
    let noisy = ratio(&spectra(&e, &measured), &spectra(&e, &x));
    assert_eq!(noisy.len(), clean.len());
    for (c, n) in clean.iter().zip(&noisy) {
        let (cc, nc) = (c.coherence.expect("c"), n.coherence.expect("n"));
        assert!(nc < cc, "{n:?}");
        assert!(n.std_mag_db.expect("n") > 100.0 * c.std_mag_db.expect("c"));
        // Still an estimate of the lag: within five of its own deviations.
        let db = 20.0 * lag(n.freq_hz).norm().log10();
        let std = n.std_mag_db.expect("std");
        assert!((n.mag_db - db).abs() < 5.0 * std + 0.1, "{n:?} vs {db}");
    }
    // Where the lag has attenuated the lines most, the noise shows.
    let last = noisy.last().expect("last");
    assert!(last.coherence.expect("c") < 0.99, "{last:?}");
}

#[test]
fn slower_jittered_samples_with_dropouts_give_the_same_lines() {
    // The output as twin states at about 200 Hz, 0.5 ms of jitter, every
    // 97th sample lost; the input as 1 kHz telemetry.
    let e = multisine();
    let (x, y) = simulate(&e);
    let mut noise = Rng::new(3);
    let slow: Vec<(f64, f64)> = y
        .iter()
        .step_by(5)
        .enumerate()
        .filter(|(i, _)| i % 97 != 50)
        .filter_map(|(_, &(t, _))| {
            let t = t + 0.5e-3 * noise.range(-1.0, 1.0);
            // The lag's output at the jittered time, from the 1 kHz run.
            let s = resample(&y, t, 1e-3, 1)?;
            Some((t, s[0]))
        })
        .collect();
    let h = ratio(&spectra(&e, &slow), &spectra(&e, &x));
    for p in &h {
        let g = lag(p.freq_hz);
        // Interpolating between samples 5 ms apart loses up to
        // (w h)^2 / 8 = 4.7 % (0.4 dB) of a 19.5 Hz line halfway between
        // them, about 0.1 dB on a grid within 0.5 ms of the samples.
        assert!((p.mag_db - 20.0 * g.norm().log10()).abs() < 0.25, "{p:?}");
        assert!((p.phase_deg - g.arg().to_degrees()).abs() < 0.5, "{p:?}");
    }
}

fn paper_loop() -> LoopModel {
    LoopModel::paper(&PlantParams::PAPER, &Gains::PAPER_TUNED)
}

/// The paper loop's Bode points at `freqs_hz` as measured points.
fn bode_points(tf: &crate::analysis::TransferFunction, freqs_hz: &[f64]) -> Vec<FrfPoint> {
    bode(tf, 0.0, freqs_hz)
        .iter()
        .map(|b| FrfPoint::from_polar(b.freq_hz, b.magnitude_db, b.phase_deg))
        .collect()
}

fn ten_a_decade() -> Vec<f64> {
    // 0.5 Hz to 200 Hz: 2.6 decades.
    log_space(0.5, 200.0, 27)
}

#[test]
fn margins_of_the_paper_loop_on_ten_lines_a_decade_match_the_paper() {
    let lines = Excitation::new(&ExciteSpec {
        band_hz: [0.5, 200.0],
        ..ExciteSpec::default()
    })
    .expect("multisine")
    .lines_hz()
    .to_vec();
    for freqs in [ten_a_decade(), lines] {
        let m = margins(&bode_points(&paper_loop().open_loop(), &freqs));
        // docs/paper.md (python-control): PM 60.36 deg at 14.73 Hz, GM 14.05 dB
        // at 51.33 Hz.
        assert_eq!(m.gain_crossovers_hz.len(), 1, "{m:?}");
        let pm = m.phase_margin_deg.expect("pm");
        assert!((pm - 60.36).abs() < 1.0, "{m:?}");
        assert_relative_eq!(m.crossover_hz.expect("fc"), 14.73, max_relative = 0.02);
        assert!((m.gain_margin_db.expect("gm") - 14.05).abs() < 0.5, "{m:?}");
        assert_relative_eq!(
            m.phase_crossover_hz.expect("fp"),
            51.33,
            max_relative = 0.03
        );
    }
}

#[test]
fn margins_skip_incoherent_points() {
    let mut points = bode_points(&paper_loop().open_loop(), &ten_a_decade());
    let clean = margins(&points);
    // A wild point near the crossover that the coherence disowns.
    let i = points
        .iter()
        .position(|p| p.freq_hz > 20.0)
        .expect("a point above 20 Hz");
    points[i] = FrfPoint {
        coherence: Some(0.3),
        ..FrfPoint::from_polar(points[i].freq_hz, 30.0, 90.0)
    };
    assert_eq!(margins(&points), clean);
    points[i].coherence = None;
    assert_ne!(margins(&points).gain_crossovers_hz.len(), 1);
}

#[test]
fn margins_of_a_loop_that_never_crosses_are_none() {
    let points: Vec<FrfPoint> = log_space(0.1, 100.0, 31)
        .into_iter()
        .map(|f| FrfPoint::from_complex(f, 0.5 * lag(f)))
        .collect();
    let m = margins(&points);
    assert_eq!(m, MeasuredMargins::default());
    assert_eq!(margins(&[]), MeasuredMargins::default());
}

#[test]
fn loop_from_closed_recovers_the_open_loop() {
    let freqs = log_space(0.5, 200.0, 60);
    let l = paper_loop();
    let t = bode_points(&l.closed_loop().expect("closed loop"), &freqs);
    let want = bode_points(&l.open_loop(), &freqs);
    let got = loop_from_closed(&t);
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(&want) {
        // T = L / (1 + L) and back: rounding only.
        assert_relative_eq!(g.mag_db, w.mag_db, epsilon = 1e-6);
        assert!(
            phase_diff(g.phase_deg, w.phase_deg).abs() < 1e-6,
            "{g:?} vs {w:?}"
        );
    }
    let (a, b) = (margins(&got), margins(&want));
    assert_relative_eq!(
        a.phase_margin_deg.expect("pm"),
        b.phase_margin_deg.expect("pm"),
        epsilon = 1e-6
    );
}

#[test]
fn loop_from_input_is_minus_c_over_u() {
    // Per line, d injected at the plant input: u = d / (1 + L), c = -L u.
    let freqs = ten_a_decade();
    let want = bode_points(&paper_loop().open_loop(), &freqs);
    let d = |p: usize, k: usize| Complex::from_polar(1.0 + 0.1 * p as f64, 0.3 * k as f64);
    let (mut c, mut u) = (Vec::new(), Vec::new());
    for p in 0..4 {
        let (mut cp, mut up) = (Vec::new(), Vec::new());
        for (k, w) in want.iter().enumerate() {
            let l = w.value();
            let uk = d(p, k) / (l + 1.0);
            up.push(uk);
            cp.push(-l * uk);
        }
        c.push(cp);
        u.push(up);
    }
    let spectra = |periods| LineSpectra {
        lines_hz: freqs.clone(),
        periods,
    };
    let got = loop_from_input(&spectra(c), &spectra(u));
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(&want) {
        assert_relative_eq!(g.mag_db, w.mag_db, epsilon = 1e-9);
        assert!(phase_diff(g.phase_deg, w.phase_deg).abs() < 1e-9);
        assert_relative_eq!(g.coherence.expect("coherence"), 1.0, epsilon = 1e-9);
    }
}

#[test]
fn welch_through_a_lag_matches_its_response_in_band() {
    for (signal, duration_s) in [(Signal::Chirp, 20.0), (Signal::Prbs, 60.0)] {
        let e = Excitation::new(&ExciteSpec {
            signal,
            duration_s: Some(duration_s),
            ..ExciteSpec::default()
        })
        .expect("excitation");
        let (x, y) = simulate(&e);
        let h = welch(&x, &y, 0.0, duration_s - 0.01, [0.5, 20.0], 30);
        assert!(h.len() >= 20, "{signal}: {} points", h.len());
        for p in &h {
            assert!((0.5..=20.0).contains(&p.freq_hz), "{p:?}");
            let g = lag(p.freq_hz);
            let db = 20.0 * g.norm().log10();
            assert!((p.mag_db - db).abs() < 0.5, "{signal}: {p:?} vs {db} dB");
            let deg = g.arg().to_degrees();
            assert!((p.phase_deg - deg).abs() < 3.0, "{signal}: {p:?} vs {deg}");
            assert!(p.coherence.expect("coherence") > 0.95, "{signal}: {p:?}");
        }
    }
}

#[test]
fn welch_ratio_against_the_injection_is_unbiased_by_feedback_noise() {
    // A ZOH lag y[n+1] = a y[n] + (1 - a) u[n] under u = d - K (y + v),
    // y + v measured: sensor noise v feeds back into u. The plant's response is the
    // discrete G(z) = (1 - a) / (z - a).
    let (k, dt) = (4.0, 1.0 / FS_HZ);
    let a = (-dt / TAU_S).exp();
    let e = Excitation::new(&ExciteSpec {
        signal: Signal::Prbs,
        duration_s: Some(240.0),
        ..ExciteSpec::default()
    })
    .expect("prbs");
    let mut noise = Rng::new(11);
    let (mut d, mut u, mut y) = (Vec::new(), Vec::new(), Vec::new());
    let mut state = 0.0;
    for i in 0..240_000 {
        let t = f64::from(i) * dt;
        let di = e.value(t);
        let measured = state + 0.5 * noise.range(-1.0, 1.0);
        let ui = di - k * measured;
        d.push((t, di));
        u.push((t, ui));
        y.push((t, measured));
        state = a * state + (1.0 - a) * ui;
    }
    let g = |f: f64| {
        let z = Complex::from_polar(1.0, 2.0 * PI * f * dt);
        Complex::new(1.0 - a, 0.0) / (z - a)
    };
    let band = [0.5, 20.0];
    let error_db = |p: &FrfPoint| p.mag_db - 20.0 * g(p.freq_hz).norm().log10();
    let mean = |v: &[FrfPoint]| v.iter().map(error_db).sum::<f64>() / v.len() as f64;
    let good = welch_ratio(&d, &y, &u, 0.0, 239.0, band, 20);
    assert!(good.len() >= 15);
    for p in &good {
        assert!(error_db(p).abs() < 0.5, "{p:?}");
        assert!(p.std_mag_db.expect("std") > 0.03, "{p:?}");
    }
    assert!(mean(&good).abs() < 0.15, "{}", mean(&good));
    // The naive S_uy / S_uu leans toward -1/K, low at every point.
    let naive = welch(&u, &y, 0.0, 239.0, band, 20);
    assert!(naive.iter().all(|p| error_db(p) < 0.0));
    assert!(mean(&naive) < -0.5, "{}", mean(&naive));
}

#[test]
fn welch_needs_a_segment_and_covered_data() {
    let e = Excitation::new(&ExciteSpec {
        signal: Signal::Chirp,
        ..ExciteSpec::default()
    })
    .expect("chirp");
    let (x, y) = simulate(&e);
    // Four bins up to 0.5 Hz need 8 s; 5 s are not enough.
    assert!(welch(&x, &y, 0.0, 5.0, [0.5, 20.0], 30).is_empty());
    // Past the data.
    assert!(welch(&x, &y, 0.0, 30.0, [0.5, 20.0], 30).is_empty());
    assert!(welch(&x, &y, 0.0, 19.0, [20.0, 0.5], 30).is_empty());
    assert!(welch(&x, &y, 0.0, 19.0, [0.5, 20.0], 0).is_empty());
    assert!(welch(&[], &y, 0.0, 19.0, [0.5, 20.0], 30).is_empty());
}

#[test]
fn resample_interpolates_and_refuses_gaps() {
    let s = [(0.0, 0.0), (1.0, 10.0), (2.0, 0.0), (10.0, 5.0)];
    let r = resample(&s, 0.0, 0.25, 9).expect("inside");
    let want = [0.0, 2.5, 5.0, 7.5, 10.0, 7.5, 5.0, 2.5, 0.0];
    for (a, b) in r.iter().zip(want) {
        assert_relative_eq!(*a, b, epsilon = 1e-12);
    }
    // The 8 s gap is more than five steps of 1 s.
    assert!(resample(&s, 0.0, 1.0, 4).is_none());
    // ...but not of 2 s.
    assert!(resample(&s, 0.0, 2.0, 6).is_some());
    // Off either end.
    assert!(resample(&s, -0.1, 0.25, 2).is_none());
    assert!(resample(&s, 9.0, 0.5, 4).is_none());
    assert!(resample(&s, 0.0, 0.0, 4).is_none());
    assert!(resample(&s, 0.0, f64::NAN, 4).is_none());
    assert!(resample(&s, 0.0, 0.25, 0).is_none());
    assert!(resample(&[], 0.0, 0.25, 1).is_none());
}

#[test]
fn non_finite_samples_are_skipped_not_fatal() {
    let mut s: Vec<(f64, f64)> = (0..=100)
        .map(|i| (f64::from(i) * 0.01, f64::from(i)))
        .collect();
    s[40].1 = f64::NAN;
    s[41].0 = f64::INFINITY;
    s[60] = (f64::NAN, 1.0);
    let r = resample(&s, 0.0, 0.01, 101).expect("short gaps bridged");
    assert!(r.iter().all(|x| x.is_finite()));
    assert_relative_eq!(r[40], 40.0, epsilon = 1e-9);
    // A long run of NaN is a gap.
    for p in &mut s[20..30] {
        p.1 = f64::NAN;
    }
    assert!(resample(&s, 0.0, 0.01, 101).is_none());
    // Out-of-order samples are dropped, not believed.
    let back = [(0.0, 0.0), (1.0, 1.0), (0.5, 100.0), (2.0, 2.0)];
    let r = resample(&back, 0.0, 0.5, 5).expect("ordered part");
    assert_relative_eq!(r[1], 0.5, epsilon = 1e-12);
    // Nothing below panics.
    let junk = [(f64::NAN, f64::NAN), (f64::INFINITY, 1.0)];
    assert!(line_spectra(&junk, 0.0, 1.0, 1, &[1.0]).is_none());
    assert!(line_spectra(&s, 0.0, f64::NAN, 1, &[1.0]).is_none());
    assert!(line_spectra(&s, 0.0, 1.0, 1, &[f64::NAN]).is_none());
    assert!(welch(&junk, &junk, 0.0, 1.0, [0.5, 20.0], 10).is_empty());
    let empty = LineSpectra {
        lines_hz: vec![1.0],
        periods: vec![vec![Complex::new(0.0, 0.0)]],
    };
    assert!(ratio(&empty, &empty).is_empty());
    let nan = FrfPoint::from_complex(1.0, Complex::new(f64::NAN, 0.0));
    assert_eq!(margins(&[nan, nan]), MeasuredMargins::default());
}
