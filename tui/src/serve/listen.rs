//! The accept loop of `laser serve --ssh`. A connection that has not
//! logged in yet costs a descriptor and memory and proves nothing, so
//! such connections are capped, in all and per client address (as
//! OpenSSH's `MaxStartups`), and each has a grace time to log in (banner,
//! key exchange and authentication, as `LoginGraceTime`). Running out of
//! descriptors, or a connection aborted before it was accepted, pauses
//! accepting for a moment instead of ending the server.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use russh::keys::ssh_key::PrivateKey;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{oneshot, watch};

use super::session::Conn;
use super::shared::Shared;
use super::startups::{Full, Pending, Startup, Startups};

/// Ends a running server: every session is told why and closed.
#[derive(Debug)]
pub struct Stop(watch::Sender<Option<String>>);

impl Default for Stop {
    fn default() -> Self {
        Self(watch::channel(None).0)
    }
}

impl Stop {
    /// Stops the server and its sessions, saying `reason` to each client.
    pub fn shutdown(&self, reason: impl Into<String>) {
        self.0.send_replace(Some(reason.into()));
    }

    fn watch(&self) -> watch::Receiver<Option<String>> {
        self.0.subscribe()
    }
}

/// Waits until `stop` says to stop: why.
async fn stopped(stop: &mut watch::Receiver<Option<String>>) -> String {
    match stop.wait_for(Option::is_some).await {
        Ok(reason) => reason.clone().unwrap_or_default(),
        Err(_) => "the server stopped".to_owned(),
    }
}

/// A warning said at most every 10 s, with how many were left unsaid
/// (a flood would otherwise fill the log).
#[derive(Default)]
struct Sparse {
    last: Option<Instant>,
    unsaid: u64,
}

impl Sparse {
    fn warn(&mut self, what: impl FnOnce() -> String) {
        let now = Instant::now();
        if self
            .last
            .is_some_and(|t| now.duration_since(t) < Duration::from_secs(10))
        {
            self.unsaid += 1;
            return;
        }
        let more = match self.unsaid {
            0 => String::new(),
            n => format!(" ({n} more like it since the last)"),
        };
        tracing::warn!("{}{more}", what());
        self.last = Some(now);
        self.unsaid = 0;
    }
}

/// An accept error that passes: out of descriptors or buffers, or a
/// connection aborted before it was taken.
fn passing(e: &std::io::Error) -> bool {
    use std::io::ErrorKind as K;
    if matches!(
        e.kind(),
        K::ConnectionAborted | K::ConnectionReset | K::Interrupted | K::WouldBlock | K::OutOfMemory
    ) {
        return true;
    }
    #[cfg(unix)]
    {
        use nix::errno::Errno;
        let passing = [
            Errno::EMFILE,
            Errno::ENFILE,
            Errno::ENOBUFS,
            Errno::ENOMEM,
            Errno::EPROTO,
            Errno::EPERM,
        ];
        e.raw_os_error()
            .is_some_and(|n| passing.contains(&Errno::from_raw(n)))
    }
    #[cfg(not(unix))]
    false
}

/// The longest pause after a failed accept.
const MAX_PAUSE: Duration = Duration::from_secs(1);

/// Serves dashboards on `listener` until `stop` says to: each connection
/// in a task of its own.
pub async fn serve(
    shared: Arc<Shared>,
    key: PrivateKey,
    listener: &TcpListener,
    stop: &Stop,
) -> Result<()> {
    let config = Arc::new(super::ssh_config(key));
    let startups = Arc::new(Startups::default());
    let (mut refused, mut failed) = (Sparse::default(), Sparse::default());
    let mut pause = Duration::ZERO;
    let mut stopping = stop.watch();
    loop {
        let accepted = tokio::select! {
            a = listener.accept() => a,
            _ = stopped(&mut stopping) => return Ok(()),
        };
        match accepted {
            Ok((stream, peer)) => {
                pause = Duration::ZERO;
                let ip = peer.ip().to_canonical();
                match startups.begin(ip, &shared.limits) {
                    Ok(startup) => {
                        tokio::spawn(connection(
                            shared.clone(),
                            config.clone(),
                            stream,
                            peer,
                            startup,
                            stop.watch(),
                        ));
                    }
                    Err(full) => {
                        drop(stream);
                        refused.warn(|| match full {
                            Full::All(n) => format!(
                                "closed a connection from {ip}: {n} connections are not logged \
                                 in yet (--max-startups {n})"
                            ),
                            Full::Address(n) => format!(
                                "closed a connection from {ip}: {n} connections from there are \
                                 not logged in yet (--max-startups-per-ip {n})"
                            ),
                        });
                    }
                }
            }
            Err(e) if passing(&e) => {
                pause = (pause * 2).clamp(Duration::from_millis(10), MAX_PAUSE);
                failed.warn(|| {
                    format!(
                        "cannot accept a connection: {e}; trying again in {} ms",
                        pause.as_millis()
                    )
                });
                tokio::select! {
                    () = tokio::time::sleep(pause) => {}
                    _ = stopped(&mut stopping) => return Ok(()),
                }
            }
            Err(e) => return Err(e).context("cannot accept connections"),
        }
    }
}

