//! The keys and bus events a user would notice.

use std::time::Instant;

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use laser_bus::{AimPoint, RunAction};
use twin::{Axis, Gains};

use super::*;
use crate::editor::Note;
use crate::fixture;
use crate::replay::{ReplayCmd, ReplayStatus};

fn key(c: KeyCode) -> KeyEvent {
    KeyEvent::new(c, KeyModifiers::NONE)
}

fn type_keys(app: &mut App, text: &str) -> Vec<Action> {
    text.chars()
        .filter_map(|c| app.handle_key(key(KeyCode::Char(c))))
        .collect()
}

#[test]
fn typing_a_gain_and_enter_sends_it_to_the_twin() {
    let mut app = fixture::app(Instant::now());
    assert!(
        type_keys(&mut app, "e0.05").is_empty(),
        "nothing sent while typing"
    );
    let sent = app.handle_key(key(KeyCode::Enter));
    let expected = Gains {
        kp: 0.05,
        ..Gains::PAPER_TUNED
    };
    assert_eq!(sent, Some(Action::SendGains(Axis::Yaw, expected)));
    // The preview follows what was typed.
    let p = app.previews[0]
        .as_ref()
        .and_then(|p| p.as_ref().ok())
        .expect("preview");
    assert_eq!(p.gains, expected);
}

#[test]
fn nudging_pitch_kd_and_escape_sends_nothing() {
    let mut app = fixture::app(Instant::now());
    type_keys(&mut app, "p");
    app.handle_key(key(KeyCode::Down));
    app.handle_key(key(KeyCode::Down));
    assert_eq!(app.editor.field, crate::editor::Field::Kd);
    type_keys(&mut app, "]]-");
    let g = app.editor.gains(Axis::Pitch, app.live_gains(Axis::Pitch));
    assert!((g.kd - 0.0016 * 1.1 * 1.1 / 1.01).abs() < 1e-12, "{}", g.kd);
    app.handle_key(key(KeyCode::Esc));
    assert_eq!(app.handle_key(key(KeyCode::Enter)), None);
}

#[test]
fn invalid_entries_are_refused_in_the_editor() {
    let mut app = fixture::app(Instant::now());
    type_keys(&mut app, "e-");
    assert_eq!(app.handle_key(key(KeyCode::Enter)), None);
    assert!(matches!(&app.editor.note, Some(Note::Refused(m)) if m.contains("not a number")));
    app.handle_key(key(KeyCode::Backspace));
    type_keys(&mut app, "1e9x");
    assert!(matches!(&app.editor.note, Some(Note::Refused(m)) if m.contains("`x`")));
}

#[test]
fn a_rejected_command_is_shown_and_an_accepted_one_goes_live() {
    let mut app = fixture::app(Instant::now());
    type_keys(&mut app, "]");
    let Some(Action::SendGains(axis, g)) = app.handle_key(key(KeyCode::Enter)) else {
        panic!("gains sent");
    };
    app.on_bus(
        BusEvent::Reply(
            Asked::Gains(axis),
            Err(Refused::from_reply(&serde_json::json!({
                "ok": false, "error": "kp = 9: too much", "kind": "invalid_value", "field": "kp",
            }))),
        ),
        Instant::now(),
    );
    assert_eq!(
        app.editor.note,
        Some(Note::Refused(
            "refused by the twin: kp = 9: too much".into()
        ))
    );
    assert_eq!(app.live_gains(axis), Gains::PAPER_TUNED, "nothing changed");
    let reply = serde_json::json!({"ok": true, "axis": "yaw", "gains": g});
    app.on_bus(
        BusEvent::Reply(Asked::Gains(axis), Ok(reply)),
        Instant::now(),
    );
    assert_eq!(app.live_gains(axis), g);
    assert_eq!(app.editor.pending(axis, g), None);
}

