//! `laser plot`: the loop's pictures as SVG files.

use std::path::PathBuf;

use anyhow::{Context, Result};
use twin::Axis;

use super::analyze::GainArgs;
use crate::plot::{kinds, svg};
use laser_kit::ConfigArgs;

/// What to draw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Kind {
    /// The closed-loop step (the twin's simulation).
    Step,
    /// The loop's Bode plot, margins and crossovers marked.
    Bode,
    /// The open-loop plant's speed for a unit step of the command.
    OpenStep,
    /// The same for a unit impulse.
    Impulse,
    /// The closed loop's Bode plot, its peak and bandwidth marked.
    ClosedBode,
    /// |S| and |T|, the sensitivity peak marked.
    Sensitivity,
    /// The loop's Nyquist curve about -1.
    Nyquist,
    /// The closed loop's poles.
    Poles,
}

/// Arguments of `laser plot`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// What to draw.
    #[arg(value_enum, required_unless_present = "paper")]
    pub kind: Option<Kind>,
    /// The paper's Figs. 13-17, 22 and 23 as computed, each with what the
    /// paper printed beside it, into the folder `-o` names
    /// (`figNN.svg`).
    #[arg(long, conflicts_with_all = ["kind", "uncertainty"])]
    pub paper: bool,
    /// Axis: yaw or pitch.
    #[arg(long, default_value = "yaw", value_parser = laser_kit::axis())]
    pub axis: Axis,
    /// The parameter file.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Gains in place of the file's.
    #[command(flatten)]
    pub gains: GainArgs,
    /// The delay in the loop, ms (the camera's latency for the step)
    /// [default: the parameter file's `[sim]`].
    #[arg(long, value_name = "T", allow_negative_numbers = true)]
    pub delay_ms: Option<f64>,
    /// The step's simulated time, s.
    #[arg(long, value_name = "S", default_value_t = 0.6)]
    pub duration: f64,
    /// The step's spread over the units the parameter file's uncertainty
    /// allows, drawn as a band.
    #[arg(long)]
    pub uncertainty: bool,
    /// Units drawn, with `--uncertainty`.
    #[arg(
        long,
        value_name = "N",
        default_value_t = 300,
        requires = "uncertainty"
    )]
    pub samples: usize,
    /// The band's probability, with `--uncertainty`.
    #[arg(
        long,
        value_name = "P",
        default_value_t = 0.95,
        requires = "uncertainty"
    )]
    pub confidence: f64,
    /// `step`: the same step with the base moving (`sine:axis=z,f=2,deg=1`,
    /// `random:..`, `csv:FILE`; see `laser simulate --base`), drawn over
    /// the still base's.
    #[arg(long, value_name = "SPEC", conflicts_with_all = ["paper", "uncertainty"])]
    pub base: Option<twin::base::BaseSpec>,
    /// Another parameter file whose gains for the axis are drawn over the
    /// first's, on the same plant, in their own colour (repeatable).
    #[arg(long, value_name = "FILE.toml", conflicts_with_all = ["paper", "uncertainty"])]
    pub compare: Vec<PathBuf>,
    /// The picture to write: SVG, or PNG for a name ending in .png (with
    /// `--paper`, the folder).
    #[arg(short, long, value_name = "FILE.svg|FILE.png|DIR")]
    pub output: PathBuf,
    /// With `--paper`, each figure as PNG too (`figNN.png`).
    #[arg(long, requires = "paper")]
    pub png: bool,
    /// Overwrite the file if it exists.
    #[arg(long)]
    pub force: bool,
    /// The picture's width, px.
    #[arg(long, value_name = "PX", default_value_t = 900)]
    pub width: u32,
    /// Its height, px.
    #[arg(long, value_name = "PX", default_value_t = 600)]
    pub height: u32,
}

/// `laser plot --paper -o DIR`.
fn run_paper(args: &Args) -> Result<()> {
    let config = args.config.load()?;
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("cannot make the folder {}", args.output.display()))?;
    for (name, figure) in kinds::paper(&config)? {
        let mut files = vec![args.output.join(format!("{name}.svg"))];
        if args.png {
            files.push(args.output.join(format!("{name}.png")));
        }
        for file in files {
            if file.exists() && !args.force {
                anyhow::bail!("{} exists: give --force to replace it", file.display());
            }
            write_picture(&file, &figure, args.width, args.height)?;
        }
    }
    Ok(())
}

/// Whether `path` names a PNG file (else SVG).
fn is_png(path: &std::path::Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
}

