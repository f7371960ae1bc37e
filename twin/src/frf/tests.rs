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

/// The paper loop with a delay of `delay_ms` at `freqs_hz`, as measured
/// points (the phase the model's own, continuous from 0 Hz).
fn delayed_points(delay_ms: f64, freqs_hz: &[f64]) -> Vec<FrfPoint> {
    bode(&paper_loop().open_loop(), delay_ms * 1e-3, freqs_hz)
        .iter()
        .map(|b| FrfPoint::from_polar(b.freq_hz, b.magnitude_db, b.phase_deg))
        .collect()
}

/// The odd harmonics of 0.5 Hz up to 100 Hz: a multisine's lines, 1 Hz
/// apart.
fn odd_lines() -> Vec<f64> {
    (0..100).map(|k| 0.5 + f64::from(k)).collect()
}

#[test]
fn the_measured_phase_margin_of_a_delayed_loop_is_unwrapped_like_the_models() {
    // 50.45 ms (a webcam's latency): PM 60.36 - 360 x 14.73 x 0.05045 =
    // -207 deg, not the +153 deg it wraps to.
    for delay_ms in [0.0, 5.0, 11.0, 20.0, 50.45, 120.0] {
        let m = margins(&delayed_points(delay_ms, &odd_lines()));
        let model = crate::analysis::delayed_stability(&paper_loop().open_loop(), delay_ms * 1e-3)
            .expect("model");
        let want = model.margins.phase_margin_deg.expect("model PM");
        let pm = m.phase_margin_deg.expect("measured PM");
        // Linear interpolation in log f between lines 1 Hz apart: well
        // under a degree at 14.7 Hz.
        assert!((pm - want).abs() < 1.0, "{delay_ms} ms: PM {pm} vs {want}");
        assert_eq!(m.phase_margins_deg.len(), model.all.phase.len(), "{m:?}");
        for (got, p) in m.phase_margins_deg.iter().zip(&model.all.phase) {
            assert!((got - p.deg).abs() < 1.0, "{delay_ms} ms: {m:?} vs {p:?}");
        }
    }
}

/// `(s^2 + 2 zz w s + w^2) / (s^2 + 2 zp w s + w^2)` at `f_hz`: a
/// resonance of `zz / zp` at its frequency, flat elsewhere.
fn resonance(f_hz: f64, zz: f64, zp: f64) -> crate::analysis::TransferFunction {
    let w = 2.0 * PI * f_hz;
    crate::analysis::TransferFunction::from_descending(
        &[1.0, 2.0 * zz * w, w * w],
        &[1.0, 2.0 * zp * w, w * w],
    )
    .expect("resonance")
}

#[test]
fn the_measured_verdict_is_the_models_for_delayed_and_resonant_loops() {
    let plain = paper_loop().open_loop();
    // A 20 dB resonance at 40 Hz lifts |L| above 1 again: three gain
    // crossovers, the band between the last two counted twice (its
    // mirror). Unstable without a delay, stable with 8 ms (whose phase
    // margins are 20, -41 and -155 deg: delayed_stability).
    let resonant = plain.series(&resonance(40.0, 0.05, 0.005));
    // Lines 0.1 Hz apart, 0.5 to 100 Hz (a 10 s multisine's).
    let dense: Vec<f64> = (5..1000).map(|k| 0.1 * f64::from(k)).collect();
    let mut seen = [false; 2];
    for l in [&plain, &resonant] {
        for delay_ms in [0.0, 2.0, 5.0, 8.0, 15.0, 20.0, 30.0, 50.45, 120.0] {
            let points: Vec<FrfPoint> = bode(l, delay_ms * 1e-3, &dense)
                .iter()
                .map(|b| FrfPoint::from_polar(b.freq_hz, b.magnitude_db, b.phase_deg))
                .collect();
            let m = margins(&points);
            let model = crate::analysis::delayed_stability(l, delay_ms * 1e-3).expect("model");
            assert_eq!(
                m.stable,
                Some(model.stable),
                "{delay_ms} ms: {m:?} vs {model:?}"
            );
            assert_eq!(
                m.unstable_poles,
                Some(model.unstable_poles),
                "{delay_ms} ms"
            );
            assert_eq!(m.gain_crossovers_hz.len(), model.all.phase.len(), "{m:?}");
            assert_eq!(m.gain_crossovers_hz.len(), if l == &plain { 1 } else { 3 });
            seen[usize::from(model.stable)] = true;
            // An unstable loop never reads a healthy phase margin.
            let pm = m.phase_margin_deg.expect("PM");
            assert!(model.stable || pm < 0.0, "{delay_ms} ms: PM {pm}");
            // The headline gain margin is read where the model reads it.
            let (gm, want) = (m.gain_margin_db, model.margins.gain_margin_db);
            match (gm, want) {
                (Some(gm), Some(want)) => {
                    assert!((gm - want).abs() < 0.5, "{delay_ms} ms: GM {gm} vs {want}");
                    assert!(model.stable || gm < 0.0, "{delay_ms} ms: GM {gm}");
                }
                _ => assert_eq!(gm.is_some(), want.is_some(), "{delay_ms} ms: {m:?}"),
            }
        }
    }
    assert_eq!(seen, [true, true], "stable and unstable loops both tried");
}

