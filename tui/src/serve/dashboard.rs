//! One dashboard in one SSH channel: its place among the server's
//! dashboards, the channel as a terminal (a backend that never asks the
//! server's own tty anything, and a writer that bounds what waits for the
//! client), and its keys and sizes as one stream of events.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use crossterm::event::Event;
use futures::StreamExt;
use futures::channel::mpsc;
use laser_bus::lock::Who;
use ratatui::backend::{Backend, ClearType, CrosstermBackend, WindowSize};
use ratatui::buffer::Cell;
use ratatui::layout::{Position, Rect, Size};
use ratatui::{Terminal, TerminalOptions, Viewport};
use russh::ChannelId;
use russh::server::Handle;
use tokio::sync::watch;

use super::shared::{Shared, elapsed};
use crate::Screen;

/// Bytes that give a client's terminal back: the main screen, the cursor.
const RESTORE: &[u8] = b"\x1b[?1049l\x1b[?25h\x1b[0m";

/// Bytes one dashboard may have on their way to its client, at most
/// (several whole frames of the largest terminal); past that the client
/// reads nothing and the dashboard ends.
const MAX_UNSENT: usize = 4 << 20;

/// A place among the server's dashboards, taken before the shell is
/// granted and given back when dropped.
pub(super) struct Slot(Arc<Shared>);

impl Slot {
    /// A place, if fewer than the limit run.
    pub(super) fn take(shared: &Arc<Shared>) -> Option<Self> {
        let max = shared.limits.max_dashboards;
        shared
            .running
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
                (n < max).then_some(n + 1)
            })
            .ok()
            .map(|_| Self(shared.clone()))
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.running.fetch_sub(1, Ordering::AcqRel);
    }
}

/// What waits to be sent to the client: frames and bytes.
#[derive(Default)]
struct Unsent {
    frames: AtomicUsize,
    bytes: AtomicUsize,
}

/// The channel as the terminal's output: a frame is gathered, and on
/// flush handed to the task that sends it. Past [`MAX_UNSENT`] the
/// flush fails once (the dashboard ends); once the client is gone,
/// frames are dropped.
struct ChannelWriter {
    frames: tokio::sync::mpsc::UnboundedSender<Vec<u8>>,
    buf: Vec<u8>,
    unsent: Arc<Unsent>,
    broken: bool,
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
        if self.broken {
            self.buf.clear();
            return Ok(());
        }
        let n = self.buf.len();
        let waiting = self.unsent.bytes.load(Ordering::Acquire);
        if waiting + n > MAX_UNSENT {
            self.broken = true;
            self.buf.clear();
            return Err(std::io::Error::other(format!(
                "the client reads nothing ({} KiB unsent)",
                waiting / 1024
            )));
        }
        self.unsent.frames.fetch_add(1, Ordering::AcqRel);
        self.unsent.bytes.fetch_add(n, Ordering::AcqRel);
        if self.frames.send(std::mem::take(&mut self.buf)).is_err() {
            // The client is gone: its dashboard ends with its input.
            self.broken = true;
        }
        Ok(())
    }
}

/// A terminal in an SSH channel: its size is the client's, never the
/// server's own tty's (which crossterm would ask, or run `tput` for).
struct ChannelBackend {
    inner: CrosstermBackend<ChannelWriter>,
    size: watch::Receiver<(u16, u16)>,
    cursor: Position,
}

impl Backend for ChannelBackend {
    type Error = std::io::Error;

