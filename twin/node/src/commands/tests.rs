use std::sync::mpsc::{channel, sync_channel};
use std::thread;

use proptest::prelude::*;
use serde_json::{Value, json};

use super::*;
use crate::engine::{Engine, SystemClock};
use laser_bus::{MAX_STEP_ONCE, Mode, StateMsg};
use twin::{Gains, params::PAPER_TOML};

/// Records what the server puts, and whether a get would have answered
/// the same info at that moment.
#[derive(Clone, Default)]
struct Recorder {
    puts: Arc<Mutex<Vec<(String, String)>>>,
    published: SharedPublished,
    /// Infos put while a get still answered an older one.
    stale: Arc<Mutex<u32>>,
}

impl Sink for Recorder {
    fn put(&self, key: &str, json: &str) {
        if key.ends_with("twin/info") {
            let answered = self.published.lock().expect("published").info.clone();
            if answered != json {
                *self.stale.lock().expect("stale") += 1;
            }
        }
        let mut puts = self.puts.lock().expect("puts");
        puts.push((key.to_owned(), json.to_owned()));
    }
}

struct Rig {
    engine: Engine,
    server: Server<Recorder>,
    sink: Recorder,
    loop_rx: Receiver<Control>,
    /// The loop's state messages (the newest are dropped when full).
    states: Receiver<StateMsg>,
}

fn paper() -> Config {
    Config::from_toml(PAPER_TOML, "paper").expect("paper")
}

fn rig(config: &Config, mode: Mode) -> Rig {
    let sim = Sim::new(config).expect("sim");
    let (state_tx, states) = sync_channel(64);
    let (loop_tx, loop_rx) = sync_channel(64);
    let (event_tx, event_rx) = channel();
    let engine = Engine::new(sim, 200.0, mode, Duration::ZERO, state_tx).with_events(event_tx);
    let sink = Recorder::default();
    let keys = Keys::new("test").expect("unit");
    let mut server = Server::new(sink.clone(), keys, loop_tx, event_rx, engine.view());
    server.published = sink.published.clone();
    server.publish_all().expect("analyses");
    Rig {
        engine,
        server,
        sink,
        loop_rx,
        states,
    }
}

/// Runs the loop on its own thread while `f` talks to the server; gives
/// the engine back.
fn with_loop(r: &mut Rig, f: impl FnOnce(&mut Server<Recorder>)) {
    let stop = Arc::new(AtomicBool::new(false));
    let (mut engine, loop_rx) = (
        std::mem::replace(&mut r.engine, idle_engine()),
        std::mem::replace(&mut r.loop_rx, sync_channel(1).1),
    );
    let stop_loop = stop.clone();
    let running = thread::spawn(move || {
        engine.run_loop(&SystemClock::new(), &loop_rx, &stop_loop);
        (engine, loop_rx)
    });
    f(&mut r.server);
    stop.store(true, Ordering::Relaxed);
    (r.engine, r.loop_rx) = running.join().expect("the loop did not panic");
    r.server.sync();
}

fn idle_engine() -> Engine {
    let sim = Sim::new(&paper()).expect("sim");
    Engine::new(sim, 200.0, Mode::Paused, Duration::ZERO, sync_channel(1).0)
}

fn reply(json: &str) -> Value {
    serde_json::from_str(json).expect("a JSON reply")
}

/// What `twin/info` says, time aside.
fn info_part(s: &Snapshot) -> (Mode, bool, Config, twin::sim::Timing, f64) {
    (s.mode, s.diverged, s.config, s.timing, s.state_rate_hz)
}

