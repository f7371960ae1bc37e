//! The secured bus under a guest who does not play along: a session that
//! stops reading, oversized queries, a flood of history queries. A
//! `laser router` on the shipped configuration with the test's own
//! credentials, a twin logged in as `twin`, Rust clients and a Python one
//! (tests/python/stalled_reader.py).

use std::collections::BTreeMap;
use std::io::BufRead as _;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use laser_bus::Keys;
use serde_json::json;

use crate::bus::{TIMEOUT, free_port, get_all, unique_unit, wait_alive};
use crate::support::{Killed, python, repo_root, scratch, wait_listening};

/// The accounts of the shipped policy.
pub(crate) const ACCOUNTS: [&str; 5] = ["twin", "bridge", "operator", "foxglove", "guest"];

/// A `laser router` on a router configuration with a credentials file of
/// the test's own (every account a password of its own, none of the
/// shipped examples), and the password files for `--password-file`.
pub(crate) struct Secured {
    _router: Killed,
    /// Where clients connect.
    pub endpoint: String,
    dir: PathBuf,
    passwords: BTreeMap<String, String>,
}

impl Secured {
    /// The shipped secured router (`config/zenoh/router.json5`) for the
    /// shipped accounts.
    pub(crate) fn start(name: &str) -> Self {
        Self::with(name, "config/zenoh/router.json5", &ACCOUNTS, "", &[])
    }

    /// The router of `config` (relative to the repository's root) for
    /// `accounts`, listening on a loopback port with `listen_options`
    /// (`#so_sndbuf=..`) and `extra` flags.
    pub(crate) fn with(
        name: &str,
        config: &str,
        accounts: &[&str],
        listen_options: &str,
        extra: &[&str],
    ) -> Self {
        let dir = scratch(&format!("secured-{name}"));
        let passwords: BTreeMap<String, String> = accounts
            .iter()
            .map(|a| {
                (
                    (*a).to_owned(),
                    format!("{a}-{}-{}", std::process::id(), free_port()),
                )
            })
            .collect();
        let dictionary = dir.join("credentials.txt");
        let text: String = passwords
            .iter()
            .map(|(u, p)| format!("{u}:{p}\n"))
            .collect();
        std::fs::write(&dictionary, text).expect("credentials");
        set_mode(&dictionary, 0o600);
        for (user, password) in &passwords {
            let file = dir.join(format!("{user}.password"));
            std::fs::write(&file, format!("{password}\n")).expect("password file");
            set_mode(&file, 0o600);
        }
        let port = free_port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let child = Command::new(env!("CARGO_BIN_EXE_laser"))
            .current_dir(repo_root())
            .args(["router", "-c", config, "-l"])
            .arg(format!("{endpoint}{listen_options}"))
            .arg("--cfg")
            .arg(format!(
                "transport/auth/usrpwd/dictionary_file:{}",
                json!(dictionary.to_string_lossy())
            ))
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("laser router starts");
        let router = Killed(child);
        wait_listening(&format!("127.0.0.1:{port}"), "laser router");
        Self {
            _router: router,
            endpoint,
            dir,
            passwords,
        }
    }

    /// The password of `user`.
    pub(crate) fn password(&self, user: &str) -> &str {
        self.passwords.get(user).expect("an account of the test")
    }

    /// The file holding `user`'s password, for `--password-file`.
    pub(crate) fn password_file(&self, user: &str) -> PathBuf {
        self.dir.join(format!("{user}.password"))
    }

    /// A client session's configuration for `user`, to this router only.
    pub(crate) fn config(&self, user: &str) -> zenoh::Config {
        let mut c = zenoh::Config::default();
        for (k, v) in [
            ("mode", json!("client").to_string()),
            ("connect/endpoints", json!([self.endpoint]).to_string()),
            ("scouting/multicast/enabled", "false".to_owned()),
            (
                "transport/auth/usrpwd",
                json!({"user": user, "password": self.password(user)}).to_string(),
            ),
        ] {
            c.insert_json5(k, &v).expect("valid setting");
        }
        c
    }

    /// A client session of `user`.
    pub(crate) async fn open(&self, user: &str) -> zenoh::Session {
        zenoh::open(self.config(user))
            .await
            .unwrap_or_else(|e| panic!("{user} cannot log in: {e}"))
    }

