//! Deadline tracking: fixed-size latency histograms and the per-tick timing record.
//!
//! The loop is released by frame arrival, not by its own timer: the camera (the robot process)
//! is the clock, so a controller timer could only add up to one period of phase delay and drift
//! against it. Each frame therefore carries its own absolute deadline, `capture + deadline_ms`
//! on `CLOCK_MONOTONIC`. Release jitter is the spread of frame arrival intervals around the
//! nominal period.
//!
//! Histograms have 10 us buckets up to 200 ms plus an overflow bucket and an exact maximum;
//! they are allocated once and never allocate when recording.

use serde::{Deserialize, Serialize};

/// Bucket width, ns.
const BUCKET_NS: u64 = 10_000;
/// Buckets below the overflow bucket: 0 .. 200 ms.
const BUCKETS: usize = 20_000;

/// A latency histogram that records without allocating.
pub struct Histogram {
    counts: Box<[u32]>,
    overflow: u64,
    total: u64,
    max_ns: u64,
    sum_ns: u128,
}

/// Percentiles of a histogram, ms (each bucket reports its upper edge; `max` is exact).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Summary {
    pub count: u64,
    pub mean: f64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    pub fn new() -> Self {
        Self {
            counts: vec![0; BUCKETS].into_boxed_slice(),
            overflow: 0,
            total: 0,
            max_ns: 0,
            sum_ns: 0,
        }
    }

    #[inline]
    pub fn record(&mut self, ns: u64) {
        let b = (ns / BUCKET_NS) as usize;
        if b < BUCKETS {
            self.counts[b] = self.counts[b].saturating_add(1);
        } else {
            self.overflow += 1;
        }
        self.total += 1;
        self.max_ns = self.max_ns.max(ns);
        self.sum_ns += ns as u128;
    }

    pub fn count(&self) -> u64 {
        self.total
    }

    pub fn clear(&mut self) {
        self.counts.fill(0);
        self.overflow = 0;
        self.total = 0;
        self.max_ns = 0;
        self.sum_ns = 0;
    }

    /// Value at quantile `q` in [0, 1], ns: the upper edge of the bucket holding it.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        if self.total == 0 {
            return 0;
        }
        let rank = ((q * self.total as f64).ceil() as u64).clamp(1, self.total);
        let mut seen = 0u64;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c as u64;
            if seen >= rank {
                return ((i as u64 + 1) * BUCKET_NS).min(self.max_ns);
            }
        }
        self.max_ns
    }

    pub fn summary(&self) -> Summary {
        let ms = |ns: u64| ns as f64 / 1e6;
        Summary {
            count: self.total,
            mean: if self.total == 0 {
                0.0
            } else {
                self.sum_ns as f64 / self.total as f64 / 1e6
            },
            p50: ms(self.quantile_ns(0.50)),
            p90: ms(self.quantile_ns(0.90)),
            p99: ms(self.quantile_ns(0.99)),
            p999: ms(self.quantile_ns(0.999)),
            max: ms(self.max_ns),
        }
    }

    /// Non-empty buckets as (lower edge ms, count), for plots.
    pub fn buckets_ms(&self) -> Vec<(f64, u64)> {
        let mut v: Vec<(f64, u64)> = self
            .counts
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(i, c)| ((i as u64 * BUCKET_NS) as f64 / 1e6, *c as u64))
            .collect();
        if self.overflow > 0 {
            v.push(((BUCKETS as u64 * BUCKET_NS) as f64 / 1e6, self.overflow));
        }
        v
    }
}

/// Timing of one tick, ns on `CLOCK_MONOTONIC`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TickTiming {
    /// When the robot captured the frame.
    pub capture_ns: u64,
    /// When the controller took the frame off the bus (the tick's release).
    pub receive_ns: u64,
    /// After validation, buffer push and dynamic images.
    pub preprocessed_ns: u64,
    /// After the policy step.
    pub inferred_ns: u64,
    /// After the command was handed to the bus.
    pub published_ns: u64,
}

/// All latency histograms of a run, plus the deadline counters.
#[derive(Default)]
pub struct DeadlineStats {
    /// |arrival interval - period|: how regularly ticks are released. Carries the camera's own
    /// timing spread as well as the controller's.
    pub release_jitter: Histogram,
    /// Frame capture (publish) to the tick's start: how late the controller picked the frame up,
    /// the poll interval plus its scheduling latency. The controller's side of the release, the
    /// figure to hold against cyclictest's on its core.
    pub wake: Histogram,
    pub preprocess: Histogram,
    pub inference: Histogram,
    pub publish: Histogram,
    /// Whole tick on the controller, receive to publish.
    pub compute: Histogram,
    /// Frame capture to command publish: what the robot experiences.
    pub obs_to_cmd: Histogram,
    pub ticks: u64,
    pub deadline_misses: u64,
    pub stale_frames: u64,
    last_receive_ns: Option<u64>,
}

