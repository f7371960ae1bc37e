//! `laser replay`: a recording back onto the bus, with its original
//! spacing.

use std::path::PathBuf;
use std::time::Duration;

use std::collections::BTreeMap;

use crate::read::{End, Stream};
use crate::replay::{ReplayOptions, with_unit};
use anyhow::{Context, Result, bail};
use zenoh::bytes::Encoding;
use zenoh::key_expr::KeyExpr;

use laser_kit::connect::{self, BusArgs, wait_for_stop, zerr};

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
        laser_bus::Keys::new(unit)?;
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
struct Put {
    key: KeyExpr<'static>,
    data: Vec<u8>,
    json: bool,
    at: Duration,
}

/// What one pass over the file found besides the messages put.
#[derive(Debug, Default)]
struct Pass {
    /// Messages on topics that are not Zenoh keys, per topic.
    skipped: BTreeMap<String, u64>,
    /// How the file ends, when it is broken.
    broken: Option<String>,
}

/// How many messages the reading thread may be ahead of the publisher.
const AHEAD: usize = 1024;

/// Reads the file as a stream on a thread of its own and hands the
/// messages to put, in file order, to `tx`; memory stays at about a chunk
/// of the file and `AHEAD` messages.
fn read_pass(
    path: &std::path::Path,
    options: &ReplayOptions,
    filter: Option<&KeyExpr<'static>>,
    tx: &tokio::sync::mpsc::Sender<Put>,
) -> Result<Pass> {
    let mut stream = Stream::open(path)?;
    let mut pass = Pass::default();
    let speed = options.speed.unwrap_or(f64::INFINITY);
    let mut t0 = None;
    while let Some(m) = stream.next_message() {
        let Some(channel) = stream.channel(m.channel) else {
            continue;
        };
        let t0 = *t0.get_or_insert(m.log_time_ns);
        let t = m.log_time_ns.saturating_sub(t0) as f64 * 1e-9;
        if t < options.start_s || options.end_s.is_some_and(|e| t > e) {
            continue;
        }
        let topic = &channel.topic;
        let wanted = filter
            .is_none_or(|f| KeyExpr::try_from(topic.as_str()).is_ok_and(|k| f.intersects(&k)));
        if !wanted {
            continue;
        }
        let key = with_unit(topic, options.unit.as_deref());
        // Topics that are not Zenoh keys (`/imu` in a ROS or Foxglove
        // file) are skipped and counted.
        let Ok(key) = KeyExpr::try_from(key) else {
            *pass.skipped.entry(topic.clone()).or_default() += 1;
            continue;
        };
        let at_s = if speed.is_finite() {
            (t - options.start_s) / speed
        } else {
            0.0
        };
        let put = Put {
            key,
            data: m.data,
            json: channel.message_encoding == "json",
            at: Duration::try_from_secs_f64(at_s).unwrap_or(Duration::MAX),
        };
        if tx.blocking_send(put).is_err() {
            // The publisher stopped.
            break;
        }
    }
    if let End::Broken { reason } = &stream.recording().end {
        pass.broken = Some(reason.clone());
    }
    Ok(pass)
}

/// Publishes one pass over the file, each message at its time; returns
/// the number put and what the pass found.
async fn play_once(
    session: &zenoh::Session,
    path: &std::path::Path,
    options: &ReplayOptions,
    filter: Option<&KeyExpr<'static>>,
) -> Result<(u64, Pass)> {
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Put>(AHEAD);
    let (path, options, filter) = (path.to_owned(), options.clone(), filter.cloned());
    let reader =
        tokio::task::spawn_blocking(move || read_pass(&path, &options, filter.as_ref(), &tx));
    let start = tokio::time::Instant::now();
    let mut n = 0;
    while let Some(p) = rx.recv().await {
        if let Some(at) = start.checked_add(p.at) {
            tokio::time::sleep_until(at).await;
        }
        let mut put = session.put(&p.key, p.data);
        if p.json {
            put = put.encoding(Encoding::APPLICATION_JSON);
        }
        put.await.map_err(|e| zerr(&e))?;
        n += 1;
    }
    let pass = reader.await??;
    Ok((n, pass))
}

/// Runs `laser replay`.
pub fn run(args: &Args) -> Result<()> {
    let (options, filter) = options(args)?;
    // A missing or foreign file is refused before the bus is opened.
    drop(Stream::open(&args.file)?);
    let zenoh_config = zenoh::Config::try_from(&args.bus)?;
    let runtime = connect::runtime()?;
    runtime.block_on(async {
        let session = connect::open_session(zenoh_config).await?;
        // Give subscribers that discover us a moment to join.
        tokio::time::sleep(Duration::from_millis(300)).await;
        let mut rounds = 0u64;
        let mut put = 0;
        let stopped = loop {
            let (n, pass) = tokio::select! {
                r = play_once(&session, &args.file, &options, filter.as_ref()) => r?,
                why = wait_for_stop(None) => break Some(why),
            };
            if rounds == 0 {
                for (topic, n) in &pass.skipped {
                    if crate::scene::is_topic(topic) {
                        tracing::info!(
                            "leaving out {n} messages on `{topic}`: drawn for Foxglove \
                             (laser record --scene), not a key of the bus"
                        );
                    } else {
                        tracing::warn!("skipping {n} messages on `{topic}`: not a Zenoh key");
                    }
                }
                if let Some(reason) = &pass.broken {
                    tracing::warn!("{}: {reason}; replayed what was read", args.file.display());
                }
                if n == 0 {
                    bail!(
                        "nothing to replay in {} with these options",
                        args.file.display()
                    );
                }
                put = n;
            }
            rounds += 1;
            if !args.repeat {
                break None;
            }
        };
        tracing::info!(
            "{put} messages{}{}",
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
