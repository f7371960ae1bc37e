//! Render tests: each panel drawn into a buffer, asserting what a user
//! reads; whole screens as snapshots.

use std::time::Instant;

use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::Widget;
use twin::Axis;

use super::*;
use crate::app::BusEvent;
use crate::fixture;

fn lines(buf: &Buffer) -> Vec<String> {
    (0..buf.area.height)
        .map(|y| {
            (0..buf.area.width)
                .map(|x| buf[(x, y)].symbol())
                .collect::<String>()
        })
        .collect()
}

fn render(widget: impl Widget, w: u16, h: u16) -> Vec<String> {
    let mut buf = Buffer::empty(Rect::new(0, 0, w, h));
    widget.render(buf.area, &mut buf);
    lines(&buf)
}

fn screen(app: &App, w: u16, h: u16) -> String {
    let mut terminal = Terminal::new(TestBackend::new(w, h)).expect("terminal");
    terminal.draw(|f| draw(f, app)).expect("draw");
    lines(terminal.backend().buffer()).join("\n")
}

fn has(lines: &[String], text: &str) -> bool {
    lines.iter().any(|l| l.contains(text))
}

#[test]
fn margins_panel_shows_the_twins_margins_and_step_metrics() {
    let app = fixture::app(Instant::now());
    let out = render(&MarginsPanel(&app), 44, 12);
    // docs/paper.md, tuned gains: GM 14.05 dB at 51.33 Hz, PM 60.36 deg at
    // 14.73 Hz, rise 0.01206 s, settling 0.2372 s, overshoot 8.226 %.
    for text in [
        "14.05dB@51.3Hz",
        "60.4°@14.7Hz",
        "12.1 ms",
        "237.2 ms",
        "8.2 %",
    ] {
        assert!(has(&out, text), "{text} missing:\n{}", out.join("\n"));
    }
    assert!(has(&out, "PM+delay"));
    // The disk margin of python-control's definition (skew 0): alpha
    // 0.9606, +-9.09 dB and 51.3 deg together.
    assert!(has(&out, "disk α    0.96 ±9.1dB 51°"), "{}", out.join("\n"));
}

#[test]
fn margins_panel_shows_the_intervals_over_the_units_the_model_allows() {
    let mut app = fixture::app(Instant::now());
    let c = app.config();
    let p = c.yaw.plant;
    let std = twin::params::plant::PlantStd {
        j_kg_m2: Some(0.08 * p.j_kg_m2),
        ..twin::params::plant::PlantStd::default()
    };
    let req = twin::model::uncertainty::Request {
        samples: 50,
        delay_std_ms: 1.0,
        ..twin::model::uncertainty::Request::default()
    };
    let mut a = twin::analyze(Axis::Yaw, &p, &c.yaw.gains, 5.0).expect("analysis");
    let u = twin::model::uncertainty::uncertainty(Axis::Yaw, &p, &std, &c.yaw.gains, 5.0, &req)
        .expect("units");
    let pm = u.intervals["phase_margin_deg"];
    a.uncertainty = Some(u);
    app.on_bus(BusEvent::Analysis(Box::new(a)), Instant::now());
    let out = render(&MarginsPanel(&app), 80, 12);
    let row = out.iter().find(|l| l.contains("PM+delay")).expect("row");
    let want = format!("[{:.1},{:.1}]", pm.lo.expect("lo"), pm.hi.expect("hi"));
    assert!(row.contains(&want), "{want} not in {row}");
    assert!(
        row.contains(&format!("{:.1}°", pm.nominal.expect("pm"))),
        "{row}"
    );
    // The pitch axis says nothing of an uncertainty it does not have.
    let rise = out.iter().find(|l| l.contains("rise")).expect("row");
    assert_eq!(rise.matches('[').count(), 1, "{rise}");
    // Narrow, the crossovers and decimals give way: no interval is cut.
    let narrow = render(&MarginsPanel(&app), 44, 12);
    let row = narrow.iter().find(|l| l.contains("PM+delay")).expect("row");
    assert!(
        row.contains(&format!("[{:.0},", pm.lo.expect("lo"))),
        "{row}"
    );
    for line in &narrow {
        assert_eq!(
            line.matches('[').count(),
            line.matches(']').count(),
            "{line}"
        );
    }
}