/// `figure` drawn into `path`, SVG or PNG by its name.
fn write_picture(
    path: &std::path::Path,
    figure: &crate::plot::Figure,
    width: u32,
    height: u32,
) -> Result<()> {
    let bytes = if is_png(path) {
        crate::plot::png(figure, width, height)?
    } else {
        svg(figure, width, height)?.into_bytes()
    };
    std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))?;
    tracing::info!("wrote {}", path.display());
    Ok(())
}

/// Runs `laser plot`.
pub fn run(args: &Args) -> Result<()> {
    if args.paper {
        return run_paper(args);
    }
    let Some(kind) = args.kind else {
        anyhow::bail!("say what to draw (step, bode, ..) or give --paper");
    };
    if args.base.is_some() && kind != Kind::Step {
        anyhow::bail!(
            "--base: only the step is drawn on a moving base (`laser plot step --base ..`)"
        );
    }
    if !is_png(&args.output)
        && args
            .output
            .extension()
            .is_none_or(|e| !e.eq_ignore_ascii_case("svg"))
    {
        anyhow::bail!(
            "-o {}: `laser plot` writes SVG or PNG (a name ending in .svg or .png)",
            args.output.display()
        );
    }
    if args.output.exists() && !args.force {
        anyhow::bail!(
            "{} exists: give --force to replace it",
            args.output.display()
        );
    }
    let config = args.config.load()?;
    let gains = args.gains.apply(config.axis(args.axis).gains)?;
    let mut sets = vec![("this".to_owned(), gains)];
    for path in &args.compare {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("--compare {}: cannot read it", path.display()))?;
        let other = twin::Config::from_toml(&text, &path.display().to_string())
            .with_context(|| format!("--compare {}", path.display()))?;
        let name = path.file_stem().map_or_else(
            || path.display().to_string(),
            |s| s.to_string_lossy().into_owned(),
        );
        sets.push((name, other.axis(args.axis).gains));
    }
    let mut figures = Vec::with_capacity(sets.len());
    for (name, gains) in &sets {
        figures.push((name.clone(), draw(args, kind, &config, gains)?));
    }
    let figure = crate::plot::overlay(figures);
    write_picture(&args.output, &figure, args.width, args.height)
}

/// The figure of `kind` for one gain set.
fn draw(
    args: &Args,
    kind: Kind,
    config: &twin::Config,
    gains: &twin::Gains,
) -> Result<crate::plot::Figure> {
    let config = *config;
    let gains = *gains;
    let figure = match kind {
        Kind::Step => {
            let spread = if args.uncertainty {
                let (std, delay_std_ms) =
                    super::analyze::spread(&config, args.axis, "--uncertainty")?;
                Some((
                    std,
                    twin::model::uncertainty::Request {
                        confidence: args.confidence,
                        samples: args.samples,
                        delay_std_ms,
                        ..twin::model::uncertainty::Request::default()
                    },
                ))
            } else {
                None
            };
            let mut figure = kinds::step(
                &config,
                args.axis,
                &gains,
                args.delay_ms,
                args.duration,
                spread.as_ref().map(|(s, r)| (s, r)),
            )?
            .0;
            if let Some(spec) = &args.base {
                let name = match spec {
                    twin::base::BaseSpec::Motion(m) => m.to_string(),
                    twin::base::BaseSpec::Csv(p) => format!("csv:{p}"),
                };
                let moving = kinds::step_on_base(
                    &config,
                    args.axis,
                    &gains,
                    args.delay_ms,
                    args.duration,
                    super::simulate::base_source(spec)?,
                    &name,
                )?;
                if let Some(p) = figure.panels.first_mut() {
                    p.series.push(moving);
                }
            }
            figure
        }
        Kind::OpenStep => kinds::open_loop(&config, args.axis, false)?,
        Kind::Impulse => kinds::open_loop(&config, args.axis, true)?,
        Kind::Poles => kinds::poles(&config, args.axis, &gains)?,
        Kind::Bode | Kind::ClosedBode | Kind::Sensitivity | Kind::Nyquist => {
            let delay_ms = match args.delay_ms {
                Some(d) => d,
                None => config
                    .sim
                    .resolve()
                    .context("invalid [sim] parameters")?
                    .equivalent_delay_ms(),
            };
            match kind {
                Kind::Bode => kinds::bode(&config, args.axis, &gains, delay_ms)?,
                Kind::ClosedBode => kinds::closed_bode(&config, args.axis, &gains, delay_ms)?,
                Kind::Sensitivity => kinds::sensitivity(&config, args.axis, &gains, delay_ms)?,
                _ => kinds::nyquist(&config, args.axis, &gains, delay_ms)?,
            }
        }
    };
    Ok(figure)
}
