//! End to end: `hil_sim eval` against the real `geeco run` daemon with the tiny 64 px test
//! model (`tests/data/tiny64_geeco-f.onnx`), a few short lockstep trials each.
//!
//! - the report's schema and value ranges, the printed table, a GIF and the histogram PNG;
//! - `--jobs 2`: two shards, each with its own daemon, merged into one report;
//! - the daemon killed (SIGKILL) or frozen (SIGSTOP) mid-run: the command fails with a message
//!   naming the daemon, the finished trial is kept in a report marked `complete: false`, the
//!   daemon is reaped;
//! - the host paused (the eval and its daemon stopped together, longer than the heartbeat
//!   timeout): the run goes on and completes, since a pause is not a hung controller;
//! - `--resume`: a run whose whole process group was SIGKILLed goes on from its journals, and
//!   a run extended to more trials reports what one run of them all does.
//!
//! Every run must leave `/dev/shm` and iceoryx2's `/tmp/iceoryx2` as it found them; the tests
//! take turns (a lock) so that one test's live resources do not show up in another's check.
//! Each run's service prefix holds its own process id, so runs never meet on the bus.
//!
//! The daemon binary is `target/<profile>/geeco`, next to `hil_sim`; it is built here if
//! missing (`cargo test -p hil_sim` alone does not build another package's binaries).

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde_json::Value;

static TURNS: Mutex<()> = Mutex::new(());

const MODEL: &str = "tests/data/tiny64_geeco-f.onnx";

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("hil_sim sits in the workspace")
        .to_path_buf()
}

fn hil_sim() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_hil_sim"))
}

/// `target/<profile>/geeco`, built with the same profile if it is not there.
fn geeco() -> PathBuf {
    let path = hil_sim().with_file_name("geeco");
    if !path.exists() {
        let dir = hil_sim().parent().unwrap().to_path_buf();
        let mut cmd = Command::new(env!("CARGO"));
        cmd.current_dir(workspace())
            .args(["build", "-p", "geeco", "--bin", "geeco"]);
        match dir.file_name().and_then(|n| n.to_str()) {
            Some("debug") => {}
            Some("release") => {
                cmd.arg("--release");
            }
            Some(profile) => {
                cmd.args(["--profile", profile]);
            }
            None => panic!("unexpected binary folder {}", dir.display()),
        }
        assert!(
            cmd.status().expect("run cargo").success(),
            "building geeco failed"
        );
    }
    path
}

fn workdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hil_sim-eval-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// iceoryx2's files: shared memory and its node and service records. Their names are hashes,
/// not the run's prefix, so the check sees every iceoryx2 process on the machine: another
/// `hil_sim eval` or daemon started while these tests run shows up as "left behind". Left out:
/// iceoryx2's one machine-wide `*.global_mgmt` segment, which the first node on a machine
/// creates and every later one shares (on a fresh machine, the first test would count it).
fn iceoryx_files() -> BTreeSet<PathBuf> {
    let mut found = BTreeSet::new();
    for dir in ["/dev/shm", "/tmp/iceoryx2/nodes", "/tmp/iceoryx2/services"] {
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let name = entry.file_name().to_string_lossy().to_string();
            let ours = name.starts_with("iox2_") && !name.ends_with(".global_mgmt");
            if dir != "/dev/shm" || ours {
                found.insert(entry.path());
            }
        }
    }
    found
}

fn assert_nothing_left(before: &BTreeSet<PathBuf>) {
    let left: Vec<_> = iceoryx_files().difference(before).cloned().collect();
    assert!(
        left.is_empty(),
        "shared-memory resources left behind: {left:?}"
    );
}

fn eval_cmd(report: &Path, trials: u32, steps: u32, extra: &[&str]) -> Command {
    let mut cmd = Command::new(hil_sim());
    cmd.current_dir(workspace())
        .args([
            "eval",
            "--model",
            MODEL,
            "--scenario",
            "goal2cube2-pick",
            "--mode",
            "lockstep",
        ])
        .args(["--split", "test", "--seed", "7"])
        .args([
            "--trials",
            &trials.to_string(),
            "--steps",
            &steps.to_string(),
        ])
        .arg("--report")
        .arg(report)
        .arg("--geeco")
        .arg(geeco())
        .args(extra);
    cmd
}

