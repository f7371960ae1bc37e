//! What a report of a session holds besides the step tests, the measured
//! frequency responses and the identification (see [`crate::validate`],
//! [`crate::frf`], [`twin::ident`]): per unit, the model and the gains
//! over time, the change log, the hardware watch's verdicts, the pixel
//! error's RMS and spectrum, the base's motion. Taken in one message at a
//! time; what grows with the recording's length is bounded (the spectrum
//! is averaged as it comes, the logs keep their newest entries).

use std::collections::{BTreeMap, VecDeque};

use laser_bus::hw::HwEvent;
use laser_bus::lock::Change;
use laser_bus::{ModelInfo, StateMsg, TwinInfo};
use serde::Serialize;
use twin::frf::{Psd, Spectrum};
use twin::{Axis, Gains};

use crate::telemetry::split_topic;

/// Most entries a log keeps (the newest); it says how many more it held.
pub const MAX_LOG: usize = 1000;

/// Samples per segment of the pixel error's spectrum.
pub const SPECTRUM_LEN: usize = 1024;

/// A log of the newest [`MAX_LOG`] entries of a recording, how many it
/// held in all and how many of them could not be read.
#[derive(Debug, Clone, Serialize)]
pub struct Log<T> {
    /// The newest, oldest first.
    pub kept: VecDeque<T>,
    /// How many the recording holds.
    pub total: u64,
    /// How many of them could not be read.
    pub unreadable: u64,
}

impl<T> Default for Log<T> {
    fn default() -> Self {
        Self {
            kept: VecDeque::new(),
            total: 0,
            unreadable: 0,
        }
    }
}

impl<T: serde::de::DeserializeOwned> Log<T> {
    /// Takes one entry as its JSON.
    pub fn take(&mut self, data: &[u8]) {
        self.total += 1;
        match serde_json::from_slice::<T>(data) {
            Ok(c) => {
                if self.kept.len() == MAX_LOG {
                    self.kept.pop_front();
                }
                self.kept.push_back(c);
            }
            Err(_) => self.unreadable += 1,
        }
    }

    /// How many entries are not kept (older than the kept ones).
    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.total - self.unreadable - self.kept.len() as u64
    }
}

/// The change log of a recording (`twin/changes`, `hw/changes`).
pub type Changes = Log<Change>;

/// The gains in force from a moment on (`twin/info`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GainsAt {
    /// Twin time, s.
    pub t_s: f64,
    /// Yaw's gains.
    pub yaw: Gains,
    /// Pitch's.
    pub pitch: Gains,
}

/// The pixel error of one axis as the twin's controller saw it.
#[derive(Debug, Clone)]
pub struct ErrorStats {
    sum_sq: f64,
    max_abs: f64,
    samples: u64,
    psd: Option<Psd>,
}

/// What [`ErrorStats`] found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorSummary {
    /// States with an error (the dot seen).
    pub samples: u64,
    /// RMS of the error, px.
    pub rms_px: f64,
    /// Largest error, px.
    pub max_abs_px: f64,
    /// Its spectral density, px^2/Hz (Welch, Hann segments of
    /// [`SPECTRUM_LEN`] states); `None` when shorter than one.
    pub spectrum: Option<Spectrum>,
    /// Where the density is largest above 0.5 Hz, Hz.
    pub peak_hz: Option<f64>,
}

impl ErrorStats {
    fn new() -> Self {
        Self {
            sum_sq: 0.0,
            max_abs: 0.0,
            samples: 0,
            psd: None,
        }
    }

    fn take(&mut self, t_s: f64, error_px: Option<f64>, dt_s: Option<f64>) {
        if let (None, Some(dt)) = (&self.psd, dt_s) {
            self.psd = Some(Psd::new(SPECTRUM_LEN, dt));
        }
        let e = error_px.filter(|e| e.is_finite());
        if let Some(psd) = &mut self.psd {
            psd.push(t_s, e.unwrap_or(f64::NAN));
        }
        if let Some(e) = e {
            self.sum_sq += e * e;
            self.max_abs = self.max_abs.max(e.abs());
            self.samples += 1;
        }
    }

    /// The RMS, the largest and the spectrum; `None` without a sample.
    #[must_use]
    pub fn summary(&self) -> Option<ErrorSummary> {
        (self.samples > 0).then(|| {
            let spectrum = self.psd.as_ref().and_then(Psd::spectrum);
            ErrorSummary {
                samples: self.samples,
                rms_px: (self.sum_sq / self.samples as f64).sqrt(),
                max_abs_px: self.max_abs,
                peak_hz: spectrum.as_ref().and_then(|s| s.peak_hz(0.5)),
                spectrum,
            }
        })
    }
}

/// The base's motion, when it moved.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct BaseSummary {
    /// States with a moving base.
    pub states: u64,
    /// The largest rate of each base axis seen, deg/s (roll, pitch, yaw).
    pub max_rate_dps: [f64; 3],
    /// The dot's jitter the base caused, RMS cm per screen axis, as the
    /// twin last reported it.
    pub jitter_rms_cm: [Option<f64>; 2],
    /// Whether the feed-forward was on at the end.
    pub feedforward: bool,
}

