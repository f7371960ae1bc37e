//! `laser router`: Zenoh's router hosted in our process, with the same
//! configuration file as `zenohd` (authentication, access control). For
//! the embedded default and the tests; a lab may run `zenohd -c` on the
//! same file instead.

use std::path::PathBuf;

use anyhow::{Context, Result};

use laser_kit::connect::{self, BusArgs, Role, zerr};

mod accounts;
mod passwords;

/// Arguments of `laser router`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The router's Zenoh configuration (JSON5), as for `zenohd -c`:
    /// `config/zenoh/router.json5` is the secured one.
    #[arg(short = 'c', long = "config", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Endpoint to listen on, such as tcp/0.0.0.0:7447 (repeatable; in
    /// place of the file's).
    #[arg(short = 'l', long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Another router to connect to, such as tcp/192.168.1.6:7447
    /// (repeatable; with the file's): meshed routers carry each other's
    /// units, and a router keeps trying one that is not there yet or
    /// went.
    #[arg(short = 'e', long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Any Zenoh setting as KEY:VALUE, VALUE in JSON5 (repeatable).
    #[arg(long = "cfg", value_name = "KEY:VALUE")]
    pub cfg: Vec<String>,
    /// Stop after this many seconds (default: until Ctrl-C or SIGTERM).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Start even when an account's password is a shipped example's
    /// (`CHANGE-ME`) or its own user name (a bench nobody else reaches).
    #[arg(long)]
    pub allow_default_passwords: bool,
    /// Write the configuration (`-c`, or the shipped secured one) with
    /// an account per unit for its twin, bridge and controller
    /// (`twin-UNIT`, `bridge-UNIT`, `controller-UNIT`, each reaching its
    /// own unit's keys only) and random passwords for every account, and
    /// stop: into `-o DIR`, or printed.
    #[arg(long, value_name = "UNIT,..", value_delimiter = ',')]
    pub accounts: Vec<String>,
    /// Where `--accounts` writes router.json5, credentials.txt and one
    /// NAME.password file per account (for `--password-file`).
    #[arg(
        short = 'o',
        long = "output",
        value_name = "DIR",
        requires = "accounts"
    )]
    pub output: Option<PathBuf>,
    /// A person's own account (repeatable; the credentials file must
    /// list it): it may command as an operator does, and it alone may
    /// query the command keys `laser/*/twin/cmd/*/by/NAME` and
    /// `laser/*/hw/cmd/*/by/NAME`, from which the twin and the bridge
    /// take the author (`zenoh:NAME`).
    #[arg(long = "person", value_name = "NAME")]
    pub people: Vec<String>,
    /// Print the access control section (with the rules `--person`
    /// adds), for `zenohd`'s configuration, and stop. No password is in
    /// it.
    #[arg(long)]
    pub print_access_control: bool,
}

/// The rules an operator's policy has, that a person's gets too: the
/// plain command keys (where the author is only claimed) and measured
/// responses.
const OPERATOR_RULES: [&str; 2] = ["command", "measured"];

/// The rule that lets only `name`'s account query its own command keys.
#[must_use]
pub fn person_rule(name: &str) -> serde_json::Value {
    serde_json::json!({
        "id": format!("by_{name}"),
        "permission": "allow",
        "flows": ["ingress"],
        "messages": ["query"],
        "key_exprs": [
            format!("laser/*/twin/cmd/*/by/{name}"),
            format!("laser/*/hw/cmd/*/by/{name}"),
        ],
    })
}

/// Adds to `config`'s access control each person's rule, subject and
/// policy (with the operator's rules the configuration has).
pub fn add_people(config: &mut zenoh::Config, people: &[String]) -> Result<()> {
    if people.is_empty() {
        return Ok(());
    }
    let get = |key: &str| -> Result<Vec<serde_json::Value>> {
        let json = config
            .get_json(key)
            .map_err(|e| anyhow::anyhow!("{key}: {e}"))?;
        Ok(serde_json::from_str::<Option<Vec<serde_json::Value>>>(&json)?.unwrap_or_default())
    };
    if config.get_json("access_control/enabled").ok().as_deref() != Some("true") {
        anyhow::bail!(
            "--person needs a configuration with access control (config/zenoh/router.json5)"
        );
    }
    let (mut rules, mut subjects, mut policies) = (
        get("access_control/rules")?,
        get("access_control/subjects")?,
        get("access_control/policies")?,
    );
    let ids = |list: &[serde_json::Value]| -> Vec<String> {
        list.iter()
            .filter_map(|r| r["id"].as_str().map(str::to_owned))
            .collect()
    };
    for name in people {
        if !laser_bus::keys::is_plain_chunk(name) {
            anyhow::bail!(
                "--person {name}: an account name of letters, digits, `-`, `_` or `.` (it is one \
                 chunk of a key)"
            );
        }
        let subject = format!("person_{name}");
        if ids(&subjects).contains(&subject) {
            anyhow::bail!("--person {name}: given twice, or the configuration has it already");
        }
        let rule = person_rule(name);
        let known = ids(&rules);
        let mut own: Vec<String> = OPERATOR_RULES
            .iter()
            .filter(|r| known.iter().any(|k| k == *r))
            .map(|r| (*r).to_owned())
            .collect();
        own.push(rule["id"].as_str().unwrap_or_default().to_owned());
        rules.push(rule);
        subjects.push(serde_json::json!({"id": subject, "usernames": [name]}));
        policies.push(serde_json::json!({"rules": own, "subjects": [subject]}));
    }
    for (key, list) in [
        ("access_control/rules", &rules),
        ("access_control/subjects", &subjects),
        ("access_control/policies", &policies),
    ] {
        config
            .insert_json5(key, &serde_json::to_string(list)?)
            .map_err(|e| anyhow::anyhow!("{key}: {e}"))?;
    }
    Ok(())
}

