//! The control daemon: the bus, the frame-driven 25 Hz loop, overrun handling, heartbeat and
//! the latency report.
//!
//! Setup happens in [`Daemon::new`] (load the model, build the plan and buffers, open ports,
//! lock memory, raise priority); [`Daemon::run`] is the loop. The loop is released by frame
//! arrival (see `deadline.rs` for why): it checks the bus every `loop.poll_us`, and without
//! sleeping in a window around the next frame's due time (`release.rs`), takes every queued
//! frame into the window, and acts on the newest one. Each frame's deadline is its
//! capture time plus `loop.deadline_ms`.

use std::path::PathBuf;

use serde::Serialize;

use crate::clock::mono_ns;
use crate::config::{Config, OverrunPolicy};
use crate::controller::{encode, stop_output, Controller, FrameInfo, TaskStart, STOP_FLAGS};
use crate::deadline::{
    DeadlineStats, FaultLog, FaultRecord, LogReport, MissLog, MissRecord, MissReport, Summary,
    TickTiming,
};
use crate::ipc::{Bus, ControllerPorts, IpcError, ServiceNames};
use crate::msg::{cmd_flags, controller_state, episode_state, Rejection};
use crate::policy::{ModelError, ModelMeta, Policy, PolicyOutput};
use crate::release::ReleaseClock;
use crate::rt::{self, Granted, StealClock, ThreadUsage};
use crate::telemetry::{spawn_logger, Event, Telemetry};
use crate::tick_memory::{self, PoolError, TickMemory};

/// Inference steps run on the tick thread at setup, so the pool is sized and the plan's
/// buffers exist before the first frame.
const WARMUP_STEPS: usize = 3;
/// Stack the tick may use, written once at start so it is resident (and locked).
const TICK_STACK_BYTES: usize = 512 * 1024;

#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("cannot write the latency report {path}: {reason}")]
    Report { path: String, reason: String },
    #[error(transparent)]
    Pool(#[from] PoolError),
    #[error("the warm-up step on the tick thread failed: {0}")]
    WarmUp(crate::policy::InferError),
}

/// Counters of everything that did not become a normal command.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Counters {
    /// Frames rejected, by reason (`msg::Rejection::name`).
    pub rejected_frames: std::collections::BTreeMap<&'static str, u64>,
    pub rejected_tasks: u64,
    /// Valid frames that a newer frame replaced before the loop got to them.
    pub superseded_frames: u64,
    /// Frames the robot sent that never arrived (sequence gaps).
    pub lost_frames: u64,
    pub infer_errors: u64,
    pub publish_errors: u64,
    /// Failed receives on the frame, task and episode-status ports (a broken connection).
    pub receive_errors: u64,
    pub held_commands: u64,
    /// Late ticks under `hold` answered with zero motion: past `loop.max_consecutive_holds`,
    /// or with no command of the last two periods to repeat.
    pub hold_stops: u64,
    pub skipped_commands: u64,
    pub safe_stops: u64,
    pub telemetry_dropped: u64,
    pub episodes: u64,
}

/// The JSON latency report written on shutdown (`telemetry.report`).
#[derive(Debug, Clone, Serialize)]
pub struct LatencyReport {
    pub model: ModelMeta,
    pub config: Config,
    /// The deadband the controller ran with: the config's `model.deadband`, else the model's.
    pub deadband: f32,
    pub granted: Granted,
    pub ticks: u64,
    pub deadline_misses: u64,
    pub stale_frames: u64,
    pub counters: Counters,
    /// Frame capture to command publish, ms.
    pub latency_ms: Summary,
    pub compute_ms: Summary,
    pub preprocess_ms: Summary,
    pub inference_ms: Summary,
    pub publish_ms: Summary,
    pub release_jitter_ms: Summary,
    /// Frame capture to the tick's start (poll interval + scheduling latency), ms.
    pub wake_ms: Summary,
    /// Non-empty 10 us buckets of `latency_ms`: (lower edge ms, count).
    pub latency_histogram: Vec<(f64, u64)>,
    /// System-allocator calls and page faults on the tick thread after warm-up, and the pool.
    pub tick_memory: TickMemory,
    /// Each missed tick with its wall and CPU time (`deadline::MissRecord`).
    pub misses: LogReport<MissReport>,
    /// Each tick that faulted a page (the first 16), to find what touched new memory.
    pub faulting_ticks: LogReport<FaultRecord>,
    /// Page faults on the control thread while connecting to a new robot at a task start,
    /// outside ticks (one per new robot process: mapping its shared memory).
    pub connect_page_faults: u64,
}