fn read_report(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("report written"))
        .expect("report is JSON")
}

/// `hil_sim collect` with the tiny model, beta 0.5 and the dataset seed 7 into `out`.
fn collect_with_tiny_model(out: &Path, args: &[&str]) -> Output {
    Command::new(hil_sim())
        .current_dir(workspace())
        .args(["collect", "--model", MODEL, "--beta", "0.5", "--seed", "7"])
        .args(args)
        .arg("--out")
        .arg(out)
        .arg("--geeco")
        .arg(geeco())
        .output()
        .unwrap()
}

fn text(out: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn unit(v: &Value) -> f64 {
    let x = v.as_f64().unwrap_or_else(|| panic!("{v} is not a number"));
    assert!((0.0..=1.0).contains(&x), "{x} is not a fraction");
    x
}

/// Every documented key, with its range.
fn check_schema(r: &Value, trials: u64, steps: u64) {
    assert_eq!(r["format"], "geeco-eval");
    assert_eq!(r["version"], 1);
    assert_eq!(r["scenario"], "goal2cube2-pick");
    assert_eq!(r["mode"], "lockstep");
    assert_eq!(r["split"], "test");
    assert_eq!(r["seed"], 7);
    assert_eq!(r["steps"], steps);
    assert_eq!(r["res"], 64);
    assert_eq!(r["model"]["variant"], "geeco-f");
    assert_eq!(r["model"]["res"], 64);
    assert_eq!(r["model"]["path"], MODEL);
    assert_eq!(r["trials"], trials);
    assert_eq!(r["trials_requested"], trials);
    let metrics = r["metrics"].as_object().unwrap();
    assert_eq!(
        metrics.keys().collect::<Vec<_>>(),
        ["pick", "place", "reach"],
        "pick-and-place reports reach, pick, place"
    );
    for (name, m) in metrics {
        let rate = unit(&m["rate"]);
        let (lo, hi) = (unit(&m["ci95"][0]), unit(&m["ci95"][1]));
        assert!(lo <= rate && rate <= hi, "{name}: {m}");
        assert!(
            (unit(&m["half_width"]) - (hi - lo) / 2.0).abs() < 1e-12,
            "{name}"
        );
        assert_eq!(m["trials"], trials);
    }
    let l = &r["latency_ms"];
    let q = |k: &str| {
        l[k].as_f64()
            .unwrap_or_else(|| panic!("latency_ms.{k}: {l}"))
    };
    assert!(
        0.0 < q("p50") && q("p50") <= q("p99") && q("p99") <= q("p999"),
        "{l}"
    );
    assert!(q("p999") <= q("max"), "{l}");
    assert_eq!(l["count"], trials * steps);
    assert_eq!(
        r["ticks"],
        trials * steps,
        "the daemon acts on every lockstep frame"
    );
    assert_eq!(r["frames"], trials * steps);
    assert_eq!(r["deadline_misses"], 0);
    for k in [
        "late_commands",
        "missing_commands",
        "rejected_commands",
        "stopped_steps",
    ] {
        assert_eq!(r[k], 0, "{k}");
    }
    assert!(!r["latency_histogram"].as_array().unwrap().is_empty());
    let episodes = r["episodes"].as_array().unwrap();
    assert_eq!(episodes.len() as u64, trials);
    for (k, e) in episodes.iter().enumerate() {
        assert_eq!(e["trial"], k);
        assert_eq!(e["steps_done"], steps);
        assert_eq!(e["aborted"], false);
        assert_eq!(
            e["layout_group"], 3,
            "the first test layout group of the dataset"
        );
        assert_eq!(e["dataset_index"], 12 + k as u64);
        for m in ["reach", "pick", "goal"] {
            assert!(e["result"][m].is_boolean());
        }
    }
}

#[test]
fn lockstep_report_has_the_documented_schema() {
    let _turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let before = iceoryx_files();
    let dir = workdir("schema");
    let (report, video) = (dir.join("eval.json"), dir.join("video"));
    let out = eval_cmd(
        &report,
        3,
        6,
        &["--video", video.to_str().unwrap(), "--videos", "1"],
    )
    .output()
    .unwrap();
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let r = read_report(&report);
    check_schema(&r, 3, 6);
    assert_eq!(r["deadband"], 0.0, "the shipped lockstep config has none");
    assert_eq!(r["complete"], true);
    assert_eq!(r["failure"], Value::Null);
    assert_eq!(r["jobs"], 1);

    // The paper's table, then the latency summary.
    for needle in [
        "reach |",
        "pick |",
        "place |",
        " ± ",
        "p99.9",
        "deadline misses",
        "late",
    ] {
        assert!(
            stdout.contains(needle),
            "'{needle}' missing from:\n{stdout}"
        );
    }
    // The daemon's own report and log beside ours; one GIF; the histogram.
    assert!(dir.join("eval.daemon.json").exists() && dir.join("eval.daemon.log").exists());
    // The tick served every allocation from its pool (geeco::tick_memory).
    let daemon = read_report(&dir.join("eval.daemon.json"));
    let memory = &daemon["tick_memory"];
    assert_eq!(memory["system_allocations"], 0, "{memory}");
    assert!(
        memory["pool_high_water_bytes"].as_u64().unwrap() > 0,
        "{memory}"
    );
    let gif = std::fs::read(video.join("trial_001.gif")).unwrap();
    assert!(gif.starts_with(b"GIF89a"), "not a GIF");
    assert!(
        !video.join("trial_002.gif").exists(),
        "--videos 1 films one trial"
    );
    let png = std::fs::read(video.join("latency_histogram.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG"));
    assert_nothing_left(&before);
}

#[test]
fn parallel_shards_merge_into_one_report() {
    let _turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let before = iceoryx_files();
    let dir = workdir("jobs");
    let report = dir.join("eval.json");
    let out = eval_cmd(&report, 3, 5, &["--jobs", "2", "--deadband", "0.05"])
        .output()
        .unwrap();
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let r = read_report(&report);
    check_schema(&r, 3, 5);
    // Each shard's daemon ran with the deadband asked for, and the report says so.
    assert_eq!(r["deadband"], 0.05);
    assert_eq!(
        (r["complete"].clone(), r["jobs"].clone()),
        (Value::Bool(true), 2.into())
    );
    // Shard 1 ran trials 1 and 3, shard 2 trial 2, each with its own daemon.
    let s1 = read_report(&dir.join("eval.shard-1-of-2.json"));
    let s2 = read_report(&dir.join("eval.shard-2-of-2.json"));
    assert_eq!(
        (s1["trials"].clone(), s2["trials"].clone()),
        (2.into(), 1.into())
    );
    assert_eq!(s1["episodes"][1]["trial"], 2);
    // A shard that ran all of its own trials is complete, and says nothing is missing.
    for s in [&s1, &s2] {
        assert_eq!(
            (s["complete"].clone(), s["trials_requested"].clone()),
            (Value::Bool(true), s["trials"].clone())
        );
    }
    assert!(!stderr.contains("INCOMPLETE"), "{stderr}");
    assert!(dir.join("eval.shard-2-of-2.daemon.json").exists());
    for s in [
        "eval.shard-1-of-2.daemon.log",
        "eval.shard-2-of-2.daemon.log",
    ] {
        let log = std::fs::read_to_string(dir.join(s)).unwrap();
        assert!(
            log.contains("deadband (from the config or --deadband): moves below 0.05 units"),
            "{s}: {log}"
        );
    }
    assert!(stderr.contains("[shard 2/2]"), "{stderr}");
    assert_nothing_left(&before);
}

/// The outcome of each trial of a report: what a resumed run must reproduce.
fn outcomes(r: &Value) -> Vec<Value> {
    r["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            let keys = [
                "trial",
                "dataset_index",
                "seed",
                "task",
                "steps_done",
                "result",
            ];
            Value::Object(
                keys.iter()
                    .map(|k| (k.to_string(), e[*k].clone()))
                    .collect(),
            )
        })
        .collect()
}

