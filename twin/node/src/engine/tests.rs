use std::sync::mpsc::sync_channel;

use super::*;
use laser_bus::RefusalKind;
use twin::sim::Profile;

fn paper() -> Config {
    Config::from_toml(twin::params::PAPER_TOML, "paper").expect("paper")
}

fn engine_with(config: &Config, rate_hz: f64, capacity: usize) -> (Engine, Receiver<StateMsg>) {
    let sim = Sim::new(config).expect("sim");
    let (tx, rx) = sync_channel(capacity);
    (
        Engine::new(sim, rate_hz, Mode::Running, Duration::ZERO, tx),
        rx,
    )
}

fn engine(rate_hz: f64, capacity: usize) -> (Engine, Receiver<StateMsg>) {
    engine_with(&paper(), rate_hz, capacity)
}

fn ms(v: u64) -> Duration {
    Duration::from_millis(v)
}

/// Applies `request` at `now` and returns the loop's answer.
fn ask(e: &mut Engine, request: Request, now: Duration) -> Outcome {
    let (control, _ticket, answer) = Control::new(request);
    e.apply(control, now);
    answer.try_recv().expect("an answer")
}

#[test]
fn states_are_published_on_the_sim_time_grid_without_gaps() {
    let (mut e, rx) = engine(200.0, 1000);
    for t in (0..1000).step_by(3).chain([1000]) {
        e.advance(ms(t));
    }
    let msgs: Vec<StateMsg> = rx.try_iter().collect();
    assert_eq!(msgs.len(), 200, "one second at 200 Hz");
    for (i, m) in msgs.iter().enumerate() {
        assert_eq!(m.seq, i as u64);
        assert!((m.t_s - 0.005 * (i + 1) as f64).abs() < 1e-9, "{}", m.t_s);
    }
}

#[test]
fn pause_stops_the_clock_and_step_once_advances_by_hand() {
    let (mut e, rx) = engine(1000.0, 1000);
    e.advance(ms(10));
    let paused = ask(&mut e, Request::Run(RunAction::Pause, None), ms(10)).expect("ok");
    e.advance(ms(500));
    assert_eq!((paused.mode, paused.step), (Mode::Paused, 100));
    assert_eq!(e.step(), 100, "no steps while paused");
    let stepped = ask(&mut e, Request::Run(RunAction::StepOnce, Some(25)), ms(600));
    assert_eq!(stepped.expect("ok").step, 125);
    let resumed = ask(&mut e, Request::Run(RunAction::Resume, None), ms(700));
    assert_eq!(resumed.expect("ok").mode, Mode::Running);
    e.advance(ms(701));
    assert_eq!(e.step(), 135, "resumes from where it was, in real time");
    let zero = ask(&mut e, Request::Run(RunAction::StepOnce, Some(0)), ms(702));
    let zero = zero.expect_err("refused");
    assert!(zero.to_string().starts_with("steps = 0: must be 1 to"));
    assert_eq!(
        (zero.kind(), zero.field()),
        (RefusalKind::InvalidValue, Some("steps"))
    );
    let seqs: Vec<u64> = rx.try_iter().map(|m| m.seq).collect();
    assert_eq!(seqs, (0..seqs.len() as u64).collect::<Vec<_>>());
}

#[test]
fn an_aim_point_off_the_screen_changes_nothing() {
    let (mut e, _rx) = engine(200.0, 1000);
    let err = ask(&mut e, Request::Aim(Some(20.0), Some(-1.0)), ms(0)).expect_err("off screen");
    assert_eq!(err.field(), Some("pitch.aim_cm"), "{err}");
    assert_eq!(e.sim.aim_cm(Axis::Yaw), e.sim.config().screen.center_cm());
    let s = ask(&mut e, Request::Step(Axis::Yaw, 1.0), ms(0)).expect("ok");
    assert!((s.aim.x_cm - (e.sim.config().screen.center_cm() + 1.0)).abs() < 1e-12);
}

#[test]
fn a_stalled_loop_skips_ahead_instead_of_racing() {
    let (mut e, _rx) = engine(200.0, 1000);
    e.advance(ms(10));
    e.advance(ms(5000));
    assert_eq!(e.counters.slips, 1);
    assert_eq!(e.step(), 100, "no burst of 49 900 steps");
    e.advance(ms(5001));
    assert_eq!(e.step(), 110);
}

#[test]
fn a_publisher_that_falls_behind_is_counted_not_waited_for() {
    let (mut e, rx) = engine(1000.0, 10);
    e.advance(ms(50));
    assert_eq!(rx.try_iter().count(), 10);
    assert_eq!(e.counters.dropped, 40);
}

