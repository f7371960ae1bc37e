//! Locks simulated time to a clock that the caller reads.

use std::time::Duration;

/// Says how many plant steps are due so that simulated time follows a
/// clock, with no drift: the target is computed from the clock's absolute
/// reading, never by adding up intervals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pacer {
    plant_dt_s: f64,
    /// Clock reading at which `origin_step` was due.
    origin: Duration,
    origin_step: u64,
}

impl Pacer {
    /// A pacer for a plant step of `plant_dt_s`, with `step` due at `now`.
    #[must_use]
    pub fn new(plant_dt_s: f64, now: Duration, step: u64) -> Self {
        Self {
            plant_dt_s,
            origin: now,
            origin_step: step,
        }
    }

    /// Starts again from `step` at `now` (after a pause or a single step).
    pub fn rebase(&mut self, now: Duration, step: u64) {
        self.origin = now;
        self.origin_step = step;
    }

    /// The plant step that simulated time should have reached at `now`.
    #[must_use]
    pub fn target_step(&self, now: Duration) -> u64 {
        let elapsed = now.saturating_sub(self.origin).as_secs_f64();
        // The small allowance keeps a reading that lands exactly on a step
        // from rounding down one step short.
        self.origin_step + (elapsed / self.plant_dt_s + 1e-9).floor() as u64
    }

    /// The clock reading at which `step` is due.
    #[must_use]
    pub fn due_at(&self, step: u64) -> Duration {
        let ahead = step.saturating_sub(self.origin_step) as f64 * self.plant_dt_s;
        // Saturates rather than panics for a step beyond what a Duration
        // holds.
        Duration::try_from_secs_f64(ahead).map_or(Duration::MAX, |d| self.origin.saturating_add(d))
    }

    /// How far simulated time at `step` is behind the clock at `now`, s
    /// (negative when ahead).
    #[must_use]
    pub fn lag_s(&self, now: Duration, step: u64) -> f64 {
        now.as_secs_f64() - self.due_at(step).as_secs_f64()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_beyond_what_a_duration_holds_is_due_at_the_end_of_time() {
        // A one-second plant step a hundred billion billion steps ahead
        // (1e20 s) does not fit a Duration: due never, not a panic.
        let p = Pacer::new(1.0, Duration::ZERO, 0);
        assert_eq!(p.due_at(u64::MAX), Duration::MAX);
        assert_eq!(p.due_at(3), Duration::from_secs(3));
    }

    const DT: f64 = 1e-4;

    #[test]
    fn after_an_hour_of_uneven_ticks_sim_time_matches_the_clock() {
        let mut now = Duration::from_millis(1234);
        let pacer = Pacer::new(DT, now, 0);
        let mut step = 0;
        // Ticks of 0.3 to 1.7 ms, as a sleeping thread wakes.
        let mut k = 0u64;
        let hour = Duration::from_secs(3600);
        while now < Duration::from_millis(1234) + hour {
            now += Duration::from_micros(300 + (k * 7919) % 1400);
            step = pacer.target_step(now);
            k += 1;
        }
        let sim_s = step as f64 * DT;
        let wall_s = (now - Duration::from_millis(1234)).as_secs_f64();
        assert!(
            (wall_s - sim_s).abs() < 1e-3,
            "sim {sim_s} s against clock {wall_s} s"
        );
        // Not only within a millisecond: within one plant step (up to the
        // rounding of step * DT in this check).
        let behind = wall_s - sim_s;
        assert!(behind > -1e-9 && behind < DT + 1e-9, "behind by {behind} s");
    }

    #[test]
    fn a_pause_does_not_count_and_steps_are_due_on_their_instant() {
        let mut pacer = Pacer::new(DT, Duration::ZERO, 0);
        assert_eq!(pacer.target_step(Duration::from_millis(10)), 100);
        // Paused from 10 ms to 510 ms, then rebased at step 100.
        pacer.rebase(Duration::from_millis(510), 100);
        assert_eq!(pacer.target_step(Duration::from_millis(511)), 110);
        assert_eq!(pacer.due_at(150), Duration::from_millis(515));
        assert!((pacer.lag_s(Duration::from_millis(520), 150) - 0.005).abs() < 1e-12);
        // A clock reading before the origin asks for nothing.
        assert_eq!(pacer.target_step(Duration::from_millis(400)), 100);
    }
}
