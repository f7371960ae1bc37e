//! Where a process's diagnostics go. Every diagnostic is a `tracing` event;
//! the `laser` binary installs one subscriber at start, filtered by
//! `RUST_LOG` (see [`directives`]), Zenoh's own events included
//! (`RUST_LOG=zenoh=debug`).
//!
//! - [`to_stderr`]: a process without a dashboard writes its events to
//!   standard error, one line each, `laser twin: warning: ...`.
//! - [`to_file`]: a process that draws on its terminal appends them to a
//!   log file ([`default_file`] unless told), and hands the important ones
//!   (WARN and ERROR) to its dashboards through a [`Feed`].
//! - [`to_stderr_and_feed`]: a process that serves dashboards elsewhere
//!   (`laser serve`) writes to standard error, and feeds its dashboards.

use std::fmt::{self, Write as _};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, Result};
use tokio::sync::broadcast;
use tracing::field::{Field, Visit};
use tracing::level_filters::LevelFilter;
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::time::{FormatTime, SystemTime};
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields, FormattedFields};
use tracing_subscriber::layer::{Context as LayerContext, SubscriberExt as _};
use tracing_subscriber::registry::LookupSpan;
use tracing_subscriber::util::SubscriberInitExt as _;
use tracing_subscriber::{EnvFilter, Layer};

/// The crates of this project that log: their events down to INFO are
/// shown by default, other crates' (Zenoh's) from WARN.
const OURS: [&str; 6] = [
    "laser",
    "laser_kit",
    "twin_node",
    "bridge",
    "recordings",
    "tui",
];

/// How many important events a dashboard may fall behind by before it
/// loses the oldest.
const FEED_LEN: usize = 64;

/// A log file past this size, MiB, is moved to `<name>.old` when a
/// process opens it.
const ROTATE_MIB: u64 = 16;

/// `--log-file`, for the processes that log to a file.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct FileArgs {
    /// Where the log goes, as the dashboard owns the terminal (the
    /// warnings also show in its status line) [default: $LASER_LOG_FILE,
    /// else $XDG_STATE_HOME/laser/laser.log, else
    /// ~/.local/state/laser/laser.log].
    #[arg(long, value_name = "FILE")]
    pub log_file: Option<PathBuf>,
}

impl FileArgs {
    /// The file asked for: the flag's, else `LASER_LOG_FILE`'s (`None`:
    /// the default one).
    #[must_use]
    pub fn file(&self) -> Option<PathBuf> {
        self.log_file.clone().or_else(|| {
            std::env::var_os("LASER_LOG_FILE")
                .filter(|p| !p.is_empty())
                .map(PathBuf::from)
        })
    }
}

/// The default log file: `$XDG_STATE_HOME/laser/laser.log`, else
/// `~/.local/state/laser/laser.log` (`None` without either variable).
#[must_use]
pub fn default_file() -> Option<PathBuf> {
    let state = std::env::var_os("XDG_STATE_HOME")
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME")
                .filter(|p| !p.is_empty())
                .map(|h| PathBuf::from(h).join(".local/state"))
        })?;
    Some(state.join("laser/laser.log"))
}

/// The filter directives for a `RUST_LOG` value (`None`: not set). The
/// default is INFO for this project's crates and WARN for the others; a
/// value with a level alone (`debug`, `warn,zenoh=info`) replaces it, one
/// that only names crates (`zenoh=debug`) adds to it.
#[must_use]
pub fn directives(rust_log: Option<&str>) -> String {
    let mut default = String::from("warn");
    for c in OURS {
        let _ = write!(default, ",{c}=info");
    }
    match rust_log.map(str::trim).filter(|s| !s.is_empty()) {
        None => default,
        Some(s)
            if s.split(',')
                .any(|d| d.trim().parse::<LevelFilter>().is_ok()) =>
        {
            s.to_owned()
        }
        Some(s) => format!("{default},{s}"),
    }
}

