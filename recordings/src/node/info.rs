//! `laser info`: what a recording holds, also when it is cut short.

use std::fmt::Write as _;
use std::path::PathBuf;

use crate::Recording;
use crate::read::End;
use anyhow::Result;
use serde_json::json;

/// Arguments of `laser info`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The MCAP file.
    pub file: PathBuf,
    /// Print as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `laser info`.
pub fn run(args: &Args) -> Result<()> {
    let rec = Recording::open(&args.file, false)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&to_json(&rec))?);
    } else {
        print!("{}", report(&rec, &args.file.display().to_string()));
    }
    Ok(())
}

fn to_json(rec: &Recording) -> serde_json::Value {
    let channels: Vec<_> = rec
        .channels
        .values()
        .map(|c| {
            json!({
                "topic": c.topic,
                "message_encoding": c.message_encoding,
                "schema": rec.schemas.get(&c.schema_id).map(|s| json!({"name": s.name, "encoding": s.encoding})),
                "messages": c.count,
                "rate_hz": c.rate_hz(),
                "max_gap_s": c.max_gap_ns as f64 * 1e-9,
                "missing_seq": c.missing_seq,
            })
        })
        .collect();
    let (complete, problem) = match &rec.end {
        End::Complete => (true, None),
        End::Broken { reason } => (false, Some(reason.clone())),
    };
    json!({
        "bytes": rec.bytes,
        "messages": rec.message_count,
        "duration_s": rec.duration_s(),
        "start_unix_ns": rec.span_ns.map(|s| s.0),
        "complete": complete,
        "problem": problem,
        "channels": channels,
        "metadata": rec.metadata.iter().map(|(n, m)| json!({"name": n, "entries": m})).collect::<Vec<_>>(),
    })
}

fn report(rec: &Recording, name: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{name}: {} bytes, {} messages, {:.3} s",
        rec.bytes,
        rec.message_count,
        rec.duration_s()
    );
    match &rec.end {
        End::Complete => {
            let _ = writeln!(s, "complete (summary and footer present)");
        }
        End::Broken { reason } => {
            let _ = writeln!(
                s,
                "INCOMPLETE: {reason}; everything before the break was read"
            );
        }
    }
    let _ = writeln!(s, "\nchannels:");
    let _ = writeln!(
        s,
        "  {:<36} {:>8} {:>9} {:>10} {:>8}  schema",
        "topic", "messages", "rate Hz", "max gap s", "missing"
    );
    for c in rec.channels.values() {
        let schema = rec.schemas.get(&c.schema_id).map_or_else(
            || format!("none ({})", c.message_encoding),
            |x| format!("{} ({})", x.name, x.encoding),
        );
        let _ = writeln!(
            s,
            "  {:<36} {:>8} {:>9} {:>10.4} {:>8}  {schema}",
            c.topic,
            c.count,
            c.rate_hz()
                .map_or_else(|| "-".to_owned(), |r| format!("{r:.1}")),
            c.max_gap_ns as f64 * 1e-9,
            c.missing_seq,
        );
    }
    let _ = writeln!(s, "\nmetadata:");
    for (name, m) in &rec.metadata {
        let _ = writeln!(s, "  {name}");
        for (k, v) in m {
            let v = if v.len() > 100 {
                format!(
                    "{}... ({} bytes)",
                    v.chars().take(100).collect::<String>(),
                    v.len()
                )
            } else {
                v.clone()
            };
            let _ = writeln!(s, "    {k} = {v}");
        }
    }
    s
}