#[test]
fn a_command_its_asker_gave_up_on_is_never_applied() {
    let (mut e, _rx) = engine(200.0, 1000);
    let kp = Gains {
        kp: 0.02,
        ..Gains::PAPER_TUNED
    };
    let (control, ticket, answer) = Control::new(Request::Gains(Axis::Yaw, kp));
    // The server timed out first: the loop, getting to it later, drops it.
    assert!(ticket.abandon());
    let before = e.view();
    e.apply(control, ms(3000));
    assert!(answer.try_recv().is_err(), "no answer: nobody waits");
    assert_eq!(e.sim.config().yaw.gains, Gains::PAPER_TUNED);
    assert_eq!(e.view(), before, "not even a new revision");
    // Once the loop has taken a command, its asker can no longer give up.
    let (control, ticket, answer) = Control::new(Request::Gains(Axis::Yaw, kp));
    assert!(control.ticket.take());
    assert!(!ticket.abandon());
    drop((control, answer));
}

#[test]
fn step_once_is_bounded_by_what_the_loop_does_in_50_ms() {
    let (mut e, _rx) = engine(200.0, 1000);
    let too_many = ask(
        &mut e,
        Request::Run(RunAction::StepOnce, Some(MAX_STEP_ONCE + 1)),
        ms(0),
    );
    assert_eq!(
        too_many.expect_err("refused").to_string(),
        "steps = 100001: must be 1 to 100000 (the plant steps the loop surely does within \
         50 ms)"
    );
    assert_eq!((e.step(), e.mode), (0, Mode::Running), "nothing done");
    let started = Instant::now();
    let s = ask(
        &mut e,
        Request::Run(RunAction::StepOnce, Some(MAX_STEP_ONCE)),
        ms(0),
    )
    .expect("the most");
    assert_eq!(s.step, MAX_STEP_ONCE);
    eprintln!("{MAX_STEP_ONCE} steps took {:?}", started.elapsed());

    // A fast limited amplifier: 1000 sub-steps per plant step.
    let mut config = paper();
    for axis in Axis::ALL {
        let p = &mut config.axis_mut(axis).plant;
        p.amp_limit_v = Some(24.0);
        p.amp_tau_s = 1e-6;
    }
    let (mut e, _rx) = engine_with(&config, 200.0, 1000);
    let err = ask(&mut e, Request::Run(RunAction::StepOnce, Some(101)), ms(0));
    assert_eq!(
        err.expect_err("refused").to_string(),
        "steps = 101: must be 1 to 100 with these parameters (the loop surely does 100000 \
         sub-steps within 50 ms, and a limited amplifier cuts each plant step into 1000)"
    );
    let s = ask(&mut e, Request::Run(RunAction::StepOnce, Some(100)), ms(0));
    assert_eq!(s.expect("ok").step, 100);
}

#[test]
fn new_parameters_with_another_plant_rate_keep_real_time_and_time_goes_on() {
    let (mut e, rx) = engine(200.0, 10_000);
    for t in (0..1000).step_by(7).chain([1000]) {
        e.advance(ms(t));
    }
    let mut config = paper();
    config.sim.plant_rate_hz = Some(2000.0);
    let s = ask(&mut e, Request::Restart(Box::new(config)), ms(1000)).expect("ok");
    assert!((s.t_s - 1.0).abs() < 1e-9, "{}", s.t_s);
    assert_eq!(s.timing.plant_dt_s, 5e-4);
    assert_eq!(s.state_rate_hz, 200.0);
    for t in (1000..3000).step_by(7).chain([3000]) {
        e.advance(ms(t));
    }
    // Two more seconds of the clock are two more seconds of sim time, not
    // ten (the old pacer's 0.1 ms steps of 0.5 ms each).
    assert!((e.view().t_s - 3.0).abs() < 1e-9, "{}", e.view().t_s);
    let msgs: Vec<StateMsg> = rx.try_iter().collect();
    assert_eq!(msgs.len(), 600, "200 Hz before and after");
    for w in msgs.windows(2) {
        assert!(
            (w[1].t_s - w[0].t_s - 0.005).abs() < 1e-9,
            "no jump: {} then {}",
            w[0].t_s,
            w[1].t_s
        );
    }
}

#[test]
fn the_reported_state_rate_is_the_one_sent() {
    // 10 kHz / 300 Hz is 33.3 plant steps: every 34th step, 294.1 Hz.
    let (mut e, rx) = engine(300.0, 1000);
    let rate = e.view().state_rate_hz;
    assert!((rate - 10_000.0 / 34.0).abs() < 1e-9, "{rate}");
    for t in (0..1000).step_by(7).chain([1000]) {
        e.advance(ms(t));
    }
    let msgs: Vec<StateMsg> = rx.try_iter().collect();
    assert_eq!(msgs.len(), 294);
    assert!(msgs.windows(2).all(|w| w[1].step - w[0].step == 34));
    // A whole number of steps is exact.
    assert_eq!(engine(500.0, 1).0.view().state_rate_hz, 500.0);
}

