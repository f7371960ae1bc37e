//! Connection flags shared by every process that uses the bus, the Zenoh
//! session they open, the runtime it runs on and how a process is stopped.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use laser_bus::{DEFAULT_UNIT, Keys};

/// Zenoh's three roles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Role {
    /// Talk directly to other peers (the default).
    Peer,
    /// Go through a router.
    Client,
    /// Route for others.
    Router,
}

impl Role {
    /// The name Zenoh uses.
    pub fn name(self) -> &'static str {
        match self {
            Role::Peer => "peer",
            Role::Client => "client",
            Role::Router => "router",
        }
    }
}

/// How to reach the bus: the flags of zenoh's own examples, plus the unit.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct BusArgs {
    /// The gimbal's unit name: every key lives under `laser/<unit>`
    /// [default: gm6]. For `laser replay`: publish under this unit instead
    /// of the recorded one.
    #[arg(long, value_name = "NAME")]
    pub unit: Option<String>,
    /// Zenoh role: peer, client or router.
    #[arg(short, long, value_enum, value_name = "ROLE")]
    pub mode: Option<Role>,
    /// Endpoint to connect to, such as tcp/192.168.1.5:7447 (repeatable).
    #[arg(short = 'e', long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on, such as tcp/0.0.0.0:7447 (repeatable).
    #[arg(short = 'l', long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Zenoh configuration file (JSON5); the flags above override it.
    #[arg(short = 'c', long = "zenoh-config", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Any Zenoh setting as KEY:VALUE, VALUE in JSON5, such as
    /// `--cfg 'scouting/gossip/enabled:false'` (repeatable).
    #[arg(long = "cfg", value_name = "KEY:VALUE")]
    pub cfg: Vec<String>,
    /// Do not look for peers by multicast (only the endpoints given).
    #[arg(long)]
    pub no_multicast_scouting: bool,
    /// The Zenoh account to log in to a router with (its access policy
    /// decides what this process may do); implies `--mode client` unless
    /// a mode is given. Needs `--password-file`.
    #[arg(long, value_name = "NAME", requires = "password_file")]
    pub user: Option<String>,
    /// A file whose first line is the account's password (kept out of
    /// the command line, where `ps` shows it).
    #[arg(long, value_name = "FILE", requires = "user")]
    pub password_file: Option<PathBuf>,
}

impl BusArgs {
    /// The keys of the unit.
    pub fn keys(&self) -> Result<Keys> {
        Ok(Keys::new(self.unit.as_deref().unwrap_or(DEFAULT_UNIT))?)
    }

    /// Opens a Zenoh session as the flags say.
    pub async fn open(&self) -> Result<zenoh::Session> {
        open_session(zenoh::Config::try_from(self)?).await
    }

    /// Who this process's commands come from: the Zenoh account when
    /// one is given (`--user`, or the configuration file's), else the
    /// local user.
    #[must_use]
    pub fn who(&self, from: &str) -> laser_bus::lock::Who {
        let configured = || {
            let path = self.zenoh_config.as_ref()?;
            let config = zenoh::Config::from_file(path).ok()?;
            let user = config.get_json("transport/auth/usrpwd/user").ok()?;
            serde_json::from_str::<Option<String>>(&user).ok()?
        };
        match self.user.clone().or_else(configured) {
            Some(user) => laser_bus::lock::Who::zenoh_user(&user, from),
            None => crate::local_who(from),
        }
    }
}

/// The largest message a session takes, bytes, unless its
/// configuration says otherwise (Zenoh's own default, 1 GiB, is held in
/// memory while it arrives: anyone who may query could send it).
pub const MAX_MESSAGE_BYTES: u64 = 1 << 20;

/// Zenoh's default largest message, bytes.
const ZENOH_MAX_MESSAGE_BYTES: u64 = 1 << 30;

/// The permissions of a file that users other than its owner may read
/// (group or others), in octal; `None` when only its owner may.
#[must_use]
pub fn readable_by_others(path: &std::path::Path) -> Option<String> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        let mode = std::fs::metadata(path).ok()?.permissions().mode();
        (mode & 0o044 != 0).then(|| format!("{:o}", mode & 0o777))
    }
    #[cfg(not(unix))]
    {
        let _ = path;
        None
    }
}

