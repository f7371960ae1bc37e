//! `laser report`: one self-contained HTML page about a recorded session
//! (or its numbers as JSON): per unit, the model, the gains over time with
//! who changed them and the hardware watch's verdicts, every step test
//! beside the twin's and a fitted model's, the measured frequency
//! response, the identification, the camera's latency and lost frames,
//! the pixel error's RMS and spectrum, the base's motion; and what the
//! recording does not hold, said. The recording is read once, streamed.

mod page;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Serialize;
use twin::Axis;
use twin::ident::{IdentOptions, Identified};

use crate::frf::{FrfOptions, FrfResult, Source};
use crate::read::{End, Stream};
use crate::session::{BaseSummary, Changes, ErrorSummary, GainsAt, Log, Sessions};
use crate::telemetry::UnitTelemetry;
use crate::validate::{Latency, ValidateOptions, Validation};
use laser_bus::ModelInfo;
use laser_bus::hw::HwEvent;
use laser_kit::outln;

/// Arguments of `laser report`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The recording (MCAP).
    pub file: PathBuf,
    /// Report this unit only [default: every unit in the file].
    #[arg(long, value_name = "NAME")]
    pub unit: Option<String>,
    /// A model fitted to the unit (`laser identify -o`): each step test
    /// simulated with it too, beside the twin's.
    #[arg(long, value_name = "FITTED.toml")]
    pub config: Option<PathBuf>,
    /// Write the page here [default: the recording's name with .html].
    #[arg(short = 'o', long = "output", value_name = "FILE.html")]
    pub output: Option<PathBuf>,
    /// Print the numbers as JSON instead of writing the page.
    #[arg(long)]
    pub json: bool,
    /// How much of the recording the step tests, frequency responses and
    /// identification read, s from its start: what they keep grows with
    /// it (the logs, the camera's figures and the pixel error cover the
    /// whole file in bounded memory).
    #[arg(long, value_name = "S", default_value_t = DETAIL_S)]
    pub detail_s: f64,
}

/// The default of `--detail-s`: 5 minutes (a report of a session at
/// 1 kHz peaks at about 400 MB, however long the session).
pub const DETAIL_S: f64 = 300.0;

/// A part of the report, or why the recording has nothing for it.
#[derive(Debug, Clone, Serialize)]
#[serde(untagged)]
pub enum Section<T> {
    /// What was found.
    Found(T),
    /// Why there is nothing.
    Missing {
        /// In words.
        missing: String,
    },
}

impl<T> Section<T> {
    fn missing(why: impl Into<String>) -> Self {
        Self::Missing {
            missing: why.into(),
        }
    }

    fn found(&self) -> Option<&T> {
        match self {
            Self::Found(t) => Some(t),
            Self::Missing { .. } => None,
        }
    }
}

/// The model given with `--config`.
#[derive(Debug, Clone, Serialize)]
pub struct FittedModel {
    /// Its file.
    pub file: String,
    /// Its `# identified:` line, when `laser identify` wrote it.
    pub identified: Option<String>,
}

/// The identification of one axis: what `laser identify --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct Identification {
    /// The JSON of `laser identify --json`.
    #[serde(flatten)]
    pub json: serde_json::Value,
    /// The fit itself (its residuals for the page).
    #[serde(skip)]
    pub found: Identified,
}

/// The camera's frames.
#[derive(Debug, Clone, Serialize)]
pub struct CameraSummary {
    /// Frames recorded.
    pub frames: usize,
    /// Of them, with the dot found.
    pub found: usize,
    /// Frames the camera's counter skipped.
    pub lost: u64,
    /// Frame rate, Hz (the inverse of the median interval of the stamps).
    pub rate_hz: Option<f64>,
    /// Delivery latency beyond the amplifiers' samples, ms (as `laser
    /// validate` gives it); `None` without amplifier telemetry.
    pub latency_ms: Option<Latency>,
    /// Its histogram.
    pub histogram: Option<Histogram>,
}

