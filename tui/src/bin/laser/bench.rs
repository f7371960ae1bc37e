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
    /// A quick look: a tenth of the messages for the recording figures.
    #[arg(long)]
    pub quick: bool,
}

/// One measured figure.
#[derive(Debug, Clone, Serialize)]
pub struct Figure {
    /// What was measured.
    pub name: &'static str,
    /// Median over the rounds (time of one run, or the measured rate).
    pub median: f64,
    /// Best round: the fastest time, or the lowest rate.
    pub min: f64,
    /// Unit of `median`, `min` and `target`: `us`, `KB/s` or `msg/s`.
    pub unit: &'static str,
    /// Runs per round (1 for rates).
    pub batch: usize,
    /// The target: an upper bound for times and byte rates (100 us per
    /// plant step is real time at 10 kHz), a lower bound for `msg/s`.
    pub target: f64,
}

impl Figure {
    /// Whether the figure meets its target.
    pub fn ok(&self) -> bool {
        if self.unit == "msg/s" {
            self.median >= self.target
        } else {
            self.median <= self.target
        }
    }
}

impl Figure {
    /// A timing, in microseconds.
    pub fn us(name: &'static str, (median, min, batch): (f64, f64, usize), target: f64) -> Self {
        Self {
            name,
            median,
            min,
            unit: "us",
            batch,
            target,
        }
    }
}

/// Times `f`: a batch size that makes a round last about 20 ms, then
/// `rounds` rounds; returns (median, min) per run.
pub fn time_it(rounds: usize, mut f: impl FnMut()) -> (f64, f64, usize) {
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
    let timed = time_it(args.rounds, || {
        let _ = black_box(twin::analyze(
            Axis::Yaw,
            black_box(&plant),
            black_box(&gains),
            33.0,
        ));
    });
    figures.push(Figure::us(
        "analyze: full analysis of one axis (33 ms delay)",
        timed,
        200.0,
    ));
    let timed = time_it(args.rounds, || {
        let _ = black_box(twin::loop_margins(
            black_box(&plant),
            black_box(&gains),
            0.0,
        ));
    });
    figures.push(Figure::us(
        "margins: gain and phase margins of one loop",
        timed,
        20.0,
    ));
    let timed = time_it(args.rounds, || {
        let _ = black_box(twin::loop_margins(
            black_box(&plant),
            black_box(&gains),
            33.0,
        ));
    });
    figures.push(Figure::us(
        "margins: with and without a 33 ms delay",
        timed,
        20.0,
    ));

    let mut sim = twin::sim::Sim::new(&twin::Config::default())?;
    sim.set_aim(Axis::Yaw, 16.0)?;
    let timed = time_it(args.rounds, || sim.step());
    figures.push(Figure::us(
        "simulate: one 10 kHz plant step of both axes",
        timed,
        100.0,
    ));

    let state = twin::bus::StateMsg::new(0, twin::bus::Mode::Running, &sim.state());
    let timed = time_it(args.rounds, || {
        let _ = black_box(serde_json::to_vec(black_box(&state)));
    });
    figures.push(Figure::us(
        "twin: encode one state message as JSON",
        timed,
        50.0,
    ));

    let (tx, rx) = std::sync::mpsc::sync_channel(16);
    let mut sim = twin::sim::Sim::new(&twin::Config::default())?;
    sim.set_aim(Axis::Yaw, 16.0)?;
    let mut engine = Engine::new(sim, 1000.0, twin::bus::Mode::Running, Duration::ZERO, tx);
    let mut now = Duration::ZERO;
    let timed = time_it(args.rounds, || {
        now += Duration::from_millis(1);
        engine.advance(now);
        while rx.try_recv().is_ok() {}
    });
    figures.push(Figure::us(
        "twin loop: 1 ms of both axes and a state message",
        timed,
        1000.0,
    ));

    figures.extend(crate::bench_tui::figures(args.rounds)?);
    figures.extend(crate::bench_rec::figures(if args.quick { 10 } else { 1 })?);
    figures.extend(crate::bench_bridge::figures(if args.quick {
        10
    } else {
        1
    })?);

    if args.json {
        println!("{}", serde_json::to_string_pretty(&figures)?);
    } else {
        println!(
            "{:<56} {:>10} {:>10} {:>12}",
            "figure", "median", "best", "target"
        );
        for f in &figures {
            let mark = if f.ok() { "ok" } else { "MISSED" };
            println!(
                "{:<56} {:>10.2} {:>10.2} {:>9.0} {:<5} {mark}",
                f.name, f.median, f.min, f.target, f.unit
            );
        }
    }
    Ok(())
}