#[test]
fn points_that_cannot_tell_give_no_verdict() {
    let all = delayed_points(0.0, &odd_lines());
    assert_eq!(margins(&all).stable, Some(true));
    // Below the crossover only, above it only, and a band starting where
    // |L| < 1 already.
    let below: Vec<FrfPoint> = all.iter().filter(|p| p.freq_hz < 12.0).copied().collect();
    let above: Vec<FrfPoint> = all.iter().filter(|p| p.freq_hz > 20.0).copied().collect();
    for points in [&below, &above] {
        let m = margins(points);
        assert_eq!((m.stable, m.unstable_poles), (None, None), "{m:?}");
    }
}

#[test]
fn lines_through_the_reference_lose_a_disturbance_that_is_not_periodic() {
    // Per line and period, the lag G under v = K (r - y), y = G (v + d),
    // r the same each period and d a disturbance at the plant input off
    // the lines' harmonics, its phase turning by 3/8 of a turn a period:
    // y = G (K r + d) / (1 + G K), v = K (r - y).
    let (k, periods) = (4.0, 8);
    let lines = log_space(0.5, 20.0, 16);
    let r = |i: usize| Complex::from_polar(1.0, 0.3 * i as f64);
    let d = |p: usize, i: usize| Complex::from_polar(20.0, 0.7 * i as f64 + 0.75 * PI * p as f64);
    let (mut rs, mut ys, mut vs) = (Vec::new(), Vec::new(), Vec::new());
    for p in 0..periods {
        let (mut rp, mut yp, mut vp) = (Vec::new(), Vec::new(), Vec::new());
        for (i, &f) in lines.iter().enumerate() {
            let g = lag(f);
            let y = g * (r(i) * k + d(p, i)) / (g * k + 1.0);
            rp.push(r(i));
            yp.push(y);
            vp.push((r(i) - y) * k);
        }
        rs.push(rp);
        ys.push(yp);
        vs.push(vp);
    }
    let spectra = |periods| LineSpectra {
        lines_hz: lines.clone(),
        periods,
    };
    let (r, y, v) = (spectra(rs), spectra(ys), spectra(vs));
    // y / v per period leans toward the disturbance's own path, -1/K, and
    // passes the coherence gate (y and v move together).
    let naive = ratio(&y, &v);
    let through = ratio_through(&r, &y, &v);
    assert_eq!(through.len(), lines.len());
    for (n, t) in naive.iter().zip(&through) {
        let g = lag(t.freq_hz);
        assert!((n.value() - g).norm() > 0.5 * g.norm(), "{n:?}");
        assert!(n.coherence.expect("coherence") > MIN_COHERENCE, "{n:?}");
        // Over whole turns of the disturbance it cancels.
        assert_relative_eq!(t.re, g.re, epsilon = 1e-9);
        assert_relative_eq!(t.im, g.im, epsilon = 1e-9);
        // ...and its coherence with the reference says how much of the
        // signals it was.
        assert!(t.coherence.expect("coherence") < 0.5, "{t:?}");
        assert!(t.std_mag_db.expect("std") > 1.0, "{t:?}");
    }
    // Without a disturbance the two agree.
    let clean = |x: &LineSpectra, f: &dyn Fn(usize, f64) -> Complex<f64>| LineSpectra {
        lines_hz: lines.clone(),
        periods: x
            .periods
            .iter()
            .map(|p| (0..p.len()).map(|i| f(i, lines[i])).collect())
            .collect(),
    };
    let rr = |i: usize| Complex::from_polar(1.0, 0.3 * i as f64);
    let y0 = clean(&r, &|i, f| lag(f) * rr(i) * k / (lag(f) * k + 1.0));
    let v0 = clean(&r, &|i, f| {
        (rr(i) - lag(f) * rr(i) * k / (lag(f) * k + 1.0)) * k
    });
    for (a, b) in ratio(&y0, &v0).iter().zip(&ratio_through(&r, &y0, &v0)) {
        assert_relative_eq!(a.mag_db, b.mag_db, epsilon = 1e-9);
        assert_relative_eq!(a.phase_deg, b.phase_deg, epsilon = 1e-9);
        assert_relative_eq!(b.coherence.expect("coherence"), 1.0, epsilon = 1e-9);
    }
}

