//! `laser serve --ssh`, headless: russh clients log in with their keys and
//! read their dashboards through a terminal emulator (vt100). Two people
//! share one twin: the lock, a refused edit, the log, a window change, a
//! stranger's key, a session killed mid-frame; and OpenSSH's client in a
//! real pty. `limits`: what it refuses, caps and logs.

use std::io::{Read, Write};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use russh::ChannelMsg;
use russh::keys::{Algorithm, PrivateKey};
use tui::serve::client;

use crate::bus::{TIMEOUT, free_port};
use crate::support::scratch;

mod limits;

/// A key pair, its private half written for OpenSSH's client.
fn key(dir: &Path, name: &str) -> PrivateKey {
    let key = PrivateKey::random(&mut rand::rng(), Algorithm::Ed25519).expect("a key");
    let path = dir.join(name);
    key.write_openssh_file(&path, russh::keys::ssh_key::LineEnding::LF)
        .expect("key file");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).expect("0600");
    }
    key
}

/// An authorized_keys line: the key and the person's name.
fn line(key: &PrivateKey, name: &str) -> String {
    let public = key.public_key().to_openssh().expect("openssh");
    format!("{public} {name}\n")
}

/// `laser serve --ssh` on its own ports, killed when dropped; what it
/// logs is kept (and passed on to the test's stderr).
struct Server {
    child: Child,
    addr: std::net::SocketAddr,
    /// Where its embedded twin listens on Zenoh (none when private).
    zenoh: String,
    log: Arc<Mutex<String>>,
}

/// How a test starts `laser serve`, beyond its keys.
#[derive(Default)]
struct Launch<'a> {
    /// More flags.
    extra: &'a [&'a str],
    /// No bus flag at all: the embedded twin on no network.
    private: bool,
    /// The open-file limit it starts with (soft and hard).
    nofile: Option<u32>,
}

impl Server {
    fn start(dir: &Path, authorized: &Path) -> Self {
        Self::launch(dir, authorized, &Launch::default())
    }

