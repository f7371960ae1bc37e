//! `laser analyze`: the paper's tables, computed for any gains and plant.

use std::fmt::Write as _;

use anyhow::{Context, Result};
use twin::analysis::{Margins, StepInfo};
use twin::model::{SampledStability, sampled_stability};
use twin::sim::Profile;
use twin::{Analysis, Axis, Config, Gains, PlantParams};

use laser_kit::ConfigArgs;
use laser_kit::{out, outln};

/// Arguments of `laser analyze`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Axis to analyse: yaw or pitch.
    #[arg(long, default_value = "yaw", value_parser = laser_kit::axis())]
    pub axis: Axis,
    /// The parameter file.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Gains in place of the file's.
    #[command(flatten)]
    pub gains: GainArgs,
    /// Pure sensor (camera) delay, ms (0 to 1000): the loop's stability
    /// and margins with it (`closed_loop_with_delay`).
    #[arg(
        long,
        value_name = "T",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub delay_ms: f64,
    /// Sampling profile in place of the parameter file's `[sim]` one.
    /// Unless the loop is continuous (`paper`), the sampled loop is also
    /// analysed exactly as the simulation runs it (`closed_loop_sampled`:
    /// ZOH plant, the controller's recursion, the camera's frames and
    /// latency).
    #[arg(long, value_parser = laser_kit::one_of::<Profile>(&Profile::NAMES))]
    pub profile: Option<Profile>,
    /// Base motion: how the loop rejects it and the pointing jitter of
    /// this profile (`still`, `sine:axis=z,f=2,deg=1`,
    /// `sines:axis=z,f=1;3,deg=0.5;0.2`,
    /// `random:axis=y,lo=1,hi=20,rms_dps=1,seed=3`), from the linear model
    /// with the delay; the `disturbance` section [default: the parameter
    /// file's `[base]` profile].
    #[arg(long, value_name = "SPEC")]
    pub base: Option<twin::base::BaseMotion>,
    /// Skew of the disk margins (`disk_margin`): 0 the balanced disk, 1
    /// the sensitivity's (alpha = 1/Ms), -1 the complementary
    /// sensitivity's; from -1000 to 1000.
    #[arg(
        long,
        value_name = "S",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub skew: f64,
    /// The figures over the units the parameter file's uncertainty
    /// allows (`[yaw.plant_std]`, `[sim] camera_latency_std_ms`): nominal,
    /// central interval, worst unit, fraction unstable.
    #[arg(long)]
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
        default_value_t = 2000,
        requires = "uncertainty"
    )]
    pub samples: usize,
    /// Seed of the draw, with `--uncertainty`.
    #[arg(long, value_name = "S", default_value_t = 1, requires = "uncertainty")]
    pub seed: u64,
    /// Print the analysis as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `--kp --ki --kd --n`: gains that replace the parameter file's.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct GainArgs {
    /// Proportional gain Kp, V/rad.
    #[arg(long, value_name = "X", allow_negative_numbers = true)]
    pub kp: Option<f64>,
    /// Integral gain Ki, V/(rad s).
    #[arg(long, value_name = "X", allow_negative_numbers = true)]
    pub ki: Option<f64>,
    /// Derivative gain Kd, V s/rad.
    #[arg(long, value_name = "X", allow_negative_numbers = true)]
    pub kd: Option<f64>,
    /// Derivative filter coefficient N, rad/s.
    #[arg(long, value_name = "X", allow_negative_numbers = true)]
    pub n: Option<f64>,
}

impl GainArgs {
    /// `base` with the gains given on the command line, checked.
    pub fn apply(&self, base: Gains) -> Result<Gains> {
        let g = Gains {
            kp: self.kp.unwrap_or(base.kp),
            ki: self.ki.unwrap_or(base.ki),
            kd: self.kd.unwrap_or(base.kd),
            n: self.n.unwrap_or(base.n),
        };
        g.validate().context("invalid gains")?;
        Ok(g)
    }
}

/// Runs `laser analyze`.
pub fn run(args: &Args) -> Result<()> {
    let config = args.config.load()?;
    let analysis = analyze(args, &config)?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&analysis)?)?;
    } else {
        let plant = config.axis(args.axis).plant;
        out!("{}", report(&analysis, &plant))?;
    }
    Ok(())
}

