//! The trial journal: `REPORT.trials.jsonl` beside a report (a shard's beside its shard
//! report), one JSON line per finished trial, written and synced as the trial ends, and one
//! with a daemon's latency figures when that daemon stops. A run that is killed (a session's
//! end, SIGKILL, power loss) keeps its finished trials there, where its report, written only
//! at the end, would keep none; `eval --resume` serves only the trials no journal of the run
//! holds and reports them all, so a 1000-trial evaluation survives being stopped, and one of
//! 200 can be extended to 1000.
//!
//! The first line names the run ([`RunKey`]: the model file's and the daemon config's SHA-256
//! and every setting that decides a trial's outcome); a journal of another run is refused,
//! never mixed in. The binaries are not in the key: resume with the build that started the
//! run. A last line cut off by a kill is dropped with a warning; a bad line elsewhere is an
//! error. A process holds an exclusive `flock` on the journal it writes, so a run cannot
//! resume from journals that a run still going (or still shutting down) writes.

use std::collections::BTreeSet;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::report::{DaemonStats, EvalEpisode, EvalReport};
use super::trials::SplitChoice;
use super::{EvalArgs, EvalError};
use crate::dataset::sha256_hex;
use crate::server::Mode;

/// What makes two runs' trials interchangeable: the same model bytes, served the same trials
/// under the same settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunKey {
    /// [`JOURNAL_VERSION`]: journals of another format are refused.
    pub journal: u32,
    pub model_sha256: String,
    pub scenario: String,
    pub split: SplitChoice,
    pub seed: u64,
    pub steps: u32,
    pub mode: Mode,
    /// `--deadband`, if given (else the config's or the model's, fixed by the two files).
    pub deadband: Option<f32>,
    pub config_sha256: String,
    /// realtime: `--stop-after-ms`.
    pub stop_after_ms: u64,
}

/// The journal format; it changes when a line or a key changes meaning.
pub const JOURNAL_VERSION: u32 = 1;

impl RunKey {
    pub fn of(args: &EvalArgs) -> Result<Self, EvalError> {
        let sha = |path: &Path| {
            std::fs::read(path)
                .map(|bytes| sha256_hex(&bytes))
                .map_err(|source| EvalError::Io {
                    path: path.to_path_buf(),
                    source,
                })
        };
        Ok(Self {
            journal: JOURNAL_VERSION,
            model_sha256: sha(&args.model)?,
            scenario: args.scenario.name().into(),
            split: args.split,
            seed: args.seed,
            steps: args.steps,
            mode: args.mode,
            deadband: args.deadband,
            config_sha256: sha(&args.config_path())?,
            stop_after_ms: args.stop_after_ms,
        })
    }

    /// The first setting in which `self` (the journal's) differs from `other` (this run's).
    fn difference(&self, other: &RunKey) -> Option<String> {
        let (a, b) = (
            serde_json::to_value(self).expect("a key serialises"),
            serde_json::to_value(other).expect("a key serialises"),
        );
        let (a, b) = (a.as_object()?, b.as_object()?);
        a.iter().find(|(k, v)| b.get(*k) != Some(v)).map(|(k, v)| {
            format!(
                "{k} {v}, not {}",
                b.get(k).unwrap_or(&serde_json::Value::Null)
            )
        })
    }
}

/// One line of a journal.
#[derive(Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum Line {
    Run(RunKey),
    Trial(EvalEpisode),
    Daemon(DaemonStats),
}

/// The journal of the run whose report is `report`.
pub fn path_of(report: &Path) -> PathBuf {
    report.with_extension("trials.jsonl")
}

/// Every journal a run with `report` may have left: its own and its shards'.
fn all_of(report: &Path) -> Vec<PathBuf> {
    let own = path_of(report);
    let stem = report.with_extension("");
    let (dir, stem) = (
        stem.parent().map(Path::to_path_buf).unwrap_or_default(),
        stem.file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .to_string(),
    );
    let dir = if dir.as_os_str().is_empty() {
        PathBuf::from(".")
    } else {
        dir
    };
    let mut found: Vec<PathBuf> = std::fs::read_dir(&dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            let name = p.file_name().unwrap_or_default().to_string_lossy();
            name.starts_with(&format!("{stem}.shard-")) && name.ends_with(".trials.jsonl")
        })
        .collect();
    found.sort();
    found
        .into_iter()
        .chain(own.exists().then_some(own))
        .collect()
}

