//! The command server's queue: lanes taken in order of precedence, each
//! bounded on its own, so that a flood of one operator's requests never
//! keeps the lock holder's commands, or a pause, out of the twin.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex, PoisonError};
use std::time::Duration;

/// Which lane a request waits in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Lane {
    /// The gain lock's holder: only they can fill it.
    Holder = 0,
    /// Making the twin safer and the lock itself: `cmd/run` `pause`,
    /// `cmd/excite` `{"stop": true}`, `cmd/lock`.
    Safety = 1,
    /// Everything else.
    Other = 2,
}

/// How many requests each lane holds, in [`Lane`] order.
pub(crate) const CAPACITY: [usize; 3] = [32, 32, 256];

/// Requests waiting for the server: the holder's first, then safety,
/// then the rest, each in the order they came.
#[derive(Debug)]
pub(crate) struct Inbox<T> {
    lanes: Mutex<[VecDeque<T>; 3]>,
    ready: Condvar,
    capacity: [usize; 3],
}

impl<T> Default for Inbox<T> {
    fn default() -> Self {
        Self::new(CAPACITY)
    }
}

impl<T> Inbox<T> {
    /// An empty inbox whose lanes hold `capacity` requests each.
    #[must_use]
    pub(crate) fn new(capacity: [usize; 3]) -> Self {
        Self {
            lanes: Mutex::new([VecDeque::new(), VecDeque::new(), VecDeque::new()]),
            ready: Condvar::new(),
            capacity,
        }
    }

    /// Queues `item` in `lane`; gives it back when that lane is full.
    pub(crate) fn push(&self, lane: Lane, item: T) -> Result<(), T> {
        let mut lanes = self.lanes.lock().unwrap_or_else(PoisonError::into_inner);
        let queue = &mut lanes[lane as usize];
        if queue.len() >= self.capacity[lane as usize] {
            return Err(item);
        }
        queue.push_back(item);
        drop(lanes);
        self.ready.notify_one();
        Ok(())
    }

    /// The next request by precedence, waiting at most `timeout` for one.
    pub(crate) fn pop(&self, timeout: Duration) -> Option<T> {
        let lanes = self.lanes.lock().unwrap_or_else(PoisonError::into_inner);
        let (mut lanes, _) = self
            .ready
            .wait_timeout_while(lanes, timeout, |l| l.iter().all(VecDeque::is_empty))
            .unwrap_or_else(PoisonError::into_inner);
        lanes.iter_mut().find_map(VecDeque::pop_front)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_lane_refuses_while_the_others_still_take_and_go_first() {
        let inbox = Inbox::new([1, 2, 3]);
        for n in 0..3 {
            inbox.push(Lane::Other, n).expect("room");
        }
        // The flood's lane is full; the holder's and safety's are not.
        assert_eq!(inbox.push(Lane::Other, 3), Err(3));
        inbox.push(Lane::Safety, 10).expect("room");
        inbox.push(Lane::Holder, 20).expect("room");
        assert_eq!(inbox.push(Lane::Holder, 21), Err(21));
        let order: Vec<i32> = std::iter::from_fn(|| inbox.pop(Duration::ZERO)).collect();
        assert_eq!(order, [20, 10, 0, 1, 2]);
    }

    #[test]
    fn a_waiting_server_wakes_for_a_request() {
        let inbox = std::sync::Arc::new(Inbox::new(CAPACITY));
        let sender = inbox.clone();
        let t = std::thread::spawn(move || sender.push(Lane::Safety, 7));
        // Generous: it returns as soon as the request is there.
        assert_eq!(inbox.pop(Duration::from_secs(20)), Some(7));
        t.join().expect("thread").expect("pushed");
        assert_eq!(inbox.pop(Duration::from_millis(1)), None);
    }
}