#[test]
fn margins_panel_flags_an_unstable_loop() {
    let mut app = fixture::app(Instant::now());
    let c = app.config();
    let g = twin::Gains {
        kp: 1.0,
        ..c.yaw.gains
    };
    let a = twin::analyze(Axis::Yaw, &c.yaw.plant, &g, 0.0).expect("analysis");
    app.on_bus(BusEvent::Analysis(Box::new(a)), Instant::now());
    let out = render(&MarginsPanel(&app), 44, 12);
    let stable = out.iter().find(|l| l.contains("stable")).expect("row");
    assert!(stable.contains("NO") && stable.contains("yes"), "{stable}");
}

/// A dashboard on a twin with the `webcam` profile: its analyses assume
/// the camera's 50.45 ms delay.
fn webcam_app() -> App {
    let start = Instant::now();
    let mut config = fixture::paper();
    config.sim.profile = twin::sim::Profile::Webcam;
    let info = fixture::info(&config, 0.0);
    let mut app = App::new("gm6", 5.0);
    app.color = false;
    app.on_bus(BusEvent::Token("laser/gm6/alive/twin".into(), true), start);
    app.on_bus(BusEvent::Info(Box::new(info.clone())), start);
    for axis in Axis::ALL {
        let c = config.axis(axis);
        let a = twin::analyze(axis, &c.plant, &c.gains, info.delay_ms).expect("analysis");
        app.on_bus(BusEvent::Analysis(Box::new(a)), start);
    }
    app
}

#[test]
fn margins_panel_puts_the_verdict_with_the_delay_first() {
    let app = webcam_app();
    assert!((app.delay_ms() - 50.45).abs() < 0.01, "{}", app.delay_ms());
    let out = render(&MarginsPanel(&app), 44, 12);
    // Delay margin 11.39 ms: the tuned loop is unstable with 50.45 ms.
    assert!(
        out[0].contains("UNSTABLE with 50.5 ms: margin 11.4 ms"),
        "{}",
        out.join("\n")
    );
    let stable = out.iter().find(|l| l.contains("stable")).expect("row");
    assert!(stable.contains("NO (2 poles)"), "{stable}");
    // Margins that are worse are lower: no positive margin for it.
    let pm = out.iter().find(|l| l.contains("PM+delay")).expect("row");
    assert!(pm.contains("-207.1"), "{pm}");
    let gm = out.iter().find(|l| l.contains("GM+delay")).expect("row");
    assert!(gm.contains("-11.11dB@4.2Hz"), "{gm}");
    insta::assert_snapshot!("webcam_margins", out.join("\n"));
}

#[test]
fn editor_preview_says_when_the_edit_is_unstable_with_the_delay() {
    let mut app = webcam_app();
    app.editor.nudge(app.live_gains(Axis::Yaw), 1.10);
    app.refresh_previews();
    let out = render(&EditorPanel(&app), 40, 11);
    assert!(has(&out, "UNSTABLE with 50.5 ms"), "{}", out.join("\n"));
}

#[test]
fn editor_panel_shows_live_and_pending_gains_with_their_prediction() {
    let mut app = fixture::app(Instant::now());
    app.editor.nudge(app.live_gains(Axis::Yaw), 1.10);
    app.refresh_previews();
    let out = render(&EditorPanel(&app), 36, 11);
    let kp = out.iter().find(|l| l.contains("> Kp")).expect("Kp row");
    assert!(kp.contains("0.03750") && kp.contains("0.04125"), "{kp}");
    // The prediction is the analysis of the pending gains.
    let g = twin::Gains {
        kp: 0.0375 * 1.1,
        ..twin::Gains::PAPER_TUNED
    };
    let a = twin::analyze(Axis::Yaw, &twin::PlantParams::PAPER, &g, 0.0).expect("analysis");
    let pm = format!(
        "PM {:.1}°",
        a.closed_loop.margins.phase_margin_deg.expect("pm")
    );
    assert!(has(&out, &pm), "{pm} missing:\n{}", out.join("\n"));
}

#[test]
fn editor_panel_shows_what_is_typed_and_why_it_is_refused() {
    let mut app = fixture::app(Instant::now());
    let live = app.live_gains(Axis::Yaw);
    app.editor.start_typing();
    for c in "0.0x".chars() {
        app.editor.type_char(c, live);
    }
    let out = render(&EditorPanel(&app), 36, 11);
    assert!(has(&out, "0.0_"), "{}", out.join("\n"));
    assert!(has(&out, "`x` cannot be part of a number"));
}

