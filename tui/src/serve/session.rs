//! One SSH connection: public-key authentication against the
//! authorized-keys file (re-read at each login), and per shell channel a
//! dashboard of its own on the shared twin. Everything else a client may
//! ask for (commands, subsystems such as sftp, forwarding, environment
//! variables) is refused at once, and said in the log.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;

use anyhow::Result;
use crossterm::event::Event;
use futures::channel::mpsc;
use laser_bus::lock::Who;
use russh::keys::ssh_key::{AuthorizedKeys, HashAlg, PublicKey};
use russh::server::{Auth, ChannelOpenHandle, Handler, Msg, Session, VerifiedPublicKey};
use russh::{Channel, ChannelId, ChannelOpenFailure};
use tokio::sync::watch;

use super::dashboard::{Slot, dashboard};
use super::input::Decoder;
use super::shared::{Shared, elapsed, plural};
use super::startups::Pending;

/// Key events queued for one dashboard, at most (more are dropped: a
/// client typing faster than the screen reads).
const INPUT_QUEUE: usize = 256;

/// Dashboards one connection may open at once.
const SHELLS_PER_CONNECTION: usize = 4;

/// Channels one connection may have open at once.
pub const CHANNELS_PER_CONNECTION: usize = 8;

/// The largest terminal drawn, columns and rows (a bigger one is drawn
/// in its top left corner).
const MAX_SIZE: (u32, u32) = (400, 200);

/// Characters of a key's fingerprint in the name of a key without a
/// comment (`key SHA256:` and 12 of its base64).
const FINGERPRINT_IN_NAME: usize = "SHA256:".len() + 12;

/// The person behind `key`, if `authorized_keys` lists it: the entry's
/// comment (else `key SHA256:…`, never what the client says) and the
/// key's SHA-256 fingerprint. An error for a key whose line cannot be
/// honoured, or a file that cannot be trusted.
pub fn authorize(
    authorized_keys: &Path,
    key: &PublicKey,
    peer: Option<SocketAddr>,
) -> Result<Option<Who>, String> {
    if let Some(why) = super::files::untrusted(authorized_keys) {
        return Err(why);
    }
    let entries = AuthorizedKeys::read_file(authorized_keys)
        .map_err(|e| format!("cannot read {}: {e}", authorized_keys.display()))?;
    let Some(entry) = entries
        .iter()
        .find(|e| e.public_key().key_data() == key.key_data())
    else {
        return Ok(None);
    };
    // `from=`, `command=`, `restrict`, `expiry-time`...: not enforced
    // here, so such a key is refused rather than given more than it says.
    if !entry.config_opts().is_empty() {
        return Err(format!(
            "its line in {} has options ({}), which laser serve does not enforce: give it a \
             line without options",
            authorized_keys.display(),
            entry.config_opts().iter().collect::<Vec<_>>().join(",")
        ));
    }
    let id = key.fingerprint(HashAlg::Sha256).to_string();
    let comment = entry.public_key().comment().as_str_lossy().trim();
    let name = if comment.is_empty() {
        let short: String = id.chars().take(FINGERPRINT_IN_NAME).collect();
        format!("key {short}…")
    } else {
        comment.to_owned()
    };
    let from = peer.map_or_else(|| "ssh".to_owned(), |p| format!("ssh {p}"));
    Ok(Some(
        Who {
            name,
            id,
            from,
            ..Who::anonymous()
        }
        .cleaned(),
    ))
}

/// A channel of this connection.
struct Chan {
    /// Its terminal's size, the last the client gave.
    size: watch::Sender<(u16, u16)>,
    decoder: Decoder,
    /// Where its dashboard reads keys (none before the shell starts or
    /// after it ended).
    input: Option<mpsc::Sender<std::io::Result<Event>>>,
}