#[test]
fn a_reset_does_not_replay_the_noise() {
    let mut config = paper();
    config.sim.profile = Profile::Dspace;
    config.sim.noise_px = Some(0.5);
    let (mut e, _rx) = engine_with(&config, 200.0, 1000);
    let run = |e: &mut Engine, from: u64| -> Vec<Option<f64>> {
        ask(e, Request::Run(RunAction::Reset, None), ms(from)).expect("reset");
        (1..=20)
            .map(|k| {
                e.advance(ms(from + k));
                e.sim.state().yaw.measured_px
            })
            .collect()
    };
    let first = run(&mut e, 0);
    let second = run(&mut e, 100);
    assert!(first.iter().all(Option::is_some));
    assert_ne!(first, second, "the same noise after a reset");
}

/// Gains that the loop cannot hold on to: the command overflows.
fn diverging() -> Gains {
    Gains {
        kp: 1e300,
        ki: 1e300,
        kd: 1e300,
        n: 1e9,
    }
}

#[test]
fn a_diverged_twin_pauses_at_its_last_finite_state_and_says_so() {
    let (mut e, rx) = engine(1000.0, 1000);
    let (events, said) = channel();
    e = e.with_events(events);
    e.advance(ms(10));
    ask(&mut e, Request::Gains(Axis::Yaw, diverging()), ms(10)).expect("gains");
    ask(&mut e, Request::Aim(Some(16.0), None), ms(10)).expect("aim");
    e.advance(ms(50));
    let s = said.try_recv().expect("the loop says it diverged");
    assert!(s.diverged && s.mode == Mode::Paused, "{s:?}");
    let msgs: Vec<StateMsg> = rx.try_iter().collect();
    let last = msgs.last().expect("states");
    assert!(last.diverged && last.mode == Mode::Paused);
    // Every message reads back: no null where a number is declared.
    for m in &msgs {
        assert!(m.is_finite(), "{m:?}");
        let json = serde_json::to_string(m).expect("json");
        let back: StateMsg = serde_json::from_str(&json).expect("reads back");
        assert_eq!(&back, m);
    }
    assert_eq!(s.t_s, last.t_s, "the last finite state");
    e.advance(ms(100));
    assert!(rx.try_iter().next().is_none(), "paused");
    for refused in [
        Request::Run(RunAction::Resume, None),
        Request::Run(RunAction::StepOnce, None),
        Request::Aim(Some(15.0), None),
    ] {
        let err = ask(&mut e, refused, ms(100)).expect_err("refused");
        assert_eq!(err.kind(), RefusalKind::Diverged);
        assert!(
            err.to_string()
                .starts_with("the simulation diverged at t_s = "),
            "{err}"
        );
    }
    // Gains still change, and a reset starts again.
    ask(
        &mut e,
        Request::Gains(Axis::Yaw, Gains::PAPER_TUNED),
        ms(100),
    )
    .expect("gains");
    let s = ask(&mut e, Request::Run(RunAction::Reset, None), ms(100)).expect("reset");
    assert!(!s.diverged);
    let s = ask(&mut e, Request::Run(RunAction::Resume, None), ms(100)).expect("resume");
    assert_eq!(s.mode, Mode::Running);
}

fn plan(spec: twin::excite::ExciteSpec, inject: Inject, scale: f64) -> Box<ExcitePlan> {
    Box::new(ExcitePlan {
        excitation: twin::excite::Excitation::new(&spec).expect("excitation"),
        axes: AxisChoice::Yaw,
        inject,
        scale,
    })
}

