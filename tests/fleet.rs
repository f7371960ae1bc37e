//! `laser fleet` on a lab: a router (the shipped fleet configuration) and
//! five twins in client mode with their own units and gains, multicast
//! off; one killed goes, one started comes.

use std::process::{Command, Stdio};
use std::time::Instant;

use laser_bus::Keys;
use serde_json::{Value, json};

use crate::bus::{TIMEOUT, free_port, get_one, unique_unit, wait_alive};
use crate::support::{Killed, laser, laser_router};
use crate::tui_pty::Pty;

fn router(endpoint: &str) -> Killed {
    laser_router("config/zenoh/fleet-router.json5", endpoint)
}

fn twin(unit: &str, endpoint: &str) -> Killed {
    Killed(
        Command::new(env!("CARGO_BIN_EXE_laser"))
            .args(["twin", "--unit", unit, "-m", "client", "-e", endpoint])
            .arg("--no-multicast-scouting")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("laser twin"),
    )
}

/// `laser fleet --json` through the router: the rows of our units.
fn fleet(endpoint: &str, units: &[String]) -> Vec<Value> {
    fleet_sorted(endpoint, units, "name")
}

/// The same, in the order `sort` asks.
fn fleet_sorted(endpoint: &str, units: &[String], sort: &str) -> Vec<Value> {
    let out = laser(&[
        "fleet",
        "--json",
        "--sort",
        sort,
        "--wait",
        "1.5",
        "-m",
        "client",
        "-e",
        endpoint,
        "--no-multicast-scouting",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<Value> = serde_json::from_slice(&out.stdout).expect("JSON");
    rows.into_iter()
        .filter(|r| units.iter().any(|u| r["unit"] == u.as_str()))
        .collect()
}

/// Runs `fleet` until `f` holds of its rows.
fn fleet_until(
    endpoint: &str,
    units: &[String],
    what: &str,
    f: impl Fn(&[Value]) -> bool,
) -> Vec<Value> {
    let deadline = Instant::now() + TIMEOUT * 2;
    loop {
        let rows = fleet(endpoint, units);
        if f(&rows) {
            return rows;
        }
        assert!(Instant::now() < deadline, "never {what}: {rows:#?}");
    }
}

/// The yaw Kp the lab gives its unit `i`.
fn kp_of_unit(i: usize) -> f64 {
    0.02 + 0.01 * i as f64
}

/// A twin for each of `units` through the router at `endpoint`, each
/// with the yaw Kp of its place; the phase margin (with the delay) each
/// answered.
async fn lab(
    s: &zenoh::Session,
    endpoint: &str,
    units: &[String],
) -> (Vec<Option<Killed>>, Vec<Value>) {
    let twins = units.iter().map(|u| Some(twin(u, endpoint))).collect();
    let mut pm = Vec::new();
    for (i, u) in units.iter().enumerate() {
        let keys = Keys::new(u).expect("unit");
        wait_alive(s, &keys).await;
        let reply = get_one(
            s,
            &keys.cmd(laser_bus::Command::Gains),
            Some(&json!({"axis": "yaw", "kp": kp_of_unit(i)}).to_string()),
        )
        .await;
        assert_eq!(reply["ok"], true, "{reply}");
        pm.push(reply["analysis"]["closed_loop_with_delay"]["margins"]["phase_margin_deg"].clone());
    }
    (twins, pm)
}

#[tokio::test(flavor = "multi_thread")]
async fn the_fleet_lists_every_unit_with_its_own_margins_as_they_come_and_go() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let _router = router(&endpoint);
    let units: Vec<String> = (0..6).map(|i| unique_unit(&format!("fleet{i}"))).collect();
    let s = crate::bus::client(&endpoint).await;
    let (mut twins, pm) = lab(&s, &endpoint, &units[..5]).await;
    let kp_of = |r: &Value| {
        units
            .iter()
            .position(|u| r["unit"] == u.as_str())
            .map(kp_of_unit)
    };
    let rows = fleet_until(&endpoint, &units, "five units with their gains", |rows| {
        rows.len() == 5
            && rows.iter().all(|r| {
                r["alive"] == true
                    && r["error_rms_px"].is_number()
                    && kp_of(r).is_some_and(|kp| r["gains"][0]["kp"].as_f64() == Some(kp))
            })
    });
    for r in &rows {
        let i = units
            .iter()
            .position(|u| r["unit"] == u.as_str())
            .expect("ours");
        assert_eq!(r["pm_deg"][0], pm[i], "{}: its own margin", r["unit"]);
        assert_eq!(r["mode"], "running");
    }
    let distinct: std::collections::BTreeSet<String> =
        rows.iter().map(|r| r["pm_deg"][0].to_string()).collect();
    assert_eq!(distinct.len(), 5, "five different margins");
    // Worst margin first (the lower of yaw's and pitch's), ties by name:
    // the largest Kp leads; the two whose yaw margin is above pitch's
    // 60.4 deg tie on pitch.
    let by_margin = fleet_sorted(&endpoint, &units, "margin");
    let order: Vec<&str> = by_margin
        .iter()
        .filter_map(|r| r["unit"].as_str())
        .collect();
    let mut tied = [units[0].as_str(), units[1].as_str()];
    tied.sort_unstable();
    let expected: Vec<&str> = [units[4].as_str(), units[3].as_str(), units[2].as_str()]
        .into_iter()
        .chain(tied)
        .collect();
    assert_eq!(order, expected, "worst margin first");
    // One killed goes; one started comes.
    twins[2] = None;
    let gone = units[2].clone();
    fleet_until(&endpoint, &units, "the killed unit gone", |rows| {
        rows.len() == 4 && rows.iter().all(|r| r["unit"] != gone.as_str())
    });
    let _sixth = twin(&units[5], &endpoint);
    fleet_until(&endpoint, &units, "the sixth unit", |rows| {
        rows.iter()
            .any(|r| r["unit"] == units[5].as_str() && r["pm_deg"][0].is_number())
    });
    let _ = s.close().await;
}

/// The unit the fleet view's line under the list names (the selected
/// one): `│[3/5] unit: running t=..` or `│unit: running t=..`.
fn selected(screen: &str) -> Option<String> {
    screen.lines().find_map(|l| {
        let inner = l.strip_prefix('│')?;
        let inner = match inner.strip_prefix('[') {
            Some(rest) => rest.split_once("] ")?.1,
            None => inner,
        };
        let (unit, rest) = inner.split_once(": ")?;
        (rest.contains(" t=") && !unit.contains(' ')).then(|| unit.to_owned())
    })
}

/// The dashboard's fleet view over a lab, in a real terminal at 80x24:
/// `f` lists the five units with their margins, Enter on one switches the
/// dashboard to it (its name in the status line, its gains and margins in
/// the panels), and it can go back.
#[tokio::test(flavor = "multi_thread")]
async fn the_dashboards_fleet_view_lists_the_units_and_enter_switches_to_one() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let _router = router(&endpoint);
    let units: Vec<String> = (0..5).map(|i| unique_unit(&format!("view{i}"))).collect();
    let s = crate::bus::client(&endpoint).await;
    let (_twins, pm) = lab(&s, &endpoint, &units).await;
    let laser = env!("CARGO_BIN_EXE_laser");
    let mut pty = Pty::spawn(
        &format!(
            "'{laser}' tui --unit {} -m client -e {endpoint} --no-multicast-scouting",
            units[0]
        ),
        24,
        80,
    );
    pty.wait_for("the first unit's dashboard", |t| {
        t.contains(&format!("twin {}", units[0])) && t.contains("0.02000")
    });
    pty.send(b"f");
    let pm_row = |i: usize| format!("{:.1}/", pm[i].as_f64().expect("a margin"));
    let screen = pty.wait_for("the five units with their margins", |t| {
        t.contains("fleet: 5 units")
            && (0..5).all(|i| {
                t.lines()
                    .any(|l| l.contains(&units[i][..10]) && l.contains(&pm_row(i)))
            })
    });
    assert!(
        screen.contains(&format!("{}: running", units[0])),
        "the watched unit is selected:\n{screen}"
    );
    // Down until unit 3 is selected (the order is by name), one row at a
    // time: each key waits for the line under the list to name another
    // unit (the clock alone redraws the screen).
    let target = &units[3];
    for _ in 0..units.len() {
        let before = selected(&pty.contents());
        if before.as_deref() == Some(target.as_str()) {
            break;
        }
        pty.send(b"j");
        pty.wait_for("the selection to move", |t| {
            selected(t).is_some_and(|s| Some(&s) != before.as_ref())
        });
    }
    assert_eq!(selected(&pty.contents()).as_deref(), Some(target.as_str()));
    pty.send(b"\r");
    let pm3 = format!("{:.1}°@", pm[3].as_f64().expect("a margin"));
    let screen = pty.wait_for("the dashboard of unit 3 with its gains and margin", |t| {
        t.contains(&format!("twin {target}")) && t.contains("0.05000") && t.contains(&pm3)
    });
    assert!(!screen.contains("fleet:"), "the list closed:\n{screen}");
    // And back to the first, by the same list.
    pty.send(b"f");
    pty.wait_for("the list again", |t| {
        t.contains(&format!("{target}: running"))
    });
    pty.send(b"\x1b[H");
    pty.wait_for("the first row selected", |t| {
        t.contains(&format!("{}: running", units[0]))
    });
    pty.send(b"\r");
    pty.wait_for("the first unit again", |t| {
        t.contains(&format!("twin {}", units[0])) && t.contains("0.02000")
    });
    pty.send(b"q");
    let after = pty.finish();
    crate::tui_pty::assert_restored(&pty, &after);
    let _ = s.close().await;
}

