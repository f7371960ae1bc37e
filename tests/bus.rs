//! Helpers for tests on the bus: a `laser twin` process on its own
//! loopback port and unit, and Zenoh sessions that talk only to it.

use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use laser_bus::Keys;
use serde_json::Value;
use zenoh::sample::SampleKind;

/// Longest wait for anything on the bus.
pub(crate) const TIMEOUT: Duration = Duration::from_secs(20);

/// A free loopback port (the listener is closed again at once).
pub(crate) fn free_port() -> u16 {
    let l = TcpListener::bind("127.0.0.1:0").expect("bind a loopback port");
    l.local_addr().expect("local address").port()
}

/// A unit name no other test uses.
pub(crate) fn unique_unit(name: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "t{}-{}-{name}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// A `laser twin` process, killed when dropped.
pub(crate) struct TwinProcess {
    child: Child,
    pub endpoint: String,
    pub keys: Keys,
}

impl TwinProcess {
    /// Starts `laser twin` listening on its own port, with `extra` flags.
    pub(crate) fn start(name: &str, extra: &[&str]) -> Self {
        let unit = unique_unit(name);
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let child = Command::new(env!("CARGO_BIN_EXE_laser"))
            .args([
                "twin",
                "--unit",
                &unit,
                "-l",
                &endpoint,
                "--no-multicast-scouting",
            ])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("laser twin starts");
        Self {
            child,
            endpoint,
            keys: Keys::new(&unit).expect("valid unit"),
        }
    }

    /// The process, to signal or wait for.
    pub(crate) fn child(&mut self) -> &mut Child {
        &mut self.child
    }
}

impl Drop for TwinProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Tasks aborted when dropped: a test that fails leaves none running.
#[derive(Default)]
pub(crate) struct Tasks(pub Vec<tokio::task::JoinHandle<()>>);

impl Drop for Tasks {
    fn drop(&mut self) {
        for t in &self.0 {
            t.abort();
        }
    }
}

/// A client session connected to `endpoint` only.
pub(crate) async fn client(endpoint: &str) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"client\"".to_owned()),
        ("connect/endpoints", format!("[\"{endpoint}\"]")),
        ("scouting/multicast/enabled", "false".to_owned()),
    ] {
        c.insert_json5(k, &v).expect("valid setting");
    }
    // The twin may still be starting: try until it listens.
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    loop {
        match zenoh::open(c.clone()).await {
            Ok(s) => return s,
            Err(e) if tokio::time::Instant::now() > deadline => panic!("cannot connect: {e}"),
            Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
        }
    }
}

/// Waits until the twin's liveliness token is seen.
pub(crate) async fn wait_alive(s: &zenoh::Session, keys: &Keys) {
    wait_token(s, &keys.alive_twin(), "the twin").await;
}