/// A histogram.
#[derive(Debug, Clone, Serialize)]
pub struct Histogram {
    /// The bins' edges, one more than the counts.
    pub edges: Vec<f64>,
    /// How many values fell in each.
    pub counts: Vec<u64>,
}

/// The report of one unit.
#[derive(Debug, Clone, Serialize)]
pub struct UnitReport {
    /// The unit.
    pub unit: String,
    /// Which model the twin ran (`null`: no `twin/info` recorded).
    pub model: Option<ModelInfo>,
    /// The model given with `--config`.
    pub fitted: Option<FittedModel>,
    /// The twin's loop delay, ms, and its state rate, Hz (its first info).
    pub delay_ms: Option<f64>,
    /// The twin's state rate, Hz.
    pub state_rate_hz: Option<f64>,
    /// States recorded.
    pub states: u64,
    /// Twin time of the first and the last, s.
    pub span_s: Option<(f64, f64)>,
    /// The gains each time they changed.
    pub gains: Log<GainsAt>,
    /// Who changed what.
    pub changes: Changes,
    /// The hardware watch's verdicts on gain changes (kept, rolled back).
    pub events: Log<HwEvent>,
    /// The step tests, as `laser validate --json` gives them.
    pub steps: Section<Validation>,
    /// The twin's loop measured from its states, per axis excited, as
    /// `laser frf --json` gives it.
    pub frf: BTreeMap<Axis, Section<FrfResult>>,
    /// The hardware's (`laser frf --source hw --json`).
    pub frf_hw: BTreeMap<Axis, Section<FrfResult>>,
    /// The plant and the camera's latency identified per axis with
    /// amplifier telemetry (`laser identify --json`).
    pub identify: BTreeMap<Axis, Section<Identification>>,
    /// The camera's frames.
    pub camera: Section<CameraSummary>,
    /// The pixel error as the twin's controller saw it, per axis.
    pub pixel_error: BTreeMap<Axis, Section<ErrorSummary>>,
    /// The base's motion, when it moved.
    pub base: Option<BaseSummary>,
    /// What the recording does not hold, in words.
    pub missing: Vec<String>,
}

/// A unit of the file and how much it holds.
#[derive(Debug, Clone, Serialize)]
pub struct UnitLine {
    /// The unit (`(other)` for topics outside `laser/<unit>/`).
    pub unit: String,
    /// Its channels.
    pub channels: usize,
    /// Its messages.
    pub messages: u64,
}

/// The report of a recording.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The file.
    pub file: String,
    /// Its size, bytes.
    pub bytes: u64,
    /// Messages read.
    pub messages: u64,
    /// From the first message to the last, s.
    pub duration_s: f64,
    /// When it started, s since 1970.
    pub start_unix_s: Option<f64>,
    /// Whether the file ends as an MCAP file should.
    pub complete: bool,
    /// What is wrong with its end, when it is cut short.
    pub problem: Option<String>,
    /// The units in the file.
    pub units: Vec<UnitLine>,
    /// How much of it the step tests, frequency responses and
    /// identification read, s (`--detail-s`), and how many messages came
    /// after.
    pub detail_s: f64,
    /// Messages past `detail_s`.
    pub past_detail: u64,
    /// The report of each (the one asked for with `--unit`).
    pub reports: Vec<UnitReport>,
}

/// Runs `laser report`.
pub fn run(args: &Args) -> Result<()> {
    let report = make(args)?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&report)?)?;
        return Ok(());
    }
    let out = args
        .output
        .clone()
        .unwrap_or_else(|| args.file.with_extension("html"));
    if out.extension().is_some_and(|e| e == "mcap") {
        bail!("-o {}: would write over a recording", out.display());
    }
    std::fs::write(&out, page::html(&report)?)
        .with_context(|| format!("cannot write {}", out.display()))?;
    outln!("wrote {}", out.display())?;
    Ok(())
}

