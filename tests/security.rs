//! The secured bus: `laser router` with the shipped configuration
//! (config/zenoh/router.json5: user/password and the access policy) and a
//! dictionary of the test's own (the shipped one is an example whose
//! passwords the router refuses), a twin logged in as `twin`, and clients
//! of the `operator` and `guest` accounts (Rust here, Python's
//! eclipse-zenoh in tests/python).

use std::process::{Command, Stdio};
use std::time::Duration;

use laser_bus::Keys;
use serde_json::{Value, json};

use crate::bus::{Json, TIMEOUT, free_port, get_all, get_one, unique_unit, wait_alive, wait_token};
use crate::support::{Killed, repo_root, scratch};

/// A `laser router` on the shipped secured configuration, on its own
/// port, with the test's dictionary of the shipped accounts.
pub struct Router {
    _process: Killed,
    pub endpoint: String,
}

impl Router {
    pub fn start() -> Self {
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
