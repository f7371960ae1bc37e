//! `laser bench`: every part's performance figures, measured here.

use anyhow::Result;
use laser_kit::{out, outln};
use twin::bench::Figure;

/// Arguments of `laser bench`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Print the figures as JSON.
    #[arg(long)]
    pub json: bool,
    /// Rounds per figure; each round times a batch of runs, and the median
    /// round is reported.
    #[arg(long, default_value_t = 31)]
    pub rounds: usize,
    /// A quick look: a tenth of the messages and of the measured time for
    /// the bus, recording and bridge figures.
    #[arg(long)]
    pub quick: bool,
    /// Only these parts: analysis, twin, dashboard, ssh, recordings,
    /// bridge, fleet (repeatable; all by default).
    #[arg(long, value_name = "PART", value_parser = ["analysis", "twin", "dashboard", "ssh", "recordings", "bridge", "fleet"])]
    pub only: Vec<String>,
}

/// Runs `laser bench`.
pub fn run(args: &Args) -> Result<()> {
    let divide = if args.quick { 10 } else { 1 };
    let wanted = |part: &str| args.only.is_empty() || args.only.iter().any(|p| p == part);
    let mut figures = Vec::new();
    if wanted("analysis") {
        figures.extend(twin::bench::figures(args.rounds).map_err(|e| anyhow::anyhow!("{e}"))?);
    }
    if wanted("twin") {
        figures.extend(twin_node::figures(args.rounds, divide)?);
    }
    if wanted("dashboard") {
        figures.extend(tui::bench::figures(args.rounds)?);
    }
    if wanted("ssh") {
        figures.extend(tui::serve::bench::figures(divide)?);
    }
    if wanted("recordings") {
        figures.extend(recordings::node::figures(divide)?);
    }
    if wanted("bridge") {
        figures.extend(bridge::node::figures(divide)?);
    }
    if wanted("fleet") {
        figures.extend(tui::fleet::bench::figures(divide)?);
    }
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&figures)?)?;
    } else {
        out!("{}", table(&figures))?;
    }
    Ok(())
}

fn table(figures: &[Figure]) -> String {
    let mut out = format!(
        "{:<60} {:>12} {:>12} {:>14}\n",
        "figure", "median", "best", "target"
    );
    for f in figures {
        let mark = if f.ok() { "ok" } else { "MISSED" };
        let bound = if f.better == twin::bench::Better::Higher {
            ">"
        } else {
            "<"
        };
        out += &format!(
            "{:<60} {:>12.2} {:>12.2} {bound}{:>10} {:<7} {mark}\n",
            f.name,
            f.median,
            f.min,
            format!("{}", f.target),
            f.unit
        );
    }
    out
}
