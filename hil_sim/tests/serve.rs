//! Serving over iceoryx2 against a scripted stand-in for the controller, in one process.
//!
//! Bounded: every wait has a deadline, so a broken build fails instead of hanging.

use std::thread;
use std::time::{Duration, Instant};

use geeco::clock::mono_ns;
use geeco::ipc::{Bus, ControllerPorts, ServiceNames};
use geeco::msg::{controller_state, episode_state, Command};
use hil_sim::control::Action;
use hil_sim::scenario::{Scenario, View};
use hil_sim::server::{random_specs, serve, Mode, Observer, ServeConfig, ServeSummary};

const RES: usize = 16;
const SEED: u64 = 3;

fn config(instance: &str, mode: Mode, steps: u32) -> ServeConfig {
    ServeConfig {
        scenario: Scenario::Goal2Cube2Pick,
        mode,
        res: Some(RES),
        steps,
        prefix: instance.into(),
        stop_after: Duration::from_millis(100),
        command_timeout: Duration::from_secs(5),
        heartbeat_timeout: Duration::from_secs(5),
        connect_timeout: Some(Duration::from_secs(60)),
    }
}

/// What the stand-in saw.
#[derive(Default, Debug)]
struct Seen {
    task_seed: u64,
    target: Vec<u8>,
    frames: u32,
    finished: Option<(u32, u32, u32, u32)>,
}

fn heartbeat(ports: &mut ControllerPorts, episode: u64) {
    heartbeat_as(ports, episode, View::Paper);
}

fn heartbeat_as(ports: &mut ControllerPorts, episode: u64, view: View) {
    ports
        .status
        .publish_with(|s| {
            s.episode = episode;
            s.state = controller_state::RUNNING;
            s.res = RES as u16;
            s.view = view as u16;
        })
        .unwrap();
}

/// Plays the controller: heartbeats, answers frames with `answer(step, frame seq, cmd)`; returns
/// when the episode's final status arrives or after 60 s.
fn controller(
    instance: &str,
    view: View,
    mut answer: impl FnMut(u32, &mut ControllerPorts, Command),
) -> Seen {
    let bus = Bus::new(&format!("test-ctrl-{}", std::process::id())).unwrap();
    let mut ports = bus.controller_ports(&ServiceNames::new(instance)).unwrap();
    let mut seen = Seen::default();
    let mut episode = 0;
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(60) {
        heartbeat_as(&mut ports, episode, view);
        while let Some(t) = ports.tasks.receive() {
            episode = t.episode;
            seen.task_seed = t.seed;
            seen.target = t.target_pixels().to_vec();
            heartbeat_as(&mut ports, episode, view);
        }
        while let Some(o) = ports.observations.receive() {
            assert_eq!(o.episode, episode);
            assert_eq!(o.pixels().len(), RES * RES * 3);
            assert!(o.joints.iter().all(|j| j.is_finite()));
            seen.frames += 1;
            let cmd = Command {
                header: o.header,
                episode,
                answers_seq: o.header.seq,
                obs_capture_ns: o.capture_ns,
                obs_receive_ns: 0,
                step: o.step,
                flags: 0,
                dee: [0.0, 0.0, 0.3],
                gripper: 0,
                aux_ee: [0.0; 3],
                aux_obj: [0.0; 3],
                compute_ns: 0,
            };
            answer(o.step, &mut ports, cmd);
        }
        while let Some(s) = ports.episode_status.receive() {
            if s.state == episode_state::FINISHED || s.state == episode_state::ABORTED {
                seen.finished = Some((
                    s.steps_done,
                    s.late_commands,
                    s.missing_commands,
                    s.rejected_commands,
                ));
                return seen;
            }
        }
        thread::sleep(Duration::from_micros(300));
    }
    seen
}

fn send(ports: &mut ControllerPorts, cmd: Command) {
    ports
        .commands
        .publish_with(|c| {
            let header = c.header;
            *c = cmd;
            c.header = header;
        })
        .unwrap();
}

