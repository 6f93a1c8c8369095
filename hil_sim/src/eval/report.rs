//! The evaluation report (`--report`, documented in hil_sim/README.md): rates with Wilson
//! intervals over the finished trials, the daemon's latency figures, the simulator's command
//! counters and one record per trial. Shard reports have the same form, so merging `--jobs`
//! shards is merging reports.

use std::collections::BTreeMap;
use std::path::Path;

use geeco::deadline::Histogram;
use serde::{Deserialize, Serialize};

use super::trials::{SplitChoice, Trial};
use super::EvalArgs;
use crate::metrics::{paper_metrics, Rate, Tally};
use crate::scenario::{kit, Scenario};
use crate::server::{Mode, ServedEpisode};

/// `format` and `version` of the report; the version changes when a key changes meaning.
pub const FORMAT: &str = "geeco-eval";
pub const VERSION: u32 = 1;

/// Latency percentiles, ms: the daemon's own `latency_ms` summary type, so the two never drift.
pub use geeco::deadline::Summary as Latency;

/// What `eval` takes from a daemon's latency report (`geeco::daemon::LatencyReport`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DaemonStats {
    /// The model's metadata as the daemon loaded it.
    pub model: serde_json::Value,
    pub ticks: u64,
    pub deadline_misses: u64,
    pub deadline_ms: f64,
    /// The deadband the daemon ran with (command units; 0 = off): the config's or the model's.
    pub deadband: f32,
    pub latency_ms: Latency,
    /// Non-empty 10 us buckets: (lower edge ms, count).
    pub latency_histogram: Vec<(f64, u64)>,
}

/// The part of the daemon's report file that `eval` reads; serde skips the rest.
#[derive(Deserialize)]
struct DaemonReportFile {
    model: serde_json::Value,
    ticks: u64,
    deadline_misses: u64,
    latency_ms: Latency,
    latency_histogram: Vec<(f64, u64)>,
    config: DaemonConfigPart,
    #[serde(default)]
    deadband: f32,
}

#[derive(Deserialize)]
struct DaemonConfigPart {
    #[serde(rename = "loop")]
    control: DaemonLoopPart,
}

#[derive(Deserialize)]
struct DaemonLoopPart {
    deadline_ms: f64,
}

impl DaemonStats {
    /// Reads the daemon's report file.
    pub fn read(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
        let f: DaemonReportFile = serde_json::from_str(&text).map_err(|e| e.to_string())?;
        Ok(Self {
            model: f.model,
            ticks: f.ticks,
            deadline_misses: f.deadline_misses,
            deadline_ms: f.config.control.deadline_ms,
            deadband: f.deadband,
            latency_ms: f.latency_ms,
            latency_histogram: f.latency_histogram,
        })
    }

    /// Pools several daemons' figures: counts add up, and the percentiles are recomputed by
    /// `geeco`'s own histogram from the pooled buckets, so one part merges to itself exactly.
    /// Each part's maximum is put back exactly into its top bucket (the buckets hold lower
    /// edges only), and the mean is the count-weighted mean.
    pub fn merge(parts: &[DaemonStats]) -> Option<DaemonStats> {
        let first = parts.first()?;
        let mut hist = Histogram::new();
        let ns = |ms: f64| (ms * 1e6).round() as u64;
        for p in parts {
            let last = p.latency_histogram.len().saturating_sub(1);
            for (i, &(lo, n)) in p.latency_histogram.iter().enumerate() {
                let exact_max = (i == last && n > 0) as u64;
                for _ in 0..n - exact_max {
                    hist.record(ns(lo));
                }
                if exact_max == 1 {
                    hist.record(ns(p.latency_ms.max));
                }
            }
        }
        let s = hist.summary();
        let count: u64 = parts.iter().map(|p| p.latency_ms.count).sum();
        let weighted: f64 = parts
            .iter()
            .map(|p| p.latency_ms.mean * p.latency_ms.count as f64)
            .sum();
        Some(DaemonStats {
            model: first.model.clone(),
            ticks: parts.iter().map(|p| p.ticks).sum(),
            deadline_misses: parts.iter().map(|p| p.deadline_misses).sum(),
            deadline_ms: first.deadline_ms,
            deadband: first.deadband,
            latency_ms: Latency {
                count,
                mean: if count == 0 {
                    0.0
                } else {
                    weighted / count as f64
                },
                p50: s.p50,
                p90: s.p90,
                p99: s.p99,
                p999: s.p999,
                max: s.max,
            },
            latency_histogram: hist.buckets_ms(),
        })
    }
}

