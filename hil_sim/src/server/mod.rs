//! `hil_sim serve` and `hil_sim eval`: episodes for the controller over iceoryx2 (`geeco::ipc`
//! robot ports).
//!
//! Per episode: the target image (the last frame of the expert's demonstration on the same
//! seed, made in a side copy of the simulation) goes out in a [`Task`]; the robot waits until
//! the controller's heartbeat names the episode, then publishes a frame per step and applies
//! the command that answers it. Every command passes the [`gate::Gate`] first: NaN, out of
//! range, wrong episode, wrong or replayed sequence numbers are rejected and counted, never
//! applied. The episode's metrics go out in an `EpisodeStatus` at the start and the end.
//!
//! - `lockstep`: the simulation waits for each step's command (up to a timeout that aborts the
//!   episode), so results do not depend on timing.
//! - `realtime`: one step every 40 ms of wall-clock time, each frame published on its tick. A
//!   step whose command has not arrived by its deadline counts as missing; the robot holds the
//!   last command, and stops the arm (zero motion, gripper command kept so a held object is not
//!   dropped) once the frame that the last valid command answered is `stop_after` old. A
//!   command answering an earlier frame counts as late; it is held, timed from its frame, so a
//!   stalled controller's late answer cannot start the arm again.
//!
//! The controller is watched the whole time: its heartbeat must keep coming (a silence longer
//! than `heartbeat_timeout` or a heartbeat saying it shut down ends the run; the timeouts on
//! the controller count only time this process was running, [`awake`]), and the caller's
//! [`Observer::check`] runs every [`CHECK_EVERY`] (`hil_sim eval` checks there that the daemon
//! process is still alive). A run that ends early keeps the episodes it finished ([`Served`]).
//!
//! Setup (scene, renderer, ports, target image) happens before an episode's first frame; the
//! step loop only renders, publishes, polls and steps.

mod awake;
mod error;
mod gate;
pub mod target;

use std::time::Duration;

use geeco::clock::{mono_ns, sleep_until_ns};
use geeco::ipc::{Bus, RobotPorts, ServiceNames};
use geeco::msg::{controller_state, episode_state, Command, Observation, Task, N_JOINTS};
use serde::{Deserialize, Serialize};

use crate::camera::Camera;
use crate::control::{Action, CONTROL_DT};
use crate::layout::{EpisodeSpec, TaskSpec};
use crate::metrics::{EpisodeResult, MetricTracker, Report, Tally};
use crate::rng::derive_seed;
use crate::scenario::{kit, Kit, Scenario, Skill, View};
use crate::sim::{Sim, Truth};
use awake::AwakeClock;
pub use error::ServeError;
use gate::{Counters, Gate, Verdict};

type Result<T, E = ServeError> = std::result::Result<T, E>;

/// How the simulation paces itself against the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    Realtime,
    Lockstep,
}

/// Default of `ServeConfig::stop_after`, ms (the flag of `serve` and `eval`; `collect` uses it).
pub const STOP_AFTER_MS: u64 = 200;
/// Default of `ServeConfig::command_timeout`, ms.
pub const COMMAND_TIMEOUT_MS: u64 = 10_000;
/// Default of `ServeConfig::heartbeat_timeout`, ms: 15 of the daemon's 200 ms heartbeats.
pub const HEARTBEAT_TIMEOUT_MS: u64 = 3_000;

#[derive(Debug, Clone)]
pub struct ServeConfig {
    pub scenario: Scenario,
    pub mode: Mode,
    /// Frame size; `None` renders at the resolution the controller announces in its heartbeat
    /// (its model's), which is what `eval` does so that the model alone decides it.
    pub res: Option<usize>,
    pub steps: u32,
    /// Service-name prefix ([`ServiceNames::new`]).
    pub prefix: String,
    /// realtime: stop the arm once the frame that the last valid command answered is this old.
    pub stop_after: Duration,
    /// lockstep: abort the episode after this long without a valid command; both modes: how
    /// long to wait for the controller to acknowledge a task.
    pub command_timeout: Duration,
    /// Once the controller has been heard, a heartbeat silence this long ends the run.
    pub heartbeat_timeout: Duration,
    /// How long to wait for the controller's first heartbeat; `None` waits until interrupted.
    pub connect_timeout: Option<Duration>,
}

