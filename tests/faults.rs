//! A lab that survives faults: each process killed (SIGKILL) while the
//! others run, and started again. The twin, the router, the bridge, a
//! recorder, an SSH session; three routers meshed, one lost. Every wait
//! is on what the processes say (a dashboard's JSON line, the fleet's
//! rows, a token, a file that reads), with generous deadlines.

use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use laser_bus::Keys;
use serde_json::Value;

use crate::bus::{free_port, unique_unit};
use crate::support::{Killed, laser_router, scratch};

/// The longest wait for one thing a process should say.
const DEADLINE: Duration = Duration::from_secs(120);

/// A loopback endpoint of its own.
fn endpoint() -> String {
    format!("tcp/127.0.0.1:{}", free_port())
}

/// The flags of a client of the routers at `endpoints`, multicast off.
fn client_of(endpoints: &[&str]) -> Vec<String> {
    let mut args = vec!["-m".to_owned(), "client".to_owned()];
    for e in endpoints {
        args.extend(["-e".to_owned(), (*e).to_owned()]);
    }
    args.push("--no-multicast-scouting".to_owned());
    args
}

/// A `laser` process: its stdout lines and its stderr kept as they come;
/// killed (SIGKILL) when dropped.
struct Proc {
    what: String,
    child: Child,
    lines: Arc<Mutex<Vec<String>>>,
    said: Arc<Mutex<String>>,
    /// Lines already looked at by [`Proc::next_json`].
    seen: usize,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Proc {
    fn start(what: &str, args: &[String]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_laser"))
            .current_dir(crate::support::repo_root())
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("{what}: {e}"));
        let lines = Arc::new(Mutex::new(Vec::new()));
        let said = Arc::new(Mutex::new(String::new()));
        let out = BufReader::new(child.stdout.take().expect("stdout"));
        let l = lines.clone();
        std::thread::spawn(move || {
            for line in out.lines().map_while(Result::ok) {
                lock(&l).push(line);
            }
        });
        let mut err = child.stderr.take().expect("stderr");
        let s = said.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = err.read(&mut buf) {
                if n == 0 {
                    break;
                }
                lock(&s).push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        });
        Self {
            what: what.to_owned(),
            child,
            lines,
            said,
            seen: 0,
        }
    }

    /// What it said on stderr so far.
    fn said(&self) -> String {
        lock(&self.said).clone()
    }

    /// Kill -9, and reaped.
    fn kill9(&mut self) {
        self.child.kill().expect("SIGKILL");
        let _ = self.child.wait();
    }

    /// SIGTERM, then its exit.
    fn term(&mut self) -> ExitStatus {
        let pid = self.child.id().to_string();
        let sent = Command::new("kill").args(["-TERM", &pid]).status();
        assert!(sent.is_ok_and(|s| s.success()), "SIGTERM to {}", self.what);
        let deadline = Instant::now() + DEADLINE;
        loop {
            if let Some(s) = self.child.try_wait().expect("wait") {
                return s;
            }
            assert!(
                Instant::now() < deadline,
                "{} did not stop on SIGTERM",
                self.what
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The next JSON line on stdout (after those already seen) that `f`
    /// holds of; fails with the last line and stderr after [`DEADLINE`].
    async fn next_json(&mut self, what: &str, f: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + DEADLINE;
        loop {
            let lines = lock(&self.lines).clone();
            for (i, line) in lines.iter().enumerate().skip(self.seen) {
                self.seen = i + 1;
                if let Ok(v) = serde_json::from_str::<Value>(line)
                    && f(&v)
                {
                    return v;
                }
            }
            if Instant::now() > deadline {
                panic!(
                    "{}: never {what}; its last line: {}\nit said: {}",
                    self.what,
                    lines.last().map_or("(none)", String::as_str),
                    self.said()
                );
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Every JSON line from line `from` on.
    fn json_since(&self, from: usize) -> Vec<Value> {
        lock(&self.lines)
            .iter()
            .skip(from)
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    }

    /// Waits until stderr holds `text`.
    async fn said_it(&self, text: &str) {
        let deadline = Instant::now() + DEADLINE;
        while !self.said().contains(text) {
            assert!(
                Instant::now() < deadline,
                "{} never said {text:?}; it said: {}",
                self.what,
                self.said()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn args(a: &[&str], then: &[String]) -> Vec<String> {
    a.iter()
        .map(|s| (*s).to_owned())
        .chain(then.iter().cloned())
        .collect()
}

fn twin(unit: &str, bus: &[String]) -> Proc {
    Proc::start("laser twin", &args(&["twin", "--unit", unit], bus))
}

/// `laser tui --headless`: a JSON line a second of what it shows.
fn dashboard(unit: &str, bus: &[String], log: &Path) -> Proc {
    let log = log.to_string_lossy();
    Proc::start(
        "laser tui --headless",
        &args(
            &["tui", "--headless", "--unit", unit, "--log-file", &log],
            bus,
        ),
    )
}

/// `laser fleet --watch --json`: a JSON array of rows a second.
fn fleet(bus: &[String]) -> Proc {
    Proc::start(
        "laser fleet --watch",
        &args(&["fleet", "--watch", "--json", "--wait", "0.5"], bus),
    )
}

fn recorder(unit: &str, file: &Path, bus: &[String]) -> Proc {
    let file = file.to_string_lossy();
    Proc::start(
        "laser record",
        &args(&["record", "--unit", unit, "-o", &file], bus),
    )
}

/// The fleet's row of `unit` in one of `laser fleet`'s lines.
fn row<'a>(rows: &'a Value, unit: &str) -> Option<&'a Value> {
    rows.as_array()?.iter().find(|r| r["unit"] == unit)
}

fn num(v: &Value) -> u64 {
    v.as_u64().unwrap_or(0)
}

/// The twin's states in a recording, in order: their `seq` numbers.
fn recorded_seqs(file: &Path, keys: &Keys) -> (recordings::Recording, Vec<u64>) {
    let rec = recordings::Recording::open(file, true).expect("the recording reads");
    let id = rec.channel_id(&keys.state()).expect("a state channel");
    let seqs = rec
        .messages
        .iter()
        .filter(|m| m.channel == id)
        .filter_map(|m| serde_json::from_slice::<Value>(&m.data).ok())
        .filter_map(|v| v["seq"].as_u64())
        .collect();
    (rec, seqs)
}

/// Where `seq` jumps: (before, after).
fn gaps(seqs: &[u64]) -> Vec<(u64, u64)> {
    seqs.windows(2)
        .filter(|w| w[1] != w[0] + 1)
        .map(|w| (w[0], w[1]))
        .collect()
}

/// The runs of twins in a recording: where `seq` starts again.
fn runs(seqs: &[u64]) -> usize {
    1 + seqs.windows(2).filter(|w| w[1] < w[0]).count()
}

/// The residuals the bridge published: how many had the twin's
/// prediction and how many had none, and how many of the newest in a
/// row were of the newest's kind.
#[derive(Debug, Default, Clone, Copy)]
struct Residuals {
    predicted: u64,
    without: u64,
    /// The newest had a prediction.
    newest_predicted: bool,
    /// The newest ones of that kind, in a row.
    in_a_row: u64,
}

async fn watch_residuals(
    s: &zenoh::Session,
    keys: &Keys,
) -> (Arc<Mutex<Residuals>>, zenoh::pubsub::Subscriber<()>) {
    let seen = Arc::new(Mutex::new(Residuals::default()));
    let r = seen.clone();
    let sub = s
        .declare_subscriber(keys.bridge_residual())
        .callback(move |sample| {
            let Ok(v) = serde_json::from_slice::<Value>(&sample.payload().to_bytes()) else {
                return;
            };
            let mut r = lock(&r);
            let predicted = v["yaw"]["px_predicted"].is_number();
            if predicted {
                r.predicted += 1;
            } else if v["yaw"]["px_measured"].is_number() {
                r.without += 1;
            } else {
                return;
            }
            if r.newest_predicted == predicted {
                r.in_a_row += 1;
            } else {
                r.newest_predicted = predicted;
                r.in_a_row = 1;
            }
        })
        .await
        .expect("subscriber");
    (seen, sub)
}

/// Waits until `f` holds of the residuals seen.
async fn residuals_until(
    seen: &Mutex<Residuals>,
    what: &str,
    f: impl Fn(Residuals) -> bool,
) -> Residuals {
    let deadline = Instant::now() + DEADLINE;
    loop {
        let now = *lock(seen);
        if f(now) {
            return now;
        }
        assert!(Instant::now() < deadline, "never {what}: {now:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Kill -9 of the twin while two dashboards, the fleet, a recorder and a
/// bridge in shadow mode (with its emulated gimbal) run through a
/// router: they all see it go, and pick up the new one by themselves; the
/// recording holds both runs and is complete once stopped.
#[tokio::test(flavor = "multi_thread")]
async fn a_killed_twin_comes_back_to_its_dashboards_fleet_recorder_and_bridge() {
    let dir = scratch("faults-twin");
    let e = endpoint();
    let _router = laser_router("config/zenoh/fleet-router.json5", &e);
    let bus = client_of(&[&e]);
    let unit = unique_unit("phoenix");
    let keys = Keys::new(&unit).expect("unit");
    let mut t = twin(&unit, &bus);
    let mut dashboards: Vec<Proc> = (0..2)
        .map(|i| dashboard(&unit, &bus, &dir.join(format!("dash{i}.log"))))
        .collect();
    let mut fleet = fleet(&bus);
    let file = dir.join("twin.mcap");
    let mut rec = recorder(&unit, &file, &bus);
    let _bridge = Proc::start(
        "laser bridge",
        &args(&["bridge", "--unit", &unit, "--compare", "shadow"], &bus),
    );
    let _gimbal = Proc::start(
        "laser bridge --emulate",
        &args(&["bridge", "--emulate", "--unit", &unit], &bus),
    );
    let s = crate::bus::client(&e).await;
    let (residuals, _sub) = watch_residuals(&s, &keys).await;

    // All up: ten seconds of the first twin's states.
    let mut at_kill = Vec::new();
    for d in &mut dashboards {
        let v = d
            .next_json("the twin, its bridge and recorder", |v| {
                v["twin"] == true
                    && num(&v["seq"]) > 2000
                    && v["bridge"] == true
                    && v["recorders"] == 1
            })
            .await;
        at_kill.push(v);
    }
    fleet
        .next_json("the unit alive with its margins", |rows| {
            row(rows, &unit).is_some_and(|r| {
                r["alive"] == true
                    && r["pm_deg"][0].is_number()
                    && r["recorders"] == 1
                    && r["hardware"] == true
            })
        })
        .await;
    residuals_until(&residuals, "residuals with the twin's prediction", |r| {
        r.newest_predicted && r.in_a_row > 20
    })
    .await;

    t.kill9();
    for d in &mut dashboards {
        d.next_json("the twin gone", |v| v["twin"] == false).await;
    }
    // The unit stays listed: its recorder and bridge are still there.
    fleet
        .next_json("the unit without its twin", |rows| {
            row(rows, &unit).is_some_and(|r| {
                r["alive"] == false && r["trouble"] == "no twin" && r["recorders"] == 1
            })
        })
        .await;
    residuals_until(&residuals, "residuals without a prediction", |n| {
        !n.newest_predicted && n.in_a_row > 20
    })
    .await;
    let states_gone: Vec<u64> = dashboards
        .iter()
        .map(|d| d.json_since(0).last().map_or(0, |v| num(&v["states"])))
        .collect();

    // A new twin, started by hand: everyone picks it up.
    let _t = twin(&unit, &bus);
    for (i, d) in dashboards.iter_mut().enumerate() {
        let seq_before = num(&at_kill[i]["seq"]);
        let v = d
            .next_json("the new twin's states", |v| {
                v["twin"] == true && num(&v["states"]) > states_gone[i] + 1000
            })
            .await;
        // A new twin counts from 0 again, and every state it published
        // came.
        assert!(num(&v["seq"]) < seq_before + 1000, "{v}");
        let missed = num(&v["missed"]) - num(&at_kill[i]["missed"]);
        assert!(missed <= num(&v["states"]) / 50, "{missed} missed: {v}");
    }
    fleet
        .next_json("the unit alive again with its margins", |rows| {
            row(rows, &unit).is_some_and(|r| {
                r["alive"] == true && r["pm_deg"][0].is_number() && r["trouble"].is_null()
            })
        })
        .await;
    residuals_until(&residuals, "the twin's prediction again", |n| {
        n.newest_predicted && n.in_a_row > 20
    })
    .await;

    // The recording went on through it all, and both twins are in it.
    assert!(rec.term().success(), "laser record: {}", rec.said());
    let (recording, seqs) = recorded_seqs(&file, &keys);
    assert_eq!(recording.end, recordings::read::End::Complete);
    assert_eq!(runs(&seqs), 2, "two twins recorded");
    let missing = recording
        .channels
        .values()
        .find(|c| c.topic == keys.state())
        .map_or(0, |c| c.missing_seq);
    assert!(
        missing <= seqs.len() as u64 / 50,
        "{missing} states missing"
    );
    for d in &mut dashboards {
        assert!(d.term().success(), "{}", d.said());
        d.next_json("its last line", |v| v["last"] == true).await;
    }
    let _ = s.close().await;
}

/// Clients started before their router wait for it (and say so); the
/// router killed and started again: each client reconnects by itself,
/// the same twin's states flow again, the recording goes on.
#[tokio::test(flavor = "multi_thread")]
async fn clients_wait_for_their_router_and_come_back_when_it_restarts() {
    let dir = scratch("faults-router");
    let e = endpoint();
    let bus = client_of(&[&e]);
    let unit = unique_unit("router");
    let keys = Keys::new(&unit).expect("unit");
    // Thirty seconds of states in the twin's cache: longer than the
    // router is away.
    let t = Proc::start(
        "laser twin",
        &args(&["twin", "--unit", &unit, "--history", "30"], &bus),
    );
    let mut dash = dashboard(&unit, &bus, &dir.join("dash.log"));
    let mut fleet = fleet(&bus);
    let file = dir.join("router.mcap");
    let mut rec = recorder(&unit, &file, &bus);
    // No router yet: the clients wait, and say why.
    t.said_it("no router answers at").await;
    rec.said_it("no router answers at").await;
    fleet.said_it("no router answers at").await;
    let mut router = laser_router("config/zenoh/fleet-router.json5", &e);
    let before = dash
        .next_json("the twin and its recorder", |v| {
            v["twin"] == true && num(&v["states"]) > 400 && v["recorders"] == 1
        })
        .await;
    fleet
        .next_json("the unit with its recorder", |rows| {
            row(rows, &unit).is_some_and(|r| r["alive"] == true && r["recorders"] == 1)
        })
        .await;

    // The router goes: the dashboard sees the twin go with it.
    router.0.kill().expect("SIGKILL");
    let _ = router.0.wait();
    let lost = dash
        .next_json("the twin gone", |v| v["twin"] == false)
        .await;
    let _router = laser_router("config/zenoh/fleet-router.json5", &e);
    // The same twin (its seq goes on), through the new router.
    let v = dash
        .next_json("the twin's states again", |v| {
            v["twin"] == true && num(&v["states"]) > num(&lost["states"]) + 1000
        })
        .await;
    assert!(num(&v["seq"]) > num(&before["seq"]), "{v}");
    fleet
        .next_json("the unit and its recorder again", |rows| {
            row(rows, &unit).is_some_and(|r| {
                r["alive"] == true && r["recorders"] == 1 && r["pm_deg"][0].is_number()
            })
        })
        .await;
    assert!(rec.term().success(), "laser record: {}", rec.said());
    let (recording, seqs) = recorded_seqs(&file, &keys);
    assert_eq!(recording.end, recordings::read::End::Complete);
    assert_eq!(runs(&seqs), 1, "one twin");
    let last = seqs.last().copied().unwrap_or(0);
    assert!(
        last > num(&lost["seq"]) + 500,
        "states after the restart recorded: last seq {last}, {}",
        lost["seq"]
    );
    // The states the twin published while it had no router were asked
    // again of its cache: the recording has every one, in order.
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "a gap in the recording: {:?}",
        gaps(&seqs)
    );
    drop(t);
}

/// The bridge killed and started again: its presence and telemetry come
/// back by themselves. A recorder killed: its file reads up to the break
/// and the dashboard sees it go.
#[tokio::test(flavor = "multi_thread")]
async fn a_killed_bridge_comes_back_and_a_killed_recorders_file_reads() {
    let dir = scratch("faults-bridge");
    let e = endpoint();
    let _router = laser_router("config/zenoh/fleet-router.json5", &e);
    let bus = client_of(&[&e]);
    let unit = unique_unit("bridge");
    let keys = Keys::new(&unit).expect("unit");
    let _t = twin(&unit, &bus);
    let _gimbal = Proc::start(
        "laser bridge --emulate",
        &args(&["bridge", "--emulate", "--unit", &unit], &bus),
    );
    let bridge = || Proc::start("laser bridge", &args(&["bridge", "--unit", &unit], &bus));
    let mut b = bridge();
    let mut dash = dashboard(&unit, &bus, &dir.join("dash.log"));
    let file = dir.join("killed.mcap");
    let mut rec = recorder(&unit, &file, &bus);
    let s = crate::bus::client(&e).await;
    let (residuals, _sub) = watch_residuals(&s, &keys).await;
    let up = dash
        .next_json("the bridge and the recorder", |v| {
            v["twin"] == true && v["bridge"] == true && v["recorders"] == 1
        })
        .await;
    // Five seconds of states for the recorder.
    dash.next_json("five seconds of states", |v| {
        num(&v["seq"]) > num(&up["seq"]) + 1000
    })
    .await;

    // The recorder killed: the dashboard sees it go; its file reads up
    // to the break.
    rec.kill9();
    dash.next_json("the recorder gone", |v| v["recorders"] == 0)
        .await;
    let (recording, seqs) = recorded_seqs(&file, &keys);
    assert_ne!(recording.end, recordings::read::End::Complete);
    assert!(seqs.len() > 500, "{} states kept", seqs.len());
    let info = crate::support::laser(&["info", &file.to_string_lossy()]);
    assert!(info.status.success(), "{info:?}");
    assert!(String::from_utf8_lossy(&info.stdout).contains("INCOMPLETE"));

    // The bridge killed: its presence goes, and its residuals stop.
    residuals_until(&residuals, "residuals", |r| r.predicted + r.without > 0).await;
    b.kill9();
    dash.next_json("the bridge gone", |v| v["bridge"] == false)
        .await;
    let stopped = *lock(&residuals);
    let _b = bridge();
    dash.next_json("the bridge back", |v| v["bridge"] == true)
        .await;
    residuals_until(&residuals, "residuals again", |n| {
        n.predicted + n.without > stopped.predicted + stopped.without + 100
    })
    .await;
    let _ = s.close().await;
}

/// An OpenSSH session holding the gain lock is killed: `laser serve`
/// ends its dashboard and gives the lock back.
#[tokio::test(flavor = "multi_thread")]
async fn a_killed_ssh_session_gives_the_lock_back() {
    use russh::keys::{Algorithm, PrivateKey};
    let Ok(ssh) = which_ssh() else {
        eprintln!("no OpenSSH client here: skipped");
        return;
    };
    let dir = scratch("faults-ssh");
    let key = PrivateKey::random(&mut rand::rng(), Algorithm::Ed25519).expect("a key");
    let key_path = dir.join("ann");
    key.write_openssh_file(&key_path, russh::keys::ssh_key::LineEnding::LF)
        .expect("key file");
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key_path, std::fs::Permissions::from_mode(0o600)).expect("0600");
    }
    let authorized = dir.join("authorized_keys");
    let public = key.public_key().to_openssh().expect("openssh");
    std::fs::write(&authorized, format!("{public} Ann Operator\n")).expect("keys");
    let addr = format!("127.0.0.1:{}", free_port());
    let zenoh = endpoint();
    let _server = Killed(
        Command::new(env!("CARGO_BIN_EXE_laser"))
            .args(["serve", "--ssh", &addr, "--authorized-keys"])
            .arg(&authorized)
            .arg("--host-key")
            .arg(dir.join("host_key"))
            .args(["-l", &zenoh, "--no-multicast-scouting"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("laser serve"),
    );
    crate::support::wait_listening(&addr, "laser serve");
    let s = crate::bus::client(&zenoh).await;
    let keys = Keys::new("gm6").expect("unit");
    crate::bus::wait_alive(&s, &keys).await;
    let lock_key = keys.lock();
    let holder = |s: zenoh::Session| {
        let key = lock_key.clone();
        async move {
            let lock = crate::bus::get_one(&s, &key, None).await;
            lock["holder"]["name"].as_str().map(str::to_owned)
        }
    };
    let port = addr.rsplit(':').next().expect("port").to_owned();
    let session = |key_path: &Path| {
        let pair = portable_pty::native_pty_system()
            .openpty(portable_pty::PtySize {
                rows: 24,
                cols: 80,
                pixel_width: 0,
                pixel_height: 0,
            })
            .expect("a pty");
        let mut cmd = portable_pty::CommandBuilder::new(&ssh);
        cmd.args(["-p", &port, "-i"]);
        cmd.arg(key_path);
        for o in [
            "StrictHostKeyChecking=no",
            "UserKnownHostsFile=/dev/null",
            "BatchMode=yes",
            "LogLevel=ERROR",
        ] {
            cmd.args(["-o", o]);
        }
        cmd.args(["-t", "ann@127.0.0.1"]);
        cmd.env("TERM", "xterm-256color");
        let child = pair.slave.spawn_command(cmd).expect("ssh");
        drop(pair.slave);
        // Read the screen so that the server is never held up writing.
        let mut reader = pair.master.try_clone_reader().expect("reader");
        let writer = pair.master.take_writer().expect("writer");
        let screen = Arc::new(Mutex::new(vt100::Parser::new(24, 80, 0)));
        let sc = screen.clone();
        std::thread::spawn(move || {
            let _master = pair.master;
            let mut buf = [0u8; 8192];
            while let Ok(n) = reader.read(&mut buf) {
                if n == 0 {
                    break;
                }
                lock(&sc).process(&buf[..n]);
            }
        });
        (child, screen, writer)
    };
    let (mut child, screen, mut keys_to) = session(&key_path);
    let deadline = Instant::now() + DEADLINE;
    let wait_screen = |what: &str, f: &dyn Fn(&str) -> bool| loop {
        let text = lock(&screen).screen().contents();
        if f(&text) {
            return;
        }
        assert!(Instant::now() < deadline, "no {what}; the screen:\n{text}");
        std::thread::sleep(Duration::from_millis(50));
    };
    tokio::task::block_in_place(|| {
        wait_screen("the dashboard", &|t| t.contains("twin gm6 running"));
    });
    // Ann takes the lock (her dashboard's `l`).
    std::io::Write::write_all(&mut keys_to, b"l").expect("a key");
    let pid = child.process_id().expect("ssh's pid");
    tokio::task::block_in_place(|| {
        wait_screen("the lock", &|t| t.contains("lock: you"));
    });
    assert_eq!(holder(s.clone()).await.as_deref(), Some("Ann Operator"));
    // Her ssh is killed: the lock comes back.
    let killed = Command::new("kill").args(["-9", &pid.to_string()]).status();
    assert!(killed.is_ok_and(|s| s.success()));
    let _ = tokio::task::block_in_place(|| child.wait());
    let deadline = Instant::now() + DEADLINE;
    while holder(s.clone()).await.is_some() {
        assert!(Instant::now() < deadline, "the lock was never given back");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let _ = s.close().await;
}

fn which_ssh() -> Result<std::path::PathBuf, ()> {
    std::env::var_os("PATH")
        .iter()
        .flat_map(std::env::split_paths)
        .map(|d| d.join("ssh"))
        .find(|p| p.is_file())
        .ok_or(())
}

/// `laser router` meshed: listening on `listen`, connecting to `to`.
fn meshed_router(listen: &str, to: &[&str]) -> Killed {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_laser"));
    cmd.current_dir(crate::support::repo_root()).args([
        "router",
        "-c",
        "config/zenoh/fleet-router.json5",
        "-l",
        listen,
    ]);
    for e in to {
        cmd.args(["-e", e]);
    }
    let router = Killed(
        cmd.stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("laser router"),
    );
    crate::support::wait_listening(listen.trim_start_matches("tcp/"), "laser router");
    router
}

/// `laser fleet --json` through `endpoint` until `f` holds of the rows
/// of `units`.
async fn fleet_sees(endpoint: &str, units: &[String], what: &str, f: impl Fn(&[Value]) -> bool) {
    let deadline = Instant::now() + DEADLINE;
    loop {
        let out = tokio::task::block_in_place(|| {
            crate::support::output_within(
                Command::new(env!("CARGO_BIN_EXE_laser"))
                    .args(["fleet", "--json", "--wait", "1.5"])
                    .args(client_of(&[endpoint])),
                "laser fleet",
                DEADLINE,
            )
        });
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let rows: Vec<Value> = serde_json::from_slice(&out.stdout).expect("JSON");
        let ours: Vec<Value> = rows
            .into_iter()
            .filter(|r| units.iter().any(|u| r["unit"] == u.as_str()))
            .collect();
        if f(&ours) {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "laser fleet on {endpoint}: never {what}: {ours:#?}"
        );
    }
}

/// Three routers meshed on loopback (B connects to A, C to A and B), a
/// twin on each, dashboards and a recorder on routers other than their
/// twins': `laser fleet` through any router lists the three units.
/// Router A killed: its twin, a client of A and B, moves over to B; the
/// dashboard watching it from C gets its states again, the recording of
/// it on B goes on; the unit on C, watched from B, is watched throughout.
#[tokio::test(flavor = "multi_thread")]
async fn a_lab_of_three_meshed_routers_loses_one_and_its_units_move_over() {
    let dir = scratch("faults-mesh");
    let (a, b, c) = (endpoint(), endpoint(), endpoint());
    let mut router_a = meshed_router(&a, &[]);
    let _router_b = meshed_router(&b, &[&a]);
    let _router_c = meshed_router(&c, &[&a, &b]);
    let units: Vec<String> = ["mesh-a", "mesh-b", "mesh-c"]
        .iter()
        .map(|n| unique_unit(n))
        .collect();
    let _twins = [
        Proc::start(
            "laser twin",
            &args(
                &["twin", "--unit", &units[0], "--history", "30"],
                &client_of(&[&a, &b]),
            ),
        ),
        twin(&units[1], &client_of(&[&b])),
        twin(&units[2], &client_of(&[&c])),
    ];
    let mut dash_a = dashboard(&units[0], &client_of(&[&c]), &dir.join("a.log"));
    let mut dash_c = dashboard(&units[2], &client_of(&[&b]), &dir.join("c.log"));
    let file = dir.join("mesh.mcap");
    let mut rec = Proc::start(
        "laser record",
        &args(
            &["record", "--unit", &units[0], "--keys", "laser/**", "-o"],
            &[file.to_string_lossy().into_owned()],
        )
        .into_iter()
        .chain(client_of(&[&b]))
        .collect::<Vec<_>>(),
    );
    let all_alive = |rows: &[Value]| {
        rows.len() == 3
            && rows
                .iter()
                .all(|r| r["alive"] == true && r["pm_deg"][0].is_number())
    };
    for e in [&a, &b, &c] {
        fleet_sees(e, &units, "the three units with their margins", all_alive).await;
    }
    let before = dash_a
        .next_json("the twin on A, seen from C, and its recorder on B", |v| {
            v["twin"] == true && num(&v["states"]) > 400 && v["recorders"] == 1
        })
        .await;
    dash_c
        .next_json("the twin on C, seen from B", |v| {
            v["twin"] == true && num(&v["states"]) > 400
        })
        .await;
    let from = dash_c.seen;

    router_a.0.kill().expect("SIGKILL");
    let _ = router_a.0.wait();
    let moved = dash_a
        .next_json("the twin of A's states again, through B", |v| {
            v["twin"] == true && num(&v["states"]) > num(&before["states"]) + 1000
        })
        .await;
    assert!(
        num(&moved["seq"]) > num(&before["seq"]),
        "the same twin: {moved}"
    );
    for e in [&b, &c] {
        fleet_sees(e, &units, "the three units again", all_alive).await;
    }
    // The unit on C never left the dashboard watching it from B.
    let lines = dash_c.json_since(from);
    assert!(!lines.is_empty());
    assert!(
        lines.iter().all(|v| v["twin"] == true),
        "the twin on C went away: {lines:?}"
    );
    assert!(rec.term().success(), "laser record: {}", rec.said());
    let (recording, seqs) = recorded_seqs(&file, &Keys::new(&units[0]).expect("unit"));
    assert_eq!(recording.end, recordings::read::End::Complete);
    assert_eq!(runs(&seqs), 1, "one twin, moved");
    assert!(
        seqs.last().copied().unwrap_or(0) > num(&before["seq"]) + 500,
        "recorded after the move"
    );
    // What it published while it moved came from its cache.
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "a gap in the recording: {:?}",
        gaps(&seqs)
    );
}