/// One trial of the report.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalEpisode {
    /// Position in the trial list (0-based), whatever shard ran it.
    pub trial: u32,
    /// `--split train|val|test`: the dataset episode this trial re-creates, and its layout group.
    pub dataset_index: Option<u64>,
    pub layout_group: Option<u64>,
    #[serde(flatten)]
    pub served: ServedEpisode,
}

impl EvalEpisode {
    pub fn of(trial: &Trial, served: ServedEpisode) -> Self {
        Self {
            trial: trial.index,
            dataset_index: trial.slot.map(|s| s.index),
            layout_group: trial.slot.map(|s| s.group),
            served,
        }
    }
}

/// The report `eval` writes (see hil_sim/README.md for every key).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalReport {
    pub format: String,
    pub version: u32,
    pub scenario: String,
    /// The daemon's model metadata; null if no daemon report could be read.
    pub model: Option<serde_json::Value>,
    /// Trials finished and counted in `metrics`.
    pub trials: u32,
    pub trials_requested: u32,
    pub mode: Mode,
    pub split: SplitChoice,
    pub seed: u64,
    pub steps: u32,
    /// Frame size served (the model's); 0 if the controller was never heard.
    pub res: usize,
    pub jobs: u32,
    /// reach, pick, place (pick-and-place) or reach, push (pushing): fractions in [0, 1].
    pub metrics: BTreeMap<String, Rate>,
    /// The daemon's frame-capture to command-publish latency; null without a daemon report.
    pub latency_ms: Option<Latency>,
    pub deadline_ms: Option<f64>,
    pub deadline_misses: Option<u64>,
    /// The daemon's deadband (command units; 0 = off); null without a daemon report. Reports
    /// from before the deadband existed have none: their daemons ran without one.
    #[serde(default)]
    pub deadband: Option<f32>,
    /// Frames the daemon acted on.
    pub ticks: Option<u64>,
    /// Frames the simulator sent.
    pub frames: u64,
    /// Commands that answered an earlier frame than the current one (simulator's count).
    pub late_commands: u64,
    /// Steps whose command did not arrive in time (simulator's count).
    pub missing_commands: u64,
    pub rejected_commands: u64,
    /// Realtime steps on which the arm was stopped for lack of commands.
    pub stopped_steps: u64,
    /// Every requested trial finished and nothing failed.
    pub complete: bool,
    /// Of `trials`, those an earlier run had finished (`--resume`, from its journal). The
    /// latency figures and `ticks` include theirs where that run's daemon stopped normally.
    #[serde(default)]
    pub resumed_trials: u32,
    /// What ended the run early, if anything.
    pub failure: Option<String>,
    /// The daemon's latency buckets (lower edge ms, count), pooled over shards.
    pub latency_histogram: Vec<(f64, u64)>,
    pub episodes: Vec<EvalEpisode>,
}