/// Realtime: the command for a step must have arrived this long before the next tick, leaving
/// time to step the physics and render the next frame (0.6 ms and 0.8 to 2.0 ms at 64 to 256 px
/// on the project's machine, `hil_sim bench`).
const STEP_MARGIN: Duration = Duration::from_millis(4);
/// Poll interval while waiting for a command.
const POLL: Duration = Duration::from_micros(200);
/// How often [`Observer::check`] runs: often enough that a dead controller is noticed at once,
/// rarely enough to cost nothing next to a step.
pub const CHECK_EVERY: Duration = Duration::from_millis(100);

/// One served state, shown to the [`Observer`] before its command is applied.
#[derive(Debug, Clone, Copy)]
pub struct StepView<'a> {
    /// Position of the episode in the served list.
    pub index: usize,
    pub spec: &'a EpisodeSpec,
    pub step: u32,
    pub steps: u32,
    pub res: usize,
    /// The camera view of the frames.
    pub view: View,
    /// The frame sent for this step (res x res RGB, row 0 = top).
    pub rgb: &'a [u8],
    /// The joint angles sent with it.
    pub joints: [f32; N_JOINTS],
    /// The episode's target image, same layout.
    pub target: &'a [u8],
    /// Ground truth at the frame's capture.
    pub truth: Truth,
    /// The valid command that answered the frame in time, if one did.
    pub command: Option<Command>,
}

/// What the caller of [`serve`] sees of a run; every method has a default that does nothing.
pub trait Observer {
    /// Every served state, before its command is applied. Must be quick in realtime mode.
    fn step(&mut self, _view: &StepView) {}
    /// The command about to be applied for the state last shown to [`Observer::step`]; the
    /// one returned is applied instead (DAgger collection mixes in the expert's).
    fn execute(&mut self, commanded: Action) -> Action {
        commanded
    }
    /// After each episode (the `index`-th of the list); an error ends the run.
    fn episode_done(&mut self, _index: usize, _episode: &ServedEpisode) -> Result<()> {
        Ok(())
    }
    /// Runs every [`CHECK_EVERY`] while serving or waiting for the controller; an error ends
    /// the run (e.g. the controller process has died).
    fn check(&mut self) -> Result<()> {
        Ok(())
    }
}

/// Watches nothing: plain `serve`.
impl Observer for () {}

/// One served episode.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ServedEpisode {
    pub episode: u64,
    pub seed: u64,
    pub task: TaskSpec,
    pub steps_done: u32,
    pub aborted: bool,
    pub result: EpisodeResult,
    pub late: u32,
    pub missing: u32,
    pub rejected: u32,
    /// Steps on which the arm was stopped for lack of commands (realtime).
    pub stopped_steps: u32,
    /// Frame capture to command arrival, over the episode's answered steps, ms.
    pub loop_ms_mean: f64,
    pub loop_ms_max: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ServeSummary {
    pub scenario: String,
    pub mode: Mode,
    /// The resolution served; 0 if the controller was never heard.
    pub res: usize,
    /// The camera view served (the controller's model's).
    pub view: View,
    pub steps: u32,
    pub episodes: Vec<ServedEpisode>,
    #[serde(skip)]
    skill: Skill,
}

impl ServeSummary {
    fn tally(&self) -> Tally {
        let mut tally = Tally::default();
        for e in self.episodes.iter().filter(|e| !e.aborted) {
            tally.add(&e.result);
        }
        tally
    }

    /// Whether every requested episode ran to its end.
    pub fn complete(&self, requested: usize) -> bool {
        self.episodes.len() == requested && self.episodes.iter().all(|e| !e.aborted)
    }

    /// Rates over the finished (not aborted) episodes, as the evaluation report; `seed` is the
    /// one the episodes were drawn from, `requested` how many were asked for, `error` what
    /// ended the run early. `complete` and `failure` as in the evaluation report.
    pub fn report(
        &self,
        seed: u64,
        requested: usize,
        error: Option<&ServeError>,
    ) -> serde_json::Value {
        let report = Report::new(&self.scenario, seed, self.steps, self.skill, &self.tally());
        let mut v = serde_json::to_value(report).expect("report serialises");
        v["mode"] = serde_json::json!(self.mode);
        v["res"] = serde_json::json!(self.res);
        v["view"] = serde_json::json!(self.view);
        v["aborted"] = serde_json::json!(self.episodes.iter().filter(|e| e.aborted).count());
        v["episodes"] = serde_json::to_value(&self.episodes).expect("episodes serialise");
        v["requested"] = serde_json::json!(requested);
        v["complete"] = serde_json::json!(error.is_none() && self.complete(requested));
        v["failure"] = match (error, self.episodes.iter().filter(|e| e.aborted).count()) {
            (Some(e), _) => serde_json::json!(e.to_string()),
            (None, 0) if self.episodes.len() == requested => serde_json::Value::Null,
            (None, 0) => serde_json::json!("not every episode was served"),
            (None, n) => serde_json::json!(format!("{n} episode(s) aborted")),
        };
        v
    }

