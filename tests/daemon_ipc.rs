//! Two processes over iceoryx2: this test plays the robot, the real `geeco run` daemon (with
//! the tiny test model) is the controller. Good frames must be answered by a command naming
//! their sequence number; every kind of bad frame must be counted and never answered, and the
//! loop must keep running after each. SIGTERM must produce a hold command and the report.
//!
//! Service names carry the test's process id and name, so tests run in parallel.

use std::path::{Path, PathBuf};
use std::process::{Child, Command as Proc, Stdio};
use std::time::{Duration, Instant};

use geeco::clock::mono_ns;
use geeco::ipc::{Bus, RobotPorts, ServiceNames};
use geeco::msg::{
    cmd_flags, controller_state, Command, MsgHeader, Observation, Scenario, View, KIND_OBSERVATION,
    MAGIC, VERSION,
};

const RES: u16 = 16;
const EPISODE: u64 = 7;

/// Kills the daemon if the test fails half-way, so no process outlives the test.
struct Daemon {
    child: Child,
    log: PathBuf,
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Daemon {
    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// SIGTERM, then the JSON report the daemon writes into `dir` on its way out.
    fn terminate_and_read_report(&self, dir: &Path) -> serde_json::Value {
        // SAFETY: plain syscall on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let report_path = dir.join("report.json");
        wait_for(Duration::from_secs(20), || {
            serde_json::from_str(&std::fs::read_to_string(&report_path).ok()?).ok()
        })
        .unwrap_or_else(|| panic!("no report; log:\n{}", self.log_text()))
    }
}

fn workdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("geeco-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Generous deadlines: the loop never overruns.
const LOCKSTEP_LOOP: &str =
    "period_ms = 1000.0\ndeadline_ms = 1000.0\nmax_frame_age_ms = 1000.0\npoll_us = 100\n";

fn tiny_model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tiny_geeco-f.onnx")
}

fn start_daemon(dir: &Path, prefix: &str, loop_cfg: &str) -> Daemon {
    start_daemon_with(dir, prefix, loop_cfg, &tiny_model())
}

fn start_daemon_with(dir: &Path, prefix: &str, loop_cfg: &str, model: &Path) -> Daemon {
    let cfg = dir.join("daemon.toml");
    std::fs::write(
        &cfg,
        format!(
            "[loop]\n{loop_cfg}\
             [rt]\nmlockall = false\npriority = 0\ncpu = -1\n\
             [model]\npath = \"{}\"\n[ipc]\nprefix = \"{prefix}\"\n[telemetry]\nreport = \"{}\"\n",
            model.display(),
            dir.join("report.json").display()
        ),
    )
    .unwrap();
    let log = dir.join("daemon.log");
    let child = Proc::new(env!("CARGO_BIN_EXE_geeco"))
        .args(["run", "--config"])
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .expect("spawn geeco run");
    Daemon { child, log }
}

/// Polls `f` until it returns `Some` or `timeout` passes (the watchdog of every wait here).
fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Some(v) = f() {
            return Some(v);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    None
}

fn wait_state(ports: &RobotPorts, state: u32, daemon: &Daemon) {
    wait_for(Duration::from_secs(60), || {
        let s = ports.controller_status.receive()?;
        // Every heartbeat names the model's resolution and camera view (the tiny model's:
        // the paper's), which the robot checks against what it renders.
        assert_eq!((s.res, s.view), (RES, View::Paper as u16));
        (s.state == state).then_some(())
    })
    .unwrap_or_else(|| {
        panic!(
            "daemon never reached state {state}; log:\n{}",
            daemon.log_text()
        )
    });
}

fn fill_frame(o: &mut Observation, step: u32) {
    o.episode = EPISODE;
    o.capture_ns = mono_ns();
    o.step = step;
    o.res = RES;
    o.joints = [0.1 * step as f32; 7];
    for (i, p) in o.pixels_mut().iter_mut().enumerate() {
        *p = ((i as u32 * 7 + step * 13) % 251) as u8;
    }
}

fn send_task(ports: &mut RobotPorts) {
    send_task_for(ports, EPISODE);
}

fn send_task_for(ports: &mut RobotPorts, episode: u64) {
    ports
        .tasks
        .publish_with(|t| {
            t.episode = episode;
            t.seed = 1;
            t.scenario = Scenario::Goal2Cube2Pick as u32;
            t.steps = 200;
            t.res = RES;
            t.target_pixels_mut().fill(128);
        })
        .unwrap();
}

fn next_command(ports: &RobotPorts, timeout: Duration) -> Option<Command> {
    wait_for(timeout, || ports.commands.receive().map(|s| *s))
}

/// A daemon started with `loop_cfg`, a robot on its bus, and a task under way: the common start
/// of the tests that drive frames. Bind every field: the bus must outlive the ports.
struct Running {
    dir: PathBuf,
    daemon: Daemon,
    ports: RobotPorts,
    bus: Bus,
}

fn start_running(name: &str, loop_cfg: &str) -> Running {
    start_running_with(name, loop_cfg, &tiny_model())
}

fn start_running_with(name: &str, loop_cfg: &str, model: &Path) -> Running {
    let prefix = format!("geeco-test-{}-{name}", std::process::id());
    let dir = workdir(name);
    let bus = Bus::new(&format!("robot-{name}-{}", std::process::id())).unwrap();
    let mut ports = bus.robot_ports(&ServiceNames::new(&prefix)).unwrap();
    let daemon = start_daemon_with(&dir, &prefix, loop_cfg, model);
    wait_state(&ports, controller_state::IDLE, &daemon);
    send_task(&mut ports);
    wait_state(&ports, controller_state::RUNNING, &daemon);
    Running {
        dir,
        daemon,
        ports,
        bus,
    }
}

#[test]
fn daemon_answers_good_frames_and_rejects_bad_ones_across_processes() {
    let Running {
        dir,
        daemon,
        mut ports,
        bus: _bus,
    } = start_running("ipc", LOCKSTEP_LOOP);

    let mut step = 0u32;
    let mut good = |ports: &mut RobotPorts| {
        let seq = ports
            .observations
            .publish_with(|o| fill_frame(o, step))
            .unwrap();
        step += 1;
        let cmd = next_command(ports, Duration::from_secs(20))
            .unwrap_or_else(|| panic!("no command for frame {seq}; log:\n{}", daemon.log_text()));
        assert_eq!(cmd.answers_seq, seq);
        assert_eq!(cmd.episode, EPISODE);
        assert_eq!(
            cmd.validate(),
            Ok(()),
            "the daemon sent an invalid command {cmd:?}"
        );
        assert_eq!(cmd.flags, 0);
        seq
    };
    for _ in 0..5 {
        good(&mut ports);
    }

    // Each bad frame: no command may answer it, and the next good frame is still answered.
    type Forge = fn(&mut Observation, u64);
    let bad: [(&str, Forge); 8] = [
        ("bad_magic", |o, seq| {
            fill_frame(o, 99);
            o.header = MsgHeader {
                magic: 0x1234_5678,
                ..MsgHeader::new(KIND_OBSERVATION, seq + 1, 0)
            };
        }),
        ("bad_version", |o, seq| {
            fill_frame(o, 99);
            o.header = MsgHeader {
                version: VERSION + 1,
                ..MsgHeader::new(KIND_OBSERVATION, seq + 1, 0)
            };
        }),
        ("bad_resolution", |o, seq| {
            fill_frame(o, 99);
            o.res = 64;
            o.header = MsgHeader::new(KIND_OBSERVATION, seq + 1, 0);
        }),
        ("non_finite_joints", |o, seq| {
            fill_frame(o, 99);
            o.joints[2] = f32::NAN;
            o.header = MsgHeader::new(KIND_OBSERVATION, seq + 1, 0);
        }),
        ("repeated_seq", |o, seq| {
            fill_frame(o, 99);
            o.header = MsgHeader::new(KIND_OBSERVATION, seq, 0);
        }),
        ("out_of_order_seq", |o, seq| {
            fill_frame(o, 99);
            o.header = MsgHeader::new(KIND_OBSERVATION, seq - 2, 0);
        }),
        ("wrong_episode", |o, seq| {
            fill_frame(o, 99);
            o.episode = EPISODE + 1;
            o.header = MsgHeader::new(KIND_OBSERVATION, seq + 1, 0);
        }),
        // Stamped 10 s in the future: never stale, latency unmeasurable.
        ("future_capture", |o, seq| {
            fill_frame(o, 99);
            o.capture_ns = mono_ns() + 10_000_000_000;
            o.header = MsgHeader::new(KIND_OBSERVATION, seq + 1, 0);
        }),
    ];
    for (name, forge) in bad {
        let last = ports.observations.last_seq();
        ports
            .observations
            .publish_forged(|o| forge(o, last))
            .unwrap();
        if let Some(cmd) = next_command(&ports, Duration::from_millis(300)) {
            panic!("{name}: the daemon answered a bad frame with {cmd:?}");
        }
        // The publisher's own counter is still `last`, so the next good frame is `last + 1`.
        good(&mut ports);
    }
    assert_eq!(MAGIC, u32::from_le_bytes(*b"GECO"));

    // SIGTERM: the daemon finishes, sends a stop (zero motion) and writes its report.
    let report = daemon.terminate_and_read_report(&dir);
    let stop = next_command(&ports, Duration::from_secs(20)).expect("no stop command on shutdown");
    assert_eq!(stop.dee, [0.0; 3]);
    assert_eq!(stop.flags, cmd_flags::SAFE_STOP);
    assert_eq!(report["ticks"], 13, "{report:#}");
    let rejected = &report["counters"]["rejected_frames"];
    for (name, _) in bad {
        assert_eq!(rejected[name], 1, "{name} not counted once: {rejected}");
    }
    assert!(report["latency_ms"]["p50"].as_f64().unwrap() > 0.0);
    // Each faulting tick is itemised, and the items add up to the counts. (Run as root the
    // daemon gets mlockall and usually no tick faults, and then this holds trivially.)
    let faulting = &report["faulting_ticks"];
    let mem = &report["tick_memory"];
    let items = faulting["recorded"]
        .as_array()
        .expect("faulting_ticks.recorded");
    let sum = |k: &str| items.iter().map(|f| f[k].as_u64().unwrap()).sum::<u64>();
    assert_eq!(faulting["unrecorded"], 0, "{faulting}");
    assert_eq!(
        sum("minor"),
        mem["page_faults_minor"].as_u64().unwrap(),
        "{faulting} {mem}"
    );
    assert_eq!(
        sum("major"),
        mem["page_faults_major"].as_u64().unwrap(),
        "{faulting} {mem}"
    );
    assert!(items
        .iter()
        .all(|f| f["minor"].as_u64().unwrap() + f["major"].as_u64().unwrap() > 0));
    let log = daemon.log_text();
    assert!(
        log.contains("repeated sequence number") && log.contains("NaN"),
        "reasons not logged:\n{log}"
    );
    drop(daemon);
    let _ = std::fs::remove_dir_all(&dir);
}

/// What came back from a daemon whose every tick missed: commands, heartbeat states, report.
struct OverrunRun {
    cmds: Vec<Command>,
    states: Vec<u32>,
    report: serde_json::Value,
    log: String,
}

/// Starts a daemon whose deadline every tick misses (1 us), sends a task and `frames` frames,
/// and returns what came back (waiting up to `wait` for each command).
fn overrun_run(name: &str, policy: &str, frames: u32, wait: Duration) -> OverrunRun {
    let loop_cfg = format!(
        "period_ms = 40.0\ndeadline_ms = 0.001\nmax_frame_age_ms = 1000.0\npoll_us = 100\noverrun = \"{policy}\"\n"
    );
    let Running {
        dir,
        daemon,
        mut ports,
        bus: _bus,
    } = start_running(name, &loop_cfg);
    let mut cmds = Vec::new();
    for step in 0..frames {
        ports
            .observations
            .publish_with(|o| fill_frame(o, step))
            .unwrap();
        if let Some(c) = next_command(&ports, wait) {
            cmds.push(c);
        }
    }
    let mut states = Vec::new();
    while let Some(s) = ports.controller_status.receive() {
        states.push(s.state);
    }
    let report = daemon.terminate_and_read_report(&dir);
    let log = daemon.log_text();
    drop(daemon);
    let _ = std::fs::remove_dir_all(&dir);
    OverrunRun {
        cmds,
        states,
        report,
        log,
    }
}

#[test]
fn overrun_hold_with_nothing_to_repeat_stops_without_latching() {
    let run = overrun_run("hold", "hold", 4, Duration::from_secs(20));
    assert_eq!(run.cmds.len(), 4, "hold must answer every frame");
    // Nothing was ever sent on time, so there is no move to repeat: every late tick answers
    // zero motion, flagged as a stop, and the stop is not latched (what `hold` repeats when
    // there is something is unit-tested in src/daemon.rs).
    for c in &run.cmds {
        assert_eq!(c.dee, [0.0; 3], "{c:?}");
        assert_eq!(c.flags, cmd_flags::SAFE_STOP | cmd_flags::LATE, "{c:?}");
    }
    assert_eq!(run.report["counters"]["held_commands"], 0);
    assert_eq!(run.report["counters"]["hold_stops"], 4);
    assert!(
        !run.states.contains(&controller_state::STOPPED),
        "hold latched a stop: {:?}",
        run.states
    );
    // Each miss is itemised: the frame, its latency, and the tick's CPU time against its wall
    // time, so an operator can tell a stalled thread from slow work.
    let misses = &run.report["misses"];
    assert_eq!(run.report["deadline_misses"], 4, "{:#}", run.report);
    assert_eq!(misses["unrecorded"], 0);
    let recorded = misses["recorded"].as_array().expect("misses.recorded");
    let seqs: Vec<u64> = recorded
        .iter()
        .map(|m| m["seq"].as_u64().unwrap())
        .collect();
    assert_eq!(seqs, [1, 2, 3, 4], "{misses:#}");
    let pinned = run.report["granted"]["cpu"].as_i64().unwrap() >= 0;
    for (i, m) in recorded.iter().enumerate() {
        let f = |k: &str| m[k].as_f64().unwrap_or_else(|| panic!("{k} in {m}"));
        assert!(f("latency_ms") > 0.001 && f("tick_ms") > 0.0, "{m}");
        // The tick ran the policy: CPU time was spent, and none beyond the wall time (clock
        // granularity aside).
        assert!(f("tick_cpu_ms") > 0.0, "{m}");
        assert!(f("tick_cpu_ms") <= f("tick_ms") + 1.0, "{m}");
        assert!((f("off_cpu_ms") - (f("tick_ms") - f("tick_cpu_ms")).max(0.0)).abs() < 1e-9);
        // Steal time is known where the daemon got its CPU pinned (root), and only there; it
        // is read at the next tick, which the last miss of the run never had.
        let last = i + 1 == recorded.len();
        match (pinned, last) {
            (false, _) | (true, true) => assert!(m["steal_ms"].is_null(), "{m}"),
            (true, false) => assert!(f("steal_ms") >= 0.0, "{m}"),
        }
    }
    assert!(
        run.log.contains("deadline miss on frame 1:") && run.log.contains("on the CPU"),
        "{}",
        run.log
    );
}

#[test]
fn overrun_skip_publishes_nothing() {
    let run = overrun_run("skip", "skip", 4, Duration::from_millis(500));
    assert!(
        run.cmds.is_empty(),
        "skip answered late frames: {:?}",
        run.cmds
    );
}

#[test]
fn overrun_safe_stop_latches_until_the_next_task() {
    let OverrunRun { cmds, states, .. } =
        overrun_run("safestop", "safe-stop", 3, Duration::from_secs(20));
    assert_eq!(cmds.len(), 3);
    assert!(
        cmds.iter()
            .all(|c| c.flags & cmd_flags::SAFE_STOP != 0 && c.dee == [0.0; 3]),
        "{cmds:?}"
    );
    assert_ne!(cmds[0].flags & cmd_flags::LATE, 0);
    // Later frames are answered by the latched stop without running the policy.
    assert_eq!(cmds[2].flags & cmd_flags::LATE, 0);
    assert!(
        states.contains(&controller_state::STOPPED),
        "no STOPPED heartbeat: {states:?}"
    );
}

/// Waits for a heartbeat that names `episode` as the running one.
fn wait_episode(ports: &RobotPorts, episode: u64, daemon: &Daemon) {
    wait_for(Duration::from_secs(60), || {
        let s = ports.controller_status.receive()?;
        (s.state == controller_state::RUNNING && s.episode == episode).then_some(())
    })
    .unwrap_or_else(|| {
        panic!(
            "episode {episode} never started; log:\n{}",
            daemon.log_text()
        )
    });
}

/// A robot process that restarts numbers its messages from 1 again: the live daemon must
/// serve the new robot's first task (before, it was refused as a repeated sequence number),
/// even when it names the episode the old robot was running (a restarted robot may number
/// its episodes afresh). A second task for the running episode from the same robot is
/// refused and changes nothing.
#[test]
fn a_restarted_robot_is_served_and_a_duplicate_task_is_refused() {
    let prefix = format!("geeco-test-{}-restart", std::process::id());
    let dir = workdir("restart");
    let daemon = start_daemon(&dir, &prefix, LOCKSTEP_LOOP);
    let frame_answered = |ports: &mut RobotPorts, episode: u64, step: u32| {
        let seq = ports
            .observations
            .publish_with(|o| {
                fill_frame(o, step);
                o.episode = episode;
            })
            .unwrap();
        let cmd = next_command(ports, Duration::from_secs(20));
        assert_eq!(
            cmd.map(|c| (c.answers_seq, c.episode)),
            Some((seq, episode)),
            "frame {seq} of episode {episode}; log:\n{}",
            daemon.log_text()
        );
    };
    for (robot, episode) in [(1u64, 100u64), (2, 100)] {
        // A fresh bus node and fresh publishers: sequence numbers start at 1 again.
        let bus = Bus::new(&format!("robot{robot}-{}", std::process::id())).unwrap();
        let mut ports = bus.robot_ports(&ServiceNames::new(&prefix)).unwrap();
        wait_for(Duration::from_secs(60), || {
            ports.controller_status.receive().map(|_| ())
        })
        .expect("no heartbeat");
        let t0 = Instant::now();
        send_task_for(&mut ports, episode);
        if robot == 2 {
            // The heartbeat already names episode 100 (robot 1's): wait for the restart itself.
            wait_for(Duration::from_secs(60), || {
                daemon.log_text().contains("restarted robot").then_some(())
            })
            .unwrap_or_else(|| panic!("restart not logged:\n{}", daemon.log_text()));
        }
        wait_episode(&ports, episode, &daemon);
        frame_answered(&mut ports, episode, 0);
        println!(
            "robot {robot}: first task to first command {:.1} ms",
            t0.elapsed().as_secs_f64() * 1e3
        );
        if robot == 1 {
            // The same episode again (sequence number 2): refused, the episode runs on.
            send_task_for(&mut ports, episode);
            frame_answered(&mut ports, episode, 1);
        }
    }
    // The log lines come from the daemon's logger thread, which may not have run yet when
    // robot 2's command arrives (a loaded machine): stop the daemon, whose report is written
    // only after the logger has drained its queue, and read the log after that.
    let report = daemon.terminate_and_read_report(&dir);
    let counters = &report["counters"];
    assert_eq!(counters["episodes"], 2, "{report:#}");
    assert_eq!(counters["rejected_tasks"], 1, "{report:#}");
    assert_eq!(counters["telemetry_dropped"], 0, "{report:#}");
    let log = daemon.log_text();
    assert!(
        log.contains("already running"),
        "duplicate task not refused:\n{log}"
    );
    drop(daemon);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A `/dev/shm` too small for the ports (a private 24 KB tmpfs in a mount namespace of its
/// own) must give a message and exit 1, not kill the daemon with SIGBUS half-way through
/// mapping. Needs root for `unshare -m`; as another user the case cannot be set up and the
/// test says so and passes.
#[test]
fn a_too_small_dev_shm_is_refused_with_a_message() {
    // SAFETY: plain syscall.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("not root: cannot make a private /dev/shm, case not run");
        return;
    }
    let dir = workdir("shm");
    let prefix = format!("geeco-test-{}-shm", std::process::id());
    let daemon = start_daemon(&dir, &prefix, LOCKSTEP_LOOP);
    drop(daemon); // only its config file is wanted
    let script = format!(
        "mount -t tmpfs -o size=24k tmpfs /dev/shm && exec {} run --config {}",
        env!("CARGO_BIN_EXE_geeco"),
        dir.join("daemon.toml").display()
    );
    let out = Proc::new("unshare")
        .args(["-m", "sh", "-c", &script])
        .output()
        .expect("run unshare");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "no clean exit (signal?): {err}");
    assert!(
        err.contains("/dev/shm has") && err.contains("free"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A forged message needs a second publisher on the robot's services; each service takes one
/// publisher only, so a second "robot" on the same prefix is refused while the first lives
/// (it cannot, say, send a FINISHED status that ends the daemon's task). Once the first robot
/// is gone, a new one may open the services: that is a restarted robot.
#[test]
fn a_second_robot_on_the_same_prefix_is_refused_while_the_first_lives() {
    let prefix = format!("geeco-test-{}-forger", std::process::id());
    let robot = Bus::new(&format!("robot-a-{}", std::process::id())).unwrap();
    let ports = robot.robot_ports(&ServiceNames::new(&prefix)).unwrap();
    let forger = Bus::new(&format!("robot-b-{}", std::process::id())).unwrap();
    let err = forger
        .robot_ports(&ServiceNames::new(&prefix))
        .err()
        .expect("a second publisher must be refused");
    assert!(err.to_string().contains("cannot create a port"), "{err}");
    drop(ports);
    assert!(forger.robot_ports(&ServiceNames::new(&prefix)).is_ok());
}

/// A robot that floods the bus (frames 2 ms apart, where the loop expects one every 40 ms)
/// would shrink the K-frame window to a fraction of the time the policy was trained on:
/// with `loop.min_frame_interval_ms`, frames beyond one per that interval (after a burst of
/// two) are refused as `too_soon` and never answered.
#[test]
fn a_frame_flood_is_refused_frame_by_frame() {
    const INTERVAL_NS: u64 = 20_000_000;
    let loop_cfg = "period_ms = 40.0\ndeadline_ms = 40.0\nmax_frame_age_ms = 1000.0\n\
                    poll_us = 100\nmin_frame_interval_ms = 20.0\n";
    let Running {
        dir,
        daemon,
        mut ports,
        bus: _bus,
    } = start_running("flood", loop_cfg);
    // 20 frames 2.5 ms apart, as a flooding robot would send them. The first is answered
    // before the rest follow, so the daemon's sequence count starts at it. On a loaded machine
    // the flood takes longer than its nominal 50 ms (so the guard may pass more frames), and
    // frames may be overwritten in the 2-deep queue before the daemon looks (`lost_frames`):
    // the bounds below follow from the time the flood really took, not from the nominal one.
    let flood_start = mono_ns();
    let first = ports
        .observations
        .publish_with(|o| fill_frame(o, 0))
        .unwrap();
    let cmd = next_command(&ports, Duration::from_secs(5)).unwrap_or_else(|| {
        panic!(
            "the first frame was not answered; log:\n{}",
            daemon.log_text()
        )
    });
    assert_eq!(cmd.answers_seq, first);
    let mut answered = 1;
    for step in 1..20u32 {
        ports
            .observations
            .publish_with(|o| fill_frame(o, step))
            .unwrap();
        std::thread::sleep(Duration::from_micros(2500));
        while ports.commands.receive().is_some() {
            answered += 1;
        }
    }
    // Every capture stamp of the flood lies within `flood_ns` after `flood_start`.
    let flood_ns = mono_ns() - flood_start;
    // After a pause of more than one interval a frame is accepted again; its answer also shows
    // that the daemon has taken every frame before it.
    std::thread::sleep(Duration::from_millis(50));
    let last = ports
        .observations
        .publish_with(|o| fill_frame(o, 20))
        .unwrap();
    let closed = wait_for(Duration::from_secs(5), || {
        let cmd = ports.commands.receive()?;
        if cmd.answers_seq == last {
            return Some(());
        }
        answered += 1;
        None
    });
    assert!(
        closed.is_some(),
        "the frame after the flood was not answered; log:\n{}",
        daemon.log_text()
    );
    let report = daemon.terminate_and_read_report(&dir);
    let count = |v: &serde_json::Value| v.as_u64().unwrap_or(0);
    let counters = &report["counters"];
    let too_soon = count(&counters["rejected_frames"]["too_soon"]);
    let rejected: u64 = counters["rejected_frames"]
        .as_object()
        .map_or(0, |m| m.values().map(count).sum());
    let superseded = count(&counters["superseded_frames"]);
    let lost = count(&counters["lost_frames"]);
    // Ticks on an accepted frame, answered or (older than max_frame_age_ms) not.
    let acted_on = count(&report["ticks"]) + count(&report["stale_frames"]);
    assert_eq!(rejected, too_soon, "{report:#}");
    // Each of the 21 frames, from the first to the closing one, is refused, superseded by a
    // newer one taken in the same pass, acted on, or lost in the queue: once, whatever the load.
    assert_eq!(too_soon + superseded + acted_on + lost, 21, "{report:#}");
    // A bucket of two intervals: N frames accepted over a capture span T need
    // N <= 2 + T / interval (a burst of two, then one per interval).
    let accepted = superseded + acted_on - 1; // the closing frame aside
    let max_accepted = 2 + flood_ns / INTERVAL_NS;
    assert!(
        accepted <= max_accepted,
        "{accepted} frames of the flood accepted, at most {max_accepted} in {:.1} ms: {report:#}",
        flood_ns as f64 / 1e6
    );
    assert!(
        (1..=accepted).contains(&answered),
        "{answered} answered, {accepted} accepted; log:\n{}",
        daemon.log_text()
    );
    drop(daemon);
    let _ = std::fs::remove_dir_all(&dir);
}

/// With `spin_us` / `spin_late_us` the loop stops sleeping around the time the next frame is
/// due; a frame on time, one late past that window and one early before it are each answered,
/// once.
#[test]
fn frames_on_late_and_early_against_the_spin_window_are_each_answered() {
    let loop_cfg = "period_ms = 40.0\ndeadline_ms = 40.0\nmax_frame_age_ms = 1000.0\n\
                    poll_us = 100\nspin_us = 2000\nspin_late_us = 2000\n";
    let Running {
        dir,
        daemon,
        mut ports,
        bus: _bus,
    } = start_running("spin", loop_cfg);
    // Gaps before each frame: the first sets the due time; then on time, late by 25 ms (past
    // the 2 ms window, and over half a period: the grid re-anchors), early by 30 ms (before the
    // window), and on time again.
    let gaps_ms = [0u64, 40, 65, 10, 40];
    let mut next = Instant::now();
    for (step, gap) in gaps_ms.iter().enumerate() {
        next += Duration::from_millis(*gap);
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
        let seq = ports
            .observations
            .publish_with(|o| fill_frame(o, step as u32))
            .unwrap();
        let cmd = next_command(&ports, Duration::from_secs(20)).unwrap_or_else(|| {
            panic!(
                "no command for frame {seq} (gap {gap} ms); log:\n{}",
                daemon.log_text()
            )
        });
        assert_eq!(cmd.answers_seq, seq);
        next = Instant::now().max(next);
    }
    let report = daemon.terminate_and_read_report(&dir);
    assert_eq!(report["ticks"], gaps_ms.len() as u64, "{report:#}");
    assert_eq!(report["config"]["loop"]["spin_us"], 2000, "{report:#}");
    drop(daemon);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The tiny model with one more term on its new LSTM cell state: `c_out + sqrt(-joints) @
/// ones`, which is 0 for joints at zero (the warm-up input, so the model loads) and NaN for
/// any positive joint angle. The cell state, because a NaN in it stays NaN in the next step
/// (`f * c`), where tract's clamped sigmoid and tanh would launder a NaN `h`. Written into
/// `dir`.
fn model_that_says_nan_when_the_joints_move(dir: &Path) -> PathBuf {
    use prost::Message;
    use tract_onnx::pb::{ModelProto, NodeProto, TensorProto};
    let mut m = ModelProto::decode(std::fs::read(tiny_model()).unwrap().as_slice()).unwrap();
    let g = m.graph.as_mut().unwrap();
    let hidden = g
        .initializer
        .iter()
        .find(|t| t.name == "net.cell.hh.weight")
        .expect("the LSTM recurrence [4H, H]")
        .dims[1];
    let at = g
        .node
        .iter()
        .position(|n| n.output.iter().any(|o| o == "c_out"))
        .expect("the node making c_out");
    g.node[at].output = vec!["c_out_finite".into()];
    g.initializer.push(TensorProto {
        name: "ones_joints_to_c".into(),
        dims: vec![7, hidden],
        data_type: 1,
        raw_data: 1f32.to_le_bytes().repeat(7 * hidden as usize),
        ..Default::default()
    });
    let node = |op: &str, inputs: &[&str], out: &str| NodeProto {
        op_type: op.into(),
        input: inputs.iter().map(|i| i.to_string()).collect(),
        output: vec![out.into()],
        name: out.into(),
        ..Default::default()
    };
    // Right after the node they follow: the graph stays in topological order.
    g.node.splice(
        at + 1..at + 1,
        [
            node("Neg", &["joints"], "neg_joints"),
            node("Sqrt", &["neg_joints"], "nan_if_moved"),
            node("MatMul", &["nan_if_moved", "ones_joints_to_c"], "nan_c"),
            node("Add", &["c_out_finite", "nan_c"], "c_out"),
        ],
    );
    let path = dir.join("nan_when_moved.onnx");
    std::fs::write(&path, m.encode_to_vec()).unwrap();
    path
}

/// A model that answers a real frame with NaN: that frame gets a stop command (zero motion,
/// flagged SAFE_STOP), the failure is counted and logged, the loop goes on, and the NaN state
/// of the failed step is not carried: once the model can answer again (joints back at zero),
/// the commands are normal ones.
#[test]
fn a_non_finite_answer_is_replaced_by_a_stop_and_does_not_poison_the_state() {
    let model = model_that_says_nan_when_the_joints_move(&workdir("nan-answer"));
    let Running {
        dir,
        daemon,
        mut ports,
        bus: _bus,
    } = start_running_with("nan-answer", LOCKSTEP_LOOP, &model);
    let send = |ports: &mut RobotPorts, step: u32, still: bool| {
        let seq = ports
            .observations
            .publish_with(|o| {
                fill_frame(o, step);
                if still {
                    o.joints = [0.0; 7];
                }
            })
            .unwrap();
        let cmd = next_command(ports, Duration::from_secs(20))
            .unwrap_or_else(|| panic!("no command for frame {seq}; log:\n{}", daemon.log_text()));
        assert_eq!(cmd.answers_seq, seq);
        assert_eq!(cmd.validate(), Ok(()), "{cmd:?}");
        cmd
    };
    assert_eq!(send(&mut ports, 0, true).flags, 0, "answered normally");
    for step in 1..4 {
        let cmd = send(&mut ports, step, false);
        assert_eq!(cmd.flags, cmd_flags::SAFE_STOP, "{cmd:?}");
        assert_eq!(cmd.dee, [0.0; 3]);
    }
    for step in 4..7 {
        let cmd = send(&mut ports, step, true);
        assert_eq!(cmd.flags, 0, "the state was not poisoned: {cmd:?}");
        assert!(cmd.dee.iter().all(|v| v.is_finite()));
    }
    let report = daemon.terminate_and_read_report(&dir);
    assert_eq!(report["counters"]["infer_errors"], 3, "{report:#}");
    let log = daemon.log_text();
    assert!(
        log.contains("NaN or infinity"),
        "the failure is logged:\n{log}"
    );
    drop(daemon);
    let _ = std::fs::remove_dir_all(&dir);
}