fn run(
    cfg: ServeConfig,
    answer: impl FnMut(u32, &mut ControllerPorts, Command),
) -> (ServeSummary, Seen) {
    run_as(cfg, View::Paper, answer)
}

/// [`run`] with a controller whose model sees `view`.
fn run_as(
    cfg: ServeConfig,
    view: View,
    answer: impl FnMut(u32, &mut ControllerPorts, Command),
) -> (ServeSummary, Seen) {
    let (summary, seen, ()) = run_observed(cfg, view, (), answer);
    (summary, seen)
}

/// [`run_as`] with `observer` watching the robot's side; it is handed back at the end.
fn run_observed<O: Observer + Send + 'static>(
    cfg: ServeConfig,
    view: View,
    mut observer: O,
    answer: impl FnMut(u32, &mut ControllerPorts, Command),
) -> (ServeSummary, Seen, O) {
    let instance = cfg.prefix.clone();
    let server = thread::spawn(move || {
        let served = serve(&cfg, &random_specs(cfg.scenario, SEED, 1), &mut observer);
        assert!(served.error.is_none(), "{:?}", served.error);
        (served.summary, observer)
    });
    let seen = controller(&instance, view, answer);
    let (summary, observer) = server.join().unwrap();
    (summary, seen, observer)
}

/// The action the robot applied at every step.
#[derive(Default)]
struct Applied(Vec<Action>);

impl Observer for Applied {
    fn execute(&mut self, commanded: Action) -> Action {
        self.0.push(commanded);
        commanded
    }
}

#[test]
fn lockstep_applies_valid_commands_and_rejects_bad_ones() {
    let instance = format!("hil_sim_test_lockstep_{}", std::process::id());
    let (summary, seen) = run(config(&instance, Mode::Lockstep, 20), |step, ports, cmd| {
        if step == 3 {
            send(
                ports,
                Command {
                    dee: [f32::NAN, 0.0, 0.0],
                    ..cmd
                },
            );
        }
        if step == 5 {
            send(
                ports,
                Command {
                    answers_seq: cmd.answers_seq + 1,
                    ..cmd
                },
            );
            send(
                ports,
                Command {
                    episode: cmd.episode + 1,
                    ..cmd
                },
            );
        }
        if step == 7 {
            send(
                ports,
                Command {
                    dee: [0.0, 1.5, 0.0],
                    ..cmd
                },
            );
            send(ports, Command { gripper: 3, ..cmd });
        }
        send(ports, cmd);
    });
    let e = &summary.episodes[0];
    assert!(!e.aborted);
    assert_eq!(e.steps_done, 20);
    assert_eq!(e.rejected, 5);
    assert_eq!((e.late, e.missing), (0, 0));
    assert_eq!(seen.frames, 20);
    assert_eq!(seen.finished, Some((20, 0, 0, 5)));

    // The task's target image is the last frame of the expert's demonstration of the episode.
    let spec = hil_sim::layout::EpisodeSpec::from_seed(
        Scenario::Goal2Cube2Pick,
        hil_sim::rng::derive_seed(SEED, &[0]),
    );
    assert_eq!(seen.task_seed, spec.seed);
    let mut sim = hil_sim::sim::Sim::new(spec.scenario).unwrap();
    let mut cam = hil_sim::camera::Camera::new(&sim, RES).unwrap();
    let (demo, _) = hil_sim::recorder::record_episode(
        &mut sim,
        &mut cam,
        &spec,
        100,
        hil_sim::noise::ActionNoise::NONE,
        hil_sim::expert::PushFinish::Hold,
    )
    .unwrap();
    assert_eq!(seen.target, demo.rgb[99 * RES * RES * 3..].to_vec());
}