/// The filter of `RUST_LOG`, and what is wrong with it when it cannot be
/// read (the default is used then).
fn filter() -> (EnvFilter, Option<String>) {
    let rust_log = std::env::var("RUST_LOG").ok();
    match EnvFilter::try_new(directives(rust_log.as_deref())) {
        Ok(f) => (f, None),
        Err(e) => (
            EnvFilter::new(directives(None)),
            Some(format!(
                "RUST_LOG={}: {e}; the default filter is used",
                rust_log.unwrap_or_default()
            )),
        ),
    }
}

/// Events to standard error (the processes without a dashboard), as
/// `NAME: message`, `NAME: warning: message`; `name` is the command
/// (`laser twin`).
pub fn to_stderr(name: &str) {
    install(Some(name), None, None);
}

/// Events to standard error, and the important ones to the returned feed
/// (`laser serve`, whose dashboards are on other terminals).
#[must_use]
pub fn to_stderr_and_feed(name: &str) -> Feed {
    let feed = Feed::new();
    install(Some(name), None, Some(feed.clone()));
    feed
}

/// Events appended to a file (the processes that draw on the terminal):
/// `file`, else [`default_file`], else `laser-$USER.log` in the temporary
/// directory when that cannot be written; the important ones also to the
/// returned feed. Returns the path written to.
///
/// # Errors
/// When `file` is given and cannot be opened for appending, or neither
/// default can.
pub fn to_file(name: &str, file: Option<&Path>) -> Result<(PathBuf, Feed)> {
    let (path, file) = match file {
        Some(path) => (path.to_owned(), open(path)?),
        None => {
            let user = std::env::var("USER").unwrap_or_else(|_| "user".into());
            let temp = std::env::temp_dir().join(format!("laser-{user}.log"));
            match default_file().map(|p| open(&p).map(|f| (p, f))) {
                Some(Ok(opened)) => opened,
                _ => (temp.clone(), open(&temp)?),
            }
        }
    };
    let feed = Feed::new();
    install(None, Some((name, file)), Some(feed.clone()));
    Ok((path, feed))
}

/// Opens `path` for appending (made private to its owner if new), its
/// directory made if missing, a file grown past [`ROTATE_MIB`] moved aside
/// first.
fn open(path: &Path) -> Result<File> {
    let context = || format!("cannot open the log file {}", path.display());
    if let Some(dir) = path.parent()
        && !dir.as_os_str().is_empty()
    {
        std::fs::create_dir_all(dir).with_context(context)?;
    }
    if std::fs::metadata(path).is_ok_and(|m| m.len() > ROTATE_MIB << 20) {
        let mut old = path.as_os_str().to_owned();
        old.push(".old");
        let _ = std::fs::rename(path, old);
    }
    let mut options = std::fs::OpenOptions::new();
    options.create(true).append(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    options.open(path).with_context(context)
}

/// Installs the subscriber: the filter, then standard error (named), a
/// file (with the process's name) and a feed, as given. A second call
/// does nothing.
fn install(stderr: Option<&str>, file: Option<(&str, File)>, feed: Option<Feed>) {
    let (filter, complaint) = filter();
    let stderr = stderr.map(|name| {
        tracing_subscriber::fmt::layer()
            .with_ansi(false)
            .with_writer(std::io::stderr)
            .event_format(Line {
                name: name.to_owned(),
                to_file: false,
            })
    });
    let file = file.map(|(name, file)| {
        tracing_subscriber::fmt::layer()
            .with_ansi(false)
            .with_writer(Mutex::new(file))
            .event_format(Line {
                name: format!("{name}[{}]", std::process::id()),
                to_file: true,
            })
    });
    let installed = tracing_subscriber::registry()
        .with(filter)
        .with(stderr)
        .with(file)
        .with(feed.map(ToFeed))
        .try_init();
    if let (Ok(()), Some(complaint)) = (installed, complaint) {
        tracing::warn!("{complaint}");
    }
}

/// Whether `target` is one of this project's crates.
fn ours(target: &str) -> bool {
    OURS.contains(&target.split("::").next().unwrap_or(target))
}

/// One line per event. On standard error, `NAME: [level: ][target: ]
/// message fields` (the level from WARN up and for DEBUG and TRACE, the
/// target for other crates and below INFO); in a file, `TIME LEVEL
/// NAME[PID] target: spans: message fields`.
struct Line {
    name: String,
    to_file: bool,
}

impl<S, N> FormatEvent<S, N> for Line
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut w: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        let meta = event.metadata();
        let level = *meta.level();
        if self.to_file {
            SystemTime.format_time(&mut w)?;
            write!(w, " {level:>5} {} {}: ", self.name, meta.target())?;
            if let Some(scope) = ctx.event_scope() {
                for span in scope.from_root() {
                    write!(w, "{}", span.name())?;
                    let ext = span.extensions();
                    if let Some(fields) = ext.get::<FormattedFields<N>>()
                        && !fields.is_empty()
                    {
                        write!(w, "{{{fields}}}")?;
                    }
                    w.write_str(": ")?;
                }
            }
        } else {
            write!(w, "{}: ", self.name)?;
            match level {
                Level::ERROR => w.write_str("error: ")?,
                Level::WARN => w.write_str("warning: ")?,
                Level::INFO => {}
                Level::DEBUG => w.write_str("debug: ")?,
                Level::TRACE => w.write_str("trace: ")?,
            }
            if level > Level::INFO || !ours(meta.target()) {
                write!(w, "{}: ", meta.target())?;
            }
        }
        ctx.format_fields(w.by_ref(), event)?;
        writeln!(w)
    }
}