/// The analysis the arguments ask for.
pub fn analyze(args: &Args, config: &Config) -> Result<Analysis> {
    let axis = config.axis(args.axis);
    let gains = args.gains.apply(axis.gains)?;
    let mut sim = config.sim;
    if let Some(p) = args.profile {
        sim.profile = p;
    }
    let timing = sim.resolve().context("invalid [sim] parameters")?;
    let mut a = twin::analyze(args.axis, &axis.plant, &gains, args.delay_ms)
        .with_context(|| format!("cannot analyse the {} axis", args.axis))?;
    if args.skew != 0.0 {
        a = twin::model::with_skew(a, &axis.plant, args.skew).context("--skew")?;
    }
    let from_file =
        (config.base.profile != twin::base::BaseMotion::Still).then_some(config.base.profile);
    if let Some(base) = &args.base.or(from_file) {
        a.disturbance = Some(
            twin::base::disturbance(
                args.axis,
                &axis.plant,
                &gains,
                args.delay_ms,
                &config.screen,
                base,
            )
            .with_context(|| format!("cannot analyse base motion on the {} axis", args.axis))?,
        );
    }
    if args.uncertainty {
        let (std, delay_std_ms) = spread(config, args.axis, "--uncertainty")?;
        let req = twin::model::uncertainty::Request {
            confidence: args.confidence,
            samples: args.samples,
            seed: args.seed,
            delay_std_ms,
        };
        a.uncertainty = Some(
            twin::model::uncertainty::uncertainty(
                args.axis,
                &axis.plant,
                &std,
                &gains,
                args.delay_ms,
                &req,
            )
            .context("--uncertainty")?,
        );
    }
    if !timing.continuous() {
        // The continuous loop with the equivalent delay stands in for a
        // sampled loop too large to lift, as in the twin.
        match sampled_stability(&axis.plant, &gains, &timing) {
            Ok(sampled) => a.closed_loop_sampled = Some(sampled),
            Err(e) => tracing::warn!(
                "no exact sampled analysis of the {} axis ({e}); the continuous loop with its \
                 equivalent delay is given",
                args.axis
            ),
        }
    }
    Ok(a)
}

/// Published values of the paper, for the column beside the computed ones.
struct Published {
    rise_s: f64,
    settling_s: f64,
    overshoot_pct: f64,
    peak: f64,
    gain_margin_db: f64,
    phase_margin_deg: f64,
    gain_crossover_hz: f64,
}

const PAPER_SIMULATION: Published = Published {
    rise_s: 0.0119,
    settling_s: 0.2,
    overshoot_pct: 8.47,
    peak: 1.08,
    gain_margin_db: 11.8,
    phase_margin_deg: 120.0,
    gain_crossover_hz: 15.0,
};

const PAPER_EXPERIMENT: Published = Published {
    rise_s: 0.027,
    settling_s: 0.54,
    overshoot_pct: 62.0,
    peak: 1.62,
    gain_margin_db: 9.33,
    phase_margin_deg: 17.0,
    gain_crossover_hz: 9.55,
};

fn fmt_num(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let digits = 4 - (v.abs().log10().floor() as i32 + 1);
    if (-2..=8).contains(&digits) {
        format!("{:.*}", digits.max(0) as usize, v)
    } else {
        format!("{v:.4e}")
    }
}

fn cell(v: Option<f64>) -> String {
    v.map_or_else(|| "none".into(), fmt_num)
}

fn row(out: &mut String, label: &str, computed: Option<f64>, paper: Option<f64>) {
    let paper = paper.map_or_else(|| "-".into(), |v| v.to_string());
    let _ = writeln!(out, "  {label:<34} {:>12} {paper:>12}", cell(computed));
}

fn margin_rows(out: &mut String, m: &Margins, paper: Option<&Published>) {
    row(
        out,
        "gain margin (dB)",
        m.gain_margin_db,
        paper.map(|p| p.gain_margin_db),
    );
    row(out, "  at phase crossover (Hz)", m.phase_crossover_hz, None);
    row(
        out,
        "phase margin (deg)",
        m.phase_margin_deg,
        paper.map(|p| p.phase_margin_deg),
    );
    row(
        out,
        "  at gain crossover (Hz)",
        m.gain_crossover_hz,
        paper.map(|p| p.gain_crossover_hz),
    );
}

fn step_rows(out: &mut String, s: Option<&StepInfo>, paper: Option<&Published>) {
    row(
        out,
        "rise time 10-90 % (s)",
        s.and_then(|s| s.rise_time_s),
        paper.map(|p| p.rise_s),
    );
    row(
        out,
        "settling time 2 % (s)",
        s.and_then(|s| s.settling_time_s),
        paper.map(|p| p.settling_s),
    );
    row(
        out,
        "overshoot (%)",
        s.map(|s| s.overshoot_pct),
        paper.map(|p| p.overshoot_pct),
    );
    row(out, "peak", s.map(|s| s.peak), paper.map(|p| p.peak));
    row(out, "peak time (s)", s.map(|s| s.peak_time_s), None);
    row(out, "steady state", s.map(|s| s.steady_state), None);
}

