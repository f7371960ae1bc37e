use super::*;

fn paper() -> PlantParams {
    PlantParams::PAPER
}

fn rules(v: &Verdict) -> Vec<&str> {
    v.violations.iter().map(|v| v.rule.as_str()).collect()
}

fn violation<'a>(v: &'a Verdict, rule: &str) -> &'a Violation {
    v.violations
        .iter()
        .find(|x| x.rule == rule)
        .unwrap_or_else(|| panic!("no {rule} in {v:?}"))
}

#[test]
fn the_papers_tuned_gains_pass_without_delay() {
    let g = Gains::PAPER_TUNED;
    let v = check(&GuardParams::default(), &paper(), Some(&g), &g, 0.0).expect("check");
    assert!(v.ok, "{v:?}");
    assert_eq!(v.error(), None);
    let ms = v.ms.expect("ms");
    assert!((ms - 1.47).abs() < 0.01, "{ms}");
    let dm = v.delay_left_ms.expect("delay margin");
    assert!((dm - 11.39).abs() < 0.01, "{dm}");
}

#[test]
fn a_delay_past_the_delay_margin_is_unstable() {
    let g = Gains::PAPER_TUNED;
    let v = check(&GuardParams::default(), &paper(), None, &g, 33.0).expect("check");
    assert!(!v.ok);
    let s = violation(&v, "stable");
    assert_eq!(s.value, 2.0);
    assert!(s.message.contains("unstable with 33.0 ms"), "{}", s.message);
    assert_eq!(v.ms, None);
}

#[test]
fn too_little_delay_in_hand_is_refused_with_the_numbers() {
    let g = Gains::PAPER_TUNED;
    let v = check(&GuardParams::default(), &paper(), None, &g, 8.0).expect("check");
    let d = violation(&v, "min_delay_margin_ms");
    assert!((d.value - 3.39).abs() < 0.01, "{d:?}");
    assert_eq!(d.limit, 5.0);
    let e = v.error().expect("refused");
    assert!(e.starts_with("guard: "), "{e}");
    assert!(e.contains("delay margin 3.4 ms < 5"), "{e}");
}

#[test]
fn the_hardware_gains_break_the_phase_margin_and_the_sensitivity_peak() {
    let g = Gains::PAPER_HARDWARE;
    let v = check(&GuardParams::default(), &paper(), None, &g, 0.0).expect("check");
    let pm = violation(&v, "min_pm_deg");
    assert!((pm.value - 17.85).abs() < 0.01, "{pm:?}");
    let want = format!("PM {:.1} deg < 45", pm.value);
    assert!(v.error().expect("refused").contains(&want), "{v:?}");
    let ms = violation(&v, "max_ms");
    assert!(ms.value > 2.0, "{ms:?}");
}

#[test]
fn a_gain_margin_below_the_floor_is_refused() {
    // Three times the proportional and derivative action: still stable,
    // but the gain margin drops by 20 log10(3) = 9.5 dB at most.
    let g = Gains::PAPER_TUNED;
    let hot = Gains {
        kp: 3.0 * g.kp,
        ki: 3.0 * g.ki,
        kd: 3.0 * g.kd,
        ..g
    };
    let v = check(&GuardParams::default(), &paper(), None, &hot, 0.0).expect("check");
    let gm = violation(&v, "min_gm_db");
    assert!(
        (gm.value - (14.05 - 20.0 * 3f64.log10())).abs() < 0.02,
        "{gm:?}"
    );
    assert!(v.stable);
}

#[test]
fn large_steps_in_a_gain_are_refused_each_by_name() {
    let g = Gains::PAPER_TUNED;
    let to = Gains {
        kp: g.kp * 2.5,
        kd: g.kd / 2.5,
        ..g
    };
    let v = check(&GuardParams::default(), &paper(), Some(&g), &to, 0.0).expect("check");
    let ratios: Vec<&Violation> = v
        .violations
        .iter()
        .filter(|x| x.rule == "max_ratio")
        .collect();
    assert_eq!(ratios.len(), 2, "{v:?}");
    assert!(
        ratios[0].message.starts_with("kp 0.0375 -> "),
        "{:?}",
        ratios[0]
    );
    assert!((ratios[0].value - 2.5).abs() < 1e-12);
    assert!(ratios[1].message.starts_with("kd "), "{:?}", ratios[1]);
    // Switching the integral off is an unbounded step; JSON still reads it.
    let off = Gains { ki: 0.0, ..g };
    let v = check(&GuardParams::default(), &paper(), Some(&g), &off, 0.0).expect("check");
    let r = violation(&v, "max_ratio");
    assert_eq!(r.value, f64::MAX);
    assert!(r.message.contains("switched on or off"), "{}", r.message);
    assert!(
        serde_json::to_string(&v)
            .expect("json")
            .contains("max_ratio")
    );
    // With no limit the same step passes that rule.
    let free = GuardParams {
        max_ratio: f64::INFINITY,
        ..GuardParams::default()
    };
    let v = check(&free, &paper(), Some(&g), &off, 0.0).expect("check");
    assert!(!rules(&v).contains(&"max_ratio"), "{v:?}");
}

