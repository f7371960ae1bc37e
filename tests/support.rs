//! Helpers shared by the integration tests.

use std::path::PathBuf;
use std::process::{Command, Output};

/// Runs the `laser` binary built for this test run.
pub(crate) fn laser(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_laser"))
        .args(args)
        .output()
        .expect("the laser binary runs")
}

/// The standard output of a successful run, parsed as JSON.
pub(crate) fn laser_json(args: &[&str]) -> serde_json::Value {
    let out = laser(args);
    assert!(
        out.status.success(),
        "laser {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("valid JSON")
}

/// A scratch directory for one test, emptied first.
pub(crate) fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// The Python of the test environment (tests/setup.sh makes .venv), or
/// `LASER_TEST_PYTHON`.
pub(crate) fn python() -> String {
    if let Ok(p) = std::env::var("LASER_TEST_PYTHON") {
        return p;
    }
    let venv = repo_root().join(".venv/bin/python");
    assert!(
        venv.exists(),
        "no Python for the interoperability tests: run tests/setup.sh (or set LASER_TEST_PYTHON)"
    );
    venv.to_string_lossy().into_owned()
}

/// The repository root (the tests belong to the `laser` package, in
/// `tui/laser/`, which holds the `laser` binary).
pub(crate) fn repo_root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

/// The fields of a STEP object in `laser analyze --json`.
pub(crate) const STEP_KEYS: [&str; 6] = [
    "rise_time_s",
    "settling_time_s",
    "overshoot_pct",
    "peak",
    "peak_time_s",
    "steady_state",
];

/// The fields of a MARGINS object in `laser analyze --json`.
pub(crate) const MARGIN_KEYS: [&str; 4] = [
    "gain_margin_db",
    "phase_crossover_hz",
    "phase_margin_deg",
    "gain_crossover_hz",
];

/// Waits for `child` to exit, at most [`crate::bus::TIMEOUT`].
pub(crate) fn wait_exit(child: &mut std::process::Child, what: &str) -> std::process::ExitStatus {
    let deadline = std::time::Instant::now() + crate::bus::TIMEOUT;
    loop {
        if let Some(s) = child.try_wait().expect("wait") {
            return s;
        }
        assert!(std::time::Instant::now() < deadline, "{what} did not exit");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// Runs `cmd` to its end, its output read as it comes; killed, and the
/// test failed with what it said, if it runs past `timeout` (a client
/// that waits forever must not hold the suite).
pub(crate) fn output_within(
    cmd: &mut std::process::Command,
    what: &str,
    timeout: std::time::Duration,
) -> std::process::Output {
    use std::io::Read;
    use std::process::Stdio;
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{what}: {e}"));
    let read = |mut r: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut v = Vec::new();
            let _ = r.read_to_end(&mut v);
            v
        })
    };
    let out = read(Box::new(child.stdout.take().expect("stdout")));
    let err = read(Box::new(child.stderr.take().expect("stderr")));
    let deadline = std::time::Instant::now() + timeout;
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            let err = err.join().unwrap_or_default();
            panic!(
                "{what} ran past {timeout:?}; it said:\n{}",
                String::from_utf8_lossy(&err)
            );
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    std::process::Output {
        status,
        stdout: out.join().unwrap_or_default(),
        stderr: err.join().unwrap_or_default(),
    }
}

/// A child process killed when dropped (a failing test leaves none behind).
pub(crate) struct Killed(pub std::process::Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Waits until something accepts TCP connections on `addr` (host:port).
pub(crate) fn wait_listening(addr: &str, what: &str) {
    let deadline = std::time::Instant::now() + crate::bus::TIMEOUT;
    while std::net::TcpStream::connect(addr).is_err() {
        assert!(
            std::time::Instant::now() < deadline,
            "{what} never listened on {addr}"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// `laser router -c CONFIG` (a file of config/zenoh/) listening on
/// `endpoint`, once it listens (a `laser` client started before waits
/// for it; a test's own Zenoh session would give up at once).
pub(crate) fn laser_router(config: &str, endpoint: &str) -> Killed {
    let child = Command::new(env!("CARGO_BIN_EXE_laser"))
        .current_dir(repo_root())
        .args(["router", "-c", config, "-l", endpoint])
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::inherit())
        .spawn()
        .expect("laser router starts");
    let router = Killed(child);
    wait_listening(endpoint.trim_start_matches("tcp/"), "laser router");
    router
}
