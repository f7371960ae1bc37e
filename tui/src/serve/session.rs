//! One SSH connection: public-key authentication against the
//! authorized-keys file (re-read at each login), and per shell channel a
//! dashboard of its own on the shared twin, drawn into the channel at a
//! capped rate.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

use anyhow::Result;
use crossterm::event::Event;
use futures::channel::mpsc;
use laser_bus::Keys;
use laser_bus::lock::Who;
use ratatui::backend::CrosstermBackend;
use ratatui::layout::Rect;
use ratatui::{Terminal, TerminalOptions, Viewport};
use russh::keys::ssh_key::{AuthorizedKeys, HashAlg, PublicKey};
use russh::server::{Auth, ChannelOpenHandle, Handle, Handler, Msg, Session, VerifiedPublicKey};
use russh::{Channel, ChannelId};

use super::input::Decoder;
use crate::{Options, Screen};

/// What every connection shares: the bus, the unit, how dashboards look,
/// where the keys are, and the counts `laser bench` reads.
pub struct Shared {
    /// The bus every dashboard uses.
    pub session: zenoh::Session,
    /// The unit they watch.
    pub keys: Keys,
    /// How they look (each gets its own author).
    pub options: Options,
    /// The OpenSSH `authorized_keys` file, read at each login.
    pub authorized_keys: std::path::PathBuf,
    /// Dashboards running now.
    pub running: AtomicUsize,
    /// Bytes sent to every client so far.
    pub bytes_sent: AtomicU64,
    /// Frames sent so far.
    pub frames_sent: AtomicU64,
    /// Log each login and each key refused.
    pub log_logins: bool,
}

/// Key events queued for one dashboard, at most (more are dropped: a
/// client typing faster than the screen reads).
const INPUT_QUEUE: usize = 256;

/// Dashboards one connection may open at once.
const SHELLS_PER_CONNECTION: usize = 4;

/// Dashboards the server runs at once.
pub const MAX_DASHBOARDS: usize = 64;

/// The largest terminal drawn, columns and rows (a bigger one is drawn
/// in its top left corner).
const MAX_SIZE: (u32, u32) = (400, 200);

/// Bytes that give a client's terminal back: the main screen, the cursor.
const RESTORE: &[u8] = b"\x1b[?1049l\x1b[?25h\x1b[0m";

/// The person behind `key`, if `authorized_keys` lists it: the entry's
/// comment (else the SSH user name) and the key's SHA-256 fingerprint.
pub fn authorize(
    authorized_keys: &Path,
    user: &str,
    key: &PublicKey,
    peer: Option<SocketAddr>,
) -> Result<Option<Who>, String> {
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
            "the key's line in {} has options ({}), which laser serve does not enforce: give it \
             a line without options",
            authorized_keys.display(),
            entry.config_opts().iter().collect::<Vec<_>>().join(",")
        ));
    }
    let comment = entry.public_key().comment().as_str_lossy().trim();
    let name = if comment.is_empty() { user } else { comment };
    let from = peer.map_or_else(|| "ssh".to_owned(), |p| format!("ssh {p}"));
    Ok(Some(
        Who {
            name: name.to_owned(),
            id: key.fingerprint(HashAlg::Sha256).to_string(),
            from,
            ..Who::anonymous()
        }
        .cleaned(),
    ))
}

/// A channel of this connection.
struct Chan {
    size: (u16, u16),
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
            channels: HashMap::new(),
        }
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
}

impl Handler for Conn {
    type Error = anyhow::Error;