impl EvalReport {
    /// The report of `episodes` (any order) run with `args`, out of `requested` trials (a
    /// shard's own share, or all of them).
    pub fn new(
        args: &EvalArgs,
        requested: u32,
        res: usize,
        mut episodes: Vec<EvalEpisode>,
        daemon: Option<DaemonStats>,
        failure: Option<String>,
    ) -> Self {
        episodes.sort_by_key(|e| e.trial);
        let skill = kit(args.scenario).skill;
        let mut tally = Tally::default();
        for e in episodes.iter().filter(|e| !e.served.aborted) {
            tally.add(&e.served.result);
        }
        let metrics = tally
            .rates(skill)
            .into_iter()
            .filter(|(name, _)| paper_metrics(skill).contains(name))
            .map(|(name, rate)| (name.to_string(), rate))
            .collect();
        let sum = |f: fn(&ServedEpisode) -> u32| -> u64 {
            episodes.iter().map(|e| f(&e.served) as u64).sum()
        };
        Self {
            format: FORMAT.into(),
            version: VERSION,
            scenario: args.scenario.name().into(),
            model: daemon.as_ref().map(|d| d.model.clone()),
            trials: tally.trials,
            trials_requested: requested,
            mode: args.mode,
            split: args.split,
            seed: args.seed,
            steps: args.steps,
            res,
            jobs: args.jobs,
            metrics,
            latency_ms: daemon.as_ref().map(|d| d.latency_ms),
            deadline_ms: daemon.as_ref().map(|d| d.deadline_ms),
            deadline_misses: daemon.as_ref().map(|d| d.deadline_misses),
            deadband: daemon.as_ref().map(|d| d.deadband),
            ticks: daemon.as_ref().map(|d| d.ticks),
            frames: sum(|e| e.steps_done),
            late_commands: sum(|e| e.late),
            missing_commands: sum(|e| e.missing),
            rejected_commands: sum(|e| e.rejected),
            stopped_steps: sum(|e| e.stopped_steps),
            complete: failure.is_none() && tally.trials == requested,
            resumed_trials: 0,
            failure,
            latency_histogram: daemon.map(|d| d.latency_histogram).unwrap_or_default(),
            episodes,
        }
    }

    /// The daemon figures this report holds, if it has them.
    pub fn daemon_stats(&self) -> Option<DaemonStats> {
        Some(DaemonStats {
            model: self.model.clone()?,
            ticks: self.ticks?,
            deadline_misses: self.deadline_misses?,
            deadline_ms: self.deadline_ms?,
            deadband: self.deadband.unwrap_or(0.0),
            latency_ms: self.latency_ms?,
            latency_histogram: self.latency_histogram.clone(),
        })
    }

    /// One report from shard reports; `failures` adds what went wrong with shards that left
    /// no report.
    pub fn merge(args: &EvalArgs, parts: Vec<EvalReport>, mut failures: Vec<String>) -> Self {
        let stats: Vec<DaemonStats> = parts.iter().filter_map(|p| p.daemon_stats()).collect();
        let res = parts.iter().map(|p| p.res).max().unwrap_or(0);
        failures.extend(parts.iter().filter_map(|p| p.failure.clone()));
        let episodes = parts.into_iter().flat_map(|p| p.episodes).collect();
        let failure = (!failures.is_empty()).then(|| failures.join("; "));
        Self::new(
            args,
            args.trials,
            res,
            episodes,
            DaemonStats::merge(&stats),
            failure,
        )
    }

