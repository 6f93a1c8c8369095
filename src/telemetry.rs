//! Telemetry off the real-time thread.
//!
//! The control thread never formats or writes a log line on the tick: it pushes small `Copy`
//! events into a bounded, preallocated queue (`try_send`, never blocks, never allocates), and a
//! logger thread turns them into `log` records. A full queue drops the event and counts it.

use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{bounded, Receiver, Sender, TrySendError};

use crate::config::OverrunPolicy;
use crate::ipc::PublishError;
use crate::msg::Rejection;
use crate::policy::InferError;

/// Something worth telling an operator, produced on the tick.
#[derive(Debug, Clone, Copy)]
pub enum Event {
    TaskStarted {
        episode: u64,
        scenario: u32,
        seed: u64,
        /// The task's sequence numbers began again: a new robot process.
        robot_restarted: bool,
    },
    TaskRejected {
        reason: Rejection,
    },
    FrameRejected {
        seq: u64,
        reason: Rejection,
    },
    /// A frame older than `loop.max_frame_age_ms` when it arrived.
    StaleFrame {
        seq: u64,
        age_ns: u64,
    },
    /// A tick whose command went out after its deadline, with where the time went.
    DeadlineMiss {
        miss: crate::deadline::MissRecord,
        /// The overrun policy applied, if inference itself finished late.
        overrun: Option<OverrunPolicy>,
    },
    InferFailed {
        seq: u64,
        error: InferError,
    },
    /// The control thread faulted a page during a tick: memory the set-up did not touch.
    PageFault {
        fault: crate::deadline::FaultRecord,
    },
    PublishFailed {
        error: PublishError,
    },
    /// No frame for a while during an episode: the robot may have died.
    FramesStopped {
        episode: u64,
        silent_ms: u64,
    },
    /// Periodic progress (every 250 ticks).
    Progress {
        ticks: u64,
        deadline_misses: u64,
        last_latency_ns: u64,
        /// The tick's memory figures so far (see `tick_memory`).
        memory: crate::tick_memory::TickMemory,
    },
}

/// The control thread's end of the queue.
pub struct Telemetry {
    tx: Sender<Event>,
    dropped: u64,
}

impl Telemetry {
    /// Queues an event; never blocks. A full queue drops it and counts the drop.
    #[inline]
    pub fn push(&mut self, e: Event) {
        match self.tx.try_send(e) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => self.dropped += 1,
        }
    }

    /// Events lost to a full queue.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// Starts the logger thread with a queue of `capacity` events. The thread ends when the
/// returned [`Telemetry`] is dropped, after logging what is still queued.
pub fn spawn_logger(capacity: usize) -> (Telemetry, JoinHandle<()>) {
    let (tx, rx) = bounded(capacity);
    let handle = std::thread::Builder::new()
        .name("geeco-telemetry".into())
        .spawn(move || log_events(rx))
        .expect("cannot spawn the telemetry thread");
    (Telemetry { tx, dropped: 0 }, handle)
}

/// A queue without a logger thread: events are kept for the caller to drain (tests, benches).
pub fn queue(capacity: usize) -> (Telemetry, Receiver<Event>) {
    let (tx, rx) = bounded(capacity);
    (Telemetry { tx, dropped: 0 }, rx)
}

/// Lines per kind of warning in one window before the rest are only counted.
const BURST: u32 = 5;
/// Length of a rate-limit window.
const WINDOW: Duration = Duration::from_secs(1);

/// Rate limit for one kind of log line: a flood of bad frames (a robot publishing garbage at
/// 25 Hz or faster) must not turn the log into the bottleneck or bury everything else.
#[derive(Debug, Default)]
struct Limiter {
    window_start: Option<Duration>,
    lines: u32,
    suppressed: u64,
}

impl Limiter {
    /// Whether a line at time `now` may be logged; when a new window opens after lines were
    /// held back, also how many, for one summary line.
    fn allow(&mut self, now: Duration) -> (bool, u64) {
        let mut held = 0;
        if self.window_start.is_none_or(|t| now >= t + WINDOW) {
            self.window_start = Some(now);
            self.lines = 0;
            held = std::mem::take(&mut self.suppressed);
        }
        if self.lines < BURST {
            self.lines += 1;
            (true, held)
        } else {
            self.suppressed += 1;
            (false, held)
        }
    }
}

/// One limiter per kind of warning.
#[derive(Debug, Default)]
struct Limiters {
    task_rejected: Limiter,
    frame_rejected: Limiter,
    stale: Limiter,
    deadline: Limiter,
    infer: Limiter,
    fault: Limiter,
}

