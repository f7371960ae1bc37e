//! `laser router --accounts UNIT,..`: the router's configuration with an
//! account of its own for each unit's twin, bridge and controller, and a
//! dictionary of random passwords for it.
//!
//! The shipped policy gives one `twin` account every unit's twin keys
//! (`laser/*/twin/**`) and one `bridge` account every unit's hardware
//! keys: whoever has either password can serve, publish and answer as any
//! unit. Here the rules of the policies that name `twin` or `bridge` are
//! copied once per unit with `laser/*/` narrowed to `laser/<unit>/`, for
//! the accounts `twin-<unit>` and `bridge-<unit>`; `controller-<unit>` may
//! publish what a real controller sends on the bus (`hw/gains`, the
//! amplifiers, the camera, the IMU) for its unit only. Every other rule,
//! subject and setting of the configuration is kept as it is.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};

/// The shipped secured router's configuration, the default template.
pub(super) const SHIPPED: &str = include_str!("../../../../../config/zenoh/router.json5");

/// The roles whose shared account becomes one per unit.
const ROLES: [&str; 2] = ["twin", "bridge"];

/// What a unit's controller publishes on the bus.
const CONTROLLER_KEYS: [&str; 4] = ["hw/gains", "hw/amp/*", "hw/camera", "hw/imu"];

/// Characters of the generated passwords (no look-alikes, nothing a
/// shell or the dictionary's `:` would trip on).
const ALPHABET: &[u8] = b"ABCDEFGHJKLMNPQRSTUVWXYZabcdefghijkmnopqrstuvwxyz23456789";

/// Length of a generated password (about 140 bits).
const PASSWORD_LEN: usize = 24;

/// A generated configuration.
#[derive(Debug, Clone)]
pub(super) struct Accounts {
    /// The router's configuration (JSON5).
    pub router: String,
    /// Every account and its password, in the dictionary's order.
    pub passwords: Vec<(String, String)>,
}

impl Accounts {
    /// The dictionary file's text: `user:password` lines.
    #[must_use]
    pub(super) fn dictionary(&self) -> String {
        self.passwords
            .iter()
            .map(|(user, password)| format!("{user}:{password}\n"))
            .collect()
    }
}

/// A random password.
fn password() -> String {
    use rand::RngExt as _;
    let mut rng = rand::rng();
    (0..PASSWORD_LEN)
        .map(|_| char::from(ALPHABET[rng.random_range(0..ALPHABET.len())]))
        .collect()
}

/// `key` for `unit` alone: its `laser/*/` (or `laser/**`) narrowed to
/// `laser/<unit>/`.
fn narrowed(key: &str, unit: &str) -> String {
    let root = laser_bus::keys::ROOT;
    if let Some(rest) = key.strip_prefix(&format!("{root}/*/")) {
        format!("{root}/{unit}/{rest}")
    } else if key == format!("{root}/**") {
        format!("{root}/{unit}/**")
    } else {
        key.to_owned()
    }
}

fn array<'a>(acl: &'a mut Value, name: &str) -> Result<&'a mut Vec<Value>> {
    acl.get_mut(name)
        .and_then(Value::as_array_mut)
        .with_context(|| format!("access_control/{name}: not a list"))
}

