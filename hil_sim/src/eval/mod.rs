//! `hil_sim eval`: closed-loop evaluation of a model, the simulator and the real `geeco run`
//! daemon as two processes over iceoryx2.
//!
//! | module | what |
//! | --- | --- |
//! | [`trials`] | which episodes are served (the dataset's test split), and shards of them |
//! | [`daemon`] | child processes: the daemon, shard copies of `hil_sim` |
//! | [`orchestrate`] | one shard end to end (daemon, serving, failure handling), and `--jobs` |
//! | [`journal`] | each finished trial on disk as it ends, and `--resume` |
//! | [`report`] | the JSON report, merging shards, the printed table |
//! | [`video`], [`chart`] | episode GIFs and the latency histogram PNG (drawn with plotters) |

pub mod chart;
pub mod daemon;
pub mod journal;
pub mod orchestrate;
pub mod report;
pub mod trials;
pub mod video;

use std::path::PathBuf;

use crate::dataset::DATASET_SEED;
use crate::episode::EVAL_STEPS;
use crate::scenario::{parse_scenario, Scenario};
use crate::server::ServeError;
use crate::server::{Mode, COMMAND_TIMEOUT_MS, HEARTBEAT_TIMEOUT_MS, STOP_AFTER_MS};
use crate::sim::SimError;
use report::EvalReport;
use trials::{parse_shard, Shard, SplitChoice};

/// Evaluate a model in closed loop: start the `geeco run` daemon, serve N trials to it, print
/// the success rates in the paper's form and the latency summary, write a JSON report.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// The ONNX policy to evaluate (docs/contracts.md §2). Its resolution decides the frame
    /// size: the simulator renders what the daemon announces.
    #[arg(long)]
    pub model: PathBuf,
    /// Scenario: goal1cube1, goal2cube2-pick, goal2cube2-push, fg-clutter, bg-prisma,
    /// nut-on-cone, ball-in-cup.
    #[arg(long, value_parser = parse_scenario)]
    pub scenario: Scenario,
    /// Number of trials (episodes).
    #[arg(long, default_value_t = 20)]
    pub trials: u32,
    /// realtime: one step every 40 ms of wall-clock time (25 Hz), late commands count;
    /// lockstep: each step waits for its command, as fast as inference allows.
    #[arg(long, value_enum, default_value_t = Mode::Lockstep)]
    pub mode: Mode,
    /// Where trials come from: test = the held-out layouts of the dataset `hil_sim record
    /// --seed SEED` writes (what the paper reports), val / train likewise, any = random
    /// layouts and tasks drawn from SEED.
    #[arg(long, value_enum, default_value_t = SplitChoice::Test)]
    pub split: SplitChoice,
    /// The dataset's seed (`hil_sim record --seed`), or the random draw's with `--split any`.
    #[arg(long, default_value_t = DATASET_SEED)]
    pub seed: u64,
    /// Commands per trial (200 as in the paper; fewer for quick checks).
    #[arg(long, default_value_t = EVAL_STEPS)]
    pub steps: u32,
    /// The JSON report (see hil_sim/README.md). The daemon's own latency report and log are
    /// written beside it, as REPORT.daemon.json and REPORT.daemon.log (REPORT without its .json).
    #[arg(long, default_value = "eval.json")]
    pub report: PathBuf,
    /// Run the trials in this many parallel processes, each with its own daemon (shard
    /// reports and daemon files go beside the report as REPORT.shard-I-of-J.*).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub jobs: u32,
    /// Write an animated GIF of each of the first --videos trials into this folder
    /// (trial_NNN.gif, numbered from 1: camera, target image, actual against predicted
    /// end-effector path) and latency_histogram.png.
    #[arg(long)]
    pub video: Option<PathBuf>,
    /// How many trials to film with --video.
    #[arg(long, default_value_t = 2)]
    pub videos: u32,
    /// Daemon configuration [default: rt_config/lockstep.toml for lockstep,
    /// rt_config/default.toml for realtime]. Its model, prefix and report are overridden.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The geeco daemon binary [default: `geeco` next to this executable].
    #[arg(long)]
    pub geeco: Option<PathBuf>,
    /// The daemon's deadband in command units [default: the config's `model.deadband`, else
    /// the model's own `geeco.deadband`, else 0]: moves below it on every axis are sent as no
    /// move. The report records the value the daemon ran with.
    #[arg(long)]
    pub deadband: Option<f32>,
    /// realtime: stop the arm once the frame the last valid command answered is this many ms old.
    #[arg(long, default_value_t = STOP_AFTER_MS)]
    pub stop_after_ms: u64,
    /// lockstep: a step waiting this many ms for its command ends the run (the daemon hangs).
    #[arg(long, default_value_t = COMMAND_TIMEOUT_MS)]
    pub command_timeout_ms: u64,
    /// A daemon heartbeat silence this long ends the run (the daemon beats every 200 ms).
    #[arg(long, default_value_t = HEARTBEAT_TIMEOUT_MS)]
    pub heartbeat_timeout_ms: u64,
    /// Go on from where an earlier run with this --report stopped: the trials its journal
    /// (REPORT.trials.jsonl, written as each trial ends) holds are not served again, and the
    /// report counts them with the new ones. The journal must be of the same model file,
    /// config file, scenario, split, seed, steps, mode, --deadband and --stop-after-ms;
    /// --trials may be larger (an evaluation of 200 trials extended to 1000). Without
    /// --resume a run starts afresh.
    #[arg(long)]
    pub resume: bool,
    /// Internal: run only shard I of J (1-based) of the trials, as `--jobs` does.
    #[arg(long, hide = true, value_parser = parse_shard)]
    pub shard: Option<Shard>,
    /// Internal, with --shard: the journal of the trials done, which the shard leaves out.
    #[arg(long, hide = true)]
    pub resumed_from: Option<PathBuf>,
    /// Set by `hil_sim collect`: record the served states into an on-policy dataset, for a
    /// model at this resolution.
    #[arg(skip)]
    pub collect: Option<(crate::dagger::Collect, usize)>,
}

