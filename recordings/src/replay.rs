//! The timing of a replay: which messages, when, on which key.

use crate::read::{Message, Recording};

/// What to replay and how fast.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayOptions {
    /// Speed factor (2: twice as fast); `None`: as fast as possible.
    pub speed: Option<f64>,
    /// Start this many seconds into the recording.
    pub start_s: f64,
    /// Stop this many seconds into the recording.
    pub end_s: Option<f64>,
    /// Replace the unit (`laser/<unit>/...`) in every key.
    pub unit: Option<String>,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        Self {
            speed: Some(1.0),
            start_s: 0.0,
            end_s: None,
            unit: None,
        }
    }
}

/// One message to publish, `at_s` after the replay starts.
#[derive(Debug, Clone, PartialEq)]
pub struct Planned<'a> {
    /// When to publish it, s from the start of the replay.
    pub at_s: f64,
    /// The key to publish it on.
    pub key: String,
    /// The payload.
    pub message: &'a Message,
}

/// The key `topic` with its unit replaced by `unit` (keys outside
/// `laser/<unit>/` are kept).
#[must_use]
pub fn with_unit(topic: &str, unit: Option<&str>) -> String {
    let Some(unit) = unit else {
        return topic.to_owned();
    };
    let mut parts = topic.splitn(3, '/');
    match (parts.next(), parts.next(), parts.next()) {
        (Some("laser"), Some(_), Some(rest)) => format!("laser/{unit}/{rest}"),
        (Some("laser"), Some(_), None) => format!("laser/{unit}"),
        _ => topic.to_owned(),
    }
}

/// The messages of `rec` selected by `options`, in log-time order, with
/// the time each is due; `keep` says which topics to replay.
pub fn plan<'a>(
    rec: &'a Recording,
    options: &ReplayOptions,
    keep: impl Fn(&str) -> bool,
) -> Vec<Planned<'a>> {
    let Some((t0, _)) = rec.span_ns else {
        return Vec::new();
    };
    let mut order: Vec<&Message> = rec.messages.iter().collect();
    order.sort_by_key(|m| m.log_time_ns);
    let speed = options.speed.unwrap_or(f64::INFINITY);
    order
        .into_iter()
        .filter_map(|m| {
            let topic = &rec.channels.get(&m.channel)?.topic;
            let t = (m.log_time_ns - t0) as f64 * 1e-9;
            let in_range = t >= options.start_s && options.end_s.is_none_or(|e| t <= e);
            (in_range && keep(topic)).then(|| Planned {
                at_s: if speed.is_finite() {
                    (t - options.start_s) / speed
                } else {
                    0.0
                },
                key: with_unit(topic, options.unit.as_deref()),
                message: m,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_unit_is_replaced_in_our_keys_only() {
        assert_eq!(
            with_unit("laser/gm6/twin/state", Some("lab")),
            "laser/lab/twin/state"
        );
        assert_eq!(with_unit("other/gm6/x", Some("lab")), "other/gm6/x");
        assert_eq!(
            with_unit("laser/gm6/twin/state", None),
            "laser/gm6/twin/state"
        );
    }
}