/// One connection's handler; dropped when the client goes, which ends
/// its dashboards (and gives their lock back).
pub struct Conn {
    /// What the connections share.
    pub shared: Arc<Shared>,
    /// Where the client connects from.
    pub peer: Option<SocketAddr>,
    who: Option<Who>,
    /// Its place among the connections not logged in yet, until it is.
    pending: Option<Pending>,
    /// When it logged in.
    since: Instant,
    /// Dashboards it opened.
    dashboards: usize,
    channels: HashMap<ChannelId, Chan>,
}

impl Conn {
    /// A connection from `peer`, not yet authenticated.
    #[must_use]
    pub fn new(shared: Arc<Shared>, peer: Option<SocketAddr>) -> Self {
        Self {
            shared,
            peer,
            who: None,
            pending: None,
            since: Instant::now(),
            dashboards: 0,
            channels: HashMap::new(),
        }
    }

    /// The same, holding `pending` until it logs in.
    #[must_use]
    pub fn pending(mut self, pending: Pending) -> Self {
        self.pending = Some(pending);
        self
    }

    fn send(&mut self, channel: ChannelId, event: Event) {
        if let Some(tx) = self
            .channels
            .get_mut(&channel)
            .and_then(|c| c.input.as_mut())
        {
            // Full: the dashboard is behind; the key is dropped.
            let _ = tx.try_send(Ok(event));
        }
    }

    /// Who asks, for the log.
    fn name(&self) -> &str {
        self.who
            .as_ref()
            .map_or("a client not logged in", |w| &w.name)
    }

    fn peer(&self) -> String {
        self.peer.map_or_else(|| "?".into(), |p| p.to_string())
    }

    /// Refuses a request on `channel`, saying so in the log.
    fn refuse(&self, channel: ChannelId, what: &str, session: &mut Session) -> Result<()> {
        tracing::info!("refused {}'s {what}", self.name());
        session.channel_failure(channel)?;
        Ok(())
    }
}

impl Drop for Conn {
    fn drop(&mut self) {
        if let Some(who) = &self.who
            && self.shared.log_logins
        {
            tracing::info!(
                "{} left after {} with {} ({}, {})",
                who.name,
                elapsed(self.since.elapsed()),
                plural(self.dashboards, "dashboard"),
                who.id,
                who.from
            );
        }
    }
}

/// Bytes a client chose, shown in the log: escaped, and cut.
fn shown(text: &str) -> String {
    let cut: String = text.chars().take(40).collect();
    format!("{cut:?}")
}

impl Handler for Conn {
    type Error = anyhow::Error;

    async fn auth_publickey(
        &mut self,
        _user: &str,
        key: VerifiedPublicKey<'_>,
    ) -> Result<Auth, Self::Error> {
        let fingerprint = key.public_key.fingerprint(HashAlg::Sha256);
        match authorize(&self.shared.authorized_keys, key.public_key, self.peer) {
            Ok(Some(who)) => {
                if self.shared.log_logins {
                    tracing::info!("{} ({}) logged in from {}", who.name, who.id, who.from);
                }
                self.who = Some(who);
                self.since = Instant::now();
                if let Some(p) = self.pending.take() {
                    p.logged_in();
                }
                Ok(Auth::Accept)
            }
            Ok(None) => {
                // Info, not a warning: a client tries each of its keys.
                if self.shared.log_logins {
                    tracing::info!(
                        "refused a key not in {} ({fingerprint}) from {}",
                        self.shared.authorized_keys.display(),
                        self.peer()
                    );
                }
                Ok(Auth::reject())
            }
            Err(why) => {
                tracing::warn!("refused the key {fingerprint} from {}: {why}", self.peer());
                Ok(Auth::reject())
            }
        }
    }