    pub fn print(&self) {
        for e in &self.episodes {
            println!(
                "episode {} (seed {}): reach {} pick {} {} {}{} | late {} missing {} rejected {} stopped {} | loop {:.2} ms mean, {:.2} max",
                e.episode,
                e.seed,
                e.result.reach as u8,
                e.result.pick as u8,
                if self.skill == Skill::Push { "push" } else { "place" },
                e.result.goal as u8,
                if e.aborted { " (aborted)" } else { "" },
                e.late,
                e.missing,
                e.rejected,
                e.stopped_steps,
                e.loop_ms_mean,
                e.loop_ms_max
            );
        }
        for (name, rate) in self.tally().rates(self.skill) {
            println!("  {name:<6} {rate}");
        }
    }
}

/// The outcome of [`serve`]: the episodes served, and what ended the run early, if anything.
#[derive(Debug)]
pub struct Served {
    pub summary: ServeSummary,
    pub error: Option<ServeError>,
}

/// `count` episodes with layout and task drawn from `derive_seed(seed, [k])`, k = 0 .. count.
pub fn random_specs(scenario: Scenario, seed: u64, count: u32) -> Vec<EpisodeSpec> {
    (0..count)
        .map(|k| EpisodeSpec::from_seed(scenario, derive_seed(seed, &[k as u64])))
        .collect()
}

/// Serves `specs` in order, showing every step to `observer`. An error (the controller died,
/// went silent or shut down, the observer objected, a renderer failed) ends the run; the
/// episodes finished before it are kept.
pub fn serve(cfg: &ServeConfig, specs: &[EpisodeSpec], observer: &mut dyn Observer) -> Served {
    let mut summary = ServeSummary {
        scenario: cfg.scenario.name().into(),
        mode: cfg.mode,
        res: 0,
        view: View::Paper,
        steps: cfg.steps,
        episodes: Vec::new(),
        skill: kit(cfg.scenario).skill,
    };
    let error = serve_into(cfg, specs, observer, &mut summary).err();
    Served { summary, error }
}

fn serve_into(
    cfg: &ServeConfig,
    specs: &[EpisodeSpec],
    observer: &mut dyn Observer,
    summary: &mut ServeSummary,
) -> Result<()> {
    let mut server = Server::connect(cfg, observer)?;
    summary.res = server.cam.res();
    summary.view = server.sim.kit().view;
    let base = mono_ns();
    for (index, spec) in specs.iter().enumerate() {
        let episode = match server.episode(base + index as u64 + 1, index, spec, observer) {
            Ok(e) => e,
            Err(e) => {
                summary.episodes.extend(server.abandon());
                return Err(e);
            }
        };
        summary.episodes.push(episode);
        observer.episode_done(index, summary.episodes.last().expect("just pushed"))?;
    }
    Ok(())
}

/// The robot's side of the bus, with what it has heard of the controller. Kept apart from the
/// simulation so that waiting can borrow it while a rendered frame is still borrowed.
struct Link {
    bus: Bus,
    ports: RobotPorts,
    /// The resolution the robot renders, fixed by the config or by the first heartbeat.
    res: Option<usize>,
    /// The camera view the robot renders, fixed by the first heartbeat.
    view: Option<View>,
    heartbeat_timeout_ns: u64,
    /// The clock of the timeouts on the controller.
    clock: AwakeClock,
    /// When (awake time) a heartbeat last arrived.
    heard_ns: Option<u64>,
    /// The episode named by the newest heartbeat.
    acked: Option<u64>,
    checked_ns: u64,
}

