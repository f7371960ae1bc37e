//! The dashboard's bus client against real `laser twin` processes: a twin
//! that goes away shows as gone and is picked up when it returns; two
//! dashboards see each other's edits.

use std::sync::Arc;
use std::time::{Duration, Instant};

use laser_bus::Keys;
use tokio::sync::mpsc;
use tui::app::{Action, App, BusEvent};
use tui::bus::{Bus, Latest};
use twin::{Axis, Gains};

use crate::bus::{TIMEOUT, free_port, hub, unique_unit};
use crate::support::scratch;

fn spawn_twin(unit: &str, port: u16, extra: &[&str]) -> std::process::Child {
    std::process::Command::new(env!("CARGO_BIN_EXE_laser"))
        .args([
            "twin",
            "--unit",
            unit,
            "-e",
            &format!("tcp/127.0.0.1:{port}"),
        ])
        .args(["--no-multicast-scouting", "-l", "tcp/127.0.0.1:0"])
        .args(extra)
        .stdin(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("laser twin")
}

/// The dashboard's two ways in: the queue of states and the lossless
/// path of presence, info and analyses.
pub(crate) struct Events {
    rx: mpsc::Receiver<BusEvent>,
    latest: Arc<Latest>,
}

pub(crate) async fn start(session: &zenoh::Session, keys: &Keys, capacity: usize) -> (Bus, Events) {
    let (tx, rx) = mpsc::channel(capacity);
    let latest = Arc::new(Latest::default());
    let who = laser_kit::local_who("test");
    let bus = Bus::start(session.clone(), keys.clone(), who, tx, latest.clone(), 5.0)
        .await
        .expect("bus");
    (bus, Events { rx, latest })
}

/// Feeds bus events to `app` until `done` holds.
pub(crate) async fn until(app: &mut App, ev: &mut Events, what: &str, done: impl Fn(&App) -> bool) {
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    while !done(app) {
        let left = deadline.saturating_duration_since(tokio::time::Instant::now());
        let got = tokio::time::timeout(left, async {
            tokio::select! {
                e = ev.rx.recv() => e.into_iter().collect::<Vec<_>>(),
                () = ev.latest.ready() => ev.latest.take(),
            }
        })
        .await;
        // A wake-up may find nothing: its events were taken with an
        // earlier one. Only the deadline ends the wait.
        match got {
            Ok(events) => {
                for e in events {
                    app.on_bus(e, Instant::now());
                }
            }
            Err(_) => panic!("waited for {what}"),
        }
    }
}

/// A dashboard's bus and app on `keys` joining now, fed until its first
/// state: the sim time its error plot starts at.
pub(crate) async fn join(session: &zenoh::Session, keys: &Keys) -> (Bus, Events, App, f64) {
    let (bus, mut events) = start(session, keys, 8192).await;
    let mut app = App::new(keys.unit(), 5.0);
    until(&mut app, &mut events, "the first state", |a| {
        a.state.is_some()
    })
    .await;
    let first = app.history.errors().next().expect("a sample").t_s;
    (bus, events, app, first)
}

#[tokio::test(flavor = "multi_thread")]
async fn a_twin_that_goes_is_shown_gone_and_is_picked_up_when_it_returns() {
    let port = free_port();
    let session = hub(port).await;
    let unit = unique_unit("tui-back");
    let keys = Keys::new(&unit).expect("unit");
    let (bus, mut rx) = start(&session, &keys, 8192).await;
    let mut app = App::new(&unit, 5.0);
    assert!(!app.twin_alive());

    let mut first = spawn_twin(&unit, port, &[]);
    until(&mut app, &mut rx, "the twin, its info and analyses", |a| {
        a.twin_alive()
            && a.info.is_some()
            && a.analyses.iter().all(Option::is_some)
            && a.state.is_some()
    })
    .await;
    assert_eq!(app.live_gains(Axis::Yaw), Gains::PAPER_TUNED);

    first.kill().expect("kill");
    let _ = first.wait();
    until(&mut app, &mut rx, "the twin gone", |a| !a.twin_alive()).await;

    // It comes back with other gains: the dashboard asks again.
    let dir = scratch("tui-back");
    let text = std::fs::read_to_string(crate::support::repo_root().join("config/paper.toml"))
        .expect("paper.toml");
    let path = dir.join("other.toml");
    std::fs::write(&path, text.replace("kp = 0.0375", "kp = 0.02")).expect("write");
    let mut second = spawn_twin(&unit, port, &["--config", &path.to_string_lossy()]);
    until(
        &mut app,
        &mut rx,
        "the twin back with its new gains and analysis",
        |a| {
            a.twin_alive()
                && a.live_gains(Axis::Yaw).kp == 0.02
                && a.analyses[0].as_ref().is_some_and(|x| x.gains.kp == 0.02)
        },
    )
    .await;
    drop(bus);
    let _ = second.kill();
    let _ = second.wait();
    session.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn two_dashboards_see_each_others_edits() {
    let port = free_port();
    let session = hub(port).await;
    let unit = unique_unit("tui-two");
    let keys = Keys::new(&unit).expect("unit");
    let mut twin = spawn_twin(&unit, port, &[]);
    let (one, mut rx1) = start(&session, &keys, 8192).await;
    let (two, mut rx2) = start(&session, &keys, 8192).await;
    let (mut a1, mut a2) = (App::new(&unit, 5.0), App::new(&unit, 5.0));
    until(&mut a1, &mut rx1, "dashboard 1 ready", |a| {
        a.twin_alive() && a.info.is_some()
    })
    .await;
    until(&mut a2, &mut rx2, "dashboard 2 ready", |a| {
        a.twin_alive() && a.info.is_some()
    })
    .await;

    let g = Gains {
        kd: 0.002,
        ..Gains::PAPER_TUNED
    };
    one.send(Action::SendGains(Axis::Pitch, g));
    until(&mut a1, &mut rx1, "the reply to dashboard 1", |a| {
        a.live_gains(Axis::Pitch) == g
    })
    .await;
    until(&mut a2, &mut rx2, "the edit seen by dashboard 2", |a| {
        a.live_gains(Axis::Pitch) == g && a.analyses[1].as_ref().is_some_and(|x| x.gains == g)
    })
    .await;
    // A refused edit is shown to the one who sent it.
    two.send(Action::SendGains(
        Axis::Yaw,
        Gains {
            n: -1.0,
            ..Gains::PAPER_TUNED
        },
    ));
    until(
        &mut a2,
        &mut rx2,
        "the refusal",
        |a| matches!(&a.editor.note, Some(tui::editor::Note::Refused(m)) if m.contains("n = -1")),
    )
    .await;
    tokio::time::sleep(Duration::from_millis(10)).await;
    let _ = twin.kill();
    let _ = twin.wait();
    drop((one, two));
    session.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_flood_of_states_cannot_push_out_presence_and_two_recorders_count_as_two() {
    let port = free_port();
    let session = hub(port).await;
    let unit = unique_unit("tui-flood");
    let keys = Keys::new(&unit).expect("unit");
    // A small queue that nobody reads while the flood comes.
    let (bus, mut ev) = start(&session, &keys, 16).await;
    let peer = crate::bus::client(&format!("tcp/127.0.0.1:{port}")).await;
    let token = |name: &str| format!("{}/alive/recorder/{name}", keys.prefix());
    let a = peer
        .liveliness()
        .declare_token(token("a"))
        .await
        .expect("token a");
    let _b = peer
        .liveliness()
        .declare_token(token("b"))
        .await
        .expect("token b");
    let config = tui::fixture::paper();
    let states: Vec<String> = tui::fixture::states(&config, 5.0)
        .iter()
        .map(|s| serde_json::to_string(s).expect("json"))
        .collect();
    let publisher = peer
        .declare_publisher(keys.state())
        .await
        .expect("publisher");
    for s in &states {
        publisher.put(s.clone()).await.expect("put");
    }
    a.undeclare().await.expect("undeclare a");
    for s in &states {
        publisher.put(s.clone()).await.expect("put");
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut app = App::new(&unit, 5.0);
    until(&mut app, &mut ev, "one recorder left", |a| {
        a.presence.recorders.len() == 1 && a.state.is_some()
    })
    .await;
    assert!(app.presence.recorder);
    assert!(
        app.presence.recorders.iter().all(|r| r.ends_with("/b")),
        "{:?}",
        app.presence.recorders
    );
    drop(bus);
    peer.close().await.expect("close peer");
    session.close().await.expect("close");
}
