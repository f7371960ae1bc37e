//! Ring buffers of what the twin published, for the plots.

use std::collections::VecDeque;

use laser_bus::StateMsg;

/// Longest window of history kept, s of sim time.
pub const MAX_WINDOW_S: f64 = 60.0;

/// Most samples kept per series, whatever their times say (a paused twin,
/// a publisher repeating one time): 60 s at 1 kHz.
pub const MAX_POINTS: usize = 60_000;

/// Most real-camera samples kept: 60 s at about 130 fps.
pub const MAX_REAL_POINTS: usize = 8192;

/// One sample of both axes' pixel error.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorSample {
    /// Sim time, s.
    pub t_s: f64,
    /// Pixel error of yaw (x) and pitch (y), cm; `None` without a
    /// measurement.
    pub error_cm: [Option<f64>; 2],
}

/// The recent past: pixel errors over the window, and a trail of the dot.
#[derive(Debug, Clone, Default)]
pub struct History {
    errors: VecDeque<ErrorSample>,
    /// The real gimbal's pixel error (camera frames), on the twin's clock,
    /// with each frame's own capture time (s, the camera's clock).
    real: VecDeque<(f64, ErrorSample)>,
    trail: VecDeque<(f64, [Option<f64>; 2])>,
    window_s: f64,
}

/// How long the dot's trail is, s.
const TRAIL_S: f64 = 0.4;

impl History {
    /// An empty history keeping `window_s` of errors.
    #[must_use]
    pub fn new(window_s: f64) -> Self {
        Self {
            window_s: window_s.clamp(0.5, MAX_WINDOW_S),
            ..Self::default()
        }
    }

    /// The window length, s.
    #[must_use]
    pub fn window_s(&self) -> f64 {
        self.window_s
    }

    /// Adds a state; a time that goes backwards (a replay, a new twin)
    /// starts the history again.
    pub fn push(&mut self, s: &StateMsg) {
        if self.errors.back().is_some_and(|e| s.t_s < e.t_s) {
            self.errors.clear();
            self.trail.clear();
            self.real.clear();
        }
        self.errors.push_back(ErrorSample {
            t_s: s.t_s,
            error_cm: [s.yaw.error_cm, s.pitch.error_cm],
        });
        while self
            .errors
            .front()
            .is_some_and(|e| e.t_s < s.t_s - self.window_s)
        {
            self.errors.pop_front();
        }
        while self.errors.len() > MAX_POINTS {
            self.errors.pop_front();
        }
        self.trail
            .push_back((s.t_s, [s.yaw.dot_cm, s.pitch.dot_cm]));
        while self.trail.front().is_some_and(|p| p.0 < s.t_s - TRAIL_S)
            || self.trail.len() > MAX_POINTS
        {
            self.trail.pop_front();
        }
    }

    /// Adds the real gimbal's error, cm, drawn at the twin's time `t_s`
    /// and kept by the frame's own capture time `camera_t_s` (s): with the
    /// twin paused or gone its time stands still, the camera's does not.
    pub fn push_real(&mut self, t_s: f64, camera_t_s: f64, error_cm: [Option<f64>; 2]) {
        if self
            .real
            .back()
            .is_some_and(|(c, e)| t_s < e.t_s || camera_t_s < *c)
        {
            self.real.clear();
        }
        self.real
            .push_back((camera_t_s, ErrorSample { t_s, error_cm }));
        while self
            .real
            .front()
            .is_some_and(|(c, e)| *c < camera_t_s - self.window_s || e.t_s < t_s - self.window_s)
            || self.real.len() > MAX_REAL_POINTS
        {
            self.real.pop_front();
        }
    }

    /// The real gimbal's errors in the window, oldest first.
    pub fn real(&self) -> impl Iterator<Item = &ErrorSample> {
        self.real.iter().map(|(_, e)| e)
    }

    /// The errors in the window, oldest first.
    pub fn errors(&self) -> impl Iterator<Item = &ErrorSample> {
        self.errors.iter()
    }

    /// RMS of each axis's error over the last `span_s` of sim time, cm
    /// (`None` without samples).
    #[must_use]
    pub fn rms_cm(&self, span_s: f64) -> [Option<f64>; 2] {
        let Some(t1) = self.latest_t_s() else {
            return [None, None];
        };
        std::array::from_fn(|i| {
            let (sum, n) = self
                .errors
                .iter()
                .rev()
                .take_while(|e| e.t_s >= t1 - span_s)
                .filter_map(|e| e.error_cm[i])
                .fold((0.0, 0usize), |(s, n), e| (s + e * e, n + 1));
            (n > 0).then(|| (sum / n as f64).sqrt())
        })
    }

    /// The newest sim time, s.
    #[must_use]
    pub fn latest_t_s(&self) -> Option<f64> {
        self.errors.back().map(|e| e.t_s)
    }

    /// Recent dot positions `(x_cm, y_cm)` where the dot was on the screen,
    /// oldest first.
    pub fn trail(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.trail.iter().filter_map(|(_, p)| Some((p[0]?, p[1]?)))
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        self.errors.clear();
        self.trail.clear();
        self.real.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn real_frames_with_the_twin_paused_stay_within_the_window() {
        let mut h = History::new(5.0);
        // The twin stands at t = 12 s; the camera goes on at 30 fps for
        // an hour.
        for k in 0..108_000u32 {
            h.push_real(12.0, f64::from(k) / 30.0, [Some(0.1), None]);
        }
        let n = h.real().count();
        assert!(n <= 5 * 30 + 1, "{n} frames kept for a 5 s window");
        // A camera that floods frames at one capture time is bounded too.
        for _ in 0..100_000 {
            h.push_real(12.0, 4000.0, [None, None]);
        }
        assert!(h.real().count() <= MAX_REAL_POINTS);
    }

    #[test]
    fn the_jitter_is_the_rms_of_the_last_span_of_errors() {
        let config = crate::fixture::paper();
        let s = crate::fixture::states(&config, 0.01)[0];
        let mut h = History::new(5.0);
        assert_eq!(h.rms_cm(1.0), [None, None]);
        // 3 s of a 0.5 cm square wave on yaw, nothing seen on pitch.
        for k in 0..300 {
            let mut m = s;
            m.t_s = f64::from(k) * 0.01;
            m.yaw.error_cm = Some(if k % 2 == 0 { 0.5 } else { -0.5 });
            m.pitch.error_cm = None;
            h.push(&m);
        }
        let [x, y] = h.rms_cm(1.0);
        assert!((x.expect("yaw") - 0.5).abs() < 1e-12);
        assert_eq!(y, None);
    }

    #[test]
    fn repeated_state_times_do_not_grow_the_history() {
        let config = crate::fixture::paper();
        let s = crate::fixture::states(&config, 0.01)[0];
        let mut h = History::new(5.0);
        for _ in 0..(MAX_POINTS + 1000) {
            h.push(&s);
        }
        assert_eq!(h.errors().count(), MAX_POINTS);
    }
}
