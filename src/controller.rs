//! The controller's tick, without any I/O: validate a frame, update the window, build the
//! network inputs, run the policy, encode the command.
//!
//! [`Controller::new`] is the setup half (allocates every buffer); the methods below are the
//! real-time half and do not allocate (the policy's tract call aside, see `policy.rs`). The
//! daemon (`daemon.rs`) wraps this with the bus, the deadline monitor and telemetry; tests and
//! benchmarks drive it directly.

use crate::buffer::FrameRing;
use crate::dynimg;
use crate::msg::{cmd_flags, Command, Gripper, Observation, Rejection, SeqTracker, Task};
use crate::policy::{InferError, Input, Policy, PolicyOutput};
use crate::K;

/// What the tick needs to know about an accepted frame once the sample is released.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameInfo {
    pub seq: u64,
    pub episode: u64,
    pub step: u32,
    pub capture_ns: u64,
    pub receive_ns: u64,
}

/// How an accepted task relates to the ones before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskStart {
    /// The robot's next task.
    Next,
    /// The first task of a restarted robot process (its sequence numbers began again).
    RobotRestarted,
}

/// The per-task state and the buffers of one policy.
pub struct Controller {
    policy: Policy,
    res: u16,
    ring: FrameRing<K>,
    /// Target image I_T in CHW f32, converted once per task.
    target: Box<[f32]>,
    /// Rank-pooling weights for the K-frame window.
    weights: [f32; K],
    /// Active episode, if a task was accepted.
    episode: Option<u64>,
    frames_seq: SeqTracker,
    tasks_seq: SeqTracker,
    /// Publish time of the last accepted task (0: none yet).
    last_task_ns: u64,
    frame_rate: FrameRate,
    /// Moves below this (largest axis, command units) are sent as no move (0: off).
    deadband: f32,
}

/// The frame-rate guard: a token bucket of two frames over capture time (see
/// [`Controller::set_min_frame_interval_ns`]).
#[derive(Debug, Clone, Copy, Default)]
struct FrameRate {
    /// Shortest mean capture interval of accepted frames, ns (0: no limit).
    interval_ns: u64,
    /// Capture time of the last accepted frame of this task, and the credit left after it (ns
    /// of capture time, at most two intervals' worth).
    last: Option<(u64, u64)>,
}

impl FrameRate {
    /// The credit a frame captured at `capture_ns` would leave, or why it comes too soon.
    fn check(&self, capture_ns: u64) -> Result<u64, Rejection> {
        let Some((prev, left)) = self.last else {
            return Ok(self.interval_ns);
        };
        let gap_ns = capture_ns.saturating_sub(prev);
        let credit = left.saturating_add(gap_ns).min(2 * self.interval_ns);
        credit
            .checked_sub(self.interval_ns)
            .ok_or(Rejection::TooSoon { gap_ns })
    }

    fn accept(&mut self, capture_ns: u64, left: u64) {
        self.last = Some((capture_ns, left));
    }
}

impl Controller {
    pub fn new(policy: Policy) -> Self {
        let res = policy.res();
        let w = dynimg::weights(K);
        Self {
            res: res as u16,
            ring: FrameRing::new(res),
            target: vec![0.0; 3 * res * res].into_boxed_slice(),
            weights: core::array::from_fn(|i| w[i]),
            episode: None,
            frames_seq: SeqTracker::default(),
            tasks_seq: SeqTracker::default(),
            last_task_ns: 0,
            frame_rate: FrameRate::default(),
            deadband: 0.0,
            policy,
        }
    }

    /// Frames that come faster than one per `ns` of capture time, on average, are refused, so
    /// the K-frame window keeps spanning about the time the policy was trained on (K periods),
    /// whatever rate the robot publishes at. A token bucket of two frames: capture time earns
    /// credit, up to `2 ns`, and each accepted frame spends `ns` of it. So a sustained flood is
    /// cut to one frame per `ns`, while a frame that comes late (a stalled camera) and the
    /// on-time one right after it are both accepted, which a plain minimum gap would refuse.
    /// 0 (the default) accepts any rate: lockstep runs.
    pub fn set_min_frame_interval_ns(&mut self, ns: u64) {
        self.frame_rate.interval_ns = ns;
    }

    /// Moves whose largest axis is below `units` are sent as no move (`[model] deadband`):
    /// a policy that has finished its task otherwise keeps sending small moves, and the arm
    /// creeps until the scene looks like one in which it should act again. 0 (the default)
    /// sends every move as the policy gives it.
    pub fn set_deadband(&mut self, units: f32) {
        self.deadband = units;
    }

    pub fn deadband(&self) -> f32 {
        self.deadband
    }

    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    /// The policy itself, e.g. to profile a step on the prepared inputs (the `geeco_bench` benchmark).
    pub fn policy_mut(&mut self) -> &mut Policy {
        &mut self.policy
    }

    pub fn res(&self) -> u16 {
        self.res
    }

    /// The camera view the policy expects, announced to the robot in every heartbeat.
    pub fn view(&self) -> crate::msg::View {
        self.policy.view()
    }