impl DeadlineStats {
    pub fn new() -> Self {
        Self::default()
    }

    /// Records a completed tick; returns whether it missed `deadline_ns` (relative to capture).
    pub fn record(&mut self, t: &TickTiming, period_ns: u64, deadline_ns: u64) -> bool {
        if let Some(prev) = self.last_receive_ns {
            let interval = t.receive_ns.saturating_sub(prev);
            self.release_jitter.record(interval.abs_diff(period_ns));
        }
        self.last_receive_ns = Some(t.receive_ns);
        self.wake.record(t.receive_ns.saturating_sub(t.capture_ns));
        self.preprocess
            .record(t.preprocessed_ns.saturating_sub(t.receive_ns));
        self.inference
            .record(t.inferred_ns.saturating_sub(t.preprocessed_ns));
        self.publish
            .record(t.published_ns.saturating_sub(t.inferred_ns));
        self.compute
            .record(t.published_ns.saturating_sub(t.receive_ns));
        let latency = t.published_ns.saturating_sub(t.capture_ns);
        self.obs_to_cmd.record(latency);
        self.ticks += 1;
        let missed = latency > deadline_ns;
        if missed {
            self.deadline_misses += 1;
        }
        missed
    }

    /// A new episode restarts the arrival-interval measurement (the gap between episodes is not
    /// jitter).
    pub fn episode_boundary(&mut self) {
        self.last_receive_ns = None;
    }
}

/// Where a missed tick's time went: what the daemon's report lists for each miss, so that a
/// miss is explained by the run's own figures. A tick whose wall time far exceeds its CPU time
/// was not running: preempted (involuntary switches), blocked (voluntary switches), or, with
/// neither, its virtual CPU was stalled by the hypervisor (steal time, read from /proc/stat
/// for the CPU the thread is pinned to). On a kernel without `CONFIG_IRQ_TIME_ACCOUNTING`, as
/// here, interrupt time is charged to the interrupted thread, so it reads as CPU time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MissRecord {
    pub seq: u64,
    /// Capture to command publish.
    pub latency_ns: u64,
    /// Capture to the frame's arrival (the camera's side and the controller's wake-up).
    pub wake_ns: u64,
    /// The tick's start (after the frame queue was drained) to command publish, wall time.
    pub tick_ns: u64,
    /// CPU time the control thread got in that interval.
    pub tick_cpu_ns: u64,
    pub voluntary_switches: u64,
    pub involuntary_switches: u64,
    /// Time stolen from the thread's CPU by the hypervisor between the end of the previous
    /// tick and the end of the next one (10 ms steps). The kernel accounts steal at its next
    /// timer tick after the virtual CPU runs again, so a reading at the end of the missed tick
    /// itself can lag the stall it explains. `None` when the thread is not pinned, or the run
    /// ended before the next tick.
    pub steal_ns: Option<u64>,
}

/// One missed tick in the report, ms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MissReport {
    pub seq: u64,
    pub latency_ms: f64,
    pub wake_ms: f64,
    pub tick_ms: f64,
    pub tick_cpu_ms: f64,
    /// `tick_ms - tick_cpu_ms`: time in the tick the thread was not on a CPU.
    pub off_cpu_ms: f64,
    pub voluntary_switches: u64,
    pub involuntary_switches: u64,
    pub steal_ms: Option<f64>,
}

impl From<&MissRecord> for MissReport {
    fn from(m: &MissRecord) -> Self {
        let ms = |ns: u64| ns as f64 / 1e6;
        Self {
            seq: m.seq,
            latency_ms: ms(m.latency_ns),
            wake_ms: ms(m.wake_ns),
            tick_ms: ms(m.tick_ns),
            tick_cpu_ms: ms(m.tick_cpu_ns),
            off_cpu_ms: ms(m.tick_ns.saturating_sub(m.tick_cpu_ns)),
            voluntary_switches: m.voluntary_switches,
            involuntary_switches: m.involuntary_switches,
            steal_ms: m.steal_ns.map(ms),
        }
    }
}

/// The first `N` events of a kind in a run (misses, faulting ticks), kept without allocating;
/// later ones are only counted: a run with that many has a problem the first ones already show.
#[derive(Debug)]
pub struct FixedLog<T, const N: usize> {
    recorded: [T; N],
    len: usize,
    unrecorded: u64,
}

impl<T: Copy + Default, const N: usize> Default for FixedLog<T, N> {
    fn default() -> Self {
        Self {
            recorded: [T::default(); N],
            len: 0,
            unrecorded: 0,
        }
    }
}

