//! `laser fleet`: every unit on the bus in one table (or JSON), once or
//! refreshed in place.

use std::fmt::Write as _;
use std::time::Duration;

use anyhow::Result;
use laser_kit::connect::{self, BusArgs, zerr};

use super::watch::Watch;
use super::{Row, SortBy};
use laser_kit::{out, outln};

/// Arguments of `laser fleet`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// How to reach the bus (`--unit` is not used: every unit is listed).
    #[command(flatten)]
    pub bus: BusArgs,
    /// Print JSON (with `--watch`, one line per refresh).
    #[arg(long)]
    pub json: bool,
    /// Refresh every second, in place, until Ctrl-C.
    #[arg(long)]
    pub watch: bool,
    /// How long to listen before the first table, s (a second of state
    /// gives the error RMS).
    #[arg(
        long,
        value_name = "S",
        default_value_t = 1.5,
        allow_negative_numbers = true
    )]
    pub wait: f64,
    /// The order of the units: by name, worst phase margin first, or
    /// largest pixel error first.
    #[arg(long, value_enum, default_value_t = SortBy::Name)]
    pub sort: SortBy,
}

/// How long the twins have to answer what is asked of them.
const ASK_TIMEOUT: Duration = Duration::from_secs(3);

fn num(v: Option<f64>, digits: usize) -> String {
    v.filter(|x| x.is_finite())
        .map_or_else(|| "-".to_owned(), |x| format!("{x:.digits$}"))
}

/// The table: a line per unit. What came from the bus (the unit, the
/// lock's holder, the trouble) is printed with the characters a terminal
/// would obey spelled out (`\x1b`), never raw.
#[must_use]
pub fn table(rows: &[Row]) -> String {
    use laser_bus::text::escaped;
    let mut s = format!(
        "{:<20} {:<5} {:<7} {:>9} {:>9} {:>9} {:>13} {:>13} {:>6} {:>8} {:<4} {:<3} {:<12} {}\n",
        "unit",
        "alive",
        "mode",
        "t s",
        "Kp yaw",
        "Kp pitch",
        "PM yaw/pitch",
        "GM yaw/pitch",
        "delay",
        "err px",
        "hw",
        "rec",
        "lock",
        "trouble"
    );
    for r in rows {
        let mode = r.mode.map_or("-", |m| match m {
            laser_bus::Mode::Running => "running",
            laser_bus::Mode::Paused => "paused",
        });
        let kp = |i: usize| {
            r.gains
                .map_or_else(|| "-".to_owned(), |g| format!("{:.5}", g[i].kp))
        };
        let pair = |v: [Option<f64>; 2], d: usize| format!("{}/{}", num(v[0], d), num(v[1], d));
        let _ = writeln!(
            s,
            "{:<20} {:<5} {:<7} {:>9} {:>9} {:>9} {:>13} {:>13} {:>6} {:>8} {:<4} {:<3} {:<12} {}",
            escaped(&r.unit),
            if r.alive { "yes" } else { "NO" },
            mode,
            num(r.t_s, 2),
            kp(0),
            kp(1),
            pair(r.pm_deg, 1),
            pair(r.gm_db, 1),
            num(r.delay_ms, 1),
            num(r.error_rms_px, 2),
            if r.hardware { "live" } else { "-" },
            r.recorders,
            escaped(r.lock.as_deref().unwrap_or("-")),
            escaped(r.trouble.as_deref().unwrap_or(""))
        );
    }
    if rows.is_empty() {
        s.push_str("(no unit on the bus)\n");
    }
    s
}

/// What the table leaves out, as a line of its own (nothing when it
/// lists every unit).
fn left_out_note(left_out: usize) -> String {
    if left_out == 0 {
        return String::new();
    }
    format!(
        "({left_out} more unit{} left out: at most {} are listed)\n",
        if left_out == 1 { "" } else { "s" },
        super::MAX_UNITS
    )
}

/// Runs `laser fleet`.
pub fn run(args: &Args) -> Result<()> {
    let wait = connect::seconds("--wait", args.wait, 60.0)?;
    let config = zenoh::Config::try_from(&args.bus)?;
    connect::runtime()?.block_on(async {
        let session = connect::open_session(config).await?;
        let watch = Watch::start(&session).await?;
        tokio::time::sleep(Duration::from_millis(300)).await;
        watch.ask(ASK_TIMEOUT).await;
        tokio::time::sleep(wait.saturating_sub(Duration::from_millis(300))).await;
        let mut said_left_out = 0;
        loop {
            let mut rows = watch.rows();
            args.sort.sort(&mut rows);
            let left_out = watch.left_out();
            let note = left_out_note(left_out);
            if args.json && left_out != said_left_out {
                tracing::warn!("{}", note.trim_end());
                said_left_out = left_out;
            }
            if args.json {
                let text = serde_json::to_string(&rows)?;
                if args.watch {
                    outln!("{text}")?;
                } else {
                    outln!("{}", serde_json::to_string_pretty(&rows)?)?;
                }
            } else if args.watch {
                // In place: home, clear, the table.
                out!("\x1b[H\x1b[2J{}{note}", table(&rows))?;
            } else {
                out!("{}{note}", table(&rows))?;
            }
            if !args.watch {
                break;
            }
            tokio::select! {
                () = tokio::time::sleep(Duration::from_secs(1)) => {}
                _ = tokio::signal::ctrl_c() => break,
            }
            // A twin that came since: its info and analyses.
            watch.ask(ASK_TIMEOUT).await;
        }
        drop(watch);
        session.close().await.map_err(|e| zerr(&e))?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_spells_out_what_a_terminal_would_obey() {
        let row = Row {
            unit: "u\u{1b}[2J".into(),
            alive: true,
            mode: None,
            t_s: None,
            gains: None,
            pm_deg: [None; 2],
            gm_db: [None; 2],
            stable: [None; 2],
            delay_ms: None,
            error_rms_px: None,
            hardware: false,
            recorders: 0,
            lock: Some("Eve\u{1b}]0;owned\u{7}\u{202e}".into()),
            trouble: Some("odd\u{9b}2J".into()),
        };
        let t = table(&[row]);
        assert!(
            !t.chars()
                .any(|c| c != '\n' && laser_bus::text::is_hidden(c)),
            "{t:?}"
        );
        assert!(t.contains("u\\x1b[2J "), "{t}");
        assert!(t.contains("Eve\\x1b]0;owned\\x07\\u{202e}"), "{t}");
        assert!(t.contains("odd\\x9b2J"), "{t}");
    }
}