/// The password in the first line of `path`, checked (a file others may
/// read is used, with a warning).
fn read_password(path: &std::path::Path) -> Result<String> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--password-file {}: cannot read it", path.display()))?;
    if let Some(mode) = readable_by_others(path) {
        tracing::warn!(
            "--password-file {} (mode {mode}) can be read by other users of this machine: \
             chmod 600 it",
            path.display()
        );
    }
    let password = text
        .lines()
        .next()
        .unwrap_or_default()
        .trim_end_matches('\r');
    if password.is_empty() {
        anyhow::bail!(
            "--password-file {}: its first line is empty",
            path.display()
        );
    }
    Ok(password.to_owned())
}

/// A Zenoh error as one readable line, without the source location
/// Zenoh appends.
pub fn zerr(e: &dyn std::fmt::Display) -> anyhow::Error {
    let text = e.to_string();
    let text = text
        .split(" at /")
        .next()
        .unwrap_or(&text)
        .trim_end()
        .to_owned();
    anyhow::anyhow!("{text}")
}

/// The multi-thread runtime Zenoh needs, two workers.
pub fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}

/// Opens a Zenoh session with a checked configuration. A client whose
/// routers are not there yet (started before them, or while one
/// restarts) waits until one of its endpoints answers, rather than give
/// up at once as Zenoh does; a router that answers and refuses (a wrong
/// password) is an error at once.
pub async fn open_session(config: zenoh::Config) -> Result<zenoh::Session> {
    let routers = awaited_routers(&config);
    loop {
        if !routers.is_empty() {
            wait_for_router(&routers).await;
        }
        let e = match zenoh::open(config.clone()).await {
            Ok(session) => return Ok(session),
            Err(e) => zerr(&e),
        };
        // The router went between the probe and the open: wait again.
        if routers.is_empty() || answering(&routers).await.is_some() {
            return Err(e).context("cannot open the Zenoh session");
        }
    }
}

/// How often a client waiting for a router says so again.
const WAITING_SAID_EVERY: Duration = Duration::from_secs(30);

/// The longest pause between two looks for a router.
const WAITING_PAUSE_MAX: Duration = Duration::from_secs(1);

/// A router endpoint that can be tried without Zenoh: something listens
/// on it or not.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Probe {
    /// `tcp/` and `tls/`: a host and port.
    Tcp(String),
    /// `unixsock-stream/`: a socket file.
    Unix(PathBuf),
}

/// The probe of a Zenoh endpoint (`proto/address?metadata#config`), if
/// its protocol has one.
fn probe_of(endpoint: &str) -> Option<Probe> {
    let locator = endpoint.split(['?', '#']).next()?;
    let (proto, address) = locator.split_once('/')?;
    match proto {
        "tcp" | "tls" => Some(Probe::Tcp(address.to_owned())),
        "unixsock-stream" => Some(Probe::Unix(PathBuf::from(address))),
        _ => None,
    }
}

