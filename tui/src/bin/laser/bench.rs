//! `laser bench`: every part's performance figures, measured here.

use anyhow::Result;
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
}

/// Runs `laser bench`.
pub fn run(args: &Args) -> Result<()> {
    let divide = if args.quick { 10 } else { 1 };
    let mut figures = twin::bench::figures(args.rounds).map_err(|e| anyhow::anyhow!("{e}"))?;
    figures.extend(twin::node::figures(args.rounds, divide)?);
    figures.extend(tui::bench::figures(args.rounds)?);
    figures.extend(recordings::node::figures(divide)?);
    figures.extend(bridge::node::figures(divide)?);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&figures)?);
    } else {
        print!("{}", table(&figures));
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
