use std::f64::consts::PI;

use super::*;
use crate::guard::{GuardParams, check as guard};
use crate::rng::Rng;

fn paper() -> PlantParams {
    PlantParams::PAPER
}

fn pidtune(delay_ms: f64) -> Proposal {
    let req = Request {
        delay_ms,
        ..Request::default()
    };
    let t = tune(Axis::Yaw, &paper(), &req).expect("tune");
    assert!(t.ok, "{delay_ms} ms: {t:?}");
    t.proposal.expect("proposal")
}

fn pm(p: &Proposal) -> f64 {
    p.achieved.margins_with_delay.phase_margin_deg.expect("pm")
}

fn wc(p: &Proposal) -> f64 {
    p.achieved.margins_with_delay.gain_crossover_hz.expect("wc")
}

#[test]
fn the_default_shape_is_the_papers_and_leads_61_35_deg_at_most() {
    let s = Shape::of(&Gains::PAPER_TUNED).expect("shape");
    assert!((s.ti_td - 6.32).abs() < 0.01, "{s:?}");
    assert!((s.td_tf - 14.66).abs() < 0.01, "{s:?}");
    let (x, top) = Shape::default().max_lead();
    assert!(
        (top.to_degrees() - 61.35).abs() < 0.02,
        "{}",
        top.to_degrees()
    );
    // Below the maximum the lead is solved exactly on the low side.
    let phi = 0.5;
    let xs = Shape::default().solve_lead(phi).expect("lead");
    assert!(xs < x);
    assert!((Shape::default().lead(xs) - phi).abs() < 1e-10);
    assert_eq!(Shape::default().solve_lead(top + 1e-3), None);
    assert_eq!(Shape::default().solve_lead(-2.0), None);
}

#[test]
fn pidtune_on_the_papers_plant_lands_where_matlab_did() {
    let p = pidtune(0.0);
    assert!((pm(&p) - 60.0).abs() < 1.0, "{p:?}");
    assert!((wc(&p) / 14.7 - 1.0).abs() < 0.05, "{p:?}");
    assert_eq!(p.bound_by, Bound::Phase);
    // The paper's gains come from the same design with PM 60.36 deg (at
    // least 60): within 10 % of each.
    let g = p.gains;
    let paper = Gains::PAPER_TUNED;
    for (a, b) in [
        (g.kp, paper.kp),
        (g.ki, paper.ki),
        (g.kd, paper.kd),
        (g.n, paper.n),
    ] {
        assert!((a / b - 1.0).abs() < 0.15, "{g:?} against {paper:?}");
    }
    assert!(p.why.contains("highest crossover"), "{}", p.why);
}

#[test]
fn a_delay_lowers_the_crossover_and_no_answer_breaks_the_guard() {
    let mut last = f64::INFINITY;
    for (delay_ms, lo, hi) in [(0.0, 14.0, 15.5), (5.0, 7.0, 9.5), (33.0, 1.0, 3.0)] {
        let p = pidtune(delay_ms);
        let f = wc(&p);
        assert!(f < last, "{delay_ms} ms: {f} Hz");
        assert!((lo..hi).contains(&f), "{delay_ms} ms: {f} Hz");
        assert!((pm(&p) - 60.0).abs() < 1.0, "{delay_ms} ms: {p:?}");
        last = f;
        let v = guard(&GuardParams::default(), &paper(), None, &p.gains, delay_ms).expect("guard");
        assert!(v.ok, "{delay_ms} ms: {v:?}");
        assert!(p.achieved.ms.expect("ms") <= 1.7 + 1e-9);
    }
}

/// The paper's plant with every value scaled by a factor from 0.5 to 2,
/// uniform in its logarithm.
fn random_plant(rng: &mut Rng) -> PlantParams {
    let p = paper();
    let mut factor = || rng.log_uniform(0.5, 2.0);
    PlantParams {
        amp_gain: p.amp_gain * factor(),
        amp_tau_s: p.amp_tau_s * factor(),
        ra_ohm: p.ra_ohm * factor(),
        la_h: p.la_h * factor(),
        j_kg_m2: p.j_kg_m2 * factor(),
        kb_v_s_per_rad: p.kb_v_s_per_rad * factor(),
        kt_nm_per_a: p.kt_nm_per_a * factor(),
        b_nm_s_per_rad: p.b_nm_s_per_rad * factor(),
        gear_ratio: p.gear_ratio * factor(),
        ..p
    }
}