/// Everything a report needs of a recording, taken in one pass.
struct Taken {
    sessions: Sessions,
    frf: crate::frf::Gathered,
    validate: crate::validate::Gathered,
    /// Messages past `--detail-s`, left to the bounded figures.
    past_detail: u64,
}

fn take(path: &Path, detail_s: f64) -> Result<(Taken, crate::Recording)> {
    let mut stream = Stream::open(path)?;
    let mut t = Taken {
        sessions: Sessions::default(),
        frf: crate::frf::Gathered::default(),
        validate: crate::validate::Gathered::new(),
        past_detail: 0,
    };
    let mut first: Option<u64> = None;
    let detail_ns = (detail_s * 1e9).min(u64::MAX as f64) as u64;
    while let Some(m) = stream.next_message() {
        if let Some(c) = stream.channel(m.channel) {
            let topic = c.topic.as_str();
            t.sessions.take(topic, &m.data);
            let from = *first.get_or_insert(m.log_time_ns);
            if m.log_time_ns.saturating_sub(from) > detail_ns {
                t.past_detail += 1;
                continue;
            }
            t.frf.take(topic, m.log_time_ns, &m.data);
            t.validate.take(topic, m.log_time_ns, &m.data);
        }
    }
    Ok((t, stream.finish(false)))
}

/// The page of a report.
///
/// # Errors
/// A figure that cannot be drawn is said on the page; none in practice.
pub fn page_of(report: &Report) -> Result<String> {
    page::html(report)
}

/// The report of `args.file`.
///
/// # Errors
/// The file cannot be read as MCAP, the fitted model cannot be read, or
/// the unit asked for is not in the file.
pub fn make(args: &Args) -> Result<Report> {
    let fitted = args
        .config
        .as_ref()
        .map(|path| {
            let config = laser_kit::ConfigArgs {
                config: Some(path.clone()),
            }
            .load()?;
            let text = std::fs::read_to_string(path).unwrap_or_default();
            let identified = text
                .lines()
                .find(|l| l.starts_with(laser_bus::FITTED_MARK))
                .map(str::to_owned);
            anyhow::Ok((
                config,
                FittedModel {
                    file: path.display().to_string(),
                    identified,
                },
            ))
        })
        .transpose()?;
    if !(args.detail_s.is_finite() && args.detail_s > 0.0) {
        bail!(
            "--detail-s {}: must be a positive number of seconds",
            args.detail_s
        );
    }
    let (mut taken, rec) = take(&args.file, args.detail_s)?;
    if let End::Broken { reason } = &rec.end {
        tracing::warn!(
            "{} is cut short ({reason}): reporting what was read",
            args.file.display()
        );
    }
    let units: Vec<UnitLine> = super::info::by_unit(&rec)
        .into_iter()
        .map(|(unit, cs)| UnitLine {
            unit,
            channels: cs.len(),
            messages: cs.iter().map(|c| c.count).sum(),
        })
        .collect();
    // Units with a twin or telemetry of their own.
    let mut names: Vec<String> = taken.sessions.units.keys().cloned().collect();
    for u in taken.frf.telemetry.units.keys() {
        if !names.contains(u) {
            names.push(u.clone());
        }
    }
    names.sort();
    if let Some(u) = &args.unit {
        if !names.contains(u) {
            bail!(
                "no unit {u} in {} (it holds {})",
                args.file.display(),
                if names.is_empty() {
                    "none".to_owned()
                } else {
                    names.join(", ")
                }
            );
        }
        names = vec![u.clone()];
    }
    let mut reports = Vec::new();
    for unit in names {
        let mut u = unit_report(&mut taken, &unit, fitted.as_ref());
        if taken.past_detail > 0 {
            u.missing.insert(
                0,
                format!(
                    "step tests, frequency responses and identification: the first {} s of {:.0} s \
                     (--detail-s); the logs, the camera and the pixel error cover it all",
                    args.detail_s,
                    rec.duration_s()
                ),
            );
        }
        reports.push(u);
    }
    let (complete, problem) = match &rec.end {
        End::Complete => (true, None),
        End::Broken { reason } => (false, Some(reason.clone())),
    };
    Ok(Report {
        file: args.file.display().to_string(),
        bytes: rec.bytes,
        messages: rec.message_count,
        duration_s: rec.duration_s(),
        start_unix_s: rec.span_ns.map(|s| s.0 as f64 * 1e-9),
        complete,
        problem,
        units,
        detail_s: args.detail_s,
        past_detail: taken.past_detail,
        reports,
    })
}

