//! How the controller orders tasks (`Controller::start_task`): the robot's next task starts a
//! new episode; the same episode named again is refused while it runs; a restarted robot
//! process (its task sequence begun again at 1, published later than the last task) is served
//! even when it names the running episode; a stale replay of an old first task is refused and
//! changes nothing. The daemon-level restart is tested end to end in `daemon_ipc.rs`.

use std::path::Path;

use geeco::controller::{Controller, TaskStart};
use geeco::msg::{MsgHeader, Observation, Rejection, Task, KIND_OBSERVATION, KIND_TASK};
use geeco::policy::Policy;

fn zeroed<T>() -> Box<T> {
    // SAFETY: only used for the plain-data message types, for which all-zero is valid.
    unsafe { Box::<T>::new_zeroed().assume_init() }
}

fn controller() -> Controller {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tiny_geeco-f.onnx");
    Controller::new(Policy::load(&path).expect("load the test model"))
}

fn task(ctl: &Controller, seq: u64, publish_ns: u64, episode: u64) -> Box<Task> {
    let mut t: Box<Task> = zeroed();
    t.header = MsgHeader::new(KIND_TASK, seq, publish_ns);
    t.episode = episode;
    t.res = ctl.res();
    t.steps = 200;
    t.target_pixels_mut().fill(90);
    t
}

/// Frame `seq` of `episode`, captured at `capture_ns`; accepted or the reason.
fn frame(ctl: &mut Controller, episode: u64, seq: u64, capture_ns: u64) -> Result<(), Rejection> {
    let mut obs: Box<Observation> = zeroed();
    obs.header = MsgHeader::new(KIND_OBSERVATION, seq, capture_ns);
    obs.episode = episode;
    obs.res = ctl.res();
    obs.capture_ns = capture_ns;
    ctl.accept(&obs, capture_ns).map(|_| ())
}

const FRAME_NS: u64 = 40_000_000;

#[test]
fn the_next_task_starts_and_the_running_episode_is_not_started_twice() {
    let mut ctl = controller();
    assert_eq!(ctl.start_task(&task(&ctl, 1, 10, 100)), Ok(TaskStart::Next));
    assert_eq!(
        ctl.start_task(&task(&ctl, 2, 20, 100)),
        Err(Rejection::RunningEpisode { episode: 100 })
    );
    assert_eq!(ctl.start_task(&task(&ctl, 3, 30, 101)), Ok(TaskStart::Next));
}

#[test]
fn a_daemon_started_after_the_robot_takes_its_first_task_whatever_its_number() {
    let mut ctl = controller();
    assert_eq!(ctl.start_task(&task(&ctl, 7, 10, 100)), Ok(TaskStart::Next));
}

#[test]
fn a_restarted_robot_is_served_even_naming_the_running_episode() {
    let mut ctl = controller();
    ctl.start_task(&task(&ctl, 1, 10, 100)).unwrap();
    ctl.start_task(&task(&ctl, 2, 20, 101)).unwrap();
    frame(&mut ctl, 101, 1, FRAME_NS).unwrap();
    frame(&mut ctl, 101, 2, 2 * FRAME_NS).unwrap();
    // The new process numbers its tasks and frames from 1 again.
    assert_eq!(
        ctl.start_task(&task(&ctl, 1, 3 * FRAME_NS, 101)),
        Ok(TaskStart::RobotRestarted)
    );
    assert_eq!(frame(&mut ctl, 101, 1, 4 * FRAME_NS), Ok(()));
    // Its next task is its own task 2, not a repeat of the old process's.
    assert_eq!(
        ctl.start_task(&task(&ctl, 2, 5 * FRAME_NS, 102)),
        Ok(TaskStart::Next)
    );
}

#[test]
fn a_stale_replay_of_a_first_task_is_refused_and_changes_nothing() {
    let mut ctl = controller();
    ctl.start_task(&task(&ctl, 1, 10, 100)).unwrap();
    ctl.start_task(&task(&ctl, 2, 20, 101)).unwrap();
    frame(&mut ctl, 101, 1, FRAME_NS).unwrap();
    // The old first task again, as published then: not a restart.
    assert_eq!(
        ctl.start_task(&task(&ctl, 1, 10, 100)),
        Err(Rejection::OutOfOrderSeq { seq: 1, last: 2 })
    );
    assert_eq!(
        ctl.start_task(&task(&ctl, 1, 10, 101)),
        Err(Rejection::RunningEpisode { episode: 101 })
    );
    // Episode 101 runs on: its frame sequence was not begun again.
    assert_eq!(
        frame(&mut ctl, 101, 1, 2 * FRAME_NS),
        Err(Rejection::RepeatedSeq { seq: 1 })
    );
    assert_eq!(frame(&mut ctl, 101, 2, 3 * FRAME_NS), Ok(()));
}
