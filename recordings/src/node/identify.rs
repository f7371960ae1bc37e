//! `laser identify`: the plant of one axis and the camera's latency
//! estimated from a recording's amplifier telemetry and camera frames
//! (grey-box, see [`twin::ident`]), and with `-o` a parameter file of this
//! unit that `laser twin --config` and the others take.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use laser_kit::ConfigArgs;
use twin::ident::{AmpSeries, CameraSeries, IdentOptions, Identified, Param, identify};
use twin::{Axis, Config};

use crate::read::{End, Stream};
use crate::telemetry::{Telemetry, UnitTelemetry};
use laser_kit::{out, outln};

/// Arguments of `laser identify`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// A recording with `hw/amp/<axis>` (and `hw/camera` for the latency).
    pub file: PathBuf,
    /// The axis to identify: yaw or pitch.
    #[arg(long, default_value = "yaw", value_parser = laser_kit::axis())]
    pub axis: Axis,
    /// The unit (needed when the file holds several).
    #[arg(long, value_name = "NAME")]
    pub unit: Option<String>,
    /// Parameters kept at the start file's values, such as
    /// `--fix la_h,amp_tau_s`.
    #[arg(long, value_name = "KEY,..", value_delimiter = ',')]
    pub fix: Vec<String>,
    /// Fit the torque constant and the back-emf constant apart (by default
    /// Kt = Kb, as in SI units they are for one motor).
    #[arg(long)]
    pub free_kt_kb: bool,
    /// Leave the camera's frames out: the plant alone, and the start
    /// file's camera in the written file.
    #[arg(long)]
    pub no_camera: bool,
    /// Longest camera latency searched, ms (the search starts at -50 ms).
    #[arg(long, value_name = "MS", default_value_t = 200.0)]
    pub max_latency_ms: f64,
    /// Write FITTED.toml even when the fit is flagged (a model error, a
    /// clipped amplifier, a parameter that ran off); the flags go into
    /// its header.
    #[arg(long)]
    pub force: bool,
    /// The start file: initial values, the gear, the other axis, `[screen]`
    /// and `[sim]` of the written file.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Write the fitted parameter file here (never over an existing file).
    #[arg(short = 'o', long = "output", value_name = "FITTED.toml")]
    pub output: Option<PathBuf>,
    /// Print as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The telemetry of a recording, streamed.
fn read(file: &Path) -> Result<Telemetry> {
    let mut stream = Stream::open(file)?;
    let mut t = Telemetry::default();
    while let Some(m) = stream.next_message() {
        if let Some(c) = stream.channel(m.channel) {
            t.take(&c.topic, m.log_time_ns, &m.data);
        }
    }
    if let End::Broken { reason } = &stream.recording().end {
        tracing::warn!(
            "{} is cut short ({reason}): using what was read",
            file.display()
        );
    }
    Ok(t)
}

/// Runs `laser identify`.
pub fn run(args: &Args) -> Result<()> {
    let start = args.config.load()?;
    let mut fixed = std::collections::BTreeSet::new();
    for key in &args.fix {
        fixed.insert(
            key.trim()
                .parse::<Param>()
                .map_err(|e| anyhow::anyhow!("--fix: {e}"))?,
        );
    }
    if let Some(out) = &args.output
        && out.exists()
    {
        bail!("-o {}: exists: not overwriting it", out.display());
    }
    let telemetry = read(&args.file)?;
    let (unit, t) = telemetry
        .unit(args.unit.as_deref())
        .map_err(anyhow::Error::msg)?;
    if t.amp[args.axis as usize].is_empty() {
        bail!(
            "no hw/amp/{} telemetry of unit {unit} in {}",
            args.axis,
            args.file.display()
        );
    }
    let series = amp_series(t, args.axis);
    let camera = if args.no_camera {
        None
    } else {
        camera_series(t, args.axis)
    };
    let options = IdentOptions {
        fixed,
        tie_kt_kb: !args.free_kt_kb,
        max_latency_s: args.max_latency_ms * 1e-3,
    };
    let found = identify(
        &series,
        camera.as_ref(),
        &start.axis(args.axis).plant,
        &options,
    )
    .with_context(|| format!("cannot identify the {} axis of unit {unit}", args.axis))?;
    if args.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&to_json(&found, args.axis, unit)?)?
        )?;
    } else {
        out!("{}", report(&found, args.axis, unit, &args.file))?;
    }
    if let Some(out) = &args.output {
        if !found.trusted() && !args.force {
            bail!(
                "-o {}: not written: the fit is flagged ({}); --force writes it anyway",
                out.display(),
                found
                    .problems
                    .iter()
                    .map(ToString::to_string)
                    .collect::<Vec<_>>()
                    .join("; ")
            );
        }
        let text = fitted_file(&start, args.axis, &found, &args.file, now_s())?;
        write_new(out, &text)?;
        tracing::info!("wrote {}", out.display());
    }
    Ok(())
}