fn unit_report(
    taken: &mut Taken,
    unit: &str,
    fitted: Option<&(twin::Config, FittedModel)>,
) -> UnitReport {
    let session = taken.sessions.units.remove(unit).unwrap_or_default();
    let mut missing = Vec::new();
    let steps = match crate::validate::validate_unit(
        &mut taken.validate,
        &ValidateOptions {
            unit: Some(unit.to_owned()),
            min_step_cm: 0.2,
            model: fitted.map(|f| f.0),
        },
    ) {
        Ok(v) if v.tests.is_empty() => {
            missing.push("step tests: no aim steps with both twin and camera data".to_owned());
            Section::Found(v)
        }
        Ok(v) => Section::Found(v),
        Err(e) => {
            missing.push(format!("step tests: {e}"));
            Section::missing(e.to_string())
        }
    };
    let telemetry = taken.frf.telemetry.units.get(unit);
    let has_amp = |axis: Axis| telemetry.is_some_and(|t| !t.amp[axis as usize].is_empty());
    let mut frf = BTreeMap::new();
    let mut frf_hw = BTreeMap::new();
    for axis in Axis::ALL {
        let options = |source| FrfOptions {
            unit: Some(unit.to_owned()),
            axis,
            source,
            excite: None,
            hw_delay_ms: None,
        };
        match crate::frf::measure(&taken.frf, &options(Source::Twin)) {
            Ok(r) => {
                frf.insert(axis, Section::Found(r));
                if has_amp(axis) {
                    let hw = crate::frf::measure(&taken.frf, &options(Source::Hw))
                        .map_or_else(|e| Section::missing(e.to_string()), Section::Found);
                    frf_hw.insert(axis, hw);
                }
            }
            Err(e) => {
                missing.push(format!("frequency response of {axis}: {e}"));
                frf.insert(axis, Section::missing(e.to_string()));
            }
        }
    }
    // The two axes' fits at once (each is one thread's work).
    let fits: Vec<(Axis, Section<Identification>)> = std::thread::scope(|scope| {
        let running: Vec<_> = Axis::ALL
            .into_iter()
            .map(|axis| {
                let t = telemetry.filter(|_| has_amp(axis));
                (
                    axis,
                    t.map(|t| scope.spawn(move || identification(t, unit, axis))),
                )
            })
            .collect();
        running
            .into_iter()
            .map(|(axis, fit)| {
                let found = match fit {
                    Some(h) => h
                        .join()
                        .unwrap_or_else(|_| Section::missing("the identification failed")),
                    None => Section::missing(format!("no hw/amp/{axis} telemetry")),
                };
                (axis, found)
            })
            .collect()
    });
    let mut identify = BTreeMap::new();
    for (axis, found) in fits {
        if let Section::Missing { missing: why } = &found {
            missing.push(format!("identification of {axis}: {why}"));
        }
        identify.insert(axis, found);
    }
    let camera = telemetry.filter(|t| !t.frames.is_empty()).map_or_else(
        || Section::missing("no hw/camera frames"),
        |t| Section::Found(camera_summary(t)),
    );
    if camera.found().is_none() {
        missing.push("camera: no hw/camera frames".to_owned());
    }
    let mut pixel_error = BTreeMap::new();
    for axis in Axis::ALL {
        pixel_error.insert(
            axis,
            session.error[axis as usize].summary().map_or_else(
                || Section::missing("no twin/state with the dot seen"),
                Section::Found,
            ),
        );
    }
    if session.states == 0 {
        missing.push("twin: no twin/state".to_owned());
    }
    let info = session.first_info.as_ref();
    UnitReport {
        unit: unit.to_owned(),
        model: session.model().cloned(),
        fitted: fitted.map(|f| f.1.clone()),
        delay_ms: info.map(|i| i.delay_ms),
        state_rate_hz: info.map(|i| i.state_rate_hz),
        states: session.states,
        span_s: session.span_s,
        gains: session.gains,
        changes: session.changes,
        events: session.events,
        steps,
        frf,
        frf_hw,
        identify,
        camera,
        pixel_error,
        base: (session.base.states > 0).then_some(session.base),
        missing,
    }
}

