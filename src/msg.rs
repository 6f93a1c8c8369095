//! The IPC contract between the controller (`geeco`) and the robot (`hil_sim` or real hardware).
//!
//! Every message is plain old data: `#[repr(C)]`, fixed size, no pointers, so iceoryx2 can hand
//! it across processes without serialisation. Each one starts with a [`MsgHeader`] carrying a
//! magic, a layout version, a per-publisher sequence number and the monotonic publish time
//! (`CLOCK_MONOTONIC`, which all processes on one machine share). Payloads are written in place
//! in shared memory (see `ipc::Publisher::publish_with`), so the 196 KB image never sits on a
//! stack.
//!
//! The receiving side validates with [`Observation::validate`] and [`SeqTracker`]; a rejected
//! message is counted and never turned into a command.

use core::fmt;

use iceoryx2::prelude::ZeroCopySend;

/// `"GECO"` in little-endian: first field of every message.
pub const MAGIC: u32 = u32::from_le_bytes(*b"GECO");
/// Bumped whenever any message layout or field meaning below changes (2: `ControllerStatus::view`).
pub const VERSION: u16 = 2;
/// Largest camera resolution a message can carry (the paper's 256 x 256).
pub const MAX_RES: usize = 256;
/// Bytes of the largest RGB frame (HWC, u8).
pub const MAX_RGB_BYTES: usize = MAX_RES * MAX_RES * 3;
/// Arm joints in the proprioception vector (shoulder_pan .. wrist_roll).
pub const N_JOINTS: usize = 7;
/// Camera resolutions the system supports (square frames).
pub const SUPPORTED_RES: [u16; 4] = [16, 64, 128, 256];
// Every supported frame fits a message.
const _: () = {
    let mut i = 0;
    while i < SUPPORTED_RES.len() {
        assert!(SUPPORTED_RES[i] as usize <= MAX_RES);
        i += 1;
    }
};

/// Common first field of every message.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
pub struct MsgHeader {
    pub magic: u32,
    pub version: u16,
    /// One of the `KIND_*` constants: guards against a service carrying the wrong type.
    pub kind: u16,
    /// Per-publisher sequence number, starting at 1 and increasing by one per message.
    pub seq: u64,
    /// Monotonic time the message was published, ns.
    pub publish_ns: u64,
}

pub const KIND_OBSERVATION: u16 = 1;
pub const KIND_COMMAND: u16 = 2;
pub const KIND_TASK: u16 = 3;
pub const KIND_EPISODE_STATUS: u16 = 4;
pub const KIND_CONTROLLER_STATUS: u16 = 5;

impl MsgHeader {
    pub const fn new(kind: u16, seq: u64, publish_ns: u64) -> Self {
        Self {
            magic: MAGIC,
            version: VERSION,
            kind,
            seq,
            publish_ns,
        }
    }

    /// Checks magic, version and kind; the first thing a receiver does.
    pub fn check(&self, kind: u16) -> Result<(), Rejection> {
        if self.magic != MAGIC {
            return Err(Rejection::BadMagic { found: self.magic });
        }
        if self.version != VERSION {
            return Err(Rejection::BadVersion {
                found: self.version,
            });
        }
        if self.kind != kind {
            return Err(Rejection::WrongKind {
                found: self.kind,
                expected: kind,
            });
        }
        Ok(())
    }
}

/// A message type of this contract: knows its kind and where its header is.
pub trait Message: ZeroCopySend + fmt::Debug + Copy + 'static {
    const KIND: u16;
    fn header(&self) -> &MsgHeader;
    fn header_mut(&mut self) -> &mut MsgHeader;
}

macro_rules! impl_message {
    ($($ty:ty => $kind:expr),* $(,)?) => {$(
        impl Message for $ty {
            const KIND: u16 = $kind;
            fn header(&self) -> &MsgHeader { &self.header }
            fn header_mut(&mut self) -> &mut MsgHeader { &mut self.header }
        }
    )*};
}

impl_message!(
    Observation => KIND_OBSERVATION,
    Command => KIND_COMMAND,
    Task => KIND_TASK,
    EpisodeStatus => KIND_EPISODE_STATUS,
    ControllerStatus => KIND_CONTROLLER_STATUS,
);