#[test]
fn an_evaluation_extended_with_resume_reports_what_one_run_of_all_its_trials_does() {
    let _turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let before = iceoryx_files();
    let dir = workdir("extend");
    let (whole, extended) = (dir.join("whole.json"), dir.join("extended.json"));
    let run = |report: &Path, trials, extra: &[&str]| {
        let out = eval_cmd(report, trials, 5, extra).output().unwrap();
        let (stdout, stderr) = text(&out);
        assert!(out.status.success(), "{stdout}\n{stderr}");
        (stdout, stderr)
    };
    run(&whole, 4, &[]);
    run(&extended, 2, &[]);
    // Two more trials, one per shard; the first two are not served again.
    let (stdout, stderr) = run(&extended, 4, &["--resume", "--jobs", "2"]);
    assert!(
        stderr.contains("2 of 4 trials done, 2 to serve"),
        "{stderr}"
    );
    assert!(
        stdout.contains("2 of them finished by an earlier run"),
        "{stdout}"
    );
    let (w, e) = (read_report(&whole), read_report(&extended));
    // Every count and latency figure covers all four trials, as one run's would.
    check_schema(&e, 4, 5);
    assert_eq!(
        (e["complete"].clone(), e["resumed_trials"].clone()),
        (Value::Bool(true), 2.into())
    );
    assert_eq!(
        outcomes(&e),
        outcomes(&w),
        "lockstep trials are deterministic"
    );
    for s in ["extended.shard-1-of-2.json", "extended.shard-2-of-2.json"] {
        assert_eq!(read_report(&dir.join(s))["trials"], 1, "{s}");
    }
    // Without --resume, a run starts afresh.
    let (_, stderr) = run(&extended, 1, &[]);
    assert!(!stderr.contains("resuming"), "{stderr}");
    assert_eq!(read_report(&extended)["resumed_trials"], 0);
    assert_nothing_left(&before);
}

