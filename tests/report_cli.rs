//! `laser report`: the page and the numbers of a recorded session. The
//! numbers are those of `laser validate`, `laser identify` and `laser
//! frf` on the same file, and those Python's mcap and numpy compute from
//! it; the page opens in headless Chromium with no console message and no
//! request outside the file; a recording with nothing to report, and one
//! cut short, say so.

use std::path::Path;
use std::process::Command;

use serde_json::Value;

use crate::support::{laser, laser_json, python, repo_root, scratch};

/// `tests/python/SCRIPT` run with `args`, which must succeed: its output.
fn script(name: &str, args: &[&std::ffi::OsStr]) -> Vec<u8> {
    let out = Command::new(python())
        .arg(repo_root().join("tests/python").join(name))
        .args(args)
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

/// What `tests/python/report_check.py` computes of `file`.
fn python_numbers(file: &Path) -> Value {
    serde_json::from_slice(&script("report_check.py", &[file.as_os_str()])).expect("JSON")
}

/// The page opened in headless Chromium: no console message, no request
/// besides the page, a screenshot with something on it. Skipped, saying
/// why, without a browser.
pub(crate) fn browser_opens(page: &Path, shot: &Path) {
    let out = Command::new(python())
        .arg(repo_root().join("tests/python/browser_check.py"))
        .arg(page)
        .arg(shot)
        .output()
        .expect("python runs");
    if out.status.code() == Some(2) {
        eprintln!(
            "skipped the browser check of {}: {}",
            page.display(),
            String::from_utf8_lossy(&out.stdout).trim()
        );
        return;
    }
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let seen: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(seen["exit"], 0, "{seen}");
    assert_eq!(seen["console"], serde_json::json!([]), "console: {seen}");
    assert_eq!(seen["requests"], serde_json::json!([]), "requests: {seen}");
    let inked = seen["inked"].as_f64().expect("inked");
    assert!(inked > 0.01, "a blank screenshot ({inked} inked): {seen}");
}

/// Nothing in the page fetches anything or runs anything.
fn self_contained(html: &str) {
    let lower = html.to_lowercase();
    for bad in [
        "<script",
        " src=",
        "url(",
        "@import",
        "href=\"http",
        "<link",
    ] {
        assert!(!lower.contains(bad), "{bad} in the page");
    }
}

fn write_report(file: &Path, page: &Path, extra: &[&str]) -> String {
    let _ = std::fs::remove_file(page);
    let f = file.to_string_lossy();
    let p = page.to_string_lossy();
    let mut args = vec!["report", f.as_ref(), "-o", p.as_ref()];
    args.extend(extra);
    let out = laser(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::read_to_string(page).expect("the page")
}

#[test]
fn the_report_of_the_sample_holds_what_validate_identify_and_the_file_say() {
    let dir = scratch("report-sample");
    let sample = repo_root().join("recordings/sample.mcap");
    let s = sample.to_string_lossy().into_owned();
    let r = laser_json(&["report", &s, "--json"]);
    assert_eq!(r["complete"], true, "{}", r["problem"]);
    let reports = r["reports"].as_array().expect("reports");
    assert_eq!(reports.len(), 1);
    let u = &reports[0];
    let unit = u["unit"].as_str().expect("unit");
    assert_eq!(u["model"]["name"], "paper");

    // The step tests exactly as `laser validate --json` gives them.
    let v = laser_json(&["validate", &s, "--json"]);
    assert_eq!(u["steps"], v);
    assert_eq!(v["tests"].as_array().map(Vec::len), Some(3), "{v}");
    // The identification exactly as `laser identify --json`.
    for axis in ["yaw", "pitch"] {
        let i = laser_json(&["identify", &s, "--axis", axis, "--json"]);
        assert_eq!(u["identify"][axis], i, "{axis}");
    }
    // The camera's latency as validate measures it; its frames, the lost
    // ones and the pixel error as Python counts them in the file.
    assert_eq!(u["camera"]["latency_ms"], v["camera_latency_ms"]);
    let py = &python_numbers(&sample)[unit];
    for key in ["frames", "found", "lost"] {
        assert_eq!(u["camera"][key], py[key], "{key}");
    }
    assert!(
        py["lost"].as_u64() > Some(0),
        "the sample lost frames: {py}"
    );
    let counts: u64 = u["camera"]["histogram"]["counts"]
        .as_array()
        .expect("histogram")
        .iter()
        .filter_map(Value::as_u64)
        .sum();
    assert_eq!(Some(counts), u["camera"]["latency_ms"]["frames"].as_u64());
    for axis in ["yaw", "pitch"] {
        let ours = &u["pixel_error"][axis];
        let theirs = &py["pixel_error"][axis];
        assert_eq!(ours["samples"], theirs["samples"], "{axis}");
        for key in ["rms_px", "max_abs_px"] {
            let (a, b) = (ours[key].as_f64(), theirs[key].as_f64());
            assert!(
                a.zip(b).is_some_and(|(a, b)| (a - b).abs() < 1e-9),
                "{axis} {key}: {a:?} against {b:?}"
            );
        }
        assert!(ours["spectrum"]["segments"].as_u64() > Some(0), "{ours}");
    }
    // No excitation: said, with the frequency response's own reason.
    assert!(
        u["frf"]["yaw"]["missing"]
            .as_str()
            .is_some_and(|m| m.contains("no excitation")),
        "{}",
        u["frf"]
    );
    assert!(
        u["missing"].as_array().is_some_and(|m| m.iter().any(|x| x
            .as_str()
            .is_some_and(|x| x.contains("frequency response of yaw")))),
        "{}",
        u["missing"]
    );
    // The gains changed once in the demo: two gain sets.
    assert_eq!(
        u["gains"]["kept"].as_array().map(Vec::len),
        Some(2),
        "{}",
        u["gains"]
    );

    // The page: every section, the tests' numbers, nothing fetched.
    let page = dir.join("sample.html");
    let html = write_report(&sample, &page, &[]);
    self_contained(&html);
    for id in [
        "model",
        "gains",
        "steps",
        "frf",
        "identify",
        "camera",
        "pixel-error",
        "missing",
    ] {
        assert!(
            html.contains(&format!("<h3 id=\"{id}\">")),
            "no section {id}"
        );
    }
    for t in v["tests"].as_array().expect("tests") {
        let nrmse = t["nrmse_pct"].as_f64().expect("an NRMSE");
        assert!(
            html.contains(&format!("<td>{nrmse:.1}</td>")),
            "NRMSE {nrmse:.1} not in the page"
        );
    }
    assert_eq!(
        html.matches("<figure><svg").count(),
        3 + 2 + 1 + 1,
        "figures: 3 steps, 2 residual sets, latency, spectrum"
    );
    assert!(html.contains("no excitation (twin/excite) in this recording"));
    browser_opens(&page, &dir.join("sample.png"));
}

#[test]
fn a_recording_with_nothing_to_report_and_one_cut_short_say_so() {
    let dir = scratch("report-empty");
    let sample = repo_root().join("recordings/sample.mcap");
    // The twin alone before its first step: no step, no excitation, no
    // hardware.
    let quiet = dir.join("quiet.mcap");
    script(
        "report_check.py",
        &[
            sample.as_os_str(),
            "--keep".as_ref(),
            "twin/state,twin/info".as_ref(),
            "--until-s".as_ref(),
            "0.9".as_ref(),
            "-o".as_ref(),
            quiet.as_os_str(),
        ],
    );
    let r = laser_json(&["report", &quiet.to_string_lossy(), "--json"]);
    let missing = r["reports"][0]["missing"].as_array().expect("missing");
    for what in [
        "step tests",
        "frequency response of yaw",
        "identification of yaw",
        "camera",
    ] {
        assert!(
            missing
                .iter()
                .any(|m| m.as_str().is_some_and(|m| m.starts_with(what))),
            "{what} not said missing: {missing:?}"
        );
    }
    let page = dir.join("quiet.html");
    let html = write_report(&quiet, &page, &[]);
    self_contained(&html);
    assert!(html.contains("no hw/camera frames") && html.contains("no hw/amp/yaw telemetry"));
    browser_opens(&page, &dir.join("quiet.png"));

    // Topics of no unit: a page that says there is nothing.
    let lines = dir.join("other.jsonl");
    std::fs::write(
        &lines,
        "{\"topic\": \"notes\", \"t_s\": 1.0, \"text\": \"hello\"}\n",
    )
    .expect("write");
    let other = dir.join("other.mcap");
    script(
        "write_foreign_mcap.py",
        &[lines.as_os_str(), other.as_os_str()],
    );
    let html = write_report(&other, &dir.join("other.html"), &[]);
    assert!(html.contains("nothing to report"), "{html}");

    // Cut short: what was read is reported, and the break is said.
    let bytes = std::fs::read(&sample).expect("sample");
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).expect("write");
    let r = laser_json(&["report", &cut.to_string_lossy(), "--json"]);
    assert_eq!(r["complete"], false);
    assert!(r["problem"].is_string(), "{r}");
    let tests = r["reports"][0]["steps"]["tests"]
        .as_array()
        .map_or(0, Vec::len);
    assert!(
        (1..=3).contains(&tests),
        "{tests} step tests in 60 % of the file"
    );
    let html = write_report(&cut, &dir.join("cut.html"), &[]);
    assert!(
        html.contains("This recording is cut short"),
        "no word of the break"
    );

    // Bad arguments: refused with the reason, nothing written.
    let out = laser(&[
        "report",
        &sample.to_string_lossy(),
        "--unit",
        "nobody",
        "--json",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no unit nobody") && err.contains("gm6"),
        "{err}"
    );
    let out = laser(&["report", &dir.join("absent.mcap").to_string_lossy()]);
    assert!(!out.status.success());
    let out = laser(&[
        "report",
        &sample.to_string_lossy(),
        "-o",
        &cut.to_string_lossy(),
    ]);
    assert!(!out.status.success(), "wrote over a recording");
    assert_eq!(
        std::fs::read(&cut).expect("cut").len(),
        bytes.len() * 6 / 10
    );
}

#[test]
fn a_long_recording_is_read_in_detail_for_its_first_stretch_only_and_says_so() {
    let sample = repo_root().join("recordings/sample.mcap");
    let s = sample.to_string_lossy().into_owned();
    let whole = laser_json(&["report", &s, "--json"]);
    let part = laser_json(&["report", &s, "--json", "--detail-s", "5"]);
    assert_eq!(whole["past_detail"], 0);
    assert!(
        part["past_detail"].as_u64() > Some(1000),
        "{}",
        part["past_detail"]
    );
    let tests = |r: &Value| {
        r["reports"][0]["steps"]["tests"]
            .as_array()
            .map_or(0, Vec::len)
    };
    assert_eq!(tests(&whole), 3);
    // The steps at 1 s and 4 s are in the first 5 s; the one at 8 s is not.
    assert_eq!(tests(&part), 2);
    let first = &part["reports"][0]["missing"][0];
    assert!(
        first
            .as_str()
            .is_some_and(|m| m.contains("the first 5 s of 12 s")),
        "{first}"
    );
    // The bounded figures still cover the whole file.
    for key in ["rms_px", "samples"] {
        assert_eq!(
            part["reports"][0]["pixel_error"]["yaw"][key],
            whole["reports"][0]["pixel_error"]["yaw"][key],
            "{key}"
        );
    }
    assert_eq!(part["reports"][0]["gains"], whole["reports"][0]["gains"]);
    let out = laser(&["report", &s, "--detail-s", "0"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--detail-s 0"));
}

#[test]
fn a_fleets_recording_is_reported_unit_by_unit() {
    let dir = scratch("report-fleet");
    let sample = repo_root().join("recordings/sample.mcap");
    let fleet = dir.join("fleet.mcap");
    script(
        "report_check.py",
        &[
            sample.as_os_str(),
            "--twin-unit".as_ref(),
            "gm7".as_ref(),
            "-o".as_ref(),
            fleet.as_os_str(),
        ],
    );
    let f = fleet.to_string_lossy().into_owned();
    let r = laser_json(&["report", &f, "--json"]);
    let units: Vec<&str> = r["units"]
        .as_array()
        .expect("units")
        .iter()
        .filter_map(|u| u["unit"].as_str())
        .collect();
    assert_eq!(units, ["gm6", "gm7"]);
    let reports = r["reports"].as_array().expect("reports");
    assert_eq!(reports.len(), 2);
    for (u, name) in reports.iter().zip(["gm6", "gm7"]) {
        assert_eq!(u["unit"], name);
        let v = laser_json(&["validate", &f, "--unit", name, "--json"]);
        assert_eq!(u["steps"], v, "{name}");
    }
    let one = laser_json(&["report", &f, "--unit", "gm7", "--json"]);
    assert_eq!(one["reports"].as_array().map(Vec::len), Some(1));
    let html = write_report(&fleet, &dir.join("fleet.html"), &[]);
    assert!(
        html.contains("<a href=\"#unit-gm7\">gm7</a>") && html.contains("<h2>Unit gm6</h2>"),
        "the units listed and each its section"
    );
}