/// The task (skill) the robot should perform; the scene and object set of an episode.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scenario {
    Goal1Cube1 = 0,
    Goal2Cube2Pick = 1,
    Goal2Cube2Push = 2,
    FgClutter = 3,
    BgPrisma = 4,
    NutOnCone = 5,
    BallInCup = 6,
}

impl Scenario {
    pub const ALL: [Scenario; 7] = [
        Scenario::Goal1Cube1,
        Scenario::Goal2Cube2Pick,
        Scenario::Goal2Cube2Push,
        Scenario::FgClutter,
        Scenario::BgPrisma,
        Scenario::NutOnCone,
        Scenario::BallInCup,
    ];

    /// The name used on command lines, in reports and in dataset metadata.
    pub const fn name(self) -> &'static str {
        match self {
            Scenario::Goal1Cube1 => "goal1cube1",
            Scenario::Goal2Cube2Pick => "goal2cube2-pick",
            Scenario::Goal2Cube2Push => "goal2cube2-push",
            Scenario::FgClutter => "fg-clutter",
            Scenario::BgPrisma => "bg-prisma",
            Scenario::NutOnCone => "nut-on-cone",
            Scenario::BallInCup => "ball-in-cup",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }

    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|s| *s as u32 == v)
    }
}

impl fmt::Display for Scenario {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Which camera view the frames show: the policy was trained on one, and the robot must render
/// (or crop) the same. The controller announces its model's in every [`ControllerStatus`].
#[repr(u16)]
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum View {
    /// The paper's camera: the whole table, the robot and the wall behind it.
    #[default]
    Paper = 0,
    /// The same camera narrowed onto the workspace (the spawn area and the arm's reach above
    /// it), so a pixel of the task spans about two thirds of the paper view's.
    Workspace = 1,
}

impl View {
    pub const ALL: [View; 2] = [View::Paper, View::Workspace];

    /// The name used on command lines, in model metadata (`geeco.view`) and in `meta.json`.
    pub const fn name(self) -> &'static str {
        match self {
            View::Paper => "paper",
            View::Workspace => "workspace",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == name)
    }

    pub fn from_u16(v: u16) -> Option<Self> {
        Self::ALL.into_iter().find(|x| *x as u16 == v)
    }
}

impl fmt::Display for View {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One camera frame and the arm's joint angles, robot -> controller, 25 per second.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("geeco::Observation@1")]
pub struct Observation {
    pub header: MsgHeader,
    /// Episode the frame belongs to (the `Task::episode` that started it).
    pub episode: u64,
    /// Monotonic time the frame was rendered / captured, ns.
    pub capture_ns: u64,
    /// Control step within the episode, 0-based.
    pub step: u32,
    /// Width = height of the frame in pixels.
    pub res: u16,
    pub _pad0: u16,
    pub joints: [f32; N_JOINTS],
    pub _pad1: u32,
    /// RGB, row-major HWC, row 0 = top; only the first `res * res * 3` bytes are meaningful.
    pub rgb: [u8; MAX_RGB_BYTES],
}

impl Observation {
    /// The meaningful part of the frame.
    pub fn pixels(&self) -> &[u8] {
        let n = (self.res as usize).min(MAX_RES).pow(2) * 3;
        &self.rgb[..n]
    }

    pub fn pixels_mut(&mut self) -> &mut [u8] {
        let n = (self.res as usize).min(MAX_RES).pow(2) * 3;
        &mut self.rgb[..n]
    }

    /// Checks everything about a frame that does not depend on the frames before it.
    pub fn validate(&self, expected_res: u16) -> Result<(), Rejection> {
        self.header.check(KIND_OBSERVATION)?;
        if self.res != expected_res {
            return Err(Rejection::BadResolution {
                found: self.res,
                expected: expected_res,
            });
        }
        if self.joints.iter().any(|j| !j.is_finite()) {
            return Err(Rejection::NonFiniteJoints);
        }
        Ok(())
    }
}

/// Command flags (bit set in `Command::flags`).
pub mod cmd_flags {
    /// The command repeats the previous one because this tick overran its deadline.
    pub const HOLD: u32 = 1 << 0;
    /// Zero motion: the controller stopped the arm (overrun policy or shutdown).
    pub const SAFE_STOP: u32 = 1 << 1;
    /// The command was published after the frame's deadline.
    pub const LATE: u32 = 1 << 2;
}

/// Gripper command as in Gym's Fetch tasks: the network's class is `g + 1`.
#[repr(i32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gripper {
    Close = -1,
    NoOp = 0,
    Open = 1,
}