#[test]
fn error_panel_draws_the_step_error_trace() {
    let app = fixture::app(Instant::now());
    let out = render(&ErrorPanel(&app), 60, 14);
    // The 1 cm step at 0.5 s starts with a 1 cm error: the scale covers it.
    assert!(has(&out, "+1.0"), "{}", out.join("\n"));
    let braille = |l: &String| {
        l.chars()
            .filter(|c| ('\u{2801}'..='\u{28ff}').contains(c))
            .count()
    };
    let upper: usize = out[3..7].iter().map(braille).sum();
    assert!(upper > 0, "the trace rises above zero:\n{}", out.join("\n"));
    // In px the same trace is scaled by 480 / 30.3.
    let mut app = app;
    app.in_px = true;
    let out = render(&ErrorPanel(&app), 60, 14);
    assert!(
        has(&out, "pixel error (px)") && has(&out, "+15."),
        "{}",
        out.join("\n")
    );
}

#[test]
fn status_line_says_when_the_twin_is_gone_and_back() {
    let mut app = fixture::app(Instant::now());
    let out = render(&StatusLine(&app), 80, 1);
    assert!(
        out[0].contains("twin gm6 running t=2.00s x1.00"),
        "{}",
        out[0]
    );
    assert!(
        out[0].contains("peer 1 peer │ hw none │ rec off"),
        "{}",
        out[0]
    );
    app.on_bus(
        BusEvent::Token("laser/gm6/alive/twin".into(), false),
        Instant::now(),
    );
    let out = render(&StatusLine(&app), 80, 1);
    assert!(out[0].contains("no twin on laser/gm6"), "{}", out[0]);
    app.on_bus(
        BusEvent::Token("laser/gm6/alive/twin".into(), true),
        Instant::now(),
    );
    assert!(render(&StatusLine(&app), 80, 1)[0].contains("twin gm6"));
}

#[test]
fn screen_panel_shows_the_dot_and_the_aim_point() {
    let app = fixture::app(Instant::now());
    let out = render(&ScreenPanel(&app), 32, 16);
    let text = out.join("\n");
    assert!(text.contains('●'), "{text}");
    assert!(text.contains('+') || text.contains('●'), "{text}");
}

#[test]
fn bode_panel_marks_the_crossovers_on_a_log_axis() {
    let app = fixture::app(Instant::now());
    let out = render(&BodePanel(&app), 70, 16);
    assert!(
        has(&out, "GM 14.05dB@51.3Hz  PM 60.4°@14.7Hz"),
        "{}",
        out.join("\n")
    );
    assert!(has(&out, "0.1") && has(&out, "1k Hz"));
    // Two vertical rules, one per crossover, in the magnitude rows.
    let rules = out[3].matches('│').count();
    assert!(rules >= 3, "border plus two rules: {}", out[3]);
}

#[test]
fn step_panel_shows_the_predicted_response() {
    let app = fixture::app(Instant::now());
    let out = render(&StepPanel(&app), 50, 12);
    assert!(
        has(&out, "rise 12.1ms") && has(&out, "OS 8.2%"),
        "{}",
        out.join("\n")
    );
}

#[test]
fn ascii_mode_draws_without_unicode() {
    let mut app = fixture::app(Instant::now());
    app.ascii = true;
    let text = screen(&app, 80, 24);
    assert!(text.is_ascii(), "{text}");
    assert!(text.contains("60.4"), "{text}");
}

#[test]
fn screen_at_80x24() {
    let app = fixture::app(Instant::now());
    insta::assert_snapshot!(screen(&app, 80, 24));
}

#[test]
fn screen_at_160x48() {
    let app = fixture::app(Instant::now());
    insta::assert_snapshot!(screen(&app, 160, 48));
}

#[test]
fn loop_view_at_80x24_and_help() {
    let mut app = fixture::app(Instant::now());
    app.view = crate::app::View::Loop;
    insta::assert_snapshot!("loop_view", screen(&app, 80, 24));
    app.help = true;
    let text = screen(&app, 80, 24);
    // Every key and every line of what it does, whole, at 80x24.
    for (key, what) in crate::ui::help::KEYS {
        let line = format!("{key:>16}  {what}");
        assert!(text.contains(&line), "`{line}` is cut:\n{text}");
    }
}