/// An important event (WARN or ERROR), as a dashboard shows it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Logged {
    /// `WARN` or `ERROR`.
    pub level: Level,
    /// The message, then its fields as `name=value`.
    pub text: String,
}

/// The important events of this process, for its dashboards: sending
/// never waits, and a reader that falls behind loses the oldest.
#[derive(Debug, Clone)]
pub struct Feed(broadcast::Sender<Logged>);

impl Default for Feed {
    fn default() -> Self {
        Self::new()
    }
}

impl Feed {
    /// A feed no one reads yet.
    #[must_use]
    pub fn new() -> Self {
        Self(broadcast::channel(FEED_LEN).0)
    }

    /// A reader of the events from now on.
    #[must_use]
    pub fn reader(&self) -> Reader {
        Reader(self.0.subscribe())
    }

    /// Hands `logged` to the readers there are.
    pub fn push(&self, logged: Logged) {
        let _ = self.0.send(logged);
    }
}

/// One dashboard's place in a [`Feed`].
#[derive(Debug)]
pub struct Reader(broadcast::Receiver<Logged>);

impl Reader {
    /// The newest event since the last call, if any (those before it are
    /// passed over: a status line shows one).
    pub fn newest(&mut self) -> Option<Logged> {
        let mut newest = None;
        loop {
            match self.0.try_recv() {
                Ok(l) => newest = Some(l),
                Err(broadcast::error::TryRecvError::Lagged(_)) => {}
                Err(_) => return newest,
            }
        }
    }
}

/// The layer that hands WARN and ERROR events to a feed.
struct ToFeed(Feed);

impl<S: Subscriber> Layer<S> for ToFeed {
    fn on_event(&self, event: &Event<'_>, _: LayerContext<'_, S>) {
        let level = *event.metadata().level();
        if level > Level::WARN {
            return;
        }
        let mut text = Text::default();
        event.record(&mut text);
        let mut line = text.message;
        if !ours(event.metadata().target()) {
            line = format!("{}: {line}", event.metadata().target());
        }
        line.push_str(&text.fields);
        self.0.push(Logged { level, text: line });
    }
}

/// An event's message and fields as one line of text.
#[derive(Default)]
struct Text {
    message: String,
    fields: String,
}

