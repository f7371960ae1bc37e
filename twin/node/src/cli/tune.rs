//! `laser tune`: PIDF gains for one axis, with the evidence.

use std::fmt::Write as _;

use anyhow::{Context, Result, bail};

use twin::analysis::Margins;
use twin::tune::{Method, Request, Shape, Tuned, tune, tune_robust};
use twin::{Axis, Config};

use laser_kit::ConfigArgs;
use laser_kit::{out, outln};

/// Arguments of `laser tune`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Axis to tune: yaw or pitch.
    #[arg(long, default_value = "yaw", value_parser = laser_kit::axis())]
    pub axis: Axis,
    /// The parameter file (its plant is tuned).
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Design method.
    #[arg(long, default_value_t = Method::Pidtune, value_parser = laser_kit::one_of::<Method>(&Method::NAMES))]
    pub method: Method,
    /// Target phase margin with the delay, deg.
    #[arg(
        long = "pm",
        value_name = "DEG",
        default_value_t = 60.0,
        allow_negative_numbers = true
    )]
    pub pm_deg: f64,
    /// The crossover, Hz, or `auto` (the highest the constraints allow).
    #[arg(long = "wc-hz", alias = "wc", value_name = "HZ|auto", default_value = "auto", value_parser = parse_wc)]
    pub wc_hz: Wc,
    /// Sensor delay in the loop, ms [default: the parameter file's `[sim]`
    /// equivalent delay, 0 for the paper profile].
    #[arg(long, value_name = "T", allow_negative_numbers = true)]
    pub delay_ms: Option<f64>,
    /// Largest sensitivity peak Ms.
    #[arg(long, value_name = "X", default_value_t = 1.7)]
    pub ms_max: f64,
    /// Smallest gain margin with the delay, dB.
    #[arg(
        long,
        value_name = "DB",
        default_value_t = 6.0,
        allow_negative_numbers = true
    )]
    pub min_gm_db: f64,
    /// The controller's shape: integral time over derivative time.
    #[arg(long, value_name = "R", default_value_t = Shape::PIDTUNE_PAPER.ti_td)]
    pub ti_td: f64,
    /// The controller's shape: derivative time over the filter's.
    #[arg(long, value_name = "A", default_value_t = Shape::PIDTUNE_PAPER.td_tf)]
    pub td_tf: f64,
    /// SIMC's closed-loop time constant, ms [default: the effective dead
    /// time, "tight"].
    #[arg(long, value_name = "MS")]
    pub tau_c_ms: Option<f64>,
    /// Design for the units the parameter file's uncertainty allows
    /// (`[yaw.plant_std]`, `[sim] camera_latency_std_ms`): the targets
    /// must hold for `--confidence` of them, not only for the nominal one.
    #[arg(long)]
    pub robust: bool,
    /// The fraction of the units the targets must hold for, with
    /// `--robust`.
    #[arg(long, value_name = "P", default_value_t = 0.95, requires = "robust")]
    pub confidence: f64,
    /// Units drawn, with `--robust`.
    #[arg(long, value_name = "N", default_value_t = 1000, requires = "robust")]
    pub samples: usize,
    /// Seed of the draw, with `--robust`.
    #[arg(long, value_name = "S", default_value_t = 1, requires = "robust")]
    pub seed: u64,
    /// Print the answer as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `--wc-hz`: a frequency or `auto`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wc(pub Option<f64>);

fn parse_wc(s: &str) -> Result<Wc, String> {
    if s == "auto" {
        return Ok(Wc(None));
    }
    s.parse::<f64>()
        .map(|v| Wc(Some(v)))
        .map_err(|_| format!("`{s}` is neither a frequency in Hz nor `auto`"))
}

/// Runs `laser tune`.
pub fn run(args: &Args) -> Result<()> {
    let config = args.config.load()?;
    let t = answer(args, &config)?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&t)?)?;
    } else {
        out!("{}", report(&t))?;
    }
    if let Some(e) = &t.error {
        bail!("the targets cannot be met: {e}");
    }
    Ok(())
}

/// The request the arguments make.
pub fn request(args: &Args, config: &Config) -> Result<Request> {
    let timing = config.sim.resolve().context("invalid [sim] parameters")?;
    let delay_ms = args
        .delay_ms
        .unwrap_or_else(|| timing.equivalent_delay_ms());
    Ok(Request {
        method: args.method,
        pm_deg: args.pm_deg,
        wc_hz: args.wc_hz.0,
        delay_ms,
        ms_max: args.ms_max,
        min_gm_db: args.min_gm_db,
        shape: Shape {
            ti_td: args.ti_td,
            td_tf: args.td_tf,
        },
        tau_c_ms: args.tau_c_ms,
        // The derivative filter of the controller `[sim]` runs.
        controller_rate_hz: Some(1.0 / timing.controller_dt_s()),
    })
}

/// The tuner's answer for the arguments.
pub fn answer(args: &Args, config: &Config) -> Result<Tuned> {
    let req = request(args, config)?;
    let plant = &config.axis(args.axis).plant;
    let tuned = if args.robust {
        if args.method == Method::Simc {
            bail!(
                "--robust raises the phase margin the nominal unit is designed for; SIMC has no \
                 such target: use --method pidtune or max-bandwidth"
            );
        }
        let (std, delay_std_ms) = super::analyze::spread(config, args.axis, "--robust")?;
        let units = twin::model::uncertainty::Request {
            confidence: args.confidence,
            samples: args.samples,
            seed: args.seed,
            delay_std_ms,
        };
        tune_robust(args.axis, plant, &std, &req, &units)
    } else {
        tune(args.axis, plant, &req)
    };
    tuned.with_context(|| format!("cannot tune the {} axis", args.axis))
}