#[test]
fn the_rate_rule_admits_its_count_in_any_second() {
    let mut r = RateLimit::new();
    assert!(r.admit(10.0, 2.0).is_ok());
    assert!(r.admit(10.4, 2.0).is_ok());
    let refused = r.admit(10.9, 2.0).expect_err("third within 1 s");
    assert_eq!(refused.rule, "max_changes_per_s");
    assert_eq!(refused.message, "3 changes within 1 s > 2");
    // The refused change was not counted: at 11.0 the first has left.
    assert!(r.admit(11.0, 2.0).is_ok());
    assert!(r.admit(11.3, 2.0).is_err());
    assert!(r.admit(12.5, 2.0).is_ok());
    let mut free = RateLimit::new();
    for i in 0..1000 {
        assert!(free.admit(f64::from(i) * 1e-3, f64::INFINITY).is_ok());
    }
}

#[test]
fn a_rate_below_one_a_second_admits_one_change_per_its_period() {
    // Half a change a second: one change in any 2 s, not none for ever.
    let mut r = RateLimit::new();
    assert!(r.admit(10.0, 0.5).is_ok());
    let refused = r.admit(11.5, 0.5).expect_err("second within 2 s");
    assert_eq!(refused.rule, "max_changes_per_s");
    assert_eq!(refused.message, "2 changes within 2 s > 1");
    assert!(r.admit(12.0, 0.5).is_ok());
    // A tenth: one in any 10 s.
    let mut r = RateLimit::new();
    assert!(r.admit(0.0, 0.1).is_ok());
    assert!(r.admit(9.9, 0.1).is_err());
    assert!(r.admit(10.0, 0.1).is_ok());
}

#[test]
fn the_rate_rule_can_be_asked_without_counting() {
    let mut r = RateLimit::new();
    assert!(r.admit(0.0, 1.0).is_ok());
    let refused = r.check(0.5, 1.0).expect_err("within the second");
    assert_eq!(refused.message, "2 changes within 1 s > 1");
    assert!(r.check(1.0, 1.0).is_ok());
    // Asking counted nothing: the change at 1.0 is still admitted.
    assert!(r.admit(1.0, 1.0).is_ok());
}

#[test]
fn bad_limits_and_inputs_are_refused() {
    let g = Gains::PAPER_TUNED;
    for (params, key) in [
        (
            GuardParams {
                max_ms: 1.0,
                ..GuardParams::default()
            },
            "max_ms",
        ),
        (
            GuardParams {
                min_pm_deg: f64::NAN,
                ..GuardParams::default()
            },
            "min_pm_deg",
        ),
        (
            GuardParams {
                max_ratio: 0.5,
                ..GuardParams::default()
            },
            "max_ratio",
        ),
        (
            GuardParams {
                max_changes_per_s: 0.0,
                ..GuardParams::default()
            },
            "max_changes_per_s",
        ),
    ] {
        let e = params.validate().expect_err(key);
        assert_eq!(e.key, key);
        assert!(check(&params, &paper(), None, &g, 0.0).is_err());
    }
    let nan = Gains { kp: f64::NAN, ..g };
    assert!(check(&GuardParams::default(), &paper(), None, &nan, 0.0).is_err());
    assert!(check(&GuardParams::default(), &paper(), None, &g, -1.0).is_err());
}

#[test]
fn what_it_covers() {
    let mut p = GuardParams::default();
    assert!(p.covers(Target::Hardware) && !p.covers(Target::Twin));
    p.applies_to = AppliesTo::All;
    assert!(p.covers(Target::Twin));
    p.applies_to = AppliesTo::None;
    assert!(!p.covers(Target::Hardware));
}

#[test]
fn the_table_reads_from_toml_with_defaults() {
    let p: GuardParams =
        toml::from_str("min_pm_deg = 50\napplies_to = \"all\"\nmax_ratio = inf").expect("toml");
    assert_eq!(p.min_pm_deg, 50.0);
    assert_eq!(p.applies_to, AppliesTo::All);
    assert_eq!(p.max_ratio, f64::INFINITY);
    assert_eq!(p.min_gm_db, 6.0);
    assert!(toml::from_str::<GuardParams>("min_pm = 50").is_err());
}