    pub fn episode(&self) -> Option<u64> {
        self.episode
    }

    /// Frames the robot published that never arrived (overwritten in a full queue).
    pub fn frame_gaps(&self) -> u64 {
        self.frames_seq.gaps
    }

    /// Starts a task: checks it, converts the target image, clears the window and the LSTM.
    ///
    /// A task for the episode already running is refused (it would reset the window and the
    /// LSTM mid-episode). A restarted robot numbers its messages from 1 again: a task with
    /// sequence number 1 published after the last accepted one starts a new robot session
    /// ([`TaskStart::RobotRestarted`]), whatever episode it names (a robot that restarts may
    /// number its episodes afresh too, and the one it names may be the one running here); any
    /// other repeated or older number is refused.
    pub fn start_task(&mut self, task: &Task) -> Result<TaskStart, Rejection> {
        task.validate(self.res)?;
        let seq = task.header.seq;
        let restarted = seq == 1
            && self.tasks_seq.last().is_some()
            && task.header.publish_ns > self.last_task_ns;
        if !restarted && self.episode == Some(task.episode) {
            return Err(Rejection::RunningEpisode {
                episode: task.episode,
            });
        }
        let start = if restarted {
            self.tasks_seq.reset();
            self.tasks_seq.accept(seq)?;
            TaskStart::RobotRestarted
        } else {
            self.tasks_seq.accept(seq)?;
            TaskStart::Next
        };
        self.last_task_ns = task.header.publish_ns;
        dynimg::rgb_to_chw(task.target_pixels(), self.res as usize, &mut self.target);
        self.ring.clear();
        self.policy.reset();
        self.frames_seq.reset();
        self.frame_rate.last = None;
        self.episode = Some(task.episode);
        Ok(start)
    }

    /// Ends the active task (the robot reported the episode finished).
    pub fn end_task(&mut self) {
        self.episode = None;
    }

    /// Checks a frame and adds it to the window. A rejected frame changes nothing, except that
    /// a frame refused as too soon still counts as seen in the robot's sequence: it arrived,
    /// so it is no gap ([`Controller::frame_gaps`] counts only frames that never did).
    ///
    /// A frame stamped after its own arrival (both stamps are this machine's CLOCK_MONOTONIC)
    /// is refused: it would never count as stale and its latency could not be measured.
    pub fn accept(&mut self, obs: &Observation, receive_ns: u64) -> Result<FrameInfo, Rejection> {
        obs.validate(self.res)?;
        if obs.capture_ns > receive_ns {
            return Err(Rejection::FutureCapture {
                ahead_ns: obs.capture_ns - receive_ns,
            });
        }
        let expected = self.episode.ok_or(Rejection::NoTask)?;
        if obs.episode != expected {
            return Err(Rejection::WrongEpisode {
                found: obs.episode,
                expected,
            });
        }
        // The sequence first: a frame the rate guard refuses has still arrived, and checking it
        // after the guard would count it as a lost frame at the next accepted one.
        self.frames_seq.accept(obs.header.seq)?;
        let left = self.frame_rate.check(obs.capture_ns)?;
        self.frame_rate.accept(obs.capture_ns, left);
        self.ring.push(obs.pixels(), &obs.joints);
        Ok(FrameInfo {
            seq: obs.header.seq,
            episode: obs.episode,
            step: obs.step,
            capture_ns: obs.capture_ns,
            receive_ns,
        })
    }

    /// Writes the network inputs for the current window into the policy's input tensors.
    pub fn preprocess(&mut self) {
        let frames = self.ring.frames_in_order();
        let newest = frames[K - 1];
        if let Some(obs) = self.policy.input_mut(Input::Obs) {
            obs.copy_from_slice(newest);
        }
        if let Some(d) = self.policy.input_mut(Input::Dyn) {
            dynimg::dynamic_image(&frames, &self.weights, d);
        }
        if let Some(d) = self.policy.input_mut(Input::Diff) {
            dynimg::goal_difference(newest, &self.target, d);
        }
        if let Some(j) = self.policy.input_mut(Input::Joints) {
            j.copy_from_slice(self.ring.newest_joints());
        }
        if let Some(all) = self.policy.input_mut(Input::Frames) {
            for (dst, src) in all.chunks_exact_mut(newest.len()).zip(frames) {
                dst.copy_from_slice(src);
            }
        }
        if let Some(t) = self.policy.input_mut(Input::Target) {
            t.copy_from_slice(&self.target);
        }
        if let Some(js) = self.policy.input_mut(Input::JointsSeq) {
            for (i, dst) in js.chunks_exact_mut(crate::msg::N_JOINTS).enumerate() {
                dst.copy_from_slice(self.ring.joints(i));
            }
        }
    }

    /// Runs the policy on the prepared inputs.
    pub fn infer(&mut self) -> Result<PolicyOutput, InferError> {
        let mut out = self.policy.step()?;
        out.dee = hold_small_move(out.dee, self.deadband);
        Ok(out)
    }
}

/// The deadbands a config or a model may set, in command units: a whole unit would hold every
/// move the policy can send.
pub const DEADBAND_RANGE: core::ops::Range<f32> = 0.0..1.0;

