//! `laser router` and its accounts: it refuses the shipped examples'
//! passwords, says when others may read a password, and writes an
//! account per unit whose twin then serves its own unit only.

use std::io::BufRead as _;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use laser_bus::Keys;
use serde_json::json;

use crate::bus::{TIMEOUT, free_port, get_all, unique_unit, wait_alive};
use crate::secure_bus::{Secured, set_mode};
use crate::support::{Killed, output_within, repo_root, scratch, wait_listening};

/// `laser router` on the shipped secured configuration with the
/// dictionary `dictionary`, for `--duration 1`: how it ended and what it
/// said.
fn router_with(dictionary: &std::path::Path, extra: &[&str]) -> (bool, String) {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let out = output_within(
        Command::new(env!("CARGO_BIN_EXE_laser"))
            .current_dir(repo_root())
            .args(["router", "-c", "config/zenoh/router.json5", "-l", &endpoint])
            .args(["--duration", "1", "--cfg"])
            .arg(format!(
                "transport/auth/usrpwd/dictionary_file:{}",
                json!(dictionary.to_string_lossy())
            ))
            .args(extra),
        "laser router",
        TIMEOUT,
    );
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_router_refuses_the_example_passwords_unless_told_and_says_who_may_read_them() {
    let dir = scratch("router-examples");
    // The shipped example, as a careless lab would start it.
    let examples = dir.join("credentials.txt");
    std::fs::copy(
        repo_root().join("config/zenoh/credentials.example.txt"),
        &examples,
    )
    .expect("the shipped example");
    set_mode(&examples, 0o600);
    let (ok, said) = router_with(&examples, &[]);
    assert!(!ok, "started with the example passwords: {said}");
    assert!(
        said.contains("CHANGE-ME") && said.contains("--allow-default-passwords"),
        "{said}"
    );
    assert!(
        said.contains("twin") && said.contains("operator") && said.contains("guest"),
        "{said}"
    );
    // On a bench nobody else reaches, told so: it starts, and says why
    // it should not.
    let (ok, said) = router_with(&examples, &["--allow-default-passwords"]);
    assert!(ok, "{said}");
    assert!(
        said.contains("warning") && said.contains("CHANGE-ME"),
        "{said}"
    );
    // A password that is its user's name is as guessable.
    let named = dir.join("named.txt");
    std::fs::write(&named, "ops:ops\nann:a-long-one-of-her-own\n").expect("dictionary");
    set_mode(&named, 0o600);
    let (ok, said) = router_with(&named, &[]);
    assert!(!ok && said.contains("ops"), "{said}");
    assert!(
        !said.contains("a-long-one-of-her-own"),
        "a password in the log: {said}"
    );
    // Good passwords in a file others may read: it starts and says so.
    let open = dir.join("open.txt");
    std::fs::write(&open, "ops:a-long-one-of-its-own\n").expect("dictionary");
    set_mode(&open, 0o644);
    let (ok, said) = router_with(&open, &[]);
    assert!(ok, "{said}");
    assert!(
        said.contains("can be read by other users") && said.contains("chmod 600"),
        "{said}"
    );
    set_mode(&open, 0o600);
    let (ok, said) = router_with(&open, &[]);
    assert!(ok && !said.contains("can be read"), "{said}");
    // No dictionary where the configuration says: what to do.
    let (ok, said) = router_with(&dir.join("missing.txt"), &[]);
    assert!(!ok && said.contains("credentials.example.txt"), "{said}");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_client_says_when_its_password_file_is_readable_by_others() {
    let lab = Secured::start("password-mode");
    let unit = unique_unit("pwmode");
    let run = |file: &std::path::Path| {
        let out = output_within(
            Command::new(env!("CARGO_BIN_EXE_laser"))
                .args(["excite", "--unit", &unit, "--stop", "--user", "guest"])
                .arg("--password-file")
                .arg(file)
                .args(["-e", &lab.endpoint, "--no-multicast-scouting"]),
            "laser excite",
            TIMEOUT,
        );
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let file = lab.password_file("guest");
    assert!(!run(&file).contains("can be read by other users"));
    set_mode(&file, 0o640);
    let said = run(&file);
    assert!(
        said.contains("can be read by other users") && said.contains("chmod 600"),
        "{said}"
    );
    assert!(!said.contains(lab.password("guest")), "{said}");
}

/// `laser twin --unit UNIT --rate-hz RATE` logged in as `user` with the
/// password file `file`, once it says it runs.
fn twin_as(unit: &str, rate: &str, user: &str, file: &std::path::Path, endpoint: &str) -> Killed {
    let mut child = Command::new(env!("CARGO_BIN_EXE_laser"))
        .args(["twin", "--unit", unit, "--rate-hz", rate, "--user", user])
        .arg("--password-file")
        .arg(file)
        .args(["-e", endpoint, "--no-multicast-scouting"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("laser twin starts");
    let stderr = child.stderr.take().expect("stderr");
    let twin = Killed(child);
    let mut lines = std::io::BufReader::new(stderr).lines();
    loop {
        let line = lines
            .next()
            .unwrap_or_else(|| panic!("laser twin --unit {unit} as {user} ended"))
            .expect("stderr");
        if line.contains(&format!("unit {unit} on")) {
            break;
        }
    }
    // The rest of what it says, to the test's stderr.
    std::thread::spawn(move || {
        for line in lines.map_while(Result::ok) {
            eprintln!("{line}");
        }
    });
    twin
}

#[tokio::test(flavor = "multi_thread")]
async fn the_accounts_of_a_unit_serve_that_unit_and_no_other() {
    let dir = scratch("router-accounts");
    let (u1, u2) = (unique_unit("acc1"), unique_unit("acc2"));
    let out = output_within(
        Command::new(env!("CARGO_BIN_EXE_laser"))
            .args(["router", "--accounts", &format!("{u1},{u2}"), "-o"])
            .arg(&dir),
        "laser router --accounts",
        TIMEOUT,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in ["credentials.txt", &format!("twin-{u1}.password")] {
        let mode = std::os::unix::fs::PermissionsExt::mode(
            &std::fs::metadata(dir.join(f)).expect(f).permissions(),
        );
        assert_eq!(mode & 0o077, 0, "{f} can be read by others: {mode:o}");
    }
    // Printed rather than written: the same accounts, other passwords.
    let printed = output_within(
        Command::new(env!("CARGO_BIN_EXE_laser")).args(["router", "--accounts", &u1]),
        "laser router --accounts",
        TIMEOUT,
    );
    let text = String::from_utf8_lossy(&printed.stdout);
    assert!(text.contains(&format!("// twin-{u1}:")), "{text}");

    // The generated router, from anywhere (its dictionary's path is
    // absolute).
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = Killed(
        Command::new(env!("CARGO_BIN_EXE_laser"))
            .current_dir(&dir)
            .args(["router", "-c", "router.json5", "-l", &endpoint])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("laser router starts"),
    );
    wait_listening(&format!("127.0.0.1:{port}"), "the generated router");
    let password = |user: &str| {
        std::fs::read_to_string(dir.join(format!("{user}.password")))
            .expect("a password file")
            .trim()
            .to_owned()
    };
    let session = |user: &str| {
        let mut c = zenoh::Config::default();
        for (k, v) in [
            ("mode", json!("client").to_string()),
            ("connect/endpoints", json!([endpoint]).to_string()),
            ("scouting/multicast/enabled", "false".to_owned()),
            (
                "transport/auth/usrpwd",
                json!({"user": user, "password": password(user)}).to_string(),
            ),
        ] {
            c.insert_json5(k, &v).expect("setting");
        }
        zenoh::open(c)
    };
    let operator = session("operator").await.expect("the operator logs in");
    let file = |user: &str| dir.join(format!("{user}.password"));
    // twin-u1 serves u1; twin-u2 serves u2; twin-u1 on u2 is nobody.
    let (a1, a2) = (format!("twin-{u1}"), format!("twin-{u2}"));
    let _t1 = twin_as(&u1, "200", &a1, &file(&a1), &endpoint);
    let _impostor = twin_as(&u2, "50", &a1, &file(&a1), &endpoint);
    let _t2 = twin_as(&u2, "200", &a2, &file(&a2), &endpoint);
    let (k1, k2) = (Keys::new(&u1).expect("unit"), Keys::new(&u2).expect("unit"));
    wait_alive(&operator, &k1).await;
    wait_alive(&operator, &k2).await;
    let show = json!({"action": "show"}).to_string();
    let replies = |keys: Keys| {
        let (s, show) = (operator.clone(), show.clone());
        async move {
            let r = s
                .get(keys.cmd(laser_bus::Command::Lock))
                .payload(show)
                .consolidation(zenoh::query::ConsolidationMode::None)
                .timeout(Duration::from_secs(5))
                .await
                .expect("get");
            let mut n = 0;
            while let Ok(reply) = r.recv_async().await {
                n += usize::from(reply.result().is_ok());
            }
            n
        }
    };
    assert_eq!(replies(k1.clone()).await, 1, "u1's twin answers");
    assert_eq!(replies(k2.clone()).await, 1, "u2's own twin alone answers");
    // What u2 publishes is its own twin's (200 Hz): over two of its
    // republished infos, none from the impostor (50 Hz), whose puts the
    // router drops.
    let infos = crate::bus::Json::new(&operator, &k2.info()).await;
    let deadline = Instant::now() + TIMEOUT;
    let mut seen = 0;
    while seen < 2 {
        assert!(Instant::now() < deadline, "u2's twin publishes no info");
        let info = infos.next().await;
        assert_eq!(info["state_rate_hz"], 200.0, "{info}");
        seen += 1;
    }
    let answered = get_all(&operator, &k2.info(), None).await;
    assert_eq!(answered.len(), 1, "{answered:?}");
    let _ = operator.close().await;
}
