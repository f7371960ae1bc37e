//! `laser validate`: the twin against the real gimbal from a recording of
//! both (see [`crate::validate`] for the clocks and the segments).

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Result;
use twin::analysis::StepInfo;

use crate::read::{End, Stream};
use crate::validate::{Gathered, StepTest, ValidateOptions, Validation, validate_gathered};
use laser_kit::{out, outln};

/// Arguments of `laser validate`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// A recording with the twin and the hardware (or the emulator).
    pub file: PathBuf,
    /// The unit to validate (needed when the file holds several).
    #[arg(long, value_name = "NAME")]
    pub unit: Option<String>,
    /// Print as JSON.
    #[arg(long)]
    pub json: bool,
    /// Smallest aim step taken as a test, cm.
    #[arg(
        long,
        value_name = "CM",
        default_value_t = 0.2,
        allow_negative_numbers = true
    )]
    pub min_step_cm: f64,
    /// Another model to compare with the gimbal too, such as a file fitted
    /// by `laser identify`: each step simulated with it (and the gains in
    /// force), its NRMSE beside the twin's.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// Runs `laser validate`.
pub fn run(args: &Args) -> Result<()> {
    let model = args
        .config
        .as_ref()
        .map(|path| {
            laser_kit::ConfigArgs {
                config: Some(path.clone()),
            }
            .load()
        })
        .transpose()?;
    let options = ValidateOptions {
        unit: args.unit.clone(),
        min_step_cm: args.min_step_cm,
        model,
    };
    // Streamed: only a few numbers per state and frame are kept, not the
    // messages.
    let mut stream = Stream::open(&args.file)?;
    let mut gathered = Gathered::new();
    while let Some(m) = stream.next_message() {
        if let Some(c) = stream.channel(m.channel) {
            gathered.take(&c.topic, m.log_time_ns, &m.data);
        }
    }
    if let End::Broken { reason } = &stream.recording().end {
        tracing::warn!(
            "{} is cut short ({reason}): validating what was read",
            args.file.display()
        );
    }
    let v = validate_gathered(gathered, &options)?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        out!("{}", report(&v, &args.file.display().to_string()))?;
    }
    Ok(())
}

fn ms(s: Option<f64>) -> String {
    s.map_or_else(|| "-".to_owned(), |v| format!("{:.1}", v * 1e3))
}

fn os(i: Option<&StepInfo>) -> String {
    i.map_or_else(|| "-".into(), |i| format!("{:.1}", i.overshoot_pct))
}

fn row(s: &mut String, t: &StepTest) {
    let gains = t.gains.map_or_else(
        || "unknown".to_owned(),
        |g| format!("{} {} {} {}", g.kp, g.ki, g.kd, g.n),
    );
    let _ = writeln!(
        s,
        "{:<6} {:>8.2} {:>7.2}  {:>9} {:>9}  {:>9} {:>9}  {:>7} {:>7}  {:>7}  {:<18} {gains}",
        t.axis.name(),
        t.at_s,
        t.step_cm,
        ms(t.real.and_then(|i| i.rise_time_s)),
        ms(t.twin.and_then(|i| i.rise_time_s)),
        ms(t.real.and_then(|i| i.settling_time_s)),
        ms(t.twin.and_then(|i| i.settling_time_s)),
        os(t.real.as_ref()),
        os(t.twin.as_ref()),
        t.nrmse_pct
            .map_or_else(|| "-".into(), |v| format!("{v:.1}")),
        t.ended_by,
    );
    if let Some(m) = t.model_nrmse_pct {
        let _ = writeln!(
            s,
            "{:<6} {:>8} {:>7}  {:>9} {:>9}  {:>9} {:>9}  {:>7} {:>7}  {:>7.1}  (--config model)",
            "",
            "",
            "",
            "",
            ms(t.model.and_then(|i| i.rise_time_s)),
            "",
            ms(t.model.and_then(|i| i.settling_time_s)),
            "",
            os(t.model.as_ref()),
            m,
        );
    }
}

/// The median of the NRMSEs `f` picks, and how many tests have one.
fn median_of(v: &Validation, f: impl Fn(&StepTest) -> Option<f64>) -> Option<(f64, usize)> {
    let x: Vec<f64> = v
        .tests
        .iter()
        .filter_map(f)
        .filter(|x| x.is_finite())
        .collect();
    twin::stats::median(&x).map(|m| (m, x.len()))
}

fn report(v: &Validation, name: &str) -> String {
    let mut s = format!("{name}: unit {}, {} step tests\n", v.unit, v.tests.len());
    let _ = writeln!(
        s,
        "clocks: twin on its simulated time, hardware on its own (offset {:.6} s, from {})",
        v.hw_clock_offset_s, v.aligned_from
    );
    if let Some(l) = v.camera_latency_ms {
        let _ = writeln!(
            s,
            "camera delivery latency: median {:.1} ms, p99 {:.1} ms over {} frames",
            l.median, l.p99, l.frames
        );
    }
    let _ = writeln!(
        s,
        "\n{:<6} {:>8} {:>7}  {:>9} {:>9}  {:>9} {:>9}  {:>7} {:>7}  {:>7}  {:<18} gains (kp ki kd n)",
        "axis",
        "at s",
        "step",
        "rise ms",
        "(twin)",
        "settle ms",
        "(twin)",
        "OS %",
        "(twin)",
        "NRMSE %",
        "window ended by",
    );
    for t in &v.tests {
        row(&mut s, t);
    }
    if v.tests.is_empty() {
        s.push_str("no aim steps with both twin and camera data\n");
    }
    if let (Some((twin, n)), Some((model, m))) = (
        median_of(v, |t| t.nrmse_pct),
        median_of(v, |t| t.model_nrmse_pct),
    ) {
        let _ = writeln!(
            s,
            "\nmedian NRMSE against the gimbal: twin {twin:.1} % ({n} tests), --config model \
             {model:.1} % ({m} tests)"
        );
    }
    s
}