#[test]
fn realtime_counts_missing_commands_and_stops_the_arm() {
    let instance = format!("hil_sim_test_realtime_{}", std::process::id());
    // The controller answers the first 5 frames only.
    let (summary, seen) = run(config(&instance, Mode::Realtime, 25), |step, ports, cmd| {
        if step < 5 {
            send(ports, cmd);
        }
    });
    let e = &summary.episodes[0];
    assert!(!e.aborted);
    assert_eq!(e.steps_done, 25);
    assert!(e.missing >= 20, "{e:?}");
    assert!(e.stopped_steps > 0, "{e:?}");
    assert_eq!(e.rejected, 0);
    assert_eq!(seen.frames, 25);
}

/// A stalled controller's late answer to an old frame must not start a stopped arm again: the
/// robot holds a command only until the frame it answers is `stop_after` old.
#[test]
fn realtime_a_late_answer_to_an_old_frame_does_not_restart_the_arm() {
    let instance = format!("hil_sim_test_late_old_{}", std::process::id());
    let cfg = config(&instance, Mode::Realtime, 25);
    let stale_ns = 2 * cfg.stop_after.as_nanos() as u64;
    let (mut kept, mut late_sent_at) = (None::<Command>, None);
    let (summary, _, applied) =
        run_observed(cfg, View::Paper, Applied::default(), |step, ports, cmd| {
            if step < 5 {
                send(ports, cmd);
                kept = Some(cmd);
            }
            // From step 15 on, once frame 5 is twice `stop_after` old (a loaded host may run
            // missed ticks back to back), its answer arrives: a controller that stalled.
            let old = kept.expect("frames 0-4 answered");
            if step >= 15 && late_sent_at.is_none() && mono_ns() - old.obs_capture_ns > stale_ns {
                send(ports, old);
                late_sent_at = Some(step as usize);
            }
        });
    let e = &summary.episodes[0];
    assert_eq!(e.steps_done, 25);
    let sent = late_sent_at.expect("the late answer was sent before the episode ended");
    assert!(e.late >= 1, "{e:?}");
    // The answered frame is older than `stop_after`, so from the step the answer comes on
    // the arm stands still. Before, the late answer restarted the hold there (measured: 3-4
    // steps moved again). Asserted per step rather than on the missing-step counts, which a
    // loaded machine also moves by answering steps 0-4 late.
    assert_eq!(applied.0.len(), 25);
    let moved_after: Vec<usize> = (sent..applied.0.len())
        .filter(|&t| applied.0[t].delta != [0.0; 3])
        .collect();
    assert!(
        moved_after.is_empty(),
        "the late answer (sent at step {sent}) moved the arm again at steps {moved_after:?}, {e:?}"
    );
}

/// The robot builds its scene with the camera view the controller announces: the same
/// episode's target differs between the two views, and the summary names the one served.
#[test]
fn the_scene_shows_the_view_the_controller_announces() {
    let serve_as = |view: View| {
        let instance = format!("hil_sim_test_view_{}_{}", view.name(), std::process::id());
        run_as(
            config(&instance, Mode::Lockstep, 3),
            view,
            |_, ports, cmd| send(ports, cmd),
        )
    };
    let (paper, p) = serve_as(View::Paper);
    let (close, w) = serve_as(View::Workspace);
    assert_eq!((paper.view, close.view), (View::Paper, View::Workspace));
    assert_eq!(p.task_seed, w.task_seed, "the same episode");
    assert_ne!(p.target, w.target, "another picture of it");
}

/// A controller that changes its view mid-run (another model behind the same service) ends
/// the run with an error that names both views, rather than frames the model was not trained
/// on.
#[test]
fn a_controller_that_changes_its_view_ends_the_run() {
    let instance = format!("hil_sim_test_view_change_{}", std::process::id());
    let cfg = config(&instance, Mode::Lockstep, 20);
    let server = thread::spawn(move || serve(&cfg, &random_specs(cfg.scenario, SEED, 1), &mut ()));
    let bus = Bus::new(&format!("test-ctrl-view-{}", std::process::id())).unwrap();
    let mut ports = bus.controller_ports(&ServiceNames::new(&instance)).unwrap();
    let (mut view, start) = (View::Paper, Instant::now());
    while !server.is_finished() && start.elapsed() < Duration::from_secs(60) {
        heartbeat_as(&mut ports, 0, view);
        if ports.tasks.receive().is_some() {
            view = View::Workspace;
        }
        thread::sleep(Duration::from_millis(1));
    }
    let error = server
        .join()
        .unwrap()
        .error
        .expect("the change ends the run");
    assert!(
        error.to_string().contains("sees the workspace view")
            && error.to_string().contains("renders the paper view"),
        "{error}"
    );
}