/// The amplifier telemetry of `axis`, in time order.
pub(crate) fn amp_series(t: &UnitTelemetry, axis: Axis) -> AmpSeries {
    let amp = t.amp_sorted(axis);
    AmpSeries {
        t_s: amp.iter().map(|a| a.t_s).collect(),
        v_cmd: amp.iter().map(|a| a.v_cmd).collect(),
        v_out: amp.iter().map(|a| a.v_out).collect(),
        current_a: amp.iter().map(|a| a.current_a).collect(),
        omega_rad_s: amp.iter().map(|a| a.omega_rad_s).collect(),
    }
}

/// The camera's positions of `axis` with the frames' delivery delay;
/// `None` without frames of the axis.
pub(crate) fn camera_series(t: &UnitTelemetry, axis: Axis) -> Option<CameraSeries> {
    let px = t.camera_px(axis);
    let delivery = t.camera_delivery();
    (!px.is_empty()).then(|| CameraSeries {
        t_s: px.iter().map(|p| p.0).collect(),
        px: px.iter().map(|p| p.1).collect(),
        delivery_s: delivery.s,
        delivery_std_s: delivery.std_s,
    })
}

/// What `laser identify --json` prints: the fit with its axis, unit,
/// whether it is trusted and each problem in words.
pub(crate) fn to_json(found: &Identified, axis: Axis, unit: &str) -> Result<serde_json::Value> {
    let mut v = serde_json::to_value(found)?;
    v["axis"] = serde_json::json!(axis);
    v["unit"] = serde_json::json!(unit);
    v["trusted"] = serde_json::json!(found.trusted());
    let messages: Vec<String> = found.problems.iter().map(ToString::to_string).collect();
    if let Some(list) = v["problems"].as_array_mut() {
        for (p, m) in list.iter_mut().zip(messages) {
            p["message"] = serde_json::json!(m);
        }
    }
    Ok(v)
}

fn now_s() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

fn write_new(path: &Path, text: &str) -> Result<()> {
    use std::io::Write as _;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)
        .with_context(|| format!("-o {}: cannot create it", path.display()))?;
    f.write_all(text.as_bytes())
        .with_context(|| format!("-o {}: cannot write it", path.display()))?;
    Ok(())
}

/// The fit's correlations between the parameters `std` has, to four
/// decimals and, if rounding made them contradict each other, shrunk
/// towards independence until they do not; `None` without any.
fn fitted_corr(
    std: &twin::params::plant::PlantStd,
    found: &std::collections::BTreeMap<String, f64>,
) -> Option<twin::params::plant::PlantCorr> {
    let stds = std.values();
    let has = |k: &str| {
        twin::params::plant::UNCERTAIN_KEYS
            .iter()
            .position(|u| *u == k)
            .is_some_and(|i| stds[i].is_some_and(|s| s > 0.0))
    };
    let pairs: Vec<(&str, &str, f64)> = found
        .iter()
        .filter_map(|(key, rho)| {
            let (a, b) = key.split_once(',')?;
            (has(a) && has(b) && rho.is_finite()).then_some((a, b, *rho))
        })
        .collect();
    let mut shrink = 1.0;
    for _ in 0..100 {
        let mut corr = twin::params::plant::PlantCorr::default();
        for (a, b, rho) in &pairs {
            let r = (rho * shrink * 1e4).round() / 1e4;
            if r != 0.0 && corr.set(a, b, r).is_err() {
                return None;
            }
        }
        if corr.is_independent() {
            return None;
        }
        if corr.validate(std).is_ok() {
            return Some(corr);
        }
        shrink *= 0.99;
    }
    None
}