impl Gripper {
    /// Class index of the network's gripper head (0 close, 1 no-op, 2 open).
    pub const fn from_class(class: usize) -> Option<Self> {
        match class {
            0 => Some(Gripper::Close),
            1 => Some(Gripper::NoOp),
            2 => Some(Gripper::Open),
            _ => None,
        }
    }

    pub const fn from_i32(g: i32) -> Option<Self> {
        match g {
            -1 => Some(Gripper::Close),
            0 => Some(Gripper::NoOp),
            1 => Some(Gripper::Open),
            _ => None,
        }
    }
}

/// End-effector move and gripper command answering one observation, controller -> robot.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("geeco::Command@1")]
pub struct Command {
    pub header: MsgHeader,
    pub episode: u64,
    /// `header.seq` of the observation this command answers.
    pub answers_seq: u64,
    /// `capture_ns` of that observation, so the robot can measure the full loop latency.
    pub obs_capture_ns: u64,
    /// Monotonic time the controller received that observation, ns.
    pub obs_receive_ns: u64,
    pub step: u32,
    /// `cmd_flags` bits.
    pub flags: u32,
    /// (dx, dy, dz) in [-1, 1]; the robot scales by 0.05 m.
    pub dee: [f32; 3],
    /// -1 close, 0 no-op, +1 open (see [`Gripper`]).
    pub gripper: i32,
    /// The network's auxiliary estimate of the end-effector position (metadata `geeco.aux_frame`).
    pub aux_ee: [f32; 3],
    /// The network's auxiliary estimate of the task object's position.
    pub aux_obj: [f32; 3],
    /// Time spent on this tick by the controller (preprocess + inference + encode), ns.
    pub compute_ns: u64,
}

impl Command {
    /// Checks a received command before the robot applies it.
    pub fn validate(&self) -> Result<(), Rejection> {
        self.header.check(KIND_COMMAND)?;
        if self.dee.iter().any(|v| !v.is_finite()) {
            return Err(Rejection::NonFiniteCommand);
        }
        if self.dee.iter().any(|v| v.abs() > 1.0) {
            return Err(Rejection::CommandOutOfRange);
        }
        if Gripper::from_i32(self.gripper).is_none() {
            return Err(Rejection::BadGripper {
                found: self.gripper,
            });
        }
        Ok(())
    }
}

/// Starts an episode: what the table should look like at the end, robot -> controller.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("geeco::Task@1")]
pub struct Task {
    pub header: MsgHeader,
    /// Unique per run; observations carry it.
    pub episode: u64,
    pub seed: u64,
    /// `Scenario as u32`.
    pub scenario: u32,
    /// Steps the robot will run in this episode.
    pub steps: u32,
    pub res: u16,
    pub _pad0: u16,
    pub _pad1: u32,
    /// Target image I_T, same layout as `Observation::rgb`.
    pub target_rgb: [u8; MAX_RGB_BYTES],
}

impl Task {
    pub fn target_pixels(&self) -> &[u8] {
        let n = (self.res as usize).min(MAX_RES).pow(2) * 3;
        &self.target_rgb[..n]
    }

    pub fn target_pixels_mut(&mut self) -> &mut [u8] {
        let n = (self.res as usize).min(MAX_RES).pow(2) * 3;
        &mut self.target_rgb[..n]
    }

    pub fn validate(&self, expected_res: u16) -> Result<(), Rejection> {
        self.header.check(KIND_TASK)?;
        if self.res != expected_res {
            return Err(Rejection::BadResolution {
                found: self.res,
                expected: expected_res,
            });
        }
        if Scenario::from_u32(self.scenario).is_none() {
            return Err(Rejection::UnknownScenario {
                found: self.scenario,
            });
        }
        Ok(())
    }
}