/// The endpoints a client waits on: its `connect/endpoints` (a list, or
/// the list for clients), when it is a client and every one of them can
/// be probed (else Zenoh's own behaviour applies).
fn awaited_routers(config: &zenoh::Config) -> Vec<(String, Probe)> {
    let get = |key: &str| {
        config
            .get_json(key)
            .ok()
            .and_then(|v| serde_json::from_str::<serde_json::Value>(&v).ok())
    };
    if get("mode").as_ref().and_then(|m| m.as_str()) != Some("client") {
        return Vec::new();
    }
    let endpoints = match get("connect/endpoints") {
        Some(serde_json::Value::Object(by_mode)) => by_mode.get("client").cloned(),
        other => other,
    };
    let mut names = Vec::new();
    for e in endpoints
        .as_ref()
        .and_then(|v| v.as_array())
        .into_iter()
        .flatten()
    {
        match e {
            serde_json::Value::String(s) => names.push(s.clone()),
            // A group of locators: {"strategy": .., "locators": [..]}.
            other => names.extend(
                other["locators"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .filter_map(|l| l.as_str().map(str::to_owned)),
            ),
        }
    }
    let probes: Option<Vec<(String, Probe)>> = names
        .into_iter()
        .map(|n| probe_of(&n).map(|p| (n, p)))
        .collect();
    probes.unwrap_or_default()
}

/// Whether something listens at `probe` (a connection is made and
/// dropped at once).
fn listens(probe: &Probe) -> bool {
    match probe {
        Probe::Tcp(address) => {
            use std::net::ToSocketAddrs;
            address.to_socket_addrs().is_ok_and(|mut addrs| {
                addrs.any(|a| {
                    std::net::TcpStream::connect_timeout(&a, Duration::from_secs(1)).is_ok()
                })
            })
        }
        #[cfg(unix)]
        Probe::Unix(path) => std::os::unix::net::UnixStream::connect(path).is_ok(),
        #[cfg(not(unix))]
        Probe::Unix(_) => true,
    }
}

/// The first of `routers` that something listens on.
async fn answering(routers: &[(String, Probe)]) -> Option<String> {
    let routers = routers.to_vec();
    tokio::task::spawn_blocking(move || {
        routers
            .into_iter()
            .find_map(|(name, probe)| listens(&probe).then_some(name))
    })
    .await
    .ok()
    .flatten()
}

/// Waits until one of `routers` answers; says so when it has to wait,
/// and again every [`WAITING_SAID_EVERY`].
async fn wait_for_router(routers: &[(String, Probe)]) {
    let started = tokio::time::Instant::now();
    let mut said: Option<tokio::time::Instant> = None;
    let mut pause = Duration::from_millis(100);
    loop {
        if let Some(name) = answering(routers).await {
            if said.is_some() {
                tracing::info!(
                    "a router answers at {name} after {:.0} s: connecting",
                    started.elapsed().as_secs_f64()
                );
            }
            return;
        }
        if said.is_none_or(|t| t.elapsed() >= WAITING_SAID_EVERY) {
            let names: Vec<&str> = routers.iter().map(|(n, _)| n.as_str()).collect();
            tracing::warn!(
                "no router answers at {}: waiting for one (Ctrl-C stops)",
                names.join(", ")
            );
            said = Some(tokio::time::Instant::now());
        }
        tokio::time::sleep(pause).await;
        pause = (pause * 2).min(WAITING_PAUSE_MAX);
    }
}

/// Waits for Ctrl-C, SIGTERM or the end of `duration`; says which.
pub async fn wait_for_stop(duration: Option<Duration>) -> &'static str {
    let timer = async {
        match duration {
            Some(d) => tokio::time::sleep(d).await,
            None => std::future::pending().await,
        }
    };
    let term = async {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{SignalKind, signal};
            match signal(SignalKind::terminate()) {
                Ok(mut s) => {
                    s.recv().await;
                }
                Err(_) => std::future::pending().await,
            }
        }
        #[cfg(not(unix))]
        std::future::pending::<()>().await;
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => "interrupted",
        () = term => "terminated",
        () = timer => "duration reached",
    }
}

/// The longest time a flag may give, s (a year): longer values are
/// refused rather than overflowing a timer.
pub const MAX_SECONDS: f64 = 365.0 * 24.0 * 3600.0;

/// A time from the command line, checked: finite, above 0 and at most
/// `max_s` seconds; the error names the flag.
pub fn seconds(flag: &str, value_s: f64, max_s: f64) -> Result<Duration> {
    if !(value_s.is_finite() && value_s > 0.0 && value_s <= max_s) {
        anyhow::bail!("{flag} {value_s}: must be a number of seconds above 0 and at most {max_s}");
    }
    Ok(Duration::from_secs_f64(value_s))
}

fn insert(config: &mut zenoh::Config, key: &str, json5: &str) -> Result<()> {
    // A password is never repeated in an error.
    let secret = key.contains("password");
    config
        .insert_json5(key, json5)
        .map_err(|e| {
            if secret {
                anyhow::anyhow!("not a valid value")
            } else {
                zerr(&e)
            }
        })
        .with_context(|| {
            let shown = if secret { "(hidden)" } else { json5 };
            format!("invalid Zenoh setting {key} = {shown}")
        })
}

fn endpoints(list: &[String]) -> Result<String> {
    Ok(serde_json::to_string(list)?)
}

impl TryFrom<&BusArgs> for zenoh::Config {
    type Error = anyhow::Error;