/// Fixed-size rejection counters for the tick; turned into a map only for the report.
struct RejectionCounts([u64; Rejection::COUNT]);

impl RejectionCounts {
    fn add(&mut self, r: Rejection) {
        self.0[r.index()] += 1;
    }

    fn total(&self) -> u64 {
        self.0.iter().sum()
    }

    fn to_map(&self) -> std::collections::BTreeMap<&'static str, u64> {
        Rejection::NAMES
            .iter()
            .zip(self.0)
            .filter(|(_, n)| *n > 0)
            .map(|(k, n)| (*k, n))
            .collect()
    }
}

/// The control thread's figures when a tick began, to explain a miss at its end.
struct TickStart {
    seq: u64,
    wall_ns: u64,
    thread: ThreadUsage,
}

pub struct Daemon {
    cfg: Config,
    bus: Bus,
    ports: ControllerPorts,
    ctl: Controller,
    stats: DeadlineStats,
    telemetry: Telemetry,
    logger: Option<std::thread::JoinHandle<()>>,
    granted: Granted,
    rejected: RejectionCounts,
    counters: Counters,
    state: u32,
    last_frame: Option<FrameInfo>,
    /// When to check the bus for the next frame.
    release: ReleaseClock,
    /// The last command published in this task: what `hold` repeats and `safe-stop` keeps the
    /// gripper of.
    last_sent: Option<PolicyOutput>,
    /// When `last_sent` was published (`mono_ns`).
    last_sent_ns: u64,
    /// Late ticks in a row under `hold` (reset by an on-time tick and a new task).
    late_in_a_row: u32,
    last_heartbeat_ns: u64,
    warned_silence: bool,
    /// Page faults (minor, major) during ticks.
    tick_faults: (u64, u64),
    /// The run's missed ticks, itemised.
    misses: MissLog,
    faulting_ticks: FaultLog,
    /// Steal time of the control thread's CPU, when it is pinned to one, and its reading at
    /// the end of the last tick.
    steal: Option<StealClock>,
    steal_at_last_tick_ns: Option<u64>,
    /// A miss waiting for the next tick's steal reading, and the reading from before it.
    miss_awaiting_steal: Option<(MissRecord, Option<OverrunPolicy>, Option<u64>)>,
    /// Page faults on the control thread while it connected to a new robot at a task start
    /// (outside ticks): mapping a new peer's shared memory.
    connect_faults: u64,
    /// `tick_memory::system_allocations()` when the loop started.
    system_allocations_at_start: u64,
}