/// Episode life cycle as seen by the robot.
pub mod episode_state {
    pub const RUNNING: u32 = 1;
    pub const FINISHED: u32 = 2;
    /// Ended early: the controller stopped answering or the robot was told to stop.
    pub const ABORTED: u32 = 3;
}

/// Per-episode progress and result, robot -> controller and monitors.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("geeco::EpisodeStatus@1")]
pub struct EpisodeStatus {
    pub header: MsgHeader,
    pub episode: u64,
    /// `episode_state` value.
    pub state: u32,
    pub scenario: u32,
    pub steps_done: u32,
    /// Success flags (0 / 1) as defined in docs/expert_and_metrics.md (Metrics), final once
    /// `state` is FINISHED.
    pub reach: u8,
    pub pick: u8,
    pub place: u8,
    pub push: u8,
    /// Commands that arrived after the step they were meant for (realtime mode).
    pub late_commands: u32,
    /// Steps for which no command arrived at all.
    pub missing_commands: u32,
    /// Commands that failed validation and were not applied.
    pub rejected_commands: u32,
    /// Horizontal distance of the task object to its pad at the last step, m.
    pub final_obj_goal_dist: f32,
}

/// Controller life cycle.
pub mod controller_state {
    /// Set up, waiting for a task.
    pub const IDLE: u32 = 1;
    pub const RUNNING: u32 = 2;
    /// Latched safe stop (overrun policy `safe-stop`); cleared by the next task.
    pub const STOPPED: u32 = 3;
    /// Shutting down after SIGINT / SIGTERM.
    pub const SHUTDOWN: u32 = 4;
}

/// Real-time resources the operating system granted the controller (bits).
pub mod granted {
    pub const MLOCKALL: u32 = 1 << 0;
    pub const SCHED_FIFO: u32 = 1 << 1;
    pub const AFFINITY: u32 = 1 << 2;
}

/// Controller heartbeat and counters, controller -> robot and monitors.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("geeco::ControllerStatus@2")]
pub struct ControllerStatus {
    pub header: MsgHeader,
    pub episode: u64,
    pub ticks: u64,
    pub deadline_misses: u64,
    pub rejected_frames: u64,
    pub stale_frames: u64,
    /// `controller_state` value.
    pub state: u32,
    /// `granted` bits.
    pub granted: u32,
    /// SCHED_FIFO priority in force, 0 if none.
    pub priority: i32,
    /// CPU the real-time thread is pinned to, -1 if none.
    pub cpu: i32,
    /// Model resolution, so the robot can check it renders what the controller expects.
    pub res: u16,
    /// The model's camera [`View`] (`View as u16`), for the same check.
    pub view: u16,
    pub _pad1: u32,
}

/// Why a received message was not used. `Copy` and allocation-free: it is produced on the tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    BadMagic {
        found: u32,
    },
    BadVersion {
        found: u16,
    },
    WrongKind {
        found: u16,
        expected: u16,
    },
    BadResolution {
        found: u16,
        expected: u16,
    },
    NonFiniteJoints,
    NonFiniteCommand,
    CommandOutOfRange,
    BadGripper {
        found: i32,
    },
    UnknownScenario {
        found: u32,
    },
    /// The same sequence number as the previous message.
    RepeatedSeq {
        seq: u64,
    },
    /// A sequence number lower than the previous one.
    OutOfOrderSeq {
        seq: u64,
        last: u64,
    },
    /// A frame of another episode than the current task's.
    WrongEpisode {
        found: u64,
        expected: u64,
    },
    /// A frame arrived while no task is active.
    NoTask,
    /// A command answering another frame than the one the robot waits for.
    WrongSeq {
        found: u64,
        expected: u64,
    },
    /// A task for the episode that is already running.
    RunningEpisode {
        episode: u64,
    },
    /// A frame whose capture stamp lies after its arrival.
    FutureCapture {
        ahead_ns: u64,
    },
    /// A frame captured sooner after the previous accepted one than the loop allows.
    TooSoon {
        gap_ns: u64,
    },
}