    fn try_from(args: &BusArgs) -> Result<Self> {
        let mut config = match &args.zenoh_config {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| zerr(&e))
                .with_context(|| format!("cannot read Zenoh configuration {}", path.display()))?,
            None => zenoh::Config::default(),
        };
        if let Some(role) = args.mode.or(args.user.as_ref().map(|_| Role::Client)) {
            insert(&mut config, "mode", &format!("\"{}\"", role.name()))?;
        }
        if let (Some(user), Some(file)) = (&args.user, &args.password_file) {
            let password = read_password(file)?;
            // Not through `insert`: its error would repeat the password.
            config
                .insert_json5("transport/auth/usrpwd/user", &serde_json::to_string(user)?)
                .and_then(|()| {
                    config.insert_json5(
                        "transport/auth/usrpwd/password",
                        &serde_json::to_string(&password)?,
                    )
                })
                .map_err(|_| anyhow::anyhow!("--user {user}: cannot set the Zenoh account"))?;
        }
        if !args.connect.is_empty() {
            insert(&mut config, "connect/endpoints", &endpoints(&args.connect)?)?;
        }
        if !args.listen.is_empty() {
            insert(&mut config, "listen/endpoints", &endpoints(&args.listen)?)?;
        }
        if args.no_multicast_scouting {
            insert(&mut config, "scouting/multicast/enabled", "false")?;
        }
        // Samples stamped by the session's clock (the twin's states, for
        // a late joiner's history by age and the recorder's publish time).
        insert(&mut config, "timestamping/enabled", "true")?;
        // No message of the bus comes near a mebibyte; a file's or a
        // flag's own limit stays.
        let max = config
            .get_json("transport/link/rx/max_message_size")
            .ok()
            .and_then(|v| v.parse::<u64>().ok());
        if max == Some(ZENOH_MAX_MESSAGE_BYTES) {
            insert(
                &mut config,
                "transport/link/rx/max_message_size",
                &MAX_MESSAGE_BYTES.to_string(),
            )?;
        }
        for setting in &args.cfg {
            let (key, value) = setting
                .split_once(':')
                .with_context(|| format!("--cfg {setting}: expected KEY:VALUE"))?;
            insert(&mut config, key, value)?;
        }
        Ok(config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args() -> BusArgs {
        BusArgs {
            unit: None,
            ..BusArgs::default()
        }
    }

    #[test]
    fn flags_become_zenoh_settings() {
        let a = BusArgs {
            mode: Some(Role::Client),
            connect: vec!["tcp/127.0.0.1:7447".into()],
            listen: vec!["tcp/127.0.0.1:0".into()],
            no_multicast_scouting: true,
            cfg: vec!["scouting/gossip/enabled:false".into()],
            ..args()
        };
        let c = zenoh::Config::try_from(&a).expect("valid flags");
        let get = |k: &str| c.get_json(k).expect(k);
        assert_eq!(get("mode"), "\"client\"");
        assert!(get("connect/endpoints").contains("tcp/127.0.0.1:7447"));
        assert!(get("listen/endpoints").contains("tcp/127.0.0.1:0"));
        assert_eq!(get("scouting/multicast/enabled"), "false");
        assert_eq!(get("scouting/gossip/enabled"), "false");
        assert_eq!(get("timestamping/enabled"), "true");
    }

    #[test]
    fn a_client_waits_on_the_endpoints_it_can_probe() {
        assert_eq!(
            probe_of("tcp/127.0.0.1:7447"),
            Some(Probe::Tcp("127.0.0.1:7447".into()))
        );
        assert_eq!(
            probe_of("tls/[::1]:7447?prio=1-7#iface=lo"),
            Some(Probe::Tcp("[::1]:7447".into()))
        );
        assert_eq!(
            probe_of("unixsock-stream//tmp/zenoh.sock"),
            Some(Probe::Unix("/tmp/zenoh.sock".into()))
        );
        assert_eq!(probe_of("udp/127.0.0.1:7447"), None);
        let config = |mode: Role, connect: &[&str]| {
            zenoh::Config::try_from(&BusArgs {
                mode: Some(mode),
                connect: connect.iter().map(|s| (*s).to_owned()).collect(),
                no_multicast_scouting: true,
                ..args()
            })
            .expect("valid flags")
        };
        let two = ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"];
        let waited: Vec<String> = awaited_routers(&config(Role::Client, &two))
            .into_iter()
            .map(|(n, _)| n)
            .collect();
        assert_eq!(waited, two);
        // A peer does not wait (Zenoh retries its endpoints itself), nor
        // a client with an endpoint that cannot be probed.
        assert!(awaited_routers(&config(Role::Peer, &two)).is_empty());
        assert!(
            awaited_routers(&config(
                Role::Client,
                &["tcp/127.0.0.1:1", "udp/127.0.0.1:2"]
            ))
            .is_empty()
        );
        // The list for clients of a mode-dependent one.
        let mut by_mode = config(Role::Client, &[]);
        by_mode
            .insert_json5(
                "connect/endpoints",
                r#"{router: ["tcp/127.0.0.1:3"], client: ["tcp/127.0.0.1:4"]}"#,
            )
            .expect("by mode");
        let waited: Vec<String> = awaited_routers(&by_mode)
            .into_iter()
            .map(|(n, _)| n)
            .collect();
        assert_eq!(waited, ["tcp/127.0.0.1:4"]);
    }

    /// A router on `endpoint`, in this process.
    async fn router(endpoint: &str) -> zenoh::Session {
        let config = zenoh::Config::try_from(&BusArgs {
            mode: Some(Role::Router),
            listen: vec![endpoint.to_owned()],
            no_multicast_scouting: true,
            ..args()
        })
        .expect("router flags");
        zenoh::open(config).await.expect("the router starts")
    }

    fn free_endpoint() -> String {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        format!("tcp/127.0.0.1:{port}")
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn a_client_started_before_its_router_waits_for_it() {
        let (down, later) = (free_endpoint(), free_endpoint());
        let client = zenoh::Config::try_from(&BusArgs {
            mode: Some(Role::Client),
            connect: vec![down, later.clone()],
            no_multicast_scouting: true,
            ..args()
        })
        .expect("client flags");
        let opening = tokio::spawn(open_session(client));
        // No router at either endpoint: Zenoh alone fails at once.
        tokio::time::sleep(Duration::from_secs(1)).await;
        assert!(!opening.is_finished(), "the client gave up");
        // The second endpoint's router comes: the client connects to it.
        let router = router(&later).await;
        let session = tokio::time::timeout(Duration::from_secs(60), opening)
            .await
            .expect("connected once the router came")
            .expect("the task ran")
            .expect("a session");
        let routers = session.info().routers_zid().await.count();
        assert_eq!(routers, 1, "connected to the router");
        session.close().await.expect("close");
        router.close().await.expect("close");
    }

    #[test]
    fn messages_are_capped_at_a_mebibyte_unless_a_setting_says() {
        let get = |a: &BusArgs| {
            zenoh::Config::try_from(a)
                .expect("valid flags")
                .get_json("transport/link/rx/max_message_size")
                .expect("set")
        };
        assert_eq!(get(&args()), "1048576");
        let wider = BusArgs {
            cfg: vec!["transport/link/rx/max_message_size:4194304".into()],
            ..args()
        };
        assert_eq!(get(&wider), "4194304");
    }

    #[test]
    fn times_from_flags_are_bounded_not_panics() {
        assert_eq!(
            seconds("--duration", 1.5, MAX_SECONDS).expect("valid"),
            Duration::from_millis(1500)
        );
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e30] {
            let e = seconds("--duration", bad, MAX_SECONDS).expect_err("refused");
            assert!(e.to_string().starts_with("--duration"), "{e}");
        }
    }

    #[test]
    fn bad_flags_are_errors_not_panics() {
        let bad_endpoint = BusArgs {
            connect: vec!["nonsense".into()],
            ..args()
        };
        assert!(zenoh::Config::try_from(&bad_endpoint).is_err());
        let bad_cfg = BusArgs {
            cfg: vec!["no-colon".into()],
            ..args()
        };
        let e = zenoh::Config::try_from(&bad_cfg).expect_err("no colon");
        assert!(e.to_string().contains("KEY:VALUE"), "{e}");
        let missing = BusArgs {
            zenoh_config: Some("/nonexistent/zenoh.json5".into()),
            ..args()
        };
        assert!(zenoh::Config::try_from(&missing).is_err());
        let unit = BusArgs {
            unit: Some("a/b".into()),
            ..args()
        };
        assert!(unit.keys().is_err());
    }
}
