//! `laser excite`: starts (or stops) an excitation experiment on a running
//! twin through `cmd/excite`, and with `--wait` follows it on
//! `twin/excite` until it ends.

use std::time::Duration;

use anyhow::{Result, bail};

use laser_bus::excite::{AxisChoice, ExciteMsg, ExciteReply, ExciteRequest, Inject};
use laser_kit::connect::{BusArgs, runtime, zerr};
use laser_kit::outln;
use twin::excite::Signal;

/// Arguments of `laser excite`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// How to reach the twin.
    #[command(flatten)]
    pub bus: BusArgs,
    /// The axes to drive: yaw, pitch or both.
    #[arg(long, default_value = "yaw")]
    pub axis: AxisChoice,
    /// multisine, chirp, prbs or steps.
    #[arg(long, default_value = "multisine")]
    pub signal: Signal,
    /// The band, Hz, as LO:HI [default: 0.5:20].
    #[arg(long, value_name = "LO:HI", value_parser = parse_band)]
    pub band_hz: Option<[f64; 2]>,
    /// Peak on the aim point, cm [default: 1].
    #[arg(long, value_name = "A")]
    pub amplitude_cm: Option<f64>,
    /// Peak of a command excitation, V [default: the command an aim error
    /// of the amplitude in cm gives through Kp].
    #[arg(long, value_name = "V")]
    pub amplitude_v: Option<f64>,
    /// Multisine periods measured [default: 6; one more is played first].
    #[arg(long, value_name = "N")]
    pub periods: Option<u32>,
    /// Length of a chirp, PRBS or steps, s [default: 20].
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Seed of a PRBS.
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Where the signal goes in: aim (the aim point) or command (the
    /// controller's output).
    #[arg(long, default_value = "aim")]
    pub inject: Inject,
    /// End the excitation that runs.
    #[arg(long)]
    pub stop: bool,
    /// Wait until the excitation ends (Ctrl-C stops it).
    #[arg(long)]
    pub wait: bool,
    /// Print the reply as JSON.
    #[arg(long)]
    pub json: bool,
}

fn parse_band(s: &str) -> Result<[f64; 2], String> {
    let (lo, hi) = s
        .split_once(':')
        .ok_or_else(|| format!("--band-hz {s}: expected LO:HI, such as 0.5:20"))?;
    let num = |v: &str| {
        v.trim()
            .parse::<f64>()
            .map_err(|_| format!("--band-hz {s}: `{v}` is not a number of Hz"))
    };
    Ok([num(lo)?, num(hi)?])
}

impl Args {
    fn request(&self) -> ExciteRequest {
        ExciteRequest {
            stop: self.stop,
            axis: self.axis,
            inject: self.inject,
            signal: Some(self.signal),
            band_hz: self.band_hz,
            amplitude_cm: self.amplitude_cm,
            amplitude_v: self.amplitude_v,
            periods: self.periods,
            duration_s: self.duration,
            seed: self.seed,
        }
    }
}

/// What an excitation is, in a few lines.
#[must_use]
pub fn describe(m: &ExciteMsg) -> String {
    let s = &m.spec;
    let amplitude = match m.amplitude_v {
        Some(v) => format!("{v:.4} V on the command"),
        None => format!("{} cm on the aim point", s.amplitude_cm),
    };
    let inject = m.inject.name();
    let mut out = format!(
        "excitation {}: {} on the {inject}, {}-{} Hz, {amplitude}, axis {}, t = {:.3} .. {:.3} s \
         of twin time",
        m.seq,
        s.signal.name(),
        s.band_hz[0],
        s.band_hz[1],
        m.axis.name(),
        m.start_s,
        m.end_s,
    );
    if let Some(p) = m.period_s {
        out.push_str(&format!(
            "\n  {} lines, period {p:.3} s, {} periods measured after {:.3} s",
            m.lines_hz.len(),
            s.periods,
            m.settle_s
        ));
    }
    if let Some(why) = &m.ended_by {
        out.push_str(&format!("\n  ended: {why}"));
    }
    out
}

/// Runs `laser excite`.
pub fn run(args: &Args) -> Result<()> {
    let keys = args.bus.keys()?;
    let by = args.bus.who("laser excite");
    let request =
        laser_bus::lock::with_by(serde_json::to_value(args.request())?, Some(&by)).to_string();
    runtime()?.block_on(async {
        let session = args.bus.open().await?;
        let subscriber = session
            .declare_subscriber(keys.excite())
            .await
            .map_err(|e| zerr(&e))?;
        // Logged in to an account: on its own key (the twin takes the
        // author from the router's policy).
        let key = by.command_key(&keys.cmd(laser_bus::Command::Excite));
        let replies = session
            .get(&key)
            .payload(request)
            .timeout(Duration::from_secs(5))
            .await
            .map_err(|e| zerr(&e))?;
        let reply = replies
            .recv_async()
            .await
            .map_err(|_| anyhow::anyhow!("no twin answered on {key} (is `laser twin` running?)"))?;
        let sample = reply
            .result()
            .map_err(|e| anyhow::anyhow!("error reply on {key}: {:?}", e.payload()))?;
        let text = sample.payload().try_to_string().map_err(|e| zerr(&e))?;
        let v: serde_json::Value = serde_json::from_str(&text)?;
        if v["ok"] != true {
            bail!("{}", v["error"].as_str().unwrap_or("refused without a reason"));
        }
        let started: ExciteReply = serde_json::from_value(v)?;
        if args.json {
            outln!("{}", serde_json::to_string_pretty(&started)?)?;
        } else {
            outln!("{}", describe(&started.excite))?;
        }
        if !args.wait || args.stop {
            return Ok(());
        }
        let seq = started.excite.seq;
        // Twin time runs at about wall time: twice the length and 10 s more
        // is plenty.
        let length_s = (started.excite.end_s - started.excite.start_s).max(0.0);
        let deadline = tokio::time::sleep(Duration::from_secs_f64(2.0 * length_s + 10.0));
        tokio::pin!(deadline);
        loop {
            tokio::select! {
                () = &mut deadline => {
                    bail!("no end of excitation {seq} seen on {} in time (is the twin still running?)", keys.excite());
                }
                s = subscriber.recv_async() => {
                    let Ok(s) = s else { bail!("the bus closed before the excitation ended") };
                    let Ok(m) = serde_json::from_slice::<ExciteMsg>(&s.payload().to_bytes()) else {
                        continue;
                    };
                    if m.seq == seq && !m.active {
                        if !args.json {
                            outln!("  ended: {}", m.ended_by.as_deref().unwrap_or("finished"))?;
                        }
                        return Ok(());
                    }
                }
                _ = tokio::signal::ctrl_c() => {
                    let stop = serde_json::to_value(ExciteRequest { stop: true, ..ExciteRequest::default() })?;
                    let stop = laser_bus::lock::with_by(stop, Some(&by)).to_string();
                    let _ = session.get(&key).payload(stop).timeout(Duration::from_secs(5)).await;
                    bail!("interrupted: the excitation was stopped");
                }
            }
        }
    })
}