/// Logs `line()` unless `limiter` holds it back; first says how many were held back before.
fn limited(
    limiter: &mut Limiter,
    start: Instant,
    level: log::Level,
    what: &str,
    line: impl FnOnce() -> String,
) {
    let (allow, held) = limiter.allow(start.elapsed());
    if held > 0 {
        log::log!(
            level,
            "{held} more '{what}' lines were not logged in the last second"
        );
    }
    if allow {
        log::log!(level, "{}", line());
    }
}

fn log_events(rx: Receiver<Event>) {
    let start = Instant::now();
    let mut lim = Limiters::default();
    use log::Level::{Error, Warn};
    for e in rx {
        match e {
            Event::TaskStarted {
                episode,
                scenario,
                seed,
                robot_restarted,
            } => {
                if robot_restarted {
                    log::info!(
                        "the robot's task sequence began again at 1: a restarted robot process"
                    );
                }
                let name = crate::msg::Scenario::from_u32(scenario).map_or("?", |s| s.name());
                log::info!("task started: episode {episode}, scenario {name}, seed {seed}");
            }
            Event::TaskRejected { reason } => {
                limited(&mut lim.task_rejected, start, Warn, "task rejected", || {
                    format!("task rejected: {reason}")
                })
            }
            Event::FrameRejected { seq, reason } => limited(
                &mut lim.frame_rejected,
                start,
                Warn,
                "frame rejected",
                || format!("frame {seq} rejected: {reason}"),
            ),
            Event::StaleFrame { seq, age_ns } => {
                limited(&mut lim.stale, start, Warn, "stale frame", || {
                    format!(
                        "frame {seq} is stale ({:.1} ms old on arrival), not acted on",
                        age_ns as f64 / 1e6
                    )
                })
            }
            Event::DeadlineMiss { miss, overrun } => {
                limited(&mut lim.deadline, start, Warn, "deadline miss", || {
                    let m = crate::deadline::MissReport::from(&miss);
                    let policy = match overrun {
                        Some(p) => format!("overrun policy {p:?}"),
                        None => "no overrun policy applied".into(),
                    };
                    let steal = m
                        .steal_ms
                        .map_or_else(|| "unknown".into(), |v| format!("{v:.0} ms"));
                    format!(
                        "deadline miss on frame {}: command {:.2} ms after capture (wake {:.2} ms; tick \
                         {:.2} ms, of it {:.2} ms on the CPU and {:.2} ms off it, {} / {} voluntary / \
                         involuntary switches; CPU stolen since the last tick {steal}); {policy}",
                        m.seq,
                        m.latency_ms,
                        m.wake_ms,
                        m.tick_ms,
                        m.tick_cpu_ms,
                        m.off_cpu_ms,
                        m.voluntary_switches,
                        m.involuntary_switches,
                    )
                })
            }
            Event::PageFault { fault: f } => {
                limited(&mut lim.fault, start, Warn, "page fault", || {
                    format!(
                        "page fault on the tick: {} minor / {} major on frame {} (tick {})",
                        f.minor, f.major, f.seq, f.tick
                    )
                })
            }
            Event::InferFailed { seq, error } => {
                limited(&mut lim.infer, start, Error, "inference failed", || {
                    format!("inference failed on frame {seq}: {error}")
                })
            }
            Event::PublishFailed { error } => log::error!("command not published: {error}"),
            Event::FramesStopped { episode, silent_ms } => {
                log::warn!(
                    "episode {episode}: no frame for {silent_ms} ms; is the robot process alive?"
                )
            }
            Event::Progress {
                ticks,
                deadline_misses,
                last_latency_ns,
                memory: m,
            } => log::info!(
                "{ticks} ticks, {deadline_misses} deadline misses, last latency {:.2} ms; tick memory: \
                 {} system allocations, {} / {} page faults (minor / major), pool {} of {} KiB at most",
                last_latency_ns as f64 / 1e6,
                m.system_allocations,
                m.page_faults_minor,
                m.page_faults_major,
                m.pool_high_water_bytes / 1024,
                m.pool_bytes / 1024
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flood_of_warnings_is_cut_to_a_burst_per_second_and_the_rest_counted() {
        let mut l = Limiter::default();
        let ms = Duration::from_millis;
        // 200 bad frames in 800 ms: the first BURST are logged, the rest only counted.
        let logged = (0..200).filter(|i| l.allow(ms(4 * i)).0).count();
        assert_eq!(logged, BURST as usize);
        // The next window logs again and reports how many were held back.
        assert_eq!(l.allow(ms(1000)), (true, 200 - BURST as u64));
        assert_eq!(l.allow(ms(1001)), (true, 0));
    }

    #[test]
    fn a_full_queue_drops_and_counts_instead_of_blocking() {
        let (mut t, rx) = queue(2);
        for _ in 0..5 {
            t.push(Event::FrameRejected {
                seq: 1,
                reason: Rejection::NoTask,
            });
        }
        assert_eq!(t.dropped(), 3);
        assert_eq!(rx.try_iter().count(), 2);
    }
}
