//! `laser simulate`: a headless run of a step of the aim point.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;
use twin::analysis::StepInfo;
use twin::sim::{AxisState, Profile, Timing, run_step_streaming};
use twin::{Axis, Gains};

use super::analyze::GainArgs;
use laser_kit::ConfigArgs;
use laser_kit::{out, outln};

/// Arguments of `laser simulate`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Axis to step: yaw or pitch.
    #[arg(long, default_value = "yaw", value_parser = laser_kit::axis())]
    pub axis: Axis,
    /// Size of the aim-point step from the centre, cm.
    #[arg(
        long,
        value_name = "X",
        default_value_t = 0.5,
        allow_negative_numbers = true
    )]
    pub step_cm: f64,
    /// Simulated time, s (positive, at most 3600, and at most 2e8 plant
    /// steps).
    #[arg(
        long,
        value_name = "S",
        default_value_t = 2.0,
        allow_negative_numbers = true
    )]
    pub duration: f64,
    /// Sampling profile; the parameter file's when left out.
    #[arg(long, value_parser = laser_kit::one_of::<Profile>(&Profile::NAMES))]
    pub profile: Option<Profile>,
    /// The parameter file.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Gains in place of the file's.
    #[command(flatten)]
    pub gains: GainArgs,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Also write every plant step of the stepped axis to this CSV file
    /// (streamed as the run goes: any duration fits in memory).
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Move the base instead of stepping the aim point (`sine:axis=z,f=2,deg=1`,
    /// `sines:..`, `random:..`, `csv:FILE` of `t_s,p,q,r` in rad/s): the
    /// coupled gimbal on the moving base, the aim at the centre, the
    /// jitter of each axis over the second half of the run beside the
    /// linear model's.
    #[arg(long, value_name = "SPEC")]
    pub base: Option<twin::base::BaseSpec>,
    /// Step on the parameter file's `[base]` profile (by default the step
    /// is on a still base, so that its metrics are the loop's).
    #[arg(long, conflicts_with = "base")]
    pub with_base: bool,
    /// The step over the units the parameter file's uncertainty allows
    /// (`[yaw.plant_std]`, `[sim] camera_latency_std_ms` about the
    /// profile's latency), run on every core: the metrics' intervals, the
    /// responses' envelope and the worst unit.
    #[arg(long, conflicts_with_all = ["base", "csv"])]
    pub uncertainty: bool,
    /// The central interval's probability, with `--uncertainty`.
    #[arg(
        long,
        value_name = "P",
        default_value_t = 0.95,
        requires = "uncertainty"
    )]
    pub confidence: f64,
    /// Units drawn, with `--uncertainty`.
    #[arg(
        long,
        value_name = "N",
        default_value_t = 1000,
        requires = "uncertainty"
    )]
    pub samples: usize,
    /// Seed of the draw, with `--uncertainty`.
    #[arg(long, value_name = "S", default_value_t = 1, requires = "uncertainty")]
    pub seed: u64,
}

/// `--base`: the source of the base's motion (a file is read here).
pub fn base_source(spec: &twin::base::BaseSpec) -> Result<twin::sim::BaseSource> {
    Ok(match spec {
        twin::base::BaseSpec::Motion(twin::base::BaseMotion::Imu) => {
            anyhow::bail!(
                "--base imu: the rates of a live IMU on the bus are for `laser twin`; simulate a \
                 recorded series with csv:FILE"
            )
        }
        twin::base::BaseSpec::Motion(m) => twin::sim::BaseSource::Motion(*m),
        twin::base::BaseSpec::Csv(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read the base series {path}"))?;
            let series =
                twin::base::BaseSeries::from_csv(&text).with_context(|| format!("in {path}"))?;
            twin::sim::BaseSource::Series(series)
        }
    })
}

#[derive(Debug, Serialize)]
struct BaseOutput {
    base: String,
    run: twin::sim::BaseRun,
    /// The linear model's jitter for the axis the profile moves.
    predicted: Option<twin::base::Disturbance>,
}