/// Opens `path` (created if missing) and takes an exclusive lock on it, which is held while
/// the file stays open; refused if another process holds it.
fn open_locked(path: &Path) -> Result<std::fs::File, EvalError> {
    use std::os::fd::AsRawFd;
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|source| EvalError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    // SAFETY: flock on a descriptor this function owns.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        return Err(EvalError::Journal {
            path: path.to_path_buf(),
            reason: "another hil_sim eval is writing it (still running, or still stopping \
                     its daemon); wait for it to end"
                .into(),
        });
    }
    Ok(file)
}

/// Appends a run's finished trials as they end; holds the file's lock while it lives.
#[derive(Debug)]
pub struct Journal {
    file: std::fs::File,
    path: PathBuf,
}

impl Journal {
    /// Opens `path` for appending, writing the run's key first if the file is new or empty (a
    /// resumed run appends to the journal [`prepare`] left, whose key matched).
    pub fn open(path: &Path, key: &RunKey) -> Result<Self, EvalError> {
        let file = open_locked(path)?;
        let fresh = file.metadata().map(|m| m.len() == 0).unwrap_or(true);
        let mut journal = Self {
            file,
            path: path.to_path_buf(),
        };
        if fresh {
            journal.write(&Line::Run(key.clone()))?;
        }
        Ok(journal)
    }

    /// The journal of the run whose report is `report`.
    pub fn beside(report: &Path, key: &RunKey) -> Result<Self, EvalError> {
        Self::open(&path_of(report), key)
    }

    pub fn trial(&mut self, episode: &EvalEpisode) -> Result<(), EvalError> {
        self.write(&Line::Trial(episode.clone()))
    }

    pub fn daemon(&mut self, stats: &DaemonStats) -> Result<(), EvalError> {
        self.write(&Line::Daemon(stats.clone()))
    }

    /// One line in one write, synced: after a kill the file ends with whole lines, or with
    /// a cut-off last one that [`read`] drops.
    fn write(&mut self, line: &Line) -> Result<(), EvalError> {
        let mut text = serde_json::to_string(line).expect("a journal line serialises");
        text.push('\n');
        self.file
            .write_all(text.as_bytes())
            .and_then(|()| self.file.sync_data())
            .map_err(|source| EvalError::Io {
                path: self.path.clone(),
                source,
            })
    }
}

/// The finished trials of earlier runs, and the figures of those of their daemons that
/// stopped normally (a killed daemon leaves none).
#[derive(Debug, Default)]
pub struct Resumed {
    pub episodes: Vec<EvalEpisode>,
    pub daemons: Vec<DaemonStats>,
}

impl Resumed {
    /// The trials among the first `trials`. The daemons' figures are kept only if every
    /// journaled trial is among them: they cannot be split by trial.
    pub fn within(mut self, trials: u32) -> Self {
        let all = self.episodes.len();
        self.episodes.retain(|e| e.trial < trials);
        if self.episodes.len() < all {
            log::warn!(
                "hil_sim eval: the journal holds trials past --trials {trials}; its daemons' \
                 latency figures, which count them, are left out of the report"
            );
            self.daemons.clear();
        }
        self
    }

    /// Trials that need not run again (an aborted trial runs again).
    pub fn done(&self) -> BTreeSet<u32> {
        self.episodes
            .iter()
            .filter(|e| !e.served.aborted)
            .map(|e| e.trial)
            .collect()
    }

    /// The resumed trials as one part of the run's report.
    pub fn into_report(self, args: &EvalArgs) -> EvalReport {
        let res = self
            .daemons
            .first()
            .and_then(|d| d.model["res"].as_u64())
            .unwrap_or(0) as usize;
        let episodes = self.episodes;
        let n = episodes.len() as u32;
        EvalReport::new(
            args,
            n,
            res,
            episodes,
            DaemonStats::merge(&self.daemons),
            None,
        )
    }
}

