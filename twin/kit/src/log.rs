//! Where a process's diagnostics go. Every diagnostic is a `tracing` event;
//! the `laser` binary installs one subscriber at start, filtered by
//! `RUST_LOG` (default `warn`, Zenoh's own logs included: `RUST_LOG=zenoh=debug`).
//! A process without a dashboard writes to standard error; a process that
//! draws on the terminal writes to a file instead.

use std::path::Path;

use anyhow::{Context, Result};
use tracing_subscriber::EnvFilter;

/// The filter of `RUST_LOG`, `warn` when it is not set or cannot be read.
fn filter() -> EnvFilter {
    EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("warn"))
}

/// Events to standard error (the processes without a dashboard).
pub fn to_stderr() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter())
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

/// Events appended to `path` (the processes that draw on the terminal).
pub fn to_file(path: &Path) -> Result<()> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("cannot open the log file {}", path.display()))?;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter())
        .with_writer(std::sync::Mutex::new(file))
        .with_ansi(false)
        .try_init();
    Ok(())
}
