use super::*;

#[test]
fn specs_read_and_print_the_same() {
    for text in [
        "still",
        "imu",
        "sine:axis=z,f=2,deg=1",
        "sines:axis=z,f=1;3,deg=0.5;0.2",
        "random:axis=y,lo=1,hi=20,rms_dps=1,seed=3",
    ] {
        let m: BaseMotion = text.parse().expect(text);
        assert_eq!(m.to_string(), text);
        let again: BaseMotion = m.to_string().parse().expect("again");
        assert_eq!(again, m);
    }
    assert_eq!(
        "csv:imu.csv".parse::<BaseSpec>(),
        Ok(BaseSpec::Csv("imu.csv".into()))
    );
}

#[test]
fn a_measured_series_is_no_profile() {
    // `--base` of the analysis, the twin and the dashboard takes a profile;
    // only the simulation reads a file.
    let e = "csv:imu.csv".parse::<BaseMotion>().expect_err("csv");
    assert!(
        e.to_string().contains("laser simulate --base csv:FILE"),
        "{e}"
    );
}

#[test]
fn bad_specs_say_what_is_wrong() {
    for (text, why) in [
        ("wobble", "a base profile is still"),
        ("sine:axis=w,f=2,deg=1", "axis = `w`"),
        ("sine:axis=z,f=2", "missing `deg`"),
        ("sine:axis=z,f=nan,deg=1", "f = `nan`"),
        ("sine:axis=z,f=2,deg=1,phase=3", "unknown field `phase`"),
        ("sine:axis=z,f=2,f=3,deg=1", "`f` given twice"),
        ("sine:axis=z,f=1;2,deg=1;1", "sine takes one f"),
        ("sines:axis=z,f=1;2,deg=1", "2 frequencies but 1 amplitudes"),
        ("sine:axis=z,f=-2,deg=1", "must be above 0"),
        ("sine:axis=z,f=2,deg=90", "at most 45 deg"),
        ("random:axis=y,lo=20,hi=1,rms_dps=1", "must be above lo"),
        ("random:axis=y,lo=1,hi=20,rms_dps=1,seed=-1", "seed = `-1`"),
        (
            "sines:axis=z,f=1;2;3;4;5;6;7;8;9,deg=1;1;1;1;1;1;1;1;1",
            "at most 8",
        ),
        ("csv:", "needs a file name"),
        ("still:axis=z", "a base profile is still"),
    ] {
        let e = text.parse::<BaseSpec>().expect_err(text).to_string();
        assert!(e.contains(why), "{text}: {e}");
    }
}

#[test]
fn a_sines_rate_and_acceleration_are_the_angles_derivatives() {
    let m: BaseMotion = "sines:axis=y,f=2;7,deg=1;0.3".parse().expect("spec");
    let h = 1e-6;
    for t in [0.0, 0.013, 0.4, 1.77] {
        let r = m.rates(t);
        let dw = (m.angle(t + h) - m.angle(t - h)) / (2.0 * h);
        assert!((r.w[1] - dw).abs() < 1e-6 * dw.abs().max(1.0), "{t}");
        let ddw = (m.rates(t + h).w[1] - m.rates(t - h).w[1]) / (2.0 * h);
        assert!((r.dw[1] - ddw).abs() < 1e-5 * ddw.abs().max(1.0), "{t}");
        assert_eq!((r.w[0], r.w[2]), (0.0, 0.0));
    }
    assert_eq!(BaseMotion::Still.rates(3.0), BaseRates::default());
}

#[test]
fn random_rates_have_their_rms_in_their_band_and_repeat_by_seed() {
    let m: BaseMotion = "random:axis=z,lo=1,hi=20,rms_dps=2,seed=3"
        .parse()
        .expect("spec");
    let n = 200_000;
    let dt = 1e-3;
    let ms: f64 = (0..n)
        .map(|k| m.rates(k as f64 * dt).w[2].powi(2))
        .sum::<f64>()
        / n as f64;
    let rms = ms.sqrt().to_degrees();
    assert!((rms - 2.0).abs() < 0.05, "{rms}");
    assert!(m.lines().iter().all(|l| (1.0..=20.0).contains(&l.hz)));
    let other: BaseMotion = "random:axis=z,lo=1,hi=20,rms_dps=2,seed=4"
        .parse()
        .expect("spec");
    assert_eq!(m.lines(), m.lines());
    assert_ne!(m.lines()[0].phase, other.lines()[0].phase);
}

