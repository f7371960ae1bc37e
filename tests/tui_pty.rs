//! The real `laser` binary (twin and dashboard) in a pseudo-terminal, read
//! back through a terminal emulator (vt100): edit Kp on yaw, see the new
//! phase margin, quit, find the terminal restored.

use std::io::{Read, Write};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use portable_pty::{CommandBuilder, PtySize, native_pty_system};
use twin::{Axis, Gains, PlantParams};

use crate::bus::{free_port, unique_unit};

const ROWS: u16 = 30;
const COLS: u16 = 100;

pub(crate) struct Pty {
    screen: Arc<Mutex<vt100::Parser>>,
    raw: Arc<Mutex<Vec<u8>>>,
    writer: Box<dyn Write + Send>,
    child: Box<dyn portable_pty::Child + Send + Sync>,
}

impl Pty {
    /// Runs `laser` on its own unit and port, then `stty -a` to show the
    /// terminal's modes after it.
    fn start(name: &str) -> Self {
        let laser = env!("CARGO_BIN_EXE_laser");
        let unit = unique_unit(name);
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        Self::spawn(
            &format!("'{laser}' --unit {unit} -l {endpoint} --no-multicast-scouting"),
            ROWS,
            COLS,
        )
    }

    /// Runs the shell command `line` in a terminal of `rows` x `cols`,
    /// then `stty -a` to show the terminal's modes after it.
    pub(crate) fn spawn(line: &str, rows: u16, cols: u16) -> Self {
        let pair = native_pty_system()
            .openpty(PtySize {
                rows,
                cols,
                pixel_width: 0,
                pixel_height: 0,
            })
            .expect("a pseudo-terminal");
        let script = format!("{line}; echo EXIT=$?; stty -a; echo DONE");
        let mut cmd = CommandBuilder::new("sh");
        cmd.args(["-c", &script]);
        cmd.env("TERM", "xterm-256color");
        cmd.env_remove("NO_COLOR");
        let child = pair.slave.spawn_command(cmd).expect("spawn");
        drop(pair.slave);
        let mut reader = pair.master.try_clone_reader().expect("reader");
        let writer = pair.master.take_writer().expect("writer");
        let screen = Arc::new(Mutex::new(vt100::Parser::new(rows, cols, 0)));
        let raw = Arc::new(Mutex::new(Vec::new()));
        let (s, r) = (screen.clone(), raw.clone());
        std::thread::spawn(move || {
            // Keep the master open as long as the reader runs.
            let _master = pair.master;
            let mut buf = [0u8; 8192];
            while let Ok(n) = reader.read(&mut buf) {
                if n == 0 {
                    break;
                }
                s.lock().expect("screen").process(&buf[..n]);
                r.lock().expect("raw").extend_from_slice(&buf[..n]);
            }
        });
        Self {
            screen,
            raw,
            writer,
            child,
        }
    }

    pub(crate) fn contents(&self) -> String {
        self.screen.lock().expect("screen").screen().contents()
    }