fn section(out: &mut String, title: &str) {
    let _ = writeln!(
        out,
        "\n{title}\n  {:<34} {:>12} {:>12}",
        "", "computed", "paper"
    );
}

/// The readable report, laid out like the paper's tables.
#[must_use]
pub fn report(a: &Analysis, plant: &PlantParams) -> String {
    let paper_plant = *plant == PlantParams::PAPER;
    let mut out = String::new();
    let published = header(&mut out, a, paper_plant);
    plant_section(&mut out, &a.plant, paper_plant);
    closed_loop_section(&mut out, a, published);
    if a.delay_ms > 0.0 {
        delay_section(&mut out, &a.closed_loop_with_delay);
    }
    if let Some(s) = &a.closed_loop_sampled {
        sampled_section(&mut out, s);
    }
    if let Some(d) = &a.disturbance {
        disturbance_section(&mut out, d);
    }
    if let Some(u) = &a.uncertainty {
        uncertainty_section(&mut out, u, a.delay_ms);
    }
    out
}

/// What the parameter file says is uncertain about `axis`: the plant's
/// stds and the camera latency's, ms; refused for `flag` when nothing is.
pub(crate) fn spread(
    config: &twin::Config,
    axis: Axis,
    flag: &str,
) -> Result<(twin::params::plant::PlantStd, f64)> {
    let std = config.axis(axis).known();
    let delay_std_ms = config.sim.camera_latency_std_ms.unwrap_or(0.0);
    if std.is_exact() && delay_std_ms == 0.0 {
        anyhow::bail!(
            "{flag}: the parameter file says nothing is uncertain: give [{axis}.plant_std] \
             (a standard deviation for keys of [{axis}.plant]) or [sim] camera_latency_std_ms"
        );
    }
    Ok((std, delay_std_ms))
}

/// The figures over the units the uncertainty allows.
fn uncertainty_section(out: &mut String, u: &twin::model::uncertainty::Uncertainty, delay_ms: f64) {
    let _ = writeln!(
        *out,
        "\nOver {} units the parameters' uncertainty allows ({} % central intervals{})",
        u.samples,
        (u.confidence * 1000.0).round() / 10.0,
        if delay_ms > 0.0 {
            format!(", the margins with the {} ms delay", fmt_num(delay_ms))
        } else {
            String::new()
        }
    );
    let _ = writeln!(
        *out,
        "  {:<34} {:>12}",
        "unstable",
        format!("{} %", fmt_num(u.p_unstable * 100.0))
    );
    for (name, i) in &u.intervals {
        let range = match (i.lo, i.hi) {
            (Some(lo), Some(hi)) => format!("[{}, {}]", fmt_num(lo), fmt_num(hi)),
            _ => "-".to_owned(),
        };
        let _ = writeln!(*out, "  {:<34} {:>12} {range}", name, cell(i.nominal));
    }
    let w = &u.worst;
    let _ = writeln!(
        *out,
        "  worst unit: {}, phase margin {} deg: {}",
        if w.stable { "stable" } else { "UNSTABLE" },
        cell(w.phase_margin_deg),
        w.words(&u.uncertain)
    );
}

/// Base motion: rejection, and the jitter of the profile.
fn disturbance_section(out: &mut String, d: &twin::base::Disturbance) {
    let _ = writeln!(
        *out,
        "\nBase motion {} (linear model, the base angle an output disturbance, {} ms delay)",
        d.profile,
        fmt_num(d.delay_ms)
    );
    let _ = writeln!(
        *out,
        "  sensitivity peak Ms {} at {} Hz; |S| below -3 dB up to {} Hz",
        cell(d.ms),
        cell(d.ms_hz),
        cell(d.rejection_bandwidth_hz)
    );
    let picks: Vec<String> = d
        .rejection
        .iter()
        .step_by(5)
        .map(|p| format!("{} Hz {} dB", fmt_num(p.hz), fmt_num(p.db)))
        .collect();
    let _ = writeln!(*out, "  |S| (error over base angle): {}", picks.join(", "));
    match (&d.jitter, d.acts_on) {
        (Some(j), _) => {
            let _ = writeln!(
                *out,
                "  jitter on {}: RMS {} px ({} cm, {} urad), peak {} px ({} cm, {} urad)",
                d.axis,
                fmt_num(j.rms_px),
                fmt_num(j.rms_cm),
                fmt_num(j.rms_urad),
                fmt_num(j.peak_px),
                fmt_num(j.peak_cm),
                fmt_num(j.peak_urad)
            );
        }
        (None, Some(other)) if other != d.axis => {
            let _ = writeln!(
                *out,
                "  the profile moves the {other} axis: analyse it with --axis {other}"
            );
        }
        (None, None) if d.profile.axis().is_some() => {
            let _ = writeln!(*out, "  roll about the line of sight does not move the dot");
        }
        (None, _) if d.ms.is_none() => {
            let _ = writeln!(*out, "  no jitter figure: the loop is unstable");
        }
        (None, _) => {}
    }
}