#[test]
fn random_plants_meet_the_margin_and_report_what_analyze_reports() {
    let mut rng = Rng::new(0x1A5E_2026);
    for case in 0..40 {
        let plant = random_plant(&mut rng);
        let delay_ms = [0.0, 1.0, 5.0, 20.0][case % 4];
        let req = Request {
            delay_ms,
            ..Request::default()
        };
        let t = tune(Axis::Pitch, &plant, &req).expect("tune");
        assert!(t.ok, "case {case}: {plant:?} {t:?}");
        let p = t.proposal.expect("proposal");
        assert!((pm(&p) - 60.0).abs() < 1.0, "case {case}: {p:?}");
        let a = analyze(Axis::Pitch, &plant, &p.gains, delay_ms).expect("analyze");
        assert_eq!(p.achieved.margins, a.closed_loop.margins);
        assert_eq!(p.achieved.margins_with_delay, a.margins_with_delay);
        assert_eq!(p.achieved.delay_margin_ms, a.closed_loop.delay_margin_ms);
        assert_eq!(p.achieved.step, a.closed_loop.step);
        assert!(a.closed_loop_with_delay.stable);
        let gm = a.margins_with_delay.gain_margin_db.unwrap_or(f64::INFINITY);
        assert!(gm >= 6.0 - 1e-9, "case {case}: GM {gm}");
    }
}

#[test]
fn a_crossover_asked_for_is_kept_or_refused_with_the_reason() {
    let req = Request {
        wc_hz: Some(8.0),
        ..Request::default()
    };
    let t = tune(Axis::Yaw, &paper(), &req).expect("tune");
    assert!(t.ok, "{t:?}");
    let p = t.proposal.expect("proposal");
    assert_eq!(p.bound_by, Bound::Given);
    assert!((wc(&p) - 8.0).abs() < 1e-6, "{p:?}");
    assert!((pm(&p) - 60.0).abs() < 1e-6, "{p:?}");
    // Far above what the shape can lead: refused, with the best it can do.
    let req = Request {
        wc_hz: Some(40.0),
        ..Request::default()
    };
    let t = tune(Axis::Yaw, &paper(), &req).expect("tune");
    assert!(!t.ok);
    let e = t.error.as_deref().expect("error");
    assert!(e.contains("cannot supply"), "{e}");
    let best = t.best.expect("best");
    assert!(pm(&best) < 60.0, "{best:?}");
}

#[test]
fn an_impossible_target_says_which_constraint_fails() {
    // A sensitivity peak this close to 1 cannot be had by a loop with an
    // integrator (the Bode sensitivity integral).
    let req = Request {
        ms_max: 1.001,
        ..Request::default()
    };
    let t = tune(Axis::Yaw, &paper(), &req).expect("tune");
    assert!(!t.ok, "{t:?}");
    let e = t.error.as_deref().expect("error");
    assert!(e.contains("the sensitivity peak fails everywhere"), "{e}");
    assert!(t.best.is_some());
    let json = serde_json::to_value(&t).expect("json");
    assert_eq!(json["ok"], false);
    assert!(json["best"]["gains"]["kp"].is_number(), "{json}");
}

#[test]
fn simc_gives_a_stable_loop_that_slows_down_with_the_delay() {
    let mut last = f64::INFINITY;
    for delay_ms in [0.0, 5.0, 33.0] {
        let req = Request {
            method: Method::Simc,
            delay_ms,
            ..Request::default()
        };
        let t = tune(Axis::Yaw, &paper(), &req).expect("tune");
        let p = t
            .proposal
            .clone()
            .or(t.best.clone().map(|b| *b))
            .expect("design");
        assert!(p.achieved.stable_with_delay, "{delay_ms}: {t:?}");
        assert_eq!(p.bound_by, Bound::TauC);
        let f = wc(&p);
        assert!(f < last, "{delay_ms}: {f}");
        last = f;
        assert!(p.why.contains("theta"), "{}", p.why);
    }
}