/// `dee`, or no move when none of its axes reaches `deadband` (the gripper command is left
/// alone: a policy holding a grasp still sends "close").
fn hold_small_move(dee: [f32; 3], deadband: f32) -> [f32; 3] {
    if dee.iter().all(|d| d.abs() < deadband) {
        [0.0; 3]
    } else {
        dee
    }
}

/// Fills a command answering `frame` (the header is stamped by the publisher).
pub fn encode(
    cmd: &mut Command,
    frame: &FrameInfo,
    out: &PolicyOutput,
    flags: u32,
    compute_ns: u64,
) {
    cmd.episode = frame.episode;
    cmd.answers_seq = frame.seq;
    cmd.obs_capture_ns = frame.capture_ns;
    cmd.obs_receive_ns = frame.receive_ns;
    cmd.step = frame.step;
    cmd.flags = flags;
    cmd.dee = out.dee;
    cmd.gripper = out.gripper as i32;
    cmd.aux_ee = out.aux_ee;
    cmd.aux_obj = out.aux_obj;
    cmd.compute_ns = compute_ns;
}

/// Zero motion that keeps the gripper as it was (a no-op would release a grasped object).
pub fn stop_output(last: Option<PolicyOutput>) -> PolicyOutput {
    PolicyOutput {
        dee: [0.0; 3],
        gripper: last.map_or(Gripper::NoOp, |o| o.gripper),
        grip_logits: [0.0; 3],
        aux_ee: last.map_or([0.0; 3], |o| o.aux_ee),
        aux_obj: last.map_or([0.0; 3], |o| o.aux_obj),
    }
}

/// Flags of a stop command.
pub const STOP_FLAGS: u32 = cmd_flags::SAFE_STOP;

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// Which of the frames captured at these times (ms) the guard accepts, at 20 ms.
    fn accepted(captures_ms: &[f64]) -> Vec<bool> {
        let mut g = FrameRate {
            interval_ns: 20 * MS,
            last: None,
        };
        captures_ms
            .iter()
            .map(|&t| {
                let t = (t * MS as f64) as u64;
                g.check(t).map(|left| g.accept(t, left)).is_ok()
            })
            .collect()
    }

    #[test]
    fn the_deadband_holds_only_moves_small_on_every_axis() {
        assert_eq!(hold_small_move([0.04, -0.049, 0.0], 0.05), [0.0; 3]);
        // One axis at the deadband keeps the whole move, the small axes included.
        assert_eq!(
            hold_small_move([0.01, -0.05, 0.02], 0.05),
            [0.01, -0.05, 0.02]
        );
        assert_eq!(hold_small_move([0.5, 0.0, 0.0], 0.05), [0.5, 0.0, 0.0]);
        // Off: even the smallest move is sent.
        assert_eq!(hold_small_move([1e-6, 0.0, -1e-6], 0.0), [1e-6, 0.0, -1e-6]);
    }

    #[test]
    fn the_controller_sends_a_held_move_and_keeps_the_gripper() {
        let model = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/tiny_geeco-f.onnx");
        let with = |deadband: f32| {
            let mut ctl = Controller::new(Policy::load(std::path::Path::new(model)).unwrap());
            ctl.set_deadband(deadband);
            ctl.infer().unwrap()
        };
        let free = with(0.0);
        let peak = free.dee.iter().fold(0.0_f32, |m, d| m.max(d.abs()));
        assert!(
            peak > 0.0 && peak < 0.99,
            "the test model's move: {:?}",
            free.dee
        );
        // The same first step of the same model: at its largest axis the move is sent, just
        // above it the move is held and the gripper command is the policy's.
        assert_eq!(with(peak).dee, free.dee);
        let held = with(peak + 1e-3);
        assert_eq!(held.dee, [0.0; 3]);
        assert_eq!(held.gripper, free.gripper);
    }

    #[test]
    fn a_steady_camera_is_always_accepted() {
        let times: Vec<f64> = (0..100).map(|i| 40.0 * i as f64).collect();
        assert!(accepted(&times).iter().all(|&a| a));
    }

    #[test]
    fn a_late_frame_and_the_on_time_one_after_it_are_both_accepted() {
        // Frame 3 comes 28 ms late (a stalled camera): 12 ms before frame 4, which is on time.
        assert!(accepted(&[0.0, 40.0, 80.0, 148.0, 160.0, 200.0])
            .iter()
            .all(|&a| a));
    }

    #[test]
    fn a_flood_is_cut_to_one_frame_per_interval() {
        // 2.5 ms apart for 1 s: 400 frames, of which the guard passes the first two and then
        // one per 20 ms.
        let times: Vec<f64> = (0..400).map(|i| 2.5 * i as f64).collect();
        let n = accepted(&times).iter().filter(|&&a| a).count();
        assert!((50..=52).contains(&n), "{n} accepted");
    }

    #[test]
    fn no_interval_accepts_any_rate() {
        let mut g = FrameRate::default();
        for t in [0, 1, 1, 2] {
            let left = g.check(t).unwrap();
            g.accept(t, left);
        }
    }
}