impl Visit for Text {
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.message.push_str(value);
        } else {
            let _ = write!(self.fields, " {}={value}", field.name());
        }
    }

    fn record_debug(&mut self, field: &Field, value: &dyn fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.message, "{value:?}");
        } else {
            let _ = write!(self.fields, " {}={value:?}", field.name());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rust_log_naming_crates_adds_to_the_default_and_a_level_replaces_it() {
        let default = directives(None);
        assert!(default.starts_with("warn,"), "{default}");
        assert!(default.contains(",twin_node=info"), "{default}");
        assert_eq!(directives(Some("  ")), default);
        assert_eq!(
            directives(Some("zenoh=debug")),
            format!("{default},zenoh=debug")
        );
        assert_eq!(directives(Some("debug")), "debug");
        assert_eq!(directives(Some("zenoh=info,error")), "zenoh=info,error");
        for d in [directives(None), directives(Some("zenoh=debug"))] {
            EnvFilter::try_new(&d).expect("valid directives");
        }
    }

    /// The newest event of `f` that a feed got.
    fn fed(f: impl FnOnce()) -> Option<Logged> {
        let feed = Feed::new();
        let mut reader = feed.reader();
        let subscriber = tracing_subscriber::registry().with(ToFeed(feed));
        tracing::subscriber::with_default(subscriber, f);
        reader.newest()
    }

    #[test]
    fn the_feed_gets_warnings_and_errors_with_their_fields_and_nothing_less() {
        let seen = fed(|| {
            tracing::warn!(key = %"laser/a/state", n = 3, "cannot publish");
            tracing::info!("listening");
        });
        assert_eq!(
            seen,
            Some(Logged {
                level: Level::WARN,
                text: "cannot publish key=laser/a/state n=3".into()
            })
        );
        assert_eq!(fed(|| tracing::info!("listening")), None);
        let seen = fed(|| tracing::error!(target: "zenoh::net", "gone")).expect("an error");
        assert_eq!(seen.text, "zenoh::net: gone");
        assert_eq!(seen.level, Level::ERROR);
    }

    #[test]
    fn a_reader_gets_the_newest_and_one_behind_loses_the_oldest() {
        let feed = Feed::new();
        let mut reader = feed.reader();
        assert_eq!(reader.newest(), None);
        for k in 0..FEED_LEN * 2 {
            feed.push(Logged {
                level: Level::WARN,
                text: k.to_string(),
            });
        }
        let newest = reader.newest().expect("an event");
        assert_eq!(newest.text, (FEED_LEN * 2 - 1).to_string());
        assert_eq!(reader.newest(), None, "drained");
    }

    /// What a `Line` layer writes for the events of `f`.
    fn written(to_file: bool, f: impl FnOnce()) -> String {
        #[derive(Clone, Default)]
        struct Buf(std::sync::Arc<Mutex<Vec<u8>>>);
        impl std::io::Write for Buf {
            fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
                self.0
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .extend_from_slice(b);
                Ok(b.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let buf = Buf::default();
        let writer = buf.clone();
        let layer = tracing_subscriber::fmt::layer()
            .with_ansi(false)
            .with_writer(move || writer.clone())
            .event_format(Line {
                name: "laser twin".into(),
                to_file,
            });
        let subscriber = tracing_subscriber::registry()
            .with(EnvFilter::new("trace"))
            .with(layer);
        tracing::subscriber::with_default(subscriber, f);
        let bytes = buf.0.lock().map(|b| b.clone()).unwrap_or_default();
        String::from_utf8(bytes).expect("UTF-8")
    }

    #[test]
    fn stderr_lines_name_the_command_and_say_warnings_and_foreign_targets() {
        let text = written(false, || {
            tracing::info!(target: "twin_node::engine", "unit gm6 on laser/gm6/**");
            tracing::warn!(target: "twin_node", why = %"not finite", "hw/imu sample refused");
            tracing::warn!(target: "zenoh_transport::unicast", "link lost");
            tracing::debug!(target: "twin_node::engine", "a step");
        });
        assert_eq!(
            text,
            "laser twin: unit gm6 on laser/gm6/**\n\
             laser twin: warning: hw/imu sample refused why=not finite\n\
             laser twin: warning: zenoh_transport::unicast: link lost\n\
             laser twin: debug: twin_node::engine: a step\n"
        );
    }

    #[test]
    fn file_lines_have_the_time_level_process_and_target() {
        let text = written(true, || {
            tracing::error!(target: "twin_node", "the loop panicked");
        });
        // 2026-01-02T03:04:05.678901Z ERROR laser twin twin_node: ...
        let (time, rest) = text.split_once(' ').expect("a time");
        assert!(time.len() >= 20 && time.ends_with('Z'), "{text}");
        assert_eq!(rest, "ERROR laser twin twin_node: the loop panicked\n");
    }
}
