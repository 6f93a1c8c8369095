//! `hil_sim serve`: episodes for the controller over iceoryx2 (`geeco::ipc` robot ports).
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
//! - `realtime`: one step every 40 ms of wall-clock time. A step whose command has not arrived
//!   by its deadline counts as missing; the robot holds the last command, and stops the arm
//!   (zero motion, gripper command kept so a held object is not dropped) once no valid command
//!   has arrived for `stop_after`. A command answering an earlier frame counts as late.
//!
//! Setup (scene, renderer, ports, target image) happens before an episode's first frame; the
//! step loop only renders, publishes, polls and steps.

mod gate;
mod target;

use std::time::Duration;

use geeco::clock::{mono_ns, sleep_until_ns};
use geeco::ipc::{Bus, RobotPorts, ServiceNames};
use geeco::msg::{episode_state, Observation, Task, N_JOINTS};
use serde::Serialize;

use crate::camera::Camera;
use crate::control::{Action, CONTROL_DT};
use crate::error::{Result, SimError};
use crate::layout::{EpisodeSpec, TaskSpec};
use crate::metrics::{EpisodeResult, MetricTracker, Report, Tally};
use crate::rng::derive_seed;
use crate::scenario::{Scenario, Skill};
use crate::sim::Sim;
use gate::{Counters, Gate, Verdict};

/// How the simulation paces itself against the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    Realtime,
    Lockstep,
}

#[derive(Debug, Clone)]
pub struct ServeConfig {
    pub scenario: Scenario,
    pub mode: Mode,
    pub res: usize,
    pub seed: u64,
    pub episodes: u32,
    pub steps: u32,
    /// Service-name prefix ([`ServiceNames::new`]).
    pub instance: String,
    /// realtime: stop the arm after this long without a valid command.
    pub stop_after: Duration,
    /// lockstep: abort the episode after this long without a valid command; both modes: how
    /// long to wait for the controller's heartbeat.
    pub command_timeout: Duration,
}

/// Realtime: the command for a step must have arrived this long before the next tick, leaving
/// time to step the physics and render the next frame.
const STEP_MARGIN: Duration = Duration::from_millis(4);
/// Poll interval while waiting for a command.
const POLL: Duration = Duration::from_micros(200);