fn num(v: Option<f64>, unit: &str) -> String {
    v.map_or_else(|| "none".to_owned(), |v| format!("{v:.4} {unit}"))
}

fn margins(out: &mut String, label: &str, m: &Margins) {
    let _ = writeln!(
        out,
        "  {label:<18} GM {} at {}, PM {} at {}",
        num(m.gain_margin_db, "dB"),
        num(m.phase_crossover_hz, "Hz"),
        num(m.phase_margin_deg, "deg"),
        num(m.gain_crossover_hz, "Hz"),
    );
}

/// The answer in words.
#[must_use]
pub fn report(t: &Tuned) -> String {
    let mut out = String::new();
    let p = match (&t.proposal, &t.best) {
        (Some(p), _) => p,
        (None, Some(b)) => {
            let _ = writeln!(out, "NOT MET: {}", t.error.as_deref().unwrap_or(""));
            let _ = writeln!(out, "best found:");
            b
        }
        (None, None) => {
            let _ = writeln!(out, "NOT MET: {}", t.error.as_deref().unwrap_or(""));
            return out;
        }
    };
    let g = p.gains;
    let _ = writeln!(
        out,
        "{} axis, {}: kp = {:.6}  ki = {:.6}  kd = {:.6e}  n = {:.3}",
        p.axis, p.method, g.kp, g.ki, g.kd, g.n
    );
    let _ = writeln!(
        out,
        "targets: PM {}{} deg, GM >= {} dB, Ms <= {}, delay {} ms, crossover {}",
        // SIMC has no phase-margin knob: the target is a floor.
        if p.method == Method::Simc { ">= " } else { "" },
        p.targets.pm_deg,
        p.targets.min_gm_db,
        p.targets.ms_max,
        p.targets.delay_ms,
        p.targets
            .wc_hz
            .map_or_else(|| "auto".to_owned(), |w| format!("{w} Hz")),
    );
    let _ = writeln!(out, "why: {}", p.why);
    let a = &p.achieved;
    margins(&mut out, "without delay", &a.margins);
    margins(&mut out, "with the delay", &a.margins_with_delay);
    let _ = writeln!(
        out,
        "  {:<18} {}; Ms {}; delay margin {}",
        "",
        if a.stable_with_delay {
            "stable with the delay"
        } else {
            "UNSTABLE with the delay"
        },
        a.ms.map_or_else(|| "none".to_owned(), |v| format!("{v:.3}")),
        num(a.delay_margin_ms, "ms"),
    );
    if let Some(s) = &a.step {
        let _ = writeln!(
            out,
            "  {:<18} rise {} s, settling {} s, overshoot {:.2} %",
            "step",
            s.rise_time_s
                .map_or_else(|| "none".to_owned(), |v| format!("{v:.4}")),
            s.settling_time_s
                .map_or_else(|| "none".to_owned(), |v| format!("{v:.4}")),
            s.overshoot_pct
        );
    }
    let _ = writeln!(
        out,
        "shape: Ti/Td {:.3}, Td/Tf {:.3}; the crossover is bound by {}",
        p.shape.ti_td, p.shape.td_tf, p.bound_by
    );
    if let Some(r) = &t.robust {
        robust_section(&mut out, r, &p.gains);
    }
    out
}

/// What a design for the units gives over them.
fn robust_section(out: &mut String, r: &twin::tune::Robust, gains: &twin::Gains) {
    let pct = |v: f64| format!("{:.1} %", v * 100.0);
    let _ = writeln!(
        out,
        "over {} units the data allows (seed {}): the targets hold for {} (asked: {}), designed \
         for PM {:.2} deg on the nominal unit",
        r.samples,
        r.seed,
        pct(r.met),
        pct(r.confidence),
        r.design_pm_deg
    );
    for b in &r.breaks {
        let _ = writeln!(out, "  {} breaks first for {}", b.bound, pct(b.share));
    }
    let n = &r.nominal;
    if n.gains != *gains {
        let _ = writeln!(
            out,
            "  the nominal design (kp = {:.6}  ki = {:.6}  kd = {:.6e}  n = {:.3}, crossover {}) \
             keeps them for {}; this one gives up {} of its crossover",
            n.gains.kp,
            n.gains.ki,
            n.gains.kd,
            n.gains.n,
            num(n.crossover_hz, "Hz"),
            pct(n.met),
            r.crossover_cost_pct
                .map_or_else(|| "none".to_owned(), |c| format!("{c:.1} %"))
        );
    }
    let _ = writeln!(
        out,
        "  {} % central intervals over the units (unstable: {}):",
        (r.confidence * 1000.0).round() / 10.0,
        pct(r.p_unstable)
    );
    for (name, i) in &r.intervals {
        let cell = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{v:.4}"));
        let _ = writeln!(
            out,
            "    {name:<20} {:>10} [{}, {}]",
            cell(i.nominal),
            cell(i.lo),
            cell(i.hi)
        );
    }
    let w = &r.worst;
    let _ = writeln!(
        out,
        "  worst unit: {}, PM {} deg with {:.2} ms: {}",
        if w.stable { "stable" } else { "UNSTABLE" },
        w.phase_margin_deg
            .map_or_else(|| "none".to_owned(), |v| format!("{v:.2}")),
        w.delay_ms,
        w.words(&r.uncertain)
    );
}