#[test]
fn a_killed_run_keeps_its_finished_trials_in_its_journal_and_resumes_from_them() {
    use std::os::unix::process::CommandExt;

    let _turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let before = iceoryx_files();
    let dir = workdir("resume");
    let report = dir.join("eval.json");
    // Two shards; once a trial has finished, the whole process group (eval, its shards, their
    // daemons) is SIGKILLed, as a session's end does: nothing ends normally, no report is
    // written, and only the journals, written as each trial ends, keep what was done.
    let mut child = eval_cmd(&report, 4, 60, &["--jobs", "2"])
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pgid = child.id() as i32;
    for line in BufReader::new(child.stderr.take().unwrap()).lines() {
        if line.unwrap().contains("/4: reach") {
            // SAFETY: signalling the process group this test started.
            assert_eq!(unsafe { libc::kill(-pgid, libc::SIGKILL) }, 0);
            break;
        }
    }
    child.wait().unwrap();
    let start = Instant::now();
    // SAFETY: probing the process group this test started.
    while unsafe { libc::kill(-pgid, 0) } == 0 {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the group did not die"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(!report.exists());
    // Another model's journal is refused, naming it and what differs; nothing runs.
    let other = model_with_metadata(&dir, "geeco.note", "another model");
    let out = eval_cmd(
        &report,
        4,
        60,
        &["--resume", "--model", other.to_str().unwrap()],
    )
    .output()
    .unwrap();
    let (_, stderr) = text(&out);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains(".trials.jsonl") && stderr.contains("model_sha256"),
        "{stderr}"
    );
    assert!(!stderr.contains("started the geeco daemon"), "{stderr}");
    let out = eval_cmd(&report, 4, 60, &["--resume", "--jobs", "2"])
        .output()
        .unwrap();
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let r = read_report(&report);
    let resumed = r["resumed_trials"].as_u64().unwrap();
    assert!((1..4).contains(&resumed), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "{resumed} of 4 trials done, {} to serve",
            4 - resumed
        )),
        "{stderr}"
    );
    assert_eq!(
        (r["complete"].clone(), r["trials"].clone()),
        (Value::Bool(true), 4.into())
    );
    // The same trials as one run that nobody stopped.
    let whole = dir.join("whole.json");
    let out = eval_cmd(&whole, 4, 60, &[]).output().unwrap();
    assert!(out.status.success());
    assert_eq!(outcomes(&r), outcomes(&read_report(&whole)));
    // The killed daemons left no figures: ticks count the trials served since.
    assert_eq!(r["ticks"], (4 - resumed) * 60);
    assert_eq!(r["frames"], 240);
    assert_nothing_left(&before);
}