/// `laser identify --axis AXIS` of the unit, from the paper's plant.
fn identification(t: &UnitTelemetry, unit: &str, axis: Axis) -> Section<Identification> {
    let start = match (laser_kit::ConfigArgs { config: None }).load() {
        Ok(c) => c,
        Err(e) => return Section::missing(e.to_string()),
    };
    let series = super::identify::amp_series(t, axis);
    let camera = super::identify::camera_series(t, axis);
    let options = IdentOptions::new();
    match twin::ident::identify(&series, camera.as_ref(), &start.axis(axis).plant, &options) {
        Ok(found) => match super::identify::to_json(&found, axis, unit) {
            Ok(json) => Section::Found(Identification { json, found }),
            Err(e) => Section::missing(e.to_string()),
        },
        Err(e) => Section::missing(e.to_string()),
    }
}

/// Bins of the latency histogram.
const LATENCY_BINS: usize = 40;

fn camera_summary(t: &UnitTelemetry) -> CameraSummary {
    let frames = &t.frames;
    let mut lost = 0;
    let mut counters: Vec<u64> = frames.iter().map(|f| f.1.frame).collect();
    counters.sort_unstable();
    counters.dedup();
    for w in counters.windows(2) {
        lost += w[1] - w[0] - 1;
    }
    let mut stamps: Vec<f64> = frames.iter().map(|f| f.1.t_s).collect();
    stamps.sort_by(f64::total_cmp);
    let steps: Vec<f64> = stamps
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0.0)
        .collect();
    let rate_hz = twin::stats::median(&steps).map(|d| 1.0 / d);
    let latencies: Vec<f64> = t
        .amp_least_delay_s
        .map(|amp| {
            frames
                .iter()
                .map(|(l, c)| (l - c.t_s - amp) * 1e3)
                .filter(|d| d.is_finite())
                .collect()
        })
        .unwrap_or_default();
    let latency_ms = (|| {
        Some(Latency {
            median: twin::stats::percentile(&latencies, 0.5)?,
            p99: twin::stats::percentile(&latencies, 0.99)?,
            frames: latencies.len(),
        })
    })();
    CameraSummary {
        frames: frames.len(),
        found: frames.iter().filter(|f| f.1.found).count(),
        lost,
        rate_hz,
        latency_ms,
        histogram: histogram(&latencies, LATENCY_BINS),
    }
}

/// `values` in `bins` bins from their smallest to their 99.9th percentile
/// (the rest in the last).
fn histogram(values: &[f64], bins: usize) -> Option<Histogram> {
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = twin::stats::percentile(values, 0.999)?;
    let hi = if hi > lo { hi } else { lo + 1.0 };
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0; bins];
    for v in values {
        let k = ((v - lo) / width).floor();
        let k = if k.is_finite() && k > 0.0 {
            k as usize
        } else {
            0
        };
        counts[k.min(bins - 1)] += 1;
    }
    Some(Histogram {
        edges: (0..=bins).map(|k| lo + k as f64 * width).collect(),
        counts,
    })
}