impl Daemon {
    /// Setup: everything that allocates or may fail happens here, before the first tick.
    pub fn new(cfg: Config, node_name: &str) -> Result<Self, DaemonError> {
        let policy = Policy::load_with(&cfg.model.path, &cfg.model.engine)?;
        let meta = policy.meta().clone();
        log::info!(
            "model {}: {} at {} px ({} view), K = {}, hidden {}, trained {} steps on {}",
            meta.path,
            meta.variant,
            meta.res,
            meta.view,
            meta.k,
            meta.hidden,
            meta.train_steps,
            meta.dataset
        );
        let deadband = cfg.model.deadband.unwrap_or(meta.deadband);
        let mut ctl = Controller::new(policy);
        ctl.set_deadband(deadband);
        if deadband > 0.0 {
            let whose = match cfg.model.deadband {
                Some(_) => "from the config or --deadband",
                None => "the model's own",
            };
            log::info!(
                "deadband ({whose}): moves below {deadband} units on every axis are sent as no move"
            );
        }
        ctl.set_min_frame_interval_ns((cfg.control.min_frame_interval_ms * 1e6) as u64);
        let bus = Bus::new(node_name)?;
        let ports = bus.controller_ports(&ServiceNames::new(&cfg.ipc.prefix))?;
        let (telemetry, logger) = spawn_logger(cfg.telemetry.queue);
        let granted = rt::apply(&cfg.rt);
        // The tick's pool, after mlockall so its pages are locked too; then warm-up steps on
        // this (the tick's) thread size it against the real plan.
        tick_memory::reserve_pool(cfg.rt.tick_pool_mb << 20)?;
        tick_memory::enter_tick();
        let warm = (0..WARMUP_STEPS).try_for_each(|_| ctl.infer().map(|_| ()));
        tick_memory::leave_tick();
        warm.map_err(DaemonError::WarmUp)?;
        ctl.policy_mut().reset();
        tick_memory::check_pool_size()?;
        log::info!(
            "tick memory: pool {} MiB, {} KiB used by the warm-up ticks",
            cfg.rt.tick_pool_mb,
            tick_memory::snapshot((0, 0), 0).pool_high_water_bytes / 1024
        );
        Ok(Self {
            bus,
            ports,
            ctl,
            stats: DeadlineStats::new(),
            telemetry,
            logger: Some(logger),
            granted,
            rejected: RejectionCounts([0; Rejection::COUNT]),
            counters: Counters::default(),
            state: controller_state::IDLE,
            last_frame: None,
            last_sent: None,
            last_sent_ns: 0,
            late_in_a_row: 0,
            last_heartbeat_ns: 0,
            warned_silence: false,
            tick_faults: (0, 0),
            misses: MissLog::default(),
            faulting_ticks: FaultLog::default(),
            steal: usize::try_from(granted.cpu).ok().and_then(StealClock::open),
            steal_at_last_tick_ns: None,
            miss_awaiting_steal: None,
            release: ReleaseClock::new(
                cfg.control.poll_us,
                cfg.period_ns(),
                cfg.control.spin_us,
                cfg.control.spin_late_us,
            ),
            connect_faults: 0,
            system_allocations_at_start: 0,
            cfg,
        })
    }

    /// Runs until SIGINT / SIGTERM, then stops the arm and writes the report.
    pub fn run(mut self) -> Result<LatencyReport, DaemonError> {
        tick_memory::touch_stack(TICK_STACK_BYTES);
        self.system_allocations_at_start = tick_memory::system_allocations();
        tick_memory::enter_tick();
        self.heartbeat();
        while self.bus.wait(self.release.wait(mono_ns())) {
            self.poll_once();
        }
        tick_memory::leave_tick();
        self.shutdown()
    }