/// `laser simulate --base`.
fn run_base(args: &Args, config: &twin::Config, spec: &twin::base::BaseSpec) -> Result<()> {
    let source = base_source(spec)?;
    let run = twin::sim::run_on_base(config, source, args.duration).context("cannot simulate")?;
    let predicted = match spec {
        twin::base::BaseSpec::Motion(m) => {
            match m.axis().and_then(twin::base::BaseAxis::disturbs) {
                Some(axis) => {
                    let delay = config
                        .sim
                        .resolve()?
                        .equivalent_delay_ms()
                        .min(twin::model::MAX_DELAY_MS);
                    let c = config.axis(axis);
                    Some(twin::base::disturbance(
                        axis,
                        &c.plant,
                        &c.gains,
                        delay,
                        &config.screen,
                        m,
                    )?)
                }
                None => None,
            }
        }
        twin::base::BaseSpec::Csv(_) => None,
    };
    let base = match spec {
        twin::base::BaseSpec::Motion(m) => m.to_string(),
        twin::base::BaseSpec::Csv(p) => format!("csv:{p}"),
    };
    let out = BaseOutput {
        base,
        run,
        predicted,
    };
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&out)?)?;
        return Ok(());
    }
    out!("{}", base_text(&out))?;
    Ok(())
}

/// `laser simulate --base` in words.
fn base_text(out: &BaseOutput) -> String {
    let mut text = format!(
        "base {}: {} s simulated (the coupled gimbal), jitter from {} s on\n",
        out.base, out.run.duration_s, out.run.measured_from_s
    );
    for (name, j) in [("yaw", out.run.yaw), ("pitch", out.run.pitch)] {
        match j {
            Some(j) => {
                let _ = writeln!(
                    text,
                    "  {name:<5} RMS {:.4} px ({:.4} cm, {:.1} urad), peak {:.4} px ({:.4} cm, {:.1} urad)",
                    j.rms_px, j.rms_cm, j.rms_urad, j.peak_px, j.peak_cm, j.peak_urad
                );
            }
            None => {
                let when = out.run.left_screen_s.map_or_else(String::new, |t| {
                    format!(" (it left the screen at {t:.4} s)")
                });
                let _ = writeln!(
                    text,
                    "  {name:<5} no jitter: the dot was off the screen in the measured half{when}"
                );
            }
        }
    }
    if let (Some(t), Some(_), Some(_)) = (out.run.left_screen_s, out.run.yaw, out.run.pitch) {
        let _ = writeln!(
            text,
            "  the dot left the screen at {t:.4} s, before the measured half, and came back"
        );
    }
    if let Some(d) = &out.predicted
        && let Some(j) = d.jitter
    {
        let _ = writeln!(
            text,
            "  linear model ({}, S times the base angle): RMS {:.4} px, peak {:.4} px",
            d.axis, j.rms_px, j.peak_px
        );
    }
    text
}

/// Sets a still base for the step unless `with_base`; the note that says
/// what was done with the parameter file's `[base]` profile, if it has one.
fn still_for_the_step(config: &mut twin::Config, with_base: bool) -> Option<String> {
    let profile = config.base.profile;
    if profile == twin::base::BaseMotion::Still {
        return None;
    }
    if with_base {
        return Some(format!(
            "the step is on the parameter file's moving base ({profile}): the metrics include \
             the base's motion"
        ));
    }
    config.base = twin::base::BaseParams::default();
    Some(format!(
        "the parameter file's [base] profile ({profile}) is left out: the step is on a still base \
         (--with-base steps on it; --base SPEC measures the jitter)"
    ))
}

#[derive(Debug, Serialize)]
struct Output<'a> {
    axis: Axis,
    gains: Gains,
    step_cm: f64,
    duration_s: f64,
    timing: &'a Timing,
    step: Option<StepInfo>,
    left_screen_s: Option<f64>,
    /// The base the step ran on (`still`, or the file's profile with
    /// `--with-base`).
    base: String,
    /// What was done with the parameter file's `[base]` profile.
    #[serde(skip_serializing_if = "Option::is_none")]
    note: Option<String>,
    /// The step over the units the data allows (`--uncertainty`).
    #[serde(skip_serializing_if = "Option::is_none")]
    uncertainty: Option<twin::sim::spread::StepSpread>,
}

