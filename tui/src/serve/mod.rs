//! `laser serve --ssh`: a built-in SSH server where each connection gets
//! its own dashboard on one shared twin (embedded, or `--unit` on the
//! bus). Public keys only, from an OpenSSH `authorized_keys` file re-read
//! at each login; the key's comment is the person's name, its SHA-256
//! fingerprint their identity for the gain lock and the change log.

pub mod bench;
pub mod client;
mod dashboard;
pub mod files;
pub mod input;
pub mod listen;
pub mod session;
mod shared;
mod startups;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use laser_kit::ConfigArgs;
use laser_kit::connect::{self, BusArgs};
use russh::keys::ssh_key::{HashAlg, PrivateKey};
use russh::{MethodKind, MethodSet};

use crate::dashboard::LookArgs;
pub use files::host_key;
pub use listen::{Stop, serve};
pub use shared::{Limits, Shared};

/// Where `laser serve --ssh` listens when no address is given: this
/// machine only.
pub const DEFAULT_ADDR: &str = "127.0.0.1:2222";

/// Arguments of `laser serve`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Serve dashboards over SSH on ADDR (host:port) [default:
    /// 127.0.0.1:2222, this machine only].
    #[arg(
        long,
        value_name = "ADDR",
        num_args = 0..=1,
        default_missing_value = DEFAULT_ADDR,
        required = true
    )]
    pub ssh: Option<String>,
    /// The OpenSSH `authorized_keys` file of the people who may log in
    /// (re-read at each login; the comment is the name shown). Required.
    #[arg(long, value_name = "FILE")]
    pub authorized_keys: Option<PathBuf>,
    /// The server's host key (OpenSSH format); created (0600) when
    /// missing [default: ~/.local/state/laser/ssh_host_ed25519_key].
    #[arg(long, value_name = "FILE")]
    pub host_key: Option<PathBuf>,
    /// How to reach the bus. With `--unit`, the dashboards watch that
    /// unit's twin on the bus; without, an embedded twin runs here.
    #[command(flatten)]
    pub bus: BusArgs,
    /// The embedded twin's parameter file.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// How the dashboards look (per session: `--fps` caps each one's
    /// frames).
    #[command(flatten)]
    pub look: LookArgs,
    /// How long the embedded twin's gain lock lasts without a change, s.
    #[arg(
        long,
        value_name = "S",
        default_value_t = twin_node::Setup::default().lock_idle.as_secs_f64(),
        allow_negative_numbers = true
    )]
    pub lock_idle: f64,
    /// Keep every session on this server's unit: the fleet view lists the
    /// others but Enter does not switch (an SSH key then commands one
    /// unit, whatever the server's Zenoh account may reach).
    #[arg(long)]
    pub one_unit: bool,
    /// Stop after this many seconds (default: until Ctrl-C or SIGTERM).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// How long a connection has to log in (banner, key exchange and
    /// key), s; it is closed after.
    #[arg(
        long,
        value_name = "S",
        default_value_t = Limits::default().login_grace.as_secs_f64(),
        allow_negative_numbers = true
    )]
    pub login_grace_s: f64,
    /// Connections not logged in yet, at most, in all: more are closed
    /// at once.
    #[arg(long, value_name = "N", default_value_t = Limits::default().max_startups,
          value_parser = at_least_one)]
    pub max_startups: usize,
    /// The same, from one client address.
    #[arg(long, value_name = "N", default_value_t = Limits::default().max_startups_per_ip,
          value_parser = at_least_one)]
    pub max_startups_per_ip: usize,
    /// Dashboards at once, at most, in all (4 per connection).
    #[arg(long, value_name = "N", default_value_t = Limits::default().max_dashboards,
          value_parser = at_least_one)]
    pub max_dashboards: usize,
}

/// A count of at least 1, from the command line.
fn at_least_one(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err("expected a whole number, at least 1".to_owned()),
    }
}

/// The default host key's path.
fn default_host_key() -> PathBuf {
    let state = std::env::var_os("XDG_STATE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/state")))
        .unwrap_or_else(|| PathBuf::from("."));
    state.join("laser/ssh_host_ed25519_key")
}

