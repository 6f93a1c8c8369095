//! Running an evaluation: one shard in this process ([`run_shard`]), or `--jobs` shards in
//! parallel processes ([`run_parallel`]).
//!
//! A shard starts its own daemon on a service prefix holding this process's id (so shards and
//! concurrent runs never meet on the bus), serves its trials, then stops the daemon with
//! SIGTERM so that it writes its latency report. Whatever ends a run early (the daemon exits,
//! its heartbeat stops, a lockstep command never comes, Ctrl-C) the daemon is stopped and
//! reaped, the finished trials are kept and the report says `complete: false` and why. At the
//! end, the shared-memory resources of dead iceoryx2 nodes (a killed daemon's) are removed.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use geeco::ipc::Bus;

use super::daemon::{spawn_daemon, ChildProc, DaemonFiles};
use super::journal::{self, Journal, RunKey};
use super::report::{DaemonStats, EvalEpisode, EvalReport};
use super::trials::{Shard, Trial};
use super::video::Clip;
use super::{EvalArgs, EvalError};
use crate::control::Action;
use crate::dagger::Collector;
use crate::layout::EpisodeSpec;
use crate::scenario::{kit, Skill};
use crate::server::{
    serve, Mode, Observer, ServeConfig, ServeError, ServeSummary, ServedEpisode, StepView,
};

type Result<T, E = ServeError> = std::result::Result<T, E>;

/// How long the daemon may take to load its model and send its first heartbeat.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(120);

/// The label of a shard's messages.
fn label(shard: Shard) -> String {
    if shard.count == 1 {
        "hil_sim eval".into()
    } else {
        format!("hil_sim eval [shard {shard}]")
    }
}

/// What a shard watches while serving: the daemon's process, progress, and the filming.
struct Watch<'a> {
    args: &'a EvalArgs,
    label: &'a str,
    daemon: &'a mut ChildProc,
    trials: &'a [Trial],
    skill: Skill,
    clip: Option<Clip>,
    /// `hil_sim collect`: records every served state with the expert's label.
    collector: Option<Collector>,
    /// `hil_sim eval`: every finished trial, as it ends.
    journal: Option<Journal>,
}

impl Watch<'_> {
    fn write_clip(&mut self) -> Result<()> {
        if let (Some(clip), Some(dir)) = (self.clip.take(), &self.args.video) {
            let path = dir.join(format!("trial_{:03}.gif", clip.trial + 1));
            clip.write_gif(&path)?;
            log::info!("{}: wrote {}", self.label, path.display());
        }
        Ok(())
    }
}

impl Observer for Watch<'_> {
    fn execute(&mut self, commanded: Action) -> Action {
        match &mut self.collector {
            Some(c) => c.execute(commanded),
            None => commanded,
        }
    }

    fn step(&mut self, v: &StepView) {
        if let Some(c) = &mut self.collector {
            c.step(v);
        }
        let trial = self.trials[v.index].index;
        if self.args.video.is_none() || trial >= self.args.videos {
            return;
        }
        match &mut self.clip {
            Some(clip) if clip.trial == trial => clip.push(v),
            _ => self.clip = Some(Clip::new(trial, v)),
        }
    }

    fn episode_done(&mut self, index: usize, e: &ServedEpisode) -> Result<()> {
        let goal = if self.skill == Skill::Push {
            "push"
        } else {
            "place"
        };
        // On disk before the log says the trial is done.
        if let Some(j) = &mut self.journal {
            if let Err(err) = j.trial(&EvalEpisode::of(&self.trials[index], e.clone())) {
                // The run goes on: its report, written at the end, keeps every trial.
                log::error!("{}: {err}; no more trials are journaled, so this run cannot be resumed if it is stopped", self.label);
                self.journal = None;
            }
        }
        log::info!(
            "{}: trial {}/{}: reach {} pick {} {goal} {}{} | {} steps, late {} missing {} rejected {} | loop {:.2} ms mean, {:.2} max",
            self.label,
            self.trials[index].index + 1,
            self.args.trials,
            e.result.reach as u8,
            e.result.pick as u8,
            e.result.goal as u8,
            if e.aborted { " (aborted)" } else { "" },
            e.steps_done,
            e.late,
            e.missing,
            e.rejected,
            e.loop_ms_mean,
            e.loop_ms_max,
        );
        self.write_clip()?;
        if let (Some(c), Some(slot)) = (&mut self.collector, &self.trials[index].slot) {
            c.finish(slot, e).map_err(ServeError::Collect)?;
        }
        if e.aborted {
            return Err(ServeError::CommandTimeout {
                step: e.steps_done,
                ms: self.args.command_timeout_ms,
            });
        }
        Ok(())
    }

    fn check(&mut self) -> Result<()> {
        match self.daemon.exited() {
            Some(status) => Err(ServeError::ControllerExited {
                pid: self.daemon.pid(),
                status: status.to_string(),
            }),
            None => Ok(()),
        }
    }
}

