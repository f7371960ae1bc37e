//! A dashboard filled with what a twin would have said, for tests and
//! benchmarks: the paper's parameters and gains, and a 1 cm step of the
//! yaw aim point half a second in.

use std::time::{Duration, Instant};

use laser_bus::{Mode, StateMsg, TwinInfo};
use twin::params::PAPER_TOML;
use twin::sim::Sim;
use twin::{Axis, Config, Gains};

use crate::app::{App, BusEvent};

/// The paper's parameters.
#[must_use]
pub fn paper() -> Config {
    Config::from_toml(PAPER_TOML, "paper").unwrap_or_default()
}

/// What the twin publishes as its info.
#[must_use]
pub fn info(config: &Config, t_s: f64) -> TwinInfo {
    let timing = Sim::new(config).map(|s| *s.timing()).unwrap_or_else(|_| {
        twin::sim::SimParams::default()
            .resolve()
            .unwrap_or_else(|_| unreachable!("the default sampling is valid"))
    });
    TwinInfo {
        unit: "gm6".into(),
        version: "0.1.0".into(),
        mode: Mode::Running,
        t_s,
        state_rate_hz: 200.0,
        diverged: false,
        delay_ms: timing.equivalent_delay_ms(),
        timing,
        config: *config,
        model: laser_bus::ModelInfo::default(),
    }
}

/// States at 200 Hz for `seconds`, with a 1 cm yaw step at 0.5 s.
#[must_use]
pub fn states(config: &Config, seconds: f64) -> Vec<StateMsg> {
    let Ok(mut sim) = Sim::new(config) else {
        return Vec::new();
    };
    let center = config.screen.center_cm();
    let mut out = Vec::new();
    let mut seq = 0;
    while sim.time_s() < seconds - 1e-9 {
        if (sim.time_s() - 0.5).abs() < 1e-9 {
            let _ = sim.set_aim(Axis::Yaw, center + 1.0);
        }
        sim.run(50);
        out.push(StateMsg::new(seq, Mode::Running, &sim.state()));
        seq += 1;
    }
    out
}

/// A dashboard that has seen a twin with the paper's gains for 2 s, the
/// states arriving in real time from `start`.
#[must_use]
pub fn app(start: Instant) -> App {
    let config = paper();
    let mut app = App::new("gm6", 5.0);
    app.color = false;
    app.on_bus(BusEvent::Token("laser/gm6/alive/twin".into(), true), start);
    app.on_bus(BusEvent::Info(Box::new(info(&config, 0.0))), start);
    for axis in Axis::ALL {
        let c = config.axis(axis);
        if let Ok(a) = twin::analyze(axis, &c.plant, &c.gains, 0.0) {
            app.on_bus(BusEvent::Analysis(Box::new(a)), start);
        }
    }
    app.on_bus(BusEvent::Zenoh("peer".into(), 1), start);
    for s in states(&config, 2.0) {
        let at = start + Duration::from_secs_f64(s.t_s);
        app.on_bus(BusEvent::State(Box::new(s)), at);
    }
    app
}

/// `n` units as the fleet lists them: `unit-00`, `unit-01`, ... with the
/// paper's gains scaled up unit by unit (a thinner margin and a larger
/// error the higher the number); every seventh without its twin.
#[must_use]
pub fn fleet_rows(n: usize) -> Vec<crate::fleet::Row> {
    (0..n)
        .map(|i| {
            let k = i as f64;
            let mut yaw = Gains::PAPER_TUNED;
            yaw.kp *= 1.0 + 0.1 * k;
            let alive = i % 7 != 6;
            let pm = 60.0 - k;
            let mut row = crate::fleet::Row {
                unit: format!("unit-{i:02}"),
                alive,
                mode: Some(laser_bus::Mode::Running),
                t_s: Some(100.0 + k),
                gains: Some([yaw, Gains::PAPER_TUNED]),
                pm_deg: [Some(pm), Some(60.36)],
                gm_db: [Some(14.0 - 0.2 * k), Some(14.05)],
                stable: [Some(true), Some(true)],
                delay_ms: Some(0.0),
                error_rms_px: Some(0.5 * k),
                hardware: i % 5 == 0,
                recorders: i % 3,
                lock: (i == 4).then(|| "Ann".to_owned()),
                trouble: None,
            };
            row.trouble = if !alive {
                Some("no twin".into())
            } else if pm < crate::fleet::LOW_PM_DEG {
                Some(format!("yaw PM {pm:.1} deg"))
            } else {
                None
            };
            row
        })
        .collect()
}