    async fn channel_open_session(
        &mut self,
        channel: Channel<Msg>,
        reply: ChannelOpenHandle,
        _session: &mut Session,
    ) -> Result<(), Self::Error> {
        if self.who.is_none() {
            reply
                .reject(ChannelOpenFailure::AdministrativelyProhibited)
                .await;
            return Ok(());
        }
        if self.channels.len() >= CHANNELS_PER_CONNECTION {
            tracing::info!(
                "refused {}'s channel: {CHANNELS_PER_CONNECTION} are open on its connection",
                self.name()
            );
            reply.reject(ChannelOpenFailure::ResourceShortage).await;
            return Ok(());
        }
        // The channel object is not kept: its messages come to this
        // handler, and an unread one would stall the session.
        self.channels.insert(
            channel.id(),
            Chan {
                size: watch::channel((80, 24)).0,
                decoder: Decoder::default(),
                input: None,
            },
        );
        reply.accept().await;
        Ok(())
    }

    async fn pty_request(
        &mut self,
        channel: ChannelId,
        _term: &str,
        col_width: u32,
        row_height: u32,
        _pix_width: u32,
        _pix_height: u32,
        _modes: &[(russh::Pty, u32)],
        session: &mut Session,
    ) -> Result<(), Self::Error> {
        if let Some(c) = self.channels.get_mut(&channel) {
            c.size.send_replace(clamp_size(col_width, row_height));
        }
        session.channel_success(channel)?;
        Ok(())
    }

    async fn shell_request(
        &mut self,
        channel: ChannelId,
        session: &mut Session,
    ) -> Result<(), Self::Error> {
        let Some(who) = self.who.clone() else {
            session.channel_failure(channel)?;
            return Ok(());
        };
        let open = self.channels.values().filter(|c| c.input.is_some()).count();
        let Some(chan) = self.channels.get_mut(&channel) else {
            session.channel_failure(channel)?;
            return Ok(());
        };
        if chan.input.is_some() || open >= SHELLS_PER_CONNECTION {
            session.channel_failure(channel)?;
            return Ok(());
        }
        // The place is taken here, before the next request is read: two
        // connections asking at once never both get the last one.
        let Some(slot) = Slot::take(&self.shared) else {
            tracing::warn!(
                "{} dashboards already run: {} refused",
                self.shared.limits.max_dashboards,
                who.name
            );
            session.channel_failure(channel)?;
            return Ok(());
        };
        // A failure here drops the slot: the place is given back.
        session.channel_success(channel)?;
        let (tx, rx) = mpsc::channel(INPUT_QUEUE);
        chan.input = Some(tx);
        let sizes = chan.size.subscribe();
        let size = *sizes.borrow();
        self.dashboards += 1;
        tracing::info!(
            "{}'s dashboard opened ({}x{}), {} running",
            who.name,
            size.0,
            size.1,
            self.shared.running.load(Ordering::Acquire)
        );
        tokio::spawn(dashboard(slot, who, session.handle(), channel, sizes, rx));
        Ok(())
    }

    async fn exec_request(
        &mut self,
        channel: ChannelId,
        _data: &[u8],
        session: &mut Session,
    ) -> Result<(), Self::Error> {
        // A dashboard only: no commands.
        self.refuse(
            channel,
            "command: laser serve runs dashboards only",
            session,
        )
    }

    async fn subsystem_request(
        &mut self,
        channel: ChannelId,
        name: &str,
        session: &mut Session,
    ) -> Result<(), Self::Error> {
        self.refuse(channel, &format!("subsystem {}", shown(name)), session)
    }

    async fn x11_request(
        &mut self,
        channel: ChannelId,
        _single_connection: bool,
        _x11_auth_protocol: &str,
        _x11_auth_cookie: &str,
        _x11_screen_number: u32,
        session: &mut Session,
    ) -> Result<(), Self::Error> {
        self.refuse(channel, "X11 forwarding", session)
    }

    async fn agent_request(
        &mut self,
        _channel: ChannelId,
        _session: &mut Session,
    ) -> Result<bool, Self::Error> {
        // False: russh answers with a failure.
        tracing::info!("refused {}'s agent forwarding", self.name());
        Ok(false)
    }

