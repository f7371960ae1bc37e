//! `laser tui` (the dashboard, for a twin anywhere on the bus) and plain
//! `laser` (a twin and its dashboard in one process).

use std::io::IsTerminal;

use anyhow::{Context, Result, bail};
use twin::bus::Mode;

use crate::bus::BusArgs;
use crate::config::ConfigArgs;

/// How the dashboard looks.
#[derive(Debug, Clone, clap::Args)]
pub struct LookArgs {
    /// Draw with ASCII only, for terminals without Unicode (Braille, boxes).
    #[arg(long)]
    pub ascii: bool,
    /// Highest redraw rate, frames per second.
    #[arg(
        long,
        value_name = "FPS",
        default_value_t = 20.0,
        allow_negative_numbers = true
    )]
    pub fps: f64,
    /// Width of the pixel error window, s.
    #[arg(
        long,
        value_name = "S",
        default_value_t = 5.0,
        allow_negative_numbers = true
    )]
    pub window: f64,
}

/// Arguments of `laser tui`.
#[derive(Debug, Clone, clap::Args)]
pub struct TuiArgs {
    #[command(flatten)]
    pub bus: BusArgs,
    #[command(flatten)]
    pub look: LookArgs,
}

/// Arguments of plain `laser`.
#[derive(Debug, Clone, clap::Args)]
pub struct MainArgs {
    #[command(flatten)]
    pub bus: BusArgs,
    #[command(flatten)]
    pub config: ConfigArgs,
    #[command(flatten)]
    pub look: LookArgs,
}

impl LookArgs {
    fn options(&self, bus: &BusArgs) -> Result<tui::Options> {
        if !(self.window.is_finite() && (0.5..=60.0).contains(&self.window)) {
            bail!("--window {}: must be 0.5 to 60 s", self.window);
        }
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 240.0) {
            bail!("--fps {}: must be above 0 and at most 240", self.fps);
        }
        Ok(tui::Options {
            ascii: self.ascii,
            fps: self.fps,
            window_s: self.window,
            role: bus.mode.map_or("peer", |m| m.name()).to_owned(),
        })
    }
}

fn need_terminal() -> Result<()> {
    if !(std::io::stdout().is_terminal() && std::io::stdin().is_terminal()) {
        bail!(
            "the dashboard needs a terminal; without one, run the twin alone with `laser twin` \
             (and watch it with `laser tui` from a terminal)"
        );
    }
    Ok(())
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}

/// Runs `laser tui`.
pub fn run_tui(args: &TuiArgs) -> Result<()> {
    let keys = args.bus.keys()?;
    let options = args.look.options(&args.bus)?;
    need_terminal()?;
    runtime()?.block_on(async {
        let session = args.bus.open().await?;
        tui::run(session.clone(), keys, options).await?;
        session.close().await.map_err(|e| crate::bus::zerr(&e))?;
        Ok(())
    })
}

/// Runs plain `laser`: an embedded twin and the dashboard.
pub fn run_main(args: &MainArgs) -> Result<()> {
    let keys = args.bus.keys()?;
    let config = args.config.load()?;
    let options = args.look.options(&args.bus)?;
    need_terminal()?;
    runtime()?.block_on(async {
        let session = args.bus.open().await?;
        let twin = crate::node::start(session.clone(), &keys, config, 200.0, Mode::Running)?;
        let shown = tui::run(session, keys, options).await;
        tokio::task::spawn_blocking(move || twin.stop()).await??;
        shown
    })
}
