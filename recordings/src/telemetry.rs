//! The hardware's telemetry taken out of a recording, per unit: each
//! amplifier's samples and the camera's frames on the hardware's clock,
//! with what the recording's log times say about delivery. What
//! identification and the measured frequency response start from.
//!
//! Any MCAP file whose topics end in `hw/amp/<axis>` and `hw/camera`
//! with the documented JSON payloads works: `laser/<unit>/hw/..` names
//! the unit; a topic with no `laser/<unit>/` before `hw/` belongs to the
//! unit named by whatever comes before it (`""` when nothing does).

use std::collections::BTreeMap;

use laser_bus::hw::{HwAmp, HwCamera};
use twin::Axis;

/// The unit and the rest of a topic that holds telemetry.
#[must_use]
pub fn split_topic(topic: &str) -> Option<(&str, &str)> {
    if let Some(rest) = topic.strip_prefix("laser/") {
        return rest.split_once('/');
    }
    let at = topic.find("hw/")?;
    (at == 0 || topic.as_bytes()[at - 1] == b'/')
        .then(|| (topic[..at].trim_matches('/'), &topic[at..]))
}

/// The telemetry of one unit.
#[derive(Debug, Clone, Default)]
pub struct UnitTelemetry {
    /// Amplifier samples per axis (yaw, pitch), in the order recorded.
    pub amp: [Vec<HwAmp>; 2],
    /// Their receive times, s since the epoch (one per sample of `amp`).
    pub amp_log_s: [Vec<f64>; 2],
    /// Camera frames with their receive time (s since the epoch).
    pub frames: Vec<(f64, HwCamera)>,
    /// The least receive-minus-stamp difference of the amplifiers' samples,
    /// s: the clock offset plus the least delivery seen.
    pub amp_least_delay_s: Option<f64>,
    /// The same for the camera's frames, s.
    pub camera_least_delay_s: Option<f64>,
    /// Messages on telemetry topics that could not be read.
    pub unreadable: u64,
}

/// How much later than the amplifiers' samples a camera's frames reach
/// the recorder, and how well that is known.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Delivery {
    /// The delay, s (see [`UnitTelemetry::camera_delivery_s`]).
    pub s: f64,
    /// Its standard deviation, s: the amplifiers' sample period over
    /// sqrt(12) (a delay read off samples one period apart) and the
    /// spread of the frames' differences over sqrt(frames).
    pub std_s: f64,
}

impl UnitTelemetry {
    /// How long after capture a camera frame reaches the recorder beyond
    /// what the amplifiers' samples take, s: for each frame, the newest
    /// amplifier sample received with it (within 50 ms before it) is that
    /// much newer than the frame; the median over frames. Both travel the
    /// same way to the recorder, so a busy recorder delays both alike.
    /// Without such pairs, the least frame delay less the least sample
    /// delay; 0 when either stream is missing.
    #[must_use]
    pub fn camera_delivery_s(&self) -> f64 {
        self.camera_delivery().s
    }

