//! `laser info`: what a recording holds, also when it is cut short.

use std::fmt::Write as _;
use std::path::PathBuf;

use crate::Recording;
use crate::read::End;
use anyhow::Result;
use laser_kit::{out, outln};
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

pub use crate::session::Changes;

/// Reads `path` once: its summary and its change log.
pub fn read(path: &std::path::Path) -> Result<(Recording, Changes)> {
    let mut stream = crate::read::Stream::open(path)?;
    let mut changes = Changes::default();
    while let Some(m) = stream.next_message() {
        let is_change = stream.channel(m.channel).is_some_and(|c| {
            c.topic.ends_with("/twin/changes") || c.topic.ends_with("/hw/changes")
        });
        if !is_change {
            continue;
        }
        changes.take(&m.data);
    }
    Ok((stream.finish(false), changes))
}

/// Runs `laser info`.
pub fn run(args: &Args) -> Result<()> {
    let (rec, changes) = read(&args.file)?;
    if args.json {
        let mut v = to_json(&rec);
        v["changes"] = json!(changes.kept);
        v["changes_total"] = json!(changes.total);
        v["changes_unreadable"] = json!(changes.unreadable);
        outln!("{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        out!("{}", report(&rec, &args.file.display().to_string()))?;
        out!("{}", changes_report(&changes))?;
    }
    Ok(())
}

/// The change log, one line each: when, who (and from where), what.
fn changes_report(changes: &Changes) -> String {
    let mut s = String::new();
    if changes.total == 0 {
        return s;
    }
    let _ = writeln!(s, "\nchanges ({}):", changes.total);
    if changes.dropped() > 0 {
        let _ = writeln!(s, "  ({} older ones not listed)", changes.dropped());
    }
    // What a recording says came from whoever published it: a
    // terminal's escapes in it are spelled out, never obeyed.
    let e = laser_bus::text::escaped;
    for c in &changes.kept {
        let from = if c.by.from.is_empty() {
            String::new()
        } else {
            format!(" [{}]", e(&c.by.from))
        };
        let _ = writeln!(
            s,
            "  {} {}  {} ({}){from}  {}: {}",
            twin::utc::readable(c.unix_s.max(0.0) as u64),
            e(&c.unit),
            e(&c.by.name),
            e(&c.by.id),
            e(&c.command),
            e(&c.what)
        );
    }
    if changes.unreadable > 0 {
        let _ = writeln!(s, "  {} unreadable", changes.unreadable);
    }
    s
}

/// The channels by unit (the second chunk of `laser/<unit>/...`, or of
/// a unit's scene `/laser/<unit>/scene`; other topics under `(other)`),
/// each unit's by topic.
pub(crate) fn by_unit(
    rec: &Recording,
) -> std::collections::BTreeMap<String, Vec<&crate::read::ChannelInfo>> {
    let mut units: std::collections::BTreeMap<String, Vec<&crate::read::ChannelInfo>> =
        std::collections::BTreeMap::new();
    for c in rec.channels.values() {
        let unit = c
            .topic
            .strip_prefix("laser/")
            .or_else(|| {
                crate::scene::is_topic(&c.topic)
                    .then(|| c.topic.strip_prefix("/laser/"))
                    .flatten()
            })
            .and_then(|rest| rest.split('/').next())
            .filter(|u| !u.is_empty())
            .unwrap_or("(other)");
        units.entry(unit.to_owned()).or_default().push(c);
    }
    for channels in units.values_mut() {
        channels.sort_by(|a, b| a.topic.cmp(&b.topic));
    }
    units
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
        "units": by_unit(rec).iter().map(|(u, cs)| json!({
            "unit": u,
            "channels": cs.len(),
            "messages": cs.iter().map(|c| c.count).sum::<u64>(),
        })).collect::<Vec<_>>(),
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
    // By unit (`laser/<unit>/...`): a fleet's recording holds several.
    let units = by_unit(rec);
    let _ = writeln!(s, "\nchannels:");
    for (unit, channels) in &units {
        if units.len() > 1 {
            let messages: u64 = channels.iter().map(|c| c.count).sum();
            let _ = writeln!(
                s,
                "  unit {unit}: {} channels, {messages} messages",
                channels.len()
            );
        }
        let _ = writeln!(
            s,
            "  {:<36} {:>8} {:>9} {:>10} {:>8}  schema",
            "topic", "messages", "rate Hz", "max gap s", "missing"
        );
        for c in channels {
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

#[cfg(test)]
mod tests {
    use super::*;
    use laser_bus::lock::Change;

    #[test]
    fn a_change_log_prints_the_escapes_a_recording_holds_spelled_out() {
        let forged: Change = serde_json::from_value(json!({
            "unit": "u", "seq": 1, "unix_s": 0.0, "t_s": 0.0, "command": "gains",
            "by": {"name": "Eve\u{1b}]0;owned\u{7}", "id": "eve", "from": "x\u{1b}[2J"},
            "what": "yaw Kp 1 -> 2\u{202e}",
        }))
        .expect("a change");
        let mut changes = Changes {
            total: 1,
            ..Changes::default()
        };
        changes.kept.push_back(forged);
        let text = changes_report(&changes);
        assert!(
            !text.contains('\u{1b}') && !text.contains('\u{202e}'),
            "{text:?}"
        );
        assert!(
            text.contains("Eve\\x1b]0;owned\\x07 (eve) [x\\x1b[2J]"),
            "{text}"
        );
        assert!(text.contains("gains: yaw Kp 1 -> 2\\u{202e}"), "{text}");
    }
}