/// Says what ended a shard early, naming the process that failed.
fn explain(
    error: &ServeError,
    daemon: &mut ChildProc,
    files: &DaemonFiles,
    trials: &[Trial],
    summary: &ServeSummary,
    total: u32,
) -> String {
    let at = match trials.get(summary.episodes.len()) {
        // The resolution is set once the daemon's first heartbeat came.
        _ if summary.res == 0 => " before the run began".to_string(),
        Some(t) => format!(" during trial {} of {total}", t.index + 1),
        None => String::new(),
    };
    let pid = daemon.pid();
    match error {
        ServeError::Interrupted => return format!("interrupted{at} (SIGINT or SIGTERM)"),
        ServeError::ControllerShutdown => {
            return format!(
                "the geeco daemon (pid {pid}) shut down{at}: someone sent it SIGINT or SIGTERM"
            )
        }
        _ => {}
    }
    match daemon.exited() {
        Some(status) => {
            let log = match status.code() {
                // Exited on its own: its log says why.
                Some(_) => format!(
                    "; its log {} ends:\n    {}",
                    files.log.display(),
                    files.log_tail(3)
                ),
                None => String::new(),
            };
            format!("the geeco daemon (pid {pid}) died{at}: {status}{log}")
        }
        None => match error {
            ServeError::ControllerSilent { .. }
            | ServeError::CommandTimeout { .. }
            | ServeError::NoController { .. } => {
                format!("the geeco daemon (pid {pid}) hangs{at}: {error}; it was stopped")
            }
            other => format!("hil_sim failed{at}: {other}"),
        },
    }
}

/// Removes what dead iceoryx2 nodes (a killed daemon's) left in shared memory: opening a node
/// does that ([`Bus::new`]).
fn clean_shared_memory() {
    if let Err(e) = Bus::new(&format!("hil_sim-eval-cleanup-{}", std::process::id())) {
        log::warn!("could not check shared memory for leftovers: {e}");
    }
}

/// Runs `trials` (this shard's) against a daemon of its own and returns the shard's report;
/// each finished trial and the daemon's figures go to `journal` too.
pub fn run_shard(
    args: &EvalArgs,
    shard: Shard,
    trials: Vec<Trial>,
    journal: Option<Journal>,
) -> Result<EvalReport, EvalError> {
    let label = label(shard);
    let files = DaemonFiles::beside(&args.report);
    let collector = match &args.collect {
        Some((c, res)) => Some(Collector::open(
            c,
            args.scenario,
            args.seed,
            args.steps,
            *res,
            &args.model,
        )?),
        None => None,
    };
    // A collection starts at its first layout; resumed, it serves only the episodes it does
    // not have yet.
    let trials: Vec<Trial> = match (&collector, &args.collect) {
        (Some(c), Some((settings, _))) => {
            let done = c.collected();
            trials
                .into_iter()
                .filter(|t| t.index >= settings.first)
                .filter(|t| t.slot.is_none_or(|s| !done.contains(&s.index)))
                .collect()
        }
        _ => trials,
    };
    if let (Some(c), []) = (&args.collect, trials.as_slice()) {
        return Err(EvalError::AlreadyCollected {
            dir: c.0.out.clone(),
        });
    }
    let prefix = format!("hil_sim-eval-{}", std::process::id());
    let mut daemon = spawn_daemon(
        &args.geeco_path()?,
        &args.config_path(),
        &args.model,
        &prefix,
        args.deadband,
        &files,
    )?;
    log::info!(
        "{label}: started the geeco daemon (pid {}) on prefix '{prefix}', log {}",
        daemon.pid(),
        files.log.display()
    );
    let cfg = ServeConfig {
        scenario: args.scenario,
        mode: args.mode,
        res: None,
        steps: args.steps,
        prefix,
        stop_after: Duration::from_millis(args.stop_after_ms),
        command_timeout: Duration::from_millis(args.command_timeout_ms),
        heartbeat_timeout: Duration::from_millis(args.heartbeat_timeout_ms),
        connect_timeout: Some(CONNECT_TIMEOUT),
    };
    let specs: Vec<EpisodeSpec> = trials.iter().map(|t| t.spec.clone()).collect();
    let mut watch = Watch {
        args,
        label: &label,
        daemon: &mut daemon,
        trials: &trials,
        skill: kit(args.scenario).skill,
        clip: None,
        collector,
        journal,
    };
    let served = serve(&cfg, &specs, &mut watch);
    // A run that broke off mid-trial still shows what happened up to there.
    if let Err(e) = watch.write_clip() {
        log::error!("{label}: {e}");
    }
    let mut journal = watch.journal.take();
    let mut failure = served.error.map(|e| {
        explain(
            &e,
            &mut daemon,
            &files,
            &trials,
            &served.summary,
            args.trials,
        )
    });
    let (status, killed) = daemon.stop();
    let stats = match DaemonStats::read(&files.report) {
        Ok(s) => {
            if let Some(Err(err)) = journal.as_mut().map(|j| j.daemon(&s)) {
                log::error!("{label}: {err}");
            }
            Some(s)
        }
        Err(reason) => {
            failure.get_or_insert_with(|| {
                let how = if killed { "had to be killed, " } else { "" };
                format!(
                    "the geeco daemon {how}ended ({status}) and left no readable latency report {}: {reason}",
                    files.report.display()
                )
            });
            None
        }
    };
    drop(daemon);
    clean_shared_memory();
    let res = served.summary.res;
    let requested = trials.len() as u32;
    let episodes = served
        .summary
        .episodes
        .into_iter()
        .zip(&trials)
        .map(|(served, t)| EvalEpisode::of(t, served))
        .collect();
    Ok(EvalReport::new(
        args, requested, res, episodes, stats, failure,
    ))
}

