//! `laser replay`: a recording back onto the bus, with its original
//! spacing.

use std::path::PathBuf;
use std::time::Duration;

use crate::Recording;
use crate::read::End;
use crate::replay::{ReplayOptions, plan};
use anyhow::{Context, Result, bail};
use zenoh::bytes::Encoding;
use zenoh::key_expr::KeyExpr;

use twin::bus::connect::{self, BusArgs, wait_for_stop, zerr};

/// Arguments of `laser replay`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The MCAP file.
    pub file: PathBuf,
    /// How to reach the bus.
    #[command(flatten)]
    pub bus: BusArgs,
    /// Speed: a factor (2 = twice as fast) or `max`.
    #[arg(long, value_name = "X|max", default_value = "1", value_parser = parse_speed)]
    pub speed: Speed,
    /// Start again at the end, until stopped.
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Start this many seconds into the recording.
    #[arg(
        long,
        value_name = "S",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub start: f64,
    /// Stop this many seconds into the recording.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub end: Option<f64>,
    /// Only the keys matching this expression.
    #[arg(long, value_name = "EXPR")]
    pub keys: Option<String>,
}

/// How fast to replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Speed {
    /// This many times real time.
    Factor(f64),
    /// As fast as possible.
    Max,
}

fn parse_speed(s: &str) -> Result<Speed, String> {
    if s == "max" {
        return Ok(Speed::Max);
    }
    match s.parse::<f64>() {
        Ok(v) if (MIN_SPEED..=MAX_SPEED).contains(&v) => Ok(Speed::Factor(v)),
        _ => Err(format!(
            "`{s}`: a factor from {MIN_SPEED} to {MAX_SPEED}, or `max`"
        )),
    }
}

/// Slowest and fastest replay factors (`max` goes faster still).
const MIN_SPEED: f64 = 1e-3;
const MAX_SPEED: f64 = 1e6;

/// The replay's options and key filter from the flags, checked.
fn options(args: &Args) -> Result<(ReplayOptions, Option<KeyExpr<'static>>)> {
    if let Some(unit) = &args.bus.unit {
        twin::bus::Keys::new(unit)?;
    }
    if !(args.start.is_finite() && args.start >= 0.0) {
        bail!("--start {}: must be 0 or more seconds", args.start);
    }
    if let Some(end) = args.end
        && !(end.is_finite() && end > args.start)
    {
        bail!("--end {end}: must be after --start");
    }
    let filter = args
        .keys
        .as_deref()
        .map(|k| {
            KeyExpr::try_from(k.to_owned())
                .map_err(|e| zerr(&e))
                .with_context(|| format!("--keys {k}"))
        })
        .transpose()?;
    let options = ReplayOptions {
        speed: match args.speed {
            Speed::Factor(v) => Some(v),
            Speed::Max => None,
        },
        start_s: args.start,
        end_s: args.end,
        unit: args.bus.unit.clone(),
    };
    Ok((options, filter))
}

/// One message to put: its key (checked), payload, encoding and when.
struct Put<'a> {
    key: KeyExpr<'static>,
    data: &'a [u8],
    json: bool,
    at: Duration,
}

/// Publishes the planned messages once, each at its time.
async fn play_once(session: &zenoh::Session, puts: &[Put<'_>]) -> Result<()> {
    let start = tokio::time::Instant::now();
    for p in puts {
        if let Some(at) = start.checked_add(p.at) {
            tokio::time::sleep_until(at).await;
        }
        let mut put = session.put(&p.key, p.data.to_vec());
        if p.json {
            put = put.encoding(Encoding::APPLICATION_JSON);
        }
        put.await.map_err(|e| zerr(&e))?;
    }
    Ok(())
}

/// Runs `laser replay`.
pub fn run(args: &Args) -> Result<()> {
    let (options, filter) = options(args)?;
    let rec = Recording::open(&args.file, true)?;
    if let End::Broken { reason } = &rec.end {
        eprintln!(
            "laser replay: {}: {reason}; replaying what was read",
            args.file.display()
        );
    }
    let keep = |topic: &str| {
        filter
            .as_ref()
            .is_none_or(|f| KeyExpr::try_from(topic).is_ok_and(|t| f.intersects(&t)))
    };
    let planned = plan(&rec, &options, keep);
    // Topics that are not Zenoh keys (`/imu` in a ROS or Foxglove file)
    // are skipped and counted.
    let mut skipped = std::collections::BTreeMap::<String, u64>::new();
    let puts: Vec<Put<'_>> = planned
        .iter()
        .filter_map(|p| match KeyExpr::try_from(p.key.clone()) {
            Ok(key) => Some(Put {
                key,
                data: &p.message.data,
                json: rec
                    .channels
                    .get(&p.message.channel)
                    .is_some_and(|c| c.message_encoding == "json"),
                at: Duration::try_from_secs_f64(p.at_s).unwrap_or(Duration::MAX),
            }),
            Err(_) => {
                *skipped.entry(p.key.clone()).or_default() += 1;
                None
            }
        })
        .collect();
    for (topic, n) in &skipped {
        eprintln!("laser replay: skipping {n} messages on `{topic}`: not a Zenoh key");
    }
    if puts.is_empty() {
        bail!(
            "nothing to replay in {} with these options",
            args.file.display()
        );
    }
    let zenoh_config = zenoh::Config::try_from(&args.bus)?;
    let runtime = connect::runtime()?;
    runtime.block_on(async {
        let session = connect::open_session(zenoh_config).await?;
        // Give subscribers that discover us a moment to join.
        tokio::time::sleep(Duration::from_millis(300)).await;
        let mut rounds = 0u64;
        let stopped = loop {
            tokio::select! {
                r = play_once(&session, &puts) => r?,
                why = wait_for_stop(None) => break Some(why),
            }
            rounds += 1;
            if !args.repeat {
                break None;
            }
        };
        eprintln!(
            "laser replay: {} messages{}{}",
            puts.len(),
            if rounds > 1 {
                format!(", {rounds} times")
            } else {
                String::new()
            },
            stopped.map_or(String::new(), |w| format!(" ({w})"))
        );
        session.close().await.map_err(|e| zerr(&e))?;
        Ok(())
    })
}