    /// [`UnitTelemetry::camera_delivery_s`] with its standard deviation.
    #[must_use]
    pub fn camera_delivery(&self) -> Delivery {
        let mut amp: Vec<(f64, f64)> = self
            .amp
            .iter()
            .zip(&self.amp_log_s)
            .flat_map(|(a, l)| l.iter().copied().zip(a.iter().map(|s| s.t_s)))
            .filter(|(l, t)| l.is_finite() && t.is_finite())
            .collect();
        amp.sort_by(|a, b| a.0.total_cmp(&b.0));
        // The amplifiers' sample period: the median step of one axis's
        // stamps (the other's samples share the instants).
        let period_s = self
            .amp
            .iter()
            .filter_map(|a| {
                let mut t: Vec<f64> = a.iter().map(|s| s.t_s).filter(|t| t.is_finite()).collect();
                t.sort_by(f64::total_cmp);
                let steps: Vec<f64> = t
                    .windows(2)
                    .map(|w| w[1] - w[0])
                    .filter(|d| *d > 0.0)
                    .collect();
                twin::stats::median(&steps)
            })
            .reduce(f64::min)
            .unwrap_or(0.0);
        let quantization = period_s / 12f64.sqrt();
        // The newest stamp received up to each receive time.
        let mut newest = Vec::with_capacity(amp.len());
        let mut top = f64::NEG_INFINITY;
        for (l, t) in &amp {
            top = top.max(*t);
            newest.push((*l, top));
        }
        let d: Vec<f64> = self
            .frames
            .iter()
            .filter_map(|(log_c, f)| {
                let i = newest.partition_point(|q| q.0 <= *log_c);
                let (log_a, t_a) = *newest.get(i.checked_sub(1)?)?;
                (log_c - log_a <= 0.05 && f.t_s.is_finite()).then_some(t_a - f.t_s)
            })
            .collect();
        if d.len() >= 3
            && let Some(median) = twin::stats::median(&d)
        {
            let deviations: Vec<f64> = d.iter().map(|v| (v - median).abs()).collect();
            // 1.4826 MAD: the standard deviation of normal differences.
            let spread = 1.4826 * twin::stats::median(&deviations).unwrap_or(0.0);
            return Delivery {
                s: median.max(0.0),
                std_s: quantization.hypot(spread / (d.len() as f64).sqrt()),
            };
        }
        match (self.camera_least_delay_s, self.amp_least_delay_s) {
            (Some(c), Some(a)) => Delivery {
                s: (c - a).max(0.0),
                std_s: quantization,
            },
            _ => Delivery::default(),
        }
    }

    /// The amplifier samples of `axis`, sorted by their stamps, a repeated
    /// stamp kept once.
    #[must_use]
    pub fn amp_sorted(&self, axis: Axis) -> Vec<HwAmp> {
        let mut v = self.amp[axis as usize].clone();
        v.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        v.dedup_by(|b, a| b.t_s == a.t_s);
        v
    }

    /// The least receive-minus-stamp difference of the amplifier samples
    /// of `axis` received between `from_log_s` and `to_log_s`: the clock
    /// offset near then.
    #[must_use]
    pub fn amp_delay_between(&self, axis: Axis, from_log_s: f64, to_log_s: f64) -> Option<f64> {
        self.amp[axis as usize]
            .iter()
            .zip(&self.amp_log_s[axis as usize])
            .filter(|(_, l)| (from_log_s..=to_log_s).contains(*l))
            .map(|(a, l)| l - a.t_s)
            .filter(|d| d.is_finite())
            .min_by(f64::total_cmp)
    }

    /// The camera's positions of `axis` (x for yaw, y for pitch), px, at
    /// their stamps, sorted; frames without the dot are left out.
    #[must_use]
    pub fn camera_px(&self, axis: Axis) -> Vec<(f64, f64)> {
        let mut v: Vec<(f64, f64)> = self
            .frames
            .iter()
            .filter(|(_, f)| f.found)
            .filter_map(|(_, f)| {
                let px = match axis {
                    Axis::Yaw => f.x_px,
                    Axis::Pitch => f.y_px,
                }?;
                (f.t_s.is_finite() && px.is_finite()).then_some((f.t_s, px))
            })
            .collect();
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
        v.dedup_by(|b, a| b.0 == a.0);
        v
    }
}

/// Telemetry gathered one message at a time.
#[derive(Debug, Clone, Default)]
pub struct Telemetry {
    /// Per unit.
    pub units: BTreeMap<String, UnitTelemetry>,
}

fn least(slot: &mut Option<f64>, d: f64) {
    if d.is_finite() && slot.is_none_or(|m| d < m) {
        *slot = Some(d);
    }
}