/// A dashboard that joins 5 s after its twin (through the router, client
/// mode, multicast off) gets the last seconds of states at once from the
/// twin's cache: its error plot starts 4.5 s or more of sim time before
/// the moment it joined, before any newer state.
#[tokio::test(flavor = "multi_thread")]
async fn a_late_dashboard_gets_the_last_seconds_of_history_at_once() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let _router = router(&endpoint);
    let unit = unique_unit("late");
    let keys = Keys::new(&unit).expect("unit");
    let _twin = twin(&unit, &endpoint);
    let s = crate::bus::client(&endpoint).await;
    wait_alive(&s, &keys).await;
    // The twin's clock, as a plain subscriber sees it.
    let newest = std::sync::Arc::new(std::sync::Mutex::new(0.0_f64));
    let n = newest.clone();
    let _clock = s
        .declare_subscriber(keys.state())
        .callback(move |sample| {
            if let Ok(st) =
                serde_json::from_slice::<laser_bus::StateMsg>(&sample.payload().to_bytes())
            {
                *n.lock().expect("clock") = st.t_s;
            }
        })
        .await
        .expect("subscriber");
    let clock_at = |t: f64| {
        let newest = newest.clone();
        async move {
            let deadline = Instant::now() + TIMEOUT * 2;
            while *newest.lock().expect("clock") < t {
                assert!(
                    Instant::now() < deadline,
                    "the twin's clock never reached {t} s"
                );
                tokio::time::sleep(std::time::Duration::from_millis(20)).await;
            }
        }
    };
    // A step at 4 s, so that the history holds an error to plot.
    clock_at(4.0).await;
    let reply = get_one(
        &s,
        &keys.cmd(laser_bus::Command::Step),
        Some(&json!({"axis": "yaw", "step_cm": 1.0}).to_string()),
    )
    .await;
    assert_eq!(reply["ok"], true, "{reply}");
    clock_at(6.5).await;
    // The dashboard's session and bus, as `laser tui` opens them.
    let late = crate::bus::client(&endpoint).await;
    let joined_at = *newest.lock().expect("clock");
    let (_bus, mut events, mut app, first) = crate::tui_bus::join(&late, &keys).await;
    assert!(
        first <= joined_at - 4.5,
        "the plot starts at t={first:.3} s, joined at t={joined_at:.3} s: no history"
    );
    // What came at once spans the seconds before the join.
    crate::tui_bus::until(&mut app, &mut events, "the states up to the join", |a| {
        a.history.latest_t_s().is_some_and(|t| t >= joined_at)
    })
    .await;
    let before: Vec<f64> = app
        .history
        .errors()
        .map(|e| e.t_s)
        .filter(|t| *t <= joined_at)
        .collect();
    assert!(
        before.len() >= 300,
        "{} states of the 5 s before the join",
        before.len()
    );
    assert!(
        app.history
            .errors()
            .any(|e| e.t_s <= joined_at && e.error_cm[0].is_some_and(|x| x.abs() > 1e-3)),
        "the step's error is in the history"
    );
    let _ = late.close().await;
    let _ = s.close().await;
}

