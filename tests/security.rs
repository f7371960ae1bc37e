//! The secured bus: `laser router` with the shipped configuration
//! (config/zenoh/router.json5: user/password and the access policy) and a
//! dictionary of the test's own (the shipped one is an example whose
//! passwords the router refuses), a twin logged in as `twin`, and clients
//! of the `operator` and `guest` accounts (Rust here, Python's
//! eclipse-zenoh in tests/python).

use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::time::Duration;

use laser_bus::Keys;
use serde_json::{Value, json};

use crate::bus::{Json, TIMEOUT, free_port, get_all, get_one, unique_unit, wait_alive, wait_token};
use crate::support::{Killed, repo_root, scratch};

/// A `laser router` on the shipped secured configuration, on its own
/// port, with the test's dictionary of the shipped accounts.
pub(crate) struct Router {
    _process: Killed,
    pub endpoint: String,
}

impl Router {
    pub(crate) fn start() -> Self {
        let port = free_port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let dir = scratch(&format!("secured-router-{port}"));
        let dictionary = dir.join("credentials.txt");
        let text: String = ["twin", "bridge", "operator", "guest"]
            .iter()
            .map(|u| format!("{u}:{}\n", password(u)))
            .collect();
        std::fs::write(&dictionary, text).expect("credentials");
        private(&dictionary);
        let child = Command::new(env!("CARGO_BIN_EXE_laser"))
            .current_dir(repo_root())
            .args(["router", "-c", "config/zenoh/router.json5", "-l", &endpoint])
            .arg("--cfg")
            .arg(format!(
                "transport/auth/usrpwd/dictionary_file:{}",
                json!(dictionary.to_string_lossy())
            ))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("laser router starts");
        let process = Killed(child);
        crate::support::wait_listening(&format!("127.0.0.1:{port}"), "laser router");
        Self {
            _process: process,
            endpoint,
        }
    }
}

/// Makes a file of passwords readable by its owner only (as the docs
/// ask; `laser` warns otherwise).
fn private(path: &std::path::Path) {
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)).expect("chmod");
}

/// The password of `user` in the test's dictionary.
fn password(user: &str) -> String {
    format!("{user}-secured-{}", std::process::id())
}

/// The shipped client configuration of `role` with the test's password,
/// aimed at `endpoint`.
fn client_config(role: &str, endpoint: &str) -> zenoh::Config {
    let path = repo_root().join(format!("config/zenoh/client-{role}.json5"));
    let mut c = zenoh::Config::from_file(&path).expect("a shipped client configuration");
    c.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]"))
        .expect("endpoint");
    c.insert_json5(
        "transport/auth/usrpwd/password",
        &json!(password(role)).to_string(),
    )
    .expect("password");
    c
}

/// Opens `config`, trying until the router listens.
async fn open(config: zenoh::Config) -> zenoh::Session {
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    loop {
        match zenoh::open(config.clone()).await {
            Ok(s) => return s,
            Err(e) if tokio::time::Instant::now() > deadline => panic!("cannot connect: {e}"),
            Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
        }
    }
}