impl Link {
    /// Takes the queued heartbeats, checks the controller is alive and runs the observer's
    /// check when it is due.
    fn watch(&mut self, observer: &mut dyn Observer) -> Result<()> {
        while let Some(s) = self.ports.controller_status.receive() {
            self.heard_ns = Some(self.clock.now());
            if s.state == controller_state::SHUTDOWN {
                return Err(ServeError::ControllerShutdown);
            }
            if s.res != 0 {
                match self.res {
                    None => self.res = Some(s.res as usize),
                    Some(res) if res != s.res as usize => {
                        return Err(ServeError::ControllerResolution {
                            controller: s.res as usize,
                            robot: res,
                        })
                    }
                    Some(_) => {}
                }
                let view =
                    View::from_u16(s.view).ok_or(ServeError::UnknownView { found: s.view })?;
                match self.view {
                    None => self.view = Some(view),
                    Some(robot) if robot != view => {
                        return Err(ServeError::ControllerView {
                            controller: view,
                            robot,
                        })
                    }
                    Some(_) => {}
                }
            }
            self.acked = Some(s.episode);
        }
        let awake = self.clock.now();
        if let Some(silent) = self.heard_ns.map(|heard| awake - heard) {
            if silent > self.heartbeat_timeout_ns {
                return Err(ServeError::ControllerSilent {
                    ms: silent / 1_000_000,
                });
            }
        }
        let now = mono_ns();
        if now - self.checked_ns >= CHECK_EVERY.as_nanos() as u64 {
            self.checked_ns = now;
            observer.check()?;
        }
        Ok(())
    }

    /// Sleeps one poll interval, then [`Link::watch`]es.
    fn pause(&mut self, observer: &mut dyn Observer) -> Result<()> {
        if !self.bus.wait(POLL) {
            return Err(ServeError::Interrupted);
        }
        self.watch(observer)
    }

    /// Waits for a heartbeat (with a resolution), optionally one that names `episode`. Returns
    /// whether it came before the timeout.
    fn await_controller(
        &mut self,
        episode: Option<u64>,
        timeout: Duration,
        observer: &mut dyn Observer,
    ) -> Result<bool> {
        let deadline = self.clock.now() + timeout.as_nanos() as u64;
        loop {
            self.watch(observer)?;
            let heard = self.res.is_some() && self.view.is_some() && self.acked.is_some();
            if heard && episode.is_none_or(|e| self.acked == Some(e)) {
                return Ok(true);
            }
            if self.clock.now() >= deadline {
                return Ok(false);
            }
            self.pause(observer)?;
        }
    }
}

/// When a step stops waiting for its command.
#[derive(Debug, Clone, Copy)]
enum Deadline {
    /// Awake time ([`AwakeClock`]).
    Awake(u64),
    /// Monotonic wall-clock time.
    Wall(u64),
}

impl Deadline {
    fn passed(self, clock: &mut AwakeClock) -> bool {
        match self {
            Deadline::Awake(t) => clock.now() >= t,
            Deadline::Wall(t) => mono_ns() >= t,
        }
    }
}

/// Everything the serving loop holds.
struct Server {
    cfg: ServeConfig,
    link: Link,
    sim: Sim,
    side: Sim,
    cam: Camera,
    /// The episode being served, as of its last step; `None` between episodes.
    progress: Option<Progress>,
}

/// What is known of an episode so far: kept current every step, so that a run that breaks
/// off still reports the episode in progress (aborted) and tells the controller so.
#[derive(Debug, Clone, Copy)]
struct Progress {
    episode: u64,
    seed: u64,
    task: TaskSpec,
    steps_done: u32,
    aborted: bool,
    result: EpisodeResult,
    counters: Counters,
    stopped_steps: u32,
    answered: u32,
    loop_sum: f64,
    loop_max: f64,
}

impl Progress {
    fn served(&self) -> ServedEpisode {
        ServedEpisode {
            episode: self.episode,
            seed: self.seed,
            task: self.task,
            steps_done: self.steps_done,
            aborted: self.aborted,
            result: self.result,
            late: self.counters.late,
            missing: self.counters.missing,
            rejected: self.counters.rejected,
            stopped_steps: self.stopped_steps,
            loop_ms_mean: if self.answered > 0 {
                self.loop_sum / self.answered as f64
            } else {
                0.0
            },
            loop_ms_max: self.loop_max,
        }
    }
}