/// `MODEL` with one more ONNX metadata entry, `key` = `value`. A protobuf parser merges a
/// repeated field appended to a message, so the entry is added as field 14 of `ModelProto`
/// (`metadata_props`, a `StringStringEntryProto`: key = 1, value = 2) at the end of the file.
fn model_with_metadata(dir: &Path, key: &str, value: &str) -> PathBuf {
    let field = |tag: u8, bytes: &[u8]| {
        let mut f = vec![tag, u8::try_from(bytes.len()).expect("a short string")];
        f.extend_from_slice(bytes);
        f
    };
    let entry = [field(0x0a, key.as_bytes()), field(0x12, value.as_bytes())].concat();
    let mut bytes = std::fs::read(workspace().join(MODEL)).unwrap();
    bytes.extend(field(0x72, &entry));
    let path = dir.join("model.onnx");
    std::fs::write(&path, bytes).unwrap();
    path
}

#[test]
fn a_models_own_deadband_applies_unless_the_command_line_overrides_it() {
    let _turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let before = iceoryx_files();
    let dir = workdir("own_deadband");
    let model = model_with_metadata(&dir, "geeco.deadband", "0.5");
    let model = model.to_str().unwrap();
    for (name, extra, want, source) in [
        ("own", vec!["--model", model], 0.5, "the model's own"),
        (
            "overridden",
            vec!["--model", model, "--deadband", "0"],
            0.0,
            "",
        ),
    ] {
        let report = dir.join(format!("{name}.json"));
        let out = eval_cmd(&report, 1, 3, &extra).output().unwrap();
        let (stdout, stderr) = text(&out);
        assert!(out.status.success(), "{name}: {stdout}\n{stderr}");
        assert_eq!(read_report(&report)["deadband"], want, "{name}");
        let log = std::fs::read_to_string(dir.join(format!("{name}.daemon.log"))).unwrap();
        if source.is_empty() {
            assert!(!log.contains("deadband ("), "{name}: {log}");
        } else {
            assert!(
                log.contains(&format!("deadband ({source})")),
                "{name}: {log}"
            );
        }
    }
    assert_nothing_left(&before);
}

