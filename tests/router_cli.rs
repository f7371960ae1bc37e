//! `laser router` and its accounts: it refuses the shipped examples'
//! passwords and says when others may read a password.

use std::process::Command;

use serde_json::json;

use crate::bus::{TIMEOUT, free_port, unique_unit};
use crate::secure_bus::{Secured, set_mode};
use crate::support::{output_within, repo_root, scratch};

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