    async fn env_request(
        &mut self,
        channel: ChannelId,
        _variable_name: &str,
        _variable_value: &str,
        session: &mut Session,
    ) -> Result<(), Self::Error> {
        // Not logged: OpenSSH sends LANG and LC_* at every login.
        session.channel_failure(channel)?;
        Ok(())
    }

    async fn channel_open_direct_tcpip(
        &mut self,
        _channel: Channel<Msg>,
        host_to_connect: &str,
        port_to_connect: u32,
        _originator_address: &str,
        _originator_port: u32,
        reply: ChannelOpenHandle,
        _session: &mut Session,
    ) -> Result<(), Self::Error> {
        tracing::info!(
            "refused {}'s forwarding to {}:{port_to_connect}",
            self.name(),
            shown(host_to_connect).trim_matches('"')
        );
        reply
            .reject(ChannelOpenFailure::AdministrativelyProhibited)
            .await;
        Ok(())
    }

    async fn channel_open_direct_streamlocal(
        &mut self,
        _channel: Channel<Msg>,
        socket_path: &str,
        reply: ChannelOpenHandle,
        _session: &mut Session,
    ) -> Result<(), Self::Error> {
        tracing::info!(
            "refused {}'s forwarding to the socket {}",
            self.name(),
            shown(socket_path)
        );
        reply
            .reject(ChannelOpenFailure::AdministrativelyProhibited)
            .await;
        Ok(())
    }

    async fn tcpip_forward(
        &mut self,
        address: &str,
        port: &mut u32,
        _session: &mut Session,
    ) -> Result<bool, Self::Error> {
        tracing::info!(
            "refused {}'s remote forwarding of {}:{port}",
            self.name(),
            shown(address).trim_matches('"')
        );
        Ok(false)
    }

    async fn streamlocal_forward(
        &mut self,
        socket_path: &str,
        _session: &mut Session,
    ) -> Result<bool, Self::Error> {
        tracing::info!(
            "refused {}'s remote forwarding of the socket {}",
            self.name(),
            shown(socket_path)
        );
        Ok(false)
    }

    async fn data(
        &mut self,
        channel: ChannelId,
        data: &[u8],
        _session: &mut Session,
    ) -> Result<(), Self::Error> {
        let events = match self.channels.get_mut(&channel) {
            Some(c) => c.decoder.feed(data),
            None => return Ok(()),
        };
        for e in events {
            self.send(channel, e);
        }
        Ok(())
    }

    async fn window_change_request(
        &mut self,
        channel: ChannelId,
        col_width: u32,
        row_height: u32,
        _pix_width: u32,
        _pix_height: u32,
        _session: &mut Session,
    ) -> Result<(), Self::Error> {
        // Only the last size is kept, and the dashboard draws it at its
        // next frame: a storm of changes costs one redraw.
        if let Some(c) = self.channels.get_mut(&channel) {
            c.size.send_replace(clamp_size(col_width, row_height));
        }
        Ok(())
    }

    async fn channel_eof(
        &mut self,
        channel: ChannelId,
        _session: &mut Session,
    ) -> Result<(), Self::Error> {
        // No more keys: that dashboard ends.
        if let Some(c) = self.channels.get_mut(&channel) {
            c.input = None;
        }
        Ok(())
    }

    async fn channel_close(
        &mut self,
        channel: ChannelId,
        _session: &mut Session,
    ) -> Result<(), Self::Error> {
        self.channels.remove(&channel);
        Ok(())
    }
}

/// A terminal size from a client, in the range a dashboard can draw.
fn clamp_size(cols: u32, rows: u32) -> (u16, u16) {
    let c = u16::try_from(cols.clamp(1, MAX_SIZE.0)).unwrap_or(80);
    let r = u16::try_from(rows.clamp(1, MAX_SIZE.1)).unwrap_or(24);
    (c, r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_a_client_chose_is_escaped_in_the_log() {
        assert_eq!(shown("sftp\u{1b}[2J"), "\"sftp\\u{1b}[2J\"");
    }
}