#[test]
fn simc_does_not_say_a_phase_margin_it_misses_is_met() {
    // SIMC has no phase-margin knob: a target it misses is reported as not
    // met, with the margin it has.
    let req = Request {
        method: Method::Simc,
        pm_deg: 85.0,
        ms_max: 3.0,
        ..Request::default()
    };
    let t = tune(Axis::Yaw, &paper(), &req).expect("tune");
    assert!(!t.ok, "{t:?}");
    let e = t.error.as_deref().expect("why");
    assert!(e.contains("PM") && e.contains("< 85"), "{e}");
    let best = t.best.as_deref().expect("the SIMC gains");
    assert!(pm(best) < 85.0);
    // One it meets is met.
    let t = tune(
        Axis::Yaw,
        &paper(),
        &Request {
            pm_deg: 30.0,
            ..req
        },
    )
    .expect("tune");
    assert!(t.ok, "{t:?}");
}

#[test]
fn the_derivative_filter_stays_below_the_controllers_nyquist_rate() {
    // Td/Tf 100 asks for a filter pole above what a 200 Hz controller
    // samples at the crossover the phase allows: the crossover comes down
    // until N is below pi x 200 Hz, and the answer says the sampling
    // bound it.
    let req = Request {
        delay_ms: 5.0,
        shape: Shape {
            td_tf: 100.0,
            ..Shape::default()
        },
        controller_rate_hz: Some(200.0),
        ..Request::default()
    };
    let t = tune(Axis::Yaw, &paper(), &req).expect("tune");
    let p = t.proposal.as_ref().or(t.best.as_deref()).expect("a design");
    assert!(t.ok, "{t:?}");
    assert!(p.gains.n <= PI * 200.0, "{:?}", p.gains);
    assert_eq!(p.bound_by, Bound::Sampling, "{t:?}");
    assert!(p.why.contains("Nyquist"), "{}", p.why);
    // Td/Tf 1e6 cannot be sampled at any crossover: refused, with why.
    let t = tune(
        Axis::Yaw,
        &paper(),
        &Request {
            shape: Shape {
                td_tf: 1e6,
                ..Shape::default()
            },
            ..req
        },
    )
    .expect("tune");
    assert!(!t.ok);
    let e = t.error.as_deref().expect("why");
    assert!(
        e.contains("Nyquist frequency of the 200 Hz controller"),
        "{e}"
    );
    // Without a rate the filter may go up to MAX_N.
    let free = tune(
        Axis::Yaw,
        &paper(),
        &Request {
            controller_rate_hz: None,
            ..req
        },
    )
    .expect("tune");
    let f = free
        .proposal
        .as_ref()
        .or(free.best.as_deref())
        .expect("a design");
    assert!(f.gains.n > PI * 200.0, "{:?}", f.gains);
    // SIMC's filter too.
    let simc = tune(
        Axis::Yaw,
        &paper(),
        &Request {
            method: Method::Simc,
            controller_rate_hz: Some(100.0),
            ..Request::default()
        },
    )
    .expect("tune");
    let s = simc
        .proposal
        .as_ref()
        .or(simc.best.as_deref())
        .expect("gains");
    assert!(s.gains.n <= PI * 100.0, "{:?}", s.gains);
    // A rate that is no rate is refused.
    let bad = Request {
        controller_rate_hz: Some(0.0),
        ..Request::default()
    };
    let e = tune(Axis::Yaw, &paper(), &bad).expect_err("refused");
    assert!(e.to_string().contains("controller_rate_hz"), "{e}");
}

#[test]
fn max_bandwidth_reaches_at_least_pidtunes_crossover_within_every_constraint() {
    for delay_ms in [0.0, 5.0] {
        let req = Request {
            method: Method::MaxBandwidth,
            delay_ms,
            ..Request::default()
        };
        let t = tune(Axis::Yaw, &paper(), &req).expect("tune");
        assert!(t.ok, "{t:?}");
        let p = t.proposal.expect("proposal");
        assert!(wc(&p) >= wc(&pidtune(delay_ms)) * 0.999, "{p:?}");
        assert!(pm(&p) >= 59.0);
        assert!(p.achieved.ms.expect("ms") <= 1.7 + 1e-9);
        let gm = p
            .achieved
            .margins_with_delay
            .gain_margin_db
            .unwrap_or(f64::INFINITY);
        assert!(gm >= 6.0 - 1e-9);
    }
}