/// Runs `laser simulate`.
pub fn run(args: &Args) -> Result<()> {
    let mut config = args.config.load()?;
    if let Some(p) = args.profile {
        config.sim.profile = p;
    }
    let gains = args.gains.apply(config.axis(args.axis).gains)?;
    config.axis_mut(args.axis).gains = gains;
    let timing = config.sim.resolve().context("invalid [sim] parameters")?;
    if let Some(spec) = &args.base {
        return run_base(args, &config, spec);
    }
    let note = still_for_the_step(&mut config, args.with_base);
    if let Some(n) = &note {
        tracing::warn!("{n}");
    }
    // The CSV is written while the run streams: nothing is kept.
    let mut csv = match &args.csv {
        Some(path) => Some(CsvSink::create(path)?),
        None => None,
    };
    let run = run_step_streaming(&config, args.axis, args.step_cm, args.duration, |t, s| {
        if let Some(sink) = csv.as_mut() {
            sink.row(t, s);
        }
    })
    .context("cannot simulate")?;
    if let Some(sink) = csv {
        sink.finish()?;
    }
    let uncertainty = if args.uncertainty {
        let (std, delay_std_ms) = super::analyze::spread(&config, args.axis, "--uncertainty")?;
        let req = twin::model::uncertainty::Request {
            confidence: args.confidence,
            samples: args.samples,
            seed: args.seed,
            delay_std_ms,
        };
        Some(
            twin::sim::spread::step_spread(
                &config,
                args.axis,
                args.step_cm,
                args.duration,
                &std,
                &req,
            )
            .context("--uncertainty")?,
        )
    } else {
        None
    };
    let out = Output {
        axis: args.axis,
        gains,
        step_cm: args.step_cm,
        duration_s: args.duration,
        timing: &timing,
        step: run.metrics,
        left_screen_s: run.left_screen_s,
        base: config.base.profile.to_string(),
        note,
        uncertainty,
    };
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&out)?)?;
    } else {
        out!("{}", report(&out))?;
    }
    Ok(())
}

/// The CSV file of `--csv`, written row by row; the first write error is
/// kept and reported at the end.
struct CsvSink {
    path: PathBuf,
    w: std::io::BufWriter<std::fs::File>,
    error: Option<std::io::Error>,
}

impl CsvSink {
    fn create(path: &PathBuf) -> Result<Self> {
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot write {}", path.display()))?;
        let mut sink = Self {
            path: path.clone(),
            w: std::io::BufWriter::new(file),
            error: None,
        };
        let header = "t_s,aim_cm,dot_cm,measured_cm,error_cm,theta_rad,omega_rad_s,v_c,v_pwm,\
                      current_a,saturated,on_screen";
        if let Err(e) = writeln!(sink.w, "{header}") {
            sink.error = Some(e);
        }
        Ok(sink)
    }

    fn row(&mut self, t: f64, s: &AxisState) {
        if self.error.is_some() {
            return;
        }
        let opt = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_default();
        let written = writeln!(
            self.w,
            "{t},{},{},{},{},{},{},{},{},{},{},{}",
            s.aim_cm,
            opt(s.dot_cm),
            opt(s.measured_cm),
            opt(s.error_cm),
            s.theta_rad,
            s.omega_rad_s,
            s.v_c,
            s.v_pwm,
            s.current_a,
            s.saturated,
            s.on_screen
        );
        if let Err(e) = written {
            self.error = Some(e);
        }
    }

    fn finish(mut self) -> Result<()> {
        let flushed = self.w.flush();
        match self.error.take().map_or(flushed, Err) {
            Ok(()) => Ok(()),
            Err(e) => Err(e).with_context(|| format!("cannot write {}", self.path.display())),
        }
    }
}

fn report(o: &Output<'_>) -> String {
    let t = o.timing;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{} axis, {} cm step, {} s simulated   Kp = {}  Ki = {}  Kd = {}  N = {}",
        o.axis, o.step_cm, o.duration_s, o.gains.kp, o.gains.ki, o.gains.kd, o.gains.n
    );
    let _ = writeln!(
        out,
        "profile {}: plant {:.0} Hz, controller {:.0} Hz{}, camera {:.1} fps, latency {:.1} ms{}",
        t.profile.name(),
        1.0 / t.plant_dt_s,
        1.0 / t.controller_dt_s(),
        if t.continuous() { " (continuous)" } else { "" },
        1.0 / t.camera_dt_s(),
        t.camera_latency_s() * 1e3,
        if t.quantize { ", whole pixels" } else { "" }
    );
    if let Some(note) = &o.note {
        let _ = writeln!(out, "note: {note}");
    }
    if let Some(t) = o.left_screen_s {
        let _ = writeln!(
            out,
            "the dot left the screen at t = {t:.4} s: no step metrics"
        );
        return out;
    }
    let Some(s) = o.step else {
        let _ = writeln!(
            out,
            "no step metrics: the response did not reach its final value"
        );
        return out;
    };
    let cell = |v: Option<f64>| v.map_or_else(|| "none".into(), |v| format!("{v:.5}"));
    let _ = writeln!(out, "  rise time 10-90 % (s)   {}", cell(s.rise_time_s));
    let _ = writeln!(out, "  settling time 2 % (s)   {}", cell(s.settling_time_s));
    let _ = writeln!(out, "  overshoot (%)           {:.4}", s.overshoot_pct);
    let _ = writeln!(out, "  peak (cm)               {:.5}", s.peak);
    let _ = writeln!(out, "  peak time (s)           {:.5}", s.peak_time_s);
    let _ = writeln!(out, "  steady state (cm)       {:.5}", s.steady_state);
    if let Some(u) = &o.uncertainty {
        spread_section(&mut out, u);
    }
    out
}

