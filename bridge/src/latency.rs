//! The camera's delivery latency as the bridge sees it: how much later
//! than the amplifiers' samples its frames arrive, for the same stamp. The
//! amplifiers' least delay (receive time less stamp) stands for the clock
//! offset plus the least transport time; a frame's own delay beyond it is
//! its latency. Fed receive times from the caller's clock; no clock here.

use std::collections::VecDeque;

use crate::Sample;

/// Frames the median is taken over.
const FRAMES: usize = 64;

/// Fewest frames before a latency is given.
const MIN_FRAMES: usize = 8;

/// The estimator.
#[derive(Debug, Clone, Default)]
pub struct CameraLatency {
    /// The least receive-minus-stamp of the amplifiers, s.
    amp_least_s: Option<f64>,
    /// Receive-minus-stamp of the newest frames, s.
    frames: VecDeque<f64>,
}

impl CameraLatency {
    /// Nothing seen.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// The hardware's clock started again: stamps before and after do not
    /// compare.
    pub fn restart(&mut self) {
        *self = Self::default();
    }

    /// A sample received at `received_s` (the caller's clock, s).
    pub fn take(&mut self, received_s: f64, sample: &Sample) {
        let (t_s, camera) = match sample {
            Sample::Amp(_, a) => (a.t_s, false),
            Sample::Camera(c) => (c.t_s, true),
        };
        let d = received_s - t_s;
        if !d.is_finite() {
            return;
        }
        if camera {
            // A latency outside 0..1 s is a clock that jumped: start over.
            if self
                .amp_least_s
                .is_some_and(|m| !(-0.05..=1.0).contains(&(d - m)))
            {
                self.restart();
                return;
            }
            if self.frames.len() == FRAMES {
                self.frames.pop_front();
            }
            self.frames.push_back(d);
        } else if self.amp_least_s.is_none_or(|m| d < m) {
            self.amp_least_s = Some(d);
        }
    }

    /// The median latency of the newest frames beyond the amplifiers',
    /// ms, once there are amplifier samples and enough frames.
    #[must_use]
    pub fn ms(&self) -> Option<f64> {
        let amp = self.amp_least_s?;
        if self.frames.len() < MIN_FRAMES {
            return None;
        }
        let mut d: Vec<f64> = self.frames.iter().map(|f| (f - amp) * 1e3).collect();
        d.sort_by(f64::total_cmp);
        Some(d[d.len() / 2].max(0.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use laser_bus::hw::{HwAmp, HwCamera};
    use twin::Axis;

    fn amp(t_s: f64) -> Sample {
        Sample::Amp(
            Axis::Yaw,
            HwAmp {
                t_s,
                v_cmd: 0.0,
                v_out: 0.0,
                current_a: 0.0,
                omega_rad_s: 0.0,
            },
        )
    }

    fn frame(t_s: f64) -> Sample {
        Sample::Camera(HwCamera {
            t_s,
            frame: 1,
            x_px: Some(240.0),
            y_px: Some(240.0),
            found: true,
        })
    }

    #[test]
    fn frames_33_ms_behind_the_amplifiers_give_33_ms_whatever_the_clock_offset() {
        let mut l = CameraLatency::new();
        // The hardware's clock is 1000 s ahead of the bridge's; transport
        // takes 0.5 to 2.5 ms, scattered.
        let offset = -1000.0;
        for k in 0..1000 {
            let t = 1000.0 + f64::from(k) * 1e-3;
            let jitter = 0.5e-3 + 2e-3 * f64::from((k * 7919) % 100) / 100.0;
            l.take(t + offset + jitter, &amp(t));
            if k % 33 == 0 {
                assert!(l.ms().is_none() || k >= 8 * 33);
                l.take(t + offset + 0.0333 + jitter, &frame(t));
            }
        }
        let ms = l.ms().expect("latency");
        assert!((ms - 33.3).abs() < 2.5, "{ms}");
        l.restart();
        assert_eq!(l.ms(), None);
    }

    #[test]
    fn a_clock_that_jumps_starts_the_estimate_over() {
        let mut l = CameraLatency::new();
        for k in 0..400 {
            let t = f64::from(k) * 1e-3;
            l.take(t, &amp(t));
            if k % 33 == 0 {
                l.take(t + 0.02, &frame(t));
            }
        }
        assert!((l.ms().expect("latency") - 20.0).abs() < 1e-6);
        // The hardware restarts its clock at 0 an hour later.
        l.take(3600.0, &frame(0.0));
        assert_eq!(l.ms(), None);
    }

    #[test]
    fn without_amplifiers_or_with_bad_stamps_there_is_no_latency() {
        let mut l = CameraLatency::new();
        for k in 0..100 {
            l.take(f64::from(k), &frame(f64::from(k) - 0.03));
            l.take(f64::from(k), &amp(f64::NAN));
        }
        assert_eq!(l.ms(), None);
    }
}