    fn draw<'a, I>(&mut self, content: I) -> std::io::Result<()>
    where
        I: Iterator<Item = (u16, u16, &'a Cell)>,
    {
        self.inner.draw(content)
    }

    fn append_lines(&mut self, n: u16) -> std::io::Result<()> {
        self.inner.append_lines(n)
    }

    fn hide_cursor(&mut self) -> std::io::Result<()> {
        self.inner.hide_cursor()
    }

    fn show_cursor(&mut self) -> std::io::Result<()> {
        self.inner.show_cursor()
    }

    fn get_cursor_position(&mut self) -> std::io::Result<Position> {
        Ok(self.cursor)
    }

    fn set_cursor_position<P: Into<Position>>(&mut self, position: P) -> std::io::Result<()> {
        self.cursor = position.into();
        self.inner.set_cursor_position(self.cursor)
    }

    fn clear(&mut self) -> std::io::Result<()> {
        self.inner.clear()
    }

    fn clear_region(&mut self, clear_type: ClearType) -> std::io::Result<()> {
        self.inner.clear_region(clear_type)
    }

    fn size(&self) -> std::io::Result<Size> {
        let (width, height) = *self.size.borrow();
        Ok(Size { width, height })
    }

    fn window_size(&mut self) -> std::io::Result<WindowSize> {
        Ok(WindowSize {
            columns_rows: self.size()?,
            pixels: Size::default(),
        })
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Backend::flush(&mut self.inner)
    }
}

/// A channel's keys, and its size when it changed (the last one only,
/// however many changes came): the dashboard's input, ending with the
/// keys.
fn events(
    keys: mpsc::Receiver<std::io::Result<Event>>,
    sizes: watch::Receiver<(u16, u16)>,
) -> impl futures::Stream<Item = std::io::Result<Event>> + Unpin {
    Box::pin(futures::stream::unfold(
        (keys, sizes),
        |(mut keys, mut sizes)| async move {
            let event = tokio::select! {
                biased;
                Ok(()) = sizes.changed() => {
                    let (w, h) = *sizes.borrow_and_update();
                    Ok(Event::Resize(w, h))
                }
                key = keys.next() => key?,
            };
            Some((event, (keys, sizes)))
        },
    ))
}

/// One dashboard in one channel, until its user quits or the client
/// goes; the client's terminal is given back before the channel closes,
/// and the place in `slot` after.
pub(super) async fn dashboard(
    slot: Slot,
    who: Who,
    handle: Handle,
    channel: ChannelId,
    sizes: watch::Receiver<(u16, u16)>,
    keys: mpsc::Receiver<std::io::Result<Event>>,
) {
    let shared = slot.0.clone();
    let started = Instant::now();
    let (frames, mut to_send) = tokio::sync::mpsc::unbounded_channel::<Vec<u8>>();
    let unsent = Arc::new(Unsent::default());
    let sender = {
        let (handle, unsent, shared) = (handle.clone(), unsent.clone(), shared.clone());
        tokio::spawn(async move {
            while let Some(frame) = to_send.recv().await {
                let n = frame.len();
                let sent = handle.data(channel, frame).await.is_ok();
                unsent.bytes.fetch_sub(n, Ordering::AcqRel);
                unsent.frames.fetch_sub(1, Ordering::AcqRel);
                if !sent {
                    break;
                }
                shared.bytes_sent.fetch_add(n as u64, Ordering::Relaxed);
                shared.frames_sent.fetch_add(1, Ordering::Relaxed);
            }
        })
    };
    let mut writer = ChannelWriter {
        frames,
        buf: Vec::new(),
        unsent: unsent.clone(),
        broken: false,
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
    let (cols, rows) = *sizes.borrow();
    let backend = ChannelBackend {
        inner: CrosstermBackend::new(writer),
        size: sizes.clone(),
        cursor: Position::default(),
    };
    let outcome = match Terminal::with_options(
        backend,
        TerminalOptions {
            viewport: Viewport::Fixed(Rect::new(0, 0, cols, rows)),
        },
    ) {
        Ok(mut terminal) => {
            let ready = move || unsent.frames.load(Ordering::Acquire) == 0;
            let screen = Screen {
                terminal: &mut terminal,
                input: events(keys, sizes),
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
    match &outcome {
        Err(e) => {
            bye.extend_from_slice(format!("laser serve: {e:#}\r\n").as_bytes());
            tracing::warn!("{}'s dashboard ended: {e:#}", who.name);
        }
        Ok(()) => tracing::info!(
            "{}'s dashboard closed after {}",
            who.name,
            elapsed(started.elapsed())
        ),
    }
    let _ = handle.data(channel, bye).await;
    let _ = handle
        .exit_status_request(channel, u32::from(outcome.is_err()))
        .await;
    let _ = handle.eof(channel).await;
    let _ = handle.close(channel).await;
    drop(slot);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A dashboard on a channel whose client reads nothing (its frames
    /// are never taken from the queue): what waits there, in bytes, once
    /// `events` are all read.
    async fn queued_after(events: Vec<Event>) -> usize {
        let mut config = zenoh::Config::default();
        for (k, v) in [
            ("listen/endpoints", "[]"),
            ("scouting/multicast/enabled", "false"),
        ] {
            config.insert_json5(k, v).expect("config");
        }
        let session = zenoh::open(config).await.expect("session");
        let (frames, _never_read) = tokio::sync::mpsc::unbounded_channel();
        let unsent = Arc::new(Unsent::default());
        let writer = ChannelWriter {
            frames,
            buf: Vec::new(),
            unsent: unsent.clone(),
            broken: false,
        };
        let (_sizes_kept, sizes) = watch::channel((80, 24));
        let backend = ChannelBackend {
            inner: CrosstermBackend::new(writer),
            size: sizes,
            cursor: Position::default(),
        };
        let mut terminal = Terminal::with_options(
            backend,
            TerminalOptions {
                viewport: Viewport::Fixed(Rect::new(0, 0, 80, 24)),
            },
        )
        .expect("terminal");
        // The events, then a few frame ticks, then the end of the input
        // (which ends the dashboard).
        let input = futures::stream::iter(events.into_iter().map(Ok))
            .chain(
                futures::stream::once(tokio::time::sleep(std::time::Duration::from_millis(300)))
                    .filter_map(|()| async { None }),
            )
            .boxed();
        let ready = || unsent.frames.load(Ordering::Acquire) == 0;
        let screen = Screen {
            terminal: &mut terminal,
            input,
            ready: &ready,
            sized_by_events: true,
        };
        let keys = laser_bus::Keys::new("nowhere").expect("unit");
        crate::run::run_on(
            session.clone(),
            keys,
            crate::Options::default(),
            None,
            screen,
        )
        .await
        .expect("the dashboard ran");
        session.close().await.expect("closed");
        unsent.bytes.load(Ordering::Acquire)
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn window_changes_while_a_frame_waits_queue_nothing_more() {
        let calm = queued_after(Vec::new()).await;
        // Far more than a frame's worth of clears if each were drawn.
        let storm: Vec<Event> = (0..50_000u16)
            .map(|i| Event::Resize(100 + i % 2 * 20, 30 + i % 2 * 10))
            .collect();
        let stormy = queued_after(storm).await;
        assert!(calm > 0, "the first frame is queued");
        assert!(
            stormy <= 2 * calm.max(16 * 1024),
            "50 000 window changes on a closed window queued {stormy} bytes (a frame is {calm})"
        );
    }

    #[test]
    fn past_the_bound_a_flush_fails_once_and_then_drops() {
        use std::io::Write;
        let (frames, _never_read) = tokio::sync::mpsc::unbounded_channel();
        let mut w = ChannelWriter {
            frames,
            buf: Vec::new(),
            unsent: Arc::new(Unsent::default()),
            broken: false,
        };
        let frame = vec![b'x'; 1 << 20];
        for _ in 0..4 {
            w.write_all(&frame).expect("write");
            w.flush().expect("within the bound");
        }
        w.write_all(&frame).expect("write");
        let e = w.flush().expect_err("past the bound");
        assert!(e.to_string().contains("reads nothing"), "{e}");
        w.write_all(&frame).expect("write");
        w.flush().expect("dropped, quietly");
        assert_eq!(w.unsent.bytes.load(Ordering::Acquire), 4 << 20);
    }
}