/// A twin logged in as `twin`, through the router only.
fn secured_twin(router: &Router, unit: &str) -> Killed {
    let dir = scratch(&format!("secure-{unit}"));
    let file = dir.join("twin.password");
    std::fs::write(&file, format!("{}\n", password("twin"))).expect("password file");
    private(&file);
    let child = Command::new(env!("CARGO_BIN_EXE_laser"))
        .args(["twin", "--unit", unit, "--user", "twin", "--password-file"])
        .arg(&file)
        .args(["-e", &router.endpoint, "--no-multicast-scouting"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("laser twin starts");
    Killed(child)
}

#[tokio::test(flavor = "multi_thread")]
async fn the_operator_commands_guests_only_watch_and_strangers_are_refused() {
    let router = Router::start();
    let unit = unique_unit("secure");
    let keys = Keys::new(&unit).expect("unit");
    let _twin = secured_twin(&router, &unit);
    let operator = open(client_config("operator", &router.endpoint)).await;
    let guest = open(client_config("guest", &router.endpoint)).await;
    wait_alive(&guest, &keys).await;
    // A recorder on the guest account, through the router.
    let dir = scratch(&format!("secure-rec-{unit}"));
    let recording = dir.join("secured.mcap");
    let guest_password = dir.join("guest.password");
    std::fs::write(&guest_password, format!("{}\n", password("guest"))).expect("password file");
    private(&guest_password);
    let mut recorder = Killed(
        Command::new(env!("CARGO_BIN_EXE_laser"))
            .current_dir(repo_root())
            .args(["record", "-o"])
            .arg(&recording)
            .args(["--unit", &unit, "-c", "config/zenoh/client-guest.json5"])
            .args(["--user", "guest", "--password-file"])
            .arg(&guest_password)
            .args(["-e", &router.endpoint, "--duration", "120"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("laser record starts"),
    );
    wait_recorder(&guest, &keys).await;

    // The guest receives state; so does the operator.
    let guest_states = Json::new(&guest, &keys.state()).await;
    let operator_states = Json::new(&operator, &keys.state()).await;
    let first = guest_states.next().await;
    assert!(first["seq"].is_u64(), "{first}");

    // The operator's gain change is applied.
    let by = json!({"name": "Olga", "id": "zenoh:operator", "from": "test"});
    let request = json!({"axis": "yaw", "kp": 0.05, "by": by}).to_string();
    let reply = get_one(
        &operator,
        &keys.cmd(laser_bus::Command::Gains),
        Some(&request),
    )
    .await;
    assert_eq!(reply["ok"], true, "{reply}");

    // The guest's gets no reply at all, and the gains do not move.
    let request = json!({"axis": "yaw", "kp": 0.01}).to_string();
    let replies = get_all(&guest, &keys.cmd(laser_bus::Command::Gains), Some(&request)).await;
    assert!(
        replies.is_empty(),
        "a guest's command was answered: {replies:?}"
    );
    let run = json!({"action": "pause"}).to_string();
    assert!(
        get_all(&guest, &keys.cmd(laser_bus::Command::Run), Some(&run))
            .await
            .is_empty()
    );
    // What the guest may ask: the info, the lock and the change log.
    let info = get_one(&guest, &keys.info(), None).await;
    assert_eq!(info["config"]["yaw"]["gains"]["kp"], 0.05, "{info}");
    assert_eq!(info["mode"], "running");
    let changes = get_all(&guest, &keys.changes(), None).await;
    let gains: Vec<&Value> = changes
        .iter()
        .map(|(_, c)| c)
        .filter(|c| c["command"] == "gains")
        .collect();
    assert_eq!(gains.len(), 1, "{changes:?}");
    assert_eq!(gains[0]["what"], "yaw Kp 0.0375 -> 0.05");
    assert_eq!(gains[0]["by"]["name"], "Olga");
    // Who holds the lock now, for everyone to see.
    let lock = get_one(&guest, &keys.lock(), None).await;
    assert_eq!(lock["holder"]["id"], "zenoh:operator", "{lock}");

    // The guest's fake state never reaches a subscriber.
    let fake = json!({"seq": 999_999_999_u64, "fake": true}).to_string();
    for _ in 0..20 {
        guest
            .put(keys.state(), fake.clone())
            .await
            .expect("put is sent");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // The twin's own states go on arriving past the fake ones.
    let mut seen = 0;
    while seen < 200 {
        let v = operator_states.next().await;
        assert!(v.get("fake").is_none(), "a guest's fake state arrived: {v}");
        seen += 1;
    }
    // The guest's publishing on a command key reaches nobody either: its
    // queryable is never asked.
    let asked = std::sync::Arc::new(std::sync::atomic::AtomicU32::new(0));
    let counter = asked.clone();
    let _fake_twin = guest
        .declare_queryable(keys.cmd(laser_bus::Command::Aim))
        .callback(move |_| {
            counter.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        })
        .await
        .expect("declared (and dropped by the router)");
    let aim = json!({"x_cm": 15}).to_string();
    let replies = get_all(&operator, &keys.cmd(laser_bus::Command::Aim), Some(&aim)).await;
    assert_eq!(replies.len(), 1, "only the twin answers: {replies:?}");
    assert_eq!(asked.load(std::sync::atomic::Ordering::Relaxed), 0);

    // No credentials, a wrong password: no session at all.
    let mut anonymous = client_config("guest", &router.endpoint);
    anonymous
        .insert_json5("transport/auth/usrpwd", "{}")
        .expect("no account");
    assert!(
        zenoh::open(anonymous).await.is_err(),
        "opened without an account"
    );
    let mut wrong = client_config("operator", &router.endpoint);
    wrong
        .insert_json5("transport/auth/usrpwd/password", "\"not-the-password\"")
        .expect("password");
    assert!(
        zenoh::open(wrong).await.is_err(),
        "opened with a wrong password"
    );
    // And `laser` says why, without the password.
    let dir = scratch("secure-wrong");
    let file = dir.join("pw");
    std::fs::write(&file, "not-the-password\n").expect("file");
    let out = Command::new(env!("CARGO_BIN_EXE_laser"))
        .args([
            "excite",
            "--unit",
            &unit,
            "--stop",
            "--user",
            "operator",
            "--password-file",
        ])
        .arg(&file)
        .args(["-e", &router.endpoint, "--no-multicast-scouting"])
        .output()
        .expect("laser runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("cannot open the Zenoh session"), "{err}");
    assert!(!err.contains("not-the-password"), "{err}");

    // The recording holds the change log: `laser info` lists it.
    let pid = recorder.0.id().to_string();
    Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .expect("kill");
    let status = crate::support::wait_exit(&mut recorder.0, "laser record");
    assert!(status.success(), "laser record: {status:?}");
    let info = crate::support::laser(&["info", &recording.to_string_lossy()]);
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(
        text.contains("Olga (zenoh:operator) [test]  gains: yaw Kp 0.0375 -> 0.05"),
        "{text}{}",
        String::from_utf8_lossy(&info.stderr)
    );
    let json = crate::support::laser_json(&["info", "--json", &recording.to_string_lossy()]);
    let logged: Vec<&Value> = json["changes"]
        .as_array()
        .expect("changes")
        .iter()
        .filter(|c| c["command"] == "gains")
        .collect();
    assert_eq!(logged.len(), 1, "{json}");
    // A guest's dashboard that joins late gets the last seconds of state
    // at once: the twin's cache, through the router's policy. (The
    // subscribers nobody reads any more go first: a full queue holds its
    // session, and the router's blocking messages with it.)
    drop(guest_states);
    drop(operator_states);
    let late = open(client_config("guest", &router.endpoint)).await;
    let clock = Json::new(&late, &keys.state()).await;
    let joined_at = clock
        .until(|v| v["t_s"].as_f64().is_some_and(|t| t >= 3.0))
        .await["t_s"]
        .as_f64()
        .expect("t_s");
    drop(clock);
    let (_bus, _events, _app, first) = crate::tui_bus::join(&late, &keys).await;
    assert!(
        first <= joined_at - 2.0,
        "the guest's plot starts at t={first:.2} s, joined at t={joined_at:.2} s: no history"
    );
    // (Closing may time out on a loaded machine; the processes go anyway.)
    let _ = late.close().await;
    let _ = operator.close().await;
    let _ = guest.close().await;
}

/// Waits until a recorder of `keys`'s unit holds its liveliness token.
async fn wait_recorder(s: &zenoh::Session, keys: &Keys) {
    let key = format!("{}/alive/recorder/*", keys.prefix());
    wait_token(s, &key, "a recorder").await;
}

/// Every change the twin keeps (one reply each: no consolidation).
async fn all_changes(s: &zenoh::Session, keys: &Keys) -> Vec<Value> {
    let replies = s
        .get(keys.changes())
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(TIMEOUT)
        .await
        .expect("get");
    let mut out = Vec::new();
    while let Ok(r) = replies.recv_async().await {
        let sample = r.result().expect("a reply, not an error");
        let text = sample.payload().try_to_string().expect("UTF-8");
        out.push(serde_json::from_str(&text).expect("a change"));
    }
    out
}

/// A `laser router` on the shipped configuration with a credentials file
/// of the test's own: its own passwords for `twin` and `guest`, and an
/// account for each of `people`, each with its own command keys
/// (`--person`).
struct People {
    router: Router,
    dir: std::path::PathBuf,
}

/// The password of `user` in a [`People`] router's credentials.
fn people_password(user: &str) -> String {
    format!("{user}-pw-{}", std::process::id())
}

impl People {
    fn start(people: &[&str]) -> Self {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let dir = scratch(&format!("people-{}", free_port()));
        let credentials = dir.join("credentials.txt");
        let lines: String = ["twin", "guest"]
            .iter()
            .chain(people)
            .map(|u| format!("{u}:{}\n", people_password(u)))
            .collect();
        std::fs::write(&credentials, lines).expect("credentials");
        let mut router = Command::new(env!("CARGO_BIN_EXE_laser"));
        router
            .current_dir(repo_root())
            .args(["router", "-c", "config/zenoh/router.json5", "-l", &endpoint])
            .arg("--cfg")
            .arg(format!(
                "transport/auth/usrpwd/dictionary_file:{}",
                json!(credentials.to_string_lossy())
            ));
        for p in people {
            router.args(["--person", p]);
        }
        let child = router
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("laser router starts");
        let process = Killed(child);
        crate::support::wait_listening(endpoint.trim_start_matches("tcp/"), "laser router");
        Self {
            router: Router {
                _process: process,
                endpoint,
            },
            dir,
        }
    }

    /// A client session of `user`'s account.
    fn config(&self, user: &str) -> zenoh::Config {
        let mut c = client_config("guest", &self.router.endpoint);
        c.insert_json5(
            "transport/auth/usrpwd",
            &json!({"user": user, "password": people_password(user)}).to_string(),
        )
        .expect("account");
        c
    }

    /// A file holding `user`'s password, for `--password-file`.
    fn password_file(&self, user: &str) -> std::path::PathBuf {
        let file = self.dir.join(format!("{user}.password"));
        std::fs::write(&file, format!("{}\n", people_password(user))).expect("password file");
        file
    }

    /// A twin of `unit` logged in as `twin`.
    fn twin(&self, unit: &str) -> Killed {
        let child = Command::new(env!("CARGO_BIN_EXE_laser"))
            .args(["twin", "--unit", unit, "--user", "twin", "--password-file"])
            .arg(self.password_file("twin"))
            .args(["-e", &self.router.endpoint, "--no-multicast-scouting"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("laser twin starts");
        Killed(child)
    }

    /// `laser excite ARGS` as `user`'s account: whether it was accepted,
    /// and what it said.
    fn excite(&self, user: &str, unit: &str, args: &[&str]) -> (bool, String) {
        let out = crate::support::output_within(
            Command::new(env!("CARGO_BIN_EXE_laser"))
                .args(["excite", "--unit", unit, "--user", user, "--password-file"])
                .arg(self.password_file(user))
                .args(["-e", &self.router.endpoint, "--no-multicast-scouting"])
                .args(args),
            "laser excite",
            TIMEOUT,
        );
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn an_operator_cannot_act_as_another_through_her_key_and_a_claim_is_marked_claimed() {
    let people = People::start(&["ann", "mallory"]);
    let unit = unique_unit("people");
    let keys = Keys::new(&unit).expect("unit");
    let _twin = people.twin(&unit);
    let ann = open(people.config("ann")).await;
    let mallory = open(people.config("mallory")).await;
    let guest = open(people.config("guest")).await;
    wait_alive(&guest, &keys).await;
    let own = |user: &str, command| format!("{}/by/{user}", keys.cmd(command));
    use laser_bus::Command::{Gains, Lock};

    // Ann takes the lock on her own key: the twin names her account.
    let taken = get_one(&ann, &own("ann", Lock), Some(r#"{"action": "take"}"#)).await;
    assert_eq!(taken["ok"], true, "{taken}");
    let holder = get_one(&guest, &keys.lock(), None).await["holder"].clone();
    assert_eq!(holder["id"], "zenoh:ann", "{holder}");
    assert!(holder.get("claimed").is_none(), "{holder}");

    // Mallory on Ann's key: the router drops it, the twin never hears.
    for (command, request) in [
        (Gains, r#"{"axis": "yaw", "kp": 0.03}"#),
        (Lock, r#"{"action": "release"}"#),
    ] {
        let replies = get_all(&mallory, &own("ann", command), Some(request)).await;
        assert!(
            replies.is_empty(),
            "Mallory acted on Ann's key: {replies:?}"
        );
    }
    // Ann's id, as every guest reads it, in Mallory's `by`: someone else.
    for (command, request) in [
        (Gains, json!({"axis": "yaw", "kp": 0.03})),
        (Lock, json!({"action": "release"})),
        (Lock, json!({"action": "take"})),
    ] {
        let mut forged = request.clone();
        forged["by"] = holder.clone();
        let r = get_one(&mallory, &keys.cmd(command), Some(&forged.to_string())).await;
        assert_eq!(r["kind"], "locked", "Mallory as Ann: {r}");
        // And on her own key, Mallory is Mallory.
        let r = get_one(
            &mallory,
            &own("mallory", command),
            Some(&request.to_string()),
        )
        .await;
        assert_eq!(r["kind"], "locked", "{r}");
    }
    let (ok, said) = people.excite("mallory", &unit, &["--axis", "yaw"]);
    assert!(!ok && said.contains("locked by ann"), "{said}");

    // Ann's own tools send on her key: `laser excite` logged in as her.
    let (ok, said) = people.excite("ann", &unit, &["--axis", "yaw"]);
    assert!(ok, "{said}");
    let (ok, said) = people.excite("ann", &unit, &["--stop"]);
    assert!(ok, "{said}");
    let r = get_one(
        &ann,
        &own("ann", Gains),
        Some(r#"{"axis": "yaw", "kp": 0.04}"#),
    )
    .await;
    assert_eq!(r["ok"], true, "{r}");
    let r = get_one(&ann, &own("ann", Lock), Some(r#"{"action": "release"}"#)).await;
    assert_eq!(r["lock"]["holder"], Value::Null, "{r}");

    // Free: Mallory writes as Ann "from ssh" on the plain key. It goes
    // through, as a claim.
    let claim = json!({"name": "Ann", "id": "SHA256:annsfingerprint", "from": "ssh 10.0.0.5:5000"});
    let forged = json!({"axis": "pitch", "kp": 0.03, "by": claim}).to_string();
    let r = get_one(&mallory, &keys.cmd(Gains), Some(&forged)).await;
    assert_eq!(r["ok"], true, "{r}");
    let lock = get_one(&guest, &keys.lock(), None).await;
    assert_eq!(lock["holder"]["claimed"], true, "{lock}");
    let changes = all_changes(&guest, &keys).await;
    let by = |what: &str| -> Vec<&Value> {
        changes
            .iter()
            .filter(|c| c["what"].as_str().is_some_and(|w| w.starts_with(what)))
            .map(|c| &c["by"])
            .collect()
    };
    let forged = by("pitch Kp");
    assert_eq!(forged.len(), 1, "{changes:?}");
    assert_eq!(forged[0]["claimed"], true, "{forged:?}");
    assert_eq!(forged[0]["id"], "SHA256:annsfingerprint");
    assert!(
        !forged[0]["from"]
            .as_str()
            .unwrap_or_default()
            .starts_with("ssh"),
        "a change from the bus looks like an SSH session's: {forged:?}"
    );
    // Ann's, from her key and her `laser excite`: hers, not claimed.
    let hers: Vec<&Value> = changes
        .iter()
        .filter(|c| c["command"] == "excite" || c["what"] == "yaw Kp 0.0375 -> 0.04")
        .map(|c| &c["by"])
        .collect();
    assert_eq!(hers.len(), 3, "{changes:?}");
    for b in hers {
        assert_eq!(
            (&b["id"], b.get("claimed")),
            (&json!("zenoh:ann"), None),
            "{b}"
        );
    }
    let _ = (
        ann.close().await,
        mallory.close().await,
        guest.close().await,
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn only_the_twins_own_process_may_say_a_change_came_over_ssh() {
    let port = free_port();
    // The embedded twin's session, as `laser serve` shares it with its
    // SSH sessions, and another process on the same bus.
    let own = crate::bus::hub(port).await;
    let keys = Keys::new(&unique_unit("inproc")).expect("unit");
    let config =
        twin::Config::from_toml(twin::params::PAPER_TOML, "paper").expect("the paper's model");
    let twin = twin_node::start(own.clone(), &keys, config, 200.0, laser_bus::Mode::Running)
        .expect("twin");
    let other = crate::bus::client(&format!("tcp/127.0.0.1:{port}")).await;
    wait_alive(&other, &keys).await;
    let ann = json!({"name": "Ann", "id": "SHA256:ann", "from": "ssh 127.0.0.1:5000"});
    let with = |request: Value| {
        let mut r = request;
        r["by"] = ann.clone();
        r.to_string()
    };
    use laser_bus::Command::{Aim, Gains, Lock};
    // Ann's SSH session takes the lock: as she is.
    let taken = get_one(
        &own,
        &keys.cmd(Lock),
        Some(&with(json!({"action": "take"}))),
    )
    .await;
    assert_eq!(taken["lock"]["holder"], ann, "{taken}");
    // Another process with her fingerprint and her address: someone else.
    let r = get_one(
        &other,
        &keys.cmd(Gains),
        Some(&with(json!({"axis": "yaw", "kp": 0.03}))),
    )
    .await;
    assert_eq!(r["kind"], "locked", "{r}");
    let r = get_one(&own, &keys.cmd(Aim), Some(&with(json!({"x_cm": 12.0})))).await;
    assert_eq!(r["ok"], true, "{r}");
    let r = get_one(
        &own,
        &keys.cmd(Lock),
        Some(&with(json!({"action": "release"}))),
    )
    .await;
    assert_eq!(r["ok"], true, "{r}");
    // Free: the other's claim goes through, and is logged as one.
    let r = get_one(&other, &keys.cmd(Aim), Some(&with(json!({"x_cm": 13.0})))).await;
    assert_eq!(r["ok"], true, "{r}");
    let changes: Vec<Value> = all_changes(&other, &keys)
        .await
        .into_iter()
        .filter(|c| c["command"] == "aim")
        .collect();
    assert_eq!(changes.len(), 2, "{changes:?}");
    // (What every account reads of `from` has no address.)
    let (own, claimed) = (&changes[0]["by"], &changes[1]["by"]);
    assert_eq!(
        (&own["id"], own.get("claimed")),
        (&ann["id"], None),
        "Ann's session: {changes:?}"
    );
    assert!(
        own["from"].as_str().is_some_and(|f| f.starts_with("ssh")),
        "{changes:?}"
    );
    assert_eq!(
        (&claimed["id"], &claimed["claimed"]),
        (&ann["id"], &json!(true)),
        "{changes:?}"
    );
    assert!(
        claimed["from"]
            .as_str()
            .is_some_and(|f| f.starts_with("claims ssh")),
        "{changes:?}"
    );
    tokio::task::spawn_blocking(move || twin.stop())
        .await
        .expect("join")
        .expect("stopped");
    let _ = other.close().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_flood_of_one_operators_requests_keeps_neither_the_holder_nor_a_pause_out() {
    let twin = crate::bus::TwinProcess::start("flood", &[]);
    let flooder = crate::bus::connect(&twin).await;
    let holder = crate::bus::connect(&twin).await;
    let keys = twin.keys.clone();
    let ann = json!({"name": "Ann", "id": "python:ann", "from": "python"});
    let as_ann = |request: Value| {
        let mut r = request;
        r["by"] = ann.clone();
        r.to_string()
    };
    use laser_bus::Command::{Gains, Lock, Run, Tune};
    let taken = get_one(
        &holder,
        &keys.cmd(Lock),
        Some(&as_ann(json!({"action": "take"}))),
    )
    .await;
    assert_eq!(taken["ok"], true, "{taken}");
    // Mallory keeps far more tuning requests in flight than the twin
    // queues (tuning is never locked), sending each again as it returns.
    let flooding = Arc::new(AtomicBool::new(true));
    let busy = Arc::new(AtomicU32::new(0));
    let tune = keys.cmd(Tune);
    let request =
        json!({"axis": "yaw", "by": {"name": "Mallory", "id": "python:mallory"}}).to_string();
    let mut tasks = crate::bus::Tasks::default();
    for _ in 0..600 {
        let (s, key, request, flooding, busy) = (
            flooder.clone(),
            tune.clone(),
            request.clone(),
            flooding.clone(),
            busy.clone(),
        );
        tasks.0.push(tokio::spawn(async move {
            while flooding.load(Ordering::Relaxed) {
                let Ok(replies) = s.get(&key).payload(request.clone()).timeout(TIMEOUT).await
                else {
                    continue;
                };
                while let Ok(r) = replies.recv_async().await {
                    let text = r
                        .result()
                        .ok()
                        .and_then(|s| s.payload().try_to_string().ok().map(|t| t.into_owned()));
                    if text.is_some_and(|t| t.contains(r#""kind":"busy""#)) {
                        busy.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }));
    }
    // The twin's queue is full: the flood is being refused.
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    while busy.load(Ordering::Relaxed) == 0 {
        assert!(
            tokio::time::Instant::now() < deadline,
            "the flood never filled the queue"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // The holder's change, anyone's pause, the lock: each taken.
    let r = get_one(
        &holder,
        &keys.cmd(Gains),
        Some(&as_ann(json!({"axis": "yaw", "kp": 0.04}))),
    )
    .await;
    assert_eq!(r["ok"], true, "the holder during the flood: {r}");
    let pause = json!({"action": "pause", "by": {"name": "Bob", "id": "python:bob"}}).to_string();
    let r = get_one(&holder, &keys.cmd(Run), Some(&pause)).await;
    assert_eq!(r["ok"], true, "a pause during the flood: {r}");
    let r = get_one(
        &holder,
        &keys.cmd(Lock),
        Some(&as_ann(json!({"action": "release"}))),
    )
    .await;
    assert_eq!(r["ok"], true, "the lock during the flood: {r}");
    flooding.store(false, Ordering::Relaxed);
    let still_busy = busy.load(Ordering::Relaxed);
    assert!(still_busy > 0);
    drop(tasks);
    drop(twin);
}