#[test]
fn tiny_terminals_do_not_panic() {
    let app = fixture::app(Instant::now());
    for (w, h) in [(1, 1), (10, 3), (20, 8), (40, 12), (300, 100)] {
        let _ = screen(&app, w, h);
    }
}

#[test]
fn status_line_in_a_replay_shows_the_player() {
    let mut app = fixture::app(Instant::now());
    app.replay = Some(crate::replay::ReplayStatus {
        name: "sample.mcap".into(),
        position_s: 3.25,
        duration_s: 10.0,
        playing: false,
        speed: 2.0,
    });
    let out = render(&StatusLine(&app), 80, 1);
    assert!(
        out[0].contains("replay sample.mcap 3.2/10.0s x2 paused"),
        "{}",
        out[0]
    );
    assert!(out[0].contains("from a recording"), "{}", out[0]);
}

#[test]
fn with_a_bridge_the_real_dot_its_error_and_the_residual_are_shown() {
    use laser_bus::hw::{AxisResidual, BridgeMode, HwCamera, Residual};
    let mut app = fixture::app(Instant::now());
    let now = Instant::now();
    app.on_bus(
        BusEvent::Token("laser/gm6/alive/bridge/udp-json_1".into(), true),
        now,
    );
    app.on_bus(
        BusEvent::Token("laser/gm6/alive/bridge/zenoh".into(), true),
        now,
    );
    app.on_bus(
        BusEvent::Token("laser/gm6/alive/bridge/zenoh".into(), false),
        now,
    );
    assert!(app.presence.bridge, "one source is still live");
    // The real dot 5 cm left of the centre, on a 30.3 cm screen.
    let frame = HwCamera {
        t_s: 1.0,
        frame: 1,
        x_px: Some(10.15 / (30.3 / 480.0)),
        y_px: Some(240.0),
        found: true,
    };
    app.on_bus(BusEvent::Camera(frame), now);
    let r = AxisResidual {
        px_residual: Some(0.25),
        ..AxisResidual::default()
    };
    app.on_bus(
        BusEvent::Residual(Residual {
            t_s: 1.0,
            mode: BridgeMode::Follow,
            yaw: r,
            pitch: r,
        }),
        now,
    );
    let out = render(&ScreenPanel(&app), 40, 20);
    assert!(
        out[0].contains("◆ real  res x0.2 y0.2 px") || out[0].contains("◆ real  res x0.3 y0.3 px"),
        "{}",
        out[0]
    );
    let diamond = out
        .iter()
        .skip(1)
        .position(|l| l.contains('◆'))
        .expect("real dot drawn")
        + 1;
    let dot = out
        .iter()
        .position(|l| l.contains('●'))
        .expect("twin dot drawn");
    assert_eq!(diamond, dot, "same height (y = 15.15 cm)");
    let (dc, tc) = (
        out[diamond].find('◆').expect("◆"),
        out[dot].find('●').expect("●"),
    );
    assert!(dc < tc, "the real dot is left of the twin's");
    let errors = render(&ErrorPanel(&app), 60, 14);
    assert!(errors[1].contains("real: dim"), "{}", errors[1]);
    app.on_bus(
        BusEvent::Token("laser/gm6/alive/bridge/udp-json_1".into(), false),
        now,
    );
    assert!(!app.presence.bridge && app.real_dot.is_none());
}

