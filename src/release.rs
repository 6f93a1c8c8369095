//! When the loop looks for the next frame.
//!
//! The loop is released by frame arrival (`deadline.rs` says why). Between frames it sleeps
//! `loop.poll_us` between checks of the bus, so a frame waits for up to one poll interval
//! before the tick starts: on a quiet machine that quantisation, not the scheduler, is most of
//! the release latency (100 us polls against a cyclictest p99.9 of 30 us on the same core).
//!
//! Frames come on the camera's clock, one per period, so the loop keeps that clock's grid: the
//! next frame is due one period after the last one that came on time. From `loop.spin_us`
//! before that instant until `loop.spin_late_us` after it the loop checks the bus without
//! sleeping; outside that window it sleeps as before. A camera is never early, only late (its
//! own wake-up, a busy core), so the window reaches further after the due time than before it.
//!
//! A frame late past the lead window does not move the grid: the next frame is due where the
//! grid puts it, so the on-time frame after a late one is not taken for early. A second late
//! frame in a row, or one more than half a period late (a paused camera, an episode boundary),
//! re-anchors the grid on its capture time. Spinning costs `spin_us` of the core per on-time
//! period, and up to `spin_us + spin_late_us` when a frame is late.

use std::time::Duration;

/// The wait before each check of the bus.
#[derive(Debug, Clone)]
pub struct ReleaseClock {
    poll: Duration,
    period_ns: u64,
    lead_ns: u64,
    late_ns: u64,
    /// Capture time of the next frame on the camera's grid.
    next_due_ns: Option<u64>,
    /// The last frame came later than the lead window allows.
    last_was_late: bool,
}

impl ReleaseClock {
    /// `spin_us` and `spin_late_us` both 0 never spin: every check waits `poll_us`.
    pub fn new(poll_us: u64, period_ns: u64, spin_us: u64, spin_late_us: u64) -> Self {
        Self {
            poll: Duration::from_micros(poll_us),
            period_ns,
            lead_ns: spin_us * 1000,
            late_ns: spin_late_us * 1000,
            next_due_ns: None,
            last_was_late: false,
        }
    }

    /// How long to sleep before the next check, at `now_ns` (CLOCK_MONOTONIC): zero inside the
    /// window around the due time, else the poll interval, cut short where the window opens.
    pub fn wait(&self, now_ns: u64) -> Duration {
        let Some(due) = self.next_due_ns.filter(|_| self.lead_ns + self.late_ns > 0) else {
            return self.poll;
        };
        let opens = due.saturating_sub(self.lead_ns);
        if now_ns > due + self.late_ns {
            self.poll
        } else if now_ns >= opens {
            Duration::ZERO
        } else {
            self.poll.min(Duration::from_nanos(opens - now_ns))
        }
    }

    /// The loop took a frame captured at `capture_ns`: sets when the next one is due.
    pub fn frame_taken(&mut self, capture_ns: u64) {
        let late_by = self.next_due_ns.map(|due| capture_ns.saturating_sub(due));
        self.next_due_ns = Some(match (self.next_due_ns, late_by) {
            (Some(due), Some(late))
                if late > self.lead_ns && late < self.period_ns / 2 && !self.last_was_late =>
            {
                self.last_was_late = true;
                due + self.period_ns
            }
            _ => {
                self.last_was_late = false;
                capture_ns + self.period_ns
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const US: u64 = 1_000;

    #[test]
    fn polls_until_a_frame_sets_the_due_time() {
        let r = ReleaseClock::new(100, 40 * MS, 200, 2000);
        assert_eq!(r.wait(0), Duration::from_micros(100));
    }

    #[test]
    fn spins_only_in_the_window_around_the_due_frame() {
        let mut r = ReleaseClock::new(100, 40 * MS, 200, 2000);
        r.frame_taken(1000 * MS);
        let due = 1040 * MS;
        // Far before the window: a full poll.
        assert_eq!(r.wait(1010 * MS), Duration::from_micros(100));
        // Just before it: the sleep ends where the window opens.
        assert_eq!(r.wait(due - 250 * US), Duration::from_micros(50));
        // Inside it, from the lead before the due time to the late side after it: no sleep.
        assert_eq!(r.wait(due - 200 * US), Duration::ZERO);
        assert_eq!(r.wait(due + 2000 * US), Duration::ZERO);
        // The frame is late past the window: back to polling until a frame comes.
        assert_eq!(r.wait(due + 2001 * US), Duration::from_micros(100));
        assert_eq!(r.wait(due + 30 * MS), Duration::from_micros(100));
    }

    #[test]
    fn a_late_frame_keeps_the_grid_for_the_frame_after_it() {
        let mut r = ReleaseClock::new(100, 40 * MS, 200, 2000);
        r.frame_taken(1000 * MS);
        // 1.5 ms late: the next frame is still due on the grid, 1080 ms, not at 1081.5 ms.
        r.frame_taken(1041 * MS + 500 * US);
        assert_eq!(r.wait(1080 * MS - 200 * US), Duration::ZERO);
        assert_eq!(r.wait(1080 * MS - 300 * US), Duration::from_micros(100));
        // It comes on time: the grid follows it.
        r.frame_taken(1080 * MS);
        assert_eq!(r.wait(1120 * MS - 200 * US), Duration::ZERO);
    }

    #[test]
    fn an_on_time_frame_between_two_late_ones_lets_each_keep_the_grid() {
        let mut r = ReleaseClock::new(100, 40 * MS, 200, 2000);
        r.frame_taken(1000 * MS);
        r.frame_taken(1041 * MS); // late: the grid stays at 1080 ms
        r.frame_taken(1080 * MS); // on time
        r.frame_taken(1121 * MS); // late again, not twice in a row: the grid stays at 1160 ms
        assert_eq!(r.wait(1160 * MS - 200 * US), Duration::ZERO);
        assert_eq!(r.wait(1160 * MS - 300 * US), Duration::from_micros(100));
    }

    #[test]
    fn late_inside_the_lead_window_follows_the_camera() {
        let mut r = ReleaseClock::new(100, 40 * MS, 200, 2000);
        r.frame_taken(1000 * MS);
        r.frame_taken(1040 * MS + 150 * US);
        // The camera may drift: a frame a little late moves the grid with it.
        assert_eq!(r.wait(1080 * MS - 50 * US), Duration::ZERO);
        assert_eq!(r.wait(1080 * MS + 150 * US + 2000 * US), Duration::ZERO);
    }

    #[test]
    fn two_late_frames_in_a_row_or_a_pause_re_anchor_the_grid() {
        let mut r = ReleaseClock::new(100, 40 * MS, 200, 2000);
        r.frame_taken(1000 * MS);
        // The camera's phase moved 3 ms later for good.
        r.frame_taken(1043 * MS);
        r.frame_taken(1083 * MS);
        assert_eq!(r.wait(1123 * MS - 200 * US), Duration::ZERO);
        assert_eq!(r.wait(1123 * MS - 300 * US), Duration::from_micros(100));
        // A pause of a second (an episode boundary): the next frame anchors the grid at once.
        r.frame_taken(2500 * MS);
        assert_eq!(r.wait(2540 * MS - 200 * US), Duration::ZERO);
    }

    #[test]
    fn no_spin_always_polls() {
        let mut r = ReleaseClock::new(100, 40 * MS, 0, 0);
        r.frame_taken(0);
        assert_eq!(r.wait(40 * MS), Duration::from_micros(100));
    }
}