impl EvalArgs {
    /// The daemon config to use.
    pub fn config_path(&self) -> PathBuf {
        self.config.clone().unwrap_or_else(|| {
            PathBuf::from(match self.mode {
                Mode::Lockstep => "rt_config/lockstep.toml",
                Mode::Realtime => "rt_config/default.toml",
            })
        })
    }

    /// The daemon binary to start.
    pub fn geeco_path(&self) -> Result<PathBuf, EvalError> {
        match &self.geeco {
            Some(p) => Ok(p.clone()),
            None => {
                let exe = std::env::current_exe().map_err(|source| EvalError::Io {
                    path: "/proc/self/exe".into(),
                    source,
                })?;
                Ok(exe.with_file_name("geeco"))
            }
        }
    }

    /// Checks the files the run needs before anything starts, so a typo fails at once.
    fn check(&self) -> Result<(), EvalError> {
        let geeco = self.geeco_path()?;
        for (what, path) in [
            ("model", self.model.clone()),
            ("daemon config", self.config_path()),
            (
                "geeco daemon binary (build it: cargo build -p geeco --bin geeco; or pass --geeco)",
                geeco,
            ),
        ] {
            if !path.exists() {
                return Err(EvalError::Missing { what, path });
            }
        }
        if self.trials == 0 || self.steps == 0 {
            return Err(EvalError::Empty);
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Serve(#[from] ServeError),
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    #[error("{what} not found: {path}")]
    Missing { what: &'static str, path: PathBuf },
    #[error("nothing to evaluate: --trials and --steps must be at least 1")]
    Empty,
    /// Not a failure: a resumed collection whose folder already holds every episode asked for.
    #[error("{dir} already holds every episode asked for; nothing to collect")]
    AlreadyCollected { dir: PathBuf },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot start {what} ({program}): {source}")]
    Spawn {
        what: String,
        program: PathBuf,
        source: std::io::Error,
    },
    #[error("journal {path}: {reason}")]
    Journal { path: PathBuf, reason: String },
    #[error("cannot write the report {path}: {source}")]
    Report {
        path: PathBuf,
        source: serde_json::Error,
    },
}

/// Runs the evaluation `args` describes, writes its report and returns it. A run that ended
/// early still returns (and writes) its report, with `complete: false` and the reason.
pub fn run(args: &EvalArgs) -> Result<EvalReport, EvalError> {
    args.check()?;
    // The report's folder holds the daemon's files too; make it first.
    let report_dir = args.report.parent().filter(|d| !d.as_os_str().is_empty());
    for dir in report_dir.into_iter().chain(args.video.as_deref()) {
        std::fs::create_dir_all(dir).map_err(|source| EvalError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let trials = trials::select(args.scenario, args.split, args.seed, args.trials);
    // A collection keeps its own record of what is done (its dataset); an evaluation keeps a
    // journal.
    let key = match args.collect {
        None => Some(journal::RunKey::of(args)?),
        Some(_) => None,
    };
    let report = match (args.shard, &key) {
        (Some(shard), key) => {
            let done = match (&args.resumed_from, key) {
                (Some(path), Some(k)) => journal::read(path, k)?.done(),
                _ => Default::default(),
            };
            let left = trials::without(trials, &done);
            let journal = key
                .as_ref()
                .map(|k| journal::Journal::beside(&args.report, k))
                .transpose()?;
            orchestrate::run_shard(args, shard, shard.take(left), journal)?
        }
        (None, None) => {
            let all = Shard { index: 0, count: 1 };
            orchestrate::run_shard(args, all, trials, None)?
        }
        (None, Some(key)) => orchestrate::run_journaled(args, key, trials)?,
    };
    let text = serde_json::to_string_pretty(&report).map_err(|source| EvalError::Report {
        path: args.report.clone(),
        source,
    })?;
    std::fs::write(&args.report, text + "\n").map_err(|source| EvalError::Io {
        path: args.report.clone(),
        source,
    })?;
    if args.shard.is_none() {
        if let (Some(dir), Some(stats)) = (&args.video, report.daemon_stats()) {
            let path = dir.join("latency_histogram.png");
            let title = format!(
                "{} {} px, {}",
                stats.model["variant"].as_str().unwrap_or("?"),
                report.res,
                report.scenario
            );
            chart::latency_histogram_png(&path, &stats, &title)?;
            log::info!("wrote {}", path.display());
        }
    }
    Ok(report)
}