#[test]
fn a_measured_loop_is_marked_over_the_models_bode_plot() {
    let mut app = fixture::app(Instant::now());
    // The paper's loop at a multisine's lines, as `laser frf` publishes it.
    let config = fixture::paper();
    let l = twin::LoopModel::paper(&config.yaw.plant, &config.yaw.gains).open_loop();
    let freqs = [0.5, 1.5, 2.5, 4.5, 7.5, 12.5, 19.5, 35.5, 60.5];
    let lines: Vec<serde_json::Value> = twin::analysis::bode(&l, 0.0, &freqs)
        .iter()
        .map(|b| {
            serde_json::json!({"freq_hz": b.freq_hz, "open": {"mag_db": b.magnitude_db, "phase_deg": b.phase_deg, "coherence": 0.99}})
        })
        .collect();
    let json = serde_json::json!({
        "axis": "yaw", "source": "hw", "excite": {"seq": 3}, "lines": lines,
        "measured": {"phase_margin_deg": 60.2, "crossover_hz": 14.66}
    });
    let m: crate::app::MeasuredLoop = serde_json::from_value(json).expect("a measured loop");
    app.on_bus(BusEvent::Frf(Box::new(m)), Instant::now());
    let out = render(&BodePanel(&app), 100, 16);
    let text = out.join("\n");
    assert!(has(&out, "● hw measured: PM 60.2° at 14.66 Hz"), "{text}");
    // One mark per line on each plot (a few may share a cell).
    let marks = text.matches('●').count();
    assert!(
        marks >= 2 * freqs.len() - 2 && marks <= 2 * freqs.len() + 1,
        "{marks}: {text}"
    );
    // Measured with other gains than the editor's: said so.
    if let Some(m) = &mut app.measured[0] {
        m.gains = Some(twin::Gains {
            kp: 0.03,
            ..twin::Gains::PAPER_TUNED
        });
    }
    let out = render(&BodePanel(&app), 100, 16);
    assert!(
        has(&out, "hw measured (other gains): PM 60.2°"),
        "{}",
        out.join("\n")
    );
    // Lines without coherence enough are not drawn; a response without
    // any usable line is refused.
    let bad = serde_json::json!({"axis": "yaw", "source": "hw", "excite": {"seq": 1},
        "lines": [{"freq_hz": 1.0, "open": {"mag_db": 1.0, "phase_deg": -90.0, "coherence": 0.2}}]});
    assert!(serde_json::from_value::<crate::app::MeasuredLoop>(bad).is_err());
}

#[test]
fn a_warning_of_the_log_shows_in_the_status_line_cut_to_the_width_for_a_while() {
    let t0 = Instant::now();
    let mut app = fixture::app(t0);
    let text = "hw/imu sample refused so_far=1 error=missing field `p_rad_s` at line 1 column 12";
    app.on_logged(
        laser_kit::log::Logged {
            level: tracing::Level::WARN,
            text: text.into(),
        },
        t0,
    );
    // Wide: all of it, after the twin and before the rest.
    let wide = render(&StatusLine(&app), 200, 1);
    assert!(
        wide[0].contains(&format!(
            "x1.00 model paper │ warning: {text} │ peer 1 peer"
        )),
        "{}",
        wide[0]
    );
    // At 80 columns: what fits, and an ellipsis that ends the line.
    let narrow = render(&StatusLine(&app), 80, 1);
    assert!(
        narrow[0].contains("│ warning: hw/imu sample refused"),
        "{}",
        narrow[0]
    );
    assert!(narrow[0].ends_with('…'), "{}", narrow[0]);
    assert!(!narrow[0].contains("peer 1 peer"), "{}", narrow[0]);
    // In ASCII, three dots.
    app.ascii = true;
    assert!(render(&StatusLine(&app), 80, 1)[0].ends_with("..."));
    app.ascii = false;
    // Shown for LOGGED_FOR, then the line is as before.
    app.expire_logged(t0 + crate::app::LOGGED_FOR / 2);
    assert!(render(&StatusLine(&app), 80, 1)[0].contains("warning: "));
    app.expire_logged(t0 + crate::app::LOGGED_FOR);
    let after = render(&StatusLine(&app), 80, 1);
    assert!(!after[0].contains("warning"), "{}", after[0]);
    assert!(after[0].contains("peer 1 peer"), "{}", after[0]);
    // An error says so, in the colour of bad news.
    app.color = true;
    app.on_logged(
        laser_kit::log::Logged {
            level: tracing::Level::ERROR,
            text: "cannot write the file".into(),
        },
        t0,
    );
    let mut buf = Buffer::empty(Rect::new(0, 0, 120, 1));
    (&StatusLine(&app)).render(buf.area, &mut buf);
    let line = lines(&buf)[0].clone();
    let at = line
        .find("error: cannot write the file")
        .unwrap_or_else(|| panic!("{line}"));
    let column = u16::try_from(line[..at].chars().count()).expect("a column");
    assert_eq!(buf[(column, 0)].fg, ratatui::style::Color::Red);
}