/// Reads one journal, which must be of the run `key`.
pub fn read(path: &Path, key: &RunKey) -> Result<Resumed, EvalError> {
    let text = std::fs::read_to_string(path).map_err(|source| EvalError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |line: usize, reason: String| EvalError::Journal {
        path: path.to_path_buf(),
        reason: format!("line {line}: {reason}"),
    };
    let mut lines: Vec<&str> = text.split_inclusive('\n').collect();
    if lines.last().is_some_and(|l| !l.ends_with('\n')) {
        log::warn!(
            "{}: dropping its last line, cut off (the run was killed while writing it)",
            path.display()
        );
        lines.pop();
    }
    let mut resumed = Resumed::default();
    for (i, line) in lines.iter().enumerate() {
        let parsed: Line = serde_json::from_str(line).map_err(|e| bad(i + 1, e.to_string()))?;
        match (i, parsed) {
            (0, Line::Run(found)) => {
                if let Some(diff) = found.difference(key) {
                    return Err(EvalError::Journal {
                        path: path.to_path_buf(),
                        reason: format!(
                            "it is another run's ({diff}); run without --resume to start afresh"
                        ),
                    });
                }
            }
            (0, _) => return Err(bad(1, "the run's key must come first".into())),
            (_, Line::Run(_)) => return Err(bad(i + 1, "a second run key".into())),
            (_, Line::Trial(e)) => resumed.episodes.push(e),
            (_, Line::Daemon(d)) => resumed.daemons.push(d),
        }
    }
    Ok(resumed)
}

/// Before a run with `report` starts: locks every journal a run with `report` left (its own
/// and its shards'), refused if a process still writes one; with `resume`, gathers their
/// trials into the run's own journal, without, starts that journal afresh; removes the
/// shards' journals. Returns the own journal (keyed and locked while the run goes on) and
/// what was resumed.
pub fn prepare(report: &Path, key: &RunKey, resume: bool) -> Result<(Journal, Resumed), EvalError> {
    let found = all_of(report);
    let held = found
        .iter()
        .map(|p| open_locked(p))
        .collect::<Result<Vec<_>, _>>()?;
    let mut resumed = Resumed::default();
    let mut seen = BTreeSet::new();
    for p in found.iter().filter(|_| resume) {
        let part = read(p, key)?;
        // A trial finished twice (aborted once, say) counts once: the finished one.
        for e in part.episodes {
            if !e.served.aborted && seen.insert(e.trial) {
                resumed.episodes.push(e);
            }
        }
        resumed.daemons.extend(part.daemons);
    }
    // Written aside and renamed, so a kill here loses nothing.
    let own = path_of(report);
    let part = own.with_extension("jsonl.part");
    let _ = std::fs::remove_file(&part);
    {
        let mut j = Journal::open(&part, key)?;
        for e in &resumed.episodes {
            j.trial(e)?;
        }
        for d in &resumed.daemons {
            j.daemon(d)?;
        }
    }
    std::fs::rename(&part, &own).map_err(|source| EvalError::Io {
        path: own.clone(),
        source,
    })?;
    for p in found.iter().filter(|p| **p != own) {
        std::fs::remove_file(p).map_err(|source| EvalError::Io {
            path: p.to_path_buf(),
            source,
        })?;
    }
    drop(held);
    Ok((Journal::open(&own, key)?, resumed))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::server::ServedEpisode;

    fn key() -> RunKey {
        RunKey {
            journal: JOURNAL_VERSION,
            model_sha256: "ab".into(),
            scenario: "goal2cube2-push".into(),
            split: SplitChoice::Val,
            seed: 7,
            steps: 200,
            mode: Mode::Lockstep,
            deadband: None,
            config_sha256: "cd".into(),
            stop_after_ms: 400,
        }
    }

    fn episode(trial: u32, aborted: bool) -> EvalEpisode {
        let served: ServedEpisode = serde_json::from_value(serde_json::json!({
            "episode": trial, "seed": 1, "steps_done": 200, "aborted": aborted,
            "task": {"object": 0, "goal": 1},
            "result": {"reach": true, "pick": false, "goal": true, "final_obj_goal_dist": 0.02,
                       "min_ee_obj_dist": 0.04, "evaluations": 201},
            "late": 0, "missing": 0, "rejected": 0, "stopped_steps": 0,
            "loop_ms_mean": 5.0, "loop_ms_max": 9.0
        }))
        .expect("a served episode");
        EvalEpisode {
            trial,
            dataset_index: Some(trial as u64),
            layout_group: Some(0),
            served,
        }
    }

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hil_sim-journal-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_journal_keeps_trials_and_drops_a_cut_off_last_line() {
        let d = dir("cut");
        let report = d.join("eval.json");
        let path = path_of(&report);
        let mut j = Journal::open(&path, &key()).unwrap();
        j.trial(&episode(0, false)).unwrap();
        j.trial(&episode(1, true)).unwrap();
        drop(j);
        // A kill in the middle of the third line.
        let mut text = std::fs::read_to_string(&path).unwrap();
        text.push_str("{\"trial\":{\"trial\":2,");
        std::fs::write(&path, text).unwrap();
        let r = read(&path, &key()).unwrap();
        assert_eq!(r.episodes.len(), 2);
        assert_eq!(
            r.done(),
            BTreeSet::from([0]),
            "the aborted trial runs again"
        );
        // Reopened, it appends and keeps its one key.
        Journal::open(&path, &key()).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path)
                .unwrap()
                .matches("\"run\"")
                .count(),
            1
        );
    }

    #[test]
    fn another_runs_journal_is_refused_naming_what_differs() {
        let d = dir("other");
        let path = path_of(&d.join("eval.json"));
        Journal::open(&path, &key()).unwrap();
        let other = RunKey { seed: 8, ..key() };
        let e = read(&path, &other).unwrap_err().to_string();
        assert!(
            e.contains("eval.trials.jsonl") && e.contains("seed 7, not 8"),
            "{e}"
        );
        // A line that is not a journal line, not at the end: an error with its number.
        std::fs::write(&path, "{\"run\":1}\n").unwrap();
        let e = read(&path, &key()).unwrap_err().to_string();
        assert!(e.contains("line 1"), "{e}");
    }

    #[test]
    fn resuming_gathers_shard_journals_and_a_fresh_run_removes_them() {
        let d = dir("gather");
        let report = d.join("eval.json");
        for (shard, trials) in [
            ("eval.shard-1-of-2.json", [0, 2]),
            ("eval.shard-2-of-2.json", [1, 3]),
        ] {
            let mut j = Journal::open(&path_of(&d.join(shard)), &key()).unwrap();
            for t in trials {
                j.trial(&episode(t, t == 3)).unwrap();
            }
        }
        // A journal of another report in the same folder is not this run's.
        Journal::open(&path_of(&d.join("other.json")), &key()).unwrap();
        let (own, r) = prepare(&report, &key(), true).unwrap();
        assert_eq!(r.done(), BTreeSet::from([0, 1, 2]));
        assert_eq!(all_of(&report), vec![path_of(&report)], "gathered into one");
        assert_eq!(read(&path_of(&report), &key()).unwrap().done(), r.done());
        // While the run holds its journal, no other run may take it.
        let e = prepare(&report, &key(), true).unwrap_err().to_string();
        assert!(e.contains("another hil_sim eval is writing it"), "{e}");
        drop(own);
        // Afresh: the own journal holds the key alone, the shards' are gone.
        let (_own, r) = prepare(&report, &key(), false).unwrap();
        assert!(r.episodes.is_empty());
        assert_eq!(all_of(&report), vec![path_of(&report)]);
        assert!(read(&path_of(&report), &key()).unwrap().episodes.is_empty());
        assert!(path_of(&d.join("other.json")).exists());
        // Trials past --trials are left out, and with them the daemons' figures.
        let r = Resumed {
            episodes: vec![episode(0, false), episode(5, false)],
            daemons: vec![],
        };
        assert_eq!(r.within(3).done(), BTreeSet::from([0]));
    }
}