/// How long a session told to stop has to say goodbye.
const GOODBYE: Duration = Duration::from_secs(2);

/// One connection, from its banner to its end: closed when it does not
/// log in within the grace time, or when the server stops.
async fn connection(
    shared: Arc<Shared>,
    config: Arc<russh::server::Config>,
    stream: TcpStream,
    peer: SocketAddr,
    startup: Startup,
    mut stop: watch::Receiver<Option<String>>,
) {
    let _ = stream.set_nodelay(true);
    let grace = shared.limits.login_grace;
    let deadline = tokio::time::Instant::now() + grace;
    let too_late = || {
        tracing::info!(
            "closed the connection from {peer}: no login within {} s",
            grace.as_secs_f64()
        );
    };
    let (logged_in, mut in_time) = oneshot::channel();
    let handler = Conn::new(shared, Some(peer)).pending(Pending::new(startup, logged_in));
    let started = tokio::select! {
        s = russh::server::start_stream(config, stream, handler) => s,
        () = tokio::time::sleep_until(deadline) => return too_late(),
        _ = stopped(&mut stop) => return,
    };
    let (handle, session) = match started {
        Ok(s) => s,
        Err(e) => return report(&e, peer),
    };
    tokio::pin!(session);
    let mut waiting = true;
    let ended = loop {
        tokio::select! {
            r = &mut session => break r,
            _ = &mut in_time, if waiting => waiting = false,
            () = tokio::time::sleep_until(deadline), if waiting => return too_late(),
            reason = stopped(&mut stop) => {
                // The goodbye goes out as the session runs.
                tokio::spawn(async move {
                    let _ = handle
                        .disconnect(russh::Disconnect::ByApplication, reason, String::new())
                        .await;
                });
                break tokio::time::timeout(GOODBYE, &mut session)
                    .await
                    .unwrap_or(Ok(()));
            }
        }
    };
    if let Err(e) = ended {
        report(&e, peer);
    }
}

/// A session's error, unless it is only a client going: a port probe, a
/// refused key, a closed terminal, a dropped link.
fn report(error: &anyhow::Error, peer: SocketAddr) {
    use std::io::ErrorKind as K;
    match error.downcast_ref::<russh::Error>() {
        Some(russh::Error::Disconnect | russh::Error::HUP) => {}
        Some(russh::Error::IO(e))
            if matches!(
                e.kind(),
                K::UnexpectedEof | K::ConnectionReset | K::BrokenPipe | K::ConnectionAborted
            ) => {}
        Some(russh::Error::KeepaliveTimeout | russh::Error::InactivityTimeout) => {
            tracing::info!("closed the connection from {peer}: it stopped answering");
        }
        _ => tracing::warn!("the connection from {peer} ended on an error: {error:#}"),
    }
}

/// Raises this process's soft limit on open files to its hard limit: a
/// server's connections each take one (and the soft limit is often 1024).
pub fn raise_open_files_limit() {
    #[cfg(unix)]
    {
        use nix::sys::resource::{Resource, getrlimit, setrlimit};
        match getrlimit(Resource::RLIMIT_NOFILE) {
            Ok((soft, hard)) if soft < hard => {
                if let Err(e) = setrlimit(Resource::RLIMIT_NOFILE, hard, hard) {
                    tracing::warn!(
                        "cannot raise the limit on open files from {soft} to {hard}: {e}"
                    );
                } else {
                    tracing::debug!("open files: at most {hard} (was {soft})");
                }
            }
            Ok(_) => {}
            Err(e) => tracing::warn!("cannot read the limit on open files: {e}"),
        }
    }
}