#[test]
fn a_series_interpolates_and_refuses_bad_rows() {
    let s = BaseSeries::from_csv("t_s,p,q,r\n0,0,0,0\n1,0,2,0\n# a comment\n2,0,0,0\n")
        .expect("series");
    let r = s.rates(0.5);
    assert!((r.w[1] - 1.0).abs() < 1e-12 && (r.dw[1] - 2.0).abs() < 1e-12);
    assert_eq!(s.rates(5.0).w[1], 0.0);
    for (text, why) in [
        ("0,0,0,0\n", "at least two"),
        ("0,0,0,0\n0,1,1,1\n", "not after"),
        ("0,0,0\n1,0,0\n", "3 values"),
        ("0,0,0,0\n1,a,0,0\n", "not four numbers"),
        ("0,0,0,0\n1,inf,0,0\n", "not a finite"),
    ] {
        let e = BaseSeries::from_csv(text).expect_err(text).to_string();
        assert!(e.contains(why), "{text}: {e}");
    }
}

#[test]
fn the_table_holds_a_spec_and_refuses_a_file() {
    #[derive(serde::Deserialize)]
    struct T {
        profile: BaseMotion,
    }
    let t: T = toml::from_str("profile = \"sine:axis=z,f=2,deg=1\"").expect("toml");
    assert_eq!(t.profile, BaseMotion::sine(BaseAxis::Z, 2.0, 1.0));
    let e = toml::from_str::<T>("profile = \"csv:x.csv\"")
        .err()
        .expect("refused");
    assert!(e.to_string().contains("command line"), "{e}");
    let e = toml::from_str::<T>("profile = \"sine:axis=q\"")
        .err()
        .expect("refused");
    assert!(e.to_string().contains("axis"), "{e}");
}

mod rejection {
    use super::*;
    use crate::{Axis, Gains, PlantParams, ScreenParams};
    use nalgebra::Complex;

    fn s_at(hz: f64, delay_ms: f64) -> Complex<f64> {
        let l =
            crate::model::LoopModel::paper(&PlantParams::PAPER, &Gains::PAPER_TUNED).open_loop();
        let w = std::f64::consts::TAU * hz;
        1.0 / (1.0 + l.freq_response(w) * Complex::from_polar(1.0, -w * delay_ms * 1e-3))
    }

    fn run(axis: Axis, motion: &BaseMotion, delay_ms: f64) -> Disturbance {
        disturbance(
            axis,
            &PlantParams::PAPER,
            &Gains::PAPER_TUNED,
            delay_ms,
            &ScreenParams::PAPER,
            motion,
        )
        .expect("disturbance")
    }

    #[test]
    fn a_sine_of_the_base_gives_s_times_its_angle_on_its_own_axis_only() {
        let m = BaseMotion::sine(BaseAxis::Z, 2.0, 1.0);
        let d = run(Axis::Yaw, &m, 0.0);
        assert_eq!(d.acts_on, Some(Axis::Yaw));
        let j = d.jitter.expect("jitter");
        let e = s_at(2.0, 0.0).norm() * 1f64.to_radians();
        assert!((j.peak_urad - e * 1e6).abs() < 1e-6 * e * 1e6, "{j:?}");
        assert!((j.rms_urad - e * 1e6 / 2f64.sqrt()).abs() < 1e-9 * e * 1e6);
        // 3.6 m away, 30.3 cm over 480 px.
        let px = e * 360.0 / (30.3 / 480.0);
        assert!((j.peak_px - px).abs() < 1e-9 * px, "{j:?}");
        assert!(run(Axis::Pitch, &m, 0.0).jitter.is_none());
        let roll = BaseMotion::sine(BaseAxis::X, 2.0, 1.0);
        assert_eq!(run(Axis::Yaw, &roll, 0.0).acts_on, None);
        // The paper's sensitivity peak, and rejection below ~5 Hz.
        let ms = d.ms.expect("ms");
        assert!((ms - 1.47).abs() < 0.01, "{ms}");
        let bw = d.rejection_bandwidth_hz.expect("bandwidth");
        assert!((1.0..15.0).contains(&bw), "{bw}");
        assert!(d.rejection[0].db < -30.0, "{:?}", d.rejection[0]);
    }