#[test]
fn a_refusal_is_read_by_its_kind_a_lock_names_its_holder_and_busy_asks_again() {
    let mut app = fixture::app(Instant::now());
    let free = laser_bus::lock::LockMsg {
        unit: "gm6".into(),
        holder: None,
        since_unix_s: None,
        expires_unix_s: None,
        remaining_s: None,
        idle_timeout_s: 120.0,
    };
    app.on_bus(BusEvent::Lock(Box::new(free)), Instant::now());
    let locked = serde_json::json!({
        "ok": false,
        "error": "locked by Ann since 10:41:07 UTC; Bob changes nothing until it is released or lapses",
        "kind": "locked",
        "holder": {"name": "Ann", "id": "SHA256:ann", "from": "ssh"},
    });
    app.on_bus(
        BusEvent::Reply(Asked::Aim, Err(Refused::from_reply(&locked))),
        Instant::now(),
    );
    let holder = app.lock.as_ref().and_then(|l| l.holder.as_ref());
    assert_eq!(
        holder.map(|h| h.name.as_str()),
        Some("Ann"),
        "the status line names her"
    );
    assert!(
        matches!(&app.status, Some(Note::Refused(m)) if m.starts_with("aim refused: locked by Ann")),
        "{:?}",
        app.status
    );
    let busy = serde_json::json!({
        "ok": false, "error": "the twin is busy: too many requests waiting", "kind": "busy",
    });
    app.on_bus(
        BusEvent::Reply(Asked::Run, Err(Refused::from_reply(&busy))),
        Instant::now(),
    );
    assert_eq!(
        app.status,
        Some(Note::Refused(
            "run command refused: the twin is busy: too many requests waiting; try again in a \
             moment"
                .into()
        ))
    );
    // Nobody answered: no kind, the words as they are.
    app.on_bus(
        BusEvent::Reply(Asked::Lock, Err(Refused::unanswered("no twin answered"))),
        Instant::now(),
    );
    assert_eq!(app.status, Some(Note::Refused("no twin answered".into())));
}

#[test]
fn gains_changed_by_someone_else_appear() {
    let mut app = fixture::app(Instant::now());
    let mut config = fixture::paper();
    config.pitch.gains.kp = 0.02;
    app.on_bus(
        BusEvent::Info(Box::new(fixture::info(&config, 2.0))),
        Instant::now(),
    );
    assert_eq!(app.live_gains(Axis::Pitch).kp, 0.02);
    let p = app.previews[1]
        .as_ref()
        .and_then(|p| p.as_ref().ok())
        .expect("preview");
    assert_eq!(p.gains.kp, 0.02, "the preview is of the new live gains");
}

#[test]
fn aim_keys_move_the_aim_point_and_steps_go_to_the_edited_axis() {
    let mut app = fixture::app(Instant::now());
    let a = app.aim();
    assert_eq!(
        app.handle_key(key(KeyCode::Right)),
        Some(Action::SendAim(AimPoint {
            x_cm: a.x_cm + AIM_STEP_CM,
            y_cm: a.y_cm
        }))
    );
    type_keys(&mut app, "p");
    assert_eq!(
        type_keys(&mut app, "S"),
        vec![Action::SendStep(Axis::Pitch, -STEP_CM)]
    );
    assert_eq!(
        type_keys(&mut app, " "),
        vec![Action::Run(RunAction::Pause, None)]
    );
    // The aim point never leaves the screen.
    let mut far = app.clone();
    if let Some(s) = &mut far.state {
        s.yaw.aim_cm = 30.3;
    }
    assert_eq!(
        far.handle_key(key(KeyCode::Right)),
        Some(Action::SendAim(AimPoint {
            x_cm: 30.3,
            y_cm: a.y_cm
        }))
    );
}

#[test]
fn typed_coordinates_move_the_aim_point_and_bad_ones_are_refused() {
    let mut app = fixture::app(Instant::now());
    assert!(type_keys(&mut app, "g20 10.5").is_empty());
    assert_eq!(
        app.handle_key(key(KeyCode::Enter)),
        Some(Action::SendAim(AimPoint {
            x_cm: 20.0,
            y_cm: 10.5
        }))
    );
    type_keys(&mut app, "g40 1");
    assert_eq!(app.handle_key(key(KeyCode::Enter)), None);
    assert!(
        matches!(&app.status, Some(Note::Refused(m)) if m.contains("x = 40")),
        "{:?}",
        app.status
    );
    app.handle_key(key(KeyCode::Esc));
    type_keys(&mut app, "g5");
    assert_eq!(
        app.handle_key(key(KeyCode::Enter)),
        None,
        "one number is not a point"
    );
}

#[test]
fn in_a_replay_keys_drive_the_player_and_commands_are_refused() {
    let mut app = fixture::app(Instant::now());
    app.replay = Some(ReplayStatus {
        name: "sample.mcap".into(),
        position_s: 1.0,
        duration_s: 10.0,
        playing: true,
        speed: 1.0,
    });
    assert_eq!(
        type_keys(&mut app, " "),
        vec![Action::Replay(ReplayCmd::Toggle)]
    );
    assert_eq!(
        app.handle_key(key(KeyCode::Left)),
        Some(Action::Replay(ReplayCmd::Seek(-1.0)))
    );
    assert_eq!(
        type_keys(&mut app, ">"),
        vec![Action::Replay(ReplayCmd::Speed(2.0))]
    );
    assert!(type_keys(&mut app, "s").is_empty());
    assert!(matches!(&app.status, Some(Note::Refused(m)) if m.contains("no twin")));
    // The editor still previews.
    type_keys(&mut app, "]");
    assert!(
        app.editor
            .pending(Axis::Yaw, app.live_gains(Axis::Yaw))
            .is_some()
    );
}