#[test]
fn an_aim_excitation_moves_the_followed_aim_point_and_ends_by_itself() {
    let (events_tx, events) = std::sync::mpsc::channel();
    let (e, rx) = engine(1000.0, 10_000);
    let mut e = e.with_events(events_tx);
    let spec = twin::excite::ExciteSpec {
        band_hz: [2.0, 20.0],
        amplitude_cm: 0.5,
        periods: 2,
        ..twin::excite::ExciteSpec::default()
    };
    let exc = twin::excite::Excitation::new(&spec).expect("excitation");
    let length_s = exc.duration_s();
    assert!(
        (length_s - 1.5).abs() < 1e-9,
        "three periods of 0.5 s: {length_s}"
    );
    let view = ask(
        &mut e,
        Request::Excite(Some(plan(spec, Inject::Aim, 1.0))),
        ms(0),
    )
    .expect("started");
    let run = view.excite.expect("running");
    assert_eq!(run.seq, 1);
    for t in 1..=2000 {
        e.advance(ms(t));
    }
    let states: Vec<StateMsg> = rx.try_iter().collect();
    let center = paper().screen.center_cm();
    let mut largest = 0.0_f64;
    for s in &states {
        let t = s.t_s - run.start_s;
        if t < length_s - 1e-3 {
            // The state shows the excitation of the step before it.
            let x = s.yaw.excite.expect("an excitation");
            assert!((s.yaw.aim_cm - (center + x)).abs() < 1e-9);
            assert!((x - exc.value(t - 1e-4)).abs() < 1e-9, "t {t}: {x}");
            largest = largest.max(x.abs());
            assert_eq!(s.pitch.excite, None);
            assert_eq!(s.pitch.aim_cm, center);
        } else if t > length_s + 1e-3 {
            assert_eq!(s.yaw.excite, None, "t {t}");
            assert_eq!(s.yaw.aim_cm, center);
        }
    }
    assert!(largest > 0.4 && largest <= 0.5 + 1e-9, "{largest}");
    // The set aim point never moved, and the loop said it was over.
    assert_eq!(e.view().aim.x_cm, center);
    assert_eq!(e.view().excite, None);
    assert_eq!(e.view().excite_ended, Some((1, "finished")));
    assert!(
        events
            .try_iter()
            .any(|s| s.excite.is_none() && s.excite_ended.is_some())
    );
}

#[test]
fn a_command_excitation_needs_a_sampled_controller_and_adds_to_its_output() {
    let spec = twin::excite::ExciteSpec {
        band_hz: [1.0, 10.0],
        amplitude_cm: 1.0,
        periods: 1,
        ..twin::excite::ExciteSpec::default()
    };
    let (mut e, _rx) = engine(1000.0, 10_000);
    let err = ask(
        &mut e,
        Request::Excite(Some(plan(spec.clone(), Inject::Command, 0.01))),
        ms(0),
    )
    .expect_err("the paper's controller is continuous");
    assert!(err.to_string().contains("sampled controller"), "{err}");
    assert_eq!(e.view().excite, None);

    let mut dspace = paper();
    dspace.sim.profile = Profile::Dspace;
    let (mut e, rx) = engine_with(&dspace, 1000.0, 10_000);
    ask(
        &mut e,
        Request::Excite(Some(plan(spec, Inject::Command, 0.01))),
        ms(0),
    )
    .expect("started");
    for t in 1..=300 {
        e.advance(ms(t));
    }
    let states: Vec<StateMsg> = rx.try_iter().collect();
    // The dot was at rest on the aim point: the controller's output is
    // the excitation, and it moves the dot.
    let seen: Vec<f64> = states.iter().filter_map(|s| s.yaw.excite).collect();
    assert!(seen.iter().any(|v| v.abs() > 0.005), "{seen:?}");

    assert!(
        states
            .iter()
            .all(|s| s.yaw.aim_cm == dspace.screen.center_cm())
    );
    assert!(states.iter().any(|s| {
        s.yaw
            .dot_cm
            .is_some_and(|d| (d - dspace.screen.center_cm()).abs() > 1e-3)
    }));
    // Stopped: the output is the controller's again.
    ask(&mut e, Request::Excite(None), ms(300)).expect("stopped");
    assert_eq!(e.view().excite_ended, Some((1, "stopped")));
    e.advance(ms(310));
    let after: Vec<StateMsg> = rx.try_iter().collect();
    // The output held until the next sample still holds it.
    assert!(
        after.iter().skip(2).all(|s| s.yaw.excite.is_none()),
        "{:?}",
        after.iter().map(|s| s.yaw.excite).collect::<Vec<_>>()
    );
    assert!(after.len() > 5);
}

#[test]
fn a_state_reports_the_command_excitation_its_held_output_holds() {
    let mut dspace = paper();
    dspace.sim.profile = Profile::Dspace;
    let mut sim = Sim::new(&dspace).expect("sim");
    let every = u64::from(sim.timing().controller_every);
    assert_eq!(every, 10, "a 1 kHz controller on a 10 kHz plant");
    sim.set_injection(Axis::Yaw, twin::sim::Injection::Command(0.01))
        .expect("sampled");
    sim.step();
    let held = sim.state().yaw;
    assert_eq!(held.excite, Some(0.01));
    // A new value between samples is not in the output until the next one.
    sim.set_injection(Axis::Yaw, twin::sim::Injection::Command(0.02))
        .expect("sampled");
    for _ in 1..every {
        sim.step();
        let s = sim.state().yaw;
        assert_eq!((s.excite, s.v_c), (Some(0.01), held.v_c));
    }
    sim.step();
    assert_eq!(sim.state().yaw.excite, Some(0.02));
}