/// The parameter file of this unit: the start file with the fitted axis's
/// plant, and in `[sim]` the camera's frame rate and quantisation and the
/// latency when measured, under a comment that says from which recording,
/// when and how well.
///
/// # Errors
/// The fitted values do not make a valid parameter file.
pub fn fitted_file(
    start: &Config,
    axis: Axis,
    found: &Identified,
    recording: &Path,
    now_s: u64,
) -> Result<String> {
    let mut config = *start;
    config.axis_mut(axis).plant = found.plant;
    // The fit's standard deviations: the uncertainty `laser analyze
    // --uncertainty` samples (the start file's, if any, are replaced).
    let mut std = twin::params::plant::PlantStd::default();
    for (key, e) in &found.params {
        // A parameter tied to another (Kt = Kb in SI units) follows it.
        let tied = e.note.as_deref().is_some_and(|n| n.contains("tied to"));
        if let Some(s) = e
            .std
            .filter(|s| s.is_finite() && *s >= 0.0 && e.identifiable && !e.fixed && !tied)
        {
            std.set(key.key(), s);
        }
    }
    config.axis_mut(axis).plant_std = (!std.is_exact()).then_some(std);
    config.axis_mut(axis).plant_corr = fitted_corr(&std, &found.correlations);
    let mut camera_notes = Vec::new();
    if let Some(c) = &found.camera {
        config.sim.camera_rate_hz = Some((c.rate_hz * 1e3).round() / 1e3);
        config.sim.quantize = Some(c.whole_px);
        camera_notes.push(format!(
            "camera_rate_hz and quantise from {} frames ({}whole pixels)",
            c.frames,
            if c.whole_px { "" } else { "not " }
        ));
    }
    match &found.camera_latency_ms {
        Some(l) if l.measured => {
            config.sim.camera_latency_std_ms = l.std.filter(|s| s.is_finite() && *s >= 0.0);
            let ms = (l.value * 100.0).round() / 100.0;
            // Shorter than half a plant step is no latency to the twin.
            let step_ms = 500.0 / config.sim.plant_rate_hz.unwrap_or(10_000.0);
            config.sim.camera_latency_ms = Some(if ms < step_ms { 0.0 } else { ms });
            if ms < 0.0 {
                camera_notes.push(format!(
                    "camera_latency_ms = 0: measured {ms:.2} ms, below 0 within its standard \
                     deviation"
                ));
            }
        }
        Some(l) => camera_notes.push(format!(
            "camera_latency_ms kept from the start file: the latency is not measured ({})",
            l.note.as_deref().unwrap_or("")
        )),
        None => camera_notes
            .push("camera_latency_ms kept from the start file: no camera fit".to_owned()),
    }
    config
        .validate()
        .context("the fitted parameters do not make a valid parameter file")?;
    let body = toml::to_string(&config).context("cannot write the parameter file")?;
    let mut head = String::new();
    let fit: Vec<String> = found
        .fit_pct
        .iter()
        .map(|(signal, pct)| format!("{signal} {pct:.2} %"))
        .collect();
    let _ = writeln!(
        head,
        "{} {axis} from {} on {}; fit {}",
        laser_bus::FITTED_MARK,
        recording.display(),
        twin::utc::readable(now_s),
        fit.join(", ")
    );
    let _ = writeln!(
        head,
        "# Parameters of this unit: the {axis} plant identified by `laser identify` from\n\
         # {} on {}.",
        recording.display(),
        twin::utc::readable(now_s)
    );
    let _ = writeln!(
        head,
        "# {} samples. Fit (normalised RMS error):",
        found.samples
    );
    for (signal, pct) in &found.fit_pct {
        let _ = writeln!(head, "#   {signal}: {pct:.2} %");
    }
    for p in &found.problems {
        let _ = writeln!(head, "# FLAGGED (written with --force): {p}");
    }
    let _ = writeln!(head, "# Estimates (value +- standard deviation):");
    for (key, e) in &found.params {
        let std = e.std.map_or_else(String::new, |s| format!(" +- {s:.4e}"));
        let flag = if e.fixed {
            " (fixed)"
        } else if e.identifiable {
            ""
        } else {
            " (not identifiable from this recording)"
        };
        let _ = writeln!(head, "#   {} = {:.6e}{std}{flag}", key.key(), e.value);
    }
    if let Some(l) = &found.camera_latency_ms {
        let std = l.std.map_or_else(String::new, |s| format!(" +- {s:.2}"));
        let flag = if l.measured { "" } else { " (not measured)" };
        let _ = writeln!(head, "#   camera latency = {:.2} ms{std}{flag}", l.value);
    }
    for n in &camera_notes {
        let _ = writeln!(head, "# {n}.");
    }
    let _ = writeln!(
        head,
        "# The other axis, [screen] and the rest of [sim] are the start file's.\n"
    );
    // The file must read back as what was fitted.
    Config::from_toml(&format!("{head}{body}"), "the fitted file")
        .context("the written parameter file does not read back")?;
    Ok(format!("{head}{body}"))
}

