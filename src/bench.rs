//! `laser bench`: the project's performance figures, measured here.

use std::hint::black_box;
use std::time::{Duration, Instant};

use anyhow::Result;
use serde::Serialize;
use twin::{Axis, Gains, PlantParams};

use crate::node::engine::Engine;

/// Arguments of `laser bench`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Print the figures as JSON.
    #[arg(long)]
    pub json: bool,
    /// Rounds per figure; each round times a batch of runs, and the median
    /// round is reported.
    #[arg(long, default_value_t = 31)]
    pub rounds: usize,
}

/// One measured figure.
#[derive(Debug, Clone, Serialize)]
pub struct Figure {
    /// What was timed.
    pub name: &'static str,
    /// Median time of one run, microseconds.
    pub median_us: f64,
    /// Fastest round's time of one run, microseconds.
    pub min_us: f64,
    /// Runs per round.
    pub batch: usize,
    /// The target, microseconds (100 us per plant step is real time at
    /// 10 kHz).
    pub target_us: f64,
}

/// Times `f`: a batch size that makes a round last about 20 ms, then
/// `rounds` rounds; returns (median, min) per run.
fn time_it(rounds: usize, mut f: impl FnMut()) -> (f64, f64, usize) {
    let start = Instant::now();
    let mut calib = 0usize;
    while start.elapsed() < Duration::from_millis(20) || calib < 3 {
        f();
        calib += 1;
    }
    let batch = calib.max(1);
    let mut per_run: Vec<f64> = (0..rounds.max(1))
        .map(|_| {
            let t = Instant::now();
            for _ in 0..batch {
                f();
            }
            t.elapsed().as_secs_f64() * 1e6 / batch as f64
        })
        .collect();
    per_run.sort_by(f64::total_cmp);
    (per_run[per_run.len() / 2], per_run[0], batch)
}

/// Runs `laser bench`.
pub fn run(args: &Args) -> Result<()> {
    let plant = PlantParams::PAPER;
    let gains = Gains::PAPER_TUNED;
    // Fail early (and clearly) if the analysis itself fails.
    twin::analyze(Axis::Yaw, &plant, &gains, 33.0)?;
    let mut figures = Vec::new();
    let (median, min, batch) = time_it(args.rounds, || {
        let _ = black_box(twin::analyze(
            Axis::Yaw,
            black_box(&plant),
            black_box(&gains),
            33.0,
        ));
    });
    figures.push(Figure {
        name: "analyze: full analysis of one axis (33 ms delay)",
        median_us: median,
        min_us: min,
        batch,
        target_us: 200.0,
    });
    let (median, min, batch) = time_it(args.rounds, || {
        let _ = black_box(twin::loop_margins(
            black_box(&plant),
            black_box(&gains),
            0.0,
        ));
    });
    figures.push(Figure {
        name: "margins: gain and phase margins of one loop",
        median_us: median,
        min_us: min,
        batch,
        target_us: 20.0,
    });
    let (median, min, batch) = time_it(args.rounds, || {
        let _ = black_box(twin::loop_margins(
            black_box(&plant),
            black_box(&gains),
            33.0,
        ));
    });
    figures.push(Figure {
        name: "margins: with and without a 33 ms delay",
        median_us: median,
        min_us: min,
        batch,
        target_us: 20.0,
    });

    let mut sim = twin::sim::Sim::new(&twin::Config::default())?;
    sim.set_aim(Axis::Yaw, 16.0)?;
    let (median, min, batch) = time_it(args.rounds, || sim.step());
    figures.push(Figure {
        name: "simulate: one 10 kHz plant step of both axes",
        median_us: median,
        min_us: min,
        batch,
        target_us: 100.0,
    });

    let state = twin::bus::StateMsg::new(0, twin::bus::Mode::Running, &sim.state());
    let (median, min, batch) = time_it(args.rounds, || {
        let _ = black_box(serde_json::to_vec(black_box(&state)));
    });
    figures.push(Figure {
        name: "twin: encode one state message as JSON",
        median_us: median,
        min_us: min,
        batch,
        target_us: 50.0,
    });

    let (tx, rx) = std::sync::mpsc::sync_channel(16);
    let mut sim = twin::sim::Sim::new(&twin::Config::default())?;
    sim.set_aim(Axis::Yaw, 16.0)?;
    let mut engine = Engine::new(sim, 1000.0, twin::bus::Mode::Running, Duration::ZERO, tx);
    let mut now = Duration::ZERO;
    let (median, min, batch) = time_it(args.rounds, || {
        now += Duration::from_millis(1);
        engine.advance(now);
        while rx.try_recv().is_ok() {}
    });
    figures.push(Figure {
        name: "twin loop: 1 ms of both axes and a state message",
        median_us: median,
        min_us: min,
        batch,
        target_us: 1000.0,
    });

    if args.json {
        println!("{}", serde_json::to_string_pretty(&figures)?);
    } else {
        println!(
            "{:<52} {:>12} {:>12} {:>10}",
            "figure", "median (us)", "min (us)", "target"
        );
        for f in &figures {
            let mark = if f.median_us <= f.target_us {
                "ok"
            } else {
                "OVER"
            };
            println!(
                "{:<52} {:>12.2} {:>12.2} {:>7.0} {mark}",
                f.name, f.median_us, f.min_us, f.target_us
            );
        }
    }
    Ok(())
}
