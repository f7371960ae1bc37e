//! `laser fleet` on a lab: a router (the shipped fleet configuration) and
//! five twins in client mode with their own units and gains, multicast
//! off; one killed goes, one started comes.

use std::process::{Command, Stdio};
use std::time::Instant;

use serde_json::{Value, json};
use twin::bus::Keys;

use crate::bus::{TIMEOUT, free_port, get_one, unique_unit, wait_alive};
use crate::support::{Killed, laser, laser_router};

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
    let out = laser(&[
        "fleet",
        "--json",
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

#[tokio::test(flavor = "multi_thread")]
async fn the_fleet_lists_every_unit_with_its_own_margins_as_they_come_and_go() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let _router = router(&endpoint);
    let units: Vec<String> = (0..6).map(|i| unique_unit(&format!("fleet{i}"))).collect();
    let mut twins: Vec<Option<Killed>> = units[..5]
        .iter()
        .map(|u| Some(twin(u, &endpoint)))
        .collect();
    // Each its own Kp on yaw.
    let s = crate::bus::client(&endpoint).await;
    let mut pm = Vec::new();
    for (i, u) in units[..5].iter().enumerate() {
        let keys = Keys::new(u).expect("unit");
        wait_alive(&s, &keys).await;
        let kp = 0.02 + 0.01 * i as f64;
        let reply = get_one(
            &s,
            &keys.cmd(twin::bus::Command::Gains),
            Some(&json!({"axis": "yaw", "kp": kp}).to_string()),
        )
        .await;
        assert_eq!(reply["ok"], true, "{reply}");
        pm.push(reply["analysis"]["closed_loop_with_delay"]["margins"]["phase_margin_deg"].clone());
    }
    let kp_of = |r: &Value| {
        units
            .iter()
            .position(|u| r["unit"] == u.as_str())
            .map(|i| 0.02 + 0.01 * i as f64)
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