    async fn auth_publickey(
        &mut self,
        user: &str,
        key: VerifiedPublicKey<'_>,
    ) -> Result<Auth, Self::Error> {
        match authorize(
            &self.shared.authorized_keys,
            user,
            key.public_key,
            self.peer,
        ) {
            Ok(Some(who)) => {
                if self.shared.log_logins {
                    tracing::info!("{} ({}) logged in from {}", who.name, who.id, who.from);
                }
                self.who = Some(who);
                Ok(Auth::Accept)
            }
            Ok(None) => {
                // Info, not a warning: a client tries each of its keys.
                if self.shared.log_logins {
                    tracing::info!(
                        "refused a key not in {} ({}) from {}",
                        self.shared.authorized_keys.display(),
                        key.public_key.fingerprint(HashAlg::Sha256),
                        self.peer.map_or_else(|| "?".into(), |p| p.to_string())
                    );
                }
                Ok(Auth::reject())
            }
            Err(why) => {
                tracing::warn!("{why}; login refused");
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
        // The channel object is not kept: its messages come to this
        // handler, and an unread one would stall the session.
        self.channels.insert(
            channel.id(),
            Chan {
                size: (80, 24),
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
            c.size = clamp_size(col_width, row_height);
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
        let running = self.shared.running.load(Ordering::Acquire);
        let Some(chan) = self.channels.get_mut(&channel) else {
            session.channel_failure(channel)?;
            return Ok(());
        };
        if chan.input.is_some() || open >= SHELLS_PER_CONNECTION || running >= MAX_DASHBOARDS {
            if running >= MAX_DASHBOARDS {
                tracing::warn!(
                    "{MAX_DASHBOARDS} dashboards already run: {} refused",
                    who.name
                );
            }
            session.channel_failure(channel)?;
            return Ok(());
        }
        let (tx, rx) = mpsc::channel(INPUT_QUEUE);
        chan.input = Some(tx);
        let size = chan.size;
        session.channel_success(channel)?;
        tokio::spawn(dashboard(
            self.shared.clone(),
            who,
            session.handle(),
            channel,
            size,
            rx,
        ));
        Ok(())
    }

    async fn exec_request(
        &mut self,
        channel: ChannelId,
        _data: &[u8],
        session: &mut Session,
    ) -> Result<(), Self::Error> {
        // A dashboard only: no commands.
        session.channel_failure(channel)?;
        Ok(())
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
        let size = clamp_size(col_width, row_height);
        if let Some(c) = self.channels.get_mut(&channel) {
            c.size = size;
        }
        self.send(channel, Event::Resize(size.0, size.1));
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

/// The channel as the terminal's output: a frame is gathered, and on
/// flush handed to the task that sends it; `unsent` counts frames on
/// their way.
struct ChannelWriter {
    frames: tokio::sync::mpsc::UnboundedSender<Vec<u8>>,
    buf: Vec<u8>,
    unsent: Arc<AtomicUsize>,
}

impl std::io::Write for ChannelWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.buf.extend_from_slice(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        if self.buf.is_empty() {
            return Ok(());
        }
        self.unsent.fetch_add(1, Ordering::AcqRel);
        self.frames
            .send(std::mem::take(&mut self.buf))
            .map_err(|_| std::io::Error::new(std::io::ErrorKind::BrokenPipe, "the client is gone"))
    }
}

/// One dashboard in one channel, until its user quits or the client
/// goes; the client's terminal is given back before the channel closes.
async fn dashboard(
    shared: Arc<Shared>,
    who: Who,
    handle: Handle,
    channel: ChannelId,
    size: (u16, u16),
    input: mpsc::Receiver<std::io::Result<Event>>,
) {
    shared.running.fetch_add(1, Ordering::AcqRel);
    let (frames, mut to_send) = tokio::sync::mpsc::unbounded_channel::<Vec<u8>>();
    let unsent = Arc::new(AtomicUsize::new(0));
    let sender = {
        let (handle, unsent, shared) = (handle.clone(), unsent.clone(), shared.clone());
        tokio::spawn(async move {
            while let Some(frame) = to_send.recv().await {
                let n = frame.len() as u64;
                let sent = handle.data(channel, frame).await.is_ok();
                unsent.fetch_sub(1, Ordering::AcqRel);
                if !sent {
                    break;
                }
                shared.bytes_sent.fetch_add(n, Ordering::Relaxed);
                shared.frames_sent.fetch_add(1, Ordering::Relaxed);
            }
        })
    };
    let mut writer = ChannelWriter {
        frames,
        buf: Vec::new(),
        unsent: unsent.clone(),
    };
    // The alternate screen, no cursor, cleared.
    let _ = crossterm::execute!(
        writer,
        crossterm::terminal::EnterAlternateScreen,
        crossterm::cursor::Hide,
        crossterm::terminal::Clear(crossterm::terminal::ClearType::All)
    );
    let mut options = shared.options.clone();
    options.who = Some(who.clone());
    let outcome = match Terminal::with_options(
        CrosstermBackend::new(writer),
        TerminalOptions {
            viewport: Viewport::Fixed(Rect::new(0, 0, size.0, size.1)),
        },
    ) {
        Ok(mut terminal) => {
            let ready = move || unsent.load(Ordering::Acquire) == 0;
            let screen = Screen {
                terminal: &mut terminal,
                input,
                ready: &ready,
                sized_by_events: true,
            };
            // A panic in one dashboard ends that session only, with the
            // terminal given back.
            let run = crate::run::run_on(
                shared.session.clone(),
                shared.keys.clone(),
                options,
                None,
                screen,
            );
            futures::FutureExt::catch_unwind(std::panic::AssertUnwindSafe(run))
                .await
                .unwrap_or_else(|_| Err(anyhow::anyhow!("the dashboard failed (a bug)")))
        }
        Err(e) => Err(anyhow::Error::from(e)),
    };
    // The frames queued go out first (the terminal held the writer).
    let _ = sender.await;
    let mut bye = RESTORE.to_vec();
    if let Err(e) = &outcome {
        bye.extend_from_slice(format!("laser serve: {e:#}\r\n").as_bytes());
        tracing::warn!("{}'s dashboard ended: {e:#}", who.name);
    }
    let _ = handle.data(channel, bye).await;
    let _ = handle
        .exit_status_request(channel, u32::from(outcome.is_err()))
        .await;
    let _ = handle.eof(channel).await;
    let _ = handle.close(channel).await;
    shared.running.fetch_sub(1, Ordering::AcqRel);
}