#[test]
fn welch_through_the_excitation_is_not_fooled_by_a_disturbance_at_the_plant_input() {
    // The ZOH lag of the test above under u = d - K y, with a torque-like
    // disturbance w (a 3.3 Hz sine and noise) added at its input:
    // y[n+1] = a y[n] + (1 - a) (u[n] + w[n]). w reaches u through the
    // loop, so y and u move together at 3.3 Hz: S_uy / S_uu reads the
    // disturbance's path -1/K there, coherently.
    let (k, dt) = (4.0, 1.0 / FS_HZ);
    let a = (-dt / TAU_S).exp();
    let e = Excitation::new(&ExciteSpec {
        signal: Signal::Prbs,
        duration_s: Some(120.0),
        ..ExciteSpec::default()
    })
    .expect("prbs");
    let mut noise = Rng::new(5);
    let (mut d, mut u, mut y) = (Vec::new(), Vec::new(), Vec::new());
    let mut state = 0.0;
    for i in 0..120_000 {
        let t = f64::from(i) * dt;
        let di = e.value(t);
        let ui = di - k * state;
        let wi = 3.0 * (2.0 * PI * 3.3 * t).sin() + 0.3 * noise.range(-1.0, 1.0);
        d.push((t, di));
        u.push((t, ui));
        y.push((t, state));
        state = a * state + (1.0 - a) * (ui + wi);
    }
    let g = |f: f64| {
        let z = Complex::from_polar(1.0, 2.0 * PI * f * dt);
        Complex::new(1.0 - a, 0.0) / (z - a)
    };
    let error_db = |p: &FrfPoint| (p.mag_db - 20.0 * g(p.freq_hz).norm().log10()).abs();
    let coherent = |p: &&FrfPoint| p.coherence.is_some_and(|c| c >= MIN_COHERENCE);
    let band = [0.5, 20.0];
    let naive = welch(&u, &y, 0.0, 119.0, band, 20);
    let fooled: Vec<&FrfPoint> = naive
        .iter()
        .filter(coherent)
        .filter(|p| error_db(p) > 3.0)
        .collect();
    assert!(!fooled.is_empty(), "{naive:?}");
    let good = welch_ratio(&d, &y, &u, 0.0, 119.0, band, 20);
    assert!(good.iter().filter(coherent).count() >= 15, "{good:?}");
    for p in good.iter().filter(coherent) {
        assert!(error_db(p) < 1.0, "{p:?}");
    }
}

#[test]
fn points_put_on_the_models_branch_read_the_models_margins() {
    let lines = odd_lines();
    let bad = [3, 4, 40];
    let mut truth = delayed_points(50.45, &lines);
    for i in bad {
        truth[i].coherence = Some(0.1);
    }
    let want = margins(&truth);
    let model: Vec<f64> = truth.iter().map(|p| p.phase_deg).collect();
    // As a measurement gives them: principal phases, three incoherent
    // lines with phases of their own among them.
    let mut points: Vec<FrfPoint> = truth
        .iter()
        .map(|p| FrfPoint {
            phase_deg: FrfPoint::from_complex(p.freq_hz, p.value()).phase_deg,
            ..*p
        })
        .collect();
    for i in bad {
        points[i].phase_deg += 170.0;
    }
    assert_ne!(margins(&points).phase_margin_deg, want.phase_margin_deg);
    // The model's phase, a quarter turn off, is near enough.
    let near: Vec<f64> = model.iter().map(|d| d + 90.0).collect();
    unwrap_on_branch(&mut points, &near);
    let got = margins(&points);
    assert_relative_eq!(
        got.phase_margin_deg.expect("PM"),
        want.phase_margin_deg.expect("PM"),
        epsilon = 1e-9
    );
    assert_relative_eq!(
        got.gain_margin_db.expect("GM"),
        want.gain_margin_db.expect("GM"),
        epsilon = 1e-9
    );
    assert_eq!((got.stable, got.unstable_poles), (Some(false), Some(2)));
    for (i, (p, m)) in points.iter().zip(&model).enumerate() {
        if !bad.contains(&i) {
            assert!((p.phase_deg - m).abs() < 1e-6, "{i}: {p:?} vs {m}");
        }
    }
    unwrap_on_branch(&mut [], &[]);
}

#[test]
fn welch_through_a_slower_reference_keeps_the_telemetrys_rate() {
    // A 10 s chirp (the whole of a short excitation), the reference as the
    // twin's 200 Hz states, input and output as 1 kHz telemetry: a
    // segment of four bins up to 0.5 Hz (8.2 s at 1 kHz) fits, and the
    // fast series are not decimated onto the slow one's grid.
    let e = Excitation::new(&ExciteSpec {
        signal: Signal::Chirp,
        duration_s: Some(10.0),
        ..ExciteSpec::default()
    })
    .expect("chirp");
    let (x, y) = simulate(&e);
    let slow: Vec<(f64, f64)> = x.iter().step_by(5).copied().collect();
    let h = welch_ratio(&slow, &y, &x, 0.0, 9.99, [0.5, 20.0], 30);
    assert!(h.len() >= 20, "{} points", h.len());
    // The chirp passes 15 Hz in its last 0.8 s, where the last segment's
    // window fades out: the same with the 1 kHz reference.
    for p in h.iter().filter(|p| p.freq_hz < 15.0) {
        let g = lag(p.freq_hz);
        assert!((p.mag_db - 20.0 * g.norm().log10()).abs() < 0.5, "{p:?}");
        assert!((p.phase_deg - g.arg().to_degrees()).abs() < 3.0, "{p:?}");
    }
}