/// The step over the units, in words.
fn spread_section(out: &mut String, u: &twin::sim::spread::StepSpread) {
    let _ = writeln!(
        out,
        "\nOver {} units the parameters' uncertainty allows (seed {}, {} % central intervals; {} \
         with metrics)",
        u.samples,
        u.seed,
        (u.confidence * 1000.0).round() / 10.0,
        u.with_metrics
    );
    let cell = |v: Option<f64>| v.map_or_else(|| "-".into(), |v| format!("{v:.5}"));
    for (name, i) in &u.intervals {
        let _ = writeln!(
            out,
            "  {name:<22} {:>10} [{}, {}]",
            cell(i.nominal),
            cell(i.lo),
            cell(i.hi)
        );
    }
    let w = &u.worst;
    let what = match (&w.step, w.left_screen_s) {
        (_, Some(t)) => format!("the dot left the screen at {t:.4} s"),
        (Some(s), None) => format!("overshoot {:.3} %", s.overshoot_pct),
        (None, None) => "no metrics: it did not settle within the run".to_owned(),
    };
    let _ = writeln!(out, "  worst unit: {what}, with {}", w.words(&u.uncertain));
    // A few of the envelope's points: where the units spread most.
    let e = &u.envelope;
    let widest = (0..e.t_s.len())
        .filter_map(|k| Some((k, e.hi[k]? - e.lo[k]?)))
        .max_by(|a, b| a.1.total_cmp(&b.1));
    if let Some((k, width)) = widest {
        let _ = writeln!(
            out,
            "  envelope ({} points in --json): widest at {:.4} s, [{}, {}] cm about {} cm \
             ({width:.4} cm)",
            e.t_s.len(),
            e.t_s[k],
            cell(e.lo[k]),
            cell(e.hi[k]),
            cell(e.nominal[k])
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on_a_moving_base() -> twin::Config {
        let mut c = twin::Config::default();
        c.base.profile = "sine:axis=z,f=2,deg=1".parse().expect("profile");
        c
    }

    #[test]
    fn a_base_profile_in_the_file_is_left_out_of_the_step_and_said() {
        let mut c = on_a_moving_base();
        let note = still_for_the_step(&mut c, false).expect("a note");
        assert!(
            note.contains("sine:axis=z,f=2,deg=1") && note.contains("still"),
            "{note}"
        );
        assert_eq!(c.base.profile, twin::base::BaseMotion::Still);
        // The step's metrics are the loop's (8.2 % overshoot), not the
        // base's (177 %).
        let run = run_step_streaming(&c, Axis::Yaw, 0.5, 2.0, |_, _| {}).expect("run");
        let overshoot = run.metrics.expect("metrics").overshoot_pct;
        assert!(overshoot < 20.0, "{overshoot}");
        // Asked for, the base stays, and the note says the metrics hold it.
        let mut c = on_a_moving_base();
        let note = still_for_the_step(&mut c, true).expect("a note");
        assert!(note.contains("include"), "{note}");
        assert_ne!(c.base.profile, twin::base::BaseMotion::Still);
        // A still base: nothing to say.
        assert_eq!(
            still_for_the_step(&mut twin::Config::default(), false),
            None
        );
    }

    #[test]
    fn a_base_runs_text_says_when_the_dot_left_in_words() {
        let out = BaseOutput {
            base: "csv:pulse.csv".into(),
            run: twin::sim::BaseRun {
                duration_s: 4.0,
                measured_from_s: 2.0,
                yaw: None,
                pitch: None,
                left_screen_s: Some(0.2092),
            },
            predicted: None,
        };
        let text = base_text(&out);
        assert!(text.contains("left the screen at 0.2092 s"), "{text}");
        assert!(!text.contains("Some("), "{text}");
    }
}
