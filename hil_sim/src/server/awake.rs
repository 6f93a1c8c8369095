//! The time the simulator was running to see, for its timeouts on the controller.
//!
//! A host that pauses the whole machine stops the simulator and the controller alike (a
//! virtual machine of this project was frozen for eight minutes mid-collection, and the
//! simulator, once running again, declared the daemon hung). The silence such a pause makes
//! is no evidence against the controller, so the heartbeat and lockstep-command timeouts
//! count [`AwakeClock`] time: the monotonic clock with every gap between two of the
//! simulator's own looks clamped to [`MAX_GAP`]. Realtime deadlines stay on the wall clock:
//! a robot's world does not pause.

use std::time::Duration;

use geeco::clock::mono_ns;

/// The longest gap between two looks counted in full. The serving loop looks every poll
/// interval (a fraction of a millisecond) and between steps (a render and a physics step,
/// milliseconds); a longer gap means this process was not running.
pub const MAX_GAP: Duration = Duration::from_secs(1);

/// Monotonic time with this process's own stalls beyond [`MAX_GAP`] left out.
#[derive(Debug, Clone, Copy)]
pub struct AwakeClock {
    last_ns: u64,
    awake_ns: u64,
}

impl AwakeClock {
    pub fn new() -> Self {
        Self::starting_at(mono_ns())
    }

    fn starting_at(t_ns: u64) -> Self {
        Self {
            last_ns: t_ns,
            awake_ns: 0,
        }
    }

    /// Awake time now, in ns since the clock was made.
    pub fn now(&mut self) -> u64 {
        self.at(mono_ns())
    }

    /// Awake time at monotonic time `t_ns` (not before the last look).
    fn at(&mut self, t_ns: u64) -> u64 {
        let gap = t_ns.saturating_sub(self.last_ns);
        self.last_ns = self.last_ns.max(t_ns);
        if gap > MAX_GAP.as_nanos() as u64 {
            log::warn!(
                "this process did not run for {} ms (the host paused or starved it); \
                 the controller's timeouts do not count that time",
                gap / 1_000_000
            );
        }
        self.awake_ns += gap.min(MAX_GAP.as_nanos() as u64);
        self.awake_ns
    }
}

impl Default for AwakeClock {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn short_gaps_count_in_full() {
        let mut c = AwakeClock::starting_at(5 * MS);
        for i in 1..=3000 {
            assert_eq!(c.at(5 * MS + i * MS), i * MS);
        }
    }

    #[test]
    fn a_pause_counts_only_up_to_the_cap() {
        let mut c = AwakeClock::starting_at(0);
        assert_eq!(c.at(10 * MS), 10 * MS);
        // Eight minutes frozen: one capped gap, then normal time again.
        let resumed = 10 * MS + 490_000 * MS;
        assert_eq!(c.at(resumed), 10 * MS + MAX_GAP.as_nanos() as u64);
        assert_eq!(c.at(resumed + 3 * MS), 13 * MS + MAX_GAP.as_nanos() as u64);
    }

    #[test]
    fn time_never_runs_backwards() {
        let mut c = AwakeClock::starting_at(100 * MS);
        assert_eq!(c.at(50 * MS), 0);
        assert_eq!(c.at(101 * MS), MS);
    }
}