/// The report file of shard `shard`: `out.json` -> `out.shard-1-of-4.json`.
fn shard_report(report: &Path, shard: Shard) -> PathBuf {
    report.with_extension(format!("shard-{}-of-{}.json", shard.index + 1, shard.count))
}

/// Runs `jobs` shards as child processes of this executable (the same arguments plus
/// `--shard I/J`, a shard report path and the journal of the trials done) and
/// returns their reports, and what went wrong with shards that left none.
pub fn run_parallel(
    args: &EvalArgs,
    jobs: u32,
    resumed_from: &Path,
) -> Result<(Vec<EvalReport>, Vec<String>), EvalError> {
    if args.mode == Mode::Realtime {
        log::info!(
            "hil_sim eval: {jobs} realtime shards share this machine's cores (and the config's CPU pin); \
             their latency figures include that contention"
        );
    }
    let exe = std::env::current_exe().map_err(|source| EvalError::Io {
        path: "/proc/self/exe".into(),
        source,
    })?;
    // This process's own arguments (`eval ...`); later flags override earlier ones.
    let own: Vec<std::ffi::OsString> = std::env::args_os().skip(1).collect();
    let mut children = Vec::new();
    for index in 0..jobs {
        let shard = Shard { index, count: jobs };
        let path = shard_report(&args.report, shard);
        let _ = std::fs::remove_file(&path);
        let mut cmd = Command::new(&exe);
        cmd.args(&own)
            .arg("--shard")
            .arg(shard.to_string())
            .arg("--jobs")
            .arg("1")
            .arg("--report")
            .arg(&path)
            .arg("--resumed-from")
            .arg(resumed_from)
            .stdin(Stdio::null())
            .stdout(Stdio::null());
        let child = ChildProc::spawn(cmd, &format!("shard {shard}"), &exe)?;
        children.push((shard, path, child));
    }
    // Ctrl-C reaches the shards through the process group; each ends its run and writes its
    // report, and this process stays to merge them.
    // SAFETY: setting a signal disposition; no handler code runs.
    let previous = unsafe { libc::signal(libc::SIGINT, libc::SIG_IGN) };
    let mut parts = Vec::new();
    let mut failures = Vec::new();
    for (shard, path, mut child) in children {
        let status = child.wait();
        let read = std::fs::read_to_string(&path)
            .map_err(|e| e.to_string())
            .and_then(|t| serde_json::from_str::<EvalReport>(&t).map_err(|e| e.to_string()));
        match read {
            Ok(part) => parts.push(part),
            Err(reason) => failures.push(format!(
                "shard {shard} ended ({status}) without a readable report {}: {reason}",
                path.display()
            )),
        }
    }
    // SAFETY: restoring the disposition saved above.
    unsafe { libc::signal(libc::SIGINT, previous) };
    Ok((parts, failures))
}

/// Runs the evaluation `args` describes, journaled under `key`: with `--resume`, only the
/// trials no journal of the run holds, on at most `--jobs` shards, and reports them with the
/// journaled ones.
pub fn run_journaled(
    args: &EvalArgs,
    key: &RunKey,
    trials: Vec<Trial>,
) -> Result<EvalReport, EvalError> {
    let (own, resumed) = journal::prepare(&args.report, key, args.resume)?;
    let resumed = resumed.within(args.trials);
    let left = super::trials::without(trials, &resumed.done());
    let resumed_trials = resumed.episodes.len() as u32;
    if args.resume {
        log::info!(
            "hil_sim eval: resuming {}: {resumed_trials} of {} trials done, {} to serve",
            journal::path_of(&args.report).display(),
            args.trials,
            left.len()
        );
    }
    // No more shards than trials left to serve.
    let jobs = args.jobs.min(left.len() as u32);
    let (mut parts, failures) = if left.is_empty() {
        (Vec::new(), Vec::new())
    } else if jobs > 1 {
        // The shards leave out the trials of the own journal, which this process holds (and
        // so keeps from another run) until they end.
        let from = journal::path_of(&args.report);
        let parts = run_parallel(args, jobs, &from)?;
        drop(own);
        parts
    } else {
        let all = Shard { index: 0, count: 1 };
        (vec![run_shard(args, all, left, Some(own))?], Vec::new())
    };
    if resumed_trials > 0 {
        parts.push(resumed.into_report(args));
    }
    let mut report = EvalReport::merge(args, parts, failures);
    report.resumed_trials = resumed_trials;
    Ok(report)
}