/// Starts an eval of 3 trials, waits for trial 1 to finish, signals the daemon with `signal`,
/// and returns the command's output (stdout, stderr, success) and its report.
fn break_the_daemon(name: &str, signal: libc::c_int, extra: &[&str]) -> (String, bool, Value) {
    let dir = workdir(name);
    let report = dir.join("eval.json");
    let mut child = eval_cmd(&report, 3, 120, extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (mut log, mut pid) = (String::new(), None::<i32>);
    for line in BufReader::new(stderr).lines() {
        let line = line.unwrap();
        if let Some(rest) = line.split("geeco daemon (pid ").nth(1) {
            pid.get_or_insert_with(|| rest.split(')').next().unwrap().parse().unwrap());
        }
        if line.contains("trial 1/3:") {
            let pid = pid.expect("the daemon's pid is printed at start");
            // SAFETY: signalling the daemon that eval started for this test.
            assert_eq!(unsafe { libc::kill(pid, signal) }, 0, "signal the daemon");
        }
        log += &line;
        log.push('\n');
    }
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "eval did not end:\n{log}"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let pid = pid.unwrap();
    assert!(
        !Path::new(&format!("/proc/{pid}")).exists(),
        "the daemon {pid} was not reaped"
    );
    (log, status.success(), read_report(&report))
}

fn check_incomplete(r: &Value, log: &str, success: bool) {
    assert!(!success, "an incomplete run must exit non-zero:\n{log}");
    assert!(log.contains("INCOMPLETE, 1 of 3 trials finished"), "{log}");
    assert_eq!(r["complete"], false);
    assert_eq!(r["trials"], 1, "the finished trial is kept");
    assert_eq!(r["trials_requested"], 3);
    assert_eq!(r["episodes"].as_array().unwrap().len(), 1);
    assert_eq!(r["episodes"][0]["steps_done"], 120);
    unit(&r["metrics"]["reach"]["rate"]);
}

#[test]
fn a_killed_daemon_ends_the_run_and_keeps_finished_trials() {
    let _turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let before = iceoryx_files();
    let (log, success, r) = break_the_daemon("killed", libc::SIGKILL, &[]);
    check_incomplete(&r, &log, success);
    let failure = r["failure"].as_str().unwrap();
    assert!(
        failure.contains("geeco daemon") && failure.contains("died during trial 2 of 3"),
        "{failure}"
    );
    assert!(failure.contains("SIGKILL"), "{failure}");
    // A killed daemon writes no latency report.
    assert_eq!(r["latency_ms"], Value::Null);
    assert_eq!(r["model"], Value::Null);
    assert_nothing_left(&before);
}

#[test]
fn a_frozen_daemon_is_noticed_by_its_silence_and_stopped() {
    let _turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let before = iceoryx_files();
    let (log, success, r) =
        break_the_daemon("frozen", libc::SIGSTOP, &["--heartbeat-timeout-ms", "1000"]);
    check_incomplete(&r, &log, success);
    let failure = r["failure"].as_str().unwrap();
    assert!(
        failure.contains("hangs during trial 2 of 3") && failure.contains("no heartbeat"),
        "{failure}"
    );
    // Thawed and stopped with SIGTERM, it still wrote its latency report.
    assert_eq!(r["model"]["variant"], "geeco-f");
    assert!(r["ticks"].as_u64().unwrap() >= 120, "{}", r["ticks"]);
    assert_nothing_left(&before);
}

/// A paused host stops the simulator and the daemon alike: both are stopped (SIGSTOP to the
/// eval's process group) for 5 s, past the 3 s heartbeat timeout, during trial 2 of 3, then
/// continued. The silence was the pause's, not a hang, so the run completes.
#[test]
fn a_paused_host_is_not_taken_for_a_hung_daemon() {
    use std::os::unix::process::CommandExt;

    let _turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let before = iceoryx_files();
    let dir = workdir("paused");
    let report = dir.join("eval.json");
    let mut child = eval_cmd(&report, 3, 120, &[])
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let group = child.id() as i32;
    let mut log = String::new();
    for line in BufReader::new(child.stderr.take().unwrap()).lines() {
        let line = line.unwrap();
        if line.contains("trial 1/3:") {
            // SAFETY: signalling the process group this test started.
            assert_eq!(unsafe { libc::kill(-group, libc::SIGSTOP) }, 0);
            std::thread::sleep(Duration::from_secs(5));
            assert_eq!(unsafe { libc::kill(-group, libc::SIGCONT) }, 0);
        }
        log += &line;
        log.push('\n');
    }
    let status = child.wait().unwrap();
    assert!(status.success(), "{log}");
    assert!(
        log.contains("did not run for"),
        "the pause is logged:\n{log}"
    );
    let r = read_report(&report);
    assert_eq!(
        (r["complete"].clone(), r["trials"].clone()),
        (Value::Bool(true), 3.into())
    );
    assert_nothing_left(&before);
}

/// DAgger collection (`hil_sim collect`) through the real daemon: the episodes verify, are
/// flagged on-policy, carry their target image and executed commands, and their labels are
/// the relabelling expert's for the states visited. The check replays each episode: a fresh
/// simulation driven by the stored executed commands must pass through the stored states,
/// and a fresh relabelling expert must give the stored label in every one of them.
#[test]
fn collect_stores_on_policy_states_with_the_relabelling_experts_labels() {
    use hil_sim::control::Action;
    use hil_sim::dataset::{read_episode, verify};
    use hil_sim::expert::Expert;
    use hil_sim::layout::EpisodeSpec;
    use hil_sim::scenario::Scenario;
    use hil_sim::sim::Sim;

    let _turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let before = iceoryx_files();
    let dir = workdir("collect");
    let out = dir.join("onpolicy");
    let collect = |episodes: &str| {
        collect_with_tiny_model(
            &out,
            &["--scenario", "goal2cube2-pick", "--episodes", episodes],
        )
    };
    let first = collect("1");
    let (stdout, stderr) = text(&first);
    assert!(first.status.success(), "{stdout}\n{stderr}");
    // A second run resumes: it adds the missing episode and keeps the first.
    let second = collect("2");
    let (stdout, stderr) = text(&second);
    assert!(second.status.success(), "{stdout}\n{stderr}");
    assert!(
        stdout.contains("1 of 1 trials"),
        "only the new episode is served:\n{stdout}"
    );
    // Each run keeps its own report; a third run finds nothing left and writes none.
    let trials_in = |name: &str| {
        let text = std::fs::read_to_string(out.join(name)).unwrap();
        serde_json::from_str::<Value>(&text).unwrap()["trials"].clone()
    };
    assert_eq!(trials_in("collect_report.json"), 1);
    assert_eq!(trials_in("collect_report.resumed-at-1.json"), 1);
    let third = collect("2");
    let (stdout, stderr) = text(&third);
    assert!(third.status.success(), "{stdout}\n{stderr}");
    assert!(stderr.contains("nothing to collect"), "{stderr}");
    assert!(!out.join("collect_report.resumed-at-2.json").exists());

    let v = verify(&out).unwrap();
    assert_eq!((v.good.len(), v.bad.len()), (2, 0));
    let policy = v.meta.on_policy.as_ref().expect("flagged on-policy");
    assert_eq!(policy.beta, 0.5);
    assert_eq!(policy.model_sha256.len(), 64);
    assert!(v
        .meta
        .episodes
        .iter()
        .all(|e| e.split == hil_sim::dataset::Split::Train));

    let mut sim = Sim::new(Scenario::Goal2Cube2Pick).unwrap();
    let (mut from_policy, mut steps) = (0, 0);
    for entry in &v.meta.episodes {
        let ep = read_episode(&out, &v.meta, entry).unwrap();
        let target = ep.target.as_ref().expect("target image stored");
        assert_eq!(target.len(), 64 * 64 * 3);
        let executed = ep.executed.as_ref().expect("executed commands stored");
        sim.reset(&EpisodeSpec::with_task(
            Scenario::Goal2Cube2Pick,
            entry.seed,
            entry.task,
        ));
        let mut expert = Expert::new(sim.kit());
        for (t, ran) in executed.iter().enumerate().take(ep.steps) {
            let truth = sim.truth();
            assert_eq!(ep.ee[t], truth.ee.map(|x| x as f32), "state at step {t}");
            let label = expert.relabel(&truth).to_row();
            assert_eq!(ep.cmd[t], label, "label at step {t}");
            assert_eq!(ep.grip_class[t], label[3] as i64 + 1);
            from_policy += usize::from(*ran != label);
            steps += 1;
            sim.step(&Action::from_row(*ran));
        }
    }
    // beta = 0.5: the policy's commands drove a good share of the steps.
    assert!(
        from_policy * 5 > steps,
        "{from_policy} of {steps} steps ran the policy's command"
    );
    assert_nothing_left(&before);
}

/// `collect --view` names the folder's view; frames of another view (the daemon renders what
/// its model announces) are refused with both views named, nothing is stored, and the same
/// folder then takes a collection with the right view.
#[test]
fn collect_refuses_frames_of_another_view_and_stores_nothing() {
    use hil_sim::dataset::verify;

    let _turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let before = iceoryx_files();
    let out = workdir("collect-view").join("onpolicy");
    let collect = |view: &str| {
        let args = [
            "--scenario",
            "goal2cube2-push",
            "--episodes",
            "1",
            "--view",
            view,
        ];
        collect_with_tiny_model(&out, &args)
    };
    let wrong = collect("workspace");
    let (stdout, stderr) = text(&wrong);
    assert!(!wrong.status.success(), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("collects 64 px frames of the workspace view")
            && stderr.contains("the daemon's model asks for 64 px frames of the paper view"),
        "the error names both views:\n{stderr}"
    );
    assert!(verify(&out).unwrap().meta.episodes.is_empty());
    let right = collect("paper");
    let (stdout, stderr) = text(&right);
    assert!(right.status.success(), "{stdout}\n{stderr}");
    let v = verify(&out).unwrap();
    assert_eq!(
        (v.good.len(), v.bad.len(), v.meta.view),
        (1, 0, hil_sim::scenario::View::Paper)
    );
    assert_nothing_left(&before);
}

/// A daemon killed (SIGKILL) mid-run and restarted on the same prefix, against a live
/// simulator in lockstep: the episode in progress is aborted after the command timeout, the
/// new daemon opens the services again (the dead one's are cleaned up) and serves every later
/// episode in full; `serve` reports the run incomplete with one aborted episode and exits 1.
#[test]
fn a_daemon_restarted_against_a_live_simulator_serves_the_next_episodes() {
    let _turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let before = iceoryx_files();
    let dir = workdir("restart");
    let prefix = format!("hil_sim-restart-{}", std::process::id());
    let daemon = |n: u32| {
        Command::new(geeco())
            .current_dir(workspace())
            .args([
                "run",
                "--config",
                "rt_config/lockstep.toml",
                "--model",
                MODEL,
            ])
            .args(["--prefix", &prefix])
            .arg("--report")
            .arg(dir.join(format!("d{n}.json")))
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.join(format!("d{n}.log"))).unwrap())
            .spawn()
            .unwrap()
    };
    let mut first = daemon(1);
    let report = dir.join("serve.json");
    let serve = Command::new(hil_sim())
        .current_dir(workspace())
        .args([
            "serve",
            "--scenario",
            "goal2cube2-pick",
            "--mode",
            "lockstep",
            "--res",
            "64",
        ])
        .args(["--prefix", &prefix, "--episodes", "8", "--steps", "60"])
        .args(["--command-timeout-ms", "2000"])
        .arg("--report")
        .arg(&report)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Kill the first daemon once it has started its second episode.
    let started = Instant::now();
    while std::fs::read_to_string(dir.join("d1.log"))
        .unwrap_or_default()
        .matches("task started")
        .count()
        < 2
    {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "no second episode"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    first.kill().unwrap();
    first.wait().unwrap();
    let mut second = daemon(2);
    let out = serve.wait_with_output().unwrap();
    // SAFETY: plain syscall on our own child's pid.
    unsafe { libc::kill(second.id() as i32, libc::SIGTERM) };
    assert!(
        second.wait().unwrap().success(),
        "the restarted daemon ends cleanly"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    let r = read_report(&report);
    let episodes = r["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 8, "{r:#}");
    let aborted: Vec<usize> = (0..8).filter(|&i| episodes[i]["aborted"] == true).collect();
    assert_eq!(
        aborted.len(),
        1,
        "one episode in progress at the kill: {r:#}"
    );
    for e in &episodes[aborted[0] + 1..] {
        assert_eq!(
            e["steps_done"], 60,
            "the restarted daemon serves the rest: {e}"
        );
    }
    assert_eq!(r["complete"], false);
    // The killed daemon's resources were cleaned up by the processes that came after it.
    assert_nothing_left(&before);
    let _ = std::fs::remove_dir_all(&dir);
}