/// The estimates as a table.
fn report(found: &Identified, axis: Axis, unit: &str, file: &Path) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{}: unit {unit}, {axis} axis, {} samples",
        file.display(),
        found.samples
    );
    let _ = writeln!(
        s,
        "{:<16} {:>14} {:>12} {:>8}  ",
        "parameter", "value", "std", "std %"
    );
    for (key, e) in &found.params {
        let (std, pct) = e.std.map_or_else(
            || ("-".to_owned(), "-".to_owned()),
            |sd| {
                (
                    format!("{sd:.3e}"),
                    format!("{:.2}", 100.0 * sd / e.value.abs()),
                )
            },
        );
        let flag = if e.fixed {
            "fixed".to_owned()
        } else if e.identifiable {
            String::new()
        } else {
            format!(
                "NOT IDENTIFIABLE{}",
                e.note
                    .as_ref()
                    .map_or_else(String::new, |n| format!(": {n}"))
            )
        };
        let _ = writeln!(
            s,
            "{:<16} {:>14} {std:>12} {pct:>8}  {flag}",
            key.key(),
            format!("{:.6e}", e.value)
        );
    }
    match &found.camera_latency_ms {
        Some(l) => {
            let std = l.std.map_or_else(|| "-".to_owned(), |v| format!("{v:.2}"));
            let flag = match (&l.note, l.measured) {
                (Some(n), false) => format!("NOT MEASURED: {n}"),
                (Some(n), true) => n.clone(),
                (None, _) => String::new(),
            };
            let _ = writeln!(
                s,
                "{:<16} {:>14} {:>12} {:>8}  {flag}",
                "camera latency",
                format!("{:.2} ms", l.value),
                format!("{std} ms"),
                ""
            );
        }
        None if found.camera.is_some() => {
            let _ = writeln!(s, "camera latency: not measured (see the warnings)");
        }
        None => {
            let _ = writeln!(s, "camera latency: no camera frames of this axis");
        }
    }
    if let Some(c) = &found.camera {
        let _ = writeln!(
            s,
            "camera: {} frames at {:.2} Hz, {}, {} used{}",
            c.frames,
            c.rate_hz,
            if c.whole_px {
                "whole pixels"
            } else {
                "sub-pixel positions"
            },
            c.used,
            c.residual_px
                .map_or_else(String::new, |r| format!(", residual {r:.2} px"))
        );
    }
    let _ = writeln!(s, "fit (normalised RMS error):");
    for (signal, pct) in &found.fit_pct {
        let _ = writeln!(s, "  {signal:<12} {pct:>7.2} %");
    }
    for w in &found.warnings {
        let _ = writeln!(s, "warning: {w}");
    }
    for p in &found.problems {
        let _ = writeln!(s, "FLAGGED: {p}");
    }
    s
}