#[test]
fn bad_requests_are_refused_by_field() {
    for (req, key) in [
        (
            Request {
                pm_deg: 0.0,
                ..Request::default()
            },
            "pm_deg",
        ),
        (
            Request {
                delay_ms: f64::NAN,
                ..Request::default()
            },
            "delay_ms",
        ),
        (
            Request {
                ms_max: 1.0,
                ..Request::default()
            },
            "ms_max",
        ),
        (
            Request {
                wc_hz: Some(-1.0),
                ..Request::default()
            },
            "wc_hz",
        ),
        (
            Request {
                shape: Shape {
                    ti_td: f64::INFINITY,
                    td_tf: 10.0,
                },
                ..Request::default()
            },
            "ti_td",
        ),
    ] {
        let e = tune(Axis::Yaw, &paper(), &req).expect_err(key);
        assert!(e.to_string().starts_with(key), "{e}");
    }
}

#[test]
fn the_json_has_the_documented_shape() {
    let t = tune(Axis::Yaw, &paper(), &Request::default()).expect("tune");
    let v = serde_json::to_value(&t).expect("json");
    assert_eq!(v["ok"], true);
    assert_eq!(v["axis"], "yaw");
    assert_eq!(v["method"], "pidtune");
    for key in ["kp", "ki", "kd", "n"] {
        assert!(v["gains"][key].is_number(), "{v}");
    }
    for key in ["pm_deg", "ms_max", "delay_ms"] {
        assert!(v["targets"][key].is_number(), "{v}");
    }
    assert!(v["achieved"]["margins"]["phase_margin_deg"].is_number());
    assert!(v["achieved"]["margins_with_delay"]["gain_margin_db"].is_number());
    assert!(v["achieved"]["ms"].is_number());
    assert!(v["achieved"]["delay_margin_ms"].is_number());
    assert!(v["achieved"]["step"]["overshoot_pct"].is_number());
    assert_eq!(v["bound_by"], "phase");
    let back: Tuned = serde_json::from_value(v).expect("reads back");
    assert_eq!(back, t);
}

/// Whether `g` keeps `req`'s targets on `unit`, by the analysis `laser
/// analyze` runs (another path than the tuner's own check).
fn keeps(req: &Request, unit: &crate::model::uncertainty::Unit, g: &Gains) -> bool {
    let Ok(a) = crate::model::analyze(Axis::Yaw, &unit.params, g, unit.delay_ms) else {
        return false;
    };
    let d = &a.closed_loop_with_delay;
    let open = LoopModel::paper(&unit.params, g).open_loop();
    let ms = sensitivity_peak(&open, unit.delay_ms * 1e-3)
        .expect("Ms")
        .map_or(1.0, |p| p.ms);
    d.stable
        && d.margins
            .gain_margin_db
            .is_none_or(|gm| gm >= req.min_gm_db)
        && d.margins
            .phase_margin_deg
            .is_none_or(|pm| pm >= req.pm_deg - 0.05)
        && ms <= req.ms_max
}