#[test]
fn the_tuning_guides_guard_table_is_the_defaults() {
    let guide = include_str!("../../../docs/tuning.md");
    let at = guide
        .find("[guard]\n")
        .expect("the [guard] example in docs/tuning.md");
    let end = at + guide[at..].find("```").expect("its end");
    #[derive(serde::Deserialize)]
    struct File {
        guard: GuardParams,
    }
    let file: File = toml::from_str(&guide[at..end]).expect("a valid [guard] table");
    assert_eq!(file.guard, GuardParams::default());
}

fn uncertain() -> Uncertain {
    // J known to 8 %, the delay to 1.5 ms.
    Uncertain {
        std: PlantStd {
            j_kg_m2: Some(0.08 * paper().j_kg_m2),
            ..PlantStd::default()
        },
        delay_std_ms: 1.5,
    }
}

#[test]
fn a_robust_guard_refuses_a_change_too_many_units_cannot_keep_and_names_the_worst() {
    let g = Gains::PAPER_TUNED;
    let robust = GuardParams {
        robust: true,
        robust_samples: 200,
        ..GuardParams::default()
    };
    // With 2 ms the nominal plant keeps PM 45 deg (49.8).
    let nominal = check(&robust, &paper(), None, &g, 2.0).expect("check");
    assert!(nominal.ok, "{nominal:?}");
    assert!(nominal.units.is_none());
    // Not robust, or nothing uncertain: the nominal verdict.
    let off = check_units(
        &GuardParams::default(),
        &paper(),
        &uncertain(),
        None,
        &g,
        2.0,
    )
    .expect("check");
    assert_eq!(off, nominal);
    let exact =
        check_units(&robust, &paper(), &Uncertain::default(), None, &g, 2.0).expect("check");
    assert_eq!(exact, nominal);
    // Over the units: too many fall below 45 deg.
    let v = check_units(&robust, &paper(), &uncertain(), None, &g, 2.0).expect("check");
    assert!(!v.ok, "{v:?}");
    let pm = violation(&v, "min_pm_deg");
    assert!(pm.value < 45.0 && pm.limit == 45.0, "{pm:?}");
    assert!(
        pm.message.contains("of 200 units the data allows"),
        "{}",
        pm.message
    );
    assert!(
        pm.message.contains("j_kg_m2") && pm.message.contains("delay_ms"),
        "{}",
        pm.message
    );
    let units = v.units.as_ref().expect("units");
    assert_eq!(units.samples, 200);
    assert!(units.worst.phase_margin_deg.expect("pm") <= pm.value);
    // The value is the unit at the 5 % point: at least 95 % of the units
    // are above it, and fewer than 95 % are above 45 deg.
    let req = uncertainty::Request {
        confidence: 0.95,
        samples: 200,
        seed: 1,
        delay_std_ms: 1.5,
    };
    let drawn = uncertainty::units(&paper(), &uncertain().std, 2.0, &req).expect("units");
    let pms: Vec<f64> = drawn
        .iter()
        .map(|u| {
            check(&GuardParams::default(), &u.params, None, &g, u.delay_ms)
                .expect("check")
                .margins
                .phase_margin_deg
                .expect("pm")
        })
        .collect();
    let above = |x: f64| pms.iter().filter(|&&p| p >= x).count();
    assert!(above(pm.value) >= 190, "{}", above(pm.value));
    assert!(above(45.0) < 190, "{}", above(45.0));
    // A gentler change keeps the rules for the units.
    let gentle = Gains {
        kp: 0.6 * g.kp,
        ki: 0.6 * g.ki,
        kd: 0.6 * g.kd,
        n: g.n,
    };
    let v = check_units(&robust, &paper(), &uncertain(), None, &gentle, 2.0).expect("check");
    assert!(v.ok, "{v:?}");
    assert!(v.units.is_some());
}

#[test]
fn a_robust_guard_with_a_silly_confidence_or_sample_count_is_refused() {
    for (p, key) in [
        (
            GuardParams {
                robust_confidence: 1.0,
                ..GuardParams::default()
            },
            "robust_confidence",
        ),
        (
            GuardParams {
                robust_samples: 1_000_000,
                ..GuardParams::default()
            },
            "robust_samples",
        ),
    ] {
        let e = p.validate().expect_err(key);
        assert_eq!(e.key, key);
    }
}