#[test]
fn the_status_line_names_the_model_and_an_excitation_running() {
    let mut app = fixture::app(Instant::now());
    if let Some(info) = &mut app.info {
        info.model = laser_bus::ModelInfo::of_file(
            "lab1.toml",
            "# identified: yaw from rec.mcap on 2026-12-15 04:13:59 UTC; fit v_out 0.00 %, omega_rad_s 0.10 %\n[screen]\n",
        );
    }
    let text = screen(&app, 160, 48);
    assert!(
        text.contains("model lab1.toml (fit v_out 0.00 %, omega_rad_s 0.10 %)"),
        "{text}"
    );
    let start: laser_bus::excite::ExciteMsg = serde_json::from_value(serde_json::json!({
        "seq": 1, "active": true, "axis": "yaw", "inject": "aim",
        "spec": {"signal": "multisine", "band_hz": [0.5, 20.0], "amplitude_cm": 1.0, "periods": 6, "duration_s": null, "seed": 1},
        "amplitude_v": null, "start_s": 2.0, "end_s": 16.0, "period_s": 2.0, "settle_s": 2.0,
        "lines_hz": [0.5, 1.5], "ended_by": null
    }))
    .expect("an excitation");
    app.on_bus(BusEvent::Excite(Box::new(start)), Instant::now());
    assert!(screen(&app, 160, 48).contains("EXCITING yaw until t=16.0s"));
}

#[test]
fn the_lock_holder_is_on_the_status_line_and_the_changes_with_their_authors() {
    use laser_bus::lock::{Change, LockMsg, Who};
    let mut app = fixture::app(Instant::now());
    let ann = Who {
        name: "Ann".into(),
        id: "SHA256:ann".into(),
        from: "ssh".into(),
        claimed: false,
    };
    app.me = Some(Who {
        name: "Bob".into(),
        id: "SHA256:bob".into(),
        from: "ssh".into(),
        claimed: false,
    });
    let lock = LockMsg {
        unit: "gm6".into(),
        holder: Some(ann.clone()),
        since_unix_s: Some(1_797_224_400.0),
        expires_unix_s: Some(1_797_224_520.0),
        remaining_s: Some(120.0),
        idle_timeout_s: 120.0,
    };
    app.on_bus(BusEvent::Lock(Box::new(lock.clone())), Instant::now());
    let out = render(&StatusLine(&app), 80, 1);
    assert!(out[0].contains("│ lock: Ann │ peer 1 peer"), "{}", out[0]);
    // Two changes, the second received first: shown in order, once.
    let change = |seq: u64, what: &str| Change {
        unit: "gm6".into(),
        seq,
        unix_s: 1_797_224_400.0 + seq as f64,
        t_s: 1.0,
        by: ann.clone(),
        command: "gains".into(),
        what: what.into(),
    };
    for c in [
        change(2, "yaw Kp 0.04 -> 0.05"),
        change(1, "yaw Kp 0.0375 -> 0.04"),
        change(2, "yaw Kp 0.04 -> 0.05"),
    ] {
        app.on_bus(BusEvent::Change(Box::new(c)), Instant::now());
    }
    app.show_changes = true;
    let text = screen(&app, 80, 24);
    assert!(text.contains("locked by Ann since 05:00:00 UTC"), "{text}");
    let first = text
        .find("05:00:01 UTC Ann gains: yaw Kp 0.0375 -> 0.04")
        .expect("first change");
    let second = text
        .find("05:00:02 UTC Ann gains: yaw Kp 0.04 -> 0.05")
        .expect("second change");
    assert!(first < second, "{text}");
    assert_eq!(text.matches("0.04 -> 0.05").count(), 1, "{text}");
    // An author the twin could not check is shown as a claim.
    let claimed = Change {
        by: Who::zenoh_user("mallory", "bus").as_claimed(),
        ..change(3, "pitch Kp 0.0375 -> 0.03")
    };
    app.on_bus(BusEvent::Change(Box::new(claimed)), Instant::now());
    let text = screen(&app, 80, 24);
    assert!(
        text.contains("05:00:03 UTC mallory (claimed) gains: pitch Kp 0.0375 -> 0.03"),
        "{text}"
    );
    assert!(text.contains("05:00:01 UTC Ann gains:"), "{text}");
    // Any key closes it; `l` takes the lock when someone else holds it
    // (the twin says no), releases it when this dashboard does.
    assert_eq!(
        app.handle_key(crossterm::event::KeyCode::Char('z').into()),
        None
    );
    assert!(!app.show_changes);
    use laser_bus::lock::LockAction;
    assert_eq!(
        app.handle_key(crossterm::event::KeyCode::Char('l').into()),
        Some(crate::Action::Lock(LockAction::Take))
    );
    app.on_bus(
        BusEvent::Lock(Box::new(LockMsg {
            holder: app.me.clone(),
            ..lock
        })),
        Instant::now(),
    );
    assert!(render(&StatusLine(&app), 80, 1)[0].contains("lock: you"));
    assert_eq!(
        app.handle_key(crossterm::event::KeyCode::Char('l').into()),
        Some(crate::Action::Lock(LockAction::Release))
    );
}