/// The sampled loop: rates, the verdict from the poles, the margins.
fn sampled_section(out: &mut String, s: &SampledStability) {
    let _ = writeln!(
        *out,
        "\nSampled loop, exact: plant {} Hz, controller {} Hz, camera {} fps, latency {} ms",
        fmt_num(s.plant_rate_hz),
        fmt_num(s.controller_rate_hz),
        fmt_num(s.camera_rate_hz),
        fmt_num(s.camera_latency_ms)
    );
    let verdict = if s.stable {
        "stable".to_owned()
    } else {
        format!(
            "UNSTABLE: {} poles outside the unit circle",
            s.unstable_poles
        )
    };
    let _ = writeln!(
        *out,
        "  {verdict}; largest pole |z| = {} per {} ms ({} per controller sample)",
        fmt_num(s.max_pole_magnitude),
        fmt_num(s.period_s * 1e3),
        fmt_num(s.max_pole_magnitude_per_sample)
    );
    if !s.frequency_response {
        let _ = writeln!(
            *out,
            "  periodic loop ({} frames per {} controller samples): gain margins from the poles, \
             no phase margin",
            s.frames_per_period, s.samples_per_period
        );
    }
    margin_rows(out, &s.margins, None);
}

/// The gains line; the paper's column for them, when it has one.
fn header(out: &mut String, a: &Analysis, paper_plant: bool) -> Option<&'static Published> {
    let g = a.gains;
    let (set, published) = if g == Gains::PAPER_TUNED {
        (
            "the paper's tuned gains, \"Simulation\" column",
            Some(&PAPER_SIMULATION),
        )
    } else if g == Gains::PAPER_HARDWARE {
        (
            "the paper's hardware gains, \"Experiment\" column",
            Some(&PAPER_EXPERIMENT),
        )
    } else {
        ("gains not in the paper", None)
    };
    let published = published.filter(|_| paper_plant);
    let _ = writeln!(
        *out,
        "{} axis   Kp = {}  Ki = {}  Kd = {}  N = {}   ({set})",
        a.axis, g.kp, g.ki, g.kd, g.n
    );
    if !paper_plant {
        let _ = writeln!(
            out,
            "plant parameters differ from the paper's Table I: no published values shown"
        );
    }
    published
}

fn plant_section(out: &mut String, p: &twin::PlantAnalysis, paper_plant: bool) {
    section(out, "Open-loop plant (Table II)");
    let pp = |v: f64| paper_plant.then_some(v);
    let _ = writeln!(*out, " v_c -> omega, unit step (rad/s)");
    let vs = p.velocity_step.as_ref();
    row(
        out,
        "rise time 10-90 % (s)",
        vs.and_then(|s| s.rise_time_s),
        pp(0.11),
    );
    row(
        out,
        "settling time 2 % (s)",
        vs.and_then(|s| s.settling_time_s),
        pp(0.198),
    );
    row(out, "overshoot (%)", vs.map(|s| s.overshoot_pct), pp(0.0));
    row(out, "peak (rad/s)", vs.map(|s| s.peak), pp(31.65));
    row(
        out,
        "steady state (rad/s)",
        vs.map(|s| s.steady_state),
        None,
    );
    let _ = writeln!(*out, " v_c -> omega, unit impulse");
    row(
        out,
        "peak (rad/s)",
        Some(p.velocity_impulse.peak),
        pp(585.0),
    );
    row(
        out,
        "peak time (s)",
        Some(p.velocity_impulse.peak_time_s),
        pp(0.0067),
    );
    let _ = writeln!(*out, " v_c -> theta with Gc = 1");
    let ol = &p.open_loop_margins;
    row(out, "gain margin (dB)", ol.gain_margin_db, pp(-16.9));
    row(
        out,
        "  at phase crossover (Hz)",
        ol.phase_crossover_hz,
        pp(14.7),
    );
    row(out, "phase margin (deg)", ol.phase_margin_deg, pp(-28.7));
    row(
        out,
        "  at gain crossover (Hz)",
        ol.gain_crossover_hz,
        pp(37.1),
    );
}