/// A [`FixedLog`] in the report.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct LogReport<R> {
    pub recorded: Vec<R>,
    /// Events after the first `N`, counted but not itemised.
    pub unrecorded: u64,
}

impl<T: Copy, const N: usize> FixedLog<T, N> {
    pub fn push(&mut self, m: T) {
        match self.recorded.get_mut(self.len) {
            Some(slot) => {
                *slot = m;
                self.len += 1;
            }
            None => self.unrecorded += 1,
        }
    }

    /// For the report, each entry converted by `form` (allocates: shutdown only).
    pub fn report<R>(&self, form: impl Fn(&T) -> R) -> LogReport<R> {
        LogReport {
            recorded: self.recorded[..self.len].iter().map(form).collect(),
            unrecorded: self.unrecorded,
        }
    }
}

/// The first 64 misses of a run.
pub type MissLog = FixedLog<MissRecord, 64>;

/// A tick during which the control thread faulted a page: which one, and how many faults.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct FaultRecord {
    /// Ticks recorded in the run when it ended (1 = the first). A frame answered without a
    /// tick record (stale, or the arm stopped) carries the number of the tick before it.
    pub tick: u64,
    pub seq: u64,
    pub minor: u64,
    pub major: u64,
}

/// The first 16 faulting ticks of a run.
pub type FaultLog = FixedLog<FaultRecord, 16>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_miss_shows_the_time_its_thread_was_off_the_cpu() {
        let m = MissRecord {
            seq: 40,
            latency_ns: 37_000_000,
            wake_ns: 1_000_000,
            tick_ns: 36_000_000,
            tick_cpu_ns: 8_000_000,
            voluntary_switches: 0,
            involuntary_switches: 0,
            steal_ns: Some(30_000_000),
        };
        let r = MissReport::from(&m);
        assert_eq!((r.seq, r.tick_ms, r.tick_cpu_ms), (40, 36.0, 8.0));
        assert_eq!((r.off_cpu_ms, r.steal_ms), (28.0, Some(30.0)));
        // CPU time over wall time (the clocks are read at slightly different instants) is not
        // negative off-CPU time.
        let r = MissReport::from(&MissRecord {
            tick_cpu_ns: 40_000_000,
            ..m
        });
        assert_eq!(r.off_cpu_ms, 0.0);
    }

    #[test]
    fn the_miss_log_keeps_the_first_misses_and_counts_the_rest() {
        let mut log = MissLog::default();
        for seq in 0..69 {
            log.push(MissRecord {
                seq,
                ..Default::default()
            });
        }
        let r = log.report(|m| MissReport::from(m));
        assert_eq!(r.recorded.len(), 64);
        assert_eq!((r.recorded[0].seq, r.unrecorded), (0, 5));
    }

    #[test]
    fn quantiles_of_a_uniform_distribution() {
        let mut h = Histogram::new();
        for i in 1..=1000u64 {
            h.record(i * 10_000); // 0.01 .. 10 ms
        }
        let s = h.summary();
        assert_eq!(s.count, 1000);
        assert!((s.p50 - 5.0).abs() <= 0.011, "{s:?}");
        assert!((s.p99 - 9.9).abs() <= 0.011, "{s:?}");
        assert!((s.max - 10.0).abs() < 1e-9, "{s:?}");
    }

    #[test]
    fn overflow_is_counted_and_max_is_exact() {
        let mut h = Histogram::new();
        h.record(1_000);
        h.record(500_000_000);
        assert_eq!(h.count(), 2);
        assert_eq!(h.quantile_ns(1.0), 500_000_000);
        assert_eq!(h.summary().max, 500.0);
        assert_eq!(h.buckets_ms().last().copied(), Some((200.0, 1)));
    }

    #[test]
    fn empty_histogram_reports_zeros() {
        assert_eq!(Histogram::new().summary(), Summary::default());
    }

    #[test]
    fn deadline_miss_is_judged_from_capture() {
        let mut d = DeadlineStats::new();
        let t = TickTiming {
            capture_ns: 0,
            receive_ns: 1_000_000,
            preprocessed_ns: 2_000_000,
            inferred_ns: 20_000_000,
            published_ns: 21_000_000,
        };
        assert!(!d.record(&t, 40_000_000, 30_000_000));
        let late = TickTiming {
            published_ns: 31_000_000,
            ..t
        };
        assert!(d.record(&late, 40_000_000, 30_000_000));
        assert_eq!((d.ticks, d.deadline_misses), (2, 1));
        assert_eq!(d.inference.count(), 2);
        assert_eq!(d.wake.quantile_ns(1.0), 1_000_000);
    }
}