#[test]
fn a_command_the_loop_does_not_take_in_time_is_refused_and_never_applied() {
    let mut r = rig(&paper(), Mode::Running);
    r.server.loop_timeout = Duration::from_millis(10);
    // The loop is busy elsewhere: nobody takes the command in time.
    let refused = reply(
        &r.server
            .handle(Command::Gains, Some(br#"{"axis": "yaw", "kp": 0.02}"#)),
    );
    assert_eq!(refused["ok"], false);
    assert_eq!(
        refused["error"],
        "the twin's loop did not take the command within 0.01 s: it was not applied"
    );
    assert_eq!(refused["kind"], "busy", "worth trying again");
    // When the loop gets to it, it drops it.
    for control in r.loop_rx.try_iter() {
        r.engine.apply(control, Duration::from_secs(3));
    }
    assert_eq!(r.engine.view().config.yaw.gains, Gains::PAPER_TUNED);
    assert_eq!(info_part(&r.engine.view()), info_part(&r.server.view));
    // A later partial request builds on what the loop really runs.
    with_loop(&mut r, |server| {
        let ok = reply(&server.handle(Command::Gains, Some(br#"{"axis": "yaw", "ki": 0.2}"#)));
        assert_eq!(ok["ok"], true, "{ok}");
        assert_eq!(ok["gains"]["kp"], Gains::PAPER_TUNED.kp);
    });
    assert_eq!(info_part(&r.engine.view()), info_part(&r.server.view));
}

#[test]
fn twin_info_is_answered_new_before_it_is_put() {
    let mut r = rig(&paper(), Mode::Running);
    with_loop(&mut r, |server| {
        let paused = reply(&server.handle(Command::Run, Some(br#"{"action": "pause"}"#)));
        assert_eq!(paused["mode"], "paused");
    });
    let puts = r.sink.puts.lock().expect("puts").clone();
    let last_info = puts
        .iter()
        .rev()
        .find(|(k, _)| k.ends_with("twin/info"))
        .expect("an info");
    assert!(
        last_info.1.contains(r#""mode":"paused""#),
        "{}",
        last_info.1
    );
    assert_eq!(*r.sink.stale.lock().expect("stale"), 0);
}

#[test]
fn a_divergence_reaches_the_info_and_the_state_rate_is_the_real_one() {
    let mut r = rig(&paper(), Mode::Paused);
    with_loop(&mut r, |server| {
        let gains = json!({"axis": "pitch", "kp": 1e100, "ki": 0.0, "kd": 0.0});
        let ok = reply(&server.handle(Command::Gains, Some(gains.to_string().as_bytes())));
        assert_eq!(ok["ok"], true, "{ok}");
        server.handle(Command::Aim, Some(br#"{"y_cm": 16}"#));
        let stepped = reply(&server.handle(
            Command::Run,
            Some(br#"{"action": "step_once", "steps": 1000}"#),
        ));
        assert_eq!(stepped["ok"], true, "{stepped}");
        let refused = reply(&server.handle(Command::Run, Some(br#"{"action": "resume"}"#)));
        assert!(
            refused["error"]
                .as_str()
                .is_some_and(|e| e.contains("diverged")),
            "{refused}"
        );
        assert_eq!(refused["kind"], "diverged", "{refused}");
    });
    let info: TwinInfo =
        serde_json::from_str(&r.sink.published.lock().expect("p").info).expect("info");
    assert!(info.diverged && info.mode == Mode::Paused, "{info:?}");
    assert_eq!(info.state_rate_hz, 200.0);
}

#[test]
fn tune_proposes_gains_for_the_twins_delay_and_changes_nothing() {
    let mut webcam = paper();
    webcam.sim.profile = twin::sim::Profile::Webcam;
    let mut r = rig(&webcam, Mode::Paused);
    let before = r.server.view.config;
    let t = reply(
        &r.server
            .handle(Command::Tune, Some(br#"{"axis": "pitch"}"#)),
    );
    assert_eq!(t["ok"], true, "{t}");
    assert_eq!(t["axis"], "pitch");
    let delay = r.server.view.timing.equivalent_delay_ms();
    assert_eq!(t["targets"]["delay_ms"], delay);
    let pm = t["achieved"]["margins_with_delay"]["phase_margin_deg"]
        .as_f64()
        .expect("pm");
    assert!((pm - 60.0).abs() < 1.0, "{t}");
    let wc = t["achieved"]["margins_with_delay"]["gain_crossover_hz"]
        .as_f64()
        .expect("wc");
    assert!(wc < 4.0, "a 50 ms loop crosses low: {t}");
    assert_eq!(r.server.view.config, before);
    for (bad, why, kind) in [
        (r#"{"axis": "roll"}"#.as_bytes(), "roll", "bad_request"),
        (
            br#"{"axis": "yaw", "pm_deg": "nan"}"#,
            "expected f64",
            "bad_request",
        ),
        (
            br#"{"axis": "yaw", "pm_deg": 120}"#,
            "pm_deg",
            "invalid_value",
        ),
        (
            br#"{"axis": "yaw", "delay_ms": 1e9}"#,
            "delay_ms",
            "invalid_value",
        ),
        (br#"{"axis": "yaw", "speed": 1}"#, "speed", "bad_request"),
    ] {
        let e = reply(&r.server.handle(Command::Tune, Some(bad)));
        assert_eq!(e["ok"], false, "{e}");
        assert!(e["error"].as_str().is_some_and(|e| e.contains(why)), "{e}");
        assert_eq!(e["kind"], kind, "{e}");
        if kind == "invalid_value" {
            assert_eq!(e["field"], why, "{e}");
        }
    }
}

#[test]
fn a_guard_that_covers_the_twin_refuses_with_every_rule_and_applies_nothing() {
    let mut guarded = paper();
    guarded.guard.applies_to = twin::guard::AppliesTo::All;
    let mut r = rig(&guarded, Mode::Running);
    with_loop(&mut r, |server| {
        // The paper's hardware gains: PM 17.9 deg, Ms above 2, and kd
        // halved with N from 343.64 to 1.
        let hw = json!({"axis": "yaw", "kp": 0.033, "ki": 0.0495, "kd": 7.59e-4, "n": 1.0});
        let refused = reply(&server.handle(Command::Gains, Some(hw.to_string().as_bytes())));
        assert_eq!(refused["ok"], false, "{refused}");
        assert_eq!(refused["kind"], "guard", "{refused}");
        let error = refused["error"].as_str().expect("error");
        assert!(error.starts_with("guard: PM 17."), "{error}");
        let rules: Vec<&str> = refused["violations"]
            .as_array()
            .expect("violations")
            .iter()
            .filter_map(|v| v["rule"].as_str())
            .collect();
        assert!(
            rules.contains(&"min_pm_deg") && rules.contains(&"max_ms"),
            "{rules:?}"
        );
        assert!(rules.contains(&"max_ratio"), "{rules:?}");
        // A small step passes.
        let ok = reply(&server.handle(Command::Gains, Some(br#"{"axis": "yaw", "kp": 0.04}"#)));
        assert_eq!(ok["ok"], true, "{ok}");
    });
    assert_eq!(r.engine.view().config.yaw.gains.kp, 0.04);
    assert_eq!(r.engine.view().config.yaw.gains.n, Gains::PAPER_TUNED.n);
    // By default the guard is for the hardware only: the twin takes them.
    let mut r = rig(&paper(), Mode::Running);
    with_loop(&mut r, |server| {
        let hw = json!({"axis": "yaw", "kp": 0.033, "ki": 0.0495, "kd": 7.59e-4, "n": 1.0});
        let ok = reply(&server.handle(Command::Gains, Some(hw.to_string().as_bytes())));
        assert_eq!(ok["ok"], true, "{ok}");
    });
}

#[test]
fn cmd_base_moves_the_base_and_the_analyses_say_what_it_does() {
    let mut r = rig(&paper(), Mode::Running);
    with_loop(&mut r, |server| {
        let ok = reply(&server.handle(
            Command::Base,
            Some(br#"{"profile": "sine:axis=z,f=2,deg=1", "feedforward": true}"#),
        ));
        assert_eq!(ok["ok"], true, "{ok}");
        assert_eq!(ok["base"]["profile"], "sine:axis=z,f=2,deg=1");
        assert_eq!(ok["base"]["feedforward"], true);
        for (bad, why) in [
            (r#"{"profile": "csv:imu.csv"}"#.as_bytes(), "command line"),
            (br#"{"profile": "sine:axis=z,f=2"}"#, "missing `deg`"),
            (br#"{"profile": "still", "speed": 1}"#, "unknown field"),
            (
                br#"{"profile": "still", "feedforward": "yes"}"#,
                "invalid type",
            ),
            (br#"{}"#, "missing field `profile`"),
        ] {
            let e = reply(&server.handle(Command::Base, Some(bad)));
            assert_eq!(e["ok"], false, "{e}");
            assert!(e["error"].as_str().is_some_and(|e| e.contains(why)), "{e}");
        }
    });
    let view = r.engine.view();
    assert_eq!(
        view.config.base.profile.to_string(),
        "sine:axis=z,f=2,deg=1"
    );
    assert_eq!(info_part(&view), info_part(&r.server.view));
    let yaw: Analysis =
        serde_json::from_str(&r.sink.published.lock().expect("p").analyses[0]).expect("analysis");
    let d = yaw.disturbance.expect("a disturbance section");
    assert!(d.jitter.is_some_and(|j| j.rms_px > 1.0), "{d:?}");
    // Still again: the decoupled axes, no section.
    with_loop(&mut r, |server| {
        let ok = reply(&server.handle(Command::Base, Some(br#"{"profile": "still"}"#)));
        assert_eq!(ok["ok"], true, "{ok}");
    });
    let yaw: Analysis =
        serde_json::from_str(&r.sink.published.lock().expect("p").analyses[0]).expect("analysis");
    assert!(yaw.disturbance.is_none());
}

#[test]
fn cmd_excite_starts_describes_and_stops_an_experiment() {
    let mut r = rig(&paper(), Mode::Running);
    with_loop(&mut r, |server| {
        let ok = reply(&server.handle(
            Command::Excite,
            Some(br#"{"axis": "yaw", "band_hz": [1, 20], "amplitude_cm": 0.5, "periods": 3}"#),
        ));
        assert_eq!(ok["ok"], true, "{ok}");
        let m = &ok["excite"];
        assert_eq!(m["active"], true);
        assert_eq!(m["spec"]["signal"], "multisine");
        let lines = m["lines_hz"].as_array().expect("lines");
        assert!(lines.len() >= 8, "{m}");
        assert!(
            (m["end_s"].as_f64().expect("end") - m["start_s"].as_f64().expect("start") - 4.0).abs()
                < 1e-9
        );
        for (bad, why, field) in [
            (
                &br#"{"amplitude_cm": 11}"#[..],
                "leaves the screen",
                Some("amplitude_cm"),
            ),
            (br#"{"band_hz": [20, 1]}"#, "band", Some("band_hz")),
            (
                br#"{"inject": "command"}"#,
                "sampled controller",
                Some("excite.inject"),
            ),
            (br#"{"axis": "roll"}"#, "unknown variant", None),
            (br#"{"amplitude": 1}"#, "unknown field", None),
        ] {
            let e = reply(&server.handle(Command::Excite, Some(bad)));
            assert_eq!(e["ok"], false, "{bad:?}: {e}");
            assert!(
                e["error"].as_str().is_some_and(|e| e.contains(why)),
                "{why}: {e}"
            );
            match field {
                Some(field) => {
                    assert_eq!(
                        (&e["kind"], &e["field"]),
                        (&json!("invalid_value"), &json!(field)),
                        "{e}"
                    );
                }
                None => assert_eq!(e["kind"], "bad_request", "{e}"),
            }
        }
        let stopped = reply(&server.handle(Command::Excite, Some(br#"{"stop": true}"#)));
        assert_eq!(stopped["ok"], true, "{stopped}");
        assert_eq!(stopped["excite"]["active"], false);
        assert_eq!(stopped["excite"]["ended_by"], "stopped");
        let again = reply(&server.handle(Command::Excite, Some(br#"{"stop": true}"#)));
        assert!(
            again["error"]
                .as_str()
                .is_some_and(|e| e.contains("no excitation")),
            "{again}"
        );
        assert_eq!(again["kind"], "not_running", "{again}");
    });
    let puts = r.sink.puts.lock().expect("puts");
    let described: Vec<Value> = puts
        .iter()
        .filter(|(k, _)| k == "laser/test/twin/excite")
        .map(|(_, j)| reply(j))
        .collect();
    assert_eq!(
        described.first().map(|m| m["active"].clone()),
        Some(json!(true))
    );
    assert_eq!(
        described.last().map(|m| m["ended_by"].clone()),
        Some(json!("stopped"))
    );
}

#[test]
fn an_excitation_replaced_by_another_is_described_as_ended() {
    let mut r = rig(&paper(), Mode::Running);
    with_loop(&mut r, |server| {
        for _ in 0..2 {
            let ok = reply(&server.handle(Command::Excite, Some(br#"{"band_hz": [1, 20]}"#)));
            assert_eq!(ok["ok"], true, "{ok}");
        }
        let e = reply(&server.handle(Command::Excite, Some(br#"{"band_hz": [1, 90]}"#)));
        assert!(
            e["error"].as_str().is_some_and(|e| e.contains("200 Hz")),
            "{e}"
        );
    });
    let puts = r.sink.puts.lock().expect("puts");
    let first_last = puts
        .iter()
        .rev()
        .filter(|(k, _)| k == "laser/test/twin/excite")
        .map(|(_, j)| reply(j))
        .find(|m| m["seq"] == 1)
        .expect("the first excitation");
    assert_eq!(first_last["active"], false, "{first_last}");
    assert_eq!(first_last["ended_by"], "replaced");
}

#[test]
fn cmd_excite_keeps_a_limited_amplifier_inside_its_limit() {
    let mut config = paper();
    config.yaw.plant.amp_limit_v = Some(5e-4);
    let mut r = rig(&config, Mode::Running);
    with_loop(&mut r, |server| {
        let e = reply(&server.handle(Command::Excite, Some(br#"{"amplitude_cm": 2}"#)));
        assert!(
            e["error"]
                .as_str()
                .is_some_and(|e| e.contains("past its limit")),
            "{e}"
        );
        let ok = reply(&server.handle(
            Command::Excite,
            Some(br#"{"amplitude_cm": 0.01, "band_hz": [0.5, 2]}"#),
        ));
        assert_eq!(ok["ok"], true, "{ok}");
    });
}

// Random requests: every field of every request type, and bytes.

fn number() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(0.0),
        Just(1.0),
        Just(-1.0),
        Just(1e300),
        Just(1e-300),
        Just(f64::NAN),
        -50.0..50.0f64,
        (-8.0..8.0f64).prop_map(|e| 10f64.powf(e)),
        any::<f64>(),
    ]
}

fn maybe<T: std::fmt::Debug + Clone>(
    s: impl Strategy<Value = T>,
) -> impl Strategy<Value = Option<T>> {
    prop::option::weighted(0.7, s)
}

fn axis() -> impl Strategy<Value = &'static str> {
    prop_oneof![Just("yaw"), Just("pitch"), Just("roll")]
}

/// Puts the present fields into a JSON object (a NaN becomes `null`).
fn object(fields: Vec<(&str, Option<Value>)>) -> String {
    let map: serde_json::Map<String, Value> = fields
        .into_iter()
        .filter_map(|(k, v)| v.map(|v| (k.to_owned(), v)))
        .collect();
    Value::Object(map).to_string()
}

fn gains_request() -> impl Strategy<Value = String> {
    (
        axis(),
        maybe(number()),
        maybe(number()),
        maybe(number()),
        maybe(number()),
    )
        .prop_map(|(a, kp, ki, kd, n)| {
            object(vec![
                ("axis", Some(json!(a))),
                ("kp", kp.map(|v| json!(v))),
                ("ki", ki.map(|v| json!(v))),
                ("kd", kd.map(|v| json!(v))),
                ("n", n.map(|v| json!(v))),
            ])
        })
}

fn aim_request() -> impl Strategy<Value = String> {
    (maybe(number()), maybe(number())).prop_map(|(x, y)| {
        object(vec![
            ("x_cm", x.map(|v| json!(v))),
            ("y_cm", y.map(|v| json!(v))),
        ])
    })
}

fn step_request() -> impl Strategy<Value = String> {
    (axis(), number())
        .prop_map(|(a, s)| object(vec![("axis", Some(json!(a))), ("step_cm", Some(json!(s)))]))
}

fn run_request() -> impl Strategy<Value = String> {
    let action = prop_oneof![
        Just("pause"),
        Just("resume"),
        Just("reset"),
        Just("step_once"),
        Just("stop")
    ];
    let steps = prop_oneof![0..2000u64, Just(MAX_STEP_ONCE + 1), any::<u64>()];
    (action, maybe(steps)).prop_map(|(a, n)| {
        object(vec![
            ("action", Some(json!(a))),
            ("steps", n.map(|v| json!(v))),
        ])
    })
}

/// The paper's parameters with one value changed, as JSON or TOML.
fn params_request() -> impl Strategy<Value = String> {
    let paths = prop::sample::select(vec![
        "/sim/plant_rate_hz",
        "/sim/controller_rate_hz",
        "/sim/camera_rate_hz",
        "/sim/camera_latency_ms",
        "/sim/noise_px",
        "/yaw/plant/amp_gain",
        "/yaw/plant/amp_tau_s",
        "/yaw/plant/amp_limit_v",
        "/yaw/plant/la_h",
        "/pitch/plant/gear_ratio",
        "/pitch/gains/kp",
        "/pitch/gains/n",
        "/screen/size_cm",
        "/screen/resolution_px",
    ]);
    let profile = prop_oneof![Just("paper"), Just("dspace"), Just("webcam")];
    // Plant rates the pacer can follow: from 1 Hz to 100 kHz.
    let value = prop_oneof![number(), (0.0..5.0f64).prop_map(|e| 10f64.powf(e))];
    prop_oneof![
        (paths, value, profile).prop_map(|(path, v, profile)| {
            let mut config = serde_json::to_value(paper()).expect("json");
            config["sim"]["profile"] = json!(profile);
            let (parent, key) = path.rsplit_once('/').expect("a path");
            if let Some(Value::Object(table)) = config.pointer_mut(parent) {
                table.insert(key.to_owned(), json!(v));
            }
            json!({"config": config}).to_string()
        }),
        ".{0,40}".prop_map(|text| json!({"toml": text}).to_string()),
        Just(String::new()),
    ]
}

fn request() -> impl Strategy<Value = (Command, Vec<u8>)> {
    let bytes = prop::collection::vec(any::<u8>(), 0..48);
    let command = prop::sample::select(Command::ALL.to_vec());
    prop_oneof![
        gains_request().prop_map(|p| (Command::Gains, p.into_bytes())),
        aim_request().prop_map(|p| (Command::Aim, p.into_bytes())),
        step_request().prop_map(|p| (Command::Step, p.into_bytes())),
        run_request().prop_map(|p| (Command::Run, p.into_bytes())),
        params_request().prop_map(|p| (Command::Params, p.into_bytes())),
        (command, bytes),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig {
        // A fixed seed: the same cases on every run.
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x1A5E_2026),
        ..ProptestConfig::with_cases(40)
    })]

    #[test]
    fn random_requests_are_applied_or_refused_with_a_reason_and_views_agree(
        requests in prop::collection::vec(request(), 1..6),
    ) {
        let mut r = rig(&paper(), Mode::Paused);
        let mut replies = Vec::new();
        with_loop(&mut r, |server| {
            for (command, payload) in &requests {
                let before = server.view;
                let answer = reply(&server.handle(*command, Some(payload)));
                if answer["ok"] == false {
                    // Refused: nothing changed.
                    assert_eq!((before.config, before.timing), (server.view.config, server.view.timing));
                }
                replies.push(answer);
            }
        });
        for answer in &replies {
            let refused_with_reason = answer["ok"] == false
                && answer["error"].as_str().is_some_and(|e| !e.is_empty())
                && serde_json::from_value::<laser_bus::RefusalKind>(answer["kind"].clone()).is_ok();
            prop_assert!(answer["ok"] == true || refused_with_reason, "{answer}");
        }
        let (lp, sv) = (r.engine.view(), r.server.view);
        prop_assert_eq!(info_part(&lp), info_part(&sv));
        if lp.mode == Mode::Paused {
            prop_assert_eq!((lp.t_s, lp.step, lp.aim), (sv.t_s, sv.step, sv.aim));
        }
        // Every state message reads back as its schema says.
        for state in r.states.try_iter() {
            prop_assert!(state.is_finite(), "{:?}", state);
        }
        // What a get on twin/info answers is the loop's view.
        let info: TwinInfo = serde_json::from_str(&r.sink.published.lock().expect("p").info)
            .expect("info");
        prop_assert_eq!(
            (info.mode, info.diverged, info.config, info.timing, info.state_rate_hz),
            info_part(&lp)
        );
    }
}

/// A request from `name` (its id `key:<name>`).
fn by(name: &str, request: &str) -> Vec<u8> {
    let mut v: Value = serde_json::from_str(request).expect("request");
    v["by"] = json!({"name": name, "id": format!("key:{name}"), "from": "test"});
    v.to_string().into_bytes()
}

/// The changes put on `twin/changes`, as `name command: what`.
fn changes(sink: &Recorder) -> Vec<String> {
    sink.puts
        .lock()
        .expect("puts")
        .iter()
        .filter(|(k, _)| k.ends_with("twin/changes"))
        .map(|(_, json)| {
            let c: laser_bus::lock::Change = serde_json::from_str(json).expect("a change");
            format!("{} {}: {}", c.by.name, c.command, c.what)
        })
        .collect()
}

#[test]
fn one_editor_at_a_time_the_others_are_told_who_and_since_when() {
    let mut r = rig(&paper(), Mode::Running);
    with_loop(&mut r, |server| {
        // Ann's first change takes the free lock.
        let ok = reply(&server.handle(
            Command::Gains,
            Some(&by("ann", r#"{"axis": "yaw", "kp": 0.05}"#)),
        ));
        assert_eq!(ok["ok"], true, "{ok}");
        // Bob's changes are refused and change nothing; reading is not.
        for (command, request) in [
            (Command::Gains, r#"{"axis": "yaw", "kp": 0.01}"#),
            (Command::Aim, r#"{"x_cm": 10}"#),
            (Command::Step, r#"{"axis": "yaw", "step_cm": 1}"#),
            (Command::Run, r#"{"action": "reset"}"#),
            (Command::Params, r#"{"toml": "x"}"#),
            (Command::Lock, r#"{"action": "take"}"#),
            (Command::Lock, r#"{"action": "release"}"#),
        ] {
            let e = reply(&server.handle(command, Some(&by("bob", request))));
            assert_eq!(e["ok"], false, "{command}: {e}");
            let why = e["error"].as_str().expect("a reason");
            assert!(why.starts_with("locked by ann since "), "{why}");
            assert_eq!(e["kind"], "locked", "{e}");
            assert_eq!(e["holder"]["id"], "key:ann", "{e}");
            assert!(
                why.ends_with(" UTC; bob changes nothing until it is released or lapses"),
                "{why}"
            );
        }
        assert_eq!(server.view.config.yaw.gains.kp, 0.05);
        assert_eq!(server.view.mode, Mode::Running);
        let read = reply(&server.handle(Command::Params, Some(&by("bob", "{}"))));
        assert_eq!(read["ok"], true, "{read}");
        let tuned = reply(&server.handle(Command::Tune, Some(&by("bob", r#"{"axis": "yaw"}"#))));
        assert_ne!(tuned["ok"], false, "{tuned}");
        let shown = reply(&server.handle(Command::Lock, Some(&by("bob", r#"{"action": "show"}"#))));
        assert_eq!(shown["lock"]["holder"]["name"], "ann");
        // Anyone may pause, and stop an excitation: never locked out.
        let paused =
            reply(&server.handle(Command::Run, Some(&by("bob", r#"{"action": "pause"}"#))));
        assert_eq!(paused["ok"], true, "{paused}");
        let resumed =
            reply(&server.handle(Command::Run, Some(&by("ann", r#"{"action": "resume"}"#))));
        assert_eq!(resumed["ok"], true, "{resumed}");
        // Anonymous requests are someone else too.
        let e = reply(&server.handle(Command::Gains, Some(br#"{"axis": "yaw", "kp": 0.02}"#)));
        assert!(
            e["error"]
                .as_str()
                .expect("why")
                .starts_with("locked by ann"),
            "{e}"
        );
        // Ann releases: Bob edits, and holds it.
        let released =
            reply(&server.handle(Command::Lock, Some(&by("ann", r#"{"action": "release"}"#))));
        assert_eq!(released["lock"]["holder"], Value::Null, "{released}");
        let ok = reply(&server.handle(
            Command::Gains,
            Some(&by("bob", r#"{"axis": "pitch", "ki": 0.2}"#)),
        ));
        assert_eq!(ok["ok"], true, "{ok}");
        let e = reply(&server.handle(Command::Aim, Some(&by("ann", r#"{"x_cm": 10}"#))));
        assert!(
            e["error"]
                .as_str()
                .expect("why")
                .starts_with("locked by bob"),
            "{e}"
        );
    });
    assert_eq!(
        changes(&r.sink),
        [
            "ann lock: taken by the first change",
            "ann gains: yaw Kp 0.0375 -> 0.05",
            "bob run: {\"action\":\"pause\"}",
            "ann run: {\"action\":\"resume\"}",
            "ann lock: released",
            "bob lock: taken by the first change",
            "bob gains: pitch Ki 0.139 -> 0.2",
        ]
    );
    // Who holds it is published.
    let puts = r.sink.puts.lock().expect("puts").clone();
    let (_, last) = puts
        .iter()
        .rev()
        .find(|(k, _)| k.ends_with("twin/lock"))
        .expect("a lock");
    let lock: laser_bus::lock::LockMsg = serde_json::from_str(last).expect("lock");
    assert_eq!(lock.holder.map(|h| h.id), Some("key:bob".to_owned()));
    assert!(lock.expires_unix_s > lock.since_unix_s);
}

#[test]
fn a_lock_left_idle_lapses_and_refused_changes_are_not_logged() {
    let mut r = rig(&paper(), Mode::Running);
    r.server.editing.idle_timeout = Duration::from_millis(300);
    with_loop(&mut r, |server| {
        let taken = reply(&server.handle(Command::Lock, Some(&by("ann", r#"{"action": "take"}"#))));
        assert_eq!(taken["lock"]["holder"]["name"], "ann", "{taken}");
        // A refused change from the holder (bad gains) renews nothing and
        // is not on the log.
        let bad = reply(&server.handle(
            Command::Gains,
            Some(&by("ann", r#"{"axis": "yaw", "kp": -1}"#)),
        ));
        assert_eq!(bad["ok"], false);
        let e = reply(&server.handle(Command::Aim, Some(&by("bob", r#"{"x_cm": 12}"#))));
        assert_eq!(e["ok"], false);
        // Ann's crashed dashboard never releases it: it lapses.
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        loop {
            std::thread::sleep(Duration::from_millis(50));
            let ok = reply(&server.handle(Command::Aim, Some(&by("bob", r#"{"x_cm": 12}"#))));
            if ok["ok"] == true {
                break;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "the lock never lapsed: {ok}"
            );
        }
        assert_eq!(server.view.aim.x_cm, 12.0);
    });
    assert_eq!(
        changes(&r.sink),
        [
            "ann lock: taken",
            "ann lock: lapsed after 0.3 s without a change",
            "bob lock: taken by the first change",
            "bob aim: {\"x_cm\":12}",
        ]
    );
}

#[test]
fn anonymous_changes_go_through_a_free_lock_but_never_hold_it() {
    let mut r = rig(&paper(), Mode::Running);
    with_loop(&mut r, |server| {
        let ok = reply(&server.handle(Command::Aim, Some(br#"{"x_cm": 12}"#)));
        assert_eq!(ok["ok"], true, "{ok}");
        let e = reply(&server.handle(Command::Lock, Some(br#"{"action": "take"}"#)));
        assert!(
            e["error"]
                .as_str()
                .expect("why")
                .starts_with("say who you are"),
            "{e}"
        );
        assert_eq!(e["kind"], "anonymous", "{e}");
        // Still free: a named author takes it with the next change.
        let ok = reply(&server.handle(Command::Aim, Some(&by("ann", r#"{"x_cm": 13}"#))));
        assert_eq!(ok["ok"], true, "{ok}");
    });
    assert_eq!(
        changes(&r.sink),
        [
            "anonymous aim: {\"x_cm\":12}",
            "ann lock: taken by the first change",
            "ann aim: {\"x_cm\":13}",
        ]
    );
}

#[test]
fn a_bad_author_is_refused_with_the_form_expected() {
    let mut r = rig(&paper(), Mode::Running);
    let e = reply(&r.server.handle(
        Command::Gains,
        Some(br#"{"axis": "yaw", "kp": 0.05, "by": 3}"#),
    ));
    assert_eq!(e["ok"], false);
    assert!(
        e["error"]
            .as_str()
            .expect("why")
            .starts_with("invalid `by`"),
        "{e}"
    );
    assert_eq!(e["kind"], "bad_request", "{e}");
    assert!(changes(&r.sink).is_empty());
}

/// The changes put on `twin/changes`, as they were sent.
fn changes_sent(sink: &Recorder) -> Vec<laser_bus::lock::Change> {
    sink.puts
        .lock()
        .expect("puts")
        .iter()
        .filter(|(k, _)| k.ends_with("twin/changes"))
        .map(|(_, json)| serde_json::from_str(json).expect("a change"))
        .collect()
}

#[test]
fn an_accounts_lock_is_not_passed_by_a_request_that_only_claims_its_id() {
    let mut r = rig(&paper(), Mode::Running);
    let ann = || Origin::Account("ann".into());
    // What anyone can read on `twin/lock`, copied into a request.
    let as_ann = |request: &str| {
        let mut v: Value = serde_json::from_str(request).expect("request");
        v["by"] = json!({"name": "Ann", "id": "zenoh:ann", "from": "ssh 10.0.0.5:5000"});
        v.to_string().into_bytes()
    };
    with_loop(&mut r, |server| {
        let taken =
            reply(&server.handle_from(Command::Lock, ann(), Some(br#"{"action": "take"}"#)));
        assert_eq!(taken["lock"]["holder"]["id"], "zenoh:ann", "{taken}");
        assert!(taken["lock"]["holder"].get("claimed").is_none(), "{taken}");
        for (command, request) in [
            (Command::Gains, r#"{"axis": "yaw", "kp": 0.03}"#),
            (Command::Lock, r#"{"action": "release"}"#),
            (Command::Lock, r#"{"action": "take"}"#),
        ] {
            let e = reply(&server.handle_from(command, Origin::Bus, Some(&as_ann(request))));
            assert_eq!(e["kind"], "locked", "{command} as Ann: {e}");
        }
        assert_eq!(server.view.config.yaw.gains.kp, 0.0375);
        // Ann's own account changes, and then gives it back.
        let ok = reply(&server.handle_from(
            Command::Gains,
            ann(),
            Some(br#"{"axis": "yaw", "kp": 0.04}"#),
        ));
        assert_eq!(ok["ok"], true, "{ok}");
        let released =
            reply(&server.handle_from(Command::Lock, ann(), Some(br#"{"action": "release"}"#)));
        assert_eq!(released["lock"]["holder"], Value::Null, "{released}");
        // Free: the claim goes through, and is logged as a claim.
        let ok =
            reply(&server.handle_from(Command::Aim, Origin::Bus, Some(&as_ann(r#"{"x_cm": 12}"#))));
        assert_eq!(ok["ok"], true, "{ok}");
        // The claimed holder does not keep Ann's account out.
        let ok = reply(&server.handle_from(Command::Aim, ann(), Some(br#"{"x_cm": 13}"#)));
        assert_eq!(ok["ok"], true, "{ok}");
        let shown = reply(&server.handle(Command::Lock, Some(br#"{"action": "show"}"#)));
        let holder = &shown["lock"]["holder"];
        assert!(holder.get("claimed").is_none(), "checked now: {shown}");
        assert!(
            shown["lock"]["remaining_s"]
                .as_f64()
                .is_some_and(|s| s > 100.0),
            "{shown}"
        );
    });
    let log = changes_sent(&r.sink);
    let claimed: Vec<_> = log.iter().filter(|c| c.by.claimed).collect();
    assert_eq!(claimed.len(), 2, "the claimed lock and aim: {log:?}");
    for c in &claimed {
        assert_eq!(c.by.id, "zenoh:ann");
        assert!(c.by.from.starts_with("claims ssh"), "{c:?}");
    }
    // Nothing that came over the bus says it came over SSH.
    assert!(log.iter().all(|c| !c.by.from.starts_with("ssh")), "{log:?}");
    let checked: Vec<_> = log.iter().filter(|c| !c.by.claimed).collect();
    assert!(
        checked
            .iter()
            .all(|c| c.by.id == "zenoh:ann" && c.by.from == "bus"),
        "{log:?}"
    );
}

#[test]
fn the_holders_requests_and_the_safe_ones_wait_in_lanes_of_their_own() {
    use crate::inbox::Lane;
    let ann = laser_bus::lock::Who::zenoh_user("ann", "bus");
    let holder = Some(&ann);
    let account = |user: &str| Origin::Account(user.into());
    let gains = br#"{"axis": "yaw", "kp": 0.04}"#;
    let lane = |command, origin: &Origin, payload: &[u8], holder| {
        super::lane(command, origin, Some(payload), holder)
    };
    assert_eq!(
        lane(Command::Gains, &account("ann"), gains, holder),
        Lane::Holder
    );
    assert_eq!(
        lane(Command::Gains, &account("mallory"), gains, holder),
        Lane::Other
    );
    // Ann's public id, only claimed: not the holder's lane.
    let forged = by("x", r#"{"axis": "yaw", "kp": 0.04}"#);
    let forged = String::from_utf8(forged)
        .expect("utf-8")
        .replace("key:x", "zenoh:ann");
    assert_eq!(
        lane(Command::Gains, &Origin::Bus, forged.as_bytes(), holder),
        Lane::Other
    );
    for (command, payload) in [
        (Command::Run, &br#"{"action": "pause"}"#[..]),
        (Command::Excite, br#"{"stop": true}"#),
        (Command::Lock, br#"{"action": "take"}"#),
    ] {
        assert_eq!(
            lane(command, &account("mallory"), payload, holder),
            Lane::Safety
        );
        assert_eq!(lane(command, &Origin::Bus, payload, None), Lane::Safety);
    }
    // Reading is no change: the holder's tuning waits with the rest.
    let tune = br#"{"axis": "yaw"}"#;
    assert_eq!(
        lane(Command::Tune, &account("ann"), tune, holder),
        Lane::Other
    );
    assert_eq!(
        lane(
            Command::Run,
            &account("mallory"),
            br#"{"action": "resume"}"#,
            holder
        ),
        Lane::Other
    );
}

/// Where a dispatched request's reply lands: its name and the reply, in
/// the order they came.
type Replies = Arc<Mutex<Vec<(&'static str, Value)>>>;

fn reply_to(replies: &Replies, name: &'static str) -> Box<dyn FnOnce(String) + Send> {
    let replies = replies.clone();
    Box::new(move |json: String| {
        replies.lock().expect("replies").push((name, reply(&json)));
    })
}

fn names(replies: &Replies) -> Vec<&'static str> {
    replies
        .lock()
        .expect("replies")
        .iter()
        .map(|(n, _)| *n)
        .collect()
}

#[test]
fn a_slow_tune_or_analysis_leaves_the_other_commands_answered_meanwhile() {
    let mut r = rig(&paper(), Mode::Running);
    // A worker that holds each job until told: as slow as the test likes.
    let (go, held) = channel();
    r.server.worker = Some(work::Worker::gated(held).expect("worker"));
    let replies = Replies::default();
    with_loop(&mut r, |server| {
        let ask = |server: &mut Server<Recorder>, command, payload: &[u8], name| {
            server.dispatch(
                command,
                Origin::InProcess,
                Some(payload),
                reply_to(&replies, name),
            );
        };
        ask(server, Command::Tune, br#"{"axis": "yaw"}"#, "tune");
        ask(
            server,
            Command::Gains,
            br#"{"axis": "yaw", "kp": 0.04}"#,
            "gains",
        );
        // While both wait: the lock is shown, the twin pauses, and another
        // change is told to try again (each change is analysed on the
        // parameters it is applied to).
        ask(server, Command::Lock, br#"{"action": "show"}"#, "lock");
        ask(server, Command::Run, br#"{"action": "pause"}"#, "pause");
        ask(
            server,
            Command::Gains,
            br#"{"axis": "yaw", "kp": 0.05}"#,
            "again",
        );
        assert_eq!(names(&replies), ["lock", "pause", "again"]);
        {
            let got = replies.lock().expect("replies");
            assert_eq!(got[0].1["ok"], true, "{}", got[0].1);
            assert_eq!(got[1].1["mode"], "paused", "{}", got[1].1);
            assert_eq!(got[2].1["kind"], "busy", "{}", got[2].1);
        }
        // Let the worker go: the tuner's answer and the change, each on
        // its own lane, in whichever order they finish.
        go.send(()).expect("gate");
        go.send(()).expect("gate");
        let deadline = std::time::Instant::now() + Duration::from_secs(120);
        while names(&replies).len() < 5 && std::time::Instant::now() < deadline {
            server.finish_done();
            thread::sleep(Duration::from_millis(5));
        }
        let mut done = names(&replies);
        done[3..].sort_unstable();
        assert_eq!(done, ["lock", "pause", "again", "gains", "tune"]);
        let got = replies.lock().expect("replies");
        let reply = |name: &str| &got.iter().find(|(n, _)| *n == name).expect(name).1;
        assert!(
            reply("tune")["gains"]["kp"].as_f64().is_some(),
            "{}",
            reply("tune")
        );
        assert_eq!(reply("gains")["ok"], true, "{}", reply("gains"));
        assert_eq!(reply("gains")["gains"]["kp"], 0.04, "{}", reply("gains"));
    });
    assert_eq!(r.engine.view().config.yaw.gains.kp, 0.04);
    // The change is on the log once it was applied.
    assert!(
        changes(&r.sink)
            .iter()
            .any(|c| c.contains("Kp 0.0375 -> 0.04")),
        "{:?}",
        changes(&r.sink)
    );
}