    /// Waits until the screen satisfies `f`, or fails with the screen.
    pub(crate) fn wait_for(&self, what: &str, f: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let text = self.contents();
            if f(&text) {
                return text;
            }
            assert!(
                Instant::now() < deadline,
                "waited for {what}; the screen:\n{text}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub(crate) fn send(&mut self, bytes: &[u8]) {
        self.writer.write_all(bytes).expect("write");
        self.writer.flush().expect("flush");
    }

    /// Waits for the process and the `stty -a` after it; returns that text.
    pub(crate) fn finish(&mut self) -> String {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let raw = String::from_utf8_lossy(&self.raw.lock().expect("raw")).into_owned();
            if let Some(i) = raw.rfind("EXIT=")
                && raw[i..].contains("DONE")
            {
                let _ = self.child.wait();
                return raw[i..].to_owned();
            }
            assert!(Instant::now() < deadline, "laser did not exit");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Pty {
    fn drop(&mut self) {
        let _ = self.child.kill();
    }
}

fn pm_text(kp: f64) -> String {
    let g = Gains {
        kp,
        ..Gains::PAPER_TUNED
    };
    let a = twin::analyze(Axis::Yaw, &PlantParams::PAPER, &g, 0.0).expect("analysis");
    let m = a.closed_loop.margins;
    format!(
        "{:.1}°@{:.1}Hz",
        m.phase_margin_deg.expect("pm"),
        m.gain_crossover_hz.expect("wc")
    )
}

/// The terminal after `laser` is back to normal: main screen, cooked
/// mode with echo, cursor shown, and `laser` exited 0.
pub(crate) fn assert_restored(pty: &Pty, after: &str) {
    assert!(after.starts_with("EXIT=0"), "{after}");
    let modes = after.replace('\n', " ");
    assert!(
        modes.contains(" icanon") && modes.contains(" echo"),
        "raw mode left on: {modes}"
    );
    let screen = pty.screen.lock().expect("screen");
    assert!(
        !screen.screen().alternate_screen(),
        "still on the alternate screen"
    );
    assert!(!screen.screen().hide_cursor(), "cursor left hidden");
}

#[test]
fn editing_yaw_kp_shows_the_new_phase_margin_and_quit_restores_the_terminal() {
    let mut pty = Pty::start("pty-edit");
    let before = pm_text(0.0375);
    let after = pm_text(0.0375 * 1.1);
    assert_ne!(before, after);
    let first = pty.wait_for("the tuned phase margin", |s| {
        s.contains(&before) && s.contains("twin ")
    });
    // The embedded twin's start leaves nothing unreadable (its lock was
    // once asked for before it had one: an empty reply).
    assert!(!first.contains("unreadable"), "{first}");
    // `]` nudges Kp by 10 %; the panel previews it before it is sent.
    pty.send(b"]");
    pty.wait_for("the pending Kp", |s| s.contains("0.04125"));
    pty.send(b"\r");
    let screen = pty.wait_for("the new phase margin from the twin", |s| {
        s.lines()
            .any(|l| l.contains("PM ") && l.contains(&after) && l.contains(&before))
    });
    assert!(screen.contains("yaw gains accepted"), "{screen}");
    pty.send(b"q");
    let stty = pty.finish();
    assert_restored(&pty, &stty);
}

#[test]
fn ctrl_c_quits_and_restores_the_terminal() {
    let mut pty = Pty::start("pty-ctrl-c");
    pty.wait_for("the dashboard", |s| s.contains("live loop"));
    pty.send(&[0x03]);
    let stty = pty.finish();
    assert_restored(&pty, &stty);
}

#[test]
fn without_a_terminal_laser_says_so_and_fails() {
    let out = crate::support::laser(&["--no-multicast-scouting", "-l", "tcp/127.0.0.1:0"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("needs a terminal") && err.contains("laser twin"),
        "{err}"
    );
}

/// The rows of the screen, as drawn.
fn rows(pty: &Pty) -> Vec<String> {
    pty.screen
        .lock()
        .expect("screen")
        .screen()
        .rows(0, COLS)
        .collect()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_warning_of_the_embedded_twin_shows_in_the_status_line_only_and_goes_to_the_log_file() {
    let state = crate::support::scratch("pty-log");
    let laser = env!("CARGO_BIN_EXE_laser");
    let unit = unique_unit("log");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    // The default log file is under XDG_STATE_HOME.
    let mut pty = Pty::spawn(
        &format!(
            "XDG_STATE_HOME='{}' '{laser}' --unit {unit} -l {endpoint} --no-multicast-scouting",
            state.display()
        ),
        ROWS,
        COLS,
    );
    tokio::task::block_in_place(|| {
        pty.wait_for("the dashboard", |s| {
            s.contains("live loop") && s.contains("twin ")
        })
    });
    // An unreadable `hw/imu` sample, which the twin refuses with a
    // warning; put again until the status line says it (the first puts
    // may come before the twin's subscriber is known here; only the first
    // refusal is logged).
    let s = crate::bus::client(&endpoint).await;
    let keys = laser_bus::Keys::new(&unit).expect("unit");
    let deadline = Instant::now() + Duration::from_secs(60);
    let screen = loop {
        s.put(keys.hw_imu(), r#"{"t_s": 1.0}"#).await.expect("put");
        let screen = rows(&pty);
        if screen[0].contains("warning: hw/imu sample refused") {
            break screen;
        }
        assert!(
            Instant::now() < deadline,
            "no warning in the status line; the screen:\n{}",
            screen.join("\n")
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    let elsewhere: Vec<&String> = screen[1..]
        .iter()
        .filter(|r| r.contains("refused") || r.contains("hw/imu"))
        .collect();
    assert!(
        elsewhere.is_empty(),
        "only the status line says it; the screen:\n{}",
        screen.join("\n")
    );
    s.close().await.expect("close");
    pty.send(b"q");
    let stty = tokio::task::block_in_place(|| pty.finish());
    assert_restored(&pty, &stty);
    // Nothing of the log on the terminal after either.
    assert!(!pty.contents().contains("refused"), "{}", pty.contents());
    let log = std::fs::read_to_string(state.join("laser/laser.log")).expect("the log file");
    let line = log
        .lines()
        .find(|l| l.contains("hw/imu sample refused"))
        .unwrap_or_else(|| panic!("the warning is not in the log:\n{log}"));
    assert!(
        line.contains(" WARN laser[") && line.contains("twin_node"),
        "{line}"
    );
}