impl Rejection {
    /// Stable short name, used as a counter key in reports.
    pub const fn name(&self) -> &'static str {
        match self {
            Rejection::BadMagic { .. } => "bad_magic",
            Rejection::BadVersion { .. } => "bad_version",
            Rejection::WrongKind { .. } => "wrong_kind",
            Rejection::BadResolution { .. } => "bad_resolution",
            Rejection::NonFiniteJoints => "non_finite_joints",
            Rejection::NonFiniteCommand => "non_finite_command",
            Rejection::CommandOutOfRange => "command_out_of_range",
            Rejection::BadGripper { .. } => "bad_gripper",
            Rejection::UnknownScenario { .. } => "unknown_scenario",
            Rejection::RepeatedSeq { .. } => "repeated_seq",
            Rejection::OutOfOrderSeq { .. } => "out_of_order_seq",
            Rejection::WrongEpisode { .. } => "wrong_episode",
            Rejection::NoTask => "no_task",
            Rejection::WrongSeq { .. } => "wrong_seq",
            Rejection::RunningEpisode { .. } => "running_episode",
            Rejection::FutureCapture { .. } => "future_capture",
            Rejection::TooSoon { .. } => "too_soon",
        }
    }

    /// Number of distinct variants, for fixed-size counter arrays.
    pub const COUNT: usize = 17;

    /// Dense index in `0..COUNT`.
    pub const fn index(&self) -> usize {
        match self {
            Rejection::BadMagic { .. } => 0,
            Rejection::BadVersion { .. } => 1,
            Rejection::WrongKind { .. } => 2,
            Rejection::BadResolution { .. } => 3,
            Rejection::NonFiniteJoints => 4,
            Rejection::NonFiniteCommand => 5,
            Rejection::CommandOutOfRange => 6,
            Rejection::BadGripper { .. } => 7,
            Rejection::UnknownScenario { .. } => 8,
            Rejection::RepeatedSeq { .. } => 9,
            Rejection::OutOfOrderSeq { .. } => 10,
            Rejection::WrongEpisode { .. } => 11,
            Rejection::NoTask => 12,
            Rejection::WrongSeq { .. } => 13,
            Rejection::RunningEpisode { .. } => 14,
            Rejection::FutureCapture { .. } => 15,
            Rejection::TooSoon { .. } => 16,
        }
    }

    /// Names in index order.
    pub const NAMES: [&'static str; Rejection::COUNT] = [
        "bad_magic",
        "bad_version",
        "wrong_kind",
        "bad_resolution",
        "non_finite_joints",
        "non_finite_command",
        "command_out_of_range",
        "bad_gripper",
        "unknown_scenario",
        "repeated_seq",
        "out_of_order_seq",
        "wrong_episode",
        "no_task",
        "wrong_seq",
        "running_episode",
        "future_capture",
        "too_soon",
    ];
}

impl fmt::Display for Rejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Rejection::BadMagic { found } => {
                write!(f, "bad magic 0x{found:08x}, expected 0x{MAGIC:08x}")
            }
            Rejection::BadVersion { found } => {
                write!(f, "message layout version {found}, expected {VERSION}")
            }
            Rejection::WrongKind { found, expected } => {
                write!(f, "message kind {found}, expected {expected}")
            }
            Rejection::BadResolution { found, expected } => {
                write!(
                    f,
                    "frame resolution {found} px, the model expects {expected} px"
                )
            }
            Rejection::NonFiniteJoints => f.write_str("joint angles contain NaN or infinity"),
            Rejection::NonFiniteCommand => f.write_str("command contains NaN or infinity"),
            Rejection::CommandOutOfRange => f.write_str("command outside [-1, 1]"),
            Rejection::BadGripper { found } => {
                write!(f, "gripper value {found}, expected -1, 0 or 1")
            }
            Rejection::UnknownScenario { found } => write!(f, "unknown scenario id {found}"),
            Rejection::RepeatedSeq { seq } => write!(f, "repeated sequence number {seq}"),
            Rejection::OutOfOrderSeq { seq, last } => {
                write!(f, "sequence number {seq} after {last} (out of order)")
            }
            Rejection::WrongEpisode { found, expected } => {
                write!(
                    f,
                    "frame of episode {found} while running episode {expected}"
                )
            }
            Rejection::NoTask => f.write_str("frame while no task is active"),
            Rejection::WrongSeq { found, expected } => {
                write!(
                    f,
                    "command answers frame {found}, expected frame {expected}"
                )
            }
            Rejection::RunningEpisode { episode } => {
                write!(f, "a task for episode {episode}, which is already running")
            }
            Rejection::TooSoon { gap_ns } => write!(
                f,
                "frame captured {:.3} ms after the last accepted one: more frames than loop.min_frame_interval_ms allows",
                gap_ns as f64 / 1e6
            ),
            Rejection::FutureCapture { ahead_ns } => write!(
                f,
                "frame captured {:.3} ms after it arrived (clock or stamp wrong)",
                ahead_ns as f64 / 1e6
            ),
        }
    }
}

