//! The twin process's figures for `laser bench`: the real-time loop's
//! work per millisecond.

use std::time::Duration;

use anyhow::Result;

use super::engine::Engine;
use crate::Axis;
use crate::bench::{Figure, time_it};

/// The loop figures.
pub fn figures(rounds: usize, _divide: usize) -> Result<Vec<Figure>> {
    let mut figures = Vec::new();
    let (tx, rx) = std::sync::mpsc::sync_channel(16);
    let mut sim = crate::sim::Sim::new(&crate::Config::default())?;
    sim.set_aim(Axis::Yaw, 16.0)?;
    let mut engine = Engine::new(sim, 1000.0, crate::bus::Mode::Running, Duration::ZERO, tx);
    let mut now = Duration::ZERO;
    let timed = time_it(rounds, || {
        now += Duration::from_millis(1);
        engine.advance(now);
        while rx.try_recv().is_ok() {}
    });
    figures.push(Figure::us(
        "twin loop: 1 ms of both axes and a state message",
        timed,
        1000.0,
    ));

    Ok(figures)
}