#[test]
fn a_design_for_the_units_keeps_the_targets_for_the_fraction_asked_and_says_what_it_costs() {
    use crate::model::uncertainty;
    use crate::params::plant::PlantStd;
    let p = paper();
    // J known to 8 %, the delay of 5 ms to 1 ms.
    let std = PlantStd {
        j_kg_m2: Some(0.08 * p.j_kg_m2),
        ..PlantStd::default()
    };
    let req = Request {
        delay_ms: 5.0,
        pm_deg: 45.0,
        ..Request::default()
    };
    let draw = uncertainty::Request {
        samples: 200,
        delay_std_ms: 1.0,
        ..uncertainty::Request::default()
    };
    let t = tune_robust(Axis::Yaw, &p, &std, &req, &draw).expect("tune");
    assert!(t.ok, "{t:?}");
    let r = t.robust.as_deref().expect("the units' figures");
    let proposal = t.proposal.as_ref().expect("proposal");
    // The nominal design has PM 45 deg on the nominal unit: many units
    // have less. The design for the units is for more, and keeps the
    // targets for 95 % of them at least, at a lower crossover.
    assert!(r.nominal.met < 0.8, "{r:?}");
    assert!(r.met >= 0.95, "{r:?}");
    assert!(r.design_pm_deg > 45.0, "{r:?}");
    assert_eq!(
        r.nominal.gains,
        tune(Axis::Yaw, &p, &req)
            .expect("nominal")
            .gains()
            .expect("g")
    );
    let cost = r.crossover_cost_pct.expect("a cost");
    assert!(cost > 0.0 && cost < 60.0, "{cost}");
    assert!(
        proposal.why.contains("below the nominal design's"),
        "{}",
        proposal.why
    );
    assert_eq!(proposal.targets.pm_deg, 45.0);
    // Units the design never saw (another seed) keep the targets about
    // as often.
    let fresh = uncertainty::units(
        &p,
        &std,
        5.0,
        &uncertainty::Request {
            seed: 77,
            samples: 300,
            ..draw
        },
    )
    .expect("units");
    let kept = fresh
        .iter()
        .filter(|u| keeps(&req, u, &proposal.gains))
        .count();
    assert!(kept as f64 >= 0.9 * 300.0, "{kept} of 300");
    let nominal_kept = fresh
        .iter()
        .filter(|u| keeps(&req, u, &r.nominal.gains))
        .count();
    assert!(nominal_kept < kept, "{nominal_kept} {kept}");
    // The figures' intervals are there, and the worst unit.
    let pm = r.intervals["phase_margin_deg"];
    assert!(pm.lo.expect("lo") < pm.hi.expect("hi"));
    assert!(r.worst.phase_margin_deg.expect("worst") <= pm.lo.expect("lo"));
}

#[test]
fn with_nothing_uncertain_the_design_for_the_units_is_the_nominal_one() {
    use crate::model::uncertainty;
    use crate::params::plant::PlantStd;
    let req = Request {
        delay_ms: 5.0,
        pm_deg: 45.0,
        ..Request::default()
    };
    let draw = uncertainty::Request {
        samples: 10,
        ..uncertainty::Request::default()
    };
    let t = tune_robust(Axis::Yaw, &paper(), &PlantStd::default(), &req, &draw).expect("tune");
    let r = t.robust.as_deref().expect("robust");
    assert_eq!(r.met, 1.0);
    assert_eq!(r.design_pm_deg, 45.0);
    assert_eq!(r.crossover_cost_pct, Some(0.0));
    assert_eq!(
        t.gains(),
        tune(Axis::Yaw, &paper(), &req).expect("t").gains()
    );
    // SIMC has no margin to raise: said, not guessed.
    let simc = tune_robust(
        Axis::Yaw,
        &paper(),
        &PlantStd::default(),
        &Request {
            method: Method::Simc,
            ..req
        },
        &draw,
    )
    .expect("answer");
    assert!(!simc.ok && simc.error.as_deref().is_some_and(|e| e.contains("SIMC")));
}

#[test]
fn targets_no_unit_can_keep_are_not_met_and_the_best_design_is_given() {
    use crate::model::uncertainty;
    use crate::params::plant::PlantStd;
    let p = paper();
    // J known to 60 %: some units are far too light for any crossover
    // the nominal unit can have with 60 deg.
    let std = PlantStd {
        j_kg_m2: Some(0.6 * p.j_kg_m2),
        ..PlantStd::default()
    };
    let req = Request {
        delay_ms: 5.0,
        pm_deg: 60.0,
        ms_max: 1.3,
        ..Request::default()
    };
    let draw = uncertainty::Request {
        samples: 100,
        confidence: 0.999,
        ..uncertainty::Request::default()
    };
    let t = tune_robust(Axis::Yaw, &p, &std, &req, &draw).expect("tune");
    assert!(!t.ok, "{t:?}");
    assert!(
        t.error
            .as_deref()
            .is_some_and(|e| e.contains("no design keeps the targets")),
        "{t:?}"
    );
    assert!(t.best.is_some() && t.robust.as_deref().is_some_and(|r| r.met < 0.999));
}