    fn launch(dir: &Path, authorized: &Path, how: &Launch<'_>) -> Self {
        let port = free_port();
        let addr: std::net::SocketAddr = format!("127.0.0.1:{port}").parse().expect("addr");
        let zenoh = if how.private {
            String::new()
        } else {
            format!("tcp/127.0.0.1:{}", free_port())
        };
        let laser = env!("CARGO_BIN_EXE_laser");
        let mut cmd = match how.nofile {
            Some(n) => {
                let mut c = Command::new("sh");
                c.args(["-c", &format!("ulimit -n {n} && exec \"$0\" \"$@\""), laser]);
                c
            }
            None => Command::new(laser),
        };
        cmd.args(["serve", "--ssh", &addr.to_string(), "--authorized-keys"])
            .arg(authorized)
            .arg("--host-key")
            .arg(dir.join("host_key"))
            .args(["--fps", "20"]);
        if !how.private {
            cmd.args(["-l", &zenoh, "--no-multicast-scouting"]);
        }
        let mut child = cmd
            .args(how.extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("laser serve starts");
        let log = Arc::new(Mutex::new(String::new()));
        let stderr = child.stderr.take().expect("stderr");
        let kept = log.clone();
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                eprintln!("{line}");
                let mut log = kept.lock().expect("log");
                log.push_str(&line);
                log.push('\n');
            }
        });
        crate::support::wait_listening(&addr.to_string(), "laser serve");
        Self {
            child,
            addr,
            zenoh,
            log,
        }
    }

    fn running(&mut self) -> bool {
        self.child.try_wait().expect("wait").is_none()
    }

    /// What it logged so far.
    fn log(&self) -> String {
        self.log.lock().expect("log").clone()
    }

    /// Waits until its log satisfies `f` (or it exits): the log then.
    async fn log_until(&mut self, what: &str, f: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + TIMEOUT * 2;
        loop {
            let log = self.log();
            if f(&log) {
                return log;
            }
            assert!(self.running(), "laser serve exited before {what}:\n{log}");
            assert!(Instant::now() < deadline, "no {what} in its log:\n{log}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One person's dashboard, as their terminal shows it.
struct Viewer {
    client: client::Client,
    screen: vt100::Parser,
    closed: bool,
}

impl Viewer {
    async fn login(addr: std::net::SocketAddr, key: &PrivateKey, cols: u16, rows: u16) -> Self {
        let client = client::connect(addr, key.clone(), "lab", cols.into(), rows.into())
            .await
            .expect("logged in");
        Self {
            client,
            screen: vt100::Parser::new(rows, cols, 0),
            closed: false,
        }
    }

    fn text(&self) -> String {
        self.screen.screen().contents()
    }

    /// Reads the channel until the screen satisfies `f` (or the server
    /// closes it, when `f` says so): the screen then, or a failure with
    /// the screen.
    async fn until(&mut self, what: &str, f: impl Fn(&str, bool) -> bool) -> String {
        let deadline = tokio::time::Instant::now() + TIMEOUT * 2;
        loop {
            if f(&self.text(), self.closed) {
                return self.text();
            }
            let msg = tokio::time::timeout_at(deadline, self.client.channel.wait()).await;
            match msg {
                Err(_) => panic!("no {what} in time; the screen:\n{}", self.text()),
                Ok(Some(ChannelMsg::Data { data })) => self.screen.process(&data),
                Ok(Some(ChannelMsg::Eof | ChannelMsg::Close) | None) => {
                    self.closed = true;
                    if !f(&self.text(), true) {
                        panic!("closed before {what}; the screen:\n{}", self.text());
                    }
                }
                Ok(Some(_)) => {}
            }
        }
    }

    async fn keys(&mut self, bytes: &[u8]) {
        self.client
            .channel
            .data_bytes(bytes.to_vec())
            .await
            .expect("keys sent");
    }

    /// The row of the margins panel that starts with `label`.
    fn row(&self, label: &str) -> String {
        self.text()
            .lines()
            .find_map(|l| {
                let at = l.find(&format!("│{label} "))?;
                Some(l[at..].split("││").next().unwrap_or_default().to_owned())
            })
            .unwrap_or_default()
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn people_share_one_twin_with_one_editor_at_a_time() {
    let dir = scratch("ssh-share");
    let (ann, bob, eve) = (key(&dir, "ann"), key(&dir, "bob"), key(&dir, "eve"));
    let authorized = dir.join("authorized_keys");
    std::fs::write(&authorized, line(&ann, "Ann Operator") + &line(&bob, "Bob")).expect("keys");
    let mut server = Server::start(&dir, &authorized);

    let mut a = Viewer::login(server.addr, &ann, 80, 24).await;
    let mut b = Viewer::login(server.addr, &bob, 80, 24).await;
    for v in [&mut a, &mut b] {
        v.until("the twin", |s, _| {
            s.contains("twin gm6 running") && s.contains("PM ")
        })
        .await;
    }
    let pm_before = b.row("PM");

    // Ann takes the lock and raises yaw's Kp by 10 %.
    a.keys(b"l").await;
    a.until("the lock", |s, _| s.contains("lock: you")).await;
    a.keys(b"]\r").await;
    a.until("the accepted gains", |s, _| s.contains("Kp     0.04125"))
        .await;
    // The new analysis follows the reply.
    let moved = |v: &Viewer| {
        let row = v.row("PM");
        (!row.is_empty() && row != pm_before).then_some(row)
    };
    let deadline = Instant::now() + TIMEOUT * 2;
    while moved(&a).is_none() {
        assert!(
            Instant::now() < deadline,
            "the margins never moved:\n{}",
            a.text()
        );
        let before = a.text();
        a.until("the new margins", |s, _| s != before).await;
    }
    let pm_after = moved(&a).expect("moved");
    // Bob sees Ann's margins and that she holds the lock.
    b.until("Ann's margins and lock", |s, _| {
        s.contains("lock: Ann Operator") && s.contains(&pm_after)
    })
    .await;
    // His edit is refused, and the gains stay.
    b.keys(b"]\r").await;
    b.until("the refusal", |s, _| {
        s.contains("refused by the twin: locked by Ann")
    })
    .await;
    assert!(b.text().contains("Kp     0.04125"), "{}", b.text());
    // The log says who did what.
    b.keys(b"w").await;
    b.until("the log", |s, _| {
        s.contains("Ann Operator gains: yaw Kp 0.0375 -> 0.04125")
    })
    .await;
    b.keys(b"w").await;

    // Ann quits: her session ends, her lock goes with it, Bob can edit.
    a.keys(b"q").await;
    a.until("Ann's session to end", |_, closed| closed).await;
    b.until("the lock released", |s, _| !s.contains("lock: Ann"))
        .await;
    b.keys(b"]\r").await;
    b.until("Bob's gains accepted", |s, _| {
        s.contains("yaw gains accepted")
    })
    .await;

    // The fleet view over SSH: the server's one unit, starred; Esc goes
    // back to the dashboard.
    b.keys(b"f").await;
    b.until("the fleet view", |s, _| {
        s.contains("fleet: 1 unit") && s.contains("* gm6") && s.contains("gm6: running")
    })
    .await;
    b.keys(b"\x1b").await;
    b.until("the dashboard again", |s, _| {
        !s.contains("fleet:") && s.contains("PM ")
    })
    .await;

    // A window change redraws at the new size.
    b.client
        .channel
        .window_change(100, 30, 0, 0)
        .await
        .expect("resize");
    b.screen.screen_mut().set_size(30, 100);
    b.until("the 100x30 screen", |s, _| {
        let rows: Vec<&str> = s.lines().collect();
        rows.len() == 30 && rows[29].starts_with('└') && rows.iter().any(|r| r.chars().count() > 90)
    })
    .await;

    // A key not in authorized_keys is refused.
    let stranger = client::connect(server.addr, eve.clone(), "lab", 80, 24).await;
    assert!(stranger.is_err(), "a stranger logged in");
    // A key added to the file works at the next login, without a restart.
    let mut lines = std::fs::read_to_string(&authorized).expect("keys");
    lines.push_str(&line(&eve, "Eve"));
    std::fs::write(&authorized, lines).expect("keys");
    let mut e = Viewer::login(server.addr, &eve, 80, 24).await;
    e.until("Eve's twin", |s, _| s.contains("twin gm6 running"))
        .await;

    // Eve's connection dies mid-frame: Bob's dashboard and the twin go on.
    let _ = e.client.channel.wait().await;
    drop(e);
    let t = |s: &str| -> f64 {
        s.split("t=")
            .nth(1)
            .and_then(|r| r.split('s').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or(f64::NAN)
    };
    let before = t(&b.text());
    b.until("the twin's clock going on", |s, _| t(s) > before + 1.0)
        .await;
    assert!(server.running(), "the server stopped");
}

#[tokio::test(flavor = "multi_thread")]
async fn every_session_shows_the_servers_warnings_in_its_status_line() {
    let dir = scratch("ssh-log");
    let (ann, bob) = (key(&dir, "ann"), key(&dir, "bob"));
    let authorized = dir.join("authorized_keys");
    std::fs::write(&authorized, line(&ann, "Ann") + &line(&bob, "Bob")).expect("keys");
    let server = Server::start(&dir, &authorized);
    let mut a = Viewer::login(server.addr, &ann, 100, 24).await;
    let mut b = Viewer::login(server.addr, &bob, 100, 24).await;
    for v in [&mut a, &mut b] {
        v.until("the twin", |s, _| s.contains("twin gm6 running"))
            .await;
    }
    // Unreadable `hw/imu` samples on the server's bus until they are
    // known there: the embedded twin refuses the first with a warning.
    let s = crate::bus::client(&server.zenoh).await;
    let imu = laser_bus::Keys::new("gm6").expect("unit").hw_imu();
    let put = {
        let s = s.clone();
        tokio::spawn(async move {
            loop {
                let _ = s.put(&imu, "{}").await;
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        })
    };
    for v in [&mut a, &mut b] {
        v.until("the warning in the status line", |s, _| {
            s.lines()
                .next()
                .is_some_and(|l| l.contains("warning: hw/imu sample refused"))
        })
        .await;
    }
    put.abort();
    s.close().await.expect("close");
}

#[test]
fn openssh_logs_in_and_quits_with_its_terminal_given_back() {
    let Ok(ssh) = which("ssh") else {
        eprintln!("no OpenSSH client here: skipped");
        return;
    };
    let dir = scratch("ssh-openssh");
    let ann = key(&dir, "ann");
    let authorized = dir.join("authorized_keys");
    std::fs::write(&authorized, line(&ann, "Ann Operator")).expect("keys");
    let server = Server::start(&dir, &authorized);
    let pair = portable_pty::native_pty_system()
        .openpty(portable_pty::PtySize {
            rows: 24,
            cols: 80,
            pixel_width: 0,
            pixel_height: 0,
        })
        .expect("a pty");
    let mut cmd = portable_pty::CommandBuilder::new(ssh);
    let port = server.addr.port().to_string();
    let key_path = dir.join("ann");
    cmd.args([
        "-p",
        &port,
        "-i",
        key_path.to_str().expect("path"),
        "-o",
        "StrictHostKeyChecking=no",
        "-o",
        "UserKnownHostsFile=/dev/null",
        "-o",
        "BatchMode=yes",
        "-o",
        "LogLevel=ERROR",
        "-t",
        "ann@127.0.0.1",
    ]);
    cmd.env("TERM", "xterm-256color");
    let mut child = pair.slave.spawn_command(cmd).expect("ssh starts");
    drop(pair.slave);
    let mut reader = pair.master.try_clone_reader().expect("reader");
    let mut writer = pair.master.take_writer().expect("writer");
    let screen = Arc::new(Mutex::new((
        vt100::Parser::new(24, 80, 0),
        Vec::<u8>::new(),
    )));
    let s = screen.clone();
    let reading = std::thread::spawn(move || {
        let _master = pair.master;
        let mut buf = [0u8; 8192];
        while let Ok(n) = reader.read(&mut buf) {
            if n == 0 {
                break;
            }
            let mut s = s.lock().expect("screen");
            s.0.process(&buf[..n]);
            s.1.extend_from_slice(&buf[..n]);
        }
    });
    let wait = |what: &str, f: &dyn Fn(&str) -> bool| {
        let deadline = Instant::now() + TIMEOUT * 2;
        loop {
            let text = screen.lock().expect("screen").0.screen().contents();
            if f(&text) {
                return;
            }
            assert!(Instant::now() < deadline, "no {what}; the screen:\n{text}");
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    wait("the dashboard", &|s| {
        s.contains("twin gm6 running") && s.contains("PM ")
    });
    writer.write_all(b"q").expect("q");
    writer.flush().expect("flush");
    let deadline = Instant::now() + TIMEOUT;
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        assert!(Instant::now() < deadline, "ssh did not end");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "ssh exited with {status:?}");
    // Everything the client wrote, up to the pty's end.
    let deadline = Instant::now() + TIMEOUT;
    while !reading.is_finished() {
        assert!(Instant::now() < deadline, "the pty never ended");
        std::thread::sleep(Duration::from_millis(20));
    }
    let raw = screen.lock().expect("screen").1.clone();
    let text = String::from_utf8_lossy(&raw);
    // Back on the main screen, with the cursor.
    let left = text
        .rfind("\x1b[?1049l")
        .expect("left the alternate screen");
    assert!(left > text.rfind("\x1b[?1049h").expect("entered it"));
    assert!(
        text[left..].contains("\x1b[?25h"),
        "the cursor is shown again"
    );
}

/// The path of `program` on `PATH`.
fn which(program: &str) -> Result<std::path::PathBuf, ()> {
    std::env::var_os("PATH")
        .and_then(|paths| {
            std::env::split_paths(&paths)
                .map(|d| d.join(program))
                .find(|p| p.is_file())
        })
        .ok_or(())
}

#[test]
fn serve_refuses_to_start_without_keys_and_binds_to_this_machine_by_default() {
    let out = crate::support::laser(&["serve", "--ssh"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--authorized-keys FILE is required"), "{err}");
    let dir = scratch("ssh-nokeys");
    let empty = dir.join("authorized_keys");
    std::fs::write(&empty, "# nobody yet\n").expect("file");
    let out = crate::support::laser(&[
        "serve",
        "--ssh",
        "--authorized-keys",
        &empty.to_string_lossy(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("it lists no key"), "{err}");
    let missing = dir.join("none");
    let out = crate::support::laser(&[
        "serve",
        "--ssh",
        "--authorized-keys",
        &missing.to_string_lossy(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cannot read it"), "{err}");
    // The default address is the loopback one.
    let help = crate::support::laser(&["serve", "--help"]);
    assert!(String::from_utf8_lossy(&help.stdout).contains("127.0.0.1:2222"));
    assert_eq!(tui::serve::DEFAULT_ADDR, "127.0.0.1:2222");
}