/// Waits until a liveliness token on `key` (a key expression) is seen.
pub(crate) async fn wait_token(s: &zenoh::Session, key: &str, what: &str) {
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    while tokio::time::Instant::now() < deadline {
        let replies = s
            .liveliness()
            .get(key)
            .timeout(Duration::from_secs(1))
            .await
            .expect("liveliness get");
        while let Ok(r) = replies.recv_async().await {
            if r.result().is_ok() {
                return;
            }
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("{what} did not come alive on {key}");
}

/// A connected session with the twin alive.
pub(crate) async fn connect(twin: &TwinProcess) -> zenoh::Session {
    let s = client(&twin.endpoint).await;
    wait_alive(&s, &twin.keys).await;
    s
}

/// The JSON replies to a get on `key` with `payload`.
pub(crate) async fn get_all(
    s: &zenoh::Session,
    key: &str,
    payload: Option<&str>,
) -> Vec<(String, Value)> {
    let mut get = s.get(key).timeout(Duration::from_secs(10));
    if let Some(p) = payload {
        get = get.payload(p.to_owned());
    }
    let replies = get.await.expect("get");
    let mut out = Vec::new();
    while let Ok(r) = replies.recv_async().await {
        let sample = r.result().expect("a reply, not an error");
        let text = sample
            .payload()
            .try_to_string()
            .expect("UTF-8")
            .into_owned();
        let v = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{key}: {e}: {text}"));
        out.push((sample.key_expr().to_string(), v));
    }
    out
}

/// The one JSON reply to a get.
pub(crate) async fn get_one(s: &zenoh::Session, key: &str, payload: Option<&str>) -> Value {
    let mut all = get_all(s, key, payload).await;
    assert_eq!(all.len(), 1, "one reply on {key}: {all:?}");
    all.remove(0).1
}

/// A subscriber's samples as JSON, with a timeout on each.
pub(crate) struct Json(
    pub zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
);

impl Json {
    pub(crate) async fn new(s: &zenoh::Session, key: &str) -> Self {
        Self(
            s.declare_subscriber(key.to_owned())
                .await
                .expect("subscriber"),
        )
    }

    /// The next sample's payload.
    pub(crate) async fn next(&self) -> Value {
        let sample = tokio::time::timeout(TIMEOUT, self.0.recv_async())
            .await
            .expect("a sample in time")
            .expect("subscriber open");
        assert_eq!(sample.kind(), SampleKind::Put);
        let text = sample.payload().try_to_string().expect("UTF-8");
        serde_json::from_str(&text).expect("JSON payload")
    }

    /// Samples until one satisfies `f`, which it returns (within
    /// [`TIMEOUT`] in all).
    pub(crate) async fn until(&self, mut f: impl FnMut(&Value) -> bool) -> Value {
        let deadline = tokio::time::Instant::now() + TIMEOUT;
        let mut last = Value::Null;
        while tokio::time::Instant::now() < deadline {
            let v = self.next().await;
            if f(&v) {
                return v;
            }
            last = v;
        }
        panic!("no sample satisfied the condition in time; the last was {last}");
    }
}

/// Reads a subscriber in the background (so that its queue never fills
/// and holds up the session) until the returned sender fires.
pub(crate) fn collect(
    sub: Json,
) -> (
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<Vec<Value>>,
) {
    let (done, stop) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(async move {
        let mut seen = Vec::new();
        tokio::pin!(stop);
        loop {
            tokio::select! {
                v = sub.next() => seen.push(v),
                _ = &mut stop => return seen,
            }
        }
    });
    (done, task)
}

/// A peer session listening on its own port, that the processes connect
/// to.
pub(crate) async fn hub(port: u16) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_owned()),
        ("listen/endpoints", format!("[\"tcp/127.0.0.1:{port}\"]")),
        ("scouting/multicast/enabled", "false".to_owned()),
    ] {
        c.insert_json5(k, &v).expect("setting");
    }
    zenoh::open(c).await.expect("session")
}

/// `laser record --demo` (a twin of its own, stepped) into `file`, as unit
/// `unit`, listening on `port` so that others can join.
pub(crate) fn demo_recorder(file: &std::path::Path, unit: &str, port: u16) -> Child {
    demo_recorder_with(file, unit, &["-l", &format!("tcp/127.0.0.1:{port}")])
}

/// The same, joining a peer that listens on `port`.
pub(crate) fn demo_recorder_joining(file: &std::path::Path, unit: &str, port: u16) -> Child {
    demo_recorder_with(
        file,
        unit,
        &[
            "-e",
            &format!("tcp/127.0.0.1:{port}"),
            "-l",
            "tcp/127.0.0.1:0",
        ],
    )
}

fn demo_recorder_with(file: &std::path::Path, unit: &str, endpoints: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_laser"))
        .args([
            "record",
            "--demo",
            "-o",
            &file.to_string_lossy(),
            "--unit",
            unit,
        ])
        .args(endpoints)
        .arg("--no-multicast-scouting")
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("laser record --demo")
}

/// A `laser bridge` process on a hub's bus, killed when dropped.
pub(crate) struct BridgeProcess(Child);

impl Drop for BridgeProcess {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `laser bridge ARGS` for `unit`, connected to the hub on `port`.
pub(crate) fn laser_bridge(port: u16, unit: &str, args: &[&str]) -> BridgeProcess {
    BridgeProcess(
        Command::new(env!("CARGO_BIN_EXE_laser"))
            .arg("bridge")
            .args(["--unit", unit, "-e", &format!("tcp/127.0.0.1:{port}")])
            .args(["--no-multicast-scouting", "-l", "tcp/127.0.0.1:0"])
            .args(args)
            .stdin(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("laser bridge"),
    )
}
