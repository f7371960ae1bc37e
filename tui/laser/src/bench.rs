//! `laser bench`: every part's performance figures, measured here.

mod soak;

use anyhow::Result;
use laser_kit::{out, outln};
use twin::bench::Figure;

/// Arguments of `laser bench`.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct Args {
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
    /// bridge, camera, foxglove, fleet (repeatable; all by default), or soak (only when
    /// named: a lab of processes left running for `--soak-s`).
    #[arg(long, value_name = "PART", value_parser = ["analysis", "twin", "dashboard", "ssh", "recordings", "bridge", "camera", "foxglove", "fleet", "soak"])]
    pub only: Vec<String>,
    /// The Python with OpenCV (opencv-python-headless) that the camera's
    /// figures are compared with [default: .venv/bin/python when run from
    /// the repository, else python3].
    #[arg(long, value_name = "PATH")]
    pub python: Option<std::path::PathBuf>,
    /// How long the soak runs, s (10 minutes by default).
    #[arg(long, value_name = "S", default_value_t = 600.0)]
    pub soak_s: f64,
    /// Write the session the report's figure is measured on (a twin and
    /// its gimbal at 1 kHz) to this MCAP file and stop: for a look, or
    /// a longer one with --session-s.
    #[arg(long, value_name = "FILE.mcap")]
    pub session_out: Option<std::path::PathBuf>,
    /// How long that session is, s.
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    pub session_s: f64,
}

/// Runs `laser bench`.
pub(crate) fn run(args: &Args) -> Result<()> {
    if let Some(path) = &args.session_out {
        let seconds = laser_kit::connect::seconds("--session-s", args.session_s, 24.0 * 3600.0)?
            .as_secs_f64();
        if path.exists() {
            anyhow::bail!("{}: exists: not overwriting it", path.display());
        }
        let n = recordings::node::write_session(path, seconds)?;
        outln!("wrote {} ({n} messages, {seconds} s)", path.display())?;
        return Ok(());
    }
    let divide = if args.quick { 10 } else { 1 };
    let named = |part: &str| args.only.iter().any(|p| p == part);
    let wanted = |part: &str| args.only.is_empty() || named(part);
    let soak_for = laser_kit::connect::seconds("--soak-s", args.soak_s, 7.0 * 24.0 * 3600.0)?;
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
    if wanted("camera") {
        figures.extend(bridge::node::camera::figures(args.rounds)?);
        let python = args
            .python
            .clone()
            .unwrap_or_else(bridge::node::camera::bench::default_python);
        match bridge::node::camera::bench::opencv_figures(&python, args.rounds) {
            Ok(f) => figures.extend(f),
            // Without OpenCV, ours alone; the figures say which are there.
            Err(why) => tracing::warn!("OpenCV's camera figures left out: {why}"),
        }
        // 10 s of previews as `laser camera --preview` sends them.
        let previews = bridge::node::camera::bench_previews(51)?;
        figures.extend(tui::bench::camera_figures(&previews)?);
    }
    if wanted("foxglove") {
        figures.extend(tui::foxglove::bench::figures(divide)?);
    }
    if wanted("fleet") {
        figures.extend(tui::fleet::bench::figures(divide)?);
    }
    if named("soak") {
        figures.extend(soak::figures(soak_for.as_secs_f64())?);
    }
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&figures)?)?;
    } else {
        out!("{}", table(&figures))?;
    }
    Ok(())
}

fn table(figures: &[Figure]) -> String {
    let width = figures
        .iter()
        .map(|f| f.name.len())
        .max()
        .unwrap_or(0)
        .max(60);
    let mut out = format!(
        "{:<width$} {:>12} {:>12} {:>14}\n",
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
            "{:<width$} {:>12.2} {:>12.2} {bound}{:>10} {:<7} {mark}\n",
            f.name,
            f.median,
            f.min,
            format!("{}", f.target),
            f.unit
        );
    }
    out
}