/// One served episode.
#[derive(Debug, Clone, Serialize)]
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
    pub res: usize,
    pub seed: u64,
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

    /// Rates over the finished (not aborted) episodes, as the evaluation report.
    pub fn report(&self) -> serde_json::Value {
        let mut tally = Tally::default();
        for e in self.episodes.iter().filter(|e| !e.aborted) {
            tally.add(&e.result);
        }
        let mut v = serde_json::to_value(Report::new(
            &self.scenario,
            self.seed,
            self.steps,
            self.skill,
            &tally,
        ))
        .expect("report serialises");
        v["mode"] = serde_json::json!(self.mode);
        v["aborted"] = serde_json::json!(self.episodes.iter().filter(|e| e.aborted).count());
        v["episodes"] = serde_json::to_value(&self.episodes).expect("episodes serialise");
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

/// Waits for the controller's heartbeat, optionally one that names `episode`. Returns whether
/// it came before the timeout; errors if the controller runs another resolution.
fn await_controller(
    bus: &Bus,
    ports: &RobotPorts,
    res: usize,
    episode: Option<u64>,
    timeout: Duration,
) -> Result<bool> {
    let deadline = mono_ns() + timeout.as_nanos() as u64;
    while mono_ns() < deadline {
        while let Some(s) = ports.controller_status.receive() {
            if s.res != 0 && s.res as usize != res {
                return Err(SimError::ControllerResolution {
                    controller: s.res as usize,
                    robot: res,
                });
            }
            if episode.is_none_or(|e| s.episode == e) {
                return Ok(true);
            }
        }
        if !bus.wait(POLL) {
            return Err(SimError::Interrupted);
        }
    }
    Ok(false)
}

/// Everything the serving loop holds.
struct Server {
    cfg: ServeConfig,
    bus: Bus,
    ports: RobotPorts,
    sim: Sim,
    side: Sim,
    cam: Camera,
}

/// Serves `cfg.episodes` episodes; returns their results.
pub fn serve(cfg: &ServeConfig) -> Result<ServeSummary> {
    let bus = Bus::new(&format!("hil_sim-{}", std::process::id()))?;
    let ports = bus.robot_ports(&ServiceNames::new(&cfg.instance))?;
    let sim = Sim::new(cfg.scenario)?;
    let side = Sim::new(cfg.scenario)?;
    let cam = Camera::new(&sim, cfg.res)?;
    let skill = sim.kit().skill;
    let mut server = Server {
        cfg: cfg.clone(),
        bus,
        ports,
        sim,
        side,
        cam,
    };
    let mut summary = ServeSummary {
        scenario: cfg.scenario.name().into(),
        mode: cfg.mode,
        res: cfg.res,
        seed: cfg.seed,
        steps: cfg.steps,
        episodes: Vec::new(),
        skill,
    };
    eprintln!("hil_sim: waiting for the controller on '{}'", cfg.instance);
    while !await_controller(
        &server.bus,
        &server.ports,
        cfg.res,
        None,
        cfg.command_timeout,
    )? {
        eprintln!("hil_sim: no controller heartbeat yet on '{}'", cfg.instance);
    }
    let base = mono_ns();
    for k in 0..cfg.episodes {
        let spec = EpisodeSpec::from_seed(cfg.scenario, derive_seed(cfg.seed, &[k as u64]));
        summary
            .episodes
            .push(server.episode(base + k as u64 + 1, &spec)?);
    }
    Ok(summary)
}

impl Server {
    fn publish_status(
        &mut self,
        episode: u64,
        state: u32,
        steps_done: u32,
        r: &EpisodeResult,
        c: &Counters,
    ) -> Result<()> {
        let (scenario, skill) = (self.cfg.scenario, self.sim.kit().skill);
        self.ports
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
            .map_err(SimError::Publish)
    }

    /// Runs one episode end to end.
    fn episode(&mut self, episode: u64, spec: &EpisodeSpec) -> Result<ServedEpisode> {
        let cfg = self.cfg.clone();
        let target = target::target_image(&mut self.side, &mut self.cam, spec)?;
        self.sim.reset(spec);
        while self.ports.commands.receive().is_some() {}
        let res = cfg.res as u16;
        self.ports
            .tasks
            .publish_with(|t: &mut Task| {
                t.episode = episode;
                t.seed = spec.seed;
                t.scenario = cfg.scenario as u32;
                t.steps = cfg.steps;
                t.res = res;
                t.target_pixels_mut().copy_from_slice(&target);
            })
            .map_err(SimError::Publish)?;
        if !await_controller(
            &self.bus,
            &self.ports,
            cfg.res,
            Some(episode),
            cfg.command_timeout,
        )? {
            eprintln!(
                "hil_sim: the controller has not acknowledged episode {episode}; starting anyway"
            );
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
        let mut tick = mono_ns();
        let mut last: Option<(Action, u64)> = None;
        let (mut stopped_steps, mut answered, mut loop_sum, mut loop_max) =
            (0u32, 0u32, 0.0f64, 0.0f64);
        let mut aborted = false;
        let mut steps_done = 0;
        for step in 0..cfg.steps {
            metrics.update(&self.sim.truth());
            let joints: [f32; N_JOINTS] = self.sim.joints();
            let rgb = self.cam.render(&mut self.sim)?;
            let capture = mono_ns();
            let obs_seq = self
                .ports
                .observations
                .publish_with(|o: &mut Observation| {
                    o.episode = episode;
                    o.capture_ns = capture;
                    o.step = step;
                    o.res = res;
                    o.joints = joints;
                    o.pixels_mut().copy_from_slice(rgb);
                })
                .map_err(SimError::Publish)?;

            let deadline = match cfg.mode {
                Mode::Lockstep => capture + cfg.command_timeout.as_nanos() as u64,
                Mode::Realtime => tick + period - STEP_MARGIN.as_nanos() as u64,
            };
            let mut current = None;
            'wait: loop {
                while let Some(sample) = self.ports.commands.receive() {
                    let cmd = *sample;
                    match gate.check(&cmd, episode, obs_seq) {
                        Verdict::Current(a) => {
                            let ms = (mono_ns().saturating_sub(capture)) as f64 / 1e6;
                            loop_sum += ms;
                            loop_max = loop_max.max(ms);
                            answered += 1;
                            current = Some(a);
                            break 'wait;
                        }
                        // A late command still tells what the controller wants now: hold it.
                        Verdict::Late(a) => last = Some((a, mono_ns())),
                        Verdict::Rejected(_) => {}
                    }
                }
                if mono_ns() >= deadline {
                    break;
                }
                if !self.bus.wait(POLL) {
                    return Err(SimError::Interrupted);
                }
            }
            let action = match current {
                Some(a) => {
                    last = Some((a, mono_ns()));
                    a
                }
                None => {
                    gate.counters.missing += 1;
                    if cfg.mode == Mode::Lockstep {
                        aborted = true;
                        break;
                    }
                    match last {
                        Some((a, at)) if mono_ns() - at < cfg.stop_after.as_nanos() as u64 => a,
                        Some((a, _)) => {
                            stopped_steps += 1;
                            Action::new([0.0; 3], a.grip)
                        }
                        None => {
                            stopped_steps += 1;
                            Action::NOOP
                        }
                    }
                }
            };
            self.sim.step(&action);
            steps_done = step + 1;
            if cfg.mode == Mode::Realtime {
                tick += period;
                sleep_until_ns(tick);
            }
        }
        metrics.update(&self.sim.truth());
        let result = metrics.result();
        let state = if aborted {
            episode_state::ABORTED
        } else {
            episode_state::FINISHED
        };
        self.publish_status(episode, state, steps_done, &result, &gate.counters)?;
        Ok(ServedEpisode {
            episode,
            seed: spec.seed,
            task: spec.task,
            steps_done,
            aborted,
            result,
            late: gate.counters.late,
            missing: gate.counters.missing,
            rejected: gate.counters.rejected,
            stopped_steps,
            loop_ms_mean: if answered > 0 {
                loop_sum / answered as f64
            } else {
                0.0
            },
            loop_ms_max: loop_max,
        })
    }
}