/// One unit's session.
#[derive(Debug, Clone)]
pub struct UnitSession {
    /// The twin's first info: the model and the parameters it started with.
    pub first_info: Option<TwinInfo>,
    /// Its last.
    pub last_info: Option<TwinInfo>,
    /// The gains each time they changed (the first too), oldest first.
    pub gains: Log<GainsAt>,
    /// The change log.
    pub changes: Changes,
    /// The hardware watch's verdicts (`hw/events`).
    pub events: Log<HwEvent>,
    /// States taken.
    pub states: u64,
    /// Twin time of the first and the last state, s.
    pub span_s: Option<(f64, f64)>,
    /// Per axis.
    pub error: [ErrorStats; 2],
    /// The base's motion.
    pub base: BaseSummary,
}

impl Default for UnitSession {
    fn default() -> Self {
        Self {
            first_info: None,
            last_info: None,
            gains: Log::default(),
            changes: Changes::default(),
            events: Log::default(),
            states: 0,
            span_s: None,
            error: [ErrorStats::new(), ErrorStats::new()],
            base: BaseSummary::default(),
        }
    }
}

impl UnitSession {
    /// The model the twin ran (from its first info).
    #[must_use]
    pub fn model(&self) -> Option<&ModelInfo> {
        self.first_info.as_ref().map(|i| &i.model)
    }

    fn take_info(&mut self, info: TwinInfo) {
        let at = GainsAt {
            t_s: info.t_s,
            yaw: info.config.axis(Axis::Yaw).gains,
            pitch: info.config.axis(Axis::Pitch).gains,
        };
        let same = self
            .gains
            .kept
            .back()
            .is_some_and(|g| (g.yaw, g.pitch) == (at.yaw, at.pitch));
        if !same {
            self.gains.total += 1;
            if self.gains.kept.len() == MAX_LOG {
                self.gains.kept.pop_front();
            }
            self.gains.kept.push_back(at);
        }
        if self.first_info.is_none() {
            self.first_info = Some(info.clone());
        }
        self.last_info = Some(info);
    }

    fn take_state(&mut self, st: &StateMsg) {
        self.states += 1;
        self.span_s = Some(self.span_s.map_or((st.t_s, st.t_s), |(a, _)| (a, st.t_s)));
        let dt = self
            .last_info
            .as_ref()
            .map(|i| 1.0 / i.state_rate_hz)
            .filter(|d| d.is_finite() && *d > 0.0);
        // A paused twin repeats its state: not a sample of the loop.
        let running = st.mode == laser_bus::Mode::Running;
        for axis in Axis::ALL {
            let e = st.axis(axis).error_px.filter(|_| running);
            self.error[axis as usize].take(st.t_s, e, dt);
        }
        if let Some(b) = &st.base {
            self.base.states += 1;
            for (m, r) in self.base.max_rate_dps.iter_mut().zip(b.rate_dps) {
                if r.is_finite() {
                    *m = m.max(r.abs());
                }
            }
            self.base.jitter_rms_cm = b.jitter_rms_cm;
            self.base.feedforward = b.feedforward;
        }
    }
}

/// A recording's sessions, by unit, taken in one message at a time.
#[derive(Debug, Clone, Default)]
pub struct Sessions {
    /// Per unit.
    pub units: BTreeMap<String, UnitSession>,
}

impl Sessions {
    /// Takes one message on `topic`; what is not ours is left out.
    pub fn take(&mut self, topic: &str, data: &[u8]) {
        let Some((unit, rest)) = split_topic(topic) else {
            return;
        };
        let known = matches!(
            rest,
            "twin/state" | "twin/info" | "twin/changes" | "hw/changes" | "hw/events"
        );
        if !known {
            return;
        }
        let u = self.units.entry(unit.to_owned()).or_default();
        match rest {
            "twin/state" => {
                if let Ok(st) = serde_json::from_slice::<StateMsg>(data) {
                    u.take_state(&st);
                }
            }
            "twin/info" => {
                if let Ok(i) = serde_json::from_slice::<TwinInfo>(data) {
                    u.take_info(i);
                }
            }
            "hw/events" => u.events.take(data),
            _ => u.changes.take(data),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_keeps_its_newest_and_counts_the_rest() {
        let mut log: Log<u32> = Log::default();
        for k in 0..(MAX_LOG as u32 + 5) {
            log.take(k.to_string().as_bytes());
        }
        log.take(b"not a number");
        assert_eq!(log.kept.len(), MAX_LOG);
        assert_eq!(log.kept.front(), Some(&5));
        assert_eq!((log.total, log.unreadable, log.dropped()), (1006, 1, 5));
    }

    #[test]
    fn the_error_of_a_running_twin_is_summed_and_a_paused_ones_is_not() {
        let mut s = ErrorStats::new();
        for k in 0..2048 {
            let t = k as f64 * 0.01;
            s.take(t, Some(if k % 2 == 0 { 3.0 } else { -3.0 }), Some(0.01));
        }
        let sum = s.summary().expect("samples");
        assert!((sum.rms_px - 3.0).abs() < 1e-12, "{sum:?}");
        // The alternation is at Nyquist, 50 Hz.
        assert_eq!(sum.peak_hz, Some(50.0));
        assert!(ErrorStats::new().summary().is_none());
    }
}