#[test]
fn r_asks_to_record() {
    let mut app = fixture::app(Instant::now());
    assert_eq!(type_keys(&mut app, "R"), vec![Action::ToggleRecording]);
}

#[test]
fn ctrl_c_and_q_quit() {
    let mut app = fixture::app(Instant::now());
    app.handle_key(KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL));
    assert!(app.quit);
    let mut app = fixture::app(Instant::now());
    type_keys(&mut app, "q");
    assert!(app.quit);
}

#[test]
fn the_real_time_factor_is_measured_on_arrivals() {
    // The fixture's states arrive exactly in real time.
    let app = fixture::app(Instant::now());
    let rtf = app.rtf.expect("measured");
    assert!((rtf - 1.0).abs() < 1e-6, "{rtf}");
}

#[test]
fn t_puts_the_tuners_proposal_in_the_editor_and_sends_nothing_until_enter() {
    let mut app = fixture::app(Instant::now());
    if let Some(info) = app.info.as_mut() {
        info.delay_ms = 5.0;
    }
    type_keys(&mut app, "p");
    assert!(type_keys(&mut app, "t").is_empty(), "t sends nothing");
    let live = app.live_gains(Axis::Pitch);
    let proposed = app.editor.pending(Axis::Pitch, live).expect("a proposal");
    let p = app.previews[Axis::Pitch as usize]
        .as_ref()
        .and_then(|p| p.as_ref().ok())
        .expect("preview");
    assert_eq!(p.gains, proposed);
    let pm = p
        .closed_loop_with_delay
        .margins
        .phase_margin_deg
        .expect("pm");
    assert!((pm - 60.0).abs() < 1.0, "{pm}");
    let note = match &app.editor.note {
        Some(Note::Info(text)) => text.clone(),
        other => panic!("{other:?}"),
    };
    assert!(
        note.starts_with("tuned pitch: PM 60.0 deg at 8.29 Hz"),
        "{note}"
    );
    // The guard judged it against the live gains: a large step in each.
    let v = app.verdicts[Axis::Pitch as usize]
        .as_ref()
        .and_then(|v| v.as_ref().ok())
        .expect("verdict");
    assert!(v.violations.iter().any(|x| x.rule == "max_ratio"), "{v:?}");
    assert_eq!(
        app.handle_key(key(KeyCode::Enter)),
        Some(Action::SendGains(Axis::Pitch, proposed))
    );
}