fn closed_loop_section(out: &mut String, a: &Analysis, published: Option<&Published>) {
    let c = &a.closed_loop;
    section(out, "Closed loop, unity feedback on theta (Tables III-IV)");
    let _ = writeln!(
        *out,
        "  {:<34} {:>12}",
        "stable",
        if c.stable { "yes" } else { "NO" }
    );
    if c.stable {
        step_rows(out, c.step.as_ref(), published);
    } else {
        let _ = writeln!(*out, "  (no step response: the closed loop is unstable)");
    }
    margin_rows(out, &c.margins, published);
    if c.stable {
        row(out, "delay margin (ms)", c.delay_margin_ms, None);
    }
    disk_rows(out, c.disk_margin.as_ref());
    let poles: Vec<String> = c
        .poles
        .iter()
        .map(|[re, im]| {
            if *im == 0.0 {
                fmt_num(*re)
            } else {
                format!(
                    "{}{}{}j",
                    fmt_num(*re),
                    if *im < 0.0 { "-" } else { "+" },
                    fmt_num(im.abs())
                )
            }
        })
        .collect();
    let _ = writeln!(*out, "  poles (rad/s): {}", poles.join(", "));
}

/// The disk margin: alpha, the gain interval and the phase it survives
/// together, and where.
fn disk_rows(out: &mut String, d: Option<&twin::analysis::DiskMargin>) {
    let Some(d) = d else { return };
    let db = |v: Option<f64>, inf: &str| v.map_or_else(|| inf.to_owned(), |v| format!("{v:+.2}"));
    let skew = if d.skew == 0.0 {
        String::new()
    } else {
        format!(", skew {}", fmt_num(d.skew))
    };
    let _ = writeln!(
        *out,
        "  {:<34} {:>12}",
        format!("disk margin alpha{skew}"),
        fmt_num(d.alpha)
    );
    let _ = writeln!(
        *out,
        "  {:<34} {:>12}",
        "  with it: gain (dB), phase (deg)",
        format!(
            "[{}, {}], {}",
            db(d.gain_margin_db[0], "-inf"),
            db(d.gain_margin_db[1], "+inf"),
            fmt_num(d.phase_margin_deg)
        )
    );
    if d.alpha > 0.0 {
        let _ = writeln!(*out, "  {:<34} {:>12}", "  smallest at (Hz)", fmt_num(d.hz));
    }
}

/// The loop with its delay: the verdict in words first, then the margins
/// (unwrapped: worse is lower) and every crossing.
fn delay_section(out: &mut String, d: &twin::analysis::DelayedStability) {
    let _ = writeln!(*out, "\nWith a {} ms sensor delay", fmt_num(d.delay_ms));
    let verdict = match (d.stable, d.delay_left_ms) {
        (true, Some(left)) => format!(
            "stable: {} ms of delay still in hand (delay margin {} ms)",
            fmt_num(left),
            fmt_num(left + d.delay_ms)
        ),
        (true, None) => "stable".to_owned(),
        (false, Some(left)) => format!(
            "UNSTABLE: the delay exceeds the delay margin ({} ms) by {} ms; {} closed-loop poles \
             in the right half-plane",
            fmt_num(left + d.delay_ms),
            fmt_num(-left),
            d.unstable_poles
        ),
        (false, None) => format!(
            "UNSTABLE: {} closed-loop poles in the right half-plane",
            d.unstable_poles
        ),
    };
    let _ = writeln!(*out, "  {verdict}");
    margin_rows(out, &d.margins, None);
    disk_rows(out, d.disk_margin.as_ref());
    let list = |v: Vec<String>| {
        if v.is_empty() {
            "none".to_owned()
        } else {
            v.join(", ")
        }
    };
    let gains = d
        .all
        .gain
        .iter()
        .map(|g| format!("{} dB @ {} Hz", fmt_num(g.db), fmt_num(g.hz)));
    let phases = d
        .all
        .phase
        .iter()
        .map(|p| format!("{} deg @ {} Hz", fmt_num(p.deg), fmt_num(p.hz)));
    let _ = writeln!(*out, "  every gain margin: {}", list(gains.collect()));
    let _ = writeln!(*out, "  every phase margin: {}", list(phases.collect()));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_keep_four_significant_digits() {
        assert_eq!(fmt_num(0.012057), "0.01206");
        assert_eq!(fmt_num(14.0457), "14.05");
        assert_eq!(fmt_num(-16.817), "-16.82");
        assert_eq!(fmt_num(580.19), "580.2");
        assert_eq!(fmt_num(0.0), "0");
    }
}