#[test]
fn the_fleet_view_lists_fifty_units_at_80x24_and_scrolls_to_the_selection() {
    let now = Instant::now();
    let mut app = fixture::app(now);
    app.unit = "unit-02".into();
    app.open_fleet(now);
    app.on_fleet(fixture::fleet_rows(50), now);
    let text = screen(&app, 80, 24);
    insta::assert_snapshot!("fleet_view_80x24", text);
    assert!(text.contains("fleet: 50 units"), "{text}");
    assert!(
        text.contains("* unit-02"),
        "the watched unit is starred:\n{text}"
    );
    // unit-02 is selected: the line under the table tells the rest.
    assert!(text.contains("unit-02: running t=102.0s"), "{text}");
    // 40 rows down: scrolled, the selection in view, the header kept.
    for _ in 0..40 {
        app.handle_key(crossterm::event::KeyEvent::from(
            crossterm::event::KeyCode::Down,
        ));
    }
    let text = screen(&app, 80, 24);
    assert!(
        text.contains("unit-42") && !text.contains("unit-05 "),
        "{text}"
    );
    assert!(
        text.contains("PM y/p") && text.contains("[43/50]"),
        "{text}"
    );
    assert!(text.contains("yaw PM 29.0 deg"), "trouble shown:\n{text}");
    // The units in trouble are drawn bold red.
    app.color = true;
    app.handle_key(crossterm::event::KeyEvent::from(
        crossterm::event::KeyCode::Home,
    ));
    let mut terminal = Terminal::new(TestBackend::new(80, 24)).expect("terminal");
    terminal.draw(|f| draw(f, &app)).expect("draw");
    let buf = terminal.backend().buffer();
    let row_of = |name: &str| {
        (0..24).find(|&y| {
            (0..80)
                .map(|x| buf[(x, y)].symbol())
                .collect::<String>()
                .contains(name)
        })
    };
    let y = row_of("unit-06").expect("unit-06 shown (no twin)");
    let x = (0..80)
        .find(|&x| buf[(x, y)].symbol() == "u")
        .expect("its name");
    assert_eq!(buf[(x, y)].fg, ratatui::style::Color::Red);
    let y = row_of("unit-05").expect("unit-05 shown");
    assert_ne!(
        buf[(x, y)].fg,
        ratatui::style::Color::Red,
        "a unit in no trouble"
    );
    // Wide terminals show the lock and the recorders in the table too.
    let wide = screen(&app, 140, 30);
    assert!(wide.contains("lock") && wide.contains("delay"), "{wide}");
}

#[test]
fn states_the_twin_sent_that_never_came_are_counted_over_the_error_plot() {
    let now = Instant::now();
    let mut app = fixture::app(now);
    let text = screen(&app, 80, 24);
    assert!(!text.contains("missed"), "{text}");
    app.on_bus(BusEvent::Missed(3), now);
    app.on_bus(BusEvent::Missed(4), now);
    let text = screen(&app, 80, 24);
    assert!(text.contains("last 5 s, 7 missed"), "{text}");
}

/// A 160x120 picture: a lit screen (200) on a dark wall (40) between
/// columns 40..120 and rows 20..100, its outline, and the dot at (60, 30).
fn camera_picture(found: bool) -> crate::app::Picture {
    let mut pixels = vec![40u8; 160 * 120];
    for y in 20..100 {
        for x in 40..120 {
            pixels[y * 160 + x] = 200;
        }
    }
    let mut p = laser_bus::hw::HwCameraPreview::mono8(160, 120, &pixels);
    p.t_s = 12.5;
    p.frame = 375;
    p.scale = 4.0;
    p.screen = vec![
        [40.0, 100.0],
        [120.0, 100.0],
        [120.0, 20.0],
        [40.0, 20.0],
        [40.0, 100.0],
    ];
    p.dot = Some([60.0, 30.0]);
    p.found = found;
    p.x_px = found.then_some(120.5);
    p.y_px = found.then_some(400.25);
    p.reason = (!found).then(|| "two_candidates".to_owned());
    p.blob = Some(laser_bus::hw::CameraBlob {
        x_img: 241.5,
        y_img: 121.5,
        area_px: 44,
        strength: 9000.0,
        peak_dn: 250.0,
        saturated_px: 5,
        elongation: 1.08,
        red_share: 0.83,
    });
    crate::app::Picture::new(p).expect("picture")
}