    /// The table in the paper's form (rates in %, +- half the 95 % interval), then the latency
    /// and command counters.
    pub fn print(&self) {
        let model = match &self.model {
            Some(m) => format!(
                "{} ({})",
                m["variant"].as_str().unwrap_or("?"),
                m["path"].as_str().unwrap_or("?")
            ),
            None => "model unknown (no daemon report)".into(),
        };
        let view = self
            .model
            .as_ref()
            .and_then(|m| m["view"].as_str())
            .unwrap_or("paper");
        println!(
            "{model}, {} px ({view} view), on {}, {} split of seed {}: {} of {} trials x {} steps, {}, {} job{}",
            self.res,
            self.scenario,
            self.split.name(),
            self.seed,
            self.trials,
            self.trials_requested,
            self.steps,
            match self.mode {
                Mode::Realtime => "realtime 25 Hz",
                Mode::Lockstep => "lockstep",
            },
            self.jobs,
            if self.jobs == 1 { "" } else { "s" }
        );
        let cell = |s: String| format!(" {s:>13} |");
        let (mut head, mut row, mut columns) = (String::from("|"), String::from("|"), 0);
        for name in paper_metrics(kit(self.scenario()).skill) {
            if let Some(r) = self.metrics.get(*name) {
                head += &cell(name.to_string());
                row += &cell(format!(
                    "{:.1} ± {:.1}",
                    100.0 * r.rate,
                    100.0 * r.half_width
                ));
                columns += 1;
            }
        }
        if self.trials == 0 {
            println!("no trial finished: no rates");
        } else {
            println!("{head}\n|{}\n{row}", "---------------|".repeat(columns));
            println!(
                "(%, ± half the 95 % Wilson interval, over {} trials{})",
                self.trials,
                match self.resumed_trials {
                    0 => String::new(),
                    n => format!(", {n} of them finished by an earlier run (--resume)"),
                }
            );
        }
        match (&self.latency_ms, self.ticks, self.deadline_misses) {
            (Some(l), Some(ticks), Some(misses)) => println!(
                "latency obs -> command (daemon): p50 {:.3} ms, p99 {:.3} ms, p99.9 {:.3} ms, max {:.3} ms; {} ticks, {} deadline misses (deadline {} ms)",
                l.p50,
                l.p99,
                l.p999,
                l.max,
                ticks,
                misses,
                self.deadline_ms.unwrap_or(f64::NAN)
            ),
            _ => println!("latency obs -> command (daemon): no daemon report"),
        }
        println!(
            "commands (simulator): {} frames, {} late, {} missing, {} rejected; arm stopped on {} steps",
            self.frames,
            self.late_commands,
            self.missing_commands,
            self.rejected_commands,
            self.stopped_steps
        );
    }

    fn scenario(&self) -> Scenario {
        Scenario::from_name(&self.scenario).expect("reports name known scenarios")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats(buckets: Vec<(f64, u64)>, max: f64, mean: f64) -> DaemonStats {
        let count = buckets.iter().map(|b| b.1).sum();
        DaemonStats {
            model: serde_json::json!({"variant": "geeco-f"}),
            ticks: count,
            deadline_misses: 1,
            deadline_ms: 30.0,
            deadband: 0.0,
            latency_ms: Latency {
                count,
                mean,
                p50: 0.0,
                p90: 0.0,
                p99: 0.0,
                p999: 0.0,
                max,
            },
            latency_histogram: buckets,
        }
    }

    #[test]
    fn merging_one_daemon_reproduces_its_percentiles() {
        // The daemon's own histogram, then its report's figures through merge.
        let mut h = Histogram::new();
        for i in 0..1000u64 {
            h.record(1_000_000 + i * 3_517);
        }
        let s = h.summary();
        let part = DaemonStats {
            latency_ms: Latency {
                count: s.count,
                mean: s.mean,
                p50: s.p50,
                p90: s.p90,
                p99: s.p99,
                p999: s.p999,
                max: s.max,
            },
            ..stats(h.buckets_ms(), s.max, s.mean)
        };
        let merged = DaemonStats::merge(std::slice::from_ref(&part)).unwrap();
        assert_eq!(merged, part);
    }

    #[test]
    fn merging_adds_counts_and_keeps_the_larger_maximum() {
        let a = stats(vec![(1.0, 10), (2.0, 1)], 2.004, 1.1);
        let b = stats(vec![(1.5, 10)], 1.507, 1.5);
        let m = DaemonStats::merge(&[a, b]).unwrap();
        assert_eq!(
            (m.ticks, m.deadline_misses, m.latency_ms.count),
            (21, 2, 21)
        );
        assert_eq!(m.latency_ms.max, 2.004);
        assert!((m.latency_ms.mean - (11.0 * 1.1 + 10.0 * 1.5) / 21.0).abs() < 1e-12);
        assert!((m.latency_ms.p50 - 1.51).abs() < 1e-9, "{:?}", m.latency_ms);
        assert_eq!(DaemonStats::merge(&[]), None);
    }
}