/// Tracks one publisher's sequence numbers: rejects repeats and reordering, counts gaps.
#[derive(Debug, Clone, Copy, Default)]
pub struct SeqTracker {
    last: Option<u64>,
    /// Messages skipped (sequence numbers never seen), e.g. overwritten in a full buffer.
    pub gaps: u64,
}

impl SeqTracker {
    /// Accepts `seq` if it is newer than the last accepted one.
    pub fn accept(&mut self, seq: u64) -> Result<(), Rejection> {
        match self.last {
            Some(last) if seq == last => Err(Rejection::RepeatedSeq { seq }),
            Some(last) if seq < last => Err(Rejection::OutOfOrderSeq { seq, last }),
            Some(last) => {
                // Saturating: one corrupt, huge number must not wrap the count.
                self.gaps = self.gaps.saturating_add(seq - last - 1);
                self.last = Some(seq);
                Ok(())
            }
            None => {
                self.last = Some(seq);
                Ok(())
            }
        }
    }

    /// The last accepted sequence number (None: none yet).
    pub fn last(&self) -> Option<u64> {
        self.last
    }

    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, offset_of, size_of};

    #[test]
    fn layouts_are_fixed() {
        assert_eq!(size_of::<MsgHeader>(), 24);
        assert_eq!(align_of::<MsgHeader>(), 8);
        assert_eq!(offset_of!(Observation, joints), 48);
        assert_eq!(offset_of!(Observation, rgb), 80);
        assert_eq!(size_of::<Observation>(), 80 + MAX_RGB_BYTES);
        assert_eq!(offset_of!(Command, compute_ns), 104);
        assert_eq!(size_of::<Command>(), 112);
        assert_eq!(offset_of!(Task, target_rgb), 56);
        assert_eq!(size_of::<Task>(), 56 + MAX_RGB_BYTES);
        assert_eq!(size_of::<EpisodeStatus>(), 64);
        assert_eq!(offset_of!(ControllerStatus, view), 82);
        assert_eq!(size_of::<ControllerStatus>(), 88);
        for align in [
            align_of::<Observation>(),
            align_of::<Command>(),
            align_of::<Task>(),
            align_of::<EpisodeStatus>(),
            align_of::<ControllerStatus>(),
        ] {
            assert_eq!(align, 8);
        }
    }

    fn observation() -> Box<Observation> {
        // SAFETY: every field is an integer, float or array of them; all-zero is valid.
        let mut obs: Box<Observation> = unsafe { Box::new_zeroed().assume_init() };
        obs.header = MsgHeader::new(KIND_OBSERVATION, 1, 0);
        obs.res = 64;
        obs
    }

    #[test]
    fn views_round_trip_by_name_and_number_and_zero_is_the_paper_view() {
        for v in View::ALL {
            assert_eq!(View::from_name(v.name()), Some(v));
            assert_eq!(View::from_u16(v as u16), Some(v));
        }
        assert_eq!(View::from_u16(0), Some(View::Paper));
        assert_eq!(View::from_u16(2), None);
        assert_eq!(View::from_name("zoom"), None);
    }

    #[test]
    fn valid_observation_passes() {
        assert_eq!(observation().validate(64), Ok(()));
    }

    #[test]
    fn wrong_version_magic_kind_and_resolution_are_rejected() {
        let mut obs = observation();
        obs.header.version = VERSION + 1;
        assert_eq!(
            obs.validate(64),
            Err(Rejection::BadVersion { found: VERSION + 1 })
        );
        let mut obs = observation();
        obs.header.magic = 0xdead_beef;
        assert_eq!(
            obs.validate(64),
            Err(Rejection::BadMagic { found: 0xdead_beef })
        );
        let mut obs = observation();
        obs.header.kind = KIND_TASK;
        assert!(matches!(obs.validate(64), Err(Rejection::WrongKind { .. })));
        let obs = observation();
        assert_eq!(
            obs.validate(128),
            Err(Rejection::BadResolution {
                found: 64,
                expected: 128
            })
        );
    }

    #[test]
    fn nan_joints_are_rejected() {
        let mut obs = observation();
        obs.joints[3] = f32::NAN;
        assert_eq!(obs.validate(64), Err(Rejection::NonFiniteJoints));
        obs.joints[3] = f32::INFINITY;
        assert_eq!(obs.validate(64), Err(Rejection::NonFiniteJoints));
    }

    #[test]
    fn seq_tracker_rejects_repeats_and_reordering_and_counts_gaps() {
        let mut t = SeqTracker::default();
        assert_eq!(t.accept(5), Ok(()));
        assert_eq!(t.accept(5), Err(Rejection::RepeatedSeq { seq: 5 }));
        assert_eq!(
            t.accept(3),
            Err(Rejection::OutOfOrderSeq { seq: 3, last: 5 })
        );
        assert_eq!(t.accept(8), Ok(()));
        assert_eq!(t.gaps, 2);
    }

    #[test]
    fn command_validation() {
        let mut c = Command {
            header: MsgHeader::new(KIND_COMMAND, 1, 0),
            episode: 1,
            answers_seq: 1,
            obs_capture_ns: 0,
            obs_receive_ns: 0,
            step: 0,
            flags: 0,
            dee: [0.5, -1.0, 1.0],
            gripper: -1,
            aux_ee: [0.0; 3],
            aux_obj: [0.0; 3],
            compute_ns: 0,
        };
        assert_eq!(c.validate(), Ok(()));
        c.dee[0] = f32::NAN;
        assert_eq!(c.validate(), Err(Rejection::NonFiniteCommand));
        c.dee[0] = 1.5;
        assert_eq!(c.validate(), Err(Rejection::CommandOutOfRange));
        c.dee[0] = 0.0;
        c.gripper = 2;
        assert_eq!(c.validate(), Err(Rejection::BadGripper { found: 2 }));
    }

    #[test]
    fn rejection_names_match_indices() {
        let all = [
            Rejection::BadMagic { found: 0 },
            Rejection::BadVersion { found: 0 },
            Rejection::WrongKind {
                found: 0,
                expected: 0,
            },
            Rejection::BadResolution {
                found: 0,
                expected: 0,
            },
            Rejection::NonFiniteJoints,
            Rejection::NonFiniteCommand,
            Rejection::CommandOutOfRange,
            Rejection::BadGripper { found: 0 },
            Rejection::UnknownScenario { found: 0 },
            Rejection::RepeatedSeq { seq: 0 },
            Rejection::OutOfOrderSeq { seq: 0, last: 0 },
            Rejection::WrongEpisode {
                found: 0,
                expected: 0,
            },
            Rejection::NoTask,
            Rejection::WrongSeq {
                found: 0,
                expected: 0,
            },
        ];
        for (i, r) in all.iter().enumerate() {
            assert_eq!(r.index(), i);
            assert_eq!(Rejection::NAMES[i], r.name());
        }
    }

    #[test]
    fn scenario_names_round_trip() {
        for s in Scenario::ALL {
            assert_eq!(Scenario::from_name(s.name()), Some(s));
            assert_eq!(Scenario::from_u32(s as u32), Some(s));
        }
        assert_eq!(Scenario::from_name("goal3cube3"), None);
    }
}