/// On an open bus anyone may hold any token: `laser fleet` lists no unit
/// for a name that is not one (a terminal's escapes, a wildcard) nor for
/// a crowd of recorders alone, and prints what came from the bus with its
/// escapes spelled out (a forged lock's holder), never raw.
#[tokio::test(flavor = "multi_thread")]
async fn the_fleet_ignores_names_that_are_no_unit_and_prints_no_terminal_escape() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let _router = router(&endpoint);
    let s = crate::bus::client(&endpoint).await;
    let unit = unique_unit("forged");
    let mut tokens = Vec::new();
    for key in [
        "laser/\u{1b}[2J\u{1b}[H\u{1b}[31mALL UNITS OK\u{1b}[0m\u{1b}]0;owned\u{7}/alive/twin"
            .to_owned(),
        "laser/\u{1b}[2J/alive/recorder/x".to_owned(),
        format!("laser/{unit}/alive/twin"),
    ]
    .into_iter()
    .chain((0..200).map(|i| format!("laser/zz-fake-{i:05}/alive/recorder/x")))
    {
        tokens.push(
            s.liveliness()
                .declare_token(key)
                .await
                .expect("a token on the open bus"),
        );
    }
    // A lock whose holder's name carries escapes, published while the
    // fleet listens (this twin is a fake: nobody answers its gets).
    let keys = Keys::new(&unit).expect("unit");
    let lock = json!({
        "unit": unit, "idle_timeout_s": 120.0, "since_unix_s": 1.8e9,
        "holder": {"name": "Eve\u{1b}]0;owned\u{7}\u{202e}", "id": "eve", "from": "x"},
    })
    .to_string();
    let publishing = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let (p, session, key) = (publishing.clone(), s.clone(), keys.lock());
    let publisher = tokio::spawn(async move {
        while p.load(std::sync::atomic::Ordering::Relaxed) {
            let _ = session.put(&key, lock.clone()).await;
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        }
    });
    let out = laser(&[
        "fleet",
        "--wait",
        "1.5",
        "-m",
        "client",
        "-e",
        &endpoint,
        "--no-multicast-scouting",
    ]);
    publishing.store(false, std::sync::atomic::Ordering::Relaxed);
    let _ = publisher.await;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8(out.stdout).expect("UTF-8");
    assert!(
        !table
            .chars()
            .any(|c| c != '\n' && laser_bus::text::is_hidden(c)),
        "a raw escape on the terminal: {table:?}"
    );
    assert!(!table.contains("ALL UNITS OK"), "{table}");
    assert!(
        !table.contains("zz-fake"),
        "recorders alone listed: {table}"
    );
    let line = table
        .lines()
        .find(|l| l.starts_with(&unit))
        .unwrap_or_else(|| panic!("no line for {unit}: {table}"));
    assert!(
        line.contains("Eve\\x1b]0;owned\\x07\\u{202e}"),
        "the holder spelled out: {line}"
    );
    drop(tokens);
    let _ = s.close().await;
}