    /// `laser twin --unit UNIT` logged in as `user`, through this router.
    pub(crate) fn twin(&self, unit: &str, user: &str) -> Killed {
        let child = Command::new(env!("CARGO_BIN_EXE_laser"))
            .args(["twin", "--unit", unit, "--user", user, "--password-file"])
            .arg(self.password_file(user))
            .args(["-e", &self.endpoint, "--no-multicast-scouting"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("laser twin starts");
        Killed(child)
    }
}

/// Sets a file's permission bits.
pub(crate) fn set_mode(path: &std::path::Path, mode: u32) {
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).expect("chmod");
}

/// tests/python/stalled_reader.py with `args`, once it says its reading
/// stopped.
fn stalled_reader(args: &[&str]) -> Killed {
    let mut child = Command::new(python())
        .arg(repo_root().join("tests/python/stalled_reader.py"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("python starts");
    let stdout = child.stdout.take().expect("stdout");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let reader = Killed(child);
    let deadline = Instant::now() + TIMEOUT;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(line) if line == "stalled" => return reader,
            Ok(_) => {}
            Err(_) => panic!("the stalled reader never received its first sample"),
        }
    }
}

/// What an operator sees of a twin while `seconds` of the twin's clock
/// pass: the longest a `cmd/lock` show took to be answered, and how far
/// the states' arrival fell behind the twin's clock at worst (the spread
/// of arrival time less sim time: 0 for a stream that keeps coming).
async fn watch_the_twin(operator: &zenoh::Session, keys: &Keys, seconds: f64) -> (Duration, f64) {
    let arrivals: Arc<Mutex<Vec<(Instant, f64)>>> = Arc::default();
    let a = arrivals.clone();
    let _states = operator
        .declare_subscriber(keys.state())
        .callback(move |sample| {
            if let Ok(s) =
                serde_json::from_slice::<laser_bus::StateMsg>(&sample.payload().to_bytes())
            {
                a.lock().expect("arrivals").push((Instant::now(), s.t_s));
            }
        })
        .await
        .expect("subscriber");
    let newest = || arrivals.lock().expect("arrivals").last().map(|(_, t)| *t);
    let deadline = Instant::now() + TIMEOUT * 2;
    while newest().is_none() {
        assert!(Instant::now() < deadline, "no state reached the operator");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let start_t = newest().expect("a state");
    let show = json!({"action": "show"}).to_string();
    let mut slowest = Duration::ZERO;
    while newest().is_some_and(|t| t < start_t + seconds) {
        assert!(Instant::now() < deadline, "the twin's clock stopped");
        let asked = Instant::now();
        let replies = get_all(operator, &keys.cmd(laser_bus::Command::Lock), Some(&show)).await;
        slowest = slowest.max(asked.elapsed());
        assert_eq!(replies.len(), 1, "{replies:?}");
        assert_eq!(replies[0].1["ok"], true, "{replies:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let arrivals = arrivals.lock().expect("arrivals");
    let lag: Vec<f64> = arrivals
        .iter()
        .map(|(at, t)| at.duration_since(arrivals[0].0).as_secs_f64() - t)
        .collect();
    let spread = lag.iter().copied().fold(f64::NEG_INFINITY, f64::max)
        - lag.iter().copied().fold(f64::INFINITY, f64::min);
    (slowest, spread)
}

/// Well below the 5 s a blocked router or twin waits before it gives a
/// stalled session up, and far above what a loaded machine adds.
const STALL_LIMIT: Duration = Duration::from_millis(2500);

#[tokio::test(flavor = "multi_thread")]
async fn a_guest_that_stops_reading_holds_up_no_other_session_through_the_router() {
    // The router's sockets keep little unsent (a full queue at once).
    let lab = Secured::with(
        "stalled-guest",
        "config/zenoh/router.json5",
        &ACCOUNTS,
        "#so_sndbuf=4096",
        &[],
    );
    let unit = unique_unit("stalled");
    let keys = Keys::new(&unit).expect("unit");
    let _twin = lab.twin(&unit, "twin");
    let operator = lab.open("operator").await;
    wait_alive(&operator, &keys).await;
    // A guest subscribes to every unit, stops reading, and keeps asking
    // for the info, whose replies it never reads either.
    let file = lab.password_file("guest");
    let _guest = stalled_reader(&[
        &lab.endpoint,
        "client",
        "guest",
        &file.to_string_lossy(),
        "--ask",
        &keys.info(),
    ]);
    let (slowest, spread) = watch_the_twin(&operator, &keys, 10.0).await;
    assert!(
        slowest < STALL_LIMIT,
        "the operator's cmd/lock waited {slowest:?} behind a guest who stopped reading"
    );
    assert!(
        spread < STALL_LIMIT.as_secs_f64(),
        "the states stopped for {spread:.2} s behind a guest who stopped reading"
    );
    let _ = operator.close().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_peer_that_stops_reading_never_holds_the_twins_commands() {
    // A twin on a bench (peer mode, no router), its sockets keeping little
    // unsent, and a peer that subscribes to everything and stops reading.
    let unit = unique_unit("stalled-peer");
    let keys = Keys::new(&unit).expect("unit");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _twin = Killed(
        Command::new(env!("CARGO_BIN_EXE_laser"))
            .args(["twin", "--unit", &unit, "--no-multicast-scouting", "-l"])
            .arg(format!("{endpoint}#so_sndbuf=4096"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("laser twin starts"),
    );
    let operator = crate::bus::client(&endpoint).await;
    wait_alive(&operator, &keys).await;
    let _peer = stalled_reader(&[&endpoint, "peer"]);
    let (slowest, spread) = watch_the_twin(&operator, &keys, 10.0).await;
    assert!(
        slowest < STALL_LIMIT,
        "cmd/lock waited {slowest:?} behind a peer who stopped reading"
    );
    assert!(
        spread < STALL_LIMIT.as_secs_f64(),
        "states stopped for {spread:.2} s"
    );
    let _ = operator.close().await;
}

/// The most memory the twin's process has held, kB (Linux).
fn peak_kb(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("proc status");
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmHWM")
}

/// The replies to a get with `payload`, within `timeout` (a dropped
/// query may be told nothing until then).
async fn replies_to(s: &zenoh::Session, key: &str, payload: Vec<u8>, timeout: Duration) -> usize {
    let replies = s
        .get(key)
        .payload(payload)
        .timeout(timeout)
        .await
        .expect("get");
    let mut n = 0;
    while let Ok(r) = replies.recv_async().await {
        if r.result().is_ok() {
            n += 1;
        }
    }
    n
}

#[tokio::test(flavor = "multi_thread")]
async fn a_guests_oversized_queries_never_reach_the_twin() {
    let lab = Secured::start("oversized");
    let unit = unique_unit("oversized");
    let keys = Keys::new(&unit).expect("unit");
    let twin = lab.twin(&unit, "twin");
    let guest = lab.open("guest").await;
    wait_alive(&guest, &keys).await;
    // What a guest may ask is answered with an empty query.
    assert_eq!(
        replies_to(&guest, &keys.info(), Vec::new(), TIMEOUT).await,
        1
    );
    let before = peak_kb(twin.0.id());
    // Twenty queries of 2 MB at once on the keys a guest may ask, and one
    // of 64 kB: a query for what the twin publishes carries nothing.
    let big = vec![b'x'; 2 << 20];
    let mut asked = Vec::new();
    for key in std::iter::repeat_n(keys.info(), 10).chain(std::iter::repeat_n(keys.lock(), 10)) {
        let (g, big) = (guest.clone(), big.clone());
        asked.push(tokio::spawn(async move {
            replies_to(&g, &key, big, Duration::from_secs(5)).await
        }));
    }
    let medium = replies_to(&guest, &keys.info(), vec![b'x'; 64 << 10], TIMEOUT).await;
    let mut answered = 0;
    for a in asked {
        answered += a.await.expect("join");
    }
    assert_eq!(
        (answered, medium),
        (0, 0),
        "oversized queries were answered"
    );
    let grown = peak_kb(twin.0.id()).saturating_sub(before);
    assert!(
        grown < 16 << 10,
        "the twin's memory grew by {grown} kB for 40 MB of queries"
    );
    // The guest still gets its answers.
    assert_eq!(
        replies_to(&guest, &keys.lock(), Vec::new(), TIMEOUT).await,
        1
    );
    let _ = guest.close().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_guest_gets_the_state_history_at_most_once_a_second() {
    let lab = Secured::start("history");
    let unit = unique_unit("history");
    let keys = Keys::new(&unit).expect("unit");
    let _twin = lab.twin(&unit, "twin");
    let guest = lab.open("guest").await;
    wait_alive(&guest, &keys).await;
    let history = format!("{}/@adv/**", keys.state());
    // The cache holds a few seconds of states: a query brings them all.
    let states = crate::bus::Json::new(&guest, &keys.state()).await;
    states
        .until(|v| v["t_s"].as_f64().is_some_and(|t| t >= 2.0))
        .await;
    drop(states);
    // Twenty history queries at once, as a flood would send them.
    let sent = Instant::now();
    let mut asked = Vec::new();
    for _ in 0..20 {
        let (g, key) = (guest.clone(), history.clone());
        asked.push(tokio::spawn(async move {
            let replies = g
                .get(&key)
                .accept_replies(zenoh::query::ReplyKeyExpr::Any)
                .consolidation(zenoh::query::ConsolidationMode::None)
                .timeout(Duration::from_secs(10))
                .await
                .expect("get");
            let mut n = 0_usize;
            while let Ok(r) = replies.recv_async().await {
                n += usize::from(r.result().is_ok());
            }
            n
        }));
    }
    let spent_s = sent.elapsed().as_secs_f64();
    let mut answered = Vec::new();
    for a in asked {
        answered.push(a.await.expect("join"));
    }
    let full = answered.iter().filter(|n| **n >= 200).count();
    assert!(full >= 1, "no history at all: {answered:?}");
    // Once a second at most, over the time it took to send them.
    let allowed = 1 + spent_s.ceil() as usize;
    assert!(
        full <= allowed,
        "{full} of 20 history queries sent in {spent_s:.2} s were answered: {answered:?}"
    );
    let _ = guest.close().await;
}

/// Samples on `key` for `seconds` of the twin's clock (read from its
/// states), as JSON.
async fn heard(s: &zenoh::Session, keys: &Keys, key: &str, seconds: f64) -> Vec<serde_json::Value> {
    let sub = crate::bus::Json::new(s, key).await;
    let states = crate::bus::Json::new(s, &keys.state()).await;
    let start = states.next().await["t_s"].as_f64().expect("t_s");
    let mut out = Vec::new();
    let deadline = Instant::now() + TIMEOUT * 2;
    loop {
        assert!(Instant::now() < deadline, "the twin's clock stopped");
        tokio::select! {
            v = sub.next() => out.push(v),
            v = states.next() => {
                if v["t_s"].as_f64().is_some_and(|t| t >= start + seconds) {
                    return out;
                }
            }
        }
    }
}

/// What the twin publishes rarely and would be lost with one dropped
/// message (its puts drop rather than wait for a stalled subscriber) is
/// published again: the analyses with the info every 2 s, an
/// excitation's end for some seconds after it.
#[tokio::test(flavor = "multi_thread")]
async fn what_the_twin_publishes_rarely_comes_again_for_whoever_missed_it() {
    let twin = crate::bus::TwinProcess::start("again", &[]);
    let s = crate::bus::connect(&twin).await;
    let keys = twin.keys.clone();
    // No change: the analyses all the same, again and again.
    let analyses = heard(&s, &keys, &keys.analysis_all(), 5.0).await;
    for axis in ["yaw", "pitch"] {
        let n = analyses.iter().filter(|a| a["axis"] == axis).count();
        assert!(n >= 2, "{axis}: {n} analyses in 5 s of the twin's clock");
    }
    // A short excitation: its end is told more than once.
    let excites = crate::bus::Json::new(&s, &keys.excite()).await;
    let request = json!({"axis": "yaw", "band_hz": [2, 20], "amplitude_cm": 0.5, "periods": 1});
    let started = crate::bus::get_one(
        &s,
        &keys.cmd(laser_bus::Command::Excite),
        Some(&request.to_string()),
    )
    .await;
    assert_eq!(started["ok"], true, "{started}");
    let seq = started["excite"]["seq"].clone();
    excites
        .until(|m| m["seq"] == seq && m["active"] == false)
        .await;
    let again = excites
        .until(|m| m["seq"] == seq && m["active"] == false)
        .await;
    assert_eq!(again["ended_by"], "finished", "{again}");
    let _ = s.close().await;
}

/// Every account reads who holds the lock and who changed what, but not
/// the addresses people came from: `twin/lock` and `twin/changes` (put
/// and asked) keep `from` without them; the operators' `cmd/lock` reply
/// keeps the whole record.
#[tokio::test(flavor = "multi_thread")]
async fn a_guest_reads_who_changed_what_but_not_from_which_address() {
    let lab = Secured::start("addresses");
    let unit = unique_unit("addresses");
    let keys = Keys::new(&unit).expect("unit");
    let _twin = lab.twin(&unit, "twin");
    let operator = lab.open("operator").await;
    let guest = lab.open("guest").await;
    wait_alive(&guest, &keys).await;
    let locks = crate::bus::Json::new(&guest, &keys.lock()).await;
    let changes = crate::bus::Json::new(&guest, &keys.changes()).await;
    let ann = json!({"name": "Ann", "id": "SHA256:ann", "from": "ssh 10.0.0.5:51234"});
    let request = json!({"axis": "yaw", "kp": 0.05, "by": ann}).to_string();
    let r = crate::bus::get_one(
        &operator,
        &keys.cmd(laser_bus::Command::Gains),
        Some(&request),
    )
    .await;
    assert_eq!(r["ok"], true, "{r}");
    let hidden = |v: &serde_json::Value| {
        let text = v.to_string();
        !text.contains("10.0.0.5") && !text.contains("51234")
    };
    let put = changes.until(|c| c["command"] == "gains").await;
    assert!(hidden(&put), "{put}");
    assert_eq!(put["by"]["name"], "Ann", "{put}");
    assert!(
        put["by"]["from"]
            .as_str()
            .is_some_and(|f| f.contains("ssh")),
        "what kind of origin stays: {put}"
    );
    let held = locks.until(|l| l["holder"]["name"] == "Ann").await;
    assert!(hidden(&held), "{held}");
    for key in [keys.lock(), keys.changes()] {
        for (_, v) in get_all(&guest, &key, None).await {
            assert!(hidden(&v), "{key}: {v}");
        }
    }
    // The operators' own reply keeps it.
    let shown = crate::bus::get_one(
        &operator,
        &keys.cmd(laser_bus::Command::Lock),
        Some(r#"{"action": "show"}"#),
    )
    .await;
    assert!(
        shown["lock"]["holder"]["from"]
            .as_str()
            .is_some_and(|f| f.contains("10.0.0.5:51234")),
        "{shown}"
    );
    let _ = (operator.close().await, guest.close().await);
}

/// A history query brings the whole cache: however long `--history` and
/// fast the states, the cache holds at most 5000 of them (a few MB).
#[tokio::test(flavor = "multi_thread")]
async fn what_one_history_query_brings_is_bounded_whatever_the_flags() {
    let mut twin =
        crate::bus::TwinProcess::start("long-history", &["--rate-hz", "1000", "--history", "30"]);
    let s = crate::bus::connect(&twin).await;
    let keys = twin.keys.clone();
    // Past 5000 states of the twin's clock.
    let states = crate::bus::Json::new(&s, &keys.state()).await;
    states
        .until(|v| v["t_s"].as_f64().is_some_and(|t| t >= 6.0))
        .await;
    drop(states);
    let replies = s
        .get(format!("{}/@adv/**", keys.state()))
        .accept_replies(zenoh::query::ReplyKeyExpr::Any)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(Duration::from_secs(10))
        .await
        .expect("get");
    let mut n = 0_usize;
    while let Ok(r) = replies.recv_async().await {
        n += usize::from(r.result().is_ok());
    }
    assert!(
        (4000..=5000).contains(&n),
        "{n} states in one history reply"
    );
    let _ = s.close().await;
    let _ = twin.child().kill();
}