#[test]
fn gains_go_to_the_hardware_only_with_a_controller_and_a_roll_back_shows_at_once() {
    use laser_bus::hw::{AxisGains, HwEvent, HwEventKind, HwGains, HwTrip};
    let now = Instant::now();
    let mut app = fixture::app(now);
    // No bridge: the toggle is refused and edits stay with the twin.
    assert_eq!(app.handle_key(key(KeyCode::Char('h'))), None);
    assert_eq!(app.target, Target::Twin);
    assert!(matches!(&app.editor.note, Some(Note::Refused(_))));
    let hw = Gains::PAPER_HARDWARE;
    app.on_bus(
        BusEvent::Token("laser/gm6/alive/bridge/udp-json".into(), true),
        now,
    );
    app.on_bus(
        BusEvent::HwGains(HwGains {
            seq: Some(1),
            t_s: Some(1000.0),
            yaw: hw,
            pitch: hw,
        }),
        now,
    );
    app.handle_key(key(KeyCode::Char('h')));
    assert_eq!(app.target, Target::Hardware);
    // Edits start from the hardware's gains and go to the bridge.
    assert_eq!(app.live_gains(Axis::Yaw), hw);
    app.handle_key(key(KeyCode::Char(']')));
    let sent = app.handle_key(key(KeyCode::Enter));
    let want = Gains {
        kp: hw.kp * 1.1,
        ..hw
    };
    assert_eq!(sent, Some(Action::SendHwGains(Axis::Yaw, want)));
    // The watch rolls back: the status line says so, the gains in force are
    // the old ones.
    let both = |g| AxisGains { yaw: g, pitch: hw };
    app.on_bus(
        BusEvent::HwEvent(Box::new(HwEvent {
            kind: HwEventKind::RolledBack,
            t_s: 1003.0,
            watched_from_t_s: 1001.0,
            unix_time_s: 0.0,
            trip: Some(HwTrip {
                rule: "rms_growth".into(),
                axis: Some(Axis::Yaw),
                value: 3.2,
                limit: 2.0,
                message: "yaw pixel-error RMS grew x3.2 > x2".into(),
            }),
            before: both(want),
            after: both(hw),
        })),
        now,
    );
    match &app.status {
        Some(Note::Refused(text)) => {
            assert!(
                text.starts_with("HARDWARE ROLLED BACK: yaw pixel-error RMS"),
                "{text}"
            );
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(app.live_gains(Axis::Yaw), hw);
    // Back to the twin: its own gains again.
    app.handle_key(key(KeyCode::Char('h')));
    assert_eq!(app.target, Target::Twin);
    assert_eq!(app.live_gains(Axis::Yaw), Gains::PAPER_TUNED);
}

#[test]
fn the_fleet_view_sorts_keeps_the_selection_on_its_unit_and_enter_switches() {
    let now = Instant::now();
    let mut app = fixture::app(now);
    app.unit = "unit-03".into();
    assert_eq!(app.handle_key(key(KeyCode::Char('f'))), None);
    assert!(app.fleet.is_some(), "f opens it");
    app.on_fleet(Vec::new(), now);
    assert!(
        !app.fleet.as_ref().is_some_and(|v| v.heard),
        "still listening"
    );
    app.on_fleet(fixture::fleet_rows(12), now);
    let view = app.fleet.as_ref().expect("open");
    assert_eq!(
        view.selected.as_deref(),
        Some("unit-03"),
        "the watched unit"
    );
    // Worst margin first: unit-11 (49 deg), then down to unit-00 (60).
    app.handle_key(key(KeyCode::Char('s')));
    let view = app.fleet.as_ref().expect("open");
    assert_eq!(view.sort, crate::fleet::SortBy::Margin);
    assert_eq!(view.rows[0].unit, "unit-11");
    assert_eq!(
        view.selected_index(),
        Some(8),
        "unit-03 moved, still selected"
    );
    // Largest error first, then by name again.
    app.handle_key(key(KeyCode::Char('s')));
    assert_eq!(app.fleet.as_ref().expect("open").rows[0].unit, "unit-11");
    app.handle_key(key(KeyCode::Char('s')));
    let view = app.fleet.as_ref().expect("open");
    assert_eq!(view.rows[0].unit, "unit-00");
    // Down twice, End, PgUp: clamped to the list.
    app.handle_key(key(KeyCode::Down));
    app.handle_key(key(KeyCode::Char('j')));
    assert_eq!(
        app.fleet
            .as_ref()
            .and_then(|v| v.selected.clone())
            .as_deref(),
        Some("unit-05")
    );
    app.handle_key(key(KeyCode::End));
    app.handle_key(key(KeyCode::Down));
    assert_eq!(
        app.fleet
            .as_ref()
            .and_then(|v| v.selected.clone())
            .as_deref(),
        Some("unit-11")
    );
    app.handle_key(key(KeyCode::PageUp));
    assert_eq!(
        app.fleet
            .as_ref()
            .and_then(|v| v.selected.clone())
            .as_deref(),
        Some("unit-01")
    );
    // The selected unit goes: the first row is selected.
    let rows: Vec<_> = fixture::fleet_rows(12)
        .into_iter()
        .filter(|r| r.unit != "unit-01")
        .collect();
    app.on_fleet(rows, now);
    assert_eq!(
        app.fleet
            .as_ref()
            .and_then(|v| v.selected.clone())
            .as_deref(),
        Some("unit-00")
    );
    // Keys of the main view do nothing while the list is open.
    assert_eq!(app.handle_key(key(KeyCode::Char('r'))), None);
    // Enter: the dashboard switches to the unit, the view closes.
    app.handle_key(key(KeyCode::Down));
    assert_eq!(app.handle_key(key(KeyCode::Enter)), None);
    assert!(app.fleet.is_none());
    assert_eq!(app.switch_to.as_deref(), Some("unit-02"));
    // Enter on the watched unit, or Esc, only closes; the order is kept.
    app.switch_to = None;
    app.fleet_sort = crate::fleet::SortBy::Error;
    app.handle_key(key(KeyCode::Char('f')));
    app.on_fleet(fixture::fleet_rows(12), now);
    assert_eq!(
        app.fleet.as_ref().map(|v| v.sort),
        Some(crate::fleet::SortBy::Error)
    );
    app.handle_key(key(KeyCode::Enter));
    assert!(app.fleet.is_none() && app.switch_to.is_none());
    app.handle_key(key(KeyCode::Char('f')));
    app.handle_key(key(KeyCode::Esc));
    assert!(app.fleet.is_none() && app.switch_to.is_none() && !app.quit);
}

#[test]
fn a_dashboard_kept_on_one_unit_lists_the_fleet_but_does_not_switch() {
    let now = Instant::now();
    let mut app = fixture::app(now);
    app.unit = "unit-03".into();
    app.may_switch = false;
    app.handle_key(key(KeyCode::Char('f')));
    app.on_fleet(fixture::fleet_rows(12), now);
    app.handle_key(key(KeyCode::Down));
    app.handle_key(key(KeyCode::Enter));
    assert!(app.switch_to.is_none());
    assert!(app.fleet.is_some(), "the list stays open");
    assert!(matches!(&app.status, Some(Note::Refused(why)) if why.contains("--one-unit")));
    let text = {
        let mut terminal =
            ratatui::Terminal::new(ratatui::backend::TestBackend::new(80, 24)).expect("terminal");
        terminal.draw(|f| crate::ui::draw(f, &app)).expect("draw");
        format!("{:?}", terminal.backend().buffer())
    };
    assert!(
        text.contains("this server shows unit-03 only"),
        "said under the list: {text}"
    );
    // Its own unit: Enter closes the list.
    app.handle_key(key(KeyCode::Up));
    app.handle_key(key(KeyCode::Enter));
    assert!(app.fleet.is_none() && app.switch_to.is_none());
}

#[test]
fn the_fleet_view_is_refused_in_a_replay() {
    let mut app = fixture::app(Instant::now());
    app.replay = Some(ReplayStatus {
        name: "r.mcap".into(),
        position_s: 0.0,
        duration_s: 1.0,
        playing: true,
        speed: 1.0,
    });
    app.handle_key(key(KeyCode::Char('f')));
    assert!(app.fleet.is_none());
    assert!(matches!(&app.status, Some(Note::Refused(why)) if why.contains("--unit")));
}

#[test]
fn three_opens_the_camera_view_tab_goes_round_and_its_previews_are_wanted_only_while_it_shows() {
    let mut app = fixture::app(Instant::now());
    assert!(!app.watching_camera());
    app.handle_key(key(KeyCode::Char('3')));
    assert_eq!(app.view, View::Camera);
    assert!(app.watching_camera());
    // The fleet view over it: nobody looks at the camera.
    app.fleet = Some(FleetView::default());
    assert!(!app.watching_camera());
    app.fleet = None;
    for want in [View::Overview, View::Loop, View::Camera] {
        app.handle_key(key(KeyCode::Tab));
        assert_eq!(app.view, want);
    }
    app.handle_key(key(KeyCode::Char('1')));
    assert!(!app.watching_camera());
}

#[test]
fn p_writes_the_step_and_bode_of_the_live_and_edited_gains_and_says_where() {
    let mut app = fixture::app(Instant::now());
    let dir = std::env::temp_dir().join(format!("laser-pictures-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    app.pictures_dir = dir.clone();
    app.handle_key(key(KeyCode::Char(']')));
    app.handle_key(key(KeyCode::Char('P')));
    let note = match &app.editor.note {
        Some(Note::Info(what)) => what.clone(),
        other => panic!("{other:?}"),
    };
    assert!(
        note.starts_with("pictures in ") && note.contains("{step,bode}"),
        "{note}"
    );
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .expect("read")
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect();
    names.sort();
    assert_eq!(names.len(), 2, "{names:?}");
    assert!(
        names[0].contains("-yaw-bode-") && names[1].contains("-yaw-step-"),
        "{names:?}"
    );
    let step = std::fs::read_to_string(dir.join(&names[1])).expect("step");
    // The edited gains (Kp up 10 %) over the live ones.
    assert!(step.contains("edited: Kp 0.04125"), "the edited set");
    assert!(step.contains("Kp 0.0375 Ki 0.139"), "the live set");
    // A folder that is not there: said, nothing else changes.
    app.pictures_dir = dir.join("gone");
    app.handle_key(key(KeyCode::Char('P')));
    assert!(
        matches!(&app.editor.note, Some(Note::Refused(why)) if why.contains("gone")),
        "{:?}",
        app.editor.note
    );
    let _ = std::fs::remove_dir_all(&dir);
}
