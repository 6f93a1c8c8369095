//! When the loop looks for the next frame.
//!
//! The loop is released by frame arrival (`deadline.rs` says why). Between frames it sleeps
//! `loop.poll_us` between checks of the bus, so a frame waits for up to one poll interval
//! before the tick starts: on a quiet machine that quantisation, not the scheduler, is most of
//! the release jitter (100 us polls against a cyclictest p99.9 of 30 us on the same core).
//! Frames come on the camera's clock, one per period, so the next one is due at the last
//! one's capture time plus the period. From `loop.spin_us` before that instant until
//! `loop.spin_us` after it the loop checks the bus without sleeping; outside that window, or
//! when a frame is late past it (the camera paused, an episode boundary), it sleeps as before,
//! and the next frame it takes sets the next due time. Spinning costs at most twice
//! `spin_us` of the core per period.

use std::time::Duration;

/// The wait before each check of the bus.
#[derive(Debug, Clone)]
pub struct ReleaseClock {
    poll: Duration,
    period_ns: u64,
    spin_ns: u64,
    /// Capture time of the next frame if it keeps the camera's period.
    next_due_ns: Option<u64>,
}

impl ReleaseClock {
    /// `spin_us` 0 never spins: every check waits `poll_us`.
    pub fn new(poll_us: u64, period_ns: u64, spin_us: u64) -> Self {
        Self {
            poll: Duration::from_micros(poll_us),
            period_ns,
            spin_ns: spin_us * 1000,
            next_due_ns: None,
        }
    }

    /// How long to sleep before the next check, at `now_ns` (CLOCK_MONOTONIC): zero inside the
    /// window around the due time, else the poll interval, cut short where the window opens.
    pub fn wait(&self, now_ns: u64) -> Duration {
        let Some(due) = self.next_due_ns.filter(|_| self.spin_ns > 0) else {
            return self.poll;
        };
        let opens = due.saturating_sub(self.spin_ns);
        if now_ns >= due + self.spin_ns {
            self.poll
        } else if now_ns >= opens {
            Duration::ZERO
        } else {
            self.poll.min(Duration::from_nanos(opens - now_ns))
        }
    }

    /// The loop took a frame captured at `capture_ns`: the next is due one period later.
    pub fn frame_taken(&mut self, capture_ns: u64) {
        self.next_due_ns = Some(capture_ns + self.period_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn polls_until_a_frame_sets_the_due_time() {
        let r = ReleaseClock::new(100, 40 * MS, 200);
        assert_eq!(r.wait(0), Duration::from_micros(100));
    }

    #[test]
    fn spins_only_in_the_window_around_the_due_frame() {
        let mut r = ReleaseClock::new(100, 40 * MS, 200);
        r.frame_taken(1000 * MS);
        let due = 1040 * MS;
        // Far before the window: a full poll.
        assert_eq!(r.wait(1010 * MS), Duration::from_micros(100));
        // Just before it: the sleep ends where the window opens.
        assert_eq!(r.wait(due - 250_000), Duration::from_micros(50));
        // Inside it, on both sides of the due time: no sleep.
        assert_eq!(r.wait(due - 200_000), Duration::ZERO);
        assert_eq!(r.wait(due + 199_999), Duration::ZERO);
        // The frame is late past the window: back to polling until a frame comes.
        assert_eq!(r.wait(due + 200_000), Duration::from_micros(100));
        assert_eq!(r.wait(due + 30 * MS), Duration::from_micros(100));
        // The next frame re-anchors the window.
        r.frame_taken(due + 30 * MS);
        assert_eq!(r.wait(due + 70 * MS), Duration::ZERO);
    }

    #[test]
    fn spin_zero_always_polls() {
        let mut r = ReleaseClock::new(100, 40 * MS, 0);
        r.frame_taken(0);
        assert_eq!(r.wait(40 * MS), Duration::from_micros(100));
    }
}