/// A run that ends on an error mid-episode (here the controller falls silent after five
/// commands) still reports that episode, aborted with the steps it ran, and tells the
/// controller it was aborted; the JSON report says the run is not complete and why.
#[test]
fn a_run_broken_off_mid_episode_reports_the_episode_aborted() {
    let instance = format!("hil_sim_test_broken_{}", std::process::id());
    let cfg = ServeConfig {
        heartbeat_timeout: Duration::from_millis(500),
        ..config(&instance, Mode::Lockstep, 50)
    };
    let server = thread::spawn(move || serve(&cfg, &random_specs(cfg.scenario, SEED, 2), &mut ()));
    let bus = Bus::new(&format!("test-ctrl-broken-{}", std::process::id())).unwrap();
    let mut ports = bus.controller_ports(&ServiceNames::new(&instance)).unwrap();
    let (mut episode, mut answered, mut aborted_status) = (0, 0u32, None);
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(60) && aborted_status.is_none() {
        if answered < 5 {
            heartbeat(&mut ports, episode);
        }
        while let Some(t) = ports.tasks.receive() {
            episode = t.episode;
            heartbeat(&mut ports, episode);
        }
        while let Some(o) = ports.observations.receive() {
            if answered < 5 {
                let header = o.header;
                ports
                    .commands
                    .publish_with(|c| {
                        c.episode = episode;
                        c.answers_seq = header.seq;
                        c.step = o.step;
                    })
                    .unwrap();
                answered += 1;
            }
        }
        while let Some(s) = ports.episode_status.receive() {
            if s.state == episode_state::ABORTED {
                aborted_status = Some((s.episode, s.steps_done));
            }
        }
        thread::sleep(Duration::from_micros(300));
    }
    let served = server.join().unwrap();
    let error = served.error.expect("the silence ends the run");
    assert!(error.to_string().contains("no heartbeat"), "{error}");
    assert_eq!(served.summary.episodes.len(), 1);
    let e = &served.summary.episodes[0];
    assert!(e.aborted && e.steps_done == 5, "{e:?}");
    assert_eq!(aborted_status, Some((e.episode, 5)));
    let report = served.summary.report(SEED, 2, Some(&error));
    assert_eq!(report["complete"], false);
    assert!(report["failure"].as_str().unwrap().contains("no heartbeat"));
    assert_eq!(report["requested"], 2);
}

/// The robot side of a too-small `/dev/shm` (see the daemon's test in tests/daemon_ipc.rs):
/// `serve` exits 1 with a message instead of dying of SIGBUS. Needs root for `unshare -m`.
#[test]
fn a_too_small_dev_shm_is_refused_with_a_message() {
    // SAFETY: plain syscall.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("not root: cannot make a private /dev/shm, case not run");
        return;
    }
    let script = format!(
        "mount -t tmpfs -o size=24k tmpfs /dev/shm && exec {} serve --scenario goal2cube2-pick \
         --prefix hil_sim_test_shm_{} --episodes 1 --steps 5",
        env!("CARGO_BIN_EXE_hil_sim"),
        std::process::id()
    );
    let out = std::process::Command::new("unshare")
        .args(["-m", "sh", "-c", &script])
        .output()
        .expect("run unshare");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "no clean exit (signal?): {err}");
    assert!(
        err.contains("/dev/shm has") && err.contains("free"),
        "{err}"
    );
}