    /// One pass of the loop: tasks, episode status, frames, heartbeat.
    fn poll_once(&mut self) {
        while let Some(task) = self.ports.tasks.receive() {
            match self.ctl.start_task(&task) {
                Ok(start) => {
                    self.telemetry.push(Event::TaskStarted {
                        episode: task.episode,
                        scenario: task.scenario,
                        seed: task.seed,
                        robot_restarted: start == TaskStart::RobotRestarted,
                    });
                    self.stats.episode_boundary();
                    self.counters.episodes += 1;
                    self.state = controller_state::RUNNING;
                    self.last_frame = None;
                    self.last_sent = None;
                    self.late_in_a_row = 0;
                    self.warned_silence = false;
                    // The robot's command subscriber, connected before the first tick (the
                    // first connection maps its shared memory: a page fault, counted here).
                    let before = rt::thread_usage();
                    if let Err(error) = self.ports.commands.connect_new_subscribers() {
                        self.counters.publish_errors += 1;
                        self.telemetry.push(Event::PublishFailed { error });
                    }
                    let after = rt::thread_usage();
                    let (minor, major) = after.faults_since(&before);
                    self.connect_faults += minor + major;
                    self.heartbeat();
                }
                Err(reason) => {
                    self.counters.rejected_tasks += 1;
                    self.telemetry.push(Event::TaskRejected { reason });
                }
            }
        }
        while let Some(status) = self.ports.episode_status.receive() {
            let ends =
                status.state == episode_state::FINISHED || status.state == episode_state::ABORTED;
            if ends && Some(status.episode) == self.ctl.episode() {
                self.ctl.end_task();
                self.state = controller_state::IDLE;
                self.heartbeat();
            }
        }

        // Take every queued frame into the window; act on the newest valid one.
        let mut newest: Option<FrameInfo> = None;
        while let Some(obs) = self.ports.observations.receive() {
            let now = mono_ns();
            match self.ctl.accept(&obs, now) {
                Ok(info) => {
                    if newest.replace(info).is_some() {
                        self.counters.superseded_frames += 1;
                    }
                }
                Err(reason) => {
                    self.rejected.add(reason);
                    self.telemetry.push(Event::FrameRejected {
                        seq: obs.header.seq,
                        reason,
                    });
                }
            }
        }
        match newest {
            Some(frame) => {
                self.release.frame_taken(frame.capture_ns);
                let start = TickStart {
                    seq: frame.seq,
                    wall_ns: mono_ns(),
                    thread: rt::thread_usage(),
                };
                self.tick(frame, &start);
                let after = rt::thread_usage();
                let (minor, major) = after.faults_since(&start.thread);
                if minor + major > 0 {
                    self.tick_faults.0 += minor;
                    self.tick_faults.1 += major;
                    let fault = FaultRecord {
                        tick: self.stats.ticks,
                        seq: frame.seq,
                        minor,
                        major,
                    };
                    self.faulting_ticks.push(fault);
                    self.telemetry.push(Event::PageFault { fault });
                }
            }
            None => self.watch_silence(),
        }
        let now = mono_ns();
        if now.saturating_sub(self.last_heartbeat_ns) as f64 >= self.cfg.control.heartbeat_ms * 1e6
        {
            self.heartbeat();
        }
    }

    /// Acts on one accepted frame: stale check, inference, overrun policy, publish.
    fn tick(&mut self, frame: FrameInfo, start: &TickStart) {
        self.last_frame = Some(frame);
        self.warned_silence = false;
        let age = frame.receive_ns.saturating_sub(frame.capture_ns);
        if age > self.cfg.max_frame_age_ns() {
            self.stats.stale_frames += 1;
            self.telemetry.push(Event::StaleFrame {
                seq: frame.seq,
                age_ns: age,
            });
            return;
        }
        if self.state == controller_state::STOPPED {
            self.publish(&frame, &stop_output(self.last_sent), STOP_FLAGS, 0);
            return;
        }
        let mut timing = TickTiming {
            capture_ns: frame.capture_ns,
            receive_ns: frame.receive_ns,
            ..Default::default()
        };
        let previous = self.last_sent;
        self.ctl.preprocess();
        timing.preprocessed_ns = mono_ns();
        let result = self.ctl.infer();
        timing.inferred_ns = mono_ns();
        let deadline = frame.capture_ns + self.cfg.deadline_ns();
        let compute = timing.inferred_ns - frame.receive_ns;
        // The overrun policy applied, if inference itself finished past the deadline.
        let mut overrun = None;

        let (out, flags) = match result {
            Err(error) => {
                self.counters.infer_errors += 1;
                self.telemetry.push(Event::InferFailed {
                    seq: frame.seq,
                    error,
                });
                // A failed step is an overrun of the worst kind: stop the arm for this frame.
                (stop_output(previous), STOP_FLAGS)
            }
            Ok(out) if timing.inferred_ns <= deadline => {
                self.late_in_a_row = 0;
                (out, 0)
            }
            Ok(_) => {
                overrun = Some(self.cfg.control.overrun);
                match self.cfg.control.overrun {
                    OverrunPolicy::Skip => {
                        self.counters.skipped_commands += 1;
                        timing.published_ns = mono_ns();
                        self.finish_tick(&timing, start, overrun);
                        return;
                    }
                    OverrunPolicy::Hold => {
                        self.late_in_a_row = self.late_in_a_row.saturating_add(1);
                        let held = held_output(
                            previous,
                            timing.inferred_ns.saturating_sub(self.last_sent_ns),
                            self.late_in_a_row,
                            HoldLimits {
                                max_holds: self.cfg.control.max_consecutive_holds,
                                max_age_ns: 2 * self.cfg.period_ns(),
                            },
                        );
                        if held.1 & cmd_flags::HOLD != 0 {
                            self.counters.held_commands += 1;
                        } else {
                            self.counters.hold_stops += 1;
                        }
                        held
                    }
                    OverrunPolicy::SafeStop => {
                        self.counters.safe_stops += 1;
                        self.state = controller_state::STOPPED;
                        self.heartbeat();
                        (stop_output(previous), STOP_FLAGS | cmd_flags::LATE)
                    }
                }
            }
        };
        self.publish(&frame, &out, flags, compute);
        timing.published_ns = mono_ns();
        self.finish_tick(&timing, start, overrun);
    }

