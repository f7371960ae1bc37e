//! `laser frf`: the measured frequency response of a recorded excitation,
//! line by line beside the model's, with the margins read off the
//! measured loop (see [`crate::frf`]); `--publish` puts it on
//! `twin/frf/<axis>` for the dashboard.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result};
use laser_kit::connect::{BusArgs, runtime, zerr};
use twin::{Axis, frf::FrfPoint};
use zenoh::bytes::Encoding;

use crate::frf::{FrfOptions, FrfResult, Gathered, Source, measure};
use crate::read::{End, Stream};
use laser_kit::{out, outln};

/// Arguments of `laser frf`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// A recording with an excitation (`twin/excite`) and the twin's states
    /// (and the hardware's telemetry for `--source hw`).
    pub file: PathBuf,
    /// The axis: yaw or pitch.
    #[arg(long, default_value = "yaw", value_parser = laser_kit::axis())]
    pub axis: Axis,
    /// Measure the twin's loop or the hardware's.
    #[arg(long, default_value_t = Source::Twin, value_parser = laser_kit::one_of::<Source>(&Source::NAMES))]
    pub source: Source,
    /// Which excitation (`seq` of `twin/excite`) [default: the last of the
    /// axis].
    #[arg(long, value_name = "N")]
    pub excite: Option<u64>,
    /// `--source hw`: the delay in the hardware's loop that the amplifier's
    /// telemetry does not show (the camera's latency, as `laser identify`
    /// measures it), ms [default: the twin's delay].
    #[arg(long, value_name = "MS")]
    pub delay_ms: Option<f64>,
    /// Print as JSON.
    #[arg(long)]
    pub json: bool,
    /// Write the lines as CSV here too.
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Put the result on `laser/<unit>/twin/frf/<axis>` (the dashboard
    /// draws it over its Bode plot); the unit is the recording's unless
    /// --unit says otherwise.
    #[arg(long)]
    pub publish: bool,
    /// How to reach the bus for `--publish`, and the unit to measure.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Runs `laser frf`.
pub fn run(args: &Args) -> Result<()> {
    let mut stream = Stream::open(&args.file)?;
    let mut g = Gathered::default();
    while let Some(m) = stream.next_message() {
        if let Some(c) = stream.channel(m.channel) {
            g.take(&c.topic, m.log_time_ns, &m.data);
        }
    }
    if let End::Broken { reason } = &stream.recording().end {
        tracing::warn!(
            "{} is cut short ({reason}): using what was read",
            args.file.display()
        );
    }
    let options = FrfOptions {
        unit: args.bus.unit.clone(),
        axis: args.axis,
        source: args.source,
        excite: args.excite,
        hw_delay_ms: args.delay_ms,
    };
    if let Some(d) = args.delay_ms
        && !(d.is_finite() && (0.0..=twin::model::MAX_DELAY_MS).contains(&d))
    {
        anyhow::bail!(
            "--delay-ms {d}: must be 0 to {} ms",
            twin::model::MAX_DELAY_MS
        );
    }
    let r = measure(&g, &options).map_err(anyhow::Error::msg)?;
    let json = serde_json::to_string_pretty(&r)?;
    if args.json {
        outln!("{json}")?;
    } else {
        out!("{}", report(&r))?;
    }
    if let Some(path) = &args.csv {
        std::fs::write(path, csv(&r))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    if args.publish {
        let keys = laser_bus::Keys::new(&r.unit)?;
        let key = keys.frf(r.axis);
        runtime()?.block_on(async {
            let session = args.bus.open().await?;
            session
                .put(&key, json)
                .encoding(Encoding::APPLICATION_JSON)
                .await
                .map_err(|e| zerr(&e))?;
            session.close().await.map_err(|e| zerr(&e))?;
            tracing::info!("published on {key}");
            anyhow::Ok(())
        })?;
    }
    Ok(())
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.digits$}"))
}

fn point(p: Option<&FrfPoint>) -> String {
    p.map_or_else(
        || format!("{:>8} {:>8}", "-", "-"),
        |p| format!("{:>8.2} {:>8.1}", p.mag_db, p.phase_deg),
    )
}

/// One line of margins: PM at its crossover, GM at its phase crossover.
fn margins_line(
    s: &mut String,
    what: &str,
    pm: Option<f64>,
    wc: Option<f64>,
    gm: Option<f64>,
    w180: Option<f64>,
) {
    let _ = writeln!(
        s,
        "{what} PM {} deg at {} Hz, GM {} dB at {} Hz",
        opt(pm, 2),
        opt(wc, 3),
        opt(gm, 2),
        opt(w180, 3)
    );
}

/// What was measured: the excitation, the gains and the delay.
pub(crate) fn measured_what(r: &FrfResult) -> String {
    let e = &r.excite;
    format!(
        "excitation {} ({} on the {}, {}-{} Hz), gains kp {} ki {} kd {} n {}, delay {:.2} ms",
        e.seq,
        e.spec.signal.name(),
        e.inject.name(),
        e.spec.band_hz[0],
        e.spec.band_hz[1],
        r.gains.kp,
        r.gains.ki,
        r.gains.kd,
        r.gains.n,
        r.delay_ms
    )
}

/// The lines and margins as a table.
fn report(r: &FrfResult) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "unit {}, {} axis, {} source: {}",
        r.unit,
        r.axis,
        r.source.name(),
        measured_what(r)
    );
    let _ = writeln!(
        s,
        "{:>9}  {:>17}  {:>17}  {:>17}  {:>6}  {:>17}",
        "f (Hz)", "T dB / deg", "L dB / deg", "model L", "coh", "plant dB / deg"
    );
    for l in &r.lines {
        let _ = writeln!(
            s,
            "{:>9.3}  {}  {}  {:>8.2} {:>8.1}  {:>6}  {}",
            l.freq_hz,
            point(l.closed.as_ref()),
            point(Some(&l.open)),
            l.model.mag_db,
            l.model.phase_deg,
            opt(l.open.coherence, 3),
            point(l.plant.as_ref()),
        );
    }
    let m = &r.measured;
    margins_line(
        &mut s,
        "measured:",
        m.phase_margin_deg,
        m.crossover_hz,
        m.gain_margin_db,
        m.phase_crossover_hz,
    );
    let d = &r.model;
    margins_line(
        &mut s,
        "model:   ",
        d.phase_margin_deg,
        d.crossover_hz,
        d.gain_margin_db,
        d.phase_crossover_hz,
    );
    for n in &r.notes {
        let _ = writeln!(s, "note: {n}");
    }
    s
}

fn csv(r: &FrfResult) -> String {
    let mut s = String::from(
        "freq_hz,t_mag_db,t_phase_deg,l_mag_db,l_phase_deg,l_coherence,l_std_mag_db,model_mag_db,model_phase_deg,plant_mag_db,plant_phase_deg\n",
    );
    let num = |v: Option<f64>| v.map_or_else(String::new, |v| v.to_string());
    for l in &r.lines {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{}",
            l.freq_hz,
            num(l.closed.map(|p| p.mag_db)),
            num(l.closed.map(|p| p.phase_deg)),
            l.open.mag_db,
            l.open.phase_deg,
            num(l.open.coherence),
            num(l.open.std_mag_db),
            l.model.mag_db,
            l.model.phase_deg,
            num(l.plant.map(|p| p.mag_db)),
            num(l.plant.map(|p| p.phase_deg)),
        );
    }
    s
}