/// What the router's configuration protects, in a few words (never a
/// password).
fn protection(config: &zenoh::Config) -> Vec<String> {
    let get = |key: &str| config.get_json(key).ok();
    let mut said = Vec::new();
    let dictionary = get("transport/auth/usrpwd/dictionary_file")
        .and_then(|v| serde_json::from_str::<Option<String>>(&v).ok().flatten());
    match dictionary {
        Some(file) => said.push(format!("user/password from {file}")),
        None => {
            said.push("warning: no authentication, any process that reaches it may join".to_owned())
        }
    }
    let acl_on = get("access_control/enabled").is_some_and(|v| v == "true");
    if acl_on {
        let rules = get("access_control/rules")
            .and_then(|v| serde_json::from_str::<Vec<serde_json::Value>>(&v).ok())
            .map_or(0, |r| r.len());
        let default = get("access_control/default_permission").unwrap_or_default();
        said.push(format!(
            "access control on ({rules} rules, default {})",
            default.trim_matches('"')
        ));
    } else {
        said.push("warning: access control off, every session may do anything".to_owned());
    }
    said
}

/// `--accounts`: the per-unit configuration written or printed.
fn write_accounts(args: &Args) -> Result<()> {
    let template = match &args.config {
        Some(path) => std::fs::read_to_string(path)
            .with_context(|| format!("-c {}: cannot read it", path.display()))?,
        None => accounts::SHIPPED.to_owned(),
    };
    let Some(dir) = &args.output else {
        let generated = accounts::generate(&template, &args.accounts, "credentials.txt")?;
        laser_kit::out!("{}", accounts::printed(&generated))?;
        return Ok(());
    };
    let files = accounts::write(dir, &template, &args.accounts)?;
    let dir = files
        .first()
        .and_then(|f| f.parent())
        .map_or_else(|| dir.display().to_string(), |d| d.display().to_string());
    tracing::info!(
        "wrote {} files in {dir}: start the router with `laser router -c {dir}/router.json5`; \
         each process logs in with `--user NAME --password-file {dir}/NAME.password` (twin \
         --unit {unit} as twin-{unit}, its bridge as bridge-{unit}, its controller as \
         controller-{unit})",
        files.len(),
        unit = args.accounts[0],
    );
    Ok(())
}

/// The dictionary file of a router configuration, if it has one.
fn dictionary(config: &zenoh::Config) -> Option<PathBuf> {
    let v = config
        .get_json("transport/auth/usrpwd/dictionary_file")
        .ok()?;
    serde_json::from_str::<Option<String>>(&v)
        .ok()
        .flatten()
        .map(PathBuf::from)
}

/// Runs the router until Ctrl-C, SIGTERM or `--duration`.
pub fn run(args: &Args) -> Result<()> {
    if !args.accounts.is_empty() {
        return write_accounts(args);
    }
    let bus = BusArgs {
        mode: Some(Role::Router),
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        zenoh_config: args.config.clone(),
        cfg: args.cfg.clone(),
        ..BusArgs::default()
    };
    let mut config = zenoh::Config::try_from(&bus)?;
    add_people(&mut config, &args.people)?;
    if args.print_access_control {
        let section = config
            .get_json("access_control")
            .map_err(|e| anyhow::anyhow!("access_control: {e}"))?;
        let section: serde_json::Value = serde_json::from_str(&section)?;
        laser_kit::outln!("{}", serde_json::to_string_pretty(&section)?)?;
        return Ok(());
    }
    if let Some(file) = dictionary(&config) {
        passwords::check_dictionary(&file, args.allow_default_passwords)?;
    }
    let mut said = protection(&config);
    if !args.people.is_empty() {
        said.push(format!(
            "people with their own keys: {}",
            args.people.join(", ")
        ));
    }
    let listening = config
        .get_json("listen/endpoints")
        .unwrap_or_else(|_| "?".into());
    let meshed = config
        .get_json("connect/endpoints")
        .ok()
        .filter(|e| e != "[]")
        .map(|e| format!(", routers {e}"))
        .unwrap_or_default();
    let duration = args
        .duration
        .map(|d| connect::seconds("--duration", d, connect::MAX_SECONDS))
        .transpose()?;
    connect::runtime()?.block_on(async {
        // Zenoh's own error names the rule or file at fault.
        let session = zenoh::open(config)
            .await
            .map_err(|e| zerr(&e))
            .context("cannot start the router")?;
        tracing::info!(
            "zenoh id {}, listening on {}{}; {}",
            session.zid(),
            listening,
            meshed,
            said.join("; ")
        );
        let reason = connect::wait_for_stop(duration).await;
        tracing::info!("{reason}, stopping");
        session.close().await.map_err(|e| zerr(&e))
    })
}