    /// Records the tick's timing; a miss is itemised with where its time went.
    fn finish_tick(
        &mut self,
        timing: &TickTiming,
        start: &TickStart,
        overrun: Option<OverrunPolicy>,
    ) {
        let missed = self
            .stats
            .record(timing, self.cfg.period_ns(), self.cfg.deadline_ns());
        // Steal is read after the publish, off the path from capture to command. A miss is
        // completed and logged one tick later, when the stall it may explain has been
        // accounted (`MissRecord::steal_ns`).
        let steal_now = self.steal.as_ref().and_then(StealClock::read_ns);
        if let Some((miss, overrun, from)) = self.miss_awaiting_steal.take() {
            let steal = from.zip(steal_now).map(|(a, b)| b.saturating_sub(a));
            self.complete_miss(miss, overrun, steal);
        }
        let steal_before = self.steal_at_last_tick_ns;
        self.steal_at_last_tick_ns = steal_now;
        if missed {
            let now = rt::thread_usage();
            let then = &start.thread;
            let miss = MissRecord {
                seq: start.seq,
                latency_ns: timing.published_ns.saturating_sub(timing.capture_ns),
                wake_ns: timing.receive_ns.saturating_sub(timing.capture_ns),
                tick_ns: timing.published_ns.saturating_sub(start.wall_ns),
                tick_cpu_ns: now.cpu_ns.saturating_sub(then.cpu_ns),
                voluntary_switches: now.voluntary_switches - then.voluntary_switches,
                involuntary_switches: now.involuntary_switches - then.involuntary_switches,
                steal_ns: None,
            };
            match self.steal {
                Some(_) => self.miss_awaiting_steal = Some((miss, overrun, steal_before)),
                None => self.complete_miss(miss, overrun, None),
            }
        }
        if self.stats.ticks.is_multiple_of(250) {
            self.telemetry.push(Event::Progress {
                ticks: self.stats.ticks,
                deadline_misses: self.stats.deadline_misses,
                last_latency_ns: timing.published_ns - timing.capture_ns,
                memory: self.tick_memory(),
            });
        }
    }

    fn complete_miss(
        &mut self,
        mut miss: MissRecord,
        overrun: Option<OverrunPolicy>,
        steal_ns: Option<u64>,
    ) {
        miss.steal_ns = steal_ns;
        self.misses.push(miss);
        self.telemetry.push(Event::DeadlineMiss { miss, overrun });
    }

    fn publish(&mut self, frame: &FrameInfo, out: &PolicyOutput, flags: u32, compute_ns: u64) {
        match self
            .ports
            .commands
            .publish_with(|c| encode(c, frame, out, flags, compute_ns))
        {
            Ok(_) => {
                self.last_sent = Some(*out);
                self.last_sent_ns = mono_ns();
            }
            Err(error) => {
                self.counters.publish_errors += 1;
                self.telemetry.push(Event::PublishFailed { error });
            }
        }
    }