fn strings(v: &Value) -> Vec<String> {
    v.as_array()
        .map(|a| {
            a.iter()
                .filter_map(|s| s.as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default()
}

/// The configuration `template` (the text of a router's JSON5 file) with
/// per-unit accounts for `units`, the dictionary at `dictionary`.
pub(super) fn generate(template: &str, units: &[String], dictionary: &str) -> Result<Accounts> {
    if units.is_empty() {
        bail!("--accounts: name at least one unit");
    }
    for unit in units {
        laser_bus::Keys::new(unit).with_context(|| format!("--accounts {unit}"))?;
    }
    let mut config: Value = json5::from_str(template).context("the template is not JSON5")?;
    let acl = config
        .get_mut("access_control")
        .filter(|a| a.get("enabled") == Some(&Value::Bool(true)))
        .context("the template has no access control to narrow (access_control/enabled)")?;

    // The subjects of the shared accounts, and the rules their policies
    // give them.
    let subjects = array(acl, "subjects")?.clone();
    let policies = array(acl, "policies")?.clone();
    let mut per_role: Vec<(&str, Vec<String>)> = Vec::new();
    let mut shared_subjects = Vec::new();
    for role in ROLES {
        let ids: Vec<String> = subjects
            .iter()
            .filter(|s| strings(&s["usernames"]).iter().any(|u| u == role))
            .filter_map(|s| s["id"].as_str().map(str::to_owned))
            .collect();
        let mut rules: Vec<String> = Vec::new();
        for p in &policies {
            if strings(&p["subjects"]).iter().any(|s| ids.contains(s)) {
                for r in strings(&p["rules"]) {
                    if !rules.contains(&r) {
                        rules.push(r);
                    }
                }
            }
        }
        if ids.is_empty() {
            bail!("the template has no subject for the `{role}` account");
        }
        shared_subjects.extend(ids);
        per_role.push((role, rules));
    }

    // The shared accounts go.
    let mut policies: Vec<Value> = policies
        .into_iter()
        .filter_map(|mut p| {
            let kept: Vec<Value> = strings(&p["subjects"])
                .into_iter()
                .filter(|s| !shared_subjects.contains(s))
                .map(Value::from)
                .collect();
            if kept.is_empty() {
                return None;
            }
            p["subjects"] = Value::Array(kept);
            Some(p)
        })
        .collect();
    let mut subjects: Vec<Value> = subjects
        .into_iter()
        .filter(|s| {
            !s["id"]
                .as_str()
                .is_some_and(|id| shared_subjects.iter().any(|x| x == id))
        })
        .collect();
    let all_rules = array(acl, "rules")?.clone();
    let mut rules: Vec<Value> = Vec::new();

    // One account per unit and role, its rules narrowed to its unit.
    let mut generated = Vec::new();
    for unit in units {
        for (role, ids) in &per_role {
            let account = format!("{role}-{unit}");
            let mut mine = Vec::new();
            for id in ids {
                let rule = all_rules
                    .iter()
                    .find(|r| r["id"].as_str() == Some(id))
                    .with_context(|| format!("the policy names a rule `{id}` that is not there"))?;
                let mut rule = rule.clone();
                let narrowed_id = format!("{id}-{unit}");
                rule["id"] = Value::from(narrowed_id.clone());
                let keys: Vec<Value> = strings(&rule["key_exprs"])
                    .iter()
                    .map(|k| Value::from(narrowed(k, unit)))
                    .collect();
                rule["key_exprs"] = Value::Array(keys);
                rules.push(rule);
                mine.push(Value::from(narrowed_id));
            }
            subjects.push(json!({"id": account, "usernames": [account]}));
            policies.push(json!({"rules": mine, "subjects": [account]}));
            generated.push(account);
        }
        let account = format!("controller-{unit}");
        let id = format!("controller_in-{unit}");
        rules.push(json!({
            "id": id,
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["put"],
            "key_exprs": CONTROLLER_KEYS
                .iter()
                .map(|k| format!("{}/{unit}/{k}", laser_bus::keys::ROOT))
                .collect::<Vec<_>>(),
        }));
        subjects.push(json!({"id": account, "usernames": [account]}));
        policies.push(json!({"rules": [id], "subjects": [account]}));
        generated.push(account);
    }
    // The rules other policies still name, before the narrowed ones.
    let named: Vec<String> = policies.iter().flat_map(|p| strings(&p["rules"])).collect();
    let mut kept: Vec<Value> = all_rules
        .into_iter()
        .filter(|r| {
            r["id"]
                .as_str()
                .is_some_and(|id| named.iter().any(|n| n == id))
        })
        .collect();
    kept.extend(rules);
    acl["rules"] = Value::Array(kept);
    acl["subjects"] = Value::Array(subjects.clone());
    acl["policies"] = Value::Array(policies);

    // Every account the subjects name, the guest's (everyone's subject
    // names nobody) and the router's own.
    let mut users: Vec<String> = subjects
        .iter()
        .flat_map(|s| strings(&s["usernames"]))
        .filter(|u| !generated.contains(u))
        .collect();
    if !users.iter().any(|u| u == "guest") {
        users.push("guest".into());
    }
    users.extend(generated);
    let passwords: Vec<(String, String)> = users.into_iter().map(|u| (u, password())).collect();
    config["transport"]["auth"]["usrpwd"] = json!({
        "user": "router",
        "password": password(),
        "dictionary_file": dictionary,
    });
    let mut router = String::from(
        "// The secured lab bus with an account per unit for its twin, its\n\
         // bridge and its controller (laser router --accounts): each may\n\
         // publish and serve its own unit's keys only. Generated from the\n\
         // shipped policy (config/zenoh/router.json5, where each rule is\n\
         // explained); the passwords are in the dictionary file below.\n",
    );
    router.push_str(&serde_json::to_string_pretty(&config)?);
    router.push('\n');
    Ok(Accounts { router, passwords })
}

/// Writes `dir/router.json5`, `dir/credentials.txt` (0600) and a password
/// file per account, `dir/<user>.password` (0600), for `--password-file`;
/// refuses to replace any of them.
pub(super) fn write(dir: &Path, template: &str, units: &[String]) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("-o {}", dir.display()))?;
    let dir = dir
        .canonicalize()
        .with_context(|| format!("-o {}", dir.display()))?;
    let dictionary = dir.join("credentials.txt");
    let accounts = generate(template, units, &dictionary.to_string_lossy())?;
    let mut files = vec![
        (dir.join("router.json5"), accounts.router.clone(), 0o644),
        (dictionary, accounts.dictionary(), 0o600),
    ];
    for (user, password) in &accounts.passwords {
        files.push((
            dir.join(format!("{user}.password")),
            format!("{password}\n"),
            0o600,
        ));
    }
    for (path, _, _) in &files {
        if path.exists() {
            bail!("{} exists: not replacing it", path.display());
        }
    }
    for (path, text, mode) in &files {
        create(path, text, *mode).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(files.into_iter().map(|(p, _, _)| p).collect())
}

/// Creates `path` with `mode` from the start (never readable by others in
/// between) and writes `text`.
fn create(path: &Path, text: &str, mode: u32) -> std::io::Result<()> {
    use std::io::Write as _;
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt as _;
        options.mode(mode);
    }
    #[cfg(not(unix))]
    let _ = mode;
    options.open(path)?.write_all(text.as_bytes())
}

/// What `--accounts` prints without `-o`: the configuration, then the
/// dictionary as comment lines (to save as `credentials.txt`).
#[must_use]
pub(super) fn printed(accounts: &Accounts) -> String {
    let mut s = accounts.router.clone();
    s.push_str(
        "// The accounts' dictionary: save these lines without `// ` as the\n\
         // dictionary_file above, chmod 600 (each process logs in with\n\
         // --user NAME --password-file FILE):\n",
    );
    for (user, password) in &accounts.passwords {
        let _ = writeln!(s, "// {user}:{password}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn generated(units: &[&str]) -> (Accounts, Value) {
        let units: Vec<String> = units.iter().map(|u| (*u).to_owned()).collect();
        let a = generate(SHIPPED, &units, "credentials.txt").expect("generated");
        let v: Value = json5::from_str(&a.router).expect("JSON5");
        (a, v)
    }

    fn policy_keys(v: &Value, user: &str) -> Vec<String> {
        let acl = &v["access_control"];
        let subjects: Vec<String> = acl["subjects"]
            .as_array()
            .expect("subjects")
            .iter()
            .filter(|s| strings(&s["usernames"]).iter().any(|u| u == user))
            .filter_map(|s| s["id"].as_str().map(str::to_owned))
            .collect();
        let rules: Vec<String> = acl["policies"]
            .as_array()
            .expect("policies")
            .iter()
            .filter(|p| strings(&p["subjects"]).iter().any(|s| subjects.contains(s)))
            .flat_map(|p| strings(&p["rules"]))
            .collect();
        acl["rules"]
            .as_array()
            .expect("rules")
            .iter()
            .filter(|r| {
                r["id"]
                    .as_str()
                    .is_some_and(|id| rules.iter().any(|x| x == id))
            })
            .flat_map(|r| strings(&r["key_exprs"]))
            .collect()
    }

    #[test]
    fn each_units_accounts_reach_that_unit_only() {
        let (a, v) = generated(&["u1", "u2"]);
        for (role, unit) in [("twin", "u1"), ("bridge", "u2"), ("controller", "u1")] {
            let keys = policy_keys(&v, &format!("{role}-{unit}"));
            assert!(!keys.is_empty(), "{role}-{unit}");
            for k in &keys {
                assert!(
                    k.starts_with(&format!("laser/{unit}/")),
                    "{role}-{unit}: {k}"
                );
            }
        }
        assert!(policy_keys(&v, "twin-u1").contains(&"laser/u1/twin/**".to_owned()));
        // The shared accounts are gone; the others stay as they were.
        assert!(policy_keys(&v, "twin").is_empty());
        assert!(policy_keys(&v, "bridge").is_empty());
        let template: Value = json5::from_str(SHIPPED).expect("the shipped file");
        for user in ["operator", "guest"] {
            assert_eq!(
                policy_keys(&v, user),
                policy_keys(&template, user),
                "{user}"
            );
        }
        let users: Vec<&str> = a.passwords.iter().map(|(u, _)| u.as_str()).collect();
        for u in [
            "operator",
            "guest",
            "twin-u1",
            "bridge-u1",
            "controller-u1",
            "twin-u2",
        ] {
            assert!(users.contains(&u), "{users:?}");
        }
        assert!(!users.contains(&"twin"), "{users:?}");
        // Passwords of their own, none an example.
        let mut seen: Vec<&str> = a.passwords.iter().map(|(_, p)| p.as_str()).collect();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen.len(), a.passwords.len());
        assert!(super::super::passwords::guessable(&a.dictionary()).is_empty());
        assert_eq!(
            v["transport"]["auth"]["usrpwd"]["dictionary_file"],
            "credentials.txt"
        );
        // The rest of the configuration is the template's.
        assert_eq!(v["mode"], "router");
    }

    #[test]
    fn unit_names_must_be_units() {
        for bad in ["a/b", "*", "", "a b"] {
            let e = generate(SHIPPED, &[bad.to_owned()], "c").expect_err(bad);
            assert!(e.to_string().contains("--accounts"), "{e}");
        }
        assert!(generate(SHIPPED, &[], "c").is_err());
    }
}