impl Telemetry {
    /// Takes one message; what is not telemetry is left out.
    pub fn take(&mut self, topic: &str, log_time_ns: u64, data: &[u8]) {
        let Some((unit, rest)) = split_topic(topic) else {
            return;
        };
        let axis = match rest {
            "hw/amp/yaw" => Some(Axis::Yaw),
            "hw/amp/pitch" => Some(Axis::Pitch),
            "hw/camera" => None,
            _ => return,
        };
        let log_s = log_time_ns as f64 * 1e-9;
        let u = self.units.entry(unit.to_owned()).or_default();
        match axis {
            Some(axis) => match serde_json::from_slice::<HwAmp>(data) {
                Ok(a) => {
                    least(&mut u.amp_least_delay_s, log_s - a.t_s);
                    u.amp[axis as usize].push(a);
                    u.amp_log_s[axis as usize].push(log_s);
                }
                Err(_) => u.unreadable += 1,
            },
            None => match serde_json::from_slice::<HwCamera>(data) {
                Ok(c) => {
                    least(&mut u.camera_least_delay_s, log_s - c.t_s);
                    u.frames.push((log_s, c));
                }
                Err(_) => u.unreadable += 1,
            },
        }
    }

    /// The unit asked for, or the only one with amplifier samples.
    ///
    /// # Errors
    /// No telemetry, several units and none chosen, or no such unit.
    pub fn unit(&self, unit: Option<&str>) -> Result<(&str, &UnitTelemetry), String> {
        let with_amp: Vec<&String> = self
            .units
            .iter()
            .filter(|(_, t)| t.amp.iter().any(|a| !a.is_empty()))
            .map(|(u, _)| u)
            .collect();
        let names = || {
            with_amp
                .iter()
                .map(|u| format!("`{u}`"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        match unit {
            Some(u) => self
                .units
                .get_key_value(u)
                .filter(|(_, t)| t.amp.iter().any(|a| !a.is_empty()))
                .map(|(k, t)| (k.as_str(), t))
                .ok_or_else(|| {
                    if with_amp.is_empty() {
                        format!("no hw/amp telemetry in the recording (unit {u})")
                    } else {
                        format!(
                            "no hw/amp telemetry of unit {u} (the recording holds {})",
                            names()
                        )
                    }
                }),
            None => match with_amp.as_slice() {
                [] => Err(
                    "no hw/amp/<axis> telemetry in the recording: nothing to identify \
                           from (record the bridge's or the hardware's hw/** keys)"
                        .into(),
                ),
                [one] => Ok((one.as_str(), &self.units[*one])),
                _ => Err(format!(
                    "the recording holds the units {}: choose one with --unit",
                    names()
                )),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_name_their_unit_with_or_without_our_prefix() {
        assert_eq!(
            split_topic("laser/gm6/hw/amp/yaw"),
            Some(("gm6", "hw/amp/yaw"))
        );
        assert_eq!(
            split_topic("/lab/u2/hw/camera"),
            Some(("lab/u2", "hw/camera"))
        );
        assert_eq!(split_topic("hw/camera"), Some(("", "hw/camera")));
        assert_eq!(split_topic("/rosout"), None);
        assert_eq!(split_topic("shw/camera"), None);
    }

    #[test]
    fn delivery_is_the_cameras_least_delay_beyond_the_amplifiers() {
        let mut t = Telemetry::default();
        let amp = |t_s: f64| {
            format!(
                r#"{{"t_s": {t_s}, "v_cmd": 0.1, "v_out": 0.3, "current_a": 0.01, "omega_rad_s": 1.0}}"#
            )
        };
        let cam = |t_s: f64| {
            format!(r#"{{"t_s": {t_s}, "frame": 1, "x_px": 240.0, "y_px": 240.0, "found": true}}"#)
        };
        // Receive times: amplifiers 2 ms after their stamps at best, the
        // camera 35 ms.
        t.take("laser/u/hw/amp/yaw", 10_002_000_000, amp(10.0).as_bytes());
        t.take("laser/u/hw/amp/yaw", 10_010_000_000, amp(10.001).as_bytes());
        t.take("laser/u/hw/camera", 10_035_000_000, cam(10.0).as_bytes());
        t.take("laser/u/hw/camera", 10_090_000_000, cam(10.033).as_bytes());
        t.take("laser/u/hw/camera", 10_100_000_000, b"{not json");
        let (name, u) = t.unit(None).expect("one unit");
        assert_eq!(name, "u");
        approx::assert_abs_diff_eq!(u.camera_delivery_s(), 0.033, epsilon = 1e-6);
        assert_eq!(u.unreadable, 1);
        assert_eq!(u.camera_px(Axis::Yaw).len(), 2);
        assert!(
            t.unit(Some("other"))
                .expect_err("no such unit")
                .contains("`u`")
        );
    }

    #[test]
    fn a_busy_recorder_delays_frames_and_samples_alike_and_the_delivery_stays() {
        // Telemetry at 1 kHz; frames taken every 33 ms and sent 5 ms later;
        // the recorder takes what was sent in bursts, 0 to 40 ms late.
        let mut t = Telemetry::default();
        let mut late_ms = 7u64;
        for k in 0..3000u64 {
            if k % 50 == 0 {
                late_ms = (late_ms * 37 + 11) % 41;
            }
            let log_ns = 100_000_000_000 + (k + late_ms) * 1_000_000;
            let t_s = k as f64 * 1e-3;
            if k >= 5 && (k - 5) % 33 == 0 {
                let c = format!(
                    r#"{{"t_s": {}, "frame": {k}, "x_px": 1.0, "y_px": 1.0, "found": true}}"#,
                    t_s - 0.005
                );
                t.take("laser/u/hw/camera", log_ns, c.as_bytes());
            }
            let a = format!(
                r#"{{"t_s": {t_s}, "v_cmd": 0.1, "v_out": 0.3, "current_a": 0.01, "omega_rad_s": 1.0}}"#
            );
            t.take("laser/u/hw/amp/yaw", log_ns, a.as_bytes());
        }
        let (_, u) = t.unit(None).expect("one unit");
        // The frame goes with the sample sent just before it.
        approx::assert_abs_diff_eq!(u.camera_delivery_s(), 0.004, epsilon = 1.01e-3);
    }

    #[test]
    fn the_delivery_is_known_to_a_sample_period_over_sqrt_12() {
        // Telemetry at 1 kHz, received 1 ms after its stamps; frames every
        // 1/30 s (a third of a period apart on the telemetry's grid), sent
        // 5 ms after capture: what arrives with a frame is 4 to 5 ms
        // newer than it, and the median, 4.67 ms, is known to 1 ms /
        // sqrt(12) = 0.29 ms.
        let mut t = Telemetry::default();
        let mut messages: Vec<(u64, &str, String)> = Vec::new();
        for k in 0..3000u64 {
            let t_s = k as f64 * 1e-3;
            let a = format!(
                r#"{{"t_s": {t_s}, "v_cmd": 0.1, "v_out": 0.3, "current_a": 0.01, "omega_rad_s": 1.0}}"#
            );
            messages.push((k * 1_000_000 + 1_000_000, "laser/u/hw/amp/yaw", a));
        }
        for j in 0..80u64 {
            let t_s = 0.2 + j as f64 / 30.0;
            let c = format!(
                r#"{{"t_s": {t_s}, "frame": {j}, "x_px": 1.0, "y_px": 1.0, "found": true}}"#
            );
            let log_ns = ((t_s + 0.006) * 1e9).round() as u64;
            messages.push((log_ns, "laser/u/hw/camera", c));
        }
        messages.sort_by_key(|m| m.0);
        for (log_ns, topic, payload) in &messages {
            t.take(topic, *log_ns, payload.as_bytes());
        }
        let (_, u) = t.unit(None).expect("one unit");
        let d = u.camera_delivery();
        approx::assert_abs_diff_eq!(d.s, 0.00467, epsilon = 0.2e-3);
        approx::assert_abs_diff_eq!(d.std_s, 1e-3 / 12f64.sqrt(), epsilon = 0.05e-3);
        assert!((d.s - 0.005).abs() < 2.0 * d.std_s, "{d:?}");
        assert_eq!(u.camera_delivery_s(), d.s);
    }
}