    /// Warns once per silence when an episode runs but frames stopped coming.
    fn watch_silence(&mut self) {
        let (Some(episode), Some(last)) = (self.ctl.episode(), self.last_frame) else {
            return;
        };
        let silent_ms = mono_ns().saturating_sub(last.receive_ns) / 1_000_000;
        if !self.warned_silence && silent_ms >= 1000 {
            self.warned_silence = true;
            self.telemetry
                .push(Event::FramesStopped { episode, silent_ms });
        }
    }

    fn heartbeat(&mut self) {
        let now = mono_ns();
        self.last_heartbeat_ns = now;
        let (state, episode, granted) = (self.state, self.ctl.episode().unwrap_or(0), self.granted);
        let (ticks, misses, stale) = (
            self.stats.ticks,
            self.stats.deadline_misses,
            self.stats.stale_frames,
        );
        let (rejected, res, view) = (self.rejected.total(), self.ctl.res(), self.ctl.view());
        let sent = self.ports.status.publish_with(|s| {
            s.episode = episode;
            s.ticks = ticks;
            s.deadline_misses = misses;
            s.rejected_frames = rejected;
            s.stale_frames = stale;
            s.state = state;
            s.granted = granted.bits();
            s.priority = granted.priority;
            s.cpu = granted.cpu;
            s.res = res;
            s.view = view as u16;
        });
        if let Err(error) = sent {
            self.counters.publish_errors += 1;
            self.telemetry.push(Event::PublishFailed { error });
        }
    }

    /// Stops the arm (zero motion, gripper kept), says so, and writes the report.
    fn shutdown(mut self) -> Result<LatencyReport, DaemonError> {
        rt::drop_priority();
        if let Some((miss, overrun, _)) = self.miss_awaiting_steal.take() {
            self.complete_miss(miss, overrun, None);
        }
        if let (Some(frame), Some(_)) = (self.last_frame, self.ctl.episode()) {
            let stop = stop_output(self.last_sent);
            self.publish(&frame, &stop, STOP_FLAGS, 0);
        }
        self.state = controller_state::SHUTDOWN;
        self.heartbeat();
        let report = self.report();
        // Dropping the sender ends the logger thread once it has drained the queue.
        let Daemon {
            telemetry, logger, ..
        } = self;
        drop(telemetry);
        if let Some(h) = logger {
            let _ = h.join();
        }
        write_report(&report)?;
        Ok(report)
    }

    fn tick_memory(&self) -> TickMemory {
        tick_memory::snapshot(self.tick_faults, self.system_allocations_at_start)
    }

    fn report(&mut self) -> LatencyReport {
        self.counters.rejected_frames = self.rejected.to_map();
        self.counters.lost_frames = self.ctl.frame_gaps();
        self.counters.telemetry_dropped = self.telemetry.dropped();
        let ports = &self.ports;
        self.counters.receive_errors = ports.observations.receive_errors()
            + ports.tasks.receive_errors()
            + ports.episode_status.receive_errors();
        let s = &self.stats;
        LatencyReport {
            model: self.ctl.policy().meta().clone(),
            config: self.cfg.clone(),
            deadband: self.ctl.deadband(),
            granted: self.granted,
            ticks: s.ticks,
            deadline_misses: s.deadline_misses,
            stale_frames: s.stale_frames,
            counters: self.counters.clone(),
            latency_ms: s.obs_to_cmd.summary(),
            compute_ms: s.compute.summary(),
            preprocess_ms: s.preprocess.summary(),
            inference_ms: s.inference.summary(),
            publish_ms: s.publish.summary(),
            release_jitter_ms: s.release_jitter.summary(),
            wake_ms: s.wake.summary(),
            latency_histogram: s.obs_to_cmd.buckets_ms(),
            tick_memory: self.tick_memory(),
            misses: self.misses.report(|m| MissReport::from(m)),
            faulting_ticks: self.faulting_ticks.report(|f| *f),
            connect_page_faults: self.connect_faults,
        }
    }
}