#[test]
fn camera_view_draws_the_picture_with_its_screen_outline_the_dot_and_the_blobs_figures() {
    let mut app = fixture::app(Instant::now());
    app.color = true;
    app.view = crate::app::View::Camera;
    app.on_bus(
        BusEvent::Preview(Box::new(camera_picture(true))),
        Instant::now(),
    );
    app.on_bus(
        BusEvent::CameraStatus(Box::new(laser_bus::hw::HwCameraStatus {
            source: "render".into(),
            frames: 376,
            found: 370,
            previews: 12,
            missed: [("no_dot".to_owned(), 6)].into(),
            last_t_s: Some(12.5),
            latency_ms: None,
            processing_ms: Some(laser_bus::hw::Spread {
                p50: 3.4,
                p99: 4.9,
                max: 5.2,
            }),
            reopened: 0,
            last_error: None,
        })),
        Instant::now(),
    );
    let mut terminal = Terminal::new(TestBackend::new(80, 24)).expect("terminal");
    terminal.draw(|f| draw(f, &app)).expect("draw");
    let buf = terminal.backend().buffer().clone();
    let text = lines(&buf);
    for want in [
        "camera  frame 375  12.50 s",
        "dot x 120.5 y 400.2 px",
        "blob 44 px, peak 250 DN",
        "elong 1.08, red 83 %",
        "160x120 of 640x480 px",
        "376 frames, 370 with the dot",
        "without: no_dot 6",
        "tracking 3.4 ms, p99 4.9",
    ] {
        assert!(has(&text, want), "{want} missing:\n{}", text.join("\n"));
    }
    // The picture: 9 rows inside the panel (the bottom panels take 12
    // of 24), so 18 picture rows for 120 px (k = 0.15): 24 cells across,
    // from (1, 2) inside the frame under the status line. The dot at
    // picture (60, 30) is in cell (9, 2).
    let dot = &buf[(1 + 9, 2 + 2)];
    assert_eq!(dot.symbol(), "◉", "\n{}", text.join("\n"));
    // The outline's corner at picture (40, 20) is cell (6, 1).
    assert_eq!(buf[(1 + 6, 2 + 1)].symbol(), "·", "\n{}", text.join("\n"));
    // Inside the screen (80, 60): lit half-blocks over lit; outside
    // (10, 60): the wall.
    let inside = &buf[(1 + 12, 2 + 4)];
    let wall = &buf[(1 + 1, 2 + 4)];
    assert_eq!(inside.symbol(), "▀");
    assert_eq!(inside.fg, ratatui::style::Color::Indexed(232 + 18));
    assert_eq!(wall.bg, ratatui::style::Color::Indexed(232 + 3));
}

#[test]
fn camera_view_says_why_there_is_no_dot_and_what_to_run_when_no_picture_came() {
    let mut app = fixture::app(Instant::now());
    app.view = crate::app::View::Camera;
    let out = screen(&app, 80, 24);
    assert!(out.contains("No picture from the camera."), "{out}");
    assert!(out.contains("laser camera --preview"), "{out}");
    app.ascii = true;
    app.on_bus(
        BusEvent::Preview(Box::new(camera_picture(false))),
        Instant::now(),
    );
    let mut terminal = Terminal::new(TestBackend::new(80, 24)).expect("terminal");
    terminal.draw(|f| draw(f, &app)).expect("draw");
    let buf = terminal.backend().buffer().clone();
    let text = lines(&buf);
    assert!(has(&text, "no dot: two_candidates"), "{}", text.join("\n"));
    // ASCII: the blob taken but not judged the dot is a `?`; grey levels
    // are characters: the lit screen `#`, the wall `.`.
    assert_eq!(buf[(1 + 9, 2 + 2)].symbol(), "?", "\n{}", text.join("\n"));
    assert_eq!(buf[(1 + 12, 2 + 4)].symbol(), "#");
    assert_eq!(buf[(1 + 1, 2 + 4)].symbol(), ".");
    // Every size, the camera view included, draws without a panic.
    for (w, h) in [(1, 1), (10, 3), (20, 8), (40, 12), (300, 100)] {
        let _ = screen(&app, w, h);
    }
}