/// The SSH server's settings: public keys only.
pub fn ssh_config(key: PrivateKey) -> russh::server::Config {
    russh::server::Config {
        keys: vec![key],
        methods: MethodSet::from(&[MethodKind::PublicKey][..]),
        auth_rejection_time: Duration::from_millis(300),
        auth_rejection_time_initial: Some(Duration::ZERO),
        inactivity_timeout: Some(Duration::from_secs(3600)),
        keepalive_interval: Some(Duration::from_secs(30)),
        nodelay: true,
        ..russh::server::Config::default()
    }
}

/// Runs `laser serve` until Ctrl-C, SIGTERM or `--duration`; every
/// session's status line shows the warnings and errors of `log`.
pub fn run(args: &Args, log: Option<laser_kit::log::Feed>) -> Result<()> {
    let addr = args.ssh.as_deref().unwrap_or(DEFAULT_ADDR);
    listen::raise_open_files_limit();
    let (authorized, count) = files::authorized_keys(args.authorized_keys.as_deref())?;
    let host_key_path = args.host_key.clone().unwrap_or_else(default_host_key);
    let key = host_key(&host_key_path)?;
    let fingerprint = key.public_key().fingerprint(HashAlg::Sha256);
    let embedded = args.bus.unit.is_none();
    // With no bus flag, the embedded twin is on no network at all (no
    // port, no scouting): the SSH logins are the only way in. Its
    // dashboards share the process's Zenoh session.
    let private = embedded
        && args.bus.mode.is_none()
        && args.bus.connect.is_empty()
        && args.bus.listen.is_empty()
        && args.bus.zenoh_config.is_none()
        && args.bus.cfg.is_empty()
        && args.bus.user.is_none();
    let mut bus = args.bus.clone();
    if private {
        bus.cfg = vec!["listen/endpoints:[]".into()];
        bus.no_multicast_scouting = true;
    }
    let limits = Limits {
        login_grace: connect::seconds("--login-grace-s", args.login_grace_s, 3600.0)?,
        max_startups: args.max_startups,
        max_startups_per_ip: args.max_startups_per_ip,
        max_dashboards: args.max_dashboards,
    };
    let keys = args.bus.keys()?;
    let config = if embedded {
        Some(args.config.load()?)
    } else {
        None
    };
    let mut options = args.look.options(&args.bus)?;
    options.who = None;
    options.switch_units = !args.one_unit;
    options.log = log;
    let lock_idle = connect::seconds("--lock-idle", args.lock_idle, connect::MAX_SECONDS)?;
    let duration = args
        .duration
        .map(|d| connect::seconds("--duration", d, connect::MAX_SECONDS))
        .transpose()?;
    connect::runtime()?.block_on(async {
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .with_context(|| format!("--ssh {addr}: cannot listen there"))?;
        let session = bus.open().await?;
        let twin = match config {
            Some(config) => Some(twin_node::start_model(
                session.clone(),
                &keys,
                config,
                twin_node::Setup {
                    model: args.config.model(),
                    lock_idle,
                    ..twin_node::Setup::default()
                },
            )?),
            None => None,
        };
        let shared = Arc::new(Shared {
            limits,
            ..Shared::new(session.clone(), keys.clone(), options, authorized.clone())
        });
        let local = listener
            .local_addr()
            .map_or(addr.to_owned(), |a| a.to_string());
        tracing::info!(
            "SSH on {local} (host key {fingerprint}), {count} keys in {}, \
             the twin of {} {}",
            authorized.display(),
            keys.unit(),
            if embedded { "(embedded)" } else { "on the bus" }
        );
        if private {
            tracing::info!(
                "the twin is on no network (give -l, -e or a router's client \
                 configuration to share it)"
            );
        }
        if !listener.local_addr().is_ok_and(|a| a.ip().is_loopback()) {
            tracing::warn!(
                "listening beyond this machine: anyone who reaches {local} may try a key"
            );
        }
        let stop = Stop::default();
        tokio::select! {
            done = serve(shared, key, &listener, &stop) => done.context("the SSH server stopped")?,
            reason = connect::wait_for_stop(duration) => {
                tracing::info!("{reason}, stopping");
                stop.shutdown(reason);
            }
        }
        if let Some(twin) = twin {
            tokio::task::spawn_blocking(move || twin.stop()).await??;
        } else {
            session.close().await.map_err(|e| connect::zerr(&e))?;
        }
        Ok(())
    })
}