/// Writes the report atomically (temp file + rename), so a reader never sees half a file.
fn write_report(report: &LatencyReport) -> Result<(), DaemonError> {
    let path: &PathBuf = &report.config.telemetry.report;
    let err = |e: std::io::Error| DaemonError::Report {
        path: path.display().to_string(),
        reason: e.to_string(),
    };
    let text = serde_json::to_string_pretty(report).expect("the report always serialises");
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text).map_err(err)?;
    std::fs::rename(&tmp, path).map_err(err)?;
    log::info!(
        "latency report {}: {} ticks, {} deadline misses, p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        path.display(),
        report.ticks,
        report.deadline_misses,
        report.latency_ms.p50,
        report.latency_ms.p99,
        report.latency_ms.max
    );
    Ok(())
}

/// How far `hold` may repeat a command.
#[derive(Debug, Clone, Copy)]
struct HoldLimits {
    /// Late ticks in a row (`loop.max_consecutive_holds`).
    max_holds: u32,
    /// Age of the command repeated: two periods, so only the answer to the frame just before is
    /// held, never a move from before a run of stale or missing frames the robot has stopped on.
    max_age_ns: u64,
}

/// What the `late`-th late tick in a row publishes under the `hold` policy, given the last
/// command sent and its age: that command flagged `HOLD | LATE` within `limits`, else zero
/// motion (gripper kept) flagged `SAFE_STOP | LATE`, not latched, so the next on-time tick
/// moves the arm again.
fn held_output(
    previous: Option<PolicyOutput>,
    age_ns: u64,
    late: u32,
    limits: HoldLimits,
) -> (PolicyOutput, u32) {
    match previous {
        Some(out) if late <= limits.max_holds && age_ns <= limits.max_age_ns => {
            (out, cmd_flags::HOLD | cmd_flags::LATE)
        }
        _ => (stop_output(previous), STOP_FLAGS | cmd_flags::LATE),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::Gripper;

    fn moving() -> PolicyOutput {
        PolicyOutput {
            dee: [0.5, -0.2, 0.1],
            gripper: Gripper::Close,
            grip_logits: [1.0, 0.0, -1.0],
            aux_ee: [0.0; 3],
            aux_obj: [0.0; 3],
        }
    }

    /// Zero motion with the gripper kept closed, flagged as an unlatched late stop.
    fn assert_stop_keeping_the_grip((out, flags): (PolicyOutput, u32)) {
        assert_eq!(out.dee, [0.0; 3]);
        assert_eq!(out.gripper, Gripper::Close);
        assert_eq!(flags, cmd_flags::SAFE_STOP | cmd_flags::LATE);
    }

    const LIMITS: HoldLimits = HoldLimits {
        max_holds: 2,
        max_age_ns: 80_000_000,
    };

    #[test]
    fn hold_repeats_the_move_only_up_to_its_limit() {
        for late in 1..=2 {
            let (out, flags) = held_output(Some(moving()), 70_000_000, late, LIMITS);
            assert_eq!(out.dee, moving().dee, "late tick {late}");
            assert_eq!(flags, cmd_flags::HOLD | cmd_flags::LATE);
        }
        // The third late tick in a row stops the arm but keeps the gripper closed on its cube.
        assert_stop_keeping_the_grip(held_output(Some(moving()), 70_000_000, 3, LIMITS));
    }

    #[test]
    fn hold_never_repeats_an_old_move() {
        // The last command went out 2 s ago (stale frames since, the robot stopped the arm):
        // the first late tick after them must not send that move again.
        assert_stop_keeping_the_grip(held_output(Some(moving()), 2_000_000_000, 1, LIMITS));
    }

    #[test]
    fn hold_with_nothing_sent_yet_is_a_stop() {
        let (out, flags) = held_output(None, 0, 1, LIMITS);
        assert_eq!(out.dee, [0.0; 3]);
        assert_eq!(flags, cmd_flags::SAFE_STOP | cmd_flags::LATE);
    }
}