impl Server {
    /// Opens the ports, waits for the controller's first heartbeat, then builds the scene with
    /// the controller's camera view and a renderer at the agreed resolution.
    fn connect(cfg: &ServeConfig, observer: &mut dyn Observer) -> Result<Server> {
        let bus = Bus::new(&format!("hil_sim-{}", std::process::id()))?;
        let ports = bus.robot_ports(&ServiceNames::new(&cfg.prefix))?;
        let mut link = Link {
            bus,
            ports,
            res: cfg.res,
            view: None,
            heartbeat_timeout_ns: cfg.heartbeat_timeout.as_nanos() as u64,
            clock: AwakeClock::new(),
            heard_ns: None,
            acked: None,
            checked_ns: 0,
        };
        log::info!("waiting for the controller on '{}'", cfg.prefix);
        let start = link.clock.now();
        while !link.await_controller(None, cfg.command_timeout, observer)? {
            let waited = Duration::from_nanos(link.clock.now() - start);
            if cfg.connect_timeout.is_some_and(|limit| waited >= limit) {
                return Err(ServeError::NoController {
                    prefix: cfg.prefix.clone(),
                    ms: waited.as_millis() as u64,
                });
            }
            log::info!("no controller heartbeat yet on '{}'", cfg.prefix);
        }
        let res = link
            .res
            .expect("await_controller returns once a resolution is known");
        let scene = Kit {
            view: link
                .view
                .expect("a heartbeat with a resolution names the view"),
            ..kit(cfg.scenario)
        };
        let sim = Sim::with_kit(cfg.scenario, scene)?;
        let side = Sim::with_kit(cfg.scenario, scene)?;
        let cam = Camera::new(&sim, res)?;
        Ok(Server {
            cfg: cfg.clone(),
            link,
            sim,
            side,
            cam,
            progress: None,
        })
    }

    /// The run broke off during an episode: reports it ABORTED to the controller (best
    /// effort: the bus may be what failed) and returns it as served so far.
    fn abandon(&mut self) -> Option<ServedEpisode> {
        let mut p = self.progress.take()?;
        p.aborted = true;
        let status = self.publish_status(
            p.episode,
            episode_state::ABORTED,
            p.steps_done,
            &p.result,
            &p.counters,
        );
        if let Err(e) = status {
            log::warn!(
                "could not tell the controller that episode {} was aborted: {e}",
                p.episode
            );
        }
        Some(p.served())
    }

    fn publish_status(
        &mut self,
        episode: u64,
        state: u32,
        steps_done: u32,
        r: &EpisodeResult,
        c: &Counters,
    ) -> Result<()> {
        let (scenario, skill) = (self.cfg.scenario, self.sim.kit().skill);
        self.link
            .ports
            .episode_status
            .publish_with(|s| {
                s.episode = episode;
                s.state = state;
                s.scenario = scenario as u32;
                s.steps_done = steps_done;
                s.reach = r.reach as u8;
                s.pick = r.pick as u8;
                s.place = (skill == Skill::PickPlace && r.goal) as u8;
                s.push = (skill == Skill::Push && r.goal) as u8;
                s.late_commands = c.late;
                s.missing_commands = c.missing;
                s.rejected_commands = c.rejected;
                s.final_obj_goal_dist = if r.final_obj_goal_dist.is_finite() {
                    r.final_obj_goal_dist as f32
                } else {
                    -1.0
                };
            })
            .map(|_| ())
            .map_err(ServeError::Publish)
    }