    #[test]
    fn random_rates_give_the_integral_of_s_squared_over_their_psd() {
        let m: BaseMotion = "random:axis=y,lo=1,hi=20,rms_dps=1,seed=3"
            .parse()
            .expect("spec");
        let d = run(Axis::Pitch, &m, 5.0);
        let j = d.jitter.expect("jitter");
        // sigma^2 = integral |S|^2 Phi_rate / (2 pi f)^2 df, Phi_rate flat.
        let phi = 1f64.to_radians().powi(2) / 19.0;
        let n = 200_000;
        let df = 19.0 / f64::from(n);
        let var: f64 = (0..n)
            .map(|k| {
                let f = 1.0 + (f64::from(k) + 0.5) * df;
                s_at(f, 5.0).norm_sqr() * phi / (std::f64::consts::TAU * f).powi(2) * df
            })
            .sum();
        let want = var.sqrt() * 1e6;
        assert!(
            (j.rms_urad / want - 1.0).abs() < 0.03,
            "{} against {want}",
            j.rms_urad
        );
        assert!(
            j.peak_urad > j.rms_urad && j.peak_urad < 5.0 * j.rms_urad,
            "{j:?}"
        );
    }

    #[test]
    fn the_peak_of_lines_far_apart_is_sampled_finely_and_never_below_the_rms() {
        // 0.1 Hz at 1 deg and 500 Hz at 0.1 deg: the loop rejects the slow
        // line and passes the fast one (|S| ~ 1), which alone swings by
        // its whole amplitude; the peak of the sum is at least that.
        let m: BaseMotion = "sines:axis=z,f=0.1;500,deg=1;0.1".parse().expect("spec");
        let d = run(Axis::Yaw, &m, 0.0);
        let j = d.jitter.expect("jitter");
        let fast = s_at(500.0, 0.0).norm() * 0.1f64.to_radians() * 1e6;
        let slow = s_at(0.1, 0.0).norm() * 1f64.to_radians() * 1e6;
        assert!(j.peak_urad >= j.rms_urad, "{j:?}");
        assert!(j.peak_urad >= fast * 0.999, "{j:?} against {fast}");
        assert!(j.peak_urad <= (fast + slow) * 1.000_001, "{j:?}");
    }

    #[test]
    fn a_base_frequency_too_low_to_be_a_vibration_is_refused_with_a_reason() {
        for spec in [
            "sine:axis=z,f=1e-300,deg=45",
            "sines:axis=z,f=1e-5;2,deg=1;1",
        ] {
            let e = spec.parse::<BaseMotion>().expect_err(spec).to_string();
            assert!(e.contains("0.001 Hz"), "{spec}: {e}");
        }
        // Lines too far apart for their peak to be sampled.
        let e = "sines:axis=z,f=0.01;1000,deg=1;1"
            .parse::<BaseMotion>()
            .expect_err("too wide")
            .to_string();
        assert!(e.contains("apart"), "{e}");
    }

    #[test]
    fn an_unstable_loop_has_no_jitter_and_bad_profiles_are_refused() {
        let m = BaseMotion::sine(BaseAxis::Z, 2.0, 1.0);
        let d = run(Axis::Yaw, &m, 50.0);
        assert_eq!((d.jitter, d.ms), (None, None));
        let bad = BaseMotion::sine(BaseAxis::Z, -1.0, 1.0);
        assert!(
            disturbance(
                Axis::Yaw,
                &PlantParams::PAPER,
                &Gains::PAPER_TUNED,
                0.0,
                &ScreenParams::PAPER,
                &bad
            )
            .is_err()
        );
    }
}

#[test]
fn the_parameter_files_base_table_reads_and_refuses_with_its_place() {
    use crate::params::{Config, PAPER_TOML};
    let text =
        format!("{PAPER_TOML}\n[base]\nprofile = \"sine:axis=z,f=2,deg=1\"\nfeedforward = true\n");
    let c = Config::from_toml(&text, "base.toml").expect("config");
    assert_eq!(c.base.profile, BaseMotion::sine(BaseAxis::Z, 2.0, 1.0));
    assert!(c.base.feedforward);
    assert_eq!(
        Config::from_toml(PAPER_TOML, "paper").expect("paper").base,
        BaseParams::default()
    );
    for (table, why) in [
        ("[base]\nprofile = \"sine:axis=z,f=2\"\n", "missing `deg`"),
        ("[base]\nprofile = \"csv:imu.csv\"\n", "command line"),
        ("[base]\nprofle = \"still\"\n", "unknown field"),
    ] {
        let e = Config::from_toml(&format!("{PAPER_TOML}\n{table}"), "base.toml")
            .expect_err(table)
            .to_string();
        assert!(e.contains(why) && e.contains("base"), "{table}: {e}");
    }
}
