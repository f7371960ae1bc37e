//! The dashboard's processes: `laser tui` (the dashboard, for a twin
//! anywhere on the bus) and plain `laser` (a twin and its dashboard in one
//! process).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Result, bail};
use twin::bus::{Keys, Mode};

use twin::bus::connect::{self, BusArgs, zerr};
use twin::cli::ConfigArgs;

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
    /// Where `R` puts recordings (named by date and unit).
    #[arg(long, value_name = "DIR", default_value = "recordings")]
    pub record_dir: PathBuf,
}

/// Arguments of `laser tui`.
#[derive(Debug, Clone, clap::Args)]
pub struct TuiArgs {
    /// How to reach the bus.
    #[command(flatten)]
    pub bus: BusArgs,
    /// How the dashboard looks.
    #[command(flatten)]
    pub look: LookArgs,
    /// Show a recording instead of a live twin (play, pause, seek, speed).
    #[arg(long, value_name = "FILE")]
    pub replay: Option<PathBuf>,
}

/// Arguments of plain `laser`.
#[derive(Debug, Clone, clap::Args)]
pub struct MainArgs {
    /// How to reach the bus.
    #[command(flatten)]
    pub bus: BusArgs,
    /// The embedded twin's parameter file.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// How the dashboard looks.
    #[command(flatten)]
    pub look: LookArgs,
}

impl LookArgs {
    fn options(&self, bus: &BusArgs) -> Result<crate::Options> {
        if !(self.window.is_finite() && (0.5..=60.0).contains(&self.window)) {
            bail!("--window {}: must be 0.5 to 60 s", self.window);
        }
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 240.0) {
            bail!("--fps {}: must be above 0 and at most 240", self.fps);
        }
        Ok(crate::Options {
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

/// `YYYYMMDD-HHMMSS` in UTC.
fn utc_stamp(t: SystemTime) -> String {
    let secs = t.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (days, rest) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rest / 3600,
        rest % 3600 / 60,
        rest % 60
    )
}

/// `R` in the dashboard: a recording of the unit's keys into a directory.
struct DashRecorder {
    session: zenoh::Session,
    keys: Keys,
    dir: PathBuf,
    current: Option<(PathBuf, recordings::node::record::Recording)>,
}

impl crate::RecordControl for DashRecorder {
    fn toggle(&mut self) -> std::result::Result<String, String> {
        if let Some((path, rec)) = self.current.take() {
            let summary =
                tokio::task::block_in_place(|| rec.stop()).map_err(|e| format!("{e:#}"))?;
            return Ok(format!("recorded {}", summary.line(&path)));
        }
        std::fs::create_dir_all(&self.dir)
            .map_err(|e| format!("cannot create {}: {e}", self.dir.display()))?;
        let path = self.dir.join(format!(
            "{}-{}.mcap",
            utc_stamp(SystemTime::now()),
            self.keys.unit()
        ));
        let handle = tokio::runtime::Handle::current();
        let rec = tokio::task::block_in_place(|| {
            handle.block_on(recordings::node::record::start(
                &self.session,
                &self.keys,
                &self.keys.all(),
                &path,
            ))
        })
        .map_err(|e| format!("{e:#}"))?;
        let what = format!("recording to {}", path.display());
        self.current = Some((path, rec));
        Ok(what)
    }

    fn active(&self) -> bool {
        self.current.is_some()
    }
}

fn recorder(
    session: &zenoh::Session,
    keys: &Keys,
    dir: &Path,
) -> Option<Box<dyn crate::RecordControl>> {
    Some(Box::new(DashRecorder {
        session: session.clone(),
        keys: keys.clone(),
        dir: dir.to_owned(),
        current: None,
    }))
}

/// Runs `laser tui`.
pub fn run_tui(args: &TuiArgs) -> Result<()> {
    let keys = args.bus.keys()?;
    let options = args.look.options(&args.bus)?;
    if let Some(path) = &args.replay {
        let rec = recordings::Recording::open(path, true)?;
        need_terminal()?;
        let name = path.file_name().map_or_else(
            || path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        return connect::runtime()?.block_on(crate::run_replay(&rec, &name, options));
    }
    need_terminal()?;
    connect::runtime()?.block_on(async {
        let session = args.bus.open().await?;
        let rec = recorder(&session, &keys, &args.look.record_dir);
        crate::run(session.clone(), keys, options, rec).await?;
        session.close().await.map_err(|e| zerr(&e))?;
        Ok(())
    })
}

/// Runs plain `laser`: an embedded twin and the dashboard.
pub fn run_main(args: &MainArgs) -> Result<()> {
    let keys = args.bus.keys()?;
    let config = args.config.load()?;
    let options = args.look.options(&args.bus)?;
    need_terminal()?;
    connect::runtime()?.block_on(async {
        let session = args.bus.open().await?;
        let twin = twin::node::start(session.clone(), &keys, config, 200.0, Mode::Running)?;
        let rec = recorder(&session, &keys, &args.look.record_dir);
        let shown = crate::run(session, keys, options, rec).await;
        tokio::task::spawn_blocking(move || twin.stop()).await??;
        shown
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recordings_are_named_by_utc_date_and_time() {
        let t = UNIX_EPOCH + std::time::Duration::from_secs(1_797_139_036);
        assert_eq!(utc_stamp(t), "20261213-051716"); // date -u -d @1797139036
        assert_eq!(utc_stamp(UNIX_EPOCH), "19700101-000000");
        let leap = UNIX_EPOCH + std::time::Duration::from_secs(951_782_400); // 2000-02-29
        assert_eq!(utc_stamp(leap), "20000229-000000");
    }
}