    /// Runs one episode end to end; `index` is its position in the served list.
    fn episode(
        &mut self,
        episode: u64,
        index: usize,
        spec: &EpisodeSpec,
        observer: &mut dyn Observer,
    ) -> Result<ServedEpisode> {
        let cfg = self.cfg.clone();
        let target = target::target_image(&mut self.side, &mut self.cam, spec)?;
        self.sim.reset(spec);
        while self.link.ports.commands.receive().is_some() {}
        let res = self.cam.res();
        self.link
            .ports
            .tasks
            .publish_with(|t: &mut Task| {
                t.episode = episode;
                t.seed = spec.seed;
                t.scenario = cfg.scenario as u32;
                t.steps = cfg.steps;
                t.res = res as u16;
                t.target_pixels_mut().copy_from_slice(&target);
            })
            .map_err(ServeError::Publish)?;
        if !self
            .link
            .await_controller(Some(episode), cfg.command_timeout, observer)?
        {
            log::warn!("the controller has not acknowledged episode {episode}; starting anyway");
        }

        let mut gate = Gate::default();
        let mut metrics = MetricTracker::default();
        self.publish_status(
            episode,
            episode_state::RUNNING,
            0,
            &metrics.result(),
            &gate.counters,
        )?;
        let period = (CONTROL_DT * 1e9) as u64;
        // The current frame's tick; the first is when the first frame is ready.
        let mut tick = 0;
        let mut last: Option<(Action, u64)> = None;
        // The episode's state: kept current in `self.progress` after every step.
        let mut p = Progress {
            episode,
            seed: spec.seed,
            task: spec.task,
            steps_done: 0,
            aborted: false,
            result: metrics.result(),
            counters: gate.counters,
            stopped_steps: 0,
            answered: 0,
            loop_sum: 0.0,
            loop_max: 0.0,
        };
        for step in 0..cfg.steps {
            let truth = self.sim.truth();
            metrics.update(&truth);
            let joints: [f32; N_JOINTS] = self.sim.joints();
            let rgb = self.cam.render(&mut self.sim)?;
            // The camera fires on the tick, as a triggered camera would: the frame is rendered
            // ahead (the state does not change until the step below), so the frame's release
            // does not carry the render time's spread.
            if step == 0 {
                tick = mono_ns();
            }
            if cfg.mode == Mode::Realtime {
                sleep_until_ns(tick);
            }
            let capture = mono_ns();
            let obs_seq = self
                .link
                .ports
                .observations
                .publish_with(|o: &mut Observation| {
                    o.episode = episode;
                    o.capture_ns = capture;
                    o.step = step;
                    o.res = res as u16;
                    o.joints = joints;
                    o.pixels_mut().copy_from_slice(rgb);
                })
                .map_err(ServeError::Publish)?;

            // Lockstep waits in awake time (a paused host is not a slow controller);
            // realtime on the wall clock.
            let deadline = match cfg.mode {
                Mode::Lockstep => {
                    Deadline::Awake(self.link.clock.now() + cfg.command_timeout.as_nanos() as u64)
                }
                Mode::Realtime => Deadline::Wall(tick + period - STEP_MARGIN.as_nanos() as u64),
            };
            let mut current = None;
            'wait: loop {
                while let Some(sample) = self.link.ports.commands.receive() {
                    let cmd = *sample;
                    match gate.check(&cmd, episode, obs_seq) {
                        Verdict::Current(a) => {
                            let ms = (mono_ns().saturating_sub(capture)) as f64 / 1e6;
                            p.loop_sum += ms;
                            p.loop_max = p.loop_max.max(ms);
                            p.answered += 1;
                            current = Some((a, cmd));
                            break 'wait;
                        }
                        // A late command still tells what the controller wants now: hold it,
                        // timed from the frame it answers (stamped here), so an answer to an old
                        // frame cannot restart the arm after a stall.
                        Verdict::Late(a) => last = Some((a, cmd.obs_capture_ns.min(mono_ns()))),
                        Verdict::Rejected(_) => {}
                    }
                }
                if deadline.passed(&mut self.link.clock) {
                    break;
                }
                self.link.pause(observer)?;
            }
            observer.step(&StepView {
                index,
                spec,
                step,
                steps: cfg.steps,
                res,
                view: self.sim.kit().view,
                rgb,
                joints,
                target: &target,
                truth,
                command: current.map(|(_, cmd)| cmd),
            });
            let action = match current {
                Some((a, _)) => {
                    last = Some((a, capture));
                    a
                }
                None => {
                    gate.counters.missing += 1;
                    if cfg.mode == Mode::Lockstep {
                        p.aborted = true;
                        break;
                    }
                    match last {
                        Some((a, at))
                            if mono_ns().saturating_sub(at) < cfg.stop_after.as_nanos() as u64 =>
                        {
                            a
                        }
                        Some((a, _)) => {
                            p.stopped_steps += 1;
                            Action::new([0.0; 3], a.grip)
                        }
                        None => {
                            p.stopped_steps += 1;
                            Action::NOOP
                        }
                    }
                }
            };
            let action = observer.execute(action);
            self.sim.step(&action);
            p.steps_done = step + 1;
            p.result = metrics.result();
            p.counters = gate.counters;
            self.progress = Some(p);
            // A command that came at once skipped the waiting (and its watching) above.
            self.link.watch(observer)?;
            tick += period;
        }
        metrics.update(&self.sim.truth());
        let result = metrics.result();
        let state = if p.aborted {
            episode_state::ABORTED
        } else {
            episode_state::FINISHED
        };
        p.result = result;
        p.counters = gate.counters;
        self.publish_status(episode, state, p.steps_done, &result, &gate.counters)?;
        self.progress = None;
        Ok(p.served())
    }
}
