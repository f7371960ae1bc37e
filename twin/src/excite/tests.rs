use super::*;
use approx::assert_relative_eq;

fn multisine(band_hz: [f64; 2]) -> Excitation {
    Excitation::new(&ExciteSpec {
        band_hz,
        ..ExciteSpec::default()
    })
    .expect("multisine")
}

/// `max |x|` on a grid of `per_line` points per period of the highest line.
fn grid_peak(e: &Excitation, per_line: usize) -> f64 {
    let period = e.period_s().expect("period");
    let top = e.lines_hz().last().copied().expect("lines");
    let n = (per_line as f64 * top * period).ceil() as usize;
    (0..n)
        .map(|i| e.value(period * i as f64 / n as f64).abs())
        .fold(0.0, f64::max)
}

#[test]
fn default_spec_is_a_six_period_multisine_of_one_cm() {
    let s: ExciteSpec = serde_json::from_str("{}").expect("empty spec");
    assert_eq!(s, ExciteSpec::default());
    let e = Excitation::new(&s).expect("excitation");
    assert_eq!(e.period_s(), Some(2.0));
    assert_eq!(e.settle_s(), 2.0);
    // Six measured periods and one to settle, of 1/0.5 Hz each.
    assert_eq!(e.duration_s(), 14.0);
    assert!(serde_json::from_str::<ExciteSpec>(r#"{"band": [1, 2]}"#).is_err());
    let chirp: ExciteSpec = serde_json::from_str(r#"{"signal": "chirp"}"#).expect("chirp");
    assert_eq!(chirp.signal, Signal::Chirp);
}

#[test]
fn signal_names_read_back() {
    for s in Signal::ALL {
        assert_eq!(s.name().parse::<Signal>(), Ok(s));
        assert_eq!(
            serde_json::to_value(s).expect("json"),
            serde_json::json!(s.name())
        );
    }
    assert!("sine".parse::<Signal>().is_err());
}

#[test]
fn multisine_lines_are_odd_harmonics_inside_the_band_about_ten_a_decade() {
    let e = multisine([0.5, 200.0]);
    let lines = e.lines_hz();
    let f0 = 0.5;
    assert_eq!(lines[0], f0);
    // The highest odd harmonic of 0.5 Hz not above 200 Hz: 399 x 0.5 Hz.
    assert_eq!(*lines.last().expect("last"), 199.5);
    for (i, &f) in lines.iter().enumerate() {
        assert!((0.5..=200.0).contains(&f), "{f}");
        let k = f / f0;
        assert_eq!(k.fract(), 0.0, "{f}");
        assert_eq!(k as u32 % 2, 1, "{f}");
        if i > 0 {
            assert!(f > lines[i - 1]);
        }
    }
    // Ten a decade where the odd harmonics are dense enough: 1-2 decades
    // above f0 (5 Hz to 50 Hz) and 50-199.5 Hz (0.6 decade, about 6).
    let count = |a: f64, b: f64| lines.iter().filter(|&&f| f >= a && f < b).count();
    assert!((9..=11).contains(&count(5.0, 50.0)), "{lines:?}");
    assert!((5..=7).contains(&count(50.0, 200.0)), "{lines:?}");
    assert!(lines.len() >= 20, "{}", lines.len());
}

#[test]
fn multisine_peak_is_the_amplitude() {
    for (band, a) in [([0.5, 20.0], 1.0), ([0.5, 60.0], 2.5), ([1.0, 7.0], 0.3)] {
        let e = Excitation::new(&ExciteSpec {
            band_hz: band,
            amplitude_cm: a,
            ..ExciteSpec::default()
        })
        .expect("multisine");
        // A grid five times finer than the scaling's own, and never above.
        let peak = grid_peak(&e, 160);
        assert_relative_eq!(peak, a, max_relative = 1e-3);
        assert!(peak <= a * (1.0 + 1e-9), "{peak} > {a}");
    }
}

#[test]
fn multisine_repeats_every_period_and_stops_at_the_end() {
    let e = multisine([0.5, 20.0]);
    let t = e.period_s().expect("period");
    for i in 0..500 {
        let x = 0.0137 * f64::from(i);
        assert_relative_eq!(e.value(x), e.value(x + t), epsilon = 1e-9);
        assert_relative_eq!(e.value(x), e.value(x + 3.0 * t), epsilon = 1e-9);
    }
    assert_eq!(e.value(-1e-6), 0.0);
    assert_eq!(e.value(e.duration_s()), 0.0);
    assert_ne!(e.value(0.0), 0.0);
}

#[test]
fn schroeder_phases_keep_the_crest_factor_low() {
    let e = multisine([0.5, 200.0]);
    assert!(e.lines_hz().len() >= 20);
    let crest = e.crest_factor().expect("crest");
    assert!(crest < 2.0, "{crest}");
    let Kind::Multisine(m) = &e.kind else {
        panic!("not a multisine")
    };
    // Schroeder's phases alone, made for consecutive harmonics, leave 3.5
    // on these sparse lines (measured).
    let schroeder = Multisine::new(
        0.5,
        m.harmonics.clone(),
        schroeder_phases(m.harmonics.len()),
        1.0,
    );
    assert!(schroeder.crest_factor() > 3.0);
    // The same lines in phase add up to a peak of M amplitudes:
    // crest sqrt(2 M).
    let zero = Multisine::new(0.5, m.harmonics.clone(), vec![0.0; m.harmonics.len()], 1.0);
    let same = zero.crest_factor();
    assert_relative_eq!(
        same,
        (2.0 * m.harmonics.len() as f64).sqrt(),
        max_relative = 1e-6
    );
    assert!(same > 2.0 * crest, "{same} vs {crest}");
}

#[test]
fn broadband_signals_stay_within_the_amplitude() {
    for signal in [Signal::Chirp, Signal::Prbs, Signal::Steps] {
        let e = Excitation::new(&ExciteSpec {
            signal,
            amplitude_cm: 2.0,
            duration_s: Some(10.0),
            ..ExciteSpec::default()
        })
        .expect("excitation");
        assert_eq!(e.duration_s(), 10.0);
        assert_eq!(e.period_s(), None);
        assert_eq!(e.settle_s(), 0.0);
        assert!(e.lines_hz().is_empty());
        let xs: Vec<f64> = (0..10_000).map(|i| e.value(f64::from(i) * 1e-3)).collect();
        let peak = xs.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(peak <= 2.0 && peak > 1.99, "{signal}: {peak}");
        assert_eq!(e.value(10.0), 0.0);
        assert_eq!(e.value(-0.5), 0.0);
    }
}

#[test]
fn chirp_starts_and_ends_with_a_taper() {
    let e = Excitation::new(&ExciteSpec {
        signal: Signal::Chirp,
        ..ExciteSpec::default()
    })
    .expect("chirp");
    assert_eq!(e.duration_s(), DEFAULT_DURATION_S);
    assert!(e.value(1e-4).abs() < 1e-5);
    assert!(e.value(20.0 - 1e-4).abs() < 1e-5);
}

#[test]
fn prbs_is_a_maximum_length_sequence_balanced_within_one_bit() {
    let bits = prbs_bits(1);
    assert_eq!(bits.len(), 2047);
    // An m-sequence has 2^(n-1) ones and 2^(n-1) - 1 zeros.
    assert_eq!(bits.iter().filter(|&&b| b).count(), 1024);
    // Another seed is the same sequence shifted.
    let other = prbs_bits(77);
    assert_ne!(bits, other);
    assert_eq!(other.iter().filter(|&&b| b).count(), 1024);
    let e = Excitation::new(&ExciteSpec {
        signal: Signal::Prbs,
        ..ExciteSpec::default()
    })
    .expect("prbs");
    // Bit time 1/(2.5 x 20 Hz) = 20 ms: constant within a bit.
    assert_eq!(e.value(0.041), e.value(0.059));
}

#[test]
fn steps_are_a_square_wave_of_the_band_period_starting_high() {
    let e = Excitation::new(&ExciteSpec {
        signal: Signal::Steps,
        band_hz: [0.5, 20.0],
        ..ExciteSpec::default()
    })
    .expect("steps");
    assert_eq!(e.value(0.0), 1.0);
    assert_eq!(e.value(0.99), 1.0);
    assert_eq!(e.value(1.01), -1.0);
    assert_eq!(e.value(2.01), 1.0);
}

#[test]
fn spec_check_names_the_bad_key() {
    let bad = |f: fn(&mut ExciteSpec)| {
        let mut s = ExciteSpec::default();
        f(&mut s);
        s.check().expect_err("invalid").key
    };
    assert_eq!(bad(|s| s.band_hz = [20.0, 20.0]), "band_hz");
    assert_eq!(bad(|s| s.band_hz = [30.0, 20.0]), "band_hz");
    assert_eq!(bad(|s| s.band_hz = [0.0, 20.0]), "band_hz");
    assert_eq!(bad(|s| s.band_hz = [1.0, 600.0]), "band_hz");
    assert_eq!(bad(|s| s.band_hz = [0.01, 20.0]), "band_hz");
    assert_eq!(bad(|s| s.amplitude_cm = f64::NAN), "amplitude_cm");
    assert_eq!(bad(|s| s.amplitude_cm = -1.0), "amplitude_cm");
    assert_eq!(bad(|s| s.periods = 0), "periods");
    assert_eq!(bad(|s| s.periods = 1001), "periods");
    assert_eq!(bad(|s| s.duration_s = Some(0.0)), "duration_s");
    assert_eq!(bad(|s| s.duration_s = Some(f64::INFINITY)), "duration_s");
    // 1001 periods of 10 s: longer than an hour.
    assert_eq!(
        bad(|s| {
            s.band_hz = [0.1, 20.0];
            s.periods = 1000;
        }),
        "periods"
    );
    assert!(
        Excitation::new(&ExciteSpec {
            periods: 0,
            ..ExciteSpec::default()
        })
        .is_err()
    );
}
